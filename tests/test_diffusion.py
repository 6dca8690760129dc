"""Tests for mjxrobust.diffusion: EDM (BESO) and DDPM / DDIM.

Kinds: numbers derived by hand (preconditioning, Karras sigmas, the cosine
schedule, the DDPM posterior), oracles (the exact denoiser of a Gaussian
mixture drives every sampler; loss forms and sampler forms that must agree),
tiny learning runs (an MLP trained on a two-mode 1-D mixture must recover both
modes) and determinism.
"""

import functools
import math

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from mjxrobust.diffusion import ddpm, edm

# The 1-D test distribution: 0.3 N(-2, 0.3^2) + 0.7 N(2, 0.3^2).
WEIGHTS = np.array([0.3, 0.7])
MEANS = np.array([-2.0, 2.0])
STDS = np.array([0.3, 0.3])
# DDPM data live in [-1, 1]: the same mixture divided by 4 (modes +-0.5, std 0.075).
DDPM_SCALE = 4.0


# --------------------------------------------------------------------- helpers


def mixture_posterior_mean(x, scale, noise_std, weights, means, stds):
    """E[y | x] for x = scale * y + noise_std * n, y ~ sum_k w_k N(mu_k, s_k^2), n ~ N(0, 1).

    Given component k, x ~ N(scale mu_k, v_k) with v_k = scale^2 s_k^2 + noise_std^2, and
    (y, x) are jointly Gaussian, so E[y | x, k] = mu_k + scale s_k^2 / v_k (x - scale mu_k).
    The component posterior is r_k(x) = w_k N(x; scale mu_k, v_k) / sum_j (...), hence
    E[y | x] = sum_k r_k(x) E[y | x, k]. ``scale`` and ``noise_std`` broadcast against x.
    """
    x = x[..., None]
    scale = jnp.asarray(scale)[..., None]
    noise_std = jnp.asarray(noise_std)[..., None]
    var = scale**2 * stds**2 + noise_std**2
    log_resp = jnp.log(weights) - 0.5 * (x - scale * means) ** 2 / var - 0.5 * jnp.log(var)
    resp = jax.nn.softmax(log_resp, axis=-1)
    cond_mean = means + scale * stds**2 / var * (x - scale * means)
    return jnp.sum(resp * cond_mean, axis=-1)


def exact_edm_denoiser(x, sigma):
    """Exact D(x; sigma) = E[y | y + sigma n = x] of the test mixture; x [B, 1, 1], sigma [B]."""
    sigma = sigma.reshape(sigma.shape + (1,) * (x.ndim - 1))
    return mixture_posterior_mean(x, 1.0, sigma, WEIGHTS, MEANS, STDS)


def make_exact_eps_fn(schedule):
    """Exact eps(x_t, t) = (x_t - sqrt(abar_t) E[x0 | x_t]) / sqrt(1 - abar_t), scaled mixture."""

    def eps_fn(x, t):
        abar = schedule.alphas_cumprod[t].reshape((-1,) + (1,) * (x.ndim - 1))
        x0 = mixture_posterior_mean(
            x, jnp.sqrt(abar), jnp.sqrt(1.0 - abar), WEIGHTS, MEANS / DDPM_SCALE, STDS / DDPM_SCALE
        )
        return (x - jnp.sqrt(abar) * x0) / jnp.sqrt(1.0 - abar)

    return eps_fn


def sample_mixture(key, num):
    """[num, 1, 1] draws of the test mixture (H = Da = 1)."""
    key_comp, key_noise = jax.random.split(key)
    upper = jax.random.bernoulli(key_comp, WEIGHTS[1], (num,))
    mean = jnp.where(upper, MEANS[1], MEANS[0])
    std = jnp.where(upper, STDS[1], STDS[0])
    return (mean + std * jax.random.normal(key_noise, (num,)))[:, None, None]


