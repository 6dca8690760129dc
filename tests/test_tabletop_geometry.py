"""The tabletop yaw helpers (``envs.tabletop.geometry``) on hand-computed cases."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest

from envs.tabletop import geometry, robot


def test_yaw_quat_and_yaw_of_quat_by_hand_and_round_trip():
    # A quarter turn about z: (cos 45 deg, 0, 0, sin 45 deg).
    h = np.sqrt(0.5)
    np.testing.assert_allclose(
        np.asarray(geometry.yaw_quat(jnp.float32(np.pi / 2))), [h, 0, 0, h], atol=1e-6
    )
    yaws = jnp.asarray([-3.0, -1.2, 0.0, 0.4, 3.0])
    back = [float(geometry.yaw_of_quat(geometry.yaw_quat(y))) for y in yaws]
    np.testing.assert_allclose(back, np.asarray(yaws), atol=1e-5)
    # A pure roll (half a turn about x) has no yaw.
    assert float(geometry.yaw_of_quat(jnp.asarray([0.0, 1.0, 0.0, 0.0]))) == pytest.approx(0.0)


def test_wrap_half_turn_by_hand():
    # Yaws of a box or a stick, modulo half a turn, into [-pi/2, pi/2).
    np.testing.assert_allclose(
        np.asarray(geometry.wrap_half_turn(jnp.asarray([0.3, 2.0, -2.0, np.pi / 2]))),
        [0.3, 2.0 - np.pi, -2.0 + np.pi, -np.pi / 2],
        atol=1e-6,
    )


@pytest.mark.parametrize("turn", [1.2, -1.2])
def test_hand_yaw_of_the_rest_pose_turned(turn):
    rest = robot.panda_fk_dh(jnp.asarray(robot.REST_Q), tcp=True)[:3, :3]
    assert float(geometry.hand_yaw(rest)) == pytest.approx(0.0, abs=1e-6)
    turned = robot.euler_to_mat(jnp.asarray([0.0, 0.0, turn])) @ rest
    assert float(geometry.hand_yaw(turned)) == pytest.approx(turn, abs=1e-5)
    # At rest the pads close along world y (the hand's y axis, the fingers' slide axis).
    np.testing.assert_allclose(np.abs(np.asarray(rest[:, 1])), [0, 1, 0], atol=1e-6)
