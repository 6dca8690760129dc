"""Spatial projection head on a frozen DINOv2 backbone (DINOv2-DP Sec. II-C, Fig. 2).

``FrozenDinoEncoder`` = ``p_psi(h_phi(image))``: the frozen DINOv2 ViT ``h_phi``
(``vit.DinoViT``, run under ``jax.lax.stop_gradient``) gives patch tokens on
their ``h x w`` grid; the trainable head ``p_psi`` applies a residual
bottleneck block (1x1 down, 3x3, 1x1 up, GroupNorm, skip; He et al., 2016),
a spatial soft-argmax giving one ``(x, y)`` keypoint per channel (Eq. 3-4,
``spatial.SpatialSoftmax``) and a linear projection to the policy's
observation features ``O``.

Only the head is learned: ``trainable_mask(params)`` marks it for
``optax.masked`` / ``optax.multi_transform``; the backbone's pretrained
weights come from ``dinov2_weights.load_dinov2_params`` and are put in place
with ``with_pretrained_backbone``.
"""

import dataclasses
import math
from collections.abc import Mapping
from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp

from mjxrobust.nets.cnn import flatten_leading, to_float_image
from mjxrobust.nets.resnet import group_norm
from mjxrobust.nets.spatial import SpatialSoftmax
from mjxrobust.nets.vit import DinoViT, ViTConfig, vit_s14

# Name of the frozen ViT submodule; trainable_mask keys on it at any depth.
BACKBONE_NAME = "frozen_vit"

# ImageNet statistics DINOv2 was trained with (torchvision's Normalize).
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


@dataclasses.dataclass(frozen=True)
class HeadConfig:
    """Sizes of the spatial projection head.

    Attributes:
      out_dim: features of the projected observation (the Dense after Eq. 4).
      bottleneck_dim: width of the bottleneck's 1x1/3x3 convs; None uses
        ``D // 4`` (ResNet's bottleneck ratio), 96 for ViT-S.
      num_keypoints: None keeps one keypoint per token channel (Fig. 2: ``D``
        keypoints); an int adds SpatialSoftmax's 1x1 conv to that many maps.
      temperature: softmax temperature of Eq. 3 (1 is the paper's form).
      learnable_temperature: learn ``log(temperature)``.
    """

    out_dim: int = 256
    bottleneck_dim: int | None = None
    num_keypoints: int | None = None
    temperature: float = 1.0
    learnable_temperature: bool = False


def resolve_image_size(
    image_hw: tuple[int, int], image_size: int | tuple[int, int] | None, patch_size: int
) -> tuple[int, int]:
    """The (H, W) the ViT sees: ``image_size``, or the input rounded to the patch size.

    Args:
      image_hw: (H, W) of the incoming images.
      image_size: target size (an int is square); None rounds each side to the
        nearest multiple of ``patch_size`` (at least one patch), e.g. 96 -> 98.
      patch_size: the ViT's patch side.

    Returns:
      (H', W'), both multiples of ``patch_size``.
    """
    if image_size is None:
        return tuple(max(patch_size, patch_size * round(s / patch_size)) for s in image_hw)
    size = (image_size, image_size) if isinstance(image_size, int) else tuple(image_size)
    if len(size) != 2 or any(s < patch_size or s % patch_size for s in size):
        raise ValueError(
            f"image_size must be (H, W) multiples of the patch size {patch_size}; got {image_size}"
        )
    return size


def preprocess_images(images: jax.Array, size_hw: tuple[int, int]) -> jax.Array:
    """uint8 (or [0, 1] float) images -> resized, ImageNet-normalised floats.

    Args:
      images: [B, H, W, 3] uint8 pixels or floats in [0, 1].
      size_hw: output (H', W'); a different size is reached by bilinear
        resizing (antialiased when shrinking).

    Returns:
      [B, H', W', 3] float32 ``(x - mean) / std`` per channel.
    """
    x = to_float_image(images)
    if tuple(x.shape[1:3]) != tuple(size_hw):
        x = jax.image.resize(x, (x.shape[0], *size_hw, 3), method="bilinear", antialias=True)
    mean = jnp.asarray(IMAGENET_MEAN, jnp.float32)
    std = jnp.asarray(IMAGENET_STD, jnp.float32)
    return (x - mean) / std


