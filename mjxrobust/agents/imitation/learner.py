"""Imitation learners as pure functions: BC, BESO-ACT (EDM) and Diffusion Policy (DDPM).

``init`` builds a ``TrainState``; ``update`` takes one AdamW step on a batch;
``act`` samples a normalised action chunk; ``make_train_chunk`` scans many
updates, drawing each batch inside the scan. Nothing here is jit-ed: the caller
owns the one jit boundary, e.g.::

    config = tiny_config("beso")
    state = init(config, jax.random.key(config.seed))
    train_chunk = jax.jit(make_train_chunk(config, sampler.fn, 100), donate_argnums=0)
    state, metrics = train_chunk(state, sampler.data)  # a mjxrobust.data Sampler
    actions = jax.jit(functools.partial(act, config))(state.ema_params, obs, key)

Batch contract (all arrays batch-first, shapes checked at trace time)::

    batch = {
        "obs": {
            "rgb": [B, To, C, H, W, 3] uint8,      # absent when num_cams == 0
            "proprio": [B, To, Dp] float32,        # normalised; absent when proprio_dim == 0
            "task": [B] int32,                     # task index; only when num_tasks > 0
        },
        "action": [B, H, Da] float32,              # normalised to [-1, 1]
    }

``act`` takes the same ``obs`` dict. Other ``obs`` entries are ignored.

Camera masks. ``act(..., camera_mask=M)`` takes an optional availability mask
``[B, To, C]`` or ``[B, C]`` (one per episode, held over the ``To`` steps);
entries > 0 keep a camera, 0 drops it by zeroing its images (DisDP Eq. 2 with
M = 0, the zero image ``perturb.apply_reliability`` gives a dropped camera),
so passing the mask and perturbing the pixels beforehand give the same chunk.
In training, ``camera_dropout > 0`` samples such a mask per sample from the
loss key (``sample_camera_mask``), and the disentangled losses leave the
dropped cameras out.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any

import flax.struct
import jax
import jax.numpy as jnp
import optax

from mjxrobust.agents.imitation.config import PolicyConfig, ddpm_schedule, edm_config
from mjxrobust.agents.imitation.networks import PolicyNet, dummy_inputs, vit_config
from mjxrobust.diffusion import ddpm, edm
from mjxrobust.nets import dinov2_weights, projection
from mjxrobust.representation import augment, contrastive

Batch = dict[str, Any]
Metrics = dict[str, jax.Array]

_EDM_SAMPLERS = {
    "ddim": edm.sample_ddim,
    "euler": edm.sample_euler,
    "euler_ancestral": edm.sample_euler_ancestral,
}


@flax.struct.dataclass
class TrainState:
    """Learner state, an immutable pytree; update with ``.replace(...)``."""

    params: Any  # PolicyNet "params" collection, float32 leaves
    ema_params: Any  # same tree as params: exponential moving average of params
    opt_state: Any  # optax state of make_optimizer(config)
    step: jax.Array  # [] int32, updates taken so far
    key: jax.Array  # [] typed PRNG key (jax.random.key) for noise, dropout and batches


def make_lr_schedule(config: PolicyConfig) -> optax.Schedule:
    """Linear warm-up from 0 to ``lr`` over ``warmup_steps``, then cosine to 0 at
    ``total_steps`` ("cosine", Diffusion Policy) or a constant ``lr`` ("constant",
    for runs bounded by time rather than steps; the EMA weights do the averaging)."""
    if config.optim.lr_schedule == "constant":
        warmup = optax.linear_schedule(0.0, config.optim.lr, max(config.optim.warmup_steps, 1))
        return optax.join_schedules(
            [warmup, optax.constant_schedule(config.optim.lr)], [config.optim.warmup_steps]
        )
    return optax.warmup_cosine_decay_schedule(
        init_value=0.0,
        peak_value=config.optim.lr,
        warmup_steps=config.optim.warmup_steps,
        decay_steps=config.optim.total_steps,
        end_value=0.0,
    )


def make_optimizer(config: PolicyConfig) -> optax.GradientTransformation:
    """Global-norm clipping, then AdamW with the warm-up + cosine schedule (Diffusion Policy).

    Args:
      config: policy config (lr, weight_decay, adam_b1/b2, warmup_steps,
        total_steps, grad_clip).

    Returns:
      The optax transformation.
    """
    opt = optax.chain(
        optax.clip_by_global_norm(config.optim.grad_clip),
        optax.adamw(
            make_lr_schedule(config),
            b1=config.optim.adam_b1,
            b2=config.optim.adam_b2,
            eps=1e-8,
            weight_decay=config.optim.weight_decay,
        ),
    )
    if config.encoder.kind != "dinov2":
        return opt
    # The frozen ViT gets zero gradient already (stop_gradient); the mask also keeps
    # AdamW's weight decay off it and keeps its moments out of the optimiser state.
    return optax.multi_transform(
        {"train": opt, "frozen": optax.set_to_zero()},
        lambda params: jax.tree.map(
            lambda t: "train" if t else "frozen", projection.trainable_mask(params)
        ),
    )


def _typed_key(key: jax.Array) -> jax.Array:
    """Accepts a typed key, or wraps legacy ``uint32[2]`` key data into one."""
    if jnp.issubdtype(key.dtype, jax.dtypes.prng_key):
        return key
    return jax.random.wrap_key_data(key)


def init(config: PolicyConfig, key: jax.Array) -> TrainState:
    """Initialises params (from zero dummy inputs of the configured shapes), EMA and optimiser.

    Args:
      config: policy config (validated here).
      key: PRNG key, typically ``jax.random.key(config.seed)``.

    Returns:
      The state at step 0; ``ema_params`` starts as a copy of ``params``.
    """
    config.require_resolved().validate()
    key_params, key_train = jax.random.split(_typed_key(key))
    obs, actions, level = dummy_inputs(config)
    params = PolicyNet(config).init({"params": key_params}, obs, actions, level, False)["params"]
    if config.encoder.kind == "dinov2" and config.encoder.dinov2_pretrained:
        backbone = dinov2_weights.load_dinov2_params(
            config.encoder.dinov2_weights or None, vit_config(config)
        )
        params = projection.with_pretrained_backbone(params, backbone)
    return TrainState(
        params=params,
        # A copy, not an alias: callers donate the whole state to the train chunk.
        ema_params=jax.tree.map(jnp.copy, params),
        opt_state=make_optimizer(config).init(params),
        step=jnp.zeros((), jnp.int32),
        key=key_train,
    )


def param_counts(params: Any) -> tuple[int, int]:
    """Total and learnable parameters of a policy (DINOv2-DP Table I's P_T and P_L):
    everything but a frozen DINOv2 backbone learns."""
    return projection.count_params(params)


def _check_shape(name: str, x: Any, expected: tuple[int | str, ...]) -> None:
    """Raises if ``x.shape`` differs from ``expected`` (a ``"B"`` entry matches any size)."""
    shape = getattr(x, "shape", None)
    ok = shape is not None and len(shape) == len(expected)
    ok = ok and all(e == "B" or s == e for s, e in zip(shape, expected, strict=True))
    if not ok:
        want = "[" + ", ".join(str(e) for e in expected) + "]"
        raise ValueError(f"{name} must be {want}; got {shape}")


def check_obs(config: PolicyConfig, obs: dict[str, Any]) -> int:
    """Checks an observation dict against the config; returns the batch size B.

    Raises:
      ValueError: naming the missing entry, or the expected and the received shape.
    """
    t = config.obs_horizon
    expected = {}
    if config.num_cams > 0:
        size = config.image_size
        expected["rgb"] = ("B", t, config.num_cams, size, size, 3)
    if config.proprio_dim > 0:
        expected["proprio"] = ("B", t, config.proprio_dim)
    if config.num_tasks > 0:
        expected["task"] = ("B",)
    sizes = set()
    for name, shape in expected.items():
        if name not in obs:
            raise ValueError(f"obs needs {name!r} {list(shape)}; got keys {sorted(obs)}")
        _check_shape(f"obs[{name!r}]", obs[name], shape)
        sizes.add(obs[name].shape[0])
    if "rgb" in expected and not (
        obs["rgb"].dtype == jnp.uint8 or jnp.issubdtype(obs["rgb"].dtype, jnp.floating)
    ):
        raise ValueError(f"obs['rgb'] must be uint8 (or float in [0, 1]); got {obs['rgb'].dtype}")
    if "task" in expected and not jnp.issubdtype(obs["task"].dtype, jnp.integer):
        raise ValueError(f"obs['task'] must hold integer task indices; got {obs['task'].dtype}")
    if len(sizes) != 1:
        raise ValueError(f"obs entries disagree on the batch size: {sorted(sizes)}")
    return sizes.pop()


def check_batch(config: PolicyConfig, batch: Batch) -> int:
    """Checks a training batch (see the module docstring); returns B."""
    if "obs" not in batch or "action" not in batch:
        raise ValueError(f"batch needs 'obs' and 'action'; got keys {sorted(batch)}")
    b = check_obs(config, batch["obs"])
    _check_shape("batch['action']", batch["action"], (b, config.pred_horizon, config.action_dim))
    return b


def _denoiser(config: PolicyConfig, params: Any, cond: jax.Array, train: bool, rngs: dict):
    """beso's ``D(x, sigma)``: EDM preconditioning around the EncoderDecoder ``F``."""

    def model_fn(x_in, c_noise):
        return PolicyNet(config).apply(
            {"params": params}, cond, x_in, c_noise, train, rngs=rngs, method=PolicyNet.decode
        )

    return functools.partial(edm.denoise, model_fn, sigma_data=config.diffusion.sigma_data)


def _eps_predictor(config: PolicyConfig, params: Any, cond: jax.Array):
    """dp_unet's ``eps(x_t, t)``: the UNet conditioned on the encoded observation."""

    def eps_fn(x_t, t):
        return PolicyNet(config).apply(
            {"params": params}, cond, x_t, t, False, method=PolicyNet.decode
        )

    return eps_fn


def sample_camera_mask(config: PolicyConfig, key: jax.Array, batch_size: int) -> jax.Array:
    """Training camera dropout (BESO-ACT-dropout, DisDP Sec. 4.1): ``[B, To, C]`` float32.

    Each camera of each sample is dropped (0) with probability ``p =
    camera_dropout`` (``~ Bernoulli(p)`` independently) for all ``To`` steps,
    as a failed camera stays failed; a sample whose cameras would all be
    dropped keeps one of them (``~ U{0..C-1}``), so the expected fraction of
    dropped cameras is ``p - p^C / C``.

    Args:
      config: policy config (camera_dropout, num_cams, obs_horizon).
      key: PRNG key.
      batch_size: B.

    Returns:
      [B, To, C] availability, 1 kept and 0 dropped.
    """
    key_drop, key_keep = jax.random.split(key)
    shape = (batch_size, config.num_cams)
    dropped = jax.random.bernoulli(key_drop, config.representation.camera_dropout, shape)
    rescued = jax.random.randint(key_keep, (batch_size,), 0, config.num_cams)
    all_dropped = jnp.all(dropped, axis=-1, keepdims=True)
    rescue = jnp.arange(config.num_cams) == rescued[:, None]
    kept = ~dropped | (all_dropped & rescue)
    mask = kept.astype(jnp.float32)[:, None, :]
    return jnp.broadcast_to(mask, (batch_size, config.obs_horizon, config.num_cams))


def disentanglement_losses(
    config: PolicyConfig,
    shared: jax.Array,
    private: jax.Array,
    camera_mask: jax.Array | None = None,
) -> dict[str, jax.Array]:
    """DisDP Eq. 10, 11 and 13 on ``[B, To, C, D]`` embeddings, per step, mean over To.

    Each observation step ``t`` is its own contrastive problem over the ``B``
    states of that step (the steps of one sample are nearly the same frame, so
    they are neither positives nor negatives of each other); the three losses
    are the means over ``t`` of ``contrastive.shared_contrastive_loss``,
    ``private_contrastive_loss`` and ``orthogonality_loss``, with the dropped
    cameras of ``camera_mask`` left out.

    Args:
      config: policy config (contrastive_temperature).
      shared: [B, To, C, D] shared embeddings ``v``.
      private: [B, To, C, D] private embeddings ``u``.
      camera_mask: optional [B, To, C] availability (> 0 available).

    Returns:
      ``{"shared": L_shared, "private": L_private, "ortho": L_ortho}`` scalars.
    """
    if camera_mask is None:
        camera_mask = jnp.ones(shared.shape[:3], jnp.float32)
    tau = config.representation.contrastive_temperature

    def step_losses(v, u, m):  # [B, C, D], [B, C, D], [B, C]
        return {
            "shared": contrastive.shared_contrastive_loss(v, m, temperature=tau),
            "private": contrastive.private_contrastive_loss(u, m, temperature=tau),
            "ortho": contrastive.orthogonality_loss(v, u, m),
        }

    per_step = jax.vmap(step_losses, in_axes=1)(shared, private, camera_mask)
    return {name: jnp.mean(value) for name, value in per_step.items()}


def _policy_loss(
    config: PolicyConfig,
    params: Any,
    batch: Batch,
    camera_mask: jax.Array | None,
    key: jax.Array,
    cond_probe: jax.Array | None = None,
) -> tuple[jax.Array, tuple[jax.Array, jax.Array] | None]:
    """The kind's own loss (bc MSE, beso Eq. 9, dp_unet eps-MSE) and the embeddings;
    ``cond_probe`` (zeros like the condition) is added to the condition, so its
    gradient is the policy loss's alone (``gradient_probes``)."""
    key_dropout, key_noise = jax.random.split(key)
    rngs = {"dropout": key_dropout}
    model, actions = PolicyNet(config), batch["action"].astype(jnp.float32)
    variables = {"params": params}
    if config.kind == "bc" and not config.disentangled:
        pred = model.apply(variables, batch["obs"], None, None, True, camera_mask, rngs=rngs)
        return jnp.mean((pred - actions) ** 2), None
    cond, embeddings = model.apply(
        variables, batch["obs"], camera_mask, method=PolicyNet.encode_with_embeddings
    )
    if cond_probe is not None:
        cond = cond + cond_probe
    if config.kind == "bc":
        pred = model.apply(variables, cond, None, None, True, rngs=rngs, method=PolicyNet.decode)
        loss = jnp.mean((pred - actions) ** 2)
    elif config.kind == "beso":
        denoise_fn = _denoiser(config, params, cond, True, rngs)
        loss = edm.score_matching_loss(denoise_fn, key_noise, actions, edm_config(config))
    else:
        eps_fn = _eps_predictor(config, params, cond)
        loss = ddpm.epsilon_loss(eps_fn, key_noise, actions, ddpm_schedule(config))
    return loss, embeddings


def gradient_probes(config: PolicyConfig, batch_size: int) -> dict[str, jax.Array]:
    """Zero inputs whose gradients split a disentangled model's embedding gradient by loss.

    ``"cond"`` [B, N, D] is added to the transformer's observation tokens, which only
    the policy loss reads; ``"shared"`` and ``"private"`` [B, To, C, D] are added to
    ``v`` and ``u`` where only the disentanglement losses read them. Adding zeros
    changes no value, and the gradients with respect to them are, for the same
    tensors ``v`` and ``u``, the policy loss's and ``lambda_disent L_disent +
    lambda_ortho L_ortho``'s parts of the total (DisDP Eq. 14), from the one
    backward pass that training takes anyway.
    """
    b, t, c, d = batch_size, config.obs_horizon, config.num_cams, config.representation.disent_dim
    return {
        "cond": jnp.zeros((b, config.num_obs_tokens, config.token_dim), jnp.float32),
        "shared": jnp.zeros((b, t, c, d), jnp.float32),
        "private": jnp.zeros((b, t, c, d), jnp.float32),
    }


def embedding_gradients(config: PolicyConfig, probe_grads: dict[str, jax.Array]) -> dict:
    """The policy's and the disentanglement terms' gradients on ``(v, u)``, from the
    gradients of ``gradient_probes``: ``{"policy": (dv, du), "disent": (dv, du)}``,
    each [B, To, C, D].

    The policy's are the ``v[c]``, ``u[c]`` tokens of the condition (the task token
    first and the proprio token last of each step left out; ``disentangled_tokens``
    gives the layout).
    """
    g = probe_grads["cond"][:, 1:] if config.num_tasks > 0 else probe_grads["cond"]
    b, t, c = g.shape[0], config.obs_horizon, config.num_cams
    steps = g.reshape(b, t, -1, g.shape[-1])[:, :, : 2 * c]  # [B, To, 2C, D]
    pairs = steps.reshape(b, t, c, 2, -1)
    return {
        "policy": (pairs[:, :, :, 0], pairs[:, :, :, 1]),
        "disent": (probe_grads["shared"], probe_grads["private"]),
    }


def loss_fn(
    config: PolicyConfig,
    params: Any,
    batch: Batch,
    key: jax.Array,
    probes: dict[str, jax.Array] | None = None,
) -> tuple[jax.Array, Metrics]:
    """Training loss of ``config.kind`` on one batch.

    * bc: ``mean ||pi(s) - a||^2`` over the normalised chunk (DisDP Sec. 4.1).
    * beso: ``E[lambda(s) ||D(a + n; s) - a||^2]``, DisDP Eq. 9 with the EDM
      preconditioning of the EncoderDecoder as ``D`` (``edm.score_matching_loss``).
    * dp_unet: ``MSE(eps, eps_theta(O, A^k, k))``, DINOv2-DP Eq. 1
      (``ddpm.epsilon_loss``).
    * disentangled (DisBC, DisDP): DisDP Eq. 14, ``L = L_policy + lambda_disent
      (L_shared + L_private) + lambda_ortho L_ortho`` (``disentanglement_losses``).

    With ``image_shift > 0`` a shift key is split off first and the batch's images
    are randomly shifted (``augment.random_shift``, one draw per sample).
    With ``camera_dropout > 0`` the key first gives a camera key, from which
    ``sample_camera_mask`` drops cameras of the batch (their images are zeroed,
    and they are left out of the disentangled losses).

    Args:
      config: policy config.
      params: PolicyNet params.
      batch: ``{"obs": ..., "action": [B, H, Da]}`` (module docstring).
      key: PRNG key, split into dropout and diffusion-noise keys (after a camera
        key when camera_dropout > 0).
      probes: optional ``gradient_probes`` of a disentangled config (zeros: the
        loss is unchanged; their gradients split the embeddings' gradient).

    Returns:
      ``(scalar loss, metrics)``: ``{"loss": loss}``; disentangled configs add
      ``loss_policy``, ``loss_shared``, ``loss_private``, ``loss_disent`` and
      ``loss_ortho``; camera dropout adds ``camera_dropped``, the fraction of
      cameras dropped.
    """
    b = check_batch(config, batch)
    if probes is not None and not config.disentangled:
        raise ValueError("gradient probes split the embeddings of a disentangled config only")
    camera_mask, metrics = None, {}
    if config.representation.image_shift > 0:
        key, key_shift = jax.random.split(key)
        obs = dict(batch["obs"])
        obs["rgb"] = augment.random_shift(
            key_shift, obs["rgb"], config.representation.image_shift, num_batch_dims=1
        )
        batch = {**batch, "obs": obs}
    if config.representation.camera_dropout > 0:
        key, key_cameras = jax.random.split(key)
        camera_mask = sample_camera_mask(config, key_cameras, b)
        metrics["camera_dropped"] = 1.0 - jnp.mean(camera_mask)
    cond_probe = None if probes is None else probes["cond"]
    loss, embeddings = _policy_loss(config, params, batch, camera_mask, key, cond_probe)
    if config.disentangled:
        if probes is not None:
            embeddings = (embeddings[0] + probes["shared"], embeddings[1] + probes["private"])
        terms = disentanglement_losses(config, *embeddings, camera_mask)
        disent = terms["shared"] + terms["private"]  # Eq. 12
        metrics.update(
            loss_policy=loss,
            loss_shared=terms["shared"],
            loss_private=terms["private"],
            loss_disent=disent,
            loss_ortho=terms["ortho"],
        )
        loss = (
            loss
            + config.representation.lambda_disent * disent
            + config.representation.lambda_ortho * terms["ortho"]
        )
    return loss, {"loss": loss, **metrics}


def update(config: PolicyConfig, state: TrainState, batch: Batch) -> tuple[TrainState, Metrics]:
    """One AdamW step on ``batch``, then ``ema <- d * ema + (1 - d) * params``.

    Args:
      config: policy config.
      state: current state; its key is split into the loss key and the next key.
      batch: training batch (module docstring).

    Returns:
      ``(next state, metrics)`` with scalar ``"train/loss"``, ``"train/grad_norm"``
      (before clipping) and ``"train/lr"`` (the rate this step used), plus
      ``"train/<name>"`` for every further term of ``loss_fn``'s metrics. A
      disentangled config adds ``"train/grad_norm_embed_policy"`` and
      ``"train/grad_norm_embed_disent"``: the global norms of the policy loss's and
      the weighted disentanglement terms' gradients on the embeddings ``(v, u)``
      (``gradient_probes``), which tell which of them steers the heads and encoders.
    """
    key_loss, key_next = jax.random.split(state.key)
    grad_fn = jax.value_and_grad(loss_fn, argnums=(1, 4), has_aux=True)
    probes = gradient_probes(config, check_batch(config, batch)) if config.disentangled else None
    (_, aux), (grads, probe_grads) = grad_fn(config, state.params, batch, key_loss, probes)
    with jax.named_scope("optimizer"):  # scope names: eval.bench profile's stages
        updates, opt_state = make_optimizer(config).update(grads, state.opt_state, state.params)
        params = optax.apply_updates(state.params, updates)
    d = config.optim.ema_decay
    with jax.named_scope("ema"):
        ema_params = jax.tree.map(lambda e, p: d * e + (1.0 - d) * p, state.ema_params, params)
    metrics = {f"train/{name}": value for name, value in aux.items()}
    metrics["train/grad_norm"] = optax.global_norm(grads)
    if probes is not None:
        split = embedding_gradients(config, probe_grads)
        metrics["train/grad_norm_embed_policy"] = optax.global_norm(split["policy"])
        metrics["train/grad_norm_embed_disent"] = optax.global_norm(split["disent"])
    metrics["train/lr"] = make_lr_schedule(config)(state.step)
    new_state = state.replace(
        params=params, ema_params=ema_params, opt_state=opt_state, step=state.step + 1, key=key_next
    )
    return new_state, metrics


def check_camera_mask(config: PolicyConfig, camera_mask: Any, batch_size: int) -> jax.Array:
    """An ``act`` camera mask as ``[B, To, C]``: ``[B, C]`` is held over the ``To`` steps.

    Raises:
      ValueError: if the config has no cameras or the mask has another shape.
    """
    if config.num_cams < 1:
        raise ValueError("camera_mask given, but the config has no cameras (num_cams=0)")
    mask = jnp.asarray(camera_mask)
    b, t, c = batch_size, config.obs_horizon, config.num_cams
    if mask.shape == (b, c):
        mask = jnp.broadcast_to(mask[:, None, :], (b, t, c))
    if mask.shape != (b, t, c):
        raise ValueError(
            f"camera_mask must be [B, To, C] = {[b, t, c]} or [B, C]; got {mask.shape}"
        )
    return mask


def act(
    config: PolicyConfig,
    params: Any,
    obs: dict[str, Any],
    key: jax.Array,
    camera_mask: jax.Array | None = None,
) -> jax.Array:
    """Predicts a normalised action chunk (dropout off).

    * bc: one forward pass.
    * beso: ``config.diffusion.sampler`` over ``karras_sigmas(num_sampling_steps,
      sigma_min, sigma_max, rho)`` from ``N(0, sigma_max^2 I)``.
    * dp_unet: deterministic DDIM with ``num_inference_steps`` steps (clipped x0).

    The observation is encoded once; diffusion steps rerun only the head.

    Args:
      config: policy config.
      params: PolicyNet params (usually ``state.ema_params``).
      obs: observation dict (module docstring).
      key: PRNG key of the sampler (unused by bc).
      camera_mask: optional availability ``[B, To, C]`` or ``[B, C]`` (> 0 kept,
        0 dropped: its images are zeroed, DisDP Eq. 2; module docstring). None
        keeps every camera.

    Returns:
      [B, H, Da] actions clipped to [-1, 1]; execute ``[:, To-1 : To-1+Ta]``.
    """
    b = check_obs(config, obs)
    if camera_mask is not None:
        camera_mask = check_camera_mask(config, camera_mask, b)
    model, shape = PolicyNet(config), (b, config.pred_horizon, config.action_dim)
    if config.kind == "bc":
        chunk = model.apply({"params": params}, obs, None, None, False, camera_mask)
        return jnp.clip(chunk, -1.0, 1.0)
    cond = model.apply({"params": params}, obs, camera_mask, method=PolicyNet.encode)
    if config.kind == "beso":
        sigmas = edm.karras_sigmas(
            config.diffusion.num_sampling_steps,
            config.diffusion.sigma_min,
            config.diffusion.sigma_max,
            config.diffusion.rho,
        )
        sampler = _EDM_SAMPLERS[config.diffusion.sampler]
        chunk = sampler(_denoiser(config, params, cond, False, {}), key, shape, sigmas)
    else:
        eps_fn = _eps_predictor(config, params, cond)
        chunk = ddpm.sample_ddim(
            eps_fn, key, shape, ddpm_schedule(config), config.diffusion.num_inference_steps
        )
    return jnp.clip(chunk, -1.0, 1.0)


def make_train_chunk(
    config: PolicyConfig, sample_batch_fn: Callable[[Any, jax.Array], Batch], num_updates: int
) -> Callable[[TrainState, Any], tuple[TrainState, Metrics]]:
    """Builds ``train_chunk(state, data) -> (state, metrics)``: ``num_updates`` updates in
    one scan.

    Each update draws its batch as ``sample_batch_fn(data, key_batch)`` inside the scan,
    so sampling (and any re-rendering of observations) is part of the same compiled
    program. The demonstrations come in as the argument ``data`` rather than through
    a closure, which would compile them into the program as constants
    (``mjxrobust.data.batches``). Jit the result once and donate the state::

        sampler = make_sample_batch_fn(...)
        train_chunk = jax.jit(make_train_chunk(config, sampler.fn, 100), donate_argnums=0)
        state, metrics = train_chunk(state, sampler.data)

    Args:
      config: policy config (validated here).
      sample_batch_fn: pure ``(data, key) -> batch`` (module docstring for the batch).
      num_updates: updates per call (>= 1).

    Returns:
      The chunk function; its metrics are the means over the chunk's updates.
    """
    config.validate()
    if num_updates < 1:
        raise ValueError(f"num_updates must be >= 1; got {num_updates}")

    def train_chunk(state: TrainState, data: Any) -> tuple[TrainState, Metrics]:
        def train_body(state: TrainState, _) -> tuple[TrainState, Metrics]:
            key_batch, key_state = jax.random.split(state.key)
            batch = sample_batch_fn(data, key_batch)
            return update(config, state.replace(key=key_state), batch)

        if num_updates == 1:  # no loop: XLA:CPU runs convolutions in loop bodies far slower
            return train_body(state, None)
        state, metrics = jax.lax.scan(train_body, state, length=num_updates)
        return state, jax.tree.map(lambda m: jnp.mean(m, axis=0), metrics)

    return train_chunk
