"""Score-based (EDM) diffusion: preconditioning, noise-level sampling, loss, samplers.

Implements the design of Karras et al. 2022, "Elucidating the Design Space of
Diffusion-Based Generative Models" (EDM), as BESO (Reuss et al. 2023) and DisDP
(Sec. 3.2, Eq. 8-9) use it for action-chunk policies. Data are corrupted by
additive Gaussian noise of standard deviation ``sigma`` (the variance-exploding
view, ``sigma(t) = t``), a network ``F`` is wrapped into a denoiser ``D`` by the
preconditioning of Karras Table 1, and samples come from integrating the
probability-flow ODE (or its ancestral SDE variant) from ``sigma_max`` to 0.

Everything is a pure ``jnp`` function over batch-first arrays. Callables are
passed as values:

* ``model_fn(x_in, c_noise, *model_args) -> F`` is the raw network, with
  ``x_in`` shaped like the actions ``[B, ...]`` and ``c_noise`` shaped ``[B]``.
* ``denoise_fn(x_noisy, sigma) -> D`` is a full denoiser, ``x_noisy`` ``[B, ...]``
  and ``sigma`` ``[B]``; typically
  ``functools.partial(denoise, model_fn, sigma_data=cfg.sigma_data)`` with the
  observation embedding closed over.

Nothing here is jit-ed; wrap the sampler or the loss in one visible ``jax.jit``
(the ``shape`` argument of the samplers and ``kind`` of the losses are static).
"""

import dataclasses
import functools
import math
from collections.abc import Callable

import jax
import jax.numpy as jnp

ModelFn = Callable[..., jax.Array]
DenoiseFn = Callable[[jax.Array, jax.Array], jax.Array]

SIGMA_DENSITIES = ("lognormal", "loglogistic")


@dataclasses.dataclass(frozen=True)
class EDMConfig:
    """Noise levels of the EDM formulation.

    The defaults are those of Karras et al. 2022 (Table 1 and Sec. 5), except
    ``sigma_min``, which EDM sets to 0.002 for images. BESO's own settings
    (Franka kitchen / block push) differ: ``sigma_min`` 0.005 / 0.05,
    ``sigma_max`` 1, ``rho`` 5, the log-logistic training density with
    ``loc = log(sigma_data)`` and ``scale = 0.5``, and 3 DDIM steps; see
    ``beso_config``.
    """

    sigma_data: float = 0.5
    """Standard deviation of the (normalised) data, ``sigma_data`` of Table 1."""
    sigma_min: float = 0.001
    """Smallest noise level: last non-zero sampling sigma, log-logistic lower bound."""
    sigma_max: float = 80.0
    """Largest noise level: prior std at sampling start, log-logistic upper bound."""
    rho: float = 7.0
    """Warp of the Karras sampling schedule (Eq. 5); larger spends more steps near 0."""
    sigma_density: str = "lognormal"
    """Training density of sigma: ``"lognormal"`` (EDM) or ``"loglogistic"`` (BESO)."""
    p_mean: float = -1.2
    """Mean of ``log sigma`` under the log-normal density (EDM's ``P_mean``)."""
    p_std: float = 1.2
    """Std of ``log sigma`` under the log-normal density (EDM's ``P_std``)."""
    loglogistic_loc: float | None = None
    """Location of ``log sigma`` under the log-logistic density; None: ``log(sigma_data)``."""
    loglogistic_scale: float = 0.5
    """Scale of ``log sigma`` under the log-logistic density (BESO: 0.5)."""

    def __post_init__(self):
        if not 0.0 < self.sigma_min < self.sigma_max:
            raise ValueError(
                f"need 0 < sigma_min < sigma_max; got {self.sigma_min}, {self.sigma_max}"
            )
        if self.sigma_data <= 0.0 or self.rho <= 0.0:
            raise ValueError(f"sigma_data and rho must be > 0; got {self.sigma_data}, {self.rho}")
        _check_density(self.sigma_density)


def beso_config() -> EDMConfig:
    """BESO's Franka-kitchen noise settings (Reuss et al. 2023, released configs)."""
    return EDMConfig(sigma_min=0.005, sigma_max=1.0, rho=5.0, sigma_density="loglogistic")


