"""Flax networks of the imitation policies: per-camera encoders and the three policy heads.

``ObservationEncoder`` embeds every camera with its own encoder (separate
parameters, as DisDP Sec. 3.3 and Diffusion Policy / DINOv2-DP Sec. III do):
``rgb [B, To, C, H, W, 3] -> [B, To, C, F]``. ``PolicyNet`` joins it to the
head of its kind:

* ``bc`` and ``beso`` (DisDP Sec. 4.1): the ``To * C`` camera features, plus
  one projected proprio token per step, are the observation tokens of
  ``nets.EncoderDecoder``. ``bc`` decodes the chunk from learned queries;
  ``beso`` is the raw EDM network ``F(c_in a, c_noise)`` that
  ``edm.denoise`` preconditions.
* ``dp_unet`` (DINOv2-DP Sec. II-A): camera features and the raw proprio of all
  ``To`` steps are flattened into one global condition of
  ``nets.ConditionalUnet1D``, which predicts the noise ``eps``.

With ``representation="disentangled"`` (DisDP Sec. 3.3, Eq. 5) the per-camera
features go through ``DisentangleHeads`` first: one shared head (the same
parameters for every camera, so all ``v`` live in one space) and a private
head per camera give ``v[c]`` and ``u[c]`` ``[B, To, C, D]``; the observation
tokens are then, per step, ``v[0], u[0], v[1], u[1], ..., proprio`` (DisDP
with "beso", DisBC with "bc").

``PolicyNet.encode`` and ``PolicyNet.decode`` split the forward pass so a
sampler encodes the observation once and runs only the head per denoising step
(``model.apply(params, obs, method=PolicyNet.encode)``);
``PolicyNet.encode_with_embeddings`` also returns ``(v, u)`` for the losses.

Every encode path takes an optional camera availability mask
``camera_mask [B, To, C]`` (> 0 available, 0 dropped). A dropped camera's
images are zeroed before its encoder: ``I * M`` of DisDP Eq. 2, the very input
a policy sees at test time when ``perturb.apply_reliability`` drops that camera
(M = 0), so a mask passed here and a mask applied to the pixels agree
exactly. The mask does not add noise; noisy cameras (0 < M < 1) are
``perturb``'s business.

Multi-task policies (``num_tasks > 0``) read ``obs["task"]`` [B] int32 and look up a
learned row of ``task_embed`` (``nn.Embed``, one per task: the language instruction
``L_k`` of DisDP Sec. 3.1 and Eq. 5's ``z_L`` as a learned code, which needs no text
encoder offline). It becomes the first observation token of the transformer kinds
and is appended to dp_unet's global condition; camera masks act on the images
only, so they never reach it.
"""

from __future__ import annotations

from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp

from mjxrobust import nets, precision
from mjxrobust.agents.imitation.config import PolicyConfig
from mjxrobust.nets import projection, vit

Obs = dict[str, jax.Array]


def make_image_encoder(config: PolicyConfig, name: str | None, **module_kw: Any) -> nn.Module:
    """One camera's image encoder: ``[..., H, W, 3] -> [..., F]``.

    Args:
      config: policy config (encoder, encoder_pool, feature_dim and sizes).
      name: submodule name.
      module_kw: passed to the module (``parent=None`` makes an unbound one).

    Returns:
      A ``nets.ResNet18`` or ``nets.ConvEncoder`` ending in a Dense layer to F, or a
      ``projection.FrozenDinoEncoder`` whose head ends in one.
    """
    if config.encoder.kind == "resnet18":
        return nets.ResNet18(
            pool=config.encoder.pool,
            out_dim=config.encoder.feature_dim,
            stem_pool=config.encoder.resnet_stem_pool,
            widths=config.encoder.resnet_widths,
            num_keypoints=config.encoder.num_keypoints,
            dtype=precision.compute_dtype(config.encoder.compute_dtype),
            name=name,
            **module_kw,
        )
    if config.encoder.kind == "cnn":
        return nets.ConvEncoder(
            filters=config.encoder.cnn_filters,
            strides=config.encoder.cnn_strides,
            head=config.encoder.pool,
            num_keypoints=config.encoder.num_keypoints,
            out_dim=config.encoder.feature_dim,
            name=name,
            **module_kw,
        )
    if config.encoder.kind == "dinov2":
        return projection.FrozenDinoEncoder(
            vit=vit_config(config),
            head=projection.HeadConfig(out_dim=config.encoder.feature_dim),
            image_size=config.encoder.vit_image_size or None,
            name=name,
            **module_kw,
        )
    raise ValueError(f"encoder must be 'resnet18', 'cnn' or 'dinov2'; got {config.encoder.kind!r}")


