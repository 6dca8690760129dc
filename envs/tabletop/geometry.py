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
