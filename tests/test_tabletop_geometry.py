"""The tabletop yaw helpers (``envs.tabletop.geometry``) on hand-computed cases."""

from __future__ import annotations

import dataclasses

import jax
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


def test_transform_layout_by_hand():
    # A base at (0.1, -0.2) turned a quarter turn: the base frame's x is world +y, its y
    # world -x. A piece 0.3 along the base's x, 0.1 along its y, yaw 0.5, lands at
    # (0.1 - 0.1, -0.2 + 0.3) with yaw pi/2 + 0.5.
    base = jnp.asarray([0.1, -0.2, np.pi / 2])
    pieces = jnp.asarray([[0.3, 0.1, 0.5], [0.0, 0.0, 0.0], [-0.2, 0.0, -1.0]])
    np.testing.assert_allclose(
        np.asarray(geometry.transform_layout(base, pieces)),
        [[0.0, 0.1, np.pi / 2 + 0.5], [0.1, -0.2, np.pi / 2], [0.1, -0.4, np.pi / 2 - 1.0]],
        atol=1e-6,
    )


def test_place_layout_against_numpy():
    # Random bases, the pieces transformed by a numpy rotation matrix: the placed layout
    # is rigid (distances kept), its base within the region and the yaw bounds, spread
    # over them.
    pieces = np.asarray([[-0.08, 0.0, 0.0], [0.08, 0.02, np.pi / 2]], np.float32)
    rx, ry, yaw = (0.0, 0.1), (-0.1, 0.1), (-np.pi / 8, np.pi / 4)
    keys = jax.random.split(jax.random.PRNGKey(0), 256)
    world, base = jax.vmap(lambda k: geometry.place_layout(k, pieces, rx, ry, yaw))(keys)
    world, base = np.asarray(world), np.asarray(base)
    for values, (lo, hi) in ((base[:, 0], rx), (base[:, 1], ry), (base[:, 2], yaw)):
        assert values.min() >= lo - 1e-6 and values.max() <= hi + 1e-6
        assert np.ptp(values) > 0.8 * (hi - lo)
    for b, w in zip(base, world, strict=True):
        c, s = np.cos(b[2]), np.sin(b[2])
        rot = np.asarray([[c, -s], [s, c]])
        np.testing.assert_allclose(w[:, :2], b[:2] + pieces[:, :2] @ rot.T, atol=1e-6)
        np.testing.assert_allclose(w[:, 2], pieces[:, 2] + b[2], atol=1e-6)
    # The same key gives the same base as ``sample_base`` alone.
    np.testing.assert_allclose(base[0], np.asarray(geometry.sample_base(keys[0], rx, ry, yaw)))


def test_placement_and_bounds_refused():
    with pytest.raises(ValueError, match="placement"):
        geometry.check_placement("scattered", "hockey")
    with pytest.raises(ValueError, match="base_yaw"):
        geometry.check_bounds("base_yaw", (0.5, -0.5))
    with pytest.raises(ValueError, match="base_yaw"):
        geometry.check_bounds("base_yaw", (-4.0, 0.0))


@pytest.mark.parametrize(
    "task",
    ["basketball_in_hoop", "reach_and_drag", "hockey", "meat_on_grill", "scoop_with_spatula"],
)
def test_tasks_refuse_a_reversed_base_region(task):
    """``geometry.check_ranges`` in each task's ``validate``: a base region given as
    (max, min) is refused, naming the field and both values."""
    from envs.tabletop.tasks import make_task

    good = make_task(task)
    good.validate()
    lo, hi = good.base_region_y
    bad = dataclasses.replace(good, base_region_y=(hi + 0.01, lo))
    with pytest.raises(ValueError, match=r"base_region_y must be \(min, max\) with min <= max"):
        bad.validate()
