"""Tests for mjxrobust.agents.imitation: contracts, learning signal, determinism, config errors.

Shapes are tiny (16x16 images, 2 cameras, To=2, H=8, Ta=4); compiled functions
are shared through module-scoped fixtures so each is traced once per kind.
"""

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjxrobust import nets
from mjxrobust.agents import imitation as im

KINDS = ("bc", "beso", "dp_unet")
B = 4  # contract batch
B_LEARN = 16  # learning-run batch
NUM_LEARN_UPDATES = 150  # per chunk; two chunks per kind
# Shapes are tiny, so compile time dominates: single steps compile without XLA's backend
# optimisations; scans of many updates keep level 1 (unoptimised loops run ~10x slower).
FAST_COMPILE = {"xla_backend_optimization_level": 0}
SCAN_COMPILE = {"xla_backend_optimization_level": 1}


def _jit(fn, compiler_options=FAST_COMPILE, **kwargs):
    return jax.jit(fn, compiler_options=compiler_options, **kwargs)


def _init(config: im.PolicyConfig, seed: int) -> im.TrainState:
    return _jit(im.init, static_argnums=0)(config, jax.random.key(seed))


def _leaves(tree) -> list[np.ndarray]:
    return [np.asarray(x) for x in jax.tree.leaves(tree)]


def _random_obs(config: im.PolicyConfig, key: jax.Array, batch: int) -> dict[str, jax.Array]:
    """Uniform random uint8 images and standard normal proprio of the configured shapes."""
    key_rgb, key_proprio = jax.random.split(key)
    obs = {}
    if config.num_cams:
        shape = (
            batch,
            config.obs_horizon,
            config.num_cams,
            config.image_size,
            config.image_size,
            3,
        )
        obs["rgb"] = jax.random.randint(key_rgb, shape, 0, 256, jnp.int32).astype(jnp.uint8)
    if config.proprio_dim:
        shape = (batch, config.obs_horizon, config.proprio_dim)
        obs["proprio"] = jax.random.normal(key_proprio, shape)
    return obs


def _random_batch(config: im.PolicyConfig, key: jax.Array, batch: int = B) -> dict:
    key_obs, key_action = jax.random.split(key)
    shape = (batch, config.pred_horizon, config.action_dim)
    action = jax.random.uniform(key_action, shape, minval=-1.0, maxval=1.0)
    return {"obs": _random_obs(config, key_obs, batch), "action": action}


# ---------------------------------------------------------------------------
# Contract: image-only configs, one jit(update) and one jit(act) per kind.
# (The hybrid configs go through the same functions in the learning runs.)


@dataclasses.dataclass
class Compiled:
    config: im.PolicyConfig
    update: callable
    act: callable
    batch: dict
    state0: im.TrainState
    state1: im.TrainState
    metrics1: dict


@pytest.fixture(scope="module")
def compiled() -> dict[str, Compiled]:
    """Per kind: image-only config, jitted update / act, and one update from seed 0."""
    out = {}
    for kind in KINDS:
        config = im.tiny_config(kind, proprio_dim=0, warmup_steps=0)
        update = _jit(functools.partial(im.update, config))
        act = _jit(functools.partial(im.act, config))
        batch = _random_batch(config, jax.random.key(100))
        state0 = _init(config, config.seed)
        state1, metrics1 = update(state0, batch)
        out[kind] = Compiled(config, update, act, batch, state0, state1, metrics1)
    return out


@pytest.mark.parametrize("kind", KINDS)
def test_update_contract(compiled, kind):
    c = compiled[kind]
    assert set(c.metrics1) == {"train/loss", "train/grad_norm", "train/lr"}
    for name, value in c.metrics1.items():
        assert value.shape == () and np.isfinite(value), name
    assert float(c.metrics1["train/grad_norm"]) > 0.0
    # No warm-up in the contract configs: step 0 runs at the peak rate.
    np.testing.assert_allclose(c.metrics1["train/lr"], c.config.optim.lr, rtol=1e-6)
    assert int(c.state1.step) == 1
    assert jax.tree.structure(c.state1.params) == jax.tree.structure(c.state0.params)
    assert not np.array_equal(jax.random.key_data(c.state1.key), jax.random.key_data(c.state0.key))
    flat0 = jax.tree_util.tree_leaves_with_path(c.state0.params)
    unchanged = [
        jax.tree_util.keystr(path)
        for (path, p0), p1 in zip(flat0, _leaves(c.state1.params), strict=True)
        if np.array_equal(np.asarray(p0), p1)
    ]
    assert not unchanged, f"params that did not move: {unchanged}"


