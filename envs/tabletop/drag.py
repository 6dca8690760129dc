"""Reach and drag: RLBench's ``reach_and_drag`` as The Colosseum uses it, and its expert.

RLBench (James et al., RA-L 2020) and The Colosseum (Pumacay et al., 2024) put a
long thin stick, a cube and a coloured target square on the table; "use the
stick to drag the cube onto the red target" succeeds once the cube lies on the
target (a proximity sensor over the patch detects it; RLBench's variation 0 is
red; its 20 variations are the target colours of RLBench's ``rlbench/const.py``
``colors`` list, ``COLORS`` here). Here everything is primitives: the stick is a capsule lying on the table,
the cube a box, the target a thin visual box. The target lies between the cube
and the robot, so the stick has to reach past the cube and drag it back.

Success: the cube centre lies within the target square (``target_half`` of its
centre along x and y) and the cube rests on the table, as ``SlideBlockToTarget``
measures it.

Variation: the target's colour, drawn per episode from the layout key or fixed by
``variation``, the index kept in ``q`` (``envs.tabletop.variation``); the env sets
the target's colour in the episode's render variation (``episode_look``), and the
episode's instruction is one of RLBench's four paraphrases naming the colour
(``instructions``). Success and the expert do not depend on it.

Coordinates (``q``, the task's part of ``qpos``): the cube's free joint [7]
(position, quaternion), the stick's free joint [7], then the target's x and y on
two slide joints from the table origin (``tasks.SlideBlockToTarget`` does the
same), so the whole scene is in ``qpos``; last the variation index.

Collision: the stick touches the table, the gripper (hand box and pads) and the
cube; the cube touches the table and the stick only (``contype`` 0,
``conaffinity`` 1: the gripper's ``contype`` 2 misses it), so the gripper cannot
push the cube itself and only the stick moves it; the target patch touches
nothing. The task adds ``1 + 3 + 1`` stick pairs and the cube's table pair to the
gripper-table pairs of every scene: 9 pairs in all.

Grasping: as ``BasketballInHoop``'s ball, the stick has a stiffer, harder contact
than MuJoCo's default (``stick_solref``, ``stick_solimp``, weighted by ``solmix``
10 to 1), so it does not slide between the closed pads while it drags the cube
(``docs/tabletop.md`` has the numbers); the cube's contacts keep
MuJoCo's default softness (``CUBE_SOLMIX``). RLBench grasps its stick by one end;
here the gripper holds it at its middle, so gravity puts no torque on the grasp
(a capsule held between two pads pivots about the pads' common normal against
their friction only), and the cube meets the stick ``reach`` out along one half,
clear of the pads.

``object_pose`` is the cube (centre and yaw); ``target_pose`` is the cube centre
resting on the target's centre (yaw 0; any yaw succeeds).

The expert (``make_expert``) is a memoryless waypoint law: the grasp phases of
``envs.tabletop.expert.grasp_waypoint`` on the stick's middle, the hand turned
(``waypoint_action``'s yaw) so the finger pads close across the stick; once
held, the push law of ``envs.tabletop.expert`` with the stick as the pusher
(lift, carry above the approach point behind the cube, lower, drag along the
cube-to-target line), the stick turned normal to that line so it drags the cube
by a face like a rake.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import ClassVar

import jax
import jax.numpy as jnp
import numpy as np
from brax.envs.base import State
from flax import struct

from envs.tabletop import expert as tabletop_expert
from envs.tabletop import robot
from envs.tabletop import variation as variation_lib
from envs.tabletop.geometry import (
    check_bounds,
    check_placement,
    check_ranges,
    grasp_yaw_in_reach,
    place_layout,
    wrap_half_turn,
    yaw_quat,
)

CUBE = "cube"  # body (free joint of the same name) and geom of the dragged cube
STICK = "stick"  # body (free joint of the same name) and geom of the stick
TARGET = "drag_target"  # body and geom of the target patch, on slide joints TARGET_JOINTS
TARGET_JOINTS = ("drag_target_x", "drag_target_y")
# RLBench's ``rlbench/const.py`` ``colors``, in its order (variation k is COLORS[k]).
COLORS: tuple[tuple[str, tuple[float, float, float]], ...] = (
    ("red", (1.0, 0.0, 0.0)),
    ("maroon", (0.5, 0.0, 0.0)),
    ("lime", (0.0, 1.0, 0.0)),
    ("green", (0.0, 0.5, 0.0)),
    ("blue", (0.0, 0.0, 1.0)),
    ("navy", (0.0, 0.0, 0.5)),
    ("yellow", (1.0, 1.0, 0.0)),
    ("cyan", (0.0, 1.0, 1.0)),
    ("magenta", (1.0, 0.0, 1.0)),
    ("silver", (0.75, 0.75, 0.75)),
    ("gray", (0.5, 0.5, 0.5)),
    ("orange", (1.0, 0.5, 0.0)),
    ("olive", (0.5, 0.5, 0.0)),
    ("purple", (0.5, 0.0, 0.5)),
    ("teal", (0.0, 0.5, 0.5)),
    ("azure", (0.0, 0.5, 1.0)),
    ("violet", (0.5, 0.0, 1.0)),
    ("rose", (1.0, 0.0, 0.5)),
    ("black", (0.0, 0.0, 0.0)),
    ("white", (1.0, 1.0, 1.0)),
)
# The cube's solmix: its own (MuJoCo's default) contact softness prevails against the
# stick's stiff one (solmix 10). With the stick's softness on their contact, one cube
# in 8 expert episodes was thrown off the table as the lowered stick met its corner.
CUBE_SOLMIX = 100.0


def stick_axis(quat: jax.Array) -> jax.Array:
    """The stick's axis [3] (its body's x axis) in the world, from its quaternion [4]."""
    w, x, y, z = quat[0], quat[1], quat[2], quat[3]
    return jnp.stack([1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y + w * z), 2.0 * (x * z - w * y)])


@struct.dataclass
class DragLayout:
    """One episode's placement.

    Attributes:
      cube_pose: [4] float32 cube (x, y, z, yaw), world frame, metres / radians.
      stick_pose: [3] float32 stick (x, y, yaw) lying on the table; yaw is that of its axis.
      target_pos: [3] float32 centre of the target patch on the table.
    """

    cube_pose: jax.Array
    stick_pose: jax.Array
    target_pos: jax.Array
    variation: jax.Array  # [] float32 index of the target colour in COLORS


@dataclasses.dataclass(frozen=True)
class ReachAndDrag:
    """Use the stick to drag the cube onto the target.

    Attributes:
      cube_half: half side of the cube, metres.
      cube_mass: kg.
      cube_friction: sliding friction of the cube (against the table's 0.5 and the
        stick's: MuJoCo takes the larger of two geoms' coefficients).
      stick_length: end to end, metres (RLBench's stick is about 36 cm).
      stick_radius: metres (a 2 cm thick stick, RLBench's is 1.3 cm square).
      stick_mass: kg.
      stick_friction: sliding friction of the stick (the pads' 1 holds it).
      stick_solref, stick_solimp: the stick's contact softness (MuJoCo's solref
        (timeconst, dampratio) and solimp (dmin, dmax, width)), weighted ``solmix`` 10
        to 1 against the other geom's. Stiffer than MuJoCo's defaults, which let the
        held stick slide along its axis between the pads; softer than the basketball's,
        which threw the cube off the table (the trials: ``docs/tabletop.md``, "Grasping
        in MJX").
      stick_damping: viscous damping of the stick's free joint (N s / m, N m s / rad),
        so a stick knocked on the table comes to rest (condim 3 has no rolling
        resistance).
      target_half: half side of the square target patch, metres; success is the cube
        centre inside it.
      target_region_x, target_region_y: (min, max) world x / y of the target centre.
      offset_x, offset_y: (min, max) of the cube centre's offset from the target's
        along x (away from the robot) and y, metres: the drag is 10-14 cm long.
      max_cube_yaw: cube yaw ~ U(-max_cube_yaw, max_cube_yaw), radians.
      stick_region_x, stick_region_y: (min, max) world x / y of the stick's middle,
        between the robot and the target.
      max_stick_yaw: stick yaw ~ pi/2 + U(-max_stick_yaw, max_stick_yaw) (across the
        robot's line of sight), radians.
      cube_rgb, stick_rgb: colours (the target's is the variation's, ``COLORS``).
      variation: the target colour, an index into ``COLORS``; -1 draws it per episode
        (``envs.tabletop.variation``).
      placement: "whole" (RLBench's: the fixed layout, target at ``target_offset``, cube
        at ``cube_offset`` and the stick's middle at ``stick_offset`` along the base's x,
        the stick across it, placed and turned as one, ``geometry.place_layout``) or
        "independent" (the earlier sampler: target, cube and stick drawn on their own in
        the regions above).
      target_offset, cube_offset, stick_offset: x in the base frame of the target
        centre, the cube centre and the stick's middle, metres.
      base_region_x, base_region_y: (min, max) world x / y of the layout's base, metres.
      base_yaw: (min, max) base yaw, radians (RLBench's default ``base_rotation_bounds``
        +-pi: ``reach_and_drag.py`` does not narrow it).
    """

    cube_half: float = 0.025
    cube_mass: float = 0.1
    cube_friction: float = 0.4
    stick_length: float = 0.3
    stick_radius: float = 0.01
    stick_mass: float = 0.05
    stick_friction: float = 0.4
    stick_solref: tuple[float, float] = (0.008, 1.0)
    stick_solimp: tuple[float, float, float] = (0.99, 0.999, 0.001)
    stick_damping: float = 0.02
    target_half: float = 0.05
    target_region_x: tuple[float, float] = (-0.02, 0.04)
    target_region_y: tuple[float, float] = (-0.08, 0.08)
    offset_x: tuple[float, float] = (0.1, 0.14)
    offset_y: tuple[float, float] = (-0.05, 0.05)
    max_cube_yaw: float = float(np.pi / 4)
    stick_region_x: tuple[float, float] = (-0.15, -0.12)
    stick_region_y: tuple[float, float] = (-0.04, 0.04)
    max_stick_yaw: float = float(np.deg2rad(10.0))
    cube_rgb: tuple[float, float, float] = (0.2, 0.4, 0.85)
    stick_rgb: tuple[float, float, float] = (0.9, 0.75, 0.15)
    variation: int = -1
    placement: str = "whole"
    target_offset: float = 0.005
    cube_offset: float = 0.125
    stick_offset: float = -0.14
    base_region_x: tuple[float, float] = (0.03, 0.05)
    base_region_y: tuple[float, float] = (-0.05, 0.05)
    base_yaw: tuple[float, float] = (-float(np.pi), float(np.pi))

    name: ClassVar[str] = "reach_and_drag"
    # The Colosseum's object colour targets (colosseum/assets/configs/reach_and_drag.yaml,
    # manip_obj_color / recv_obj_color: stick / cube), one tuple of our geoms per target
    # shape, and its distractor count (num_objects over its spawn boundaries).
    colosseum_parts: ClassVar[dict[str, tuple[tuple[str, ...], ...]]] = {
        "object": ((STICK,),),
        "receiver": ((CUBE,),),
    }
    colosseum_distractors: ClassVar[int] = 2
    # The Colosseum's physical factors of colosseum/assets/configs/reach_and_drag.yaml: factor ->
    # entries (roles of colosseum_parts, low, high, same draw), lab.suites COLOSSEUM_PHYSICS.
    colosseum_physics: ClassVar[
        dict[str, tuple[tuple[tuple[str, ...], float, float, bool], ...]]
    ] = {
        "object-size": ((("object",), 0.8, 1.1, False),),
        "receiver-size": ((("receiver",), 0.5, 1.0, False),),
        "object-friction": ((("receiver",), 0.75, 1.0, True),),
        "object-mass": ((("receiver",), 0.5, 2.5, False),),
    }
    # Success constants that follow an object's size (envs.tabletop.env: field -> geom).
    size_fields: ClassVar[dict[str, str]] = {"cube_half": CUBE}
    nq: ClassVar[int] = 17  # cube free joint [7]; stick free joint [7]; target x, y; variation
    num_variations: ClassVar[int] = len(COLORS)
    variation_names: ClassVar[tuple[str, ...]] = tuple(name for name, _ in COLORS)

    @staticmethod
    def index(q: jax.Array) -> jax.Array:
        """The episode's target colour [] int32, its position in ``COLORS``."""
        return variation_lib.index(q[16])

    @staticmethod
    def instructions(k: int) -> tuple[str, ...]:
        """RLBench's ``init_episode`` descriptions of variation ``k`` (its typo "the its"
        kept)."""
        color = COLORS[k][0]
        return (
            f"use the stick to drag the cube onto the {color} target",
            f"pick up the stick and use it to push or pull the cube onto the {color} target",
            f"drag the block towards the {color} square on the table top",
            "grasping the stick by one end, pick it up and use the its other end to move the "
            f"block onto the {color} target",
        )

    def episode_look(self, mj_model, q: jax.Array, variation):
        """``variation`` (a ``RenderVariation``) with the target patch in the episode's
        colour (both texture colours, so a textured look keeps the colour)."""
        geom = mj_model.geom(TARGET).id
        rgb = jnp.asarray([c for _, c in COLORS], jnp.float32)[self.index(q)]
        return variation.replace(
            geom_rgb=variation.geom_rgb.at[geom].set(rgb),
            geom_rgb2=variation.geom_rgb2.at[geom].set(0.6 * rgb),
        )

    def validate(self) -> None:
        """Raises ValueError on settings that cannot work."""
        variation_lib.check(self.variation, self.num_variations, self.name)
        for label, (lo, hi) in (
            ("target_region_x", self.target_region_x),
            ("target_region_y", self.target_region_y),
            ("offset_x", self.offset_x),
            ("offset_y", self.offset_y),
            ("stick_region_x", self.stick_region_x),
            ("stick_region_y", self.stick_region_y),
        ):
            if not lo < hi:
                raise ValueError(f"{label} must be (min, max) with min < max, got {(lo, hi)}")
        if not 0.015 <= self.cube_half <= 0.04:
            raise ValueError(f"cube_half must be in [0.015, 0.04] m, got {self.cube_half}")
        if not 0.005 <= self.stick_radius <= 0.02:
            raise ValueError(
                f"stick_radius must be in [0.005, 0.02] m (the gripper opens 8 cm), got "
                f"{self.stick_radius}"
            )
        if not 0.2 <= self.stick_length <= 0.4:
            raise ValueError(f"stick_length must be in [0.2, 0.4] m, got {self.stick_length}")
        positive = (self.cube_mass, self.cube_friction, self.stick_mass, self.stick_friction)
        if min(positive) <= 0.0 or self.stick_damping <= 0.0 or self.target_half <= 0.0:
            raise ValueError(
                "cube_mass, cube_friction, stick_mass, stick_friction, stick_damping and "
                "target_half must be positive"
            )
        robot.check_solref("stick_solref", self.stick_solref)
        # No episode starts solved: the cube centre starts outside the target square.
        if self.offset_x[0] <= self.target_half:
            raise ValueError(
                f"offset_x must start beyond target_half {self.target_half} (the cube would "
                f"start on the target), got {self.offset_x}"
            )
        # The stick lies clear of the target patch, on the robot's side of it.
        reach = self.stick_region_x[1] + self.stick_extent_x()
        if reach >= self.target_region_x[0] - self.target_half:
            raise ValueError(
                f"stick_region_x must end {self.stick_extent_x():.3f} m short of the target "
                f"patch, got its far edge at {reach:.3f} m"
            )
        if not 0.0 <= self.max_cube_yaw <= np.pi / 4 or not 0.0 <= self.max_stick_yaw <= 0.5:
            raise ValueError(
                f"max_cube_yaw must be in [0, pi/4] and max_stick_yaw in [0, 0.5], got "
                f"{self.max_cube_yaw}, {self.max_stick_yaw}"
            )

        check_placement(self.placement, self.name)
        check_bounds("base_yaw", self.base_yaw)
        check_ranges(base_region_x=self.base_region_x, base_region_y=self.base_region_y)

    @property
    def instruction(self) -> str:
        """RLBench's first description of the fixed variation (of variation 0 when drawn
        per episode; the env names the episode's own)."""
        return self.instructions(max(self.variation, 0))[0]

    # -- geometry ---------------------------------------------------------------------

    def stick_extent_x(self) -> float:
        """How far the stick reaches along x from its middle at the largest yaw, metres."""
        half = self.stick_length / 2 - self.stick_radius
        return half * np.sin(self.max_stick_yaw) + self.stick_radius

    def asset_xml(self) -> str:
        """``<material>`` elements of the cube, the stick and the target."""
        return (
            f'<material name="{CUBE}" rgba="{robot.fmt(*self.cube_rgb)} 1"/>\n'
            f'<material name="{STICK}" rgba="{robot.fmt(*self.stick_rgb)} 1"/>\n'
            f'<material name="{TARGET}" rgba="{robot.fmt(*COLORS[0][1])} 1"/>'
        )

    def body_xml(self) -> str:
        """The cube and the stick (free bodies) and the target (visual, on slide joints
        ``TARGET_JOINTS`` from the table origin)."""
        h, r = self.cube_half, self.stick_radius
        seg = self.stick_length / 2 - r  # half the capsule's segment
        return f"""
<body name="{CUBE}" pos="0 0 {h:.6g}">
  <freejoint name="{CUBE}"/>
  <geom name="{CUBE}" type="box" size="{robot.fmt(h, h, h)}" mass="{self.cube_mass:.6g}"
        contype="0" conaffinity="1" group="0" condim="3"
        friction="{self.cube_friction:.6g} 0.005 0.0001" solmix="{CUBE_SOLMIX:g}"
        material="{CUBE}"/>
</body>
<body name="{STICK}" pos="0 0 {r:.6g}">
  <joint name="{STICK}" type="free" damping="{self.stick_damping:.6g}"/>
  <geom name="{STICK}" type="capsule" size="{r:.6g}" fromto="{robot.fmt(-seg, 0, 0, seg, 0, 0)}"
        mass="{self.stick_mass:.6g}" contype="1" conaffinity="1" group="0" condim="3"
        friction="{self.stick_friction:.6g} 0.005 0.0001" solref="{robot.fmt(*self.stick_solref)}"
        solimp="{robot.fmt(*self.stick_solimp)}" solmix="10" material="{STICK}"/>
</body>
<body name="{TARGET}" pos="0 0 0">
  <joint name="{TARGET_JOINTS[0]}" type="slide" axis="1 0 0" limited="false"/>
  <joint name="{TARGET_JOINTS[1]}" type="slide" axis="0 1 0" limited="false"/>
  <geom name="{TARGET}" type="box" size="{robot.fmt(self.target_half, self.target_half, 0.0005)}"
        pos="0 0 0.0005" material="{TARGET}" mass="0.01" contype="0" conaffinity="0"/>
</body>{variation_lib.body_xml()}"""

    # -- layout, poses, success ---------------------------------------------------------

    def sample_layout(self, key: jax.Array) -> DragLayout:
        """A random layout (``placement``): RLBench's, target, cube and stick placed and
        turned as one (``geometry.place_layout``), or the earlier independent draws
        (``sample_independent``); the colour ~ U(COLORS) unless ``variation`` fixes it."""
        if self.placement == "independent":
            return self.sample_independent(key)
        pieces = jnp.asarray(
            [
                [self.target_offset, 0.0, 0.0],
                [self.cube_offset, 0.0, 0.0],
                [self.stick_offset, 0.0, np.pi / 2],
            ]
        )
        k_var = jax.random.fold_in(key, 5)
        (target, cube, stick), _ = place_layout(
            key, pieces, self.base_region_x, self.base_region_y, self.base_yaw
        )
        return DragLayout(
            cube_pose=jnp.concatenate([cube[:2], jnp.full((1,), self.cube_half), cube[2:]]),
            stick_pose=stick,
            target_pos=jnp.concatenate([target[:2], jnp.zeros((1,), jnp.float32)]),
            variation=variation_lib.choose(k_var, self.variation, self.num_variations),
        )

    def sample_independent(self, key: jax.Array) -> DragLayout:
        """The earlier layout: target xy ~ U(target region); cube = target + U(offset) with
        yaw ~ U(+-max_cube_yaw); stick middle ~ U(stick region), yaw ~ pi/2 +
        U(+-max_stick_yaw); the colour ~ U(COLORS) unless ``variation`` fixes it. The
        regions are apart (``validate``), so no draw overlaps."""
        k_target, k_cube, k_cube_yaw, k_stick, k_stick_yaw = jax.random.split(key, 5)
        k_var = jax.random.fold_in(key, 5)

        def uniform(k, rx, ry):
            lo = jnp.asarray([rx[0], ry[0]], jnp.float32)
            hi = jnp.asarray([rx[1], ry[1]], jnp.float32)
            return jax.random.uniform(k, (2,), minval=lo, maxval=hi)

        target_xy = uniform(k_target, self.target_region_x, self.target_region_y)
        cube_xy = target_xy + uniform(k_cube, self.offset_x, self.offset_y)
        cube_yaw = jax.random.uniform(
            k_cube_yaw, (1,), minval=-self.max_cube_yaw, maxval=self.max_cube_yaw
        )
        stick_xy = uniform(k_stick, self.stick_region_x, self.stick_region_y)
        stick_yaw = np.pi / 2 + jax.random.uniform(
            k_stick_yaw, (1,), minval=-self.max_stick_yaw, maxval=self.max_stick_yaw
        )
        cube_z = jnp.full((1,), self.cube_half, jnp.float32)
        return DragLayout(
            cube_pose=jnp.concatenate([cube_xy, cube_z, cube_yaw]),
            stick_pose=jnp.concatenate([stick_xy, stick_yaw]),
            target_pos=jnp.concatenate([target_xy, jnp.zeros((1,), jnp.float32)]),
            variation=variation_lib.choose(k_var, self.variation, self.num_variations),
        )

    def layout_qpos(self, layout: DragLayout) -> jax.Array:
        """The task's ``q`` [17] at rest in ``layout``: cube position and yaw quaternion,
        stick position (on the table) and yaw quaternion, the target's x and y, the
        variation."""
        cube, stick = layout.cube_pose, layout.stick_pose
        stick_z = jnp.full((1,), self.stick_radius, jnp.float32)
        return jnp.concatenate(
            [
                cube[:3],
                yaw_quat(cube[3]),
                stick[:2],
                stick_z,
                yaw_quat(stick[2]),
                layout.target_pos[:2],
                layout.variation[None],
            ]
        )

    def object_pose(self, q: jax.Array) -> jax.Array:
        """Cube (x, y, z, yaw) [4]."""
        w, x, y, z = q[3], q[4], q[5], q[6]
        yaw = jnp.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
        return jnp.concatenate([q[:3], yaw[None]])

    def target_pose(self, q: jax.Array) -> jax.Array:
        """Where the cube centre rests on the target's centre [4]: (target x, target y,
        ``cube_half``, yaw 0; any yaw succeeds)."""
        z = jnp.full((1,), self.cube_half, q.dtype)
        return jnp.concatenate([q[14:16], z, jnp.zeros((1,), q.dtype)])

    def success(self, q: jax.Array) -> jax.Array:
        """1.0 when the cube centre lies inside the target square and the cube rests on
        the table (not lifted or toppled), else 0.0."""
        cube, target = q[:3], q[14:16]
        inside = jnp.all(jnp.abs(cube[:2] - target) <= self.target_half)
        on_table = jnp.abs(cube[2] - self.cube_half) < 0.5 * self.cube_half
        return (inside & on_table).astype(jnp.float32)

    def reward(self, success: jax.Array) -> jax.Array:
        """Sparse success reward, as RLBench's: 1 on a success state, else 0."""
        return success


@dataclasses.dataclass(frozen=True)
class ExpertConfig(tabletop_expert.GraspConfig):
    """The grasp phases' settings (``tabletop_expert.GraspConfig``) plus the drag.

    Attributes:
      grasp_offset: as ``GraspConfig``'s, the TCP 4 mm above the stick's axis (the
        pads' tips 5 mm above the table).
      squeeze: as ``GraspConfig``'s, below the stick's 2 cm width (shut on nothing,
        the opening is 0).
      yaw_tol: the hand descends onto the stick once turned within this of across it,
        radians.
      reach: the cube meets the stick this far out from its middle (on the half towards
        the target's side of the table, so the hand stays nearer the middle), metres.
      reach_tol: the cube counts as on the stick while within this of ``reach`` along it.
      aim_tol: the stick counts as normal to the drag line within this, radians.
      travel_height: the stick's centre height when moving above the cube.
      drag_height: the stick's centre height while dragging (its bottom 4 mm above
        the table, its side meeting the cube low, so the cube does not tip).
      min_tcp_height: the TCP no lower than this (the pads' tips 3 mm above the
        table): a stick held higher between the pads drags higher.
      approach: the stick's axis this far behind the cube centre when lowered (more
        than half the cube's diagonal plus the stick's radius).
      contact: the stick counts as behind the cube from ``s < -contact``.
      low_tol: the stick counts as low below ``drag_height + low_tol``.
      drag_speed: stick advance per step while dragging, metres.
      aim_radius: within this of the target's centre the stick no longer turns to the
        cube-to-target line (which swings as the cube nears the centre) and drags along
        its own normal.
      hold_margin, finish_tol: dragging stops once the cube centre is ``hold_margin``
        inside the target square's edges (of ``target_half``) and at most
        ``finish_tol`` short of its centre along the drag (or past it).
    """

    grasp_offset: float = 0.004
    squeeze: float = 0.012
    yaw_tol: float = 0.06
    reach: float = 0.09
    reach_tol: float = 0.03
    aim_tol: float = 0.1
    travel_height: float = 0.085
    drag_height: float = 0.014
    min_tcp_height: float = 0.012
    approach: float = 0.06
    contact: float = 0.02
    low_tol: float = 0.012
    drag_speed: float = 0.008
    aim_radius: float = 0.04
    hold_margin: float = 0.02
    finish_tol: float = 0.01


def _stick_waypoint(
    task: ReachAndDrag, tcp: jax.Array, q: jax.Array, yaw: jax.Array, cfg: ExpertConfig
) -> tuple[jax.Array, jax.Array]:
    """Desired TCP position [3] and hand yaw [] while the stick is held: the push law
    (``tabletop_expert``'s module doc) with the stick's reach point (``reach`` out along
    it from its middle) as the pusher.

    With ``d`` the unit vector from the cube to the target, the stick is behind the
    cube when its reach point lies between ``approach + 0.03`` and ``contact`` back
    along ``d`` from the cube centre, the cube within ``reach_tol`` of that point along
    the stick, and the stick within ``aim_tol`` of normal to ``d``. Waypoints are for
    the stick's middle, the TCP keeping its offset from it; the yaw turns the hand by
    the stick's own angle to the normal of ``d``, so a stick turned in the hand is
    still brought square.
    """
    cube, stick, target = q[:2], q[7:10], q[14:16]
    axis = stick_axis(q[10:14])[:2]
    e = axis / jnp.maximum(jnp.linalg.norm(axis), 1e-6)
    e = jnp.where(e[1] < 0.0, -e, e)  # the stick's direction towards +y
    diff = target - cube
    dist = jnp.linalg.norm(diff)
    d = diff / jnp.maximum(dist, 1e-6)
    n = jnp.stack([-d[1], d[0]])
    e_goal = jnp.where(n[1] < 0.0, -n, n)  # the stick normal to the drag line
    turn = wrap_half_turn(jnp.arctan2(e_goal[1], e_goal[0]) - jnp.arctan2(e[1], e[0]))
    # Near the target the cube-to-target line swings with every millimetre the cube
    # drifts: the stick stops turning there and drags along its own normal.
    normal = jnp.stack([-e[1], e[0]])
    normal = jnp.where(normal @ d < 0.0, -normal, normal)
    near = dist < cfg.aim_radius
    d = jnp.where(near, normal, d)
    turn = jnp.where(near, 0.0, turn)
    side = jnp.where(target[1] >= 0.0, 1.0, -1.0)  # which half of the stick meets the cube
    s = (stick[:2] + side * cfg.reach * e - cube) @ d
    along = (cube - stick[:2]) @ e * side - cfg.reach
    behind = (s < -cfg.contact) & (s > -cfg.approach - 0.03) & (jnp.abs(along) < cfg.reach_tol)
    behind = behind & (jnp.abs(turn) < cfg.aim_tol)
    # A stick held high in the hand drags higher: the pads' tips stay off the table.
    drag_z = jnp.maximum(cfg.drag_height, cfg.min_tcp_height + stick[2] - tcp[2])
    low = stick[2] < drag_z + cfg.low_tol
    # The stick's middle, lowered or carried: its axis approach behind the cube, reach
    # along it from the cube.
    approach_xy = cube - cfg.approach * d - side * cfg.reach * e_goal
    drag_xy = stick[:2] + d * jnp.minimum(cfg.drag_speed, dist)
    drag = jnp.concatenate([drag_xy, drag_z[None]])
    descend = jnp.concatenate([approach_xy, drag_z[None]])
    lift = jnp.concatenate([stick[:2], jnp.asarray([cfg.travel_height])])
    travel = jnp.concatenate([approach_xy, jnp.asarray([cfg.travel_height])])
    way = jnp.where(behind, jnp.where(low, drag, descend), jnp.where(low, lift, travel))
    # On the target, the cube at most finish_tol short of its centre along the drag:
    # hold still.
    inside = jnp.all(jnp.abs(diff) < task.target_half - cfg.hold_margin)
    way = jnp.where(inside & (diff @ d < cfg.finish_tol), stick, way)
    # The TCP keeps its offset from the stick's middle (slip included).
    return way + (tcp - stick), yaw + turn


def drag_waypoint(
    task: ReachAndDrag,
    tcp: jax.Array,
    width: jax.Array,
    yaw: jax.Array,
    q: jax.Array,
    cfg: ExpertConfig,
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Desired TCP position [3], gripper command [] (-1 closed, +1 open) and hand yaw [].

    1. Stick held (``holding`` its middle): ``_stick_waypoint``, the push law with the
       stick: not behind the cube and low, lift the stick to ``travel_height``; high,
       carry it to above the approach point, turning it normal to the drag line;
       behind and turned, lower it to ``drag_height``; low, drag along the line until
       the cube centre is on the target (``hold_margin``, ``finish_tol``), then hold still.
    2. Otherwise ``grasp_waypoint``'s phases on the stick's middle, the hand turned so
       the pads close across the stick; it waits above the stick until turned within
       ``yaw_tol``.
    """
    stick = q[7:10]
    phi = jnp.arctan2(*stick_axis(q[10:14])[1::-1])
    # At rest the pads close along world y: a stick along x is grasped at yaw 0.
    grasp_yaw = grasp_yaw_in_reach(phi)
    r = task.stick_radius
    held = tabletop_expert.holding(tcp, stick, width, r, cfg)
    carry, held_yaw = _stick_waypoint(task, tcp, q, yaw, cfg)
    way, grip = tabletop_expert.grasp_waypoint(tcp, stick, width, carry, r, cfg)
    above = stick + jnp.asarray([0.0, 0.0, cfg.grasp_offset + cfg.approach_height])
    turning = (grip > 0.0) & (jnp.abs(wrap_half_turn(yaw - grasp_yaw)) > cfg.yaw_tol)
    way = jnp.where(turning, above, way)
    return way, grip, jnp.where(held, held_yaw, grasp_yaw)


def make_expert(env, config: ExpertConfig | None = None) -> Callable[[State, jax.Array], jax.Array]:
    """The expert ``(state, key) -> action [7]`` for a reach-and-drag ``Tabletop`` env
    (key unused): ``drag_waypoint`` from the TCP pose, the finger opening and the
    task's ``qpos``, through ``waypoint_action`` with the hand's yaw."""
    cfg = config or ExpertConfig()
    return tabletop_expert.make_turning_expert(
        env, lambda tcp, yaw, width, q: drag_waypoint(env.task, tcp, width, yaw, q, cfg), cfg.gain
    )
