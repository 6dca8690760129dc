"""Tests for mjxrobust.nets: contracts, hand-derived numbers, conditioning and determinism."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjxrobust.nets import (
    ConditionalUnet1D,
    ConvEncoder,
    EncoderDecoder,
    ResNet18,
    SpatialSoftmax,
    count_params,
    spatial_soft_argmax,
    to_float_image,
)

B = 2
TINY_WIDTHS = (16, 32, 64, 128)


def _images(seed: int, shape: tuple[int, ...] = (B, 32, 32, 3)) -> jax.Array:
    return jax.random.randint(jax.random.key(seed), shape, 0, 256, jnp.int32).astype(jnp.uint8)


def _tiny_transformer(**overrides) -> EncoderDecoder:
    kwargs = dict(
        action_dim=3,
        horizon=4,
        max_obs_tokens=3,
        embed_dim=16,
        num_heads=2,
        num_encoder_layers=1,
        num_decoder_layers=2,
        dropout=0.1,
    )
    return EncoderDecoder(**(kwargs | overrides))


def _tiny_unet() -> ConditionalUnet1D:
    return ConditionalUnet1D(
        down_dims=(16, 32), kernel_size=3, n_groups=4, diffusion_step_embed_dim=8
    )


_OBS = jax.random.normal(jax.random.key(10), (B, 3, 5))
_ACT = jax.random.normal(jax.random.key(11), (B, 4, 3))
_SIGMA = jnp.array([-0.5, 0.3])
_TRAJ = jax.random.normal(jax.random.key(12), (B, 8, 2))
_COND = jax.random.normal(jax.random.key(13), (B, 3))

# name -> (module, positional call args, static keyword args)
CASES = {
    "resnet18_avg": (ResNet18(), (_images(0),), {}),
    "resnet18_keypoints": (
        ResNet18(
            pool="spatial_softmax", out_dim=8, stem_pool=False, widths=TINY_WIDTHS, num_keypoints=4
        ),
        (_images(1),),
        {},
    ),
    "cnn_spatial_softmax": (
        ConvEncoder(filters=(8, 16, 16, 32)),
        (_images(2, (B, 16, 16, 3)),),
        {},
    ),
    "cnn_flatten": (
        ConvEncoder(filters=(8, 16), strides=(2, 1), norm="group", head="flatten", out_dim=6),
        (_images(3, (B, 16, 16, 3)),),
        {},
    ),
    "spatial_softmax": (
        SpatialSoftmax(num_keypoints=4, learnable_temperature=True),
        (jax.random.normal(jax.random.key(4), (B, 6, 5, 8)),),
        {},
    ),
    "transformer_denoiser": (_tiny_transformer(), (_OBS, _ACT, _SIGMA), {"train": False}),
    "transformer_bc_queries": (_tiny_transformer(), (_OBS, None, None), {"train": False}),
    "unet1d": (_tiny_unet(), (_TRAJ, jnp.array([3, 70]), _COND), {}),
}

EXPECTED_SHAPES = {
    "resnet18_avg": (B, 512),
    "resnet18_keypoints": (B, 8),
    "cnn_spatial_softmax": (B, 64),  # 2 * filters[-1] keypoint coordinates
    "cnn_flatten": (B, 6),
    "spatial_softmax": (B, 8),  # 2 * num_keypoints
    "transformer_denoiser": (B, 4, 3),
    "transformer_bc_queries": (B, 4, 3),
    "unet1d": (B, 8, 2),
}


def _fast_key(seed: int) -> jax.Array:
    """Key for init and dropout in jitted tests: the RngBitGenerator implementation
    compiles about twice as fast as threefry on CPU; the modules are agnostic to it."""
    return jax.random.key(seed, impl="rbg")


# One jitted init and one jitted apply per case, shared by all tests (CPU compiles
# dominate the run time; the key is a traced argument, so new keys reuse them).
@functools.cache
def _init_fn(name: str):
    model, _, kwargs = CASES[name]
    return jax.jit(lambda key, *a: model.init(key, *a, **kwargs))


@functools.cache
def _apply_fn(name: str):
    model, _, kwargs = CASES[name]
    return jax.jit(lambda params, *a: model.apply(params, *a, **kwargs))


@functools.cache
def _init(name: str):
    return _init_fn(name)(_fast_key(0), *CASES[name][1])


# ---------------------------------------------------------------- contract


@pytest.mark.parametrize("name", sorted(CASES))
def test_every_network_jit_inits_and_applies(name):
    _, args, _ = CASES[name]
    out = _apply_fn(name)(_init(name), *args)
    assert out.shape == EXPECTED_SHAPES[name]
    assert out.dtype == jnp.float32
    assert bool(jnp.all(jnp.isfinite(out)))
    assert float(jnp.std(out)) > 0.0  # not a constant (e.g. all-zero) output


@pytest.mark.parametrize("name", ["resnet18_keypoints", "cnn_flatten"])
def test_image_encoders_scale_uint8_like_float_in_unit_range(name):
    _, (images,), _ = CASES[name]
    apply_fn = _apply_fn(name)
    from_uint8 = apply_fn(_init(name), images)
    from_float = apply_fn(_init(name), images.astype(jnp.float32) / 255.0)
    np.testing.assert_allclose(from_uint8, from_float, rtol=1e-5, atol=1e-5)


def test_to_float_image():
    x = jnp.array([0, 51, 255], jnp.uint8)
    np.testing.assert_allclose(to_float_image(x), [0.0, 0.2, 1.0], rtol=1e-6)
    y = to_float_image(jnp.array([0.25], jnp.bfloat16))  # floats are not rescaled
    assert y.dtype == jnp.float32 and float(y[0]) == 0.25


def test_image_encoders_keep_extra_leading_dims():
    apply_fn, params = _apply_fn("cnn_flatten"), _init("cnn_flatten")
    images = _images(5, (B, 3, 16, 16, 3))  # [B, C cameras, H, W, 3]
    out = apply_fn(params, images)
    assert out.shape == (B, 3, 6)
    np.testing.assert_allclose(out[:, 1], apply_fn(params, images[:, 1]), rtol=1e-5, atol=1e-6)


# ---------------------------------------------------------------- spatial soft-argmax


def test_soft_argmax_single_hot_pixel_gives_its_normalised_coords():
    # H = 5 rows, W = 9 columns; x = -1 + 2 col / (W - 1), y = -1 + 2 row / (H - 1).
    # channel 0 hot at (row 1, col 6): x = -1 + 12/8 = 0.5,  y = -1 + 2/4 = -0.5
    # channel 1 hot at (row 4, col 0): x = -1 + 0 = -1.0,    y = -1 + 8/4 = 1.0
    # channel 2 hot at (row 2, col 4), the centre: (0, 0)
    feats = jnp.zeros((1, 5, 9, 3))
    feats = feats.at[0, 1, 6, 0].set(100.0).at[0, 4, 0, 1].set(100.0).at[0, 2, 4, 2].set(100.0)
    kp = jax.jit(spatial_soft_argmax)(feats, 1.0)
    assert kp.shape == (1, 3, 2)
    np.testing.assert_allclose(kp[0], [[0.5, -0.5], [-1.0, 1.0], [0.0, 0.0]], atol=1e-5)


def test_soft_argmax_uniform_features_give_centre():
    # Equal logits -> uniform softmax; the mean of a symmetric linspace is 0.
    kp = spatial_soft_argmax(jnp.full((2, 4, 7, 3), 3.7), 0.5)
    np.testing.assert_allclose(kp, np.zeros((2, 3, 2)), atol=1e-6)


def test_soft_argmax_matches_numpy_reference():
    feats = np.asarray(jax.random.normal(jax.random.key(6), (2, 4, 6, 3)))
    temp = 0.7
    logits = feats / temp
    probs = np.exp(logits - logits.max(axis=(1, 2), keepdims=True))
    probs /= probs.sum(axis=(1, 2), keepdims=True)  # DINOv2-DP Eq. 3, per channel
    xs, ys = np.linspace(-1, 1, 6), np.linspace(-1, 1, 4)
    ref_x = np.einsum("bhwk,w->bk", probs, xs)  # Eq. 4, x over columns
    ref_y = np.einsum("bhwk,h->bk", probs, ys)  # y over rows
    kp = spatial_soft_argmax(jnp.asarray(feats), temp)
    np.testing.assert_allclose(kp, np.stack([ref_x, ref_y], -1), rtol=1e-5, atol=1e-6)


def test_soft_argmax_singleton_axis_maps_to_zero_and_rejects_bad_rank():
    feats = jnp.zeros((1, 1, 3, 1)).at[0, 0, 2, 0].set(100.0)  # 1 row, hot at last col
    np.testing.assert_allclose(spatial_soft_argmax(feats)[0, 0], [1.0, 0.0], atol=1e-5)
    with pytest.raises(ValueError, match=r"\[B, H, W, K\]"):
        spatial_soft_argmax(jnp.zeros((4, 4, 2)))


def test_spatial_softmax_module_keypoints_and_temperature():
    model, (feats,), _ = CASES["spatial_softmax"]
    params = _init("spatial_softmax")
    p = params["params"]
    assert p["keypoint_conv"]["kernel"].shape == (1, 1, 8, 4)
    np.testing.assert_allclose(p["log_temperature"], 0.0)  # log(1.0)
    out = model.apply(params, feats)
    assert bool(jnp.all(jnp.abs(out) <= 1.0))
    # A larger temperature flattens each softmax, pulling keypoints towards the centre.
    hot = {"params": {**p, "log_temperature": jnp.log(1e4)}}
    assert float(jnp.abs(model.apply(hot, feats)).max()) < 0.5 * float(jnp.abs(out).max())
    # Without a 1x1 conv, keypoints are the input channels themselves.
    plain = SpatialSoftmax().apply({}, feats)
    np.testing.assert_allclose(plain, spatial_soft_argmax(feats).reshape(B, -1), atol=1e-6)


# ---------------------------------------------------------------- ResNet-18


def test_resnet18_trunk_param_count_matches_torchvision():
    # Bias-free convs (k*k*Cin*Cout) and GroupNorm affine (2C, as BatchNorm's weight+bias):
    # stem:   conv 7*7*3*64 = 9,408 + norm 128                                 =     9,536
    # stage1: 2 blocks x (2 x (3*3*64*64 + 128))      = 2 x 73,984              =   147,968
    # stage2: block1 3*3*64*128 + 256 + 3*3*128*128 + 256 + 1*1*64*128 + 256    =   230,144
    #         block2 2 x (3*3*128*128 + 256)                                    =   295,424
    # stage3: block1 294,912 + 512 + 589,824 + 512 + 32,768 + 512               =   919,040
    #         block2 2 x (589,824 + 512)                                        = 1,180,672
    # stage4: block1 1,179,648 + 1,024 + 2,359,296 + 1,024 + 131,072 + 1,024    = 3,673,088
    #         block2 2 x (2,359,296 + 1,024)                                    = 4,720,640
    # total = 11,176,512 = torchvision resnet18 (11,689,512) minus fc (512*1000 + 1000).
    shapes = jax.eval_shape(ResNet18().init, jax.random.key(0), _images(0))
    assert count_params(shapes) == 11_176_512
    # The keypoint head adds its 1x1 conv (512*32 + 32) and the Dense (64*10 + 10).
    head = ResNet18(pool="spatial_softmax", num_keypoints=32, out_dim=10)
    shapes = jax.eval_shape(head.init, jax.random.key(0), _images(0))
    assert count_params(shapes) == 11_176_512 + 512 * 32 + 32 + 64 * 10 + 10


def test_resnet18_has_no_batch_stats_and_uses_channels_over_16_groups():
    variables = _init("resnet18_avg")
    assert set(variables) == {"params"}
    # GroupNorm(512 // 16 = 32 groups): normalising a stage-4 feature map per group
    # leaves each group of 16 channels with zero mean.
    from mjxrobust.nets.resnet import group_norm

    x = jax.random.normal(jax.random.key(7), (1, 2, 2, 512)) * 3.0 + 1.0
    gn = group_norm(512, "gn")
    y = gn.apply(gn.init(jax.random.key(0), x), x).reshape(1, 4, 32, 16)
    np.testing.assert_allclose(y.mean(axis=(1, 3)), np.zeros((1, 32)), atol=1e-5)
    assert gn.num_groups == 32
    with pytest.raises(ValueError, match="multiple of 16"):
        group_norm(8, "gn")


@pytest.mark.parametrize("stem_pool, side", [(True, 1), (False, 2)])
def test_resnet18_trunk_downsampling(stem_pool, side):
    # 32 px: stem conv /2 -> 16, max-pool /2 -> 8, stages 2-4 /2 each -> 1 (2 without pool).
    model = ResNet18(pool="none", widths=TINY_WIDTHS, stem_pool=stem_pool)
    x = _images(8)
    params = jax.eval_shape(model.init, jax.random.key(0), x)
    assert count_params(params) > 0
    out = jax.eval_shape(model.apply, params, x)
    assert out.shape == (B, side, side, TINY_WIDTHS[-1])
    with pytest.raises(ValueError, match="out_dim needs pool"):
        jax.eval_shape(ResNet18(pool="none", out_dim=4).init, jax.random.key(0), x)


def test_resnet18_bfloat16_trunk_tracks_float32_with_float32_params_and_output():
    """Mixed precision: same parameters (float32), bfloat16 convs and norms, float32 out,
    within bfloat16's ~3 significant digits of the float32 trunk; gradients stay finite."""
    f32 = ResNet18(pool="avg", widths=TINY_WIDTHS, out_dim=8)
    bf16 = ResNet18(pool="avg", widths=TINY_WIDTHS, out_dim=8, dtype=jnp.bfloat16)
    x = jax.random.uniform(jax.random.key(3), (B, 32, 32, 3))
    # Jitted, not op by op: each eager ResNet op would compile on its own.
    params = jax.jit(f32.init)(jax.random.key(0), x)
    bf16_params = jax.eval_shape(bf16.init, jax.random.key(0), x)
    assert jax.tree.structure(params) == jax.tree.structure(bf16_params)
    assert {p.dtype for p in jax.tree.leaves(bf16_params)} == {jnp.dtype(jnp.float32)}
    ref, out = jax.jit(f32.apply)(params, x), jax.jit(bf16.apply)(params, x)
    assert out.dtype == jnp.float32 and out.shape == ref.shape
    scale = float(jnp.max(jnp.abs(ref)))
    assert float(jnp.max(jnp.abs(out - ref))) < 0.05 * scale
    assert not np.array_equal(np.asarray(out), np.asarray(ref))  # bfloat16 really ran
    grads = jax.jit(jax.grad(lambda p: jnp.sum(bf16.apply(p, x) ** 2)))(params)
    assert all(bool(jnp.all(jnp.isfinite(g))) for g in jax.tree.leaves(grads))
    assert {g.dtype for g in jax.tree.leaves(grads)} == {jnp.dtype(jnp.float32)}


