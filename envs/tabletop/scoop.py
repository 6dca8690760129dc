"""Scoop with spatula: RLBench's ``scoop_with_spatula`` as The Colosseum uses it, and its expert.

RLBench (James et al., RA-L 2020) and The Colosseum (Pumacay et al., 2024) put a
spatula and a small cube on the table; "scoop up the cube and lift it with the
spatula" succeeds once the cube sits on the spatula's head (a proximity sensor
there detects it) and has been lifted above a height. Here everything is
primitives: the spatula is a box handle (a crossbar the pads clamp front and back),
a narrow visual shaft, a flat box blade with a low lip across its back edge, and a
bevel, a thin box across the blade's front edge whose top face slopes from the
blade's top to ``bevel_depth`` below the table. The cube is a box with four rounded
bottom edges (capsules). The spatula lies nearest the robot, its blade pointing away
from it, the cube beyond.

Success: the cube centre lies over the spatula's head (the blade's rectangle and
the bevel in front of it, in the blade's frame), at the height of a cube resting
on the blade's top within ``rest_tol`` (in the blade's frame, so a tilted blade
counts), and at least ``lift_height`` above its resting height on the table; and,
RLBench's ``GraspedCondition`` (``must_hold``, added by the env from the gripper's
contacts: ``envs.tabletop.grasp``), the spatula is held.

Coordinates (``q``, the task's part of ``qpos``): the cube's free joint [7]
(position, quaternion), then the spatula's free joint [7] (its body origin is the
handle's centre, its x axis points from the handle to the blade), so the whole
scene is in ``qpos``.

The expert (``make_expert``, ``scoop_waypoint``) is a memoryless waypoint law: the
closed fingers push the cube over the bevel onto the blade of the lying spatula,
aiming at a pure-pursuit point on its axis (``push_target``), then the hand rises,
grasps the handle and lifts the loaded spatula level (its pitch following the
spatula's). The collision bits (21 pairs), the contact settings and why they are
what they are, and the expert's phases: ``docs/tabletop.md``, "Scoop with spatula";
the trials behind them and the earlier scooping expert: ``docs/results.md``, "the
scoop-with-spatula expert".
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import ClassVar

import jax
import jax.numpy as jnp
import numpy as np
from brax.envs.base import State
from brax.math import quat_to_3x3
from flax import struct

from envs.tabletop import expert as tabletop_expert
from envs.tabletop import robot
from envs.tabletop.geometry import (
    check_bounds,
    check_placement,
    check_ranges,
    grasp_yaw_in_reach,
    hand_yaw,
    place_layout,
    wrap_half_turn,
    yaw_of_quat,
    yaw_quat,
)

CUBE = "scoop_cube"  # body (free joint of the same name) and geom of the cube
SPATULA = "spatula"  # body (free joint of the same name) of the spatula
HANDLE = "spatula_handle"  # the spatula's handle geom, at its body's origin
NECK = "spatula_neck"  # visual geom from the handle to the blade
BLADE = "spatula_blade"  # the thin box blade the cube is scooped onto
BEVEL = "spatula_bevel"  # the wedge across the blade's front edge
LIP = "spatula_lip"  # low wall across the blade's back edge
SPATULA_GEOMS = (HANDLE, NECK, BLADE, BEVEL, LIP)
HANDLE_BIT = 8  # collision bit of the handle: the table's and the gripper's conaffinity miss it
BLADE_BIT = 4  # collision bit of the blade and bevel: only the cube's edges' conaffinity has it
LIP_BIT = 16  # collision bit of the lip: only the cube box's conaffinity has it
EDGE_RADIUS = 0.003  # m, the cube's rounded bottom edges (capsules) that meet the spatula
EDGE_GEOMS = tuple(f"scoop_cube_edge{i}" for i in range(4))
NECK_MASS = 0.005  # kg
LIP_MASS_RATIO = 0.2  # the lip's mass, of the blade's
BEVEL_MASS = 0.002  # kg
BEVEL_RIDGE = 0.0  # the bevel's back edge stands this far above the blade's top, m


def axis_angle_mat(axis: jax.Array, angle: jax.Array) -> jax.Array:
    """Rotation matrix [3, 3] by ``angle`` [] about the unit ``axis`` [3] (Rodrigues)."""
    k = jnp.asarray([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    return jnp.eye(3) + jnp.sin(angle) * k + (1.0 - jnp.cos(angle)) * (k @ k)


@struct.dataclass
class ScoopLayout:
    """One episode's placement.

    Attributes:
      cube_pose: [4] float32 cube (x, y, z, yaw) on the table, world frame, metres /
        radians.
      spatula_pose: [3] float32 spatula (x, y, yaw) lying on the table: the handle's
        centre and the yaw of the direction from the handle to the blade.
    """

    cube_pose: jax.Array
    spatula_pose: jax.Array


@dataclasses.dataclass(frozen=True)
class ScoopWithSpatula:
    """Scoop up the cube and lift it with the spatula.

    Attributes:
      cube_half: half side of the cube, metres.
      cube_mass: kg.
      cube_friction: sliding friction of the cube on the table (MuJoCo takes the larger
        of the two geoms' coefficients, the table's is 0.5); on the spatula, whose
        geoms have priority, ``blade_friction`` holds.
      cube_solref, cube_solimp: the contact softness of the cube's box (on the table),
        weighted ``solmix`` 10 to 1 against the table's: harder than MuJoCo's default,
        so the box's front edge does not sink into the table below the bevel's front
        edge (docs/tabletop.md).
      handle_half: half extents of the handle box (thickness along the spatula, width
        across it, height), metres; the pads close across its thickness (the gripper
        opens 8 cm).
      handle_mass: kg.
      handle_friction: sliding friction of the handle (the pads' 1 holds it).
      handle_torsion: torsional friction of the handle (``condim`` 4), metres.
      handle_solref, handle_solimp: the handle's contact softness (MuJoCo's solref
        and solimp; docs/tabletop.md), weighted ``solmix`` 10 to 1 against the other geom's.
      neck_length: the shaft, from the handle's front face to the blade's back edge,
        metres.
      blade_half: half extents of the blade box (length, width, thickness), metres.
      blade_mass: kg (the lip's is a fifth of it).
      blade_friction: sliding friction of the blade, bevel and lip (``priority`` 1:
        it is the cube's on the spatula and the blade's on the table).
      blade_solref, blade_solimp: contact softness of the blade and lip (priority: of
        their contacts with the cube and the table).
      bevel_solref, bevel_solimp: ... and of the bevel, harder, so the cube's edge
        sinks less into the slope.
      bevel_length: the bevel (a wedge across the blade's front edge, sloping from
        the blade's top down to ``bevel_depth`` below the table) reaches this far
        beyond the blade, metres.
      bevel_depth: metres (docs/tabletop.md).
      lip_height: the lip's height above the blade's top, metres.
      lip_half_thickness: metres.
      spatula_damping: viscous damping of the spatula's free joint (N s / m,
        N m s / rad), so a spatula knocked on the table comes to rest.
      rest_tol: success wants the cube centre within this of its height resting on
        the blade's top (in the blade's frame), metres.
      lift_height: ... and at least this above its resting height on the table, metres.
      cube_region_x, cube_region_y: (min, max) world x / y of the cube's centre.
      max_cube_yaw: cube yaw ~ U(-max_cube_yaw, max_cube_yaw), radians.
      spatula_region_x, spatula_region_y: (min, max) world x / y of the handle's
        centre, on the robot's side of the cube.
      max_spatula_yaw: spatula yaw ~ U(-max_spatula_yaw, max_spatula_yaw) (the blade
        pointing away from the robot), radians.
      cube_rgb, handle_rgb, blade_rgb: colours.
      placement: "whole" (RLBench's: the fixed layout, the cube at ``cube_offset`` and
        the handle's centre at ``spatula_offset`` along the base's x, the blade pointing
        at the cube, placed and turned as one, ``geometry.place_layout``) or
        "independent" (the earlier sampler: cube and spatula drawn on their own in the
        regions above).
      cube_offset, spatula_offset: x in the base frame of the cube centre and the
        handle's centre, metres.
      base_region_x, base_region_y: (min, max) world x / y of the layout's base, metres.
      base_yaw: (min, max) base yaw, radians (RLBench's default ``base_rotation_bounds``
        +-pi: ``scoop_with_spatula.py`` does not narrow it).
      solver_iterations: the constraint solver's iterations (and line-search
        iterations) in this task's scene (``env.build_mj_model``); the scene's default
        4 threw the cube off the bevel (docs/tabletop.md).
    """

    cube_half: float = 0.018
    cube_mass: float = 0.05
    cube_friction: float = 1.0
    cube_solref: tuple[float, float] = (0.005, 1.0)
    cube_solimp: tuple[float, float, float] = (0.95, 0.99, 0.001)
    handle_half: tuple[float, float, float] = (0.012, 0.03, 0.01)
    handle_mass: float = 0.06
    handle_friction: float = 1.0
    handle_torsion: float = 0.02
    handle_solref: tuple[float, float] = (0.005, 1.0)
    handle_solimp: tuple[float, float, float] = (0.9, 0.95, 0.001)
    neck_length: float = 0.06
    blade_half: tuple[float, float, float] = (0.045, 0.04, 0.002)
    blade_mass: float = 0.02
    blade_friction: float = 0.3
    blade_solref: tuple[float, float] = (0.02, 1.0)
    blade_solimp: tuple[float, float, float] = (0.9, 0.95, 0.001)
    bevel_solref: tuple[float, float] = (0.006, 1.0)
    bevel_solimp: tuple[float, float, float] = (0.95, 0.99, 0.001)
    bevel_length: float = 0.025
    bevel_depth: float = 0.002
    lip_height: float = 0.012
    lip_half_thickness: float = 0.003
    spatula_damping: float = 0.02
    rest_tol: float = 0.008
    lift_height: float = 0.05
    cube_region_x: tuple[float, float] = (0.11, 0.16)
    cube_region_y: tuple[float, float] = (-0.08, 0.08)
    max_cube_yaw: float = float(np.pi / 4)
    spatula_region_x: tuple[float, float] = (-0.16, -0.13)
    spatula_region_y: tuple[float, float] = (-0.04, 0.04)
    max_spatula_yaw: float = float(np.deg2rad(15.0))
    cube_rgb: tuple[float, float, float] = (0.85, 0.15, 0.12)
    handle_rgb: tuple[float, float, float] = (0.2, 0.2, 0.22)
    blade_rgb: tuple[float, float, float] = (0.75, 0.75, 0.78)
    solver_iterations: int = 10
    placement: str = "whole"
    cube_offset: float = 0.14
    spatula_offset: float = -0.14
    base_region_x: tuple[float, float] = (0.025, 0.045)
    base_region_y: tuple[float, float] = (-0.04, 0.04)
    base_yaw: tuple[float, float] = (-float(np.pi), float(np.pi))

    name: ClassVar[str] = "scoop_with_spatula"
    # The Colosseum's object colour targets
    # (colosseum/assets/configs/scoop_with_spatula.yaml, manip_obj_color / recv_obj_color:
    # spatula_visual / Cuboid), one tuple of our geoms per target shape, and its distractor
    # count (num_objects over its spawn boundaries).
    colosseum_parts: ClassVar[dict[str, tuple[tuple[str, ...], ...]]] = {
        "object": (SPATULA_GEOMS,),
        "receiver": ((CUBE,),),
    }
    colosseum_distractors: ClassVar[int] = 2
    # The Colosseum's physical factors of colosseum/assets/configs/scoop_with_spatula.yaml: factor ->
    # entries (roles of colosseum_parts, low, high, same draw), lab.suites COLOSSEUM_PHYSICS.
    colosseum_physics: ClassVar[
        dict[str, tuple[tuple[tuple[str, ...], float, float, bool], ...]]
    ] = {
        "receiver-size": ((("receiver",), 0.75, 1.5, False),),
        "object-friction": ((("receiver", "object"), 0.75, 1.0, True),),
        "object-mass": ((("receiver",), 1.0, 5.0, False), (("object",), 0.1, 1.0, False)),
    }
    colosseum_physics_left_out: ClassVar[dict[str, str]] = {
        "object-size": "the success check's blade frame (blade_centre, blade_top) is "
        "computed from the nominal spatula's dimensions on the host",
    }
    # Success constants that follow an object's size (envs.tabletop.env: field -> geom).
    size_fields: ClassVar[dict[str, str]] = {"cube_half": CUBE}
    # RLBench's ``GraspedCondition``: the spatula is held at success (``envs.tabletop.grasp``).
    must_hold: ClassVar[tuple[str, ...]] = (SPATULA,)
    nq: ClassVar[int] = 14  # cube free joint [7]; spatula free joint [7]

    def validate(self) -> None:
        """Raises ValueError on settings that cannot work."""
        for label, (lo, hi) in (
            ("cube_region_x", self.cube_region_x),
            ("cube_region_y", self.cube_region_y),
            ("spatula_region_x", self.spatula_region_x),
            ("spatula_region_y", self.spatula_region_y),
        ):
            if not lo < hi:
                raise ValueError(f"{label} must be (min, max) with min < max, got {(lo, hi)}")
        if not 0.01 <= self.cube_half <= 0.03:
            raise ValueError(f"cube_half must be in [0.01, 0.03] m, got {self.cube_half}")
        thick, width, height = self.handle_half
        if not (0.005 <= thick <= 0.03 and 0.01 <= width <= 0.05 and 0.005 <= height <= 0.02):
            raise ValueError(
                f"handle_half must be (thickness, width, height) with a thickness of 0.5-3 cm "
                f"(the pads close across it; the gripper opens 8 cm), a width of 1-5 cm and a "
                f"height of 0.5-2 cm, got {self.handle_half}"
            )
        bl, bw, bt = self.blade_half
        if not (2 * self.cube_half < min(bl, bw) and 0.0005 <= bt <= 0.005):
            raise ValueError(
                f"blade_half must be (length, width, thickness) longer and wider than the "
                f"cube's side {2 * self.cube_half} and 1-10 mm thick, got {self.blade_half}"
            )
        if not (2 * bt <= height and 0.0 < self.bevel_depth <= 0.005):
            raise ValueError(
                f"the blade must be no thicker than the handle and bevel_depth in (0, 5 mm], "
                f"got blade_half {self.blade_half}, bevel_depth {self.bevel_depth}"
            )
        if not 0.01 <= self.bevel_length <= 0.06:
            raise ValueError(f"bevel_length must be in [0.01, 0.06] m, got {self.bevel_length}")
        positive = (
            self.cube_mass,
            self.cube_friction,
            self.handle_mass,
            self.handle_friction,
            self.blade_mass,
            self.blade_friction,
            self.spatula_damping,
            self.lip_height,
            self.lip_half_thickness,
            self.rest_tol,
            self.lift_height,
            self.neck_length,
        )
        if min(positive) <= 0.0:
            raise ValueError(
                "the masses, frictions, spatula_damping, lip sizes, rest_tol, lift_height "
                "and neck_length must be positive"
            )
        if not 1 <= self.solver_iterations <= 100:
            raise ValueError(f"solver_iterations must be in [1, 100], got {self.solver_iterations}")
        robot.check_solref("cube_solref", self.cube_solref)
        robot.check_solref("handle_solref", self.handle_solref)
        if not 0.0 <= self.max_cube_yaw <= np.pi / 4 or not 0.0 <= self.max_spatula_yaw <= 0.5:
            raise ValueError(
                f"max_cube_yaw must be in [0, pi/4] and max_spatula_yaw in [0, 0.5], got "
                f"{self.max_cube_yaw}, {self.max_spatula_yaw}"
            )
        # The spatula's blade lies clear of the cube, on the robot's side of it.
        reach = self.spatula_region_x[1] + self.spatula_extent_x()
        cube_back = self.cube_region_x[0] - self.cube_half * np.sqrt(2.0)
        if reach >= cube_back - 0.01:
            raise ValueError(
                f"spatula_region_x must end {self.spatula_extent_x():.3f} m + 1 cm short of "
                f"the cube, got the blade's far corner at {reach:.3f} m, the cube's back at "
                f"{cube_back:.3f} m"
            )

        check_placement(self.placement, self.name)
        check_bounds("base_yaw", self.base_yaw)
        check_ranges(base_region_x=self.base_region_x, base_region_y=self.base_region_y)

    @property
    def instruction(self) -> str:
        """The language goal, RLBench's ``scoop_with_spatula`` description."""
        return "scoop up the cube and lift it with the spatula"

    # -- geometry (the spatula's body frame: origin at the handle's centre) -------------

    def blade_centre(self) -> np.ndarray:
        """The blade's centre [3] in the spatula's frame, metres."""
        hl, _, hh = self.handle_half
        bl, _, bt = self.blade_half
        return np.array([hl + self.neck_length + bl, 0.0, -hh + bt])

    def blade_top(self) -> float:
        """Height of the blade's top face in the spatula's frame, metres."""
        return float(self.blade_centre()[2] + self.blade_half[2])

    def blade_tip(self) -> np.ndarray:
        """The middle of the blade's top front edge [3] in the spatula's frame, metres."""
        return np.array([self.blade_centre()[0] + self.blade_half[0], 0.0, self.blade_top()])

    def bevel_front(self) -> np.ndarray:
        """The middle of the bevel's front edge [3] in the spatula's frame (``bevel_depth``
        below the table while the spatula lies flat), metres."""
        tip = self.blade_tip()
        return np.array([tip[0] + self.bevel_length, 0.0, -self.handle_half[2] - self.bevel_depth])

    def bevel_slope(self) -> float:
        """The bevel's slope below the blade's plane, radians."""
        tip, front = self.blade_tip(), self.bevel_front()
        return float(np.arctan2(tip[2] - front[2], front[0] - tip[0]))

    def grasp_point(self) -> np.ndarray:
        """Where the gripper holds the spatula [3], in its frame: the handle's centre."""
        return np.zeros(3)

    def spatula_extent_x(self) -> float:
        """How far the spatula reaches along x from the handle's centre at the largest
        yaw, metres (the blade's front corner)."""
        a = self.max_spatula_yaw
        return float(self.bevel_front()[0] * np.cos(a) + self.blade_half[1] * np.sin(a))

    def asset_xml(self) -> str:
        """``<material>`` elements of the cube and the spatula."""
        return (
            f'<material name="{CUBE}" rgba="{robot.fmt(*self.cube_rgb)} 1"/>\n'
            f'<material name="{HANDLE}" rgba="{robot.fmt(*self.handle_rgb)} 1"/>\n'
            f'<material name="{BLADE}" rgba="{robot.fmt(*self.blade_rgb)} 1"/>'
        )

    def _spatula_geoms(self) -> str:
        """The handle, neck (visual), blade, bevel and lip in the spatula's frame."""
        hl, hw, hh = self.handle_half
        bl, bw, bt = self.blade_half
        bc, top = self.blade_centre(), self.blade_top()
        lt, lh = self.lip_half_thickness, self.lip_height / 2
        back = bc[0] - bl  # the blade's back edge
        friction = (
            f'condim="3" friction="{self.blade_friction:.6g} 0.005 0.0001" '
            f'solref="{robot.fmt(*self.blade_solref)}" solimp="{robot.fmt(*self.blade_solimp)}" '
            'priority="1"'
        )
        # The blade touches the table and the cube; the bevel and lip the cube only.
        blade = f'contype="{BLADE_BIT}" conaffinity="1" group="0" {friction} material="{BLADE}"'
        lip = f'contype="{LIP_BIT}" conaffinity="0" group="0" {friction} material="{BLADE}"'
        stiff = friction.replace(
            f'solref="{robot.fmt(*self.blade_solref)}"', f'solref="{robot.fmt(*self.bevel_solref)}"'
        ).replace(
            f'solimp="{robot.fmt(*self.blade_solimp)}"', f'solimp="{robot.fmt(*self.bevel_solimp)}"'
        )
        bevel = f'contype="{BLADE_BIT}" conaffinity="0" group="0" {stiff} material="{BLADE}"'
        # The bevel: a box turned nose down by its slope about the spatula's y axis, its
        # top face from the blade's top front edge to the bevel's front edge.
        tip, front, slope = self.blade_tip(), self.bevel_front(), self.bevel_slope()
        # The slope runs on behind the blade's front edge until BEVEL_RIDGE above its top:
        # a cube edge pressed a little into the slope then drops onto the blade's top
        # instead of meeting its front face (a step, whose contact pushes the cube away).
        along = (front - tip) / np.linalg.norm(front - tip)
        back_top = tip - BEVEL_RIDGE / np.sin(slope) * along
        normal = np.array([np.sin(slope), 0.0, np.cos(slope)])
        bevel_pos = (back_top + front) / 2 - bt * normal
        bevel_half = (np.linalg.norm(front - back_top) / 2, bw, bt)
        bevel_quat = (np.cos(slope / 2), 0.0, np.sin(slope / 2), 0.0)
        # The neck, a narrow shaft, rises from the blade's top to halfway up the handle.
        neck_half = (self.neck_length / 2, 0.006, (0.5 * hh - top) / 2)
        return "\n  ".join(
            [
                f'<geom name="{HANDLE}" type="box" size="{robot.fmt(*self.handle_half)}" '
                f'mass="{self.handle_mass:.6g}" contype="{HANDLE_BIT}" '
                f'conaffinity="{1 | robot.GRIPPER_BIT}" group="0" condim="4" '
                f'friction="{self.handle_friction:.6g} {self.handle_torsion:.6g} 0.0001" '
                f'solref="{robot.fmt(*self.handle_solref)}" '
                f'solimp="{robot.fmt(*self.handle_solimp)}" solmix="10" material="{HANDLE}"/>',
                f'<geom name="{NECK}" type="box" size="{robot.fmt(*neck_half)}" '
                f'pos="{robot.fmt(hl + self.neck_length / 2, 0, (0.5 * hh + top) / 2)}" '
                f'mass="{NECK_MASS:g}" material="{HANDLE}"/>',
                f'<geom name="{BLADE}" type="box" size="{robot.fmt(bl, bw, bt)}" '
                f'pos="{robot.fmt(*bc)}" mass="{self.blade_mass:.6g}" {blade}/>',
                f'<geom name="{BEVEL}" type="box" size="{robot.fmt(*bevel_half)}" '
                f'pos="{robot.fmt(*bevel_pos)}" quat="{robot.fmt(*bevel_quat)}" '
                f'mass="{BEVEL_MASS:g}" {bevel}/>',
                f'<geom name="{LIP}" type="box" size="{robot.fmt(lt, bw, lh)}" '
                f'pos="{robot.fmt(back + lt, 0, top + lh)}" '
                f'mass="{LIP_MASS_RATIO * self.blade_mass:.6g}" {lip}/>',
            ]
        )

    def body_xml(self) -> str:
        """The cube (its box and the rounded bottom edges that meet the spatula) and the
        spatula (free bodies)."""
        h, r = self.cube_half, EDGE_RADIUS
        c = h - r  # the edges' axes, inset by their radius
        edges = ((-c, -c, c, -c), (-c, c, c, c), (-c, -c, -c, c), (c, -c, c, c))
        edge_xml = "\n  ".join(
            f'<geom name="{EDGE_GEOMS[i]}" type="capsule" size="{r:g}" '
            f'fromto="{robot.fmt(x0, y0, r - h, x1, y1, r - h)}" mass="0" contype="0" '
            f'conaffinity="{BLADE_BIT}" group="3" condim="3" rgba="0 0 0 0"/>'
            for i, (x0, y0, x1, y1) in enumerate(edges)
        )
        return f"""
<body name="{CUBE}" pos="0 0 {h:.6g}">
  <freejoint name="{CUBE}"/>
  <geom name="{CUBE}" type="box" size="{robot.fmt(h, h, h)}" mass="{self.cube_mass:.6g}"
        contype="0" conaffinity="{1 | robot.GRIPPER_BIT | LIP_BIT}" group="0" condim="3"
        friction="{self.cube_friction:.6g} 0.005 0.0001"
        solref="{robot.fmt(*self.cube_solref)}" solimp="{robot.fmt(*self.cube_solimp)}"
        solmix="10" material="{CUBE}"/>
  {edge_xml}
</body>
<body name="{SPATULA}" pos="0 0 {self.handle_half[2]:.6g}">
  <joint name="{SPATULA}" type="free" damping="{self.spatula_damping:.6g}"/>
  {self._spatula_geoms()}
</body>"""

    # -- layout, poses, success ---------------------------------------------------------

    def sample_layout(self, key: jax.Array) -> ScoopLayout:
        """A random layout (``placement``): RLBench's, cube and spatula placed and turned
        as one (``geometry.place_layout``), or the earlier independent draws
        (``sample_independent``)."""
        if self.placement == "independent":
            return self.sample_independent(key)
        pieces = jnp.asarray([[self.cube_offset, 0.0, 0.0], [self.spatula_offset, 0.0, 0.0]])
        (cube, spatula), _ = place_layout(
            key, pieces, self.base_region_x, self.base_region_y, self.base_yaw
        )
        return ScoopLayout(
            cube_pose=jnp.concatenate([cube[:2], jnp.full((1,), self.cube_half), cube[2:]]),
            spatula_pose=spatula,
        )

    def sample_independent(self, key: jax.Array) -> ScoopLayout:
        """The earlier layout: cube xy ~ U(cube region), yaw ~ U(+-max_cube_yaw); handle
        centre ~ U(spatula region), yaw ~ U(+-max_spatula_yaw). The regions are apart
        (``validate``), so no draw overlaps."""
        k_cube, k_cube_yaw, k_spatula, k_yaw = jax.random.split(key, 4)

        def uniform(k, rx, ry):
            lo = jnp.asarray([rx[0], ry[0]], jnp.float32)
            hi = jnp.asarray([rx[1], ry[1]], jnp.float32)
            return jax.random.uniform(k, (2,), minval=lo, maxval=hi)

        cube_xy = uniform(k_cube, self.cube_region_x, self.cube_region_y)
        m = self.max_cube_yaw
        cube_yaw = jax.random.uniform(k_cube_yaw, (1,), minval=-m, maxval=m)
        spatula_xy = uniform(k_spatula, self.spatula_region_x, self.spatula_region_y)
        m = self.max_spatula_yaw
        spatula_yaw = jax.random.uniform(k_yaw, (1,), minval=-m, maxval=m)
        cube_z = jnp.full((1,), self.cube_half, jnp.float32)
        return ScoopLayout(
            cube_pose=jnp.concatenate([cube_xy, cube_z, cube_yaw]),
            spatula_pose=jnp.concatenate([spatula_xy, spatula_yaw]),
        )

    def layout_qpos(self, layout: ScoopLayout) -> jax.Array:
        """The task's ``q`` [14] at rest in ``layout``: cube position and yaw quaternion,
        then the handle's centre (lying on the table) and the spatula's yaw quaternion."""
        cube, spatula = layout.cube_pose, layout.spatula_pose
        z = jnp.full((1,), self.handle_half[2], jnp.float32)
        return jnp.concatenate([cube[:3], yaw_quat(cube[3]), spatula[:2], z, yaw_quat(spatula[2])])

    def cube_in_blade(self, q: jax.Array) -> jax.Array:
        """The cube centre [3] in the blade's frame: from the blade's top centre, along
        the spatula's axes (x towards the tip, z normal to the top face)."""
        rot = quat_to_3x3(q[10:14])
        top = jnp.asarray(self.blade_centre(), q.dtype).at[2].set(self.blade_top())
        return rot.T @ (q[:3] - q[7:10]) - top

    def on_blade(self, q: jax.Array) -> jax.Array:
        """Whether the cube centre lies over the blade's rectangle at the height of a
        cube resting on its top (``rest_tol``), in the blade's frame."""
        local = self.cube_in_blade(q)
        bl, bw, _ = self.blade_half
        over = (local[0] >= -bl) & (local[0] <= bl + self.bevel_length) & (jnp.abs(local[1]) <= bw)
        return over & (jnp.abs(local[2] - self.cube_half) < self.rest_tol)

    def object_pose(self, q: jax.Array) -> jax.Array:
        """Cube (x, y, z, yaw) [4]."""
        return jnp.concatenate([q[:3], yaw_of_quat(q[3:7])[None]])

    def target_pose(self, q: jax.Array) -> jax.Array:
        """Where the cube centre rests on the blade's centre [4], with the spatula's yaw."""
        rot = quat_to_3x3(q[10:14])
        local = jnp.asarray(self.blade_centre(), q.dtype)
        local = local.at[2].set(self.blade_top() + self.cube_half)
        return jnp.concatenate([q[7:10] + rot @ local, yaw_of_quat(q[10:14])[None]])

    def success(self, q: jax.Array) -> jax.Array:
        """1.0 when the cube rests on the blade (``on_blade``) with its centre at least
        ``lift_height`` above its resting height on the table, else 0.0."""
        lifted = q[2] - self.cube_half >= self.lift_height
        return (self.on_blade(q) & lifted).astype(jnp.float32)

    def reward(self, success: jax.Array) -> jax.Array:
        """Sparse success reward, as RLBench's: 1 on a success state, else 0."""
        return success


