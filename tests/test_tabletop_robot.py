"""Tabletop robot: model vs published DH kinematics, limits, collision filter, Cartesian control.

References are numpy, written here from the published numbers (Franka Control
Interface documentation: modified DH table and joint limits), not imported from
``envs.tabletop.robot``. Two compiled functions serve all tests (module fixture):
``mjx.forward`` of a configuration and one control step (controller + 25
``mjx.step``), which also returns the joint targets.
"""

from __future__ import annotations

from types import SimpleNamespace

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from envs.tabletop import robot

# (a_{i-1}, d_i, alpha_{i-1}) of joints 1-7, then the flange (Franka documentation).
PUBLISHED_DH = [
    (0.0, 0.333, 0.0),
    (0.0, 0.0, -np.pi / 2),
    (0.0, 0.316, np.pi / 2),
    (0.0825, 0.0, np.pi / 2),
    (-0.0825, 0.384, -np.pi / 2),
    (0.0, 0.0, np.pi / 2),
    (0.088, 0.0, np.pi / 2),
]
PUBLISHED_FLANGE_D = 0.107
PUBLISHED_LOWER = np.array([-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973])
PUBLISHED_UPPER = np.array([2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973])
REST = np.array([0.0, -np.pi / 4, 0.0, -3 * np.pi / 4, 0.0, np.pi / 2, np.pi / 4])
N_SUB = 25  # physics steps of 2 ms per control step (20 Hz)


def _rot_x(t):
    c, s = np.cos(t), np.sin(t)
    return np.array([[1, 0, 0, 0], [0, c, -s, 0], [0, s, c, 0], [0, 0, 0, 1.0]])


def _rot_z(t):
    c, s = np.cos(t), np.sin(t)
    return np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]])


def _trans(x, y, z):
    t = np.eye(4)
    t[:3, 3] = (x, y, z)
    return t


def np_fk(q, tcp=False):
    """Craig's modified DH, one factor per elementary motion, float64."""
    t = np.eye(4)
    for (a, d, alpha), qi in zip(PUBLISHED_DH, q, strict=True):
        t = t @ _rot_x(alpha) @ _trans(a, 0, 0) @ _rot_z(qi) @ _trans(0, 0, d)
    t = t @ _trans(0, 0, PUBLISHED_FLANGE_D)
    if tcp:  # Franka hand: -45 deg about the flange z, TCP 0.1034 m out
        t = t @ _rot_z(-np.pi / 4) @ _trans(0, 0, 0.1034)
    return t


def rot_angle(r1, r2):
    """Angle of r1^T r2, from ||r1 - r2||_F = 2 sqrt(2) sin(theta / 2) (exact near 0)."""
    return 2 * np.arcsin(min(1.0, np.linalg.norm(r1 - r2) / (2 * np.sqrt(2))))


def rpy_of(r):
    """(roll, pitch, yaw) with r = Rz(yaw) Ry(pitch) Rx(roll)."""
    return np.array(
        [np.arctan2(r[2, 1], r[2, 2]), np.arcsin(-r[2, 0]), np.arctan2(r[1, 0], r[0, 0])]
    )


@pytest.fixture(scope="module")
def sim():
    mj_model = robot.build_mj_model()
    ids = robot.robot_ids(mj_model)
    mx = mjx.put_model(mj_model)
    cfg = robot.ControllerConfig()
    base = mj_model.body("panda_link0")
    assert np.allclose(base.quat, [1, 0, 0, 0])  # base axes = world axes

    @jax.jit
    def init(q9):
        d = mjx.make_data(mx)
        return mjx.forward(mx, d.replace(qpos=q9, ctrl=q9))

    @jax.jit
    def control_step(d, action):
        """Joint targets for ``action`` and the state one control step later."""
        ctrl = robot.ee_delta_to_joint_targets(mx, d, action, ids, cfg)
        d, _ = jax.lax.scan(
            lambda d, _: (mjx.step(mx, d), None), d.replace(ctrl=ctrl), None, length=N_SUB
        )
        return ctrl, d

    rest = init(jnp.asarray(np.r_[REST, 0.04, 0.04], jnp.float32))
    return SimpleNamespace(
        mj=mj_model,
        ids=ids,
        cfg=cfg,
        base=np.array(base.pos),
        init=init,
        step=control_step,
        rest=rest,
    )


