"""The SAC family as pure functions: ``init``, ``update``, ``act``, PAD's ``pad_adapt``.

``init`` builds a ``TrainState`` for an observation dict and an action size;
``update`` takes one SAC step on a transition batch (encoder + critic + model
heads, then actor, then temperature, then the Polyak targets); ``act`` samples
(or takes the mean of) the tanh-Gaussian policy. Nothing here is jit-ed: the
caller owns the jit boundary (``train.make_train_step`` scans them), e.g.::

    config = default_config("mvdeepmdp", state_keys=("pose", "twist", "force"))
    state = init(config, obs_example, action_dim, jax.random.key(config.seed))
    state, metrics = jax.jit(update)(state, batch)

Batch contract (batch-first; ``obs`` and ``next_obs`` dicts as the env's)::

    batch = {
        "obs": {"rgb": [B, C, H, W, 3] uint8, "<state key>": [B, D_k], ...},
        "action": [B, A] float32 in [-1, 1],
        "reward": [B] float32,
        "discount": [B] float32,          # 0 on termination, 1 otherwise
        "next_obs": {...like obs},
    }

Gradient paths (MVDeepMDP Sec. III-B): the encoder is trained by the critic
loss and the representation loss; the actor sees ``stop_gradient`` of the
latent. The actor and temperature steps reuse the latent of the critic step
(the encoder before its update), which saves an encoder pass.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Mapping
from typing import Any

import flax.struct
import jax
import jax.numpy as jnp
import optax

from mjxrobust.agents.rl import losses
from mjxrobust.agents.rl import networks as nets
from mjxrobust.agents.rl.config import SACConfig
from mjxrobust.representation import augment

Batch = dict[str, Any]
Metrics = dict[str, jax.Array]


@dataclasses.dataclass(frozen=True)
class AgentSpec:
    """Static description of an agent: config, modalities and action size (hashable)."""

    config: SACConfig
    modalities: tuple[tuple[str, str], ...]  # ((name, "image" | "state"), ...)
    action_dim: int

    @property
    def num_modalities(self) -> int:
        """M."""
        return len(self.modalities)

    @property
    def latent_size(self) -> int:
        """Dz, the actor/critic input size."""
        return nets.fused_dim(self.config, self.num_modalities)

    @property
    def target_entropy(self) -> float:
        """``config.critic.target_entropy``, or ``-|A|``."""
        te = self.config.critic.target_entropy
        return -float(self.action_dim) if te is None else te

    @property
    def encoder(self) -> nets.ModalityEncoders:
        """The per-modality Gaussian encoders."""
        return nets.ModalityEncoders(self.config, tuple(k for _, k in self.modalities))

    @property
    def actor(self) -> nets.Actor:
        """The tanh-Gaussian policy head."""
        c = self.config
        return nets.Actor(
            c.critic.hidden_dims, self.action_dim, c.critic.log_std_min, c.critic.log_std_max
        )

    @property
    def critic(self) -> nets.Critic:
        """The twin soft Q-functions."""
        return nets.Critic(self.config.critic.hidden_dims)

    def gaussian_head(self, out_dim: int) -> nets.GaussianHead:
        """A transition/reward model head with ``out_dim`` Gaussian outputs."""
        c = self.config
        return nets.GaussianHead(
            c.representation.model_hidden_dims,
            out_dim,
            c.encoder.log_var_min,
            c.encoder.log_var_max,
        )


@flax.struct.dataclass
class TrainState:
    """Learner state, an immutable pytree; update with ``.replace(...)``."""

    params: Any  # {"encoder", "actor", "critic", "aux"} flax params, float32 leaves
    target_params: Any  # {"encoder", "critic"}: Polyak averages of those params
    critic_opt_state: Any  # AdamW state over {"encoder", "critic", "aux"}
    actor_opt_state: Any  # AdamW state over params["actor"]
    log_alpha: jax.Array  # [] float32, log of the entropy temperature
    alpha_opt_state: Any  # Adam state over log_alpha
    step: jax.Array  # [] int32, updates taken so far
    key: jax.Array  # [] typed PRNG key for augmentation, sampling and masks
    spec: AgentSpec = flax.struct.field(pytree_node=False)


def make_optimizer(
    lr: float, weight_decay: float, grad_clip: float
) -> optax.GradientTransformation:
    """AdamW (MVDeepMDP Sec. IV-B), after global-norm clipping when ``grad_clip > 0``."""
    opt = optax.adamw(lr, weight_decay=weight_decay)
    return optax.chain(optax.clip_by_global_norm(grad_clip), opt) if grad_clip > 0 else opt


def _optimizers(config: SACConfig):
    network = make_optimizer(config.optim.lr, config.optim.weight_decay, config.optim.grad_clip)
    return network, network, optax.adam(config.optim.temperature_lr)


def _typed_key(key: jax.Array) -> jax.Array:
    """Accepts a typed key, or wraps legacy ``uint32[2]`` key data into one."""
    if jnp.issubdtype(key.dtype, jax.dtypes.prng_key):
        return key
    return jax.random.wrap_key_data(key)


def make_spec(config: SACConfig, obs_example: Mapping[str, Any], action_dim: int) -> AgentSpec:
    """The ``AgentSpec`` of ``config`` for one (unbatched) observation and an action size."""
    config.validate()
    if action_dim < 1:
        raise ValueError(f"action_dim must be >= 1; got {action_dim}")
    return AgentSpec(config, nets.modality_names(config, obs_example), int(action_dim))


def _aux_inputs(spec: AgentSpec) -> dict[str, tuple[Any, tuple[jax.Array, ...]]]:
    """The objective's model heads and dummy inputs: ``{name: (module, inputs)}``."""
    c, a, dz, d, m = (
        spec.config,
        spec.action_dim,
        spec.latent_size,
        spec.config.encoder.latent_dim,
        spec.num_modalities,
    )
    if c.objective == "pad":
        inverse = nets.InverseDynamics(c.representation.model_hidden_dims, a)
        return {"inverse": (inverse, (jnp.zeros((1, dz)), jnp.zeros((1, dz))))}
    if c.objective in ("deepmdp", "dbc"):
        za = (jnp.zeros((1, dz + a)),)
        return {"transition": (spec.gaussian_head(dz), za), "reward": (spec.gaussian_head(1), za)}
    if c.objective == "mvdeepmdp":
        per_mod = nets.PerModalityGaussianHead(
            m, c.representation.model_hidden_dims, d, c.encoder.log_var_min, c.encoder.log_var_max
        )
        return {
            "modality_transition": (per_mod, (jnp.zeros((1, m, d + a)),)),
            "joint_transition": (spec.gaussian_head(d), (jnp.zeros((1, m * d + a)),)),
            "reward": (spec.gaussian_head(1), (jnp.zeros((1, d + a)),)),
        }
    return {}


