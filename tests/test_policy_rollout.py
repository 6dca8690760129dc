"""Receding-horizon chunk rollouts, on a tiny pure-JAX env (no MJX, fast to trace)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from brax.envs.base import Env, State

from mjxrobust.policy_rollout import (
    ChunkSpec,
    default_chunk_record,
    host_chunk_rollout,
    init_obs_history,
    make_chunk_rollout,
    make_chunk_stepper,
    push_obs,
)
from mjxrobust.rollout import episode_keys


class Clock(Env):
    """Counts its steps: obs t_k = k, x_k = x_0 + k with x_0 ~ U(1, 2); sums a[0] in info."""

    traces = 0

    def reset(self, rng):
        x0 = jax.random.uniform(rng, (), minval=1.0, maxval=2.0)
        obs = {"t": jnp.zeros(()), "x": x0}
        info = {"x0": x0, "sum_a": jnp.zeros(()), "variation": {"scale": jnp.ones(())}}
        return State(None, obs, jnp.zeros(()), jnp.zeros(()), {"success": jnp.zeros(())}, info)

    def step(self, state, action):
        Clock.traces += 1
        t = state.obs["t"] + 1.0
        obs = {"t": t, "x": state.obs["x"] + 1.0}
        info = dict(state.info, sum_a=state.info["sum_a"] + action[0])
        return state.replace(obs=obs, info=info, metrics={"success": (t >= 5).astype(jnp.float32)})

    observation_size = {"t": (), "x": ()}
    action_size = 1
    backend = "none"


def _probe(spec, noise=0.0):
    """actions[k] = [1000 * t_newest + k (+ noise), x history oldest first...]: [H, 1 + To]."""

    def act(hist, key):
        k = jnp.arange(spec.pred_horizon, dtype=jnp.float32)
        code = 1000.0 * hist["t"][-1] + k + noise * jax.random.normal(key, k.shape)
        cols = jnp.broadcast_to(hist["x"], (spec.pred_horizon, spec.obs_horizon))
        return jnp.concatenate([code[:, None], cols], axis=1)

    return act


def _record(state, action):
    return {"t": state.obs["t"], "x": state.obs["x"], "action": action}


def _run(spec, num_steps, keys, act=None, **kwargs):
    act = _probe(spec) if act is None else act
    rollout = jax.jit(make_chunk_rollout(Clock(), act, spec, num_steps, _record, **kwargs))
    return rollout(keys)


def test_execution_schedule_with_partial_last_chunk():
    spec = ChunkSpec(obs_horizon=2, pred_horizon=6, action_horizon=3)
    init, final, rec = _run(spec, 8, episode_keys(0, "eval", 0, 2))
    assert rec["action"].shape == (8, 2, 3)
    # Call c happens at step s = 3c and sees t_newest = s, so its chunk codes are
    # 1000 s + k; step t executes k = To-1 + t % Ta = 1 + t % 3 of call t // 3:
    # t = 0,1,2 -> 1,2,3; t = 3,4,5 -> 3001,3002,3003; t = 6,7 (partial) -> 6001,6002.
    expected = np.array([1, 2, 3, 3001, 3002, 3003, 6001, 6002], np.float32)
    np.testing.assert_array_equal(rec["action"][:, :, 0], np.stack([expected] * 2, axis=1))
    # Records pair the state before step t with action t.
    np.testing.assert_array_equal(rec["t"], np.stack([np.arange(8.0)] * 2, axis=1))
    # Exactly num_steps env steps: the counter ends at 8, and sum_a adds all 8 codes.
    np.testing.assert_array_equal(final.obs["t"], [8.0, 8.0])
    np.testing.assert_allclose(final.info["sum_a"], [expected.sum()] * 2)
    np.testing.assert_array_equal(init.obs["t"], [0.0, 0.0])


def test_obs_history_oldest_first_and_padded_with_first_obs():
    spec = ChunkSpec(obs_horizon=2, pred_horizon=6, action_horizon=3)
    init, _, rec = _run(spec, 8, episode_keys(1, "eval", 0, 2))
    x0 = np.asarray(init.obs["x"])
    # Call at step s sees x_{max(s-1, 0)}, x_s with x_k = x0 + k: s = 0 -> [x0, x0]
    # (the first obs repeated, not zeros), s = 3 -> x0 + [2, 3], s = 6 -> x0 + [5, 6].
    offsets = np.array([[0, 0]] * 3 + [[2, 3]] * 3 + [[5, 6]] * 2, np.float32)  # [T, To]
    np.testing.assert_allclose(rec["action"][:, :, 1:], offsets[:, None] + x0[None, :, None])

    spec3 = ChunkSpec(obs_horizon=3, pred_horizon=4, action_horizon=2)
    init, final, rec = _run(spec3, 5, episode_keys(1, "eval", 0, 2))
    x0 = np.asarray(init.obs["x"])
    # To = 3, Ta = 2: calls at s = 0, 2, 4 see offsets [0,0,0], [0,1,2], [2,3,4] and
    # step t executes k = 2 + t % 2: codes 2, 3, 2002, 2003, 4002.
    offsets = np.array([[0, 0, 0]] * 2 + [[0, 1, 2]] * 2 + [[2, 3, 4]], np.float32)
    np.testing.assert_allclose(rec["action"][:, :, 1:], offsets[:, None] + x0[None, :, None])
    np.testing.assert_array_equal(rec["action"][:, 0, 0], [2, 3, 2002, 2003, 4002])
    np.testing.assert_array_equal(final.obs["t"], [5.0, 5.0])


def test_obs_fn_is_what_the_policy_sees():
    spec = ChunkSpec(obs_horizon=2, pred_horizon=2, action_horizon=1)
    init, _, rec = _run(
        spec, 3, episode_keys(2, "eval", 0, 1), obs_fn=lambda s: {"t": s.obs["t"], "x": -s.obs["x"]}
    )
    # Ta = 1: a call every step t sees -x_{max(t-1,0)}, -x_t, i.e. -(x0 + [0,0], [0,1], [1,2]).
    x0 = float(init.obs["x"][0])
    np.testing.assert_allclose(rec["action"][:, 0, 1:], -(x0 + np.array([[0, 0], [0, 1], [1, 2]])))


def test_short_episode_and_env_traced_once():
    Clock.traces = 0
    spec = ChunkSpec(obs_horizon=1, pred_horizon=8, action_horizon=8)
    _, final, rec = _run(spec, 3, episode_keys(0, "eval", 0, 2))
    # num_steps < Ta: one call, its first 3 actions k = 0, 1, 2; three env steps.
    np.testing.assert_array_equal(rec["action"][:, 0, 0], [0, 1, 2])
    np.testing.assert_array_equal(final.obs["t"], [3.0, 3.0])
    assert Clock.traces == 1  # one scan over steps: the env step is traced once


def _noisy(hist, key):
    return jax.random.normal(key, (4, 1)) + 0.0 * hist["x"][-1]


def test_determinism_and_distinct_call_keys():
    spec = ChunkSpec(obs_horizon=2, pred_horizon=4, action_horizon=2)
    rollout = jax.jit(make_chunk_rollout(Clock(), _noisy, spec, 6, _record))
    a = np.asarray(rollout(episode_keys(3, "eval", 0, 2))[2]["action"][..., 0])
    b = np.asarray(rollout(episode_keys(3, "eval", 0, 2))[2]["action"][..., 0])
    c = np.asarray(rollout(episode_keys(4, "eval", 0, 2))[2]["action"][..., 0])
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)
    # The policy ignores its observations, so equal keys would give equal chunks:
    # calls 0, 1, 2 (steps 0, 2, 4, same chunk position) and the two envs differ.
    first = a[0::2]  # [calls, E]
    assert len(np.unique(first)) == first.size
    # Within a chunk the actions come from one call: steps 0, 1 are chunk[1], chunk[2].
    key0 = jax.random.fold_in(jax.random.split(episode_keys(3, "eval", 0, 1)[0])[1], 0)
    np.testing.assert_allclose(a[:2, 0], np.asarray(jax.random.normal(key0, (4, 1)))[1:3, 0])


def test_batched_equals_each_env_alone():
    spec = ChunkSpec(obs_horizon=2, pred_horizon=5, action_horizon=3)
    act = _probe(spec, noise=0.1)
    rollout = jax.jit(make_chunk_rollout(Clock(), act, spec, 7, _record))
    keys = episode_keys(5, "eval", 0, 3)
    init, final, rec = rollout(keys)
    assert not np.allclose(rec["action"][:, 0], rec["action"][:, 1])
    for i in range(3):
        init_i, final_i, rec_i = rollout(keys[i : i + 1])
        # States carry E first, records carry it second ([T, E, ...]).
        for got, want, axis in [(init_i, init, 0), (final_i, final, 0), (rec_i, rec, 1)]:
            want_i = jax.tree.map(lambda x, a=axis, j=i: np.take(x, [j], axis=a), want)
            jax.tree.map(lambda g, w: np.testing.assert_allclose(g, w, rtol=1e-6), got, want_i)


def test_default_record_keeps_metrics_and_info_without_variation():
    spec = ChunkSpec(obs_horizon=1, pred_horizon=2, action_horizon=2)
    rollout = jax.jit(make_chunk_rollout(Clock(), _probe(spec), spec, 6))
    init, _, rec = rollout(episode_keys(0, "eval", 0, 2))
    assert set(rec) == {"metrics", "info"}
    assert set(rec["info"]) == {"x0", "sum_a"}
    # success = (t >= 5) of the state before each step: steps 0..5 see t = 0..5.
    np.testing.assert_array_equal(rec["metrics"]["success"][:, 0], [0, 0, 0, 0, 0, 1])
    np.testing.assert_allclose(rec["info"]["x0"], np.broadcast_to(init.info["x0"], (6, 2)))
    s = Clock().reset(jax.random.key(0))
    assert "variation" not in default_chunk_record(s, jnp.zeros(1))["info"]


def test_history_helpers():
    h = init_obs_history({"a": jnp.array([1.0, 2.0])}, 3)
    np.testing.assert_array_equal(h["a"], [[1, 2], [1, 2], [1, 2]])
    h = push_obs(h, {"a": jnp.array([5.0, 6.0])})
    np.testing.assert_array_equal(h["a"], [[1, 2], [1, 2], [5, 6]])


def test_spec_validation():
    assert ChunkSpec(2, 4, 3).first_action == 1  # H = To - 1 + Ta exactly is allowed
    with pytest.raises(ValueError, match="pred_horizon"):
        ChunkSpec(2, 3, 3)  # needs H >= 2 - 1 + 3 = 4
    with pytest.raises(ValueError, match="obs_horizon"):
        ChunkSpec(0, 4, 1)
    with pytest.raises(ValueError, match="action_horizon"):
        ChunkSpec(1, 4, 0)
    with pytest.raises(ValueError, match="pred_horizon"):
        ChunkSpec(1, 2.5, 1)


def test_bad_arguments():
    spec = ChunkSpec(2, 4, 2)
    with pytest.raises(ValueError, match="num_steps"):
        make_chunk_rollout(Clock(), _noisy, spec, 0)
    with pytest.raises(TypeError, match="ChunkSpec"):
        make_chunk_rollout(Clock(), _noisy, (2, 4, 2), 5)
    # A chunk of the wrong length is caught when the rollout is traced.
    short = make_chunk_rollout(Clock(), lambda h, k: jnp.zeros((3, 1)), spec, 5)
    with pytest.raises(ValueError, match="H=4"):
        jax.jit(short)(episode_keys(0, "eval", 0, 1))


def test_host_stepped_rollout_equals_the_one_jit_rollout():
    """A policy called on the host between compiled chunks (make_chunk_stepper +
    host_chunk_rollout) gives the one-jit rollout's episodes, a partial last chunk included."""
    spec = ChunkSpec(obs_horizon=2, pred_horizon=6, action_horizon=3)
    keys = episode_keys(0, "eval", 0, 2)
    want_init, want_final, want = _run(spec, 8, keys)
    start, execute = make_chunk_stepper(Clock(), spec, _record)
    act = jax.jit(jax.vmap(_probe(spec)))
    calls = []

    def host_policy(history, call):  # on the host: sees concrete arrays
        calls.append((call, float(np.asarray(history["t"])[0, -1])))
        return act(history, jax.random.split(jax.random.key(0), 2))

    init, final, parts = host_chunk_rollout(
        jax.jit(start), jax.jit(execute, static_argnums=2), host_policy, keys, spec, 8
    )
    assert calls == [(0, 0.0), (1, 3.0), (2, 6.0)]  # one call per Ta = 3 steps
    assert [p["t"].shape[0] for p in parts] == [3, 3, 2]
    got = jax.tree.map(lambda *r: np.concatenate(r), *parts)
    jax.tree.map(np.testing.assert_array_equal, got, want)
    jax.tree.map(np.testing.assert_array_equal, final.obs, want_final.obs)
    jax.tree.map(np.testing.assert_array_equal, init.obs, want_init.obs)
    with pytest.raises(ValueError, match="num_steps must be in \\[1, Ta=3\\]"):
        execute(start(keys)[1], jnp.zeros((2, 6, 1)), 4)
