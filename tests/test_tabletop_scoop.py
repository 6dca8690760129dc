"""Scoop with spatula: success, layouts, poses, geometry, collision pairs, the scripted
expert in MJX, registration.

One module fixture rolls the expert out for 8 episodes with one jitted vmapped step
and one jitted vmapped expert in a host loop (``tabletop_sim.expert_rollout``). Under
pytest-xdist the module stays on one worker (``conftest.py`` groups by module), so the
step compiles once.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from tabletop_sim import check_whole_layout, colliding_pairs, expert_rollout

from envs.tabletop import robot, scoop, tasks
from envs.tabletop.env import build_mj_model

# Over 1,000 episodes the expert's first successes came at steps 102-143, mean 116
# (docs/results.md); 130 steps leave room for most.
NUM_EPISODES = 8
STEPS = 130
CUBE = slice(robot.NQ, robot.NQ + 3)  # the cube centre in qpos
SPATULA = slice(robot.NQ + 7, robot.NQ + 10)  # the handle's centre in qpos


@pytest.fixture(scope="module")
def sim():
    return expert_rollout("scoop_with_spatula", scoop.make_expert, NUM_EPISODES, STEPS, seed=0)


def _q(cube, spatula, pitch=0.0):
    """The task's ``q`` [14]: cube centre (upright, yaw 0) and the spatula's handle centre
    at yaw 0, pitched nose down by ``pitch`` (a turn about its y axis)."""
    quat = [np.cos(pitch / 2), 0.0, np.sin(pitch / 2), 0.0]
    return jnp.asarray(list(cube) + [1.0, 0.0, 0.0, 0.0] + list(spatula) + quat, jnp.float32)


def test_success_false_at_reset_true_on_hand_set_state(sim):
    env, task = sim.env, sim.env.task
    assert env.instruction == "scoop up the cube and lift it with the spatula"
    assert float(sim.start.metrics["success"].max()) == 0.0
    assert float(sim.start.done.max()) == 0.0
    # The spatula lifted 8 cm, level: its blade's top centre is 0.117 m ahead of the
    # handle's centre and 6 mm below it, so a cube resting there has its centre at
    # 0.08 - 0.006 + 0.018 = 0.092 m, 0.074 m above its resting height on the table.
    lifted = (0.0, 0.0, 0.08)
    assert float(task.success(_q((0.117, 0.0, 0.092), lifted))) == 1.0
    # Over the bevel (0.065 of the blade's centre, inside its 0.045 + 0.025): still on it.
    assert float(task.success(_q((0.117 + 0.065, 0.0, 0.092), lifted))) == 1.0
    # Tilted back by 8 deg, the cube resting on the tilted blade: the blade's frame counts.
    a = np.deg2rad(-8.0)
    centre = np.array([0.117 * np.cos(a) + 0.012 * np.sin(a), 0.0, 0.08 - 0.117 * np.sin(a)])
    centre[2] += 0.012 * np.cos(a)
    assert float(task.success(_q(centre, lifted, pitch=a))) == 1.0
    for cube, spatula in (
        ((0.117, 0.0, 0.102), lifted),  # 1 cm above the blade: not resting on it
        ((0.117, 0.045, 0.092), lifted),  # beside the blade (half width 0.04)
        ((0.117 + 0.075, 0.0, 0.092), lifted),  # past the bevel's front edge
        ((0.117, 0.0, 0.022), (0.0, 0.0, 0.01)),  # on the blade, spatula on the table
    ):
        assert float(task.success(_q(cube, spatula))) == 0.0


def test_poses_by_hand():
    task = scoop.ScoopWithSpatula()
    layout = scoop.ScoopLayout(
        cube_pose=jnp.asarray([0.13, 0.02, 0.018, 0.4], jnp.float32),
        spatula_pose=jnp.asarray([-0.14, 0.01, 0.2], jnp.float32),
    )
    q = task.layout_qpos(layout)
    # Yaw quaternions (cos(yaw / 2), 0, 0, sin(yaw / 2)): cos 0.2 = 0.980067, sin 0.2 =
    # 0.198669, cos 0.1 = 0.995004, sin 0.1 = 0.099833. The handle lies on the table
    # (z = its half height 0.01).
    expected = [0.13, 0.02, 0.018, 0.980067, 0, 0, 0.198669]
    expected += [-0.14, 0.01, 0.01, 0.995004, 0, 0, 0.099833]
    np.testing.assert_allclose(np.asarray(q), expected, atol=1e-6)
    np.testing.assert_allclose(np.asarray(task.object_pose(q)), [0.13, 0.02, 0.018, 0.4], atol=1e-6)
    # The blade's centre 0.012 + 0.06 + 0.045 = 0.117 m along the spatula; its top
    # -0.01 + 2 x 0.002 = -0.006 m; a cube resting there 0.018 higher. At yaw 0.2:
    # x = -0.14 + 0.117 cos 0.2 = -0.025332, y = 0.01 + 0.117 sin 0.2 = 0.033244,
    # z = 0.01 - 0.006 + 0.018 = 0.022.
    np.testing.assert_allclose(
        np.asarray(task.target_pose(q)), [-0.025332, 0.033244, 0.022, 0.2], atol=1e-5
    )
    np.testing.assert_allclose(task.blade_tip(), [0.162, 0.0, -0.006], atol=1e-9)
    np.testing.assert_allclose(task.bevel_front(), [0.187, 0.0, -0.012], atol=1e-9)
    # The bevel drops 0.006 m (the blade's 4 mm and 2 mm below the table) over 0.025 m.
    assert task.bevel_slope() == pytest.approx(np.arctan2(0.006, 0.025))
    # Largest reach along x at 15 deg: 0.187 cos 15 deg + 0.04 sin 15 deg = 0.190981.
    assert task.spatula_extent_x() == pytest.approx(0.190981, abs=1e-6)


def test_spatula_and_cube_in_mujoco(sim):
    """The blade, bevel and lip sit where the task's geometry puts them, the bevel's top
    face running from the blade's top front edge down to ``bevel_front``; the cube's
    rounded bottom edges are flush with its bottom; no cylinders (``mjx.ray`` would not
    see them)."""
    env, task = sim.env, sim.env.task
    m = env.mj_model
    d = mujoco.MjData(m)
    d.qpos[: robot.NQ] = env.rest_qpos
    d.qpos[robot.NQ :] = [0.13, 0.0, 0.018, 1, 0, 0, 0, -0.14, 0.0, 0.01, 1, 0, 0, 0]
    mujoco.mj_kinematics(m, d)
    blade = m.geom(scoop.BLADE).id
    np.testing.assert_allclose(m.geom_size[blade], task.blade_half)
    np.testing.assert_allclose(d.geom_xpos[blade], [-0.14 + 0.117, 0.0, 0.002], atol=1e-6)
    bevel = m.geom(scoop.BEVEL).id
    rot, half = d.geom_xmat[bevel].reshape(3, 3), m.geom_size[bevel]
    top_front = d.geom_xpos[bevel] + rot @ np.array([half[0], 0.0, half[2]])
    # The bevel's front edge: 0.187 m ahead of the handle's centre, 2 mm below the table.
    np.testing.assert_allclose(top_front, [-0.14 + 0.187, 0.0, -0.002], atol=1e-6)
    # Its top face passes through the blade's top front edge (0.162 m ahead, 4 mm up).
    normal = rot[:, 2]
    tip = np.array([-0.14 + 0.162, 0.0, 0.004])
    assert (tip - top_front) @ normal == pytest.approx(0.0, abs=1e-7)
    lip = m.geom(scoop.LIP).id
    assert d.geom_xpos[lip][0] == pytest.approx(-0.14 + 0.072 + task.lip_half_thickness)
    for name in scoop.EDGE_GEOMS:
        g = m.geom(name).id
        assert m.geom_type[g] == mujoco.mjtGeom.mjGEOM_CAPSULE
        # Axis 3 mm up, radius 3 mm: the capsule's bottom is the cube's, on the table.
        assert d.geom_xpos[g][2] - m.geom_size[g, 0] == pytest.approx(0.0, abs=1e-7)
    assert mujoco.mjtGeom.mjGEOM_CYLINDER not in set(m.geom_type)


def _sunk_into_table(task: scoop.ScoopWithSpatula) -> float:
    """How far the cube's box sinks into the table, metres, after 0.5 s of MuJoCo
    physics from resting on one bottom edge, tipped by the bevel's 14 deg."""
    m = build_mj_model(task)
    d = mujoco.MjData(m)
    tilt, h = np.deg2rad(14.0), task.cube_half
    cube = [0.13, 0.0, h * (np.cos(tilt) + np.sin(tilt)), np.cos(tilt / 2), 0, np.sin(tilt / 2), 0]
    d.qpos[robot.NQ :] = cube + [-0.14, 0.0, 0.01, 1, 0, 0, 0]
    for _ in range(250):
        mujoco.mj_step(m, d)
    box, table = m.geom(scoop.CUBE).id, m.geom("table").id
    return max(-c.dist for c in d.contact[: d.ncon] if {c.geom1, c.geom2} == {box, table})


