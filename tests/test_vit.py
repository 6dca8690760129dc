"""Tests for the DINOv2 ViT, its weight loader and the spatial projection head.

Oracles are plain numpy re-statements of DINOv2's PyTorch maths, written from the
official state-dict layout (torch ``Linear`` is ``x @ W.T + b``, ``Conv2d`` is OIHW).
"""

import math
import sys

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest
from safetensors.numpy import save_file
from scipy.special import erf

from mjxrobust.nets.dinov2_weights import (
    ENV_VAR,
    convert_state_dict,
    expected_state_dict_shapes,
    load_dinov2_params,
    main,
    params_to_state_dict,
)
from mjxrobust.nets.projection import (
    FrozenDinoEncoder,
    HeadConfig,
    SpatialProjectionHead,
    count_params,
    resolve_image_size,
    trainable_mask,
    with_pretrained_backbone,
)
from mjxrobust.nets.vit import (
    Attention,
    Block,
    DinoViT,
    ViTConfig,
    bicubic_resize_matrix,
    interpolate_pos_embed,
    vit_s14,
)

# Tiny ViT: 4 px patches, a 4 x 4 "pre-training" grid (16 px images), 2 blocks of width 32.
TINY = ViTConfig(patch_size=4, embed_dim=32, depth=2, num_heads=4, pretrain_grid=4)
TINY_HEAD = HeadConfig(out_dim=8, bottleneck_dim=16)


def _official_shapes(cfg: ViTConfig) -> dict[str, tuple[int, ...]]:
    """Key -> shape of the official DINOv2 state dict, written out by hand."""
    d, m, p, g = cfg.embed_dim, cfg.mlp_dim, cfg.patch_size, cfg.pretrain_grid
    shapes = {
        "cls_token": (1, 1, d),
        "pos_embed": (1, 1 + g * g, d),
        "mask_token": (1, d),
        "patch_embed.proj.weight": (d, 3, p, p),
        "patch_embed.proj.bias": (d,),
        "norm.weight": (d,),
        "norm.bias": (d,),
    }
    for i in range(cfg.depth):
        b = f"blocks.{i}."
        shapes |= {
            b + "norm1.weight": (d,),
            b + "norm1.bias": (d,),
            b + "attn.qkv.weight": (3 * d, d),
            b + "attn.qkv.bias": (3 * d,),
            b + "attn.proj.weight": (d, d),
            b + "attn.proj.bias": (d,),
            b + "ls1.gamma": (d,),
            b + "norm2.weight": (d,),
            b + "norm2.bias": (d,),
            b + "mlp.fc1.weight": (m, d),
            b + "mlp.fc1.bias": (m,),
            b + "mlp.fc2.weight": (d, m),
            b + "mlp.fc2.bias": (d,),
            b + "ls2.gamma": (d,),
        }
    return shapes


def _random_state_dict(cfg: ViTConfig, seed: int) -> dict[str, np.ndarray]:
    """Official-layout weights with O(1) activations: W ~ N(0, 1/fan_in), norms near 1."""
    rng = np.random.default_rng(seed)
    out = {}
    for key, shape in _official_shapes(cfg).items():
        z = rng.normal(size=shape)
        if key.endswith("weight") and len(shape) > 1:
            z = z / math.sqrt(math.prod(shape[1:]))
        elif key.endswith(("norm1.weight", "norm2.weight", "norm.weight")):
            z = 1.0 + 0.1 * z
        elif key.endswith("gamma"):
            z = 0.5 + 0.1 * z
        elif key.endswith("bias"):
            z = 0.1 * z
        else:  # cls / pos / mask tokens
            z = 0.5 * z
        out[key] = z.astype(np.float32)
    return out


# ----- numpy reference of DINOv2's forward pass (float64) -----


def _np_linear(x, sd, name):
    return x @ sd[name + ".weight"].T.astype(np.float64) + sd[name + ".bias"]


def _np_layer_norm(x, sd, name, eps):
    mu = x.mean(-1, keepdims=True)
    var = ((x - mu) ** 2).mean(-1, keepdims=True)
    return (x - mu) / np.sqrt(var + eps) * sd[name + ".weight"] + sd[name + ".bias"]