@dataclasses.dataclass(frozen=True)
class ExpertConfig(tabletop_expert.GraspConfig):
    """The grasp phases' settings (``tabletop_expert.GraspConfig``), the push of the cube
    onto the blade (``push``, the push law of ``envs.tabletop.expert``) and the lift.

    Attributes:
      grasp_offset: as ``GraspConfig``'s, the TCP 4 mm above the handle's centre (the
        pads' tips 5 mm above the table).
      squeeze: as ``GraspConfig``'s, below the handle's 2.4 cm thickness (shut on
        nothing, the opening is 0).
      yaw_tol: the hand descends onto the handle once turned within this of a quarter
        turn from the spatula, radians.
      pitch_gain: while the spatula is held the hand turns by this fraction of the
        spatula's pitch error a step.
      push: the push law's settings (``envs.tabletop.expert.ExpertConfig``): the
        closed fingers push the cube at ``push_speed`` a step.
      inset: the cube is pushed to the blade's centre moved this far towards the
        handle (less load on the grasp's pitch), metres.
      lookahead: the push aims at the point of the spatula's axis this much nearer
        the handle than the cube (no nearer than the goal), metres.
      rise_height: after the push the TCP rises straight up to this before it turns
        to the handle, the fingers still closed, metres.
      carry_tol: the cube counts as on the blade while its centre is within this of its
        height resting on the blade (in the blade's frame), metres.
      lift_speed: the loaded blade rises at most this a step, metres.
      lift_clearance: the cube is lifted this far above ``lift_height``, metres.
    """

    grasp_offset: float = 0.004
    squeeze: float = 0.014
    yaw_tol: float = 0.06
    pitch_gain: float = 0.5
    push: tabletop_expert.ExpertConfig = tabletop_expert.ExpertConfig(push_speed=0.008)
    inset: float = 0.018
    lookahead: float = 0.1
    rise_height: float = 0.06
    carry_tol: float = 0.012
    lift_speed: float = 0.008
    lift_clearance: float = 0.02


