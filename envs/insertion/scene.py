"""MJCF of the insertion scene, generated from an object and a board spec.

World frame = the workspace reference frame of the paper: the origin is the
insertion site on the board top (z = 0 is the board's top face), axes along the
hole grid. The TCP is the centre of the lead tips; at the insertion pose it is
at ``(0, 0, -insert_depth)`` with yaw 0.

Tool: a ``carriage`` body on slide x, y, z and hinge yaw joints (the TCP is its
origin, so yaw turns about the TCP), each driven by a position actuator of
finite stiffness with joint damping: an admittance-like compliant tool, so a
contact turns the offset between commanded and actual pose into force instead of
penetration. The ``tool`` body is welded to the carriage and carries the part
(visual body and colliding capsule leads), the two cameras and the F/T site
``ft`` at the tool mount; MuJoCo's force/torque sensors on that site measure the
wrench between carriage and tool, which at rest is the contact wrench.

Leads: a sphere at the tip (``lead{i}``) and a capsule shaft above it
(``shaft{i}``). The tip is a sphere because MJX's capsule-box collision gives a
box-face contact even where the capsule end meets a box edge (a lead hanging
over a hole edge would rest on it flat), while its sphere-box contact has the
edge normal, so a lead tip on the hole edge is pushed sideways as on the real
rounded lead; the shaft, whose lowest point is one radius above the tip, only
meets the hole walls.

Board: the board is built of boxes that leave square holes of half side
``lead_radius + clearance`` at the hole grid (primitive geoms only): full-width
strips between the rows of holes and, in each row, segments between holes.
Only leads collide, and only with board boxes (contype/conaffinity), so the
contact count is ``2 num_leads x num_board_boxes`` pairs.

Geom groups: 0 colliding (leads, board), 1 visual only. Gravity is off: the
part is held rigidly, so the F/T reading is the contact wrench without a tare.
"""

from __future__ import annotations

import numpy as np

from envs.insertion.variants import MAX_DECOR, BoardSpec, ObjectSpec

BOARD_HALF = 0.04  # half side of the board, metres
CAM_DISTANCE = 0.07  # camera distance from the TCP, metres
CAM_TILT_DEG = 30.0  # angle between camera axis and tool axis
CAM_FOVY_DEG = 40.0
TOOL_MASS = 2.0  # kg, welded tool + part
TRANSLATION_STIFFNESS = 2000.0  # N/m of the compliant tool
ROTATION_STIFFNESS = 0.9  # N m / rad about the tool axis
TOOL_YAW_INERTIA = 1e-3  # kg m^2
TIMESTEP = 0.002


def _fmt(*v: float) -> str:
    return " ".join(f"{float(x):.6g}" for x in v)


def board_boxes(obj: ObjectSpec, board: BoardSpec) -> list[tuple[float, float, float, float]]:
    """Boxes ``(cx, cy, half_x, half_y)`` tiling the board top but for the holes.

    Raises:
      ValueError: if neighbouring holes overlap (pitch below the hole side).
    """
    h = obj.lead_radius + board.clearance
    xs = sorted({x for x, _ in obj.lead_xy()})
    ys = sorted({y for _, y in obj.lead_xy()})
    for coords in (xs, ys):
        if any(b - a <= 2 * h for a, b in zip(coords, coords[1:], strict=False)):
            raise ValueError(f"holes of {obj.name!r} overlap on {board.name!r}")

    def gaps(coords: list[float]) -> list[tuple[float, float]]:
        edges = [-BOARD_HALF, *[e for c in coords for e in (c - h, c + h)], BOARD_HALF]
        return [(edges[2 * i], edges[2 * i + 1]) for i in range(len(coords) + 1)]

    boxes = []
    for y0, y1 in gaps(ys):  # strips between rows, full width
        boxes.append((0.0, (y0 + y1) / 2, BOARD_HALF, (y1 - y0) / 2))
    for y in ys:  # segments between the holes of each row
        for x0, x1 in gaps(xs):
            boxes.append(((x0 + x1) / 2, y, (x1 - x0) / 2, h))
    return boxes


def _camera_xml(name: str, side: float) -> str:
    """A camera on the tool at CAM_TILT_DEG to the tool axis, looking at the TCP."""
    tilt = np.deg2rad(CAM_TILT_DEG)
    pos = CAM_DISTANCE * np.array([0.0, side * np.sin(tilt), np.cos(tilt)])
    forward = -pos / np.linalg.norm(pos)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    return (
        f'<camera name="{name}" pos="{_fmt(*pos)}" xyaxes="{_fmt(*right, *up)}" '
        f'fovy="{CAM_FOVY_DEG}"/>'
    )


def _decor_xml(board: BoardSpec) -> str:
    """MAX_DECOR visual boxes; the unused ones are parked below the table."""
    out = []
    for i in range(MAX_DECOR):
        if i < len(board.decor):
            x, y, hx, hy, hz, rgb = board.decor[i]
            pos, size = (x, y, hz), (hx, hy, hz)
        else:
            pos, size, rgb = (0.0, 0.0, -0.06), (0.001, 0.001, 0.001), (0.0, 0.0, 0.0)
        out.append(
            f'<geom name="decor{i}" type="box" pos="{_fmt(*pos)}" size="{_fmt(*size)}" '
            f'rgba="{_fmt(*rgb)} 1"/>'
        )
    return "\n    ".join(out)


