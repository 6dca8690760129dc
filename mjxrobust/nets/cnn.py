"""Small convolutional image encoder, and the image-to-float conversion shared by encoders.

``ConvEncoder`` defaults to the SAC image encoder of the multi-view DeepMDP
paper (Sec. III-B): 4 conv layers with 32, 64, 128, 256 filters, the first with
stride 2, followed by a spatial soft-argmax. Filters, strides, normalisation and
head are all fields, so the same module also gives a flatten + dense encoder.
"""

from collections.abc import Sequence
from typing import Any, Literal

import flax.linen as nn
import jax
import jax.numpy as jnp

from mjxrobust.nets.spatial import SpatialSoftmax

Norm = Literal["layer", "group", "none"]
Head = Literal["spatial_softmax", "flatten"]


def to_float_image(images: jax.Array) -> jax.Array:
    """Converts images to float32 in [0, 1].

    Args:
      images: [..., H, W, 3] ``uint8`` pixels in [0, 255], or floats already in
        [0, 1] (passed through, cast to float32).

    Returns:
      [..., H, W, 3] float32 in [0, 1].
    """
    if images.dtype == jnp.uint8:
        return images.astype(jnp.float32) / 255.0
    return images.astype(jnp.float32)


def flatten_leading(images: jax.Array) -> tuple[jax.Array, tuple[int, ...]]:
    """Merges all leading dims of [..., H, W, C] into one batch dim.

    Args:
      images: [..., H, W, C] with at least one leading dim.

    Returns:
      ([B, H, W, C] images, the leading shape to restore with ``reshape``).
    """
    if images.ndim < 4:
        raise ValueError(f"images must be [..., H, W, C] with a batch dim; got {images.shape}")
    lead = images.shape[:-3]
    return images.reshape((-1, *images.shape[-3:])), lead


def make_norm(kind: Norm, channels: int, name: str, dtype: Any = jnp.float32) -> nn.Module | None:
    """Builds a per-layer normaliser for channels-last feature maps.

    Args:
      kind: "layer" (LayerNorm over channels per pixel), "group" (GroupNorm with
        ``max(1, channels // 16)`` groups) or "none".
      channels: number of channels of the features it will normalise.
      name: submodule name.
      dtype: output dtype (flax takes the statistics in float32 either way).

    Returns:
      The normaliser, or None for "none".
    """
    if kind == "layer":
        return nn.LayerNorm(dtype=dtype, name=name)
    if kind == "group":
        return nn.GroupNorm(num_groups=max(1, channels // 16), epsilon=1e-5, dtype=dtype, name=name)
    if kind == "none":
        return None
    raise ValueError(f"norm must be 'layer', 'group' or 'none'; got {kind!r}")


class ConvEncoder(nn.Module):
    """Conv stack -> (spatial soft-argmax | flatten) -> optional dense projection.

    Attributes:
      filters: output channels of each conv layer.
      strides: stride of each conv layer (same length as ``filters``).
      kernel_size: square kernel size of every conv layer.
      padding: flax conv padding ("SAME" or "VALID").
      norm: "layer", "group" or "none", applied after each conv, before SiLU.
      head: "spatial_softmax" ([B, 2K] keypoints) or "flatten" ([B, H'W'C']).
      num_keypoints: K for the spatial softmax head; None uses the last conv's
        channels as keypoint maps (K = filters[-1]).
      learnable_temperature: learn the spatial softmax temperature.
      out_dim: if set, a final Dense layer to this many features.
      dtype: compute dtype of the convs and norms (e.g. ``jnp.bfloat16`` for mixed
        precision on accelerators); parameters, the head and the output stay float32.
    """

    filters: Sequence[int] = (32, 64, 128, 256)
    strides: Sequence[int] = (2, 1, 1, 1)
    kernel_size: int = 3
    padding: str = "SAME"
    norm: Norm = "layer"
    head: Head = "spatial_softmax"
    num_keypoints: int | None = None
    learnable_temperature: bool = False
    out_dim: int | None = None
    dtype: Any = jnp.float32

    @nn.compact
    def __call__(self, images: jax.Array) -> jax.Array:
        """Encodes images.

        Args:
          images: [..., H, W, 3] uint8 (scaled to [0, 1] here) or float in [0, 1].

        Returns:
          [..., D] float32 features; D = out_dim, else 2K or H'W'C' by head.
        """
        if len(self.filters) != len(self.strides):
            raise ValueError(
                f"filters and strides must have the same length; got {len(self.filters)} "
                f"and {len(self.strides)}"
            )
        x, lead = flatten_leading(to_float_image(images))
        x = x.astype(self.dtype)
        for i, (features, stride) in enumerate(zip(self.filters, self.strides, strict=True)):
            k = (self.kernel_size, self.kernel_size)
            conv = nn.Conv(
                features, k, strides=stride, padding=self.padding, dtype=self.dtype, name=f"conv{i}"
            )
            norm = make_norm(self.norm, features, name=f"norm{i}", dtype=self.dtype)
            x = conv(x)
            x = nn.silu(x if norm is None else norm(x))
        x = self._head(x.astype(jnp.float32))
        if self.out_dim is not None:
            x = nn.Dense(self.out_dim, name="out")(x)
        return x.reshape((*lead, x.shape[-1]))

    def _head(self, x: jax.Array) -> jax.Array:
        if self.head == "spatial_softmax":
            return SpatialSoftmax(
                num_keypoints=self.num_keypoints,
                learnable_temperature=self.learnable_temperature,
                name="spatial_softmax",
            )(x)
        if self.head == "flatten":
            return x.reshape(x.shape[0], -1)
        raise ValueError(f"head must be 'spatial_softmax' or 'flatten'; got {self.head!r}")
