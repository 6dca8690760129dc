"""MJCF of the tabletop scene: table, the Panda-like robot, RLBench's cameras, task objects.

World frame: the table top is ``z = 0``; the robot base (``panda_link0``) stands at
``ROBOT_BASE``, facing +x, so the workspace is the table in front of it
(``x`` about -0.1..0.25 m, ``|y|`` < 0.25 m) and the robot's left is +y.

Cameras follow RLBench's five (James et al., "RLBench: The Robot Learning
Benchmark & Learning Environment", RA-L 2020; its ``ObservationConfig`` names
``left_shoulder``, ``right_shoulder``, ``wrist``, ``front`` and ``overhead``), which
The Colosseum keeps (Pumacay et al., 2024) and DisDP uses in the order 0 left
view, 1 right view, 2 wrist view, 3 front view, the overhead ("bird") view
left out (DisDP Sec. 4). RLBench's exact poses live in its binary CoppeliaSim
scene and are not published as numbers, so the poses here are ours, placed as
its cameras are: the shoulder cameras above and beside the robot base looking
down onto the workspace from behind the arm, the front camera across the
table facing the robot, the overhead camera above the workspace looking
straight down; the wrist camera is the robot's (``robot.WRIST_CAMERA``).

Room (``ROOM_GEOMS``): the table stands in a room, a floor ``FLOOR_DEPTH`` below
the table top and four walls, as RLBench's scene does; every fixed camera sees
part of it beyond the table's edges (the shoulder cameras the far wall and
floor, the front camera the wall behind the robot), so The Colosseum's
background-texture factor (Pumacay et al., 2024) has geoms to retexture. The
floor and walls are one-sided planes facing into the room on a static body of
their own, after the task's bodies.

Distractors (``DISTRACTOR_GEOMS``): spare rendering-only objects of The
Colosseum's distractor factor (``mjxrobust.perturb.Distractors`` moves them
onto ``DISTRACTOR_REGION`` of the table by a render offset), one each of the
primitive types it can rest on the table (box, capsule, sphere, ellipsoid), on
a last static body, so their geom ids come after all others. They are parked
``PARKED_DEPTH`` under the table centre: the table plane hides them from every
camera above it, and a ray that passes the table's edge heads away from the
centre (or, from the front camera, reaches that depth only far from it). They are in
geom group ``SPARE_GROUP`` (4), which the cameras hide unless a suite that places
them shows it (``lab.suites.env_for``), so nominal renders cast no rays at them.

Collision: the table (a plane) and task objects use ``contype = conaffinity =
1``; the robot's hand box and finger pads ``contype`` 2, ``conaffinity`` 1
(``robot.py``), so they touch table and objects but not each other. Everything
else (mount, target patches, room, distractors) is visual only
(``contype = conaffinity = 0``, on static bodies), so it adds no contact
pair and changes no physics. Solver options as ``robot.build_xml``'s
(implicitfast, pyramidal cones, few iterations).
"""

from __future__ import annotations

import numpy as np

from envs.tabletop import robot
from mjxrobust.render import SPARE_GROUP

ROBOT_BASE = (-0.45, 0.0, 0.0)
TABLE_HALF = (0.6, 0.8)  # m, half extents of the table plane (x, y)
CAMERA_FOVY = 50.0  # degrees, the fixed cameras
WORKSPACE_CENTRE = (0.05, 0.0, 0.0)
# name -> (position, look-at point), metres, world frame; see the module doc.
FIXED_CAMERAS: dict[str, tuple[tuple[float, float, float], tuple[float, float, float]]] = {
    "left_shoulder": ((-0.55, 0.5, 0.85), WORKSPACE_CENTRE),
    "right_shoulder": ((-0.55, -0.5, 0.85), WORKSPACE_CENTRE),
    "front": ((0.95, 0.0, 0.6), (0.0, 0.0, 0.12)),
    "overhead": ((0.05, 0.0, 1.25), WORKSPACE_CENTRE),
}
# The room: a floor FLOOR_DEPTH below the table top (RLBench's table is about 0.75 m
# high) and walls ROOM_HALF from the table centre, ROOM_HEIGHT above the floor.
FLOOR_DEPTH = 0.75
ROOM_HALF = (1.4, 1.4)  # m, walls at x = +-1.4 (0.95 m behind the robot base), y = +-1.4
ROOM_HEIGHT = 2.5
ROOM = "room"  # static body of the floor and walls
ROOM_GEOMS = ("floor", "wall_back", "wall_front", "wall_left", "wall_right")
FLOOR_RGB = (0.42, 0.4, 0.38)
WALL_RGB = (0.95, 0.94, 0.9)  # light: the walls get little direct light
# Spare distractor objects: name -> (type, size); sizes about the task objects' (5-20 cm),
# as The Colosseum's distractors are household objects of that size.
DISTRACTORS = "distractors"  # static body of the spare distractor geoms, last in the model
DISTRACTOR_SHAPES: dict[str, tuple[str, tuple[float, ...]]] = {
    "distractor_0": ("box", (0.03, 0.025, 0.025)),
    "distractor_1": ("capsule", (0.02, 0.025)),  # upright: 9 cm tall
    "distractor_2": ("sphere", (0.03,)),
    "distractor_3": ("ellipsoid", (0.04, 0.025, 0.02)),
}
DISTRACTOR_GEOMS = tuple(DISTRACTOR_SHAPES)
DISTRACTOR_RGB = (0.7, 0.7, 0.7)
PARKED_DEPTH = 0.3  # m under the table top
# ((x_min, y_min), (x_max, y_max)) of the table, world frame, that distractors are placed
# on: the workspace in front of the robot, seen whole (distractor tops included) by both
# shoulder cameras and the front camera (tests/test_tabletop_variations.py checks it),
# around every block, target and laptop position of the tasks.
DISTRACTOR_REGION = ((-0.2, -0.3), (0.3, 0.3))

