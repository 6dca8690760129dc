"""Hockey: RLBench's ``hockey`` as The Colosseum uses it, and its expert.

RLBench (James et al., RA-L 2020) and The Colosseum (Pumacay et al., 2024) put a
hockey stick, a ball and a small goal net on the table; "hit the ball into the net"
succeeds once the ball lies inside the goal. Here everything is primitives: the
stick is a capsule shaft lying on the table with a box blade at one end (its body's
+x end; the blade's bottom ``blade_clearance`` above the table while the shaft rests
on it), the ball a sphere, the goal three thin walls (back and two sides, a box
each) open towards the robot. The stick lies nearest the robot, the ball between it
and the goal, so the blade has to be brought behind the ball and push it forwards
through the goal's mouth.

Success: the ball centre lies inside the goal, at least ``ball_radius`` past the
mouth (the whole ball behind the mouth line) and within the side walls, and the ball
rests on the table (not lifted); and, RLBench's ``GraspedCondition`` (``must_hold``,
added by the env from the gripper's contacts: ``envs.tabletop.grasp``), the stick is
held.

Coordinates (``q``, the task's part of ``qpos``): the ball's free joint [7]
(position, quaternion), the stick's free joint [7], then the goal's x and y on two
slide joints and its yaw on a hinge from the table origin, so the whole
scene is in ``qpos``. The goal's joints carry a large armature and damping,
so the ball's knocks do not move it.

Collision: the shaft touches the table, the gripper (hand box and pads) and the
ball; the blade the table and the ball (``contype`` 4, ``conaffinity`` 1: the
gripper's ``contype`` 2 misses it); the ball the table, the shaft, the blade and
the goal's walls (``contype`` 0, ``conaffinity`` 5: never the gripper); the walls
the ball only (``contype`` 4, ``conaffinity`` 0). The task adds ``1 + 3 + 1``
shaft pairs, 2 blade pairs, the ball's table pair and 3 wall pairs to the
gripper-table pairs of every scene: 14 pairs in all.

Grasping: as ``ReachAndDrag``'s stick, the stick's geoms have a stiffer, harder
contact than MuJoCo's default (``stick_solref``, ``stick_solimp``, weighted by
``solmix`` 10 to 1) so it does not slide between the closed pads; the ball keeps
MuJoCo's default softness (``BALL_SOLMIX``). The gripper holds the stick at its
shaft's middle (the body origin); the blade is light, so gravity puts little torque
on the grasp. The ball's free joint is damped (``ball_damping``), so it moves like a
puck: it rolls on only briefly once the stick stops.

``object_pose`` is the ball (centre, yaw 0: a sphere has none); ``target_pose`` is
the ball centre resting on the goal's centre (yaw 0).

The expert (``make_expert``) is a memoryless waypoint law: the grasp phases of
``envs.tabletop.expert.grasp_waypoint`` on the stick's middle, the hand turned
(``waypoint_action``'s yaw) so the pads close across the shaft; once held, the push
law of ``envs.tabletop.expert`` with the blade as the pusher (lift, carry above the
approach point behind the ball, lower, push along the ball-to-goal line), the stick
turned normal to that line so the blade meets the ball by its face, until the ball
is inside the goal; then the stick holds still across the mouth.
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
from envs.tabletop.drag import stick_axis
from envs.tabletop.geometry import (
    check_bounds,
    check_placement,
    check_ranges,
    grasp_yaw_in_reach,
    place_layout,
    wrap_half_turn,
    yaw_quat,
)

BALL = "hockey_ball"  # body (free joint of the same name) and geom of the ball
STICK = "hockey_stick"  # body (free joint of the same name) and geom of the shaft
BLADE = "hockey_blade"  # the stick's blade geom, at its body's +x end
GOAL = "hockey_goal"  # body of the goal, on slide and hinge joints GOAL_JOINTS
GOAL_JOINTS = ("hockey_goal_x", "hockey_goal_y", "hockey_goal_yaw")
GOAL_GEOMS = ("hockey_goal_back", "hockey_goal_left", "hockey_goal_right")
# The ball's solmix: its own (MuJoCo's default) contact softness prevails against the
# stick's stiff one (solmix 10), as ``drag.CUBE_SOLMIX``.
BALL_SOLMIX = 100.0


@struct.dataclass
class HockeyLayout:
    """One episode's placement.

    Attributes:
      ball_pos: [3] float32 ball centre, world frame, metres (on the table).
      stick_pose: [3] float32 stick (x, y, yaw) lying on the table; yaw is that of its
        body's x axis, which points from the middle to the blade.
      goal_pos: [3] float32 centre of the goal's inner floor on the table.
      goal_yaw: [] float32 the goal's yaw (its mouth faces its -x axis), radians.
    """

    ball_pos: jax.Array
    stick_pose: jax.Array
    goal_pos: jax.Array
    goal_yaw: jax.Array


@dataclasses.dataclass(frozen=True)
class Hockey:
    """Hit the ball into the net with the stick.

    Attributes:
      ball_radius: metres.
      ball_mass: kg.
      ball_friction: sliding friction of the ball.
      ball_damping: viscous damping of the ball's free joint (N s / m, N m s / rad), so
        a pushed ball comes to rest within a few centimetres, like a puck.
      stick_length: end to end, metres.
      stick_radius: the shaft's radius, metres (the gripper opens 8 cm).
      stick_mass: kg, the shaft's.
      blade_half_length: half the blade's length along the shaft, metres; the blade
        ends where the shaft does.
      blade_half_thickness: half the blade's thickness across the shaft (no less than
        the shaft's radius: the blade meets the ball first), metres.
      blade_clearance: the blade's bottom this far above the table while the stick
        rests on its shaft (its top level with the shaft's; centred on the shaft's
        axis, so it does not roll the stick), metres: a blade flat on the table adds
        its friction at one end, and the stick turns about it as the pads close.
      blade_mass: kg.
      stick_friction: sliding friction of the stick (the pads' 1 holds it).
      stick_solref, stick_solimp: the stick's contact softness, as ``ReachAndDrag``'s.
      stick_damping: viscous damping of the stick's free joint.
      goal_half_depth: half the goal's inner depth along x (mouth to back wall).
      goal_half_width: half the goal's inner width along y (between the side walls).
      wall_half_thickness, wall_half_height: of the goal's walls, metres.
      goal_region_x, goal_region_y: (min, max) world x / y of the goal's centre.
      offset_x, offset_y: (min, max) of the ball centre's offset from the goal's centre
        along x (towards the robot: negative) and y, metres.
      stick_region_x, stick_region_y: (min, max) world x / y of the stick's middle,
        between the robot and the ball.
      max_stick_yaw: stick yaw ~ +-pi/2 (the blade at +y or -y, either at random) +
        U(-max_stick_yaw, max_stick_yaw), radians.
      ball_rgb, stick_rgb, goal_rgb: colours.
      placement: "whole" (RLBench's: the fixed layout, goal centre at ``goal_offset``,
        ball at ``ball_offset`` and the stick's middle at ``stick_offset`` along the
        base's x, the stick across it with the blade at the base's +y, placed and turned
        as one, ``geometry.place_layout``) or "independent" (the earlier sampler: goal,
        ball and stick drawn on their own in the regions above, the blade's side at
        random).
      goal_offset, ball_offset, stick_offset: x in the base frame of the goal's centre,
        the ball and the stick's middle, metres.
      base_region_x, base_region_y: (min, max) world x / y of the layout's base, metres.
      base_yaw: (min, max) base yaw, radians (RLBench's default ``base_rotation_bounds``
        +-pi: ``hockey.py`` does not narrow it).
    """

    ball_radius: float = 0.02
    ball_mass: float = 0.05
    ball_friction: float = 0.4
    ball_damping: float = 0.002
    stick_length: float = 0.3
    stick_radius: float = 0.01
    stick_mass: float = 0.05
    blade_half_length: float = 0.04
    blade_half_thickness: float = 0.015
    blade_clearance: float = 0.002
    blade_mass: float = 0.005
    stick_friction: float = 0.4
    stick_solref: tuple[float, float] = (0.008, 1.0)
    stick_solimp: tuple[float, float, float] = (0.99, 0.999, 0.001)
    stick_damping: float = 0.02
    goal_half_depth: float = 0.05
    goal_half_width: float = 0.07
    wall_half_thickness: float = 0.005
    wall_half_height: float = 0.025
    goal_region_x: tuple[float, float] = (0.17, 0.21)
    goal_region_y: tuple[float, float] = (-0.06, 0.06)
    offset_x: tuple[float, float] = (-0.2, -0.15)
    offset_y: tuple[float, float] = (-0.05, 0.05)
    stick_region_x: tuple[float, float] = (-0.14, -0.11)
    stick_region_y: tuple[float, float] = (-0.04, 0.04)
    max_stick_yaw: float = float(np.deg2rad(10.0))
    ball_rgb: tuple[float, float, float] = (0.95, 0.45, 0.1)
    stick_rgb: tuple[float, float, float] = (0.55, 0.35, 0.2)
    goal_rgb: tuple[float, float, float] = (0.9, 0.9, 0.9)
    placement: str = "whole"
    goal_offset: float = 0.16
    ball_offset: float = -0.015
    stick_offset: float = -0.155
    base_region_x: tuple[float, float] = (0.02, 0.04)
    base_region_y: tuple[float, float] = (-0.04, 0.04)
    base_yaw: tuple[float, float] = (-float(np.pi), float(np.pi))

    name: ClassVar[str] = "hockey"
    # The Colosseum's object colour targets (colosseum/assets/configs/hockey.yaml,
    # manip_obj_color / recv_obj_color: hockey_stick / hockey_ball (the goal is not
    # recoloured)), one tuple of our geoms per target shape, and its distractor count
    # (num_objects over its spawn boundaries).
    colosseum_parts: ClassVar[dict[str, tuple[tuple[str, ...], ...]]] = {
        "object": ((STICK, BLADE),),
        "receiver": ((BALL,),),
    }
    colosseum_distractors: ClassVar[int] = 2
    # The Colosseum's physical factors of colosseum/assets/configs/hockey.yaml: factor ->
    # entries (roles of colosseum_parts, low, high, same draw), lab.suites COLOSSEUM_PHYSICS.
    colosseum_physics: ClassVar[
        dict[str, tuple[tuple[tuple[str, ...], float, float, bool], ...]]
    ] = {
        "object-size": ((("object",), 0.95, 1.05, False),),
        "receiver-size": ((("receiver",), 0.75, 1.25, False),),
        "object-friction": ((("receiver",), 0.75, 1.0, True),),
        "object-mass": ((("receiver",), 0.1, 0.5, False),),
    }
    # Success constants that follow an object's size (envs.tabletop.env: field -> geom).
    size_fields: ClassVar[dict[str, str]] = {"ball_radius": BALL}
    # RLBench's ``GraspedCondition``: the stick is held at success (``envs.tabletop.grasp``).
    must_hold: ClassVar[tuple[str, ...]] = (STICK,)
    nq: ClassVar[int] = 17  # ball free joint [7]; stick free joint [7]; goal x, y, yaw

    def validate(self) -> None:
        """Raises ValueError on settings that cannot work."""
        for label, (lo, hi) in (
            ("goal_region_x", self.goal_region_x),
            ("goal_region_y", self.goal_region_y),
            ("offset_x", self.offset_x),
            ("offset_y", self.offset_y),
            ("stick_region_x", self.stick_region_x),
            ("stick_region_y", self.stick_region_y),
        ):
            if not lo < hi:
                raise ValueError(f"{label} must be (min, max) with min < max, got {(lo, hi)}")
        if not 0.01 <= self.ball_radius <= 0.04:
            raise ValueError(f"ball_radius must be in [0.01, 0.04] m, got {self.ball_radius}")
        if not 0.005 <= self.stick_radius <= 0.02:
            raise ValueError(
                f"stick_radius must be in [0.005, 0.02] m (the gripper opens 8 cm), got "
                f"{self.stick_radius}"
            )
        if not 0.2 <= self.stick_length <= 0.4:
            raise ValueError(f"stick_length must be in [0.2, 0.4] m, got {self.stick_length}")
        if not self.stick_radius <= self.blade_half_thickness <= 0.03:
            raise ValueError(
                f"blade_half_thickness must be in [stick_radius, 0.03] m, got "
                f"{self.blade_half_thickness}"
            )
        if not 0.01 <= self.blade_half_length <= self.stick_length / 4:
            raise ValueError(
                f"blade_half_length must be in [0.01, stick_length / 4] m (clear of the "
                f"grasp at the middle), got {self.blade_half_length}"
            )
        if not 0.0 <= self.blade_clearance <= self.stick_radius / 2:
            raise ValueError(
                f"blade_clearance must be in [0, stick_radius / 2] m, got {self.blade_clearance}"
            )
        positive = (
            self.ball_mass,
            self.ball_friction,
            self.ball_damping,
            self.stick_mass,
            self.blade_mass,
            self.stick_friction,
            self.stick_damping,
            self.wall_half_thickness,
            self.wall_half_height,
            self.goal_half_depth,
        )
        if min(positive) <= 0.0:
            raise ValueError(
                "ball_mass, ball_friction, ball_damping, stick_mass, blade_mass, "
                "stick_friction, stick_damping, the wall sizes and goal_half_depth must be "
                "positive"
            )
        robot.check_solref("stick_solref", self.stick_solref)
        if self.goal_half_width < 2.0 * self.ball_radius:
            raise ValueError(
                f"goal_half_width must be at least the ball's diameter, got {self.goal_half_width}"
            )
        if self.goal_half_depth < 2.0 * self.ball_radius:
            raise ValueError(
                f"goal_half_depth must be at least the ball's diameter, got {self.goal_half_depth}"
            )
        # No episode starts solved: the ball starts in front of the goal's mouth, clear
        # of its side walls' ends.
        gap = -self.goal_half_depth - self.ball_radius - 0.02
        if self.offset_x[1] > gap:
            raise ValueError(
                f"offset_x must end at most {gap:.3f} m (the ball 2 cm in front of the "
                f"goal's mouth), got {self.offset_x}"
            )
        if not 0.0 <= self.max_stick_yaw <= 0.5:
            raise ValueError(f"max_stick_yaw must be in [0, 0.5], got {self.max_stick_yaw}")
        # The stick lies clear of the ball, on the robot's side of it.
        reach = self.stick_region_x[1] + self.stick_extent_x()
        ball_back = self.goal_region_x[0] + self.offset_x[0] - self.ball_radius
        if reach >= ball_back - 0.01:
            raise ValueError(
                f"stick_region_x must end {self.stick_extent_x():.3f} m + 1 cm short of the "
                f"ball, got the stick's far edge at {reach:.3f} m, the ball's back at "
                f"{ball_back:.3f} m"
            )

        check_placement(self.placement, self.name)
        check_bounds("base_yaw", self.base_yaw)
        check_ranges(base_region_x=self.base_region_x, base_region_y=self.base_region_y)

    @property
    def instruction(self) -> str:
        """The language goal, RLBench's ``hockey`` description."""
        return "hit the ball into the net"

    # -- geometry ---------------------------------------------------------------------

    def blade_centre(self) -> float:
        """The blade's centre along the stick's body x axis from its middle, metres."""
        return self.stick_length / 2 - self.blade_half_length

    def blade_half_height(self) -> float:
        """The blade's half height, metres (``blade_clearance`` short of the shaft's
        radius)."""
        return self.stick_radius - self.blade_clearance

    def stick_extent_x(self) -> float:
        """How far the stick reaches along x from its middle at the largest yaw, metres
        (the blade's outer corner; the blade is at least as thick as the shaft)."""
        a = self.max_stick_yaw
        return self.stick_length / 2 * np.sin(a) + self.blade_half_thickness * np.cos(a)

    def wall_geoms(self) -> tuple[tuple[str, tuple[float, ...], tuple[float, ...]], ...]:
        """(name, centre in the goal's frame [3], half sizes [3]) of the back, left
        (+y) and right (-y) walls."""
        d, w = self.goal_half_depth, self.goal_half_width
        t, h = self.wall_half_thickness, self.wall_half_height
        return (
            (GOAL_GEOMS[0], (d + t, 0.0, h), (t, w + 2 * t, h)),
            (GOAL_GEOMS[1], (0.0, w + t, h), (d, t, h)),
            (GOAL_GEOMS[2], (0.0, -(w + t), h), (d, t, h)),
        )

    def asset_xml(self) -> str:
        """``<material>`` elements of the ball, the stick and the goal."""
        return (
            f'<material name="{BALL}" rgba="{robot.fmt(*self.ball_rgb)} 1"/>\n'
            f'<material name="{STICK}" rgba="{robot.fmt(*self.stick_rgb)} 1"/>\n'
            f'<material name="{GOAL}" rgba="{robot.fmt(*self.goal_rgb)} 1"/>'
        )

    def body_xml(self) -> str:
        """The ball and the stick (free bodies) and the goal (on slide joints
        ``GOAL_JOINTS`` from the table origin)."""
        b, r = self.ball_radius, self.stick_radius
        seg = self.stick_length / 2 - r  # half the capsule's segment
        stick_contact = (
            f'condim="3" friction="{self.stick_friction:.6g} 0.005 0.0001" '
            f'solref="{robot.fmt(*self.stick_solref)}" solimp="{robot.fmt(*self.stick_solimp)}" '
            f'solmix="10" material="{STICK}"'
        )
        blade_size = robot.fmt(
            self.blade_half_length, self.blade_half_thickness, self.blade_half_height()
        )
        walls = "\n".join(
            f'  <geom name="{name}" type="box" size="{robot.fmt(*size)}" pos="{robot.fmt(*pos)}"'
            f' mass="1" contype="4" conaffinity="0" group="0" condim="3" material="{GOAL}"/>'
            for name, pos, size in self.wall_geoms()
        )
        return f"""
<body name="{BALL}" pos="0 0 {b:.6g}">
  <joint name="{BALL}" type="free" damping="{self.ball_damping:.6g}"/>
  <geom name="{BALL}" type="sphere" size="{b:.6g}" mass="{self.ball_mass:.6g}"
        contype="0" conaffinity="5" group="0" condim="3"
        friction="{self.ball_friction:.6g} 0.005 0.0001" solmix="{BALL_SOLMIX:g}"
        material="{BALL}"/>
</body>
<body name="{STICK}" pos="0 0 {r:.6g}">
  <joint name="{STICK}" type="free" damping="{self.stick_damping:.6g}"/>
  <geom name="{STICK}" type="capsule" size="{r:.6g}" fromto="{robot.fmt(-seg, 0, 0, seg, 0, 0)}"
        mass="{self.stick_mass:.6g}" contype="1" conaffinity="1" group="0" {stick_contact}/>
  <geom name="{BLADE}" type="box" size="{blade_size}" pos="{self.blade_centre():.6g} 0 0"
        mass="{self.blade_mass:.6g}" contype="4" conaffinity="1" group="0" {stick_contact}/>
</body>
<body name="{GOAL}" pos="0 0 0">
  <joint name="{GOAL_JOINTS[0]}" type="slide" axis="1 0 0" limited="false" armature="10"
         damping="100"/>
  <joint name="{GOAL_JOINTS[1]}" type="slide" axis="0 1 0" limited="false" armature="10"
         damping="100"/>
  <joint name="{GOAL_JOINTS[2]}" type="hinge" axis="0 0 1" limited="false" armature="1"
         damping="10"/>
{walls}
</body>"""

    # -- layout, poses, success ---------------------------------------------------------

    def sample_layout(self, key: jax.Array) -> HockeyLayout:
        """A random layout (``placement``): RLBench's, goal, ball and stick placed and
        turned as one (``geometry.place_layout``), or the earlier independent draws
        (``sample_independent``)."""
        if self.placement == "independent":
            return self.sample_independent(key)
        pieces = jnp.asarray(
            [
                [self.goal_offset, 0.0, 0.0],
                [self.ball_offset, 0.0, 0.0],
                [self.stick_offset, 0.0, np.pi / 2],
            ]
        )
        (goal, ball, stick), _ = place_layout(
            key, pieces, self.base_region_x, self.base_region_y, self.base_yaw
        )
        return HockeyLayout(
            ball_pos=jnp.concatenate([ball[:2], jnp.full((1,), self.ball_radius)]),
            stick_pose=stick,
            goal_pos=jnp.concatenate([goal[:2], jnp.zeros((1,), jnp.float32)]),
            goal_yaw=goal[2],
        )

    def sample_independent(self, key: jax.Array) -> HockeyLayout:
        """The earlier layout: goal xy ~ U(goal region); ball = goal + U(offset); stick
        middle ~ U(stick region), yaw ~ +-pi/2 (blade side at random) +
        U(+-max_stick_yaw). The regions are apart (``validate``), so no draw overlaps."""
        k_goal, k_ball, k_stick, k_side, k_stick_yaw = jax.random.split(key, 5)

        def uniform(k, rx, ry):
            lo = jnp.asarray([rx[0], ry[0]], jnp.float32)
            hi = jnp.asarray([rx[1], ry[1]], jnp.float32)
            return jax.random.uniform(k, (2,), minval=lo, maxval=hi)

        goal_xy = uniform(k_goal, self.goal_region_x, self.goal_region_y)
        ball_xy = goal_xy + uniform(k_ball, self.offset_x, self.offset_y)
        stick_xy = uniform(k_stick, self.stick_region_x, self.stick_region_y)
        side = jnp.where(jax.random.bernoulli(k_side), 1.0, -1.0)
        stick_yaw = side * np.pi / 2 + jax.random.uniform(
            k_stick_yaw, (1,), minval=-self.max_stick_yaw, maxval=self.max_stick_yaw
        )
        ball_z = jnp.full((1,), self.ball_radius, jnp.float32)
        return HockeyLayout(
            ball_pos=jnp.concatenate([ball_xy, ball_z]),
            stick_pose=jnp.concatenate([stick_xy, stick_yaw]),
            goal_pos=jnp.concatenate([goal_xy, jnp.zeros((1,), jnp.float32)]),
            goal_yaw=jnp.float32(0.0),
        )

    def layout_qpos(self, layout: HockeyLayout) -> jax.Array:
        """The task's ``q`` [17] at rest in ``layout``: ball position and identity
        quaternion, stick position (on the table) and yaw quaternion, then the goal's x,
        y and yaw."""
        stick = layout.stick_pose
        stick_z = jnp.full((1,), self.stick_radius, jnp.float32)
        return jnp.concatenate(
            [
                layout.ball_pos[:3],
                jnp.asarray([1.0, 0.0, 0.0, 0.0], jnp.float32),
                stick[:2],
                stick_z,
                yaw_quat(stick[2]),
                layout.goal_pos[:2],
                layout.goal_yaw[None],
            ]
        )

    def object_pose(self, q: jax.Array) -> jax.Array:
        """Ball (x, y, z, yaw 0) [4] (a sphere's yaw is no part of the task)."""
        return jnp.concatenate([q[:3], jnp.zeros((1,), q.dtype)])

    def target_pose(self, q: jax.Array) -> jax.Array:
        """Where the ball centre rests on the goal's centre [4]: (goal x, goal y,
        ``ball_radius``, yaw 0)."""
        z = jnp.full((1,), self.ball_radius, q.dtype)
        return jnp.concatenate([q[14:16], z, jnp.zeros((1,), q.dtype)])

    def goal_frame(self, q: jax.Array, local: jax.Array) -> jax.Array:
        """World xy [2] of the point ``local`` [2] of the goal's frame (x from the mouth
        to the back wall, origin the goal's centre)."""
        c, s = jnp.cos(q[16]), jnp.sin(q[16])
        return q[14:16] + jnp.stack([c * local[0] - s * local[1], s * local[0] + c * local[1]])

    def in_goal(self, q: jax.Array, margin: float = 0.0) -> jax.Array:
        """Whether the ball centre lies ``margin`` inside the goal's success box: at
        least ``ball_radius`` past the mouth, within the back wall and the side walls."""
        c, s = jnp.cos(q[16]), jnp.sin(q[16])
        d = q[:2] - q[14:16]
        rel = jnp.stack([c * d[0] + s * d[1], -s * d[0] + c * d[1]])  # in the goal's frame
        past_mouth = rel[0] >= -self.goal_half_depth + self.ball_radius + margin
        before_back = rel[0] <= self.goal_half_depth - margin
        within = jnp.abs(rel[1]) <= self.goal_half_width - margin
        return past_mouth & before_back & within

    def success(self, q: jax.Array) -> jax.Array:
        """1.0 when the ball centre lies inside the goal (``in_goal``) and the ball rests
        on the table (not lifted), else 0.0."""
        on_table = jnp.abs(q[2] - self.ball_radius) < 0.5 * self.ball_radius
        return (self.in_goal(q) & on_table).astype(jnp.float32)

    def reward(self, success: jax.Array) -> jax.Array:
        """Sparse success reward, as RLBench's: 1 on a success state, else 0."""
        return success


@dataclasses.dataclass(frozen=True)
class ExpertConfig(tabletop_expert.GraspConfig):
    """The grasp phases' settings (``tabletop_expert.GraspConfig``) plus the push.

    Attributes:
      grasp_offset: as ``GraspConfig``'s, the TCP 4 mm above the shaft's axis.
      squeeze: as ``GraspConfig``'s, below the shaft's 2 cm width.
      yaw_tol: the hand descends onto the stick once turned within this of across it,
        radians.
      reach_tol: the ball counts as on the blade while within this of the blade's
        centre along the stick.
      aim_tol: the stick counts as normal to the push line within this, radians.
      travel_height: the stick's centre height when moving above the table.
      push_height: the stick's centre height while pushing (its bottom 4 mm above the
        table; the blade's face spans the ball's equator).
      min_tcp_height: the TCP no lower than this (the pads' tips above the table).
      approach: the stick's axis this far behind the ball centre when lowered (more
        than the ball's radius plus the blade's half thickness).
      contact: the blade counts as behind the ball from ``s < -contact``.
      low_tol: the stick counts as low below ``push_height + low_tol``.
      push_speed: stick advance per step while pushing, metres.
      aim_depth: the push aims this far past the goal's centre, towards its back wall.
      aim_radius: within this of the aim point the stick no longer turns to the
        ball-to-aim line and pushes along its own normal.
      finish_margin: pushing stops once the ball is this far inside the goal's success
        box (``Hockey.in_goal``); the stick then holds still across the mouth.
    """

    grasp_offset: float = 0.004
    squeeze: float = 0.012
    yaw_tol: float = 0.06
    reach_tol: float = 0.035
    aim_tol: float = 0.1
    travel_height: float = 0.065
    push_height: float = 0.014
    min_tcp_height: float = 0.012
    approach: float = 0.06
    contact: float = 0.02
    low_tol: float = 0.012
    push_speed: float = 0.008
    aim_depth: float = 0.0
    aim_radius: float = 0.03
    finish_margin: float = 0.01


def _stick_waypoint(
    task: Hockey, tcp: jax.Array, q: jax.Array, yaw: jax.Array, cfg: ExpertConfig
) -> tuple[jax.Array, jax.Array]:
    """Desired TCP position [3] and hand yaw [] while the stick is held: the push law
    (``tabletop_expert``'s module doc) with the blade's centre as the pusher.

    With ``d`` the unit vector from the ball to the aim point (the goal's centre,
    ``aim_depth`` further in), the stick is behind the ball when the blade's centre
    lies between ``approach + 0.03`` and ``contact`` back along ``d`` from the ball
    centre, the ball within ``reach_tol`` of it along the stick, and the stick within
    ``aim_tol`` of normal to ``d``. Waypoints are for the stick's middle, the TCP
    keeping its offset from it; the yaw turns the hand by the stick's own angle to the
    normal of ``d`` (keeping the blade on its side), so a stick turned in the hand is
    still brought square.
    """
    ball, stick = q[:2], q[7:10]
    axis = stick_axis(q[10:14])[:2]
    e = axis / jnp.maximum(jnp.linalg.norm(axis), 1e-6)  # middle to blade
    aim = task.goal_frame(q, jnp.asarray([cfg.aim_depth, 0.0]))
    diff = aim - ball
    dist = jnp.linalg.norm(diff)
    d = diff / jnp.maximum(dist, 1e-6)
    n = jnp.stack([-d[1], d[0]])
    e_goal = jnp.where(n @ e < 0.0, -n, n)  # normal to the push line, blade on its side
    turn = wrap_half_turn(jnp.arctan2(e_goal[1], e_goal[0]) - jnp.arctan2(e[1], e[0]))
    # Near the aim point the ball-to-aim line swings with every millimetre the ball
    # drifts: the stick stops turning there and pushes along its own normal.
    normal = jnp.stack([-e[1], e[0]])
    normal = jnp.where(normal @ d < 0.0, -normal, normal)
    near = dist < cfg.aim_radius
    d = jnp.where(near, normal, d)
    turn = jnp.where(near, 0.0, turn)
    reach = task.blade_centre()
    s = (stick[:2] + reach * e - ball) @ d
    along = (ball - stick[:2]) @ e - reach
    behind = (s < -cfg.contact) & (s > -cfg.approach - 0.03) & (jnp.abs(along) < cfg.reach_tol)
    behind = behind & (jnp.abs(turn) < cfg.aim_tol)
    # A stick held high in the hand pushes higher: the pads' tips stay off the table.
    push_z = jnp.maximum(cfg.push_height, cfg.min_tcp_height + stick[2] - tcp[2])
    low = stick[2] < push_z + cfg.low_tol
    # The stick's middle, lowered or carried: the blade approach behind the ball.
    approach_xy = ball - cfg.approach * d - reach * e_goal
    push_xy = stick[:2] + d * cfg.push_speed
    push = jnp.concatenate([push_xy, push_z[None]])
    descend = jnp.concatenate([approach_xy, push_z[None]])
    lift = jnp.concatenate([stick[:2], jnp.asarray([cfg.travel_height])])
    travel = jnp.concatenate([approach_xy, jnp.asarray([cfg.travel_height])])
    way = jnp.where(behind, jnp.where(low, push, descend), jnp.where(low, lift, travel))
    # The ball well inside the goal: hold still, the stick across the mouth.
    way = jnp.where(task.in_goal(q, cfg.finish_margin), stick, way)
    # The TCP keeps its offset from the stick's middle (slip included).
    return way + (tcp - stick), yaw + turn


def hockey_waypoint(
    task: Hockey,
    tcp: jax.Array,
    width: jax.Array,
    yaw: jax.Array,
    q: jax.Array,
    cfg: ExpertConfig,
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Desired TCP position [3], gripper command [] (-1 closed, +1 open) and hand yaw [].

    1. Stick held (``holding`` its middle): ``_stick_waypoint``, the push law with the
       blade: not behind the ball and low, lift the stick to ``travel_height``; high,
       carry it to above the approach point, turning it normal to the push line;
       behind and turned, lower it to ``push_height``; low, push along the line until
       the ball is ``finish_margin`` inside the goal, then hold still.
    2. Otherwise ``grasp_waypoint``'s phases on the stick's middle, the hand turned so
       the pads close across the shaft; it waits above the stick until turned within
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
    """The expert ``(state, key) -> action [7]`` for a hockey ``Tabletop`` env (key
    unused): ``hockey_waypoint`` from the TCP pose, the finger opening and the task's
    ``qpos``, through ``waypoint_action`` with the hand's yaw."""
    cfg = config or ExpertConfig()
    return tabletop_expert.make_turning_expert(
        env, lambda tcp, yaw, width, q: hockey_waypoint(env.task, tcp, width, yaw, q, cfg), cfg.gain
    )
