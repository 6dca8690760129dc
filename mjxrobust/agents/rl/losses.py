"""Pure losses of the SAC family over arrays: SAC (Haarnoja et al. 2018), the tanh-Gaussian
policy, Polyak averaging, and the representation objectives (PAD, DeepMDP, DBC, MVDeepMDP).

Shape letters: ``B`` batch, ``A`` action dims, ``M`` modalities, ``D`` latent dims.
Everything is a plain function of arrays; the networks that produce the arrays are
run in ``learner``.
"""

from __future__ import annotations

import functools
import math
from typing import Any

import jax
import jax.numpy as jnp

from mjxrobust.representation import poe

_LOG_2PI = math.log(2.0 * math.pi)


# -- tanh-squashed Gaussian policy -----------------------------------------------------


def tanh_log_det_jacobian(pre_tanh: jax.Array) -> jax.Array:
    """``sum_a log(1 - tanh(u_a)^2)``, computed stably as ``2 (log 2 - u - softplus(-2u))``.

    Args:
      pre_tanh: ``[..., A]`` pre-squash actions ``u``.

    Returns:
      ``[...]``.
    """
    return jnp.sum(2.0 * (math.log(2.0) - pre_tanh - jax.nn.softplus(-2.0 * pre_tanh)), -1)


def tanh_gaussian_log_prob(pre_tanh: jax.Array, mean: jax.Array, log_std: jax.Array) -> jax.Array:
    """``log pi(tanh(u))`` for ``u ~ N(mean, exp(log_std)^2)`` (SAC, Haarnoja et al. 2018, Eq. 21).

    ``log N(u; mean, std) - sum_a log(1 - tanh(u_a)^2)``, the change of variables
    of ``a = tanh(u)``.

    Args:
      pre_tanh: ``[..., A]`` pre-squash actions ``u``.
      mean: ``[..., A]``.
      log_std: ``[..., A]``.

    Returns:
      ``[...]`` log-densities of the squashed actions.
    """
    z = (pre_tanh - mean) * jnp.exp(-log_std)
    gaussian = jnp.sum(-0.5 * jnp.square(z) - log_std - 0.5 * _LOG_2PI, axis=-1)
    return gaussian - tanh_log_det_jacobian(pre_tanh)


def sample_tanh_gaussian(
    key: jax.Array, mean: jax.Array, log_std: jax.Array
) -> tuple[jax.Array, jax.Array]:
    """Reparameterised ``a = tanh(mean + std * eps)`` and its log-probability.

    Args:
      key: a ``jax.random.key``.
      mean: ``[..., A]``.
      log_std: ``[..., A]``.

    Returns:
      ``(action [..., A] in (-1, 1), log_prob [...])``.
    """
    pre_tanh = mean + jnp.exp(log_std) * jax.random.normal(key, mean.shape, mean.dtype)
    return jnp.tanh(pre_tanh), tanh_gaussian_log_prob(pre_tanh, mean, log_std)


# -- SAC ------------------------------------------------------------------------------------


def soft_td_target(
    reward: jax.Array,
    discount: jax.Array,
    next_q: jax.Array,
    next_log_prob: jax.Array,
    alpha: jax.Array | float,
    gamma: float,
) -> jax.Array:
    """Soft TD target ``y = r + gamma d (min_i Q_target_i(z', a') - alpha log pi(a'|z'))``.

    MVDeepMDP Eq. 7's ``y_t`` with the discount (and ``d = 0`` on termination;
    ``d = 1`` on a time-limit truncation, which bootstraps). Gradients are stopped.

    Args:
      reward: ``[B]``.
      discount: ``[B]`` continuation ``d`` in {0, 1}.
      next_q: ``[B, 2]`` target critics at ``(z', a' ~ pi(.|z'))``.
      next_log_prob: ``[B]`` ``log pi(a'|z')``.
      alpha: temperature.
      gamma: discount factor.

    Returns:
      ``[B]`` targets.
    """
    soft_value = jnp.min(next_q, axis=-1) - alpha * next_log_prob
    return jax.lax.stop_gradient(reward + gamma * discount * soft_value)


def critic_loss(q: jax.Array, target: jax.Array, weight: jax.Array | None = None) -> jax.Array:
    """``sum_i E_b[w_b 1/2 (Q_i(z_b, a_b) - y_b)^2]``, MVDeepMDP Eq. 7 summed over the twins.

    Args:
      q: ``[B, 2]`` the twin critics.
      target: ``[B]`` TD targets ``y`` (treated as constants).
      weight: optional ``[B]`` per-sample weights (SVEA's alpha/beta); default 1.

    Returns:
      Scalar.
    """
    err = 0.5 * jnp.square(q - jax.lax.stop_gradient(target)[:, None])
    if weight is not None:
        err = err * weight[:, None]
    return jnp.sum(jnp.mean(err, axis=0))


