"""SAC family (mjxrobust.agents.rl): hand-derived losses, numpy oracles, every objective's
jitted update, PAD adaptation, the ring buffer, and a tiny learning run on a 1-D env."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from brax.envs.base import Env, State

from mjxrobust.agents import rl
from mjxrobust.agents.rl import losses
from mjxrobust.representation import poe

# One conv layer and one hidden layer everywhere: XLA:CPU compile time dominates these tests.
SMALL = {
    "cnn_filters": (8,),
    "cnn_strides": (2,),
    "encoder_hidden_dims": (32,),
    "model_hidden_dims": (32,),
    "hidden_dims": (32,),
}

# XLA:CPU's LLVM passes dominate these tests' time; level 0 compiles ~2.5x faster, and
# each test's program runs only a few times. Per compile, not a global XLA_FLAGS.
FAST_COMPILE = {"xla_backend_optimization_level": 0}


def _compile(fn, *args, donate_argnums=()):
    """``jax.jit(fn)`` compiled for ``args`` with ``FAST_COMPILE``."""
    return jax.jit(fn, donate_argnums=donate_argnums).lower(*args).compile(FAST_COMPILE)


# -- hand-derived SAC losses ---------------------------------------------------------------


def test_soft_td_target_by_hand():
    # y_0 = 1 + 0.9 * 1 * (min(2, 3) - 0.5 * (-1)) = 1 + 0.9 * 2.5 = 3.25
    # y_1 = 0 + 0.9 * 0 * (...) = 0 (terminal)
    y = losses.soft_td_target(
        reward=jnp.array([1.0, 0.0]),
        discount=jnp.array([1.0, 0.0]),
        next_q=jnp.array([[2.0, 3.0], [1.0, 1.0]]),
        next_log_prob=jnp.array([-1.0, 5.0]),
        alpha=0.5,
        gamma=0.9,
    )
    np.testing.assert_allclose(y, [3.25, 0.0], rtol=1e-6)


def test_critic_actor_temperature_losses_by_hand():
    # Critic (Eq. 7 summed over twins): twin 1 errors (1 - 1.5, 0 - 0.5) -> 0.5 * 0.25 each,
    # mean 0.125; twin 2 errors (0.5, -1.5) -> 0.125, 1.125, mean 0.625. Sum 0.75.
    q = jnp.array([[1.0, 2.0], [0.0, -1.0]])
    assert float(losses.critic_loss(q, jnp.array([1.5, 0.5]))) == pytest.approx(0.75)
    # Weighted: w = (2, 0) -> twin 1: (2 * 0.125 + 0) / 2 = 0.125; twin 2: 2 * 0.125 / 2 = 0.125.
    weighted = losses.critic_loss(q, jnp.array([1.5, 0.5]), jnp.array([2.0, 0.0]))
    assert float(weighted) == pytest.approx(0.25)
    # Actor (Eq. 8): (0.2 * -1 - min(1, 2)) = -1.2, (0.2 * 1 - min(3, 0)) = 0.2; mean -0.5.
    actor = losses.actor_loss(jnp.array([-1.0, 1.0]), jnp.array([[1.0, 2.0], [3.0, 0.0]]), 0.2)
    assert float(actor) == pytest.approx(-0.5)
    # Temperature: alpha = 0.5, H_target = -2: -0.5 (-1 - 2) = 1.5, -0.5 (-3 - 2) = 2.5; mean 2.
    # d/dlog_alpha = the loss itself (2 > 0): entropy (2) above target, so alpha falls.
    log_alpha, log_prob = jnp.log(0.5), jnp.array([-1.0, -3.0])
    value, grad = jax.value_and_grad(losses.temperature_loss)(log_alpha, log_prob, -2.0)
    assert float(value) == pytest.approx(2.0)
    assert float(grad) == pytest.approx(2.0)


def test_tanh_gaussian_log_prob_matches_numpy():
    rng = np.random.default_rng(0)
    u, mean = rng.normal(size=(5, 3)) * 2.0, rng.normal(size=(5, 3))
    log_std = rng.uniform(-1.0, 0.5, size=(5, 3))
    std = np.exp(log_std)
    gauss = -0.5 * ((u - mean) / std) ** 2 - np.log(std) - 0.5 * np.log(2 * np.pi)
    expected = np.sum(gauss - np.log(1.0 - np.tanh(u) ** 2), axis=-1)
    got = losses.tanh_gaussian_log_prob(jnp.asarray(u), jnp.asarray(mean), jnp.asarray(log_std))
    np.testing.assert_allclose(got, expected, rtol=1e-5, atol=1e-5)
    # Sampling: the action is tanh of the reparameterised pre-action, with that log-prob.
    key = jax.random.key(3)
    action, logp = losses.sample_tanh_gaussian(key, jnp.asarray(mean), jnp.asarray(log_std))
    pre = mean + std * np.asarray(jax.random.normal(key, mean.shape))
    np.testing.assert_allclose(action, np.tanh(pre), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(
        logp, losses.tanh_gaussian_log_prob(pre, mean, log_std), rtol=1e-5, atol=1e-5
    )
    # 1-D density integrates to 1 over (-1, 1).
    a = np.linspace(-0.999, 0.999, 20001)
    dens = np.exp(losses.tanh_gaussian_log_prob(jnp.arctanh(a)[:, None], 0.3, -0.2))
    assert np.trapezoid(dens, a) == pytest.approx(1.0, abs=2e-3)


def test_polyak_update():
    target = {"w": jnp.ones((2,)), "b": jnp.zeros(())}
    online = {"w": 3.0 * jnp.ones((2,)), "b": jnp.ones(())}
    out = losses.polyak_update(target, online, 0.1)  # 0.9 * 1 + 0.1 * 3 = 1.2; 0.1
    np.testing.assert_allclose(out["w"], [1.2, 1.2], rtol=1e-6)
    assert float(out["b"]) == pytest.approx(0.1)


def _constant_critic(params, values):
    """Critic params with every weight 0 and twin i's output bias ``values[i]``: Q_i = c_i."""
    zeros = jax.tree.map(jnp.zeros_like, params)
    for i, c in enumerate(values):
        mlp = zeros[f"MLP_{i}"]
        last = sorted(mlp)[-1]
        mlp[last]["bias"] = jnp.full_like(mlp[last]["bias"], c)
    return zeros


