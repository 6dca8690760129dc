"""gym-pusht's look: its pygame drawing of Push-T, rasterised in JAX.

gym-pusht (0.1.8) draws each frame on a 512 x 512 pygame surface, one pixel per
pymunk unit (1 mm here), y down the image: white ground, the goal T filled
LightGreen, the block's two rectangles filled 1.2 x LightSlateGray with a 2 px
LightSlateGray outline, the agent a RoyalBlue disc of radius 15 with a lighter
disc of radius 11, and the four LightGray walls (fat segments of radius 2 at 5 and
506 px), in that order; then ``cv2.resize`` (bilinear) brings it to 96 x 96.

This module draws the same picture without pygame: each output pixel needs only
the 2 x 2 source pixels cv2's bilinear taps read, so the 512-px canvas is evaluated
at those (2H x 2W points, a few polygon tests each) and blended with cv2's
fixed-point weights. It runs batched and jitted on the device like the rest of the
env. Not drawn: the short red segments pymunk's debug drawing puts at contact
points while the agent touches the block (a handful of 512-px pixels).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from envs.pusht import geometry

WINDOW = 512  # gym-pusht's canvas, px
SCALE = 1000.0  # px per metre (1 px = 1 mm)
CENTRE = 256.0  # px of our origin
AGENT_RADIUS = 15  # px, gym-pusht's circle
AGENT_INNER = 11  # px, its lighter centre (radius - 4)
OUTLINE = 2.0  # px, half width of the block's outline and of the walls

# pygame.Color names gym-pusht uses; "light" ones are pymunk_override.light_color:
# min(1.2 x colour, 255), rounded by pygame.
WHITE = (255, 255, 255)
LIGHT_GREEN = (144, 238, 144)  # the goal
SLATE = (119, 136, 153)  # LightSlateGray: the block's outline
SLATE_LIGHT = (143, 163, 184)  # the block's fill
ROYAL_BLUE = (65, 105, 225)  # the agent's rim
ROYAL_BLUE_LIGHT = (78, 126, 255)  # the agent's centre
LIGHT_GRAY = (211, 211, 211)  # the walls
# pygame 2's filled circle of integer radius r about integer centre (cx, cy): row
# cy + j and row cy - 1 - j (j = 0 .. r - 1) hold the pixels cx - k[j] .. cx + k[j] - 1
# (its midpoint algorithm, read off pygame 2.6; tests/test_pusht_gym_look.py checks it).
CIRCLE_SPANS = {
    2: (2, 1),
    11: (11, 11, 11, 10, 10, 9, 8, 8, 6, 5, 3),
    15: (15, 15, 15, 14, 14, 14, 13, 13, 12, 11, 10, 9, 8, 6, 3),
}
# The walls' segments (px), pymunk's order.
WALLS = np.array(
    [[(5, 506), (5, 5)], [(5, 5), (506, 5)], [(506, 5), (506, 506)], [(5, 506), (506, 506)]],
    np.float32,
)


def to_pixels(xy: jax.Array) -> jax.Array:
    """Our table-frame points [..., 2] (m) in gym-pusht's pymunk/pixel frame."""
    return CENTRE + SCALE * xy


def from_pixels(px: jax.Array) -> jax.Array:
    """gym-pusht's pixel-frame points [..., 2] in our table frame (m)."""
    return (px - CENTRE) / SCALE


def block_corners_px(pose: jax.Array) -> jax.Array:
    """The T's two rectangles [2, 4, 2] at our pose [3], in pixels, rounded to integers
    as ``pymunk.pygame_util.to_pygame`` rounds each vertex."""
    r = jnp.asarray(geometry.RECTS)
    sx = jnp.asarray([-1.0, 1.0, 1.0, -1.0])
    sy = jnp.asarray([-1.0, -1.0, 1.0, 1.0])
    local = jnp.stack(
        [r[:, None, 0] + sx * r[:, None, 2], r[:, None, 1] + sy * r[:, None, 3]], -1
    )  # [2, 4, 2], in order around each rectangle
    world = geometry.to_world(pose, local.reshape(8, 2)).reshape(2, 4, 2)
    return jnp.round(to_pixels(world))


def resize_taps(n_out: int, n_in: int = WINDOW) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """cv2.resize's INTER_LINEAR taps along one axis: source indices ``i0``, ``i1`` [n_out]
    and fixed-point weights ``w0`` [n_out] of ``i0`` (out of 2048; ``i1`` gets the rest)."""
    s = (np.arange(n_out) + 0.5) * (n_in / n_out) - 0.5
    i0 = np.floor(s).astype(np.int64)
    f = s - i0
    f = np.where(i0 < 0, 0.0, f)
    i0 = np.maximum(i0, 0)
    f = np.where(i0 >= n_in - 1, 0.0, f)
    i0 = np.minimum(i0, n_in - 1)
    i1 = np.minimum(i0 + 1, n_in - 1)
    w0 = np.rint((1.0 - f) * 2048).astype(np.int32)
    return i0, i1, w0