def test_the_cube_box_barely_sinks_into_the_table():
    """The cube's harder table contact (``cube_solref``, docs/tabletop.md) keeps its box within
    0.03 mm of the table top; MuJoCo's default softness lets it sink over 0.05 mm."""
    assert _sunk_into_table(scoop.ScoopWithSpatula()) < 3e-5
    soft = scoop.ScoopWithSpatula(cube_solref=(0.02, 1.0), cube_solimp=(0.9, 0.95, 0.001))
    assert _sunk_into_table(soft) > 5e-5


def test_colliding_pairs(sim):
    m = sim.env.mj_model

    pairs = colliding_pairs(m)

    def partners(name):
        return {p[0] if p[1] == name else p[1] for p in pairs if name in p}

    edges = set(scoop.EDGE_GEOMS)
    # The handle touches the table and the gripper; the blade the table and the cube's
    # edges; the bevel the edges; the lip the cube's box, which also touches the table
    # and the gripper (whose fingers push it); the neck nothing.
    gripper = set(robot.COLLISION_GEOMS)
    assert partners(scoop.HANDLE) == {"table"} | gripper
    assert partners(scoop.BLADE) == {"table"} | edges
    assert partners(scoop.BEVEL) == edges
    assert partners(scoop.LIP) == {scoop.CUBE}
    assert partners(scoop.CUBE) == {"table", scoop.LIP} | gripper
    assert partners(scoop.NECK) == set()
    for name in edges:
        assert partners(name) == {scoop.BLADE, scoop.BEVEL}
    # 4 handle pairs, 1 + 4 blade pairs, 4 bevel pairs, the lip's pair and the cube's 1
    # table + 3 gripper pairs on top of the scene's gripper x table: 21.
    assert len(pairs) == 4 + 5 + 4 + 1 + 4 + len(robot.COLLISION_GEOMS) == 21


