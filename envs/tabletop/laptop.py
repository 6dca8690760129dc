"""Close laptop lid: RLBench's ``close_laptop_lid`` as The Colosseum uses it, and its expert.

RLBench (James et al., RA-L 2020) and The Colosseum (Pumacay et al., 2024) place
a laptop on the table with its lid open; the task succeeds once the lid's hinge
is (almost) closed. Here the laptop is two primitive boxes: a base on the table
and a lid on a damped hinge at the base's back edge (the edge away from the
robot), so the screen faces the robot as a laptop in use does.

Success is RLBench's ``JointCondition(Joint('joint'), 1.79)``
(``rlbench/tasks/close_laptop_lid.py``): the lid's hinge has travelled more than
``travel`` = 1.79 rad from its start. RLBench's lid starts where its scene file puts
it, the same every episode (The Colosseum's ``init_episode`` resets it there), so
here the lid starts at ``open_angle`` every episode (past the 1.79 rad travel, as
RLBench's must) and the travel ``open_angle - theta`` is read off ``q`` alone.

Coordinates (``q``, the task's part of ``qpos``): the base rides two slide
joints (world x, y) and a hinge about world z (its yaw), declared on one body
from the table origin, so the randomly placed base is in ``qpos`` as the slide
block's target is (``tasks.TARGET_JOINTS``); gravity is normal to all three and
they are heavily damped, so the base stays where the layout put it even when
the gripper leans on the lid. Then the lid angle ``theta`` from closed (0) on a
hinge about the base's y axis, opening upwards and over the back edge.

Collision: lid and base collide with the arm only, as RLBench's respondable
laptop does: the gripper and the wrist (``contype`` 0, ``conaffinity``
``robot.fixture_conaffinity``), 2 x 5 pairs; with ``fixture_collisions`` off the
gripper only (2 x 3, the setting before the laptop stopped the wrist). A lid-on-base or base-on-table
contact would add box-box and box-plane pairs to every MJX step without
changing anything: the base cannot fall (no z joint) and the lid's closed
stop is its joint limit at 0.

``object_pose`` is the midpoint of the lid's free edge on its outer face (x, y,
z) with the base's yaw; ``target_pose`` is that point with the lid closed.

The expert (``make_expert``) is a memoryless waypoint law like
``envs.tabletop.expert``'s push: the lid closes towards the robot, so the
gripper (closed, pointing down) comes down behind the lid, on its outer face's
side, and pushes that face along its closing arc.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import ClassVar, Protocol

import jax
import jax.numpy as jnp
import numpy as np
from brax.envs.base import State
from flax import struct

from envs.tabletop import expert as tabletop_expert
from envs.tabletop import robot
from envs.tabletop.geometry import place_layout

BASE = "laptop_base"  # body of the base, on the slide/hinge joints BASE_JOINTS
LID = "laptop_lid"  # body of the lid, on the hinge LID_JOINT
BASE_JOINTS = ("laptop_x", "laptop_y", "laptop_yaw")
LID_JOINT = "laptop_lid"


@struct.dataclass
class LaptopLayout:
    """One episode's laptop placement.

    Attributes:
      base_pose: [3] float32 base (x, y, yaw) on the table, metres / radians; (x, y)
        is the centre of the base's footprint.
      lid_angle: [] float32 lid angle from closed, radians.
    """

    base_pose: jax.Array
    lid_angle: jax.Array


@dataclasses.dataclass(frozen=True)
class CloseLaptopLid:
    """Close an open laptop lid.

    Attributes:
      base_half: half extents (depth along the base's x, width, thickness) of the
        base box, metres.
      lid_length: lid length from the hinge to its free edge, metres (the base's depth).
      lid_thickness: lid thickness, metres.
      lid_mass: lid mass, kg.
      hinge_damping: lid hinge viscous damping, N m s / rad.
      hinge_friction: dry friction of the lid hinge, N m: above the lid's largest
        gravity torque (``lid_mass g lid_length / 2`` = 0.12 N m when horizontal
        would be the bound; the open stop's 0.08 N m suffices), so the lid stays at
        the opening angle the layout drew, as a laptop's friction hinge holds it.
      base_damping: damping of the base's slide (N s / m) and yaw (N m s / rad) joints.
      region_x: (min, max) world x of the base centre, metres.
      region_y: (min, max) world y of the base centre, metres.
      max_yaw: base yaw ~ U(-max_yaw, max_yaw), radians (RLBench's default
        ``base_rotation_bounds`` +-pi: ``close_laptop_lid.py`` does not narrow it; 20 deg
        before, for earlier runs).
      open_angle: the lid's initial angle from closed, every episode, radians (past
        upright, so gravity holds the lid open; more than ``travel``).
      travel: success is the lid's travel from ``open_angle`` above this, radians
        (RLBench's ``JointCondition`` threshold, 1.79): a lid angle below
        ``open_angle - travel`` (6.3 deg with the defaults).
      base_rgb, lid_rgb: colours.
      fixture_collisions: lid and base stop the wrist as well as the gripper (module doc);
        off, the gripper only.
    """

    base_half: tuple[float, float, float] = (0.06, 0.1, 0.01)
    lid_length: float = 0.12
    lid_thickness: float = 0.008
    lid_mass: float = 0.2
    hinge_damping: float = 0.05
    hinge_friction: float = 0.08
    base_damping: float = 1000.0
    region_x: tuple[float, float] = (-0.04, 0.04)
    region_y: tuple[float, float] = (-0.1, 0.1)
    max_yaw: float = float(np.pi)
    open_angle: float = 1.9
    travel: float = 1.79
    base_rgb: tuple[float, float, float] = (0.25, 0.25, 0.28)
    lid_rgb: tuple[float, float, float] = (0.6, 0.62, 0.66)
    fixture_collisions: bool = True

    name: ClassVar[str] = "close_laptop_lid"
    # The Colosseum's object colour targets (colosseum/assets/configs/close_laptop_lid.yaml,
    # manip_obj_color / recv_obj_color: base_visual, lid_visual, laptop_holder: ours has no
    # holder), one tuple of our geoms per target shape, and its distractor count
    # (num_objects over its spawn boundaries).
    colosseum_parts: ClassVar[dict[str, tuple[tuple[str, ...], ...]]] = {
        "object": ((BASE,), (LID,))
    }
    colosseum_distractors: ClassVar[int] = 2
    # The Colosseum's close_laptop_lid.yaml scales laptop_holder and base (0.75-1.0); left out:
    colosseum_physics_left_out: ClassVar[dict[str, str]] = {
        "object-size": "the laptop (its lid on a hinge) is articulated (child bodies on joints), which "
        "ObjectSize cannot scale",
    }
    nq: ClassVar[int] = 4  # base x, y, yaw; lid angle
    max_angle: ClassVar[float] = float(np.deg2rad(135.0))  # the lid hinge's open stop

    def validate(self) -> None:
        """Raises ValueError on settings that cannot work."""
        for label, (lo, hi) in (("region_x", self.region_x), ("region_y", self.region_y)):
            if not lo < hi:
                raise ValueError(f"{label} must be (min, max) with min < max, got {(lo, hi)}")
        if min(self.base_half) <= 0.0 or self.lid_length <= 0.0 or self.lid_thickness <= 0.0:
            raise ValueError("laptop dimensions must be positive")
        if not 0.0 < self.travel < self.open_angle < self.max_angle:
            raise ValueError(
                f"need 0 < travel < open_angle < {self.max_angle:.3f} rad (the travel must be "
                f"possible), got travel={self.travel}, open_angle={self.open_angle}"
            )
        if self.lid_mass <= 0.0 or self.hinge_damping < 0.0 or self.base_damping <= 0.0:
            raise ValueError("lid_mass and base_damping must be positive, hinge_damping >= 0")

    @property
    def instruction(self) -> str:
        """The language goal, RLBench's ``close_laptop_lid`` description."""
        return "close laptop lid"

    def asset_xml(self) -> str:
        """``<material>`` elements of the laptop."""
        return (
            f'<material name="laptop_base" rgba="{robot.fmt(*self.base_rgb)} 1"/>\n'
            f'<material name="laptop_lid" rgba="{robot.fmt(*self.lid_rgb)} 1"/>'
        )

    def body_xml(self) -> str:
        """The base on ``BASE_JOINTS`` from the table origin and the lid on ``LID_JOINT``
        at the base's top back edge; closed (angle 0) the lid lies on the base."""
        hx, hy, hz = self.base_half
        L, t = self.lid_length, self.lid_thickness
        d = self.base_damping
        arm = robot.GRIPPER_BIT | robot.fixture_conaffinity(self.fixture_collisions)
        collide = f'contype="0" conaffinity="{arm}" condim="3" friction="0.5 0.005 0.0001"'
        return f"""
<body name="{BASE}" pos="0 0 0">
  <joint name="{BASE_JOINTS[0]}" type="slide" axis="1 0 0" limited="false" damping="{d:.6g}"/>
  <joint name="{BASE_JOINTS[1]}" type="slide" axis="0 1 0" limited="false" damping="{d:.6g}"/>
  <joint name="{BASE_JOINTS[2]}" type="hinge" axis="0 0 1" limited="false"
         damping="{0.1 * d:.6g}"/>
  <geom name="{BASE}" type="box" size="{robot.fmt(hx, hy, hz)}" pos="0 0 {hz:.6g}" mass="1"
        {collide} material="laptop_base"/>
  <body name="{LID}" pos="{hx:.6g} 0 {2 * hz:.6g}">
    <joint name="{LID_JOINT}" type="hinge" axis="0 1 0" range="0 {self.max_angle:.6g}"
           limited="true" damping="{self.hinge_damping:.6g}" armature="0.001"
           frictionloss="{self.hinge_friction:.6g}"/>
    <geom name="{LID}" type="box" size="{robot.fmt(L / 2, hy, t / 2)}" pos="{robot.fmt(-L / 2, 0, t / 2)}"
          mass="{self.lid_mass:.6g}" {collide} material="laptop_lid"/>
  </body>
</body>"""

    def sample_layout(self, key: jax.Array) -> LaptopLayout:
        """A random layout: base xy ~ U(region), yaw ~ U(+-max_yaw); the lid at
        ``open_angle``."""
        (base,), _ = place_layout(
            key, jnp.zeros((1, 3)), self.region_x, self.region_y, (-self.max_yaw, self.max_yaw)
        )
        lid = jnp.float32(self.open_angle)  # RLBench's fixed start (module doc)
        return LaptopLayout(base_pose=base, lid_angle=lid)

    def layout_qpos(self, layout: LaptopLayout) -> jax.Array:
        """The task's ``q`` [4]: base x, y, yaw, lid angle."""
        return jnp.concatenate([layout.base_pose, layout.lid_angle[None]])

    def lid_frame(self, q: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array]:
        """World hinge point (on the base's top back edge, mid-width) [3], the unit
        vector along the lid from the hinge to its free edge ``e`` [3], the lid's outer
        face normal ``n`` [3] and the base's y axis ``v`` [3] (the hinge axis)."""
        x, y, yaw, theta = q[0], q[1], q[2], q[3]
        c, s = jnp.cos(yaw), jnp.sin(yaw)
        u = jnp.stack([c, s, 0.0 * c])  # base x: from the screen towards the hinge
        v = jnp.stack([-s, c, 0.0 * c])
        z = jnp.asarray([0.0, 0.0, 1.0], q.dtype)
        hinge = jnp.stack([x, y, 0.0 * x]) + self.base_half[0] * u + 2 * self.base_half[2] * z
        e = -jnp.cos(theta) * u + jnp.sin(theta) * z
        n = jnp.sin(theta) * u + jnp.cos(theta) * z
        return hinge, e, n, v

    def _edge(self, q: jax.Array) -> jax.Array:
        hinge, e, n, _ = self.lid_frame(q)
        return hinge + self.lid_length * e + self.lid_thickness * n

    def object_pose(self, q: jax.Array) -> jax.Array:
        """The lid's free-edge midpoint on its outer face (x, y, z) and the base yaw [4]."""
        return jnp.concatenate([self._edge(q), q[2:3]])

    def target_pose(self, q: jax.Array) -> jax.Array:
        """That point with the lid closed, and the base yaw [4]."""
        return self.object_pose(q.at[3].set(0.0))

    def success(self, q: jax.Array) -> jax.Array:
        """1.0 when the lid has travelled more than ``travel`` from ``open_angle``
        (RLBench's ``JointCondition``), else 0.0."""
        return (self.open_angle - q[3] > self.travel).astype(jnp.float32)

    def reward(self, success: jax.Array) -> jax.Array:
        """Sparse success reward, as RLBench's: 1 on a success state, else 0."""
        return success


@dataclasses.dataclass(frozen=True)
class ExpertConfig:
    """Waypoints and gains of the lid-closing expert (metres, radians).

    Offsets are in the lid's frame (``CloseLaptopLid.lid_frame``): ``s`` along the
    lid from the hinge, ``o`` out of its outer face (from the hinge line), ``l``
    along the hinge axis.

    Attributes:
      reach: ``s`` of the pushing point (near the free edge, for leverage, and low
        enough on the lid that the hand box clears its edge).
      contact: ``o`` of the TCP when the finger pads touch the outer face.
      approach: ``o`` of the approach point, out from the face, where the descent ends.
      travel_height: TCP height (world z) when moving over the laptop.
      lead: the push waypoint is this far ahead (closing) along the arc, radians.
      s_tol: largest ``|s - reach|`` that still counts as at the lid.
      lateral_tol: largest ``|l|`` that still counts as at the lid.
      xy_tol: TCP counts as above the approach point within this xy distance.
      gain: proportional gain on position and rotation errors.
      reach_back: ``s`` of the pushing point for a lid leaning far back (0: ``reach`` at
        every angle): past the free edge, so the hand comes down behind the lid's end
        and pushes the end forward from below and behind, where at ``reach`` it would
        come down onto the inner face.
      back_angles: (start, end) lid angles, radians, over which the pushing point moves
        linearly from ``reach`` to ``reach_back`` (and ``s_tol`` to ``s_tol_back``).
      s_tol_back: ``s_tol`` for a lid leaning far back: tight, so the hand coming down
        behind the lid's end counts as at the lid only once below its plane.
    """

    reach: float = 0.095
    contact: float = 0.018
    approach: float = 0.06
    travel_height: float = 0.22
    lead: float = 0.35
    s_tol: float = 0.035
    lateral_tol: float = 0.06
    xy_tol: float = 0.015
    gain: float = 1.0
    reach_back: float = 0.0
    back_angles: tuple[float, float] = (2.2, 2.5)
    s_tol_back: float = 0.012


def reach_at(theta: jax.Array, cfg: ExpertConfig) -> tuple[jax.Array, jax.Array]:
    """``s`` of the pushing point [] and ``s_tol`` [] at lid angle ``theta``
    (``ExpertConfig.reach_back``)."""
    if cfg.reach_back <= 0.0:
        return jnp.asarray(cfg.reach), jnp.asarray(cfg.s_tol)
    lo, hi = cfg.back_angles
    w = jnp.clip((theta - lo) / (hi - lo), 0.0, 1.0)
    return (1.0 - w) * cfg.reach + w * cfg.reach_back, (1.0 - w) * cfg.s_tol + w * cfg.s_tol_back


class HingedLid(Protocol):
    """A task whose lid hinges on a back edge and closes towards the robot (the laptop,
    ``envs.tabletop.box.CloseBox``): ``q[3]`` is the lid angle from closed and
    ``lid_frame(q)`` is ``CloseLaptopLid.lid_frame``'s (hinge, e, n, v)."""

    def lid_frame(self, q: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array]: ...


def lid_waypoint(task: HingedLid, tcp: jax.Array, q: jax.Array, cfg: ExpertConfig) -> jax.Array:
    """Desired TCP position [3] (``make_expert``'s phases).

    1. At the lid (``|s - reach| < s_tol``, ``|l| < lateral_tol``, the TCP on the outer
       side, ``0 < o < approach + 0.03``): go to the contact point ``lead`` further
       along the closing arc, i.e. push the outer face shut (near ``o = contact``; from
       farther out it first closes in along the face normal).
    2. Above the approach point ``hinge + reach e + approach n`` (xy within ``xy_tol``):
       descend to it.
    3. Low (below ``travel_height - 0.02``) elsewhere: rise straight up (never sweep
       the lid from its inner side).
    4. High elsewhere: move at ``travel_height`` to above the approach point.
    """
    hinge, e, n, v = task.lid_frame(q)
    rel = tcp - hinge
    s, o, lat = rel @ e, rel @ n, rel @ v
    reach, s_tol = reach_at(q[3], cfg)
    at_lid = (jnp.abs(s - reach) < s_tol) & (jnp.abs(lat) < cfg.lateral_tol)
    at_lid = at_lid & (o > 0.0) & (o < cfg.approach + 0.03)
    touching = o < cfg.contact + 0.01
    # Lead the lid only once touching; the lead stops a little past closed (press shut).
    theta = jnp.where(touching, jnp.maximum(q[3] - cfg.lead, -0.05), q[3])
    _, e_w, n_w, _ = task.lid_frame(q.at[3].set(theta))
    lateral = lat * v  # keep the TCP's place along the hinge axis
    push = hinge + reach * e_w + cfg.contact * n_w + lateral
    approach = hinge + reach * e + cfg.approach * n
    above = jnp.linalg.norm(tcp[:2] - approach[:2]) < cfg.xy_tol
    high = tcp[2] > cfg.travel_height - 0.02
    lift = jnp.concatenate([tcp[:2], jnp.asarray([cfg.travel_height])])
    travel = jnp.concatenate([approach[:2], jnp.asarray([cfg.travel_height])])
    way = jnp.where(high, travel, lift)
    way = jnp.where(above, approach, way)
    return jnp.where(at_lid, push, way)


def make_expert(env, config: ExpertConfig | None = None) -> Callable[[State, jax.Array], jax.Array]:
    """The expert ``(state, key) -> action [7]`` for a ``Tabletop`` env whose task is a
    ``HingedLid`` (close laptop lid, close box; key unused): ``lid_waypoint`` from the
    TCP and the task's ``qpos``, gripper closed, the hand held at the rest pose's
    orientation (``envs.tabletop.expert``'s law)."""
    cfg = config or ExpertConfig()
    task = env.task

    def expert(state: State, key: jax.Array) -> jax.Array:
        del key  # deterministic
        data = state.pipeline_state
        tcp = data.site_xpos[env.ids.tcp_site]
        way = lid_waypoint(task, tcp, env.task_q(data.qpos), cfg)
        return tabletop_expert.waypoint_action(env, data, way, cfg.gain)

    return expert
