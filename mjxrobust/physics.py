"""Physical variation factors as data: per-episode object size, friction and mass.

A ``PhysicsVariation`` holds, for one episode, the model fields these factors change
(geom sizes, positions, bounding radii and friction, body masses, inertias and centres
of mass) plus each geom's size scale and an offset to the reset ``qpos``. It starts
from the model's own values (``nominal``), is drawn per episode by pure factors
(``ObjectSize``, ``ObjectFriction``, ``ObjectMass``; each docstring states its
distribution) and is applied by ``apply``, which returns the MJX model with those
fields replaced. An env keeps the episode's variation in its state and steps (and
renders) under ``apply(sys, variation)``: inside a ``vmap`` over episodes the replaced
fields are batched and every other field stays shared, so one compiled program
serves every episode, whatever its draw (the domain-randomisation pattern of MuJoCo
Playground, with the draw made per episode instead of per env slot).

The factors follow The Colosseum's (Pumacay et al., 2024) ``object_size``,
``object_friction`` and ``object_mass`` (``colosseum/variations/object_size.py``,
``object_friction.py``, ``object_mass.py``): a uniform scale, friction coefficient or
mass per episode, one draw shared by the targets where its config says ``*_same``.
Which geoms and bodies a factor acts on is the caller's (a task's) business, never
this module's.

The constants MuJoCo derives from masses when it compiles a model follow the draw for a
free body without children (the objects these factors target): its subtree mass, and
its inverse weights (``body_invweight0``, ``dof_invweight0``, which set the constraint
solver's regularisation), scaled as the inverse of its mass (translation) and of its
mean inverse inertia (rotation); exact for a change of mass and, with the centre of
mass at the body's origin, of size. Other bodies keep their nominal inverse weights.
Mesh geoms cannot be scaled (MJX precomputes their convex hulls) and neither can a
body with child bodies (its joints and children would have to move with it):
``ObjectSize`` refuses both.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct
from mujoco import mjx

from mjxrobust.perturb import half_height  # closed-form extents of the primitive geoms

# Fields of the MJX model a PhysicsVariation replaces (all of them, whatever the factor).
MODEL_FIELDS = (
    "geom_size",
    "geom_pos",
    "geom_rbound",
    "geom_aabb",
    "geom_friction",
    "body_mass",
    "body_inertia",
    "body_ipos",
    "body_subtreemass",
    "body_invweight0",
    "dof_invweight0",
)


@struct.dataclass
class PhysicsVariation:
    """One episode's physical parameters (G geoms, B bodies, nq coordinates).

    Attributes:
      geom_size: [G, 3] float32 ``geom_size``.
      geom_pos: [G, 3] float32 geom positions in their body's frame.
      geom_rbound: [G] float32 bounding radii (MJX's broad phase).
      geom_aabb: [G, 6] float32 local bounding boxes (centre, half sizes).
      geom_friction: [G, 3] float32 sliding, torsional, rolling friction.
      body_mass: [B] float32 masses, kg.
      body_inertia: [B, 3] float32 principal inertias, kg m^2.
      body_ipos: [B, 3] float32 centres of mass in the body frame.
      body_subtreemass: [B] float32 mass of each body's subtree, kg.
      body_invweight0: [B, 2] float32 inverse weights (translation, rotation).
      dof_invweight0: [nv] float32 inverse weights of the degrees of freedom.
      geom_scale: [G] float32 size scale of each geom (1 nominal), for what a task
        derives from its objects' sizes (a success check's radius).
      qpos_offset: [nq] float32 added to the reset ``qpos``: lifts a scaled free body so
        that it rests where its nominal self rested.
    """

    geom_size: jax.Array
    geom_pos: jax.Array
    geom_rbound: jax.Array
    geom_aabb: jax.Array
    geom_friction: jax.Array
    body_mass: jax.Array
    body_inertia: jax.Array
    body_ipos: jax.Array
    body_subtreemass: jax.Array
    body_invweight0: jax.Array
    dof_invweight0: jax.Array
    geom_scale: jax.Array
    qpos_offset: jax.Array


def nominal(mj_model: mujoco.MjModel) -> PhysicsVariation:
    """The model's own values: ``apply(sys, nominal(m))`` is the model unchanged."""

    def f32(x):
        return jnp.asarray(np.asarray(x, np.float32))

    fields = {name: f32(getattr(mj_model, name)) for name in MODEL_FIELDS}
    return PhysicsVariation(
        **fields,
        geom_scale=jnp.ones((mj_model.ngeom,), jnp.float32),
        qpos_offset=jnp.zeros((mj_model.nq,), jnp.float32),
    )