def test_whole_layouts_turn_the_fixed_layout(sim):
    # RLBench's placement: cube and spatula at fixed offsets along the base's x (the
    # blade pointing at the cube), placed and turned as one; no episode starts solved.
    task = sim.env.task
    assert task.placement == "whole"
    lay = jax.vmap(task.sample_layout)(jax.random.split(jax.random.PRNGKey(3), 512))
    cube, spatula = np.asarray(lay.cube_pose), np.asarray(lay.spatula_pose)
    world = np.stack([spatula, cube[:, [0, 1, 3]]], axis=1)
    pieces = np.asarray([[task.spatula_offset, 0.0, 0.0], [task.cube_offset, 0.0, 0.0]])
    check_whole_layout(world, pieces, task.base_region_x, task.base_region_y, task.base_yaw)
    np.testing.assert_allclose(cube[:, 2], task.cube_half)  # on the table
    succ = jax.vmap(lambda lay: task.success(task.layout_qpos(lay)))(lay)
    assert float(succ.max()) == 0.0


def test_layouts_in_range_and_unsolved(sim):
    task = dataclasses.replace(sim.env.task, placement="independent")  # the earlier sampler
    lay = jax.vmap(task.sample_layout)(jax.random.split(jax.random.PRNGKey(3), 512))
    cube, spatula = np.asarray(lay.cube_pose), np.asarray(lay.spatula_pose)
    for values, (lo, hi) in (
        (cube[:, 0], task.cube_region_x),
        (cube[:, 1], task.cube_region_y),
        (cube[:, 3], (-task.max_cube_yaw, task.max_cube_yaw)),
        (spatula[:, 0], task.spatula_region_x),
        (spatula[:, 1], task.spatula_region_y),
        (spatula[:, 2], (-task.max_spatula_yaw, task.max_spatula_yaw)),
    ):
        assert values.min() >= lo - 1e-6 and values.max() <= hi + 1e-6
        assert np.ptp(values) > 0.8 * (hi - lo)  # actually random over the range
    np.testing.assert_allclose(cube[:, 2], task.cube_half)  # on the table
    # The bevel's front corners stay 1 cm short of the cube's back (at any yaws).
    front = task.bevel_front()[0]
    far = (
        spatula[:, 0]
        + front * np.cos(spatula[:, 2])
        + task.blade_half[1] * np.abs(np.sin(spatula[:, 2]))
    )
    assert (far < cube[:, 0] - task.cube_half * np.sqrt(2.0) - 0.01).all()
    succ = jax.vmap(lambda lay: task.success(task.layout_qpos(lay)))(lay)
    assert float(succ.max()) == 0.0


