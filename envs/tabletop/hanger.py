"""Move hanger: RLBench's ``move_hanger`` as The Colosseum uses it, and its expert.

RLBench (James et al., RA-L 2020) and The Colosseum (Pumacay et al., 2024) hang a
clothes hanger on one of two horizontal poles of a rack; "move hanger onto the
other rack" succeeds once the hanger hangs on the second pole. All primitives
here: the rack is two parallel capsule rails (``RAILS``, the first, where the
hanger starts, nearer the robot at yaw 0) on capsule posts; the hanger's hook is
an inverted V of two capsule arms (``ARMS``) that meet at its apex, under a short
capsule grip bar there (``HOOK``, the part the gripper holds), and a capsule frame
hangs from the arms' ends (two shoulders and a bottom bar, ``FRAME``), all in the
hanger's x-z plane, across the rails. The V centres the hook on a rail: a hook
bar resting across a round rail on one contact is unstable in MuJoCo (4 mm
off centre it tilts and creeps 1.5 cm sideways within 3 s), a V sitting on the
rail on two contacts, one per arm, slides back to its apex.

Success: the apex lies over the second rail (within ``across_tol`` across it and
within the rail's length along it) at the height of a hook resting on it, within
``rest_tol``. RLBench's second condition, ``NothingGrasped``, is ``must_release``:
the env adds it from the gripper's contacts (``envs.tabletop.grasp``), so a hanger
on the rail still held between the pads is no success. A hanger held above the rail
(the expert lets go ``release_clearance`` above it) is out of the height band too,
and a hanger resting on the rail stays there, so success persists once let go.

Coordinates (``q``, the task's part of ``qpos``): the hanger's free joint [7]
(the apex, quaternion), then the rack's x, y and yaw on two slide
joints and a hinge about world z from the table origin, heavily damped (as the
grill of ``MeatOnGrill``), so the randomly placed rack is in ``qpos``.

Collision: the grip bar touches the table and the gripper (hand box and pads);
the arms touch the rails only (``contype`` 0, ``conaffinity`` ``RACK_BIT``); the
rails (``contype`` ``RACK_BIT``) stop the arm as RLBench's respondable rack does,
touching the gripper and the wrist (``robot.fixture_conaffinity``). The posts,
under the rails' ends and below the hand whenever it holds the hook over a rail,
and the frame are visual. So the task adds ``1 + 3`` pairs of the grip bar,
``2 x 2`` of the arms and ``2 x 5`` of the arm to the gripper-table pairs of every
scene. With ``fixture_collisions`` off the rails touch the hanger's arms only (the
setting before the rack stopped the arm).

Grasping in MJX: the grip bar has ``MeatOnGrill``'s stiffer, harder contact
(``hanger_solref``, ``hanger_solimp``, weighted by ``solmix``), which holds it
between the pads while the hanger is carried.

``object_pose`` is the apex and the hanger's yaw; ``target_pose`` is the apex of
a hook resting on the middle of the second rail, with the rack's yaw.

The expert (``make_expert``) is a memoryless pick-and-place law: the hand turned
to the hanger's yaw (the fingers close across the grip bar, along the rails), the
grasp phases of ``envs.tabletop.expert.grasp_waypoint`` (above the grip bar with
the gripper open, descend, close), then lift straight up until the whole hanger
clears the rails, carry at that height to above the second rail's middle, lower to
``release_clearance`` above the resting height and open.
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
from envs.tabletop.geometry import (
    check_bounds,
    check_placement,
    transform_layout,
    wrap_half_turn,
    yaw_of_quat,
    yaw_quat,
)

HANGER = "hanger"  # body (free joint of the same name) of the hanger
HOOK = "hanger_hook"  # the grip bar at the hook's apex: held by the gripper
ARMS = ("hanger_arm0", "hanger_arm1")  # the hook's inverted V: rests on a rail
FRAME = ("hanger_shoulder0", "hanger_shoulder1", "hanger_bottom")  # visual
HANGER_GEOMS = (HOOK,) + ARMS + FRAME
RACK = "rack"  # body of the rack, on the slide/hinge joints RACK_JOINTS
RACK_JOINTS = ("rack_x", "rack_y", "rack_yaw")
RAILS = ("rack_rail0", "rack_rail1")  # the hanger starts on the first
POSTS = ("rack_post0", "rack_post1", "rack_post2", "rack_post3")  # visual
RACK_GEOMS = RAILS + POSTS
RACK_BIT = 4  # collision bit of the rails: only the arms' conaffinity has it


@struct.dataclass
class HangerLayout:
    """One episode's placement.

    Attributes:
      hanger_pose: [4] float32 apex (x, y, z) and hanger yaw, world frame, metres /
        radians: resting on the first rail.
      rack_pose: [3] float32 rack (x, y, yaw): the midpoint between the rails' middles
        and the yaw of the rack frame, whose +x axis points from the first rail to the
        second and whose y axis runs along the rails.
    """

    hanger_pose: jax.Array
    rack_pose: jax.Array


@dataclasses.dataclass(frozen=True)
class MoveHanger:
    """Move the hanger from the first rail onto the second.

    Attributes:
      hook_radius: radius of the hanger's capsules, metres (the pads close on the grip
        bar, 1 cm thick).
      grip_half: half length of the grip bar (along the hanger's x), metres.
      arm_half_width: the arms reach this far either side of the apex, metres.
      arm_slope: the arms' slope down from the apex, radians (steep enough for a rail
        landing on an arm to slide to the apex: ``tan(arm_slope) > arm_friction``).
      frame_half_width: the frame's bottom bar reaches this far either side, metres.
      frame_depth: the bottom bar's axis this far below the apex, metres.
      hanger_mass: kg, half in the grip bar, the rest spread over the arms and frame.
      grip_friction: sliding friction of the grip bar (against the pads).
      arm_friction: sliding friction of the arms (against the rails).
      hanger_solref, hanger_solimp: the grip bar's contact softness (as
        ``MeatOnGrill``'s ``meat_solref`` and ``meat_solimp``), weighted ``solmix`` 10
        to 1.
      rail_radius: radius of the rails, metres.
      rail_half_length: half length of each rail, metres.
      rail_height: height of the rails' axes above the table, metres.
      rail_gap: distance between the rails' axes, metres.
      across_tol: success wants the apex within this of the rail's axis across it, metres.
      rest_tol: ... and within this of its resting height on the rail, metres.
      rack_damping: damping of the rack's slide (N s / m) and yaw (N m s / rad) joints.
      rack_region_x, rack_region_y: (min, max) world x / y of the rack centre.
      max_yaw: rack yaw ~ U(-max_yaw, max_yaw), radians.
      max_offset: the hanger starts U(-max_offset, max_offset) along the first rail
        from its middle, metres.
      hanger_rgb, rack_rgb: colours.
      placement: "whole" (RLBench's: ``move_hanger.py`` keeps the task where its scene
        puts it, ``is_static_workspace``, and moves only the hanger along x by
        U(-0.1, 0.3) m: here the rack stands at ``static_rack`` every episode and the
        hanger starts U(``offset_range``) along the first rail, ``geometry
        .transform_layout``) or "independent" (the earlier sampler: the rack drawn in
        the region above, turned within ``max_yaw``, the hanger within ``max_offset``).
      static_rack: the rack's (x, y, yaw) under "whole", metres / radians.
      offset_range: (min, max) of the hanger's start along the first rail from its
        middle under "whole", metres (RLBench's 40 cm of travel does not fit our 18 cm
        rail: the hook's arms stay on it).
      fixture_collisions: the rails stop the gripper and the wrist (module doc); off,
        they touch the hanger's arms only.
    """

    hook_radius: float = 0.005
    grip_half: float = 0.012
    arm_half_width: float = 0.025
    arm_slope: float = float(np.deg2rad(50.0))
    frame_half_width: float = 0.06
    frame_depth: float = 0.08
    hanger_mass: float = 0.05
    grip_friction: float = 1.0
    arm_friction: float = 0.5
    hanger_solref: tuple[float, float] = (0.01, 1.0)
    hanger_solimp: tuple[float, float, float] = (0.95, 0.99, 0.001)
    rail_radius: float = 0.006
    rail_half_length: float = 0.09
    rail_height: float = 0.14
    rail_gap: float = 0.14
    across_tol: float = 0.01
    rest_tol: float = 0.005
    rack_damping: float = 1000.0
    rack_region_x: tuple[float, float] = (0.0, 0.08)
    rack_region_y: tuple[float, float] = (-0.12, 0.12)
    max_yaw: float = float(np.deg2rad(30.0))
    max_offset: float = 0.03
    hanger_rgb: tuple[float, float, float] = (0.2, 0.35, 0.8)
    rack_rgb: tuple[float, float, float] = (0.6, 0.45, 0.3)
    placement: str = "whole"
    static_rack: tuple[float, float, float] = (0.04, 0.0, 0.0)
    offset_range: tuple[float, float] = (-0.04, 0.04)
    fixture_collisions: bool = True

    name: ClassVar[str] = "move_hanger"
    # The Colosseum's object colour targets (colosseum/assets/configs/move_hanger.yaml,
    # manip_obj_color / recv_obj_color: clothes_hanger_visual0 / the rack's six shapes, our
    # two rails and four posts one each), one tuple of our geoms per target shape, and its
    # distractor count (num_objects over its spawn boundaries).
    colosseum_parts: ClassVar[dict[str, tuple[tuple[str, ...], ...]]] = {
        "object": (HANGER_GEOMS,),
        "receiver": tuple((g,) for g in RACK_GEOMS),
    }
    colosseum_distractors: ClassVar[int] = 4
    # RLBench's ``NothingGrasped``: the hanger is let go at success (``envs.tabletop.grasp``).
    must_release: ClassVar[tuple[str, ...]] = (HANGER,)
    nq: ClassVar[int] = 10  # hanger free joint [7]; rack x, y, yaw

    def validate(self) -> None:
        """Raises ValueError on settings that cannot work."""
        for label, (lo, hi) in (
            ("rack_region_x", self.rack_region_x),
            ("rack_region_y", self.rack_region_y),
        ):
            if not lo < hi:
                raise ValueError(f"{label} must be (min, max) with min < max, got {(lo, hi)}")
        positive = (
            self.hanger_mass,
            self.grip_friction,
            self.arm_friction,
            self.rail_radius,
            self.grip_half,
            self.across_tol,
            self.rest_tol,
            self.rack_damping,
        )
        if min(positive) <= 0.0:
            raise ValueError(
                "hanger_mass, grip_friction, arm_friction, rail_radius, grip_half, "
                "across_tol, rest_tol and rack_damping must be positive"
            )
        if not 0.003 <= self.hook_radius <= 0.015:
            raise ValueError(
                f"hook_radius must be in [0.003, 0.015] m (the gripper opens 8 cm), got "
                f"{self.hook_radius}"
            )
        robot.check_solref("hanger_solref", self.hanger_solref)
        if not np.arctan(self.arm_friction) < self.arm_slope < np.deg2rad(75.0):
            raise ValueError(
                f"arm_slope must be steeper than atan(arm_friction) (a rail on an arm slides "
                f"to the apex) and below 75 deg, got {self.arm_slope}"
            )
        if self.arm_contact() > 0.8 * self.arm_half_width / np.cos(self.arm_slope):
            raise ValueError(
                f"arm_half_width {self.arm_half_width} is too short: a resting rail touches "
                f"the arms {self.arm_contact():.4f} m from the apex"
            )
        if not self.arm_half_width < self.frame_half_width < self.rail_gap - self.rail_radius:
            raise ValueError(
                f"frame_half_width must lie between arm_half_width and the rail gap less a "
                f"rail radius (the hanger on one rail clear of the other), got "
                f"{self.frame_half_width}"
            )
        if not self.arm_drop() < self.frame_depth < self.rest_height() - 0.03:
            raise ValueError(
                f"frame_depth must lie between the arms' drop {self.arm_drop():.3f} m and 3 cm "
                f"less than the resting height {self.rest_height():.3f} m (the frame clear of "
                f"the table), got {self.frame_depth}"
            )
        if not 0.08 <= self.rail_height <= 0.25:
            raise ValueError(f"rail_height must be in [0.08, 0.25] m, got {self.rail_height}")
        if not 0.0 <= self.max_offset <= self.rail_half_length - 2 * self.arm_half_width:
            raise ValueError(
                f"max_offset must be in [0, rail_half_length - 2 arm_half_width], got "
                f"{self.max_offset}"
            )
        if not 0.0 <= self.max_yaw <= np.pi / 3:
            raise ValueError(f"max_yaw must be in [0, pi/3], got {self.max_yaw}")
        check_placement(self.placement, self.name)
        reach = self.rail_half_length - 2 * self.arm_half_width
        lo, hi = self.offset_range
        if not -reach - 1e-9 <= lo <= hi <= reach + 1e-9:
            raise ValueError(
                f"offset_range must be (min, max) within +-(rail_half_length - 2 "
                f"arm_half_width) = +-{reach:.3f} m, got {tuple(self.offset_range)}"
            )
        check_bounds("static_rack yaw", (self.static_rack[2], self.static_rack[2]))

    @property
    def instruction(self) -> str:
        """The language goal, RLBench's ``move_hanger`` description."""
        return "move hanger onto the other rack"

    # -- geometry ---------------------------------------------------------------------

    def arm_drop(self) -> float:
        """How far the arms' ends lie below the apex, metres."""
        return float(self.arm_half_width * np.tan(self.arm_slope))

    def arm_contact(self) -> float:
        """Distance from the apex along an arm's axis to where a resting rail touches it,
        metres: the rail's axis lies ``hook_radius + rail_radius`` from both arms' axes."""
        return float((self.hook_radius + self.rail_radius) * np.tan(self.arm_slope))

    def rest_height(self) -> float:
        """Height of the apex of a hook resting on a rail, metres: the rail's axis lies
        ``(hook_radius + rail_radius) / cos(arm_slope)`` below it."""
        return float(
            self.rail_height + (self.hook_radius + self.rail_radius) / np.cos(self.arm_slope)
        )

    def asset_xml(self) -> str:
        """``<material>`` elements of the hanger and the rack."""
        return (
            f'<material name="{HANGER}" rgba="{robot.fmt(*self.hanger_rgb)} 1"/>\n'
            f'<material name="{RACK}" rgba="{robot.fmt(*self.rack_rgb)} 1"/>'
        )

    def _hanger_geoms(self) -> str:
        """The grip bar (colliding with the gripper and the table), the arms (colliding
        with the rails) and the frame (visual), in the body frame whose origin is the
        apex and whose x-z plane is the hanger's."""
        r, g, m = self.hook_radius, self.grip_half, self.hanger_mass
        a, v = self.arm_half_width, self.arm_drop()
        w, h = self.frame_half_width, self.frame_depth
        out = [
            f'<geom name="{HOOK}" type="capsule" size="{r:.6g}" '
            f'fromto="{robot.fmt(-g, 0, 0, g, 0, 0)}" mass="{0.5 * m:.6g}" contype="1" '
            f'conaffinity="1" group="0" condim="3" '
            f'friction="{self.grip_friction:.6g} 0.005 0.0001" '
            f'solref="{robot.fmt(*self.hanger_solref)}" '
            f'solimp="{robot.fmt(*self.hanger_solimp)}" solmix="10" material="{HANGER}"/>'
        ]
        for i, x in enumerate((-a, a)):
            out.append(
                f'<geom name="{ARMS[i]}" type="capsule" size="{r:.6g}" '
                f'fromto="{robot.fmt(0, 0, 0, x, 0, -v)}" mass="{0.1 * m:.6g}" contype="0" '
                f'conaffinity="{RACK_BIT}" group="0" condim="3" '
                f'friction="{self.arm_friction:.6g} 0.005 0.0001" material="{HANGER}"/>'
            )
        for i, x in enumerate((-a, a)):
            out.append(
                f'<geom name="{FRAME[i]}" type="capsule" size="{r:.6g}" '
                f'fromto="{robot.fmt(x, 0, -v, np.sign(x) * w, 0, -h)}" mass="{0.1 * m:.6g}" '
                f'contype="0" conaffinity="0" material="{HANGER}"/>'
            )
        out.append(
            f'<geom name="{FRAME[2]}" type="capsule" size="{r:.6g}" '
            f'fromto="{robot.fmt(-w, 0, -h, w, 0, -h)}" mass="{0.1 * m:.6g}" contype="0" '
            f'conaffinity="0" material="{HANGER}"/>'
        )
        return "\n  ".join(out)

    def _rack_geoms(self) -> str:
        """The rails (colliding with the hanger's arms and the arm) along the rack's y at
        x = -+gap/2, and a post under each rail end (visual)."""
        r, half, z, g = self.rail_radius, self.rail_half_length, self.rail_height, self.rail_gap
        arm = robot.fixture_conaffinity(self.fixture_collisions)
        out = []
        for i, x in enumerate((-g / 2, g / 2)):
            out.append(
                f'<geom name="{RAILS[i]}" type="capsule" size="{r:.6g}" '
                f'fromto="{robot.fmt(x, -half, z, x, half, z)}" mass="0.1" '
                f'contype="{RACK_BIT}" conaffinity="{arm}" group="0" condim="3" '
                f'friction="0.8 0.005 0.0001" material="{RACK}"/>'
            )
            for j, y in enumerate((-half, half)):
                out.append(
                    f'<geom name="{POSTS[2 * i + j]}" type="capsule" size="{r:.6g}" '
                    f'fromto="{robot.fmt(x, y, r, x, y, z)}" mass="0.1" contype="0" '
                    f'conaffinity="0" material="{RACK}"/>'
                )
        return "\n  ".join(out)

    def body_xml(self) -> str:
        """The hanger (free body) and the rack on ``RACK_JOINTS`` from the table origin."""
        dmp = self.rack_damping
        return f"""
<body name="{HANGER}" pos="0 0 {self.rest_height():.6g}">
  <joint name="{HANGER}" type="free"/>
  {self._hanger_geoms()}
</body>
<body name="{RACK}" pos="0 0 0">
  <joint name="{RACK_JOINTS[0]}" type="slide" axis="1 0 0" limited="false" damping="{dmp:.6g}"/>
  <joint name="{RACK_JOINTS[1]}" type="slide" axis="0 1 0" limited="false" damping="{dmp:.6g}"/>
  <joint name="{RACK_JOINTS[2]}" type="hinge" axis="0 0 1" limited="false"
         damping="{0.1 * dmp:.6g}"/>
  {self._rack_geoms()}
</body>"""

    # -- layout, poses, success ---------------------------------------------------------

    def rail_point(self, rack: jax.Array, rail: int, along: jax.Array) -> jax.Array:
        """World xy [2] of the point ``along`` the rail ``rail`` (0 or 1) from its middle,
        for the rack (x, y, yaw) ``rack`` [3]."""
        c, s = jnp.cos(rack[2]), jnp.sin(rack[2])
        local_x = (rail - 0.5) * self.rail_gap
        return rack[:2] + jnp.stack([c * local_x - s * along, s * local_x + c * along])

    def sample_layout(self, key: jax.Array) -> HangerLayout:
        """A random layout (``placement``): RLBench's, the rack at ``static_rack`` and the
        hanger on its first rail U(``offset_range``) from the middle, or the earlier
        independent draws (``sample_independent``)."""
        if self.placement == "independent":
            return self.sample_independent(key)
        lo, hi = self.offset_range
        along = jax.random.uniform(key, (), minval=lo, maxval=hi)
        # The layout in the rack's frame: the rack itself and the hanger's apex on the
        # first rail, its plane across the rails.
        pieces = jnp.stack(
            [jnp.zeros(3), jnp.stack([jnp.float32(-0.5 * self.rail_gap), along, jnp.float32(0.0)])]
        )
        rack, hanger = transform_layout(jnp.asarray(self.static_rack, jnp.float32), pieces)
        z = jnp.full((1,), self.rest_height(), jnp.float32)
        return HangerLayout(
            hanger_pose=jnp.concatenate([hanger[:2], z, hanger[2:]]), rack_pose=rack
        )

    def sample_independent(self, key: jax.Array) -> HangerLayout:
        """The earlier layout: rack xy ~ U(rack region), yaw ~ U(+-max_yaw); the hanger rests
        on the first rail, U(+-max_offset) along it from its middle, turned with the rack
        (its plane across the rails)."""
        k_rack, k_yaw, k_offset = jax.random.split(key, 3)
        lo = jnp.asarray([self.rack_region_x[0], self.rack_region_y[0]], jnp.float32)
        hi = jnp.asarray([self.rack_region_x[1], self.rack_region_y[1]], jnp.float32)
        rack_xy = jax.random.uniform(k_rack, (2,), minval=lo, maxval=hi)
        yaw = jax.random.uniform(k_yaw, (1,), minval=-self.max_yaw, maxval=self.max_yaw)
        rack = jnp.concatenate([rack_xy, yaw])
        along = jax.random.uniform(k_offset, (), minval=-self.max_offset, maxval=self.max_offset)
        xy = self.rail_point(rack, 0, along)
        z = jnp.full((1,), self.rest_height(), jnp.float32)
        return HangerLayout(hanger_pose=jnp.concatenate([xy, z, yaw]), rack_pose=rack)

    def layout_qpos(self, layout: HangerLayout) -> jax.Array:
        """The task's ``q`` [10]: apex and hanger yaw quaternion, rack x, y, yaw."""
        pose = layout.hanger_pose
        return jnp.concatenate([pose[:3], yaw_quat(pose[3]), layout.rack_pose])

    def object_pose(self, q: jax.Array) -> jax.Array:
        """Hook bar centre (x, y, z) and hanger yaw [4]."""
        return jnp.concatenate([q[:3], yaw_of_quat(q[3:7])[None]])

    def target_pose(self, q: jax.Array) -> jax.Array:
        """The apex of a hook resting on the second rail's middle and the rack yaw [4]."""
        xy = self.rail_point(q[7:10], 1, jnp.zeros((), q.dtype))
        z = jnp.full((1,), self.rest_height(), q.dtype)
        return jnp.concatenate([xy, z, q[9:10]])

    def rail_frame(self, q: jax.Array, rail: int) -> jax.Array:
        """The apex's (across, along) offset [2] from the middle of rail ``rail``
        in the rack frame (across: the rack's x, along: its y, the rail's axis)."""
        rel = q[:2] - self.rail_point(q[7:10], rail, jnp.zeros((), q.dtype))
        c, s = jnp.cos(q[9]), jnp.sin(q[9])
        return jnp.stack([c * rel[0] + s * rel[1], -s * rel[0] + c * rel[1]])

    def on_rail(self, q: jax.Array, rail: int) -> jax.Array:
        """Whether the apex lies over rail ``rail`` (within ``across_tol`` across it,
        within its length along it), in xy."""
        local = self.rail_frame(q, rail)
        return (jnp.abs(local[0]) <= self.across_tol) & (jnp.abs(local[1]) <= self.rail_half_length)

    def success(self, q: jax.Array) -> jax.Array:
        """1.0 when the apex lies over the second rail (``on_rail``) within ``rest_tol``
        of the height of a hook resting on it; else 0.0."""
        resting = jnp.abs(q[2] - self.rest_height()) < self.rest_tol
        return (self.on_rail(q, 1) & resting).astype(jnp.float32)

    def reward(self, success: jax.Array) -> jax.Array:
        """Sparse success reward, as RLBench's: 1 on a success state, else 0."""
        return success


@dataclasses.dataclass(frozen=True)
class ExpertConfig(tabletop_expert.GraspConfig):
    """The grasp phases' settings (``tabletop_expert.GraspConfig``) plus the turn and the
    carry.

    Attributes:
      approach_height: as ``GraspConfig``'s, lower than its 8 cm (the grip bar is high).
      squeeze: as ``GraspConfig``'s; the grip bar is 1 cm thick, so shut on nothing (an
        opening of 0) does not count as holding it.
      yaw_tol: the hand descends onto the grip bar only once turned within this of the
        hanger's yaw (modulo half a turn), radians.
      carry_clearance: the apex this far above its resting height while carried, metres:
        the whole hanger, its frame's bottom bar too, passes above the rails (the frame
        does not collide with them, but the cameras see it).
      release_clearance: ... and this far above it where the gripper opens, metres (above
        the success band, so a held hanger never counts as hanging).
      place_tol: lower once the apex is this close (xy) to above the second rail's
        middle, metres (twice this once on the way down).
    """

    approach_height: float = 0.05
    squeeze: float = 0.006
    yaw_tol: float = 0.1
    carry_clearance: float = 0.09
    release_clearance: float = 0.01
    place_tol: float = 0.004


def hanger_waypoint(
    task: MoveHanger,
    tcp: jax.Array,
    yaw: jax.Array,
    width: jax.Array,
    q: jax.Array,
    cfg: ExpertConfig,
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Desired TCP position [3], gripper command [] (-1 closed, +1 open) and hand yaw [].

    The hand turns to the hanger's yaw, the one of its two (half a turn apart) nearest
    the hand's ``yaw`` (so the fingers close across the grip bar).

    1. Hanger over the second rail, not held and not above the carry height: open, rise
       to the carry height.
    2. Held, above the second rail's middle and lowered to the release height: open,
       hold still.
    3. Held elsewhere: lift straight up to the carry height, move at it until the hook
       bar is above the second rail's middle, lower to the release height (gripper
       closed). The TCP's target is offset by the apex's offset from the TCP, so the
       apex, not the TCP, goes to the rail.
    4. Otherwise: ``grasp_waypoint``'s phases (approach open, descend, close), the
       descent held back while the hand is not yet turned within ``yaw_tol``.
    """
    hook = q[:3]
    turn = wrap_half_turn(yaw_of_quat(q[3:7]) - yaw)
    target = task.target_pose(q)[:3]
    carry_z = target[2] + cfg.carry_clearance + cfg.grasp_offset
    release_z = target[2] + cfg.release_clearance + cfg.grasp_offset
    held = tabletop_expert.holding(tcp, hook, width, task.hook_radius, cfg)
    lifted = tcp[2] > carry_z - 0.01
    off = jnp.linalg.norm(hook[:2] - target[:2])
    # Twice the tolerance once on the way down, so the descent does not turn back on a
    # small drift.
    over = off < jnp.where(lifted, 1.0, 2.0) * cfg.place_tol
    near = off < 4.0 * cfg.place_tol
    goal_xy = tcp[:2] + target[:2] - hook[:2]
    carry_xy = jnp.where(lifted | near, goal_xy, tcp[:2])
    carry = jnp.concatenate([carry_xy, jnp.where(over, release_z, carry_z)[None]])
    way, grip = tabletop_expert.grasp_waypoint(tcp, hook, width, carry, task.hook_radius, cfg)
    # Not turned yet: no descent onto the grip bar.
    descending = ~held & (grip > 0.0) & (jnp.abs(turn) > cfg.yaw_tol)
    way = jnp.where(descending, way.at[2].set(jnp.maximum(way[2], tcp[2])), way)
    placed = held & over & (tcp[2] < release_z + cfg.z_tol)
    hung = task.on_rail(q, 1) & (hook[2] < task.rest_height() + cfg.carry_clearance) & ~held
    release = placed | hung
    hold_z = jnp.where(placed, tcp[2], jnp.maximum(tcp[2], carry_z))
    hold = jnp.concatenate([tcp[:2], hold_z[None]])
    return jnp.where(release, hold, way), jnp.where(release, 1.0, grip), yaw + turn


def make_expert(env, config: ExpertConfig | None = None) -> Callable[[State, jax.Array], jax.Array]:
    """The expert ``(state, key) -> action [7]`` for a move-hanger ``Tabletop`` env (key
    unused): ``hanger_waypoint`` from the TCP, the hand's yaw, the finger opening and the
    task's ``qpos``, the hand held pointing down at the rest pose's orientation turned by
    that yaw."""
    cfg = config or ExpertConfig()
    return tabletop_expert.make_turning_expert(
        env, lambda tcp, yaw, width, q: hanger_waypoint(env.task, tcp, yaw, width, q, cfg), cfg.gain
    )