def _aux_module(spec: AgentSpec, name: str):
    return _aux_inputs(spec)[name][0]


def init(
    config: SACConfig, obs_example: Mapping[str, Any], action_dim: int, key: jax.Array
) -> TrainState:
    """Initialises params, targets, optimisers and temperature.

    Args:
      config: agent config (validated here).
      obs_example: one observation dict without a batch axis (arrays or
        ``ShapeDtypeStruct``), e.g. ``jax.eval_shape(env.reset, key).obs``.
      action_dim: A.
      key: PRNG key, typically ``jax.random.key(config.seed)``.

    Returns:
      The state at step 0; targets start as copies of the online params.
    """
    spec = make_spec(config, obs_example, action_dim)
    keys = jax.random.split(_typed_key(key), 5)
    obs = jax.tree.map(lambda x: jnp.zeros((1, *x.shape), x.dtype), dict(obs_example))
    mask = jnp.ones((1, spec.num_modalities))
    z, a = jnp.zeros((1, spec.latent_size)), jnp.zeros((1, action_dim))
    inputs = nets.modality_inputs(config, obs)
    aux = {
        name: module.init(jax.random.fold_in(keys[3], i), *dummy)["params"]
        for i, (name, (module, dummy)) in enumerate(sorted(_aux_inputs(spec).items()))
    }
    params = {
        "encoder": spec.encoder.init(keys[0], inputs, mask)["params"],
        "actor": spec.actor.init(keys[1], z)["params"],
        "critic": spec.critic.init(keys[2], z, a)["params"],
        "aux": aux,
    }
    critic_opt, actor_opt, alpha_opt = _optimizers(config)
    log_alpha = jnp.log(jnp.asarray(config.critic.init_temperature, jnp.float32))
    return TrainState(
        params=params,
        # Copies, not aliases: callers donate the whole state.
        target_params=jax.tree.map(jnp.copy, {k: params[k] for k in ("encoder", "critic")}),
        critic_opt_state=critic_opt.init(_critic_side(params)),
        actor_opt_state=actor_opt.init(params["actor"]),
        log_alpha=log_alpha,
        alpha_opt_state=alpha_opt.init(log_alpha),
        step=jnp.zeros((), jnp.int32),
        key=keys[4],
        spec=spec,
    )


