"""Push-T's exact coverage against independent references: shapely's polygon overlay
(float64) on thousands of poses, and interval arithmetic for axis-parallel Ts."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs.pusht import geometry
from envs.pusht.env import GOAL_POSE

shapely = pytest.importorskip("shapely", reason="the test extra installs shapely")

# 1e-5 of the goal's area (6300 mm^2): 0.063 mm^2.
TOL = 1e-5


@pytest.fixture(scope="module")
def cov_fn():
    return jax.jit(geometry.coverage)


def _t_polygons(poses: np.ndarray):
    """Shapely polygons of the T (the union of its two rectangles) at poses [N, 3]."""
    polys = []
    for x, y, yaw in np.asarray(poses, np.float64):
        c, s = np.cos(yaw), np.sin(yaw)
        parts = []
        for cx, cy, hw, hh in geometry.RECTS.astype(np.float64):
            local = np.array([[-hw, -hh], [hw, -hh], [hw, hh], [-hw, hh]]) + [cx, cy]
            world = local @ np.array([[c, s], [-s, c]]) + [x, y]
            parts.append(shapely.Polygon(world))
        polys.append(shapely.union_all(parts))
    return np.array(polys, dtype=object)


def shapely_coverage(block: np.ndarray, goal: np.ndarray) -> np.ndarray:
    """Overlap area / T area of block poses [N, 3] with goal poses [N, 3]."""
    inter = shapely.intersection(_t_polygons(block), _t_polygons(goal))
    return shapely.area(inter) / geometry.AREA


def _poses(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Block and goal poses [N, 3]: the benchmark's goal and random goals; blocks drawn
    near the goal (where success is decided), anywhere in the workspace, and with edges
    parallel to the goal's (yaw offsets of k * 90 deg, offsets on the 15 mm lattice of
    the T's corners, so vertices fall on edges and edges on edges)."""
    n = 1000
    goal0 = np.tile(np.asarray(GOAL_POSE), (n, 1))
    goal_rand = np.column_stack([rng.uniform(-0.1, 0.1, (n, 2)), rng.uniform(-np.pi, np.pi, n)])
    blocks, goals = [], []
    for goal in (goal0, goal_rand):
        # Near the goal: offsets of a few mm to a few cm, yaw within ~20 deg.
        scale = rng.choice([0.001, 0.005, 0.02], n)[:, None]
        near = goal + np.column_stack([rng.normal(size=(n, 2)) * scale,
                                       rng.normal(size=n) * 10 * scale[:, 0]])  # fmt: skip
        # Anywhere: most overlap partly or not at all.
        anywhere = np.column_stack(
            [goal[:, :2] + rng.uniform(-0.15, 0.15, (n, 2)), rng.uniform(-np.pi, np.pi, n)]
        )
        # Edges parallel: offsets in the goal's frame on a 15 mm lattice (half of them
        # jittered along one axis only), yaw the goal's plus k * 90 deg.
        lattice = rng.integers(-8, 9, (n, 2)) * 0.015
        lattice[: n // 2, 0] += rng.uniform(-0.015, 0.015, n // 2)
        yaw = goal[:, 2] + rng.integers(0, 4, n) * np.pi / 2
        c, s = np.cos(goal[:, 2]), np.sin(goal[:, 2])
        world = np.column_stack([c * lattice[:, 0] - s * lattice[:, 1],
                                 s * lattice[:, 0] + c * lattice[:, 1]])  # fmt: skip
        parallel = np.column_stack([goal[:, :2] + world, yaw])
        blocks += [near, anywhere, parallel]
        goals += [goal, goal, goal]
    return np.concatenate(blocks), np.concatenate(goals)


def test_coverage_matches_shapely_on_thousands_of_poses(cov_fn):
    block, goal = _poses(np.random.default_rng(0))
    ours = np.asarray(cov_fn(jnp.asarray(block, jnp.float32), jnp.asarray(goal, jnp.float32)))
    # The reference sees the float32 poses ours saw, so only the overlap method differs.
    ref = shapely_coverage(block.astype(np.float32), goal.astype(np.float32))
    err = np.abs(ours - ref)
    assert len(block) == 6000
    # The sample holds every regime: no overlap, partial, and (nearly) full.
    assert np.sum(ref == 0) > 100 and np.sum((ref > 0.05) & (ref < 0.9)) > 1000
    assert np.sum(ref > 0.95) > 500
    assert err.max() < TOL, f"worst error {err.max():.2e} at block {block[err.argmax()]}"


def _interval(lo_a, hi_a, lo_b, hi_b):
    return np.maximum(0.0, np.minimum(hi_a, hi_b) - np.maximum(lo_a, lo_b))


def test_axis_parallel_ts_against_interval_arithmetic(cov_fn):
    # Goal at yaw 0 and a block at yaw 0 shifted by (dx, dy): each rectangle pair
    # overlaps in a box whose sides are the overlaps of their x and y intervals.
    rng = np.random.default_rng(1)
    shift = np.concatenate([rng.integers(-9, 10, (300, 2)) * 0.0075,
                            rng.uniform(-0.13, 0.13, (300, 2))])  # fmt: skip
    r = geometry.RECTS.astype(np.float64)
    ref = np.zeros(len(shift))
    for bx, by, bw, bh in r:
        for gx, gy, gw, gh in r:
            ox = _interval(bx - bw + shift[:, 0], bx + bw + shift[:, 0], gx - gw, gx + gw)
            oy = _interval(by - bh + shift[:, 1], by + bh + shift[:, 1], gy - gh, gy + gh)
            ref += ox * oy
    ref /= geometry.AREA
    block = np.column_stack([shift, np.zeros(len(shift))])
    ours = np.asarray(cov_fn(jnp.asarray(block, jnp.float32), jnp.zeros(3)))
    np.testing.assert_allclose(ours, ref, atol=TOL, rtol=0)


def test_hand_cases_exact(cov_fn):
    goal = jnp.asarray(GOAL_POSE)
    assert float(cov_fn(goal, goal)) == pytest.approx(1.0, abs=1e-6)
    base = jnp.zeros(3)
    # Shifted +10 mm in x: bar (120 - 10) x 30 = 3300 mm^2, stem (30 - 10) x 90 = 1800
    # mm^2 -> 5100 / 6300.
    assert float(cov_fn(base.at[0].set(0.010), base)) == pytest.approx(5100 / 6300, abs=1e-6)
    # Shifted +30 mm in y: the block's bar on the goal's stem (30 x 30 mm), its stem on
    # the goal's stem (30 x 60 mm) -> 2700 / 6300.
    assert float(cov_fn(base.at[1].set(0.030), base)) == pytest.approx(2700 / 6300, abs=1e-6)
    # Rotated by pi about the bar's outer-edge midpoint: the Ts touch along y = 0 only.
    assert float(cov_fn(base.at[2].set(jnp.pi), base)) == pytest.approx(0.0, abs=1e-6)
    # Rotated by +90 deg, (x, y) -> (-y, x): the block's bar spans x [-30, 0], y [-60, 60]
    # mm and its stem x [-120, -30], y [-15, 15]. Bar on bar 30 x 30, bar on the goal's
    # stem 15 x 30, stem on the goal's bar 30 x 15, stem on stem none: 1800 / 6300.
    assert float(cov_fn(base.at[2].set(jnp.pi / 2), base)) == pytest.approx(1800 / 6300, abs=1e-6)


def test_batched_broadcast_and_symmetric(cov_fn):
    rng = np.random.default_rng(2)
    block = jnp.asarray(rng.normal(scale=0.03, size=(2, 5, 3)), jnp.float32)
    goal = jnp.asarray(GOAL_POSE, jnp.float32)
    out = cov_fn(block, goal)
    assert out.shape == (2, 5)
    # One pose at a time gives the same; the overlap of two equal shapes is symmetric.
    one = np.array([[float(cov_fn(b, goal)) for b in row] for row in block])
    np.testing.assert_allclose(out, one, atol=1e-7)
    np.testing.assert_allclose(cov_fn(jnp.broadcast_to(goal, block.shape), block), out,
                               atol=2e-6)  # fmt: skip


def test_gradient_matches_finite_differences(cov_fn):
    # Partial overlaps of general position (no vertex on an edge): coverage is smooth.
    goal = jnp.asarray(GOAL_POSE)
    grad = jax.jit(jax.grad(geometry.coverage))
    for pose in ([0.012, -0.007, 0.9], [-0.02, 0.03, 0.5], [0.004, 0.002, 0.8]):
        pose = np.asarray(pose)
        g = np.asarray(grad(jnp.asarray(pose, jnp.float32), goal))
        fd = []
        for i, h in enumerate((1e-4, 1e-4, 1e-3)):
            step = np.zeros(3)
            step[i] = h
            hi = shapely_coverage((pose + step)[None], np.asarray(GOAL_POSE)[None])[0]
            lo = shapely_coverage((pose - step)[None], np.asarray(GOAL_POSE)[None])[0]
            fd.append((hi - lo) / (2 * h))
        np.testing.assert_allclose(g, fd, rtol=0.02, atol=0.02)


def test_grid_coverage_is_what_it_was(cov_fn):
    # The kept grid method stays within its cell size's error of the exact one near
    # the goal, and differs from it (so outputs of the two are told apart).
    rng = np.random.default_rng(3)
    goal = np.asarray(GOAL_POSE)
    block = goal + np.column_stack([rng.normal(size=(200, 2)) * 0.01,
                                    rng.normal(size=200) * 0.1])  # fmt: skip
    exact = np.asarray(cov_fn(jnp.asarray(block, jnp.float32), jnp.asarray(goal)))
    grid = np.asarray(geometry.coverage_grid(jnp.asarray(block, jnp.float32), jnp.asarray(goal)))
    err = np.abs(grid - exact)
    assert err.max() < 0.05 and err.max() > TOL