def assert_recovers_modes(samples, weight_tol, mean_tol, std_range=None):
    """Splits samples at 0 and checks the upper-mode weight and both mode means (and stds)."""
    x = np.asarray(samples).ravel()
    assert np.all(np.isfinite(x))
    upper = x > 0.0
    assert abs(upper.mean() - WEIGHTS[1]) < weight_tol, upper.mean()
    assert abs(x[upper].mean() - MEANS[1]) < mean_tol, x[upper].mean()
    assert abs(x[~upper].mean() - MEANS[0]) < mean_tol, x[~upper].mean()
    if std_range is not None:
        for part in (x[upper], x[~upper]):
            assert std_range[0] < part.std() < std_range[1], part.std()


class TinyMLP(nn.Module):
    """Denoiser for [B, 1, 1] data: MLP on (x, noise level) -> [B, 1, 1]."""

    width: int = 64

    @nn.compact
    def __call__(self, x, level):
        h = jnp.concatenate([x.reshape(x.shape[0], -1), level.reshape(-1, 1)], axis=-1)
        for _ in range(3):
            h = nn.silu(nn.Dense(self.width)(h))
        return nn.Dense(math.prod(x.shape[1:]))(h).reshape(x.shape)


def train_tiny(loss_fn, key, num_steps, batch_size):
    """Adam on ``loss_fn(params, data [B, 1, 1], key)`` inside one jitted scan; returns the
    net, the trained params and the loss before and after training on one fixed held-out
    batch and noise draw (the per-step losses, each on its own batch and noise levels,
    scatter too much to compare a few of them)."""
    key_init, key_train = jax.random.split(key)
    net = TinyMLP()
    params = net.init(key_init, jnp.zeros((1, 1, 1)), jnp.zeros((1,)))
    optimizer = optax.adam(optax.cosine_decay_schedule(3e-3, num_steps))

    @jax.jit
    def train(params, key):
        def train_body(carry, step_key):
            params, opt_state = carry
            key_data, key_loss = jax.random.split(step_key)
            data = sample_mixture(key_data, batch_size)
            loss, grads = jax.value_and_grad(loss_fn)(params, data, key_loss)
            updates, opt_state = optimizer.update(grads, opt_state, params)
            return (optax.apply_updates(params, updates), opt_state), loss

        carry = (params, optimizer.init(params))
        (params, _), losses = jax.lax.scan(train_body, carry, jax.random.split(key, num_steps))
        return params, losses

    held_out = jax.jit(
        lambda p: loss_fn(p, sample_mixture(jax.random.key(1001), 8192), jax.random.key(1002))
    )
    before = float(held_out(params))
    params, _ = train(params, key_train)
    return net, params, (before, float(held_out(params)))


# ------------------------------------------------------------ preconditioning


def test_precondition_hand_values():
    # sigma = sigma_data = 0.5: s^2 + sd^2 = 0.5, so c_skip = 0.25 / 0.5 = 0.5,
    # c_out = 0.25 / sqrt(0.5) = 0.353553, c_in = 1 / sqrt(0.5) = 1.414214, c_noise = log(0.5) / 4.
    c_skip, c_out, c_in, c_noise = edm.precondition(jnp.array(0.5), 0.5)
    np.testing.assert_allclose(
        [c_skip, c_out, c_in, c_noise], [0.5, 0.353553, 1.414214, -0.173287], rtol=1e-5
    )
    # lambda(0.5) = 0.5 / 0.25^2 = 8.
    np.testing.assert_allclose(edm.loss_weight(jnp.array(0.5), 0.5), 8.0, rtol=1e-6)