def test_update_losses_with_constant_critics_by_hand():
    config = rl.tiny_config("none", image_keys=(), state_keys=("state",), batch_size=2, **SMALL)
    state = rl.init(config, {"state": jnp.zeros(1)}, 1, jax.random.key(0))
    critic = _constant_critic(state.params["critic"], (1.0, 3.0))
    params = {**state.params, "critic": critic}
    state = state.replace(params=params, target_params={**state.target_params, "critic": critic})
    batch = {
        "obs": {"state": jnp.array([[0.5], [-0.5]])},
        "next_obs": {"state": jnp.array([[0.4], [-0.4]])},
        "action": jnp.array([[0.1], [-0.2]]),
        "reward": jnp.array([0.0, 2.0]),
        "discount": jnp.zeros(2),  # terminal: y = r
    }
    _, m = _compile(rl.update, state, batch)(state, batch)
    # Q = (1, 3), y = (0, 2): twin 1: 0.5 (1^2 + 1^2) / 2 = 0.5; twin 2: 0.5 (9 + 1) / 2 = 2.5.
    assert float(m["train/critic_loss"]) == pytest.approx(3.0, rel=1e-5)
    assert float(m["train/q"]) == pytest.approx(2.0, rel=1e-5)
    assert float(m["train/target_q"]) == pytest.approx(1.0, rel=1e-5)
    # The critic step leaves Q_1 = 1 (its gradient mean(1 - y) is 0; decay moves it by 3e-6),
    # so Eq. 8 gives alpha E[log pi] - 1 = -alpha H - 1, and the temperature loss
    # -alpha (E[log pi] + H_target) = alpha (H + |A|) with H_target = -|A| = -1.
    alpha, entropy = float(m["train/alpha"]), float(m["train/entropy"])
    assert alpha == pytest.approx(0.1, rel=1e-5)
    assert float(m["train/actor_loss"]) == pytest.approx(-alpha * entropy - 1.0, abs=1e-4)
    assert float(m["train/alpha_loss"]) == pytest.approx(alpha * (entropy + 1.0), rel=1e-4)


# -- replay buffer -----------------------------------------------------------------------