# ---------------------------------------------------------------- ConvEncoder


def test_conv_encoder_default_is_the_4_layer_sac_encoder():
    # 3x3 convs with bias (9 Cin Cout + Cout) and LayerNorm affine (2 Cout):
    # 32: 896 + 64; 64: 18,496 + 128; 128: 73,856 + 256; 256: 295,168 + 512 -> 389,376.
    # Spatial softmax over the 256 channels -> 512 keypoint coordinates, no parameters.
    model, images = ConvEncoder(), _images(0)
    params = jax.eval_shape(model.init, jax.random.key(0), images)
    assert count_params(params) == 389_376
    assert jax.eval_shape(model.apply, params, images).shape == (B, 512)


def test_conv_encoder_flatten_valid_shape():
    # 16 px, k=3 VALID: stride 2 -> (16 - 3) // 2 + 1 = 7; stride 1 -> 7 - 2 = 5; 5*5*16 = 400.
    model = ConvEncoder(filters=(8, 16), strides=(2, 1), padding="VALID", head="flatten")
    images = _images(9, (B, 16, 16, 3))
    params = jax.eval_shape(model.init, jax.random.key(0), images)
    assert jax.eval_shape(model.apply, params, images).shape == (B, 400)


def test_conv_encoder_rejects_mismatched_filters_and_strides():
    with pytest.raises(ValueError, match="same length"):
        jax.eval_shape(
            ConvEncoder(filters=(8, 16), strides=(2,)).init, jax.random.key(0), _images(0)
        )