@pytest.mark.parametrize("sigma_data", [0.5, 1.3])
def test_precondition_identities_closed_form(sigma_data):
    sigma = jnp.logspace(-3, 2, 64)
    c_skip, c_out, c_in, c_noise = edm.precondition(sigma, sigma_data)
    # Unit-variance network input: Var[c_in (y + n)] = c_in^2 (sd^2 + s^2) = 1.
    np.testing.assert_allclose(c_in**2 * (sigma_data**2 + sigma**2), 1.0, rtol=1e-5)
    # Effective target (y - c_skip (y + n)) / c_out for y ~ N(0, sd^2), n ~ N(0, s^2) has
    # variance ((1 - c_skip)^2 sd^2 + c_skip^2 s^2) / c_out^2 = 1.
    target_var = ((1 - c_skip) ** 2 * sigma_data**2 + c_skip**2 * sigma**2) / c_out**2
    np.testing.assert_allclose(target_var, 1.0, rtol=1e-4)
    # The EDM weight undoes c_out: lambda(s) c_out(s)^2 = 1.
    np.testing.assert_allclose(edm.loss_weight(sigma, sigma_data) * c_out**2, 1.0, rtol=1e-5)
    np.testing.assert_allclose(c_noise, jnp.log(sigma) / 4, rtol=1e-6)
    # Limits: D -> identity as s -> 0; D -> sd * F as s -> inf.
    c_skip_lo, c_out_lo, _, _ = edm.precondition(jnp.array(1e-6), sigma_data)
    c_skip_hi, c_out_hi, _, _ = edm.precondition(jnp.array(1e6), sigma_data)
    np.testing.assert_allclose([c_skip_lo, c_out_lo], [1.0, 0.0], atol=1e-5)
    np.testing.assert_allclose([c_skip_hi, c_out_hi], [0.0, sigma_data], atol=1e-5)


@pytest.mark.parametrize("sigma", [0.05, 0.5, 5.0])
def test_effective_target_unit_variance_monte_carlo(sigma):
    sigma_data = 0.5
    key_y, key_n = jax.random.split(jax.random.key(0))
    y = sigma_data * jax.random.normal(key_y, (100_000,))
    n = sigma * jax.random.normal(key_n, (100_000,))
    c_skip, c_out, c_in, _ = edm.precondition(jnp.array(sigma), sigma_data)
    target = (y - c_skip * (y + n)) / c_out
    np.testing.assert_allclose(jnp.std(target), 1.0, atol=0.01)
    np.testing.assert_allclose(jnp.std(c_in * (y + n)), 1.0, atol=0.01)


def _toy_model_fn(x_in, c_noise):
    """A fixed nonlinear F for loss and denoiser checks; x_in [B, H, Da], c_noise [B]."""
    return jnp.tanh(0.7 * x_in + 0.3 * c_noise[:, None, None]) - 0.2 * x_in**2


def test_denoise_matches_table_1():
    key_x, key_s = jax.random.split(jax.random.key(1))
    x = jax.random.normal(key_x, (4, 3, 2))
    sigma = jnp.exp(jax.random.normal(key_s, (4,)))
    c_skip, c_out, c_in, c_noise = (c[:, None, None] for c in edm.precondition(sigma, 0.5))
    expected = c_skip * x + c_out * _toy_model_fn(c_in * x, c_noise[:, 0, 0])
    np.testing.assert_allclose(edm.denoise(_toy_model_fn, x, sigma, 0.5), expected, rtol=1e-6)
    # A scalar sigma means the same level for every example.
    np.testing.assert_allclose(
        edm.denoise(_toy_model_fn, x, jnp.array(0.3), 0.5),
        edm.denoise(_toy_model_fn, x, jnp.full((4,), 0.3), 0.5),
        rtol=1e-6,
    )


def test_loss_forms_agree():
    sigma_data = 0.5
    key_a, key_n = jax.random.split(jax.random.key(2))
    actions = jax.random.normal(key_a, (4, 5, 3))
    sigma = jnp.array([0.01, 0.1, 1.0, 10.0])
    noise = sigma[:, None, None] * jax.random.normal(key_n, actions.shape)
    denoise_fn = functools.partial(edm.denoise, _toy_model_fn, sigma_data=sigma_data)
    weighted = edm.denoising_loss_terms(denoise_fn, actions, sigma, noise, sigma_data)
    effective = edm.effective_target_loss_terms(_toy_model_fn, actions, sigma, noise, sigma_data)
    np.testing.assert_allclose(weighted, effective, rtol=2e-4)
    # The sampled loss is the mean of these terms under its documented key split.
    cfg = edm.EDMConfig()
    key = jax.random.key(3)
    key_sigma, key_noise = jax.random.split(key)
    sigma = edm.sample_sigmas(key_sigma, (4,), cfg)
    noise = sigma[:, None, None] * jax.random.normal(key_noise, actions.shape)
    expected = jnp.mean(
        edm.effective_target_loss_terms(_toy_model_fn, actions, sigma, noise, sigma_data)
    )
    np.testing.assert_allclose(
        edm.score_matching_loss(denoise_fn, key, actions, cfg), expected, rtol=2e-4
    )
    with pytest.raises(ValueError, match="noise"):
        edm.denoising_loss_terms(denoise_fn, actions, sigma, noise[:, :2], sigma_data)


