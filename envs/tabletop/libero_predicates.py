"""LIBERO's goal predicates as pure JAX functions of object poses and joint positions.

LIBERO judges success by evaluating the goal's atoms on the simulator
(``Libero_Tabletop_Manipulation._check_success``: the conjunction of the atoms;
the predicates in ``libero/libero/envs/predicates/base_predicates.py``, the
geometry in ``object_states/base_object_states.py``, ``objects/site_object.py``,
``objects/target_zones.py``, the joint thresholds in
``objects/articulated_objects.py``). This module writes each of them as a
function of a ``SceneState`` (body positions and orientations, articulated joint
positions, a contact matrix), and ``compile_atoms`` / ``compile_goal`` compose a
parsed goal (``envs.tabletop.bddl``) into one jit-able ``state -> bool[batch]``.

The predicates, as LIBERO has them (``a`` the object, ``b`` what it goes on / in):

* ``On(a, b)`` with ``b`` an object (``ObjectState.check_ontop``): ``b``'s body is not
  above ``a``'s (``z_b <= z_a``), their horizontal distance is under
  ``ON_XY_TOLERANCE`` = 0.03 m, and the two touch.
* ``On(a, region)`` (``SiteObjectState.check_ontop`` -> ``SiteObject.under``): with
  ``d = R @ (p_a - p_site)`` (``R`` the site's rotation matrix; LIBERO multiplies by
  ``R``, not its transpose, and so do we), ``size_z - 0.005 < d_z < size_z + 0.10`` and
  ``|d_x| < size_x``, ``|d_y| < size_y``; on a fixture's or object's site ``a`` must
  also touch that parent; a region of the table is a ``TargetZone`` (no parent).
* ``In(a, region)`` (``In`` -> ``SiteObjectState.check_contain`` -> ``SiteObject.in_box``;
  a site's ``check_contact`` is always true): ``p_a`` strictly inside the world
  axis-aligned box ``p_site +- |R @ size|``, its floor lowered by 0.01 m.
* ``Open`` / ``Close`` of a drawer region (the site's own slide joint) or of a whole
  fixture (any joint open / all joints closed), ``Turnon`` / ``Turnoff`` of the stove
  (any joint on / all off): thresholds of the joint position in ``ARTICULATIONS``.

Contact. LIBERO asks MuJoCo's contact list whether two objects' geoms touch. A
``SceneState`` carries that as a boolean matrix; the scene builder fills it from
MJX's contacts, or, contact-free, from ``resting_contact``: two bodies touch when
one's bottom is within ``tol`` of the other's top and their footprints overlap
(a geometric stand-in of ours, not LIBERO's: it needs the heights of our own
primitives, so its numbers are the builder's, not LIBERO's).

Frame: the workspace frame, LIBERO's world less its ``workspace_offset``
((0, 0, 0.90) for the table, the table top's centre; (0, 0, -0.035) for the floor
of LIBERO-Object), metres, MuJoCo quaternions (w, x, y, z).

The geometry LIBERO's predicates read (sites, joints, object extents) is in its
asset XMLs, which the hf-libero wheel does not ship; ``SITES``, ``ARTICULATIONS`` and
``EXTENTS`` copy their numbers from LIBERO's repository
(github.com/Lifelong-Robot-Learning/LIBERO, commit 8f1084e,
``libero/libero/assets/...``), each entry naming its file.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from envs.tabletop import bddl

ON_XY_TOLERANCE = 0.03  # ObjectState.check_ontop: horizontal distance of the two bodies, m
UNDER_BELOW = 0.005  # SiteObject.under: d_z > size_z - 0.005
UNDER_ABOVE = 0.10  # SiteObject.under: d_z < size_z + other_height, other_height=0.10
IN_BOX_FLOOR = 0.01  # SiteObject.in_box / TargetZone.in_box: lb[2] -= 0.01
ZONE_HALF_HEIGHT = 0.007  # TargetZone(zone_height=0.007)
# TargetZone's z_offset 0.02 in the workspace body's frame, in the workspace frame: the
# table body's origin is half the table's 0.05 m thickness below its top (TableArena);
# the floor body is at world 0, the floor workspace offset is -0.035.
ZONE_Z = {"table": 0.02 - 0.025, "floor": 0.02 + 0.035}
WORKSPACE_OFFSET = {"table": (0.0, 0.0, 0.90), "floor": (0.0, 0.0, -0.035)}


@dataclasses.dataclass(frozen=True)
class Site:
    """A named box site of a LIBERO object, in the object's root frame.

    Attributes:
      pos: centre with the part's joint at 0, metres (body offsets added).
      quat: orientation (w, x, y, z).
      size: half extents, metres.
      joint: the slide joint that carries it (a drawer), or None.
      axis: that joint's axis in the root frame.
      source: LIBERO's asset file.
    """

    pos: tuple[float, float, float]
    quat: tuple[float, float, float, float]
    size: tuple[float, float, float]
    joint: str | None = None
    axis: tuple[float, float, float] = (0.0, 0.0, 0.0)
    source: str = ""


_CAB = "assets/articulated_objects/wooden_cabinet.xml"
_DRAWER_QUAT = (0.70711, 0.0, 0.70711, 0.0)
_DRAWER_SIZE = (0.02993, 0.07561, 0.10224)
SITES: dict[tuple[str, str], Site] = {
    ("wooden_cabinet", "top_side"): Site(
        (0.00354, 0.01567, 0.22152), (1.0, 0.0, 0.0, 0.0), (0.12534, 0.09438, 0.00147), source=_CAB
    ),
    ("wooden_cabinet", "top_region"): Site(
        (0.00328, 0.01128, 0.18563), _DRAWER_QUAT, _DRAWER_SIZE, "top_level", (0, 1, 0), _CAB
    ),
    ("wooden_cabinet", "middle_region"): Site(
        (0.00328, 0.01128, 0.11690), _DRAWER_QUAT, _DRAWER_SIZE, "middle_level", (0, 1, 0), _CAB
    ),
    ("wooden_cabinet", "bottom_region"): Site(
        (0.00328, 0.01128, 0.04701), _DRAWER_QUAT, _DRAWER_SIZE, "bottom_level", (0, 1, 0), _CAB
    ),
    # The burner body sits at (0.15, 0, 0) of the stove; the site at its origin.
    ("flat_stove", "cook_region"): Site(
        (0.15, 0.0, 0.0),
        (1.0, 0.0, 0.0, 0.0),
        (0.075, 0.075, 0.0025),
        source="assets/articulated_objects/flat_stove.xml",
    ),
    ("wine_rack", "top_region"): Site(
        (0.0, -0.08003, 0.21745),
        (0.8549119, -0.5187733, 0.0, 0.0),
        (0.10087, 0.02200, 0.00251),
        source="assets/turbosquid_objects/wine_rack/wine_rack.xml",
    ),
    ("basket", "contain_region"): Site(
        (0.0, 0.0, 0.07185),
        (0.0, 0.0, 0.0, 1.0),
        (0.06108, 0.06108, 0.06949),
        source="assets/stable_scanned_objects/basket/basket.xml",
    ),
}


@dataclasses.dataclass(frozen=True)
class Articulation:
    """An articulated category's joints and LIBERO's thresholds on their positions
    (``objects/articulated_objects.py``; ranges are LIBERO's ``default_*_ranges``, also
    what its initial-state sampler draws from for an ``Open``/``Close``/``Turnon``/
    ``Turnoff`` init atom).

    Attributes:
      joints: joint names in the asset, in qpos order.
      limits: the joints' range in the asset XML.
      open_ranges, close_ranges: drawers: ``is_open`` is ``q < max(open_ranges)``,
        ``is_close`` is ``q > min(close_ranges)`` (the cabinet's drawers open towards -y).
      turnon_ranges, turnoff_ranges: knobs: ``turn_on`` is ``q >= min(turnon_ranges)``,
        ``turn_off`` is ``q < max(turnoff_ranges)``.
    """

    joints: tuple[str, ...]
    limits: tuple[float, float]
    open_ranges: tuple[float, float] | None = None
    close_ranges: tuple[float, float] | None = None
    turnon_ranges: tuple[float, float] | None = None
    turnoff_ranges: tuple[float, float] | None = None


ARTICULATIONS: dict[str, Articulation] = {
    # WoodenCabinet: default_open_ranges [-0.16, -0.14], default_close_ranges [0.0, 0.005];
    # joints top_level, middle_level, bottom_level: slides along y, range -0.16 0.01.
    "wooden_cabinet": Articulation(
        ("top_level", "middle_level", "bottom_level"),
        (-0.16, 0.01),
        open_ranges=(-0.16, -0.14),
        close_ranges=(0.0, 0.005),
    ),
    # FlatStove: default_turnon_ranges [0.5, 2.1], default_turnoff_ranges [-0.005, 0.0];
    # joint button: hinge about z, range -0.005 2.1.
    "flat_stove": Articulation(
        ("button",), (-0.005, 2.1), turnon_ranges=(0.5, 2.1), turnoff_ranges=(-0.005, 0.0)
    ),
}


def is_open(category: str, q: jax.Array) -> jax.Array:
    """LIBERO's ``is_open`` of one joint position (WoodenCabinet: ``q < -0.14``)."""
    return q < max(ARTICULATIONS[category].open_ranges)


def is_close(category: str, q: jax.Array) -> jax.Array:
    """LIBERO's ``is_close`` of one joint position (WoodenCabinet: ``q > 0.0``)."""
    return q > min(ARTICULATIONS[category].close_ranges)


def turned_on(category: str, q: jax.Array) -> jax.Array:
    """LIBERO's ``turn_on`` of one joint position (FlatStove: ``q >= 0.5``)."""
    return q >= min(ARTICULATIONS[category].turnon_ranges)


def turned_off(category: str, q: jax.Array) -> jax.Array:
    """LIBERO's ``turn_off`` of one joint position (FlatStove: ``q < 0.0``)."""
    return q < max(ARTICULATIONS[category].turnoff_ranges)


@dataclasses.dataclass(frozen=True)
class Extent:
    """robosuite's placement extents of a LIBERO object, from its asset's sites:
    ``horizontal_radius`` is the x of ``horizontal_radius_site`` (robosuite reads only x),
    ``bottom`` and ``top`` the z of ``bottom_site`` and ``top_site`` (its
    ``bottom_offset`` and ``top_offset``), metres, root frame."""

    horizontal_radius: float
    bottom: float
    top: float


_SCANNED = Extent(0.025, -0.06, 0.04)  # the stable_scanned_objects' and most others' sites
EXTENTS: dict[str, Extent] = {
    "akita_black_bowl": _SCANNED,
    "plate": _SCANNED,
    "basket": _SCANNED,
    "glazed_rim_porcelain_ramekin": _SCANNED,
    "wine_bottle": _SCANNED,
    "wine_rack": _SCANNED,
    "alphabet_soup": Extent(0.025, -0.04, 0.04),
    "bbq_sauce": Extent(0.015, -0.06, 0.06),
    "butter": Extent(0.02, -0.02, 0.02),
    "chocolate_pudding": _SCANNED,
    "cookies": _SCANNED,
    "cream_cheese": Extent(0.03, -0.025, 0.025),
    "ketchup": _SCANNED,
    "milk": Extent(0.03, -0.06, 0.04),
    "orange_juice": _SCANNED,
    "salad_dressing": _SCANNED,
    "tomato_sauce": _SCANNED,
    "wooden_cabinet": Extent(0.045, -0.045, 0.045),
    "flat_stove": Extent(0.045, -0.045, 0.045),
}


@struct.dataclass
class SceneState:
    """What LIBERO's predicates read, for one scene (add leading batch axes freely:
    compiled checks map over them).

    Attributes:
      pos: [N, 3] root-body positions of the task's entities (``Compiled.entities``
        order), workspace frame, metres.
      quat: [N, 4] their orientations (w, x, y, z).
      joints: [J] articulated joint positions (``Compiled.joints`` order).
      contact: [N, N] bool, symmetric: entity i touches entity j.
    """

    pos: jax.Array
    quat: jax.Array
    joints: jax.Array
    contact: jax.Array


def quat_to_mat(q: jax.Array) -> jax.Array:
    """Rotation matrix [3, 3] of a unit quaternion (w, x, y, z) [4]."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    return jnp.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def site_frame(
    body_pos: jax.Array, body_quat: jax.Array, site: Site, joint_q: jax.Array | float = 0.0
) -> tuple[jax.Array, jax.Array]:
    """World (workspace-frame) position [3] and rotation matrix [3, 3] of ``site`` on a
    body at ``body_pos``, ``body_quat``, its slide joint (if any) at ``joint_q``."""
    rot = quat_to_mat(body_quat)
    local = jnp.asarray(site.pos) + jnp.asarray(site.axis, jnp.float32) * joint_q
    return body_pos + rot @ local, rot @ quat_to_mat(jnp.asarray(site.quat, jnp.float32))


def on_object(support_pos: jax.Array, obj_pos: jax.Array, touching: jax.Array) -> jax.Array:
    """``On(obj, support)`` for an object support (``ObjectState.check_ontop``): the
    support's body not above the object's, less than 0.03 m apart horizontally, touching."""
    xy = jnp.linalg.norm(obj_pos[:2] - support_pos[:2])
    return (support_pos[2] <= obj_pos[2]) & (xy < ON_XY_TOLERANCE) & touching


def under(
    site_pos: jax.Array, site_mat: jax.Array, size: jax.Array, obj_pos: jax.Array
) -> jax.Array:
    """LIBERO's ``SiteObject.under``: the object's body within 0.10 m above the site's top
    face (and no more than 0.005 m below it), inside its footprint; ``d = R @ (p - c)``
    as LIBERO writes it."""
    d = site_mat @ (obj_pos - site_pos)
    size = jnp.asarray(size)
    return (
        (size[2] - UNDER_BELOW < d[2])
        & (d[2] < size[2] + UNDER_ABOVE)
        & jnp.all(jnp.abs(d[:2]) < size[:2])
    )


def in_box(
    site_pos: jax.Array, site_mat: jax.Array, size: jax.Array, obj_pos: jax.Array
) -> jax.Array:
    """LIBERO's ``SiteObject.in_box``: the object's body strictly inside the world
    axis-aligned box ``c +- |R @ size|``, whose floor is lowered by 0.01 m."""
    half = jnp.abs(site_mat @ jnp.asarray(size))
    lb = (site_pos - half).at[2].add(-IN_BOX_FLOOR)
    ub = site_pos + half
    return jnp.all(obj_pos > lb) & jnp.all(obj_pos < ub)


def resting_contact(
    pos: jax.Array,
    bottom: jax.Array,
    top: jax.Array,
    radius: jax.Array,
    tol: float = 0.01,
) -> jax.Array:
    """Contact-free stand-in for MuJoCo's contact list, [N, N] bool, symmetric, false on
    the diagonal: i and j touch when one's bottom (``z + bottom``) is within ``tol`` of
    the other's top (``z + top``) and their footprints (discs of ``radius``) overlap.
    ``pos`` [N, 3]; ``bottom``, ``top``, ``radius`` [N], the builder's own geometry."""
    z = pos[:, 2]
    gap = (z + bottom)[:, None] - (z + top)[None, :]  # i's bottom above j's top
    stacked = jnp.abs(gap) <= tol
    xy = jnp.linalg.norm(pos[:, None, :2] - pos[None, :, :2], axis=-1)
    overlap = xy <= radius[:, None] + radius[None, :]
    touch = (stacked | stacked.T) & overlap
    return touch & ~jnp.eye(pos.shape[0], dtype=bool)


@dataclasses.dataclass(frozen=True)
class Compiled:
    """A conjunction of atoms compiled for one task.

    Attributes:
      problem: the task.
      entities: the task's objects and fixtures but the workspace, ``SceneState.pos`` order
        (objects first, in file order, then fixtures, as LIBERO's model lists them).
      joints: ``<instance>/<joint>`` of every articulated instance, ``SceneState.joints``
        order.
      atoms: the atoms, in order.
      fn: one scene -> bool[].
    """

    problem: bddl.Problem
    entities: tuple[str, ...]
    joints: tuple[str, ...]
    atoms: tuple[bddl.Atom, ...]
    fn: Callable[[SceneState], jax.Array]

    def __call__(self, state: SceneState) -> jax.Array:
        """bool of the conjunction, mapped over the state's leading batch axes."""
        f = self.fn
        for _ in range(state.pos.ndim - 2):
            f = jax.vmap(f)
        return f(state)

    def each(self, state: SceneState) -> jax.Array:
        """bool[..., len(atoms)]: every atom's value, mapped over the batch axes."""
        return jnp.stack([compile_atoms(self.problem, (a,))(state) for a in self.atoms], axis=-1)

    def empty_state(self) -> SceneState:
        """A scene of zeros (identity orientations, no contact) of this task's shapes."""
        n = len(self.entities)
        return SceneState(
            pos=jnp.zeros((n, 3)),
            quat=jnp.tile(jnp.array([1.0, 0.0, 0.0, 0.0]), (n, 1)),
            joints=jnp.zeros((len(self.joints),)),
            contact=jnp.zeros((n, n), bool),
        )


def task_entities(problem: bddl.Problem) -> tuple[str, ...]:
    """Objects then fixtures, the workspace left out."""
    return tuple(o.name for o in problem.objects) + tuple(
        f.name for f in problem.fixtures if f.name != problem.workspace
    )


def task_joints(problem: bddl.Problem) -> tuple[str, ...]:
    """``<instance>/<joint>`` of the articulated entities, in ``task_entities`` order."""
    out = []
    for name in task_entities(problem):
        art = ARTICULATIONS.get(problem.category(name))
        if art is not None:
            out.extend(f"{name}/{j}" for j in art.joints)
    return tuple(out)


def _region_parts(problem: bddl.Problem, region: bddl.Region):
    """(parent entity or None, site or zone Site, joint name or None) of a region."""
    if region.target == problem.workspace:
        (x0, y0, x1, y1) = region.ranges[0]
        kind = problem.category(problem.workspace)
        zone = Site(
            ((x0 + x1) / 2, (y0 + y1) / 2, ZONE_Z[kind]),
            (1.0, 0.0, 0.0, 0.0),
            ((x1 - x0) / 2, (y1 - y0) / 2, ZONE_HALF_HEIGHT),
            source="envs/objects/target_zones.py, TargetZone",
        )
        return None, zone, None
    key = (problem.category(region.target), region.local_name)
    if key not in SITES:
        raise ValueError(f"no site geometry for {key}")
    site = SITES[key]
    joint = f"{region.target}/{site.joint}" if site.joint else None
    return region.target, site, joint


def _compile_atom(
    problem: bddl.Problem,
    entities: Sequence[str],
    joints: Sequence[str],
    atom: bddl.Atom,
) -> Callable[[SceneState], jax.Array]:
    idx = {n: i for i, n in enumerate(entities)}
    jdx = {n: i for i, n in enumerate(joints)}
    regions = {r.name: r for r in problem.regions}
    pred, args = atom.predicate, atom.args

    def site_of(s: SceneState, parent, site, joint):
        if parent is None:
            return jnp.asarray(site.pos), quat_to_mat(jnp.asarray(site.quat))
        q = s.joints[jdx[joint]] if joint else 0.0
        return site_frame(s.pos[idx[parent]], s.quat[idx[parent]], site, q)

    if pred in ("On", "In"):
        a = idx[args[0]]
        if args[1] in regions:
            parent, site, joint = _region_parts(problem, regions[args[1]])
            size = jnp.asarray(site.size)
            if pred == "In":

                def fn(s):
                    c, m = site_of(s, parent, site, joint)
                    return in_box(c, m, size, s.pos[a])

            else:

                def fn(s):
                    c, m = site_of(s, parent, site, joint)
                    ok = under(c, m, size, s.pos[a])
                    return ok if parent is None else ok & s.contact[idx[parent], a]

            return fn
        if pred == "On":
            b = idx[args[1]]
            return lambda s: on_object(s.pos[b], s.pos[a], s.contact[a, b])
        raise ValueError("In(object, object): in none of the three suites")

    # Unary: a drawer region (its own joint) or a whole articulated instance.
    (name,) = args
    if name in regions:
        parent, site, joint = _region_parts(problem, regions[name])
        if joint is None:
            raise ValueError(f"{atom}: region {name} has no joint")
        category, sel = problem.category(parent), [jdx[joint]]
    else:
        category = problem.category(name)
        if category not in ARTICULATIONS:
            raise ValueError(f"{atom}: {category} is not articulated")
        sel = [jdx[f"{name}/{j}"] for j in ARTICULATIONS[category].joints]
    sel = np.asarray(sel)
    # LIBERO: Open and Turnon hold if any joint does, Close and Turnoff if all do.
    test, reduce = {
        "Open": (is_open, jnp.any),
        "Close": (is_close, jnp.all),
        "Turnon": (turned_on, jnp.any),
        "Turnoff": (turned_off, jnp.all),
    }[pred]
    return lambda s: reduce(test(category, s.joints[sel]))


def compile_atoms(problem: bddl.Problem, atoms: Sequence[bddl.Atom]) -> Compiled:
    """The conjunction of ``atoms`` of ``problem`` as one jit-able check."""
    entities, joints = task_entities(problem), task_joints(problem)
    fns = [_compile_atom(problem, entities, joints, a) for a in atoms]

    def fn(s: SceneState) -> jax.Array:
        out = jnp.array(True)
        for f in fns:
            out = out & f(s)
        return out

    return Compiled(problem, entities, joints, tuple(atoms), fn)


def compile_goal(problem: bddl.Problem) -> Compiled:
    """``goal_check``: the task's goal, ``state -> bool[batch]``."""
    return compile_atoms(problem, problem.goal.atoms())


def task_kind(problem: bddl.Problem) -> str:
    """The kind of a task, read off its goal: ``open``/``close`` (a drawer),
    ``turn-on``/``turn-off`` (the knob), ``pick-place-on`` (onto an object or a
    fixture's site), ``pick-place-in`` (into a site; ``open+pick-place-in`` where that
    site is a drawer that no init atom opens), ``push`` (onto a table region, with an
    instruction that says push; ``place-on-region`` otherwise); goals of several atoms
    join their kinds with ``+``."""
    regions = {r.name: r for r in problem.regions}
    opened = {a.args[0] for a in problem.init if a.predicate == "Open"}
    kinds = []
    for atom in problem.goal.atoms():
        pred, args = atom.predicate, atom.args
        if pred in ("Open", "Close"):
            kinds.append(pred.lower())
        elif pred in ("Turnon", "Turnoff"):
            kinds.append({"Turnon": "turn-on", "Turnoff": "turn-off"}[pred])
        elif pred == "In":
            region = regions[args[1]]
            site = SITES.get((problem.category(region.target), region.local_name))
            drawer = site is not None and site.joint is not None
            kinds.append(
                "open+pick-place-in" if drawer and args[1] not in opened else "pick-place-in"
            )
        elif args[1] in regions and regions[args[1]].target == problem.workspace:
            push = problem.benchmark_language.startswith("push")
            kinds.append("push" if push else "place-on-region")
        else:
            kinds.append("pick-place-on")
    return "+".join(kinds)


def goal_fixtures(problem: bddl.Problem) -> tuple[str, ...]:
    """Instances the goal involves besides the object moved: the supports, containers and
    articulated fixtures its atoms name, directly or through a region's target."""
    regions = {r.name: r for r in problem.regions}
    out: list[str] = []
    for atom in problem.goal.atoms():
        args = atom.args if len(atom.args) == 1 else atom.args[1:]
        for a in args:
            name = regions[a].target if a in regions else a
            if name not in out:
                out.append(name)
    return tuple(out)


def tasks_markdown(expert: Mapping[tuple[str, int], str] | None = None) -> str:
    """The table of the 30 tasks of ``docs/libero.md``, from their BDDL files; with
    ``expert`` ((suite, index) -> text, e.g. ``libero_env.expert_table``) a last column of
    the experts' measured success ("not built" where it has no entry)."""
    head = "| suite | # | LIBERO's instruction (benchmark) | file's `:language` | kind | goal | goal involves | scene fixtures |"
    rule = "| --- | --- | --- | --- | --- | --- | --- | --- |"
    if expert is not None:
        head, rule = head + " expert success (episodes) |", rule + " --- |"
    lines = [head, rule]
    for suite in bddl.SUITES:
        for i, p in enumerate(bddl.load_suite(suite)):
            fixtures = [f"{f.name} ({f.category})" for f in p.fixtures]
            goal = " ".join(str(a) for a in p.goal.atoms())
            row = (
                f"| {suite} | {i} | {p.benchmark_language} | {p.language} | {task_kind(p)} | "
                f"`{goal}` | {', '.join(goal_fixtures(p))} | {', '.join(fixtures)} |"
            )
            if expert is not None:
                row += f" {expert.get((suite, i), 'not built')} |"
            lines.append(row)
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    print(tasks_markdown(), end="")