def _check_density(kind: str) -> None:
    if kind not in SIGMA_DENSITIES:
        raise ValueError(f"sigma density must be one of {SIGMA_DENSITIES}; got {kind!r}")


def _append_dims(x: jax.Array, ndim: int) -> jax.Array:
    """Appends trailing singleton axes to ``x`` until it has ``ndim`` axes."""
    x = jnp.asarray(x)
    if x.ndim > ndim:
        raise ValueError(f"sigma has {x.ndim} axes, more than the {ndim} of the data")
    return x.reshape(x.shape + (1,) * (ndim - x.ndim))


def precondition(
    sigma: jax.Array, sigma_data: float
) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array]:
    """EDM preconditioning coefficients (Karras et al. 2022, Table 1).

    ``c_skip = sd^2 / (s^2 + sd^2)``, ``c_out = s sd / sqrt(s^2 + sd^2)``,
    ``c_in = 1 / sqrt(s^2 + sd^2)``, ``c_noise = log(s) / 4``.

    Args:
      sigma: [...] noise levels, > 0.
      sigma_data: data standard deviation ``sd``.

    Returns:
      ``(c_skip, c_out, c_in, c_noise)``, each shaped like ``sigma``.
    """
    sigma = jnp.asarray(sigma)
    total = sigma**2 + sigma_data**2
    c_skip = sigma_data**2 / total
    c_out = sigma * sigma_data * jax.lax.rsqrt(total)
    c_in = jax.lax.rsqrt(total)
    c_noise = jnp.log(sigma) / 4.0
    return c_skip, c_out, c_in, c_noise


def loss_weight(sigma: jax.Array, sigma_data: float) -> jax.Array:
    """EDM loss weight ``lambda(s) = (s^2 + sd^2) / (s sd)^2`` (Table 1), = ``1 / c_out^2``.

    Args:
      sigma: [...] noise levels, > 0.
      sigma_data: data standard deviation ``sd``.

    Returns:
      [...] weights ``alpha(sigma_t)`` of DisDP Eq. 9.
    """
    sigma = jnp.asarray(sigma)
    return (sigma**2 + sigma_data**2) / (sigma * sigma_data) ** 2


def denoise(
    model_fn: ModelFn,
    x_noisy: jax.Array,
    sigma: jax.Array,
    sigma_data: float,
    *model_args,
) -> jax.Array:
    """Preconditioned denoiser ``D(x; s) = c_skip x + c_out F(c_in x, c_noise)`` (Karras Eq. 7).

    Args:
      model_fn: raw network ``F(x_in [B, ...], c_noise [B], *model_args) -> [B, ...]``.
      x_noisy: [B, ...] noisy samples, e.g. action chunks [B, H, Da].
      sigma: [B] per-example noise levels, or a scalar for the whole batch.
      sigma_data: data standard deviation.
      *model_args: passed through to ``model_fn`` (e.g. the observation embedding).

    Returns:
      [B, ...] denoised estimate of the clean sample.
    """
    sigma = jnp.broadcast_to(jnp.asarray(sigma, x_noisy.dtype), x_noisy.shape[:1])
    c_skip, c_out, c_in, c_noise = precondition(sigma, sigma_data)
    expand = functools.partial(_append_dims, ndim=x_noisy.ndim)
    f_out = model_fn(expand(c_in) * x_noisy, c_noise, *model_args)
    return expand(c_skip) * x_noisy + expand(c_out) * f_out