def build_xml(obj: ObjectSpec, board: BoardSpec) -> str:
    """The MJCF text of the scene for one object and board."""
    t = board.thickness
    board_rgba = f"{_fmt(*board.rgb)} 1"
    boxes = "\n    ".join(
        f'<geom name="board{i}" class="board" pos="{_fmt(cx, cy, -t / 2)}" '
        f'size="{_fmt(hx, hy, t / 2)}" rgba="{board_rgba}"/>'
        for i, (cx, cy, hx, hy) in enumerate(board_boxes(obj, board))
    )
    r, length = obj.lead_radius, obj.lead_length
    lead_rgba = f"{_fmt(*obj.lead_rgb)} 1"
    leads = "\n        ".join(
        f'<geom name="lead{i}" class="lead" type="sphere" size="{_fmt(r)}" '
        f'pos="{_fmt(x, y, r)}" rgba="{lead_rgba}"/>'
        f'<geom name="shaft{i}" class="lead" type="capsule" size="{_fmt(r)}" '
        f'fromto="{_fmt(x, y, 2 * r, x, y, length)}" rgba="{lead_rgba}"/>'
        for i, (x, y) in enumerate(obj.lead_xy())
    )
    bx, by, bz = obj.body_half
    body_z = length + bz
    mount_z = length + 2 * bz + 0.01
    damp = 2.0 * np.sqrt(TRANSLATION_STIFFNESS * (TOOL_MASS + 0.05))
    damp_yaw = 2.0 * np.sqrt(ROTATION_STIFFNESS * TOOL_YAW_INERTIA)
    return f"""
<mujoco model="insertion">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{TIMESTEP}" integrator="implicitfast" cone="pyramidal"
          iterations="6" ls_iterations="8">
    <flag gravity="disable"/>
  </option>
  <asset>
    <material name="default" rgba="1 1 1 1"/>
  </asset>
  <default>
    <geom contype="0" conaffinity="0" group="1" friction="0.3 0.005 0.0001"
          solref="0.004 1" solimp="0.95 0.99 0.0005"/>
    <default class="board">
      <geom type="box" contype="0" conaffinity="1" group="0"/>
    </default>
    <default class="lead">
      <geom contype="1" conaffinity="0" group="0"/>
    </default>
  </default>
  <worldbody>
    <light name="top" pos="0 0 0.5" dir="0 0 -1"/>
    <geom name="table" type="plane" pos="0 0 -0.03" size="0.2 0.2 0.01" rgba="0.6 0.6 0.6 1"/>
    {boxes}
    {_decor_xml(board)}
    <body name="carriage">
      <inertial pos="0 0 0" mass="0.05" diaginertia="1e-5 1e-5 1e-5"/>
      <joint name="tool_x" type="slide" axis="1 0 0" damping="{damp:.6g}"/>
      <joint name="tool_y" type="slide" axis="0 1 0" damping="{damp:.6g}"/>
      <joint name="tool_z" type="slide" axis="0 0 1" damping="{damp:.6g}"/>
      <joint name="tool_yaw" type="hinge" axis="0 0 1" damping="{damp_yaw:.6g}"/>
      <body name="tool">
        <inertial pos="0 0 {mount_z / 2:.6g}" mass="{TOOL_MASS}"
                  diaginertia="{TOOL_YAW_INERTIA} {TOOL_YAW_INERTIA} {TOOL_YAW_INERTIA}"/>
        <site name="ft" pos="0 0 {mount_z:.6g}"/>
        {leads}
        <geom name="part_body" type="box" pos="0 0 {body_z:.6g}" size="{_fmt(bx, by, bz)}"
              rgba="{_fmt(*obj.body_rgb)} 1"/>
        <geom name="gripper" type="box" pos="0 0 {mount_z + 0.005:.6g}"
              size="{_fmt(bx + 0.003, by + 0.002, 0.005)}" rgba="0.35 0.35 0.38 1"/>
        {_camera_xml("view1", -1.0)}
        {_camera_xml("view2", 1.0)}
      </body>
    </body>
  </worldbody>
  <actuator>
    <position name="act_x" joint="tool_x" kp="{TRANSLATION_STIFFNESS}"/>
    <position name="act_y" joint="tool_y" kp="{TRANSLATION_STIFFNESS}"/>
    <position name="act_z" joint="tool_z" kp="{TRANSLATION_STIFFNESS}"/>
    <position name="act_yaw" joint="tool_yaw" kp="{ROTATION_STIFFNESS}"
              ctrlrange="{-np.pi / 4:.6g} {np.pi / 4:.6g}"/>
  </actuator>
  <sensor>
    <force name="ft_force" site="ft"/>
    <torque name="ft_torque" site="ft"/>
  </sensor>
</mujoco>
"""
