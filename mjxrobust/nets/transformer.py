"""BESO/MDT-style transformer encoder-decoder for action chunks (DisDP Sec. 3.2, 4.1).

``ObsEncoder`` runs pre-LN self-attention over observation tokens (one or more
per camera / modality). ``ActionDecoder`` embeds the (noisy) action chunk, adds
learned positions and a noise-level embedding, and runs pre-LN blocks of
self-attention, cross-attention to the encoder output and an MLP.
``EncoderDecoder`` joins them: given a noise level it is the denoiser
``F_theta(a + eps, phi(s), sigma)`` of DisDP Eq. 9 (BESO-ACT, DisDP); given
none it is the deterministic chunk decoder of the BC / DisBC baselines.

Dropout is active only with ``train=True``, which then needs a ``"dropout"`` rng.

Mixed precision (``dtype=jnp.bfloat16``): the Dense layers and attention run in
``dtype`` with float32 parameters, attention softmax in float32; the residual stream,
LayerNorms, the noise embedding and the output projection stay float32.
"""

from typing import Any, Literal

import flax.linen as nn
import jax
import jax.numpy as jnp

from mjxrobust.nets.unet1d import sinusoidal_embedding

NoiseCond = Literal["add", "token"]

_pos_init = nn.initializers.normal(stddev=0.02)


def _dropout(rate: float, x: jax.Array, train: bool) -> jax.Array:
    return nn.Dropout(rate)(x, deterministic=not train)


def _attention(
    num_heads: int, dropout: float, name: str, dtype: Any
) -> nn.MultiHeadDotProductAttention:
    return nn.MultiHeadDotProductAttention(
        num_heads=num_heads, dropout_rate=dropout, dtype=dtype, force_fp32_for_softmax=True,
        name=name,
    )  # fmt: skip


class Mlp(nn.Module):
    """Dense(ratio * D) -> GELU -> Dropout -> Dense(D).

    Attributes:
      ratio: hidden width as a multiple of the input width.
      dropout: dropout rate on the hidden activations.
    """

    ratio: int = 4
    dropout: float = 0.0
    dtype: Any = jnp.float32

    @nn.compact
    def __call__(self, x: jax.Array, train: bool) -> jax.Array:
        """[..., D] -> [..., D]."""
        h = nn.gelu(nn.Dense(self.ratio * x.shape[-1], dtype=self.dtype)(x))
        return nn.Dense(x.shape[-1], dtype=self.dtype)(_dropout(self.dropout, h, train))


class EncoderBlock(nn.Module):
    """Pre-LN block: ``x += SelfAttn(LN(x)); x += Mlp(LN(x))``.

    Attributes:
      num_heads: attention heads (must divide the embed dim).
      dropout: attention, MLP and residual dropout rate.
      mlp_ratio: MLP hidden width multiple.
      dtype: compute dtype of attention and MLP (parameters stay float32).
    """

    num_heads: int
    dropout: float = 0.0
    mlp_ratio: int = 4
    dtype: Any = jnp.float32

    @nn.compact
    def __call__(self, x: jax.Array, train: bool) -> jax.Array:
        """[B, L, D] -> [B, L, D]."""
        h = nn.LayerNorm(name="norm1")(x)
        h = _attention(self.num_heads, self.dropout, "self_attn", self.dtype)(
            h, h, deterministic=not train
        )
        x = x + _dropout(self.dropout, h, train)
        h = Mlp(self.mlp_ratio, self.dropout, self.dtype, name="mlp")(
            nn.LayerNorm(name="norm2")(x), train
        )
        return x + _dropout(self.dropout, h, train)


class DecoderBlock(nn.Module):
    """Pre-LN block: ``x += SelfAttn(LN(x)); x += CrossAttn(LN(x), ctx); x += Mlp(LN(x))``.

    Attributes:
      num_heads: attention heads (must divide the embed dim).
      dropout: attention, MLP and residual dropout rate.
      mlp_ratio: MLP hidden width multiple.
      dtype: compute dtype of attention and MLP (parameters stay float32).
    """

    num_heads: int
    dropout: float = 0.0
    mlp_ratio: int = 4
    dtype: Any = jnp.float32

    @nn.compact
    def __call__(
        self, x: jax.Array, context: jax.Array, train: bool, mask: jax.Array | None = None
    ) -> jax.Array:
        """Applies the block.

        Args:
          x: [B, L, D] decoder tokens.
          context: [B, N, D] encoder output.
          train: enables dropout.
          mask: optional [B, 1, L, L] boolean self-attention mask (True = attend).

        Returns:
          [B, L, D] tokens.
        """
        h = nn.LayerNorm(name="norm1")(x)
        h = _attention(self.num_heads, self.dropout, "self_attn", self.dtype)(
            h, h, mask=mask, deterministic=not train
        )
        x = x + _dropout(self.dropout, h, train)
        h = nn.LayerNorm(name="norm2")(x)
        h = _attention(self.num_heads, self.dropout, "cross_attn", self.dtype)(
            h, context, deterministic=not train
        )
        x = x + _dropout(self.dropout, h, train)
        h = Mlp(self.mlp_ratio, self.dropout, self.dtype, name="mlp")(
            nn.LayerNorm(name="norm3")(x), train
        )
        return x + _dropout(self.dropout, h, train)