def _critic_side(params: Any) -> dict[str, Any]:
    return {k: params[k] for k in ("encoder", "critic", "aux")}


# -- observations: masks and augmentation ----------------------------------------------------


def sample_modality_mask(key: jax.Array, batch_size: int, num: int, drop: float) -> jax.Array:
    """``[B, M]`` float32 presence: each modality dropped ``~ Bernoulli(drop)``, one kept.

    A sample whose modalities would all be dropped keeps one ``~ U{0..M-1}``.
    ``drop = 0`` gives all ones.
    """
    if drop <= 0.0:
        return jnp.ones((batch_size, num), jnp.float32)
    key_drop, key_keep = jax.random.split(key)
    kept = ~jax.random.bernoulli(key_drop, drop, (batch_size, num))
    rescue = jnp.arange(num) == jax.random.randint(key_keep, (batch_size, 1), 0, num)
    kept = kept | (~jnp.any(kept, -1, keepdims=True) & rescue)
    return kept.astype(jnp.float32)


def augment_images(config: SACConfig, fn, key: jax.Array, obs: Mapping[str, jax.Array]) -> dict:
    """Applies ``fn(key, images)`` to every image entry ``[B, C, H, W, 3]`` of ``obs``."""
    out = dict(obs)
    for i, name in enumerate(config.image_keys):
        if name in obs:
            out[name] = fn(jax.random.fold_in(key, i), obs[name])
    return out


def _shift(config: SACConfig):
    return functools.partial(augment.random_shift, pad=config.representation.image_pad)


def _views(config: SACConfig, key: jax.Array, batch: Batch) -> tuple[list, list, list[float]]:
    """Observation views of the critic loss, next-observation views of the target, weights.

    none/pad/deepmdp/dbc/mvdeepmdp: the batch as is. DrQ (Kostrikov et al. 2020):
    K = M random shifts of both, the target and the Q loss averaged over them
    (weights 1/K). SVEA (Hansen et al. 2021): a shift of both, plus a random
    convolution of the shifted observation in the Q loss only, weighted
    ``svea_alpha`` (shifted) and ``svea_beta`` (convolved).
    """
    obs, next_obs = batch["obs"], batch["next_obs"]
    if config.objective == "drq":
        k = config.representation.num_augmentations
        keys = jax.random.split(key, 2 * k)
        obs_views = [augment_images(config, _shift(config), keys[i], obs) for i in range(k)]
        next_views = [
            augment_images(config, _shift(config), keys[k + i], next_obs) for i in range(k)
        ]
        return obs_views, next_views, [1.0 / k] * k
    if config.objective == "svea":
        key_obs, key_next, key_conv = jax.random.split(key, 3)
        shifted = augment_images(config, _shift(config), key_obs, obs)
        convolved = augment_images(config, augment.random_conv, key_conv, shifted)
        next_shifted = augment_images(config, _shift(config), key_next, next_obs)
        return (
            [shifted, convolved],
            [next_shifted],
            [config.representation.svea_alpha, config.representation.svea_beta],
        )
    return [obs], [next_obs], [1.0]