def _at(sim, q):
    """The rest state with arm joints ``q`` [7] (the controller reads qpos only)."""
    return sim.rest.replace(qpos=sim.rest.qpos.at[:7].set(jnp.asarray(q, jnp.float32)))


def test_joints_limits_actuators(sim):
    m = sim.mj
    assert m.nmesh == 0 and m.nq == 9 and m.nu == 9
    arm = [m.joint(n) for n in robot.ARM_JOINTS]
    fingers = [m.joint(n) for n in robot.FINGER_JOINTS]
    assert all(int(j.type[0]) == mujoco.mjtJoint.mjJNT_HINGE for j in arm)
    assert all(int(j.type[0]) == mujoco.mjtJoint.mjJNT_SLIDE for j in fingers)
    assert all(bool(j.limited[0]) for j in arm + fingers)
    np.testing.assert_allclose([j.range for j in arm], np.c_[PUBLISHED_LOWER, PUBLISHED_UPPER])
    np.testing.assert_allclose([j.range for j in fingers], [[0.0, 0.04]] * 2)
    ctrlrange = m.actuator_ctrlrange[list(sim.ids.actuators)]
    np.testing.assert_allclose(ctrlrange[:7], np.c_[PUBLISHED_LOWER, PUBLISHED_UPPER])
    np.testing.assert_allclose(ctrlrange[7:], [[0.0, 0.04]] * 2)
    # Each actuator drives its own joint, in the documented order.
    joints = [m.joint(n).id for n in robot.ARM_JOINTS + robot.FINGER_JOINTS]
    np.testing.assert_array_equal(m.actuator_trnid[list(sim.ids.actuators), 0], joints)


def test_only_gripper_geoms_collide(sim):
    m = sim.mj
    robot_root = m.body("panda_link0").id
    robot_geoms = [g for g in range(m.ngeom) if m.body_rootid[m.geom_bodyid[g]] == robot_root]
    assert len(robot_geoms) > 10  # links, housings, hand, fingers
    colliding = {m.geom(g).name for g in robot_geoms if m.geom_contype[g] or m.geom_conaffinity[g]}
    assert colliding == set(robot.COLLISION_GEOMS) | set(robot.WRIST_COLLISION_GEOMS)
    # The wrist capsules are hidden and meet only a fixture's conaffinity (ARM_BIT): not
    # the table's, the gripper's or each other's.
    wrist = [m.geom(n).id for n in robot.WRIST_COLLISION_GEOMS]
    assert all(m.geom_group[w] == 3 and m.geom_conaffinity[w] == 0 for w in wrist)
    assert all(
        m.geom_contype[w] & m.geom_conaffinity[g] == 0 for w in wrist for g in range(m.ngeom)
    )
    # The gripper meets world geoms (contype 1) but not itself: contype 2 vs conaffinity 1.
    pads = [m.geom(n).id for n in robot.COLLISION_GEOMS]
    assert all((m.geom_contype[a] & m.geom_conaffinity[b]) == 0 for a in pads for b in pads)
    table = m.geom("table").id
    assert all(m.geom_conaffinity[p] & m.geom_contype[table] for p in pads)
    # Capsules and boxes only: no meshes, and no cylinders, which mjx.ray cannot see.
    primitives = {mujoco.mjtGeom.mjGEOM_CAPSULE, mujoco.mjtGeom.mjGEOM_BOX}
    assert {int(t) for t in m.geom_type[robot_geoms]} <= {int(t) for t in primitives}


def test_dh_reference_zero_pose_by_hand():
    # q = 0: the d's stack up 0.333 + 0.316 + 0.384 = 1.033 m; joint 7's alpha = pi/2
    # turns z down, so the flange is 0.107 below: 0.926 m. x: a4 + a5 + a7 = 0.088 m.
    # Axes: x stays x, z points down, hence y = z cross x = -y.
    t = np_fk(np.zeros(7))
    np.testing.assert_allclose(t[:3, 3], [0.088, 0.0, 0.926], atol=1e-12)
    np.testing.assert_allclose(t[:3, :3], np.diag([1.0, -1.0, -1.0]), atol=1e-12)
    # The TCP is 0.1034 m further down.
    np.testing.assert_allclose(np_fk(np.zeros(7), tcp=True)[:3, 3], [0.088, 0, 0.8226], atol=1e-12)


