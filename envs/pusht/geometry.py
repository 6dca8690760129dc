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
    # The norm of the outside part, with a zero (not NaN) gradient where that part is
    # zero, i.e. inside a box: the same values as jnp.linalg.norm.
    sq = jnp.sum(jnp.maximum(q, 0.0) ** 2, -1)
    outside = jnp.where(sq > 0, jnp.sqrt(jnp.where(sq > 0, sq, 1.0)), 0.0)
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


# 2.5 mm cells: 48x12 + 12x36 = 1008 points.
COVERAGE_GRID = _coverage_grid(0.0025)


def coverage_grid(block_pose: jax.Array, goal_pose: jax.Array) -> jax.Array:
    """The earlier, approximate coverage: the goal's area sampled on a 2.5 mm grid of
    equal-area cells, a cell counting when its centre lies inside the block. Kept to
    compare against ``coverage``; outputs made with it lack ``COVERAGE_METHOD``.

    Args:
      block_pose: [..., 3] (x, y, yaw) of the block.
      goal_pose: [..., 3] (x, y, yaw) of the goal.

    Returns:
      [...] fraction of the grid's cells inside the block, in [0, 1].
    """
    grid = jnp.asarray(COVERAGE_GRID)
    world = to_world(goal_pose, jnp.broadcast_to(grid, goal_pose.shape[:-1] + grid.shape))
    return jnp.mean(inside(to_local(block_pose, world)).astype(jnp.float32), -1)


# -- exact coverage ------------------------------------------------------------------

# Recorded in evaluation outputs and demo stores beside their coverage figures, so
# figures of different methods are never set side by side ("grid-2.5mm" was the
# earlier cell sampling; outputs without the field are of that method).
COVERAGE_METHOD = "exact-polygon-v1"
# Vertices of a rectangle of half sizes (1, 1), counter-clockwise.
_UNIT_CORNERS = np.array([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]], np.float32)
# A convex quadrilateral clipped by the four sides of a rectangle keeps at most 4 + 4
# vertices (each clipping line adds at most one).
_MAX_VERTS = 8


def _clip_half_plane(
    verts: jax.Array, count: jax.Array, axis: int, sign: float, offset: jax.Array
) -> tuple[jax.Array, jax.Array]:
    """One Sutherland-Hodgman pass: the polygon ``verts[:count]`` [K, 2] (in order) cut
    to the closed half-plane ``sign * p[axis] <= offset``; the result padded to K slots."""
    k = verts.shape[0]
    idx = jnp.arange(k)
    nxt_idx = jnp.where(idx + 1 < count, idx + 1, 0)
    nxt = verts[nxt_idx]
    f_cur = offset - sign * verts[:, axis]  # >= 0 inside
    f_nxt = offset - sign * nxt[:, axis]
    valid = idx < count
    in_cur, in_nxt = f_cur >= 0, f_nxt >= 0
    cross = valid & (in_cur != in_nxt)
    denom = jnp.where(cross, f_cur - f_nxt, 1.0)  # non-zero where it crosses
    t = jnp.where(cross, f_cur / denom, 0.0)
    hit = verts + t[:, None] * (nxt - verts)
    # Each edge emits its start (if inside) and then its crossing (if any), in order.
    emit = jnp.stack([valid & in_cur, cross], 1).reshape(-1)
    pts = jnp.stack([verts, hit], 1).reshape(-1, 2)
    # Compacted by one-hot selection rather than a scatter (dense and cheap at these
    # sizes on every backend); a masked sum, not a matmul, which a GPU may round to TF32.
    slot = jnp.where(emit, jnp.cumsum(emit) - 1, -1)
    pick = slot[None, :] == idx[:, None]  # [K, 2K]
    out = jnp.sum(jnp.where(pick[..., None], pts[None], 0.0), axis=1)
    return out, jnp.minimum(jnp.sum(emit), k)


def _polygon_area(verts: jax.Array, count: jax.Array) -> jax.Array:
    """Shoelace area of the counter-clockwise polygon ``verts[:count]``."""
    idx = jnp.arange(verts.shape[0])
    nxt = verts[jnp.where(idx + 1 < count, idx + 1, 0)]
    cross = verts[:, 0] * nxt[:, 1] - verts[:, 1] * nxt[:, 0]
    return 0.5 * jnp.sum(jnp.where(idx < count, cross, 0.0))


def _box_overlap(quad: jax.Array, half: jax.Array) -> jax.Array:
    """Area of the convex quadrilateral ``quad`` [4, 2] (counter-clockwise) inside the
    axis-aligned box [-half, half] (``half`` [2]), by Sutherland-Hodgman clipping."""
    verts = jnp.zeros((_MAX_VERTS, 2), quad.dtype).at[:4].set(quad)
    count = jnp.asarray(4)
    for axis in range(2):
        for sign in (1.0, -1.0):
            verts, count = _clip_half_plane(verts, count, axis, sign, half[axis])
    return _polygon_area(verts, count)


def _rotate(yaw: jax.Array, xy: jax.Array) -> jax.Array:
    """Points [..., 2] rotated by ``yaw``, elementwise (``rot2``'s einsum is a matmul,
    which a GPU may round to TF32: about 1e-4 m here, 1e-2 of the coverage)."""
    c, s = jnp.cos(yaw), jnp.sin(yaw)
    return jnp.stack([c * xy[..., 0] - s * xy[..., 1], s * xy[..., 0] + c * xy[..., 1]], -1)


def _overlap_area(block_pose: jax.Array, goal_pose: jax.Array) -> jax.Array:
    """Area [m^2] of the block T inside the goal T, for one pair of poses [3]."""
    # The block in the goal's frame: small coordinates keep float32 rounding small.
    rel_pos = _rotate(-goal_pose[2], block_pose[:2] - goal_pose[:2])
    rects = jnp.asarray(RECTS)
    corners = rects[:, None, :2] + rects[:, None, 2:] * jnp.asarray(_UNIT_CORNERS)  # [2, 4, 2]
    block = _rotate(block_pose[2] - goal_pose[2], corners) + rel_pos  # [2, 4, 2]
    # The two rectangles of a T share only an edge (no area), so the overlap of the
    # unions is the sum of the four rectangle-rectangle overlaps: the inclusion-
    # exclusion terms of intersections within one T all have zero area.
    total = jnp.zeros((), block.dtype)
    for i in range(2):
        for j in range(2):
            total = total + _box_overlap(block[i] - rects[j, :2], rects[j, 2:])
    return total


def coverage(block_pose: jax.Array, goal_pose: jax.Array) -> jax.Array:
    """Fraction of the goal T's area covered by the block T (the benchmark's coverage).

    Exact up to float rounding (``COVERAGE_METHOD``): each rectangle of the block,
    seen in the goal's frame, is clipped to each rectangle of the goal
    (Sutherland-Hodgman) and the four areas add up. Batched over leading axes,
    jit-able, and differentiable in both poses wherever no vertex of one T lies on
    an edge line of the other. No matmuls: a GPU's TF32 rounding cannot reach it.

    Args:
      block_pose: [..., 3] (x, y, yaw) of the block.
      goal_pose: [..., 3] (x, y, yaw) of the goal.

    Returns:
      [...] overlap area / T area, in [0, 1].
    """
    overlap = jnp.vectorize(_overlap_area, signature="(3),(3)->()")
    return jnp.clip(overlap(block_pose, goal_pose) / AREA, 0.0, 1.0)