def _stack(views: list[dict]) -> dict:
    return jax.tree.map(lambda *xs: jnp.concatenate(xs, axis=0), *views)


def _first(tree: Any, batch_size: int) -> Any:
    return jax.tree.map(lambda x: x[:batch_size], tree)


# -- representation objectives -----------------------------------------------------------------


def _apply(spec: AgentSpec, aux_params: Any, name: str, *inputs: jax.Array):
    return _aux_module(spec, name).apply({"params": aux_params[name]}, *inputs)


def _latent_model_terms(
    spec: AgentSpec, aux_params: Any, enc: nets.Encoding, enc_next: nets.Encoding, batch: Batch
) -> dict[str, jax.Array]:
    """DeepMDP's transition and reward losses on the fused latent (``losses.transition_reward_loss``)."""
    za = jnp.concatenate([enc.latent, batch["action"]], axis=-1)
    pred_mean, pred_log_var = _apply(spec, aux_params, "transition", za)
    pred_reward = _apply(spec, aux_params, "reward", za)[0][..., 0]
    return losses.transition_reward_loss(
        pred_mean, pred_log_var, enc_next.fused_mean, pred_reward, batch["reward"]
    )


def _mvdeepmdp_terms(
    spec: AgentSpec, aux_params: Any, enc: nets.Encoding, enc_next: nets.Encoding, batch: Batch
) -> tuple[jax.Array, dict[str, jax.Array]]:
    """Runs the MVDeepMDP models on ``z^i_t`` and ``z^joint_t`` and evaluates Eq. 9-11."""
    action = batch["action"]
    present = (enc.mask > 0)[..., None]
    z_mod = jnp.where(present, enc.sample, 0.0)  # [B, M, D] z^i_t (missing ones zeroed)
    a_mod = jnp.broadcast_to(action[:, None, :], (*z_mod.shape[:2], action.shape[-1]))
    prior_next = _apply(
        spec, aux_params, "modality_transition", jnp.concatenate([z_mod, a_mod], -1)
    )
    flat = jnp.concatenate([z_mod.reshape(z_mod.shape[0], -1), action], -1)
    joint_prior_next = _apply(spec, aux_params, "joint_transition", flat)
    r_mod = _apply(spec, aux_params, "reward", jnp.concatenate([z_mod, a_mod], -1))
    r_joint = _apply(spec, aux_params, "reward", jnp.concatenate([enc.latent, action], -1))
    return losses.mvdeepmdp_loss(
        posterior_next=(enc_next.mean, enc_next.log_var),
        prior_next=prior_next,
        joint_posterior_next=(enc_next.fused_mean, enc_next.fused_log_var),
        joint_prior_next=joint_prior_next,
        reward=batch["reward"],
        reward_dist=(r_mod[0][..., 0], r_mod[1][..., 0]),
        joint_reward_dist=(r_joint[0][..., 0], r_joint[1][..., 0]),
        mask=enc.mask,
        beta=spec.config.representation.beta,
        kl_balance=spec.config.representation.kl_balance,
    )


