"""DINOv2 vision transformer (ViT-S/14 by default) in flax.linen.

Matches ``dinov2.models.vision_transformer.DinoVisionTransformer`` as built by
the official hub entry ``dinov2_vits14`` (Oquab et al., 2023), the frozen
backbone ``h_phi`` of DINOv2-DP Sec. II-B:

* 14x14/14 patch-embedding conv, a ``cls`` token, learned position embeddings
  for the 518 px pre-training grid (37 x 37 patches + 1), bicubically resized
  to the input's patch grid exactly as DINOv2's ``interpolate_pos_encoding``;
* ``depth`` pre-norm blocks ``x + ls1(attn(norm1(x)))``, ``x + ls2(mlp(norm2(x)))``
  with LayerScale, exact (erf) GELU, biased qkv/proj/fc layers, LayerNorm eps 1e-6;
* a final LayerNorm; no register tokens, no classifier head.

The module also holds DINOv2's ``mask_token`` (used only by iBOT masking in
pre-training, never in this forward pass) so that its parameters mirror the
official checkpoint one to one: 22,056,576 scalars for ViT-S/14.

Images are channels-last ``[B, H, W, 3]``, already ImageNet-normalised floats,
with ``H`` and ``W`` multiples of the patch size (``FrozenDinoEncoder`` in
``projection.py`` does the uint8 -> normalised, resized input).
"""

import dataclasses
import functools
import math
from typing import Any, NamedTuple

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

# PyTorch's bicubic kernel parameter (upsample_bicubic2d); Keys' -0.5 differs.
_TORCH_CUBIC_A = -0.75

# timm/DINOv2 initialise linear layers with trunc_normal(std=0.02), biases zero.
_dense_init = nn.initializers.truncated_normal(0.02)