def test_replay_wraps_around_and_samples_filled_rows():
    example = {"x": jnp.zeros((), jnp.int32), "img": jnp.zeros((2, 2), jnp.uint8)}
    buf = rl.init_replay(example, capacity=5)
    rows = lambda v: {"x": jnp.asarray(v, jnp.int32), "img": jnp.full((len(v), 2, 2), 7, jnp.uint8)}  # noqa: E731
    buf = rl.insert(buf, rows([0, 1, 2]))
    assert (int(buf.position), int(buf.size)) == (3, 3)
    drawn = rl.sample(buf, jax.random.key(0), 200)
    assert set(np.asarray(drawn["x"]).tolist()) == {0, 1, 2}  # only the filled rows
    assert drawn["img"].dtype == jnp.uint8 and drawn["img"].shape == (200, 2, 2)
    buf = rl.insert(buf, rows([3, 4, 5]))  # rows 3, 4 then wraps to row 0
    np.testing.assert_array_equal(buf.data["x"], [5, 1, 2, 3, 4])
    assert (int(buf.position), int(buf.size)) == (1, 5)
    counts = np.bincount(np.asarray(rl.sample(buf, jax.random.key(1), 5000)["x"]), minlength=6)
    assert counts[0] == 0 and np.all(np.abs(counts[1:] / 5000 - 0.2) < 0.03)  # uniform
    with pytest.raises(ValueError, match="cannot insert"):
        rl.insert(buf, rows(list(range(6))))


# -- MVDeepMDP loss oracle ------------------------------------------------------------------


def test_mvdeepmdp_loss_is_the_hand_combined_kl_and_reward_terms():
    b, m, d = 3, 2, 4
    ks = iter(jax.random.split(jax.random.key(7), 16))
    g = lambda *shape: jax.random.normal(next(ks), shape)  # noqa: E731
    post, prior = (g(b, m, d), g(b, m, d)), (g(b, m, d), g(b, m, d))
    jpost, jprior = (g(b, d), g(b, d)), (g(b, d), g(b, d))
    reward, rdist, jrdist = g(b), (g(b, m), g(b, m)), (g(b), g(b))
    mask = jnp.array([[1.0, 1.0], [1.0, 0.0], [0.0, 1.0]])
    beta = 0.7
    loss, terms = losses.mvdeepmdp_loss(
        post, prior, jpost, jprior, reward, rdist, jrdist, mask, beta
    )

    def loglik(x, mean, log_var):
        return -0.5 * (np.log(2 * np.pi) + log_var + (x - mean) ** 2 / np.exp(log_var))

    # poe's KL once over all pairs, then Eq. 9-11 combined by hand per sample.
    kl_mod_all = np.asarray(poe.kl_diag_gaussians(*post, *prior))  # [B, M]
    kl_joint_all = np.asarray(poe.kl_diag_gaussians(*jpost, *jprior))  # [B]
    reward, rdist, jrdist = np.asarray(reward), np.asarray(rdist), np.asarray(jrdist)
    expected = []
    for i in range(b):
        present = [j for j in range(m) if mask[i, j] > 0]
        kl_mod = np.mean([kl_mod_all[i, j] for j in present])  # 1/M sum_i KL_i
        rew_mod = np.mean([loglik(reward[i], rdist[0][i, j], rdist[1][i, j]) for j in present])
        rew_joint = loglik(reward[i], jrdist[0][i], jrdist[1][i])
        # -J_M = beta J_DYN - J_REW (Eq. 9-11)
        expected.append(beta * (kl_mod + kl_joint_all[i]) - (rew_mod + rew_joint))
    assert float(loss) == pytest.approx(float(np.mean(expected)), rel=1e-5)
    assert float(terms["dyn"]) >= 0.0


def test_balanced_kl_keeps_the_value_and_splits_the_gradient():
    ks = iter(jax.random.split(jax.random.key(3), 4))
    mq, lq, mp, lp = (jax.random.normal(next(ks), (5, 4)) for _ in range(4))
    plain = lambda *a: jnp.sum(poe.kl_diag_gaussians(*a))  # noqa: E731
    balanced = lambda *a: jnp.sum(losses.balanced_kl(0.8, *a))  # noqa: E731
    assert float(balanced(mq, lq, mp, lp)) == pytest.approx(float(plain(mq, lq, mp, lp)), rel=1e-6)
    g_plain = jax.grad(plain, argnums=(0, 1, 2, 3))(mq, lq, mp, lp)
    g_bal = jax.grad(balanced, argnums=(0, 1, 2, 3))(mq, lq, mp, lp)
    for i, share in enumerate((0.2, 0.2, 0.8, 0.8)):  # posterior (q) side, then prior (p) side
        np.testing.assert_allclose(g_bal[i], share * g_plain[i], rtol=1e-5, atol=1e-6)
    # The loss routes through it: the same value, a different gradient.
    args = ((mq[:, None], lq[:, None]), (mp[:, None], lp[:, None]), (mq, lq), (mp, lp),
            mq[:, 0], (mq[:, :1], lq[:, :1]), (mq[:, 0], lq[:, 0]), jnp.ones((5, 1)))  # fmt: skip
    loss_plain, _ = losses.mvdeepmdp_loss(*args)
    loss_bal, _ = losses.mvdeepmdp_loss(*args, kl_balance=0.8)
    assert float(loss_bal) == pytest.approx(float(loss_plain), rel=1e-6)
    with pytest.raises(ValueError, match="kl_balance"):
        rl.tiny_config("mvdeepmdp", image_keys=(), state_keys=("a",), kl_balance=1.5).validate()