def representation_loss(
    spec: AgentSpec,
    aux_params: Any,
    enc: nets.Encoding,
    enc_next: nets.Encoding,
    batch: Batch,
    key: jax.Array,
) -> tuple[jax.Array, Metrics]:
    """The objective's auxiliary loss on encodings of ``obs`` and ``next_obs`` (with gradient).

    * none, drq, svea: 0 (their representation comes from augmentation).
    * pad: inverse dynamics ``(z_t, z_{t+1}) -> a_t`` (``losses.inverse_dynamics_loss``).
    * deepmdp: Gaussian latent transition + reward regression
      (``losses.transition_reward_loss``).
    * dbc: DeepMDP's losses plus the bisimulation loss (``losses.bisimulation_loss``)
      with the transition model's predictions (from the stopped latent) as targets.
    * mvdeepmdp: ``-J_M`` of Eq. 11 (``losses.mvdeepmdp_loss``).

    Returns:
      ``(scalar loss, terms)``.
    """
    objective = spec.config.objective
    if objective == "pad":
        pred = _apply(spec, aux_params, "inverse", enc.fused_mean, enc_next.fused_mean)
        loss = losses.inverse_dynamics_loss(pred, batch["action"])
        return loss, {"inverse": loss}
    if objective in ("deepmdp", "dbc"):
        terms = _latent_model_terms(spec, aux_params, enc, enc_next, batch)
        loss = terms["transition"] + terms["reward"]
        if objective == "dbc":
            za = jnp.concatenate([jax.lax.stop_gradient(enc.fused_mean), batch["action"]], -1)
            next_mean, next_log_var = _apply(spec, aux_params, "transition", za)
            perm = jax.random.permutation(key, enc.latent.shape[0])
            terms["bisim"] = losses.bisimulation_loss(
                enc.fused_mean,
                batch["reward"],
                next_mean,
                jnp.exp(0.5 * next_log_var),
                perm,
                spec.config.critic.discount,
            )
            loss = loss + terms["bisim"]
        return loss, terms
    if objective == "mvdeepmdp":
        return _mvdeepmdp_terms(spec, aux_params, enc, enc_next, batch)
    return jnp.zeros(()), {}


# -- update -------------------------------------------------------------------------------------


def _encode(spec: AgentSpec, params: Any, obs: dict, mask: jax.Array, key: jax.Array):
    return nets.encode(spec.config, spec.encoder, params, obs, mask, key)


def _policy(spec: AgentSpec, actor_params: Any, z: jax.Array, key: jax.Array):
    mean, log_std = spec.actor.apply({"params": actor_params}, z)
    return losses.sample_tanh_gaussian(key, mean, log_std)


def _critic_side_loss(
    trainable: Any, state: TrainState, batch: Batch, key: jax.Array
) -> tuple[jax.Array, tuple[Metrics, jax.Array]]:
    """Eq. 7 over the views of ``_views`` plus ``rep_coef`` times the representation loss.

    Returns ``(loss, (metrics, stopped latent [B, Dz] of the first observation view))``.
    """
    spec, c = state.spec, state.spec.config
    b = batch["action"].shape[0]
    keys = jax.random.split(key, 7)
    mask = sample_modality_mask(keys[0], b, spec.num_modalities, c.representation.modality_dropout)
    obs_views, next_views, weights = _views(c, keys[1], batch)
    tile = lambda x, n: jnp.concatenate([x] * n, axis=0)  # noqa: E731
    n_next, n_obs = len(next_views), len(obs_views)
    # TD target: actor on the online encoding, target critics on the target encoding.
    enc_next = _encode(spec, trainable["encoder"], _stack(next_views), tile(mask, n_next), keys[2])
    next_action, next_log_prob = _policy(
        spec, state.params["actor"], jax.lax.stop_gradient(enc_next.latent), keys[3]
    )
    enc_next_target = _encode(
        spec, state.target_params["encoder"], _stack(next_views), tile(mask, n_next), keys[4]
    )
    next_q = spec.critic.apply(
        {"params": state.target_params["critic"]}, enc_next_target.latent, next_action
    )
    alpha = jnp.exp(state.log_alpha)
    reward, discount = tile(batch["reward"], n_next), tile(batch["discount"], n_next)
    target = losses.soft_td_target(
        reward, discount, next_q, next_log_prob, alpha, c.critic.discount
    )
    target = jnp.mean(target.reshape(n_next, b), axis=0)  # DrQ: average over the K views
    # Q loss over the observation views.
    enc = _encode(spec, trainable["encoder"], _stack(obs_views), tile(mask, n_obs), keys[5])
    q = spec.critic.apply({"params": trainable["critic"]}, enc.latent, tile(batch["action"], n_obs))
    q_loss = sum(
        w * losses.critic_loss(q[i * b : (i + 1) * b], target) for i, w in enumerate(weights)
    )
    rep_loss, rep_terms = representation_loss(
        spec, trainable["aux"], _first(enc, b), _first(enc_next, b), batch, keys[6]
    )
    metrics = {
        "critic_loss": q_loss,
        "rep_loss": rep_loss,
        "q": jnp.mean(q[:b]),
        "target_q": jnp.mean(target),
        **{f"rep/{k}": v for k, v in rep_terms.items()},
    }
    return q_loss + c.representation.rep_coef * rep_loss, (
        metrics,
        jax.lax.stop_gradient(enc.latent[:b]),
    )