# ---------------------------------------------------------------- noise levels


def test_karras_sigmas():
    sigmas = edm.karras_sigmas(5, 0.001, 80.0, 7.0)
    assert sigmas.shape == (6,)
    np.testing.assert_allclose(sigmas[0], 80.0, rtol=1e-5)
    np.testing.assert_allclose(sigmas[-2], 0.001, rtol=1e-4)
    assert sigmas[-1] == 0.0
    assert np.all(np.diff(np.asarray(sigmas)) < 0)
    # Midpoint (ramp 1/2): ((80^(1/7) + 0.001^(1/7)) / 2)^7 = ((1.870122 + 0.372759) / 2)^7
    # = 1.121441^7 = 2.230666.
    np.testing.assert_allclose(sigmas[2], 2.230666, rtol=1e-5)
    with pytest.raises(ValueError):
        edm.karras_sigmas(1, 0.001, 80.0, 7.0)


def test_lognormal_sigmas_match_p_mean_p_std():
    cfg = edm.EDMConfig()
    log_sigma = jnp.log(edm.sample_sigmas(jax.random.key(4), (100_000,), cfg, "lognormal"))
    np.testing.assert_allclose(jnp.mean(log_sigma), -1.2, atol=0.02)
    np.testing.assert_allclose(jnp.std(log_sigma), 1.2, atol=0.02)


def test_loglogistic_sigmas():
    # Nearly untruncated (EDM bounds): log sigma ~ Logistic(log 0.5, 0.5), whose median is
    # log 0.5 and std 0.5 pi / sqrt(3) = 0.906900.
    cfg = edm.EDMConfig(sigma_density="loglogistic")
    log_sigma = jnp.log(edm.sample_sigmas(jax.random.key(5), (100_000,), cfg))
    np.testing.assert_allclose(jnp.median(log_sigma), math.log(0.5), atol=0.02)
    np.testing.assert_allclose(jnp.std(log_sigma), 0.906900, atol=0.02)
    # BESO bounds [0.005, 1]: the CDF at the bounds is sigmoid(2 log(0.01)) = 1.0e-4 and
    # sigmoid(2 log 2) = 0.8, so P(sigma <= 0.5) = (0.5 - 1e-4) / (0.8 - 1e-4) = 0.62497.
    cfg = edm.beso_config()
    sigma = edm.sample_sigmas(jax.random.key(6), (100_000,), cfg)
    assert float(jnp.min(sigma)) >= cfg.sigma_min and float(jnp.max(sigma)) <= cfg.sigma_max
    np.testing.assert_allclose(jnp.mean(sigma <= 0.5), 0.62497, atol=0.01)


def test_config_and_density_are_validated():
    with pytest.raises(ValueError, match="sigma_min"):
        edm.EDMConfig(sigma_min=1.0, sigma_max=0.5)
    with pytest.raises(ValueError, match="density"):
        edm.EDMConfig(sigma_density="uniform")
    with pytest.raises(ValueError, match="density"):
        edm.sample_sigmas(jax.random.key(0), (3,), edm.EDMConfig(), "uniform")