def actor_loss(log_prob: jax.Array, q: jax.Array, alpha: jax.Array | float) -> jax.Array:
    """``E[alpha log pi(a|z) - min_i Q_i(z, a)]``, MVDeepMDP Eq. 8 (alpha held constant).

    Args:
      log_prob: ``[B]`` ``log pi(a|z)`` of reparameterised actions.
      q: ``[B, 2]`` critics at those actions.
      alpha: temperature (gradient stopped).

    Returns:
      Scalar.
    """
    return jnp.mean(jax.lax.stop_gradient(alpha) * log_prob - jnp.min(q, axis=-1))


def temperature_loss(log_alpha: jax.Array, log_prob: jax.Array, target_entropy: float) -> jax.Array:
    """``E[-alpha (log pi(a|z) + H_target)]`` with ``alpha = exp(log_alpha)`` (SAC v2, Eq. 18).

    Its gradient raises alpha when the policy's entropy ``-log pi`` is below the
    target and lowers it when above.

    Args:
      log_alpha: scalar, the learned parameter.
      log_prob: ``[B]`` log-probabilities (gradient stopped).
      target_entropy: ``H_target``, usually ``-|A|``.

    Returns:
      Scalar.
    """
    return jnp.mean(-jnp.exp(log_alpha) * jax.lax.stop_gradient(log_prob + target_entropy))


def polyak_update(target: Any, online: Any, tau: float) -> Any:
    """``target <- (1 - tau) target + tau online``, leaf by leaf (EMA target networks)."""
    return jax.tree.map(lambda t, o: (1.0 - tau) * t + tau * o, target, online)


# -- representation objectives ---------------------------------------------------------------


def gaussian_log_likelihood(x: jax.Array, mean: jax.Array, log_var: jax.Array) -> jax.Array:
    """Elementwise ``log N(x; mean, exp(log_var))``."""
    return -0.5 * (_LOG_2PI + log_var + jnp.square(x - mean) * jnp.exp(-log_var))


def inverse_dynamics_loss(pred_action: jax.Array, action: jax.Array) -> jax.Array:
    """PAD's self-supervised loss: ``E_b ||a_pred - a||^2 / A`` (MSE, Hansen et al. 2021).

    Args:
      pred_action: ``[B, A]`` inverse-dynamics predictions from ``(z_t, z_{t+1})``.
      action: ``[B, A]`` actions taken.
    """
    return jnp.mean(jnp.square(pred_action - action))


def transition_reward_loss(
    pred_mean: jax.Array,
    pred_log_var: jax.Array,
    next_latent: jax.Array,
    pred_reward: jax.Array,
    reward: jax.Array,
) -> dict[str, jax.Array]:
    """DeepMDP's latent-model losses (Gelada et al. 2019), with a Gaussian transition.

    ``L_P = E_b[-sum_d log N(sg(z'_d); mu_d, sigma_d^2)] / D`` against the (stopped)
    encoding of the next observation, as DBC's transition model trains, and
    ``L_R = E_b[(R(z, a) - r)^2]``.

    Args:
      pred_mean: ``[B, D]`` predicted next latent mean.
      pred_log_var: ``[B, D]`` its log-variance.
      next_latent: ``[B, D]`` encoding of the next observation (gradient stopped).
      pred_reward: ``[B]`` predicted reward.
      reward: ``[B]``.

    Returns:
      ``{"transition": L_P, "reward": L_R}``.
    """
    target = jax.lax.stop_gradient(next_latent)
    nll = -jnp.mean(gaussian_log_likelihood(target, pred_mean, pred_log_var))
    return {"transition": nll, "reward": jnp.mean(jnp.square(pred_reward - reward))}


def bisimulation_loss(
    latent: jax.Array,
    reward: jax.Array,
    next_mean: jax.Array,
    next_std: jax.Array,
    permutation: jax.Array,
    gamma: float,
) -> jax.Array:
    """DBC's on-policy bisimulation loss (Zhang et al. 2021, Eq. 4).

    Pairs each sample ``i`` with ``j = permutation[i]`` and regresses the latent
    distance onto the bisimulation target::

        L = E_i ( ||z_i - z_j||_1 - |r_i - r_j| - gamma W_2(P_i, P_j) )^2

    with ``W_2`` of the diagonal Gaussian latent transitions
    ``sqrt(||mu_i - mu_j||^2 + ||sigma_i - sigma_j||^2)``. The reward and
    transition terms are targets (gradient stopped); only ``z`` is trained.

    Args:
      latent: ``[B, D]`` encodings ``z``.
      reward: ``[B]``.
      next_mean: ``[B, D]`` predicted next-latent means.
      next_std: ``[B, D]`` predicted next-latent standard deviations.
      permutation: ``[B]`` int, the pairing.
      gamma: discount of the metric.

    Returns:
      Scalar.
    """
    z_dist = jnp.sum(jnp.abs(latent - latent[permutation]), axis=-1)
    r_dist = jnp.abs(reward - reward[permutation])
    w2 = jnp.sqrt(
        jnp.sum(jnp.square(next_mean - next_mean[permutation]), -1)
        + jnp.sum(jnp.square(next_std - next_std[permutation]), -1)
        + 1e-12
    )
    target = jax.lax.stop_gradient(r_dist + gamma * w2)
    return jnp.mean(jnp.square(z_dist - target))


