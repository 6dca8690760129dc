"""Fixtures that stop the arm (``fixture_collisions``): the pairs each setting adds, and
the gripper driven down onto the grill's grate, the hoop's ring and the rack's rail at
the env controller's speeds, which stops on them with the setting on and passes
through with it off. (Driven at the joint servos' own speed, several times faster, the
closed pads tunnel through the 5-6 mm ring and rail within one soft-contact time
constant; the grate's box holds: ``docs/tabletop.md``.)

The drive runs in MuJoCo C on the env's own MJCF: the contype / conaffinity filter is
the one MJX applies (``mjx._src.collision_driver.geom_pairs`` mirrors it), and C steps
cost milliseconds where an MJX step compiles for minutes on XLA:CPU.
"""

from __future__ import annotations

import dataclasses

import jax
import mujoco
import numpy as np
import pytest
from tabletop_sim import colliding_pairs

from envs.tabletop import basketball, box, hanger, laptop, meat, robot, tasks
from envs.tabletop.env import build_mj_model

ARM = set(robot.COLLISION_GEOMS) | set(robot.WRIST_COLLISION_GEOMS)
GRIPPER = set(robot.COLLISION_GEOMS)
WRIST = set(robot.WRIST_COLLISION_GEOMS)
# task -> (fixture geoms the gripper meets, those the wrist also meets); the module docs'
# choice (docs/tabletop.md, "Fixtures and the arm").
FIXTURES = {
    basketball.BasketballInHoop.name: (
        set(basketball.RING_GEOMS) | {basketball.BOARD, basketball.POST},
        {basketball.BOARD, basketball.POST},
    ),
    meat.MeatOnGrill.name: ({meat.GRATE, meat.FIREBOX, meat.LID}, {meat.LID}),
    hanger.MoveHanger.name: (set(hanger.RAILS), set(hanger.RAILS)),
    box.CloseBox.name: ({box.LID, box.HULL}, {box.LID, box.HULL}),
    laptop.CloseLaptopLid.name: ({laptop.BASE, laptop.LID}, {laptop.BASE, laptop.LID}),
}


def _model(name: str, on: bool) -> mujoco.MjModel:
    return build_mj_model(dataclasses.replace(tasks.make_task(name), fixture_collisions=on))


@pytest.mark.parametrize("name", sorted(FIXTURES))
def test_fixture_pairs(name):
    gripper_parts, wrist_parts = FIXTURES[name]
    before, after = colliding_pairs(_model(name, False)), colliding_pairs(_model(name, True))
    # Off: no fixture-arm pair except those the gripper had before (box, laptop, chest),
    # and the wrist touches nothing.
    assert not any(WRIST & set(p) for p in before)
    # On: the old pairs and exactly one pair per (fixture part, arm geom it meets).
    added = after - before
    assert before <= after
    expect = {tuple(sorted((f, g))) for f in gripper_parts for g in GRIPPER}
    expect |= {tuple(sorted((f, g))) for f in wrist_parts for g in WRIST}
    assert added == expect - before
    assert all(ARM & set(p) for p in added)  # no object-fixture pair is new


def test_tasks_without_fixtures_unchanged():
    """The tasks whose fixtures are flat patches on the table (slide_block_to_target's and
    reach_and_drag's target), that have none (scoop_with_spatula), or whose experts would
    meet their fixture (open_drawer's wrist the chest's front, hockey's leading pad the
    goal's side wall; docs/tabletop.md): the setting has no field there and their wrist
    capsules touch nothing."""
    names = (
        "slide_block_to_target",
        "reach_and_drag",
        "scoop_with_spatula",
        "open_drawer",
        "hockey",
    )
    for name in names:
        task = tasks.make_task(name)
        assert "fixture_collisions" not in getattr(task, "__dataclass_fields__", {})
        assert not any(WRIST & set(p) for p in colliding_pairs(build_mj_model(task)))


# -- the gripper driven down onto a fixture --------------------------------------------


def _ik(m: mujoco.MjModel, target: np.ndarray, yaw: float) -> np.ndarray:
    """Arm joints [7] putting the TCP at ``target``, pointing down, the fingers' axis at
    ``yaw`` about world z: damped least squares on MuJoCo's site Jacobian (collisions
    ignored: kinematics only)."""
    d = mujoco.MjData(m)
    d.qpos[:] = 0.0
    d.qpos[:7] = robot.REST_Q
    site = m.site(robot.TCP_SITE).id
    c, s = np.cos(yaw), np.sin(yaw)
    # TCP frame (columns x, y, z): z down, y (the fingers' axis) at yaw, x = y cross z.
    want = np.array([[-s, c, 0.0], [c, s, 0.0], [0.0, 0.0, -1.0]]).T
    jp, jr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
    for _ in range(200):
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)  # the Jacobian reads the bodies' centres
        rot = d.site_xmat[site].reshape(3, 3)
        e = want @ rot.T
        err = np.concatenate(
            [
                target - d.site_xpos[site],
                0.5 * np.array([e[2, 1] - e[1, 2], e[0, 2] - e[2, 0], e[1, 0] - e[0, 1]]),
            ]
        )
        mujoco.mj_jacSite(m, d, jp, jr, site)
        jac = np.vstack([jp, jr])[:, :7]
        d.qpos[:7] += jac.T @ np.linalg.solve(jac @ jac.T + 1e-4 * np.eye(6), err)
    mujoco.mj_kinematics(m, d)
    assert np.linalg.norm(d.site_xpos[site] - target) < 1e-3
    return d.qpos[:7].copy()


