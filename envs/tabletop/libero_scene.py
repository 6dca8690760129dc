"""LIBERO's tasks built from their own files: a task's MJX scene, placement and goal.

A ``LiberoTask`` is one of LIBERO's tasks read from its BDDL file
(``envs.tabletop.bddl``) and made into a task of the tabletop env
(``envs.tabletop.tasks.Task``): its objects as primitives at LIBERO's sizes, placed
each episode by LIBERO's initial-state sampler (``libero_placement.sample``), its
success LIBERO's goal (``libero_predicates.compile_goal``) evaluated on the scene's
body poses. Built: LIBERO-Object (``SUITES["libero_object"]``, ten tasks,
"pick up the X and place it in the basket"), LIBERO-Spatial
(``SUITES["libero_spatial"]``, ten tasks, "pick up the black bowl <somewhere> and place
it on the plate") and LIBERO-Goal (``SUITES["libero_goal"]``, ten goals in one scene:
open a drawer, turn the stove on, push the plate, put the bowl, the bottle or the
cream cheese somewhere).

Objects (LIBERO-Object). Every movable object is an upright box with a square footprint whose half
diagonal is robosuite's ``horizontal_radius`` of the category and whose height is
``top - bottom`` (``libero_predicates.EXTENTS``, read from LIBERO's asset sites), its
root at its centre. The basket (``basket.xml``) is a floor and four walls around its
``contain_region`` site (half side 0.06108 m, ``libero_predicates.SITES``), its root
at its bottom, where that site's box starts (its z range over the root, floor lowered
by 0.01 m as ``In`` reads it, is -0.0076 .. 0.141 m); it rides two heavily damped
slides (as the stand-ins' receptacles do) so that it is in ``qpos``. Collision as the
stand-ins' (``envs.tabletop.boxplace``): objects touch the floor, the gripper and the
basket's hidden floor, not each other; the walls are visual.

Frames. LIBERO's numbers are in its workspace frame (``libero_predicates``): for
LIBERO-Object's floor, LIBERO's world less (0, 0, -0.035), the floor at workspace
``z = 0.035``. Our table top (``z = 0``) stands for that floor, and the workspace's
origin sits at ``WORKSPACE_ORIGIN`` of our world, 5 cm beyond our workspace centre's
x = 0 so that LIBERO's regions (x in [-0.225, 0.175] m) lie in our arm's reach.
``scene_state`` maps our bodies back into LIBERO's frame before its predicates read
them.

Placement. The sampler's x and y (LIBERO's regions, radius margins and overlap
test) are used as drawn; z is each primitive's resting height on the floor (LIBERO
drops its meshes from ``0.01 - bottom`` and lets them fall); the orientation is a
yaw, that of the x axis of LIBERO's quaternion of the category
(``libero_placement.LIBERO_QUAT``: 90 or 180 deg for most, the turn of the mesh's
own axes for six groceries, whose frames we do not have).

LIBERO-Spatial (the table workspace: LIBERO's table top is our table top, its origin
at ``WORKSPACE_ORIGIN["table"]``). The bowls are boxes on free joints, the plate, cookie
box and ramekin boxes on damped slides (``SUPPORTS``), the cabinet and the stove boxes
(``FIXTURE_PARTS``, LIBERO's collision boxes' bounds in the asset's own frame, roots at
LIBERO's height) on damped slides and a yaw hinge, the cabinet's top drawer on its own
slide with LIBERO's range; sizes in ``PRIMITIVES``. Collision: a bowl touches the table,
the gripper and the surfaces it may rest on (the supports, the cabinet's top and top
drawer's floor, the stove's burner), not the other bowl; the rest of the fixtures is
visual. A bowl starts resting on what its init atom names (``_rest_on``: the table, an
object's top, a fixture site's surface, ``SITE_SURFACE``), at the sampler's x and y.

LIBERO-Goal (the table workspace, its origin at ``SUITE_ORIGIN["libero_goal"]``): the
cabinet's three drawers each on its own slide (``MOVING``), the stove's knob bar on its
hinge ``button``, the wine rack (a base, a post and a shelf), the plate on lightly
damped slides touching the gripper (``PUSHED``), the bowl with a hidden surface that
the other objects rest on (``STACKED``). Only the handle or knob bar that the task's
goal moves touches the gripper (the hand's box, descending to the middle drawer's
handle, would otherwise land on the top drawer's). The wine rack's site is LIBERO's
tilted slot; our shelf holds the bottle upright where that site's rule reads its centre
as on the rack (``PLACE_XY``). The experts (``goal_waypoint``) are one law per kind of
goal, the pick-and-place one shared with the other suites.

Contact. LIBERO-Object's goals are ``In`` atoms, which read no contact (a site's
contact check is always true in LIBERO); the ``SceneState``'s contact matrix is
``libero_predicates.resting_contact`` on our primitives' heights (``CONTACT_TOL``), for
``On`` atoms (LIBERO-Spatial's ``On(akita_black_bowl_1, plate_1)``); between an object
and a fixture, the object's bottom on one of the fixture's surfaces
(``LiberoTask.fixture_contact``).
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np
from brax.envs.base import State

from envs.tabletop import bddl, robot
from envs.tabletop import expert as tabletop_expert
from envs.tabletop import libero_placement as lpl
from envs.tabletop import libero_predicates as lp
from envs.tabletop.geometry import wrap_half_turn, yaw_of_quat, yaw_quat

AGENT_VIEW = "front"  # LIBERO's agentview: across the table, facing the robot
EYE_IN_HAND = robot.WRIST_CAMERA  # LIBERO's robot0_eye_in_hand
CAMERAS = (AGENT_VIEW, EYE_IN_HAND)
# LIBERO's benchmark images, 128 x 128 (libero/configs/data/default.yaml: img_h, img_w).
IMAGE_SIZE = 128
# LIBERO's control rate, 20 Hz (envs/bddl_base_domain.py: control_freq=20).
CONTROL_DT = 0.05
EPISODE_STEPS = 260  # the step limit of DisDP's LIBERO evaluation
FIXTURE_BIT = 4  # collision bit of the basket's hidden floor: only objects' conaffinity has it
# LIBERO's workspace frame's origin in our world, per workspace category (module doc).
WORKSPACE_ORIGIN = {"floor": (0.05, 0.0, -0.035), "table": (0.12, 0.0, 0.0)}
# ... and per suite where it differs: LIBERO-Goal's stove knob (LIBERO x = -0.41 m) at
# 0.12 would lie 0.16 m in front of our arm's base, where the hand cannot reach down.
SUITE_ORIGIN = {"libero_goal": (0.18, 0.0, 0.0)}
# Two bodies touch (for ``On``) when one's bottom is within this of the other's top
# (``libero_predicates.resting_contact``): a bowl resting on the plate sinks into it by
# under a millimetre, one held 1.5 cm above it to be let go does not touch it.
CONTACT_TOL = 0.004
CONTAINERS = ("basket",)  # categories built as containers on damped slides
# Objects that others rest on, built as one box on damped slides (as the basket): the
# bowls of LIBERO-Spatial are placed on them and touch them; nothing else does.
SUPPORTS = ("plate", "cookies", "glazed_rim_porcelain_ramekin")
FIXTURES = ("wooden_cabinet", "flat_stove", "wine_rack")  # on damped slides and a yaw hinge
# Our primitives of these, half extents (x, y, z) in the object's own frame, metres: the
# bounding boxes of LIBERO's collision boxes (the asset XMLs' group-0 geoms, commit
# 8f1084e: akita_black_bowl.xml rim radius 0.054, height 0.0016 .. 0.052; plate.xml
# radius 0.073, -0.0025 .. 0.0164; glazed_rim_porcelain_ramekin.xml radius 0.045,
# 0.0007 .. 0.043; cookies.xml 0.062 x 0.083 x 0.019 about its root). The bowl is a
# square box of LIBERO's height whose 6 cm side the gripper's 8 cm spans (LIBERO's 11 cm
# rim is grasped by its edge, which a box cannot offer); the others' half diagonals are
# LIBERO's radii.
PRIMITIVES: dict[str, tuple[float, float, float]] = {
    "akita_black_bowl": (0.03, 0.03, 0.025),
    "plate": (0.05, 0.05, 0.0095),
    "glazed_rim_porcelain_ramekin": (0.032, 0.032, 0.021),
    "cookies": (0.031, 0.0413, 0.0094),
}
BASKET_SITE = lp.SITES[("basket", "contain_region")]
BASKET_INNER = BASKET_SITE.size[0]  # 0.06108 m, the contain_region's half side
BASKET_WALL = 0.006  # m, wall thickness (ours)
BASKET_HEIGHT = 0.07  # m, wall height (ours; the site's box reaches 0.141 m)
BASKET_FLOOR = 0.008  # m, floor thickness (ours)
# Colours of the primitives, per category (ours, after LIBERO's textures).
RGB: dict[str, tuple[float, float, float]] = {
    "alphabet_soup": (0.8, 0.15, 0.12),
    "cream_cheese": (0.25, 0.4, 0.8),
    "salad_dressing": (0.85, 0.75, 0.45),
    "bbq_sauce": (0.35, 0.12, 0.06),
    "ketchup": (0.85, 0.1, 0.1),
    "tomato_sauce": (0.9, 0.35, 0.15),
    "butter": (0.95, 0.85, 0.35),
    "milk": (0.95, 0.95, 0.93),
    "chocolate_pudding": (0.4, 0.22, 0.1),
    "orange_juice": (1.0, 0.6, 0.1),
    "basket": (0.65, 0.45, 0.25),
    "akita_black_bowl": (0.08, 0.08, 0.08),
    "plate": (0.92, 0.92, 0.9),
    "cookies": (0.85, 0.55, 0.2),
    "glazed_rim_porcelain_ramekin": (0.93, 0.9, 0.82),
    "wooden_cabinet": (0.45, 0.28, 0.15),
    "flat_stove": (0.55, 0.55, 0.58),
    "wine_bottle": (0.35, 0.05, 0.12),
    "wine_rack": (0.6, 0.42, 0.25),
}


@dataclasses.dataclass(frozen=True)
class Shape:
    """A movable object's primitive: a box, root at its centre.

    Attributes:
      half: half extents (x, y, z), metres.
      rgb: colour.
    """

    half: tuple[float, float, float]
    rgb: tuple[float, float, float]


def object_shape(category: str) -> Shape:
    """The box of a movable object's category: ``PRIMITIVES``' where it has one, else a
    square footprint of half diagonal ``horizontal_radius`` and height ``top - bottom``
    (``libero_predicates.EXTENTS``)."""
    if category in PRIMITIVES:
        return Shape(PRIMITIVES[category], RGB.get(category, (0.6,) * 3))
    e = lp.EXTENTS[category]
    h = e.horizontal_radius / np.sqrt(2.0)
    return Shape((float(h), float(h), float((e.top - e.bottom) / 2)), RGB.get(category, (0.6,) * 3))


def category_yaw(category: str) -> float:
    """Our yaw of a category: the heading of the x axis that LIBERO's quaternion of it
    turns (``libero_placement.LIBERO_QUAT``), radians."""
    w, x, y, z = lpl.LIBERO_QUAT[category]
    # The first column of the quaternion's rotation matrix: where it turns the x axis.
    return float(np.arctan2(2 * (x * y + w * z), 1 - 2 * (y * y + z * z)))


@dataclasses.dataclass(frozen=True)
class Part:
    """One box of a fixture, in the fixture's root frame (LIBERO's asset frame).

    Attributes:
      name: the geom's name after the instance's (``wooden_cabinet_1_top``).
      centre, half: centre and half extents, metres.
      surface: a surface objects rest on (it collides with them; other parts are
        visual).
      joint: LIBERO's joint that carries it (a drawer's slide, the knob's hinge), or
        None; where the suite does not move that joint (``MOVING``) the part is fixed.
      grip: the part the gripper takes to move that joint (a handle, the knob's bar); it
        collides with the gripper in the tasks whose goal moves the joint.
    """

    name: str
    centre: tuple[float, float, float]
    half: tuple[float, float, float]
    surface: bool = False
    joint: str | None = None
    grip: bool = False


def _drawer_parts(level: str, prefix: str, dz: float, handle_z: float, floor: bool) -> tuple:
    """A drawer's floor, front, back, sides and handle (wooden_cabinet.xml's collision
    boxes of ``cabinet_top``), ``dz`` below the top drawer's, on LIBERO's slide ``level``."""
    j = level
    return (
        Part(f"{prefix}floor", (0.0035, 0.0105, 0.1551 + dz), (0.107, 0.0809, 0.004), floor, j),
        Part(f"{prefix}front", (0.0033, -0.0752, 0.1831 + dz), (0.1093, 0.0027, 0.0343), joint=j),
        Part(f"{prefix}back", (0.0033, 0.0908, 0.1836 + dz), (0.1068, 0.0036, 0.0321), joint=j),
        Part(f"{prefix}left", (-0.1019, 0.0111, 0.1836 + dz), (0.0027, 0.0815, 0.0316), joint=j),
        Part(f"{prefix}right", (0.1089, 0.0111, 0.1836 + dz), (0.0027, 0.0815, 0.0316), joint=j),
        Part(
            "handle" if level == "top_level" else f"{prefix}handle",
            (-0.0028, -0.1016, handle_z),
            (0.0445, 0.0077, 0.0082),
            joint=j,
            grip=True,
        ),
    )


# The fixtures as boxes: the axis-aligned bounds of LIBERO's collision boxes
# (wooden_cabinet.xml: the base body and the three drawer bodies, each drawer on its
# own slide, axis y, LIBERO's range and damping; flat_stove.xml: the burner's base,
# 0.19 x 0.19 x 0.04 at (0.15, 0, 0), the knob's disc at the root and its bar on the
# hinge ``button``; wine_rack.xml: its base, and a post and a shelf of ours, module
# doc), metres.
FIXTURE_PARTS: dict[str, tuple[Part, ...]] = {
    "wooden_cabinet": (
        Part("back", (0.003, 0.1095, 0.1135), (0.115, 0.0023, 0.106)),
        Part("left", (-0.1122, 0.0162, 0.1143), (0.0052, 0.0954, 0.1058)),
        Part("right", (0.119, 0.0162, 0.1143), (0.0052, 0.0954, 0.1058)),
        Part("top", (0.0039, 0.0158, 0.2216), (0.1273, 0.0941, 0.0014), surface=True),
        *_drawer_parts("top_level", "drawer_", 0.0, 0.1839, True),
        *_drawer_parts("middle_level", "middle_", -0.0697, 0.1104, False),
        *_drawer_parts("bottom_level", "bottom_", -0.1383, 0.0411, False),
    ),
    "flat_stove": (
        Part("burner", (0.15, 0.0, 0.0), (0.095, 0.095, 0.02), surface=True),
        Part("knob", (0.0, 0.0, 0.0066), (0.034, 0.034, 0.006)),
        # The knob's bar (flat_stove.xml's largest button box, 0.069 x 0.024 x 0.049),
        # centred on the hinge's axis, long along the stove's x at q = 0.
        Part("knob_bar", (0.0, 0.0, 0.0257), (0.0345, 0.012, 0.0243), joint="button", grip=True),
    ),
    "wine_rack": (
        Part("base", (0.0, 0.0, -0.004), (0.093, 0.066, 0.016)),
        Part("post", (0.0, 0.009, 0.095), (0.008, 0.009, 0.095)),
        Part("shelf", (0.0, -0.036, 0.185), (0.101, 0.04, 0.005), surface=True),
    ),
}
DRAWER_JOINT = "top_level"  # the cabinet's top drawer (LIBERO's joint name)
DRAWER_DAMPING = 50.0  # N s / m, LIBERO's (wooden_cabinet.xml)
KNOB_DAMPING = 1.0  # N m s / rad, LIBERO's (flat_stove.xml)
# LIBERO's joints that move, per suite (the others' parts are fixed at 0: closed, off).
# LIBERO-Spatial's goals and inits name only the top drawer; LIBERO-Goal opens the
# middle and top drawers and turns the knob.
MOVING: dict[str, tuple[str, ...]] = {
    "libero_object": (),
    "libero_spatial": ("top_level",),
    "libero_goal": ("top_level", "middle_level", "bottom_level", "button"),
}
# Per suite, the categories the gripper pushes (they collide with it, on lightly damped
# slides) and the objects others are put on (a hidden surface for the other objects).
PUSHED: dict[str, tuple[str, ...]] = {"libero_goal": ("plate",)}
STACKED: dict[str, tuple[str, ...]] = {"libero_goal": ("akita_black_bowl",)}
PUSH_DAMPING = 5.0  # N s / m, the pushed supports' slides (0.2 kg)
# Where the expert drives a joint the goal moves: a drawer nearly fully open (LIBERO's
# ``is_open``: q < -0.14, range down to -0.16), the knob past LIBERO's ``turn_on`` (q >= 0.5).
GOAL_JOINT_Q = {"top_level": -0.155, "middle_level": -0.155, "bottom_level": -0.155, "button": 0.8}
# The top of the part each fixture site's objects rest on, root frame, metres.
SITE_SURFACE: dict[tuple[str, str], float] = {
    ("wooden_cabinet", "top_side"): 0.2216 + 0.0014,
    ("wooden_cabinet", "top_region"): 0.1551 + 0.004,
    ("flat_stove", "cook_region"): 0.02,
    ("wine_rack", "top_region"): 0.185 + 0.005,
}
# Where an object put on a site goes, root frame (x, y), where that is not the site's
# own centre: the wine rack's shelf (LIBERO's tilted slot's site reads an upright
# bottle's centre there as on the rack, module doc).
PLACE_XY: dict[tuple[str, str], tuple[float, float]] = {("wine_rack", "top_region"): (0.0, -0.036)}


def fixture_z(category: str) -> float:
    """Height of a fixture's root over the table: LIBERO's, ``z_offset - bottom``
    (``libero_placement``: 0.01 - 0.05 + 0.045 = 0.005 m), so its sites are LIBERO's."""
    return lpl.FIXTURE_Z_OFFSET["table"] - lp.EXTENTS[category].bottom