@pytest.mark.parametrize("kind", KINDS)
def test_ema_after_one_update(compiled, kind):
    """ema_1 = d * ema_0 + (1 - d) * params_1, with ema_0 = params_0."""
    c = compiled[kind]
    d = c.config.optim.ema_decay
    ema0, p1 = _leaves(c.state0.ema_params), _leaves(c.state1.params)
    for a, b in zip(_leaves(c.state0.params), ema0, strict=True):
        np.testing.assert_array_equal(a, b)
    for got, e0, p in zip(_leaves(c.state1.ema_params), ema0, p1, strict=True):
        np.testing.assert_allclose(got, d * e0 + (1.0 - d) * p, rtol=1e-6, atol=1e-8)
        # where params moved, the EMA moved towards them
        moved = e0 != p
        assert np.any(moved)
        assert np.all(np.sign(got - e0)[moved] == np.sign(p - e0)[moved])


def test_lr_schedule_hand_numbers():
    """Warm-up 10 steps to 1e-3, cosine to 0 at 1010: lr(5) = 5e-4, lr(510) = 1e-3 / 2."""
    config = im.tiny_config("bc", lr=1e-3, warmup_steps=10, total_steps=1010)
    schedule = im.make_lr_schedule(config)
    got = [float(schedule(step)) for step in (0, 5, 10, 510, 1010, 2000)]
    np.testing.assert_allclose(got, [0.0, 5e-4, 1e-3, 5e-4, 0.0, 0.0], atol=1e-9)


@pytest.mark.parametrize("kind", KINDS)
def test_act_contract(compiled, kind):
    c = compiled[kind]
    actions = c.act(c.state1.params, c.batch["obs"], jax.random.key(3))
    assert actions.shape == (B, c.config.pred_horizon, c.config.action_dim)
    assert actions.dtype == jnp.float32
    assert np.all(np.isfinite(actions)) and np.all(np.abs(actions) <= 1.0)
    other = c.act(c.state1.params, c.batch["obs"], jax.random.key(4))
    if kind == "bc":  # deterministic: the key is unused
        np.testing.assert_array_equal(actions, other)
    else:  # samplers start from key-dependent noise
        assert not np.array_equal(actions, other)


@pytest.mark.parametrize("kind", KINDS)
def test_determinism(compiled, kind):
    """Same seed: identical params after 3 updates; other seed: different."""
    c = compiled[kind]

    def run(seed):
        state = _init(c.config, seed)
        for _ in range(3):
            state, _ = c.update(state, c.batch)
        return _leaves(state.params)

    first, again, other = run(0), run(0), run(1)
    for a, b in zip(first, again, strict=True):
        np.testing.assert_array_equal(a, b)
    assert any(not np.array_equal(a, b) for a, b in zip(first, other, strict=True))


def test_separate_camera_encoders(compiled):
    """Cameras have their own parameter subtrees: camera 1's image never reaches camera 0."""
    c = compiled["beso"]
    enc_params = c.state0.params["obs_encoder"]
    assert sorted(enc_params) == ["cam0", "cam1"]
    assert jax.tree.structure(enc_params["cam0"]) == jax.tree.structure(enc_params["cam1"])
    kernels = [
        (a, b)
        for (path, a), b in zip(
            jax.tree_util.tree_leaves_with_path(enc_params["cam0"]),
            jax.tree.leaves(enc_params["cam1"]),
            strict=True,
        )
        if "kernel" in jax.tree_util.keystr(path)  # biases and norm scales start equal
    ]
    assert kernels and all(not np.array_equal(a, b) for a, b in kernels)
    encoder = im.ObservationEncoder(c.config)
    apply = _jit(lambda p, obs: encoder.apply({"params": p}, obs)[0])
    obs = c.batch["obs"]
    feats = apply(enc_params, obs)
    assert feats.shape == (B, c.config.obs_horizon, 2, c.config.encoder.feature_dim)
    new_rgb = obs["rgb"].at[:, :, 1].set(255 - obs["rgb"][:, :, 1])
    feats2 = apply(enc_params, {"rgb": new_rgb})
    np.testing.assert_array_equal(feats2[:, :, 0], feats[:, :, 0])
    assert not np.allclose(feats2[:, :, 1], feats[:, :, 1])
    # Swapping the two subtrees swaps the two cameras' features.
    swapped = {"cam0": enc_params["cam1"], "cam1": enc_params["cam0"]}
    obs_swapped = {"rgb": obs["rgb"][:, :, ::-1]}
    np.testing.assert_allclose(apply(swapped, obs_swapped)[:, :, ::-1], feats, rtol=1e-5)