# ---------------------------------------------------------------- ConditionalUnet1D


def test_unet_output_length_equals_input_and_param_count():
    model, _, _ = CASES["unet1d"]

    def conv(k, cin, cout):
        return k * cin * cout + cout

    def block(k, cin, cout):  # Conv1dBlock: conv + GroupNorm affine
        return conv(k, cin, cout) + 2 * cout

    def res(cin, cout, k=3, dc=8 + 3):  # FiLM Dense(dc -> 2 cout), residual 1x1 if needed
        skip = conv(1, cin, cout) if cin != cout else 0
        return block(k, cin, cout) + dc * 2 * cout + 2 * cout + block(k, cout, cout) + skip

    expected = (
        (8 * 32 + 32)
        + (32 * 8 + 8)  # step MLP: Dense(8 -> 32), Dense(32 -> 8)
        + res(2, 16)
        + res(16, 16)
        + conv(3, 16, 16)  # down0 + Downsample1d
        + res(16, 32)
        + res(32, 32)  # down1 (last: no downsample)
        + res(32, 32)
        + res(32, 32)  # mid
        + res(32 + 32, 16)
        + res(16, 16)
        + conv(4, 16, 16)  # up0 (skip concat) + Upsample1d
        + block(3, 16, 16)
        + conv(1, 16, 2)  # final
    )
    assert expected == 41_434
    assert count_params(_init("unet1d")) == expected
    for t in (2, 6, 16):  # any multiple of 2 ** (2 - 1) keeps its length
        traj = jnp.ones((B, t, 2))
        assert jax.eval_shape(model.apply, _init("unet1d"), traj, 5, _COND).shape == (B, t, 2)


