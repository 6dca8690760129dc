"""Tests for mjxrobust.metrics: hand-derived STL metrics, quaternion oracles, jit/vmap."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjxrobust import metrics as M

DEG = np.pi / 180.0

# Compiled once per shape and shared: eager dispatch of every primitive is far
# slower on CPU than one compile. test_jit_matches_eager covers the eager path.
stl = jax.jit(M.stl_metrics, static_argnames=("interval", "rot_kind"))
se3 = jax.jit(M.se3_distance, static_argnames=("rot_kind",))


def _episode(xs, yaws, target_x=0.0, target_yaw=0.0, **kwargs):
    """Runs stl_metrics on one planar episode moving along x; returns numpy scalars."""
    xs = np.asarray(xs, dtype=np.float32)
    pos = np.stack([xs, np.zeros_like(xs)], axis=-1)[None]  # [1, T, 2]
    yaw = np.asarray(yaws, dtype=np.float32)[None]  # [1, T]
    target_pos = np.array([[target_x, 0.0]], dtype=np.float32)
    target_rot = np.array([target_yaw], dtype=np.float32)
    kwargs.setdefault("interval", 1)
    out = stl(pos, yaw, target_pos, target_rot, **kwargs)
    return {k: np.asarray(v)[0] for k, v in out.items()}


def _random_batch(seed, b=3, t=13, rot_kind="yaw", dim=2):
    """Random-walk trajectories around a random target, with some static steps."""
    rng = np.random.default_rng(seed)
    steps = rng.normal(scale=0.01, size=(b, t, dim)) * (rng.random((b, t, 1)) > 0.3)
    pos = 0.03 + np.cumsum(steps, axis=1)
    target_pos = rng.normal(scale=0.02, size=(b, dim))
    yaw = np.cumsum(rng.normal(scale=0.15, size=(b, t)), axis=1)
    target_yaw = rng.uniform(-np.pi, np.pi, size=(b,))
    if rot_kind == "quat":
        rot, target_rot = M.yaw_to_quat(yaw), M.yaw_to_quat(target_yaw)
    else:
        rot, target_rot = yaw, target_yaw
    cast = functools.partial(jnp.asarray, dtype=jnp.float32)
    return cast(pos), cast(rot), cast(target_pos), cast(target_rot)


# --------------------------------------------------------------------------- #
# Hand-derived trajectories
# --------------------------------------------------------------------------- #


def test_static_block_outside_target():
    # x = 0.1 m, yaw = 0.3 rad for 5 steps, target (0, 0), yaw 0.
    m = _episode([0.1] * 5, [0.3] * 5)
    # No pair moves: mu1 = 0 / 4 = 0.
    assert m["mu1"] == 0.0
    # d = 0 at every interval -> U^t = U^r = {} -> scores 0 by convention.
    assert m["mu2t"] == 0.0 and m["mu2r"] == 0.0
    # d_SE3 = max(0.1 / 0.02, 0.3 / 0.1745) = 5 > 1 -> mu3(t) = 0 -> mu3 = 0.
    assert m["mu3"] == 0.0
    assert not m["success"]
    assert m["time_to_success"] == -1


def test_static_block_at_target():
    # Same static block, but sitting exactly on the target pose.
    m = _episode([0.0] * 5, [0.0] * 5)
    assert m["mu1"] == 0.0
    # d = 0 and g = 0 -> empty U -> 0.
    assert m["mu2t"] == 0.0 and m["mu2r"] == 0.0
    # d_SE3 = 0 -> mu3(t) = 1 for t = 1..4 -> mu3 = 4 / 4 = 1.
    assert m["mu3"] == 1.0
    assert m["success"]
    # Inside from the very first recorded step.
    assert m["time_to_success"] == 0


def test_straight_to_goal_at_constant_speed():
    # 10 samples: still for k = 0..3 at x = 0.06, yaw = 0.6, then 1 cm and -0.1 rad
    # per step straight to the target (0, 0), yaw 0, reached at k = 9.
    xs = [0.06] * 4 + [0.05, 0.04, 0.03, 0.02, 0.01, 0.0]
    yaws = [0.6] * 4 + [0.5, 0.4, 0.3, 0.2, 0.1, 0.0]
    m = _episode(xs, yaws)
    # N = 9 intervals; 3 static, 6 move 10 mm > 5 mm -> mu1 = 6 / 9.
    np.testing.assert_allclose(m["mu1"], 6 / 9, rtol=1e-6)
    # Each moving interval: d = (-0.01, 0), g = (-x_prev, 0) -> cos = 1; U^t has 6.
    np.testing.assert_allclose(m["mu2t"], 1.0, rtol=1e-6)
    # r = -0.1 and v = 0 - yaw_prev < 0 -> sign product +1 on all 6 moves.
    assert m["mu2r"] == 1.0
    # d_SE3(k) = max(x / 0.02, yaw / 0.1745): k = 1..7 all > 1 (k = 7: yaw 0.2 ->
    # 1.146); k = 8: max(0.5, 0.1 / 0.1745 = 0.57307) -> mu3 = 0.42693; k = 9: 1.
    # mu3 = (0.42693 + 1) / 9 = 0.158548.
    np.testing.assert_allclose(m["mu3"], (1 - 0.1 / 0.1745 + 1) / 9, rtol=1e-5)
    assert m["success"]
    # First step with d_SE3 < 1 is k = 8.
    assert m["time_to_success"] == 8


def test_moving_away():
    # From x = 0.05, yaw 0.1 moving +1 cm and +0.1 rad per step, target at origin.
    m = _episode([0.05, 0.06, 0.07, 0.08, 0.09], [0.1, 0.2, 0.3, 0.4, 0.5])
    # All 4 intervals move 10 mm -> mu1 = 1.
    np.testing.assert_allclose(m["mu1"], 1.0)
    # d = (+0.01, 0), g = (-x_prev, 0) -> cos = -1 every time.
    np.testing.assert_allclose(m["mu2t"], -1.0, rtol=1e-6)
    # r = +0.1, v = -yaw_prev < 0 -> -1 every time.
    assert m["mu2r"] == -1.0
    # d_SE3 >= 0.06 / 0.02 = 3 -> mu3 = 0; never inside.
    assert m["mu3"] == 0.0
    assert not m["success"]
    assert m["time_to_success"] == -1


def test_arrives_and_leaves():
    # Passes through the target (x = 0) at k = 3 and leaves; yaw fixed at 0.
    m = _episode([0.05, 0.03, 0.01, 0.0, 0.01, 0.03, 0.05], [0.0] * 7)
    # Steps 20, 20, 10, 10, 20, 20 mm, all > 5 mm -> mu1 = 6 / 6 = 1.
    np.testing.assert_allclose(m["mu1"], 1.0)
    # Intervals 1-3 head to the target (+1 each); interval 4 starts on the target
    # (g = 0, excluded); intervals 5-6 head away (-1 each): mu2t = (3 - 2) / 5.
    np.testing.assert_allclose(m["mu2t"], 0.2, rtol=1e-5)
    # Yaw never changes -> U^r empty -> 0.
    assert m["mu2r"] == 0.0
    # d_SE3 at k = 1..6: 1.5, 0.5, 0, 0.5, 1.5, 2.5 -> mu3(t) 0, .5, 1, .5, 0, 0;
    # mu3 = 2 / 6.
    np.testing.assert_allclose(m["mu3"], 1 / 3, rtol=1e-5)
    assert m["mu3"] > 0
    # Ends at d_SE3 = 2.5 -> not a success, though it was inside from k = 2.
    assert not m["success"]
    assert m["time_to_success"] == 2


# --------------------------------------------------------------------------- #
# Thresholds and angle wrapping
# --------------------------------------------------------------------------- #


def test_motion_thresholds():
    # Four one-interval episodes starting at x = 0.1, yaw = 0.2 (target far away):
    # 4 mm, 6 mm, 6 deg and 4 deg moves.
    pos = np.zeros((4, 2, 2), np.float32)
    pos[:, :, 0] = 0.1
    pos[0, 1, 0] += 0.004
    pos[1, 1, 0] += 0.006
    yaw = np.full((4, 2), 0.2, np.float32)
    yaw[2, 1] += 6 * DEG
    yaw[3, 1] += 4 * DEG
    out = stl(pos, yaw, np.zeros((4, 2)), np.zeros(4), interval=1)
    # 4 mm < 5 mm: no; 6 mm > 5 mm: yes; 6 deg = 0.1047 > 0.0873: yes; 4 deg: no.
    np.testing.assert_array_equal(np.asarray(out["mu1"]), [0.0, 1.0, 1.0, 0.0])


def test_yaw_wrapping():
    # 179 deg -> -179 deg is a +2 deg move; target yaw -170 deg (= 190 deg) is
    # +11 deg away from 179 deg along the short way.
    m = _episode([0.1, 0.1], [179 * DEG, -179 * DEG], target_yaw=-170 * DEG)
    # |dw| = 2 deg < 5 deg (unwrapped it would be 358 deg and count) -> mu1 = 0.
    assert m["mu1"] == 0.0
    # r = +2 deg, v = +11 deg -> sign product +1 (unwrapped: r = -358 deg -> -1).
    assert m["mu2r"] == 1.0
    # Angle to target is 2 deg: wrap keeps it small.
    d = se3(jnp.zeros(2), 179 * DEG, jnp.zeros(2), -179 * DEG)
    np.testing.assert_allclose(d, 2 * DEG / 0.1745, rtol=1e-4)


def test_wrap_angle_range():
    x = jnp.array([np.pi, -np.pi, 3 * np.pi, -3 * np.pi + 0.1, 0.3, 7.0])
    # pi and -pi both map to pi; 3 pi -> pi; -3 pi + 0.1 -> -pi + 0.1; 7 -> 7 - 2 pi.
    want = [np.pi, np.pi, np.pi, -np.pi + 0.1, 0.3, 7.0 - 2 * np.pi]
    np.testing.assert_allclose(M.wrap_angle(x), want, rtol=1e-6, atol=1e-6)


# --------------------------------------------------------------------------- #
# SE(3) distance
# --------------------------------------------------------------------------- #


def test_se3_distance_boundary_inside_outside():
    pos = jnp.array([[0.02, 0.0], [0.0, 0.0], [0.01, 0.0], [0.019, 0.0], [0.03, 0.0], [0.0, 0.0]])
    yaw = jnp.array([0.0, 0.1745, 0.05, 0.17, 0.0, 0.2])
    d = se3(pos, yaw, jnp.zeros(2), 0.0)
    # 2 cm, 0 rad -> 0.02 / 0.02 = 1 exactly; 0 cm, 0.1745 rad -> exactly 1.
    assert float(d[0]) == 1.0 and float(d[1]) == 1.0
    # Inside: max(0.5, 0.05 / 0.1745 = 0.2865) = 0.5.
    np.testing.assert_allclose(d[2], 0.5, rtol=1e-6)
    # Corner of the box: max(0.95, 0.974) < 1 (a Euclidean norm would be 1.36).
    np.testing.assert_allclose(d[3], 0.17 / 0.1745, rtol=1e-6)
    assert d[3] < 1.0
    # Outside: 3 cm -> 1.5; 0.2 rad -> 1.146.
    np.testing.assert_allclose(d[4], 1.5, rtol=1e-6)
    np.testing.assert_allclose(d[5], 0.2 / 0.1745, rtol=1e-6)


def test_se3_distance_quat_boundary():
    # 3-D position 2 cm off along z, identity rotation -> exactly 1.
    ident = jnp.array([1.0, 0.0, 0.0, 0.0])
    d = se3(jnp.array([0.0, 0.0, 0.02]), ident, jnp.zeros(3), ident, rot_kind="quat")
    assert float(d) == 1.0
    # 10 deg (0.1745 rad) about x, no offset -> 1 up to float rounding.
    q = jnp.array([np.cos(0.1745 / 2), np.sin(0.1745 / 2), 0.0, 0.0])
    d = se3(jnp.zeros(3), q, jnp.zeros(3), ident, rot_kind="quat")
    np.testing.assert_allclose(d, 1.0, rtol=1e-5)


def test_se3_distance_quat_matches_yaw():
    rng = np.random.default_rng(0)
    yaw = rng.uniform(-4, 4, size=16).astype(np.float32)
    target_yaw = rng.uniform(-4, 4, size=16).astype(np.float32)
    pos = rng.normal(scale=0.02, size=(16, 2)).astype(np.float32)
    d_yaw = se3(pos, yaw, jnp.zeros(2), target_yaw)
    q, q_t = M.yaw_to_quat(yaw), M.yaw_to_quat(target_yaw)
    d_quat = se3(pos, q, jnp.zeros(2), q_t, rot_kind="quat")
    np.testing.assert_allclose(d_quat, d_yaw, rtol=1e-4, atol=1e-5)
    # q and -q are the same rotation.
    d_neg = se3(pos, -q, jnp.zeros(2), q_t, rot_kind="quat")
    np.testing.assert_allclose(d_neg, d_yaw, rtol=1e-4, atol=1e-5)


# --------------------------------------------------------------------------- #
# Quaternion helpers
# --------------------------------------------------------------------------- #


def test_quat_log_hand_cases():
    c, s = np.cos(np.pi / 4), np.sin(np.pi / 4)
    q = jnp.array(
        [
            [1.0, 0.0, 0.0, 0.0],  # identity -> 0
            [c, s, 0.0, 0.0],  # 90 deg about x -> (pi/2, 0, 0)
            [-c, -s, 0.0, 0.0],  # same rotation, other sign -> (pi/2, 0, 0)
            [2 * c, 2 * s, 0.0, 0.0],  # non-unit, same rotation -> (pi/2, 0, 0)
            [0.0, 0.0, 1.0, 0.0],  # 180 deg about y -> (0, pi, 0)
            [1.0, 0.0, 0.0, 5e-8],  # 1e-7 rad about z -> (0, 0, 1e-7)
        ]
    )
    want = [
        [0, 0, 0],
        [np.pi / 2, 0, 0],
        [np.pi / 2, 0, 0],
        [np.pi / 2, 0, 0],
        [0, np.pi, 0],
        [0, 0, 1e-7],
    ]
    np.testing.assert_allclose(M.quat_log(q), want, rtol=1e-5, atol=1e-12)


def test_quaternions_match_scipy():
    rotation = pytest.importorskip("scipy.spatial.transform").Rotation
    rng = np.random.default_rng(1)
    qa = rng.normal(size=(32, 4))
    qa /= np.linalg.norm(qa, axis=-1, keepdims=True)
    qb = rng.normal(size=(32, 4))
    qb /= np.linalg.norm(qb, axis=-1, keepdims=True)
    ra, rb = rotation.from_quat(qa[:, [1, 2, 3, 0]]), rotation.from_quat(qb[:, [1, 2, 3, 0]])
    qa32, qb32 = jnp.asarray(qa, jnp.float32), jnp.asarray(qb, jnp.float32)
    # Log map of a single rotation.
    np.testing.assert_allclose(M.quat_log(qa32), ra.as_rotvec(), atol=2e-5)
    # Hamilton product: R(a b) = R(a) R(b).
    prod = np.asarray(M.quat_multiply(qa32, qb32))[:, [1, 2, 3, 0]]
    np.testing.assert_allclose(
        rotation.from_quat(prod).as_matrix(), (ra * rb).as_matrix(), atol=2e-5
    )
    # Relative rotation log(R_a^T R_b) and its angle.
    want = (ra.inv() * rb).as_rotvec()
    np.testing.assert_allclose(M.rotation_delta(qa32, qb32, rot_kind="quat"), want, atol=2e-5)
    np.testing.assert_allclose(
        M.rotation_angle(qa32, qb32, rot_kind="quat"), np.linalg.norm(want, axis=-1), atol=2e-5
    )


def test_quat_rotation_toward_and_away_from_target():
    # 3-D episode: rotate about a fixed axis n = (1, 1, 0)/sqrt(2) from 0.5 rad down
    # to 0 in 0.1 rad steps (toward the identity target) while staying still.
    n = np.array([1.0, 1.0, 0.0]) / np.sqrt(2)
    angles = np.array([0.5, 0.4, 0.3, 0.2, 0.1, 0.0])
    quat = np.concatenate([np.cos(angles / 2)[:, None], np.sin(angles / 2)[:, None] * n], -1)
    pos = jnp.zeros((1, 6, 3))
    ident = jnp.array([[1.0, 0.0, 0.0, 0.0]])
    toward = stl(pos, quat[None], jnp.zeros((1, 3)), ident, interval=1, rot_kind="quat")
    # r = -0.1 n, v = -angle_prev n -> cos = +1 on all 5 intervals; 0.1 rad > 5 deg
    # -> mu1 = 1; no translation -> mu2t = 0.
    np.testing.assert_allclose(toward["mu2r"], [1.0], rtol=1e-5)
    np.testing.assert_allclose(toward["mu1"], [1.0])
    assert float(toward["mu2t"][0]) == 0.0
    # Played backwards it rotates away from the identity: r = +0.1 n, v = -angle_prev n.
    away = stl(pos, quat[None, ::-1], jnp.zeros((1, 3)), ident, interval=1, rot_kind="quat")
    np.testing.assert_allclose(away["mu2r"], [-1.0], rtol=1e-5)


# --------------------------------------------------------------------------- #
# Subsampling, validity mask, final step
# --------------------------------------------------------------------------- #


def test_interval_subsampling():
    # Oscillates 0 <-> 6 mm along x; target at x = 0.021 m, yaw 0 throughout.
    xs, yaws = [0.0, 0.006, 0.0, 0.006, 0.0], [0.0] * 5
    one = _episode(xs, yaws, target_x=0.021, interval=1)
    two = _episode(xs, yaws, target_x=0.021, interval=2)
    # interval 1: 4 intervals of 6 mm > 5 mm -> mu1 = 1. interval 2: samples at
    # steps 0, 2, 4 are all x = 0 -> no motion -> mu1 = 0.
    np.testing.assert_allclose(one["mu1"], 1.0)
    assert two["mu1"] == 0.0
    # interval 1: +1 (toward), -1, +1, -1 -> mu2t = 0; interval 2: empty U -> 0.
    np.testing.assert_allclose(one["mu2t"], 0.0, atol=1e-6)
    assert two["mu2t"] == 0.0
    # d_SE3: x = 0.006 -> 0.015 / 0.02 = 0.75 (mu3 0.25); x = 0 -> 1.05 (mu3 0).
    # interval 1: (0.25 + 0 + 0.25 + 0) / 4 = 0.125; interval 2: (0 + 0) / 2 = 0.
    np.testing.assert_allclose(one["mu3"], 0.125, rtol=1e-4)
    assert two["mu3"] == 0.0
    # Time to success is at full resolution: step 1 in both, though step 1 is not
    # an interval-2 sample. Final step x = 0 is outside -> no success in both.
    assert one["time_to_success"] == 1 and two["time_to_success"] == 1
    assert not one["success"] and not two["success"]


def test_boundary_pose_is_not_inside():
    # Comes to rest exactly 2 cm from the target: 0.02 / 0.02 = 1, on the boundary.
    m = _episode([0.05, 0.02, 0.02], [0.0] * 3)
    # d_SE3 = 1 is not < 1: mu3(t) = max(0, 1 - 1) = 0, no success, never inside.
    assert m["mu3"] == 0.0
    assert not m["success"]
    assert m["time_to_success"] == -1


def test_success_uses_last_recorded_step():
    # T = 6, interval 2: samples are steps 0, 2, 4; the block only reaches the
    # target at step 5, the end of the episode, which no sample hits.
    m = _episode([0.1, 0.1, 0.1, 0.1, 0.1, 0.0], [0.0] * 6, interval=2)
    # Samples are all at x = 0.1 -> mu3 = 0, yet the episode ends on target.
    assert m["mu3"] == 0.0
    assert m["success"]
    assert m["time_to_success"] == 5


@pytest.mark.parametrize("rot_kind", ["yaw", "quat"])
def test_valid_mask_matches_truncation(rot_kind):
    pos, rot, target_pos, target_rot = _random_batch(2, b=3, t=13, rot_kind=rot_kind)
    lengths = [13, 8, 5]  # episode 1 ends after step 7, episode 2 after step 4
    valid = np.arange(13)[None] < np.array(lengths)[:, None]
    valid[2, 10:] = True  # stray Trues after the end must be ignored (prefix mask)
    got = stl(pos, rot, target_pos, target_rot, valid, interval=2, rot_kind=rot_kind)
    for i, length in enumerate(lengths):
        want = stl(
            pos[i : i + 1, :length],
            rot[i : i + 1, :length],
            target_pos[i : i + 1],
            target_rot[i : i + 1],
            interval=2,
            rot_kind=rot_kind,
        )
        for key in want:
            np.testing.assert_allclose(got[key][i], want[key][0], rtol=1e-6, err_msg=key)
    # The truncation changes something, so the comparison above has teeth.
    full = stl(pos, rot, target_pos, target_rot, interval=2, rot_kind=rot_kind)
    assert not all(np.allclose(full[k][1:], got[k][1:]) for k in ("mu1", "mu2t", "mu2r"))


def test_all_invalid_episode_is_zero():
    pos, rot, target_pos, target_rot = _random_batch(3, b=1, t=5)
    out = stl(pos, rot, target_pos, target_rot, jnp.zeros((1, 5), bool), interval=1)
    # No valid sample: every score 0, no success, never inside.
    for key in ("mu1", "mu2t", "mu2r", "mu3"):
        assert float(out[key][0]) == 0.0
    assert not bool(out["success"][0]) and int(out["time_to_success"][0]) == -1


# --------------------------------------------------------------------------- #
# Oracles: jit, vmap, batch, yaw vs quat; gradients
# --------------------------------------------------------------------------- #


@pytest.mark.parametrize("rot_kind", ["yaw", "quat"])
def test_jit_matches_eager(rot_kind):
    pos, rot, target_pos, target_rot = _random_batch(4, rot_kind=rot_kind, dim=3)
    valid = np.arange(13)[None] < np.array([[13], [10], [6]])
    eager = M.stl_metrics(pos, rot, target_pos, target_rot, valid, interval=3, rot_kind=rot_kind)
    jitted = stl(pos, rot, target_pos, target_rot, valid, interval=3, rot_kind=rot_kind)
    assert set(eager) == {"mu1", "mu2t", "mu2r", "mu3", "success", "time_to_success"}
    for key in eager:
        assert eager[key].shape == (3,)
        np.testing.assert_allclose(jitted[key], eager[key], rtol=1e-6, atol=1e-7, err_msg=key)


def test_batch_and_vmap_match_single_episodes():
    pos, rot, target_pos, target_rot = _random_batch(5, b=4)
    batched = stl(pos, rot, target_pos, target_rot, interval=2)
    for i in range(4):
        one = [x[i : i + 1] for x in (pos, rot, target_pos, target_rot)]
        single = stl(*one, interval=2)
        for key in single:
            np.testing.assert_allclose(batched[key][i], single[key][0], rtol=1e-6)
    # vmap over an extra leading axis (e.g. a grid of conditions): 2 x [2, ...].
    fn = functools.partial(M.stl_metrics, interval=2)
    split = [x.reshape(2, 2, *x.shape[1:]) for x in (pos, rot, target_pos, target_rot)]
    vmapped = jax.jit(jax.vmap(fn))(*split)
    for key in batched:
        np.testing.assert_allclose(vmapped[key].reshape(4), batched[key], rtol=1e-6)


def test_quat_and_yaw_agree_on_planar_trajectory():
    pos, yaw, target_pos, target_yaw = _random_batch(6, b=4)
    by_yaw = stl(pos, yaw, target_pos, target_yaw, interval=1)
    by_quat = stl(
        pos, M.yaw_to_quat(yaw), target_pos, M.yaw_to_quat(target_yaw), interval=1, rot_kind="quat"
    )
    for key in by_yaw:
        np.testing.assert_allclose(by_quat[key], by_yaw[key], rtol=1e-4, atol=1e-5, err_msg=key)


@pytest.mark.parametrize("rot_kind", ["yaw", "quat"])
def test_gradients_are_finite(rot_kind):
    # Worst case first: a block that never moves and sits exactly on the target
    # (every norm is zero); then random moving episodes, all in one batch.
    pos, rot, target_pos, target_rot = _random_batch(7, rot_kind=rot_kind, dim=3)
    pos = pos.at[0].set(0.0)
    target_pos = target_pos.at[0].set(0.0)
    rot, target_rot = rot.at[0].set(target_rot[0]), target_rot

    def total(pos, rot, target_pos, target_rot):
        out = M.stl_metrics(pos, rot, target_pos, target_rot, interval=1, rot_kind=rot_kind)
        return sum(jnp.sum(out[k]) for k in ("mu1", "mu2t", "mu2r", "mu3"))

    value_and_grad = jax.jit(jax.value_and_grad(total, argnums=(0, 1, 2, 3)))
    value, grads = value_and_grad(pos, rot, target_pos, target_rot)
    assert np.isfinite(float(value))
    for g in grads:
        assert np.all(np.isfinite(np.asarray(g)))


# --------------------------------------------------------------------------- #
# Validation and summary
# --------------------------------------------------------------------------- #


def _ok_args(b=2, t=5, d=2):
    return dict(
        pos=jnp.zeros((b, t, d)),
        rot=jnp.zeros((b, t)),
        target_pos=jnp.zeros((b, d)),
        target_rot=jnp.zeros((b,)),
    )


@pytest.mark.parametrize(
    "change, kwargs, match",
    [
        (dict(pos=jnp.zeros((2, 5, 4))), {}, r"D in \(2, 3\); got shape \(2, 5, 4\)"),
        (dict(pos=jnp.zeros((5, 2))), {}, r"\[B, T, D\]"),
        (dict(rot=jnp.zeros((2, 6))), {}, r"rot must have shape \(2, 5\).*got \(2, 6\)"),
        (dict(target_pos=jnp.zeros((2, 3))), {}, r"target_pos must have shape \(2, 2\)"),
        (dict(target_rot=jnp.zeros((3,))), {}, r"target_rot must have shape \(2,\)"),
        ({}, dict(rot_kind="quat"), r"rot must have shape \(2, 5, 4\)"),
        ({}, dict(valid=jnp.ones((2, 4), bool)), r"valid must have shape \(2, 5\)"),
        ({}, dict(valid=jnp.ones((2, 5))), r"bool mask"),
        ({}, dict(interval=0), r"interval must be >= 1"),
        ({}, dict(interval=5), r"at least 2 samples.*T=5, interval=5"),
        ({}, dict(rot_kind="euler"), r"rot_kind must be"),
    ],
)
def test_bad_shapes_raise(change, kwargs, match):
    args = {**_ok_args(), **change}
    kwargs = {"interval": 1, **kwargs}
    with pytest.raises(ValueError, match=match):
        stl(**args, **kwargs)


def test_good_shapes_do_not_raise():
    # The baseline of the cases above is valid (so each raise is due to its change).
    out = stl(**_ok_args(), interval=4)  # T = 5, interval 4 -> 2 samples
    assert out["mu1"].shape == (2,)


def test_summarize():
    metrics = {
        "mu1": jnp.array([1.0, 0.5, 0.0]),
        "mu2t": jnp.array([1.0, -1.0, 0.0]),
        "mu2r": jnp.array([0.5, 0.5, 0.5]),
        "mu3": jnp.array([0.3, 0.0, 0.0]),
        "success": jnp.array([True, False, False]),
        "time_to_success": jnp.array([4, 10, -1], jnp.int32),
    }
    s = M.summarize(metrics)
    # Plain means: mu1 1.5/3, mu2t 0/3, mu2r 0.5, mu3 0.1, success 1/3.
    np.testing.assert_allclose(
        [s["mu1"], s["mu2t"], s["mu2r"], s["mu3"], s["success"]],
        [0.5, 0.0, 0.5, 0.1, 1 / 3],
        rtol=1e-6,
    )
    # Two episodes ever inside (tts 4 and 10): succeeded_ever 2/3, tts mean 7.
    np.testing.assert_allclose(s["succeeded_ever"], 2 / 3)
    assert s["time_to_success"] == 7.0
    assert all(isinstance(v, float) for v in s.values())
    # Nobody ever inside -> NaN time to success.
    none = M.summarize({**metrics, "time_to_success": jnp.array([-1, -1, -1])})
    assert np.isnan(none["time_to_success"]) and none["succeeded_ever"] == 0.0
    with pytest.raises(ValueError, match="missing keys"):
        M.summarize({"mu1": metrics["mu1"]})