def apply(sys: mjx.Model, variation: PhysicsVariation) -> mjx.Model:
    """The MJX model with the variation's fields (``MODEL_FIELDS``) replaced."""
    return sys.replace(**{name: getattr(variation, name) for name in MODEL_FIELDS})


def free_dof(mj_model: mujoco.MjModel, body: int) -> int:
    """The first dof of ``body``'s free joint when it is a free body without children
    (whose derived constants ``reweigh`` can follow), else -1."""
    children = np.flatnonzero(mj_model.body_parentid == body)
    joints = np.flatnonzero(mj_model.jnt_bodyid == body)
    if body == 0 or children.size or len(joints) != 1:
        return -1
    j = int(joints[0])
    return int(mj_model.jnt_dofadr[j]) if mj_model.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE else -1


def reweigh(
    base: PhysicsVariation, new: PhysicsVariation, bodies: Sequence[int], dofs: Sequence[int]
) -> PhysicsVariation:
    """``new`` with the subtree masses and inverse weights of the free ``bodies`` (first
    free dof in ``dofs``, -1 for a body that is not free) following their masses and
    inertias, from ``base``'s (module docstring)."""
    out = new
    for b, dof in zip(bodies, dofs, strict=True):
        if dof < 0:
            continue
        dm = new.body_mass[b] - base.body_mass[b]
        r_t = base.body_mass[b] / new.body_mass[b]
        r_r = jnp.mean(1.0 / new.body_inertia[b]) / jnp.mean(1.0 / base.body_inertia[b])
        ratio = jnp.stack([r_t, r_r])
        out = out.replace(
            body_subtreemass=out.body_subtreemass.at[b].add(dm).at[0].add(dm),
            body_invweight0=out.body_invweight0.at[b].multiply(ratio),
            dof_invweight0=out.dof_invweight0.at[dof : dof + 3]
            .multiply(r_t)
            .at[dof + 3 : dof + 6]
            .multiply(r_r),
        )
    return out


def _uniform(key: jax.Array, n: int, low: float, high: float) -> jax.Array:
    return jax.random.uniform(key, (n,), minval=low, maxval=high)


def _check_range(what: str, low: float, high: float, positive: bool = True) -> None:
    if not low <= high or (positive and low <= 0.0):
        raise ValueError(f"{what}: need 0 < low <= high, got ({low}, {high})")


def _draws(key: jax.Array, n: int, low: float, high: float, same: bool) -> jax.Array:
    """[n] values ~ U(low, high): one shared draw (``same``) or one per target."""
    return (
        jnp.broadcast_to(_uniform(key, 1, low, high), (n,)) if same else _uniform(key, n, low, high)
    )


@dataclasses.dataclass(frozen=True)
class ObjectFriction:
    """Sliding friction of geoms set to mu ~ U(low, high), one draw for all (``same``,
    The Colosseum's ``friction_same``) or one per target (its ``object_friction``).

    Each target is a tuple of geoms (one object's) that share their draw; torsional and
    rolling friction stay nominal. MuJoCo gives a contact the larger of its two geoms'
    frictions (unless their priorities differ), so against a partner of higher friction
    the partner's value holds.

    Attributes:
      targets: per target object, its geom ids.
      low: least friction coefficient.
      high: greatest friction coefficient.
      same: one draw shared by all targets.
    """

    targets: tuple[tuple[int, ...], ...]
    low: float
    high: float
    same: bool = True

    def __post_init__(self):
        _check_range("ObjectFriction", self.low, self.high)
        if not self.targets or not all(self.targets):
            raise ValueError(f"ObjectFriction needs non-empty targets, got {self.targets}")

    def sample(self, key: jax.Array, base: PhysicsVariation) -> PhysicsVariation:
        mu = _draws(key, len(self.targets), self.low, self.high, self.same)  # mu ~ U(low, high)
        ids = np.asarray([g for t in self.targets for g in t], np.int32)
        per_geom = jnp.concatenate([jnp.full((len(t),), mu[i]) for i, t in enumerate(self.targets)])
        return base.replace(geom_friction=base.geom_friction.at[ids, 0].set(per_geom))


