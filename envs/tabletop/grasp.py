"""Grasp predicates from the gripper's contacts: RLBench's grasp success conditions.

RLBench (James et al., RA-L 2020; ``rlbench/backend/conditions.py``) scores some
tasks on what the gripper holds: ``GraspedCondition(gripper, obj)`` (hockey, scoop
with spatula: the tool is held at success) and ``NothingGrasped(gripper)`` (meat on
grill, move hanger: the object is let go). Its gripper attaches an object that its
proximity sensor sees between the fingers when the close command comes and drops it
on the open command (``gripper_action_modes.Discrete``). Here an object counts as
grasped when both finger pads touch it (an active MJX contact within ``TOUCH_TOL``,
``data._impl.contact``) while the gripper is commanded closed (finger targets below
half the stroke: RLBench's discretised close command, action < 0). Pure and jit-able:
the geom ids are static, the contacts are the state's.

The env's states carry the contacts of their own ``qpos`` (``sim.advance`` ends with
``mjx.forward``); a reset state (``Tabletop.state_at``, kinematics only) has no
contacts yet and holds nothing.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from envs.tabletop import robot

# A pad touches an object when their contact distance is below this, metres (MuJoCo's
# soft contacts press a held object in by a few tenths of a millimetre).
TOUCH_TOL = 0.001
PADS = ("panda_leftfinger_pad", "panda_rightfinger_pad")


@dataclasses.dataclass(frozen=True)
class GraspIds:
    """Static ids for the grasp predicates of one scene.

    Attributes:
      pads: geom ids of the left and right finger pads.
      objects: geom ids of the object (all geoms of its bodies).
      fingers: actuator ids of the two fingers.
    """

    pads: tuple[int, int]
    objects: tuple[int, ...]
    fingers: tuple[int, int]


def grasp_ids(mj_model: mujoco.MjModel, bodies: tuple[str, ...]) -> GraspIds:
    """The pads, the geoms of ``bodies`` (an object's bodies, by name) and the finger
    actuators of ``mj_model``; ValueError names a body the model lacks or one without
    geoms."""
    names = [mj_model.body(i).name for i in range(mj_model.nbody)]
    geoms: list[int] = []
    for body in bodies:
        if body not in names:
            raise ValueError(f"grasp body {body!r} is not in the scene; bodies: {names}")
        ids = np.flatnonzero(mj_model.geom_bodyid == mj_model.body(body).id)
        if ids.size == 0:
            raise ValueError(f"grasp body {body!r} has no geoms")
        geoms.extend(int(i) for i in ids)
    pads = tuple(int(mj_model.geom(p).id) for p in PADS)
    fingers = tuple(int(mj_model.actuator(a).id) for a in robot.ACTUATORS[-2:])
    return GraspIds(pads=pads, objects=tuple(geoms), fingers=fingers)  # type: ignore[arg-type]


def pad_contacts(data: mjx.Data, ids: GraspIds, tol: float = TOUCH_TOL) -> jax.Array:
    """Whether each pad touches the object [2] bool (left, right): an active contact
    (distance below ``tol``) between the pad and any of the object's geoms."""
    contact = data._impl.contact
    if contact.dist.shape[0] == 0:  # a scene without collision pairs
        return jnp.zeros((2,), bool)
    g1, g2 = contact.geom1, contact.geom2
    objects = jnp.asarray(ids.objects)
    on1 = jnp.any(g1[:, None] == objects, axis=1)
    on2 = jnp.any(g2[:, None] == objects, axis=1)
    active = contact.dist < tol
    touch = [jnp.any(active & (((g1 == p) & on2) | ((g2 == p) & on1))) for p in ids.pads]
    return jnp.stack(touch)


def gripper_closed(data: mjx.Data, ids: GraspIds) -> jax.Array:
    """Whether the gripper is commanded closed [] bool: the finger targets below half
    the stroke (the action's gripper command below 0, RLBench's close)."""
    return jnp.sum(data.ctrl[np.asarray(ids.fingers)]) < robot.FINGER_MAX


def grasped(data: mjx.Data, ids: GraspIds, tol: float = TOUCH_TOL) -> jax.Array:
    """RLBench's ``GraspedCondition`` [] bool: both pads touch the object and the
    gripper is commanded closed."""
    return jnp.all(pad_contacts(data, ids, tol)) & gripper_closed(data, ids)


def nothing_grasped(data: mjx.Data, ids: GraspIds, tol: float = TOUCH_TOL) -> jax.Array:
    """RLBench's ``NothingGrasped`` [] bool for a task whose graspable objects are
    ``ids.objects``: none of them is ``grasped``."""
    return ~grasped(data, ids, tol)