def update(state: TrainState, batch: Batch) -> tuple[TrainState, Metrics]:
    """One SAC step: critic side (encoder, critics, model heads), actor, temperature, targets.

    Args:
      state: current state; its key is split into the step's keys and the next key.
      batch: transition batch (module docstring).

    Returns:
      ``(next state, metrics)``, scalar ``train/...`` metrics: ``critic_loss``,
      ``actor_loss``, ``alpha``, ``alpha_loss``, ``entropy`` (``-E log pi``),
      ``q``, ``target_q``, ``rep_loss`` and ``rep/<term>``.
    """
    spec, c = state.spec, state.spec.config
    critic_opt, actor_opt, alpha_opt = _optimizers(c)
    key_critic, key_actor, key_next = jax.random.split(state.key, 3)
    trainable = _critic_side(state.params)
    grad_fn = jax.value_and_grad(_critic_side_loss, has_aux=True)
    (_, (metrics, z)), grads = grad_fn(trainable, state, batch, key_critic)
    updates, critic_opt_state = critic_opt.update(grads, state.critic_opt_state, trainable)
    trainable = optax.apply_updates(trainable, updates)
    alpha = jnp.exp(state.log_alpha)

    def actor_fn(actor_params):
        action, log_prob = _policy(spec, actor_params, z, key_actor)
        q = spec.critic.apply({"params": trainable["critic"]}, z, action)
        return losses.actor_loss(log_prob, q, alpha), log_prob

    (actor_loss, log_prob), actor_grads = jax.value_and_grad(actor_fn, has_aux=True)(
        state.params["actor"]
    )
    actor_updates, actor_opt_state = actor_opt.update(
        actor_grads, state.actor_opt_state, state.params["actor"]
    )
    actor_params = optax.apply_updates(state.params["actor"], actor_updates)
    alpha_loss, alpha_grad = jax.value_and_grad(losses.temperature_loss)(
        state.log_alpha, log_prob, spec.target_entropy
    )
    alpha_update, alpha_opt_state = alpha_opt.update(alpha_grad, state.alpha_opt_state)
    params = {**trainable, "actor": actor_params}
    online = {k: params[k] for k in ("encoder", "critic")}
    metrics = {
        **metrics,
        "actor_loss": actor_loss,
        "alpha": alpha,
        "alpha_loss": alpha_loss,
        "entropy": -jnp.mean(log_prob),
    }
    new_state = state.replace(
        params=params,
        target_params=losses.polyak_update(state.target_params, online, c.critic.tau),
        critic_opt_state=critic_opt_state,
        actor_opt_state=actor_opt_state,
        log_alpha=optax.apply_updates(state.log_alpha, alpha_update),
        alpha_opt_state=alpha_opt_state,
        step=state.step + 1,
        key=key_next,
    )
    return new_state, {f"train/{k}": v for k, v in metrics.items()}


# -- acting and PAD test-time adaptation --------------------------------------------------------