class BottleneckBlock(nn.Module):
    """Residual bottleneck: 1x1 down, 3x3, 1x1 up, each with GroupNorm, plus the skip.

    ``relu(x + GN(conv1x1(relu(GN(conv3x3(relu(GN(conv1x1(x)))))))))``; the skip
    keeps DINOv2's features while the compressed 3x3 path adapts them (Fig. 2).
    GroupNorm uses ``channels // 16`` groups, as ``resnet.group_norm``.

    Attributes:
      bottleneck_dim: width of the compressed path (a multiple of 16); None
        uses ``D // 4``, ResNet's bottleneck ratio.
    """

    bottleneck_dim: int | None = None

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        """Maps [B, h, w, D] to [B, h, w, D]."""
        d = x.shape[-1]
        m = self.bottleneck_dim or d // 4
        conv = lambda c, k, name: nn.Conv(c, (k, k), padding="SAME", use_bias=False, name=name)  # noqa: E731
        y = nn.relu(group_norm(m, "norm1")(conv(m, 1, "conv1")(x)))
        y = nn.relu(group_norm(m, "norm2")(conv(m, 3, "conv2")(y)))
        y = group_norm(d, "norm3")(conv(d, 1, "conv3")(y))
        return nn.relu(x + y)


def tokens_to_grid(tokens: jax.Array, grid_hw: tuple[int, int] | None = None) -> jax.Array:
    """Restores the spatial layout of patch tokens (Fig. 2's initial reshape).

    Args:
      tokens: [B, h, w, D] (returned as is) or [B, h * w, D] row-major tokens.
      grid_hw: (h, w) for 3-D tokens; None assumes a square grid.

    Returns:
      [B, h, w, D] tokens.
    """
    if tokens.ndim == 4:
        return tokens
    if tokens.ndim != 3:
        raise ValueError(f"tokens must be [B, N, D] or [B, h, w, D]; got {tokens.shape}")
    b, n, d = tokens.shape
    if grid_hw is None:
        side = math.isqrt(n)
        if side * side != n:
            raise ValueError(f"{n} tokens are not a square grid; pass grid_hw")
        grid_hw = (side, side)
    if grid_hw[0] * grid_hw[1] != n:
        raise ValueError(f"grid {grid_hw} does not hold {n} tokens")
    return tokens.reshape(b, *grid_hw, d)


class SpatialProjectionHead(nn.Module):
    """DINOv2-DP's projection head ``p_psi`` (Fig. 2): bottleneck, soft-argmax, linear.

    Attributes:
      config: the head sizes.
    """

    config: HeadConfig = dataclasses.field(default_factory=HeadConfig)

    def setup(self) -> None:
        """Builds the bottleneck, the spatial soft-argmax and the projection."""
        cfg = self.config
        self.block = BottleneckBlock(cfg.bottleneck_dim)
        self.spatial_softmax = SpatialSoftmax(
            num_keypoints=cfg.num_keypoints,
            temperature=cfg.temperature,
            learnable_temperature=cfg.learnable_temperature,
        )
        self.proj = nn.Dense(cfg.out_dim)

    def keypoints(self, tokens: jax.Array) -> jax.Array:
        """Per-channel soft-argmax keypoints, Eq. 3-4.

        Args:
          tokens: [B, h, w, D] patch tokens (or [B, h * w, D] on a square grid).

        Returns:
          [B, K, 2] keypoints ``(x, y)`` in [-1, 1] (``spatial`` module's convention;
          K = D unless ``num_keypoints`` is set).
        """
        grid = tokens_to_grid(tokens)
        flat = self.spatial_softmax(self.block(grid))
        return flat.reshape(flat.shape[0], -1, 2)

    def __call__(self, tokens: jax.Array) -> jax.Array:
        """Projects patch tokens to observation features.

        Args:
          tokens: [B, h, w, D] patch tokens (or [B, h * w, D] on a square grid).

        Returns:
          [B, out_dim] features (the keypoints of Eq. 4, linearly projected).
        """
        kp = self.keypoints(tokens)
        return self.proj(kp.reshape(kp.shape[0], -1))


