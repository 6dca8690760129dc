"""Basketball in hoop: RLBench's ``basketball_in_hoop`` as The Colosseum uses it, and its expert.

RLBench (James et al., RA-L 2020) and The Colosseum (Pumacay et al., 2024) put a
ball on the table and a basketball hoop (a ring on a backboard and post) beside
it; "put the ball in the hoop" succeeds once the ball has dropped through the
ring. Here everything is primitives: the ring is ``RING_SEGMENTS`` capsules
around a regular polygon, a net of ``RING_SEGMENTS`` capsule strands runs from
the ring's corners down to an apex below its centre (a funnel), and a box
backboard and a capsule post stand behind the ring, on the side away from the
robot.

Success: the ball centre lies in the net, i.e. below the ring plane, above the
net's apex and within the ring's inner radius of its axis. The net is closed at
the bottom (its strands meet at the apex) and too dense for the ball to pass
between strands, so a ball can only get there by dropping through the ring, and
it comes to rest there: success is a state of ``q`` that persists, where a ball
falling through an open net would be inside the ring for a fraction of a 50 ms
control step (RLBench's proximity sensor is read at every physics step).

Coordinates (``q``, the task's part of ``qpos``): the ball's free joint [7]
(position, quaternion), then the hoop's x, y and yaw on two slide joints and a
hinge about world z from the table origin, heavily damped (the base of
``CloseLaptopLid`` does the same), so the randomly placed hoop is in ``qpos``.

Collision: the ball touches the table, the gripper (hand box and pads) and the
ring and net capsules (``contype`` ``HOOP_BIT``; the ball's ``conaffinity`` has
the bit). The hoop stops the arm as RLBench's respondable hoop does
(``basket_ball_hoop_respondable``, Colosseum's ``recv_obj_size`` target): the ring
touches the gripper (hand box and pads), the backboard and post (``contype`` 0, so
not the ball, as before) the gripper and the wrist (``robot.fixture_conaffinity``);
the net, inside the ring and below it, meets only fingers that came through the
ring and is left to the ball. So the task adds ``1 + 3 + 2 RING_SEGMENTS`` pairs of
the ball and ``3 RING_SEGMENTS + 2 x 5`` of the arm to the gripper-table pairs of
every scene. With ``fixture_collisions`` off the hoop touches the ball only and the
board and post are visual (the setting before the hoop stopped the arm).

Grasping in MJX: with MuJoCo's default contact softness the closed fingers
(25 N each) press 4 mm into the ball and it creeps down out of the pads within
about 1.5 s, in MuJoCo C as in MJX, whatever its mass, friction or condim; a
stiffer, harder contact on the ball (``ball_solref``, ``ball_solimp``, weighted
by ``solmix``) holds it (``BasketballInHoop``'s attribute doc has the numbers).
The solver options of ``robot.build_xml`` stay as they are.

``object_pose`` is the ball centre (yaw 0: a ball has none); ``target_pose`` is
the point on the hoop's axis where the ball rests in the net, with the hoop's yaw.

The expert (``make_expert``) is a memoryless pick-and-place law: the grasp phases
of ``envs.tabletop.expert.grasp_waypoint`` (above the ball with the gripper
open, descend, close, lift), then carry, ``carry_clearance`` above the ring, to
above the ring's centre and open.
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
from envs.tabletop.geometry import check_bounds, check_placement, check_ranges, place_layout

BALL = "ball"  # body (free joint of the same name) and geom of the ball
HOOP = "hoop"  # body of the hoop, on the slide/hinge joints HOOP_JOINTS
HOOP_JOINTS = ("hoop_x", "hoop_y", "hoop_yaw")
RING_SEGMENTS = 6
RING_GEOMS = tuple(f"hoop_ring{i}" for i in range(RING_SEGMENTS))
NET_GEOMS = tuple(f"hoop_net{i}" for i in range(RING_SEGMENTS))
BOARD = "hoop_board"
POST = "hoop_post"
HOOP_GEOMS = RING_GEOMS + NET_GEOMS + (BOARD, POST)
HOOP_BIT = 4  # collision bit of the ring and net: only the ball's conaffinity has it


@struct.dataclass
class BasketballLayout:
    """One episode's placement.

    Attributes:
      ball_pos: [3] float32 ball centre on the table, world frame, metres.
      hoop_pose: [3] float32 hoop (x, y, yaw): the ring centre's xy and the yaw
        of the hoop frame, whose -x axis points from the backboard through the ring.
    """

    ball_pos: jax.Array
    hoop_pose: jax.Array


@dataclasses.dataclass(frozen=True)
class BasketballInHoop:
    """Put the ball in the hoop.

    Attributes:
      ball_radius: metres (a 5 cm ball fits the 8 cm stroke of the gripper).
      ball_mass: kg.
      ball_friction: sliding friction of the ball (MuJoCo takes the larger of two
        geoms' coefficients; the pads' is 1).
      ball_solref, ball_solimp: the ball's contact softness (MuJoCo's solref
        (timeconst, dampratio) and solimp (dmin, dmax, width)), weighted ``solmix`` 10
        to 1 against the other geom's. Stiffer and harder than MuJoCo's defaults
        (0.02, 1) and (0.9, 0.95, 0.001): with those the 25 N of each closed finger
        press 4 mm into the ball, which then creeps down between the pads (1 cm in
        the first second, out of the grasp soon after, in MuJoCo C and MJX alike;
        heavier, lighter, higher friction or condim 4 and 6 do not stop it). With
        these the pads press in 0.1 mm and the ball creeps under 1 mm/s.
      ball_damping: viscous damping of the ball's free joint (N s / m, N m s / rad):
        rolling resistance (condim 3 contacts have none), so a ball knocked on the
        table comes to rest within about a second; its drag on a 10 cm fall is below 1 %.
      ring_radius: inner radius of the ring (apothem of its polygon less the
        capsule radius), metres.
      ring_height: height of the ring's plane above the table, metres.
      net_depth: the net's apex this far below the ring plane, metres.
      tube_radius: radius of the ring's capsules, metres.
      net_radius: radius of the net's strands (capsules), metres.
      hoop_damping: damping of the hoop's slide (N s / m) and yaw (N m s / rad) joints.
      ball_region_x, ball_region_y: (min, max) world x / y of the ball's start.
      hoop_region_x, hoop_region_y: (min, max) world x / y of the ring centre.
      max_yaw: hoop yaw ~ U(-max_yaw, max_yaw), radians (the board stays behind
        the ring as the robot sees it).
      ball_rgb, hoop_rgb, board_rgb: colours (RLBench's ball is orange).
      placement: "whole" (RLBench's: the fixed layout, ball at ``-spacing / 2`` and
        ring centre at ``+spacing / 2`` along the base's x, the hoop's yaw the base's,
        placed and turned as one, ``geometry.place_layout``) or "independent" (the
        earlier sampler: ball, hoop and its yaw drawn on their own in the regions above).
      spacing: ball-to-ring-centre distance of the fixed layout, metres.
      base_region_x, base_region_y: (min, max) world x / y of the layout's base (the
        midpoint of ball and ring centre), metres.
      base_yaw: (min, max) base yaw, radians (RLBench's ``base_rotation_bounds``,
        +-pi/4 in ``basketball_in_hoop.py``).
      fixture_collisions: the hoop stops the gripper and the wrist (module doc); off,
        it touches the ball only.
    """

    ball_radius: float = 0.025
    ball_mass: float = 0.05
    ball_friction: float = 1.0
    ball_solref: tuple[float, float] = (0.004, 1.0)
    ball_solimp: tuple[float, float, float] = (0.99, 0.999, 0.001)
    ball_damping: float = 0.02
    ring_radius: float = 0.055
    ring_height: float = 0.2
    net_depth: float = 0.09
    tube_radius: float = 0.005
    net_radius: float = 0.003
    hoop_damping: float = 1000.0
    ball_region_x: tuple[float, float] = (-0.1, 0.03)
    ball_region_y: tuple[float, float] = (-0.18, 0.18)
    hoop_region_x: tuple[float, float] = (0.13, 0.2)
    hoop_region_y: tuple[float, float] = (-0.15, 0.15)
    max_yaw: float = float(np.deg2rad(30.0))
    ball_rgb: tuple[float, float, float] = (0.9, 0.45, 0.1)
    hoop_rgb: tuple[float, float, float] = (0.8, 0.1, 0.1)
    board_rgb: tuple[float, float, float] = (0.92, 0.92, 0.95)
    placement: str = "whole"
    spacing: float = 0.2
    base_region_x: tuple[float, float] = (0.03, 0.07)
    base_region_y: tuple[float, float] = (-0.1, 0.1)
    base_yaw: tuple[float, float] = (-float(np.pi / 4), float(np.pi / 4))
    fixture_collisions: bool = True

    name: ClassVar[str] = "basketball_in_hoop"
    # The Colosseum's object colour targets
    # (colosseum/assets/configs/basketball_in_hoop.yaml, manip_obj_color / recv_obj_color:
    # ball / basket_ball_hoop_visual), one tuple of our geoms per target shape, and its
    # distractor count (num_objects over its spawn boundaries).
    colosseum_parts: ClassVar[dict[str, tuple[tuple[str, ...], ...]]] = {
        "object": ((BALL,),),
        "receiver": (HOOP_GEOMS,),
    }
    colosseum_distractors: ClassVar[int] = 4
    # The Colosseum's physical factors of colosseum/assets/configs/basketball_in_hoop.yaml: factor ->
    # entries (roles of colosseum_parts, low, high, same draw), lab.suites COLOSSEUM_PHYSICS.
    colosseum_physics: ClassVar[
        dict[str, tuple[tuple[tuple[str, ...], float, float, bool], ...]]
    ] = {
        "object-size": ((("object",), 0.75, 1.25, False),),
        "receiver-size": ((("receiver",), 0.75, 1.15, False),),
    }
    # Success constants that follow an object's size (envs.tabletop.env: field -> geom):
    # the hoop scales about its origin on the table, its ring and net with it.
    size_fields: ClassVar[dict[str, str]] = {
        "ring_radius": RING_GEOMS[0],
        "ring_height": RING_GEOMS[0],
        "net_depth": RING_GEOMS[0],
    }
    nq: ClassVar[int] = 10  # ball free joint [7]; hoop x, y, yaw

    def validate(self) -> None:
        """Raises ValueError on settings that cannot work."""
        for label, (lo, hi) in (
            ("ball_region_x", self.ball_region_x),
            ("ball_region_y", self.ball_region_y),
            ("hoop_region_x", self.hoop_region_x),
            ("hoop_region_y", self.hoop_region_y),
        ):
            if not lo < hi:
                raise ValueError(f"{label} must be (min, max) with min < max, got {(lo, hi)}")
        if not 0.015 <= self.ball_radius <= 0.035:
            raise ValueError(
                f"ball_radius must be in [0.015, 0.035] m (the gripper opens 8 cm), "
                f"got {self.ball_radius}"
            )
        positive = (self.ball_mass, self.ball_friction, self.hoop_damping, self.ball_damping)
        if min(positive) <= 0.0 or min(self.tube_radius, self.net_radius) <= 0.0:
            raise ValueError(
                "ball_mass, ball_friction, ball_damping, hoop_damping, tube_radius and "
                "net_radius must be positive"
            )
        robot.check_solref("ball_solref", self.ball_solref)
        if not self.ball_radius + 0.01 <= self.ring_radius <= 0.1:
            raise ValueError(
                f"ring_radius must leave the ball 1 cm of play and be at most 0.1 m, got "
                f"{self.ring_radius} for a {self.ball_radius} m ball"
            )
        if self.rest_depth() >= self.net_depth or self.rest_depth() <= self.ball_radius:
            raise ValueError(
                f"net_depth {self.net_depth} m: the ball must rest in the net below the ring"
            )
        if not (self.ring_height - self.net_depth >= 0.1 and self.ring_height <= 0.35):
            raise ValueError(
                f"the net's apex must stay 0.1 m above the table and the ring at most 0.35 m "
                f"high, got ring_height {self.ring_height}, net_depth {self.net_depth}"
            )
        # The ball starts clear of the ring (its edge outside the ring's outer edge).
        gap = self.hoop_region_x[0] - self.ball_region_x[1]
        if gap < self.ring_radius + 2 * self.tube_radius + self.ball_radius:
            raise ValueError(
                f"hoop_region_x must start {self.ring_radius + 2 * self.tube_radius + self.ball_radius:.3f}"
                f" m beyond ball_region_x, got a gap of {gap:.3f} m"
            )
        if not 0.0 <= self.max_yaw <= np.pi / 3:
            raise ValueError(f"max_yaw must be in [0, pi/3], got {self.max_yaw}")
        check_placement(self.placement, self.name)
        check_bounds("base_yaw", self.base_yaw)
        check_ranges(base_region_x=self.base_region_x, base_region_y=self.base_region_y)
        if self.spacing < self.ring_radius + 2 * self.tube_radius + self.ball_radius:
            raise ValueError(
                f"spacing must keep the ball clear of the ring (at least "
                f"{self.ring_radius + 2 * self.tube_radius + self.ball_radius:.3f} m), got "
                f"{self.spacing}"
            )

    @property
    def instruction(self) -> str:
        """The language goal, RLBench's ``basketball_in_hoop`` description."""
        return "put the ball in the hoop"

    # -- geometry ---------------------------------------------------------------------

    def _corner_radius(self) -> float:
        """Distance of the ring's polygon corners from its axis (capsule axes)."""
        apothem = self.ring_radius + self.tube_radius
        return apothem / np.cos(np.pi / RING_SEGMENTS)

    def rest_depth(self) -> float:
        """Depth below the ring plane of the ball centre resting in the net, metres.

        Each strand runs from a corner (radius ``R``, depth 0) to the apex (radius 0,
        depth ``D``); the ball centre on the axis at depth ``h`` touches it when its
        distance to the strand's line, ``R (D - h) / sqrt(R^2 + D^2)``, equals the ball's
        plus the strand's radius.
        """
        big_r, d = self._corner_radius(), self.net_depth
        return d - (self.ball_radius + self.net_radius) * np.hypot(big_r, d) / big_r

    def asset_xml(self) -> str:
        """``<material>`` elements of the ball and the hoop."""
        return (
            f'<material name="{BALL}" rgba="{robot.fmt(*self.ball_rgb)} 1"/>\n'
            f'<material name="hoop" rgba="{robot.fmt(*self.hoop_rgb)} 1"/>\n'
            f'<material name="{BOARD}" rgba="{robot.fmt(*self.board_rgb)} 1"/>'
        )

    def _hoop_geoms(self) -> str:
        """Ring, net, board and post: colliding with the ball and the arm (module doc)."""
        big_r, z, d, t = self._corner_radius(), self.ring_height, self.net_depth, self.tube_radius
        ring = robot.fixture_conaffinity(self.fixture_collisions, wrist=False)
        collide = f'contype="{HOOP_BIT}" conaffinity="{ring}" group="0" condim="3" material="hoop"'
        net = f'contype="{HOOP_BIT}" conaffinity="0" group="0" condim="3" material="hoop"'
        # Board and post: the arm's only (visual in the old setting).
        arm = robot.fixture_conaffinity(self.fixture_collisions)
        board = f'conaffinity="{arm}" group="0" condim="3" ' if arm else ""
        angles = (np.arange(RING_SEGMENTS) + 0.5) * 2 * np.pi / RING_SEGMENTS
        corners = np.stack([big_r * np.cos(angles), big_r * np.sin(angles)], -1)
        out = []
        for i in range(RING_SEGMENTS):
            p0, p1 = corners[i], corners[(i + 1) % RING_SEGMENTS]
            out.append(
                f'<geom name="{RING_GEOMS[i]}" type="capsule" size="{t:.6g}" '
                f'fromto="{robot.fmt(*p0, z, *p1, z)}" mass="0.01" {collide}/>'
            )
        for i in range(RING_SEGMENTS):
            out.append(
                f'<geom name="{NET_GEOMS[i]}" type="capsule" size="{self.net_radius:.6g}" '
                f'fromto="{robot.fmt(*corners[i], z, 0, 0, z - d)}" mass="0.005" {net}/>'
            )
        # Backboard and post behind the ring (+x of the hoop frame), away from the robot.
        bx = big_r + 0.02
        out.append(
            f'<geom name="{BOARD}" type="box" size="{robot.fmt(0.006, 0.11, 0.08)}" '
            f'pos="{robot.fmt(bx, 0, z + 0.05)}" mass="0.2" {board}material="{BOARD}"/>'
        )
        out.append(
            f'<geom name="{POST}" type="capsule" size="0.012" '
            f'fromto="{robot.fmt(bx + 0.02, 0, 0, bx + 0.02, 0, z + 0.1)}" mass="0.5" '
            f'{board}material="{BOARD}"/>'
        )
        return "\n  ".join(out)

    def body_xml(self) -> str:
        """The ball (free body) and the hoop on ``HOOP_JOINTS`` from the table origin."""
        r, dmp = self.ball_radius, self.hoop_damping
        return f"""
<body name="{BALL}" pos="0 0 {r:.6g}">
  <joint name="{BALL}" type="free" damping="{self.ball_damping:.6g}"/>
  <geom name="{BALL}" type="sphere" size="{r:.6g}" mass="{self.ball_mass:.6g}"
        contype="1" conaffinity="{1 | HOOP_BIT}" group="0" condim="3"
        friction="{self.ball_friction:.6g} 0.005 0.0001" solref="{robot.fmt(*self.ball_solref)}"
        solimp="{robot.fmt(*self.ball_solimp)}" solmix="10" material="{BALL}"/>
</body>
<body name="{HOOP}" pos="0 0 0">
  <joint name="{HOOP_JOINTS[0]}" type="slide" axis="1 0 0" limited="false" damping="{dmp:.6g}"/>
  <joint name="{HOOP_JOINTS[1]}" type="slide" axis="0 1 0" limited="false" damping="{dmp:.6g}"/>
  <joint name="{HOOP_JOINTS[2]}" type="hinge" axis="0 0 1" limited="false"
         damping="{0.1 * dmp:.6g}"/>
  {self._hoop_geoms()}
</body>"""

    # -- layout, poses, success ---------------------------------------------------------

    def sample_layout(self, key: jax.Array) -> BasketballLayout:
        """A random layout (``placement``): RLBench's, ball and hoop ``spacing`` apart,
        placed and turned as one (``geometry.place_layout``), or the earlier
        independent draws (``sample_independent``)."""
        if self.placement == "independent":
            return self.sample_independent(key)
        pieces = jnp.asarray([[-self.spacing / 2, 0.0, 0.0], [self.spacing / 2, 0.0, 0.0]])
        (ball, hoop), _ = place_layout(
            key, pieces, self.base_region_x, self.base_region_y, self.base_yaw
        )
        ball = jnp.concatenate([ball[:2], jnp.full((1,), self.ball_radius, jnp.float32)])
        return BasketballLayout(ball_pos=ball, hoop_pose=hoop)

    def sample_independent(self, key: jax.Array) -> BasketballLayout:
        """The earlier layout: ball xy ~ U(ball region), hoop xy ~ U(hoop region), hoop
        yaw ~ U(+-max_yaw); the regions are apart (``validate``), so no draw overlaps."""
        k_ball, k_hoop, k_yaw = jax.random.split(key, 3)

        def uniform(k, rx, ry):
            lo = jnp.asarray([rx[0], ry[0]], jnp.float32)
            hi = jnp.asarray([rx[1], ry[1]], jnp.float32)
            return jax.random.uniform(k, (2,), minval=lo, maxval=hi)

        ball_xy = uniform(k_ball, self.ball_region_x, self.ball_region_y)
        hoop_xy = uniform(k_hoop, self.hoop_region_x, self.hoop_region_y)
        yaw = jax.random.uniform(k_yaw, (1,), minval=-self.max_yaw, maxval=self.max_yaw)
        ball = jnp.concatenate([ball_xy, jnp.full((1,), self.ball_radius, jnp.float32)])
        return BasketballLayout(ball_pos=ball, hoop_pose=jnp.concatenate([hoop_xy, yaw]))

    def layout_qpos(self, layout: BasketballLayout) -> jax.Array:
        """The task's ``q`` [10]: ball position and unit quaternion, hoop x, y, yaw."""
        quat = jnp.asarray([1.0, 0.0, 0.0, 0.0], jnp.float32)
        return jnp.concatenate([layout.ball_pos, quat, layout.hoop_pose])

    def ring_centre(self, q: jax.Array) -> jax.Array:
        """World position [3] of the ring's centre."""
        return jnp.concatenate([q[7:9], jnp.full((1,), self.ring_height, q.dtype)])

    def object_pose(self, q: jax.Array) -> jax.Array:
        """Ball centre (x, y, z) and yaw 0 [4]."""
        return jnp.concatenate([q[:3], jnp.zeros((1,), q.dtype)])

    def target_pose(self, q: jax.Array) -> jax.Array:
        """The ball centre at rest in the net (on the hoop's axis) and the hoop yaw [4]."""
        rest = q[7:9], jnp.full((1,), self.ring_height - self.rest_depth(), q.dtype)
        return jnp.concatenate([*rest, q[9:10]])

    def success(self, q: jax.Array) -> jax.Array:
        """1.0 when the ball centre lies in the net: within ``ring_radius`` of the hoop's
        axis, below the ring plane and above the net's apex; else 0.0."""
        ball = q[:3]
        inside = jnp.linalg.norm(ball[:2] - q[7:9]) < self.ring_radius
        z = ball[2] - self.ring_height
        return (inside & (z < 0.0) & (z > -self.net_depth)).astype(jnp.float32)

    def reward(self, success: jax.Array) -> jax.Array:
        """Sparse success reward, as RLBench's: 1 on a success state, else 0."""
        return success