# DisDP's camera order (0 left, 1 right, 2 wrist, 3 front), then the optional overhead.
CAMERA_ORDER = ("left_shoulder", "right_shoulder", robot.WRIST_CAMERA, "front")
OVERHEAD = "overhead"


def camera_names() -> tuple[str, ...]:
    """Every camera of the scene: the fixed ones and the wrist camera."""
    return tuple(FIXED_CAMERAS) + (robot.WRIST_CAMERA,)


def look_at_axes(pos: np.ndarray, target: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """MuJoCo camera ``xyaxes`` (image right, image up) looking from ``pos`` at ``target``.

    The camera looks along its -z axis; "up" is world +z projected onto the image,
    or world -x for a camera looking straight down (image top towards the robot).
    """
    forward = np.asarray(target, float) - np.asarray(pos, float)
    forward /= np.linalg.norm(forward)
    up_hint = np.array([0.0, 0.0, 1.0])
    if abs(forward @ up_hint) > 0.99:
        up_hint = np.array([-1.0, 0.0, 0.0])
    right = np.cross(forward, up_hint)
    right /= np.linalg.norm(right)
    return right, np.cross(right, forward)


def camera_xml(name: str) -> str:
    """The ``<camera>`` element of a fixed camera of ``FIXED_CAMERAS``."""
    pos, target = FIXED_CAMERAS[name]
    right, up = look_at_axes(np.asarray(pos), np.asarray(target))
    return (
        f'<camera name="{name}" pos="{robot.fmt(*pos)}" xyaxes="{robot.fmt(*right, *up)}" '
        f'fovy="{CAMERA_FOVY:g}"/>'
    )


def room_xml() -> str:
    """The room's body: a floor and four walls, planes facing into the room (visual only)."""
    (hx, hy), h = ROOM_HALF, ROOM_HEIGHT
    up, mid = np.array([0.0, 0.0, 1.0]), h / 2 - FLOOR_DEPTH  # wall centres' height
    # name -> (centre, normal into the room, half width along the wall)
    walls = {
        "wall_back": ((-hx, 0.0, mid), (1.0, 0.0, 0.0), hy),
        "wall_front": ((hx, 0.0, mid), (-1.0, 0.0, 0.0), hy),
        "wall_left": ((0.0, hy, mid), (0.0, -1.0, 0.0), hx),
        "wall_right": ((0.0, -hy, mid), (0.0, 1.0, 0.0), hx),
    }
    geoms = [
        f'<geom name="floor" type="plane" size="{robot.fmt(hx, hy)} 0.01" '
        f'pos="0 0 {-FLOOR_DEPTH:g}" group="2" material="floor"/>'
    ]
    for name in ROOM_GEOMS[1:]:
        pos, normal, width = walls[name]
        # A plane is seen from its local +z side: local x along the wall, local y up,
        # so z = x cross y is the normal.
        along = np.cross(up, normal)
        geoms.append(
            f'<geom name="{name}" type="plane" size="{robot.fmt(width, h / 2)} 0.01" '
            f'pos="{robot.fmt(*pos)}" xyaxes="{robot.fmt(*along, *up)}" group="2" '
            'material="wall"/>'
        )
    return f'<body name="{ROOM}">\n  ' + "\n  ".join(geoms) + "\n</body>"


def distractors_xml() -> str:
    """The spare distractor geoms' body, parked ``PARKED_DEPTH`` under the table centre."""
    geoms = []
    for i, (name, (gtype, size)) in enumerate(DISTRACTOR_SHAPES.items()):
        x = 0.1 * (i - (len(DISTRACTOR_SHAPES) - 1) / 2)  # side by side, 10 cm apart
        geoms.append(
            f'<geom name="{name}" type="{gtype}" size="{robot.fmt(*size)}" '
            f'pos="{robot.fmt(x, 0.0, -PARKED_DEPTH)}" group="{SPARE_GROUP}" material="distractor"/>'
        )
    return f'<body name="{DISTRACTORS}">\n  ' + "\n  ".join(geoms) + "\n</body>"


def assets_xml() -> str:
    """``<material>`` elements of the room and the distractors."""
    return (
        f'<material name="floor" rgba="{robot.fmt(*FLOOR_RGB)} 1"/>\n'
        f'<material name="wall" rgba="{robot.fmt(*WALL_RGB)} 1"/>\n'
        f'<material name="distractor" rgba="{robot.fmt(*DISTRACTOR_RGB)} 1"/>'
    )


def build_xml(task_assets: str, task_bodies: str) -> str:
    """The scene's MJCF with a task's ``<asset>`` elements and ``<worldbody>`` bodies,
    then the room and the distractors (so the robot's and the task's ids come first)."""
    return robot.build_xml(
        ROBOT_BASE,
        name="tabletop",
        table_half=TABLE_HALF,
        table_rgba="0.62 0.5 0.38 1",
        table_friction="0.5 0.005 0.0001",
        assets=assets_xml() + "\n" + task_assets,
        cameras="\n    ".join(camera_xml(n) for n in FIXED_CAMERAS),
        bodies="\n".join((task_bodies, room_xml(), distractors_xml())),
    )
