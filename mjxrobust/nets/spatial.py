"""Spatial soft-argmax keypoints (Finn et al., 2016; Diffusion Policy's encoder head).

Coordinate convention, shared by every keypoint in the package:

* ``x`` indexes image **columns** (width axis, left to right) and ``y`` indexes
  **rows** (height axis, top to bottom);
* both are normalised to ``[-1, 1]`` with the corner pixels' centres at the ends
  (``align_corners=True``): column ``c`` of ``W`` maps to ``-1 + 2 c / (W - 1)``,
  row ``r`` of ``H`` maps to ``-1 + 2 r / (H - 1)``. A singleton axis maps to 0.

This is the layout of robomimic's ``SpatialSoftmax`` (used by Diffusion Policy),
with keypoints ordered ``(x, y)``.
"""

import flax.linen as nn
import jax
import jax.numpy as jnp


def normalised_coords(size: int) -> jax.Array:
    """Pixel-centre coordinates of one image axis, normalised to [-1, 1].

    Args:
      size: number of pixels along the axis.

    Returns:
      [size] coordinates ``-1 + 2 i / (size - 1)``; ``[0.]`` when ``size == 1``.
    """
    if size == 1:
        return jnp.zeros((1,), jnp.float32)
    return jnp.linspace(-1.0, 1.0, size, dtype=jnp.float32)


def spatial_soft_argmax(features: jax.Array, temperature: float | jax.Array = 1.0) -> jax.Array:
    """Expected pixel position of each channel under a softmax over pixels.

    DINOv2-DP Eq. 3-4: ``s_kij = softmax_ij(a_kij / temperature)`` over the
    ``H * W`` pixels of channel ``k``, then ``f_k = (sum_ij s_kij x_j,
    sum_ij s_kij y_i)`` with the normalised coordinates of the module docstring.

    Args:
      features: [B, H, W, K] feature maps (channels last).
      temperature: positive scalar (or broadcastable to [K]); lower is sharper.

    Returns:
      [B, K, 2] keypoints ``(x, y)`` in [-1, 1], computed in float32.
    """
    if features.ndim != 4:
        raise ValueError(f"features must be [B, H, W, K]; got shape {features.shape}")
    b, h, w, k = features.shape
    logits = features.astype(jnp.float32) / temperature
    probs = jax.nn.softmax(logits.reshape(b, h * w, k), axis=1).reshape(b, h, w, k)
    x = jnp.einsum("bhwk,w->bk", probs, normalised_coords(w))
    y = jnp.einsum("bhwk,h->bk", probs, normalised_coords(h))
    return jnp.stack([x, y], axis=-1)


class SpatialSoftmax(nn.Module):
    """1x1 conv to K keypoint maps, spatial soft-argmax, flatten to [B, 2K].

    Attributes:
      num_keypoints: K, the number of keypoint maps made by a 1x1 conv; None
        keeps the input channels as keypoint maps (no conv).
      temperature: initial (or fixed) softmax temperature.
      learnable_temperature: learn ``log(temperature)`` as one scalar parameter.
    """

    num_keypoints: int | None = None
    temperature: float = 1.0
    learnable_temperature: bool = False

    @nn.compact
    def __call__(self, features: jax.Array) -> jax.Array:
        """Extracts keypoints.

        Args:
          features: [B, H, W, C] feature maps.

        Returns:
          [B, 2K] keypoints flattened as ``(x_1, y_1, x_2, y_2, ...)``.
        """
        if self.num_keypoints is not None:
            features = nn.Conv(self.num_keypoints, (1, 1), name="keypoint_conv")(features)
        temperature = jnp.asarray(self.temperature, jnp.float32)
        if self.learnable_temperature:
            log_t = self.param(
                "log_temperature", nn.initializers.constant(jnp.log(temperature)), ()
            )
            temperature = jnp.exp(log_t)
        keypoints = spatial_soft_argmax(features, temperature)
        return keypoints.reshape(keypoints.shape[0], -1)
