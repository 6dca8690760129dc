"""Tests for the disentangled imitation policies (DisDP, DisBC) and camera dropout.

DisDP Sec. 3.3 (Eq. 5, 10-14) and 4.1 (BESO-ACT-dropout). Shapes are tiny
(16x16 images, 2 cameras, To=2, H=8); one jitted init / update / act per
policy, shared through a module-scoped fixture. Equivalences with the plain
policies are checked on jaxprs (identical programs, so identical bits for
every input) and, numerically, inside one jitted program.
"""

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjxrobust import perturb
from mjxrobust.agents import imitation as im
from mjxrobust.agents.imitation import learner as learner_lib
from mjxrobust.diffusion import ddpm, edm
from mjxrobust.representation import contrastive

B = 8
# One conv layer per camera encoder: compile time dominates these tests.
SMALL = {"cnn_filters": (8,), "cnn_strides": (2,)}
FAST_COMPILE = {"xla_backend_optimization_level": 0}
LAMBDA_DISENT, LAMBDA_ORTHO = 0.7, 0.3  # not 1, so the weighting of Eq. 14 is tested


def _jit(fn, **kwargs):
    return jax.jit(fn, compiler_options=FAST_COMPILE, **kwargs)


def _random_batch(config: im.PolicyConfig, key: jax.Array, batch: int = B) -> dict:
    key_rgb, key_proprio, key_action = jax.random.split(key, 3)
    t, c, s = config.obs_horizon, config.num_cams, config.image_size
    rgb = jax.random.randint(key_rgb, (batch, t, c, s, s, 3), 0, 256, jnp.int32)
    obs = {"rgb": rgb.astype(jnp.uint8)}
    if config.proprio_dim:
        obs["proprio"] = jax.random.normal(key_proprio, (batch, t, config.proprio_dim))
    shape = (batch, config.pred_horizon, config.action_dim)
    action = jax.random.uniform(key_action, shape, minval=-1.0, maxval=1.0)
    return {"obs": obs, "action": action}


def _random_params(config: im.PolicyConfig, seed: int):
    """Params of the right tree and shapes without compiling ``init``: N(0, 0.1^2) leaves
    (drawn by numpy: one jax.random call per leaf shape would compile each)."""
    shapes = jax.eval_shape(functools.partial(im.init, config), jax.random.key(0)).params
    rng = np.random.default_rng(seed)
    return jax.tree.map(lambda x: jnp.asarray(0.1 * rng.standard_normal(x.shape), x.dtype), shapes)


def _zero_cameras(obs: dict, mask: jax.Array) -> dict:
    """The eval path: ``perturb.apply_reliability`` per sample and step (M in {0, 1})."""
    apply = jax.vmap(jax.vmap(perturb.apply_reliability, (0, 0, None)), (0, 0, None))
    return dict(obs, rgb=apply(obs["rgb"], mask, jax.random.key(0)))


@dataclasses.dataclass
class Compiled:
    config: im.PolicyConfig
    update: callable
    act: callable
    encode: callable
    batch: dict
    state0: im.TrainState
    state1: im.TrainState
    metrics1: dict


@pytest.fixture(scope="module")
def compiled() -> dict[str, Compiled]:
    """DisBC (image-only, no dropout of any kind) and DisDP (hybrid, camera dropout 0.3 and
    transformer dropout 0.1)."""
    out = {}
    for kind, cam_dropout, dropout, proprio_dim in (("bc", 0.0, 0.0, 0), ("beso", 0.3, 0.1, 3)):
        config = im.tiny_config(
            kind,
            representation="disentangled",
            camera_dropout=cam_dropout,
            dropout=dropout,
            proprio_dim=proprio_dim,
            lambda_disent=LAMBDA_DISENT,
            lambda_ortho=LAMBDA_ORTHO,
            warmup_steps=0,
            **SMALL,
        )
        update = _jit(functools.partial(im.update, config))
        act = _jit(functools.partial(im.act, config))
        model = im.PolicyNet(config)
        encode = _jit(
            lambda params, obs, mask, model=model: model.apply(
                {"params": params}, obs, mask, method=im.PolicyNet.encode_with_embeddings
            )
        )
        batch = _random_batch(config, jax.random.key(100))
        state0 = _jit(im.init, static_argnums=0)(config, jax.random.key(config.seed))
        state1, metrics1 = update(state0, batch)
        out[kind] = Compiled(config, update, act, encode, batch, state0, state1, metrics1)
    return out