def test_model_and_fk_match_published_dh(sim):
    rng = np.random.default_rng(0)
    qs = np.concatenate(
        [
            np.zeros((1, 7)),
            REST[None],
            PUBLISHED_LOWER[None],
            PUBLISHED_UPPER[None],
            rng.uniform(PUBLISHED_LOWER, PUBLISHED_UPPER, (5, 7)),
        ]
    )
    sites = [sim.mj.site(robot.FLANGE_SITE).id, sim.ids.tcp_site]
    fk_dh = jax.jit(lambda q: jnp.stack([robot.panda_fk_dh(q), robot.panda_fk_dh(q, True)]))
    pos, mat, fk = [], [], []
    for q in qs:
        d = sim.init(jnp.asarray(np.r_[q, 0.02, 0.02], jnp.float32))  # mjx.forward
        pos.append(np.asarray(d.site_xpos[np.array(sites)]))
        mat.append(np.asarray(d.site_xmat[np.array(sites)]))
        fk.append(np.asarray(fk_dh(jnp.asarray(q, jnp.float32))))
    pos, mat, fk = np.array(pos), np.array(mat), np.array(fk)
    errs = []
    for i, q in enumerate(qs.astype(np.float32).astype(np.float64)):
        for k, tcp in enumerate((False, True)):
            ref = np_fk(q, tcp)
            errs.append(
                (
                    np.linalg.norm(pos[i, k] - sim.base - ref[:3, 3]),
                    rot_angle(mat[i, k], ref[:3, :3]),
                    np.linalg.norm(fk[i, k, :3, 3] - ref[:3, 3]),
                    rot_angle(fk[i, k, :3, :3], ref[:3, :3]),
                )
            )
    errs = np.array(errs)
    print("max |dp| model, rot model, |dp| fk, rot fk:", errs.max(axis=0))
    assert errs[:, [0, 2]].max() < 1e-5  # metres
    assert errs[:, [1, 3]].max() < 1e-5  # radians


def test_controller_steps_are_accurate_and_within_limits(sim):
    rng = np.random.default_rng(1)
    n = 6
    # Near the rest pose (well-conditioned): the one-step target should realise the delta.
    q_near = REST + rng.uniform(-0.3, 0.3, (n, 7))
    # Anywhere, a few joints exactly at a limit: the targets must stay inside.
    q_any = rng.uniform(PUBLISHED_LOWER, PUBLISHED_UPPER, (n, 7))
    at = rng.integers(0, 3, (n, 7))
    q_any = np.where(at == 1, PUBLISHED_LOWER, np.where(at == 2, PUBLISHED_UPPER, q_any))
    # And q = 0, a singular configuration (stretched arm), j4 beyond its upper limit.
    qs = np.concatenate([q_near, q_any, np.zeros((1, 7))])
    actions = rng.uniform(-1, 1, (2 * n + 1, 7))
    # Moderate deltas (4-9 mm, 1-1.5 deg per axis), where the one-step linearisation
    # error (second order in dq) stays well below the tolerance.
    actions[:n, :6] = np.sign(actions[:n, :6]) * rng.uniform(0.3, 0.5, (n, 6))
    t = np.array(
        [
            np.asarray(sim.step(_at(sim, q), jnp.asarray(a))[0])
            for q, a in zip(qs, actions, strict=True)
        ]
    )
    margin = sim.cfg.limit_margin
    assert np.all(np.isfinite(t))
    assert np.all(t[:, :7] >= PUBLISHED_LOWER + margin - 1e-6)
    assert np.all(t[:, :7] <= PUBLISHED_UPPER - margin + 1e-6)
    np.testing.assert_allclose(t[:, 7], 0.02 * (actions[:, 6] + 1), atol=1e-6)
    np.testing.assert_allclose(t[:, 8], t[:, 7])
    step = np.abs(t[:, :7] - np.clip(qs, PUBLISHED_LOWER + margin, PUBLISHED_UPPER - margin))
    assert step.max() <= sim.cfg.max_joint_step + 1e-5
    # Realised TCP motion of the near-rest targets vs the commanded delta (DLS falls
    # short by lambda^2 / (sigma^2 + lambda^2) per singular direction: a few percent).
    rel = []
    for i in range(n):
        now, then = np_fk(qs[i], True), np_fk(t[i, :7], True)
        dp = sim.cfg.pos_scale * actions[i, :3]
        got = rpy_of(then[:3, :3] @ now[:3, :3].T)  # world-frame rotation increment
        want = sim.cfg.rot_scale * actions[i, 3:6]
        rel.append(
            (
                np.linalg.norm(then[:3, 3] - now[:3, 3] - dp) / np.linalg.norm(dp),
                np.linalg.norm(got - want) / np.linalg.norm(want),
            )
        )
    print("one-step relative error (position, rotation):", np.max(rel, axis=0))
    assert np.max(rel) <= 0.05