@dataclasses.dataclass(frozen=True)
class ObjectMass:
    """Mass of bodies set to m ~ U(low, high) kg (The Colosseum's ``object_mass``, which
    sets a shape's mass), inertia scaled by m / m0 so the mass distribution keeps its
    shape (CoppeliaSim keeps a shape's inertia per unit mass).

    Attributes:
      body_ids: bodies whose mass is drawn.
      low: least mass, kg.
      high: greatest mass, kg.
      same: one draw shared by all bodies (The Colosseum's ``mass_same``).
      nominal_mass: [len(body_ids)] the bodies' model masses m0 (``make``).
      dofs: per body, its free joint's first dof or -1 (``free_dof``; ``make``).
    """

    body_ids: tuple[int, ...]
    low: float
    high: float
    nominal_mass: tuple[float, ...]
    same: bool = False
    dofs: tuple[int, ...] = ()

    def __post_init__(self):
        _check_range("ObjectMass", self.low, self.high)
        if not self.body_ids or len(self.nominal_mass) != len(self.body_ids):
            raise ValueError("ObjectMass needs body ids and one nominal mass per body")
        if min(self.nominal_mass) <= 0.0:
            raise ValueError(f"ObjectMass: bodies {self.body_ids} need positive masses")

    @classmethod
    def make(
        cls, mj_model: mujoco.MjModel, body_ids: Sequence[int], low: float, high: float,
        same: bool = False,
    ) -> ObjectMass:  # fmt: skip
        """The factor for ``body_ids`` of ``mj_model`` (their masses read off it)."""
        ids = tuple(int(b) for b in body_ids)
        masses = tuple(float(mj_model.body_mass[b]) for b in ids)
        return cls(ids, low, high, masses, same, tuple(free_dof(mj_model, b) for b in ids))

    def sample(self, key: jax.Array, base: PhysicsVariation) -> PhysicsVariation:
        mass = _draws(key, len(self.body_ids), self.low, self.high, self.same)  # m ~ U(low, high)
        ids = np.asarray(self.body_ids, np.int32)
        ratio = mass / jnp.asarray(self.nominal_mass, jnp.float32)
        out = base.replace(
            body_mass=base.body_mass.at[ids].set(mass),
            body_inertia=base.body_inertia.at[ids].set(base.body_inertia[ids] * ratio[:, None]),
        )
        return reweigh(base, out, self.body_ids, self.dofs or (-1,) * len(self.body_ids))


def _rest_height(mj_model: mujoco.MjModel, body: int) -> float:
    """Height of the body's origin above its lowest point, body upright (its frame's z
    along world z): how far a body scaled by s about its origin must rise, times s - 1,
    to keep resting on the same plane."""
    lowest = 0.0
    for g in np.flatnonzero(mj_model.geom_bodyid == body):
        mat = np.zeros(9)
        mujoco.mju_quat2Mat(mat, mj_model.geom_quat[g])
        below = half_height(mj_model.geom_type[g], mj_model.geom_size[g], mat.reshape(3, 3),
                            mj_model.geom(g).name)  # fmt: skip
        lowest = max(lowest, below - float(mj_model.geom_pos[g][2]))
    return lowest