def spatula_frame(
    task: ScoopWithSpatula, q: jax.Array
) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array]:
    """The blade's top front edge's middle ``tip`` [3], the bevel's front edge's middle
    ``front`` [3], the spatula's horizontal direction ``d`` [2] (handle to blade, unit)
    and its pitch [] (nose down > 0)."""
    pos, rot = q[7:10], quat_to_3x3(q[10:14])
    tip = pos + rot @ jnp.asarray(task.blade_tip(), q.dtype)
    front = pos + rot @ jnp.asarray(task.bevel_front(), q.dtype)
    axis = rot[:2, 0]
    d = axis / jnp.maximum(jnp.linalg.norm(axis), 1e-6)
    pitch = jnp.arctan2(-rot[2, 0], jnp.linalg.norm(axis))
    return tip, front, d, pitch


def cube_on_blade(task: ScoopWithSpatula, q: jax.Array, cfg: ExpertConfig) -> tuple:
    """Whether the cube rests on the blade (its centre over the blade's rectangle,
    within ``carry_tol`` of its resting height, in the blade's frame) and whether it
    lies well inside it (its whole footprint on the blade: the centre at least a half
    side from the blade's front and side edges), both []."""
    local, h = task.cube_in_blade(q), task.cube_half
    bl, bw, _ = task.blade_half
    on = (local[0] > -bl) & (local[0] < bl) & (jnp.abs(local[1]) < bw)
    on = on & (jnp.abs(local[2] - h) < cfg.carry_tol)
    inside = (local[0] < bl - h) & (jnp.abs(local[1]) < bw - h)
    return on, on & inside