def test_unet_film_condition_and_step_both_matter():
    apply_fn, params = _apply_fn("unet1d"), _init("unet1d")
    steps = jnp.array([3, 70])
    base = apply_fn(params, _TRAJ, steps, _COND)
    other_cond = apply_fn(params, _TRAJ, steps, _COND + 1.0)
    other_step = apply_fn(params, _TRAJ, steps + 5, _COND)
    again = apply_fn(params, _TRAJ, steps, _COND)
    np.testing.assert_array_equal(base, again)
    assert float(jnp.abs(other_cond - base).max()) > 1e-4
    assert float(jnp.abs(other_step - base).max()) > 1e-4
    # Changing one example's condition leaves the other example untouched.
    half = apply_fn(params, _TRAJ, steps, _COND.at[1].add(1.0))
    np.testing.assert_allclose(half[0], base[0], atol=1e-6)
    assert float(jnp.abs(half[1] - base[1]).max()) > 1e-4


def test_unet_without_global_cond():
    model = _tiny_unet()
    params = jax.eval_shape(model.init, jax.random.key(0), _TRAJ, 1)
    # Only the FiLM layers see the condition: their input is the 8-dim step embedding.
    assert params["params"]["mid_res1"]["film"]["kernel"].shape == (8, 2 * 32)
    assert jax.eval_shape(model.apply, params, _TRAJ, 1).shape == _TRAJ.shape