def _ones_mask(config: im.PolicyConfig) -> jax.Array:
    return jnp.ones((B, config.obs_horizon, config.num_cams))


# ---------------------------------------------------------------------------
# Contract: shapes, parameter layout, finiteness.


def test_token_layout_and_config_properties():
    config = im.tiny_config("beso", representation="disentangled")
    # Per step: v0, u0, v1, u1, proprio -> To * (2C + 1) = 2 * 5 tokens of width D = 16.
    assert config.num_obs_tokens == 10 and config.token_dim == 16
    assert im.tiny_config("beso").num_obs_tokens == 6  # plain: To * (C + 1)
    v = jnp.arange(2 * 2 * 2 * 3).reshape(2, 2, 2, 3).astype(jnp.float32)
    tokens = im.disentangled_tokens(v, -v)
    assert tokens.shape == (2, 2, 4, 3)
    np.testing.assert_array_equal(tokens[:, :, 0::2], v)
    np.testing.assert_array_equal(tokens[:, :, 1::2], -v)


@pytest.mark.parametrize("kind", ["bc", "beso"])
def test_encode_shapes_and_heads(compiled, kind):
    c = compiled[kind]
    cfg, params = c.config, c.state1.params
    assert {"shared_head", "private_head0", "private_head1"} == set(params["disentangle"])
    if cfg.proprio_dim:  # the proprio token has the width of v and u
        assert params["obs_encoder"]["proprio_proj"]["kernel"].shape == (
            3,
            cfg.representation.disent_dim,
        )
    tokens, (v, u) = c.encode(params, c.batch["obs"], _ones_mask(cfg))
    d = cfg.representation.disent_dim
    assert tokens.shape == (B, cfg.num_obs_tokens, d)
    assert v.shape == u.shape == (B, cfg.obs_horizon, cfg.num_cams, d)
    for x in (tokens, v, u):
        assert np.all(np.isfinite(x))
    # Step-major tokens: step 0 is v0, u0, v1, u1 (then proprio, if any).
    np.testing.assert_array_equal(tokens[:, 0], v[:, 0, 0])
    np.testing.assert_array_equal(tokens[:, 1], u[:, 0, 0])
    np.testing.assert_array_equal(tokens[:, 3], u[:, 0, 1])


@pytest.mark.parametrize("kind", ["bc", "beso"])
def test_update_contract(compiled, kind):
    c = compiled[kind]
    names = {"loss", "loss_policy", "loss_shared", "loss_private", "loss_disent", "loss_ortho"}
    names |= {"grad_norm", "lr", "grad_norm_embed_policy", "grad_norm_embed_disent"}
    names |= {"camera_dropped"} if kind == "beso" else set()
    assert set(c.metrics1) == {f"train/{n}" for n in names}
    for name, value in c.metrics1.items():
        assert value.shape == () and np.isfinite(value), name
    assert int(c.state1.step) == 1
    moved = jax.tree.map(lambda a, b: not np.array_equal(a, b), c.state0.params, c.state1.params)
    for head in ("shared_head", "private_head0", "private_head1"):
        assert all(jax.tree.leaves(moved["disentangle"][head])), head


