"""Discrete-time DDPM / DDIM diffusion with epsilon prediction.

Implements Ho et al. 2020 ("Denoising Diffusion Probabilistic Models") with the
cosine schedule of Nichol & Dhariwal 2021, and the DDIM sampler of Song et al.
2021, as Diffusion Policy (Chi et al. 2023) uses them through diffusers'
``DDPMScheduler`` / ``DDIMScheduler``: ``beta_schedule="squaredcos_cap_v2"``,
100 training steps, ``prediction_type="epsilon"``, ``variance_type="fixed_small"``,
``clip_sample=True`` (predicted ``x0`` clipped to ``[-1, 1]``), and for DDIM
``set_alpha_to_one=True``, ``steps_offset=0`` with "leading" timestep spacing.
The loss is Eq. 1 and the reverse step Eq. 2 of the DINOv2 diffusion-policy
paper (Sec. II-A).

The noise-prediction network is passed as a value,
``eps_fn(x_t [B, ...], t [B] int32) -> [B, ...]``, with the observation
conditioning closed over. Data are expected normalised to ``[-1, 1]``. Nothing
here is jit-ed; ``shape``, ``num_inference_steps`` and ``clip_sample`` are
static under ``jax.jit``.
"""

import math
from collections.abc import Callable

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np

EpsFn = Callable[[jax.Array, jax.Array], jax.Array]


@flax.struct.dataclass
class DDPMSchedule:
    """Noise schedule of a T-step discrete diffusion, indexed by ``t = 0 .. T-1``."""

    betas: jax.Array  # [T] float32, beta_t = 1 - alpha_t
    alphas: jax.Array  # [T] float32, alpha_t = 1 - beta_t
    alphas_cumprod: jax.Array  # [T] float32, alpha_bar_t = prod_{s <= t} alpha_s

    @property
    def num_steps(self) -> int:
        """Number of training timesteps T."""
        return self.betas.shape[0]


def cosine_betas(num_steps: int, max_beta: float = 0.999) -> jax.Array:
    """Cosine schedule of Nichol & Dhariwal 2021 (Eq. 17), diffusers' ``squaredcos_cap_v2``.

    ``alpha_bar(u) = cos((u + 0.008) / 1.008 * pi / 2)^2`` and
    ``beta_i = min(1 - alpha_bar((i + 1) / T) / alpha_bar(i / T), max_beta)``.
    Computed in float64 on the host (the schedule is a constant), returned as
    float32, like diffusers.

    Args:
      num_steps: number of diffusion steps T.
      max_beta: cap on each beta (keeps the last steps from being singular).

    Returns:
      [T] betas.
    """
    if num_steps < 1:
        raise ValueError(f"num_steps must be >= 1; got {num_steps}")
    u = np.arange(num_steps + 1, dtype=np.float64) / num_steps
    alpha_bar = np.cos((u + 0.008) / 1.008 * math.pi / 2.0) ** 2
    betas = np.minimum(1.0 - alpha_bar[1:] / alpha_bar[:-1], max_beta)
    return jnp.asarray(betas, jnp.float32)


def make_schedule(num_steps: int, max_beta: float = 0.999) -> DDPMSchedule:
    """Builds the ``squaredcos_cap_v2`` schedule with its cumulative products.

    Args:
      num_steps: number of diffusion steps T (Diffusion Policy: 100).
      max_beta: cap on each beta.

    Returns:
      The schedule.
    """
    betas = np.asarray(cosine_betas(num_steps, max_beta), np.float64)
    alphas = 1.0 - betas
    return DDPMSchedule(
        betas=jnp.asarray(betas, jnp.float32),
        alphas=jnp.asarray(alphas, jnp.float32),
        alphas_cumprod=jnp.asarray(np.cumprod(alphas), jnp.float32),
    )


def _per_example(values: jax.Array, t: jax.Array, ndim: int) -> jax.Array:
    """Gathers ``values[t]`` and appends axes to broadcast against ``ndim``-d data."""
    gathered = values[jnp.asarray(t)]
    return gathered.reshape(gathered.shape + (1,) * (ndim - gathered.ndim))