@pytest.mark.parametrize("t", [6, 7])
def test_unet_rejects_time_not_divisible(t):
    model = ConditionalUnet1D(
        down_dims=(16, 32, 64), kernel_size=3, n_groups=4, diffusion_step_embed_dim=8
    )
    with pytest.raises(ValueError, match="divisible by 4"):
        jax.eval_shape(model.init, jax.random.key(0), jnp.ones((1, t, 2)), 0, jnp.ones((1, 3)))


# ---------------------------------------------------------------- transformer


def test_transformer_noise_level_and_obs_tokens_matter():
    apply_fn, params = _apply_fn("transformer_denoiser"), _init("transformer_denoiser")
    base = apply_fn(params, _OBS, _ACT, _SIGMA)
    other_noise = apply_fn(params, _OBS, _ACT, _SIGMA + 0.7)
    other_obs = apply_fn(params, _OBS.at[:, 2].add(1.0), _ACT, _SIGMA)
    other_act = apply_fn(params, _OBS, _ACT + 0.5, _SIGMA)
    assert float(jnp.abs(other_noise - base).max()) > 1e-4
    assert float(jnp.abs(other_obs - base).max()) > 1e-4  # through cross-attention only
    assert float(jnp.abs(other_act - base).max()) > 1e-4
    np.testing.assert_array_equal(base, apply_fn(params, _OBS, _ACT, _SIGMA))