class NoiseEmbedding(nn.Module):
    """Scalar noise level -> sinusoidal features -> Dense(4D) -> SiLU -> Dense(D).

    Attributes:
      embed_dim: D.
      max_period: longest wavelength of the sinusoidal features.
    """

    embed_dim: int
    max_period: float = 10000.0

    @nn.compact
    def __call__(self, noise_level: jax.Array) -> jax.Array:
        """[B] -> [B, D]."""
        emb = sinusoidal_embedding(noise_level, self.embed_dim, self.max_period)
        emb = nn.silu(nn.Dense(4 * self.embed_dim)(emb))
        return nn.Dense(self.embed_dim)(emb)


class ObsEncoder(nn.Module):
    """Transformer encoder over observation tokens, learned positions, pre-LN.

    Attributes:
      embed_dim: model width D; input tokens are first projected to it.
      num_heads: attention heads.
      num_layers: encoder blocks.
      max_tokens: number of learned positional embeddings (N <= max_tokens).
      dropout: dropout rate (embedding, attention, MLP, residual).
      mlp_ratio: MLP hidden width multiple.
      dtype: compute dtype of the blocks' attention and MLPs.
    """

    embed_dim: int = 256
    num_heads: int = 4
    num_layers: int = 4
    max_tokens: int = 16
    dropout: float = 0.1
    mlp_ratio: int = 4
    dtype: Any = jnp.float32

    @nn.compact
    def __call__(self, obs_tokens: jax.Array, train: bool) -> jax.Array:
        """Encodes observation tokens.

        Args:
          obs_tokens: [B, N, Do] tokens (e.g. one per camera embedding).
          train: enables dropout.

        Returns:
          [B, N, D] encoded tokens (after a final LayerNorm).
        """
        n = obs_tokens.shape[1]
        if n > self.max_tokens:
            raise ValueError(f"ObsEncoder got {n} tokens but max_tokens={self.max_tokens}")
        pos = self.param("pos_embed", _pos_init, (self.max_tokens, self.embed_dim))
        x = nn.Dense(self.embed_dim, name="in_proj")(obs_tokens.astype(jnp.float32)) + pos[:n]
        x = _dropout(self.dropout, x, train)
        for i in range(self.num_layers):
            x = EncoderBlock(
                self.num_heads, self.dropout, self.mlp_ratio, self.dtype, name=f"block{i}"
            )(x, train)
        return nn.LayerNorm(name="out_norm")(x)