def add_noise(schedule: DDPMSchedule, x0: jax.Array, noise: jax.Array, t: jax.Array) -> jax.Array:
    """Forward process ``q(x_t | x_0)``: ``sqrt(abar_t) x0 + sqrt(1 - abar_t) eps`` (Ho Eq. 4).

    Args:
      schedule: noise schedule.
      x0: [B, ...] clean samples.
      noise: [B, ...] standard normal noise ``eps``.
      t: [B] int timesteps in ``0 .. T-1`` (or a scalar for the batch).

    Returns:
      [B, ...] noisy samples ``x_t``.
    """
    abar = _per_example(schedule.alphas_cumprod, t, x0.ndim)
    return jnp.sqrt(abar) * x0 + jnp.sqrt(1.0 - abar) * noise


def epsilon_loss(eps_fn: EpsFn, key: jax.Array, x0: jax.Array, schedule: DDPMSchedule) -> jax.Array:
    """Noise-prediction loss ``MSE(eps, eps_theta(x_t, t))`` (Ho Eq. 14; DINOv2-DP Eq. 1).

    ``t ~ U{0, ..., T-1}`` per example and ``eps ~ N(0, I)``; ``key`` is split
    as ``key_t, key_noise = jax.random.split(key)``.

    Args:
      eps_fn: noise predictor ``eps_fn(x_t [B, ...], t [B]) -> [B, ...]``.
      key: PRNG key.
      x0: [B, H, Da] clean action chunks, normalised to ``[-1, 1]``.
      schedule: noise schedule.

    Returns:
      Scalar mean squared error over the batch and all action axes.
    """
    key_t, key_noise = jax.random.split(key)
    t = jax.random.randint(key_t, x0.shape[:1], 0, schedule.num_steps)
    noise = jax.random.normal(key_noise, x0.shape, x0.dtype)
    eps_pred = eps_fn(add_noise(schedule, x0, noise, t), t)
    return jnp.mean((eps_pred - noise) ** 2)


def predict_x0(
    schedule: DDPMSchedule, x_t: jax.Array, eps: jax.Array, t: jax.Array, clip_sample: bool
) -> jax.Array:
    """Inverts the forward process: ``x0 = (x_t - sqrt(1 - abar_t) eps) / sqrt(abar_t)``.

    Args:
      schedule: noise schedule.
      x_t: [B, ...] noisy samples.
      eps: [B, ...] predicted noise.
      t: scalar or [B] int timesteps.
      clip_sample: clip the estimate to ``[-1, 1]`` (diffusers' ``clip_sample``).

    Returns:
      [B, ...] estimate of ``x0``.
    """
    abar = _per_example(schedule.alphas_cumprod, t, x_t.ndim)
    x0 = (x_t - jnp.sqrt(1.0 - abar) * eps) / jnp.sqrt(abar)
    return jnp.clip(x0, -1.0, 1.0) if clip_sample else x0


def posterior_mean_variance(
    schedule: DDPMSchedule, x0: jax.Array, x_t: jax.Array, t: jax.Array
) -> tuple[jax.Array, jax.Array]:
    """Posterior ``q(x_{t-1} | x_t, x_0)`` (Ho Eq. 6-7), "fixed_small" variance.

    ``mean = sqrt(abar_{t-1}) beta_t / (1 - abar_t) x0
    + sqrt(alpha_t) (1 - abar_{t-1}) / (1 - abar_t) x_t`` and
    ``var = (1 - abar_{t-1}) / (1 - abar_t) beta_t``, with ``abar_{-1} = 1``
    (so ``var = 0`` at ``t = 0``). Like diffusers, ``beta_t`` here is
    ``1 - abar_t / abar_{t-1}``, and the variance is floored at 1e-20.

    Args:
      schedule: noise schedule.
      x0: [B, ...] (predicted) clean samples.
      x_t: [B, ...] noisy samples.
      t: scalar int timestep.

    Returns:
      ``(mean [B, ...], variance [])``.
    """
    abar_t = schedule.alphas_cumprod[t]
    abar_prev = jnp.where(t > 0, schedule.alphas_cumprod[jnp.maximum(t - 1, 0)], 1.0)
    alpha_t = abar_t / abar_prev
    beta_t = 1.0 - alpha_t
    coef_x0 = jnp.sqrt(abar_prev) * beta_t / (1.0 - abar_t)
    coef_xt = jnp.sqrt(alpha_t) * (1.0 - abar_prev) / (1.0 - abar_t)
    variance = jnp.maximum((1.0 - abar_prev) / (1.0 - abar_t) * beta_t, 1e-20)
    return coef_x0 * x0 + coef_xt * x_t, variance