@pytest.mark.slow
def test_expert_pushes_the_cube_onto_the_spatula_then_lifts_it(sim):
    """The expert pushes the cube onto the blade of the spatula lying on the table, then
    grasps the handle and lifts the loaded spatula: in at least 7 of these 8 episodes
    (``docs/tabletop.md`` gives the rate over 100 under RLBench's start states, and
    ``docs/results.md`` the earlier ones over 32 and 1,000)."""
    task, q = sim.env.task, sim.qpos
    succeeded = sim.success.any(axis=1)
    assert succeeded.sum() >= NUM_EPISODES - 1, succeeded
    qs = jnp.asarray(q[..., robot.NQ :].reshape(-1, scoop.ScoopWithSpatula.nq))
    on = np.asarray(jax.vmap(task.on_blade)(qs)).reshape(q.shape[:2])
    on_handle = np.abs(sim.width - 2 * task.handle_half[0]) < 0.004
    episodes = np.flatnonzero(succeeded)
    first_on, first_held = on[episodes].argmax(axis=1), on_handle[episodes].argmax(axis=1)
    # The cube got onto the blade first, while the spatula lay on the table ...
    assert (first_on < first_held).all(), (first_on, first_held)
    spatula_z = q[:, :, SPATULA][..., 2]
    assert (spatula_z[episodes, first_on] < task.handle_half[2] + 0.002).all()
    # ... and the fingers stayed shut while they pushed (not yet on the handle).
    assert (sim.width[episodes, first_on] < 0.005).all()
    # Never thrown: with the scene's 4 solver iterations an earlier expert threw 243 of
    # 1,000 cubes more than 20 cm up (none with ``solver_iterations``).
    assert q[:, :, CUBE][..., 2].max() < 0.2, q[:, :, CUBE][..., 2].max(axis=1)


def test_scene_takes_the_task_solver_iterations(sim):
    """The scoop's scene runs the constraint solver for ``solver_iterations`` (the
    scene's default 4 threw the cube off the bevel); a task without the attribute keeps
    the scene's 4 iterations and 8 line-search iterations."""
    m = sim.env.mj_model
    assert sim.env.task.solver_iterations == 10
    assert (m.opt.iterations, m.opt.ls_iterations) == (10, 10)
    other = build_mj_model(tasks.make_task("slide_block_to_target"))
    assert (other.opt.iterations, other.opt.ls_iterations) == (4, 8)


@pytest.mark.parametrize("spatula_yaw_deg", [-15.0, -5.0, 0.0, 5.0, 15.0])
def test_grasp_turns_the_hand_the_roomy_way(spatula_yaw_deg):
    """Of the two hand yaws that close the pads along the spatula (a half turn apart)
    the expert takes the one in [0, 180) deg: with the scoop's further turn of up to
    45 deg it stays inside the wrist's -121 to 211 deg. (The other, e.g. -80 deg for a
    spatula at +10 deg, left the hand stuck at -121 deg short of its target.)"""
    task, cfg = scoop.ScoopWithSpatula(), scoop.ExpertConfig()
    phi = np.deg2rad(spatula_yaw_deg)
    q = _q((0.13, 0.0, 0.018), (-0.14, 0.0, 0.01))
    q = q.at[10:14].set(jnp.asarray([np.cos(phi / 2), 0.0, 0.0, np.sin(phi / 2)]))
    tcp = jnp.asarray([-0.14, 0.0, 0.2])  # high above the handle, the gripper open
    *_, yaw, held = scoop.scoop_waypoint(task, tcp, jnp.asarray(0.08), 0.0, q, cfg)
    assert not bool(held)
    assert float(yaw) == pytest.approx(np.pi / 2 + phi, abs=1e-6)
    lo = robot.REST_Q[6] - robot.JOINT_UPPER[6]  # the wrist's range of hand yaw
    hi = robot.REST_Q[6] - robot.JOINT_LOWER[6]
    assert lo < float(yaw) - np.pi / 4 and float(yaw) + np.pi / 4 < hi


