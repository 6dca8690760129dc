"""Open drawer: RLBench's ``open_drawer`` as The Colosseum uses it, and its expert.

RLBench (James et al., RA-L 2020) and The Colosseum (Pumacay et al., 2024) put
a chest of three drawers (bottom, middle, top) on the table facing the robot;
an episode's variation picks the drawer ("open the bottom drawer") and the task
succeeds once that drawer's slide joint has travelled about 0.15 m
(``JointCondition``). Here the chest is primitive boxes only: a carcass (top,
plinth, two sides, back) with three drawers on slide joints, each a front
panel, a tray (bottom, sides, back) and a bar handle (a capsule on two posts)
standing ``handle_standoff`` proud of the front.

Which drawer: RLBench's three variations (``_options = ['bottom', 'middle',
'top']``), drawn per episode from the layout key or fixed by ``variation``, the
index kept in ``q`` (``envs.tabletop.variation``); the episode's instruction is
one of RLBench's three paraphrases for it (``instructions``), chosen by the env.

Coordinates (``q``, the task's part of ``qpos``): the chest rides two slide
joints (world x, y) and a hinge about world z (its yaw), declared on one body
from the table origin as ``CloseBox`` does; gravity is normal to all three and
they are heavily damped, so the chest stays put while the gripper pulls. Then
the drawers' openings (bottom, middle, top) in metres, each on a slide joint
along the chest's -x axis (out of the front, towards the robot), damped, with
a little dry friction so a drawer stays where it was left; last the episode's
variation index (0 bottom, 1 middle, 2 top).

Collision: the three handles and one hidden box spanning the carcass (group 3,
which the cameras do not see) collide with the gripper only (``contype`` 0,
``conaffinity`` 2 against the hand's ``contype`` 2): 4 geoms x the gripper's 3,
twelve pairs (nine capsule-box, three box-box). Fronts, trays and carcass panels
are visual; a drawer's stops are its joint limits, so a drawer-on-chest contact
would only add pairs to every MJX step.

``object_pose`` is the chosen drawer's handle centre (x, y, z) with the chest
yaw; ``target_pose`` is that point with the drawer open by ``success_distance``.

The expert (``make_expert``) hooks the handle with the closed gripper rather
than grasping it (a memoryless law, no grasp state to track): it comes down
between the handle and the drawer front, the hand turned with the chest's yaw
so the finger pads and the hand box stay square to the front, and pulls along
the drawer's axis.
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

CHEST = "chest"  # body of the carcass, on the slide/hinge joints CHEST_JOINTS
CHEST_JOINTS = ("chest_x", "chest_y", "chest_yaw")
HULL = "chest_hull"  # the hidden collision box of the carcass
DRAWERS = ("bottom", "middle", "top")  # RLBench's options, bottom first
CARCASS = ("chest_top", "chest_plinth", "chest_side_left", "chest_side_right", "chest_back")
# Per drawer: body and slide joint ``drawer_<name>``, and these visual geoms.
DRAWER_PARTS = ("front", "tray", "tray_left", "tray_right", "tray_back", "post_left", "post_right")


def drawer_body(drawer: str) -> str:
    """Body (and slide joint) name of a drawer of ``DRAWERS``."""
    return f"drawer_{drawer}"


def handle_geom(drawer: str) -> str:
    """Name of a drawer's handle bar (a colliding capsule)."""
    return f"drawer_{drawer}_handle"


def visible_geoms() -> tuple[str, ...]:
    """The chest's visible geoms: carcass panels, then each drawer's parts and handle
    (the Colosseum's object-colour factor recolours these)."""
    drawers = tuple(f"drawer_{d}_{p}" for d in DRAWERS for p in DRAWER_PARTS + ("handle",))
    return CARCASS + drawers


@struct.dataclass
class ChestLayout:
    """One episode's chest placement (all drawers start shut).

    Attributes:
      chest_pose: [3] float32 chest (x, y, yaw) on the table, metres / radians; (x, y)
        is the centre of the chest's footprint.
    """

    chest_pose: jax.Array
    variation: jax.Array  # [] float32 index of the drawer to open in DRAWERS


