"""A jit-able scripted pushing expert for Push-T.

A memoryless feedback law over the current state (block pose, tool position):

1. Desired block twist: ``xi* = (p*_c - p_c, rho * wrap(yaw* - yaw))``, the
   centroid's position error and the yaw error scaled by the T's polar radius
   of gyration ``rho`` so that both are in metres.
2. Candidate pushes: points ``c`` on the T's outline with inward push directions
   ``u``, chosen where the round tip fits (not in the concave corners). Under the
   quasi-static pushing model with an ellipsoidal limit surface (Goyal et al.;
   Lynch et al.), a push along ``u`` at ``r = c - p_c`` moves the block with
   twist proportional to ``(u, (r x u) / rho)``. Each candidate scores its
   cosine with ``xi*`` minus a travel cost for reaching its pre-push point; the
   engaged push costs nothing to reach, which keeps the choice steady.
3. Motion: if the tip sits in the chosen push's approach corridor it pushes
   (target a little beyond the contact, deeper for larger errors); otherwise it
   backs away from the block and goes round it on a safe circle to the start of
   the corridor. Once the block is well inside the success margin it lets go.

No state is kept between calls, so ``expert(state, key)`` is a pure function
that vmaps over environments and runs inside one jitted rollout.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
from brax.envs.base import State

from envs.pusht import geometry
from mjxrobust.metrics import wrap_angle

TOOL_RADIUS = 0.015
WORKSPACE = 0.256  # half side of the square the tool can reach


def _candidates() -> tuple[np.ndarray, np.ndarray]:
    """Contact points [K, 2] and inward push directions [K, 2] in the T frame."""
    r = TOOL_RADIUS
    pts, dirs = [], []

    def add(points, direction):
        for p in points:
            pts.append(p)
            dirs.append(direction)

    # Outer edge of the bar (y = 0), pushing +y.
    add([(x, 0.0) for x in np.linspace(-0.05, 0.05, 7)], (0.0, 1.0))
    # Bar ends, pushing inwards along x.
    add([(0.06, y) for y in (0.008, 0.022)], (-1.0, 0.0))
    add([(-0.06, y) for y in (0.008, 0.022)], (1.0, 0.0))
    # Inner edge of the bar (y = 0.03) beside the stem, pushing -y; the tip must
    # clear the stem, so |x| >= 0.015 + r, plus room for drifting in the corridor.
    add([(x, 0.03) for x in (0.015 + r + 0.01, 0.053)], (0.0, -1.0))
    add([(-x, 0.03) for x in (0.015 + r + 0.01, 0.053)], (0.0, -1.0))
    # Stem sides, pushing inwards; the tip must clear the bar, so y >= 0.03 + r.
    ys = np.linspace(0.03 + r + 0.01, 0.114, 4)
    add([(0.015, y) for y in ys], (-1.0, 0.0))
    add([(-0.015, y) for y in ys], (1.0, 0.0))
    # End of the stem, pushing -y.
    add([(x, 0.12) for x in (-0.008, 0.0, 0.008)], (0.0, -1.0))
    return np.asarray(pts, np.float32), np.asarray(dirs, np.float32)


CONTACTS, PUSH_DIRS = _candidates()


@dataclasses.dataclass(frozen=True)
class ExpertConfig:
    """Gains and distances of the Push-T expert (metres, seconds, radians).

    Attributes:
      gap: clearance between tip and block at the pre-push point.
      engaged_bonus: score bonus of the push whose corridor the tip is in.
      engaged_min_cos: the bonus needs at least this alignment with the wanted twist.
      travel_cost: score lost per metre the tip must travel to a pre-push point.
      corridor_width: lateral tolerance for pushing along a chosen line.
      max_step: largest move of the position target per control step.
      push_gain: push depth per metre of twist error.
      push_min: smallest push depth beyond the contact.
      push_max: largest push depth beyond the contact.
      done_pos: position error under which the expert lets go.
      done_rot: yaw error under which the expert lets go.
      noise_std: std of Gaussian noise added to the target (diverse demos).
    """

    gap: float = 0.012
    engaged_bonus: float = 0.3
    engaged_min_cos: float = 0.3
    travel_cost: float = 1.0
    corridor_width: float = 0.008
    max_step: float = 0.04
    push_gain: float = 0.25
    push_min: float = 0.015
    push_max: float = 0.03
    done_pos: float = 0.006
    done_rot: float = float(np.deg2rad(3.0))
    noise_std: float = 0.0


def make_expert(goal_pose, config: ExpertConfig | None = None):
    """Builds ``expert(state, key) -> action`` for Push-T.

    Args:
      goal_pose: (x, y, yaw) of the goal T.
      config: expert gains; defaults to ``ExpertConfig()``.

    Returns:
      A pure function of a brax ``State`` (unbatched) and a PRNG key giving the
      tool's xy position target [2].
    """
    cfg = config or ExpertConfig()
    goal = jnp.asarray(goal_pose, jnp.float32)

    def expert(state: State, key: jax.Array) -> jax.Array:
        block = state.info["block_pose"]
        tool = state.info["tool_pos"]
        target = expert_target(block, tool, goal, cfg)
        noise = cfg.noise_std * jax.random.normal(key, (2,))
        return target + noise

    return expert


def desired_twist(block: jax.Array, goal: jax.Array) -> jax.Array:
    """xi* = (p*_c - p_c, rho * wrap(yaw* - yaw)) [3] for the T's centroid."""
    dp = geometry.centroid(goal) - geometry.centroid(block)
    dyaw = wrap_angle(goal[2] - block[2])
    return jnp.concatenate([dp, (geometry.RHO * dyaw)[None]])


