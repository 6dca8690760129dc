"""Networks of the SAC family (MVDeepMDP Sec. III-B) and the encoding of dict observations.

* ``ModalityEncoders``: an independent stochastic encoder per modality, each a
  diagonal Gaussian ``N(mean, exp(log_var))`` over ``D = latent_dim``: images
  through ``nets.ConvEncoder`` (conv + LayerNorm + SiLU, spatial soft-argmax),
  state vectors through ``DenseStack`` (Dense + LayerNorm + SiLU). For gPoE it
  also gives the weight logits ``f(x_1, ..., x_M)``, a Dense layer over the
  encoders' shared features (Sec. III-B).
* ``encode`` fuses them (concat, ``poe.product_of_experts`` or
  ``poe.generalized_product_of_experts``) under a modality mask ``[B, M]``.
* ``Actor`` (tanh-Gaussian) and ``Critic`` (twin Q): Dense + ReLU.
* Model heads (``GaussianHead``, ``PerModalityGaussianHead``, ``InverseDynamics``):
  transition, reward and inverse-dynamics models, Dense + LayerNorm + SiLU.

Modalities are ordered: every camera of every ``image_keys`` entry present in
the observation (``"rgb/0"``, ``"rgb/1"``, ...), then the state keys in
``state_keys`` order (or one ``"state"`` modality when ``state_fusion="concat"``).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import flax.linen as nn
import flax.struct
import jax
import jax.numpy as jnp

from mjxrobust import precision
from mjxrobust.agents.rl.config import SACConfig
from mjxrobust.nets.cnn import ConvEncoder
from mjxrobust.representation import poe


def soft_clamp(x: jax.Array, lo: float, hi: float) -> jax.Array:
    """Smoothly bounds ``x`` to ``(lo, hi)``: ``y = hi - softplus(hi - x)``, then
    ``lo + softplus(y - lo)``.

    Close to the identity well inside the range, with a non-zero gradient
    everywhere (unlike ``clip``).
    """
    x = hi - jax.nn.softplus(hi - x)
    return lo + jax.nn.softplus(x - lo)


def symlog(x: jax.Array) -> jax.Array:
    """``sign(x) log(|x| + 1)`` (Hafner et al.; MVDeepMDP Sec. IV-G)."""
    return jnp.sign(x) * jnp.log1p(jnp.abs(x))


# -- modalities ----------------------------------------------------------------------


def modality_names(config: SACConfig, obs: Mapping[str, Any]) -> tuple[tuple[str, str], ...]:
    """``((name, kind), ...)`` of the modalities of one (unbatched) observation dict.

    Args:
      config: agent config (image_keys, state_keys, state_fusion).
      obs: observation dict of arrays or ``ShapeDtypeStruct`` without a batch axis;
        image keys ``[C, H, W, 3]``, state keys ``[D_k]``.

    Raises:
      ValueError: a state key missing, or an entry of the wrong rank.
    """
    names = []
    for key in config.image_keys:
        if key not in obs:
            continue
        if len(obs[key].shape) != 4 or obs[key].shape[-1] != 3:
            raise ValueError(f"obs[{key!r}] must be [C, H, W, 3]; got {obs[key].shape}")
        names += [(f"{key}/{c}", "image") for c in range(obs[key].shape[0])]
    for key in config.state_keys:
        if key not in obs:
            raise ValueError(f"state key {key!r} not in obs (keys {sorted(obs)})")
        if len(obs[key].shape) != 1:
            raise ValueError(f"obs[{key!r}] must be a vector [D]; got {obs[key].shape}")
    if config.encoder.state_fusion == "concat" and config.state_keys:
        names.append(("state", "state"))
    else:
        names += [(key, "state") for key in config.state_keys]
    if not names:
        raise ValueError(f"no modality found in obs keys {sorted(obs)}")
    return tuple(names)


def modality_inputs(config: SACConfig, obs: Mapping[str, jax.Array]) -> list[jax.Array]:
    """The encoder inputs of a batched observation, in ``modality_names`` order.

    Args:
      config: agent config.
      obs: dict with leading batch axes ``[..., C, H, W, 3]`` / ``[..., D_k]``.

    Returns:
      Images ``[..., H, W, 3]`` (dtype kept) and state vectors ``[..., D]`` float32
      (symlog-ed when ``config.encoder.symlog``).
    """
    inputs = []
    for key in config.image_keys:
        if key in obs:
            frames = obs[key]
            inputs += [frames[..., c, :, :, :] for c in range(frames.shape[-4])]
    states = [obs[key].astype(jnp.float32) for key in config.state_keys]
    if config.encoder.symlog:
        states = [symlog(s) for s in states]
    if config.encoder.state_fusion == "concat" and states:
        states = [jnp.concatenate(states, axis=-1)]
    return inputs + states


# -- building blocks -------------------------------------------------------------------


class DenseStack(nn.Module):
    """Dense -> LayerNorm -> SiLU per layer (MVDeepMDP Sec. III-B's model layers)."""

    hidden_dims: Sequence[int]

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        for width in self.hidden_dims:
            x = nn.silu(nn.LayerNorm()(nn.Dense(width)(x)))
        return x


class MLP(nn.Module):
    """Dense -> ReLU per hidden layer, then a linear output (the actor's and critics')."""

    hidden_dims: Sequence[int]
    out_dim: int

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        for width in self.hidden_dims:
            x = nn.relu(nn.Dense(width)(x))
        return nn.Dense(self.out_dim)(x)


class GaussianHead(nn.Module):
    """``DenseStack`` -> Dense(2 out) -> ``(mean, log_var)``, each ``[..., out_dim]``."""

    hidden_dims: Sequence[int]
    out_dim: int
    log_var_min: float
    log_var_max: float

    @nn.compact
    def __call__(self, x: jax.Array) -> tuple[jax.Array, jax.Array]:
        out = nn.Dense(2 * self.out_dim)(DenseStack(self.hidden_dims)(x))
        mean, raw = jnp.split(out, 2, axis=-1)
        return mean, soft_clamp(raw, self.log_var_min, self.log_var_max)


class PerModalityGaussianHead(nn.Module):
    """One ``GaussianHead`` per modality: ``[B, M, In] -> ([B, M, out], [B, M, out])``."""

    num_modalities: int
    hidden_dims: Sequence[int]
    out_dim: int
    log_var_min: float
    log_var_max: float

    @nn.compact
    def __call__(self, x: jax.Array) -> tuple[jax.Array, jax.Array]:
        outs = [
            GaussianHead(self.hidden_dims, self.out_dim, self.log_var_min, self.log_var_max)(
                x[..., i, :]
            )
            for i in range(self.num_modalities)
        ]
        return jnp.stack([m for m, _ in outs], -2), jnp.stack([v for _, v in outs], -2)


class InverseDynamics(nn.Module):
    """PAD's self-supervised head: ``(z_t, z_{t+1}) -> a_t`` in ``[-1, 1]^A``."""

    hidden_dims: Sequence[int]
    action_dim: int

    @nn.compact
    def __call__(self, z: jax.Array, z_next: jax.Array) -> jax.Array:
        h = DenseStack(self.hidden_dims)(jnp.concatenate([z, z_next], axis=-1))
        return jnp.tanh(nn.Dense(self.action_dim)(h))


class Actor(nn.Module):
    """Tanh-Gaussian policy head: latent -> ``(mean, log_std)`` of the pre-tanh action.

    ``log_std = lo + (hi - lo) (tanh(x) + 1) / 2`` (DrQ's bounded log-std).
    """

    hidden_dims: Sequence[int]
    action_dim: int
    log_std_min: float
    log_std_max: float

    @nn.compact
    def __call__(self, z: jax.Array) -> tuple[jax.Array, jax.Array]:
        mean, raw = jnp.split(MLP(self.hidden_dims, 2 * self.action_dim)(z), 2, axis=-1)
        unit = 0.5 * (jnp.tanh(raw) + 1.0)
        return mean, self.log_std_min + (self.log_std_max - self.log_std_min) * unit


class Critic(nn.Module):
    """Twin soft Q-functions ``Q_1, Q_2 (z, a)``: ``[..., 2]``."""

    hidden_dims: Sequence[int]

    @nn.compact
    def __call__(self, z: jax.Array, action: jax.Array) -> jax.Array:
        x = jnp.concatenate([z, action.astype(z.dtype)], axis=-1)
        return jnp.concatenate([MLP(self.hidden_dims, 1)(x) for _ in range(2)], axis=-1)


class ModalityEncoders(nn.Module):
    """Independent Gaussian encoders, one per modality, and gPoE's weight function.

    Attributes:
      config: agent config.
      kinds: "image" or "state" per modality (``modality_names`` order).
    """

    config: SACConfig
    kinds: tuple[str, ...]

    @nn.compact
    def __call__(
        self, inputs: Sequence[jax.Array], mask: jax.Array
    ) -> tuple[jax.Array, jax.Array, jax.Array | None]:
        """Encodes each modality.

        Args:
          inputs: ``modality_inputs`` of a batch ``[B, ...]`` each.
          mask: ``[B, M]`` presence (> 0 present); masked features are zeroed
            before they enter the gPoE weight function.

        Returns:
          ``(mean, log_var, weight_logits)``: ``[B, M, D]`` each; the logits are
          ``[B, M (+1 with prior_expert), D]`` for gPoE and None otherwise.
        """
        c, d = self.config, self.config.encoder.latent_dim
        features = []
        for i, (x, kind) in enumerate(zip(inputs, self.kinds, strict=True)):
            if kind == "image":
                conv = ConvEncoder(
                    filters=c.encoder.cnn_filters,
                    strides=c.encoder.cnn_strides,
                    norm="layer",
                    dtype=precision.compute_dtype(c.encoder.compute_dtype),
                    name=f"cnn{i}",
                )
                features.append(conv(x))
            else:
                features.append(DenseStack(c.encoder.hidden_dims, name=f"mlp{i}")(x))
        means, log_vars = [], []
        for i, f in enumerate(features):
            mean, raw = jnp.split(nn.Dense(2 * d, name=f"gaussian{i}")(f), 2, axis=-1)
            means.append(mean)
            log_vars.append(soft_clamp(raw, c.encoder.log_var_min, c.encoder.log_var_max))
        logits = None
        if c.encoder.fusion == "gpoe":
            present = (mask > 0).astype(jnp.float32)
            shared = jnp.concatenate([f * present[:, i, None] for i, f in enumerate(features)], -1)
            num = len(features) + int(c.encoder.prior_expert)
            logits = nn.Dense(num * d, name="gpoe_weights")(shared)
            logits = logits.reshape(*logits.shape[:-1], num, d)
        return jnp.stack(means, -2), jnp.stack(log_vars, -2), logits


# -- encoding ----------------------------------------------------------------------------


@flax.struct.dataclass
class Encoding:
    """Per-modality posteriors, their samples, the fused posterior and the RL latent."""

    mean: jax.Array  # [B, M, D] per-modality posterior means
    log_var: jax.Array  # [B, M, D] per-modality posterior log-variances
    sample: jax.Array  # [B, M, D] reparameterised per-modality samples z^i
    fused_mean: jax.Array  # [B, Dz] joint mean (concat: masked means, Dz = M D)
    fused_log_var: jax.Array  # [B, Dz] joint log-variance
    latent: jax.Array  # [B, Dz] actor/critic input: joint sample, or joint mean
    mask: jax.Array  # [B, M] float32 presence


def fused_dim(config: SACConfig, num_modalities: int) -> int:
    """Dz, the actor/critic latent size: ``M D`` for concat, ``D`` for PoE and gPoE."""
    return config.encoder.latent_dim * (num_modalities if config.encoder.fusion == "concat" else 1)


def fuse(
    config: SACConfig,
    mean: jax.Array,
    log_var: jax.Array,
    weight_logits: jax.Array | None,
    mask: jax.Array,
) -> tuple[jax.Array, jax.Array]:
    """Joint posterior of ``[B, M, D]`` experts under ``mask [B, M]``: ``[B, Dz]`` each.

    concat: the masked experts side by side (a missing one is mean 0, log-var 0,
    the prior); poe: MVDeepMDP Eq. 2-3; gpoe: Eq. 5-6 (``poe`` module).
    """
    if config.encoder.fusion == "concat":
        present = (mask > 0)[..., None]
        flat = (*mean.shape[:-2], -1)
        return (
            jnp.where(present, mean, 0.0).reshape(flat),
            jnp.where(present, log_var, 0.0).reshape(flat),
        )
    if config.encoder.fusion == "poe":
        return poe.product_of_experts(mean, log_var, mask, prior_expert=config.encoder.prior_expert)
    if config.encoder.prior_expert:
        mean, log_var, mask = poe.append_prior_expert(mean, log_var, mask)
    return poe.generalized_product_of_experts(mean, log_var, weight_logits, mask)


def encode(
    config: SACConfig,
    encoder: ModalityEncoders,
    params: Any,
    obs: Mapping[str, jax.Array],
    mask: jax.Array,
    key: jax.Array,
    sample: bool | None = None,
) -> Encoding:
    """Encodes a batched observation dict into per-modality and fused posteriors.

    Args:
      config: agent config.
      encoder: the ``ModalityEncoders`` module.
      params: its params.
      obs: batched observation dict ``[B, ...]``.
      mask: ``[B, M]`` modality presence.
      key: key of the reparameterised samples (per-modality and joint).
      sample: latent = joint sample (True) or joint mean (False); None:
        ``config.encoder.sample_latent``.

    Returns:
      The ``Encoding``.
    """
    mean, log_var, logits = encoder.apply({"params": params}, modality_inputs(config, obs), mask)
    key_mod, key_joint = jax.random.split(key)
    samples = poe.sample_diag_gaussian(key_mod, mean, log_var)
    fused_mean, fused_log_var = fuse(config, mean, log_var, logits, mask)
    use_sample = config.encoder.sample_latent if sample is None else sample
    if use_sample:
        latent = poe.sample_diag_gaussian(key_joint, fused_mean, fused_log_var)
    else:
        latent = fused_mean
    return Encoding(
        mean=mean,
        log_var=log_var,
        sample=samples,
        fused_mean=fused_mean,
        fused_log_var=fused_log_var,
        latent=latent,
        mask=mask.astype(jnp.float32),
    )
