"""Close box: success, layouts, geometry, collision pairs, the scripted expert, registration.

One module fixture rolls the expert out for 8 episodes with one jitted vmapped
step and one jitted vmapped expert in a host loop (as ``test_tabletop_laptop.py``
does: a scan over vmapped MJX steps compiles far slower on XLA:CPU). Under
pytest-xdist the module stays on one worker (``conftest.py`` groups by module),
so the fixture compiles once.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from tabletop_sim import expert_rollout, fixtures_off

from envs.tabletop import box, robot

NUM_EPISODES = 8
# The env's whole episode: from its 155 deg start the lid first travels 2.6 rad at step
# 98 on average over 100 expert episodes (docs/tabletop.md).
STEPS = 150


@pytest.fixture(scope="module")
def sim():
    return expert_rollout("close_box", box.make_expert, NUM_EPISODES, STEPS, seed=11)


def test_success_false_at_reset_true_on_hand_set_shut_state(sim):
    env = sim.env
    assert env.instruction == "close box"
    assert float(sim.start.metrics["success"].max()) == 0.0
    assert float(sim.start.done.max()) == 0.0
    var = env.default_variation(jax.random.PRNGKey(0))
    pose = jnp.asarray([0.02, -0.05, 0.2])
    shut = box.BoxLayout(pose, jnp.float32(np.deg2rad(4.0)))
    ajar = box.BoxLayout(pose, jnp.float32(np.deg2rad(15.0)))
    s_shut, s_ajar = env.state_at(shut, var), env.state_at(ajar, var)
    assert float(s_shut.metrics["success"]) == 1.0 and float(s_shut.reward) == 1.0
    assert float(s_shut.done) == 1.0
    assert float(s_ajar.metrics["success"]) == 0.0 and float(s_ajar.reward) == 0.0
    np.testing.assert_allclose(
        np.asarray(s_shut.info["object_pose"][:3]),
        np.asarray(s_shut.info["target_pose"][:3]),
        atol=0.01,
    )
    q = env.task_q(s_shut.pipeline_state.qpos)
    np.testing.assert_allclose(np.asarray(q[:3]), np.asarray(pose), atol=1e-6)


def test_object_and_target_pose_by_hand():
    task = box.CloseBox()
    # Box at the origin, yaw 0, lid upright (90 deg): the hinge is on the back wall's
    # top edge (hx, 0, 2 hz) = (0.065, 0, 0.08); the lid points up (e = z) and its outer
    # face looks back (n = x), so the free edge's outer midpoint is the hinge + L z + t x
    # with L = 2 hx + wall = 0.136, t = 0.008: (0.073, 0, 0.216).
    q = jnp.asarray([0.0, 0.0, 0.0, np.pi / 2], jnp.float32)
    np.testing.assert_allclose(np.asarray(task.object_pose(q)), [0.073, 0.0, 0.216, 0.0], atol=1e-6)
    # Shut, the lid lies on the walls (e = -x, n = z): hinge - L x + t z = (-0.071, 0, 0.088).
    np.testing.assert_allclose(
        np.asarray(task.target_pose(q)), [-0.071, 0.0, 0.088, 0.0], atol=1e-6
    )
    # Turned by 90 deg about z, the box's x is the world's y.
    q = jnp.asarray([0.01, 0.02, np.pi / 2, 1.0], jnp.float32)
    np.testing.assert_allclose(
        np.asarray(task.target_pose(q)), [0.01, 0.02 - 0.071, 0.088, np.pi / 2], atol=1e-6
    )


def test_object_pose_is_the_simulated_lid_edge(sim):
    """The analytic edge point (``object_pose``) matches MuJoCo's lid geom pose."""
    env, task = sim.env, sim.env.task
    m = env.mj_model
    d = mujoco.MjData(m)
    gid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, box.LID)
    for q in ([0.03, -0.05, 0.2, 1.9], [-0.02, 0.08, -0.3, 0.4]):
        d.qpos[: robot.NQ] = env.rest_qpos
        d.qpos[robot.NQ :] = q
        mujoco.mj_kinematics(m, d)
        # The plate's far end on its outer face, in the plate geom's frame.
        local = np.array([-task.lid_length / 2, 0.0, task.lid_thickness / 2])
        edge = d.geom_xpos[gid] + d.geom_xmat[gid].reshape(3, 3) @ local
        pose = np.asarray(task.object_pose(jnp.asarray(q, jnp.float32)))
        np.testing.assert_allclose(pose[:3], edge, atol=1e-5)
        assert pose[3] == pytest.approx(q[2], abs=1e-6)