def push_twists(block: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
    """World contact points [K, 2], push directions [K, 2], unit predicted twists [K, 3]."""
    c_world = geometry.to_world(block, jnp.asarray(CONTACTS))
    u_world = jnp.asarray(PUSH_DIRS) @ geometry.rot2(block[2]).T
    centroid = geometry.centroid(block)
    r = c_world - centroid
    moment = r[:, 0] * u_world[:, 1] - r[:, 1] * u_world[:, 0]
    twist = jnp.concatenate([u_world, (moment / geometry.RHO)[:, None]], -1)
    return c_world, u_world, twist / jnp.linalg.norm(twist, axis=-1, keepdims=True)


def _step_towards(tool: jax.Array, target: jax.Array, max_step: float) -> jax.Array:
    d = target - tool
    n = jnp.linalg.norm(d)
    return tool + d * jnp.minimum(1.0, max_step / jnp.maximum(n, 1e-9))


def _clearance(block: jax.Array, pts: jax.Array) -> jax.Array:
    """Gap [N] between the tip's surface at world points [N, 2] and the block."""
    return geometry.signed_distance(geometry.to_local(block, pts)) - TOOL_RADIUS


def _segment_clear(block: jax.Array, a: jax.Array, b: jax.Array, margin: float) -> jax.Array:
    """Whether the tip can move straight from ``a`` [2] to each ``b`` [K, 2]."""
    s = jnp.linspace(0.0, 1.0, 9)[None, :, None]
    pts = a[None, None] + s * (b[:, None] - a[None, None])
    gap = _clearance(block, pts.reshape(-1, 2)).reshape(pts.shape[:2])
    return jnp.min(gap, -1) > margin


def _navigate(block, tool, goal_pt, clear, cfg: ExpertConfig) -> jax.Array:
    """Target taking the tip to ``goal_pt`` without pushing the block.

    Straight when the segment is clear; otherwise the tip follows the block's
    outline at clearance ``cfg.gap`` (a level set of the signed distance),
    turning round the block the short way towards ``goal_pt``.
    """
    gap, grad = jax.value_and_grad(lambda p: _clearance(block, p[None])[0])(tool)
    normal = grad / jnp.maximum(jnp.linalg.norm(grad), 1e-9)
    tangent = jnp.stack([-normal[1], normal[0]])
    centroid = geometry.centroid(block)
    rel, rel_g = tool - centroid, goal_pt - centroid
    dang = wrap_angle(jnp.arctan2(rel_g[1], rel_g[0]) - jnp.arctan2(rel[1], rel[0]))
    sign = jnp.sign(_cross2(rel, tangent)) * jnp.sign(dang)
    sign = jnp.where(sign == 0, 1.0, sign)
    follow = tool + cfg.max_step * sign * tangent + (cfg.gap - gap) * normal
    target = jnp.where(clear, goal_pt, follow)
    target = jnp.clip(target, -(WORKSPACE - TOOL_RADIUS), WORKSPACE - TOOL_RADIUS)
    return _step_towards(tool, target, cfg.max_step)


def expert_target(
    block: jax.Array, tool: jax.Array, goal: jax.Array, cfg: ExpertConfig
) -> jax.Array:
    """Tool position target [2] for block pose [3], tool position [2] and goal pose [3]."""
    xi = desired_twist(block, goal)
    c_world, u_world, twist = push_twists(block)
    pre = c_world - u_world * (TOOL_RADIUS + cfg.gap)

    rel = tool[None] - pre
    along = jnp.sum(rel * u_world, -1)  # < 0: behind the pre-push point
    lateral = jnp.abs(_cross2(rel, u_world))
    in_corridor = (lateral < cfg.corridor_width) & (along < cfg.gap + 0.004) & (along > -0.03)
    clear = _segment_clear(block, tool, pre, 0.002)
    dist = jnp.linalg.norm(rel, axis=-1)
    centroid = geometry.centroid(block)
    ang = jnp.arctan2(pre[:, 1] - centroid[1], pre[:, 0] - centroid[0])
    ang_tool = jnp.arctan2(tool[1] - centroid[1], tool[0] - centroid[0])
    around = jnp.abs(wrap_angle(ang - ang_tool)) * geometry.RADIUS
    travel = jnp.where(in_corridor, 0.0, dist + jnp.where(clear, 0.0, around))
    # A push whose start lies outside the workspace cannot be reached.
    unreachable = jnp.any(jnp.abs(pre) > WORKSPACE - TOOL_RADIUS, -1)
    cos = twist @ xi / jnp.maximum(jnp.linalg.norm(xi), 1e-9)
    engaged = in_corridor & (cos > cfg.engaged_min_cos)
    score = cos - cfg.travel_cost * travel + cfg.engaged_bonus * engaged - 2.0 * unreachable
    best = jnp.argmax(score)

    depth = jnp.clip(cfg.push_gain * jnp.linalg.norm(xi), cfg.push_min, cfg.push_max)
    push = c_world[best] + u_world[best] * (depth - TOOL_RADIUS)
    push = _step_towards(tool, push, cfg.max_step)
    nav = _navigate(block, tool, pre[best], clear[best], cfg)
    target = jnp.where(in_corridor[best], push, nav)

    dp = jnp.linalg.norm(xi[:2])
    dyaw = jnp.abs(xi[2]) / geometry.RHO
    done = (dp < cfg.done_pos) & (dyaw < cfg.done_rot)
    # Let go: back off from the block to a 3 cm gap, then hold still.
    away = tool + 0.02 * (tool - centroid) / jnp.maximum(jnp.linalg.norm(tool - centroid), 1e-9)
    rest = jnp.where(_clearance(block, tool[None])[0] < 0.03, away, tool)
    return jnp.where(done, rest, target)


def _cross2(a: jax.Array, b: jax.Array) -> jax.Array:
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def _lateral(rel: jax.Array, u: jax.Array) -> jax.Array:
    """Component of ``rel`` [K, 2] perpendicular to unit ``u`` [K, 2]."""
    return rel - jnp.sum(rel * u, -1, keepdims=True) * u
