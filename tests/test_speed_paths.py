"""The faster training paths: compute dtypes by name, bfloat16 trunks that train like
float32 ones, the automatic frame cache, and the profile's attribution of device time."""

import dataclasses

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from eval import bench_profile
from lab import imitation
from lab.configs.imitation import PRESETS
from lab.configs.rl import PRESETS as PRESETS_RL
from mjxrobust import precision
from mjxrobust.agents.imitation import config as im
from mjxrobust.agents.imitation import learner
from mjxrobust.agents.rl.config import SACConfig
from mjxrobust.nets.cnn import ConvEncoder


def test_auto_compute_dtype_is_bfloat16_on_accelerators_only():
    assert precision.compute_dtype("auto", "cpu") == jnp.float32
    assert precision.compute_dtype("auto", "gpu") == jnp.bfloat16
    assert precision.compute_dtype("auto", "tpu") == jnp.bfloat16
    assert precision.compute_dtype("float32", "gpu") == jnp.float32
    assert precision.compute_dtype("bfloat16", "cpu") == jnp.bfloat16
    with pytest.raises(ValueError, match="compute dtype must be one of"):
        precision.compute_dtype("float16")
    with pytest.raises(ValueError, match="compute_dtype"):
        SACConfig().replace(compute_dtype="half").validate()
    # The default is "auto" for every encoder: "bfloat16" stays ResNet-only.
    assert im.tiny_config("beso").validate().encoder.compute_dtype == "auto"


def _train_losses(compute_dtype: str, steps: int = 6) -> np.ndarray:
    """Losses of a tiny ResNet BESO-ACT policy over ``steps`` updates on one fixed batch."""
    config = im.tiny_config(
        "beso",
        encoder="resnet18",
        resnet_widths=(16, 16, 16, 16),
        resnet_stem_pool=False,
        num_cams=2,
        image_size=32,  # a 2 x 2 map at the trunk's end: at 16 px its 1 x 1 map would
        proprio_dim=2,  # leave the keypoints constant, whatever the images
        action_dim=2,
        compute_dtype=compute_dtype,
    ).validate()
    key = jax.random.key(3)
    k_img, k_prop, k_act = jax.random.split(key, 3)
    b = 8
    batch = {
        "obs": {
            "rgb": jax.random.randint(k_img, (b, config.obs_horizon, 2, 32, 32, 3), 0, 256).astype(
                jnp.uint8
            ),
            "proprio": jax.random.uniform(k_prop, (b, config.obs_horizon, 2), minval=-1.0),
        },
        "action": jax.random.uniform(k_act, (b, config.pred_horizon, 2), minval=-1.0),
    }
    state = learner.init(config, jax.random.key(0))
    chunk = jax.jit(learner.make_train_chunk(config, lambda data, k: data, steps))
    losses = []
    for _ in range(2):
        state, metrics = chunk(state, batch)
        losses.append(float(metrics["train/loss"]))
    return np.asarray(losses)


@pytest.mark.slow
def test_bfloat16_trunks_track_float32_losses():
    """Mixed precision changes rounding, not the optimisation: over two chunks of six
    updates from the same initial parameters, noise and batches, the mean losses of
    bfloat16 and float32 ResNet trunks agree to 5% (bf16 keeps 8 bits of mantissa, so
    activations differ by about 0.4% per op; the losses here are about 0.5-1)."""
    f32, bf16 = _train_losses("float32"), _train_losses("bfloat16")
    assert np.all(np.isfinite(bf16))
    np.testing.assert_allclose(bf16, f32, rtol=0.05)
    assert not np.array_equal(bf16, f32)  # the bf16 path really ran in bf16


@pytest.mark.parametrize("kind", ["beso", "dp_unet"])
def test_head_dtype_reaches_the_action_head(kind):
    """``head_dtype="bfloat16"`` puts the head's matrix products in bfloat16 (traced,
    not compiled: cheap) and leaves every parameter float32; float32 has none."""
    from mjxrobust.agents.imitation import networks

    def dot_dtypes(head_dtype):
        config = im.tiny_config(kind, head_dtype=head_dtype, encoder="cnn").validate()
        net = networks.PolicyNet(config)
        inputs = networks.dummy_inputs(config, 2)
        params = jax.eval_shape(lambda k: net.init(k, *inputs, False), jax.random.key(0))
        leaves = jax.tree.leaves(params)
        assert {p.dtype for p in leaves} == {jnp.dtype(jnp.float32)}
        jaxpr = jax.make_jaxpr(lambda p: net.apply(p, *inputs, False))(params)
        return {str(e.outvars[0].aval.dtype) for e in jaxpr.jaxpr.eqns
                if e.primitive.name in ("dot_general", "conv_general_dilated")}  # fmt: skip

    assert "bfloat16" not in dot_dtypes("float32")
    assert "bfloat16" in dot_dtypes("bfloat16")