@functools.cache
def _variant_apply(causal: bool, noise_cond: str):
    """Jitted eval-mode apply of a variant that shares the denoiser's parameters."""
    model = _tiny_transformer(causal=causal, noise_cond=noise_cond)
    return jax.jit(lambda params, actions, sigma: model.apply(params, _OBS, actions, sigma, False))


def test_transformer_noise_token_mode_uses_noise():
    apply_fn, params = _variant_apply(False, "token"), _init("transformer_denoiser")
    base = apply_fn(params, _ACT, _SIGMA)
    assert base.shape == (B, 4, 3)
    other = apply_fn(params, _ACT, _SIGMA + 0.7)
    assert float(jnp.abs(other - base).max()) > 1e-4
    # The prepended token is not the additive embedding: the two modes disagree.
    added = _apply_fn("transformer_denoiser")(params, _OBS, _ACT, _SIGMA)
    assert float(jnp.abs(added - base).max()) > 1e-4


@pytest.mark.parametrize("noise_cond", ["add", "token"])
def test_transformer_causal_output_ignores_later_actions(noise_cond):
    j = 2  # perturb action token j; outputs 0..j-1 must not move under a causal mask
    perturbed = _ACT.at[:, j].add(3.0)
    params = _init("transformer_denoiser")
    for causal in (True, False):
        apply_fn = _variant_apply(causal, noise_cond)
        base = apply_fn(params, _ACT, _SIGMA)
        moved = apply_fn(params, perturbed, _SIGMA)
        earlier = float(jnp.abs(moved[:, :j] - base[:, :j]).max())
        later = float(jnp.abs(moved[:, j:] - base[:, j:]).max())
        assert later > 1e-4
        if causal:
            assert earlier < 1e-6
        else:  # the check above can fail: without the mask earlier outputs do move
            assert earlier > 1e-4


def test_transformer_dropout_only_in_train_mode():
    model, params = _tiny_transformer(), _init("transformer_denoiser")
    train_fn = jax.jit(
        lambda key: model.apply(params, _OBS, _ACT, _SIGMA, True, rngs={"dropout": key})
    )
    train = [train_fn(_fast_key(s)) for s in (1, 2)]
    eval_out = _apply_fn("transformer_denoiser")(params, _OBS, _ACT, _SIGMA)
    assert float(jnp.abs(train[0] - train[1]).max()) > 1e-4
    assert float(jnp.abs(train[0] - eval_out).max()) > 1e-4