def _np_attention(x, sd, prefix, num_heads):
    b, n, c = x.shape
    qkv = _np_linear(x, sd, prefix + "qkv").reshape(b, n, 3, num_heads, c // num_heads)
    q, k, v = qkv.transpose(2, 0, 3, 1, 4)  # torch: permute(2, 0, 3, 1, 4)
    logits = (q * (c // num_heads) ** -0.5) @ k.transpose(0, 1, 3, 2)
    attn = np.exp(logits - logits.max(-1, keepdims=True))
    attn /= attn.sum(-1, keepdims=True)
    out = (attn @ v).transpose(0, 2, 1, 3).reshape(b, n, c)
    return _np_linear(out, sd, prefix + "proj")


def _np_block(x, sd, prefix, cfg):
    eps = cfg.layer_norm_eps
    y = _np_attention(
        _np_layer_norm(x, sd, prefix + "norm1", eps), sd, prefix + "attn.", cfg.num_heads
    )
    x = x + sd[prefix + "ls1.gamma"] * y
    y = _np_linear(_np_layer_norm(x, sd, prefix + "norm2", eps), sd, prefix + "mlp.fc1")
    y = 0.5 * y * (1.0 + erf(y / math.sqrt(2.0)))  # exact GELU
    y = _np_linear(y, sd, prefix + "mlp.fc2")
    return x + sd[prefix + "ls2.gamma"] * y


def _torch_bicubic_1d(src: np.ndarray, out_size: int, scale_factor: float) -> np.ndarray:
    """torch upsample_bicubic2d along axis 0, pixel by pixel (A = -0.75, clamped borders)."""
    a = -0.75
    cc1 = lambda x: ((a + 2) * x - (a + 3)) * x * x + 1  # noqa: E731  |x| <= 1
    cc2 = lambda x: ((a * x - 5 * a) * x + 8 * a) * x - 4 * a  # noqa: E731  1 < |x| < 2
    out = []
    for o in range(out_size):
        real = (o + 0.5) / scale_factor - 0.5  # align_corners=False, scale given
        i0 = math.floor(real)
        t = real - i0
        coeffs = (cc2(t + 1), cc1(t), cc1(1 - t), cc2(2 - t))
        taps = [src[min(max(i0 - 1 + k, 0), len(src) - 1)] for k in range(4)]
        out.append(sum(c * v for c, v in zip(coeffs, taps, strict=True)))
    return np.stack(out)


def _np_pos_embed(pos, h, w, cfg):
    g, off = cfg.pretrain_grid, cfg.interpolate_offset
    if (h, w) == (g, g):
        return pos
    grid = pos[0, 1:].reshape(g, g, -1).astype(np.float64)
    grid = _torch_bicubic_1d(grid, h, (h + off) / g)  # rows (DINOv2's "w0")
    grid = _torch_bicubic_1d(grid.transpose(1, 0, 2), w, (w + off) / g).transpose(1, 0, 2)
    return np.concatenate([pos[:, :1], grid.reshape(1, h * w, -1)], axis=1)


def _np_vit(images, sd, cfg):
    """DINOv2 forward_features on [B, H, W, 3] images: (patch tokens [B, h, w, D], cls [B, D])."""
    b, hh, ww, _ = images.shape
    p, d = cfg.patch_size, cfg.embed_dim
    h, w = hh // p, ww // p
    patches = images.astype(np.float64).reshape(b, h, p, w, p, 3)
    x = np.einsum("birjsc,dcrs->bijd", patches, sd["patch_embed.proj.weight"])
    x = x.reshape(b, h * w, d) + sd["patch_embed.proj.bias"]
    x = np.concatenate([np.broadcast_to(sd["cls_token"], (b, 1, d)), x], axis=1)
    x = x + _np_pos_embed(sd["pos_embed"], h, w, cfg)
    for i in range(cfg.depth):
        x = _np_block(x, sd, f"blocks.{i}.", cfg)
    x = _np_layer_norm(x, sd, "norm", cfg.layer_norm_eps)
    return x[:, 1:].reshape(b, h, w, d), x[:, 0]


def _images(seed: int, shape: tuple[int, ...]) -> np.ndarray:
    return np.random.default_rng(seed).normal(size=shape).astype(np.float32)


# ----- ViT -----


def test_vit_shapes_finite_and_patch_multiple_checked():
    model = DinoViT(TINY)
    x = jnp.asarray(_images(0, (2, 16, 24, 3)))  # 4 x 6 grid: interpolated embeddings
    variables = {"params": convert_state_dict(_random_state_dict(TINY, seed=0), TINY)}
    out = jax.jit(model.apply)(variables, x)
    assert out.patch_tokens.shape == (2, 4, 6, 32)
    assert out.cls_token.shape == (2, 32)
    assert np.isfinite(np.asarray(out.patch_tokens)).all()
    assert np.isfinite(np.asarray(out.cls_token)).all()
    with pytest.raises(ValueError, match="multiple of the patch size"):
        jax.eval_shape(model.apply, variables, x[:, :15])


def test_attention_and_block_match_numpy():
    sd = _random_state_dict(TINY, seed=1)
    params = convert_state_dict(sd, TINY)
    x = _images(2, (2, 5, TINY.embed_dim))
    attn = Attention(TINY.num_heads).apply({"params": params["blocks_0"]["attn"]}, x)
    np.testing.assert_allclose(attn, _np_attention(x, sd, "blocks.0.attn.", 4), atol=2e-5)
    block = Block(TINY).apply({"params": params["blocks_1"]}, x)
    np.testing.assert_allclose(block, _np_block(x, sd, "blocks.1.", TINY), atol=2e-5)


def test_pos_embed_identity_on_pretrain_grid_and_torch_bicubic_elsewhere():
    pos = jnp.asarray(_images(3, (1, 1 + 16, 8)))
    # Unchanged grid: DINOv2 returns the table itself (no offset-scaled resample).
    assert interpolate_pos_embed(pos, (4, 4)) is pos
    resized = interpolate_pos_embed(pos, (3, 7), offset=0.1)
    assert resized.shape == (1, 1 + 21, 8)
    np.testing.assert_array_equal(resized[:, 0], pos[:, 0])  # cls row kept
    cfg = ViTConfig(patch_size=4, embed_dim=8, depth=1, num_heads=1, pretrain_grid=4)
    np.testing.assert_allclose(resized, _np_pos_embed(np.asarray(pos), 3, 7, cfg), atol=1e-5)
    # Rows sum to 1 (clamped borders), so a constant table stays constant; 37 -> 7 is
    # the real 518 px -> 98 px case.
    w = bicubic_resize_matrix(37, 7, 0.1)
    np.testing.assert_allclose(w.sum(1), 1.0, atol=1e-12)
    np.testing.assert_allclose(w @ np.arange(37.0), _torch_bicubic_1d(np.arange(37.0), 7, 7.1 / 37))
    # Same size, offset 0: scale 1, every source coordinate is integral (t = 0) and the
    # A = -0.75 taps there are (cc2(1), cc1(0), cc1(1), cc2(2)) = (0, 1, 0, 0): identity.
    np.testing.assert_array_equal(bicubic_resize_matrix(4, 4, 0.0), np.eye(4))


# ----- weights -----


def test_state_dict_names_match_official_for_vit_s14():
    assert expected_state_dict_shapes(vit_s14()) == _official_shapes(vit_s14())
    assert expected_state_dict_shapes(TINY) == _official_shapes(TINY)


def test_loader_round_trip_matches_numpy_forward(tmp_path):
    sd = _random_state_dict(TINY, seed=4)
    path = tmp_path / "tiny.safetensors"
    save_file(sd, str(path))
    params = load_dinov2_params(path, TINY)
    back = params_to_state_dict(params)
    assert set(back) == set(sd)
    for key in sd:
        np.testing.assert_array_equal(back[key], sd[key], err_msg=key)
    x = _images(5, (2, 16, 24, 3))  # 4 x 6 grid from the 4 x 4 table: interpolation too
    out = DinoViT(TINY).apply({"params": params}, jnp.asarray(x))
    ref_tokens, ref_cls = _np_vit(x, sd, TINY)
    np.testing.assert_allclose(out.patch_tokens, ref_tokens, atol=5e-5)
    np.testing.assert_allclose(out.cls_token, ref_cls, atol=5e-5)


def test_bad_state_dicts_name_the_key():
    sd = _random_state_dict(TINY, seed=6)
    bad = dict(sd, **{"blocks.1.attn.qkv.weight": np.zeros((96, 31), np.float32)})
    with pytest.raises(ValueError, match=r"'blocks\.1\.attn\.qkv\.weight' has shape \(96, 31\)"):
        convert_state_dict(bad, TINY)
    missing = {k: v for k, v in sd.items() if k != "blocks.0.ls2.gamma"}
    with pytest.raises(ValueError, match=r"missing keys \['blocks\.0\.ls2\.gamma'\]"):
        convert_state_dict(missing, TINY)
    with pytest.raises(ValueError, match="register_tokens"):
        convert_state_dict(dict(sd, register_tokens=np.zeros((1, 4, 32))), TINY)
    # timm checkpoints drop the forward-unused mask token: zero-filled.
    no_mask = {k: v for k, v in sd.items() if k != "mask_token"}
    np.testing.assert_array_equal(convert_state_dict(no_mask, TINY)["mask_token"], 0.0)


def test_missing_weights_file_names_path_and_how_to_get_it(tmp_path, monkeypatch):
    absent = tmp_path / "nowhere" / "dinov2_vits14.safetensors"
    with pytest.raises(FileNotFoundError, match="dinov2_vits14_pretrain.pth") as err:
        load_dinov2_params(absent)
    assert str(absent) in str(err.value) and "convert" in str(err.value)
    monkeypatch.setenv(ENV_VAR, str(absent))
    with pytest.raises(FileNotFoundError, match=str(absent)):
        load_dinov2_params()


def test_cli_converts_without_torch_and_explains_pth_needs_it(tmp_path, monkeypatch, capsys):
    sd = _random_state_dict(vit_s14(), seed=7)
    src, dst = tmp_path / "in.safetensors", tmp_path / "out" / "w.safetensors"
    save_file(sd, str(src))
    assert main(["convert", str(src), str(dst)]) == 0
    assert "wrote" in capsys.readouterr().out
    params = load_dinov2_params(dst)
    np.testing.assert_array_equal(params["pos_embed"], sd["pos_embed"])
    pth = tmp_path / "dinov2_vits14_pretrain.pth"
    pth.write_bytes(b"not read")
    monkeypatch.setitem(sys.modules, "torch", None)  # import torch -> ImportError
    assert main(["convert", str(pth), str(tmp_path / "x.safetensors")]) == 1
    assert "needs torch" in capsys.readouterr().err
    assert not (tmp_path / "x.safetensors").exists()
    with pytest.raises(ValueError, match="convert it first"):
        load_dinov2_params(pth)


# ----- projection head and frozen encoder -----


@pytest.fixture(scope="module")
def tiny_encoder():
    """A tiny FrozenDinoEncoder, its uint8 images and params (ViT from a random state dict)."""
    encoder = FrozenDinoEncoder(vit=TINY, head=TINY_HEAD, image_size=16)
    images = jnp.asarray(np.random.default_rng(8).integers(0, 256, (2, 12, 12, 3)), jnp.uint8)
    head = SpatialProjectionHead(TINY_HEAD)
    # One jitted head init instead of encoder.init: eager init compiles op by op (slow on CPU).
    head_params = jax.jit(head.init)(jax.random.key(1), jnp.zeros((1, 4, 4, 32)))["params"]
    params = {
        "frozen_vit": convert_state_dict(_random_state_dict(TINY, 10), TINY),
        "head": head_params,
    }
    # ... and it is exactly the structure encoder.init makes (traced, not run).
    shapes = jax.eval_shape(encoder.init, jax.random.key(1), images)["params"]
    as_shapes = lambda tree: jax.tree_util.tree_map(lambda a: (a.shape, a.dtype), tree)  # noqa: E731
    assert as_shapes(shapes) == as_shapes(params)
    return encoder, images, params


def test_head_soft_argmax_of_one_hot_map(tiny_encoder):
    head = SpatialProjectionHead(TINY_HEAD)
    params = dict(tiny_encoder[2]["head"])
    # Zero the residual branch's last GroupNorm: block(x) = relu(x + 0) = x for x >= 0.
    params["block"] = dict(params["block"])
    params["block"]["norm3"] = jax.tree_util.tree_map(jnp.zeros_like, params["block"]["norm3"])
    kp_fn = jax.jit(lambda t: head.apply({"params": params}, t, method=head.keypoints))
    # Channel 7 peaks at row 2, column 1 of a 3 x 5 grid: x = -1 + 2 * 1 / 4 = -0.5,
    # y = -1 + 2 * 2 / 2 = 1 (spatial.py convention, x over columns).
    tokens = np.zeros((2, 3, 5, 32), np.float32)
    tokens[0, 2, 1, 7] = 1e4
    # A soft peak a = 2 (example 1): Eq. 3 gives p = e^a / (e^a + 14) there and
    # q = 1 / (e^a + 14) elsewhere; the grid's coordinates sum to 0, so Eq. 4
    # gives (p - q) * (x_c, y_c).
    tokens[1, 2, 1, 7] = 2.0
    p, q = math.exp(2) / (math.exp(2) + 14), 1 / (math.exp(2) + 14)
    kp = np.asarray(kp_fn(jnp.asarray(tokens)))
    assert kp.shape == (2, 32, 2)
    np.testing.assert_allclose(kp[0, 7], [-0.5, 1.0], atol=1e-6)
    np.testing.assert_allclose(kp[1, 7], [(p - q) * -0.5, (p - q) * 1.0], atol=1e-6)
    np.testing.assert_allclose(np.delete(kp, 7, axis=1), 0.0, atol=1e-6)  # flat maps: centre


def test_frozen_encoder_gradients_zero_for_backbone_only(tiny_encoder):
    encoder, images, params = tiny_encoder
    for lead in ((), (2,), (3, 2)):  # any leading dims (traced only)
        shaped = jax.ShapeDtypeStruct((*lead, 12, 12, 3), jnp.uint8)
        assert jax.eval_shape(encoder.apply, {"params": params}, shaped).shape == (*lead, 8)

    def loss_fn(p):
        return jnp.sum(encoder.apply({"params": p}, images) ** 2)

    grads = jax.jit(jax.grad(loss_fn))(params)
    for leaf in jax.tree_util.tree_leaves(grads["frozen_vit"]):
        assert not np.any(np.asarray(leaf)), "frozen backbone got a gradient"
    head_leaves = jax.tree_util.tree_flatten_with_path(grads["head"])[0]
    for path, leaf in head_leaves:
        assert np.any(np.asarray(leaf)), f"head leaf {jax.tree_util.keystr(path)} got no gradient"
    # The mask is True exactly for the head; an optimiser step moves only the head.
    mask = trainable_mask(params)
    assert all(jax.tree_util.tree_leaves(mask["head"]))
    assert not any(jax.tree_util.tree_leaves(mask["frozen_vit"]))
    labels = jax.tree_util.tree_map(lambda m: "train" if m else "frozen", mask)
    tx = optax.multi_transform({"train": optax.adam(1e-2), "frozen": optax.set_to_zero()}, labels)
    step = jax.jit(lambda g, p: optax.apply_updates(p, tx.update(g, tx.init(p), p)[0]))
    new = step(grads, params)
    jax.tree_util.tree_map(np.testing.assert_array_equal, new["frozen_vit"], params["frozen_vit"])
    assert not np.allclose(new["head"]["proj"]["kernel"], params["head"]["proj"]["kernel"])


def test_pretrained_backbone_swapped_in(tiny_encoder):
    encoder, images, params = tiny_encoder
    pretrained = convert_state_dict(_random_state_dict(TINY, seed=9), TINY)
    policy = {"params": {"cam0": params, "cam1": params, "unet": {"w": jnp.ones(3)}}}
    swapped = with_pretrained_backbone(policy, pretrained)
    for cam in ("cam0", "cam1"):
        assert swapped["params"][cam]["frozen_vit"] is pretrained
        same = jax.tree_util.tree_map(
            lambda a, b: a is b, swapped["params"][cam]["head"], params["head"]
        )
        assert all(jax.tree_util.tree_leaves(same))
    assert trainable_mask(swapped)["params"]["unet"]["w"]  # rest of a policy still trains
    other = convert_state_dict(_random_state_dict(vit_s14(), seed=9))
    with pytest.raises(ValueError, match="cam0/frozen_vit"):
        with_pretrained_backbone(policy, other)


def test_image_size_resolution():
    assert resolve_image_size((96, 96), None, 14) == (98, 98)
    assert resolve_image_size((96, 128), 224, 14) == (224, 224)
    with pytest.raises(ValueError, match="multiples of the patch size"):
        resolve_image_size((96, 96), 100, 14)


def test_vit_s14_parameter_counts_without_allocating():
    # Independent count of dinov2_vits14 (D = 384, 12 blocks, MLP 1536, 37 x 37 + 1 positions):
    d, m, p = 384, 1536, 14
    per_block = 4 * d + (d * 3 * d + 3 * d) + (d * d + d) + 2 * d + (d * m + m) + (m * d + d)
    expected = (3 * p * p * d + d) + d + (37 * 37 + 1) * d + d + 12 * per_block + 2 * d
    assert expected == 22_056_576  # = the strict official state dict (incl. mask_token)
    shapes = jax.eval_shape(
        DinoViT(vit_s14()).init,
        jax.random.key(0),
        jax.ShapeDtypeStruct((1, 224, 224, 3), jnp.float32),
    )
    assert count_params(shapes["params"]) == (expected, expected)  # alone, no mask -> all trainable
    encoder = FrozenDinoEncoder(image_size=224)
    shapes = jax.eval_shape(
        encoder.init, jax.random.key(0), jax.ShapeDtypeStruct((2, 96, 96, 3), jnp.uint8)
    )
    # Head: 1x1 384->96, 3x3 96->96, 1x1 96->384 (bias-free), 3 GroupNorms, Dense 768->256.
    head = 384 * 96 + 9 * 96 * 96 + 96 * 384 + 2 * (96 + 96 + 384) + 768 * 256 + 256
    assert head == 354_688  # DINOv2-DP Table I: P_L = 0.361M
    assert count_params(shapes["params"]) == (expected + head, head)