def test_only_lid_and_hull_collide_with_the_gripper_and_the_hull_is_hidden(sim):
    m = fixtures_off(sim.env)
    box_body = m.body(box.BOX).id
    lid_body = m.body(box.LID).id
    geoms = [g for g in range(m.ngeom) if m.geom_bodyid[g] in (box_body, lid_body)]
    colliding = {m.geom(g).name for g in geoms if m.geom_contype[g] or m.geom_conaffinity[g]}
    assert colliding == {box.LID, box.HULL}
    pairs = [
        (m.geom(i).name, m.geom(j).name)
        for i in geoms
        for j in range(m.ngeom)
        if (m.geom_contype[i] & m.geom_conaffinity[j])
        or (m.geom_contype[j] & m.geom_conaffinity[i])
    ]
    assert len(pairs) == 2 * len(robot.COLLISION_GEOMS)  # lid and hull x hand and two pads
    assert {p[1] for p in pairs} == set(robot.COLLISION_GEOMS)
    # Cameras see groups 0-2: the walls and lip are visible, the hull is not.
    assert m.geom_group[m.geom(box.HULL).id] == 3
    assert all(m.geom_group[m.geom(n).id] <= 2 for n in (*box.WALLS, box.LIP, box.LID))


def test_layouts_in_range_and_unsolved(sim):
    task = sim.env.task
    lay = jax.vmap(task.sample_layout)(jax.random.split(jax.random.PRNGKey(3), 512))
    pose, lid = np.asarray(lay.box_pose), np.asarray(lay.lid_angle)
    assert pose[:, 0].min() >= task.region_x[0] and pose[:, 0].max() <= task.region_x[1]
    assert pose[:, 1].min() >= task.region_y[0] and pose[:, 1].max() <= task.region_y[1]
    assert np.abs(pose[:, 2]).max() <= task.max_yaw
    # RLBench's lid starts at one angle (test_tabletop_success).
    np.testing.assert_allclose(lid, task.open_angle)
    # Actually random: each coordinate spreads over most of its range.
    assert np.ptp(pose[:, 2]) > 0.8 * 2 * task.max_yaw
    assert np.ptp(pose[:, 0]) > 0.8 * np.diff(task.region_x)[0]
    succ = jax.vmap(lambda lay: task.success(task.layout_qpos(lay)))(lay)
    assert float(succ.max()) == 0.0


@pytest.mark.slow
def test_expert_closes_the_lid_in_most_episodes(sim):
    task = sim.env.task
    # The lid starts on its open stop (155 deg), so an expert that never touches it, or
    # pushes it open, scores 0.
    assert sim.success.max(axis=1).mean() >= 7 / NUM_EPISODES
    shut = task.open_angle - np.asarray(sim.final.pipeline_state.qpos[:, -1]) > task.travel
    assert shut.mean() >= 7 / NUM_EPISODES  # and it stays shut
    # The box stays (about) where the layout put it while the gripper leans on the lid.
    nq = robot.NQ
    drift = np.asarray(
        sim.final.pipeline_state.qpos[:, nq : nq + 3]
        - sim.start.pipeline_state.qpos[:, nq : nq + 3]
    )
    assert np.abs(drift[:, :2]).max() < 0.025 and np.abs(drift[:, 2]).max() < 0.05


def test_bad_task_settings_error():
    with pytest.raises(ValueError, match="travel"):
        box.CloseBox(open_angle=2.5).validate()  # less than the 2.6 rad travel
    with pytest.raises(ValueError, match="open_angle"):
        box.CloseBox(open_angle=3.0).validate()  # past the 165 deg largest stop
    with pytest.raises(ValueError, match="region_x"):
        box.CloseBox(region_x=(0.05, -0.05)).validate()
    with pytest.raises(ValueError, match="max_yaw"):
        box.CloseBox(max_yaw=1.0).validate()
    with pytest.raises(ValueError, match="wall"):
        box.CloseBox(wall=0.05).validate()
    with pytest.raises(ValueError, match="dimensions"):
        box.CloseBox(box_half=(0.065, 0.0, 0.04)).validate()
    with pytest.raises(ValueError, match="lid_mass"):
        box.CloseBox(lid_mass=0.0).validate()
    box.CloseBox().validate()  # the defaults are valid
