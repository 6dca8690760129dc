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

Collision: the table (a plane) and task objects use ``contype = conaffinity =
1``; the robot's hand box and finger pads ``contype`` 2, ``conaffinity`` 1
(``robot.py``), so they touch table and objects but not each other. Everything
else (mount, target patches, decor) is visual only. Solver options as
``robot.build_xml``'s (implicitfast, pyramidal cones, few iterations).
"""

from __future__ import annotations

import numpy as np

from envs.tabletop import robot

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
# DisDP's camera order (0 left, 1 right, 2 wrist, 3 front), then the optional overhead.
CAMERA_ORDER = ("left_shoulder", "right_shoulder", robot.WRIST_CAMERA, "front")
OVERHEAD = "overhead"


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


def build_xml(task_assets: str, task_bodies: str) -> str:
    """The scene's MJCF with a task's ``<asset>`` elements and ``<worldbody>`` bodies."""
    return robot.build_xml(
        ROBOT_BASE,
        name="tabletop",
        table_half=TABLE_HALF,
        table_rgba="0.62 0.5 0.38 1",
        table_friction="0.5 0.005 0.0001",
        assets=task_assets,
        cameras="\n    ".join(camera_xml(n) for n in FIXED_CAMERAS),
        bodies=task_bodies,
    )
