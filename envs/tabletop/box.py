"""Close box: RLBench's ``close_box`` as The Colosseum uses it, and its expert.

RLBench (James et al., RA-L 2020) and The Colosseum (Pumacay et al., 2024) put
a box on the table with its lid swung open over the back edge, the base turned
by up to pi/8 about the vertical; the task succeeds once the lid is shut. Here
the box is primitive boxes only: a floor and four walls (an open-topped
container) and a lid plate on a damped hinge along the back wall's top edge
(the edge away from the robot), with a lip along its free edge that hangs over
the front wall when shut. Success is RLBench's ``JointCondition(box_joint, 2.6)``
(``rlbench/tasks/close_box.py``): the lid has travelled more than ``travel`` =
2.6 rad (149 deg) from its start. RLBench's lid starts where its scene file puts
it, the same every episode (The Colosseum's ``init_episode`` resets it there), and
a travel of 2.6 rad needs a lid swung back far past upright; here it starts
resting on its open stop at ``open_angle`` (2.7 rad, 155 deg) every episode, so the
travel ``open_angle - theta`` is read off ``q`` alone and success needs the lid
within 0.1 rad of shut.

Coordinates (``q``, the task's part of ``qpos``): the box rides two slide joints
(world x, y) and a hinge about world z (its yaw), declared on one body from the
table origin, so the randomly placed box is in ``qpos``; gravity is normal to all
three and they are heavily damped, so the box stays where the layout put it
while the gripper leans on the lid. Then the lid angle ``theta`` from shut (0) on
a hinge about the box's y axis, opening upwards and over the back edge.

Collision: the lid plate and one hidden box spanning the container's hull
(group 3, which the cameras do not see) collide with the arm only, as RLBench's
respondable box does: the gripper and the wrist (``contype`` 0, ``conaffinity``
``robot.fixture_conaffinity``): 2 geoms x the gripper's 3 and the wrist's 2, ten
pairs, where five colliding walls would make twenty-five. With
``fixture_collisions`` off they touch the gripper only (six pairs, the setting
before the box stopped the wrist). The
walls, floor and lip are visual. A lid-on-wall or box-on-table contact would
add pairs to every MJX step without changing anything: the box cannot fall (no
z joint) and the lid's shut stop is its joint limit at 0.

``object_pose`` is the midpoint of the lid's free edge (the lip's outer face) on
its outer face (x, y, z) with the box's yaw; ``target_pose`` is that point with
the lid shut.

The expert (``make_expert``) is the laptop's memoryless waypoint law
(``laptop.lid_waypoint``) with the box's heights: the lid closes towards the
robot, so the gripper (closed, pointing down) travels above the open lid, comes
down behind it, on its outer face's side (below the lid's end while the lid leans
far back), and pushes that face along its closing arc.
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

from envs.tabletop import laptop, robot
from envs.tabletop.geometry import place_layout

BOX = "box"  # body of the container, on the slide/hinge joints BOX_JOINTS
LID = "box_lid"  # body of the lid, on the hinge LID_JOINT; also its plate geom
BOX_JOINTS = ("box_x", "box_y", "box_yaw")
LID_JOINT = "box_lid"
HULL = "box_hull"  # the hidden collision box of the container
# Visual geoms of the container and the lid (the Colosseum's object-colour factor
# recolours these with the lid plate).
WALLS = ("box_floor", "box_wall_front", "box_wall_back", "box_wall_left", "box_wall_right")
LIP = "box_lid_lip"


@struct.dataclass
class BoxLayout:
    """One episode's box placement.

    Attributes:
      box_pose: [3] float32 box (x, y, yaw) on the table, metres / radians; (x, y) is
        the centre of the box's footprint.
      lid_angle: [] float32 lid angle from shut, radians.
    """

    box_pose: jax.Array
    lid_angle: jax.Array


@dataclasses.dataclass(frozen=True)
class CloseBox:
    """Close an open box.

    Attributes:
      box_half: outer half extents (depth along the box's x, width, height) of the
        container, metres.
      wall: wall and floor thickness, metres.
      lid_thickness: lid plate thickness, metres.
      lip_height: how far the lip on the lid's free edge hangs below the plate, metres.
      lid_mass: lid mass, kg.
      hinge_damping: lid hinge viscous damping, N m s / rad.
      hinge_friction: dry friction of the lid hinge, N m (the lid's gravity torque
        ``lid_mass g l/2 |cos theta|``, ``l`` the lid's length, is 0.09 N m at
        ``open_angle``, where the open stop holds it).
      box_damping: damping of the box's slide (N s / m) and yaw (N m s / rad) joints.
      region_x: (min, max) world x of the box centre, metres.
      region_y: (min, max) world y of the box centre, metres.
      max_yaw: box yaw ~ U(-max_yaw, max_yaw), radians (RLBench's pi/8).
      open_angle: the lid's initial angle from shut, every episode, radians: leaning
        back over the hinge onto the lid's open stop (the hinge's range ends there);
        more than ``travel``.
      travel: success is the lid's travel from ``open_angle`` above this, radians
        (RLBench's ``JointCondition`` threshold, 2.6): a lid angle below
        ``open_angle - travel``.
      box_rgb, lid_rgb: colours.
      fixture_collisions: lid and hull stop the wrist as well as the gripper (module doc);
        off, the gripper only.
    """

    box_half: tuple[float, float, float] = (0.065, 0.085, 0.04)
    wall: float = 0.006
    lid_thickness: float = 0.008
    lip_height: float = 0.015
    lid_mass: float = 0.15
    hinge_damping: float = 0.05
    hinge_friction: float = 0.08
    box_damping: float = 1000.0
    region_x: tuple[float, float] = (-0.05, 0.05)
    region_y: tuple[float, float] = (-0.1, 0.1)
    max_yaw: float = float(np.pi / 8)
    open_angle: float = 2.7
    travel: float = 2.6
    box_rgb: tuple[float, float, float] = (0.16, 0.34, 0.62)
    lid_rgb: tuple[float, float, float] = (0.42, 0.62, 0.86)
    fixture_collisions: bool = True

    name: ClassVar[str] = "close_box"
    # The Colosseum's object colour targets (colosseum/assets/configs/close_box.yaml,
    # manip_obj_color / recv_obj_color: box_base, box_lid: the visible walls, the lid with
    # its lip), one tuple of our geoms per target shape, and its distractor count
    # (num_objects over its spawn boundaries).
    colosseum_parts: ClassVar[dict[str, tuple[tuple[str, ...], ...]]] = {
        "object": (WALLS, (LID, LIP))
    }
    colosseum_distractors: ClassVar[int] = 2
    # The Colosseum's close_box.yaml scales box_base (0.75-1.15); left out:
    colosseum_physics_left_out: ClassVar[dict[str, str]] = {
        "object-size": "the box (its lid on a hinge) is articulated (child bodies on joints), which "
        "ObjectSize cannot scale",
    }
    nq: ClassVar[int] = 4  # box x, y, yaw; lid angle
    max_angle: ClassVar[float] = float(np.deg2rad(165.0))  # largest open_angle (the stop)

    @property
    def lid_length(self) -> float:
        """Hinge to the outer face of the lip, metres: the box's depth plus the lip."""
        return 2 * self.box_half[0] + self.wall

    def validate(self) -> None:
        """Raises ValueError on settings that cannot work."""
        for label, (lo, hi) in (("region_x", self.region_x), ("region_y", self.region_y)):
            if not lo < hi:
                raise ValueError(f"{label} must be (min, max) with min < max, got {(lo, hi)}")
        if min(self.box_half) <= 0.0 or self.lid_thickness <= 0.0 or self.lip_height < 0.0:
            raise ValueError("box dimensions must be positive")
        if not 0.0 < self.wall < 0.5 * min(self.box_half):
            raise ValueError(f"wall must be in (0, {0.5 * min(self.box_half)}) m, got {self.wall}")
        if not 0.0 < self.travel < self.open_angle <= self.max_angle:
            raise ValueError(
                f"need 0 < travel < open_angle <= {self.max_angle:.3f} rad (the travel must be "
                f"possible), got travel={self.travel}, open_angle={self.open_angle}"
            )
        if not 0.0 <= self.max_yaw <= np.pi / 4:
            raise ValueError(
                f"max_yaw must be in [0, pi/4] (the back stays reachable), got {self.max_yaw}"
            )
        if self.lid_mass <= 0.0 or self.hinge_damping < 0.0 or self.box_damping <= 0.0:
            raise ValueError("lid_mass and box_damping must be positive, hinge_damping >= 0")
        if self.hinge_friction < 0.0:
            raise ValueError(f"hinge_friction must be >= 0, got {self.hinge_friction}")

    @property
    def instruction(self) -> str:
        """The language goal, RLBench's first ``close_box`` description."""
        return "close box"

    def asset_xml(self) -> str:
        """``<material>`` elements of the box."""
        return (
            f'<material name="box" rgba="{robot.fmt(*self.box_rgb)} 1"/>\n'
            f'<material name="box_lid" rgba="{robot.fmt(*self.lid_rgb)} 1"/>'
        )

    def _walls_xml(self) -> str:
        """Floor and four walls (visual), inside the box body's frame."""
        hx, hy, hz = self.box_half
        w = self.wall / 2
        parts = (  # name, half size, centre
            (WALLS[0], (hx, hy, w), (0.0, 0.0, w)),
            (WALLS[1], (w, hy, hz), (-hx + w, 0.0, hz)),
            (WALLS[2], (w, hy, hz), (hx - w, 0.0, hz)),
            (WALLS[3], (hx - 2 * w, w, hz), (0.0, hy - w, hz)),
            (WALLS[4], (hx - 2 * w, w, hz), (0.0, -hy + w, hz)),
        )
        return "\n".join(
            f'  <geom name="{n}" type="box" size="{robot.fmt(*h)}" pos="{robot.fmt(*p)}" '
            'material="box"/>'
            for n, h, p in parts
        )

    def body_xml(self) -> str:
        """The box on ``BOX_JOINTS`` from the table origin and the lid on ``LID_JOINT``
        at the back wall's top edge; shut (angle 0) the lid lies on the walls."""
        hx, hy, hz = self.box_half
        L, t, d = self.lid_length, self.lid_thickness, self.box_damping
        lip_t = self.wall  # the lip is as thick as a wall, flush with the front wall
        arm = robot.GRIPPER_BIT | robot.fixture_conaffinity(self.fixture_collisions)
        collide = f'contype="0" conaffinity="{arm}" condim="3" friction="0.5 0.005 0.0001"'
        lid_inertia = (
            self.lid_mass
            / 12
            * np.asarray([(2 * hy) ** 2 + t**2, L**2 + t**2, L**2 + (2 * hy) ** 2])
        )
        return f"""
<body name="{BOX}" pos="0 0 0">
  <joint name="{BOX_JOINTS[0]}" type="slide" axis="1 0 0" limited="false" damping="{d:.6g}"/>
  <joint name="{BOX_JOINTS[1]}" type="slide" axis="0 1 0" limited="false" damping="{d:.6g}"/>
  <joint name="{BOX_JOINTS[2]}" type="hinge" axis="0 0 1" limited="false"
         damping="{0.1 * d:.6g}"/>
  <inertial pos="0 0 {hz:.6g}" mass="1" diaginertia="0.003 0.002 0.004"/>
{self._walls_xml()}
  <geom name="{HULL}" type="box" size="{robot.fmt(hx, hy, hz)}" pos="0 0 {hz:.6g}"
        group="3" rgba="0 0 0 0" {collide}/>
  <body name="{LID}" pos="{hx:.6g} 0 {2 * hz:.6g}">
    <inertial pos="{robot.fmt(-L / 2, 0, t / 2)}" mass="{self.lid_mass:.6g}"
              diaginertia="{robot.fmt(*lid_inertia)}"/>
    <joint name="{LID_JOINT}" type="hinge" axis="0 1 0" range="0 {self.open_angle:.6g}"
           limited="true" damping="{self.hinge_damping:.6g}" armature="0.001"
           frictionloss="{self.hinge_friction:.6g}"/>
    <geom name="{LID}" type="box" size="{robot.fmt(L / 2, hy, t / 2)}" pos="{robot.fmt(-L / 2, 0, t / 2)}"
          {collide} material="box_lid"/>
    <geom name="{LIP}" type="box" size="{robot.fmt(lip_t / 2, hy, self.lip_height / 2)}"
          pos="{robot.fmt(-L + lip_t / 2, 0, -self.lip_height / 2)}" material="box_lid"/>
  </body>
</body>"""

    def sample_layout(self, key: jax.Array) -> BoxLayout:
        """A random layout: box xy ~ U(region), yaw ~ U(+-max_yaw); the lid on its open
        stop at ``open_angle``."""
        (base,), _ = place_layout(
            key, jnp.zeros((1, 3)), self.region_x, self.region_y, (-self.max_yaw, self.max_yaw)
        )
        lid = jnp.float32(self.open_angle)  # RLBench's fixed start (module doc)
        return BoxLayout(box_pose=base, lid_angle=lid)

    def layout_qpos(self, layout: BoxLayout) -> jax.Array:
        """The task's ``q`` [4]: box x, y, yaw, lid angle."""
        return jnp.concatenate([layout.box_pose, layout.lid_angle[None]])

    def lid_frame(self, q: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array]:
        """World hinge point (on the back wall's top outer edge, mid-width) [3], the unit
        vector along the lid from the hinge to its free edge ``e`` [3], the lid's outer
        face normal ``n`` [3] and the box's y axis ``v`` [3] (the hinge axis)."""
        x, y, yaw, theta = q[0], q[1], q[2], q[3]
        c, s = jnp.cos(yaw), jnp.sin(yaw)
        u = jnp.stack([c, s, 0.0 * c])  # box x: from the front wall towards the hinge
        v = jnp.stack([-s, c, 0.0 * c])
        z = jnp.asarray([0.0, 0.0, 1.0], q.dtype)
        hinge = jnp.stack([x, y, 0.0 * x]) + self.box_half[0] * u + 2 * self.box_half[2] * z
        e = -jnp.cos(theta) * u + jnp.sin(theta) * z
        n = jnp.sin(theta) * u + jnp.cos(theta) * z
        return hinge, e, n, v

    def object_pose(self, q: jax.Array) -> jax.Array:
        """The lid's free-edge midpoint on its outer face (x, y, z) and the box yaw [4]."""
        hinge, e, n, _ = self.lid_frame(q)
        edge = hinge + self.lid_length * e + self.lid_thickness * n
        return jnp.concatenate([edge, q[2:3]])

    def target_pose(self, q: jax.Array) -> jax.Array:
        """That point with the lid shut, and the box yaw [4]."""
        return self.object_pose(q.at[3].set(0.0))

    def success(self, q: jax.Array) -> jax.Array:
        """1.0 when the lid has travelled more than ``travel`` from ``open_angle``
        (RLBench's ``JointCondition``), else 0.0."""
        return (self.open_angle - q[3] > self.travel).astype(jnp.float32)

    def reward(self, success: jax.Array) -> jax.Array:
        """Sparse success reward, as RLBench's: 1 on a success state, else 0."""
        return success


@dataclasses.dataclass(frozen=True)
class ExpertConfig(laptop.ExpertConfig):
    """The laptop expert's waypoints and gains (``laptop.ExpertConfig``) set for the box.

    The box's hinge is 8 cm up and the lid's free edge rises to 0.22 m above the table
    as it swings upright, so the gripper travels higher than over the laptop; the
    pushing point sits a little farther along the longer lid (0.136 m against 0.12 m).
    The lid starts leaning 65 deg back past upright (its outer face turned down): there
    the pushing point is 4 mm past the free edge (``reach_back``), so the hand comes
    down behind the lid's end, below its plane, and pushes the end up and forward;
    from 126 to 143 deg open (``back_angles``) it moves back to ``reach``.
    """

    reach: float = 0.1
    travel_height: float = 0.28
    reach_back: float = 0.14


def make_expert(env, config: ExpertConfig | None = None) -> Callable[[State, jax.Array], jax.Array]:
    """The expert ``(state, key) -> action [7]`` for a close-box ``Tabletop`` env (key
    unused): the laptop's memoryless law (``laptop.lid_waypoint``: travel above the open
    lid, descend behind it, push its outer face along the closing arc) from the TCP and
    the task's ``qpos``, gripper closed, through ``envs.tabletop.expert.waypoint_action``."""
    return laptop.make_expert(env, config or ExpertConfig())