def push_target(task: ScoopWithSpatula, q: jax.Array, cfg: ExpertConfig) -> jax.Array:
    """Where the push law drives the cube [2]: a pure-pursuit point on the spatula's axis.

    With ``g`` the goal (the blade's centre, ``inset`` nearer the handle), ``d`` the
    spatula's horizontal direction and ``a`` the cube's distance ahead of ``g`` along
    it, the target is ``g + max(a - lookahead, 0) d``: the cube closes on the axis as it
    comes, so it meets the bevel head on, square to the blade's front edge, rather than
    at a corner (aimed straight at ``g`` from up to 12 cm aside, 5 of 32 cubes missed
    the blade's side; docs/results.md)."""
    rot = quat_to_3x3(q[10:14])
    goal_local = jnp.asarray(task.blade_centre(), q.dtype) - jnp.asarray([cfg.inset, 0.0, 0.0])
    goal = (q[7:10] + rot @ goal_local)[:2]
    _, _, d, _ = spatula_frame(task, q)
    ahead = (q[:2] - goal) @ d
    return goal + jnp.maximum(ahead - cfg.lookahead, 0.0) * d


def _lift_waypoint(
    task: ScoopWithSpatula, tcp: jax.Array, q: jax.Array, cfg: ExpertConfig
) -> jax.Array:
    """Desired TCP position [3] with the loaded spatula held: straight up, at most
    ``lift_speed`` a step, until the cube is ``lift_clearance`` above ``lift_height``
    (lowered back to it from higher). Waypoints are for the blade's top front edge, the
    TCP keeping its offset from it (slip and the pitch's turn included)."""
    tip, _, _, _ = spatula_frame(task, q)
    h = task.cube_half
    lift_z = tip[2] + (h + task.lift_height + cfg.lift_clearance - q[2])
    lift_z = jnp.minimum(lift_z, tip[2] + cfg.lift_speed)
    return jnp.concatenate([tip[:2], lift_z[None]]) + (tcp - tip)