def test_transformer_bc_mode_has_no_noise_params_and_checks_shapes():
    bc = _init("transformer_bc_queries")["params"]["decoder"]
    den = _init("transformer_denoiser")["params"]["decoder"]
    assert "queries" in bc and "noise_embed" not in bc and "action_embed" not in bc
    assert "noise_embed" in den and "action_embed" in den and "queries" not in den
    init_fn, key = functools.partial(_tiny_transformer().init, train=False), jax.random.key(0)
    with pytest.raises(ValueError, match="noisy_actions must be"):
        jax.eval_shape(init_fn, key, _OBS, jnp.ones((B, 5, 3)), _SIGMA)
    with pytest.raises(ValueError, match="max_tokens"):
        jax.eval_shape(init_fn, key, jnp.ones((B, 4, 5)), _ACT, _SIGMA)


# ---------------------------------------------------------------- determinism


@pytest.mark.parametrize("name", sorted(CASES))
def test_same_key_same_params_other_key_different(name):
    args = CASES[name][1]
    again = _init_fn(name)(_fast_key(0), *args)
    other = _init_fn(name)(_fast_key(1), *args)
    same = jax.tree.map(lambda a, b: bool(jnp.array_equal(a, b)), _init(name), again)
    assert all(jax.tree.leaves(same))
    differ = jax.tree.map(lambda a, b: bool(jnp.array_equal(a, b)), _init(name), other)
    assert not all(jax.tree.leaves(differ))


# ---------------------------------------------------------------- mixed-precision heads


@pytest.mark.parametrize("head", ["transformer", "unet"])
def test_bfloat16_heads_track_float32_with_float32_params_and_output(head):
    """The BESO-ACT transformer and the DP UNet in bfloat16, from the same float32
    parameters: float32 outputs within bf16's ~3 digits of float32's, an MSE loss within
    2%, finite float32 gradients that point the same way (cosine > 0.99)."""
    if head == "transformer":
        f32, bf16 = (
            _tiny_transformer(dropout=0.0),
            _tiny_transformer(dropout=0.0, dtype=jnp.bfloat16),
        )
        args, kw, target = (_OBS, _ACT, _SIGMA), {"train": False}, jnp.zeros_like(_ACT)
    else:
        f32 = _tiny_unet()
        bf16 = ConditionalUnet1D(
            down_dims=(16, 32), kernel_size=3, n_groups=4, diffusion_step_embed_dim=8,
            dtype=jnp.bfloat16,
        )  # fmt: skip
        args, kw, target = (_TRAJ, jnp.array([3, 40]), _COND), {}, jnp.zeros_like(_TRAJ)
    params = jax.jit(functools.partial(f32.init, **kw))(jax.random.key(0), *args)
    assert jax.tree.structure(
        jax.eval_shape(functools.partial(bf16.init, **kw), jax.random.key(0), *args)
    ) == jax.tree.structure(params)

    def loss(model, p):
        out = model.apply(p, *args, **kw)
        return jnp.mean((out - target) ** 2), out

    # One compile per dtype: the loss, its gradient and the output together.
    (l32, ref), g32 = jax.jit(jax.value_and_grad(functools.partial(loss, f32), has_aux=True))(
        params
    )
    (l16, out), g16 = jax.jit(jax.value_and_grad(functools.partial(loss, bf16), has_aux=True))(
        params
    )
    assert out.dtype == jnp.float32 and out.shape == ref.shape
    scale = float(jnp.max(jnp.abs(ref)))
    assert float(jnp.max(jnp.abs(out - ref))) < 0.05 * scale
    assert not np.array_equal(np.asarray(out), np.asarray(ref))  # bfloat16 really ran
    np.testing.assert_allclose(float(l16), float(l32), rtol=0.02)
    flat32 = jnp.concatenate([g.ravel() for g in jax.tree.leaves(g32)])
    flat16 = jnp.concatenate([g.ravel() for g in jax.tree.leaves(g16)])
    assert flat16.dtype == jnp.float32 and bool(jnp.all(jnp.isfinite(flat16)))
    cos = float(flat16 @ flat32 / (jnp.linalg.norm(flat16) * jnp.linalg.norm(flat32)))
    assert cos > 0.99, cos