@pytest.mark.parametrize("kind", ["bc", "beso"])
def test_act_shapes(compiled, kind):
    c = compiled[kind]
    actions = c.act(c.state1.params, c.batch["obs"], jax.random.key(3), _ones_mask(c.config))
    assert actions.shape == (B, c.config.pred_horizon, c.config.action_dim)
    assert np.all(np.isfinite(actions)) and np.all(np.abs(actions) <= 1.0)


# ---------------------------------------------------------------------------
# Eq. 14 by hand from the contrastive functions.


@pytest.mark.parametrize("kind", ["bc", "beso"])
def test_total_loss_is_eq14_from_the_contrastive_functions(compiled, kind):
    c = compiled[kind]
    cfg, params, obs = c.config, c.state0.params, c.batch["obs"]
    # update's loss key is split(state.key)[0]; camera dropout takes a camera key off it first.
    key = jax.random.split(c.state0.key)[0]
    mask = _ones_mask(cfg)
    if cfg.representation.camera_dropout > 0:
        key, key_cameras = jax.random.split(key)
        mask = im.sample_camera_mask(cfg, key_cameras, B)
        assert 0 < float(jnp.mean(mask)) < 1  # this batch does drop cameras
    _, (v, u) = c.encode(params, obs, mask)
    m, tau, steps = (
        np.asarray(mask),
        cfg.representation.contrastive_temperature,
        range(cfg.obs_horizon),
    )
    # Eq. 10, 11, 13 per observation step, then the mean over the To steps.
    shared = np.mean(
        [contrastive.shared_contrastive_loss(v[:, t], m[:, t], temperature=tau) for t in steps]
    )
    private = np.mean(
        [contrastive.private_contrastive_loss(u[:, t], m[:, t], temperature=tau) for t in steps]
    )
    ortho = np.mean([contrastive.orthogonality_loss(v[:, t], u[:, t], m[:, t]) for t in steps])
    got = {k.removeprefix("train/"): float(x) for k, x in c.metrics1.items()}
    np.testing.assert_allclose(got["loss_shared"], shared, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(got["loss_private"], private, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(got["loss_ortho"], ortho, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(got["loss_disent"], shared + private, rtol=1e-5, atol=1e-6)
    if cfg.representation.camera_dropout > 0:
        np.testing.assert_allclose(got["camera_dropped"], 1.0 - m.mean(), rtol=1e-6)
    policy = got["loss_policy"]
    total = policy + LAMBDA_DISENT * (shared + private) + LAMBDA_ORTHO * ortho
    np.testing.assert_allclose(got["loss"], total, rtol=1e-5)


def _loss_key_and_mask(c: Compiled) -> tuple[jax.Array, jax.Array]:
    """update's loss key after the camera key, and the camera mask it drew."""
    key = jax.random.split(c.state0.key)[0]
    if c.config.representation.camera_dropout == 0:
        return key, _ones_mask(c.config)
    key, key_cameras = jax.random.split(key)
    return key, im.sample_camera_mask(c.config, key_cameras, B)


@pytest.mark.parametrize("kind", ["bc", "beso"])
def test_embedding_gradient_of_the_disentanglement_terms(compiled, kind):
    """``train/grad_norm_embed_disent`` is the norm of d(lambda_d (L_shared + L_private) +
    lambda_o L_ortho) / d(v, u) at the embeddings the update's step saw."""
    c = compiled[kind]
    _, mask = _loss_key_and_mask(c)
    _, (v, u) = c.encode(c.state0.params, c.batch["obs"], mask)

    def weighted(v, u):
        terms = im.disentanglement_losses(c.config, v, u, mask)
        disent = terms["shared"] + terms["private"]
        return LAMBDA_DISENT * disent + LAMBDA_ORTHO * terms["ortho"]

    dv, du = jax.grad(weighted, argnums=(0, 1))(v, u)
    want = np.sqrt(np.sum(np.square(dv)) + np.sum(np.square(du)))
    got = float(c.metrics1["train/grad_norm_embed_disent"])
    np.testing.assert_allclose(got, want, rtol=1e-4)
    assert want > 0


def test_embedding_gradient_of_the_policy_loss_by_hand(compiled):
    """DisBC: ``train/grad_norm_embed_policy`` is the norm of the BC loss's gradient on the
    observation tokens that hold v and u (token ``2c`` and ``2c + 1`` of each step;
    DisBC here has no proprio), from the decoder alone."""
    c = compiled["bc"]
    cfg, params = c.config, c.state0.params
    assert cfg.proprio_dim == 0 and cfg.num_tasks == 0 and cfg.head.dropout == 0
    key, mask = _loss_key_and_mask(c)
    cond, _ = c.encode(params, c.batch["obs"], mask)
    model = im.PolicyNet(cfg)

    def bc_loss(cond):
        pred = model.apply({"params": params}, cond, None, None, True, method=im.PolicyNet.decode)
        return jnp.mean((pred - c.batch["action"]) ** 2)

    g = np.asarray(jax.grad(bc_loss)(cond))
    assert g.shape == (B, cfg.obs_horizon * 2 * cfg.num_cams, cfg.representation.disent_dim)
    want = np.sqrt(np.sum(np.square(g)))  # every token is a v or a u
    np.testing.assert_allclose(float(c.metrics1["train/grad_norm_embed_policy"]), want, rtol=1e-4)
    # The split as embedding_gradients lays it out: step t, camera k, v then u.
    split = im.embedding_gradients(cfg, {"cond": jnp.asarray(g), "shared": None, "private": None})
    for t in range(cfg.obs_horizon):
        for k in range(cfg.num_cams):
            token = t * 2 * cfg.num_cams + 2 * k
            np.testing.assert_array_equal(split["policy"][0][:, t, k], g[:, token])
            np.testing.assert_array_equal(split["policy"][1][:, t, k], g[:, token + 1])


def test_embedding_gradients_skip_the_task_and_proprio_tokens():
    """One task token first, then per step v0, u0, v1, u1, proprio."""
    cfg = im.tiny_config("beso", representation="disentangled", num_tasks=3, proprio_dim=3)
    t, c, d = cfg.obs_horizon, cfg.num_cams, cfg.representation.disent_dim
    assert cfg.num_obs_tokens == 1 + t * (2 * c + 1)
    tokens = np.arange(cfg.num_obs_tokens, dtype=np.float32)
    g = jnp.broadcast_to(tokens[None, :, None], (2, cfg.num_obs_tokens, d))
    probes = {"cond": g, "shared": None, "private": None}
    dv, du = im.embedding_gradients(cfg, probes)["policy"]
    assert dv.shape == du.shape == (2, t, c, d)
    for step in range(t):
        first = 1 + step * (2 * c + 1)
        np.testing.assert_array_equal(dv[0, step, :, 0], [first, first + 2])
        np.testing.assert_array_equal(du[0, step, :, 0], [first + 1, first + 3])


def test_gradient_probes_leave_the_loss_and_parameter_gradients_alone(compiled):
    c = compiled["beso"]
    key = jax.random.split(c.state0.key)[0]
    probes = im.gradient_probes(c.config, B)

    def both(params):
        grad = jax.grad(im.loss_fn, argnums=1, has_aux=True)
        plain = grad(c.config, params, c.batch, key)
        probed = grad(c.config, params, c.batch, key, probes)
        return plain, probed

    (g0, m0), (g1, m1) = _jit(both)(c.state0.params)
    np.testing.assert_array_equal(np.asarray(m0["loss"]), np.asarray(m1["loss"]))
    for a, b in zip(jax.tree.leaves(g0), jax.tree.leaves(g1), strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-7)
    with pytest.raises(ValueError, match="disentangled config only"):
        plain = im.tiny_config("beso")
        im.loss_fn(plain, None, _random_batch(plain, jax.random.key(0), 2), key, probes)


@pytest.mark.parametrize("kind", ["bc", "beso"])
def test_updates_decrease_the_disentanglement_loss(compiled, kind):
    """20 updates on the fixed batch: the mean L_disent of the last 5 < 0.7 x the first."""
    c = compiled[kind]
    state, history = c.state0, []
    for _ in range(20):
        state, metrics = c.update(state, c.batch)
        history.append(float(metrics["train/loss_disent"]))
    assert np.all(np.isfinite(history))
    assert np.mean(history[-5:]) < 0.7 * history[0], history


# ---------------------------------------------------------------------------
# Camera dropout (BESO-ACT-dropout) and camera masks.


@pytest.mark.parametrize(("num_cams", "p"), [(2, 0.1), (3, 0.3), (2, 0.0)])
def test_camera_dropout_rate_and_never_all(num_cams, p):
    """Expected dropped fraction p - p^C / C (all-dropped samples keep one camera)."""
    config = im.tiny_config("beso", num_cams=num_cams, camera_dropout=p)
    n = 20_000
    mask = np.asarray(im.sample_camera_mask(config, jax.random.key(7), n))
    assert mask.shape == (n, config.obs_horizon, num_cams)
    assert set(np.unique(mask)) <= {0.0, 1.0}
    np.testing.assert_array_equal(mask[:, 0], mask[:, 1])  # one draw per sample, held over To
    assert np.all(mask.sum(-1) >= 1)  # never every camera
    expected = p - p**num_cams / num_cams
    sigma = np.sqrt(max(p * (1 - p), 1e-12) / (n * num_cams))
    dropped = 1.0 - mask[:, 0].mean(axis=0)  # per camera
    assert abs(dropped.mean() - expected) < 5 * sigma, (dropped, expected)
    assert np.all(np.abs(dropped - expected) < 5 * sigma * np.sqrt(num_cams))
    if p == 0.0:
        assert np.all(mask == 1.0)


def _reference_loss_fn(config, params, batch, key):
    """``learner.loss_fn`` as it was before the disentangled policies (commit a94a48b)."""
    key_dropout, key_noise = jax.random.split(key)
    rngs = {"dropout": key_dropout}
    model, actions = im.PolicyNet(config), batch["action"].astype(jnp.float32)
    if config.kind == "bc":
        pred = model.apply({"params": params}, batch["obs"], None, None, True, rngs=rngs)
        loss = jnp.mean((pred - actions) ** 2)
        return loss, {"loss": loss}
    cond = model.apply({"params": params}, batch["obs"], method=im.PolicyNet.encode)
    if config.kind == "beso":
        denoise_fn = learner_lib._denoiser(config, params, cond, True, rngs)
        loss = edm.score_matching_loss(denoise_fn, key_noise, actions, im.edm_config(config))
    else:
        eps_fn = learner_lib._eps_predictor(config, params, cond)
        loss = ddpm.epsilon_loss(eps_fn, key_noise, actions, im.ddpm_schedule(config))
    return loss, {"loss": loss}


@pytest.mark.parametrize("kind", ["bc", "beso", "dp_unet"])
def test_defaults_are_the_plain_program(kind):
    """At the new fields' defaults (and camera_dropout=0 given explicitly) loss_fn traces to
    the very jaxpr of the previous loss_fn: the same program, so the same bits on any key."""
    config = im.tiny_config(kind, camera_dropout=0.0)
    assert config == im.tiny_config(kind)  # and 0.0 is the default
    key, batch = jax.random.key(5), _random_batch(config, jax.random.key(1), 2)
    params = jax.eval_shape(functools.partial(im.init, config), key).params
    new = jax.make_jaxpr(functools.partial(im.loss_fn, config))(params, batch, key)
    old = jax.make_jaxpr(functools.partial(_reference_loss_fn, config))(params, batch, key)
    assert str(new) == str(old)


def test_defaults_reproduce_the_plain_loss_bit_for_bit():
    """Numbers on a fixed key (transformer dropout off here only because threefry-heavy
    programs compile slowly; the jaxpr test above covers dropout)."""
    config = im.tiny_config("beso", dropout=0.0, **SMALL)
    params = _random_params(config, 2)
    batch, key = _random_batch(config, jax.random.key(3)), jax.random.key(4)

    def both(params, batch, key):
        return im.loss_fn(config, params, batch, key), _reference_loss_fn(
            config, params, batch, key
        )

    (new, new_metrics), (old, _) = _jit(both)(params, batch, key)
    assert set(new_metrics) == {"loss"} and np.isfinite(new)
    np.testing.assert_array_equal(np.asarray(new), np.asarray(old))


def test_camera_dropout_is_zeroed_images_on_the_plain_loss():
    """BESO-ACT-dropout: the loss at rate p is the plain loss on images zeroed by the
    sampled mask (as ``perturb`` zeroes a dropped camera), on the key after the camera key."""
    plain = im.tiny_config("beso", dropout=0.0, **SMALL)
    dropout = plain.replace(camera_dropout=0.5).validate()
    params = _random_params(plain, 2)
    batch, key = _random_batch(plain, jax.random.key(3)), jax.random.key(9)

    def both(params, batch, key):
        loss, metrics = im.loss_fn(dropout, params, batch, key)
        key_rest, key_cameras = jax.random.split(key)
        mask = im.sample_camera_mask(dropout, key_cameras, B)
        zeroed = dict(batch, obs=_zero_cameras(batch["obs"], mask))
        return loss, metrics, mask, im.loss_fn(plain, params, zeroed, key_rest)[0]

    loss, metrics, mask, reference = _jit(both)(params, batch, key)
    assert set(metrics) == {"loss", "camera_dropped"}
    assert 0 < float(jnp.mean(mask)) < 1
    np.testing.assert_allclose(loss, reference, rtol=1e-6)


@pytest.mark.parametrize("kind", ["bc", "beso"])
def test_act_camera_mask_equals_zeroed_pixels(compiled, kind):
    """``act(obs, mask)`` = ``act(perturbed obs)``: the robustness eval may pass either."""
    c = compiled[kind]
    obs, key, params = c.batch["obs"], jax.random.key(11), c.state1.params
    mask = _ones_mask(c.config).at[:4, :, 1].set(0.0)
    mask = mask.at[4:6, :, 0].set(0.0)
    masked = c.act(params, obs, key, mask)
    perturbed = c.act(params, _zero_cameras(obs, mask), key, jnp.ones_like(mask))
    np.testing.assert_array_equal(np.asarray(masked), np.asarray(perturbed))
    full = c.act(params, obs, key, jnp.ones_like(mask))
    np.testing.assert_array_equal(np.asarray(masked)[6:], np.asarray(full)[6:])
    assert not np.allclose(np.asarray(masked)[:6], np.asarray(full)[:6])


def test_camera_mask_shapes():
    config = im.tiny_config("beso")
    per_episode = jnp.asarray([[1.0, 0.0], [0.0, 1.0], [1.0, 1.0]])
    mask = im.check_camera_mask(config, per_episode, 3)
    assert mask.shape == (3, 2, 2)
    np.testing.assert_array_equal(mask[:, 0], per_episode)
    np.testing.assert_array_equal(mask[:, 1], per_episode)
    with pytest.raises(ValueError, match=r"camera_mask must be \[B, To, C\] = \[3, 2, 2\]"):
        im.check_camera_mask(config, jnp.ones((3, 2, 3)), 3)
    rgb = jnp.full((3, 2, 2, 4, 4, 3), 7, jnp.uint8)
    out = np.asarray(im.mask_cameras(rgb, mask))
    assert out.dtype == np.uint8
    assert np.all(out[0, :, 1] == 0) and np.all(out[0, :, 0] == 7) and np.all(out[2] == 7)


# ---------------------------------------------------------------------------
# Config errors.


@pytest.mark.parametrize(
    ("kind", "overrides", "message"),
    [
        ("dp_unet", {"representation": "disentangled"}, "needs kind 'bc' \\(DisBC\\) or 'beso'"),
        ("beso", {"representation": "disentangled", "num_cams": 1}, "needs num_cams >= 2"),
        ("beso", {"representation": "disentangled", "disent_dim": 0}, "disent_dim must be >= 1"),
        ("beso", {"representation": "shared"}, "representation.kind must be one of"),
        ("bc", {"lambda_disent": -1.0}, "lambda_disent must be finite and >= 0"),
        ("bc", {"lambda_ortho": float("nan")}, "lambda_ortho must be finite and >= 0"),
        ("bc", {"contrastive_temperature": 0.0}, "contrastive_temperature must be"),
        ("beso", {"camera_dropout": 1.0}, "camera_dropout must be in \\[0, 1\\)"),
        ("beso", {"camera_dropout": 0.1, "num_cams": 1}, "camera_dropout=0.1 needs num_cams >= 2"),
    ],
)
def test_config_validation(kind, overrides, message):
    with pytest.raises(ValueError, match=message):
        im.tiny_config(kind, **overrides)


def test_config_validation_lists_every_problem():
    with pytest.raises(ValueError) as err:
        im.tiny_config(
            "dp_unet", representation="disentangled", lambda_ortho=-1.0, camera_dropout=2.0
        )
    assert all(s in str(err.value) for s in ("representation", "lambda_ortho", "camera_dropout"))
    im.tiny_config("beso", representation="disentangled", camera_dropout=0.1)  # DisDP + dropout


def test_image_shift_is_the_plain_loss_on_shifted_images():
    """Training-time random shift: the loss at ``image_shift=s`` is the plain loss on the
    batch shifted by ``augment.random_shift`` (one draw per sample) with the first key."""
    from mjxrobust.representation import augment

    plain = im.tiny_config("beso", dropout=0.0, **SMALL)
    shifted = plain.replace(image_shift=2).validate()
    params = _random_params(plain, 2)
    batch, key = _random_batch(plain, jax.random.key(3)), jax.random.key(9)

    def both(params, batch, key):
        loss, metrics = im.loss_fn(shifted, params, batch, key)
        key_rest, key_shift = jax.random.split(key)
        rgb = augment.random_shift(key_shift, batch["obs"]["rgb"], 2, num_batch_dims=1)
        moved = dict(batch, obs=dict(batch["obs"], rgb=rgb))
        return loss, metrics, rgb, im.loss_fn(plain, params, moved, key_rest)[0]

    loss, metrics, rgb, reference = _jit(both)(params, batch, key)
    assert set(metrics) == {"loss"}
    assert not np.array_equal(np.asarray(rgb), np.asarray(batch["obs"]["rgb"]))
    np.testing.assert_allclose(loss, reference, rtol=1e-6)


@pytest.mark.parametrize(
    "overrides, message",
    [({"image_shift": -1}, "image_shift"), ({"image_shift": 8}, "image_shift")],
)
def test_image_shift_bounds(overrides, message):
    with pytest.raises(ValueError, match=message):
        im.tiny_config("beso", **overrides)


def test_compute_dtype_bounds():
    with pytest.raises(ValueError, match="resnet18 encoder only"):
        im.tiny_config("beso", compute_dtype="bfloat16")  # tiny configs use the cnn
    with pytest.raises(ValueError, match="compute_dtype"):
        im.tiny_config("beso", encoder="resnet18", compute_dtype="float16")
    ok = im.tiny_config("beso", encoder="resnet18", resnet_widths=(16, 16, 16, 16))
    assert ok.replace(compute_dtype="bfloat16").validate().encoder.compute_dtype == "bfloat16"