SPEED = 0.1  # m/s, the fingertips' descent
# task -> (fixture geom to press on, its top above its centre): the grill's grate, the
# hoop's ring, the rack's rail.
DRIVES = {
    meat.MeatOnGrill.name: (meat.GRATE, 0.005),
    # the ring segment nearest the robot, away from the backboard
    basketball.BasketballInHoop.name: (
        basketball.RING_GEOMS[2],
        basketball.BasketballInHoop().tube_radius,
    ),
    hanger.MoveHanger.name: (hanger.RAILS[1], hanger.MoveHanger().rail_radius),  # the free one
}


def _drive_down(name: str, on: bool, depth: float = 0.03, seconds: float = 1.5) -> float:
    """Puts the closed fingertips 3 cm above the fixture geom's top (the fingers along a
    capsule's segment), commands the TCP ``depth`` below that top and holds for
    ``seconds``: the pads' lowest point below the geom's top at the end, metres."""
    task = dataclasses.replace(tasks.make_task(name), fixture_collisions=on)
    m = build_mj_model(task)
    d = mujoco.MjData(m)
    d.qpos[robot.NQ :] = np.asarray(task.layout_qpos(task.sample_layout(jax.random.PRNGKey(3))))
    mujoco.mj_kinematics(m, d)
    geom, half = DRIVES[name]
    g = m.geom(geom).id
    centre = d.geom_xpos[g].copy()
    axis = d.geom_xmat[g].reshape(3, 3)[:, 2]  # a capsule's segment
    capsule = m.geom_type[g] == mujoco.mjtGeom.mjGEOM_CAPSULE
    yaw = float(np.arctan2(axis[1], axis[0])) if capsule else 0.0
    tip = robot.FINGER_BASE + robot.FINGER_LENGTH - robot.TCP_OFFSET  # tips below the TCP
    above = _ik(m, centre + np.array([0.0, 0.0, half + 0.03 + tip]), yaw)
    below = _ik(m, centre + np.array([0.0, 0.0, half - depth + tip]), yaw)
    d.qpos[:7], d.qpos[7:9] = above, 0.0
    d.ctrl[7:9] = 0.0
    mujoco.mj_forward(m, d)
    # The joint targets move from above to below at about SPEED (the env's controller
    # moves the TCP at most 0.2 m/s), then stay.
    ramp = (0.03 + depth) / SPEED
    for k in range(int(seconds / m.opt.timestep)):
        d.ctrl[:7] = above + (below - above) * min(1.0, k * m.opt.timestep / ramp)
        mujoco.mj_step(m, d)
    return centre[2] + half - _fingertip_low(m, d)


def _fingertip_low(m: mujoco.MjModel, d: mujoco.MjData) -> float:
    """Lowest z of the two finger pads (boxes), metres."""
    low = np.inf
    signs = np.array(np.meshgrid(*[[-1.0, 1.0]] * 3)).reshape(3, -1).T
    for name in robot.COLLISION_GEOMS[1:]:
        g = m.geom(name).id
        corners = d.geom_xpos[g] + (signs * m.geom_size[g]) @ d.geom_xmat[g].reshape(3, 3).T
        low = min(low, float(corners[:, 2].min()))
    return low


@pytest.mark.parametrize("name", sorted(DRIVES))
def test_gripper_stops_on_fixture(name):
    # Commanded 3 cm below the top: on, the pads rest on it (a few mm of soft-contact
    # penetration); off, they pass through to the commanded depth.
    on = _drive_down(name, on=True)
    assert on < 0.006, on
    off = _drive_down(name, on=False)
    assert off > 0.025, off


# -- the bench's counts and flag ----------------------------------------------------------


def test_bench_contact_counts_follow_the_filter():
    """``eval.bench.contact_counts`` (MJX's own pair list) against the contype /
    conaffinity filter applied here by hand, in both settings; its contacts sum each
    pair's collision function's fixed count (1 capsule-capsule, 2 capsule-box, 4 box-box)."""
    from eval import bench

    name = hanger.MoveHanger.name
    for on in (False, True):
        m = _model(name, on)
        counts = bench.contact_counts(m)
        assert counts["geom_pairs"] == len(colliding_pairs(m))
    before, after = (bench.contact_counts(_model(name, on)) for on in (False, True))
    # Two rails (capsules) x the hand box and two pads (capsule-box, 2 contacts each) and
    # x the two wrist capsules (capsule-capsule, 1 each): 10 pairs, 16 contacts.
    assert after["geom_pairs"] - before["geom_pairs"] == 10
    assert after["contacts"] - before["contacts"] == 6 * 2 + 4 * 1


def test_bench_fixture_flag():
    from eval import bench

    assert bench.env_overrides("meat_on_grill", False) == {"fixture_collisions": False}
    assert bench.env_overrides("pusht") == {}
    with pytest.raises(ValueError, match="no-fixture-collisions"):
        bench.env_overrides("pusht", False)
