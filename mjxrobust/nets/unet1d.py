"""Diffusion Policy's 1-D temporal conditional UNet (Chi et al., 2023), channels last.

A noise-prediction network ``eps_theta(A^k, k, O)`` over action sequences
[B, T, Da]: the diffusion step ``k`` goes through a sinusoidal embedding and an
MLP, is concatenated with the global condition (e.g. the flattened observation
features), and modulates every residual block by FiLM (per-channel scale and
bias). The temporal axis is halved ``len(down_dims) - 1`` times and restored
with skip connections.

Mixed precision (``dtype=jnp.bfloat16``): convolutions, GroupNorms (statistics in
float32) and FiLM run in ``dtype`` with float32 parameters; the step embedding and the
final 1x1 convolution stay float32, so the output is float32.
"""

import math
from collections.abc import Sequence
from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp


def sinusoidal_embedding(x: jax.Array, dim: int, max_period: float = 10000.0) -> jax.Array:
    """Transformer-style sinusoidal features of a scalar per example.

    ``emb = [sin(x w_0), ..., sin(x w_{h-1}), cos(x w_0), ..., cos(x w_{h-1})]``
    with ``h = dim // 2`` and ``w_i = max_period^(-i / (h - 1))``, as Diffusion
    Policy's ``SinusoidalPosEmb``.

    Args:
      x: [B] scalars (diffusion steps or noise levels; may be fractional).
      dim: even embedding size, at least 4.
      max_period: the longest wavelength.

    Returns:
      [B, dim] float32 features.
    """
    if dim % 2 or dim < 4:
        raise ValueError(f"sinusoidal embedding dim must be even and >= 4; got {dim}")
    half = dim // 2
    freqs = jnp.exp(-math.log(max_period) * jnp.arange(half, dtype=jnp.float32) / (half - 1))
    angles = jnp.asarray(x, jnp.float32)[:, None] * freqs[None, :]
    return jnp.concatenate([jnp.sin(angles), jnp.cos(angles)], axis=-1)


class Conv1dBlock(nn.Module):
    """Conv1d ('same' length) -> GroupNorm -> Mish.

    Attributes:
      features: output channels.
      kernel_size: temporal kernel size (odd).
      n_groups: GroupNorm groups (must divide ``features``).
      dtype: compute dtype (parameters stay float32).
    """

    features: int
    kernel_size: int = 5
    n_groups: int = 8
    dtype: Any = jnp.float32

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        """[B, T, C_in] -> [B, T, features]."""
        pad = self.kernel_size // 2
        x = nn.Conv(self.features, (self.kernel_size,), padding=((pad, pad),), dtype=self.dtype)(x)
        x = nn.GroupNorm(num_groups=self.n_groups, epsilon=1e-5, dtype=self.dtype)(x)
        return jax.nn.mish(x)


class ConditionalResidualBlock1D(nn.Module):
    """Two Conv1dBlocks with FiLM after the first, plus a residual connection.

    ``h = block1(x); (scale, bias) = Linear(Mish(cond)); h = scale * h + bias;
    out = block2(h) + residual(x)``, the residual being a 1x1 conv when the
    channel count changes.

    Attributes:
      features: output channels.
      kernel_size: temporal kernel size.
      n_groups: GroupNorm groups.
      dtype: compute dtype (parameters stay float32).
    """

    features: int
    kernel_size: int = 5
    n_groups: int = 8
    dtype: Any = jnp.float32

    @nn.compact
    def __call__(self, x: jax.Array, cond: jax.Array) -> jax.Array:
        """Applies the block.

        Args:
          x: [B, T, C_in] features.
          cond: [B, Dc] conditioning vector.

        Returns:
          [B, T, features] features.
        """
        block = Conv1dBlock(
            self.features, self.kernel_size, self.n_groups, self.dtype, name="block1"
        )
        h = block(x)
        film = nn.Dense(2 * self.features, dtype=self.dtype, name="film")(jax.nn.mish(cond))
        scale, bias = jnp.split(film[:, None, :], 2, axis=-1)
        h = scale * h + bias
        h = Conv1dBlock(self.features, self.kernel_size, self.n_groups, self.dtype, name="block2")(
            h
        )
        if x.shape[-1] != self.features:
            x = nn.Conv(self.features, (1,), dtype=self.dtype, name="residual")(x)
        return h + x