@dataclasses.dataclass(frozen=True)
class LiberoTask:
    """One LIBERO task from its file, as a tabletop task (``envs.tabletop.tasks.Task``).

    Attributes:
      suite: LIBERO's suite (``bddl.SUITES``).
      index: LIBERO's task index in it (``bddl.SUITE_TASKS``).
      object_mass, object_friction, object_solref, object_solimp: the boxes' mass (kg),
        sliding friction and contact softness (the stand-ins' items').
      basket_damping: damping of the slides (and the fixtures' yaw hinge) of the basket,
        the supports and the fixtures, N s / m (N m s / rad).
    """

    suite: str
    index: int
    object_mass: float = 0.1
    object_friction: float = 1.0
    object_solref: tuple[float, float] = (0.01, 1.0)
    object_solimp: tuple[float, float, float] = (0.95, 0.99, 0.001)
    basket_damping: float = 1000.0

    cameras = CAMERAS

    # -- what the file says ---------------------------------------------------------

    @functools.cached_property
    def problem(self) -> bddl.Problem:
        return bddl.load(self.suite, bddl.SUITE_TASKS[self.suite][self.index])

    @property
    def name(self) -> str:
        """Registered name: ``libero-object-07`` (never one of the stand-ins')."""
        return f"{self.suite.replace('_', '-')}-{self.index:02d}"

    @property
    def instruction(self) -> str:
        """LIBERO's benchmark instruction (the file name with spaces)."""
        return self.problem.benchmark_language

    @functools.cached_property
    def entities(self) -> tuple[str, ...]:
        return lp.task_entities(self.problem)

    @functools.cached_property
    def categories(self) -> tuple[str, ...]:
        return tuple(self.problem.category(n) for n in self.entities)

    @functools.cached_property
    def goal(self) -> lp.Compiled:
        # Compiled outside any trace: it holds constants that a jitted caller must not
        # capture as tracers (the first call may come inside ``jit``).
        with jax.ensure_compile_time_eval():
            return lp.compile_goal(self.problem)

    @functools.cached_property
    def plan(self) -> lpl.Plan:
        return lpl.make_plan(self.problem)

    @functools.cached_property
    def task_kind(self) -> str:
        """The kind of the task, read off its goal (``libero_predicates.task_kind``)."""
        return lp.task_kind(self.problem)

    @functools.cached_property
    def _goal_parts(self) -> tuple[int, int, str | None, str | None]:
        """(index of the entity moved, index of where it goes or of what the goal
        articulates, the site it goes on / in or None, the joint the goal moves or None)
        of the goal's one atom: ``In(object, container or drawer region)``, ``On(object,
        object or site or table region)``, ``Open(drawer region)`` or ``Turnon(stove)``."""
        (atom,) = self.problem.goal.atoms()
        regions = {r.name: r for r in self.problem.regions}
        if atom.predicate in ("Open", "Turnon"):
            (name,) = atom.args
            if name in regions:
                r = regions[name]
                site = lp.SITES[(self.problem.category(r.target), r.local_name)]
                i = self.entities.index(r.target)
                return i, i, r.local_name, site.joint
            i = self.entities.index(name)
            return i, i, None, lp.ARTICULATIONS[self.categories[i]].joints[0]
        if atom.predicate not in ("On", "In"):
            raise ValueError(f"{self.name}: goal {atom}: no expert for {atom.predicate}")
        a, b = atom.args
        site = joint = None
        if b in regions:
            r = regions[b]
            if r.target == self.problem.workspace:  # pushed onto a table region
                return self.entities.index(a), self.entities.index(a), r.local_name, None
            if self.problem.category(r.target) != "basket":
                site = r.local_name
                joint = lp.SITES[(self.problem.category(r.target), site)].joint
            b = r.target
        elif atom.predicate != "On" or b not in self.entities:
            raise ValueError(f"{self.name}: goal {atom}: In(object, object)")
        return self.entities.index(a), self.entities.index(b), site, joint

    @property
    def target(self) -> int:
        """The entity the goal moves (the object placed or pushed; the cabinet, the
        stove)."""
        return self._goal_parts[0]

    @property
    def container(self) -> int:
        """Where the object goes: the basket, the plate, the bowl, a fixture (its site
        ``goal_site``)."""
        return self._goal_parts[1]

    @property
    def goal_site(self) -> str | None:
        """The site of ``container`` the goal names (``top_side``, ``top_region``, ...) or
        the table region pushed onto."""
        return self._goal_parts[2]

    @property
    def goal_joint(self) -> str | None:
        """The joint the expert moves: the drawer the goal opens or places into, the
        stove's knob."""
        return self._goal_parts[3]

    @property
    def workspace(self) -> str:
        return self.problem.category(self.problem.workspace)

    def validate(self) -> None:
        """Raises on a file whose scene this builder does not make."""
        fixtures = [f.category for f in self.problem.fixtures if f.name != self.problem.workspace]
        unknown = [c for c in fixtures if c not in FIXTURES]
        if unknown or self.workspace not in WORKSPACE_ORIGIN:
            raise ValueError(
                f"{self.name}: fixtures {unknown} on {self.workspace!r}: no primitives for"
                f" them (fixtures {FIXTURES})"
            )
        for c in self.categories:
            if c not in CONTAINERS + SUPPORTS + FIXTURES and c not in lp.EXTENTS:
                raise ValueError(f"{self.name}: no primitive for {c!r}")
        robot.check_solref("object_solref", self.object_solref)
        kinds = ("pick-place-in", "pick-place-on", "open", "turn-on", "push", "open+pick-place-in")
        if self.task_kind not in kinds:
            raise ValueError(f"{self.name}: task kind {self.task_kind!r}: not one of {kinds}")
        if "pick-place" in self.task_kind and self.kind(self.target) != "object":
            raise ValueError(f"{self.name}: the goal must put an object in or on something")
        if self.goal_joint is not None and self.goal_joint not in self.moving:
            raise ValueError(
                f"{self.name}: the goal moves {self.goal_joint}, fixed in {self.suite}"
            )

    @property
    def moving(self) -> tuple[str, ...]:
        """LIBERO's joints this suite's scene moves (``MOVING``)."""
        return MOVING[self.suite]

    def moving_joints(self, i: int) -> tuple[str, ...]:
        """Entity ``i``'s moving joints, in LIBERO's order (``ARTICULATIONS``)."""
        art = lp.ARTICULATIONS.get(self.categories[i])
        return tuple(j for j in art.joints if j in self.moving) if art else ()

    # -- coordinates ----------------------------------------------------------------

    def kind(self, i: int) -> str:
        """How entity ``i`` is built: "object" (a box on a free joint), "container" (the
        basket), "support" (a box on slides) or "fixture" (slides, yaw hinge, drawer)."""
        c = self.categories[i]
        if c in CONTAINERS:
            return "container"
        if c in SUPPORTS:
            return "support"
        return "fixture" if c in FIXTURES else "object"

    def is_container(self, i: int) -> bool:
        """Entity ``i`` rides slides (a container, support or fixture), not a free joint."""
        return self.kind(i) != "object"

    def _nq(self, i: int) -> int:
        kind = self.kind(i)
        if kind == "object":
            return 7
        if kind == "fixture":
            return 3 + len(self.moving_joints(i))
        return 2

    @functools.cached_property
    def q_index(self) -> tuple[int, ...]:
        """Start of each entity's coordinates in ``q``: a free joint [7] per object, two
        slides per container or support, slides x, y and a yaw hinge per fixture and its
        moving joints after them (``moving_joints``)."""
        out, a = [], 0
        for i in range(len(self.entities)):
            out.append(a)
            a += self._nq(i)
        return tuple(out)

    @property
    def nq(self) -> int:
        return sum(self._nq(i) for i in range(len(self.entities)))

    @functools.cached_property
    def shapes(self) -> tuple[Shape | None, ...]:
        """Each entity's box (None for a container or fixture)."""
        return tuple(
            object_shape(c) if self.kind(i) in ("object", "support") else None
            for i, c in enumerate(self.categories)
        )

    def origin(self) -> np.ndarray:
        o = SUITE_ORIGIN.get(self.suite, WORKSPACE_ORIGIN[self.workspace])
        return np.asarray(o, np.float32)

    def _extent(self, i: int) -> tuple[float, float, float]:
        """(bottom, top, horizontal radius) of entity ``i`` about its root, metres."""
        kind, s = self.kind(i), self.shapes[i]
        if kind == "object":
            return -s.half[2], s.half[2], float(np.hypot(*s.half[:2]))
        if kind == "support":
            return 0.0, 2 * s.half[2], float(np.hypot(*s.half[:2]))
        if kind == "container":
            return 0.0, BASKET_HEIGHT, BASKET_INNER + BASKET_WALL
        parts = FIXTURE_PARTS[self.categories[i]]
        lo = min(p.centre[2] - p.half[2] for p in parts)
        hi = max(p.centre[2] + p.half[2] for p in parts)
        r = max(np.hypot(abs(p.centre[0]) + p.half[0], abs(p.centre[1]) + p.half[1]) for p in parts)
        return lo, hi, float(r)

    def heights(self) -> np.ndarray:
        """[N] tallest point of each entity above the table, metres."""
        out = []
        for i in range(len(self.entities)):
            bottom, top, _ = self._extent(i)
            rest = fixture_z(self.categories[i]) if self.kind(i) == "fixture" else 0.0
            out.append(top - bottom if self.kind(i) != "fixture" else rest + top)
        return np.asarray(out, np.float32)

    def clearance_height(self) -> float:
        """The tallest thing on the table, metres."""
        return float(self.heights().max())

    # -- MJCF -----------------------------------------------------------------------

    def asset_xml(self) -> str:
        return ""

    def _slides(self, name: str, damping: float | None = None) -> str:
        d = self.basket_damping if damping is None else damping
        return (
            f'<joint name="{name}_x" type="slide" axis="1 0 0" limited="false" damping="{d:.6g}"/>\n'
            f'  <joint name="{name}_y" type="slide" axis="0 1 0" limited="false" damping="{d:.6g}"/>'
        )

    def _basket_xml(self, name: str) -> str:
        r, t, h, f = BASKET_INNER + BASKET_WALL, BASKET_WALL, BASKET_HEIGHT, BASKET_FLOOR
        vis = f'contype="0" conaffinity="0" mass="0.1" rgba="{robot.fmt(*RGB["basket"])} 1"'
        geoms = [
            f'<geom name="{name}_floor" type="box" size="{robot.fmt(r, r, f / 2)}" '
            f'pos="{robot.fmt(0, 0, f / 2)}" {vis}/>'
        ]
        for i, (x, y, hx, hy) in enumerate(
            ((r - t / 2, 0, t / 2, r), (-r + t / 2, 0, t / 2, r), (0, r - t / 2, r, t / 2),
             (0, -r + t / 2, r, t / 2))
        ):  # fmt: skip
            geoms.append(
                f'<geom name="{name}_wall{i}" type="box" size="{robot.fmt(hx, hy, h / 2)}" '
                f'pos="{robot.fmt(x, y, h / 2)}" {vis}/>'
            )
        c = 0.005
        geoms.append(
            f'<geom name="{name}_top" type="box" size="{robot.fmt(r, r, c)}" '
            f'pos="{robot.fmt(0, 0, f - c)}" mass="0.2" contype="{FIXTURE_BIT}" conaffinity="0" '
            f'group="3" condim="3" friction="0.8 0.005 0.0001" rgba="0 0 0 0"/>'
        )
        return f"""
<body name="{name}" pos="0 0 0">
  {self._slides(name)}
  {chr(10).join("  " + g for g in geoms).strip()}
</body>"""

    def _surface_attrs(self) -> str:
        """A surface the bowls rest on: collides with the objects' conaffinity only."""
        return (
            f'contype="{FIXTURE_BIT}" conaffinity="0" condim="3" '
            f'friction="{self.object_friction:.6g} 0.005 0.0001"'
        )

    def _support_xml(self, name: str, shape: Shape, category: str) -> str:
        """A support: its box on two damped slides, root at its bottom, turned by
        LIBERO's yaw of the category; one the suite pushes (``PUSHED``) also touches the
        gripper and rides lightly damped slides."""
        yaw = category_yaw(category)  # the geom's: the slides' axes are the world's
        pushed = category in PUSHED.get(self.suite, ())
        attrs = self._surface_attrs()
        if pushed:
            attrs = attrs.replace('conaffinity="0"', f'conaffinity="{robot.GRIPPER_BIT}"')
        return f"""
<body name="{name}" pos="0 0 0">
  {self._slides(name, PUSH_DAMPING if pushed else None)}
  <geom name="{name}" type="box" size="{robot.fmt(*shape.half)}" pos="0 0 {shape.half[2]:.6g}"
        quat="{robot.fmt(np.cos(yaw / 2), 0, 0, np.sin(yaw / 2))}"
        mass="0.2" {attrs} group="0" rgba="{robot.fmt(*shape.rgb)} 1"/>
</body>"""

    def _fixture_xml(self, name: str, category: str) -> str:
        """A fixture: slides x, y and a yaw hinge, root at LIBERO's height; its parts, those
        of a moving joint on that joint's body (a drawer's slide, the knob's hinge)."""
        d, rgb = self.basket_damping, robot.fmt(*RGB[category])
        gripped = self.goal_joint

        def geom(p: Part) -> str:
            if p.surface:
                attrs = self._surface_attrs()
            elif p.grip and p.joint == gripped:  # only the gripper touches it
                attrs = f'contype="0" conaffinity="{robot.GRIPPER_BIT}" condim="3" friction="1 0.005 0.0001"'
            else:
                attrs = 'contype="0" conaffinity="0"'
            return (
                f'<geom name="{name}_{p.name}" type="box" size="{robot.fmt(*p.half)}" '
                f'pos="{robot.fmt(*p.centre)}" {attrs} group="0" rgba="{rgb} 1"/>'
            )

        parts = FIXTURE_PARTS[category]
        moving = [j for j in lp.ARTICULATIONS[category].joints if j in self.moving] if (
            category in lp.ARTICULATIONS
        ) else []  # fmt: skip
        body = "\n  ".join(geom(p) for p in parts if p.joint not in moving)
        for j in moving:
            lo, hi = lp.ARTICULATIONS[category].limits
            inner = "\n    ".join(geom(p) for p in parts if p.joint == j)
            if j == "button":  # the knob: a hinge about the root's z axis
                joint = (
                    f'<joint name="{name}_{j}" type="hinge" axis="0 0 1" limited="true" '
                    f'range="{lo:.6g} {hi:.6g}" damping="{KNOB_DAMPING:.6g}" armature="0.001"/>'
                )
                inertial = '<inertial pos="0 0 0.02" mass="0.05" diaginertia="2e-5 2e-5 2e-5"/>'
            else:
                joint = (
                    f'<joint name="{name}_{j}" type="slide" axis="0 1 0" limited="true" '
                    f'range="{lo:.6g} {hi:.6g}" damping="{DRAWER_DAMPING:.6g}"/>'
                )
                inertial = '<inertial pos="0 0 0.18" mass="1" diaginertia="0.01 0.01 0.01"/>'
            body += f"""
  <body name="{name}_{j}" pos="0 0 0">
    {inertial}
    {joint}
    {inner}
  </body>"""
        return f"""
<body name="{name}" pos="0 0 {fixture_z(category):.6g}">
  <inertial pos="0 0 0.05" mass="5" diaginertia="0.1 0.1 0.1"/>
  {self._slides(name)}
  <joint name="{name}_yaw" type="hinge" axis="0 0 1" limited="false" damping="{d:.6g}"/>
  {body}
</body>"""

    def body_xml(self) -> str:
        """The entities in ``entities`` order: boxes on free joints, the rest on slides."""
        out = []
        sr, si = robot.fmt(*self.object_solref), robot.fmt(*self.object_solimp)
        for i, (name, shape) in enumerate(zip(self.entities, self.shapes, strict=True)):
            kind = self.kind(i)
            if kind == "container":
                out.append(self._basket_xml(name))
                continue
            if kind == "support":
                out.append(self._support_xml(name, shape, self.categories[i]))
                continue
            if kind == "fixture":
                out.append(self._fixture_xml(name, self.categories[i]))
                continue
            out.append(f"""
<body name="{name}" pos="0 0 {shape.half[2]:.6g}">
  <joint name="{name}" type="free"/>
  <geom name="{name}" type="box" size="{robot.fmt(*shape.half)}" mass="{self.object_mass:.6g}"
        contype="1" conaffinity="{FIXTURE_BIT}" group="0" condim="3"
        friction="{self.object_friction:.6g} 0.005 0.0001" solref="{sr}" solimp="{si}" solmix="10"
        rgba="{robot.fmt(*shape.rgb)} 1"/>{self._stacked_xml(name, i)}
</body>""")
        return "".join(out)

    def _stacked_xml(self, name: str, i: int) -> str:
        """An object others are put on (``STACKED``): a hidden surface of its box's size
        that the other objects touch (objects do not touch each other otherwise)."""
        if self.categories[i] not in STACKED.get(self.suite, ()):
            return ""
        return f"""
  <geom name="{name}_surface" type="box" size="{robot.fmt(*self.shapes[i].half)}" mass="0"
        {self._surface_attrs()} group="3" rgba="0 0 0 0"/>"""

    def object_geoms(self) -> tuple[str, ...]:
        """The object moved and where it goes: the basket's visible geoms, the plate, the
        bowl, the fixture's part it goes on; the plate pushed; the handle or knob bar the
        goal moves."""
        b = self.entities[self.container]
        if self.goal_joint is not None and "pick" not in self.task_kind:
            return (f"{b}_{self.grip_part().name}",)
        if self.task_kind == "push":
            return (b,)
        if self.kind(self.container) in ("support", "object"):
            return (self.entities[self.target], b)
        if self.kind(self.container) == "fixture":
            return (self.entities[self.target], f"{b}_{self._place_part().name}")
        return (self.entities[self.target], f"{b}_floor") + tuple(f"{b}_wall{i}" for i in range(4))

    # -- layout ---------------------------------------------------------------------

    def sample_layout(self, key: jax.Array) -> lpl.Placement:
        """LIBERO's initial-state sampler (``libero_placement.sample``)."""
        return lpl.sample(self.plan, key)

    @functools.cached_property
    def _rest_on(self) -> tuple[tuple[str, int, float], ...]:
        """Per entity, what its init atom puts it on: ("table", -1, 0), ("object",
        parent, 0) or ("site", parent, the site's surface over the parent's root)."""
        out: list = [None] * len(self.entities)
        for step in self.plan.steps:
            if step.kind in ("fixture", "table"):
                out[step.entity] = ("table", -1, 0.0)
            elif step.kind == "on_object":
                out[step.entity] = ("object", step.parent, 0.0)
            else:
                region = next(
                    r for r in self.problem.regions
                    if r.target == self.entities[step.parent]
                    and lp.SITES.get((self.categories[step.parent], r.local_name)) == step.site
                )  # fmt: skip
                key = (self.categories[step.parent], region.local_name)
                if key not in SITE_SURFACE:
                    raise ValueError(f"{self.name}: no surface for site {key}")
                out[step.entity] = ("site", step.parent, SITE_SURFACE[key])
        return tuple(out)

    def _bottom_z(self, i: int) -> float:
        """Our world height of entity ``i``'s bottom at rest where its init atom puts it."""
        how, parent, surface = self._rest_on[i]
        if how == "table":
            return 0.0
        if how == "site":
            return fixture_z(self.categories[parent]) + surface
        bottom, top, _ = self._extent(parent)
        return self._bottom_z(parent) + top - bottom

    def layout_qpos(self, layout: lpl.Placement) -> jax.Array:
        """The task's ``q`` of a placement: x, y as drawn (moved into our world); an
        object's z its box's resting height on what its init atom puts it on and its
        category's yaw; a fixture's sampled yaw and moving joints (module doc)."""
        o = jnp.asarray(self.origin())
        parts = []
        for i, shape in enumerate(self.shapes):
            xy = layout.pos[i, :2] + o[:2]
            kind = self.kind(i)
            if kind in ("container", "support"):
                parts.append(xy)
            elif kind == "fixture":
                parts.append(jnp.concatenate([xy, layout.yaw[i : i + 1]]))
                for name in self.moving_joints(i):
                    j = self.goal.joints.index(f"{self.entities[i]}/{name}")
                    parts.append(layout.joints[j : j + 1])
            else:
                yaw = jnp.asarray(category_yaw(self.categories[i]), jnp.float32)
                z = jnp.full((1,), self._bottom_z(i) + shape.half[2], jnp.float32)
                parts.append(jnp.concatenate([xy, z, yaw_quat(yaw)]))
        return jnp.concatenate(parts).astype(jnp.float32)

    # -- reading q ------------------------------------------------------------------

    def entity_pos(self, q: jax.Array) -> jax.Array:
        """[N, 3] root positions in our world."""
        rows = []
        for i, a in enumerate(self.q_index):
            kind = self.kind(i)
            if kind == "object":
                rows.append(q[a : a + 3])
            else:
                z = fixture_z(self.categories[i]) if kind == "fixture" else 0.0
                rows.append(jnp.concatenate([q[a : a + 2], jnp.full((1,), z, q.dtype)]))
        return jnp.stack(rows)

    def entity_quat(self, q: jax.Array) -> jax.Array:
        """[N, 4] orientations (containers and supports: LIBERO's fixed one of the
        category; fixtures: their yaw)."""
        rows = []
        for i, a in enumerate(self.q_index):
            kind = self.kind(i)
            if kind == "object":
                rows.append(q[a + 3 : a + 7])
            elif kind == "fixture":
                rows.append(yaw_quat(q[a + 2]).astype(q.dtype))
            else:
                rows.append(jnp.asarray(lpl.LIBERO_QUAT[self.categories[i]], q.dtype))
        return jnp.stack(rows)

    def joints(self, q: jax.Array) -> jax.Array:
        """[J] LIBERO's articulated joints (``goal.joints`` order): the moving ones
        (``moving_joints``) from ``q``; the others, which the suite's scene holds fixed, at 0
        (closed, off)."""
        out = jnp.zeros((len(self.goal.joints),), q.dtype)
        for i, a in enumerate(self.q_index):
            for k, name in enumerate(self.moving_joints(i)):
                j = self.goal.joints.index(f"{self.entities[i]}/{name}")
                out = out.at[j].set(q[a + 3 + k])
        return out

    def joint_q(self, q: jax.Array, entity: int, name: str) -> jax.Array:
        """Position [] of moving joint ``name`` of ``entity``."""
        return q[self.q_index[entity] + 3 + self.moving_joints(entity).index(name)]

    def _surface_parts(self, i: int) -> tuple[Part, ...]:
        return tuple(p for p in FIXTURE_PARTS[self.categories[i]] if p.surface)

    def to_world(
        self, q: jax.Array, i: int, local: jax.Array, joint: str | None = None
    ) -> jax.Array:
        """World position [3] of the point ``local`` [3] of fixture ``i``'s root frame,
        on its moving joint ``joint`` (a drawer's slide along the root's y) if given."""
        a = self.q_index[i]
        if joint is not None and joint != "button":
            local = local + jnp.stack([0.0, 1.0, 0.0]).astype(q.dtype) * self.joint_q(q, i, joint)
        c, s = jnp.cos(q[a + 2]), jnp.sin(q[a + 2])
        x = q[a] + c * local[0] - s * local[1]
        y = q[a + 1] + s * local[0] + c * local[1]
        return jnp.stack([x, y, fixture_z(self.categories[i]) + local[2]])

    def fixture_contact(self, q: jax.Array, pos: jax.Array) -> jax.Array:
        """[N, N] bool: an object resting on one of a fixture's surfaces (``Part.surface``):
        its bottom within ``CONTACT_TOL`` of the part's top, its centre over the part's
        footprint (the stand-in for MuJoCo's contacts; a fixture's extents would put the
        stove's knob bar above its burner)."""
        n = len(self.entities)
        out = jnp.zeros((n, n), bool)
        for f in range(n):
            if self.kind(f) != "fixture":
                continue
            yaw = q[self.q_index[f] + 2]
            for part in self._surface_parts(f):
                top = self.to_world(
                    q,
                    f,
                    jnp.asarray(part.centre, q.dtype).at[2].add(part.half[2]),
                    part.joint if part.joint in self.moving else None,
                )
                for o in range(n):
                    if self.kind(o) != "object":
                        continue
                    d = pos[o] - top
                    c, s = jnp.cos(yaw), jnp.sin(yaw)
                    lx, ly = c * d[0] + s * d[1], -s * d[0] + c * d[1]
                    bottom = d[2] - self.shapes[o].half[2]
                    hit = (
                        (jnp.abs(bottom) <= CONTACT_TOL)
                        & (jnp.abs(lx) <= part.half[0])
                        & (jnp.abs(ly) <= part.half[1])
                    )
                    out = out.at[f, o].set(out[f, o] | hit).at[o, f].set(out[o, f] | hit)
        return out

    def scene_state(self, q: jax.Array) -> lp.SceneState:
        """What LIBERO's predicates read, in LIBERO's workspace frame."""
        pos = self.entity_pos(q)
        ext = np.asarray([self._extent(i) for i in range(len(self.entities))], np.float32)
        contact = lp.resting_contact(
            pos,
            jnp.asarray(ext[:, 0]),
            jnp.asarray(ext[:, 1]),
            jnp.asarray(ext[:, 2]),
            tol=CONTACT_TOL,
        )
        fixture = np.asarray([self.kind(i) == "fixture" for i in range(len(self.entities))])
        if fixture.any():
            mask = jnp.asarray(fixture[:, None] | fixture[None, :])
            contact = jnp.where(mask, self.fixture_contact(q, pos), contact)
        return lp.SceneState(
            pos=pos - jnp.asarray(self.origin()),
            quat=self.entity_quat(q),
            joints=self.joints(q),
            contact=contact,
        )

    def _place_part(self) -> Part:
        """The surface part the goal's site lies on."""
        z = SITE_SURFACE[(self.categories[self.container], self.goal_site)]
        parts = self._surface_parts(self.container)
        return min(parts, key=lambda p: abs(p.centre[2] + p.half[2] - z))

    def container_floor(self, q: jax.Array) -> jax.Array:
        """World position [3] of the centre of where the object goes: the basket's
        floor top, the plate's or the bowl's top, the surface under the fixture's site
        (``SITE_SURFACE``, at ``PLACE_XY`` or the site's centre, on its drawer)."""
        i = self.container
        kind = self.kind(i)
        if kind == "fixture":
            key = (self.categories[i], self.goal_site)
            site = lp.SITES[key]
            xy = PLACE_XY.get(key, site.pos[:2])
            local = jnp.asarray((*xy, SITE_SURFACE[key]), q.dtype)
            return self.to_world(q, i, local, site.joint)
        xy = self.entity_pos(q)[i, :2]
        if kind == "object":
            z = self.entity_pos(q)[i, 2] + self.shapes[i].half[2]
        else:
            z = jnp.asarray(BASKET_FLOOR if kind == "container" else self._extent(i)[1], q.dtype)
        return jnp.concatenate([xy, z[None]])

    def zone_centre(self) -> np.ndarray:
        """World centre (x, y) of the table region a push goal names."""
        region = next(
            r for r in self.problem.regions if r.name == self.problem.goal.atoms()[0].args[1]
        )
        x0, y0, x1, y1 = region.ranges[0]
        return np.asarray(((x0 + x1) / 2, (y0 + y1) / 2), np.float32) + self.origin()[:2]

    def grip_point(self, q: jax.Array) -> jax.Array:
        """World centre [3] of the part the gripper takes to move ``goal_joint`` (the
        drawer's handle, the knob's bar)."""
        part = self.grip_part()
        return self.to_world(q, self.container, jnp.asarray(part.centre, q.dtype), part.joint)

    def grip_part(self) -> Part:
        """The part the gripper takes to move ``goal_joint``."""
        parts = FIXTURE_PARTS[self.categories[self.container]]
        (part,) = (p for p in parts if p.grip and p.joint == self.goal_joint)
        return part

    def object_pose(self, q: jax.Array) -> jax.Array:
        """The object moved (the plate pushed): centre (x, y, z) and yaw [4]; for a drawer
        or the knob, the handle's or bar's centre and the joint's position."""
        if self.goal_joint is not None and "pick" not in self.task_kind:
            j = self.joint_q(q, self.container, self.goal_joint)
            return jnp.concatenate([self.grip_point(q), j[None]])
        a = self.q_index[self.target]
        if self.kind(self.target) == "support":
            return jnp.concatenate([self.entity_pos(q)[self.target], jnp.zeros((1,), q.dtype)])
        return jnp.concatenate([q[a : a + 3], yaw_of_quat(q[a + 3 : a + 7])[None]])

    def target_pose(self, q: jax.Array) -> jax.Array:
        """The object resting at the container's centre, yaw 0 [4]; the plate at the table
        region's centre; the handle or bar where the joint meets the goal."""
        if self.goal_joint is not None and "pick" not in self.task_kind:
            want = GOAL_JOINT_Q[self.goal_joint]
            return jnp.concatenate([self.grip_point(q), jnp.full((1,), want, q.dtype)])
        if self.task_kind == "push":
            xy = jnp.asarray(self.zone_centre(), q.dtype)
            return jnp.concatenate([xy, jnp.zeros((2,), q.dtype)])
        c = self.container_floor(q)
        z = c[2:] + self.shapes[self.target].half[2]
        return jnp.concatenate([c[:2], z, jnp.zeros((1,), q.dtype)])

    @property
    def neighbours(self) -> tuple[int, ...]:
        """The loose objects besides the one moved, where it goes onto a support (the
        other bowl of LIBERO-Spatial); none for LIBERO-Object (the expert's grasp axis
        keeps clear of them)."""
        if self.kind(self.container) != "support" or "pick" not in self.task_kind:
            return ()
        return tuple(
            i for i in range(len(self.entities)) if self.kind(i) == "object" and i != self.target
        )

    def keep_clear(self, q: jax.Array) -> jax.Array | None:
        """[K, 2] world x, y of what the hand's finger axis keeps clear of while it takes
        the object (``pick_place_in_waypoint``): the ``neighbours``, or, for the drawer
        the task opens and places into, a point along its handle (which touches the
        gripper); None if nothing."""
        if self.task_kind == "open+pick-place-in":
            # A point along the handle's length from the object: the fingers' axis, and
            # with it the hand's box's length, lie across the handle's (a fixed choice
            # while the object is carried).
            h = q[self.q_index[self.container] + 2]
            a = self.q_index[self.target]
            return (q[a : a + 2] + jnp.stack([jnp.cos(h), jnp.sin(h)]))[None]
        if not self.neighbours:
            return None
        return self.entity_pos(q)[np.asarray(self.neighbours), :2]

    def goal_met(self, q: jax.Array) -> jax.Array:
        """LIBERO's goal on this state (bool [])."""
        return self.goal.fn(self.scene_state(q))

    def success(self, q: jax.Array) -> jax.Array:
        """1.0 where LIBERO's goal holds, else 0.0."""
        return self.goal_met(q).astype(jnp.float32)

    def reward(self, success: jax.Array) -> jax.Array:
        return success