def scoop_waypoint(
    task: ScoopWithSpatula,
    tcp: jax.Array,
    width: jax.Array,
    yaw: jax.Array,
    q: jax.Array,
    cfg: ExpertConfig,
) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array]:
    """Desired TCP position [3], gripper command [] (-1 closed, +1 open), hand yaw []
    and whether the spatula is held. Phases, read off the state:

    1. Spatula held, the cube on the blade: lift (``_lift_waypoint``).
    2. Held, the cube off the blade (it slid off): lower the spatula straight down and
       let go once its handle is back on the table, so the push starts again.
    3. Not held, the cube not yet well inside the blade (``cube_on_blade``): push it
       there with the closed fingers (``envs.tabletop.expert``'s push law towards
       ``push_target``), the spatula lying on the table. The gripper passes through the
       blade (they do not collide) and touches the cube's box, the handle and the table.
    4. Not held, the cube inside: rise straight up to ``rise_height`` if low beside the
       cube (opening the pads there kicked the cube off), fingers closed; then the grasp
       phases of ``grasp_waypoint`` on the handle's centre, the hand a quarter turn from
       the spatula so the pads close across the handle's thickness; it waits above the
       handle until turned within ``yaw_tol``.

    The hand keeps the grasp's yaw from the start (it turns while it travels and
    pushes), so nothing waits for the quarter turn after the push.
    """
    grasp = q[7:10] + quat_to_3x3(q[10:14]) @ jnp.asarray(task.grasp_point(), q.dtype)
    phi = yaw_of_quat(q[10:14])
    # At rest the pads close along world y: they close along the spatula (across the
    # handle's thickness) a quarter turn from its yaw, the one in reach of the wrist.
    grasp_yaw = grasp_yaw_in_reach(phi + np.pi / 2)
    r = task.handle_half[0]
    held = tabletop_expert.holding(tcp, grasp, width, r, cfg)
    on, inside = cube_on_blade(task, q, cfg)
    # 1-2: held.
    lift = _lift_waypoint(task, tcp, q, cfg)
    handle_down = q[9] < task.handle_half[2] + 0.005
    lower = tcp.at[2].add(-cfg.lift_speed)
    held_way = jnp.where(on, lift, lower)
    held_grip = jnp.where(on | ~handle_down, -1.0, 1.0)
    # 3: push.
    push_way = tabletop_expert.push_waypoint(tcp, q[:2], push_target(task, q, cfg), cfg.push)
    # 4: rise, then grasp.
    beside = jnp.linalg.norm(tcp[:2] - q[:2]) < 0.05
    rising = beside & (tcp[2] < cfg.rise_height - 0.01)
    rise = jnp.concatenate([tcp[:2], jnp.asarray([cfg.rise_height])])
    grasp_way, grasp_grip = tabletop_expert.grasp_waypoint(tcp, grasp, width, tcp, r, cfg)
    above = grasp + jnp.asarray([0.0, 0.0, cfg.grasp_offset + cfg.approach_height])
    turning = (grasp_grip > 0.0) & (jnp.abs(wrap_half_turn(yaw - grasp_yaw)) > cfg.yaw_tol)
    grasp_way = jnp.where(turning, above, grasp_way)
    free_way = jnp.where(inside, jnp.where(rising, rise, grasp_way), push_way)
    free_grip = jnp.where(inside & ~rising, grasp_grip, -1.0)
    way = jnp.where(held, held_way, free_way)
    grip = jnp.where(held, held_grip, free_grip)
    return way, grip, jnp.where(held, yaw, grasp_yaw), held


