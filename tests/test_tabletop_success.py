"""RLBench's success conditions on the tabletop tasks: the grasp predicates, the grasp
conditions of hockey, scoop with spatula, meat on grill and move hanger, and the lid
travel of close box and close laptop lid.

Held states are made by hand: the arm is put by inverse kinematics (MuJoCo C, numpy)
with its pads closed across an object's geom, the contacts are MuJoCo C's
(``mj_forward``) and ``mjx.put_data`` hands the state to the jitted predicates, so no
MJX physics step is compiled here. The expert rollouts under the new conditions are
behind ``slow``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from envs.tabletop import box, drawer, grasp, hanger, hockey, laptop, meat, robot, scoop
from envs.tabletop.env import Tabletop, TabletopConfig

SQUEEZE = 0.0005  # m each pad presses into a held object (soft contacts do, ~0.4 mm)


def _rotvec(mat: np.ndarray) -> np.ndarray:
    """Rotation vector [3] of a rotation matrix [3, 3] (MuJoCo's quaternion helpers)."""
    quat, vel = np.zeros(4), np.zeros(3)
    mujoco.mju_mat2Quat(quat, mat.reshape(-1))
    mujoco.mju_quat2Vel(vel, quat, 1.0)
    return vel


def grip(env: Tabletop, qpos: np.ndarray, geom: str, axis: int, half: float, **kw) -> mujoco.MjData:
    """A MuJoCo C state of ``qpos`` with the arm moved (damped least squares on the hand's
    Jacobian) so that the pads' midpoint sits at ``geom``'s centre, the hand pointing down
    with the pads closing along its body's local ``axis`` (horizontal), each finger at
    ``half - squeeze`` (pressed ``squeeze`` into an object ``2 half`` across), gripper
    commanded ``closed``; contacts by ``mj_forward``.

    Keywords: ``squeeze`` (default ``SQUEEZE``), ``closed`` (True), ``offset`` (a world
    shift [3] of the pads' target from the geom's centre).
    """
    m = env.mj_model
    d = mujoco.MjData(m)
    d.qpos[:] = qpos
    mujoco.mj_kinematics(m, d)
    g = m.geom(geom).id
    centre = d.geom_xpos[g] + np.asarray(kw.get("offset", np.zeros(3)))
    across = d.xmat[m.geom_bodyid[g]].reshape(3, 3)[:, axis]
    assert abs(across[2]) < 1e-6, "the pads close horizontally"
    # Hand frame: z down, y along the pads' axis (the fingers slide along +-y), x = y x z.
    y_axis, z_axis = across / np.linalg.norm(across), np.array([0.0, 0.0, -1.0])
    target = np.column_stack([np.cross(y_axis, z_axis), y_axis, z_axis])
    d.qpos[7:9] = half - kw.get("squeeze", SQUEEZE)
    pads = [m.geom(p).id for p in grasp.PADS]
    hand = m.body("panda_hand").id
    jp, jr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
    for _ in range(400):
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        mid = d.geom_xpos[pads].mean(0)
        err = np.concatenate([centre - mid, _rotvec(target @ d.xmat[hand].reshape(3, 3).T)])
        if np.abs(err).max() < 1e-6:
            break
        mujoco.mj_jac(m, d, jp, jr, mid, hand)
        jac = np.vstack([jp, jr])[:, :7]
        d.qpos[:7] += jac.T @ np.linalg.solve(jac @ jac.T + 1e-6 * np.eye(6), err)
    assert np.abs(err).max() < 1e-5, f"IK did not converge: {err}"
    d.ctrl[:] = d.qpos[: robot.NQ]  # hold the arm where it is
    d.ctrl[-2:] = 0.0 if kw.get("closed", True) else robot.FINGER_MAX
    mujoco.mj_forward(m, d)
    return d


def env_of(task: str) -> Tabletop:
    return Tabletop(TabletopConfig(task=task, render=False))


@pytest.fixture(scope="module")
def meat_env():
    return env_of("meat_on_grill")


def _success_fn(env: Tabletop):
    return jax.jit(lambda d: env.success(d))


def _qpos(env: Tabletop, layout) -> np.ndarray:
    return np.concatenate([env.rest_qpos, np.asarray(env.task.layout_qpos(layout))])


# -- the predicates ----------------------------------------------------------------------


def _meat_on_grill(env: Tabletop) -> np.ndarray:
    """qpos of the steak variation with the steak lying flat at the grate's centre,
    turned with the grill, and the chicken on the table."""
    task = env.task
    lying = task.grate_height + task.meat_half[2]
    poses = [[-0.05, -0.1, task.meat_half[2], 0.0], [0.1, 0.05, lying, 0.4]]  # chicken, steak
    layout = meat.MeatLayout(
        jnp.asarray(poses, jnp.float32), jnp.asarray([0.1, 0.05, 0.4]), jnp.float32(1)
    )
    return _qpos(env, layout)


def test_grasped_needs_both_pads_on_the_object_and_the_gripper_closed(meat_env):
    env = meat_env
    ids = env.release_ids
    half = env.task.meat_half[1]  # the expert closes the pads across the steak's width
    qpos = _meat_on_grill(env)
    fn = jax.jit(lambda d: (grasp.pad_contacts(d, ids), grasp.grasped(d, ids)))

    def check(d, pads, held):
        touch, g = fn(mjx.put_data(env.mj_model, d))
        np.testing.assert_array_equal(np.asarray(touch), pads)
        assert bool(g) == held
        assert bool(grasp.nothing_grasped(mjx.put_data(env.mj_model, d), ids)) == (not held)

    check(grip(env, qpos, meat.STEAK, 1, half), [True, True], True)
    # Open fingers beside the steak (1 cm clear of each face): no pad touches it.
    check(grip(env, qpos, meat.STEAK, 1, half, squeeze=-0.01, closed=False), [False, False], False)
    # Pads closed on it but the gripper commanded open (RLBench releases on that command).
    check(grip(env, qpos, meat.STEAK, 1, half, closed=False), [True, True], False)
    # Shifted 3 mm along the pads' axis with the fingers 2 mm clear: one pad touches.
    m = env.mj_model
    d = mujoco.MjData(m)
    d.qpos[:] = qpos
    mujoco.mj_kinematics(m, d)
    across = d.xmat[m.body(meat.STEAK).id].reshape(3, 3)[:, 1]
    one = grip(env, qpos, meat.STEAK, 1, half, squeeze=-0.002, offset=0.003 * across)
    touch = np.asarray(fn(mjx.put_data(m, one))[0])
    assert touch.sum() == 1 and not bool(fn(mjx.put_data(m, one))[1])


def test_reset_state_holds_nothing(meat_env):
    # A reset state has no contacts yet (kinematics only): every slot inactive.
    state = meat_env.reset(jax.random.PRNGKey(0))
    assert float(state.pipeline_state._impl.contact.dist.min()) > grasp.TOUCH_TOL
    assert bool(grasp.nothing_grasped(state.pipeline_state, meat_env.release_ids))


def test_grasp_ids_refuse_an_unknown_body(meat_env):
    with pytest.raises(ValueError, match="'no_such_body'"):
        grasp.grasp_ids(meat_env.mj_model, ("no_such_body",))


# -- the tasks' grasp conditions ------------------------------------------------------------


def test_meat_placed_but_held_is_not_success(meat_env):
    env = meat_env
    success = _success_fn(env)
    qpos = _meat_on_grill(env)
    assert float(env.task.success(jnp.asarray(qpos[robot.NQ :]))) == 1.0  # placed
    held = grip(env, qpos, meat.STEAK, 1, env.task.meat_half[1])
    assert float(success(mjx.put_data(env.mj_model, held))) == 0.0
    # Let go: the fingers opened 1 cm clear of the steak, gripper commanded open.
    free = grip(env, qpos, meat.STEAK, 1, env.task.meat_half[1], squeeze=-0.01, closed=False)
    assert float(success(mjx.put_data(env.mj_model, free))) == 1.0


def test_hanger_placed_but_held_is_not_success():
    env = env_of("move_hanger")
    task, success = env.task, _success_fn(env)
    yaw = 0.3
    rack = jnp.asarray([0.05, 0.03, yaw])
    # The apex over the second rail's middle (0.07 m along the rack's x), resting on it.
    xy = np.array([0.05, 0.03]) + 0.07 * np.array([np.cos(yaw), np.sin(yaw)])
    pose = jnp.asarray([*xy, task.rest_height(), yaw], jnp.float32)
    qpos = _qpos(env, hanger.HangerLayout(pose, rack))
    assert float(task.success(jnp.asarray(qpos[robot.NQ :]))) == 1.0
    m = env.mj_model
    radius = float(m.geom_size[m.geom(hanger.HOOK).id][0])  # the grip bar, a capsule
    held = grip(env, qpos, hanger.HOOK, 1, radius)
    assert bool(grasp.grasped(mjx.put_data(m, held), env.release_ids))
    assert float(success(mjx.put_data(m, held))) == 0.0
    free = grip(env, qpos, hanger.HOOK, 1, radius, squeeze=-0.01, closed=False)
    assert float(success(mjx.put_data(m, free))) == 1.0


def test_hockey_goal_needs_the_stick_held():
    env = env_of("hockey")
    success = _success_fn(env)
    r = env.task.ball_radius
    goal = jnp.asarray([0.19, -0.02, 0.0])
    layout = hockey.HockeyLayout(
        jnp.asarray([0.19, -0.02, r], jnp.float32),
        jnp.asarray([-0.05, 0.1, 0.0]),
        goal,
        jnp.float32(0.0),
    )
    qpos = _qpos(env, layout)
    qpos[robot.NQ + 9] = 0.08  # the stick lifted off the table, where the hand holds it
    assert float(env.task.success(jnp.asarray(qpos[robot.NQ :]))) == 1.0  # ball in goal
    m = env.mj_model
    radius = float(m.geom_size[m.geom(hockey.STICK).id][0])
    held = grip(env, qpos, hockey.STICK, 1, radius)
    assert float(success(mjx.put_data(m, held))) == 1.0
    free = grip(env, qpos, hockey.STICK, 1, radius, squeeze=-0.01, closed=False)
    assert float(success(mjx.put_data(m, free))) == 0.0


def test_scoop_lift_needs_the_spatula_held():
    env = env_of("scoop_with_spatula")
    success = _success_fn(env)
    # The spatula lifted 8 cm, level, the cube resting on its blade (test_tabletop_scoop).
    q = [0.117, 0.0, 0.092, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.08, 1.0, 0.0, 0.0, 0.0]
    qpos = np.concatenate([env.rest_qpos, np.asarray(q, np.float32)])
    assert float(env.task.success(jnp.asarray(qpos[robot.NQ :]))) == 1.0
    m = env.mj_model
    # The expert closes the pads across the handle's thickness along the spatula (x).
    half = float(m.geom_size[m.geom(scoop.HANDLE).id][0])
    held = grip(env, qpos, scoop.HANDLE, 0, half)
    assert float(success(mjx.put_data(m, held))) == 1.0
    free = grip(env, qpos, scoop.HANDLE, 0, half, squeeze=-0.01, closed=False)
    assert float(success(mjx.put_data(m, free))) == 0.0


def test_grasp_conditions_are_rlbench_s():
    # hockey, scoop_with_spatula: GraspedCondition; meat_on_grill, move_hanger:
    # NothingGrasped; the other tasks have none.
    assert hockey.Hockey.must_hold == (hockey.STICK,)
    assert scoop.ScoopWithSpatula.must_hold == (scoop.SPATULA,)
    assert meat.MeatOnGrill.must_release == (meat.CHICKEN, meat.STEAK)
    assert hanger.MoveHanger.must_release == (hanger.HANGER,)
    for cls in (box.CloseBox, laptop.CloseLaptopLid):
        assert not hasattr(cls, "must_hold") and not hasattr(cls, "must_release")


# -- lid travel -----------------------------------------------------------------------------


@pytest.mark.parametrize(("cls", "travel"), [(box.CloseBox, 2.6), (laptop.CloseLaptopLid, 1.79)])
def test_lid_success_is_rlbench_s_travel(cls, travel):
    task = cls()
    assert task.travel == travel  # RLBench's JointCondition threshold
    assert task.open_angle > task.travel  # the travel is needed from every start

    def q(theta):
        return jnp.asarray([0.0, 0.0, 0.1, theta], jnp.float32)

    # Every episode starts at open_angle: travel 0.
    keys = jax.random.split(jax.random.PRNGKey(0), 16)
    lids = jax.vmap(lambda k: task.layout_qpos(task.sample_layout(k)))(keys)[:, 3]
    np.testing.assert_allclose(np.asarray(lids), task.open_angle)
    # A travel just short of the threshold and just past it (0.05 rad either side).
    assert float(task.success(q(task.open_angle - travel + 0.05))) == 0.0
    assert float(task.success(q(task.open_angle - travel - 0.05))) == 1.0
    assert float(task.success(q(task.open_angle))) == 0.0
    # The travel is counted from the start: a lid started 2.75 rad (box) open and shut to
    # 0.25 rad travelled 2.5 (short of 2.6); shut to 0.05 it travelled 2.7.
    far = cls(open_angle=travel + 0.15)
    assert float(far.success(q(0.25))) == 0.0
    assert float(far.success(q(0.05))) == 1.0


def test_box_travel_2_5_vs_2_7_rad():
    task = box.CloseBox()  # open_angle 2.7: travel 2.5 leaves the lid 0.2 rad open
    assert float(task.success(jnp.asarray([0.0, 0.0, 0.0, 2.7 - 2.5]))) == 0.0
    assert float(task.success(jnp.asarray([0.0, 0.0, 0.0, 2.7 - 2.7]))) == 1.0


def test_drawer_travel_is_strictly_above_rlbench_s_0_15_m():
    task = drawer.OpenDrawer()  # the bottom drawer; every drawer starts shut (0)
    chest = [0.19, -0.03, 0.2]
    for opening, expected in ((0.15, 0.0), (0.1501, 1.0), (0.149, 0.0)):
        q = jnp.asarray(chest + [opening, 0.0, 0.0, 0.0], jnp.float32)
        assert float(task.success(q)) == expected, opening


def test_lid_settings_are_checked():
    with pytest.raises(ValueError, match="travel"):
        box.CloseBox(open_angle=2.5).validate()  # less than the 2.6 rad travel
    with pytest.raises(ValueError, match="open_angle"):
        box.CloseBox(open_angle=3.0).validate()  # past the hinge's largest stop
    with pytest.raises(ValueError, match="travel"):
        laptop.CloseLaptopLid(open_angle=1.7).validate()
    box.CloseBox().validate()
    laptop.CloseLaptopLid().validate()


def test_box_lid_rests_on_its_open_stop():
    # The hinge's range ends at open_angle: the lid starts on its stop.
    m = env_of("close_box").mj_model
    j = m.joint(box.LID_JOINT).id
    np.testing.assert_allclose(m.jnt_range[j], [0.0, box.CloseBox().open_angle], rtol=1e-6)


# -- the experts under the new conditions ------------------------------------------------------


@pytest.mark.slow
@pytest.mark.parametrize(
    "task",
    [
        "close_box",
        "close_laptop_lid",
        "hockey",
        "scoop_with_spatula",
        "meat_on_grill",
        "move_hanger",
    ],
)
def test_expert_succeeds_under_rlbench_conditions(task):
    from tabletop_sim import expert_rollout

    from envs import registry

    def make_expert(env):
        return registry.make_expert(task, env)

    sim = expert_rollout(task, make_expert, num_episodes=8, steps=150, seed=3)
    # docs/tabletop.md: each expert >= 0.95 over 100 episodes; 8 of 8 here would fail
    # about one run in three at 0.95, so at least 7.
    assert sim.success[:, -1].sum() >= 7, sim.success[:, -1]