SUITES: dict[str, tuple[LiberoTask, ...]] = {
    suite: tuple(LiberoTask(suite, i) for i in range(10))
    for suite in ("libero_object", "libero_spatial", "libero_goal")
}
TASKS: dict[str, LiberoTask] = {t.name: t for suite in SUITES.values() for t in suite}


# -- the expert --------------------------------------------------------------------------


# The push law's settings for the plate (``tabletop_expert.push_waypoint``): the closed
# pads (9 mm below the TCP) against the plate's 1.9 cm high side, lowered 8.5 cm behind
# its centre (its half side 5 cm, the pads' half thickness 1.2 cm, 2.3 cm to spare).
PLATE_PUSH = tabletop_expert.ExpertConfig(
    push_height=0.02, travel_height=0.09, approach=0.085, contact=0.055, push_speed=0.008
)


@dataclasses.dataclass(frozen=True)
class ExpertConfig(tabletop_expert.PlaceConfig):
    """The experts' settings: the pick-and-place law's (``tabletop_expert.PlaceConfig``),
    the knob's turn and the plate's push.

    Attributes:
      grasp_offset: TCP height above a flat object's centre at the grasp ...
      grip_depth: ... and for a tall one the TCP this far below its top, whichever is
        higher, metres (the stand-ins' rule, ``envs.tabletop.boxplace``).
      carry_clearance: the object's bottom this far above the tallest thing on the
        floor while carried, metres.
      turn_step: the hand's yaw this far ahead of where it is while it turns the knob,
        radians.
      opened: the drawer counts as opened below this slide position, metres (the pull
        goes to ``GOAL_JOINT_Q``; LIBERO's ``is_open`` is q < -0.14).
      push: the plate's push law.
    """

    grasp_offset: float = 0.003
    grip_depth: float = 0.025
    carry_clearance: float = 0.03
    turn_step: float = 0.3
    opened: float = -0.145
    push: tabletop_expert.ExpertConfig = PLATE_PUSH