def test_ancestral_step():
    sigma_from, sigma_to = jnp.array(2.0), jnp.array(0.5)
    sigma_down, sigma_up = edm.ancestral_step(sigma_from, sigma_to)
    # s_up = sqrt(0.25 (4 - 0.25) / 4) = sqrt(0.234375) = 0.484123; s_down^2 = 0.25 - s_up^2.
    np.testing.assert_allclose(sigma_up, 0.484123, rtol=1e-5)
    np.testing.assert_allclose(sigma_down**2 + sigma_up**2, sigma_to**2, rtol=1e-5)
    np.testing.assert_allclose(edm.ancestral_step(sigma_from, sigma_to, 0.0), (0.5, 0.0))
    np.testing.assert_allclose(edm.ancestral_step(sigma_from, jnp.array(0.0)), (0.0, 0.0))


# ------------------------------------------------------------- EDM samplers


EDM_SAMPLERS = {
    "euler": edm.sample_euler,
    "euler_ancestral": edm.sample_euler_ancestral,
    "ddim": edm.sample_ddim,
}


@pytest.mark.parametrize("name", sorted(EDM_SAMPLERS))
def test_edm_samplers_with_exact_denoiser_recover_both_modes(name):
    sampler = jax.jit(EDM_SAMPLERS[name], static_argnums=(0, 2))
    sigmas = edm.karras_sigmas(40, 0.001, 80.0, 7.0)
    samples = sampler(exact_edm_denoiser, jax.random.key(7), (4000, 1, 1), sigmas)
    # ODE solvers keep the mode width; the ancestral sampler narrows it a little.
    stds = (0.25, 0.35) if name != "euler_ancestral" else (0.2, 0.35)
    assert_recovers_modes(samples, weight_tol=0.05, mean_tol=0.1, std_range=stds)


def test_edm_ddim_is_euler_in_sigma_space():
    sigmas = edm.karras_sigmas(10, 0.002, 80.0, 7.0)
    args = (exact_edm_denoiser, jax.random.key(8), (256, 1, 1), sigmas)
    np.testing.assert_allclose(edm.sample_ddim(*args), edm.sample_euler(*args), atol=1e-4)


def test_edm_sampler_jit_and_determinism():
    sigmas = edm.karras_sigmas(8, 0.002, 80.0, 7.0)
    shape = (64, 2, 1)
    sampler = jax.jit(edm.sample_euler_ancestral, static_argnums=(0, 2))
    eager = edm.sample_euler_ancestral(exact_edm_denoiser, jax.random.key(9), shape, sigmas)
    jitted = sampler(exact_edm_denoiser, jax.random.key(9), shape, sigmas)
    assert jitted.shape == shape
    np.testing.assert_allclose(eager, jitted, atol=1e-4)
    again = sampler(exact_edm_denoiser, jax.random.key(9), shape, sigmas)
    np.testing.assert_array_equal(jitted, again)
    other = sampler(exact_edm_denoiser, jax.random.key(10), shape, sigmas)
    assert not np.allclose(jitted, other)


def test_learned_edm_sampler_recovers_both_modes():
    cfg = edm.EDMConfig()

    def loss_fn(params, data, key):
        model_fn = functools.partial(TinyMLP().apply, params)
        denoise_fn = functools.partial(edm.denoise, model_fn, sigma_data=cfg.sigma_data)
        return edm.score_matching_loss(denoise_fn, key, data, cfg)

    net, params, (before, after) = train_tiny(
        loss_fn, jax.random.key(11), num_steps=2000, batch_size=512
    )
    assert after < 0.5 * before
    denoise_fn = functools.partial(
        edm.denoise, functools.partial(net.apply, params), sigma_data=cfg.sigma_data
    )
    sigmas = edm.karras_sigmas(30, cfg.sigma_min, cfg.sigma_max, cfg.rho)
    for sampler in (edm.sample_ddim, edm.sample_euler_ancestral):
        samples = jax.jit(sampler, static_argnums=(0, 2))(
            denoise_fn, jax.random.key(12), (2000, 1, 1), sigmas
        )
        assert_recovers_modes(samples, weight_tol=0.08, mean_tol=0.25)


# --------------------------------------------------------------------- DDPM