def test_resnet18_encoder_wires_up():
    """ResNet-18 (spatial soft-argmax, narrow stages) at 32x32: init + forward."""
    config = im.tiny_config(
        "beso",
        num_cams=1,
        encoder="resnet18",
        encoder_pool="spatial_softmax",
        image_size=32,
        resnet_widths=(16, 16, 32, 32),
        resnet_stem_pool=False,
    )
    obs = _random_obs(config, jax.random.key(1), 2)
    x = jnp.zeros((2, config.pred_horizon, config.action_dim))
    model = im.PolicyNet(config)
    init_fn = functools.partial(model.init_with_output, train=False)
    out, variables = _jit(init_fn)(jax.random.key(0), obs, x, jnp.zeros((2,)))
    assert out.shape == (2, config.pred_horizon, config.action_dim)
    assert np.all(np.isfinite(out))
    encoders = variables["params"]["obs_encoder"]
    assert sorted(encoders) == ["cam0", "proprio_proj"]
    cam0 = encoders["cam0"]
    assert {"stem_conv", "stage4_block2", "spatial_softmax", "out"} <= set(cam0)
    assert cam0["out"]["kernel"].shape == (
        2 * config.encoder.num_keypoints,
        config.encoder.feature_dim,
    )
    # Trunk by hand (bias-free convs, GroupNorm scale + bias = 2C): a block c -> c is
    # 2 * (9 c^2 + 2c); a strided or widening block adds a 1x1 shortcut c_in * c + 2c.
    # stem 7*7*3*16 + 32 = 2384; stage1 2 * 4672 = 9344; stage2 (4672 + 288) + 4672 = 9632;
    # stage3 (9*16*32 + 64 + 9*32*32 + 64 + 16*32 + 64) + 18560 = 33088;
    # stage4 (18560 + 32*32 + 64) + 18560 = 38208; total 92656.
    trunk = {k: v for k, v in cam0.items() if k.startswith(("stem", "stage"))}
    assert nets.count_params(trunk) == 92656


# ---------------------------------------------------------------------------
# Learning signal on a toy task: the chunk is tanh(W proprio_t) repeated over H.


def _toy_sample_batch_fn(config: im.PolicyConfig):
    w = jax.random.normal(jax.random.key(7), (config.proprio_dim, config.action_dim))

    def sample_batch_fn(key):
        key_rgb, key_proprio = jax.random.split(key)
        obs = _random_obs(config, key_rgb, B_LEARN)
        proprio = jax.random.uniform(
            key_proprio, (B_LEARN, config.obs_horizon, config.proprio_dim), minval=-1, maxval=1
        )
        obs["proprio"] = proprio
        target = jnp.tanh(proprio[:, -1] @ w)  # [B, Da]
        action = jnp.broadcast_to(
            target[:, None], (B_LEARN, config.pred_horizon, config.action_dim)
        )
        return {"obs": obs, "action": action}

    return sample_batch_fn