def _masked_modality_mean(values: jax.Array, mask: jax.Array) -> jax.Array:
    """``[B, M] -> [B]``: mean over the present modalities (0 when none)."""
    present = (mask > 0).astype(values.dtype)
    return jnp.sum(values * present, -1) / jnp.maximum(jnp.sum(present, -1), 1.0)


def balanced_kl(
    balance: float,
    mean_q: jax.Array,
    log_var_q: jax.Array,
    mean_p: jax.Array,
    log_var_p: jax.Array,
) -> jax.Array:
    """``KL(q || p)`` summed over the last axis, with KL balancing (DreamerV2, Hafner et
    al. 2021, Sec. 2): ``balance KL(sg(q) || p) + (1 - balance) KL(q || sg(p))``. Its
    value is the KL's; ``balance`` of the gradient trains the prior ``p`` (the transition
    model) and ``1 - balance`` the posterior ``q`` (the encoder)."""
    sg = jax.lax.stop_gradient
    towards_q = poe.kl_diag_gaussians(sg(mean_q), sg(log_var_q), mean_p, log_var_p)
    towards_p = poe.kl_diag_gaussians(mean_q, log_var_q, sg(mean_p), sg(log_var_p))
    return balance * towards_q + (1.0 - balance) * towards_p


def mvdeepmdp_loss(
    posterior_next: tuple[jax.Array, jax.Array],
    prior_next: tuple[jax.Array, jax.Array],
    joint_posterior_next: tuple[jax.Array, jax.Array],
    joint_prior_next: tuple[jax.Array, jax.Array],
    reward: jax.Array,
    reward_dist: tuple[jax.Array, jax.Array],
    joint_reward_dist: tuple[jax.Array, jax.Array],
    mask: jax.Array,
    beta: float = 1.0,
    kl_balance: float | None = None,
) -> tuple[jax.Array, dict[str, jax.Array]]:
    """Negative MVDeepMDP objective ``-J_M = beta J_DYN - J_REW`` (Eq. 9-11), batch mean.

    * Eq. 9: ``J_DYN = 1/M sum_i KL(q(z^i_{t+1}|x^i_{t+1}) || p(z~^i_{t+1}|z^i_t, a_t))
      + KL(q(z^joint_{t+1}|x_{t+1}) || p(z~^joint_{t+1}|z^1_t..z^M_t, a_t))``;
    * Eq. 10: ``J_REW = 1/M sum_i log p(r_t|z^i_t, a_t) + log p(r_t|z^joint_t, a_t)``;
    * Eq. 11: ``J_M = J_REW - beta J_DYN``.

    ``1/M sum_i`` runs over the modalities present in ``mask`` (all, without
    masking). KLs are ``poe.kl_diag_gaussians`` summed over ``D`` (``balanced_kl``
    with ``kl_balance``: the same values, the gradient split between the two sides).

    Args:
      posterior_next: ``(mean, log_var)`` ``[B, M, D]``, per-modality encoders at ``t + 1``.
      prior_next: ``(mean, log_var)`` ``[B, M, D]``, per-modality transition models.
      joint_posterior_next: ``(mean, log_var)`` ``[B, D]``, fused posterior at ``t + 1``.
      joint_prior_next: ``(mean, log_var)`` ``[B, D]``, joint transition model.
      reward: ``[B]``.
      reward_dist: ``(mean, log_var)`` ``[B, M]`` of the shared reward decoder on ``z^i_t``.
      joint_reward_dist: ``(mean, log_var)`` ``[B]`` of the decoder on ``z^joint_t``.
      mask: ``[B, M]`` modality presence at ``t`` and ``t + 1``.
      beta: KL weight.
      kl_balance: None: the plain KL; else ``balanced_kl``'s share of the prior side.

    Returns:
      ``(loss, terms)`` with scalar terms ``kl_modality``, ``kl_joint``, ``dyn``
      (Eq. 9), ``rew_modality``, ``rew_joint`` and ``rew`` (Eq. 10).
    """
    kl = poe.kl_diag_gaussians if kl_balance is None else functools.partial(balanced_kl, kl_balance)
    kl_mod = kl(*posterior_next, *prior_next)  # [B, M]
    kl_joint = kl(*joint_posterior_next, *joint_prior_next)  # [B]
    ll_mod = gaussian_log_likelihood(reward[:, None], *reward_dist)  # [B, M]
    ll_joint = gaussian_log_likelihood(reward, *joint_reward_dist)  # [B]
    kl_mod, ll_mod = _masked_modality_mean(kl_mod, mask), _masked_modality_mean(ll_mod, mask)
    dyn, rew = kl_mod + kl_joint, ll_mod + ll_joint
    terms = {
        "kl_modality": jnp.mean(kl_mod),
        "kl_joint": jnp.mean(kl_joint),
        "dyn": jnp.mean(dyn),
        "rew_modality": jnp.mean(ll_mod),
        "rew_joint": jnp.mean(ll_joint),
        "rew": jnp.mean(rew),
    }
    return jnp.mean(beta * dyn - rew), terms