def test_cosine_schedule_hand_values():
    # alpha_bar(u) = cos((u + 0.008) / 1.008 * pi / 2)^2:
    # alpha_bar(0) = cos(0.0124666)^2 = 0.99984459, alpha_bar(0.01) = cos(0.0280499)^2 = 0.99921341,
    # so beta_0 = 1 - 0.99921341 / 0.99984459 = 6.31282e-4.
    schedule = ddpm.make_schedule(100)
    assert schedule.num_steps == 100 and schedule.betas.dtype == jnp.float32
    np.testing.assert_allclose(schedule.betas[0], 6.31282e-4, rtol=1e-4)
    # The product telescopes: alphas_cumprod[t] = alpha_bar((t + 1) / T) / alpha_bar(0) while no
    # beta is capped; alpha_bar(0.5) = cos(0.791631)^2 = 0.49376684, / 0.99984459 = 0.49384359.
    np.testing.assert_allclose(schedule.alphas_cumprod[49], 0.49384359, rtol=1e-5)
    np.testing.assert_allclose(schedule.alphas_cumprod[0], 1.0 - 6.31282e-4, rtol=1e-6)
    # alpha_bar(1) = cos(pi / 2)^2 = 0, so the last beta would be 1 and is capped at 0.999.
    np.testing.assert_allclose(schedule.betas[-1], 0.999, rtol=1e-6)
    assert np.all(np.diff(np.asarray(schedule.alphas_cumprod)) < 0)
    np.testing.assert_allclose(schedule.alphas, 1.0 - schedule.betas, rtol=1e-6)


def test_add_noise_closed_form():
    schedule = ddpm.make_schedule(100)
    x0 = jnp.array([0.5, 0.5, -1.0]).reshape(3, 1, 1)
    noise = jnp.array([-1.0, 0.0, 2.0]).reshape(3, 1, 1)
    t = jnp.array([49, 0, 99])
    # t = 49: sqrt(0.49384359) 0.5 + sqrt(0.50615641) (-1) = 0.351366 - 0.711447 = -0.360077.
    # t = 0: sqrt(1 - 6.31282e-4) 0.5 = 0.499842. t = 99: alphas_cumprod ~ 2.4e-7, so ~ 2 noise.
    expected = [-0.360077, 0.499842, 2.0 - 2.4e-7**0.5]
    np.testing.assert_allclose(ddpm.add_noise(schedule, x0, noise, t).ravel(), expected, atol=2e-5)


def test_posterior_matches_bayes_rule():
    schedule = ddpm.make_schedule(100)
    abar = np.asarray(schedule.alphas_cumprod, np.float64)
    t = 50
    # Hand value: (1 - abar_49) / (1 - abar_50) beta_50 = 0.50615641 / 0.52173537 * 0.03154634
    # = 0.03060437.
    x0, x_t = jnp.array([[[0.3]]]), jnp.array([[[-0.4]]])
    mean, var = ddpm.posterior_mean_variance(schedule, x0, x_t, t)
    np.testing.assert_allclose(var, 0.03060437, rtol=1e-4)
    # Independent derivation: q(x_{t-1} | x0) = N(sqrt(abar_{t-1}) x0, 1 - abar_{t-1}) times
    # q(x_t | x_{t-1}) = N(sqrt(alpha_t) x_{t-1}, beta_t), normalised as a Gaussian in x_{t-1}.
    alpha_t = abar[t] / abar[t - 1]
    beta_t = 1.0 - alpha_t
    precision = 1.0 / (1.0 - abar[t - 1]) + alpha_t / beta_t
    ref_mean = np.sqrt(abar[t - 1]) * 0.3 / (1 - abar[t - 1]) + np.sqrt(alpha_t) * -0.4 / beta_t
    np.testing.assert_allclose(var, 1.0 / precision, rtol=1e-4)
    np.testing.assert_allclose(mean.ravel(), [ref_mean / precision], rtol=1e-4)


def test_ddim_timesteps_leading_spacing():
    np.testing.assert_array_equal(ddpm.ddim_timesteps(100, 10), np.arange(90, -1, -10))
    np.testing.assert_array_equal(ddpm.ddim_timesteps(100, 3), [66, 33, 0])
    np.testing.assert_array_equal(ddpm.ddim_timesteps(100, 100), np.arange(99, -1, -1))
    with pytest.raises(ValueError):
        ddpm.ddim_timesteps(100, 101)