def vit_config(config: PolicyConfig) -> vit.ViTConfig:
    """The DINOv2 backbone's sizes (patch 14, DINOv2's 37x37 pre-training grid)."""
    return vit.ViTConfig(
        embed_dim=config.encoder.vit_dim,
        depth=config.encoder.vit_depth,
        num_heads=config.encoder.vit_heads,
    )


class ObservationEncoder(nn.Module):
    """Separate image encoder per camera, plus proprio handling.

    Camera ``c`` is encoded by the submodule ``cam{c}``, so cameras share no
    parameters. Proprio is projected to F by ``proprio_proj`` when
    ``project_proprio`` (the transformer kinds need equal-width tokens) and
    passed through unchanged otherwise (Diffusion Policy concatenates low-dim
    observations raw).

    Attributes:
      config: policy config.
      project_proprio: project proprio to F with a Dense layer.
    """

    config: PolicyConfig
    project_proprio: bool = True

    @nn.compact
    def __call__(self, obs: Obs) -> tuple[jax.Array | None, jax.Array | None]:
        """Encodes an observation history.

        Args:
          obs: ``{"rgb": [B, To, C, H, W, 3] uint8}`` (when num_cams > 0) and
            ``{"proprio": [B, To, Dp] float32}`` (when proprio_dim > 0).

        Returns:
          ``(image_features [B, To, C, F] | None, proprio [B, To, F or Dp] | None)``.
        """
        cfg = self.config
        image_features = proprio = None
        if cfg.num_cams > 0:
            rgb = obs["rgb"]
            if rgb.ndim != 6 or rgb.shape[2] != cfg.num_cams:
                raise ValueError(f"rgb must be [B, To, {cfg.num_cams}, H, W, 3]; got {rgb.shape}")
            if cfg.encoder.camera_batching == "batched" and not self.is_initializing():
                image_features = self._batched_cameras(rgb)
            else:
                image_features = jnp.stack(
                    [make_image_encoder(cfg, f"cam{c}")(rgb[:, :, c]) for c in range(cfg.num_cams)],
                    axis=2,
                )
        if cfg.proprio_dim > 0:
            proprio = obs["proprio"].astype(jnp.float32)
            if self.project_proprio:
                proprio = nn.Dense(cfg.token_dim, name="proprio_proj")(proprio)
        return image_features, proprio

    def _batched_cameras(self, rgb: jax.Array) -> jax.Array:
        """All cameras' encoders as one computation: ``[B, To, C, H, W, 3] -> [B, To, C, F]``.

        Reads the parameters of ``cam0 .. cam{C-1}`` (created by the separate path at
        init, so both paths share one parameter tree), stacks them on a camera axis and
        maps one unbound encoder over cameras and their images with ``jax.vmap``.
        """
        cfg = self.config
        params = self.variables["params"]
        stacked = jax.tree.map(
            lambda *leaves: jnp.stack(leaves), *[params[f"cam{c}"] for c in range(cfg.num_cams)]
        )
        encoder = make_image_encoder(cfg, None, parent=None)
        features = jax.vmap(lambda p, x: encoder.apply({"params": p}, x), in_axes=(0, 2))(
            stacked, rgb
        )  # [C, B, To, F]
        return jnp.moveaxis(features, 0, 2)


