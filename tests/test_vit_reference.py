"""Oracle test: our DINOv2 ViT against the reference implementation in ``transformers``.

A small DINOv2 of ``transformers.FlaxDinov2Model`` (the Flax port of HF's ``Dinov2Model``,
which needs only jax/flax, no torch) with random weights is converted to the official
DINOv2 state-dict layout, saved as safetensors, loaded with ``load_dinov2_params`` and run
through ``DinoViT``; both must give the same final-norm patch and ``cls`` tokens.

``transformers`` is a test-only dependency (the ``test`` extra); the module is skipped
only for installs without that extra.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax.traverse_util import flatten_dict, unflatten_dict
from safetensors.numpy import save_file

from mjxrobust.nets.dinov2_weights import expected_state_dict_shapes, load_dinov2_params
from mjxrobust.nets.vit import DinoViT, ViTConfig

transformers = pytest.importorskip("transformers", reason="install the test extra: .[test]")

# 42 px images, 14 px patches: a 3 x 3 grid on both sides, so HF's position table (sized by
# image_size / patch_size) is ours (pretrain_grid = 3) and neither side interpolates it.
# Other grids are not compared: HF's Flax port resizes the table with
# jax.image.scale_and_translate(method="bicubic"), Keys' cubic (A = -0.5) with out-of-range
# taps dropped and renormalised, whereas DINOv2 (and ours) use torch's bicubic (A = -0.75,
# indices clamped); with these random weights the tokens then differ by about 0.2.
IMAGE_SIZE = 42
CONFIG = ViTConfig(
    patch_size=14, embed_dim=64, depth=2, num_heads=2, mlp_ratio=4.0, pretrain_grid=3
)
TOLERANCE = 1e-4


def _hf_config():
    """HF ``Dinov2Config`` with ``CONFIG``'s sizes and DINOv2 ViT-S/14's architecture choices."""
    return transformers.Dinov2Config(
        hidden_size=CONFIG.embed_dim,
        num_hidden_layers=CONFIG.depth,
        num_attention_heads=CONFIG.num_heads,
        mlp_ratio=int(CONFIG.mlp_ratio),
        patch_size=CONFIG.patch_size,
        image_size=IMAGE_SIZE,
        num_channels=3,
        hidden_act="gelu",  # ACT2FN["gelu"] is the exact erf GELU, as torch.nn.GELU()
        layer_norm_eps=CONFIG.layer_norm_eps,
        qkv_bias=True,
        # HF's Flax LayerScale multiplies its parameter by layerscale_value twice (at setup
        # and again), unlike the torch model; with 1.0 the parameter is the effective gamma.
        layerscale_value=1.0,
        use_swiglu_ffn=False,
        use_mask_token=True,
        hidden_dropout_prob=0.0,
        attention_probs_dropout_prob=0.0,
        drop_path_rate=0.0,
    )


def _random_hf_params(model, rng: np.random.Generator) -> dict[tuple[str, ...], np.ndarray]:
    """Random values for every leaf of the HF param tree, flattened by path.

    HF's initialiser leaves biases at 0, LayerNorm scales and LayerScale at 1 and
    kernels at std 0.02 / sqrt(fan_in); a wrong mapping of any of those would go
    unseen, so every leaf is redrawn: kernels ~ N(0, 1 / fan_in), LayerNorm scales
    and LayerScale ~ 1 + N(0, 0.2^2), biases ~ N(0, 0.1^2), tokens and positions ~ N(0, 0.5^2).
    """
    shapes = jax.eval_shape(
        model.module.init, jax.random.key(0), jnp.zeros((1, IMAGE_SIZE, IMAGE_SIZE, 3))
    )
    flat = flatten_dict(shapes["params"])
    out = {}
    for path, leaf in sorted(flat.items()):
        noise = rng.standard_normal(leaf.shape)
        if path[-1] == "kernel":
            out[path] = noise / np.sqrt(np.prod(leaf.shape[:-1]))
        elif path[-1] in ("scale", "lambda1"):
            out[path] = 1.0 + 0.2 * noise
        elif path[-1] == "bias":
            out[path] = 0.1 * noise
        else:  # cls_token, mask_token, position_embeddings
            out[path] = 0.5 * noise
    return {k: v.astype(np.float32) for k, v in out.items()}


def _linear(state: dict, name: str, kernel: np.ndarray, bias: np.ndarray) -> None:
    """torch ``Linear``: ``weight`` is the flax kernel transposed ([out, in])."""
    state[f"{name}.weight"], state[f"{name}.bias"] = kernel.T, bias


def hf_to_official_state_dict(flat: dict[tuple[str, ...], np.ndarray], depth: int) -> dict:
    """HF Flax DINOv2 params (flattened by path) -> official DINOv2 torch state dict."""
    emb = ("embeddings",)
    conv = emb + ("patch_embeddings", "projection")
    state = {
        "cls_token": flat[emb + ("cls_token",)],  # [1, 1, D]
        "mask_token": flat[emb + ("mask_token",)],  # [1, D]
        "pos_embed": flat[emb + ("position_embeddings",)],  # [1, 1 + M * M, D]
        # Conv2d weight OIHW = flax HWIO transposed.
        "patch_embed.proj.weight": flat[conv + ("kernel",)].transpose(3, 2, 0, 1),
        "patch_embed.proj.bias": flat[conv + ("bias",)],
        "norm.weight": flat[("layernorm", "scale")],
        "norm.bias": flat[("layernorm", "bias")],
    }
    for i in range(depth):
        hf, ours = ("encoder", "layer", str(i)), f"blocks.{i}"
        attn = hf + ("attention", "attention")
        # Fused qkv: output rows [q; k; v], each head-major, as DINOv2's reshape(B, N, 3, H, d).
        qkv = [flat[attn + (n, "kernel")] for n in ("query", "key", "value")]
        qkv_bias = [flat[attn + (n, "bias")] for n in ("query", "key", "value")]
        _linear(state, f"{ours}.attn.qkv", np.concatenate(qkv, 1), np.concatenate(qkv_bias))
        out = hf + ("attention", "output", "dense")
        _linear(state, f"{ours}.attn.proj", flat[out + ("kernel",)], flat[out + ("bias",)])
        for fc in ("fc1", "fc2"):
            mlp = hf + ("mlp", fc)
            _linear(state, f"{ours}.mlp.{fc}", flat[mlp + ("kernel",)], flat[mlp + ("bias",)])
        for norm in ("norm1", "norm2"):
            state[f"{ours}.{norm}.weight"] = flat[hf + (norm, "scale")]
            state[f"{ours}.{norm}.bias"] = flat[hf + (norm, "bias")]
        state[f"{ours}.ls1.gamma"] = flat[hf + ("layer_scale1", "lambda1")]
        state[f"{ours}.ls2.gamma"] = flat[hf + ("layer_scale2", "lambda1")]
    return {k: np.ascontiguousarray(v, np.float32) for k, v in state.items()}


def test_random_dinov2_from_transformers_gives_our_tokens(tmp_path):
    rng = np.random.default_rng(0)
    model = transformers.FlaxDinov2Model(_hf_config(), _do_init=False)
    flat = _random_hf_params(model, rng)
    state = hf_to_official_state_dict(flat, CONFIG.depth)
    want_shapes = expected_state_dict_shapes(CONFIG)
    assert {k: v.shape for k, v in state.items()} == want_shapes
    path = tmp_path / "tiny_dinov2.safetensors"
    save_file(state, str(path))
    params = load_dinov2_params(path, CONFIG)

    images = rng.standard_normal((2, IMAGE_SIZE, IMAGE_SIZE, 3), np.float32)  # [B, H, W, 3]
    ours = jax.jit(DinoViT(CONFIG).apply)({"params": params}, images)
    # HF takes NCHW pixel values (and transposes them back to NHWC inside).
    ref = model(jnp.transpose(images, (0, 3, 1, 2)), params=unflatten_dict(flat))
    grid = IMAGE_SIZE // CONFIG.patch_size
    ref_patch = np.asarray(ref.last_hidden_state[:, 1:]).reshape(2, grid, grid, CONFIG.embed_dim)
    ref_cls = np.asarray(ref.last_hidden_state[:, 0])

    assert ours.patch_tokens.shape == (2, grid, grid, CONFIG.embed_dim)
    patch_err = np.max(np.abs(np.asarray(ours.patch_tokens) - ref_patch))
    cls_err = np.max(np.abs(np.asarray(ours.cls_token) - ref_cls))
    print(f"max abs error: patch tokens {patch_err:.2e}, cls token {cls_err:.2e}")
    assert patch_err <= TOLERANCE
    assert cls_err <= TOLERANCE
    # Not vacuous: the tokens vary across patches and images at the scale of the tolerance x 1e3.
    assert np.std(ref_patch) > 1e3 * TOLERANCE
