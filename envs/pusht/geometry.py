"""Geometry of the Push-T block, shared by the env, its expert and its metrics.

The T is the Push-T benchmark's (pymunk ``add_tee`` with scale 30 px, length 4)
at 1 px = 1 mm: a bar of 120 x 30 mm and a stem of 30 x 90 mm. Its frame has the
origin at the middle of the bar's outer edge, the stem along +y:

    bar:  x in [-0.060, 0.060], y in [0.000, 0.030]
    stem: x in [-0.015, 0.015], y in [0.030, 0.120]

A pose is (x, y, yaw) of that frame in the table plane, as in the benchmark.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

# Rectangles of the T in its own frame: (centre x, centre y, half width, half height).
RECTS = np.array(
    [
        [0.0, 0.015, 0.060, 0.015],  # bar
        [0.0, 0.075, 0.015, 0.045],  # stem
    ],
    dtype=np.float32,
)
BAR_AREA = 0.120 * 0.030
STEM_AREA = 0.030 * 0.090
AREA = BAR_AREA + STEM_AREA
# Area centroid in the T frame: y = (3600 * 15 + 2700 * 75) / 6300 mm.
CENTROID = np.array([0.0, (BAR_AREA * 0.015 + STEM_AREA * 0.075) / AREA], dtype=np.float32)
# Polar radius of gyration about the centroid (uniform density), used by the
# expert's quasi-static pushing model: rho^2 = sum_i A_i (w_i^2 + h_i^2) / 12 + A_i d_i^2.
RHO = float(
    np.sqrt(
        (
            BAR_AREA * ((0.120**2 + 0.030**2) / 12 + (0.015 - CENTROID[1]) ** 2)
            + STEM_AREA * ((0.030**2 + 0.090**2) / 12 + (0.075 - CENTROID[1]) ** 2)
        )
        / AREA
    )
)
# Farthest point of the T from its centroid (stem bottom corners).
RADIUS = float(np.hypot(0.015, 0.120 - CENTROID[1]))


def rot2(yaw: jax.Array) -> jax.Array:
    """Planar rotation matrices [..., 2, 2] for yaw angles [...]."""
    c, s = jnp.cos(yaw), jnp.sin(yaw)
    return jnp.stack([jnp.stack([c, -s], -1), jnp.stack([s, c], -1)], -2)


def to_world(pose: jax.Array, pts: jax.Array) -> jax.Array:
    """Maps points [..., N, 2] from the T frame at ``pose`` [..., 3] to the table frame."""
    return jnp.einsum("...ij,...nj->...ni", rot2(pose[..., 2]), pts) + pose[..., None, :2]


def to_local(pose: jax.Array, pts: jax.Array) -> jax.Array:
    """Maps table-frame points [..., N, 2] into the T frame at ``pose`` [..., 3]."""
    return jnp.einsum("...ji,...nj->...ni", rot2(pose[..., 2]), pts - pose[..., None, :2])


def centroid(pose: jax.Array) -> jax.Array:
    """Table-frame position [..., 2] of the T's area centroid at ``pose`` [..., 3]."""
    c = jnp.broadcast_to(jnp.asarray(CENTROID), pose.shape[:-1] + (1, 2))
    return to_world(pose, c)[..., 0, :]


def inside(local_pts: jax.Array) -> jax.Array:
    """Whether T-frame points [..., N, 2] lie inside the T (closed set) -> [..., N] bool."""
    r = jnp.asarray(RECTS)
    d = jnp.abs(local_pts[..., None, :] - r[:, :2]) <= r[:, 2:] + 1e-9
    return jnp.any(jnp.all(d, -1), -1)


def signed_distance(local_pts: jax.Array) -> jax.Array:
    """Signed distance [..., N] from T-frame points [..., N, 2] to the T's outline.

    Exact for points outside (distance to the union is the min over the two
    boxes); inside it is the max of the per-box signed distances, which is the
    exact depth for the union of two boxes that only share an edge.
    """
    r = jnp.asarray(RECTS)
    q = jnp.abs(local_pts[..., None, :] - r[:, :2]) - r[:, 2:]
    outside = jnp.linalg.norm(jnp.maximum(q, 0.0), axis=-1)
    in_depth = jnp.minimum(jnp.max(q, -1), 0.0)
    per_box = outside + in_depth
    return jnp.min(per_box, -1)


def _coverage_grid(spacing: float) -> np.ndarray:
    """Cell centres of a regular grid over the T (T frame), [N, 2]."""
    pts = []
    for cx, cy, hw, hh in RECTS:
        nx, ny = round(2 * hw / spacing), round(2 * hh / spacing)
        xs = cx - hw + (np.arange(nx) + 0.5) * (2 * hw / nx)
        ys = cy - hh + (np.arange(ny) + 0.5) * (2 * hh / ny)
        pts.append(np.stack(np.meshgrid(xs, ys, indexing="ij"), -1).reshape(-1, 2))
    return np.concatenate(pts).astype(np.float32)


# 2.5 mm cells: 48x12 + 12x36 = 1008 points; error of the overlap area < 1 %.
COVERAGE_GRID = _coverage_grid(0.0025)


def coverage(block_pose: jax.Array, goal_pose: jax.Array) -> jax.Array:
    """Fraction of the goal T's area covered by the block T (the benchmark's coverage).

    The goal's area is sampled on a regular grid of equal-area cells; a cell
    counts when its centre lies inside the block.

    Args:
      block_pose: [..., 3] (x, y, yaw) of the block.
      goal_pose: [..., 3] (x, y, yaw) of the goal.

    Returns:
      [...] overlap area / T area, in [0, 1].
    """
    grid = jnp.asarray(COVERAGE_GRID)
    world = to_world(goal_pose, jnp.broadcast_to(grid, goal_pose.shape[:-1] + grid.shape))
    return jnp.mean(inside(to_local(block_pose, world)).astype(jnp.float32), -1)
