"""The pieces of ``eval.bench sac``: brax's replication shim, the flat-state env brax's SAC
trains on, and the matched agent config. The timed runs themselves are benchmarks."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from eval import bench_sac


def test_replicated_shim_stacks_leaves_and_is_removed_after():
    had = hasattr(jax, "device_put_replicated")
    tree = {"a": jnp.arange(3.0), "b": (jnp.ones((2, 2)), jnp.int32(7))}
    devices = jax.local_devices()[:1] * 3  # three entries: the leading axis is their count
    with bench_sac._replicated_shim():
        out = jax.device_put_replicated(tree, devices)
    assert hasattr(jax, "device_put_replicated") == had
    if had:
        return  # this JAX still has its own; the shim left it alone
    np.testing.assert_array_equal(out["a"], np.stack([np.arange(3.0)] * 3))
    assert out["b"][0].shape == (3, 2, 2)
    np.testing.assert_array_equal(out["b"][1], [7, 7, 7])


def test_pmap_splits_the_shimmed_replicas():
    """What brax does with the result: pmap over the leading axis, one replica per device."""
    devices = jax.local_devices()[:1]
    with bench_sac._replicated_shim():
        if not hasattr(jax, "device_put_replicated"):
            pytest.skip("no device_put_replicated")
        state = jax.device_put_replicated({"w": jnp.full((2,), 3.0)}, devices)
    out = jax.pmap(lambda s: s["w"] * 2.0)(state)
    np.testing.assert_array_equal(out, [[6.0, 6.0]])


@pytest.fixture(scope="module")
def flat_env():
    return bench_sac.flat_state_env(bench_sac.make_state_env())


def test_flat_state_env_concatenates_the_state_streams(flat_env):
    inner = flat_env.env
    assert flat_env.observation_size == 18
    key = jax.random.key(0)
    reset, reset_dict = jax.jit(flat_env.reset)(key), jax.jit(inner.reset)(key)
    expected = np.concatenate([np.asarray(reset_dict.obs[k]) for k in bench_sac.STATE_KEYS])
    np.testing.assert_array_equal(reset.obs, expected)
    action = jnp.array([0.5, -0.5, -1.0, 0.2])
    step = jax.jit(flat_env.step)(reset, action)
    step_dict = jax.jit(inner.step)(reset_dict, action)
    expected = np.concatenate([np.asarray(step_dict.obs[k]) for k in bench_sac.STATE_KEYS])
    np.testing.assert_allclose(step.obs, expected, rtol=1e-6, atol=1e-7)
    assert step.obs.shape == (flat_env.observation_size,)
    assert float(step.reward) == pytest.approx(float(step_dict.reward))
    # brax's wrappers add metrics at reset (EvalWrapper: "reward") and scan over step,
    # so step must hand back every metric it was given.
    tagged = reset.replace(metrics={**reset.metrics, "reward": jnp.float32(0.0)})
    assert set(jax.jit(flat_env.step)(tagged, action).metrics) == set(tagged.metrics)


@pytest.mark.parametrize("num_envs, ratio, updates", [(8, 1.0, 8), (128, 0.25, 32), (2, 0.1, 1)])
def test_our_config_matches_the_benchmark(num_envs, ratio, updates):
    cfg = bench_sac.SacBench(updates_per_transition=ratio, hidden=(64, 32), batch_size=128)
    agent = bench_sac.our_config(cfg, num_envs)
    assert agent.replay.updates_per_step == updates
    assert agent.replay.num_envs == num_envs and agent.replay.batch_size == 128
    assert agent.critic.hidden_dims == (64, 32) and agent.encoder.hidden_dims == (64,)
    assert agent.image_keys == () and agent.encoder.state_fusion == "concat"


def test_every_env_count_is_timed_over_about_the_same_env_steps():
    cfg = bench_sac.SacBench()
    assert [bench_sac.timed_train_steps(cfg, n) for n in (1, 8, 128, 3000)] == [4000, 500, 32, 2]
    assert bench_sac.timed_train_steps(bench_sac.SacBench(timed_env_steps=10), 128) == 1


@pytest.mark.parametrize(
    "overrides, message",
    [
        ({"num_envs": ()}, "num-envs"),
        ({"updates_per_transition": 0.0}, "updates-per-transition"),
        ({"learning_starts": 8, "batch_size": 16}, "learning-starts"),
        ({"replay_capacity": 10}, "replay-capacity"),
        ({"hidden": ()}, "hidden"),
        ({"timed_env_steps": 0}, "timed-env-steps"),
    ],
)
def test_bad_benchmark_settings(overrides, message):
    with pytest.raises(ValueError, match=message):
        bench_sac.SacBench(**overrides).validate()
