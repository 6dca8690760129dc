"""Close laptop lid: success, layouts, geometry, the scripted expert, registration.

One module fixture rolls the expert out for 8 episodes with one jitted vmapped
step and one jitted vmapped expert in a host loop (as ``test_tabletop_env.py``
does: a scan over vmapped MJX steps compiles far slower on XLA:CPU).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from tabletop_sim import expert_rollout

from envs.tabletop import laptop

NUM_EPISODES = 8
STEPS = 100


@pytest.fixture(scope="module")
def sim():
    return expert_rollout("close_laptop_lid", laptop.make_expert, NUM_EPISODES, STEPS, seed=11)


def test_success_false_at_reset_true_on_hand_set_closed_state(sim):
    env = sim.env
    assert env.instruction == "close laptop lid"
    assert float(sim.start.metrics["success"].max()) == 0.0
    assert float(sim.start.done.max()) == 0.0
    var = env.default_variation(jax.random.PRNGKey(0))
    base = jnp.asarray([0.02, -0.05, 0.2])
    closed = laptop.LaptopLayout(base, jnp.float32(np.deg2rad(4.0)))
    ajar = laptop.LaptopLayout(base, jnp.float32(np.deg2rad(15.0)))
    s_closed, s_ajar = env.state_at(closed, var), env.state_at(ajar, var)
    assert float(s_closed.metrics["success"]) == 1.0 and float(s_closed.reward) == 1.0
    assert float(s_closed.done) == 1.0
    assert float(s_ajar.metrics["success"]) == 0.0 and float(s_ajar.reward) == 0.0
    # Closed, the tracked edge point sits on its target, in front of the hinge.
    np.testing.assert_allclose(
        np.asarray(s_closed.info["object_pose"][:3]),
        np.asarray(s_closed.info["target_pose"][:3]),
        atol=0.01,
    )
    q = env.task_q(s_closed.pipeline_state.qpos)
    np.testing.assert_allclose(np.asarray(q[:3]), np.asarray(base), atol=1e-6)


def test_object_pose_is_the_simulated_lid_edge(sim):
    """The analytic edge point (``object_pose``) matches MuJoCo's lid geom pose."""
    env, task = sim.env, sim.env.task
    m = env.mj_model
    d = mujoco.MjData(m)
    gid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, laptop.LID)
    for q in ([0.03, -0.05, 0.2, 1.8], [-0.02, 0.08, -0.3, 0.4]):
        d.qpos[:9] = env.rest_qpos
        d.qpos[9:] = q
        mujoco.mj_kinematics(m, d)
        local = np.array([-task.lid_length / 2, 0.0, task.lid_thickness / 2])
        edge = d.geom_xpos[gid] + d.geom_xmat[gid].reshape(3, 3) @ local
        pose = np.asarray(task.object_pose(jnp.asarray(q, jnp.float32)))
        np.testing.assert_allclose(pose[:3], edge, atol=1e-5)
        assert pose[3] == pytest.approx(q[2], abs=1e-6)


def test_layouts_in_range_and_unsolved(sim):
    task = sim.env.task
    lay = jax.vmap(task.sample_layout)(jax.random.split(jax.random.PRNGKey(3), 512))
    base, lid = np.asarray(lay.base_pose), np.asarray(lay.lid_angle)
    assert base[:, 0].min() >= task.region_x[0] and base[:, 0].max() <= task.region_x[1]
    assert base[:, 1].min() >= task.region_y[0] and base[:, 1].max() <= task.region_y[1]
    assert np.abs(base[:, 2]).max() <= task.max_yaw
    # RLBench's lid starts at one angle (test_tabletop_success).
    np.testing.assert_allclose(lid, task.open_angle)
    succ = jax.vmap(lambda lay: task.success(task.layout_qpos(lay)))(lay)
    assert float(succ.max()) == 0.0


@pytest.mark.slow
def test_expert_closes_the_lid_in_most_episodes(sim):
    task = sim.env.task
    # An expert that never touches the lid, or pushes it open, scores 0: the lid's
    # hinge friction holds it at its drawn opening angle.
    assert sim.success.max(axis=1).mean() >= 6 / NUM_EPISODES
    closed = task.open_angle - np.asarray(sim.final.pipeline_state.qpos[:, -1]) > task.travel
    assert closed.mean() >= 6 / NUM_EPISODES  # and it stays closed
    # The base stays (about) where the layout put it while the gripper leans on the lid.
    drift = np.asarray(
        sim.final.pipeline_state.qpos[:, 9:12] - sim.start.pipeline_state.qpos[:, 9:12]
    )
    assert np.abs(drift[:, :2]).max() < 0.025 and np.abs(drift[:, 2]).max() < 0.05


def test_bad_task_settings_error():
    with pytest.raises(ValueError, match="open_angle"):
        laptop.CloseLaptopLid(open_angle=2.5).validate()  # past the 135 deg stop
    with pytest.raises(ValueError, match="travel"):
        laptop.CloseLaptopLid(travel=1.95).validate()  # more than the lid can travel
