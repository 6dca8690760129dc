"""Move hanger: success, layouts, geometry, collision pairs, the hook's self-centring
(MuJoCo C), the scripted expert in MJX (grasp, lift, carry, hang), registration.

One module fixture rolls the expert out for 4 episodes with one jitted vmapped step
and one jitted vmapped expert in a host loop (as ``test_tabletop_meat.py`` does) and
keeps every step's ``qpos``, finger opening and TCP, which the expert tests read.
Under pytest-xdist the module stays on one worker (``conftest.py`` groups by module),
so the step compiles once.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from tabletop_sim import colliding_pairs, expert_rollout, fixtures_off

from envs.tabletop import expert as tabletop_expert
from envs.tabletop import hanger, robot

NUM_EPISODES = 4
STEPS = 85  # the expert hangs the hanger after about 63-75 steps
APEX = slice(robot.NQ, robot.NQ + 3)  # the hanger's apex in qpos
RACK = slice(robot.NQ + 7, robot.NQ + 10)  # the rack's x, y, yaw in qpos
REST = 0.14 + 0.011 / np.cos(np.deg2rad(50.0))  # 0.157113: apex resting on a rail


@pytest.fixture(scope="module")
def sim():
    return expert_rollout("move_hanger", hanger.make_expert, NUM_EPISODES, STEPS, seed=7)


def test_success_false_at_reset_true_on_hand_set_state(sim):
    env = sim.env
    assert env.instruction == "move hanger onto the other rack"
    assert float(sim.start.metrics["success"].max()) == 0.0
    assert float(sim.start.done.max()) == 0.0
    var = env.default_variation(jax.random.PRNGKey(0))
    yaw = 0.4
    rack = jnp.asarray([0.05, 0.03, yaw])
    across_dir = np.array([np.cos(yaw), np.sin(yaw)])  # the rack's x: rail 0 -> rail 1
    along_dir = np.array([-np.sin(yaw), np.cos(yaw)])  # the rails' axis
    state_at = jax.jit(env.state_at)  # one compile for the states, not op by op

    def state(across, along, z):
        # The apex ``across`` the rack's x from the second rail's middle, ``along`` it.
        xy = np.array([0.05, 0.03]) + (0.07 + across) * across_dir + along * along_dir
        pose = jnp.asarray([*xy, z, yaw], jnp.float32)
        return state_at(hanger.HangerLayout(pose, rack), var)

    on = state(0.0, 0.0, REST)
    assert float(on.metrics["success"]) == 1.0 and float(on.reward) == 1.0
    assert float(on.done) == 1.0
    # Off centre by 8 mm across and near the rail's end (9 cm): still on it.
    assert float(state(0.008, 0.085, REST + 0.004).metrics["success"]) == 1.0
    # Near misses: 1.2 cm off the rail's axis, past its end, held at the expert's
    # release height (1 cm up), sunk 6 mm below the resting height, and still on the
    # first rail (0.14 m back).
    for across, along, z in (
        (0.012, 0.0, REST),
        (0.0, 0.095, REST),
        (0.0, 0.0, REST + 0.01),
        (0.0, 0.0, REST - 0.006),
        (-0.14, 0.0, REST),
    ):
        s = state(across, along, z)
        assert float(s.metrics["success"]) == 0.0 and float(s.reward) == 0.0, (across, along, z)


def test_poses_by_hand():
    task = hanger.MoveHanger()
    assert task.rest_height() == pytest.approx(0.157113, abs=1e-6)
    assert task.arm_drop() == pytest.approx(0.025 * np.tan(np.deg2rad(50.0)), abs=1e-9)
    assert task.arm_contact() == pytest.approx(0.013109, abs=1e-6)
    # Rack at (0.05, -0.02), yaw 0.3: rail 0's point 1 cm along it from its middle is
    # (0.05 - 0.07 cos 0.3 - 0.01 sin 0.3, -0.02 - 0.07 sin 0.3 + 0.01 cos 0.3)
    # = (-0.019829, -0.031133); rail 1's middle (0.05 + 0.07 cos 0.3, -0.02 + 0.07 sin 0.3)
    # = (0.116874, 0.000686).
    rack = jnp.asarray([0.05, -0.02, 0.3])
    np.testing.assert_allclose(
        np.asarray(task.rail_point(rack, 0, jnp.float32(0.01))), [-0.019829, -0.031133], atol=1e-6
    )
    quat = [np.cos(0.15), 0.0, 0.0, np.sin(0.15)]  # hanger yaw 0.3
    q = jnp.asarray([-0.019829, -0.031133, REST, *quat, 0.05, -0.02, 0.3], jnp.float32)
    np.testing.assert_allclose(
        np.asarray(task.object_pose(q)), [-0.019829, -0.031133, REST, 0.3], atol=1e-6
    )
    np.testing.assert_allclose(
        np.asarray(task.target_pose(q)), [0.116874, 0.000686, REST, 0.3], atol=1e-6
    )
    # The hanger 1 cm along rail 0 from its middle, on its axis; 0.14 m before rail 1's.
    np.testing.assert_allclose(np.asarray(task.rail_frame(q, 0)), [0.0, 0.01], atol=1e-6)
    np.testing.assert_allclose(np.asarray(task.rail_frame(q, 1)), [-0.14, 0.01], atol=1e-6)
    lay = hanger.HangerLayout(jnp.asarray([-0.019829, -0.031133, REST, 0.3]), rack)
    np.testing.assert_allclose(np.asarray(task.layout_qpos(lay)), np.asarray(q), atol=1e-6)


def test_rack_and_hanger_geometry_in_mujoco(sim):
    """The rails run along the rack's y at -+0.07 m on its x, 0.14 m up; the apex of
    the V (the grip bar's centre) is the hanger's origin and the arms slope 50 deg."""
    env = sim.env
    m = env.mj_model
    d = mujoco.MjData(m)
    d.qpos[: robot.NQ] = env.rest_qpos
    yaw = 0.4
    d.qpos[robot.NQ :] = [0.1, 0.0, REST, np.cos(yaw / 2), 0, 0, np.sin(yaw / 2), 0.04, -0.05, yaw]
    mujoco.mj_kinematics(m, d)
    along, across = np.array([-np.sin(yaw), np.cos(yaw)]), np.array([np.cos(yaw), np.sin(yaw)])
    for i, name in enumerate(hanger.RAILS):
        g = m.geom(name).id
        assert m.geom_type[g] == mujoco.mjtGeom.mjGEOM_CAPSULE
        np.testing.assert_allclose(d.geom_xpos[g][:2], [0.04, -0.05] + (i - 0.5) * 0.14 * across)
        assert d.geom_xpos[g][2] == pytest.approx(0.14, abs=1e-7)
        assert m.geom_size[g, 0] == pytest.approx(0.006) and m.geom_size[g, 1] == pytest.approx(
            0.09
        )
        axis = d.geom_xmat[g].reshape(3, 3)[:, 2]
        assert abs(axis[:2] @ along) == pytest.approx(1.0, abs=1e-6)
    hook = m.geom(hanger.HOOK).id
    np.testing.assert_allclose(d.geom_xpos[hook], [0.1, 0.0, REST], atol=1e-6)
    hook_axis = d.geom_xmat[hook].reshape(3, 3)[:, 2]
    assert abs(hook_axis[:2] @ across) == pytest.approx(1.0, abs=1e-6)  # across the rails
    for name in hanger.ARMS:
        g = m.geom(name).id
        axis = d.geom_xmat[g].reshape(3, 3)[:, 2]
        assert abs(axis[2]) == pytest.approx(np.sin(np.deg2rad(50.0)), abs=1e-6)
        # The arm's centre: half of (0.025, -0.029794) from the apex, in the hanger plane.
        rel = d.geom_xpos[g] - [0.1, 0.0, REST]
        assert abs(rel[:2] @ across) == pytest.approx(0.0125, abs=1e-6)
        assert rel[:2] @ along == pytest.approx(0.0, abs=1e-6)
        assert rel[2] == pytest.approx(-0.014897, abs=1e-6)
    bottom = m.geom(hanger.FRAME[2]).id  # 8 cm under the apex, 0.077 m above the table
    assert d.geom_xpos[bottom][2] == pytest.approx(REST - 0.08, abs=1e-6)
    # No cylinders anywhere: mjx.ray would not see them.
    assert mujoco.mjtGeom.mjGEOM_CYLINDER not in set(m.geom_type)


def test_colliding_pairs(sim):
    m = fixtures_off(sim.env)

    pairs = colliding_pairs(m)

    def partners(name):
        return {p[0] if p[1] == name else p[1] for p in pairs if name in p}

    assert partners(hanger.HOOK) == {"table"} | set(robot.COLLISION_GEOMS)
    for arm in hanger.ARMS:
        assert partners(arm) == set(hanger.RAILS)
    for rail in hanger.RAILS:
        assert partners(rail) == set(hanger.ARMS)
    # The grip bar's 4 and the arms' 2 x 2 are all the task adds to the gripper x table.
    assert len(pairs) == 4 + 4 + len(robot.COLLISION_GEOMS)
    for name in hanger.FRAME + hanger.POSTS:
        g = m.geom(name).id
        assert m.geom_contype[g] == 0 and m.geom_conaffinity[g] == 0


def test_hook_centres_itself_on_a_rail(sim):
    """MuJoCo C: a hanger dropped 1 cm onto a rail 6 mm off its apex slides to the apex
    within 4 s and rests at the resting height (the V's purpose, module doc)."""
    env = sim.env
    m = env.mj_model
    d = mujoco.MjData(m)
    d.qpos[: robot.NQ] = env.rest_qpos
    d.ctrl[:] = env.rest_qpos
    # Rack at the origin, yaw 0: rail 1 at x = 0.07; the apex 6 mm beyond it, 1 cm up.
    d.qpos[robot.NQ :] = [0.076, 0.0, REST + 0.01, 1, 0, 0, 0, 0, 0, 0]
    for _ in range(int(4.0 / m.opt.timestep)):
        mujoco.mj_step(m, d)
    apex = d.qpos[APEX]
    assert abs(apex[0] - 0.07) < 0.001
    assert apex[2] == pytest.approx(REST, abs=0.001)
    assert float(env.task.success(jnp.asarray(d.qpos[robot.NQ :]))) == 1.0


def test_static_rack_and_the_hanger_slid_along_its_rail(sim):
    # RLBench's move_hanger keeps its scene where it is (is_static_workspace) and moves
    # the hanger only: the rack at ``static_rack``, the hanger U(offset_range) along the
    # first rail, turned with the rack; no episode starts solved.
    task = sim.env.task
    assert task.placement == "whole"
    lay = jax.vmap(task.sample_layout)(jax.random.split(jax.random.PRNGKey(3), 512))
    pose, rack = np.asarray(lay.hanger_pose), np.asarray(lay.rack_pose)
    np.testing.assert_allclose(rack, np.broadcast_to(task.static_rack, rack.shape), atol=1e-7)
    np.testing.assert_allclose(pose[:, 2], REST, atol=1e-6)  # resting on a rail
    np.testing.assert_allclose(pose[:, 3], rack[:, 2])  # turned with the rack
    q = jax.vmap(task.layout_qpos)(lay)
    local = np.asarray(jax.vmap(lambda q: task.rail_frame(q, 0))(q))
    np.testing.assert_allclose(local[:, 0], 0.0, atol=1e-6)  # on the first rail's axis
    lo, hi = task.offset_range
    assert local[:, 1].min() >= lo - 1e-6 and local[:, 1].max() <= hi + 1e-6
    assert np.ptp(local[:, 1]) > 0.8 * (hi - lo)
    assert float(jax.vmap(task.success)(q).max()) == 0.0


def test_layouts_in_range_and_unsolved(sim):
    task = dataclasses.replace(sim.env.task, placement="independent")  # the earlier sampler
    lay = jax.vmap(task.sample_layout)(jax.random.split(jax.random.PRNGKey(3), 512))
    pose, rack = np.asarray(lay.hanger_pose), np.asarray(lay.rack_pose)
    for values, (lo, hi) in (
        (rack[:, 0], task.rack_region_x),
        (rack[:, 1], task.rack_region_y),
        (rack[:, 2], (-task.max_yaw, task.max_yaw)),
    ):
        assert values.min() >= lo and values.max() <= hi
        assert np.ptp(values) > 0.8 * (hi - lo)  # actually random over the range
    np.testing.assert_allclose(pose[:, 2], REST, atol=1e-6)  # resting on a rail
    np.testing.assert_allclose(pose[:, 3], rack[:, 2])  # turned with the rack
    q = jax.vmap(task.layout_qpos)(lay)
    local = np.asarray(jax.vmap(lambda q: task.rail_frame(q, 0))(q))
    np.testing.assert_allclose(local[:, 0], 0.0, atol=1e-6)  # on the first rail's axis
    assert np.abs(local[:, 1]).max() <= task.max_offset + 1e-6
    assert np.ptp(local[:, 1]) > 1.6 * task.max_offset
    assert float(jax.vmap(task.success)(q).max()) == 0.0


@pytest.mark.slow
def test_expert_grasps_lifts_and_carries_the_hanger(sim):
    """The hanger goes up with the closed gripper until the whole of it, the frame's
    bottom bar too, is above the rails, and moves under 3 mm in the pads while carried."""
    task, cfg = sim.env.task, hanger.ExpertConfig()
    q = sim.qpos
    lowest = q[:, :, APEX][..., 2] - task.frame_depth - task.hook_radius  # bottom bar
    assert (lowest.max(axis=1) > task.rail_height + task.rail_radius).all()
    # Above the rails whenever the apex is between them (across, in the rack frame).
    local = np.asarray(jax.vmap(jax.vmap(lambda x: task.rail_frame(x, 0)))(q[..., robot.NQ :]))
    between = (local[..., 0] > 0.03) & (local[..., 0] < task.rail_gap - 0.03)
    assert between.sum(axis=1).min() > 0
    assert (lowest[between] > task.rail_height + task.rail_radius).all()
    below = q[:, :, APEX][..., 2] - sim.tcp[..., 2]
    holding = jax.vmap(lambda t, o, w: tabletop_expert.holding(t, o, w, task.hook_radius, cfg))
    for e in range(NUM_EPISODES):
        held = np.asarray(holding(sim.tcp[e], q[e, :, APEX], sim.width[e]))
        assert held.sum() >= 10, held.sum()  # half a second or more in the hand
        assert np.ptp(below[e][held]) < 0.003


@pytest.mark.slow
def test_expert_hangs_the_hanger_on_the_other_rail(sim):
    task = sim.env.task
    assert sim.success.max(axis=1).min() == 1.0
    q = sim.qpos[:, -1]
    final = np.asarray(jax.vmap(task.success)(jnp.asarray(q[:, robot.NQ :])))
    assert final.min() == 1.0  # and it stays there
    # There the apex rests near the target pose, the hanger upright, the gripper open.
    target = np.asarray(sim.final.info["target_pose"])[:, :3]
    np.testing.assert_allclose(q[:, APEX][:, 2], target[:, 2], atol=0.001)
    assert np.linalg.norm(q[:, APEX][:, :2] - target[:, :2], axis=1).max() < 0.01
    tilt = 1.0 - 2.0 * (q[:, robot.NQ + 4] ** 2 + q[:, robot.NQ + 5] ** 2)
    # The hanger's z axis within 10 deg of up (it still swings a little, a few degrees,
    # after the 1 cm drop).
    assert tilt.min() > np.cos(np.deg2rad(10.0))
    assert (sim.width[:, -1] > 0.07).all()
    # Not there before the move: the first success after the grasp and carry.
    first = sim.success.argmax(axis=1)
    assert first.min() > 40
    # The rack stays (about) where the layout put it.
    drift = q[:, RACK] - np.asarray(sim.start.pipeline_state.qpos)[:, RACK]
    assert np.abs(drift).max() < 0.01


def test_bad_task_settings_error():
    bad = {
        "rack_region_x": dict(rack_region_x=(0.05, -0.05)),
        "rack_region_y": dict(rack_region_y=(0.1, 0.1)),
        "positive": dict(hanger_mass=0.0),
        "hook_radius": dict(hook_radius=0.03),  # a grip bar too thick for the gripper
        "solref": dict(hanger_solref=(0.002, 1.0)),
        "arm_slope": dict(arm_slope=float(np.deg2rad(20.0))),  # a rail would not slide
        "arm_half_width": dict(arm_half_width=0.01),  # the rail beyond the arms' ends
        "frame_half_width": dict(frame_half_width=0.2),  # reaching the other rail
        "frame_depth": dict(frame_depth=0.14),  # through the table
        "rail_height": dict(rail_height=0.3, frame_depth=0.1),
        "max_offset": dict(max_offset=0.06),  # off the rail's end
        "max_yaw": dict(max_yaw=1.5),
    }
    for match, kwargs in bad.items():
        with pytest.raises(ValueError, match=match):
            hanger.MoveHanger(**kwargs).validate()
    hanger.MoveHanger().validate()  # the defaults are valid