def sample_sigmas(
    key: jax.Array, shape: tuple[int, ...], cfg: EDMConfig, kind: str | None = None
) -> jax.Array:
    """Draws training noise levels from the EDM or BESO density.

    ``"lognormal"``: ``log s ~ N(P_mean, P_std^2)`` (Karras Table 1).
    ``"loglogistic"``: ``log s ~ Logistic(loc, scale)`` truncated to
    ``[sigma_min, sigma_max]`` by inverse-CDF sampling between the two CDF
    values, as BESO's ``rand_log_logistic``.

    Args:
      key: PRNG key.
      shape: output shape, typically ``(B,)``.
      cfg: noise configuration.
      kind: density name; None uses ``cfg.sigma_density``.

    Returns:
      ``shape`` positive noise levels.
    """
    kind = cfg.sigma_density if kind is None else kind
    _check_density(kind)
    if kind == "lognormal":
        return jnp.exp(cfg.p_mean + cfg.p_std * jax.random.normal(key, shape))
    loc = math.log(cfg.sigma_data) if cfg.loglogistic_loc is None else cfg.loglogistic_loc
    scale = cfg.loglogistic_scale
    cdf_lo = jax.nn.sigmoid((math.log(cfg.sigma_min) - loc) / scale)
    cdf_hi = jax.nn.sigmoid((math.log(cfg.sigma_max) - loc) / scale)
    u = jax.random.uniform(key, shape, minval=cdf_lo, maxval=cdf_hi)
    sigma = jnp.exp(loc + scale * jax.scipy.special.logit(u))
    # float32 round-off at the ends of the CDF must not leave the bounds.
    return jnp.clip(sigma, cfg.sigma_min, cfg.sigma_max)


def denoising_loss_terms(
    denoise_fn: DenoiseFn,
    actions: jax.Array,
    sigma: jax.Array,
    noise: jax.Array,
    sigma_data: float,
) -> jax.Array:
    """Per-example weighted denoising error ``lambda(s) ||D(a + n; s) - a||^2`` (DisDP Eq. 9).

    Args:
      denoise_fn: denoiser ``D(x [B, ...], sigma [B]) -> [B, ...]``.
      actions: [B, H, Da] clean action chunks ``a``.
      sigma: [B] noise levels.
      noise: [B, H, Da] noise ``n ~ N(0, sigma^2 I)`` (already scaled by sigma).
      sigma_data: data standard deviation (sets ``lambda``).

    Returns:
      [B] weighted squared errors, averaged over the non-batch axes.
    """
    if noise.shape != actions.shape or sigma.shape != actions.shape[:1]:
        raise ValueError(
            f"need noise {actions.shape} and sigma {actions.shape[:1]}; "
            f"got {noise.shape} and {sigma.shape}"
        )
    err = denoise_fn(actions + noise, sigma) - actions
    per_example = jnp.mean(err.reshape(err.shape[0], -1) ** 2, axis=-1)
    return loss_weight(sigma, sigma_data) * per_example


def effective_target_loss_terms(
    model_fn: ModelFn,
    actions: jax.Array,
    sigma: jax.Array,
    noise: jax.Array,
    sigma_data: float,
    *model_args,
) -> jax.Array:
    """Per-example EDM loss in its effective-target form (Karras Eq. 8).

    ``|| F(c_in (a + n), c_noise) - (a - c_skip (a + n)) / c_out ||^2``. Since
    ``lambda = 1 / c_out^2`` this equals ``denoising_loss_terms`` with
    ``D = denoise(model_fn, ...)``; the target has unit variance when
    ``a ~ N(0, sd^2)``.

    Args:
      model_fn: raw network ``F(x_in [B, ...], c_noise [B], *model_args) -> [B, ...]``.
      actions: [B, H, Da] clean action chunks ``a``.
      sigma: [B] noise levels.
      noise: [B, H, Da] noise ``n ~ N(0, sigma^2 I)``.
      sigma_data: data standard deviation.
      *model_args: passed through to ``model_fn``.

    Returns:
      [B] squared errors of ``F`` against the effective target, averaged over
      the non-batch axes.
    """
    x_noisy = actions + noise
    c_skip, c_out, c_in, c_noise = precondition(sigma, sigma_data)
    expand = functools.partial(_append_dims, ndim=actions.ndim)
    target = (actions - expand(c_skip) * x_noisy) / expand(c_out)
    err = model_fn(expand(c_in) * x_noisy, c_noise, *model_args) - target
    return jnp.mean(err.reshape(err.shape[0], -1) ** 2, axis=-1)