def test_fusion_uses_poe_module():
    config = rl.tiny_config("mvdeepmdp", image_keys=(), state_keys=("a", "b"))
    mean, log_var = jax.random.normal(jax.random.key(0), (2, 2, 2, 8))  # [B=2, M=2, D=8] each
    logits, mask = jax.random.normal(jax.random.key(1), (2, 2, 8)), jnp.array([[1, 0], [1, 1]])
    got = rl.networks.fuse(config, mean, log_var, logits, mask)
    want = poe.generalized_product_of_experts(mean, log_var, logits, mask)
    np.testing.assert_allclose(got[0], want[0], rtol=1e-6)
    np.testing.assert_allclose(got[1], want[1], rtol=1e-6)


# -- every objective: one jitted update on 16 x 16 images + state vectors -------------------

OBJECTIVE_CASES = {
    "sac": ("none", {}),
    "drq": ("drq", {}),
    "svea": ("svea", {}),
    "pad": ("pad", {}),
    # DeepMDP over gPoE with the prior expert and training-time modality dropout.
    "deepmdp_gpoe_masks": (
        "deepmdp",
        {"fusion": "gpoe", "prior_expert": True, "modality_dropout": 0.5},
    ),
    "dbc": ("dbc", {}),
    "mvdeepmdp_gpoe": ("mvdeepmdp", {}),
    # Sec. IV-G ablation: pose and force concatenated into one modality, with symlog; PoE.
    "mvdeepmdp_poe_concat_symlog": (
        "mvdeepmdp",
        {
            "fusion": "poe",
            "state_fusion": "concat",
            "symlog": True,
            "state_keys": ("pose", "force"),
        },
    ),
}


def _image_batch(key, b=8):
    ks = jax.random.split(key, 6)

    def obs(k):
        k1, k2, k3 = jax.random.split(k, 3)
        return {
            "rgb": jax.random.randint(k1, (b, 1, 16, 16, 3), 0, 256).astype(jnp.uint8),
            "pose": jax.random.normal(k2, (b, 3)),
            "force": 30.0 * jax.random.normal(k3, (b, 6)),
        }

    return {
        "obs": obs(ks[0]),
        "next_obs": obs(ks[1]),
        "action": jax.random.uniform(ks[2], (b, 2), minval=-1.0, maxval=1.0),
        "reward": jax.random.normal(ks[3], (b,)),
        "discount": jnp.ones((b,)),
    }


@pytest.fixture(scope="module")
def image_batch():
    return _image_batch(jax.random.key(0))


@pytest.mark.parametrize("case", sorted(OBJECTIVE_CASES))
def test_objective_update_is_finite(case, image_batch):
    objective, overrides = OBJECTIVE_CASES[case]
    fields = {"state_keys": ("pose",), "batch_size": 8, **SMALL, **overrides}
    config = rl.tiny_config(objective, **fields)
    obs_example = jax.tree.map(lambda x: x[0], image_batch["obs"])
    state = rl.init(config, obs_example, 2, jax.random.key(1))
    new_state, metrics = _compile(rl.update, state, image_batch)(state, image_batch)
    for name, value in metrics.items():
        assert np.isfinite(float(value)), name
    assert int(new_state.step) == 1
    changed = jax.tree.map(lambda a, b: bool(jnp.any(a != b)), state.params, new_state.params)
    assert all(jax.tree.leaves(changed["encoder"]))  # trained by critic (+ representation)
    if objective != "none" and objective not in ("drq", "svea"):
        assert float(metrics["train/rep_loss"]) != 0.0
    if objective == "pad":
        _check_pad_adaptation(new_state, image_batch)


