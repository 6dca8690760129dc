"""Hockey: success, layouts, poses, geometry, collision pairs, the scripted expert in
MJX, registration.

One module fixture rolls the expert out for 4 episodes with one jitted vmapped step
and one jitted vmapped expert in a host loop (as ``test_tabletop_drag.py`` does).
Under pytest-xdist the module stays on one worker (``conftest.py`` groups by module),
so the step compiles once.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from tabletop_sim import colliding_pairs, expert_rollout

from envs.tabletop import hockey, robot

NUM_EPISODES = 4
STEPS = 120  # the expert's first success comes by step ~100 of the env's 150
BALL = slice(robot.NQ, robot.NQ + 3)  # the ball centre in qpos
STICK = slice(robot.NQ + 7, robot.NQ + 10)  # the stick's middle in qpos
GOAL = slice(robot.NQ + 14, robot.NQ + 16)  # the goal's x, y in qpos


@pytest.fixture(scope="module")
def sim():
    return expert_rollout("hockey", hockey.make_expert, NUM_EPISODES, STEPS, seed=7)


def test_success_false_at_reset_true_on_hand_set_state(sim):
    env, task = sim.env, sim.env.task
    assert env.instruction == "hit the ball into the net"
    assert float(sim.start.metrics["success"].max()) == 0.0
    assert float(sim.start.done.max()) == 0.0
    var = env.default_variation(jax.random.PRNGKey(0))
    goal = jnp.asarray([0.19, -0.02, 0.0])
    stick = jnp.asarray([-0.12, 0.0, np.pi / 2])
    state_at = jax.jit(env.state_at)  # one compile for the states, not op by op

    def state(ball):
        layout = hockey.HockeyLayout(jnp.asarray(ball, jnp.float32), stick, goal)
        return state_at(layout, var)

    # The success box about the goal's centre: x from -0.05 + 0.02 (a ball radius past
    # the mouth) to 0.05 (the back wall), y within 0.07 (the side walls).
    r = task.ball_radius

    def in_goal(s):  # the ball's condition (RLBench's DetectedCondition) alone
        return float(task.success(env.task_q(s.pipeline_state.qpos)))

    on = state([0.19 - 0.025, -0.02 + 0.065, r])  # near the mouth's left corner
    assert in_goal(on) == 1.0
    # The stick lies on the table, not held: RLBench's GraspedCondition fails, so the
    # state is no success (test_tabletop_success has the held one).
    assert float(on.metrics["success"]) == 0.0 and float(on.done) == 0.0
    # Straddling the mouth, outside the side wall's line, or lifted above the goal.
    for ball in (
        [0.19 - 0.035, -0.02, r],
        [0.19, -0.02 + 0.075, r],
        [0.19, -0.02, 2.0 * r],
        [0.19 - 0.12, -0.02, r],  # in front of the goal
    ):
        s = state(ball)
        assert in_goal(s) == 0.0 and float(s.reward) == 0.0


def test_poses_by_hand():
    task = hockey.Hockey()
    layout = hockey.HockeyLayout(
        ball_pos=jnp.asarray([0.02, 0.03, 0.02], jnp.float32),
        stick_pose=jnp.asarray([-0.12, 0.01, np.pi / 2], jnp.float32),
        goal_pos=jnp.asarray([0.19, -0.02, 0.0], jnp.float32),
    )
    q = task.layout_qpos(layout)
    # The ball unturned; the stick's yaw quaternion (cos(pi / 4), 0, 0, sin(pi / 4)) =
    # (0.707107, 0, 0, 0.707107); the stick lies on the table (z = r).
    expected = [0.02, 0.03, 0.02, 1, 0, 0, 0]
    expected += [-0.12, 0.01, 0.01, 0.707107, 0, 0, 0.707107, 0.19, -0.02]
    np.testing.assert_allclose(np.asarray(q), expected, atol=1e-6)
    np.testing.assert_allclose(np.asarray(task.object_pose(q)), [0.02, 0.03, 0.02, 0.0], atol=1e-6)
    np.testing.assert_allclose(np.asarray(task.target_pose(q)), [0.19, -0.02, 0.02, 0.0])
    # The blade's centre 0.3 / 2 - 0.04 = 0.11 out along the stick's body x axis.
    assert task.blade_centre() == pytest.approx(0.11)
    # The blade's outer corner at 10 deg: 0.15 sin 10 deg + 0.015 cos 10 deg
    # = 0.15 x 0.173648 + 0.015 x 0.984808 = 0.040819.
    assert task.stick_extent_x() == pytest.approx(0.040819, abs=1e-6)
    # Walls: back at x 0.05 + 0.005, 0.07 + 0.01 wide each side; sides at y +-0.075.
    walls = {name: (pos, size) for name, pos, size in task.wall_geoms()}
    np.testing.assert_allclose(
        walls[hockey.GOAL_GEOMS[0]], [[0.055, 0, 0.025], [0.005, 0.08, 0.025]]
    )
    np.testing.assert_allclose(
        walls[hockey.GOAL_GEOMS[1]], [[0, 0.075, 0.025], [0.05, 0.005, 0.025]]
    )
    np.testing.assert_allclose(
        walls[hockey.GOAL_GEOMS[2]], [[0, -0.075, 0.025], [0.05, 0.005, 0.025]]
    )


def test_ball_stick_and_goal_in_mujoco(sim):
    """The shaft runs along the stick's body x axis, the blade at its +x end; the ball
    and the goal's walls sit where ``q`` puts them; no cylinders (``mjx.ray`` would
    not see them)."""
    env, task = sim.env, sim.env.task
    m = env.mj_model
    d = mujoco.MjData(m)
    d.qpos[: robot.NQ] = env.rest_qpos
    c, s = np.cos(0.3), np.sin(0.3)  # stick yaw 0.6
    d.qpos[robot.NQ :] = [0.0, 0.05, 0.02, 1, 0, 0, 0, -0.12, 0.02, 0.01, c, 0, 0, s, 0.18, 0.04]
    mujoco.mj_kinematics(m, d)
    g = m.geom(hockey.STICK).id
    assert m.geom_type[g] == mujoco.mjtGeom.mjGEOM_CAPSULE
    assert m.geom_size[g, 0] == pytest.approx(task.stick_radius)
    assert m.geom_size[g, 1] == pytest.approx(0.14)  # half the segment: 0.15 - 0.01
    np.testing.assert_allclose(d.geom_xpos[g], [-0.12, 0.02, 0.01], atol=1e-6)
    axis = d.geom_xmat[g].reshape(3, 3)[:, 2]
    np.testing.assert_allclose(np.abs(axis), [np.cos(0.6), np.sin(0.6), 0.0], atol=1e-6)
    blade = m.geom(hockey.BLADE).id
    assert m.geom_type[blade] == mujoco.mjtGeom.mjGEOM_BOX
    np.testing.assert_allclose(m.geom_size[blade], [0.04, 0.015, task.blade_half_height()])
    # 0.11 out along (cos 0.6, sin 0.6) = (0.825336, 0.564642) from the middle.
    np.testing.assert_allclose(
        d.geom_xpos[blade], [-0.12 + 0.090787, 0.02 + 0.062111, 0.01], atol=1e-6
    )
    ball = m.geom(hockey.BALL).id
    assert m.geom_type[ball] == mujoco.mjtGeom.mjGEOM_SPHERE
    assert m.geom_size[ball, 0] == pytest.approx(task.ball_radius)
    np.testing.assert_allclose(d.geom_xpos[ball], [0.0, 0.05, 0.02], atol=1e-6)
    back = m.geom(hockey.GOAL_GEOMS[0]).id
    np.testing.assert_allclose(d.geom_xpos[back], [0.18 + 0.055, 0.04, 0.025], atol=1e-6)
    left = m.geom(hockey.GOAL_GEOMS[1]).id
    np.testing.assert_allclose(d.geom_xpos[left], [0.18, 0.04 + 0.075, 0.025], atol=1e-6)
    assert mujoco.mjtGeom.mjGEOM_CYLINDER not in set(m.geom_type)


def test_colliding_pairs(sim):
    m = sim.env.mj_model

    pairs = colliding_pairs(m)

    def partners(name):
        return {p[0] if p[1] == name else p[1] for p in pairs if name in p}

    # The shaft touches the table, the gripper and the ball; the blade the table and
    # the ball; the ball those, the table and the goal's walls (never the gripper);
    # each wall the ball only.
    assert partners(hockey.STICK) == {"table", hockey.BALL} | set(robot.COLLISION_GEOMS)
    assert partners(hockey.BLADE) == {"table", hockey.BALL}
    assert partners(hockey.BALL) == {"table", hockey.STICK, hockey.BLADE} | set(hockey.GOAL_GEOMS)
    for wall in hockey.GOAL_GEOMS:
        assert partners(wall) == {hockey.BALL}
    # 5 shaft, 2 blade, 1 ball-table and 3 wall pairs on top of the gripper x table.
    assert len(pairs) == 5 + 2 + 1 + 3 + len(robot.COLLISION_GEOMS)


def test_layouts_in_range_and_unsolved(sim):
    task = sim.env.task
    lay = jax.vmap(task.sample_layout)(jax.random.split(jax.random.PRNGKey(3), 512))
    ball, stick, goal = (
        np.asarray(lay.ball_pos),
        np.asarray(lay.stick_pose),
        np.asarray(lay.goal_pos),
    )
    offset = ball[:, :2] - goal[:, :2]
    side = np.sign(np.sin(stick[:, 2]))  # the blade towards +y or -y
    for values, (lo, hi) in (
        (goal[:, 0], task.goal_region_x),
        (goal[:, 1], task.goal_region_y),
        (offset[:, 0], task.offset_x),
        (offset[:, 1], task.offset_y),
        (stick[:, 0], task.stick_region_x),
        (stick[:, 1], task.stick_region_y),
        (stick[:, 2] - side * np.pi / 2, (-task.max_stick_yaw, task.max_stick_yaw)),
    ):
        assert values.min() >= lo - 1e-6 and values.max() <= hi + 1e-6
        assert np.ptp(values) > 0.8 * (hi - lo)  # actually random over the range
    assert 0.3 < (side > 0).mean() < 0.7  # both blade sides come up
    np.testing.assert_allclose(ball[:, 2], task.ball_radius)  # on the table
    np.testing.assert_allclose(goal[:, 2], 0.0)
    # The ball lies in front of the goal's mouth (at -x), the stick clear of it.
    assert (offset[:, 0] + task.ball_radius < -task.goal_half_depth).all()
    half = task.stick_length / 2
    yaw_x = np.abs(np.cos(stick[:, 2]))
    stick_far = stick[:, 0] + half * yaw_x + task.blade_half_thickness
    assert (stick_far < ball[:, 0] - task.ball_radius).all()
    succ = jax.vmap(lambda lay: task.success(task.layout_qpos(lay)))(lay)
    assert float(succ.max()) == 0.0


@pytest.mark.slow
def test_expert_pushes_the_ball_into_the_goal(sim):
    task = sim.env.task
    assert sim.success.max(axis=1).all()  # every episode got there ...
    assert sim.success[:, -1].all()  # ... and the ball is still in the goal at the end
    q0, q = np.asarray(sim.start.pipeline_state.qpos), sim.qpos
    # The stick was picked up and carried above the ball, and the ball pushed forwards
    # (away from the robot) from in front of the mouth to past it.
    assert (q[:, :, STICK][..., 2].max(axis=1) > 2 * task.ball_radius + task.stick_radius).all()
    moved = q[:, -1, BALL][:, 0] - q0[:, BALL][:, 0]
    assert (moved > -task.offset_x[1] - task.goal_half_depth).all(), moved
    # The ball stayed on the table (never carried or thrown).
    assert np.abs(q[:, :, BALL][..., 2] - task.ball_radius).max() < 0.01
    final = np.asarray(sim.final.info["object_pose"])[:, :2] - q[:, -1, GOAL]
    assert (final[:, 0] > -task.goal_half_depth + task.ball_radius).all()
    assert (np.abs(final[:, 1]) < task.goal_half_width).all()
    # The stick brought it there: at the first success the gripper is closed on the
    # shaft (opening about its 2 cm width), the stick low, the ball by its blade.
    first = sim.success.argmax(axis=1)
    at = np.arange(NUM_EPISODES), first
    np.testing.assert_allclose(sim.width[at], 2 * task.stick_radius, atol=0.004)
    stick, ball = q[at][:, STICK], q[at][:, BALL]
    assert (stick[:, 2] < 2 * task.ball_radius).all()
    gap = np.linalg.norm(stick[:, :2] - ball[:, :2], axis=1)
    assert (np.abs(gap - task.blade_centre()) < 0.05).all(), gap
    # The goal stays (nearly) where the layout put it: its damped slide joints give
    # little to the ball's knocks.
    np.testing.assert_allclose(q[:, -1, GOAL], q0[:, GOAL], atol=2e-3)


def test_bad_task_settings_error():
    bad = {
        "goal_region_x": dict(goal_region_x=(0.2, 0.1)),
        "offset_y": dict(offset_y=(0.02, 0.02)),
        "ball_radius": dict(ball_radius=0.06),
        "stick_radius": dict(stick_radius=0.05),  # wider than the open gripper
        "stick_length": dict(stick_length=0.6),
        "blade_half_thickness": dict(blade_half_thickness=0.005),  # thinner than the shaft
        "blade_half_length": dict(blade_half_length=0.1),  # reaching the grasp
        "blade_clearance": dict(blade_clearance=0.008),
        "positive": dict(ball_mass=0.0),
        "solref": dict(stick_solref=(0.002, 1.0)),
        "goal_half_width": dict(goal_half_width=0.03),  # narrower than the ball
        "offset_x": dict(offset_x=(-0.2, -0.05)),  # a ball could start in the mouth
        "stick_region_x": dict(stick_region_x=(-0.1, -0.05)),  # the stick on the ball
        "max_stick_yaw": dict(max_stick_yaw=1.0),
    }
    for match, kwargs in bad.items():
        with pytest.raises(ValueError, match=match):
            hockey.Hockey(**kwargs).validate()
    hockey.Hockey().validate()  # the defaults are valid