def ddpm_step(
    schedule: DDPMSchedule,
    eps: jax.Array,
    x_t: jax.Array,
    t: jax.Array,
    key: jax.Array,
    clip_sample: bool = True,
) -> jax.Array:
    """One ancestral DDPM step ``x_t -> x_{t-1}`` (Ho Alg. 2; DINOv2-DP Eq. 2).

    ``x_{t-1} = mu(x0_hat, x_t) + sigma_t z`` with ``x0_hat`` from the predicted
    noise (optionally clipped) and ``sigma_t^2`` the posterior variance; no
    noise is added at ``t = 0``. Matches diffusers' ``DDPMScheduler.step``.

    Args:
      schedule: noise schedule.
      eps: [B, ...] predicted noise ``eps_theta(x_t, t)``.
      x_t: [B, ...] current samples.
      t: scalar int timestep.
      key: PRNG key for ``z``.
      clip_sample: clip ``x0_hat`` to ``[-1, 1]``.

    Returns:
      [B, ...] samples at ``t - 1``.
    """
    x0 = predict_x0(schedule, x_t, eps, t, clip_sample)
    mean, variance = posterior_mean_variance(schedule, x0, x_t, t)
    std = jnp.where(t > 0, jnp.sqrt(variance), 0.0)
    return mean + std * jax.random.normal(key, x_t.shape, x_t.dtype)


def sample_ddpm(
    eps_fn: EpsFn,
    key: jax.Array,
    shape: tuple[int, ...],
    schedule: DDPMSchedule,
    clip_sample: bool = True,
) -> jax.Array:
    """Full-chain DDPM sampling from ``x_T ~ N(0, I)`` over ``t = T-1 .. 0``.

    Args:
      eps_fn: noise predictor ``eps_fn(x_t [B, ...], t [B]) -> [B, ...]``.
      key: PRNG key.
      shape: sample shape ``(B, ...)``, e.g. ``(B, H, Da)``.
      schedule: noise schedule.
      clip_sample: clip each ``x0_hat`` to ``[-1, 1]``.

    Returns:
      ``shape`` samples.
    """

    def ddpm_body(x, step):
        t, step_key = step
        eps = eps_fn(x, jnp.full(shape[:1], t, jnp.int32))
        return ddpm_step(schedule, eps, x, t, step_key, clip_sample), None

    key_prior, key_steps = jax.random.split(key)
    timesteps = jnp.arange(schedule.num_steps - 1, -1, -1, dtype=jnp.int32)
    step_keys = jax.random.split(key_steps, schedule.num_steps)
    x = jax.random.normal(key_prior, shape)
    x, _ = jax.lax.scan(ddpm_body, x, (timesteps, step_keys))
    return x


def ddim_timesteps(num_train_steps: int, num_inference_steps: int) -> np.ndarray:
    """Diffusers' "leading" DDIM spacing (``steps_offset=0``).

    With ``k = T // n``: ``[(n-1) k, ..., k, 0]``; each step goes from ``t`` to
    ``t - k`` and the last from 0 to "clean" (``abar = 1``). E.g. T=100, n=10:
    90, 80, ..., 0.

    Args:
      num_train_steps: T.
      num_inference_steps: n, in ``1 .. T``.

    Returns:
      [n] decreasing int32 timesteps.
    """
    if not 1 <= num_inference_steps <= num_train_steps:
        raise ValueError(
            f"num_inference_steps must be in 1..{num_train_steps}; got {num_inference_steps}"
        )
    step_ratio = num_train_steps // num_inference_steps
    return (np.arange(num_inference_steps) * step_ratio)[::-1].astype(np.int32)