@dataclasses.dataclass(frozen=True)
class ObjectSize:
    """Rigid bodies scaled by s ~ U(low, high) about their origins (The Colosseum's
    ``object_size``, its ``scale_range``), one draw per body or one for all (``same``,
    its ``scale_same``).

    A scaled body's geoms grow by s in size and in position within the body; at fixed
    density its mass grows by s^3 and its inertia by s^5 (centre of mass by s). A free
    body is lifted by (s - 1) h, h its origin's height above its lowest point
    (``qpos_offset``), so it rests where its nominal self rested. ``geom_scale`` records
    s per geom for a task's size-dependent constants.

    Attributes:
      body_ids: bodies to scale (rigid: no child bodies, no mesh geoms; ``make`` checks).
      low: least scale.
      high: greatest scale.
      same: one draw shared by all bodies.
      geom_ids: per body, its geom ids (``make``).
      lift: per body, (qpos address of its free joint's z or -1, h) (``make``).
      dofs: per body, its free joint's first dof or -1 (``free_dof``; ``make``).
    """

    body_ids: tuple[int, ...]
    low: float
    high: float
    geom_ids: tuple[tuple[int, ...], ...]
    lift: tuple[tuple[int, float], ...]
    same: bool = False
    dofs: tuple[int, ...] = ()

    def __post_init__(self):
        _check_range("ObjectSize", self.low, self.high)
        n = len(self.body_ids)
        if not n or len(self.geom_ids) != n or len(self.lift) != n:
            raise ValueError("ObjectSize needs body ids with their geoms and lifts (use make)")

    @classmethod
    def make(
        cls, mj_model: mujoco.MjModel, body_ids: Sequence[int], low: float, high: float,
        same: bool = False,
    ) -> ObjectSize:  # fmt: skip
        """The factor for ``body_ids`` of ``mj_model``; ValueError on a body it cannot
        scale (one with child bodies or mesh geoms), naming it."""
        ids = tuple(int(b) for b in body_ids)
        geoms, lift = [], []
        for b in ids:
            name = mj_model.body(b).name
            children = [mj_model.body(c).name for c in range(mj_model.nbody)
                        if c != b and mj_model.body_parentid[c] == b]  # fmt: skip
            if b == 0 or children:
                raise ValueError(
                    f"ObjectSize scales rigid bodies; body {name!r} has child bodies "
                    f"{children} (an articulated object: its joints would have to move)"
                )
            g = tuple(int(i) for i in np.flatnonzero(mj_model.geom_bodyid == b))
            meshes = [mj_model.geom(i).name for i in g
                      if mj_model.geom_type[i] == mujoco.mjtGeom.mjGEOM_MESH]  # fmt: skip
            if meshes or not g:
                raise ValueError(
                    f"ObjectSize: body {name!r} needs primitive geoms (MJX precomputes mesh "
                    f"hulls, which cannot be scaled); meshes: {meshes}"
                )
            free = [j for j in range(mj_model.njnt) if mj_model.jnt_bodyid[j] == b
                    and mj_model.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE]  # fmt: skip
            adr = int(mj_model.jnt_qposadr[free[0]]) + 2 if free else -1
            geoms.append(g)
            lift.append((adr, _rest_height(mj_model, b)))
        dofs = tuple(free_dof(mj_model, b) for b in ids)
        return cls(ids, low, high, tuple(geoms), tuple(lift), same, dofs)

    def sample(self, key: jax.Array, base: PhysicsVariation) -> PhysicsVariation:
        s = _draws(key, len(self.body_ids), self.low, self.high, self.same)  # s ~ U(low, high)
        g = np.asarray([i for gs in self.geom_ids for i in gs], np.int32)
        sg = jnp.concatenate([jnp.full((len(gs),), s[k]) for k, gs in enumerate(self.geom_ids)])
        b = np.asarray(self.body_ids, np.int32)
        out = base.replace(
            geom_size=base.geom_size.at[g].multiply(sg[:, None]),
            geom_pos=base.geom_pos.at[g].multiply(sg[:, None]),
            geom_rbound=base.geom_rbound.at[g].multiply(sg),
            geom_aabb=base.geom_aabb.at[g].multiply(sg[:, None]),
            geom_scale=base.geom_scale.at[g].multiply(sg),
            body_mass=base.body_mass.at[b].multiply(s**3),  # fixed density
            body_inertia=base.body_inertia.at[b].multiply((s**5)[:, None]),
            body_ipos=base.body_ipos.at[b].multiply(s[:, None]),
        )
        for k, (adr, h) in enumerate(self.lift):
            if adr >= 0:
                out = out.replace(qpos_offset=out.qpos_offset.at[adr].add((s[k] - 1.0) * h))
        return reweigh(base, out, self.body_ids, self.dofs or (-1,) * len(self.body_ids))


def compose_sample(
    factors: Sequence[object], key: jax.Array, base: PhysicsVariation
) -> PhysicsVariation:
    """The factors applied in order, factor i drawing from ``fold_in(key, i)``."""
    for i, factor in enumerate(factors):
        base = factor.sample(jax.random.fold_in(key, i), base)
    return base


def is_physical(factor: object) -> bool:
    """Whether ``factor`` is one of this module's (it draws a ``PhysicsVariation``)."""
    return isinstance(factor, (ObjectSize, ObjectFriction, ObjectMass))