class DisentangleHeads(nn.Module):
    """Shared and private embedding heads on per-camera features (DisDP Sec. 3.3, Eq. 5).

    Each head is ``Dense(F) -> GELU -> Dense(D)``. ``shared_head`` has one set of
    parameters applied to every camera, so the shared embeddings of all views
    live in one space and can be compared (Eq. 10); camera ``c`` has its own
    ``private_head{c}``.

    Attributes:
      config: policy config (feature_dim F, disent_dim D, num_cams C).
    """

    config: PolicyConfig

    @nn.compact
    def __call__(self, image_features: jax.Array) -> tuple[jax.Array, jax.Array]:
        """``[B, To, C, F] -> (shared v [B, To, C, D], private u [B, To, C, D])``."""
        cfg = self.config
        if image_features.ndim != 4 or image_features.shape[2] != cfg.num_cams:
            raise ValueError(
                f"image_features must be [B, To, {cfg.num_cams}, F]; got {image_features.shape}"
            )
        shared = _embedding_head(cfg, "shared_head")(image_features)
        private = jnp.stack(
            [
                _embedding_head(cfg, f"private_head{c}")(image_features[:, :, c])
                for c in range(cfg.num_cams)
            ],
            axis=2,
        )
        return shared, private


class _EmbeddingHead(nn.Module):
    hidden_dim: int
    out_dim: int

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        h = nn.gelu(nn.Dense(self.hidden_dim, name="hidden")(x))
        return nn.Dense(self.out_dim, name="out")(h)


def _embedding_head(config: PolicyConfig, name: str) -> nn.Module:
    return _EmbeddingHead(config.encoder.feature_dim, config.representation.disent_dim, name=name)


def mask_cameras(rgb: jax.Array, camera_mask: jax.Array | None) -> jax.Array:
    """Zeroes the images of unavailable cameras: ``I * M`` of DisDP Eq. 2 for binary M.

    Args:
      rgb: [B, To, C, H, W, 3] uint8 (or float) images.
      camera_mask: [B, To, C] availability (> 0 available, keeps the image
        unchanged; <= 0 dropped, zeroes it), or None for all available.

    Returns:
      ``rgb`` with the dropped cameras' images zeroed (same shape and dtype).
    """
    if camera_mask is None:
        return rgb
    if camera_mask.shape != rgb.shape[:3]:
        raise ValueError(
            f"camera_mask must be [B, To, C] = {rgb.shape[:3]}; got {camera_mask.shape}"
        )
    keep = (camera_mask > 0)[..., None, None, None]
    return jnp.where(keep, rgb, jnp.zeros((), rgb.dtype))


def disentangled_tokens(shared: jax.Array, private: jax.Array) -> jax.Array:
    """Interleaves ``v`` and ``u`` per camera: ``[B, To, C, D] x 2 -> [B, To, 2C, D]``.

    Camera ``c``'s shared embedding is token ``2c`` of its step and its private
    embedding token ``2c + 1`` (the pairs of DisDP Eq. 5).
    """
    pairs = jnp.stack([shared, private], axis=3)  # [B, To, C, 2, D]
    return pairs.reshape(*shared.shape[:2], -1, shared.shape[-1])


def observation_tokens(image_features: jax.Array | None, proprio: jax.Array | None) -> jax.Array:
    """Transformer tokens, step-major: ``[B, To * (C + 1), F]`` (cameras, then proprio).

    Args:
      image_features: [B, To, C, F] or None.
      proprio: [B, To, F] projected proprio or None.

    Returns:
      [B, N, F] tokens with ``N = To * (C + has_proprio)``.
    """
    parts = [] if image_features is None else [image_features]
    if proprio is not None:
        parts.append(proprio[:, :, None, :])
    tokens = jnp.concatenate(parts, axis=2)
    return tokens.reshape(tokens.shape[0], -1, tokens.shape[-1])


