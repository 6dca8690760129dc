"""LIBERO's initial-state sampler, jit-able: placements from a parsed task's ``:init``.

LIBERO (``BDDLBaseDomain._add_placement_initializer`` and ``_reset_internal``,
``libero/libero/envs/bddl_base_domain.py``; the samplers in
``envs/regions/base_region_sampler.py`` and ``workspace_region_sampler.py``) turns
each init atom into a sampler and runs them in three passes:

1. ``On(x, <workspace region>)``, in file order: a fixture is drawn uniformly in
   the region's rectangle (no margin) at a yaw uniform in the region's
   ``yaw_rotation`` and is not checked for overlaps (``MultiRegionRandomSampler``,
   ``ensure_valid_placement=False``), at height ``z_offset - bottom`` with the
   problem's ``z_offset`` (0.01 - 0.05 for the table); a movable object is drawn in
   the rectangle shrunk by its horizontal radius on each side
   (``TableRegionSampler``, ``ensure_object_boundary_in_range=True``: where the
   rectangle is narrower than the object, ``uniform(lo + r, hi - r)`` is drawn between
   the two crossed bounds, i.e. within ``r - w/2`` of the centre, wider than the
   region), at height ``0.01 - bottom``, with LIBERO's fixed orientation of its
   category, and redrawn while it overlaps anything placed before it (up to 5000
   tries, then an error).
2. ``On(x, <site of a fixture>)`` then ``In(x, <site of a fixture>)``: relative to the
   fixture's pose, the site's offset turned by the fixture's yaw; ``On`` draws in
   +- half of the site's half extents (LIBERO's ``site_xy_size / 2``), shrunk by the
   radius, at ``fixture z + fixture top + site z - bottom``
   (``SiteRegionRandomSampler``); ``In`` puts the object at the site itself, at
   ``fixture z + site z - bottom`` (``InSiteRegionRandomSampler``, ranges (0, 0));
   both redraw on overlap.
3. ``On(x, <object>)``: exactly above that object, at ``its z + its top - bottom +
   0.01`` (``ObjectBasedSampler``), no overlap check.

Before these, ``Open``/``Close``/``Turnon``/``Turnoff`` atoms set the joint they name
uniformly in LIBERO's ``default_*_ranges`` (``OpenCloseSampler``,
``TurnOnOffSampler``); other joints stay at 0, their XML default.

Overlap, LIBERO's test: a candidate at ``(x, y, z)`` with radius ``r`` and bottom
``b`` collides with a placed body at ``(x', y', z')`` of radius ``r'`` and top ``t'``
when ``|(x - x', y - y')| <= r + r'`` and ``z - z' <= t' - b``.

Ours, to be jit-able: every rejection loop draws ``tries`` candidates at once and
takes the first that overlaps nothing placed (``Placement.ok`` is false for a
scene where some object found none; LIBERO would raise). The extents (``radius``,
``bottom``, ``top``) are robosuite's readings of LIBERO's asset sites
(``libero_predicates.EXTENTS``), so the numbers are LIBERO's; the builder of our
primitive scene maps these placements onto its own bodies.

Frame and units as ``libero_predicates``: the workspace frame (LIBERO's world less
its ``workspace_offset``), metres, quaternions (w, x, y, z).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from envs.tabletop import bddl
from envs.tabletop import libero_predicates as lp

DEFAULT_TRIES = 64  # candidates per object (LIBERO: up to 5000 sequential retries)
OBJECT_Z_OFFSET = 0.01  # TableRegionSampler / ObjectBasedSampler z_offset
FIXTURE_Z_OFFSET = {"table": 0.01 - 0.05, "floor": -0.025}  # the problems' self.z_offset

_S = float(np.sqrt(0.5))
# The orientation LIBERO gives a movable object of each category. Its samplers build a
# quaternion (x, y, z, w) from the category's ``rotation`` / ``rotation_axis``
# (objects/*.py) and write it into qpos, which MuJoCo reads as (w, x, y, z); these are
# the results (LIBERO's init_files hold them, e.g. milk (0.5, 0.5, 0.5, 0.5)). Where the
# quaternion is a turn about z it is a yaw (90 deg: the scanned objects, bbq sauce,
# cookies; 180 deg: butter, chocolate pudding, cream cheese, wine bottle); the others
# turn the mesh's own axes (its frame is the mesh's, which we do not have).
LIBERO_QUAT: dict[str, tuple[float, float, float, float]] = {
    **dict.fromkeys(
        (
            "akita_black_bowl",
            "plate",
            "basket",
            "glazed_rim_porcelain_ramekin",
            "bbq_sauce",
            "cookies",
        ),
        (_S, 0.0, 0.0, _S),
    ),
    **dict.fromkeys(
        ("butter", "chocolate_pudding", "cream_cheese", "wine_bottle"), (0.0, 0.0, 0.0, 1.0)
    ),
    **dict.fromkeys(("alphabet_soup", "tomato_sauce"), (0.0, 0.0, _S, _S)),
    **dict.fromkeys(("ketchup", "milk", "orange_juice", "salad_dressing"), (0.5, 0.5, 0.5, 0.5)),
}


@struct.dataclass
class Placement:
    """One sampled initial scene.

    Attributes:
      pos: [N, 3] root-body positions, ``libero_predicates.task_entities`` order.
      quat: [N, 4] orientations (w, x, y, z).
      yaw: [N] the fixtures' sampled yaw (0 for movable objects, whose orientation is
        ``quat``, fixed per category).
      joints: [J] joint positions, ``libero_predicates.task_joints`` order.
      ok: [] bool, every rejection found a free place in its ``tries``.
    """

    pos: jax.Array
    quat: jax.Array
    yaw: jax.Array
    joints: jax.Array
    ok: jax.Array


@dataclasses.dataclass(frozen=True)
class Step:
    """One entity's sampler, read from one init atom (static, Python).

    Attributes:
      entity: index into the entities.
      kind: "fixture" (on a workspace region), "table" (a movable object on one),
        "on_site", "in_site" (a fixture's site), "on_object".
      ranges: [R, 4] rectangles (kind "fixture", "table").
      yaw: (low, high) (kind "fixture").
      parent: index of the fixture or object it is placed on, or -1.
      site: the site (kinds "on_site", "in_site").
      joint: index of the joint that moves the site, or -1.
      check: whether it is redrawn on overlap.
    """

    entity: int
    kind: str
    ranges: tuple[tuple[float, float, float, float], ...] = ()
    yaw: tuple[float, float] = (0.0, 0.0)
    parent: int = -1
    site: lp.Site | None = None
    joint: int = -1
    check: bool = True


@dataclasses.dataclass(frozen=True)
class Plan:
    """A task's samplers in LIBERO's order, and the joint initialisers."""

    problem: bddl.Problem
    entities: tuple[str, ...]
    joints: tuple[str, ...]
    steps: tuple[Step, ...]
    joint_ranges: tuple[tuple[int, float, float], ...]  # (joint index, low, high)
    radius: np.ndarray  # [N]
    bottom: np.ndarray  # [N]
    top: np.ndarray  # [N]


def make_plan(problem: bddl.Problem) -> Plan:
    """LIBERO's placement samplers of ``problem``, in its order."""
    entities, joints = lp.task_entities(problem), lp.task_joints(problem)
    idx = {n: i for i, n in enumerate(entities)}
    jdx = {n: i for i, n in enumerate(joints)}
    regions = {r.name: r for r in problem.regions}
    ext = [lp.EXTENTS[problem.category(n)] for n in entities]
    first, on_sites, in_sites, on_objects, joint_ranges = [], [], [], [], []
    for atom in problem.init:
        pred, args = atom.predicate, atom.args
        if pred in ("On", "In") and args[1] in regions:
            region = regions[args[1]]
            if region.target == problem.workspace:
                if pred != "On":
                    raise ValueError(f"{atom}: In on the workspace")
                if problem.is_fixture(args[0]):
                    first.append(
                        Step(
                            idx[args[0]], "fixture", region.ranges, region.yaw_rotation, check=False
                        )
                    )
                else:
                    first.append(Step(idx[args[0]], "table", region.ranges))
                continue
            site = lp.SITES[(problem.category(region.target), region.local_name)]
            joint = jdx[f"{region.target}/{site.joint}"] if site.joint else -1
            step = Step(
                idx[args[0]],
                "on_site" if pred == "On" else "in_site",
                parent=idx[region.target],
                site=site,
                joint=joint,
            )
            (on_sites if pred == "On" else in_sites).append(step)
        elif pred == "On":
            on_objects.append(Step(idx[args[0]], "on_object", parent=idx[args[1]], check=False))
        elif pred in ("Open", "Close", "Turnon", "Turnoff"):
            name = args[0]
            if name in regions:
                region = regions[name]
                site = lp.SITES[(problem.category(region.target), region.local_name)]
                owner, sel = region.target, [f"{region.target}/{site.joint}"]
            else:
                owner = name
                sel = [f"{name}/{j}" for j in lp.ARTICULATIONS[problem.category(name)].joints]
            art = lp.ARTICULATIONS[problem.category(owner)]
            lo, hi = {
                "Open": art.open_ranges,
                "Close": art.close_ranges,
                "Turnon": art.turnon_ranges,
                "Turnoff": art.turnoff_ranges,
            }[pred]
            joint_ranges.extend((jdx[j], lo, hi) for j in sel)
        else:
            raise ValueError(f"init atom {atom}")
    steps = tuple(first + on_sites + in_sites + on_objects)
    placed = sorted(s.entity for s in steps)
    if placed != list(range(len(entities))):
        raise ValueError(f"{problem.task}: not every entity is placed once")
    return Plan(
        problem,
        entities,
        joints,
        steps,
        tuple(joint_ranges),
        np.array([e.horizontal_radius for e in ext], np.float32),
        np.array([e.bottom for e in ext], np.float32),
        np.array([e.top for e in ext], np.float32),
    )


def _yaw_quat(yaw: jax.Array) -> jax.Array:
    return jnp.stack([jnp.cos(yaw / 2), 0.0 * yaw, 0.0 * yaw, jnp.sin(yaw / 2)], axis=-1)


def overlaps(
    cand: jax.Array,
    r: jax.Array,
    bottom: jax.Array,
    pos: jax.Array,
    radius: jax.Array,
    top: jax.Array,
) -> jax.Array:
    """LIBERO's overlap test of candidates [K, 3] (radius ``r``, bottom ``bottom``) against
    placed bodies ``pos`` [M, 3] of ``radius``, ``top`` [M]: bool [K], true where some body
    is within ``r + radius`` horizontally and the candidate's ``z - z' <= top' - bottom``."""
    xy = jnp.linalg.norm(cand[:, None, :2] - pos[None, :, :2], axis=-1)
    hit = (xy <= r + radius[None, :]) & (cand[:, None, 2] - pos[None, :, 2] <= top - bottom)
    return jnp.any(hit, axis=1)


def _in_rect(u: jax.Array, ranges: np.ndarray, margin: float) -> jax.Array:
    """[k, 2] points from uniforms ``u`` [k, 3]: a rectangle of ``ranges`` [R, 4] picked by
    ``u[:, 2]``, then a point in it with ``margin`` off each side,
    ``lo + m + (hi - m - (lo + m)) u`` as numpy's ``uniform(lo + m, hi - m)`` draws it
    (between the crossed bounds when the rectangle is narrower than ``2 m``)."""
    which = jnp.minimum((u[:, 2] * ranges.shape[0]).astype(jnp.int32), ranges.shape[0] - 1)
    rect = jnp.asarray(ranges, jnp.float32)[which]
    lo = rect[:, :2] + margin
    hi = rect[:, 2:] - margin
    return lo + (hi - lo) * u[:, :2]


def sample(plan: Plan, key: jax.Array, tries: int = DEFAULT_TRIES) -> Placement:
    """One initial scene of ``plan``'s task, jit-able (``plan`` static): LIBERO's passes
    in its order, each rejection drawing ``tries`` candidates at once. All uniforms are
    drawn in two calls up front (one per step and candidate), which keeps the compiled
    program small."""
    n, workspace = len(plan.entities), plan.problem.category(plan.problem.workspace)
    kj, ku = jax.random.split(key)
    uj = jax.random.uniform(kj, (max(len(plan.joint_ranges), 1),))
    u = jax.random.uniform(ku, (len(plan.steps), tries, 4))
    joints = jnp.zeros((len(plan.joints),))
    for m, (j, lo, hi) in enumerate(plan.joint_ranges):
        joints = joints.at[j].set(lo + (hi - lo) * uj[m])
    radius, bottom, top = (jnp.asarray(a) for a in (plan.radius, plan.bottom, plan.top))
    pos = jnp.zeros((n, 3))
    quat = jnp.tile(jnp.array([1.0, 0.0, 0.0, 0.0]), (n, 1))
    yaw = jnp.zeros((n,))
    placed: list[int] = []  # static: the order of the steps is the plan's
    ok = jnp.array(True)
    for s, step in enumerate(plan.steps):
        i, cat = step.entity, plan.problem.category(plan.entities[step.entity])
        k = tries if step.check and placed else 1
        us = u[s, :k]
        if step.kind == "fixture":
            xy = _in_rect(us[:, :3], np.asarray(step.ranges), 0.0)
            cand = jnp.concatenate(
                [xy, jnp.full((k, 1), FIXTURE_Z_OFFSET[workspace] - bottom[i])], 1
            )
            y = step.yaw[0] + (step.yaw[1] - step.yaw[0]) * us[0, 3]
            yaw, quat = yaw.at[i].set(y), quat.at[i].set(_yaw_quat(y))
        else:
            quat = quat.at[i].set(jnp.asarray(LIBERO_QUAT[cat]))
            if step.kind == "table":
                xy = _in_rect(us[:, :3], np.asarray(step.ranges), float(plan.radius[i]))
                cand = jnp.concatenate([xy, jnp.full((k, 1), OBJECT_Z_OFFSET - bottom[i])], 1)
            elif step.kind in ("on_site", "in_site"):
                p, pq = pos[step.parent], quat[step.parent]
                q = joints[step.joint] if step.joint >= 0 else 0.0
                local = jnp.asarray(step.site.pos) + jnp.asarray(step.site.axis, jnp.float32) * q
                centre = p + lp.quat_to_mat(pq) @ local
                if step.kind == "on_site":
                    half = np.asarray(step.site.size[:2]) / 2 - plan.radius[i]
                    d = -half + 2 * half * us[:, :2]
                    z = centre[2] + top[step.parent] - bottom[i]
                else:
                    d, z = jnp.zeros((k, 2)), centre[2] - bottom[i]
                cand = jnp.concatenate([centre[:2] + d, jnp.full((k, 1), z)], axis=1)
            else:  # on_object
                p = pos[step.parent]
                z = p[2] + top[step.parent] - bottom[i] + OBJECT_Z_OFFSET
                cand = jnp.concatenate([p[:2], z[None]])[None, :]
        if step.check and placed:
            before = np.asarray(placed)
            bad = overlaps(cand, radius[i], bottom[i], pos[before], radius[before], top[before])
            first = jnp.argmax(~bad)
            ok = ok & ~bad[first]
            cand = cand[first][None, :]
        pos = pos.at[i].set(cand[0])
        placed.append(i)
    return Placement(pos=pos, quat=quat, yaw=yaw, joints=joints, ok=ok)


def sampler(problem: bddl.Problem, tries: int = DEFAULT_TRIES):
    """``key -> Placement`` for ``problem``, jitted."""
    plan = make_plan(problem)
    return jax.jit(lambda key: sample(plan, key, tries))