@pytest.mark.parametrize("t", [0, 1, 37, 99])
def test_ddim_with_eta_one_is_the_ddpm_step(t):
    # With stride 1 and eta = 1, DDIM's variance is the posterior variance and its mean is
    # the posterior mean whenever eps and x0_hat agree (no clipping) (Song et al. 2021, Sec. 4.1).
    schedule = ddpm.make_schedule(100)
    key_x, key_e, key_z = jax.random.split(jax.random.key(13), 3)
    x_t = jax.random.normal(key_x, (16, 2, 1))
    eps = jax.random.normal(key_e, (16, 2, 1))
    step_ddpm = ddpm.ddpm_step(schedule, eps, x_t, t, key_z, clip_sample=False)
    step_ddim = ddpm.ddim_step(schedule, eps, x_t, t, t - 1, key_z, eta=1.0, clip_sample=False)
    np.testing.assert_allclose(step_ddim, step_ddpm, rtol=1e-4, atol=1e-4)


def test_clip_sample_bounds_predicted_x0():
    schedule = ddpm.make_schedule(100)
    x_t, eps = jnp.full((2, 1, 1), 3.0), jnp.zeros((2, 1, 1))
    assert float(jnp.max(ddpm.predict_x0(schedule, x_t, eps, 10, clip_sample=True))) == 1.0
    assert float(jnp.max(ddpm.predict_x0(schedule, x_t, eps, 10, clip_sample=False))) > 3.0
    # At t = 0 the DDPM step returns the (clipped) x0 estimate without noise.
    step = ddpm.ddpm_step(schedule, eps, x_t, 0, jax.random.key(0), clip_sample=True)
    np.testing.assert_allclose(step, 1.0, rtol=1e-6)


def test_ddpm_samplers_with_exact_eps_recover_both_modes():
    schedule = ddpm.make_schedule(100)
    eps_fn = make_exact_eps_fn(schedule)
    ddim_fn = jax.jit(ddpm.sample_ddim, static_argnums=(0, 2, 4))
    ddpm_fn = jax.jit(ddpm.sample_ddpm, static_argnums=(0, 2))
    samples = {
        "ddim": ddim_fn(eps_fn, jax.random.key(14), (4000, 1, 1), schedule, 20),
        "ddpm": ddpm_fn(eps_fn, jax.random.key(15), (4000, 1, 1), schedule),
    }
    for x in samples.values():
        assert_recovers_modes(DDPM_SCALE * x, weight_tol=0.05, mean_tol=0.1, std_range=(0.2, 0.35))
    again = ddim_fn(eps_fn, jax.random.key(14), (4000, 1, 1), schedule, 20)
    np.testing.assert_array_equal(samples["ddim"], again)


def test_learned_ddpm_sampler_recovers_both_modes():
    schedule = ddpm.make_schedule(100)

    def make_eps_fn(params):
        return lambda x, t: TinyMLP().apply(params, x, t / schedule.num_steps)

    def loss_fn(params, data, key):
        return ddpm.epsilon_loss(make_eps_fn(params), key, data / DDPM_SCALE, schedule)

    _, params, (before, after) = train_tiny(
        loss_fn, jax.random.key(16), num_steps=1500, batch_size=512
    )
    assert after < 0.5 * before
    eps_fn = make_eps_fn(params)
    ddim_fn = jax.jit(ddpm.sample_ddim, static_argnums=(0, 2, 4))
    ddpm_fn = jax.jit(ddpm.sample_ddpm, static_argnums=(0, 2))
    for samples in (
        ddim_fn(eps_fn, jax.random.key(17), (2000, 1, 1), schedule, 10),
        ddpm_fn(eps_fn, jax.random.key(18), (2000, 1, 1), schedule),
    ):
        assert_recovers_modes(DDPM_SCALE * samples, weight_tol=0.08, mean_tol=0.25)