def global_condition(image_features: jax.Array | None, proprio: jax.Array | None) -> jax.Array:
    """dp_unet's global condition: all features of all steps, flattened to ``[B, Dc]``.

    Args:
      image_features: [B, To, C, F] or None.
      proprio: [B, To, Dp] raw proprio or None.

    Returns:
      [B, To * (C * F + Dp)] condition, per step the cameras then the proprio.
    """
    parts = (
        [] if image_features is None else [image_features.reshape(*image_features.shape[:2], -1)]
    )
    if proprio is not None:
        parts.append(proprio)
    cond = jnp.concatenate(parts, axis=-1)
    return cond.reshape(cond.shape[0], -1)


class PolicyNet(nn.Module):
    """Observation encoder + the head of ``config.kind``.

    Attributes:
      config: policy config.
    """

    config: PolicyConfig

    def setup(self):
        cfg = self.config
        transformer = cfg.kind in ("bc", "beso")
        self.obs_encoder = ObservationEncoder(cfg, project_proprio=transformer)
        if cfg.disentangled:
            if not transformer:
                raise ValueError(
                    f"representation='disentangled' needs kind 'bc' or 'beso'; got {cfg.kind!r}"
                )
            self.disentangle = DisentangleHeads(cfg)
        if cfg.num_tasks > 0:
            self.task_embed = nn.Embed(cfg.num_tasks, cfg.token_dim)
        if transformer:
            self.head = nets.EncoderDecoder(
                action_dim=cfg.action_dim,
                horizon=cfg.pred_horizon,
                max_obs_tokens=cfg.num_obs_tokens,
                embed_dim=cfg.head.embed_dim,
                num_heads=cfg.head.num_heads,
                num_encoder_layers=cfg.head.num_encoder_layers,
                num_decoder_layers=cfg.head.num_decoder_layers,
                dropout=cfg.head.dropout,
                causal=cfg.head.causal,
                noise_cond=cfg.head.noise_cond,
                dtype=precision.compute_dtype(cfg.head.dtype),
            )
        elif cfg.kind == "dp_unet":
            self.head = nets.ConditionalUnet1D(
                down_dims=cfg.head.down_dims,
                kernel_size=cfg.head.kernel_size,
                n_groups=cfg.head.n_groups,
                diffusion_step_embed_dim=cfg.head.step_embed_dim,
                dtype=precision.compute_dtype(cfg.head.dtype),
            )
        else:
            raise ValueError(f"kind must be 'bc', 'beso' or 'dp_unet'; got {cfg.kind!r}")

    def encode_with_embeddings(
        self, obs: Obs, camera_mask: jax.Array | None = None
    ) -> tuple[jax.Array, tuple[jax.Array, jax.Array] | None]:
        """Observation -> ``(condition, embeddings)``.

        Args:
          obs: observation dict (``ObservationEncoder``).
          camera_mask: optional [B, To, C] availability (module docstring): the
            images of dropped cameras are zeroed before their encoders.

        Returns:
          ``(cond, (v, u))``: ``cond`` as ``encode`` returns it; the shared and
          private embeddings ``[B, To, C, D]`` when disentangled, else None.
        """
        if camera_mask is not None and self.config.num_cams > 0:
            obs = dict(obs, rgb=mask_cameras(obs["rgb"], camera_mask))
        image_features, proprio = self.obs_encoder(obs)
        embeddings = None
        if self.config.kind == "dp_unet":
            cond = global_condition(image_features, proprio)
        elif not self.config.disentangled:
            cond = observation_tokens(image_features, proprio)
        else:
            embeddings = self.disentangle(image_features)
            cond = observation_tokens(disentangled_tokens(*embeddings), proprio)
        if self.config.num_tasks > 0:
            cond = self._with_task(cond, obs)
        return cond, embeddings

    def _with_task(self, cond: jax.Array, obs: Obs) -> jax.Array:
        """Adds the task embedding: a first token [B, 1, D], or appended to dp_unet's [B, Dc]."""
        if "task" not in obs:
            raise ValueError(
                f"num_tasks={self.config.num_tasks}: obs needs 'task' [B] int32 task indices"
            )
        task = self.task_embed(obs["task"].astype(jnp.int32))  # [B, D]
        if cond.ndim == 2:
            return jnp.concatenate([cond, task], axis=-1)
        return jnp.concatenate([task[:, None, :], cond], axis=1)

    def encode(self, obs: Obs, camera_mask: jax.Array | None = None) -> jax.Array:
        """Observation -> condition: tokens [B, N, D] (bc, beso) or global condition [B, Dc].

        ``camera_mask`` [B, To, C] is optional (``encode_with_embeddings``).
        """
        return self.encode_with_embeddings(obs, camera_mask)[0]

    def decode(
        self,
        cond: jax.Array,
        noisy_actions: jax.Array | None,
        noise_level_or_timestep: jax.Array | None,
        train: bool,
    ) -> jax.Array:
        """Runs the head on an encoded observation.

        Args:
          cond: output of ``encode``.
          noisy_actions: [B, H, Da]: beso's ``c_in``-scaled noisy chunk, dp_unet's
            ``x_t``; None for bc.
          noise_level_or_timestep: [B]: beso's ``c_noise``, dp_unet's int step
            ``t``; None for bc.
          train: enables dropout (needs a "dropout" rng when dropout > 0).

        Returns:
          [B, H, Da]: bc's chunk, beso's raw ``F``, dp_unet's predicted ``eps``.
        """
        kind = self.config.kind
        if kind == "bc" and (noisy_actions is not None or noise_level_or_timestep is not None):
            raise ValueError("bc decodes from learned queries: pass None actions and noise level")
        if kind != "bc" and (noisy_actions is None or noise_level_or_timestep is None):
            raise ValueError(f"{kind} needs noisy actions and a noise level / timestep")
        if kind == "dp_unet":
            return self.head(noisy_actions, noise_level_or_timestep, cond)
        return self.head(cond, noisy_actions, noise_level_or_timestep, train)

    def __call__(
        self,
        obs: Obs,
        noisy_actions: jax.Array | None,
        noise_level_or_timestep: jax.Array | None,
        train: bool,
        camera_mask: jax.Array | None = None,
    ) -> jax.Array:
        """``decode(encode(obs, camera_mask), ...)``; see ``decode`` for the arguments."""
        cond = self.encode(obs, camera_mask)
        return self.decode(cond, noisy_actions, noise_level_or_timestep, train)


def dummy_inputs(config: PolicyConfig, batch_size: int = 1) -> tuple[Obs, Any, Any]:
    """Zero inputs of the configured shapes, for ``PolicyNet.init``.

    Args:
      config: policy config.
      batch_size: B.

    Returns:
      ``(obs, noisy_actions, noise_level_or_timestep)``, the last two None for bc.
    """
    b, t = batch_size, config.obs_horizon
    obs = {}
    if config.num_cams > 0:
        size = config.image_size
        obs["rgb"] = jnp.zeros((b, t, config.num_cams, size, size, 3), jnp.uint8)
    if config.proprio_dim > 0:
        obs["proprio"] = jnp.zeros((b, t, config.proprio_dim), jnp.float32)
    if config.num_tasks > 0:
        obs["task"] = jnp.zeros((b,), jnp.int32)
    if config.kind == "bc":
        return obs, None, None
    actions = jnp.zeros((b, config.pred_horizon, config.action_dim), jnp.float32)
    level = jnp.zeros((b,), jnp.int32 if config.kind == "dp_unet" else jnp.float32)
    return obs, actions, level
