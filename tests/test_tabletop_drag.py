"""Reach and drag: success, layouts, poses, geometry, collision pairs, the scripted
expert in MJX, registration.

One module fixture rolls the expert out for 4 episodes with one jitted vmapped step
and one jitted vmapped expert in a host loop (as ``test_tabletop_basketball.py``
does). Under pytest-xdist the module stays on one worker (``conftest.py`` groups by
module), so the step compiles once.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from tabletop_sim import check_whole_layout, colliding_pairs, expert_rollout

from envs.tabletop import drag, robot

NUM_EPISODES = 4
STEPS = 125  # the expert's first success comes by step ~105 of the env's 150
CUBE = slice(robot.NQ, robot.NQ + 3)  # the cube centre in qpos
STICK = slice(robot.NQ + 7, robot.NQ + 10)  # the stick's middle in qpos
TARGET = slice(robot.NQ + 14, robot.NQ + 16)  # the target's x, y in qpos


@pytest.fixture(scope="module")
def sim():
    return expert_rollout("reach_and_drag", drag.make_expert, NUM_EPISODES, STEPS, seed=7)


def test_success_false_at_reset_true_on_hand_set_state(sim):
    env, task = sim.env, sim.env.task
    assert env.instruction == "use the stick to drag the cube onto the red target"
    assert float(sim.start.metrics["success"].max()) == 0.0
    assert float(sim.start.done.max()) == 0.0
    var = env.default_variation(jax.random.PRNGKey(0))
    target = jnp.asarray([0.02, -0.03, 0.0])
    stick = jnp.asarray([-0.13, 0.0, np.pi / 2])
    state_at = jax.jit(env.state_at)  # one compile for the four states, not op by op

    def state(cube):
        layout = drag.DragLayout(jnp.asarray(cube, jnp.float32), stick, target, jnp.float32(7))
        return state_at(layout, var)

    h, half = task.cube_half, task.target_half
    on = state([0.02 + half - 0.005, -0.03 - half + 0.005, h, 0.3])  # inside a corner
    assert float(on.metrics["success"]) == 1.0 and float(on.reward) == 1.0
    assert float(on.done) == 1.0
    # Just past the square's edge in x, or in y, or above the target (lifted): not on it.
    for cube in (
        [0.02 + half + 0.005, -0.03, h, 0.0],
        [0.02, -0.03 - half - 0.005, h, 0.0],
        [0.02, -0.03, 2.0 * h, 0.0],
    ):
        s = state(cube)
        assert float(s.metrics["success"]) == 0.0 and float(s.reward) == 0.0


def test_poses_by_hand():
    task = drag.ReachAndDrag()
    layout = drag.DragLayout(
        cube_pose=jnp.asarray([0.15, 0.02, 0.025, 0.4], jnp.float32),
        stick_pose=jnp.asarray([-0.13, 0.01, np.pi / 2], jnp.float32),
        target_pos=jnp.asarray([0.03, -0.01, 0.0], jnp.float32),
        variation=jnp.float32(4),
    )
    q = task.layout_qpos(layout)
    # Yaw quaternions (cos(yaw / 2), 0, 0, sin(yaw / 2)): cos 0.2 = 0.980067, sin 0.2 =
    # 0.198669; cos(pi / 4) = sin(pi / 4) = 0.707107. The stick lies on the table (z = r).
    expected = [0.15, 0.02, 0.025, 0.980067, 0, 0, 0.198669]
    expected += [-0.13, 0.01, 0.01, 0.707107, 0, 0, 0.707107, 0.03, -0.01, 4.0]
    np.testing.assert_allclose(np.asarray(q), expected, atol=1e-6)
    np.testing.assert_allclose(np.asarray(task.object_pose(q)), [0.15, 0.02, 0.025, 0.4], atol=1e-6)
    np.testing.assert_allclose(np.asarray(task.target_pose(q)), [0.03, -0.01, 0.025, 0.0])
    # The stick's axis at yaw pi/2 is world y.
    np.testing.assert_allclose(np.asarray(drag.stick_axis(q[10:14])), [0, 1, 0], atol=1e-6)
    # Largest reach along x of the stick's end at 10 deg: (0.15 - 0.01) sin 10 deg + 0.01
    # = 0.14 x 0.173648 + 0.01 = 0.034311.
    assert task.stick_extent_x() == pytest.approx(0.034311, abs=1e-6)


def test_stick_cube_and_target_in_mujoco(sim):
    """The stick's capsule runs along its body's x axis between its ends, the cube and
    target sit where ``q`` puts them; no cylinders (``mjx.ray`` would not see them)."""
    env, task = sim.env, sim.env.task
    m = env.mj_model
    d = mujoco.MjData(m)
    d.qpos[: robot.NQ] = env.rest_qpos
    c, s = np.cos(0.3), np.sin(0.3)  # stick yaw 0.6
    cube, stick = [0.1, 0.05, 0.025, 1, 0, 0, 0], [-0.12, 0.02, 0.01, c, 0, 0, s]
    d.qpos[robot.NQ :] = cube + stick + [0.01, 0.04, 0]  # target x, y; variation 0
    mujoco.mj_kinematics(m, d)
    g = m.geom(drag.STICK).id
    assert m.geom_type[g] == mujoco.mjtGeom.mjGEOM_CAPSULE
    assert m.geom_size[g, 0] == pytest.approx(task.stick_radius)
    # Half the segment: 0.3 / 2 - 0.01 = 0.14; the capsule's z axis is the stick's.
    assert m.geom_size[g, 1] == pytest.approx(0.14)
    np.testing.assert_allclose(d.geom_xpos[g], [-0.12, 0.02, 0.01], atol=1e-6)
    axis = d.geom_xmat[g].reshape(3, 3)[:, 2]
    np.testing.assert_allclose(np.abs(axis), [np.cos(0.6), np.sin(0.6), 0.0], atol=1e-6)
    cube = m.geom(drag.CUBE).id
    assert m.geom_type[cube] == mujoco.mjtGeom.mjGEOM_BOX
    np.testing.assert_allclose(m.geom_size[cube], [task.cube_half] * 3)
    np.testing.assert_allclose(d.geom_xpos[cube], [0.1, 0.05, 0.025], atol=1e-6)
    target = m.geom(drag.TARGET).id
    np.testing.assert_allclose(d.geom_xpos[target], [0.01, 0.04, 0.0005], atol=1e-6)
    np.testing.assert_allclose(m.geom_size[target], [task.target_half] * 2 + [0.0005])
    assert mujoco.mjtGeom.mjGEOM_CYLINDER not in set(m.geom_type)


def test_colliding_pairs(sim):
    m = sim.env.mj_model

    pairs = colliding_pairs(m)

    def partners(name):
        return {p[0] if p[1] == name else p[1] for p in pairs if name in p}

    # The stick touches the table, the gripper and the cube; the cube the table and the
    # stick only (never the gripper); the target nothing.
    assert partners(drag.STICK) == {"table", drag.CUBE} | set(robot.COLLISION_GEOMS)
    assert partners(drag.CUBE) == {"table", drag.STICK}
    assert partners(drag.TARGET) == set()
    # 5 stick pairs and the cube's table pair on top of the scene's gripper x table.
    assert len(pairs) == 5 + 1 + len(robot.COLLISION_GEOMS)


def test_whole_layouts_turn_the_fixed_layout(sim):
    # RLBench's placement: target, cube and stick at fixed offsets along the base's x
    # (the stick across it), placed and turned as one; no episode starts solved.
    task = sim.env.task
    assert task.placement == "whole"
    lay = jax.vmap(task.sample_layout)(jax.random.split(jax.random.PRNGKey(3), 512))
    cube, stick, target = (
        np.asarray(lay.cube_pose),
        np.asarray(lay.stick_pose),
        np.asarray(lay.target_pos),
    )
    nan = np.full(len(cube), np.nan)
    world = np.stack(
        [cube[:, [0, 1, 3]], stick, np.stack([target[:, 0], target[:, 1], nan], -1)], axis=1
    )
    pieces = np.asarray(
        [
            [task.cube_offset, 0.0, 0.0],
            [task.stick_offset, 0.0, np.pi / 2],
            [task.target_offset, 0.0, 0.0],
        ]
    )
    check_whole_layout(world, pieces, task.base_region_x, task.base_region_y, task.base_yaw)
    np.testing.assert_allclose(cube[:, 2], task.cube_half)
    succ = jax.vmap(lambda lay: task.success(task.layout_qpos(lay)))(lay)
    assert float(succ.max()) == 0.0


def test_layouts_in_range_and_unsolved(sim):
    task = dataclasses.replace(sim.env.task, placement="independent")  # the earlier sampler
    lay = jax.vmap(task.sample_layout)(jax.random.split(jax.random.PRNGKey(3), 512))
    cube, stick, target = (
        np.asarray(lay.cube_pose),
        np.asarray(lay.stick_pose),
        np.asarray(lay.target_pos),
    )
    offset = cube[:, :2] - target[:, :2]
    for values, (lo, hi) in (
        (target[:, 0], task.target_region_x),
        (target[:, 1], task.target_region_y),
        (offset[:, 0], task.offset_x),
        (offset[:, 1], task.offset_y),
        (cube[:, 3], (-task.max_cube_yaw, task.max_cube_yaw)),
        (stick[:, 0], task.stick_region_x),
        (stick[:, 1], task.stick_region_y),
        (stick[:, 2] - np.pi / 2, (-task.max_stick_yaw, task.max_stick_yaw)),
    ):
        assert values.min() >= lo - 1e-6 and values.max() <= hi + 1e-6
        assert np.ptp(values) > 0.8 * (hi - lo)  # actually random over the range
    np.testing.assert_allclose(cube[:, 2], task.cube_half)  # on the table
    np.testing.assert_allclose(target[:, 2], 0.0)
    # The target lies between the cube and the robot (at -x), the stick clear of its patch.
    assert (offset[:, 0] > task.target_half).all()
    half = task.stick_length / 2 - task.stick_radius
    stick_far = stick[:, 0] + half * np.abs(np.cos(stick[:, 2])) + task.stick_radius
    assert (stick_far < target[:, 0] - task.target_half).all()
    succ = jax.vmap(lambda lay: task.success(task.layout_qpos(lay)))(lay)
    assert float(succ.max()) == 0.0


@pytest.mark.slow
def test_expert_drags_the_cube_onto_the_target(sim):
    task = sim.env.task
    assert sim.success.max(axis=1).all()  # every episode got there ...
    assert sim.success[:, -1].all()  # ... and the cube is still on the target at the end
    q0, q = np.asarray(sim.start.pipeline_state.qpos), sim.qpos
    # The stick was picked up and carried above the cube (centre higher than the cube's
    # top).
    assert (q[:, :, STICK][..., 2].max(axis=1) > 2 * task.cube_half + task.stick_radius).all()
    # Dragged onto the target from its start ``cube_offset - target_offset`` away (the
    # direction turns with the layout).
    start_gap = np.linalg.norm(q0[:, CUBE][:, :2] - q0[:, TARGET], axis=1)
    end_gap = np.linalg.norm(q[:, -1, CUBE][:, :2] - q[:, -1, TARGET], axis=1)
    np.testing.assert_allclose(start_gap, task.cube_offset - task.target_offset, atol=1e-5)
    assert (start_gap - end_gap > start_gap - task.target_half * np.sqrt(2.0)).all()
    # The cube slid on the table, never carried or thrown: its centre stayed within 3 cm
    # of its resting height. (It may hop a little, up to 2 cm in these episodes, as the
    # solver's few iterations spread the stiff stick contact's forces, see
    # ``ReachAndDrag.stick_solref``; one cube ends tilted against the stick, its centre
    # 1 cm up.) Most end flat on the table.
    height = q[:, :, CUBE][..., 2] - task.cube_half
    assert np.abs(height).max() < 0.03
    assert (np.abs(height[:, -1]) < 0.001).sum() >= NUM_EPISODES - 1
    # At the end the cube rests on the target.
    final = np.asarray(sim.final.info["object_pose"])[:, :2]
    np.testing.assert_array_less(np.abs(final - q[:, -1, TARGET]), task.target_half)
    # The stick brought it there: at the first success the gripper is closed on the
    # stick (opening about its 2 cm width), the stick low and within reach of the cube.
    first = sim.success.argmax(axis=1)
    at = np.arange(NUM_EPISODES), first
    np.testing.assert_allclose(sim.width[at], 2 * task.stick_radius, atol=0.004)
    stick, cube = q[at][:, STICK], q[at][:, CUBE]
    assert (stick[:, 2] < 2 * task.cube_half).all()
    gap = np.linalg.norm(stick[:, :2] - cube[:, :2], axis=1)
    assert (gap < task.stick_length / 2 + task.cube_half).all(), gap
    # The target stays where the layout put it (nothing touches it).
    np.testing.assert_allclose(q[:, -1, TARGET], q0[:, TARGET], atol=1e-6)


def test_bad_task_settings_error():
    bad = {
        "target_region_x": dict(target_region_x=(0.05, -0.05)),
        "offset_y": dict(offset_y=(0.02, 0.02)),
        "cube_half": dict(cube_half=0.06),
        "stick_radius": dict(stick_radius=0.05),  # wider than the open gripper
        "stick_length": dict(stick_length=0.6),
        "positive": dict(cube_mass=0.0),
        "solref": dict(stick_solref=(0.002, 1.0)),
        "offset_x": dict(offset_x=(0.04, 0.1)),  # a cube could start on the target
        "stick_region_x": dict(stick_region_x=(-0.1, -0.05)),  # the stick on the patch
        "max_cube_yaw": dict(max_cube_yaw=1.0),
    }
    for match, kwargs in bad.items():
        with pytest.raises(ValueError, match=match):
            drag.ReachAndDrag(**kwargs).validate()
    drag.ReachAndDrag().validate()  # the defaults are valid