def test_push_target_pursues_the_spatula_axis():
    """``push_target`` is ``g + max(a - lookahead, 0) d``: with the spatula at yaw 0
    (handle centre at x = -0.14) the goal is the blade's centre 0.117 m ahead, less the
    0.018 m inset: x = -0.041. A cube at x = 0.13, 0.06 m aside, is 0.171 m ahead of it,
    so the target lies on the axis 0.1 m nearer the goal than the cube: (0.03, 0).
    Within ``lookahead`` of the goal the target is the goal itself."""
    task, cfg = scoop.ScoopWithSpatula(), scoop.ExpertConfig()
    q = _q((0.13, 0.06, 0.018), (-0.14, 0.0, 0.01))
    np.testing.assert_allclose(np.asarray(scoop.push_target(task, q, cfg)), [0.03, 0.0], atol=1e-6)
    q = _q((0.0, 0.02, 0.018), (-0.14, 0.0, 0.01))
    np.testing.assert_allclose(
        np.asarray(scoop.push_target(task, q, cfg)), [-0.041, 0.0], atol=1e-6
    )
    # At yaw 90 deg the axis is world y: the goal (-0.14, 0.099).
    phi = np.pi / 2
    q = q.at[10:14].set(jnp.asarray([np.cos(phi / 2), 0.0, 0.0, np.sin(phi / 2)]))
    q = q.at[:2].set(jnp.asarray([-0.10, 0.30]))
    np.testing.assert_allclose(
        np.asarray(scoop.push_target(task, q, cfg)), [-0.14, 0.099 + 0.201 - 0.1], atol=1e-6
    )


def test_cube_on_blade_and_inside():
    """On the blade: over its rectangle (half 0.045 x 0.04) at the resting height; inside:
    the whole 0.036 m footprint on it (centre within 0.027 of the front, 0.022 aside)."""
    task, cfg = scoop.ScoopWithSpatula(), scoop.ExpertConfig()
    centre = -0.14 + 0.117
    for dx, dy, z, expected in (
        (0.0, 0.0, 0.022, (True, True)),
        (0.04, 0.0, 0.022, (True, False)),  # at the front edge
        (0.0, 0.03, 0.022, (True, False)),  # at a side edge
        (0.0, 0.0, 0.045, (False, False)),  # above it
        (0.06, 0.0, 0.018, (False, False)),  # on the table ahead of it
    ):
        q = _q((centre + dx, dy, z), (-0.14, 0.0, 0.01))
        on, inside = scoop.cube_on_blade(task, q, cfg)
        assert (bool(on), bool(inside)) == expected, (dx, dy, z)


