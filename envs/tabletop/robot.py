"""A Franka-Panda-like 7-DoF arm with a parallel-jaw gripper, for the MJX tabletop suite.

Kinematics are the Panda's published ones: the modified (Craig) Denavit-Hartenberg
table of the Franka Control Interface documentation ("Robot and interface
specifications", frankaemika.github.io/docs/control_parameters.html), also used by
Peter Corke's Robotics Toolbox (``roboticstoolbox.models.DH.Panda``) and DQ
Robotics (``FrankaEmikaPandaRobot``). Joint limits are the same documentation's
(q_min, q_max), as in libfranka-based bindings (e.g. ``franka_rust``'s
``JOINT_MIN``/``JOINT_MAX``); torque limits 87 N m (joints 1-4) and 12 N m (5-7).
The hand is Franka's: mounted on the flange turned by -45 deg about the flange z
axis, fingers 0-0.04 m each (0.08 m stroke), TCP 0.1034 m from the flange along
its z axis (``franka_description`` ``panda_hand_tcp``).

Modified DH: ``T_{i-1,i} = RotX(alpha_{i-1}) TransX(a_{i-1}) RotZ(q_i) TransZ(d_i)``.
The MJCF puts body ``panda_link{i}`` at that transform for ``q_i = 0`` and its hinge
on the body's z axis, so ``panda_fk_dh`` (matrix products) and MuJoCo's
kinematics (``mjx.kinematics``) are two independent computations of one pose.

Geometry is primitive only (capsules and boxes; no meshes, and no cylinders, which
``mjx.ray`` does not intersect, so cameras would not see them). The hand box and
the finger pads collide (``contype`` 2, ``conaffinity`` 1) with the table, the
objects and the fixtures; two hidden wrist capsules on links 6 and 7 (``contype``
``ARM_BIT``, ``conaffinity`` 0) with the fixtures only; the other arm links, joint
housings and the mount are visual (``contype = conaffinity = 0``), so a scene's
contact count grows with gripper geoms x objects plus (gripper and wrist geoms) x
fixture geoms. Collision bits: world and objects use ``contype = conaffinity =
1``, so the gripper touches the table and objects but never itself; a fixture's
conaffinity has ``fixture_conaffinity(True)``. Geom groups: 0 colliding, 1 visual
only, 3 hidden collision geoms.

Actuation: position actuators on the 7 arm joints (kp 4500 / 2000 N m/rad and
armature 0.1, the values of MuJoCo Menagerie's Panda; joint damping near critical)
and one per finger (kp 1000 N/m, at most 70 N, the Panda hand's continuous force);
arm and hand are gravity compensated (``gravcomp``), so joint targets are held
without a steady offset. The arm actuators are not force-limited: with viscous
joint damping standing in for the controller's D-term, a 12 N m wrist limit
would cap the wrist at 12 / 30 = 0.4 rad/s, far below the real 2.61 rad/s; the
per-call step cap of the controller bounds the torques instead
(``TORQUE_LIMIT`` is kept for reference). ``ee_delta_to_joint_targets`` turns an end-effector delta pose into those
joint targets by damped least squares on the TCP Jacobian (``mjx.jac``).
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

# Modified DH rows (a_{i-1}, d_i, alpha_{i-1}) of joints 1-7, metres and radians
# (Franka Control Interface documentation, "Denavit-Hartenberg parameters").
DH_TABLE = (
    (0.0, 0.333, 0.0),
    (0.0, 0.0, -np.pi / 2),
    (0.0, 0.316, np.pi / 2),
    (0.0825, 0.0, np.pi / 2),
    (-0.0825, 0.384, -np.pi / 2),
    (0.0, 0.0, np.pi / 2),
    (0.088, 0.0, np.pi / 2),
)
FLANGE_D = 0.107  # flange along joint 7's z axis, same table
# Joint limits (rad), Franka documentation q_min / q_max.
JOINT_LOWER = (-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973)
JOINT_UPPER = (2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973)
TORQUE_LIMIT = (87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0)  # N m
# Link masses (kg), Robotics Toolbox's Panda (identified dynamics); inertias below are
# rough (radius of gyration RG), the arm is position-controlled and gravity compensated.
LINK_MASS = (4.970684, 0.646926, 3.228604, 3.587895, 1.225946, 1.666555, 0.735522)
LINK0_MASS = 2.9
HAND_MASS = 0.73
RG = 0.08  # m
HAND_YAW = -np.pi / 4  # hand about the flange z axis (franka_description)
TCP_OFFSET = 0.1034  # m, TCP along the hand z axis from the flange
FINGER_BASE = 0.0584  # m, finger joints along the hand z axis
FINGER_MAX = 0.04  # m per finger
FINGER_LENGTH = 0.054  # m, pad from the finger joint to the tip
# The "ready" pose of the Franka examples: TCP about 0.49 m above the base, pointing down.
REST_Q = (0.0, -np.pi / 4, 0.0, -3 * np.pi / 4, 0.0, np.pi / 2, np.pi / 4)
ARM_KP = (4500.0,) * 4 + (2000.0,) * 3
# Joint damping (N m s/rad) about critical for the links' inertia plus armature, so a
# target is tracked within a 50 ms control step without ringing.
ARM_DAMPING = (100.0,) * 4 + (30.0,) * 3
FINGER_KP = 1000.0
FINGER_FORCE = 70.0
TIMESTEP = 0.002
NULLSPACE_EPS = 1e-6  # regulariser of the null-space projector's pseudo-inverse

NQ = 9  # the robot's qpos (7 arm joints, 2 fingers), first in every scene's qpos
ARM_JOINTS = tuple(f"panda_joint{i}" for i in range(1, 8))
FINGER_JOINTS = ("panda_finger_joint1", "panda_finger_joint2")
ACTUATORS = tuple(f"panda_act{i}" for i in range(1, 8)) + ("panda_act_finger1", "panda_act_finger2")
TCP_SITE = "tcp"
FLANGE_SITE = "flange"
WRIST_CAMERA = "wrist"
COLLISION_GEOMS = ("panda_hand_collision", "panda_leftfinger_pad", "panda_rightfinger_pad")
# The contype of COLLISION_GEOMS: an object whose conaffinity has it touches the gripper.
GRIPPER_BIT = 2
# Hidden capsules (geom group 3) around the wrist, links 6 and 7: the arm's links that
# reach down to the tasks' fixtures (hoop, grill, rack, box, laptop) when the
# TCP is near the table; the elbow and upper arm stay above them. Their lowest point is
# about 5 cm above the TCP, 6 cm above the table when the fingertips touch it, and they
# stick out 2.5 cm beyond the hand box across the fingers: a fixture part taller than
# that, which the arm can come down beside, stops them. Their contype is ARM_BIT and
# their conaffinity 0, so they touch only a geom whose conaffinity has ARM_BIT (a
# fixture's, ``fixture_conaffinity``): not the table, objects or each other.
WRIST_COLLISION_GEOMS = ("panda_link6_collision", "panda_link7_collision")
ARM_BIT = 32
WRIST_RADIUS = 0.05  # m, covers the link 6 and 7 housings (0.045 m)


def fixture_conaffinity(collide: bool, wrist: bool = True) -> int:
    """The conaffinity bits that make a fixture geom stop the arm: the gripper's
    (hand box and pads) and, with ``wrist``, the wrist's (``WRIST_COLLISION_GEOMS``; for
    parts tall enough to meet it); 0 with ``collide`` off (a fixture that touches the
    task's objects only, the setting before fixtures stopped the arm)."""
    return (GRIPPER_BIT | (ARM_BIT if wrist else 0)) if collide else 0


# -- kinematics reference ---------------------------------------------------------------


def _mdh(a: float, d: float, alpha: float, q: jax.Array) -> jax.Array:
    """``RotX(alpha) TransX(a) RotZ(q) TransZ(d)`` [4, 4] (Craig, eq. 3.6)."""
    ca, sa, cq, sq = np.cos(alpha), np.sin(alpha), jnp.cos(q), jnp.sin(q)
    zero, one = jnp.zeros_like(q), jnp.ones_like(q)
    return jnp.stack(
        [
            jnp.stack([cq, -sq, zero, a * one]),
            jnp.stack([sq * ca, cq * ca, -sa * one, -sa * d * one]),
            jnp.stack([sq * sa, cq * sa, ca * one, ca * d * one]),
            jnp.stack([zero, zero, zero, one]),
        ]
    )


def panda_fk_dh(q: jax.Array, tcp: bool = False) -> jax.Array:
    """Flange (or TCP) pose [4, 4] in the base frame from the DH table, pure JAX.

    Args:
      q: [7] joint angles, radians.
      tcp: give the TCP (hand turned by -45 deg about the flange z, 0.1034 m out)
        instead of the flange.
    """
    q = jnp.asarray(q, jnp.result_type(float))  # float32 unless x64 is on
    t = jnp.eye(4, dtype=q.dtype)
    for i, (a, d, alpha) in enumerate(DH_TABLE):
        t = t @ _mdh(a, d, alpha, q[i])
    t = t @ _mdh(0.0, FLANGE_D, 0.0, jnp.zeros((), q.dtype))
    if tcp:
        t = t @ _mdh(0.0, TCP_OFFSET, 0.0, jnp.asarray(HAND_YAW, q.dtype))
    return t


# -- MJCF -------------------------------------------------------------------------------


def fmt(*v: float) -> str:
    """Numbers as an MJCF attribute value (space separated, 9 significant digits)."""
    return " ".join(f"{float(x):.9g}" for x in v)


def check_solref(name: str, solref: tuple[float, float]) -> None:
    """Refuses a contact time constant below two physics steps: MuJoCo's guidance for a
    stable soft contact (solref's timeconst >= 2 x timestep), which it would otherwise
    clamp silently."""
    if solref[0] < 2 * TIMESTEP:
        raise ValueError(
            f"{name}'s time constant must be at least two {TIMESTEP} s steps, got {solref[0]}"
        )


def _child_pos(row: tuple[float, float, float]) -> np.ndarray:
    """Origin of the next DH frame in this one (q = 0): ``TransX(a) + RotX(alpha) d z``."""
    a, d, alpha = row
    return np.array([a, -np.sin(alpha) * d, np.cos(alpha) * d])


def _quat_x(alpha: float) -> tuple[float, float, float, float]:
    return (np.cos(alpha / 2), np.sin(alpha / 2), 0.0, 0.0)


def _link_visuals(i: int, child: np.ndarray) -> str:
    """Joint housing on the hinge axis plus a capsule to the next joint (visual only)."""
    r = 0.06 if i < 5 else 0.045
    out = [
        f'<geom name="panda_link{i}_housing" type="capsule" size="{fmt(r, 0.035)}" '
        f'material="panda_white"/>'
    ]
    if i == 4:  # the elbow: out along x, then along the forearm
        corner = np.array([child[0], 0.0, 0.0])
        segments = [(np.zeros(3), corner), (corner, child)]
    else:
        segments = [(np.zeros(3), child)]
    for k, (p0, p1) in enumerate(segments):
        if np.linalg.norm(p1 - p0) > 1e-6:
            out.append(
                f'<geom name="panda_link{i}_shell{k}" type="capsule" size="{fmt(0.85 * r)}" '
                f'fromto="{fmt(*p0, *p1)}" material="panda_white"/>'
            )
    return "\n".join(out)


def _wrist_collision(i: int, child: np.ndarray) -> str:
    """Link ``i``'s (6 or 7) hidden collision capsule: from the hinge's housing to the
    next joint (link 6, across the 0.088 m offset) or to the flange (link 7)."""
    start = np.zeros(3) if i == 6 else np.array([0.0, 0.0, -0.035])
    return (
        f'<geom name="{WRIST_COLLISION_GEOMS[i - 6]}" type="capsule" size="{WRIST_RADIUS:g}" '
        f'fromto="{fmt(*start, *child)}" contype="{ARM_BIT}" conaffinity="0" group="3" '
        'rgba="0 0 0 0" friction="1 0.005 0.0001"/>'
    )


def _inertial(mass: float, com: np.ndarray) -> str:
    return f'<inertial pos="{fmt(*com)}" mass="{mass:.9g}" diaginertia="{fmt(*(3 * [mass * RG**2]))}"/>'


def _wrist_camera() -> str:
    """Camera on the hand's +x side looking along the approach axis, fingertips in view."""
    pos = np.array([0.07, 0.0, 0.02])
    forward = np.array([-np.sin(np.deg2rad(12.0)), 0.0, np.cos(np.deg2rad(12.0))])
    right = np.cross(forward, [1.0, 0.0, 0.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    return (
        f'<camera name="{WRIST_CAMERA}" pos="{fmt(*pos)}" xyaxes="{fmt(*right, *up)}" fovy="70"/>'
    )


def _finger(side: str, sign: float, joint: str) -> str:
    """A finger on a slide joint along +-y of the hand; its pad's inner face is at y = q."""
    half = (0.01, 0.006, FINGER_LENGTH / 2)
    return f"""
<body name="panda_{side}finger" pos="0 0 {FINGER_BASE}" gravcomp="1">
  <inertial pos="0 {fmt(sign * half[1])} {fmt(half[2])}" mass="0.015" diaginertia="2e-6 2e-6 1e-6"/>
  <joint name="{joint}" type="slide" axis="0 {fmt(sign)} 0" range="0 {FINGER_MAX}"
         damping="20" armature="0.1"/>
  <geom name="panda_{side}finger_pad" class="panda_collision" type="box" size="{fmt(*half)}"
        pos="0 {fmt(sign * half[1])} {fmt(half[2])}" material="panda_dark"/>
</body>"""


def _hand() -> str:
    fingers = _finger("left", 1.0, FINGER_JOINTS[0]) + _finger("right", -1.0, FINGER_JOINTS[1])
    return f"""
<body name="panda_hand" pos="0 0 {FLANGE_D}" quat="{fmt(np.cos(HAND_YAW / 2), 0, 0, np.sin(HAND_YAW / 2))}"
      gravcomp="1">
  <inertial pos="0 0 0.03" mass="{HAND_MASS}" diaginertia="{fmt(*(3 * [HAND_MASS * 0.05**2]))}"/>
  <geom name="panda_hand_collision" class="panda_collision" type="box" size="0.025 0.1 0.028"
        pos="0 0 0.03" material="panda_white"/>
  <site name="{TCP_SITE}" pos="0 0 {TCP_OFFSET}" size="0.005" group="3"/>
  {_wrist_camera()}
  {fingers}
</body>"""


class RobotMJCF(NamedTuple):
    """MJCF fragments of the robot, to be spliced into a scene's ``<mujoco>``.

    Attributes:
      asset: ``<material>`` elements (goes inside ``<asset>``).
      default: ``<default class=...>`` elements (inside the top ``<default>``).
      body: the ``panda_link0`` body tree (inside ``<worldbody>``).
      actuator: the position actuators (inside ``<actuator>``).
    """

    asset: str
    default: str
    body: str
    actuator: str


def robot_mjcf(base_pos: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> RobotMJCF:
    """The robot's MJCF fragments, base (``panda_link0``) at ``base_pos``, axes as the world's."""
    close = ""
    body = ""
    for i in range(8):
        if i == 0:
            body += f'<body name="panda_link0" pos="{fmt(*base_pos)}">\n'
            body += _inertial(LINK0_MASS, np.array([-0.04, 0.0, 0.05])) + "\n"
            body += (
                '<geom name="panda_link0_base" type="box" size="0.07 0.07 0.07" pos="0 0 0.07" '
                'material="panda_white"/>\n'
            )
            body += (
                '<geom name="panda_link0_column" type="capsule" size="0.055" '
                f'fromto="0 0 0.14 0 0 {DH_TABLE[0][1] - 0.06}" material="panda_white"/>\n'
            )
        else:
            a, d, alpha = DH_TABLE[i - 1]
            child = _child_pos(DH_TABLE[i]) if i < 7 else np.array([0.0, 0.0, FLANGE_D])
            lo, hi = JOINT_LOWER[i - 1], JOINT_UPPER[i - 1]
            body += (
                f'<body name="panda_link{i}" pos="{fmt(*_child_pos((a, d, alpha)))}" '
                f'quat="{fmt(*_quat_x(alpha))}" gravcomp="1">\n'
                f"{_inertial(LINK_MASS[i - 1], child / 2)}\n"
                f'<joint name="{ARM_JOINTS[i - 1]}" axis="0 0 1" range="{fmt(lo, hi)}" '
                f'damping="{ARM_DAMPING[i - 1]:g}" armature="0.1"/>\n'
                f"{_link_visuals(i, child)}\n"
            )
            if i in (6, 7):
                body += _wrist_collision(i, child) + "\n"
            if i == 7:
                body += (
                    f'<site name="{FLANGE_SITE}" pos="0 0 {FLANGE_D}" size="0.005" group="3"/>\n'
                )
                body += _hand() + "\n"
        close += "</body>\n"
    body += close
    actuator = "\n".join(
        f'<position name="{ACTUATORS[i]}" joint="{ARM_JOINTS[i]}" kp="{ARM_KP[i]:g}" '
        f'ctrlrange="{fmt(JOINT_LOWER[i], JOINT_UPPER[i])}"/>'
        for i in range(7)
    )
    actuator += "\n" + "\n".join(
        f'<position name="{ACTUATORS[7 + k]}" joint="{FINGER_JOINTS[k]}" kp="{FINGER_KP:g}" '
        f'ctrlrange="0 {FINGER_MAX}" forcerange="{fmt(-FINGER_FORCE, FINGER_FORCE)}"/>'
        for k in range(2)
    )
    asset = (
        '<material name="panda_white" rgba="0.92 0.92 0.92 1"/>\n'
        '<material name="panda_dark" rgba="0.2 0.2 0.22 1"/>'
    )
    default = (
        '<default class="panda_collision">\n'
        f'  <geom contype="{GRIPPER_BIT}" conaffinity="1" group="0" friction="1 0.005 0.0001"/>\n'
        "</default>"
    )
    return RobotMJCF(asset=asset, default=default, body=body, actuator=actuator)


def build_xml(
    base_pos: tuple[float, float, float] = (-0.45, 0.0, 0.0),
    *,
    name: str = "tabletop_robot",
    table_half: tuple[float, float] = (0.6, 0.8),
    table_rgba: str = "0.6 0.5 0.4 1",
    table_friction: str | None = None,
    assets: str = "",
    cameras: str = "",
    bodies: str = "",
) -> str:
    """An MJCF of the robot on a mount plate on a table whose top is z = 0.

    Standalone by default; a scene passes its own table, ``<asset>`` elements, fixed
    cameras (placed before the robot) and ``<worldbody>`` bodies (after it, e.g. task
    objects). Solver options for MJX:
    implicitfast (joint damping and actuator gains stay stable at 2 ms), pyramidal
    cones, few iterations.
    """
    r = robot_mjcf(base_pos)
    friction = f' friction="{table_friction}"' if table_friction else ""
    return f"""
<mujoco model="{name}">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{TIMESTEP}" integrator="implicitfast" cone="pyramidal"
          iterations="4" ls_iterations="8"/>
  <asset>
    <material name="table" rgba="{table_rgba}"/>
    {r.asset}
    {assets}
  </asset>
  <default>
    <geom contype="0" conaffinity="0" group="1"/>
    {r.default}
  </default>
  <worldbody>
    <light name="top" pos="0 0 2.0" dir="0 0 -1"/>
    <geom name="table" type="plane" size="{fmt(*table_half)} 0.01" contype="1" conaffinity="1"
          group="0"{friction} material="table"/>
    <geom name="mount" type="box" size="0.12 0.12 0.005" pos="{fmt(base_pos[0], base_pos[1], base_pos[2] - 0.004)}"
          material="panda_dark"/>
    {cameras}
    {r.body}
    {bodies}
  </worldbody>
  <actuator>
    {r.actuator}
  </actuator>
</mujoco>
"""


def build_mj_model(base_pos: tuple[float, float, float] = (-0.45, 0.0, 0.0)) -> mujoco.MjModel:
    """The standalone robot-on-table MuJoCo model (``build_xml``)."""
    return mujoco.MjModel.from_xml_string(build_xml(base_pos))


# -- ids and controller -------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class RobotIds:
    """Model addresses of the robot, resolved once (tuples, so the dataclass hashes).

    Attributes:
      arm_qpos: [7] qpos addresses of the arm joints.
      arm_dof: [7] dof (qvel) addresses of the arm joints.
      finger_qpos: [2] qpos addresses of the finger joints.
      actuators: [9] actuator ids: 7 arm, then 2 fingers.
      tcp_site: id of the TCP site.
      tcp_body: id of the body carrying the TCP site (the hand).
      base_body: id of ``panda_link0``.
    """

    arm_qpos: tuple[int, ...]
    arm_dof: tuple[int, ...]
    finger_qpos: tuple[int, ...]
    actuators: tuple[int, ...]
    tcp_site: int
    tcp_body: int
    base_body: int


def robot_ids(mj_model: mujoco.MjModel) -> RobotIds:
    """Looks up the robot's joints, actuators and sites in ``mj_model`` (any scene)."""
    arm = [mj_model.joint(j).id for j in ARM_JOINTS]
    site = mj_model.site(TCP_SITE).id
    return RobotIds(
        arm_qpos=tuple(int(mj_model.jnt_qposadr[j]) for j in arm),
        arm_dof=tuple(int(mj_model.jnt_dofadr[j]) for j in arm),
        finger_qpos=tuple(int(mj_model.jnt_qposadr[mj_model.joint(j).id]) for j in FINGER_JOINTS),
        actuators=tuple(int(mj_model.actuator(a).id) for a in ACTUATORS),
        tcp_site=int(site),
        tcp_body=int(mj_model.site_bodyid[site]),
        base_body=int(mj_model.body("panda_link0").id),
    )


@dataclasses.dataclass(frozen=True)
class ControllerConfig:
    """Differential-IK settings of ``ee_delta_to_joint_targets``.

    Attributes:
      pos_scale: TCP translation per unit action, metres.
      rot_scale: TCP rotation (roll, pitch, yaw increment) per unit action, radians.
      damping: damped-least-squares lambda (m or rad); larger is safer near
        singularities, slower to converge.
      nullspace_gain: fraction of the way to ``REST_Q`` per call in the Jacobian's
        null space, so the redundant elbow does not drift to its limits.
      max_joint_step: largest joint target change per call, radians; a larger
        step is scaled down as a whole (same direction).
      limit_margin: joint targets stay this far inside the joint limits, radians.
    """

    pos_scale: float = 0.01
    rot_scale: float = float(np.deg2rad(3.0))
    damping: float = 0.02
    nullspace_gain: float = 0.05
    max_joint_step: float = 0.2
    limit_margin: float = 0.01


def euler_to_mat(rpy: jax.Array) -> jax.Array:
    """``Rz(yaw) Ry(pitch) Rx(roll)`` [3, 3]: extrinsic roll-pitch-yaw about world x, y, z."""
    r, p, y = rpy[0], rpy[1], rpy[2]
    cr, sr, cp, sp, cy, sy = jnp.cos(r), jnp.sin(r), jnp.cos(p), jnp.sin(p), jnp.cos(y), jnp.sin(y)
    return jnp.stack(
        [
            jnp.stack([cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr]),
            jnp.stack([sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr]),
            jnp.stack([-sp, cp * sr, cp * cr]),
        ]
    )


def rotation_log(mat: jax.Array) -> jax.Array:
    """Rotation vector [3] (axis x angle) of ``mat`` [3, 3], for angles below pi.

    ``v = vee(R - R^T) / 2 = sin(theta) axis`` and ``theta = atan2(|v|, (tr R - 1) / 2)``;
    ``theta / sin(theta)`` is taken as 1 near zero, where it tends to.
    """
    v = 0.5 * jnp.stack([mat[2, 1] - mat[1, 2], mat[0, 2] - mat[2, 0], mat[1, 0] - mat[0, 1]])
    s = jnp.linalg.norm(v)
    theta = jnp.arctan2(s, 0.5 * (jnp.trace(mat) - 1.0))
    safe_s = jnp.where(s > 1e-8, s, 1.0)
    return v * jnp.where(s > 1e-8, theta / safe_s, 1.0)


def tcp_pose(model: mjx.Model, data: mjx.Data, ids: RobotIds) -> tuple[jax.Array, jax.Array]:
    """TCP position [3] and rotation [3, 3] in the world frame, from ``mjx.kinematics``."""
    d = mjx.kinematics(model, data)
    return d.site_xpos[ids.tcp_site], d.site_xmat[ids.tcp_site]


def _arm_jacobian(
    model: mjx.Model, data: mjx.Data, ids: RobotIds, poses_at_qpos: bool = False
) -> tuple[jax.Array, ...]:
    """TCP position, rotation and the [6, 7] world-frame Jacobian (linear; angular);
    ``poses_at_qpos``: ``data``'s kinematics are already at its ``qpos``."""
    d = data if poses_at_qpos else mjx.kinematics(model, data)
    d = mjx.com_pos(model, d)  # cheap, and a reset leaves it out
    pos, mat = d.site_xpos[ids.tcp_site], d.site_xmat[ids.tcp_site]
    jacp, jacr = mjx.jac(model, d, pos, ids.tcp_body)  # [nv, 3] each
    dof = np.asarray(ids.arm_dof)
    return pos, mat, jnp.concatenate([jacp[dof].T, jacr[dof].T], axis=0)


def ee_delta_to_joint_targets(
    model: mjx.Model,
    data: mjx.Data,
    action: jax.Array,
    ids: RobotIds,
    config: ControllerConfig,
    poses_at_qpos: bool = False,
) -> jax.Array:
    """Joint position targets [9] (7 arm, 2 fingers; actuator order) for a TCP delta pose.

    ``action`` [7] in [-1, 1] (clipped): ``(dx, dy, dz)`` x ``pos_scale`` metres and
    ``(droll, dpitch, dyaw)`` x ``rot_scale`` radians, both in the world frame and
    from the *measured* TCP pose, so the target rotation is
    ``Rz(dyaw) Ry(dpitch) Rx(droll) R_tcp`` and a zero action holds the arm where it
    is; then the gripper: -1 closed, +1 open (each finger at ``0.02 (g + 1)`` m).

    Damped least squares (Wampler 1986; Buss 2004, eq. 11) on the TCP Jacobian:
    ``dq = J^T (J J^T + lambda^2 I)^-1 e + (I - J^+ J) k (q_rest - q)``, with ``e``
    the 6-D pose error (position; rotation vector of ``R_target R^T``), ``J^+`` the
    pseudo-inverse (regularised by ``NULLSPACE_EPS`` only), the step capped at
    ``max_joint_step`` and the targets clipped ``limit_margin`` inside the joint
    limits: ``q_target = clip(q + dq)``, linearised at the measured ``q``. It reads
    ``data.qpos`` only (kinematics are recomputed), so ``data`` may come straight
    from ``mjx.step``; with ``poses_at_qpos`` it trusts ``data``'s kinematics to be
    at ``qpos`` (the env's states: ``sim.advance``) and skips that pass, which on
    XLA:CPU compiles for seconds per jitted step. Pure and
    jit-able; ``ids``, ``config`` and ``poses_at_qpos`` are static.
    """
    action = jnp.clip(jnp.asarray(action, jnp.float32), -1.0, 1.0)
    qadr = np.asarray(ids.arm_qpos)
    lo = jnp.asarray(JOINT_LOWER) + config.limit_margin
    hi = jnp.asarray(JOINT_UPPER) - config.limit_margin
    q0 = data.qpos[qadr]
    _, _, jac = _arm_jacobian(model, data, ids, poses_at_qpos)
    # The error is the commanded delta itself: position, and the rotation vector of
    # R_target R^T = R_delta.
    err = jnp.concatenate(
        [config.pos_scale * action[:3], rotation_log(euler_to_mat(config.rot_scale * action[3:6]))]
    )
    eye6 = jnp.eye(6)
    jac_dls = jac.T @ jnp.linalg.inv(jac @ jac.T + config.damping**2 * eye6)  # [7, 6]
    # The null-space projector uses a (nearly) exact pseudo-inverse: projecting with the
    # damped one would leak the posture pull into the TCP, which then drifts at rest.
    jac_pinv = jac.T @ jnp.linalg.inv(jac @ jac.T + NULLSPACE_EPS * eye6)
    null = jnp.eye(7) - jac_pinv @ jac
    dq = jac_dls @ err + null @ (config.nullspace_gain * (jnp.asarray(REST_Q) - q0))
    # Near a singularity the DLS step can still be large: scale it down as a whole.
    dq = dq * jnp.minimum(1.0, config.max_joint_step / (jnp.max(jnp.abs(dq)) + 1e-9))
    q = jnp.clip(q0 + dq, lo, hi)
    finger = FINGER_MAX * 0.5 * (action[6] + 1.0)
    return jnp.concatenate([q, jnp.stack([finger, finger])])
