"""Meat on grill: RLBench's ``meat_on_grill`` as The Colosseum uses it, and its expert.

RLBench (James et al., RA-L 2020) and The Colosseum (Pumacay et al., 2024) put a
grill on the table and two pieces of meat, a chicken leg and a steak, beside it;
the variation (``MEATS``: 0 chicken, 1 steak, RLBench's ``MEAT`` list) picks the
one that goes on the grill, and "put the chicken on the grill" succeeds once that
meat lies on the grill's grate (a proximity sensor above the grate detects it)
and the gripper holds nothing. All primitives: each meat is a flat box (the
chicken longer and paler than the steak, both as wide and thick), the grill a
box firebox with ``NUM_BARS`` capsule bars across its top and its lid open behind
it, on the side away from the robot. The two meats lie side by side,
``meat_spacing`` apart along world y (chicken on the right, -y), the pair placed
as a whole.

Variation: drawn per episode from the layout key or fixed by ``variation``, the
index kept in ``q`` (``envs.tabletop.variation``); the episode's instruction is one
of RLBench's three paraphrases for that meat (``instructions``).

Success: the episode's meat centre lies over the grate (inside its rectangle, in the
grill's frame) at the height of a steak lying flat on it, within ``rest_tol``.
RLBench's second condition, ``NothingGrasped``, is ``must_release``: the env
adds it from the gripper's contacts (``envs.tabletop.grasp``) over both meats, so a
meat on the grate still held between the pads is no success. A steak held above the grate (the
expert lets go ``place_clearance`` above it) is out of the height band too, and a
steak resting on the grate stays there, so success persists once let go.

Coordinates (``q``, the task's part of ``qpos``): the chicken's free joint [7]
(position, quaternion), the steak's [7], then the grill's x, y and yaw on two
slide joints and a hinge about world z from the table origin, heavily damped (as
the hoop of ``BasketballInHoop``), so the randomly placed grill is in ``qpos``;
last the variation index.

Collision: each meat touches the table, the gripper (hand box and pads), the
grate, a hidden box (geom group 3) whose top is the bars' top (``contype``
``GRILL_BIT``; the meats' ``conaffinity`` has the bit), and the other meat; the
bars are visual. The grill stops the arm as RLBench's respondable grill does
(``robot.fixture_conaffinity``): the grate and the firebox touch the gripper
(hand box and pads), the lid, standing above the wrist's lowest point, the gripper
and the wrist; firebox and lid have ``contype`` 0, so the meats do not touch them
(as before). So the task adds ``2 x (1 + 3 + 1) + 1`` pairs of the meats and
``2 x 3 + 5`` of the arm to the gripper-table pairs of every scene. With
``fixture_collisions`` off the grate touches the meats only and the firebox and lid
are visual (the setting before the grill stopped the arm).

Grasping in MJX: with MuJoCo's default contact softness a grasped object creeps
down between the closed pads (``BasketballInHoop``'s attribute doc has the
numbers); a stiffer, harder contact on the meat (``meat_solref``, ``meat_solimp``,
weighted by ``solmix``) holds it, though not the basketball's: a box meets each
pad face to face in 4 contacts, and with the ball's near-rigid impedance the
closing pads throw it out of the grasp in MJX (``MeatOnGrill``'s attribute doc
has the numbers). The solver options of ``robot.build_xml`` stay as they are.

``object_pose`` is the episode's meat centre and yaw; ``target_pose`` is that meat
centre lying flat at the grate's centre, with the grill's yaw.

The expert (``make_expert``) is a memoryless pick-and-place law on the episode's
meat: the hand turned to the meat's yaw (the fingers close across its width), the grasp phases of
``envs.tabletop.expert.grasp_waypoint`` (above the meat with the gripper open,
descend, close, lift), then carry, ``carry_clearance`` above the grate, to above
its centre, lower to ``place_clearance`` above it and open.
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
    place_layout,
    yaw_of_quat,
    yaw_quat,
)

CHICKEN = "chicken"  # body (free joint of the same name) and geom of the chicken
STEAK = "steak"  # body (free joint of the same name) and geom of the steak
MEATS = (CHICKEN, STEAK)  # RLBench's MEAT list: variation 0 chicken, 1 steak
GRILL = "grill"  # body of the grill, on the slide/hinge joints GRILL_JOINTS
GRILL_JOINTS = ("grill_x", "grill_y", "grill_yaw")
GRATE = "grill_grate"  # hidden collision box under the bars: the meat lands on it
NUM_BARS = 5
BAR_GEOMS = tuple(f"grill_bar{i}" for i in range(NUM_BARS))
FIREBOX = "grill_firebox"
LID = "grill_lid"
GRILL_GEOMS = BAR_GEOMS + (FIREBOX, LID)  # the grill's visible geoms
GRILL_BIT = 4  # collision bit of the grate: only the meat's conaffinity has it


@struct.dataclass
class MeatLayout:
    """One episode's placement.

    Attributes:
      meat_pose: [2, 4] float32 chicken and steak (x, y, z, yaw) lying flat on the
        table, world frame, metres / radians.
      grill_pose: [3] float32 grill (x, y, yaw): the grate centre's xy and the yaw of
        the grill frame, whose +x axis points from the grate to the lid.
    """

    meat_pose: jax.Array
    grill_pose: jax.Array
    variation: jax.Array  # [] float32 index of the meat to grill in MEATS


@dataclasses.dataclass(frozen=True)
class MeatOnGrill:
    """Put the chicken or the steak on the grill.

    Attributes:
      variation: the meat to grill, an index into ``MEATS``; -1 draws it per episode
        (``envs.tabletop.variation``).
      meat_half: half extents of the steak box (length, width, thickness), metres;
        the fingers close across its width (5 cm in the 8 cm stroke of the gripper).
      chicken_length: half length of the chicken box, metres (its width and thickness
        are the steak's).
      meat_spacing: distance between the two meats' centres along world y, metres
        (the open fingers on one meat stay clear of the other at any yaws).
      meat_mass: kg.
      meat_friction: sliding friction of the meat (MuJoCo takes the larger of two
        geoms' coefficients; the pads' is 1).
      meat_solref, meat_solimp: the meat's contact softness (MuJoCo's solref
        (timeconst, dampratio) and solimp (dmin, dmax, width)), weighted ``solmix`` 10
        to 1 against the other geom's. Between MuJoCo's defaults (0.02, 1) and (0.9,
        0.95, 0.001), with which the carried meat slips 3 mm down the pads in the
        1.8 s it is held, and the basketball's (0.004, 1) and (0.99, 0.999, 0.001),
        with which the pads closing on the box (4 contacts each, face to face) flip
        it out of the grasp within 50 ms in MJX (MuJoCo C holds it). With these the
        pads press in 0.4 mm and the meat slips about 1 mm while carried.
      grate_half: half extents (x, y) of the grate in the grill frame, metres.
      grate_height: height of the grate's top (the bars' top) above the table, metres.
      bar_radius: radius of the grate's bars (capsules), metres.
      rim: the firebox reaches this far beyond the grate on every side, metres.
      lid_height: height of the open lid, metres.
      lid_tilt: the open lid leans back (away from the grate) by this, radians.
      rest_tol: success wants the meat centre within this of its height lying flat on
        the grate, metres.
      grill_damping: damping of the grill's slide (N s / m) and yaw (N m s / rad) joints.
      meat_region_x, meat_region_y: (min, max) world x / y the meats' centres start
        in (the pair's centre y is drawn so both fit).
      max_meat_yaw: meat yaw ~ U(-max_meat_yaw, max_meat_yaw), radians.
      grill_region_x, grill_region_y: (min, max) world x / y of the grate centre.
      max_yaw: grill yaw ~ U(-max_yaw, max_yaw), radians (the lid stays behind the
        grate as the robot sees it).
      meat_rgb, chicken_rgb, bar_rgb, grill_rgb: colours (``meat_rgb`` the steak's).
      placement: "whole" (RLBench's: the fixed layout, the meats side by side
        ``meat_spacing`` apart at ``meat_offset`` along the base's x, their length
        along it, and the grate centre at ``grill_offset``, the grill's yaw the
        base's, placed and turned as one, ``geometry.place_layout``) or "independent"
        (the earlier sampler: the meats' pair, their yaws and the grill drawn on their
        own in the regions above).
      meat_offset, grill_offset: x in the base frame of the meats' pair centre and of
        the grate centre, metres.
      base_region_x, base_region_y: (min, max) world x / y of the layout's base,
        metres.
      base_yaw: (min, max) base yaw, radians (RLBench's default ``base_rotation_bounds``
        +-pi: ``meat_on_grill.py`` does not narrow it).
      fixture_collisions: the grill stops the gripper and the wrist (module doc); off,
        its grate touches the meats only.
    """

    variation: int = -1
    meat_half: tuple[float, float, float] = (0.04, 0.025, 0.012)
    chicken_length: float = 0.045
    meat_spacing: float = 0.16
    meat_mass: float = 0.1
    meat_friction: float = 1.0
    meat_solref: tuple[float, float] = (0.01, 1.0)
    meat_solimp: tuple[float, float, float] = (0.95, 0.99, 0.001)
    grate_half: tuple[float, float] = (0.06, 0.09)
    grate_height: float = 0.1
    bar_radius: float = 0.004
    rim: float = 0.01
    lid_height: float = 0.12
    lid_tilt: float = 0.3
    rest_tol: float = 0.006
    grill_damping: float = 1000.0
    meat_region_x: tuple[float, float] = (-0.1, -0.01)
    meat_region_y: tuple[float, float] = (-0.18, 0.18)
    max_meat_yaw: float = float(np.pi / 2)
    grill_region_x: tuple[float, float] = (0.16, 0.21)
    grill_region_y: tuple[float, float] = (-0.12, 0.12)
    max_yaw: float = float(np.deg2rad(30.0))
    meat_rgb: tuple[float, float, float] = (0.55, 0.18, 0.12)
    chicken_rgb: tuple[float, float, float] = (0.85, 0.62, 0.35)
    bar_rgb: tuple[float, float, float] = (0.75, 0.75, 0.78)
    grill_rgb: tuple[float, float, float] = (0.12, 0.12, 0.13)
    placement: str = "whole"
    meat_offset: float = -0.12
    grill_offset: float = 0.12
    base_region_x: tuple[float, float] = (0.03, 0.07)
    base_region_y: tuple[float, float] = (-0.05, 0.05)
    base_yaw: tuple[float, float] = (-float(np.pi), float(np.pi))
    fixture_collisions: bool = True

    name: ClassVar[str] = "meat_on_grill"
    # The Colosseum's object colour targets (colosseum/assets/configs/meat_on_grill.yaml,
    # manip_obj_color / recv_obj_color: chicken_visual, steak_visual / grill_visual), one
    # tuple of our geoms per target shape, and its distractor count (num_objects over its
    # spawn boundaries).
    colosseum_parts: ClassVar[dict[str, tuple[tuple[str, ...], ...]]] = {
        "object": tuple((m,) for m in MEATS),
        "receiver": (GRILL_GEOMS,),
    }
    colosseum_distractors: ClassVar[int] = 2
    # The Colosseum's physical factors of colosseum/assets/configs/meat_on_grill.yaml: factor ->
    # entries (roles of colosseum_parts, low, high, same draw), lab.suites COLOSSEUM_PHYSICS.
    colosseum_physics: ClassVar[
        dict[str, tuple[tuple[tuple[str, ...], float, float, bool], ...]]
    ] = {
        "object-size": ((("object",), 0.65, 1.15, True),),
    }
    # Success constants that follow an object's size (envs.tabletop.env: field -> geom).
    size_fields: ClassVar[dict[str, str]] = {"meat_half": STEAK, "chicken_length": CHICKEN}
    # RLBench's ``NothingGrasped``: no meat is held at success (``envs.tabletop.grasp``).
    must_release: ClassVar[tuple[str, ...]] = MEATS
    nq: ClassVar[int] = 18  # chicken, steak free joints [7 + 7]; grill x, y, yaw; variation
    num_variations: ClassVar[int] = len(MEATS)
    variation_names: ClassVar[tuple[str, ...]] = MEATS

    @staticmethod
    def index(q: jax.Array) -> jax.Array:
        """The episode's meat [] int32, its position in ``MEATS``."""
        return variation_lib.index(q[17])

    @staticmethod
    def instructions(k: int) -> tuple[str, ...]:
        """RLBench's ``init_episode`` descriptions of variation ``k``."""
        meat = MEATS[k]
        return (
            f"put the {meat} on the grill",
            f"pick up the {meat} and place it on the grill",
            f"grill the {meat}",
        )

    def meat_q(self, q: jax.Array) -> jax.Array:
        """The episode's meat's free-joint coordinates [7] (position, quaternion)."""
        return jnp.where(self.index(q) == 0, q[0:7], q[7:14])

    def grill_q(self, q: jax.Array) -> jax.Array:
        """The grill's x, y, yaw [3]."""
        return q[14:17]

    def validate(self) -> None:
        """Raises ValueError on settings that cannot work."""
        variation_lib.check(self.variation, self.num_variations, self.name)
        for label, (lo, hi) in (
            ("meat_region_x", self.meat_region_x),
            ("meat_region_y", self.meat_region_y),
            ("grill_region_x", self.grill_region_x),
            ("grill_region_y", self.grill_region_y),
        ):
            if not lo < hi:
                raise ValueError(f"{label} must be (min, max) with min < max, got {(lo, hi)}")
        length, width, thick = self.meat_half
        if not (0.01 <= width <= 0.03 and width <= length <= 0.06 and 0.008 <= thick <= width):
            raise ValueError(
                f"meat_half must be (length, width, thickness) with a width of 1-3 cm (the "
                f"gripper opens 8 cm), length >= width and 0.8 cm <= thickness <= width, "
                f"got {self.meat_half}"
            )
        positive = (self.meat_mass, self.meat_friction, self.grill_damping, self.bar_radius)
        if min(positive) <= 0.0 or min(self.rest_tol, self.rim, self.lid_height) <= 0.0:
            raise ValueError(
                "meat_mass, meat_friction, grill_damping, bar_radius, rest_tol, rim and "
                "lid_height must be positive"
            )
        robot.check_solref("meat_solref", self.meat_solref)
        if not length <= self.chicken_length <= 0.06:
            raise ValueError(
                f"chicken_length must be in [{length}, 0.06] m, got {self.chicken_length}"
            )
        # With the open fingers (4 cm either side plus the pads) on one meat at any yaw,
        # the other meat's nearest point stays 1 cm away.
        if self.meat_spacing < self.meat_radius() + 0.06:
            raise ValueError(
                f"meat_spacing must be >= {self.meat_radius() + 0.06:.3f} m, got {self.meat_spacing}"
            )
        if self.meat_spacing >= np.diff(self.meat_region_y)[0]:
            raise ValueError(
                f"meat_spacing {self.meat_spacing} does not fit meat_region_y {self.meat_region_y}"
            )
        if self.meat_radius() >= min(self.grate_half):
            raise ValueError(
                f"grate_half {self.grate_half} must hold the meat at any yaw (its half "
                f"diagonal is {self.meat_radius():.3f} m)"
            )
        if not 0.05 <= self.grate_height <= 0.25 or 2 * self.bar_radius >= self.grate_height:
            raise ValueError(f"grate_height must be in [0.05, 0.25] m, got {self.grate_height}")
        if not 0.0 <= self.max_yaw <= np.pi / 3:
            raise ValueError(f"max_yaw must be in [0, pi/3], got {self.max_yaw}")
        if not 0.0 <= self.max_meat_yaw <= np.pi / 2:
            raise ValueError(f"max_meat_yaw must be in [0, pi/2], got {self.max_meat_yaw}")
        check_placement(self.placement, self.name)
        check_bounds("base_yaw", self.base_yaw)
        check_ranges(base_region_x=self.base_region_x, base_region_y=self.base_region_y)
        # The meats lie clear of the firebox in the fixed layout.
        need = self.firebox_half()[0] + self.chicken_length + 0.02
        if self.grill_offset - self.meat_offset < need:
            raise ValueError(
                f"grill_offset - meat_offset must be at least {need:.3f} m (the meats clear "
                f"of the grill), got {self.grill_offset - self.meat_offset:.3f}"
            )
        # The meat starts clear of the grill's footprint at any pair of yaws.
        gap = self.grill_region_x[0] - self.meat_region_x[1]
        need = self.footprint_reach() + self.meat_radius()
        if gap < need:
            raise ValueError(
                f"grill_region_x must start {need:.3f} m beyond meat_region_x, got a gap of "
                f"{gap:.3f} m"
            )

    @property
    def instruction(self) -> str:
        """RLBench's first description of the fixed variation (of variation 0 when drawn
        per episode; the env names the episode's own)."""
        return self.instructions(max(self.variation, 0))[0]

    # -- geometry ---------------------------------------------------------------------

    def meat_radius(self) -> float:
        """Half diagonal of the larger meat's footprint (the chicken's), metres."""
        return float(np.hypot(max(self.meat_half[0], self.chicken_length), self.meat_half[1]))

    def half_extents(self, meat: str) -> tuple[float, float, float]:
        """Half extents of ``meat``'s box (length, width, thickness), metres."""
        _, width, thick = self.meat_half
        return (self.chicken_length, width, thick) if meat == CHICKEN else self.meat_half

    def firebox_half(self) -> tuple[float, float]:
        """Half extents (x, y) of the firebox: the grate's plus the rim."""
        return self.grate_half[0] + self.rim, self.grate_half[1] + self.rim

    def footprint_reach(self) -> float:
        """Largest reach along world x of the firebox from the grate centre over grill
        yaws within ``max_yaw``: ``hx cos(yaw) + hy sin(|yaw|)`` grows with ``|yaw|`` up to
        ``atan(hy / hx)``, beyond ``pi/3`` for a grate at least as wide as it is deep."""
        hx, hy = self.firebox_half()
        yaw = min(self.max_yaw, float(np.arctan2(hy, hx)))
        return float(hx * np.cos(yaw) + hy * np.sin(yaw))

    def asset_xml(self) -> str:
        """``<material>`` elements of the meat and the grill."""
        return (
            f'<material name="{CHICKEN}" rgba="{robot.fmt(*self.chicken_rgb)} 1"/>\n'
            f'<material name="{STEAK}" rgba="{robot.fmt(*self.meat_rgb)} 1"/>\n'
            f'<material name="grill_bar" rgba="{robot.fmt(*self.bar_rgb)} 1"/>\n'
            f'<material name="{GRILL}" rgba="{robot.fmt(*self.grill_rgb)} 1"/>'
        )

    def _grill_geoms(self) -> str:
        """The grate (hidden), firebox and lid, colliding with the meats and the arm
        (module doc), and the bars (visual)."""
        (gx, gy), h, r = self.grate_half, self.grate_height, self.bar_radius
        t = 0.005  # half thickness of the grate box
        low = robot.fixture_conaffinity(self.fixture_collisions, wrist=False)
        tall = robot.fixture_conaffinity(self.fixture_collisions)
        # Firebox and lid: the arm's only (visual in the old setting).
        firebox = f'conaffinity="{low}" group="0" condim="3" ' if low else ""
        lid = f'conaffinity="{tall}" group="0" condim="3" ' if tall else ""
        out = [
            f'<geom name="{GRATE}" type="box" size="{robot.fmt(gx, gy, t)}" '
            f'pos="{robot.fmt(0, 0, h - t)}" mass="0.2" contype="{GRILL_BIT}" conaffinity="{low}" '
            f'group="3" condim="3" friction="0.8 0.005 0.0001" rgba="0 0 0 0"/>'
        ]
        for i, x in enumerate(-gx + (np.arange(NUM_BARS) + 0.5) * 2 * gx / NUM_BARS):
            out.append(
                f'<geom name="{BAR_GEOMS[i]}" type="capsule" size="{r:.6g}" '
                f'fromto="{robot.fmt(x, -gy, h - r, x, gy, h - r)}" mass="0.02" '
                f'material="grill_bar"/>'
            )
        (bx, by), top = self.firebox_half(), h - 2 * r
        out.append(
            f'<geom name="{FIREBOX}" type="box" size="{robot.fmt(bx, by, top / 2)}" '
            f'pos="{robot.fmt(0, 0, top / 2)}" mass="1" {firebox}material="{GRILL}"/>'
        )
        # The open lid stands on the firebox's back edge (+x, away from the robot),
        # leaning back by lid_tilt (turned about the grill's y axis).
        half, tilt = self.lid_height / 2, self.lid_tilt
        centre = (bx + half * np.sin(tilt), 0.0, top + half * np.cos(tilt))
        out.append(
            f'<geom name="{LID}" type="box" size="{robot.fmt(0.004, by, half)}" '
            f'pos="{robot.fmt(*centre)}" quat="{robot.fmt(np.cos(tilt / 2), 0, np.sin(tilt / 2), 0)}" '
            f'mass="0.3" {lid}material="{GRILL}"/>'
        )
        return "\n  ".join(out)

    def body_xml(self) -> str:
        """The chicken and the steak (free bodies), the grill on ``GRILL_JOINTS`` from the
        table origin, the variation's body."""
        dmp = self.grill_damping
        meats = "".join(
            f"""
<body name="{m}" pos="0 0 {self.meat_half[2]:.6g}">
  <joint name="{m}" type="free"/>
  <geom name="{m}" type="box" size="{robot.fmt(*self.half_extents(m))}" mass="{self.meat_mass:.6g}"
        contype="1" conaffinity="{1 | GRILL_BIT}" group="0" condim="3"
        friction="{self.meat_friction:.6g} 0.005 0.0001" solref="{robot.fmt(*self.meat_solref)}"
        solimp="{robot.fmt(*self.meat_solimp)}" solmix="10" material="{m}"/>
</body>"""
            for m in MEATS
        )
        return f"""{meats}
<body name="{GRILL}" pos="0 0 0">
  <joint name="{GRILL_JOINTS[0]}" type="slide" axis="1 0 0" limited="false" damping="{dmp:.6g}"/>
  <joint name="{GRILL_JOINTS[1]}" type="slide" axis="0 1 0" limited="false" damping="{dmp:.6g}"/>
  <joint name="{GRILL_JOINTS[2]}" type="hinge" axis="0 0 1" limited="false"
         damping="{0.1 * dmp:.6g}"/>
  {self._grill_geoms()}
</body>{variation_lib.body_xml()}"""

    # -- layout, poses, success ---------------------------------------------------------

    def sample_layout(self, key: jax.Array) -> MeatLayout:
        """A random layout (``placement``): RLBench's, the meats and the grill placed and
        turned as one (``geometry.place_layout``), or the earlier independent draws
        (``sample_independent``); the meat to grill ~ U(MEATS) unless ``variation``
        fixes it."""
        if self.placement == "independent":
            return self.sample_independent(key)
        half = 0.5 * self.meat_spacing
        pieces = jnp.asarray(
            [
                [self.meat_offset, -half, 0.0],  # chicken
                [self.meat_offset, half, 0.0],  # steak
                [self.grill_offset, 0.0, 0.0],
            ]
        )
        k_var = jax.random.fold_in(key, 2)
        world, _ = place_layout(key, pieces, self.base_region_x, self.base_region_y, self.base_yaw)
        z = jnp.full((2, 1), self.meat_half[2], jnp.float32)
        return MeatLayout(
            meat_pose=jnp.concatenate([world[:2, :2], z, world[:2, 2:]], axis=1),
            grill_pose=world[2],
            variation=variation_lib.choose(k_var, self.variation, self.num_variations),
        )

    def sample_independent(self, key: jax.Array) -> MeatLayout:
        """The earlier layout: the meats' pair centre ~ U(meat region, y narrowed by half the
        spacing), chicken at -y and steak at +y of it, each yaw ~ U(+-max_meat_yaw); grill
        xy ~ U(grill region), grill yaw ~ U(+-max_yaw); the meat to grill ~ U(MEATS)
        unless ``variation`` fixes it. The regions are apart (``validate``), so no draw
        overlaps."""
        k_meat, k_meat_yaw, k_grill, k_yaw, k_var = jax.random.split(key, 5)

        def uniform(k, rx, ry):
            lo = jnp.asarray([rx[0], ry[0]], jnp.float32)
            hi = jnp.asarray([rx[1], ry[1]], jnp.float32)
            return jax.random.uniform(k, (2,), minval=lo, maxval=hi)

        half = 0.5 * self.meat_spacing
        pair_y = (self.meat_region_y[0] + half, self.meat_region_y[1] - half)
        centre = uniform(k_meat, self.meat_region_x, pair_y)
        offsets = jnp.asarray([[0.0, -half], [0.0, half]], jnp.float32)  # chicken, steak
        meat_xy = centre + offsets
        m = self.max_meat_yaw
        meat_yaw = jax.random.uniform(k_meat_yaw, (2, 1), minval=-m, maxval=m)
        grill_xy = uniform(k_grill, self.grill_region_x, self.grill_region_y)
        yaw = jax.random.uniform(k_yaw, (1,), minval=-self.max_yaw, maxval=self.max_yaw)
        z = jnp.full((2, 1), self.meat_half[2], jnp.float32)
        return MeatLayout(
            meat_pose=jnp.concatenate([meat_xy, z, meat_yaw], axis=1),
            grill_pose=jnp.concatenate([grill_xy, yaw]),
            variation=variation_lib.choose(k_var, self.variation, self.num_variations),
        )

    def layout_qpos(self, layout: MeatLayout) -> jax.Array:
        """The task's ``q`` [18]: chicken and steak positions and yaw quaternions, grill
        x, y, yaw, the variation."""
        meats = [jnp.concatenate([p[:3], yaw_quat(p[3])]) for p in layout.meat_pose]
        return jnp.concatenate([*meats, layout.grill_pose, layout.variation[None]])

    def grate_centre(self, q: jax.Array) -> jax.Array:
        """World position [3] of the centre of the grate's top."""
        return jnp.concatenate([q[14:16], jnp.full((1,), self.grate_height, q.dtype)])

    def object_pose(self, q: jax.Array) -> jax.Array:
        """The episode's meat centre (x, y, z) and yaw [4]."""
        meat = self.meat_q(q)
        return jnp.concatenate([meat[:3], yaw_of_quat(meat[3:7])[None]])

    def target_pose(self, q: jax.Array) -> jax.Array:
        """The meat centre lying flat at the grate's centre and the grill yaw [4]."""
        z = jnp.full((1,), self.grate_height + self.meat_half[2], q.dtype)
        return jnp.concatenate([q[14:16], z, q[16:17]])

    def over_grate(self, q: jax.Array) -> jax.Array:
        """Whether the episode's meat centre lies inside the grate's rectangle (grill
        frame), in xy."""
        rel = self.meat_q(q)[:2] - q[14:16]
        c, s = jnp.cos(q[16]), jnp.sin(q[16])
        local = jnp.stack([c * rel[0] + s * rel[1], -s * rel[0] + c * rel[1]])
        return jnp.all(jnp.abs(local) <= jnp.asarray(self.grate_half, q.dtype))

    def success(self, q: jax.Array) -> jax.Array:
        """1.0 when the episode's meat centre lies over the grate (inside its rectangle in
        the grill frame) within ``rest_tol`` of the height of the meat lying flat on it
        (RLBench's ``DetectedCondition(meat, success_sensor)``; the other meat does not
        count); else 0.0."""
        z = self.meat_q(q)[2]
        lying = jnp.abs(z - self.grate_height - self.meat_half[2]) < self.rest_tol
        return (self.over_grate(q) & lying).astype(jnp.float32)

    def reward(self, success: jax.Array) -> jax.Array:
        """Sparse success reward, as RLBench's: 1 on a success state, else 0."""
        return success


@dataclasses.dataclass(frozen=True)
class ExpertConfig(tabletop_expert.PlaceConfig):
    """The pick-and-place law's settings (``tabletop_expert.PlaceConfig``) for the meat.

    Attributes:
      grasp_offset: as ``GraspConfig``'s, the TCP 3 mm above the meat centre (the pad
        tips 6 mm above the table, 1.8 cm of the 2.4 cm thick meat between the pads).
      carry_clearance: the meat's bottom this far above the grate while carried, metres.
      place_clearance: ... and this far above it where the gripper opens, metres (above
        the success band, so a held steak never counts as lying on the grate).
    """

    grasp_offset: float = 0.003
    carry_clearance: float = 0.04
    place_clearance: float = 0.015


def meat_waypoint(
    task: MeatOnGrill,
    tcp: jax.Array,
    yaw: jax.Array,
    width: jax.Array,
    q: jax.Array,
    cfg: ExpertConfig,
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Desired TCP position [3], gripper command [] (-1 closed, +1 open) and hand yaw []:
    ``tabletop_expert.place_waypoint`` with the meat, carried ``carry_clearance`` above
    the grate to above its centre and let go ``place_clearance`` above it; a meat lying
    over the grate (above its top) and not held counts as placed."""
    meat_q = task.meat_q(q)
    meat = meat_q[:3]
    centre = task.grate_centre(q)
    above_bottom = task.meat_half[2] + cfg.grasp_offset  # TCP above the meat's bottom
    carry_z = centre[2] + cfg.carry_clearance + above_bottom
    place_z = centre[2] + cfg.place_clearance + above_bottom
    on_grate = task.over_grate(q) & (meat[2] > task.grate_height)
    return tabletop_expert.place_waypoint(
        tcp, yaw, width, meat, yaw_of_quat(meat_q[3:7]), task.meat_half[1],
        centre, carry_z, place_z, on_grate, cfg,
    )  # fmt: skip


def make_expert(env, config: ExpertConfig | None = None) -> Callable[[State, jax.Array], jax.Array]:
    """The expert ``(state, key) -> action [7]`` for a meat-on-grill ``Tabletop`` env (key
    unused): ``meat_waypoint`` from the TCP, the hand's yaw, the finger opening and the
    task's ``qpos``, the hand held pointing down at the rest pose's orientation turned by
    that yaw."""
    cfg = config or ExpertConfig()
    return tabletop_expert.make_turning_expert(
        env, lambda tcp, yaw, width, q: meat_waypoint(env.task, tcp, yaw, width, q, cfg), cfg.gain
    )