class FrozenDinoEncoder(nn.Module):
    """Image encoder of DINOv2-DP: frozen DINOv2 ViT + trainable spatial projection head.

    uint8 images are scaled to [0, 1], resized to a multiple of the patch size
    and ImageNet-normalised; the ViT runs under ``jax.lax.stop_gradient`` so
    its parameters get exactly zero gradient (and XLA drops its backward pass);
    the head maps its patch tokens to ``head.out_dim`` features.

    Attributes:
      vit: backbone sizes (``vit_s14()`` for the pretrained weights).
      head: projection-head sizes.
      image_size: the ViT's input (H, W) (an int is square), each a multiple of
        the patch size, e.g. 224; None rounds the incoming size to the nearest
        multiple (96 -> 98).
      dtype: compute dtype of the backbone (e.g. ``jnp.bfloat16`` on GPU).
    """

    vit: ViTConfig = dataclasses.field(default_factory=vit_s14)
    head: HeadConfig = dataclasses.field(default_factory=HeadConfig)
    image_size: int | tuple[int, int] | None = None
    dtype: Any = jnp.float32

    def setup(self) -> None:
        """Builds the frozen backbone and the head."""
        self.backbone = DinoViT(self.vit, dtype=self.dtype, name=BACKBONE_NAME)
        self.projection = SpatialProjectionHead(self.head, name="head")

    def patch_tokens(self, images: jax.Array) -> jax.Array:
        """Frozen DINOv2 patch tokens.

        Args:
          images: [..., H, W, 3] uint8 (or float in [0, 1]) images.

        Returns:
          [..., h, w, D] float32 tokens, gradient-stopped.
        """
        x, lead = flatten_leading(images[None] if images.ndim == 3 else images)
        lead = lead[1:] if images.ndim == 3 else lead
        size = resolve_image_size(x.shape[1:3], self.image_size, self.vit.patch_size)
        tokens = self.backbone(preprocess_images(x, size)).patch_tokens
        tokens = jax.lax.stop_gradient(tokens.astype(jnp.float32))
        return tokens.reshape(*lead, *tokens.shape[1:])

    def keypoints(self, images: jax.Array) -> jax.Array:
        """Soft-argmax keypoints (Eq. 4), e.g. to reproject as in Fig. 4.

        Args:
          images: [..., H, W, 3] images.

        Returns:
          [..., K, 2] keypoints ``(x, y)`` in [-1, 1] over the patch grid.
        """
        tokens = self.patch_tokens(images)
        lead = tokens.shape[:-3]
        kp = self.projection.keypoints(tokens.reshape(-1, *tokens.shape[-3:]))
        return kp.reshape(*lead, *kp.shape[1:])

    def __call__(self, images: jax.Array) -> jax.Array:
        """Encodes images to observation features.

        Args:
          images: [..., H, W, 3] uint8 (or float in [0, 1]) images.

        Returns:
          [..., head.out_dim] float32 features.
        """
        tokens = self.patch_tokens(images)
        lead = tokens.shape[:-3]
        out = self.projection(tokens.reshape(-1, *tokens.shape[-3:]))
        return out.reshape(*lead, out.shape[-1])


def _path_names(path: tuple[Any, ...]) -> tuple[str, ...]:
    """Dict keys of a pytree path (other entries as strings)."""
    return tuple(str(getattr(k, "key", k)) for k in path)


def trainable_mask(params: Any) -> Any:
    """Which leaves train: False under any frozen ViT (``BACKBONE_NAME``), True elsewhere.

    For a ``FrozenDinoEncoder``'s params this is True exactly for the head; in
    a larger policy whose params nest encoders, everything but the frozen
    backbones stays trainable. Use as ``optax.masked(opt, trainable_mask(p))``
    or to label ``optax.multi_transform`` groups.

    Args:
      params: a params pytree (with or without the outer ``{"params": ...}``).

    Returns:
      The same structure with bool leaves.
    """
    return jax.tree_util.tree_map_with_path(
        lambda path, _: BACKBONE_NAME not in _path_names(path), params
    )


def count_params(params: Any, mask: Any | None = None) -> tuple[int, int]:
    """Total and learnable parameter counts (DINOv2-DP Table I's P_T and P_L).

    Args:
      params: a params pytree; ``jax.ShapeDtypeStruct`` leaves work, so the
        output of ``jax.eval_shape(model.init, ...)`` needs no allocation.
      mask: bool pytree of the same structure; None uses ``trainable_mask``.

    Returns:
      ``(total, learnable)`` scalar counts.
    """
    mask = trainable_mask(params) if mask is None else mask
    total = sum(math.prod(leaf.shape) for leaf in jax.tree_util.tree_leaves(params))
    learnable = jax.tree_util.tree_map(
        lambda leaf, m: math.prod(leaf.shape) * bool(m), params, mask
    )
    return total, sum(jax.tree_util.tree_leaves(learnable))


def with_pretrained_backbone(params: Mapping[str, Any], backbone: Mapping[str, Any]) -> dict:
    """Puts pretrained ViT params in place of every ``BACKBONE_NAME`` subtree.

    Works on one encoder's params or on a policy's params nesting several
    encoders (one per camera); each frozen ViT gets the same weights.

    Args:
      params: the initialised params (with or without the outer ``"params"``).
      backbone: ``DinoViT`` params, e.g. ``dinov2_weights.load_dinov2_params()``.

    Returns:
      A new params dict.

    Raises:
      ValueError: no backbone found, or a structure/shape mismatch (named).
    """
    want = jax.tree_util.tree_map(lambda x: tuple(x.shape), dict(backbone))
    found = []

    def swap(node: Any, where: tuple[str, ...]) -> Any:
        if not isinstance(node, Mapping):
            return node
        out = {}
        for key, value in node.items():
            if key == BACKBONE_NAME:
                have = jax.tree_util.tree_map(lambda x: tuple(x.shape), dict(value))
                if have != want:
                    raise ValueError(
                        f"backbone at {'/'.join((*where, key))} does not match the pretrained "
                        "params (different ViT config?)"
                    )
                found.append(key)
                out[key] = backbone
            else:
                out[key] = swap(value, (*where, key))
        return out

    new = swap(params, ())
    if not found:
        raise ValueError(f"no {BACKBONE_NAME!r} subtree in params")
    return new