def test_head_dtype_is_checked_and_float32_by_default():
    assert im.tiny_config("beso").validate().head.dtype == "float32"
    with pytest.raises(ValueError, match="head.dtype must be"):
        im.tiny_config("beso", head_dtype="half").validate()


def test_conv_encoder_in_bfloat16_keeps_float32_params_and_output():
    enc = ConvEncoder(filters=(8, 16), strides=(2, 1), dtype=jnp.bfloat16)
    x = jax.random.randint(jax.random.key(0), (2, 16, 16, 3), 0, 256).astype(jnp.uint8)
    params = enc.init(jax.random.key(1), x)
    assert all(p.dtype == jnp.float32 for p in jax.tree.leaves(params))
    out = enc.apply(params, x)
    ref = ConvEncoder(filters=(8, 16), strides=(2, 1)).apply(params, x)
    assert out.dtype == jnp.float32 and out.shape == ref.shape
    # Same parameters: bf16 activations move the keypoints by a fraction of a pixel.
    np.testing.assert_allclose(out, ref, atol=0.05)


def test_frame_cache_is_chosen_by_the_device_when_not_set(capsys):
    cfg, _ = imitation.resolve(PRESETS["smoke"]())
    parts = [{"qpos": np.zeros((10, 30, 5), np.float32)}]
    need = imitation.frame_cache_bytes(cfg, parts)  # 300 states x 2 cams x 16 x 16 x 3
    assert need == 300 * 2 * 16 * 16 * 3 and cfg.data.frame_cache is None
    assert not imitation.use_frame_cache(cfg, parts, None)  # a CPU: off, silently
    assert imitation.use_frame_cache(cfg, parts, 2 * need)  # half the memory: on
    assert "frame cache on (automatic)" in capsys.readouterr().out
    assert not imitation.use_frame_cache(cfg, parts, 2 * need - 1)
    assert "--data.frame-cache True to force it" in capsys.readouterr().out
    forced = dataclasses.replace(cfg, data=dataclasses.replace(cfg.data, frame_cache=True))
    assert imitation.use_frame_cache(forced, parts, None)
    off = dataclasses.replace(cfg, data=dataclasses.replace(cfg.data, frame_cache=False))
    assert not imitation.use_frame_cache(off, parts, 10 * need)


class TinyNet(nn.Module):
    @nn.compact
    def __call__(self, x):
        x = nn.Conv(4, (3, 3), name="conv_a")(x)
        x = nn.LayerNorm(name="norm_b")(x)
        return nn.Dense(2, name="head")(x.reshape(x.shape[0], -1))


def test_profile_attributes_instructions_to_scopes_modules_and_passes():
    """The compiled text of a small network's update maps instructions to op names, and
    those to the right stage, module, primitive and pass."""
    net = TinyNet()
    x = jnp.ones((2, 6, 6, 3))
    params = net.init(jax.random.key(0), x)

    def update(p, x):
        with jax.named_scope("sample_batch"):
            x = x * 2.0
        g = jax.grad(lambda q: jnp.sum(net.apply(q, x) ** 2))(p)
        with jax.named_scope("optimizer"):
            return jax.tree.map(lambda a, b: a - 0.1 * b, p, g)

    text = jax.jit(update).lower(params, x).compile().as_text()
    names = bench_profile.parse_op_names(text)
    dotted = [k for k in names if "." in k]
    assert dotted and all(names[k.replace(".", "_")] == names[k] for k in dotted)
    classes = [bench_profile.classify(n) for n in names.values()]
    seen = {(c["stage"], c["prim"], c["pass"]) for c in classes}
    assert ("model", "conv", "forward") in seen and ("model", "conv", "backward") in seen
    assert any(c["stage"] == "optimizer" for c in classes)
    # Hand-written op names: the scope, the module path and the pass.
    c = bench_profile.classify(
        "jit(train_chunk)/while/body/transpose(jvp(PolicyNet))/ObservationEncoder_0/cam1/"
        "stage1_block1/norm1/reduce_sum"
    )
    assert c == {"stage": "model", "scope": "PolicyNet/ObservationEncoder_0/cam*",
                 "prim": "norm", "pass": "backward"}  # fmt: skip
    c = bench_profile.classify("jit(train_chunk)/while/body/sample_batch/render/vmap()/min")
    assert (c["stage"], c["pass"]) == ("render", "forward")
    assert bench_profile.classify("jit(f)/add")["stage"] == "other"