def hand_pitch(mat: jax.Array, direction: jax.Array) -> jax.Array:
    """The hand's pitch [] about the horizontal axis normal to ``direction`` [2] (nose
    down > 0: the approach axis, straight down at rest, tipped towards ``direction``),
    from the TCP's rotation ``mat`` [3, 3]."""
    approach = mat[:, 2]
    return jnp.arctan2(-(approach[:2] @ direction), -approach[2])


def pitched_action(
    env,
    data,
    way: jax.Array,
    gain: float,
    gripper: jax.Array,
    yaw: jax.Array,
    pitch: jax.Array,
    direction: jax.Array,
) -> jax.Array:
    """Action [7] moving the TCP towards ``way`` [3] with the hand at the rest pose's
    orientation turned by ``yaw`` about world z and then by ``pitch`` about the
    horizontal axis normal to ``direction`` [2] (positive: ``direction`` tips down), as
    ``tabletop_expert.waypoint_action`` (``clip(gain x error / scale)``)."""
    ctrl = env.controller
    tcp = data.site_xpos[env.ids.tcp_site]
    mat = data.site_xmat[env.ids.tcp_site]
    rest_rot = robot.panda_fk_dh(jnp.asarray(robot.REST_Q), tcp=True)[:3, :3]
    turned = robot.euler_to_mat(jnp.stack([0.0 * yaw, 0.0 * yaw, yaw])) @ rest_rot
    # z x d: a positive turn about it takes d downwards.
    axis = jnp.stack([-direction[1], direction[0], 0.0 * pitch])
    target = axis_angle_mat(axis, pitch) @ turned
    dpos = gain * (way - tcp) / ctrl.pos_scale
    drot = gain * robot.rotation_log(target @ mat.T) / ctrl.rot_scale
    return jnp.clip(jnp.concatenate([dpos, drot, gripper[None]]), -1.0, 1.0)