def _check_pad_adaptation(state, batch):
    opt_state = rl.init_pad_adaptation(state)
    args = (state, opt_state, batch["obs"], batch["action"], batch["next_obs"], jax.random.key(2))
    adapted, _, m = _compile(rl.pad_adapt, *args)(*args)
    assert np.isfinite(float(m["eval/pad_loss"]))
    enc_changed = jax.tree.map(
        lambda a, b: bool(jnp.any(a != b)), state.params["encoder"], adapted.params["encoder"]
    )
    assert any(jax.tree.leaves(enc_changed))
    for part in ("actor", "critic", "aux"):  # only the encoder adapts
        same = jax.tree.map(jnp.array_equal, state.params[part], adapted.params[part])
        assert all(jax.tree.leaves(same)), part


def test_config_errors_name_the_field():
    with pytest.raises(ValueError, match="fusion='poe' or 'gpoe'"):
        rl.default_config("mvdeepmdp", fusion="concat")
    with pytest.raises(TypeError):
        rl.default_config("none", latnt_dim=3)
    with pytest.raises(ValueError, match="objective"):
        rl.SACConfig(objective="curl").validate()


# -- tiny learning run -------------------------------------------------------------------------


class PointMass1D(Env):
    """1-D point reaching the origin: ``x' = clip(x + 0.25 a, -2, 2)``, reward ``-|x'|``.

    ``x_0 ~ U(-1, 1)``; observation ``{"state": [x]}``; never terminates (the train
    step truncates episodes at ``episode_length``).
    """

    def reset(self, rng: jax.Array) -> State:
        x = jax.random.uniform(rng, (1,), minval=-1.0, maxval=1.0)
        zero = jnp.zeros(())
        return State(pipeline_state=None, obs={"state": x}, reward=zero, done=zero)

    def step(self, state: State, action: jax.Array) -> State:
        x = jnp.clip(state.obs["state"] + 0.25 * jnp.clip(action, -1.0, 1.0), -2.0, 2.0)
        return state.replace(obs={"state": x}, reward=-jnp.abs(x[0]), done=jnp.zeros(()))

    @property
    def observation_size(self):
        return {"state": (1,)}

    @property
    def action_size(self) -> int:
        return 1

    @property
    def backend(self) -> str:
        return "none"


def _random_policy_return(env, num_envs, num_steps, key):
    def body(states, k):
        action = jax.random.uniform(k, (num_envs, 1), minval=-1.0, maxval=1.0)
        states = jax.vmap(env.step)(states, action)
        return states, states.reward

    key_reset, key_steps = jax.random.split(key)
    states = jax.vmap(env.reset)(jax.random.split(key_reset, num_envs))
    _, rewards = jax.lax.scan(body, states, jax.random.split(key_steps, num_steps))
    return float(jnp.mean(jnp.sum(rewards, 0)))


@pytest.mark.parametrize("objective", ["none", "mvdeepmdp"])
def test_sac_learns_point_mass(objective):
    """SAC, and MVDeepMDP's sampled latent with the balanced KL (``kl_balance``): with the
    plain KL the posterior collapsed onto the prior (KL about 0.003, returns no better
    than random play after 600 train steps, 3 of 3 seeds)."""
    env = PointMass1D()
    config = rl.tiny_config(
        objective,
        image_keys=(),
        state_keys=("state",),
        hidden_dims=(64, 64),
        encoder_hidden_dims=(64, 64),
        num_envs=8,
        batch_size=64,
        replay_capacity=4096,
        learning_starts=256,
        updates_per_step=2,
        episode_length=20,
        discount=0.9,
        tau=0.01,
        lr=1e-3,
    )
    run = rl.init_run_state(env, config, jax.random.key(config.seed))
    chunk = jax.jit(rl.make_train_chunk(env, config, 100), donate_argnums=0)
    evaluate = jax.jit(rl.make_evaluate(env, num_envs=32, num_steps=20))
    eval_key = jax.random.key(123)
    before = float(evaluate(run.agent, eval_key)["eval/episode_return"])
    chunks = 3 if objective == "none" else 6  # the model-based latent takes longer
    for _ in range(chunks):
        run, metrics = chunk(run)
    after = float(evaluate(run.agent, eval_key)["eval/episode_return"])
    random = _random_policy_return(env, 32, 20, eval_key)
    assert np.isfinite(float(metrics["train/critic_loss"]))
    assert int(metrics["collect/env_steps"]) == 800 * chunks
    assert math.isfinite(float(metrics["collect/episode_return"]))
    # Random play scores about -11, the optimum about -1.5 over 20 steps.
    assert after > 0.5 * random, (before, after, random)
    assert after > before + 2.0, (before, after, random)