def resize_like_cv2(img: jax.Array, height: int, width: int) -> jax.Array:
    """``cv2.resize(img, (width, height))`` (INTER_LINEAR) of a uint8 image [h, w, 3],
    with OpenCV's integer arithmetic (11-bit weights, its rounding)."""
    h, w = img.shape[:2]
    y0, y1, wy = resize_taps(height, h)
    x0, x1, wx = resize_taps(width, w)
    return _blend(img.astype(jnp.int32), (y0, y1, wy), (x0, x1, wx))


def _blend(src: jax.Array, ytaps, xtaps) -> jax.Array:
    """OpenCV's fixed-point bilinear blend of int32 ``src`` [h, w, 3] at the given taps."""
    y0, y1, wy = (jnp.asarray(t) for t in ytaps)
    x0, x1, wx = (jnp.asarray(t) for t in xtaps)
    wx, wy = wx[None, :, None], wy[:, None, None]

    def row(rows):  # horizontal pass: S0 * a0 + S1 * a1, weights out of 2048
        r = src[rows]
        return r[:, x0] * wx + r[:, x1] * (2048 - wx)

    r0, r1 = row(y0), row(y1)
    # Vertical pass as cv2's VResizeLinear<uchar>: ((b0 * (S0 >> 4)) >> 16) +
    # ((b1 * (S1 >> 4)) >> 16) + 2 >> 2.
    out = ((wy * (r0 >> 4)) >> 16) + (((2048 - wy) * (r1 >> 4)) >> 16)
    return jnp.clip((out + 2) >> 2, 0, 255).astype(jnp.uint8)


def _inside_convex(p: jax.Array, quad: jax.Array) -> jax.Array:
    """Whether points [..., 2] lie in the closed convex quadrilateral [4, 2] (either winding)."""
    a, b = quad, jnp.roll(quad, -1, axis=0)
    e = b - a
    rel = p[..., None, :] - a
    cross = e[:, 0] * rel[..., 1] - e[:, 1] * rel[..., 0]
    return jnp.all(cross >= 0, -1) | jnp.all(cross <= 0, -1)


def _in_circle(p: jax.Array, centre: jax.Array, radius: int) -> jax.Array:
    """Whether pixels [..., 2] are in pygame's filled circle of ``radius`` (one of
    ``CIRCLE_SPANS``) about integer centres [..., S, 2] -> [..., S]."""
    d = p[..., None, :] - centre
    j = jnp.where(d[..., 1] >= 0, d[..., 1], -1 - d[..., 1]).astype(jnp.int32)
    spans = jnp.asarray(CIRCLE_SPANS[radius] + (0,))
    k = spans[jnp.clip(j, 0, radius)]
    return (j < radius) & (d[..., 0] >= -k) & (d[..., 0] <= k - 1)


def _fat_segment(p: jax.Array, a: jax.Array, b: jax.Array) -> jax.Array:
    """Whether pixels [..., 2] are on any of pymunk_override's fat segments a -> b [S, 2]
    of radius 2: the band within 2 px of the segment, and pygame circles at its ends."""
    e = b - a
    rel = p[..., None, :] - a
    t = jnp.sum(rel * e, -1) / jnp.maximum(jnp.sum(e * e, -1), 1e-9)
    perp = jnp.linalg.norm(rel - t[..., None] * e, axis=-1)
    band = (t >= 0) & (t <= 1) & (perp <= OUTLINE)
    ends = _in_circle(p, a, 2) | _in_circle(p, b, 2)
    return jnp.any(band | ends, -1)


def paint(px: jax.Array, block_pose: jax.Array, tool_pos: jax.Array) -> jax.Array:
    """gym-pusht's 512-px canvas at pixel centres ``px`` [..., 2] (integer pygame
    coordinates, x then y) for our block pose [3] and tool position [2] (m): int32 RGB
    [..., 3], painted in gym-pusht's order (goal, block, agent, walls)."""
    goal_mask, wall_mask = _static_masks(px)
    colour = _ground(goal_mask)
    colour = _paint_agent(_paint_block(colour, px, block_pose), px, tool_pos)
    return _over(colour, wall_mask, LIGHT_GRAY)


def _over(colour: jax.Array, mask: jax.Array, rgb: tuple[int, int, int]) -> jax.Array:
    return jnp.where(mask[..., None], jnp.asarray(rgb, jnp.int32), colour)


def _ground(goal_mask: jax.Array) -> jax.Array:
    """White, with the goal T in LightGreen."""
    white = jnp.broadcast_to(jnp.asarray(WHITE, jnp.int32), goal_mask.shape + (3,))
    return _over(white, goal_mask, LIGHT_GREEN)