def score_matching_loss(
    denoise_fn: DenoiseFn,
    key: jax.Array,
    actions: jax.Array,
    cfg: EDMConfig,
    kind: str | None = None,
) -> jax.Array:
    """Denoising score-matching loss of DisDP Eq. 9 / Karras Eq. 2 with EDM weighting.

    ``E_{s, a, n}[ lambda(s) ||D(a + n; s) - a||^2 ]`` with ``s`` from the
    training density, ``n = s eps``, ``eps ~ N(0, I)``. ``key`` is split as
    ``key_sigma, key_noise = jax.random.split(key)``.

    Args:
      denoise_fn: denoiser ``D(x [B, ...], sigma [B]) -> [B, ...]``.
      key: PRNG key.
      actions: [B, H, Da] clean (normalised) action chunks.
      cfg: noise configuration.
      kind: sigma density; None uses ``cfg.sigma_density``.

    Returns:
      Scalar loss, averaged over the batch and the action axes.
    """
    key_sigma, key_noise = jax.random.split(key)
    sigma = sample_sigmas(key_sigma, actions.shape[:1], cfg, kind)
    noise = jax.random.normal(key_noise, actions.shape, actions.dtype)
    noise = noise * _append_dims(sigma, actions.ndim)
    return jnp.mean(denoising_loss_terms(denoise_fn, actions, sigma, noise, cfg.sigma_data))


def karras_sigmas(num_steps: int, sigma_min: float, sigma_max: float, rho: float) -> jax.Array:
    """Sampling noise levels of Karras et al. 2022, Eq. 5, with a trailing 0.

    ``s_i = (s_max^(1/rho) + i / (N - 1) (s_min^(1/rho) - s_max^(1/rho)))^rho``
    for ``i = 0 .. N-1``, then ``s_N = 0``.

    Args:
      num_steps: number of denoising steps ``N`` (>= 2).
      sigma_min: last non-zero noise level.
      sigma_max: first noise level.
      rho: schedule warp.

    Returns:
      [N + 1] decreasing noise levels, ``[sigma_max, ..., sigma_min, 0]``.
    """
    if num_steps < 2:
        raise ValueError(f"num_steps must be >= 2; got {num_steps}")
    ramp = jnp.linspace(0.0, 1.0, num_steps)
    lo, hi = sigma_min ** (1.0 / rho), sigma_max ** (1.0 / rho)
    sigmas = (hi + ramp * (lo - hi)) ** rho
    return jnp.concatenate([sigmas, jnp.zeros((1,), sigmas.dtype)])


def ancestral_step(
    sigma_from: jax.Array, sigma_to: jax.Array, eta: float = 1.0
) -> tuple[jax.Array, jax.Array]:
    """Splits an ancestral step into a deterministic part and fresh noise.

    As k-diffusion's ``get_ancestral_step``:
    ``s_up = min(s_to, eta sqrt(s_to^2 (s_from^2 - s_to^2) / s_from^2))`` and
    ``s_down = sqrt(s_to^2 - s_up^2)``, so ``s_down^2 + s_up^2 = s_to^2``.

    Args:
      sigma_from: current noise level.
      sigma_to: next noise level (<= ``sigma_from``).
      eta: 0 gives the deterministic step, 1 the DDPM-like ancestral step.

    Returns:
      ``(sigma_down, sigma_up)``.
    """
    sigma_up = jnp.minimum(
        sigma_to, eta * jnp.sqrt(sigma_to**2 * (sigma_from**2 - sigma_to**2) / sigma_from**2)
    )
    sigma_down = jnp.sqrt(jnp.maximum(sigma_to**2 - sigma_up**2, 0.0))
    return sigma_down, sigma_up


def _prior_sample(key: jax.Array, shape: tuple[int, ...], sigmas: jax.Array) -> jax.Array:
    """``x_0 ~ N(0, sigma_max^2 I)``, with ``sigma_max = sigmas[0]``."""
    return jax.random.normal(key, shape) * sigmas[0]


def _batch_sigma(sigma: jax.Array, x: jax.Array) -> jax.Array:
    """Broadcasts a scalar noise level to the ``[B]`` that denoisers receive."""
    return jnp.full(x.shape[:1], sigma, x.dtype)