def test_profile_breakdown_sums_merges_and_charges_kernels():
    """Hand-made kernels: two overlapping on two streams, one after a gap."""
    ms = 1_000_000
    events = [
        {"name": "conv_kernel", "start_ns": 0, "duration_ns": 4 * ms, "hlo_op": "c1", "hlo_module": "m"},
        {"name": "adam_fusion", "start_ns": 2 * ms, "duration_ns": 4 * ms, "hlo_op": "o1", "hlo_module": "m"},
        {"name": "mystery", "start_ns": 8 * ms, "duration_ns": 2 * ms, "hlo_op": "x9", "hlo_module": "m"},
        # Replayed from a command buffer: charged through its kernel's (fusion's) name.
        {"name": "loop_fusion_3", "start_ns": 10 * ms, "duration_ns": 2 * ms, "hlo_op": "command_buffer_1", "hlo_module": "m"},
    ]  # fmt: skip
    names = {
        "c1": "jit(f)/jvp(PolicyNet)/cam0/conv1/conv_general_dilated",
        "o1": "jit(f)/optimizer/mul",
        "loop_fusion_3": "jit(f)/ema/add",
    }
    b = bench_profile.breakdown(events, names, calls=2)
    # Wall 12 ms, busy 6 (0-6, merged) + 2 + 2 = 10 ms; per call halves.
    assert b["wall_ms_per_call"] == pytest.approx(6.0)
    assert b["busy_ms_per_call"] == pytest.approx(5.0)
    assert b["kernel_ms_per_call"] == pytest.approx(6.0)
    assert b["stages_ms"] == pytest.approx(
        {"model/forward": 2.0, "optimizer/forward": 2.0, "other/forward": 1.0, "ema/forward": 1.0}
    )
    assert b["scopes_ms"]["PolicyNet/cam*/conv1 [conv, forward]"] == pytest.approx(2.0)
    assert b["unattributed_ms"] == pytest.approx({"m:x9:mystery": 1.0})
    assert bench_profile.breakdown([], names, calls=1) == {"device_events": 0}


def test_seeds_side_by_side_train_like_seeds_one_by_one():
    """Two imitation learners in one program (vmap over the seed axis, the data shared)
    end where each ends alone: the seeds really are independent runs."""
    config = im.tiny_config("beso", num_cams=0, proprio_dim=2).validate()
    key = jax.random.key(5)
    batch = {
        "obs": {"proprio": jax.random.uniform(key, (8, config.obs_horizon, 2), minval=-1.0)},
        "action": jax.random.uniform(
            jax.random.fold_in(key, 1), (8, config.pred_horizon, 2), minval=-1.0
        ),
    }
    chunk_fn = learner.make_train_chunk(config, lambda data, k: data, 3)
    keys = jax.random.split(jax.random.key(0), 2)
    both, metrics = jax.jit(jax.vmap(chunk_fn, in_axes=(0, None)))(
        jax.vmap(lambda k: learner.init(config, k))(keys), batch
    )
    single = jax.jit(chunk_fn)
    lr_sum = sum(float(learner.make_lr_schedule(config)(t)) for t in range(3))
    for i in range(2):
        alone, m = single(learner.init(config, keys[i]), batch)
        np.testing.assert_allclose(metrics["train/loss"][i], m["train/loss"], rtol=1e-5)
        # Adam moves a parameter whose gradient is within rounding of zero by up to its
        # step size either way, so the two can differ by twice the summed learning rates
        # (about 2e-5 in this warm-up); a swapped seed would differ by the initial
        # parameters' scale, about 0.1.
        for a, b in zip(jax.tree.leaves(alone.params), jax.tree.leaves(both.params), strict=True):
            np.testing.assert_allclose(b[i], a, rtol=1e-4, atol=2 * lr_sum + 1e-7)
    assert not np.allclose(metrics["train/loss"][0], metrics["train/loss"][1])