def _paint_block(colour: jax.Array, px: jax.Array, block_pose: jax.Array) -> jax.Array:
    """pymunk_override.draw_polygon for each rectangle: light fill, then a 2 px outline."""
    for quad in block_corners_px(block_pose):
        colour = _over(colour, _inside_convex(px, quad), SLATE_LIGHT)
        colour = _over(colour, _fat_segment(px, quad, jnp.roll(quad, -1, axis=0)), SLATE)
    return colour


def _paint_agent(colour: jax.Array, px: jax.Array, tool_pos: jax.Array) -> jax.Array:
    """pymunk_override.draw_circle: the RoyalBlue disc, then its lighter centre."""
    c = jnp.round(to_pixels(tool_pos))[None]
    colour = _over(colour, _in_circle(px, c, AGENT_RADIUS)[..., 0], ROYAL_BLUE)
    return _over(colour, _in_circle(px, c, AGENT_INNER)[..., 0], ROYAL_BLUE_LIGHT)


def _static_masks(px: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Where the goal T and the walls are drawn at pixels ``px`` [..., 2]."""
    goal = block_corners_px(jnp.asarray((0.0, 0.0, np.pi / 4), jnp.float32))
    walls = jnp.asarray(WALLS)
    return (
        _inside_convex(px, goal[0]) | _inside_convex(px, goal[1]),
        _fat_segment(px, walls[:, 0], walls[:, 1]),
    )


# Half sides (px) of the windows the moving shapes are painted in: every pixel the
# block can touch lies within its reach of its centroid (79.3 px), the outline (2 px)
# and the vertices' rounding (1 px); the agent's within its radius and the rounding.
BLOCK_REACH = 1000 * geometry.RADIUS + OUTLINE + 2.0
AGENT_REACH = AGENT_RADIUS + 2.0


def _window_size(coords: np.ndarray, half: float) -> int:
    """The most of the sorted ``coords`` any interval of length 2 * ``half`` holds."""
    ends = np.searchsorted(coords, coords + 2 * half, side="right")
    return int(np.max(ends - np.arange(len(coords))))


def _paint_window(canvas, xs, ys, centre, half, paint_fn):
    """Paints ``paint_fn(colour, px)`` into the window of ``canvas`` [len(ys), len(xs), 3]
    that holds the pixels within ``half`` of ``centre`` (px), leaving the rest as is."""
    nx, ny = _window_size(xs, half), _window_size(ys, half)
    jx, jy = jnp.asarray(xs, jnp.float32), jnp.asarray(ys, jnp.float32)
    sx = jnp.clip(jnp.searchsorted(jx, centre[0] - half), 0, len(xs) - nx)
    sy = jnp.clip(jnp.searchsorted(jy, centre[1] - half), 0, len(ys) - ny)
    wx, wy = jax.lax.dynamic_slice(jx, (sx,), (nx,)), jax.lax.dynamic_slice(jy, (sy,), (ny,))
    px = jnp.stack(jnp.meshgrid(wx, wy, indexing="xy"), -1)
    window = jax.lax.dynamic_slice(canvas, (sy, sx, 0), (ny, nx, 3))
    return jax.lax.dynamic_update_slice(canvas, paint_fn(window, px), (sy, sx, 0))


def draw(block_pose: jax.Array, tool_pos: jax.Array, height: int, width: int) -> jax.Array:
    """gym-pusht's observation frame [height, width, 3] uint8 for our block pose [3] and
    tool position [2] (m): the 512-px canvas as pygame paints it, resized as cv2 does,
    evaluated only at the source pixels the resize reads. The goal and walls are
    constants of the program; the block and the agent are painted only in windows
    around them (``paint`` over the whole canvas gives the same frame)."""
    y0, y1, wy = resize_taps(height)
    x0, x1, wx = resize_taps(width)
    ys, yinv = np.unique(np.concatenate([y0, y1]), return_inverse=True)
    xs, xinv = np.unique(np.concatenate([x0, x1]), return_inverse=True)
    grid = np.stack(np.meshgrid(xs, ys, indexing="xy"), -1).astype(np.float32)
    with jax.ensure_compile_time_eval():
        goal_mask, wall_mask = _static_masks(jnp.asarray(grid))
        canvas = _ground(goal_mask)
    centroid = to_pixels(geometry.centroid(block_pose))
    canvas = _paint_window(
        canvas, xs, ys, centroid, BLOCK_REACH, lambda c, p: _paint_block(c, p, block_pose)
    )
    canvas = _paint_window(
        canvas, xs, ys, jnp.round(to_pixels(tool_pos)), AGENT_REACH,
        lambda c, p: _paint_agent(c, p, tool_pos),
    )  # fmt: skip
    canvas = _over(canvas, wall_mask, LIGHT_GRAY)  # [len(ys), len(xs), 3]
    return _blend(canvas, (yinv[:height], yinv[height:], wy), (xinv[:width], xinv[width:], wx))
