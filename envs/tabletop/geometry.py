"""Yaw helpers shared by the tabletop tasks and their experts.

Quaternions are MuJoCo's (w, x, y, z). Yaw is the rotation about world z, read
in the ZYX (yaw-pitch-roll) convention, so it is exact for the upright objects
that the tasks place and a good reading for slightly tilted ones.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from envs.tabletop import robot


def yaw_quat(yaw: jax.Array) -> jax.Array:
    """Quaternion (w, x, y, z) [4] of a rotation by ``yaw`` [] about world z."""
    return jnp.stack([jnp.cos(yaw / 2), 0.0 * yaw, 0.0 * yaw, jnp.sin(yaw / 2)])


def yaw_of_quat(q: jax.Array) -> jax.Array:
    """Yaw (rotation about world z) [] of a quaternion (w, x, y, z) [4], ZYX convention."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    return jnp.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def wrap_half_turn(angle: jax.Array) -> jax.Array:
    """``angle`` modulo pi, in [-pi/2, pi/2): the yaw of a box or the direction of a
    stick is defined up to half a turn."""
    return jnp.mod(angle + np.pi / 2, np.pi) - np.pi / 2


def grasp_yaw_in_reach(yaw: jax.Array) -> jax.Array:
    """``yaw`` modulo pi, in [0, pi): of a grasp's two hand yaws a half turn apart, the
    one within pi/2 of a quarter turn. The wrist's range of hand yaw is -121 to 211 deg
    (``robot.JOINT_LOWER``/``JOINT_UPPER`` of joint 7 about ``robot.REST_Q``), so from
    there the hand can still turn 45 deg either way."""
    return np.pi / 2 + wrap_half_turn(yaw - np.pi / 2)


def hand_yaw(mat: jax.Array) -> jax.Array:
    """The hand's turn about world z from the rest pose's orientation [], radians, from
    the TCP's rotation ``mat`` [3, 3] (``expert.waypoint_action``'s ``yaw``)."""
    rest_rot = robot.panda_fk_dh(jnp.asarray(robot.REST_Q), tcp=True)[:3, :3]
    rel = mat @ rest_rot.T
    return jnp.arctan2(rel[1, 0], rel[0, 0])


# How a task's start state is drawn (``placement`` field of the Colosseum tasks):
# "whole" is RLBench's, the task's fixed layout moved and turned as one
# (``place_layout``); "independent" is the earlier sampler of each task, every object
# drawn on its own in a small region, kept so that earlier runs and demo stores can be
# reproduced.
PLACEMENTS = ("whole", "independent")


def check_placement(placement: str, task: str) -> None:
    """ValueError unless ``placement`` is one of ``PLACEMENTS``."""
    if placement not in PLACEMENTS:
        raise ValueError(f"{task}: placement must be one of {PLACEMENTS}, got {placement!r}")


def check_bounds(label: str, bounds: tuple[float, float], max_abs: float = np.pi) -> None:
    """ValueError unless ``bounds`` is (min, max) with min <= max within +-``max_abs``."""
    lo, hi = bounds
    if not -max_abs - 1e-9 <= lo <= hi <= max_abs + 1e-9:
        raise ValueError(
            f"{label} must be (min, max) with -{max_abs:.4g} <= min <= max <= {max_abs:.4g}, "
            f"got {tuple(bounds)}"
        )


def check_ranges(**ranges: tuple[float, float]) -> None:
    """ValueError naming the first of ``ranges`` (label -> (min, max)) whose min exceeds
    its max."""
    for label, (lo, hi) in ranges.items():
        if not lo <= hi:
            raise ValueError(f"{label} must be (min, max) with min <= max, got {(lo, hi)}")


def transform_layout(base: jax.Array, pieces: jax.Array) -> jax.Array:
    """The poses (x, y, yaw) [n, 3] in the world of ``pieces`` [n, 3], poses (x, y, yaw)
    in a base frame, the base at ``base`` (x, y, yaw) [3]: positions rotated by the base's
    yaw and moved to its position, yaws added to it."""
    c, s = jnp.cos(base[2]), jnp.sin(base[2])
    px, py = pieces[:, 0], pieces[:, 1]
    x = base[0] + c * px - s * py
    y = base[1] + s * px + c * py
    return jnp.stack([x, y, pieces[:, 2] + base[2]], axis=-1)


def sample_base(
    key: jax.Array,
    region_x: tuple[float, float],
    region_y: tuple[float, float],
    yaw_bounds: tuple[float, float],
) -> jax.Array:
    """A task base pose (x, y, yaw) [3]: xy ~ U(region), yaw ~ U(yaw_bounds), as RLBench
    places a task (``Scene._place_task``: ``SpawnBoundary.sample`` of the task's base in
    the workspace, the yaw within ``Task.base_rotation_bounds``, +-pi unless the task
    narrows it)."""
    k_xy, k_yaw = jax.random.split(key)
    lo = jnp.asarray([region_x[0], region_y[0]], jnp.float32)
    hi = jnp.asarray([region_x[1], region_y[1]], jnp.float32)
    xy = jax.random.uniform(k_xy, (2,), minval=lo, maxval=hi)
    yaw = jax.random.uniform(k_yaw, (1,), minval=yaw_bounds[0], maxval=yaw_bounds[1])
    return jnp.concatenate([xy, yaw])


def place_layout(
    key: jax.Array,
    pieces: jax.Array,
    region_x: tuple[float, float],
    region_y: tuple[float, float],
    yaw_bounds: tuple[float, float],
) -> tuple[jax.Array, jax.Array]:
    """RLBench's start state: the task's fixed layout placed and turned as a whole.

    ``pieces`` [n, 3] are the layout's rigid pieces, (x, y, yaw) in the task's base
    frame; the base is drawn by ``sample_base`` and the pieces moved with it
    (``transform_layout``). Returns (the pieces' world poses [n, 3], the base [3])."""
    base = sample_base(key, region_x, region_y, yaw_bounds)
    return transform_layout(base, jnp.asarray(pieces, jnp.float32)), base