@dataclasses.dataclass(frozen=True)
class ViTConfig:
    """Sizes of a DINOv2 ViT (defaults: ViT-S/14).

    Attributes:
      patch_size: side of the square patches, in pixels.
      embed_dim: token width D.
      depth: number of transformer blocks.
      num_heads: attention heads; must divide ``embed_dim``.
      mlp_ratio: MLP hidden width as a multiple of ``embed_dim``.
      pretrain_grid: side M of the square patch grid the position embeddings
        were learned on (518 px / 14 = 37 for DINOv2); ``pos_embed`` holds
        ``1 + M * M`` rows.
      layer_norm_eps: epsilon of every LayerNorm.
      interpolate_offset: DINOv2's ``interpolate_offset``: the bicubic resize
        uses the scale factor ``(g + offset) / M`` rather than ``g / M``; 0
        resizes to the output size instead.
      layerscale_init: initial LayerScale ``gamma`` (the hub's ``init_values``).
    """

    patch_size: int = 14
    embed_dim: int = 384
    depth: int = 12
    num_heads: int = 6
    mlp_ratio: float = 4.0
    pretrain_grid: int = 37
    layer_norm_eps: float = 1e-6
    interpolate_offset: float = 0.1
    layerscale_init: float = 1.0

    def __post_init__(self) -> None:
        if self.embed_dim % self.num_heads:
            raise ValueError(
                f"num_heads ({self.num_heads}) must divide embed_dim ({self.embed_dim})"
            )
        for name in ("patch_size", "embed_dim", "depth", "num_heads", "pretrain_grid"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1; got {getattr(self, name)}")

    @property
    def mlp_dim(self) -> int:
        """Hidden width of the block MLP (``int(embed_dim * mlp_ratio)``, as DINOv2)."""
        return int(self.embed_dim * self.mlp_ratio)

    @property
    def num_pos_tokens(self) -> int:
        """Rows of ``pos_embed``: one for ``cls`` plus the pre-training grid."""
        return 1 + self.pretrain_grid**2


def vit_s14() -> ViTConfig:
    """DINOv2 ViT-S/14 (``dinov2_vits14``): 384 wide, 12 blocks, 6 heads, 518 px grid."""
    return ViTConfig()


class ViTOutput(NamedTuple):
    """Final-norm tokens of the ViT (DINOv2's ``x_norm_patchtokens``/``x_norm_clstoken``)."""

    patch_tokens: jax.Array  # [B, h, w, D], h = H / patch, w = W / patch, row-major
    cls_token: jax.Array  # [B, D]


def _cubic_kernel(t: np.ndarray) -> np.ndarray:
    """PyTorch's bicubic convolution kernel (A = -0.75) at distances ``|t|``."""
    a, t = _TORCH_CUBIC_A, np.abs(t)
    near = ((a + 2.0) * t - (a + 3.0)) * t * t + 1.0
    far = ((a * t - 5.0 * a) * t + 8.0 * a) * t - 4.0 * a
    return np.where(t <= 1.0, near, np.where(t < 2.0, far, 0.0))


@functools.lru_cache(maxsize=64)
def bicubic_resize_matrix(in_size: int, out_size: int, offset: float) -> np.ndarray:
    """1-D resize weights equal to ``torch.nn.functional.interpolate(mode="bicubic")``.

    DINOv2 calls ``interpolate`` with ``scale_factor = (out + offset) / in``
    (``align_corners=False``, no antialias), so torch maps output pixel ``o``
    to the source coordinate ``(o + 0.5) / scale - 0.5`` and mixes the 4
    nearest source pixels with the A = -0.75 cubic kernel, clamping indices at
    the borders (so rows of the matrix sum to 1).

    Args:
      in_size: source length (the pre-training grid side M).
      out_size: target length (the input's patch-grid side).
      offset: DINOv2's ``interpolate_offset``; 0 means torch's ``size=`` form
        (scale ``out / in``).

    Returns:
      [out_size, in_size] float64 matrix ``W`` with ``resized = W @ source``.
    """
    scale = (out_size + offset) / in_size if offset else out_size / in_size
    src = (np.arange(out_size) + 0.5) / scale - 0.5
    base = np.floor(src)
    frac = src - base
    weights = np.zeros((out_size, in_size))
    for tap in (-1, 0, 1, 2):
        idx = np.clip(base + tap, 0, in_size - 1).astype(np.int64)
        np.add.at(weights, (np.arange(out_size), idx), _cubic_kernel(frac - tap))
    return weights


def interpolate_pos_embed(
    pos_embed: jax.Array, grid_hw: tuple[int, int], offset: float = 0.1
) -> jax.Array:
    """Resizes DINOv2's position embeddings to a patch grid (``interpolate_pos_encoding``).

    The ``cls`` row is kept; the ``M x M`` patch rows are resized bicubically,
    separably, along rows (to ``h``) then columns (to ``w``). As in DINOv2 the
    table is returned unchanged when the grid is the pre-training grid.

    Args:
      pos_embed: [1, 1 + M * M, D] learned embeddings (row-major grid).
      grid_hw: (h, w) patch grid of the input.
      offset: DINOv2's ``interpolate_offset``.

    Returns:
      [1, 1 + h * w, D] embeddings in ``pos_embed``'s dtype.
    """
    n = pos_embed.shape[1] - 1
    m = math.isqrt(n)
    if m * m != n:
        raise ValueError(f"pos_embed must hold 1 + M*M rows; got {pos_embed.shape[1]}")
    h, w = grid_hw
    if (h, w) == (m, m):
        return pos_embed
    dim = pos_embed.shape[-1]
    grid = pos_embed[0, 1:].astype(jnp.float32).reshape(m, m, dim)
    rows = jnp.asarray(bicubic_resize_matrix(m, h, offset), jnp.float32)
    cols = jnp.asarray(bicubic_resize_matrix(m, w, offset), jnp.float32)
    # HIGHEST: a resize, not a learned layer; keep it exact on TPU/GPU too.
    resized = jnp.einsum("hi,wj,ijd->hwd", rows, cols, grid, precision=jax.lax.Precision.HIGHEST)
    patch = resized.reshape(1, h * w, dim).astype(pos_embed.dtype)
    return jnp.concatenate([pos_embed[:, :1], patch], axis=1)


class LayerScale(nn.Module):
    """Per-channel scale ``x * gamma`` (CaiT LayerScale, DINOv2's ``ls1``/``ls2``).

    Attributes:
      init_value: initial value of every ``gamma`` entry.
    """

    init_value: float = 1.0

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        """Scales the last axis of ``x`` by the learned ``gamma`` [D]."""
        gamma = self.param("gamma", nn.initializers.constant(self.init_value), (x.shape[-1],))
        return x * gamma.astype(x.dtype)


class Attention(nn.Module):
    """Multi-head self-attention with one fused qkv projection (DINOv2 ``Attention``).

    ``softmax(q k^T / sqrt(d_head)) v`` per head, heads concatenated, then
    ``proj``. The qkv output is split as torch's ``reshape(B, N, 3, heads, d)``,
    so the fused kernel is the official ``qkv.weight`` transposed.

    Attributes:
      num_heads: number of heads.
      dtype: compute dtype (softmax always in float32).
    """

    num_heads: int
    dtype: Any = jnp.float32

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        """Attends over tokens.

        Args:
          x: [B, N, D] tokens.

        Returns:
          [B, N, D] tokens.
        """
        b, n, d = x.shape
        hd = d // self.num_heads
        qkv = nn.Dense(3 * d, kernel_init=_dense_init, dtype=self.dtype, name="qkv")(x)
        q, k, v = jnp.moveaxis(qkv.reshape(b, n, 3, self.num_heads, hd), 2, 0)
        logits = jnp.einsum("bqhd,bkhd->bhqk", q * hd**-0.5, k)
        weights = jax.nn.softmax(logits.astype(jnp.float32), axis=-1).astype(v.dtype)
        out = jnp.einsum("bhqk,bkhd->bqhd", weights, v).reshape(b, n, d)
        return nn.Dense(d, kernel_init=_dense_init, dtype=self.dtype, name="proj")(out)


class Mlp(nn.Module):
    """Two-layer MLP ``fc2(gelu(fc1(x)))`` with exact GELU (DINOv2 ``Mlp``).

    Attributes:
      hidden_dim: width of ``fc1``'s output.
      dtype: compute dtype.
    """

    hidden_dim: int
    dtype: Any = jnp.float32

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        """Maps [..., D] to [..., D]."""
        d = x.shape[-1]
        y = nn.Dense(self.hidden_dim, kernel_init=_dense_init, dtype=self.dtype, name="fc1")(x)
        # torch.nn.GELU() is the exact erf form, not the tanh approximation.
        y = nn.gelu(y, approximate=False)
        return nn.Dense(d, kernel_init=_dense_init, dtype=self.dtype, name="fc2")(y)


class Block(nn.Module):
    """Pre-norm transformer block with LayerScale (DINOv2 ``NestedTensorBlock``).

    Attributes:
      config: the ViT sizes.
      dtype: compute dtype.
    """

    config: ViTConfig
    dtype: Any = jnp.float32

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        """``x + ls1(attn(norm1(x)))`` then ``x + ls2(mlp(norm2(x)))`` on [B, N, D]."""
        cfg = self.config
        norm = functools.partial(
            nn.LayerNorm, epsilon=cfg.layer_norm_eps, use_fast_variance=False, dtype=self.dtype
        )
        y = Attention(cfg.num_heads, dtype=self.dtype, name="attn")(norm(name="norm1")(x))
        x = x + LayerScale(cfg.layerscale_init, name="ls1")(y)
        y = Mlp(cfg.mlp_dim, dtype=self.dtype, name="mlp")(norm(name="norm2")(x))
        return x + LayerScale(cfg.layerscale_init, name="ls2")(y)


class DinoViT(nn.Module):
    """DINOv2 ViT backbone: patch tokens and ``cls`` token after the final norm.

    Parameter names mirror the official state dict (see ``dinov2_weights``):
    ``patch_embed``, ``cls_token``, ``pos_embed``, ``mask_token``,
    ``blocks_{i}`` (``norm1``, ``attn/qkv``, ``attn/proj``, ``ls1``, ``norm2``,
    ``mlp/fc1``, ``mlp/fc2``, ``ls2``) and ``norm``.

    Attributes:
      config: the ViT sizes (``vit_s14()`` for the pretrained model).
      dtype: compute dtype (parameters stay float32).
    """

    config: ViTConfig = dataclasses.field(default_factory=vit_s14)
    dtype: Any = jnp.float32

    @nn.compact
    def __call__(self, images: jax.Array) -> ViTOutput:
        """Encodes images.

        Args:
          images: [B, H, W, 3] ImageNet-normalised floats; H and W multiples of
            ``config.patch_size``.

        Returns:
          ``ViTOutput(patch_tokens [B, H/p, W/p, D], cls_token [B, D])``.
        """
        cfg = self.config
        p, d = cfg.patch_size, cfg.embed_dim
        if images.ndim != 4 or images.shape[-1] != 3:
            raise ValueError(f"images must be [B, H, W, 3]; got shape {images.shape}")
        if images.shape[1] % p or images.shape[2] % p:
            raise ValueError(
                f"image size {images.shape[1:3]} is not a multiple of the patch size {p}; "
                "resize first (FrozenDinoEncoder does)"
            )
        x = nn.Conv(d, (p, p), strides=p, padding="VALID", dtype=self.dtype, name="patch_embed")(
            images
        )
        b, h, w, _ = x.shape
        cls = self.param("cls_token", nn.initializers.normal(1e-6), (1, 1, d))
        pos = self.param("pos_embed", _dense_init, (1, cfg.num_pos_tokens, d))
        # Unused here (iBOT masking only); kept so the params mirror the checkpoint.
        self.param("mask_token", nn.initializers.zeros, (1, d))
        x = jnp.concatenate(
            [jnp.broadcast_to(cls, (b, 1, d)).astype(x.dtype), x.reshape(b, -1, d)], 1
        )
        x = x + interpolate_pos_embed(pos, (h, w), cfg.interpolate_offset).astype(x.dtype)
        for i in range(cfg.depth):
            x = Block(cfg, dtype=self.dtype, name=f"blocks_{i}")(x)
        x = nn.LayerNorm(
            epsilon=cfg.layer_norm_eps, use_fast_variance=False, dtype=self.dtype, name="norm"
        )(x)
        return ViTOutput(patch_tokens=x[:, 1:].reshape(b, h, w, d), cls_token=x[:, 0])