@dataclasses.dataclass(frozen=True)
class OpenDrawer:
    """Open one drawer of a chest of three.

    Attributes:
      variation: the drawer to open, an index into ``DRAWERS``; -1 draws it per episode
        (``envs.tabletop.variation``).
      chest_half: outer half extents (depth along the chest's x, width, height) of the
        carcass, metres; the height makes each drawer's slot 8.3 cm, room for the
        expert's hand box between the handle it pulls and the one above
        (``ExpertConfig.drop``).
      panel: carcass panel and drawer front thickness, metres.
      handle_standoff: handle bar axis in front of the drawer front, metres (room for
        the hand box between bar and front, ``ExpertConfig.hook``).
      handle_half_length: half length of the bar along the chest's y, metres.
      handle_radius: bar radius, metres.
      drawer_mass: mass of a drawer, kg.
      drawer_damping: viscous damping of a drawer's slide, N s / m.
      drawer_friction: dry friction of a drawer's slide, N.
      chest_damping: damping of the chest's slide (N s / m) and yaw (N m s / rad) joints.
      max_travel: a drawer's open stop, metres.
      success_distance: success is the chosen drawer open by at least this, metres
        (RLBench's is about 0.15 m of travel).
      region_x: (min, max) world x of the chest centre, metres.
      region_y: (min, max) world y of the chest centre, metres.
      max_yaw: chest yaw ~ U(-max_yaw, max_yaw), radians.
      chest_rgb, front_rgb, handle_rgb: colours.
    """

    variation: int = -1
    chest_half: tuple[float, float, float] = (0.11, 0.13, 0.135)
    panel: float = 0.01
    handle_standoff: float = 0.07
    handle_half_length: float = 0.045
    handle_radius: float = 0.006
    drawer_mass: float = 0.4
    drawer_damping: float = 5.0
    drawer_friction: float = 1.0
    chest_damping: float = 1000.0
    max_travel: float = 0.18
    success_distance: float = 0.15
    region_x: tuple[float, float] = (0.16, 0.22)
    region_y: tuple[float, float] = (-0.1, 0.1)
    max_yaw: float = float(np.pi / 8)
    chest_rgb: tuple[float, float, float] = (0.55, 0.36, 0.2)
    front_rgb: tuple[float, float, float] = (0.72, 0.52, 0.32)
    handle_rgb: tuple[float, float, float] = (0.75, 0.75, 0.78)

    name: ClassVar[str] = "open_drawer"
    # The Colosseum's object colour targets (colosseum/assets/configs/open_drawer.yaml,
    # manip_obj_color / recv_obj_color: drawer_frame, drawer_legs, drawer_bottom,
    # drawer_middle, drawer_top), one tuple of our geoms per target shape, and its
    # distractor count (num_objects over its spawn boundaries).
    colosseum_parts: ClassVar[dict[str, tuple[tuple[str, ...], ...]]] = {
        "object": (
            ("chest_top", "chest_side_left", "chest_side_right", "chest_back"),
            ("chest_plinth",),
        )
        + tuple(
            tuple(g for g in visible_geoms() if g.startswith(f"drawer_{d}_"))
            for d in ("bottom", "middle", "top")
        )
    }
    colosseum_distractors: ClassVar[int] = 2
    # chest x, y, yaw; openings of the bottom, middle, top drawers; variation index
    nq: ClassVar[int] = 7
    num_variations: ClassVar[int] = len(DRAWERS)
    variation_names: ClassVar[tuple[str, ...]] = DRAWERS

    @staticmethod
    def index(q: jax.Array) -> jax.Array:
        """The episode's drawer [] int32, its position in ``DRAWERS`` and among the
        openings of ``q``."""
        return variation_lib.index(q[6])

    @staticmethod
    def instructions(k: int) -> tuple[str, ...]:
        """RLBench's ``init_episode`` descriptions of variation ``k``."""
        option = DRAWERS[k]
        return (
            f"open {option} drawer",
            f"grip the {option} handle and pull the {option} drawer open",
            f"slide the {option} drawer open",
        )

    @property
    def slot(self) -> float:
        """Height of one drawer's slot inside the carcass, metres."""
        return (2 * self.chest_half[2] - 2 * self.panel) / len(DRAWERS)

    def validate(self) -> None:
        """Raises ValueError on settings that cannot work."""
        variation_lib.check(self.variation, self.num_variations, self.name)
        for label, (lo, hi) in (("region_x", self.region_x), ("region_y", self.region_y)):
            if not lo < hi:
                raise ValueError(f"{label} must be (min, max) with min < max, got {(lo, hi)}")
        if min(self.chest_half) <= 0.0 or self.handle_radius <= 0.0:
            raise ValueError("chest dimensions must be positive")
        if not 0.0 < self.panel < 0.25 * min(self.chest_half):
            raise ValueError(
                f"panel must be in (0, {0.25 * min(self.chest_half)}) m, got {self.panel}"
            )
        depth = 2 * self.chest_half[0] - 2 * self.panel  # a tray's length
        if not 0.0 < self.success_distance < self.max_travel < depth:
            raise ValueError(
                "need 0 < success_distance < max_travel < the tray's length "
                f"{depth:.3f} m (a drawer cannot leave the chest), got "
                f"{self.success_distance}, {self.max_travel}"
            )
        # The hand box (5 cm deep along the pull) comes down between bar and front,
        # passing the handles of the drawers above the chosen one: 5 mm either side.
        if self.handle_standoff < self.handle_radius + 0.06:
            raise ValueError(
                "handle_standoff must leave 6 cm for the hand behind the bar, got "
                f"{self.handle_standoff}"
            )
        if not 0.0 < self.handle_half_length < self.chest_half[1] - self.panel:
            raise ValueError("handle_half_length must be positive and fit the drawer front")
        if not 0.0 <= self.max_yaw <= np.pi / 4:
            raise ValueError(f"max_yaw must be in [0, pi/4], got {self.max_yaw}")
        if self.drawer_mass <= 0.0 or self.chest_damping <= 0.0:
            raise ValueError("drawer_mass and chest_damping must be positive")
        if self.drawer_damping < 0.0 or self.drawer_friction < 0.0:
            raise ValueError("drawer_damping and drawer_friction must be >= 0")

    @property
    def instruction(self) -> str:
        """RLBench's first description of the fixed variation (of variation 0 when drawn
        per episode; the env names the episode's own)."""
        return self.instructions(max(self.variation, 0))[0]

    def asset_xml(self) -> str:
        """``<material>`` elements of the chest."""
        return (
            f'<material name="chest" rgba="{robot.fmt(*self.chest_rgb)} 1"/>\n'
            f'<material name="chest_front" rgba="{robot.fmt(*self.front_rgb)} 1"/>\n'
            f'<material name="chest_handle" rgba="{robot.fmt(*self.handle_rgb)} 1"/>'
        )

    def _carcass_xml(self) -> str:
        """Top, plinth, sides and back (visual) in the chest body's frame."""
        hx, hy, hz = self.chest_half
        t = self.panel / 2
        parts = (  # name, half size, centre
            (CARCASS[0], (hx, hy, t), (0.0, 0.0, 2 * hz - t)),
            (CARCASS[1], (hx, hy, t), (0.0, 0.0, t)),
            (CARCASS[2], (hx, t, hz - 2 * t), (0.0, hy - t, hz)),
            (CARCASS[3], (hx, t, hz - 2 * t), (0.0, -hy + t, hz)),
            (CARCASS[4], (t, hy - 2 * t, hz - 2 * t), (hx - t, 0.0, hz)),
        )
        return "\n".join(
            f'  <geom name="{n}" type="box" size="{robot.fmt(*h)}" pos="{robot.fmt(*p)}" '
            'material="chest"/>'
            for n, h, p in parts
        )

    def _drawer_xml(self, k: int) -> str:
        """Drawer ``DRAWERS[k]``: a body at its slot's centre on the chest's front, on a
        slide joint along -x (opening towards the robot)."""
        hx, hy, _ = self.chest_half
        p, s, gap, wall = self.panel, self.slot, 0.002, 0.004
        name = drawer_body(DRAWERS[k])
        z = p + (k + 0.5) * s
        w = hy - p - gap  # half width of the front and the tray
        length = 2 * hx - 2 * p  # the tray, from behind the front to the back panel
        cx = p + length / 2  # tray centre, from the front
        side_h = 0.3 * s
        bar_x, post = -self.handle_standoff, self.handle_half_length - 0.006
        parts = (  # suffix, half size, centre (the body's origin is the front's outer face)
            ("front", (p / 2, w, s / 2 - gap), (p / 2, 0.0, 0.0)),
            ("tray", (length / 2, w - wall, wall / 2), (cx, 0.0, -s / 2 + gap + wall / 2)),
            ("tray_left", (length / 2, wall / 2, side_h), (cx, w - wall / 2, -s / 2 + side_h)),
            ("tray_right", (length / 2, wall / 2, side_h), (cx, -w + wall / 2, -s / 2 + side_h)),
            (
                "tray_back",
                (wall / 2, w - wall, side_h),
                (2 * hx - p - wall / 2, 0, -s / 2 + side_h),
            ),
            ("post_left", (-bar_x / 2, 0.004, 0.004), (bar_x / 2, post, 0.0)),
            ("post_right", (-bar_x / 2, 0.004, 0.004), (bar_x / 2, -post, 0.0)),
        )
        geoms = "\n".join(
            f'    <geom name="{name}_{n}" type="box" size="{robot.fmt(*h)}" pos="{robot.fmt(*c)}" '
            f'material="{"chest_front" if n == "front" else "chest"}"/>'
            for n, h, c in parts
        )
        L = self.handle_half_length
        collide = 'contype="0" conaffinity="2" condim="3" friction="0.5 0.005 0.0001"'
        return f"""
  <body name="{name}" pos="{robot.fmt(-hx, 0.0, z)}">
    <inertial pos="{cx:.6g} 0 0" mass="{self.drawer_mass:.6g}" diaginertia="0.002 0.002 0.003"/>
    <joint name="{name}" type="slide" axis="-1 0 0" range="0 {self.max_travel:.6g}" limited="true"
           damping="{self.drawer_damping:.6g}" frictionloss="{self.drawer_friction:.6g}"
           armature="0.01"/>
{geoms}
    <geom name="{handle_geom(DRAWERS[k])}" type="capsule" size="{self.handle_radius:.6g}"
          fromto="{robot.fmt(bar_x, -L, 0.0, bar_x, L, 0.0)}" material="chest_handle"
          {collide}/>
  </body>"""

    def body_xml(self) -> str:
        """The chest on ``CHEST_JOINTS`` from the table origin, its drawers (bottom, middle,
        top) shut, on slide joints ``drawer_<name>``."""
        hx, hy, hz = self.chest_half
        d = self.chest_damping
        drawers = "".join(self._drawer_xml(k) for k in range(len(DRAWERS)))
        return f"""
<body name="{CHEST}" pos="0 0 0">
  <joint name="{CHEST_JOINTS[0]}" type="slide" axis="1 0 0" limited="false" damping="{d:.6g}"/>
  <joint name="{CHEST_JOINTS[1]}" type="slide" axis="0 1 0" limited="false" damping="{d:.6g}"/>
  <joint name="{CHEST_JOINTS[2]}" type="hinge" axis="0 0 1" limited="false"
         damping="{0.1 * d:.6g}"/>
  <inertial pos="0 0 {hz:.6g}" mass="5" diaginertia="0.05 0.05 0.05"/>
{self._carcass_xml()}
  <geom name="{HULL}" type="box" size="{robot.fmt(hx, hy, hz)}" pos="0 0 {hz:.6g}"
        group="3" rgba="0 0 0 0" contype="0" conaffinity="2" condim="3"
        friction="0.5 0.005 0.0001"/>{drawers}
</body>{variation_lib.body_xml()}"""

    def sample_layout(self, key: jax.Array) -> ChestLayout:
        """A random layout: chest xy ~ U(region), yaw ~ U(+-max_yaw); drawers shut; the
        drawer to open ~ U{bottom, middle, top} unless ``variation`` fixes it."""
        k_xy, k_yaw = jax.random.split(key)
        k_var = jax.random.fold_in(key, 2)
        lo = jnp.asarray([self.region_x[0], self.region_y[0]], jnp.float32)
        hi = jnp.asarray([self.region_x[1], self.region_y[1]], jnp.float32)
        xy = jax.random.uniform(k_xy, (2,), minval=lo, maxval=hi)  # chest centre ~ U(region)
        yaw = jax.random.uniform(k_yaw, (1,), minval=-self.max_yaw, maxval=self.max_yaw)
        var = variation_lib.choose(k_var, self.variation, self.num_variations)
        return ChestLayout(chest_pose=jnp.concatenate([xy, yaw]), variation=var)

    def layout_qpos(self, layout: ChestLayout) -> jax.Array:
        """The task's ``q`` [7]: chest x, y, yaw, the three openings (0, shut), the
        variation."""
        shut = jnp.zeros((len(DRAWERS),), jnp.float32)
        return jnp.concatenate([layout.chest_pose, shut, layout.variation[None]])

    def handle_frame(self, q: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
        """World centre of the chosen drawer's handle bar [3], the chest's x axis ``u`` [3]
        (from the front to the back; the drawer opens along -u) and its y axis ``v`` [3]."""
        x, y, yaw = q[0], q[1], q[2]
        k = self.index(q)
        opening = q[3:6][k]
        c, s = jnp.cos(yaw), jnp.sin(yaw)
        u = jnp.stack([c, s, 0.0 * c])
        v = jnp.stack([-s, c, 0.0 * c])
        z = self.panel + (k.astype(q.dtype) + 0.5) * self.slot
        back = self.chest_half[0] + self.handle_standoff + opening  # handle in front of centre
        centre = jnp.stack([x, y, 0.0 * x + z]) - back * u
        return centre, u, v

    def object_pose(self, q: jax.Array) -> jax.Array:
        """The chosen drawer's handle centre (x, y, z) and the chest yaw [4]."""
        centre, _, _ = self.handle_frame(q)
        return jnp.concatenate([centre, q[2:3]])

    def target_pose(self, q: jax.Array) -> jax.Array:
        """That point with the drawer open by ``success_distance``, and the chest yaw [4]."""
        return self.object_pose(q.at[3 + self.index(q)].set(self.success_distance))

    def success(self, q: jax.Array) -> jax.Array:
        """1.0 when the episode's drawer is open by more than ``success_distance``
        (RLBench's ``JointCondition(drawer_joint, 0.15)``: travel from shut, strictly
        above; the other drawers do not count), else 0.0."""
        return (q[3:6][self.index(q)] > self.success_distance).astype(jnp.float32)

    def reward(self, success: jax.Array) -> jax.Array:
        """Sparse success reward, as RLBench's: 1 on a success state, else 0."""
        return success


@dataclasses.dataclass(frozen=True)
class ExpertConfig:
    """Waypoints and gains of the drawer-opening expert (metres).

    Offsets are in the handle's frame (``OpenDrawer.handle_frame``): ``a`` along the
    chest's x axis from the bar's axis (positive towards the drawer front), ``l`` along
    the bar, ``h`` up from the bar's axis.

    Attributes:
      contact: ``a`` of the TCP when the closed pads touch the bar (its radius plus
        the pads' 1 cm).
      hook: ``a`` of the TCP between bar and front: the hand box (2.5 cm either side of
        the TCP, 4.5 cm above it) clears both bar and front, so on its way down to a
        lower drawer it passes the handles above; the closed finger pads (1 cm either
        side) meet the bar once pulling.
      drop: ``h`` of the TCP when hooked: the pads (0.9 cm below to 4.5 cm above the
        TCP) span the bar, and the hand box (4.5-10.1 cm above the TCP) stays 6 mm
        below the bar of the drawer above (``chest_half``'s 8.3 cm slots), so pulling
        one drawer leaves the one above it in (with -0.6 cm the hand box caught it and
        both drawers came out).
      travel_height: TCP height (world z) above the chest's top when moving over it.
      lead: while hooked, the TCP aims this far past the contact (pulling); under 1 cm,
        so no component of the position action clips and the pull stays on the
        drawer's axis at any chest yaw.
      overshoot: pulling stops this far past ``success_distance``.
      xy_tol: the TCP counts as above the hook point within this xy distance.
      lateral_tol: largest ``|l|`` that still counts as hooked.
      gain: proportional gain on position and rotation errors.
    """

    contact: float = 0.016
    hook: float = 0.038
    drop: float = -0.03
    travel_height: float = 0.32
    lead: float = 0.009
    overshoot: float = 0.012
    xy_tol: float = 0.008
    lateral_tol: float = 0.03
    gain: float = 1.0


def drawer_waypoint(task: OpenDrawer, tcp: jax.Array, q: jax.Array, cfg: ExpertConfig) -> jax.Array:
    """Desired TCP position [3] (``make_expert``'s phases).

    1. Hooked (behind the bar: ``0 < a < hook + 0.015``, ``|l| < lateral_tol``, ``h``
       within 2.5 cm of ``drop``): aim ``lead`` past the pads' contact with the bar
       along -u, no further than where the drawer is open by ``success_distance +
       overshoot`` (then hold there).
    2. Above the hook point (xy within ``xy_tol``, not below the bar): descend to it
       (``a = hook``, ``h = drop``), servoing xy on the way.
    3. Below ``travel_height - 0.02`` elsewhere: rise straight up (never sweep the chest).
    4. High elsewhere: move at ``travel_height`` to above the hook point.
    """
    centre, u, v = task.handle_frame(q)
    z = jnp.asarray([0.0, 0.0, 1.0], q.dtype)
    rel = tcp - centre
    a, lat, h = rel @ u, rel @ v, rel[2]
    hooked = (a > 0.0) & (a < cfg.hook + 0.015) & (jnp.abs(lat) < cfg.lateral_tol)
    hooked = hooked & (jnp.abs(h - cfg.drop) < 0.025)
    hook_point = centre + cfg.hook * u + cfg.drop * z
    # How far the bar may still go: to success_distance + overshoot.
    left = task.success_distance + cfg.overshoot - q[3:6][task.index(q)]
    pull_a = cfg.contact - jnp.clip(cfg.lead, 0.0, jnp.maximum(left, 0.0))
    pull = centre + pull_a * u + cfg.drop * z + lat * v
    above = (jnp.linalg.norm(tcp[:2] - hook_point[:2]) < cfg.xy_tol) & (h > cfg.drop)
    high = tcp[2] > cfg.travel_height - 0.02
    lift = jnp.concatenate([tcp[:2], jnp.asarray([cfg.travel_height])])
    travel = jnp.concatenate([hook_point[:2], jnp.asarray([cfg.travel_height])])
    way = jnp.where(high, travel, lift)
    way = jnp.where(above, hook_point, way)
    return jnp.where(hooked, pull, way)


def make_expert(env, config: ExpertConfig | None = None) -> Callable[[State, jax.Array], jax.Array]:
    """The expert ``(state, key) -> action [7]`` for an open-drawer ``Tabletop`` env (key
    unused): ``drawer_waypoint`` from the TCP and the task's ``qpos``, gripper closed,
    the hand at the rest pose's orientation turned by the chest's yaw
    (``envs.tabletop.expert.waypoint_action``)."""
    cfg = config or ExpertConfig()
    task = env.task

    def expert(state: State, key: jax.Array) -> jax.Array:
        del key  # deterministic
        data = state.pipeline_state
        tcp = data.site_xpos[env.ids.tcp_site]
        q = env.task_q(data.qpos)
        way = drawer_waypoint(task, tcp, q, cfg)
        return tabletop_expert.waypoint_action(env, data, way, cfg.gain, yaw=q[2])

    return expert
