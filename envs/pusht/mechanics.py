"""gym-pusht's mechanics (pymunk / Chipmunk 7) for the Push-T block, in JAX.

gym-pusht (0.1.8) steps a pymunk space at 100 Hz, ten steps per 10 Hz action:

- the agent is a KINEMATIC circle (radius 15 px) under the PD law
  ``v += (k_p (target - x) + k_v (0 - v)) dt`` with ``k_p, k_v = 100, 20``; the
  block cannot push it back;
- the block is a dynamic body of mass 1 and moment 3000 px^2 (``body.moment``,
  twice ``moment_for_poly`` of the bar about the T's origin) about its centre of
  gravity, the mean of the two rectangles' centroids, (0, 45) px down the stem;
- all shapes have friction 0 and elasticity 0;
- the space's damping 0 clears the block's velocity at every step before the
  contact solve (``v = v * damping**dt``), so the block moves only while pushed.

One Chipmunk step (``cpSpaceStep``) integrates positions with the velocities
(plus the position-correction "bias" velocities) of the previous solve, detects
contacts at the new positions, clears the block's velocity, and runs 10
sequential-impulse iterations over the contacts, the normal impulse and the bias
impulse each accumulated and clamped at 0 (Catto's sequential impulses; Chipmunk's
``cpArbiterApplyImpulse``). The bias velocity is ``-beta min(0, dist + slop) / dt``
with slop 0.1 px and ``beta = 1 - (1 - 0.1)^(60 dt)`` (Chipmunk's defaults).
``step_substep`` below does exactly that for the circle against the T's two boxes,
in metres (1 px = 1 mm). Chipmunk's warm start (last step's impulses applied
first) only changes where the iterations start; it is left out.

The state between steps is the tool's position and velocity, the block's pose and
its pending velocity: the velocity (plus bias velocity) of the last solve, which
the next step's position update consumes.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from envs.pusht import geometry

K_P = 100.0  # gym-pusht's PD gains on the agent (1/s^2, 1/s)
K_V = 20.0
DT = 0.01  # gym-pusht's physics step (s)
TOOL_RADIUS = 0.015  # the agent's circle, 15 px
# Centre of gravity in the T frame: mean of the bar's (0, 15) and the stem's (0, 75) px.
COG = np.array([0.0, 0.045], np.float32)
# Moment of inertia over mass about the CoG: 3000 px^2 per unit mass, in m^2.
INERTIA_PER_MASS = 3000.0e-6
SLOP = 0.1e-3  # Chipmunk's collision_slop, 0.1 px
BIAS_COEF = 1.0 - (1.0 - 0.1) ** (60.0 * DT)  # 1 - collision_bias**dt, collision_bias = 0.9**60
ITERATIONS = 10  # pymunk Space.iterations


def _box_contact(q: jax.Array, half: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Contact of a circle centred at ``q`` [2] (box frame) with a box of half sides ``half``.

    Returns the closest point on the box boundary [2], the unit normal from the
    circle towards the box [2], and the signed gap between circle and box (< 0: overlap).
    """
    outside = jnp.any(jnp.abs(q) > half)
    closest_out = jnp.clip(q, -half, half)
    d = closest_out - q
    dist_out = jnp.linalg.norm(d)
    n_out = d / jnp.maximum(dist_out, 1e-12)
    # Centre inside: leave through the nearest face.
    depth = half - jnp.abs(q)
    k = jnp.argmin(depth)
    sign = jnp.where(q[k] >= 0, 1.0, -1.0)
    closest_in = q.at[k].set(sign * half[k])
    n_in = jnp.zeros(2).at[k].set(-sign)
    closest = jnp.where(outside, closest_out, closest_in)
    normal = jnp.where(outside, n_out, n_in)
    gap = jnp.where(outside, dist_out, -depth[k]) - TOOL_RADIUS
    return closest, normal, gap