def make_expert(env, config: ExpertConfig | None = None) -> Callable[[State, jax.Array], jax.Array]:
    """The expert ``(state, key) -> action [7]`` for a scoop-with-spatula ``Tabletop`` env
    (key unused): ``scoop_waypoint`` from the TCP, the hand's yaw, the finger opening
    and the task's ``qpos``, through ``pitched_action``. While the spatula is held the
    hand's pitch target is its current pitch less ``pitch_gain`` times the spatula's
    pitch, so a spatula turned in the hand is still brought level; otherwise the hand
    points straight down."""
    cfg = config or ExpertConfig()

    def expert(state: State, key: jax.Array) -> jax.Array:
        del key  # deterministic
        data = state.pipeline_state
        tcp = data.site_xpos[env.ids.tcp_site]
        mat = data.site_xmat[env.ids.tcp_site]
        yaw = hand_yaw(mat)
        width = data.qpos[np.asarray(env.ids.finger_qpos)].sum()
        q = env.task_q(data.qpos)
        way, grip, yaw_to, held = scoop_waypoint(env.task, tcp, width, yaw, q, cfg)
        _, _, direction, spatula_pitch = spatula_frame(env.task, q)
        # Half the spatula's pitch error per step: a full correction rings (the spatula
        # lags the hand's turn in the grasp).
        correction = -cfg.pitch_gain * spatula_pitch
        hand_to = jnp.where(held, hand_pitch(mat, direction) + correction, 0.0)
        return pitched_action(env, data, way, cfg.gain, grip, yaw_to, hand_to, direction)

    return expert