def test_closed_loop_reaches_pose_holds_and_grips(sim):
    d = sim.rest

    def tcp(d):
        return np_fk(np.asarray(d.qpos[:7], np.float64), tcp=True)

    start = tcp(d)
    target_p = start[:3, 3] + np.array([0.05, -0.04, -0.06])  # 8.8 cm away
    target_r = _rot_z(0.35)[:3, :3] @ _rot_x(0.15)[:3, :3] @ start[:3, :3]  # about 22 deg
    for _ in range(14):  # reach, gripper open
        now = tcp(d)
        a = np.r_[
            (target_p - now[:3, 3]) / sim.cfg.pos_scale,
            rpy_of(target_r @ now[:3, :3].T) / sim.cfg.rot_scale,
            1.0,
        ]
        _, d = sim.step(d, jnp.asarray(np.clip(a, -1, 1), jnp.float32))
    reached = tcp(d)
    pos_err = np.linalg.norm(reached[:3, 3] - target_p)
    rot_err = np.degrees(rot_angle(reached[:3, :3], target_r))
    print(f"reach error {pos_err * 1e6:.1f} um, {rot_err:.4f} deg")
    assert pos_err < 0.005 and rot_err < 3.0
    np.testing.assert_allclose(np.asarray(d.qpos[7:]), 0.04, atol=1e-3)
    for _ in range(6):  # hold still, gripper closing
        _, d = sim.step(d, jnp.asarray([0, 0, 0, 0, 0, 0, -1.0]))
    held = tcp(d)
    drift = np.linalg.norm(held[:3, 3] - reached[:3, 3])
    print(f"hold drift {drift * 1e6:.1f} um, fingers {np.asarray(d.qpos[7:])}")
    assert np.linalg.norm(held[:3, 3] - reached[:3, 3]) < 0.001
    assert np.degrees(rot_angle(held[:3, :3], reached[:3, :3])) < 0.5
    np.testing.assert_allclose(np.asarray(d.qpos[7:]), 0.0, atol=1e-3)
    assert np.all(np.isfinite(np.asarray(d.qvel)))


def test_controller_trusts_poses_at_qpos_only_when_told(sim):
    """``poses_at_qpos=True`` on a state whose poses are at its qpos (``mjx.forward``)
    gives the targets of the default path, which recomputes them; on a state whose
    qpos was moved without updating its poses it does not (the flag is honoured)."""
    action = jnp.asarray([0.5, -0.3, 0.2, 0.1, -0.2, 0.3, 0.0], jnp.float32)

    @jax.jit
    def both(d):
        trust = robot.ee_delta_to_joint_targets(mx, d, action, sim.ids, sim.cfg, True)
        return robot.ee_delta_to_joint_targets(mx, d, action, sim.ids, sim.cfg), trust

    mx = mjx.put_model(sim.mj)
    fresh = sim.init(jnp.asarray(np.r_[REST + 0.2, 0.02, 0.02], jnp.float32))
    recomputed, trusted = both(fresh)
    np.testing.assert_allclose(np.asarray(trusted), np.asarray(recomputed), atol=1e-6)
    stale = _at(sim, REST + 0.2)  # qpos of ``fresh``, poses of the rest state
    recomputed_stale, trusted_stale = both(stale)
    np.testing.assert_allclose(np.asarray(recomputed_stale), np.asarray(recomputed), atol=1e-6)
    assert np.abs(np.asarray(trusted_stale) - np.asarray(recomputed)).max() > 1e-3


def test_check_solref_refuses_a_time_constant_below_two_steps():
    robot.check_solref("ball_solref", (2 * robot.TIMESTEP, 1.0))
    with pytest.raises(ValueError, match="ball_solref's time constant must be at least two"):
        robot.check_solref("ball_solref", (1.9 * robot.TIMESTEP, 1.0))
