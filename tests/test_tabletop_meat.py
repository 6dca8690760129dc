"""Meat on grill: success, layouts, geometry, collision pairs, the scripted expert in MJX
(grasp, hold, carry, place), registration.

One module fixture rolls the expert out for 6 episodes with one jitted vmapped step
and one jitted vmapped expert in a host loop (as ``test_tabletop_basketball.py``
does) and keeps every step's ``qpos`` and finger opening, which the grasp and
placement tests read. Under pytest-xdist the module stays on one worker
(``conftest.py`` groups by module), so the step compiles once.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from tabletop_sim import check_whole_layout, colliding_pairs, expert_rollout, fixtures_off

from envs.tabletop import expert as tabletop_expert
from envs.tabletop import meat, robot

NUM_EPISODES = 6
STEPS = 150  # the env's default episode; the expert needs about 85-115 steps
GRILL = slice(robot.NQ + 14, robot.NQ + 17)  # the grill's x, y, yaw in qpos
VARIATION = robot.NQ + 17  # the variation index in qpos


def meat_qpos(qpos: np.ndarray) -> np.ndarray:
    """The episode's meat's free-joint coordinates [..., 7] of qpos [..., nq]: chicken at
    qpos[NQ:NQ+7], steak at qpos[NQ+7:NQ+14], chosen by the variation index."""
    k = np.round(qpos[..., VARIATION]).astype(int)[..., None]
    return np.where(
        k == 0, qpos[..., robot.NQ : robot.NQ + 7], qpos[..., robot.NQ + 7 : robot.NQ + 14]
    )


@pytest.fixture(scope="module")
def sim():
    return expert_rollout("meat_on_grill", meat.make_expert, NUM_EPISODES, STEPS, seed=7)


def test_success_false_at_reset_true_on_hand_set_state(sim):
    env, task = sim.env, sim.env.task
    assert env.instruction == "put the chicken on the grill"  # variation 0's first words
    assert float(sim.start.metrics["success"].max()) == 0.0
    assert float(sim.start.done.max()) == 0.0
    var = env.default_variation(jax.random.PRNGKey(0))
    grill_yaw = 0.4
    grill = jnp.asarray([0.18, 0.05, grill_yaw])
    lying = task.grate_height + task.meat_half[2]  # 0.1 + 0.012
    state_at = jax.jit(env.state_at)  # one compile for the states, not op by op

    def state(local_x, z, k=1):
        # Variation k's meat local_x along the grill's x axis from the grate centre,
        # turned 1 rad; the other meat on the table.
        xy = np.array([0.18, 0.05]) + local_x * np.array([np.cos(grill_yaw), np.sin(grill_yaw)])
        poses = [[-0.05, -0.1, task.meat_half[2], 0.0], [-0.05, 0.06, task.meat_half[2], 0.0]]
        poses[k] = [*xy, z, 1.0]
        layout = meat.MeatLayout(jnp.asarray(poses, jnp.float32), grill, jnp.float32(k))
        return state_at(layout, var)

    on = state(0.0, lying)
    assert float(on.metrics["success"]) == 1.0 and float(on.reward) == 1.0
    assert float(on.done) == 1.0
    assert float(state(0.0, lying, k=0).metrics["success"]) == 1.0  # the chicken's episode
    # The other meat on the grate is no success: the steak there in the chicken's episode.
    wrong = meat.MeatLayout(
        jnp.asarray([[-0.05, -0.1, task.meat_half[2], 0.0], [0.18, 0.05, lying, 1.0]]),
        grill,
        jnp.float32(0),
    )
    assert float(state_at(wrong, var).metrics["success"]) == 0.0
    # Near the grate's edge (0.06 m out along the grill's x) but over it: still on.
    assert float(state(0.055, lying).metrics["success"]) == 1.0
    # Near misses: centre 5 mm past the edge, held at the expert's place height (1.5 cm
    # up), on the table beside the grill, sunk into the grate (below the band).
    for local_x, z in (
        (0.065, lying),
        (0.0, lying + 0.015),
        (0.2, task.meat_half[2]),
        (0.0, lying - 0.008),
    ):
        s = state(local_x, z)
        assert float(s.metrics["success"]) == 0.0 and float(s.reward) == 0.0, (local_x, z)


def test_poses_by_hand():
    task = meat.MeatOnGrill()
    # Meat yaw 0.5: quaternion (cos 0.25, 0, 0, sin 0.25).
    quat = [np.cos(0.25), 0.0, 0.0, np.sin(0.25)]
    other = [-0.05, 0.14, 0.012, 1.0, 0.0, 0.0, 0.0]  # the chicken, yaw 0
    q = jnp.asarray([*other, 0.01, -0.02, 0.012, *quat, 0.18, 0.04, 0.3, 1.0], jnp.float32)
    np.testing.assert_allclose(
        np.asarray(task.object_pose(q)), [0.01, -0.02, 0.012, 0.5], atol=1e-6
    )
    np.testing.assert_allclose(  # the chicken's episode follows the chicken
        np.asarray(task.object_pose(q.at[17].set(0.0))), [-0.05, 0.14, 0.012, 0.0], atol=1e-6
    )
    # Lying flat at the grate's centre: 0.1 m grate top + 0.012 m half thickness.
    np.testing.assert_allclose(np.asarray(task.target_pose(q)), [0.18, 0.04, 0.112, 0.3], atol=1e-6)
    np.testing.assert_allclose(np.asarray(task.grate_centre(q)), [0.18, 0.04, 0.1], atol=1e-7)
    np.testing.assert_allclose(np.asarray(task.layout_qpos(meat.MeatLayout(
        jnp.asarray([[-0.05, 0.14, 0.012, 0.0], [0.01, -0.02, 0.012, 0.5]]),
        jnp.asarray([0.18, 0.04, 0.3]), jnp.float32(1),
    ))), np.asarray(q), atol=1e-6)  # fmt: skip
    # Footprint: the larger meat's (the chicken's) half diagonal hypot(0.045, 0.025) =
    # 0.051478; the firebox's half extents (0.07, 0.1) reach 0.07 cos 30 deg + 0.1 sin 30
    # deg = 0.110622 along x, so the regions' 0.17 m gap leaves 7.9 mm to spare.
    assert task.meat_radius() == pytest.approx(0.051478, abs=1e-6)
    assert task.footprint_reach() == pytest.approx(0.110622, abs=1e-6)


def test_grill_geometry_in_mujoco(sim):
    """The grate's top is the bars' top at ``grate_height``, centred on the grill's q;
    the firebox lies under the bars and the open lid behind the grate (grill +x)."""
    env = sim.env
    m = env.mj_model
    d = mujoco.MjData(m)
    d.qpos[: robot.NQ] = env.rest_qpos
    yaw = 0.4
    chicken, steak = [0, -0.1, 0.012, 1, 0, 0, 0], [0, 0.1, 0.012, 1, 0, 0, 0]
    d.qpos[robot.NQ :] = chicken + steak + [0.17, -0.06, yaw, 1]  # grill; variation 1
    mujoco.mj_kinematics(m, d)
    centre = np.array([0.17, -0.06])
    along, across = np.array([np.cos(yaw), np.sin(yaw)]), np.array([-np.sin(yaw), np.cos(yaw)])
    grate = m.geom(meat.GRATE).id
    np.testing.assert_allclose(d.geom_xpos[grate], [*centre, 0.1 - 0.005], atol=1e-6)
    np.testing.assert_allclose(m.geom_size[grate], [0.06, 0.09, 0.005], atol=1e-7)
    assert m.geom_group[grate] == 3  # hidden from the cameras (groups 0-2)
    # Bars across the grill's y at x = -0.048, -0.024, 0, 0.024, 0.048, tops at 0.1 m.
    for i, name in enumerate(meat.BAR_GEOMS):
        g = m.geom(name).id
        assert m.geom_type[g] == mujoco.mjtGeom.mjGEOM_CAPSULE
        offset = d.geom_xpos[g][:2] - centre
        assert offset @ along == pytest.approx(-0.048 + 0.024 * i, abs=1e-6)
        assert offset @ across == pytest.approx(0.0, abs=1e-6)
        assert d.geom_xpos[g][2] + m.geom_size[g, 0] == pytest.approx(0.1, abs=1e-6)
        axis = d.geom_xmat[g].reshape(3, 3)[:, 2]
        assert abs(axis[:2] @ across) == pytest.approx(1.0, abs=1e-6)
    fire = m.geom(meat.FIREBOX).id  # top at 0.1 - 2 x 0.004 = 0.092, under the bars
    assert d.geom_xpos[fire][2] + m.geom_size[fire, 2] == pytest.approx(0.092, abs=1e-6)
    # Lid centre: (0.07 + 0.06 sin 0.3, 0, 0.092 + 0.06 cos 0.3) = (0.087731, 0, 0.149320).
    lid = d.geom_xpos[m.geom(meat.LID).id]
    assert (lid[:2] - centre) @ along == pytest.approx(0.087731, abs=1e-6)
    assert lid[2] == pytest.approx(0.149320, abs=1e-6)
    # No cylinders anywhere: mjx.ray would not see them.
    assert mujoco.mjtGeom.mjGEOM_CYLINDER not in set(m.geom_type)


def test_colliding_pairs(sim):
    m = fixtures_off(sim.env)

    pairs = colliding_pairs(m)
    for name, other in ((meat.CHICKEN, meat.STEAK), (meat.STEAK, meat.CHICKEN)):
        with_meat = {p[0] if p[1] == name else p[1] for p in pairs if name in p}
        assert with_meat == {"table", meat.GRATE, other} | set(robot.COLLISION_GEOMS)
    # The grate touches the meats only; the meats' 2 x 5 + 1 pairs are all the task adds
    # to the scene's gripper x table pairs.
    grate = {p for p in pairs if meat.GRATE in p}
    assert grate == {tuple(sorted((meat.GRATE, n))) for n in meat.MEATS}
    assert len(pairs) == 11 + len(robot.COLLISION_GEOMS)
    for name in meat.GRILL_GEOMS:
        g = m.geom(name).id
        assert m.geom_contype[g] == 0 and m.geom_conaffinity[g] == 0


def test_whole_layouts_turn_the_fixed_layout(sim):
    # RLBench's placement: the meats side by side and the grill at fixed offsets along
    # the base's x, placed and turned as one; no episode starts solved.
    task = sim.env.task
    assert task.placement == "whole" and task.base_yaw == (-np.pi, np.pi)
    lay = jax.vmap(task.sample_layout)(jax.random.split(jax.random.PRNGKey(3), 512))
    pose, grill = np.asarray(lay.meat_pose), np.asarray(lay.grill_pose)
    world = np.concatenate([grill[:, None], pose[:, :, [0, 1, 3]]], axis=1)
    half = task.meat_spacing / 2
    pieces = np.asarray(
        [
            [task.grill_offset, 0.0, 0.0],
            [task.meat_offset, -half, 0.0],
            [task.meat_offset, half, 0.0],
        ]
    )
    check_whole_layout(world, pieces, task.base_region_x, task.base_region_y, task.base_yaw)
    np.testing.assert_allclose(pose[:, :, 2], task.meat_half[2])  # lying flat on the table
    counts = np.bincount(np.asarray(lay.variation).astype(int), minlength=2)
    assert counts.min() > 200  # chicken or steak ~ U: each about half of 512
    succ = jax.vmap(lambda lay: task.success(task.layout_qpos(lay)))(lay)
    assert float(succ.max()) == 0.0


def test_layouts_in_range_and_unsolved(sim):
    task = dataclasses.replace(sim.env.task, placement="independent")  # the earlier sampler
    lay = jax.vmap(task.sample_layout)(jax.random.split(jax.random.PRNGKey(3), 512))
    pose, grill = np.asarray(lay.meat_pose), np.asarray(lay.grill_pose)
    # Chicken and steak side by side, meat_spacing apart along y.
    np.testing.assert_allclose(pose[:, 1, 1] - pose[:, 0, 1], task.meat_spacing, atol=1e-6)
    np.testing.assert_allclose(pose[:, 1, 0], pose[:, 0, 0], atol=1e-7)
    counts = np.bincount(np.asarray(lay.variation).astype(int), minlength=2)
    assert counts.min() > 200  # chicken or steak ~ U: each about half of 512
    pose = pose.reshape(-1, 4)
    grill = np.repeat(grill, 2, axis=0)
    for values, (lo, hi) in (
        (pose[:, 0], task.meat_region_x),
        (pose[:, 1], task.meat_region_y),
        (pose[:, 3], (-task.max_meat_yaw, task.max_meat_yaw)),
        (grill[:, 0], task.grill_region_x),
        (grill[:, 1], task.grill_region_y),
        (grill[:, 2], (-task.max_yaw, task.max_yaw)),
    ):
        assert values.min() >= lo and values.max() <= hi
        assert np.ptp(values) > 0.8 * (hi - lo)  # actually random over the range
    np.testing.assert_allclose(pose[:, 2], task.meat_half[2])  # lying flat on the table
    # The meat's footprint starts clear of the firebox's: its centre is more than its
    # half diagonal outside the firebox rectangle (grill frame).
    rel = pose[:, :2] - grill[:, :2]
    c, s = np.cos(grill[:, 2]), np.sin(grill[:, 2])
    local = np.stack([c * rel[:, 0] + s * rel[:, 1], -s * rel[:, 0] + c * rel[:, 1]], -1)
    outside = np.abs(local) - np.asarray(task.firebox_half())
    assert (outside.max(axis=1) > task.meat_radius()).all()
    succ = jax.vmap(lambda lay: task.success(task.layout_qpos(lay)))(lay)
    assert float(succ.max()) == 0.0


@pytest.mark.slow
def test_expert_grasps_lifts_and_holds_the_meat(sim):
    """The meat goes up with the closed gripper, over the grate's height by the carry
    clearance, and slips under 3 mm in the pads while carried."""
    task, cfg = sim.env.task, meat.ExpertConfig()
    q = meat_qpos(sim.qpos)[..., :3]
    assert set(sim.qpos[:, 0, VARIATION]) == {0.0, 1.0}  # the seed asks for both meats
    assert (q[..., 2].max(axis=1) > task.grate_height + cfg.carry_clearance).all()
    below = q[..., 2] - sim.tcp[..., 2]  # meat centre below the TCP
    holding = jax.vmap(lambda t, o, w: tabletop_expert.holding(t, o, w, task.meat_half[1], cfg))
    for e in range(NUM_EPISODES):
        held = np.asarray(holding(sim.tcp[e], q[e], sim.width[e]))
        assert held.sum() >= 20, held.sum()  # a second or more in the hand
        assert np.ptp(below[e][held]) < 0.003


@pytest.mark.slow
def test_expert_puts_the_meat_on_the_grill(sim):
    task = sim.env.task
    assert sim.success.max(axis=1).mean() >= 5 / NUM_EPISODES
    q = sim.qpos[:, -1]
    final = np.asarray(jax.vmap(task.success)(jnp.asarray(q[:, robot.NQ :])))
    assert final.mean() >= 5 / NUM_EPISODES  # and it stays there
    # There it lies flat near the target pose (the grate centre) and the gripper is open.
    target = np.asarray(sim.final.info["target_pose"])[:, :3]
    ok = final > 0
    meat_q = meat_qpos(q[ok])
    np.testing.assert_allclose(meat_q[:, 2], target[ok, 2], atol=0.002)
    assert np.linalg.norm(meat_q[:, :2] - target[ok, :2], axis=1).max() < 0.02
    tilt = 1.0 - 2.0 * (meat_q[:, 4] ** 2 + meat_q[:, 5] ** 2)
    assert tilt.min() > np.cos(np.deg2rad(5.0))  # the meat's z axis within 5 deg of up
    assert (sim.width[ok, -1] > 0.07).all()
    # The grill stays (about) where the layout put it.
    drift = q[:, GRILL] - np.asarray(sim.start.pipeline_state.qpos)[:, GRILL]
    assert np.abs(drift).max() < 0.01


def test_bad_task_settings_error():
    bad = {
        "meat_region_x": dict(meat_region_x=(0.05, -0.05)),
        "grill_region_y": dict(grill_region_y=(0.1, 0.1)),
        "meat_half": dict(meat_half=(0.04, 0.045, 0.012)),  # wider than the open gripper
        "positive": dict(meat_mass=0.0),
        "solref": dict(meat_solref=(0.002, 1.0)),
        "grate_half": dict(grate_half=(0.04, 0.09)),  # a turned steak would overhang
        "grate_height": dict(grate_height=0.3),
        "max_yaw": dict(max_yaw=1.5),
        "max_meat_yaw": dict(max_meat_yaw=2.0),
        "gap": dict(grill_region_x=(0.12, 0.2)),  # a steak could start under the grill
        "variation": dict(variation=2),  # chicken 0, steak 1
        "chicken_length": dict(chicken_length=0.03),  # shorter than the steak
        "meat_spacing": dict(meat_spacing=0.08),  # open fingers on one would hit the other
    }
    for match, kwargs in bad.items():
        with pytest.raises(ValueError, match=match):
            meat.MeatOnGrill(**kwargs).validate()
    meat.MeatOnGrill().validate()  # the defaults are valid