class ActionDecoder(nn.Module):
    """Transformer decoder over an action chunk, conditioned on encoder output and noise.

    The chunk ``[B, H, Da]`` is embedded to D, or replaced by H learned query
    tokens when no actions are given (BC). The noise embedding is either added
    to every action token (``noise_cond="add"``) or prepended as one extra token
    (``"token"``, BESO style) that is dropped from the output. With
    ``causal=True`` token ``i`` attends to tokens ``<= i`` only (the noise token,
    at position 0, is seen by all).

    Attributes:
      action_dim: Da.
      horizon: H, the chunk length (learned positions and queries).
      embed_dim: model width D (must equal the context width).
      num_heads: attention heads.
      num_layers: decoder blocks.
      dropout: dropout rate.
      mlp_ratio: MLP hidden width multiple.
      causal: causal self-attention over the chunk.
      noise_cond: "add" or "token", how the noise embedding enters.
      dtype: compute dtype of the blocks' attention and MLPs.
    """

    action_dim: int
    horizon: int
    embed_dim: int = 256
    num_heads: int = 4
    num_layers: int = 4
    dropout: float = 0.1
    mlp_ratio: int = 4
    causal: bool = False
    noise_cond: NoiseCond = "add"
    dtype: Any = jnp.float32

    @nn.compact
    def __call__(
        self,
        context: jax.Array,
        noisy_actions: jax.Array | None,
        noise_level: jax.Array | None,
        train: bool,
    ) -> jax.Array:
        """Decodes an action chunk.

        Args:
          context: [B, N, D] encoder output.
          noisy_actions: [B, H, Da] (noisy, preconditioned) actions, or None for
            learned queries.
          noise_level: [B] scalar noise input per example (e.g. EDM's
            ``c_noise = ln(sigma) / 4``), or None for no noise conditioning.
          train: enables dropout.

        Returns:
          [B, H, Da] float32 output.
        """
        x = self._embed_actions(context.shape[0], noisy_actions)
        num_prefix = 0
        if noise_level is not None:
            noise = NoiseEmbedding(self.embed_dim, name="noise_embed")(
                jnp.broadcast_to(noise_level, context.shape[:1])
            )[:, None, :]
            if self.noise_cond == "add":
                x = x + noise
            elif self.noise_cond == "token":
                x, num_prefix = jnp.concatenate([noise, x], axis=1), 1
            else:
                raise ValueError(f"noise_cond must be 'add' or 'token'; got {self.noise_cond!r}")
        x = _dropout(self.dropout, x, train)
        mask = nn.make_causal_mask(jnp.ones(x.shape[:2])) if self.causal else None
        for i in range(self.num_layers):
            x = DecoderBlock(
                self.num_heads, self.dropout, self.mlp_ratio, self.dtype, name=f"block{i}"
            )(x, context, train, mask)
        x = nn.LayerNorm(name="out_norm")(x[:, num_prefix:])
        return nn.Dense(self.action_dim, name="out_proj")(x)

    def _embed_actions(self, batch: int, noisy_actions: jax.Array | None) -> jax.Array:
        """Action tokens or learned queries, plus learned positions: [B, H, D]."""
        pos = self.param("pos_embed", _pos_init, (self.horizon, self.embed_dim))
        if noisy_actions is None:
            queries = self.param("queries", _pos_init, (self.horizon, self.embed_dim))
            return jnp.broadcast_to(queries + pos, (batch, self.horizon, self.embed_dim))
        if noisy_actions.shape[1:] != (self.horizon, self.action_dim):
            raise ValueError(
                f"noisy_actions must be [B, {self.horizon}, {self.action_dim}] (horizon, "
                f"action_dim); got {noisy_actions.shape}"
            )
        x = nn.Dense(self.embed_dim, name="action_embed")(noisy_actions.astype(jnp.float32))
        return x + pos


class EncoderDecoder(nn.Module):
    """ObsEncoder + ActionDecoder: the BESO-ACT / BC transformer of DisDP Sec. 4.1.

    With ``noise_level`` given, the output is the denoiser's (preconditioned)
    prediction for ``noisy_actions``. With ``noise_level=None`` the model is a
    plain BC chunk decoder: pass ``noisy_actions=None`` to decode from H learned
    queries. Call it the same way at init and apply: the noise embedding,
    action embedding and queries exist only on the paths that used them.

    Attributes:
      action_dim: Da.
      horizon: H, the action-chunk length.
      max_obs_tokens: learned positions of the encoder (N <= max_obs_tokens).
      embed_dim: model width D.
      num_heads: attention heads.
      num_encoder_layers: encoder blocks.
      num_decoder_layers: decoder blocks.
      dropout: dropout rate throughout.
      mlp_ratio: MLP hidden width multiple.
      causal: causal self-attention in the decoder.
      noise_cond: "add" or "token", how the noise embedding enters the decoder.
      dtype: compute dtype of the attention and MLPs (``PolicyConfig.head_dtype``).
    """

    action_dim: int
    horizon: int
    max_obs_tokens: int = 16
    embed_dim: int = 256
    num_heads: int = 4
    num_encoder_layers: int = 4
    num_decoder_layers: int = 4
    dropout: float = 0.1
    mlp_ratio: int = 4
    causal: bool = False
    noise_cond: NoiseCond = "add"
    dtype: Any = jnp.float32

    @nn.compact
    def __call__(
        self,
        obs_tokens: jax.Array,
        noisy_actions: jax.Array | None,
        noise_level: jax.Array | None,
        train: bool,
    ) -> jax.Array:
        """Predicts an action chunk.

        Args:
          obs_tokens: [B, N, Do] observation tokens.
          noisy_actions: [B, H, Da] noisy actions, or None (learned queries).
          noise_level: [B] noise input (e.g. ``c_noise``), or None for BC.
          train: enables dropout (needs a "dropout" rng when dropout > 0).

        Returns:
          [B, H, Da] float32 actions.
        """
        context = ObsEncoder(
            self.embed_dim,
            self.num_heads,
            self.num_encoder_layers,
            self.max_obs_tokens,
            self.dropout,
            self.mlp_ratio,
            self.dtype,
            name="encoder",
        )(obs_tokens, train)
        return ActionDecoder(
            self.action_dim,
            self.horizon,
            self.embed_dim,
            self.num_heads,
            self.num_decoder_layers,
            self.dropout,
            self.mlp_ratio,
            self.causal,
            self.noise_cond,
            self.dtype,
            name="decoder",
        )(context, noisy_actions, noise_level, train)