def pick_place_in_waypoint(
    task: LiberoTask,
    tcp: jax.Array,
    yaw: jax.Array,
    width: jax.Array,
    q: jax.Array,
    cfg: ExpertConfig,
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """TCP waypoint [3], gripper command [] and hand yaw [] of a pick-and-place into the
    container (or onto the plate): ``tabletop_expert.place_waypoint`` with the goal's object (a square box, so
    the hand turns to the nearest quarter turn of its yaw), carried ``carry_clearance``
    above the tallest thing on the floor to above the container's centre and let go
    ``place_clearance`` above its floor; the goal met and the object not held counts as
    placed."""
    half = task.shapes[task.target].half
    cfg = dataclasses.replace(cfg, grasp_offset=max(cfg.grasp_offset, half[2] - cfg.grip_depth))
    pose = task.object_pose(q)
    quarter = jnp.pi / 2
    obj_yaw = yaw + (jnp.mod(pose[3] - yaw + quarter / 2, quarter) - quarter / 2)
    clear = task.keep_clear(q)
    if clear is not None:
        # Onto a support (LIBERO-Spatial): of the box's two grasp axes, the fingers (which
        # close along the hand's y) go across the line to the nearest other loose object,
        # so that an open finger does not land on the other bowl beside it; into the
        # drawer the task opened, across its handle's length (``keep_clear``), so that
        # the hand's box (as long as the fingers' axis) leaves its footprint soonest.
        d = clear - pose[None, :2]
        near = d[jnp.argmin(jnp.linalg.norm(d, axis=-1))]
        near = near / (jnp.linalg.norm(near) + 1e-9)

        def along(psi):
            return jnp.abs(-jnp.sin(psi) * near[0] + jnp.cos(psi) * near[1])

        obj_yaw = jnp.where(along(obj_yaw + quarter) < along(obj_yaw), obj_yaw + quarter, obj_yaw)
    centre = task.container_floor(q)
    above_bottom = half[2] + cfg.grasp_offset
    carry_z = task.clearance_height() + cfg.carry_clearance + above_bottom
    place_z = centre[2] + cfg.place_clearance + above_bottom
    dropped = task.goal_met(q)
    return tabletop_expert.place_waypoint(
        tcp, yaw, width, pose[:3], obj_yaw, half[1], centre, carry_z, place_z, dropped, cfg
    )


def _grip_yaw(task: LiberoTask, yaw: jax.Array, q: jax.Array) -> jax.Array:
    """The hand's yaw that closes the fingers (along the hand's y) across the handle or
    the knob's bar (both long along their fixture's x, turned by the knob's angle), the
    one of the two half a turn apart nearest ``yaw``."""
    i = task.container
    heading = q[task.q_index[i] + 2]
    if task.goal_joint == "button":
        heading = heading + task.joint_q(q, i, "button")
    return yaw + wrap_half_turn(heading - yaw)


def open_waypoint(
    task: LiberoTask,
    tcp: jax.Array,
    yaw: jax.Array,
    width: jax.Array,
    q: jax.Array,
    cfg: ExpertConfig,
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """TCP waypoint [3], gripper command [] and hand yaw [] of opening the goal's drawer:
    ``tabletop_expert.place_waypoint`` with the handle as the object, grasped at its
    centre across its thickness and "placed" where it stands with the drawer at
    ``GOAL_JOINT_Q`` (the pull along the drawer's slide), let go there."""
    i, joint = task.container, task.goal_joint
    handle = task.grip_point(q)
    slide = task.joint_q(q, i, joint)
    heading = q[task.q_index[i] + 2]
    d = GOAL_JOINT_Q[joint] - slide  # along the drawer's axis, the fixture's y
    pulled = handle + jnp.stack([-jnp.sin(heading) * d, jnp.cos(heading) * d, 0.0 * d])
    grip_cfg = dataclasses.replace(cfg, grasp_offset=0.0)
    return tabletop_expert.place_waypoint(
        tcp,
        yaw,
        width,
        handle,
        _grip_yaw(task, yaw, q),
        task.grip_part().half[1],
        pulled,
        handle[2],
        handle[2],
        slide < cfg.opened,
        grip_cfg,
    )


def turn_on_waypoint(
    task: LiberoTask,
    tcp: jax.Array,
    yaw: jax.Array,
    width: jax.Array,
    q: jax.Array,
    cfg: ExpertConfig,
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """TCP waypoint [3], gripper command [] and hand yaw [] of turning the stove's knob
    on: grasp its bar at its centre across it (``tabletop_expert.grasp_waypoint``, the
    descent held back until the hand is turned to the bar), then, held, turn the hand
    about the knob's axis ``turn_step`` ahead until the knob stands at ``GOAL_JOINT_Q``;
    let go and rise."""
    bar = task.grip_point(q)
    half = task.grip_part().half[1]
    grip_cfg = dataclasses.replace(cfg, grasp_offset=0.0)
    to = _grip_yaw(task, yaw, q)
    way, grip = tabletop_expert.grasp_waypoint(tcp, bar, width, bar, half, grip_cfg)
    held = tabletop_expert.holding(tcp, bar, width, half, grip_cfg)
    lowering = ~held & (grip > 0.0) & (jnp.abs(to - yaw) > cfg.yaw_tol)
    way = jnp.where(lowering, way.at[2].set(jnp.maximum(way[2], tcp[2])), way)
    on = task.joint_q(q, task.container, task.goal_joint) >= GOAL_JOINT_Q[task.goal_joint]
    rise = jnp.concatenate([tcp[:2], bar[2:] + cfg.approach_height])
    way = jnp.where(on, rise, way)
    grip = jnp.where(on, 1.0, grip)
    return way, grip, jnp.where(held & ~on, yaw + cfg.turn_step, jnp.where(on, yaw, to))


def push_waypoint(
    task: LiberoTask,
    tcp: jax.Array,
    yaw: jax.Array,
    width: jax.Array,
    q: jax.Array,
    cfg: ExpertConfig,
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """TCP waypoint [3], gripper command [] (closed) and hand yaw [] (held) of pushing the
    plate to the centre of the goal's table region: ``tabletop_expert.push_waypoint``'s
    closed-loop push line with the closed fingers as the pusher."""
    del width
    plate = task.entity_pos(q)[task.target, :2]
    target = jnp.asarray(task.zone_centre(), q.dtype)
    way = tabletop_expert.push_waypoint(tcp, plate, target, cfg.push)
    return way, jnp.asarray(-1.0, q.dtype), yaw


# The hand's collision box about the TCP (``robot._hand``): half extents across and along
# the fingers' axis, and its bottom and top above the TCP, metres.
HAND_BOX = (0.025, 0.1, robot.TCP_OFFSET - 0.058, robot.TCP_OFFSET - 0.002)


def around_handle_waypoint(
    task: LiberoTask,
    tcp: jax.Array,
    yaw: jax.Array,
    width: jax.Array,
    q: jax.Array,
    cfg: ExpertConfig,
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """The pick-and-place law into the drawer the task opened, kept clear of its handle
    (which touches the gripper, and which the opened drawer holds right above
    LIBERO-Goal's bowl): where the hand's box would overlap the handle's footprint, the
    box stays above or below the handle's height and leaves that footprint sideways
    (along the handle) before it rises or descends.

    Phases, read off the state (``shadow``: the hand's box over the handle's footprint;
    ``low``: its top under the handle, ``high``: its bottom above it):

    1. Not holding, in the shadow, neither low nor high (the handle just let go): rise.
    2. Not holding, in the shadow, high: move out of it sideways at that height.
    3. Not holding, the object in the shadow, not low: descend beside the shadow to low.
    4. Not holding, low: the pick law, approaching the object at that low height.
    5. Holding, in the shadow, low: carry the object out of it sideways, 1.5 cm up.
    6. Otherwise: the pick law (lift, carry over the drawer, lower, let go).
    """
    handle = task.grip_point(q)
    part = task.grip_part()
    heading = q[task.q_index[task.container] + 2]
    c, s = jnp.cos(heading), jnp.sin(heading)
    place = pick_place_in_waypoint(task, tcp, yaw, width, q, cfg)
    # The hand's box's half extents along the handle (the fixture's x) and across it.
    phi = place[2] - heading
    ex = jnp.abs(jnp.cos(phi)) * HAND_BOX[0] + jnp.abs(jnp.sin(phi)) * HAND_BOX[1]
    ey = jnp.abs(jnp.sin(phi)) * HAND_BOX[0] + jnp.abs(jnp.cos(phi)) * HAND_BOX[1]
    reach_x, reach_y = ex + part.half[0] + 0.005, ey + part.half[1] + 0.005

    def local(p):
        d = p[:2] - handle[:2]
        return c * d[0] + s * d[1], -s * d[0] + c * d[1]

    def shadow(p):
        lx, ly = local(p)
        return (jnp.abs(lx) < reach_x) & (jnp.abs(ly) < reach_y)

    def beside(p, z):
        """``p`` moved along the handle to just outside the shadow, at height ``z``."""
        lx, ly = local(p)
        lx = jnp.where(lx < 0.0, -1.0, 1.0) * (reach_x + 0.01)
        return jnp.stack([handle[0] + c * lx - s * ly, handle[1] + s * lx + c * ly, z])

    bottom, top = handle[2] - part.half[2], handle[2] + part.half[2]
    low_z = bottom - HAND_BOX[3] - 0.01  # the box's top 1 cm under the handle
    low = tcp[2] < low_z + 0.005
    high = tcp[2] + HAND_BOX[2] > top + 0.005
    obj = task.object_pose(q)[:3]
    half = task.shapes[task.target].half
    grasp_offset = max(cfg.grasp_offset, half[2] - cfg.grip_depth)
    held = tabletop_expert.holding(
        tcp, obj, width, half[1], dataclasses.replace(cfg, grasp_offset=grasp_offset)
    )
    # Phase 4: the pick law with its approach point at the low height.
    near = pick_place_in_waypoint(
        task,
        tcp,
        yaw,
        width,
        q,
        dataclasses.replace(cfg, approach_height=low_z - obj[2] - grasp_offset),
    )
    open_ = jnp.asarray(1.0, q.dtype)
    rise = (jnp.concatenate([tcp[:2], (top - HAND_BOX[2] + 0.015)[None]]), open_, place[2])
    out = (beside(tcp, tcp[2]), open_, place[2])
    down = (beside(obj, low_z), open_, place[2])
    carry_out = (beside(tcp, obj[2] - half[2] + 0.015 + half[2] + grasp_offset), -open_, yaw)
    in_shadow = shadow(tcp)
    phases = (
        (~held & in_shadow & ~low & ~high, rise),
        (~held & in_shadow & high, out),
        (~held & ~in_shadow & shadow(obj) & ~low, down),
        (~held & low, near),
        (held & in_shadow & low, carry_out),
    )
    way = place
    for cond, value in reversed(phases):
        way = tuple(jnp.where(cond, a, b) for a, b in zip(value, way, strict=True))
    return way


def goal_waypoint(
    task: LiberoTask,
    tcp: jax.Array,
    yaw: jax.Array,
    width: jax.Array,
    q: jax.Array,
    cfg: ExpertConfig,
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """The expert's law of the task's kind (``LiberoTask.task_kind``): pick-and-place in
    or onto something, open a drawer, turn the knob on, push the plate; open the drawer
    and then place into it (the placing law once the drawer is open)."""
    kind = task.task_kind
    if kind in ("pick-place-in", "pick-place-on"):
        return pick_place_in_waypoint(task, tcp, yaw, width, q, cfg)
    if kind == "open":
        return open_waypoint(task, tcp, yaw, width, q, cfg)
    if kind == "turn-on":
        return turn_on_waypoint(task, tcp, yaw, width, q, cfg)
    if kind == "push":
        return push_waypoint(task, tcp, yaw, width, q, cfg)
    if kind == "open+pick-place-in":
        opened = task.joint_q(q, task.container, task.goal_joint) < cfg.opened
        place = around_handle_waypoint(task, tcp, yaw, width, q, cfg)
        pull = open_waypoint(task, tcp, yaw, width, q, cfg)
        return tuple(jnp.where(opened, a, b) for a, b in zip(place, pull, strict=True))
    raise ValueError(f"{task.name}: no expert for {kind!r}")


def make_expert(
    env, config: ExpertConfig | None = None, task: LiberoTask | None = None
) -> Callable[[State, jax.Array], jax.Array]:
    """The expert ``(state, key) -> action [7]`` of a LIBERO env (key unused): the goal's
    object into the basket, the named bowl onto the plate, or LIBERO-Goal's law of the
    task's kind (``goal_waypoint``). ``task`` (default ``env.task``): a task of the env's
    scene (``scene_key``) whose law drives the arm."""
    cfg = config or ExpertConfig()
    task = env.task if task is None else task
    return tabletop_expert.make_turning_expert(
        env,
        lambda tcp, yaw, width, q: goal_waypoint(task, tcp, yaw, width, q, cfg),
        cfg.gain,
    )