@pytest.mark.parametrize("kind", KINDS)
def test_learning_signal(kind):
    """Hybrid config: two jitted chunks of updates halve the act error to the true chunk."""
    config = im.tiny_config(kind, dropout=0.0)  # dropout is exercised by the contract tests
    sample_batch_fn = _toy_sample_batch_fn(config)
    eval_batch = sample_batch_fn(jax.random.key(123))
    act = _jit(functools.partial(im.act, config))

    def act_mse(params):
        actions = act(params, eval_batch["obs"], jax.random.key(5))
        assert actions.shape == eval_batch["action"].shape and np.all(np.isfinite(actions))
        return float(jnp.mean((actions - eval_batch["action"]) ** 2))

    state = _init(config, config.seed)
    mse_before = act_mse(state.params)
    chunk_fn = im.make_train_chunk(config, lambda _, key: sample_batch_fn(key), NUM_LEARN_UPDATES)
    train_chunk = _jit(chunk_fn, compiler_options=SCAN_COMPILE, donate_argnums=0)
    state, metrics_first = train_chunk(state, None)
    state, metrics_last = train_chunk(state, None)
    assert train_chunk._cache_size() == 1  # one compile for both chunks
    assert int(state.step) == 2 * NUM_LEARN_UPDATES
    for name, value in metrics_last.items():
        assert np.isfinite(value), name
    assert float(metrics_last["train/loss"]) < float(metrics_first["train/loss"])
    mse_after = act_mse(state.params)
    assert mse_after < 0.5 * mse_before, (mse_before, mse_after)
    if kind == "bc":  # and the training loss itself halves between the chunk means
        assert float(metrics_last["train/loss"]) < 0.5 * float(metrics_first["train/loss"])


# ---------------------------------------------------------------------------
# Errors caught up front.


@pytest.mark.parametrize(
    ("kind", "overrides", "message"),
    [
        ("beso", {"pred_horizon": 4}, "pred_horizon H=4 must be >= obs_horizon - 1"),
        ("dp_unet", {"pred_horizon": 10, "down_dims": (16, 32, 64)}, "divisible by 4"),
        ("bc", {"num_cams": 0, "proprio_dim": 0}, "observes nothing"),
        ("bc", {"embed_dim": 30, "num_heads": 4}, "num_heads=4 must divide embed_dim=30"),
        ("beso", {"encoder": "resnet18", "encoder_pool": "flatten"}, "encoder.pool"),
        ("beso", {"sampler": "heun"}, "sampler must be one of"),
        ("beso", {"sigma_min": 2.0}, "EDM settings"),
        ("beso", {"num_sampling_steps": 1}, "num_sampling_steps"),
        ("dp_unet", {"num_inference_steps": 101}, "num_inference_steps"),
        ("dp_unet", {"n_groups": 5}, "n_groups=5"),
        ("bc", {"warmup_steps": 2000, "total_steps": 1000}, "warmup_steps < total_steps"),
        ("bc", {"ema_decay": 1.0}, "ema_decay"),
        ("bc", {"encoder": "vit"}, "encoder.kind must be one of"),
    ],
)
def test_config_validation(kind, overrides, message):
    with pytest.raises(ValueError, match=message):
        im.tiny_config(kind, **overrides)


def test_config_validation_lists_every_problem_and_presets_pass():
    with pytest.raises(ValueError) as err:
        im.tiny_config("dp_unet", pred_horizon=3, n_groups=5, ema_decay=2.0)
    assert all(s in str(err.value) for s in ("pred_horizon", "n_groups", "ema_decay"))
    for kind in KINDS:
        assert im.default_config(kind).kind == kind
    # The unused field of another kind is not checked (UNet sizes for the transformer).
    im.tiny_config("beso", pred_horizon=9, action_horizon=4)
    with pytest.raises(TypeError):
        im.tiny_config("bc", pred_horizont=8)
    with pytest.raises(ValueError, match="kind must be one of"):
        im.PolicyConfig(kind="gail").validate()


def test_shape_errors_name_expected_and_got(compiled):
    c = compiled["beso"]
    key = jax.random.key(0)
    loss = functools.partial(im.loss_fn, c.config)
    bad_rgb = dict(c.batch, obs={"rgb": c.batch["obs"]["rgb"][:, :, :1]})
    with pytest.raises(ValueError, match=r"obs\['rgb'\] must be \[B, 2, 2, 16, 16, 3\]; got"):
        jax.eval_shape(loss, c.state0.params, bad_rgb, key)
    bad_action = dict(c.batch, action=c.batch["action"][:, :5])
    with pytest.raises(ValueError, match=r"batch\['action'\] must be \[4, 8, 2\]; got \(4, 5, 2\)"):
        jax.eval_shape(loss, c.state0.params, bad_action, key)
    hybrid = im.tiny_config("beso")
    with pytest.raises(ValueError, match="obs needs 'proprio'"):
        jax.eval_shape(functools.partial(im.act, hybrid), c.state0.params, c.batch["obs"], key)
