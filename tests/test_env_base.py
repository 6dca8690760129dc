"""The env base (``mjxrobust.env``): every env family builds on it, and what it owns."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from mujoco import mjx

from envs.insertion.env import Insertion, InsertionConfig
from envs.pusht.env import PushT, PushTConfig
from envs.tabletop.env import Tabletop, TabletopConfig
from mjxrobust.env import BatchEnv, MjxEnv, check_env, substeps


def test_substeps_counts_and_refuses_a_fraction():
    assert substeps(0.002, 0.05) == 25
    assert substeps(0.01, 0.1) == 10
    with pytest.raises(ValueError, match="multiple of the physics step 0.002"):
        substeps(0.002, 0.005)
    with pytest.raises(ValueError, match="positive multiple"):
        substeps(0.002, 0.0)


@pytest.mark.parametrize(
    "env",
    [
        PushT(PushTConfig(render=False)),
        Insertion(InsertionConfig(render=False)),
        Tabletop(TabletopConfig(render=False)),
    ],
    ids=["pusht", "insertion", "tabletop"],
)
def test_every_family_is_an_mjx_env(env):
    assert isinstance(env, MjxEnv) and isinstance(env, BatchEnv)
    assert check_env(env) is env
    assert env.backend == "mjx" and env.cameras is None
    assert env.n_substeps * env.mj_model.opt.timestep == pytest.approx(env.config.control_dt)
    # brax's name is the same model, and setting it (as DomainRandomizationVmapWrapper
    # does) swaps the model the env steps
    assert env.sys is env.model
    other = env.model.replace(opt=env.model.opt.replace(timestep=jnp.float32(1e-3)))
    env.sys = other
    assert env.model is other
    with pytest.raises(ValueError, match="render=False"):
        env.render_qpos(jnp.zeros(env.mj_model.nq), env.default_variation(jax.random.key(0)))


def test_check_env_names_what_is_missing():
    class NotAnEnv:
        config = None

        def reset(self, rng):
            return rng

    with pytest.raises(TypeError, match=r"suite: NotAnEnv lacks .*camera_names.*mj_model"):
        check_env(NotAnEnv(), "suite")


def test_insertion_step_reads_the_force_sensor_at_the_returned_state():
    """The F/T reading after a step is the sensor's at the state the step returns (a
    plain ``mjx.step`` loop leaves it one substep behind)."""
    env = Insertion(InsertionConfig(render=False))
    state = env.reset(jax.random.PRNGKey(0))
    # push down onto the board so the sensor reads a changing contact force
    action = jnp.asarray([0.0, 0.0, -1.0, 0.0])
    step = jax.jit(env.step)
    for _ in range(4):
        state = step(state, action)
    data = state.pipeline_state
    fresh = mjx.forward(env.model, data)
    np.testing.assert_allclose(
        np.asarray(state.obs["force"]), np.asarray(env.wrench(fresh)), rtol=1e-5, atol=1e-5
    )
    assert np.abs(np.asarray(state.obs["force"])).max() > 0.0
