"""Box pick-and-place stand-ins in LIBERO's spirit (``boxplace_*``), and their expert.

These twelve tasks are not LIBERO's: LIBERO's own 30 tasks, built from its task files,
are ``envs.tabletop.libero_scene`` (registered as ``libero-spatial-00`` ..). The ones
here came first, four pick-and-place tasks of boxes per suite, and keep names of their
own, ``boxplace_{object,spatial,goal}_*`` (registered until the rename as
``libero_{object,spatial,goal}_*``: ``envs.registry.RENAMED``), so that no number on
them is taken for a number on LIBERO.

LIBERO (Liu et al., "LIBERO: Benchmarking Knowledge Transfer for Lifelong Robot
Learning", NeurIPS 2023 Datasets and Benchmarks) groups its tasks into suites
that each vary one kind of knowledge, every task a language instruction, seen
through two cameras, the agent view and the eye-in-hand view:

* LIBERO-Object: the same kind of scene, a different object to pick each task
  ("pick up the cream cheese and place it in the basket"), objects scattered at
  random.
* LIBERO-Spatial: the same objects, two identical ones among them, in a layout
  of the task's own; the instruction names the one to move by where it is
  ("pick up the black bowl between the plate and the ramekin and place it on the
  plate").
* LIBERO-Goal: one scene and layout, a different goal each task ("put the cream
  cheese in the bowl").

This module builds suites in that spirit from primitives on our robot and
renderer (``SUITES``: four tasks each, twelve in all, registered as tabletop
tasks by name). LIBERO's objects are meshes (groceries, bowls, a ramekin); ours
are boxes, as the renderer and the MJX contacts we rely on are for primitives:
the groceries are boxes of their own sizes and colours, LIBERO-Spatial's two
black bowls are two black blocks, the plate a flat dome with a hidden square
collision top, the basket a floor with low walls. Every task is one
``PickPlace``: grasp the target item and put it on (in) a receptacle.

Cameras: LIBERO's agent view looks across the table at the robot, as RLBench's
front camera does, so the tasks' ``cameras`` are ``("front", "wrist")``: 0 agent
view, 1 eye-in-hand (``boxplace-mask`` of ``lab.suites`` drops each).

Coordinates (``q``, the task's part of ``qpos``): each item's free joint [7]
(position, quaternion), in ``items`` order, then each fixture's x and y on two
slide joints from the table origin, heavily damped (as the grill of
``MeatOnGrill``), so a placed fixture is in ``qpos`` and stored states re-render.

Collision: items touch the table, the gripper (hand box and pads) and the
receptacles' hidden tops (contype 1, conaffinity ``FIXTURE_BIT``; a receptacle
top has contype ``FIXTURE_BIT`` and conaffinity 0), not each other: an item
is carried above every other one, and item-item pairs would add ``n (n - 1) /
2`` box-box pairs to the collision pass. The basket's walls, the plate's dome
and the landmarks (ramekin, cookie box) are visual, so a policy's hand passes
through them. ``PickPlace.colliding_pairs`` counts the pairs (5 to 6 per item).

Success: the target item's centre lies inside the receptacle's ``inner`` square
(world axes; fixtures do not turn) and at the height of the item resting on the
receptacle's top, within ``rest_tol``; a held item, released ``place_clearance``
above it, is above the band (``MeatOnGrill``'s argument for its grate).

The expert (``make_expert``) is the memoryless pick-and-place law of
``envs.tabletop.expert.place_waypoint`` (``MeatOnGrill``'s too) with the item,
its grasp height and the receptacle read from the task: turn the hand to the
item's yaw, grasp, lift to ``carry_clearance`` above the tallest thing on the
table, carry to above the receptacle centre, lower to ``place_clearance`` above
its top and open.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np
from brax.envs.base import State
from flax import struct

from envs.tabletop import expert as tabletop_expert
from envs.tabletop import robot
from envs.tabletop.geometry import yaw_of_quat, yaw_quat

FIXTURE_BIT = 4  # collision bit of the receptacles' tops: only the items' conaffinity has it
AGENT_VIEW = "front"  # LIBERO's agent view: across the table, facing the robot
EYE_IN_HAND = robot.WRIST_CAMERA
CAMERAS = (AGENT_VIEW, EYE_IN_HAND)
PLATE, BASKET, RAMEKIN, COOKIE_BOX = "plate", "basket", "ramekin", "cookie_box"
FIXTURE_KINDS = (PLATE, BASKET, RAMEKIN, COOKIE_BOX)
RECEPTACLES = (PLATE, BASKET)


@dataclasses.dataclass(frozen=True)
class Item:
    """A graspable box on a free joint.

    Attributes:
      name: body, joint and geom name.
      label: the words naming it in instructions.
      half: half extents (length, width, height), metres; the fingers close across
        the width (at most 3 cm: the gripper opens 8 cm).
      rgb: colour.
    """

    name: str
    label: str
    half: tuple[float, float, float]
    rgb: tuple[float, float, float]

    def radius(self) -> float:
        """Half diagonal of the footprint, metres."""
        return float(np.hypot(self.half[0], self.half[1]))


@dataclasses.dataclass(frozen=True)
class Fixture:
    """A thing placed on the table that stays put: a receptacle (plate, basket) or a
    landmark (ramekin, cookie box), on damped x / y slides.

    Attributes:
      name: body name (its joints are ``name_x``, ``name_y``; geoms ``name_*``).
      kind: one of ``FIXTURE_KINDS``.
      region: ((x_min, x_max), (y_min, y_max)) of its centre, world frame, metres.
      rgb: colour.
    """

    name: str
    kind: str
    region: tuple[tuple[float, float], tuple[float, float]]
    rgb: tuple[float, float, float]

    # Per kind: (footprint half extent, top height, inner half extent of the success
    # square; 0 for landmarks), metres. A receptacle's hidden colliding top reaches 1 cm
    # beyond its success square (the plate: a dome of radius 7.5 cm, a top of 5.5 cm half
    # side; the basket: walls 6 cm high at 7.5 cm, a floor of 6.5 cm half side).
    SIZES = {
        PLATE: (0.075, 0.01, 0.045),
        BASKET: (0.075, 0.008, 0.055),
        RAMEKIN: (0.035, 0.03, 0.0),
        COOKIE_BOX: (0.05, 0.04, 0.0),
    }
    WALL_HEIGHT = 0.06  # the basket's

    @property
    def receptacle(self) -> bool:
        return self.kind in RECEPTACLES

    def footprint(self) -> float:
        return self.SIZES[self.kind][0]

    def top(self) -> float:
        """Height of what an item rests on (a receptacle) or of its top (a landmark)."""
        return self.SIZES[self.kind][1]

    def inner(self) -> float:
        """Half side of the square the item centre must lie in (receptacles)."""
        return self.SIZES[self.kind][2]

    def height(self) -> float:
        """Tallest point above the table, metres (the basket's walls)."""
        return self.WALL_HEIGHT if self.kind == BASKET else self.top()

    def geoms(self) -> tuple[str, ...]:
        """Names of its visible geoms (``geoms_xml``)."""
        if self.kind == BASKET:
            return (f"{self.name}_floor",) + tuple(f"{self.name}_wall{i}" for i in range(4))
        return (f"{self.name}_body",)

    def geoms_xml(self) -> str:
        """Visible geoms (visual only) and, for a receptacle, its hidden colliding top."""
        r, top, _ = self.SIZES[self.kind]
        vis = f'contype="0" conaffinity="0" mass="0.1" rgba="{robot.fmt(*self.rgb)} 1"'
        out = []
        if self.kind in (PLATE, RAMEKIN):  # domes, tops at ``top``: the renderer has no cylinders
            out.append(
                f'<geom name="{self.name}_body" type="ellipsoid" size="{robot.fmt(r, r, top)}" {vis}/>'
            )
        elif self.kind == COOKIE_BOX:
            out.append(
                f'<geom name="{self.name}_body" type="box" size="{robot.fmt(r, 0.7 * r, top / 2)}" '
                f'pos="{robot.fmt(0, 0, top / 2)}" {vis}/>'
            )
        else:  # basket: a floor and four walls
            t, h = 0.004, self.WALL_HEIGHT
            out.append(
                f'<geom name="{self.name}_floor" type="box" size="{robot.fmt(r, r, top / 2)}" '
                f'pos="{robot.fmt(0, 0, top / 2)}" {vis}/>'
            )
            for i, (x, y, hx, hy) in enumerate(
                ((r - t, 0, t, r), (-r + t, 0, t, r), (0, r - t, r, t), (0, -r + t, r, t))
            ):
                out.append(
                    f'<geom name="{self.name}_wall{i}" type="box" size="{robot.fmt(hx, hy, h / 2)}" '
                    f'pos="{robot.fmt(x, y, h / 2)}" {vis}/>'
                )
        if self.receptacle:
            c, t = self.inner() + 0.01, 0.005
            out.append(
                f'<geom name="{self.name}_top" type="box" size="{robot.fmt(c, c, t)}" '
                f'pos="{robot.fmt(0, 0, top - t)}" mass="0.2" contype="{FIXTURE_BIT}" '
                f'conaffinity="0" group="3" condim="3" friction="0.8 0.005 0.0001" rgba="0 0 0 0"/>'
            )
        return "\n  ".join(out)


@struct.dataclass
class PickPlaceLayout:
    """One episode's placement.

    Attributes:
      item_poses: [N, 4] float32 items' (x, y, z, yaw) resting on the table, world frame.
      fixture_xy: [F, 2] float32 fixtures' centres.
    """

    item_poses: jax.Array
    fixture_xy: jax.Array


@dataclasses.dataclass(frozen=True)
class PickPlace:
    """Put one item of the scene on (in) a receptacle.

    Attributes:
      name: the registered task name.
      suite: the stand-in suite it belongs to (``SUITES``).
      instruction: the language goal.
      items: the graspable boxes; ``target`` indexes the one to move.
      fixtures: receptacles and landmarks; ``place`` indexes the receptacle.
      slots: (x, y) table positions the items are placed at, metres.
      arrangement: the slot of each item, or empty for a random permutation of the
        slots per episode.
      jitter: each item ~ U(+-jitter) around its slot in x and y, metres.
      max_yaw: item yaw ~ U(-max_yaw, max_yaw), radians.
      item_mass, item_friction, item_solref, item_solimp: the items' mass (kg), sliding
        friction and contact softness (``MeatOnGrill``'s for its steak: a stiffer
        contact than MuJoCo's default holds a box between the pads, weighted 10 to 1
        by ``solmix``).
      rest_tol: success wants the item centre within this of its resting height on the
        receptacle, metres.
      fixture_damping: damping of the fixtures' slides, N s / m.
    """

    name: str
    suite: str
    instruction: str
    items: tuple[Item, ...]
    fixtures: tuple[Fixture, ...]
    target: int
    place: int
    slots: tuple[tuple[float, float], ...]
    arrangement: tuple[int, ...] = ()
    jitter: float = 0.01
    max_yaw: float = float(np.pi / 2)
    item_mass: float = 0.1
    item_friction: float = 1.0
    item_solref: tuple[float, float] = (0.01, 1.0)
    item_solimp: tuple[float, float, float] = (0.95, 0.99, 0.001)
    rest_tol: float = 0.006
    fixture_damping: float = 1000.0

    cameras = CAMERAS  # the env's default cameras for this task

    @property
    def nq(self) -> int:
        """Free joints of the items, then two slides per fixture."""
        return 7 * len(self.items) + 2 * len(self.fixtures)

    def validate(self) -> None:
        """Raises ValueError on settings that cannot work."""
        names = [i.name for i in self.items] + [f.name for f in self.fixtures]
        if len(set(names)) != len(names):
            raise ValueError(f"task {self.name!r}: item and fixture names must differ, got {names}")
        if not 0 <= self.target < len(self.items):
            raise ValueError(f"task {self.name!r}: target {self.target} is not an item index")
        if not 0 <= self.place < len(self.fixtures) or not self.fixtures[self.place].receptacle:
            raise ValueError(f"task {self.name!r}: place {self.place} is not a receptacle index")
        for it in self.items:
            length, width, height = it.half
            if not (0.012 <= width <= 0.03 and width <= length <= 0.04 and 0.01 <= height <= 0.03):
                raise ValueError(
                    f"item {it.name!r}: half extents must be (length, width, height) with a "
                    f"width of 1.2-3 cm (the gripper opens 8 cm), width <= length <= 4 cm and "
                    f"a height of 1-3 cm, got {it.half}"
                )
        for f in self.fixtures:
            if f.kind not in FIXTURE_KINDS:
                raise ValueError(f"fixture {f.name!r}: kind must be one of {FIXTURE_KINDS}")
            (x0, x1), (y0, y1) = f.region
            if not (x0 <= x1 and y0 <= y1):
                raise ValueError(f"fixture {f.name!r}: region must be ((min, max), (min, max))")
        if self.arrangement:
            if len(self.arrangement) != len(self.items) or len(set(self.arrangement)) != len(
                self.arrangement
            ):
                raise ValueError(
                    f"task {self.name!r}: arrangement must give each item its own slot, "
                    f"got {self.arrangement}"
                )
            if not all(0 <= s < len(self.slots) for s in self.arrangement):
                raise ValueError(f"task {self.name!r}: arrangement indexes missing slots")
        elif len(self.slots) < len(self.items):
            raise ValueError(f"task {self.name!r}: {len(self.items)} items need as many slots")
        if self.jitter < 0.0 or not 0.0 <= self.max_yaw <= np.pi / 2:
            raise ValueError("jitter must be >= 0 and max_yaw in [0, pi/2]")
        robot.check_solref("item_solref", self.item_solref)
        self._check_clearances()

    def _check_clearances(self) -> None:
        """Every pair of slots (items) and item-fixture pair stays apart at any jitter and
        yaw, with room for the open gripper's pads (5.2 cm from the grasped item's centre)."""
        slots = np.asarray(self.slots, float)
        used = list(self.arrangement) if self.arrangement else list(range(len(self.slots)))
        reach = max(max(it.radius() for it in self.items), 0.052)
        for a in range(len(used)):
            for b in range(a + 1, len(used)):
                gap = np.linalg.norm(slots[used[a]] - slots[used[b]]) - 2 * self.jitter
                if gap < reach + max(it.radius() for it in self.items):
                    raise ValueError(
                        f"task {self.name!r}: slots {used[a]} and {used[b]} are {gap:.3f} m "
                        f"apart at worst, too close for the gripper"
                    )
        for f in self.fixtures:
            (x0, x1), (y0, y1) = f.region
            for s in used:
                dx = max(x0 - slots[s][0], 0.0, slots[s][0] - x1)
                dy = max(y0 - slots[s][1], 0.0, slots[s][1] - y1)
                gap = np.hypot(dx, dy) - self.jitter
                if gap < f.footprint() + reach:
                    raise ValueError(
                        f"task {self.name!r}: slot {s} comes within {gap:.3f} m of fixture "
                        f"{f.name!r}, whose footprint is {f.footprint():.3f} m"
                    )

    # -- geometry ---------------------------------------------------------------------

    @property
    def item(self) -> Item:
        """The item to move."""
        return self.items[self.target]

    @property
    def receptacle(self) -> Fixture:
        """Where it goes."""
        return self.fixtures[self.place]

    def clearance_height(self) -> float:
        """The tallest thing on the table (items and fixtures), metres."""
        return max([2 * it.half[2] for it in self.items] + [f.height() for f in self.fixtures])

    def colliding_pairs(self) -> int:
        """Contact pairs the task adds: each item with the table, hand, two pads and
        each receptacle top."""
        return len(self.items) * (4 + sum(f.receptacle for f in self.fixtures))

    def object_geoms(self) -> tuple[str, ...]:
        """The target item and the receptacle's visible geoms (the Colosseum factors'
        "object")."""
        return (self.item.name,) + self.receptacle.geoms()

    def asset_xml(self) -> str:
        """No assets: the geoms carry their colours."""
        return ""

    def body_xml(self) -> str:
        """The items (free bodies), then the fixtures on their slides."""
        out = []
        sr, si = robot.fmt(*self.item_solref), robot.fmt(*self.item_solimp)
        for it in self.items:
            out.append(f"""
<body name="{it.name}" pos="0 0 {it.half[2]:.6g}">
  <joint name="{it.name}" type="free"/>
  <geom name="{it.name}" type="box" size="{robot.fmt(*it.half)}" mass="{self.item_mass:.6g}"
        contype="1" conaffinity="{FIXTURE_BIT}" group="0" condim="3"
        friction="{self.item_friction:.6g} 0.005 0.0001" solref="{sr}" solimp="{si}" solmix="10"
        rgba="{robot.fmt(*it.rgb)} 1"/>
</body>""")
        d = self.fixture_damping
        for f in self.fixtures:
            out.append(f"""
<body name="{f.name}" pos="0 0 0">
  <joint name="{f.name}_x" type="slide" axis="1 0 0" limited="false" damping="{d:.6g}"/>
  <joint name="{f.name}_y" type="slide" axis="0 1 0" limited="false" damping="{d:.6g}"/>
  {f.geoms_xml()}
</body>""")
        return "".join(out)

    # -- layout, poses, success ---------------------------------------------------------

    def sample_layout(self, key: jax.Array) -> PickPlaceLayout:
        """Items at their slots (``arrangement``, else a random permutation) + U(+-jitter),
        yaw ~ U(+-max_yaw); fixtures ~ U(region) (``validate`` keeps all apart)."""
        k_perm, k_jit, k_yaw, k_fix = jax.random.split(key, 4)
        n = len(self.items)
        slots = jnp.asarray(self.slots, jnp.float32)
        if self.arrangement:
            idx = jnp.asarray(self.arrangement)
        else:
            idx = jax.random.permutation(k_perm, len(self.slots))[:n]
        j = self.jitter
        xy = slots[idx] + jax.random.uniform(k_jit, (n, 2), minval=-j, maxval=j)
        yaw = jax.random.uniform(k_yaw, (n, 1), minval=-self.max_yaw, maxval=self.max_yaw)
        z = jnp.asarray([[it.half[2]] for it in self.items], jnp.float32)
        lo = jnp.asarray([[f.region[0][0], f.region[1][0]] for f in self.fixtures], jnp.float32)
        hi = jnp.asarray([[f.region[0][1], f.region[1][1]] for f in self.fixtures], jnp.float32)
        fix = jax.random.uniform(k_fix, lo.shape, minval=lo, maxval=hi)
        return PickPlaceLayout(item_poses=jnp.concatenate([xy, z, yaw], 1), fixture_xy=fix)

    def layout_qpos(self, layout: PickPlaceLayout) -> jax.Array:
        """The task's ``q``: each item's position and yaw quaternion, then fixtures' x, y."""
        p = layout.item_poses
        free = [jnp.concatenate([p[i, :3], yaw_quat(p[i, 3])]) for i in range(len(self.items))]
        return jnp.concatenate(free + [layout.fixture_xy.reshape(-1)])

    def item_q(self, q: jax.Array, i: int) -> jax.Array:
        """Item ``i``'s free-joint coordinates [7]."""
        return q[7 * i : 7 * i + 7]

    def fixture_xy(self, q: jax.Array, f: int) -> jax.Array:
        """Fixture ``f``'s centre [2]."""
        a = 7 * len(self.items) + 2 * f
        return q[a : a + 2]

    def place_centre(self, q: jax.Array) -> jax.Array:
        """World position [3] of the centre of the receptacle's top."""
        top = jnp.full((1,), self.receptacle.top(), q.dtype)
        return jnp.concatenate([self.fixture_xy(q, self.place), top])

    def object_pose(self, q: jax.Array) -> jax.Array:
        """The target item's centre (x, y, z) and yaw [4]."""
        iq = self.item_q(q, self.target)
        return jnp.concatenate([iq[:3], yaw_of_quat(iq[3:7])[None]])

    def target_pose(self, q: jax.Array) -> jax.Array:
        """The item centre resting at the receptacle's centre, yaw 0 (any yaw succeeds) [4]."""
        z = jnp.full((1,), self.receptacle.top() + self.item.half[2], q.dtype)
        return jnp.concatenate([self.fixture_xy(q, self.place), z, jnp.zeros((1,), q.dtype)])

    def over_receptacle(self, q: jax.Array) -> jax.Array:
        """Whether the target item's centre lies inside the receptacle's inner square (xy)."""
        rel = self.item_q(q, self.target)[:2] - self.fixture_xy(q, self.place)
        return jnp.all(jnp.abs(rel) <= self.receptacle.inner())

    def success(self, q: jax.Array) -> jax.Array:
        """1.0 when the target item's centre lies over the receptacle's inner square at
        the height of the item resting on its top, within ``rest_tol``; else 0.0."""
        rest = self.receptacle.top() + self.item.half[2]
        lying = jnp.abs(self.item_q(q, self.target)[2] - rest) < self.rest_tol
        return (self.over_receptacle(q) & lying).astype(jnp.float32)

    def reward(self, success: jax.Array) -> jax.Array:
        """Sparse success reward: 1 on a success state, else 0."""
        return success


# -- the suites --------------------------------------------------------------------------

# LIBERO-Object's groceries, as boxes of about their sizes and colours.
CREAM_CHEESE = Item("cream_cheese", "cream cheese", (0.035, 0.022, 0.012), (0.2, 0.35, 0.75))
BUTTER = Item("butter", "butter", (0.03, 0.017, 0.015), (0.95, 0.85, 0.3))
MILK = Item("milk", "milk", (0.022, 0.022, 0.03), (0.95, 0.95, 0.93))
PUDDING = Item("chocolate_pudding", "chocolate pudding", (0.028, 0.02, 0.018), (0.4, 0.22, 0.1))
GROCERIES = (CREAM_CHEESE, BUTTER, MILK, PUDDING)
# LIBERO-Spatial's two identical black bowls, as blocks.
BLOCKS = (
    Item("black_block_a", "black block", (0.022, 0.022, 0.022), (0.08, 0.08, 0.08)),
    Item("black_block_b", "black block", (0.022, 0.022, 0.022), (0.08, 0.08, 0.08)),
)
PLATE_RGB = (0.93, 0.93, 0.9)
BASKET_RGB = (0.65, 0.45, 0.25)
RAMEKIN_RGB = (0.85, 0.8, 0.7)
COOKIE_RGB = (0.75, 0.2, 0.15)

OBJECT_SLOTS = (
    (-0.08, -0.14),
    (-0.08, 0.0),
    (-0.08, 0.14),
    (0.05, -0.14),
    (0.05, 0.0),
    (0.05, 0.14),
)


def _near(x: float, y: float, r: float = 0.01) -> tuple[tuple[float, float], tuple[float, float]]:
    return ((x - r, x + r), (y - r, y + r))


def _object_suite() -> tuple[PickPlace, ...]:
    """LIBERO-Object: the four groceries scattered over six slots, a basket beyond them;
    each task picks another grocery."""
    basket = Fixture(BASKET, BASKET, ((0.19, 0.2), (-0.08, 0.08)), BASKET_RGB)
    return tuple(
        PickPlace(
            name=f"boxplace_object_{it.name}",
            suite="boxplace_object",
            instruction=f"pick up the {it.label} and place it in the basket",
            items=GROCERIES,
            fixtures=(basket,),
            target=i,
            place=0,
            slots=OBJECT_SLOTS,
        )
        for i, it in enumerate(GROCERIES)
    )


# LIBERO-Spatial layouts: (relation words, target block slot, other block slot, plate,
# ramekin, cookie box centres); each task's own, jittered by 1 cm.
SPATIAL_LAYOUTS = (
    ("between", "between the plate and the ramekin",
     (0.04, 0.1), (-0.07, -0.13), (0.19, 0.1), (-0.1, 0.1), (0.12, -0.2)),
    ("ramekin", "next to the ramekin",
     (0.0, 0.06), (-0.08, -0.12), (0.19, -0.08), (0.02, 0.17), (-0.12, 0.2)),
    ("cookie_box", "next to the cookie box",
     (0.06, -0.13), (-0.05, 0.13), (0.19, 0.05), (0.1, 0.2), (-0.07, -0.15)),
    ("centre", "in the centre of the table",
     (0.03, 0.0), (-0.09, 0.16), (0.19, -0.12), (-0.1, -0.15), (0.1, 0.2)),
)  # fmt: skip


def _spatial_suite() -> tuple[PickPlace, ...]:
    """LIBERO-Spatial: two identical black blocks, a plate, a ramekin and a cookie box,
    laid out per task; the instruction names the block by where it is."""
    out = []
    for key, words, target, other, plate, ramekin, cookie in SPATIAL_LAYOUTS:
        out.append(
            PickPlace(
                name=f"boxplace_spatial_{key}",
                suite="boxplace_spatial",
                instruction=f"pick up the black block {words} and place it on the plate",
                items=BLOCKS,
                fixtures=(
                    Fixture(PLATE, PLATE, _near(*plate), PLATE_RGB),
                    Fixture(RAMEKIN, RAMEKIN, _near(*ramekin), RAMEKIN_RGB),
                    Fixture(COOKIE_BOX, COOKIE_BOX, _near(*cookie), COOKIE_RGB),
                ),
                target=0,
                place=0,
                slots=(target, other),
                arrangement=(0, 1),
            )
        )
    return tuple(out)


def _goal_suite() -> tuple[PickPlace, ...]:
    """LIBERO-Goal: one scene (cream cheese, butter, a plate, a basket), one layout,
    four goals."""
    items = (CREAM_CHEESE, BUTTER)
    fixtures = (
        Fixture(PLATE, PLATE, _near(0.18, 0.12, 0.015), PLATE_RGB),
        Fixture(BASKET, BASKET, _near(0.18, -0.11, 0.015), BASKET_RGB),
    )
    out = []
    for i, it in enumerate(items):
        for f, (where, words) in enumerate(((PLATE, "on the plate"), (BASKET, "in the basket"))):
            short = "cheese" if it is CREAM_CHEESE else it.name
            out.append(
                PickPlace(
                    name=f"boxplace_goal_{short}_{where}",
                    suite="boxplace_goal",
                    instruction=f"put the {it.label} {words}",
                    items=items,
                    fixtures=fixtures,
                    target=i,
                    place=f,
                    slots=((-0.06, 0.1), (-0.06, -0.1)),
                    arrangement=(0, 1),
                    jitter=0.015,
                )
            )
    return tuple(out)


SUITES: dict[str, tuple[PickPlace, ...]] = {
    "boxplace_object": _object_suite(),
    "boxplace_spatial": _spatial_suite(),
    "boxplace_goal": _goal_suite(),
}
TASKS: dict[str, PickPlace] = {t.name: t for suite in SUITES.values() for t in suite}


# -- the expert --------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class ExpertConfig(tabletop_expert.PlaceConfig):
    """The pick-and-place law's settings (``tabletop_expert.PlaceConfig``) for an item.

    Attributes:
      grasp_offset: TCP height above the item centre at the grasp for a flat item ...
      grip_depth: ... and for a tall one the TCP this far below its top (the hand box's
        underside is 4.5 cm above the TCP), whichever is higher, metres.
      carry_clearance: the item's bottom this far above the tallest thing on the table
        while carried, metres.
    """

    grasp_offset: float = 0.003
    grip_depth: float = 0.025
    carry_clearance: float = 0.03


def grasp_offset(item: Item, cfg: ExpertConfig) -> float:
    """The TCP's height above the item centre at the grasp (``ExpertConfig``)."""
    return max(cfg.grasp_offset, item.half[2] - cfg.grip_depth)


def pick_place_waypoint(
    task: PickPlace,
    tcp: jax.Array,
    yaw: jax.Array,
    width: jax.Array,
    q: jax.Array,
    cfg: ExpertConfig,
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Desired TCP position [3], gripper command [] (-1 closed, +1 open) and hand yaw []:
    ``tabletop_expert.place_waypoint`` with the task's item, grasped at
    ``grasp_offset``, carried ``carry_clearance`` above the tallest thing on the table
    to above the receptacle centre and let go ``place_clearance`` above its top; an
    item lying over the receptacle (above its top) and not held counts as placed."""
    item = task.item
    cfg = dataclasses.replace(cfg, grasp_offset=grasp_offset(item, cfg))
    iq = task.item_q(q, task.target)
    centre = task.place_centre(q)
    above_bottom = item.half[2] + cfg.grasp_offset  # TCP above the item's bottom
    carry_z = task.clearance_height() + cfg.carry_clearance + above_bottom
    place_z = centre[2] + cfg.place_clearance + above_bottom
    dropped = task.over_receptacle(q) & (iq[2] > centre[2])
    return tabletop_expert.place_waypoint(
        tcp, yaw, width, iq[:3], yaw_of_quat(iq[3:7]), item.half[1],
        centre, carry_z, place_z, dropped, cfg,
    )  # fmt: skip


def make_expert(env, config: ExpertConfig | None = None) -> Callable[[State, jax.Array], jax.Array]:
    """The expert ``(state, key) -> action [7]`` for a box pick-and-place ``Tabletop`` env (key
    unused): ``pick_place_waypoint`` through ``tabletop_expert.make_turning_expert``."""
    cfg = config or ExpertConfig()
    return tabletop_expert.make_turning_expert(
        env,
        lambda tcp, yaw, width, q: pick_place_waypoint(env.task, tcp, yaw, width, q, cfg),
        cfg.gain,
    )