def test_the_law_by_phase():
    """Pushing: fingers shut, the push law towards ``push_target``, the hand at the grasp
    yaw. Cube inside, TCP low beside it: rise, shut. Held and loaded: lift by
    ``lift_speed``, yaw kept. Held with the cube gone, spatula on the table: let go."""
    task, cfg = scoop.ScoopWithSpatula(), scoop.ExpertConfig()
    centre = -0.14 + 0.117
    spatula = (-0.14, 0.0, 0.01)
    # Pushing, the TCP low behind the cube (0.13, 0) on the line to the target (0.03, 0).
    q = _q((0.13, 0.0, 0.018), spatula)
    tcp = jnp.asarray([0.17, 0.0, 0.02])
    way, grip, yaw, held = scoop.scoop_waypoint(task, tcp, jnp.asarray(0.0), 1.5, q, cfg)
    assert not bool(held) and float(grip) == -1.0
    assert float(yaw) == pytest.approx(np.pi / 2, abs=1e-6)
    # The push law: along d = -x by push_speed from the pusher's offset (-0.04 behind).
    np.testing.assert_allclose(np.asarray(way), [0.13 + 0.04 - 0.008, 0.0, 0.02], atol=1e-6)
    # The cube inside the blade, the TCP low beside it: rise straight up, still shut.
    q = _q((centre, 0.0, 0.022), spatula)
    tcp = jnp.asarray([centre + 0.04, 0.0, 0.02])
    way, grip, _, held = scoop.scoop_waypoint(task, tcp, jnp.asarray(0.0), 1.5, q, cfg)
    assert not bool(held) and float(grip) == -1.0
    np.testing.assert_allclose(np.asarray(way), [centre + 0.04, 0.0, cfg.rise_height], atol=1e-6)
    # High above the handle, turned: the grasp phases (open, above the handle).
    tcp = jnp.asarray([-0.14, 0.0, 0.2])
    way, grip, _, held = scoop.scoop_waypoint(task, tcp, jnp.asarray(0.0), np.pi / 2, q, cfg)
    assert float(grip) == 1.0
    np.testing.assert_allclose(np.asarray(way)[:2], [-0.14, 0.0], atol=1e-6)
    # Held (TCP grasp_offset above the handle's centre, pads on its 2.4 cm), the cube on
    # the blade: up by lift_speed, the hand's yaw kept.
    tcp = jnp.asarray([-0.14, 0.0, 0.01 + cfg.grasp_offset])
    width = jnp.asarray(2 * task.handle_half[0])
    way, grip, yaw, held = scoop.scoop_waypoint(task, tcp, width, 1.6, q, cfg)
    assert bool(held) and float(grip) == -1.0 and float(yaw) == pytest.approx(1.6)
    np.testing.assert_allclose(np.asarray(way), np.asarray(tcp) + [0, 0, cfg.lift_speed], atol=1e-6)
    # Held, the cube slid off onto the table, the spatula down: let go.
    q = _q((centre + 0.1, 0.0, 0.018), spatula)
    _, grip, _, held = scoop.scoop_waypoint(task, tcp, width, 1.6, q, cfg)
    assert bool(held) and float(grip) == 1.0
    # ... still up in the air: lower it first, shut.
    q = _q((centre + 0.1, 0.0, 0.018), (-0.14, 0.0, 0.05))
    tcp = jnp.asarray([-0.14, 0.0, 0.05 + cfg.grasp_offset])
    way, grip, _, _ = scoop.scoop_waypoint(task, tcp, width, 1.6, q, cfg)
    assert float(grip) == -1.0
    np.testing.assert_allclose(np.asarray(way), np.asarray(tcp) - [0, 0, cfg.lift_speed], atol=1e-6)


def test_the_loaded_spatula_rises_straight_up_level():
    """Clear of the table the loaded spatula still rises straight up, by ``lift_speed``
    a step, to the cube ``lift_clearance`` above ``lift_height``. (An earlier law tilted
    the blade back there: that flung the cube off in most successes.)"""
    task, cfg = scoop.ScoopWithSpatula(), scoop.ExpertConfig()
    for rise in (0.04, 0.08):
        # Handle centre ``rise`` above its resting height, the cube resting on the blade.
        q = _q((-0.14 + 0.117, 0.0, 0.022 + rise), (-0.14, 0.0, 0.01 + rise))
        tcp = jnp.asarray([-0.14, 0.0, 0.01 + rise + cfg.grasp_offset])
        way = scoop._lift_waypoint(task, tcp, q, cfg)
        # 0.04 up (cube centre 0.062) it rises by lift_speed; 0.08 up the cube (0.102) is
        # past 0.018 + 0.05 + 0.02 = 0.088, and the law lowers it back to that height.
        target = min(cfg.lift_speed, 0.088 - (0.022 + rise))
        np.testing.assert_allclose(np.asarray(way), np.asarray(tcp) + [0.0, 0.0, target], atol=1e-6)


def test_bad_task_settings_error():
    bad = {
        "cube_region_x": dict(cube_region_x=(0.15, 0.1)),
        "spatula_region_y": dict(spatula_region_y=(0.02, 0.02)),
        "cube_half": dict(cube_half=0.05),
        "handle_half": dict(handle_half=(0.045, 0.03, 0.01)),  # wider than the open gripper
        "blade_half": dict(blade_half=(0.03, 0.04, 0.002)),  # shorter than the cube
        "bevel_length": dict(bevel_length=0.1),
        "positive": dict(cube_mass=0.0),
        "solref": dict(handle_solref=(0.002, 1.0)),
        "cube_solref": dict(cube_solref=(0.003, 1.0)),
        "max_cube_yaw": dict(max_cube_yaw=1.0),
        "spatula_region_x": dict(spatula_region_x=(-0.1, -0.05)),  # the bevel on the cube
        "solver_iterations": dict(solver_iterations=0),
    }
    for match, kwargs in bad.items():
        with pytest.raises(ValueError, match=match):
            scoop.ScoopWithSpatula(**kwargs).validate()
    scoop.ScoopWithSpatula().validate()  # the defaults are valid