@pytest.mark.slow
def test_profile_bench_runs_rl_seeds_side_by_side_on_cpu(tmp_path):
    """The profile command end to end on the CPU (no device kernels to attribute there):
    two RL seeds in one program, their updates counted together."""
    cfg = bench_profile.ProfileBench(
        preset="rl-smoke", seeds=2, chunk=2, chunks=1, out=tmp_path / "p.json"
    )
    result = bench_profile.run_profile_bench(cfg)
    updates_per_step = PRESETS_RL["rl-smoke"]().agent.replay.updates_per_step
    assert result["updates_per_call"] == 2 * updates_per_step * 2
    assert result["updates_per_s"] > 0 and "seeds=2" in result["setting"]
    assert result["breakdown"] == {"device_events": 0}
    assert (tmp_path / "p.md").read_text().startswith("rl-smoke: no device kernels")
    with pytest.raises(ValueError, match="--seeds"):
        bench_profile.run_profile_bench(dataclasses.replace(cfg, seeds=0))


@pytest.mark.parametrize("encoder", [pytest.param("resnet18", marks=pytest.mark.slow), "cnn"])
def test_batched_camera_encoders_equal_separate_encoders(encoder):
    """``camera_batching="batched"`` runs the C encoders as one vmapped computation over
    the camera axis; with the same parameter tree it gives the separate encoders'
    features and gradients (float32 on the CPU: equal up to summation order)."""
    from mjxrobust.agents.imitation.networks import ObservationEncoder

    base = im.tiny_config("beso")
    kw = {
        "encoder": encoder,
        "num_cams": 3,
        "image_size": 16,
        "compute_dtype": "float32",
        "proprio_dim": 0,
    }
    if encoder == "cnn":
        kw.update(encoder_pool="spatial_softmax", cnn_filters=(8, 16), cnn_strides=(2, 1))
    sep = base.replace(camera_batching="separate", **kw).validate()
    bat = sep.replace(camera_batching="batched").validate()
    rgb = jax.random.randint(jax.random.key(0), (2, 2, 3, 16, 16, 3), 0, 256).astype(jnp.uint8)
    obs = {"rgb": rgb}
    params = ObservationEncoder(sep, project_proprio=False).init(jax.random.key(1), obs)
    params_b = ObservationEncoder(bat, project_proprio=False).init(jax.random.key(1), obs)
    assert jax.tree.structure(params) == jax.tree.structure(params_b)
    # Random parameters everywhere (init zeroes some output layers).
    leaves, tree = jax.tree.flatten(params)
    keys = jax.random.split(jax.random.key(2), len(leaves))
    params = jax.tree.unflatten(
        tree, [x + 0.1 * jax.random.normal(k, x.shape) for x, k in zip(leaves, keys, strict=True)]
    )

    def features(cfg, p):
        return ObservationEncoder(cfg, project_proprio=False).apply(p, obs)[0]

    f_sep, f_bat = features(sep, params), features(bat, params)
    assert f_bat.shape == (2, 2, 3, sep.encoder.feature_dim) and float(jnp.std(f_sep)) > 1e-3
    np.testing.assert_allclose(f_bat, f_sep, rtol=1e-5, atol=1e-5)
    # Each camera's features come from its own encoder: permuting the cameras'
    # parameters permutes the features.
    swapped = jax.tree.map(lambda x: x, params)
    swapped["params"]["cam0"], swapped["params"]["cam2"] = (
        params["params"]["cam2"], params["params"]["cam0"])  # fmt: skip
    f_swap = features(bat, swapped)
    assert not np.allclose(f_swap[:, :, 0], f_bat[:, :, 0], atol=1e-3)

    def loss(cfg):
        return lambda p: jnp.sum(jnp.sin(features(cfg, p)))

    g_sep, g_bat = jax.grad(loss(sep))(params), jax.grad(loss(bat))(params)
    for a, b in zip(jax.tree.leaves(g_sep), jax.tree.leaves(g_bat), strict=True):
        np.testing.assert_allclose(b, a, rtol=1e-4, atol=1e-5)