class ConditionalUnet1D(nn.Module):
    """Diffusion Policy's ConditionalUnet1D over [B, T, Da] action sequences.

    Attributes:
      down_dims: channels per UNet level; T must be divisible by
        ``2 ** (len(down_dims) - 1)``. Diffusion Policy: (256, 512, 1024).
      kernel_size: temporal kernel size (Diffusion Policy: 5).
      n_groups: GroupNorm groups in every Conv1dBlock (Diffusion Policy: 8).
      diffusion_step_embed_dim: size of the step embedding (Diffusion Policy: 256).
      dtype: compute dtype of the blocks and resampling convs (``PolicyConfig.head_dtype``).
    """

    down_dims: Sequence[int] = (256, 512, 1024)
    kernel_size: int = 5
    n_groups: int = 8
    diffusion_step_embed_dim: int = 256
    dtype: Any = jnp.float32

    @nn.compact
    def __call__(
        self, sample: jax.Array, timestep: jax.Array, global_cond: jax.Array | None = None
    ) -> jax.Array:
        """Predicts the noise (or sample) for a noisy action sequence.

        Args:
          sample: [B, T, Da] noisy actions, channels last.
          timestep: [B] or scalar diffusion step (int or float).
          global_cond: [B, Dc] condition (e.g. flattened observation features),
            or None for an unconditional model.

        Returns:
          [B, T, Da] output, same length and channels as ``sample``.
        """
        self._check_length(sample.shape[1])
        cond = self._step_embedding(jnp.broadcast_to(timestep, sample.shape[:1]))
        if global_cond is not None:
            cond = jnp.concatenate([cond, global_cond.astype(jnp.float32)], axis=-1)
        block = self._res_block
        x, skips, levels = sample.astype(jnp.float32), [], len(self.down_dims)
        for i, dim in enumerate(self.down_dims):
            x = block(dim, f"down{i}_res1")(x, cond)
            x = block(dim, f"down{i}_res2")(x, cond)
            skips.append(x)
            if i < levels - 1:
                x = nn.Conv(
                    dim,
                    (3,),
                    strides=2,
                    padding=((1, 1),),
                    dtype=self.dtype,
                    name=f"down{i}_sample",
                )(x)
        x = block(self.down_dims[-1], "mid_res1")(x, cond)
        x = block(self.down_dims[-1], "mid_res2")(x, cond)
        # As in Diffusion Policy, level i of the up path takes the skip of down level
        # levels - 1 - i; the first level's skip is left unused.
        for i, dim in enumerate(reversed(self.down_dims[:-1])):
            x = jnp.concatenate([x, skips.pop()], axis=-1)
            x = block(dim, f"up{i}_res1")(x, cond)
            x = block(dim, f"up{i}_res2")(x, cond)
            # ConvTranspose1d(k=4, s=2, p=1) in torch == flax padding k - 1 - p = 2: T -> 2T.
            x = nn.ConvTranspose(
                dim, (4,), strides=(2,), padding=((2, 2),), dtype=self.dtype, name=f"up{i}_sample"
            )(x)
        x = Conv1dBlock(
            self.down_dims[0], self.kernel_size, self.n_groups, self.dtype, name="final_block"
        )(x)
        return nn.Conv(sample.shape[-1], (1,), name="final_conv")(x.astype(jnp.float32))

    def _res_block(self, features: int, name: str) -> ConditionalResidualBlock1D:
        return ConditionalResidualBlock1D(
            features, self.kernel_size, self.n_groups, self.dtype, name=name
        )

    def _check_length(self, length: int) -> None:
        factor = 2 ** (len(self.down_dims) - 1)
        if length % factor:
            raise ValueError(
                f"ConditionalUnet1D with {len(self.down_dims)} levels halves the time axis "
                f"{len(self.down_dims) - 1} times, so T must be divisible by {factor}; got T={length}"
            )

    def _step_embedding(self, timestep: jax.Array) -> jax.Array:
        """Sinusoidal embedding -> Dense(4 d) -> Mish -> Dense(d): [B] -> [B, d]."""
        d = self.diffusion_step_embed_dim
        emb = sinusoidal_embedding(timestep, d)
        emb = nn.Dense(4 * d, name="step_dense1")(emb)
        return nn.Dense(d, name="step_dense2")(jax.nn.mish(emb))