def sample_euler(
    denoise_fn: DenoiseFn, key: jax.Array, shape: tuple[int, ...], sigmas: jax.Array
) -> jax.Array:
    """Euler solver of the probability-flow ODE ``dx/ds = (x - D(x; s)) / s`` (Karras Eq. 3).

    ``x_{i+1} = x_i + (s_{i+1} - s_i) (x_i - D(x_i; s_i)) / s_i``, from
    ``x_0 ~ N(0, s_0^2 I)``; k-diffusion's ``sample_euler`` without churn.

    Args:
      denoise_fn: denoiser ``D(x [B, ...], sigma [B]) -> [B, ...]``.
      key: PRNG key (initial noise only).
      shape: sample shape ``(B, ...)``, e.g. ``(B, H, Da)``.
      sigmas: [N + 1] decreasing noise levels ending in 0 (``karras_sigmas``).

    Returns:
      ``shape`` samples.
    """

    def euler_body(x, sigma_pair):
        sigma, sigma_next = sigma_pair
        slope = (x - denoise_fn(x, _batch_sigma(sigma, x))) / sigma
        return x + (sigma_next - sigma) * slope, None

    x = _prior_sample(key, shape, sigmas)
    x, _ = jax.lax.scan(euler_body, x, (sigmas[:-1], sigmas[1:]))
    return x


def sample_euler_ancestral(
    denoise_fn: DenoiseFn,
    key: jax.Array,
    shape: tuple[int, ...],
    sigmas: jax.Array,
    eta: float = 1.0,
) -> jax.Array:
    """Ancestral Euler sampler (k-diffusion's ``sample_euler_ancestral``).

    Each step takes an Euler step of the probability-flow ODE down to
    ``s_down`` and adds fresh noise of std ``s_up`` (``ancestral_step``), a
    first-order discretisation of the reverse SDE (DisDP Eq. 8).

    Args:
      denoise_fn: denoiser ``D(x [B, ...], sigma [B]) -> [B, ...]``.
      key: PRNG key (initial and per-step noise).
      shape: sample shape ``(B, ...)``.
      sigmas: [N + 1] decreasing noise levels ending in 0.
      eta: ancestral noise scale; 0 reduces to ``sample_euler``.

    Returns:
      ``shape`` samples.
    """

    def ancestral_body(x, step):
        sigma, sigma_next, step_key = step
        slope = (x - denoise_fn(x, _batch_sigma(sigma, x))) / sigma
        sigma_down, sigma_up = ancestral_step(sigma, sigma_next, eta)
        x = x + (sigma_down - sigma) * slope
        return x + sigma_up * jax.random.normal(step_key, x.shape, x.dtype), None

    key_prior, key_steps = jax.random.split(key)
    step_keys = jax.random.split(key_steps, sigmas.shape[0] - 1)
    x = _prior_sample(key_prior, shape, sigmas)
    x, _ = jax.lax.scan(ancestral_body, x, (sigmas[:-1], sigmas[1:], step_keys))
    return x


def sample_ddim(
    denoise_fn: DenoiseFn, key: jax.Array, shape: tuple[int, ...], sigmas: jax.Array
) -> jax.Array:
    """Deterministic DDIM sampler in sigma space, BESO's default (DPM-Solver-1).

    BESO's ``sample_ddim`` is the first-order exponential integrator in
    ``t = -log s``: with ``h = t_{i+1} - t_i``,
    ``x_{i+1} = exp(-h) x_i - expm1(-h) D(x_i; s_i)``, i.e.
    ``x_{i+1} = (s_{i+1} / s_i) x_i + (1 - s_{i+1} / s_i) D(x_i; s_i)``. For the
    EDM noise model (``sigma(t) = t``, unit scaling) this is algebraically the
    same update as ``sample_euler``; it is kept in BESO's form. The last step
    (``s = 0``, ``h = inf``) returns ``D`` exactly.

    Args:
      denoise_fn: denoiser ``D(x [B, ...], sigma [B]) -> [B, ...]``.
      key: PRNG key (initial noise only).
      shape: sample shape ``(B, ...)``.
      sigmas: [N + 1] decreasing noise levels ending in 0.

    Returns:
      ``shape`` samples.
    """

    def ddim_body(x, sigma_pair):
        sigma, sigma_next = sigma_pair
        denoised = denoise_fn(x, _batch_sigma(sigma, x))
        h = jnp.log(sigma) - jnp.log(sigma_next)  # t_next - t, t = -log(sigma)
        return jnp.exp(-h) * x - jnp.expm1(-h) * denoised, None

    x = _prior_sample(key, shape, sigmas)
    x, _ = jax.lax.scan(ddim_body, x, (sigmas[:-1], sigmas[1:]))
    return x