def ddim_step(
    schedule: DDPMSchedule,
    eps: jax.Array,
    x_t: jax.Array,
    t: jax.Array,
    prev_t: jax.Array,
    key: jax.Array,
    eta: float = 0.0,
    clip_sample: bool = True,
) -> jax.Array:
    """One DDIM step ``x_t -> x_{prev_t}`` (Song et al. 2021, Eq. 12), as diffusers.

    ``x_prev = sqrt(abar_prev) x0_hat + sqrt(1 - abar_prev - s^2) eps + s z`` with
    ``s = eta sqrt((1 - abar_prev) / (1 - abar_t) (1 - abar_t / abar_prev))`` and
    ``abar_prev = 1`` when ``prev_t < 0``. The direction term uses the
    unclipped ``eps``.

    Args:
      schedule: noise schedule.
      eps: [B, ...] predicted noise at ``t``.
      x_t: [B, ...] current samples.
      t: scalar int timestep.
      prev_t: scalar int next timestep (< t; negative means clean).
      key: PRNG key for ``z`` (unused when ``eta == 0``).
      eta: 0 deterministic DDIM, 1 DDPM-like noise.
      clip_sample: clip ``x0_hat`` to ``[-1, 1]``.

    Returns:
      [B, ...] samples at ``prev_t``.
    """
    abar_t = schedule.alphas_cumprod[t]
    abar_prev = jnp.where(prev_t >= 0, schedule.alphas_cumprod[jnp.maximum(prev_t, 0)], 1.0)
    x0 = predict_x0(schedule, x_t, eps, t, clip_sample)
    variance = (1.0 - abar_prev) / (1.0 - abar_t) * (1.0 - abar_t / abar_prev)
    std = eta * jnp.sqrt(variance)
    direction = jnp.sqrt(jnp.maximum(1.0 - abar_prev - std**2, 0.0)) * eps
    x_prev = jnp.sqrt(abar_prev) * x0 + direction
    return x_prev + std * jax.random.normal(key, x_t.shape, x_t.dtype)


def sample_ddim(
    eps_fn: EpsFn,
    key: jax.Array,
    shape: tuple[int, ...],
    schedule: DDPMSchedule,
    num_inference_steps: int,
    eta: float = 0.0,
    clip_sample: bool = True,
) -> jax.Array:
    """DDIM sampling over ``ddim_timesteps`` from ``x ~ N(0, I)``.

    Args:
      eps_fn: noise predictor ``eps_fn(x_t [B, ...], t [B]) -> [B, ...]``.
      key: PRNG key.
      shape: sample shape ``(B, ...)``.
      schedule: noise schedule.
      num_inference_steps: number of denoising steps n (<= T).
      eta: 0 deterministic, 1 DDPM-like.
      clip_sample: clip each ``x0_hat`` to ``[-1, 1]``.

    Returns:
      ``shape`` samples.
    """
    timesteps = ddim_timesteps(schedule.num_steps, num_inference_steps)
    step_ratio = schedule.num_steps // num_inference_steps

    def ddim_body(x, step):
        t, step_key = step
        eps = eps_fn(x, jnp.full(shape[:1], t, jnp.int32))
        return ddim_step(schedule, eps, x, t, t - step_ratio, step_key, eta, clip_sample), None

    key_prior, key_steps = jax.random.split(key)
    step_keys = jax.random.split(key_steps, num_inference_steps)
    x = jax.random.normal(key_prior, shape)
    x, _ = jax.lax.scan(ddim_body, x, (jnp.asarray(timesteps), step_keys))
    return x