def act(
    state: TrainState,
    obs: Mapping[str, jax.Array],
    key: jax.Array,
    deterministic: bool = False,
    mask: jax.Array | None = None,
) -> jax.Array:
    """Actions for a batch of observations.

    Stochastic (Algorithm 1): ``z ~ q(z|x)``, ``a ~ pi(a|z)``; deterministic:
    the fused posterior mean and ``tanh`` of the policy mean.

    Args:
      state: learner state (uses ``params``).
      obs: batched observation dict ``[B, ...]``.
      key: PRNG key.
      deterministic: evaluation mode.
      mask: optional ``[B, M]`` modality presence (``spec.modalities`` order).

    Returns:
      ``[B, A]`` actions in ``[-1, 1]``.
    """
    spec = state.spec
    b = jax.tree.leaves(obs)[0].shape[0]
    mask = jnp.ones((b, spec.num_modalities)) if mask is None else mask
    key_enc, key_act = jax.random.split(key)
    enc = nets.encode(
        spec.config, spec.encoder, state.params["encoder"], obs, mask, key_enc, not deterministic
    )
    mean, log_std = spec.actor.apply({"params": state.params["actor"]}, enc.latent)
    if deterministic:
        return jnp.tanh(mean)
    return losses.sample_tanh_gaussian(key_act, mean, log_std)[0]


def init_pad_adaptation(state: TrainState) -> Any:
    """Adam state (``pad_lr``) for PAD's test-time adaptation of ``params["encoder"]``."""
    if state.spec.config.objective != "pad":
        raise ValueError(
            f"PAD adaptation needs objective='pad'; got {state.spec.config.objective!r}"
        )
    return optax.adam(state.spec.config.representation.pad_lr).init(state.params["encoder"])


def pad_adapt(
    state: TrainState,
    opt_state: Any,
    obs: Mapping[str, jax.Array],
    action: jax.Array,
    next_obs: Mapping[str, jax.Array],
    key: jax.Array,
) -> tuple[TrainState, Any, Metrics]:
    """One PAD test-time step (Hansen et al. 2021): inverse dynamics on observed transitions.

    Adapts only the encoder (the inverse-dynamics head, actor and critics stay
    fixed) by one Adam step on ``losses.inverse_dynamics_loss`` over
    ``pad_batch_size`` randomly shifted copies of each transition (copies are
    identical without images). Call once per environment step during
    evaluation; the adapted encoder persists in the returned state.

    Args:
      state: learner state of a "pad" agent.
      opt_state: from ``init_pad_adaptation`` (or a previous call).
      obs: ``[E, ...]`` observations at ``t``.
      action: ``[E, A]`` actions taken.
      next_obs: ``[E, ...]`` observations at ``t + 1``.
      key: PRNG key of the augmentation.

    Returns:
      ``(state with the adapted encoder, opt_state, {"eval/pad_loss": loss before the step})``.
    """
    spec, c = state.spec, state.spec.config
    e = action.shape[0]
    n = c.representation.pad_batch_size if any(k == "image" for _, k in spec.modalities) else 1
    key_obs, key_next, key_enc = jax.random.split(key, 3)
    tile = lambda tree: jax.tree.map(lambda x: jnp.concatenate([x] * n, 0), dict(tree))  # noqa: E731
    obs_aug = augment_images(c, _shift(c), key_obs, tile(obs))
    next_aug = augment_images(c, _shift(c), key_next, tile(next_obs))
    mask = jnp.ones((e * n, spec.num_modalities))

    def loss_fn(encoder_params):
        enc = _encode(spec, encoder_params, obs_aug, mask, key_enc)
        enc_next = _encode(spec, encoder_params, next_aug, mask, key_enc)
        pred = _apply(spec, state.params["aux"], "inverse", enc.fused_mean, enc_next.fused_mean)
        return losses.inverse_dynamics_loss(pred, jnp.concatenate([action] * n, 0))

    loss, grads = jax.value_and_grad(loss_fn)(state.params["encoder"])
    updates, opt_state = optax.adam(c.representation.pad_lr).update(grads, opt_state)
    encoder = optax.apply_updates(state.params["encoder"], updates)
    return (
        state.replace(params={**state.params, "encoder": encoder}),
        opt_state,
        {"eval/pad_loss": loss},
    )