def contacts(block_pose: jax.Array, tool: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Tool-block contacts, one per box of the T (bar, stem), in the table frame.

    Returns arms ``r`` [2, 2] from the block's CoG to the contact points, normals [2, 2]
    from tool to block, and gaps [2] (a contact exists where the gap is < 0).
    """
    rot = geometry.rot2(block_pose[2])
    q = rot.T @ (tool - block_pose[:2])
    rects = jnp.asarray(geometry.RECTS)
    closest, normal, gap = jax.vmap(lambda rect: _box_contact(q - rect[:2], rect[2:]))(rects)
    closest = closest + rects[:, :2]
    arm = (closest - jnp.asarray(COG)) @ rot.T
    return arm, normal @ rot.T, gap


def _cross(a: jax.Array, b: jax.Array) -> jax.Array:
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def solve(arm: jax.Array, normal: jax.Array, gap: jax.Array, tool_vel: jax.Array) -> jax.Array:
    """The block's CoG twist (vx, vy, w) [3] after the contact solve, bias included.

    The block starts at rest (damping 0); ``ITERATIONS`` Gauss-Seidel sweeps over the
    contacts apply clamped accumulated normal impulses until the relative normal
    velocity is >= 0, and separately bias impulses towards the correction velocity.
    """
    active = gap < 0.0
    rn = _cross(arm, normal)
    inv_mass = 1.0 + rn**2 / INERTIA_PER_MASS  # per unit mass; the tool is kinematic
    n_mass = jnp.where(active, 1.0 / inv_mass, 0.0)
    bias = -BIAS_COEF * jnp.minimum(0.0, gap + SLOP) / DT

    def apply(tw, j, i):
        return tw + j * jnp.concatenate([normal[i], (rn[i] / INERTIA_PER_MASS)[None]])

    def sweep_body(carry, _):
        tw, tb, acc, acc_b = carry
        for i in range(2):
            vrn = (tw[:2] + tw[2] * jnp.stack([-arm[i, 1], arm[i, 0]]) - tool_vel) @ normal[i]
            new = jnp.maximum(acc[i] - vrn * n_mass[i], 0.0)
            tw = apply(tw, new - acc[i], i)
            acc = acc.at[i].set(new)
            vbn = (tb[:2] + tb[2] * jnp.stack([-arm[i, 1], arm[i, 0]])) @ normal[i]
            new_b = jnp.maximum(acc_b[i] + (bias[i] - vbn) * n_mass[i], 0.0)
            tb = apply(tb, new_b - acc_b[i], i)
            acc_b = acc_b.at[i].set(new_b)
        return (tw, tb, acc, acc_b), None

    zeros3, zeros2 = jnp.zeros(3), jnp.zeros(2)
    (tw, tb, _, _), _ = jax.lax.scan(
        sweep_body, (zeros3, zeros3, zeros2, zeros2), None, length=ITERATIONS
    )
    return tw + tb


def cog_world(block_pose: jax.Array) -> jax.Array:
    """The block's centre of gravity [2] in the table frame."""
    return block_pose[:2] + geometry.rot2(block_pose[2]) @ jnp.asarray(COG)


def step_substep(
    block_pose: jax.Array,
    block_twist: jax.Array,
    tool: jax.Array,
    tool_vel: jax.Array,
    target: jax.Array,
) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array]:
    """One 10 ms gym-pusht step: PD on the tool, position update, contact solve.

    Args:
      block_pose: (x, y, yaw) [3] of the T frame.
      block_twist: pending CoG twist (vx, vy, w) [3] of the previous solve.
      tool: tool position [2]; tool_vel: its velocity [2]; target: its PD target [2].

    Returns:
      The new block pose, pending block twist, tool position and tool velocity.
    """
    tool_vel = tool_vel + (K_P * (target - tool) - K_V * tool_vel) * DT
    tool = tool + tool_vel * DT
    # Rotate about the CoG: the CoG moves with the twist, the frame turns by w dt.
    cog = cog_world(block_pose) + block_twist[:2] * DT
    yaw = block_pose[2] + block_twist[2] * DT
    origin = cog - geometry.rot2(yaw) @ jnp.asarray(COG)
    block_pose = jnp.concatenate([origin, yaw[None]])
    block_twist = solve(*contacts(block_pose, tool), tool_vel)
    return block_pose, block_twist, tool, tool_vel