@dataclasses.dataclass(frozen=True)
class ExpertConfig(tabletop_expert.GraspConfig):
    """The grasp phases' settings (``tabletop_expert.GraspConfig``) plus the carry.

    Attributes:
      grasp_offset: as ``GraspConfig``'s, the TCP 6 mm below the ball centre.
      carry_clearance: the ball's bottom this far above the ring while carried, metres.
      release_tol: open once the ball centre is this close (xy) to the ring's axis.
    """

    grasp_offset: float = -0.006  # pads low on the ball, tips 1 cm above the table
    carry_clearance: float = 0.04
    release_tol: float = 0.01


def basketball_waypoint(
    task: BasketballInHoop, tcp: jax.Array, width: jax.Array, q: jax.Array, cfg: ExpertConfig
) -> tuple[jax.Array, jax.Array]:
    """Desired TCP position [3] and gripper command [] (-1 closed, +1 open).

    1. Ball over or in the hoop (within ``ring_radius`` of its axis, above the apex)
       and not held, or held within ``release_tol`` of the axis: open and hold still
       (the ball drops through the ring into the net).
    2. Held elsewhere: lift straight up to the carry height, then move at it to above
       the ring centre (``carry``, gripper closed).
    3. Otherwise: ``grasp_waypoint``'s phases (approach open, descend, close).
    """
    ball = q[:3]
    centre = task.ring_centre(q)
    carry_z = centre[2] + cfg.carry_clearance + task.ball_radius + cfg.grasp_offset
    held = tabletop_expert.holding(tcp, ball, width, task.ball_radius, cfg)
    # Lift first, so the ball clears the ring's edge before it travels over it.
    lifted = tcp[2] > carry_z - 0.02
    carry_xy = jnp.where(lifted, centre[:2], tcp[:2])
    carry = jnp.concatenate([carry_xy, carry_z[None]])
    way, grip = tabletop_expert.grasp_waypoint(tcp, ball, width, carry, task.ball_radius, cfg)
    off_axis = jnp.linalg.norm(ball[:2] - centre[:2])
    in_hoop = (off_axis < task.ring_radius) & (ball[2] > centre[2] - task.net_depth)
    release = (held & (off_axis < cfg.release_tol) & lifted) | (in_hoop & ~held)
    hold = jnp.concatenate([tcp[:2], jnp.maximum(tcp[2], carry_z)[None]])
    return jnp.where(release, hold, way), jnp.where(release, 1.0, grip)


def make_expert(env, config: ExpertConfig | None = None) -> Callable[[State, jax.Array], jax.Array]:
    """The expert ``(state, key) -> action [7]`` for a basketball ``Tabletop`` env (key
    unused): ``basketball_waypoint`` from the TCP, the finger opening and the task's
    ``qpos``, the hand held at the rest pose's orientation."""
    cfg = config or ExpertConfig()
    task = env.task

    def expert(state: State, key: jax.Array) -> jax.Array:
        del key  # deterministic
        data = state.pipeline_state
        tcp = data.site_xpos[env.ids.tcp_site]
        width = data.qpos[np.asarray(env.ids.finger_qpos)].sum()
        way, grip = basketball_waypoint(task, tcp, width, env.task_q(data.qpos), cfg)
        return tabletop_expert.waypoint_action(env, data, way, cfg.gain, grip)

    return expert
