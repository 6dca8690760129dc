"""A jit-able scripted waypoint expert for slide block to target: get behind, lower, push.

A memoryless law over the current state (TCP pose from ``proprio``, block pose
and target from ``info["object_pose"]`` and ``info["target_pose"]``), the gripper closed throughout so the two finger pads
form one pusher. With ``d`` the unit vector from the block to the target, ``n`` its
normal, and the TCP's offset from the block ``s`` along ``d`` and ``l`` along ``n``:

1. Behind the block (``|l| < lateral_tol`` and ``s`` between ``-approach - 0.02`` and
   ``-contact``) and low (TCP below ``push_height + low_tol``): push, i.e. move
   along ``d`` by ``push_speed`` a step, no further than where the block would reach
   the target centre, driving ``l`` back to 0 (a closed-loop push line, re-aimed
   every step as the block turns and drifts: pushing by a point contact, Mason 1986).
2. Behind but high: descend to ``push_height`` at the approach point ``b - approach d``.
3. Not behind and low: lift straight up to ``travel_height`` (never sweep the block).
4. Not behind and high: move at ``travel_height`` to above the approach point.

Once the block centre is within ``goal_tol`` of the target centre the TCP rises
and holds. The orientation is held at that of the rest pose ``robot.REST_Q`` (pointing down). Position
errors become actions through ``action = clip(gain x error / pos_scale)``, the
rotation error (rotation vector, ~ roll/pitch/yaw for small angles) likewise.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np
from brax.envs.base import State

from envs.tabletop import robot
from envs.tabletop.geometry import hand_yaw, wrap_half_turn


@dataclasses.dataclass(frozen=True)
class ExpertConfig:
    """Waypoints and gains of the push expert (metres, fraction of the action range).

    Attributes:
      push_height: TCP height while pushing (finger tips ~1 cm above the table).
      travel_height: TCP height when moving over the block.
      approach: distance behind the block centre where the pusher is lowered.
      contact: the pusher counts as behind the block from ``s < -contact``.
      lateral_tol: largest offset from the push line that still counts as behind.
      low_tol: the TCP counts as low below ``push_height + low_tol``.
      push_speed: pusher advance per step while pushing, metres.
      goal_tol: block-to-target-centre distance at which pushing stops.
      gain: proportional gain on position and rotation errors.
    """

    push_height: float = 0.02
    travel_height: float = 0.09
    approach: float = 0.07
    contact: float = 0.02
    lateral_tol: float = 0.012
    low_tol: float = 0.012
    push_speed: float = 0.006
    goal_tol: float = 0.012
    gain: float = 1.0


def push_waypoint(
    tcp: jax.Array, block_xy: jax.Array, target_xy: jax.Array, cfg: ExpertConfig
) -> jax.Array:
    """Desired TCP position [3] of the phase the state is in (module doc)."""
    e = target_xy - block_xy
    dist = jnp.linalg.norm(e)
    d = e / jnp.maximum(dist, 1e-6)
    n = jnp.stack([-d[1], d[0]])
    rel = tcp[:2] - block_xy
    s, lat = rel @ d, rel @ n
    behind = (jnp.abs(lat) < cfg.lateral_tol) & (s < -cfg.contact) & (s > -cfg.approach - 0.02)
    low = tcp[2] < cfg.push_height + cfg.low_tol
    # Push: advance along d, at most to where the block centre would sit on the target.
    s_goal = s + dist
    push_xy = block_xy + d * jnp.minimum(s + cfg.push_speed, s_goal)
    approach_xy = block_xy - cfg.approach * d
    push = jnp.concatenate([push_xy, jnp.asarray([cfg.push_height])])
    descend = jnp.concatenate([approach_xy, jnp.asarray([cfg.push_height])])
    lift = jnp.concatenate([tcp[:2], jnp.asarray([cfg.travel_height])])
    travel = jnp.concatenate([approach_xy, jnp.asarray([cfg.travel_height])])
    way = jnp.where(behind, jnp.where(low, push, descend), jnp.where(low, lift, travel))
    done = dist < cfg.goal_tol
    hold = jnp.concatenate([tcp[:2], jnp.asarray([cfg.travel_height])])
    return jnp.where(done, hold, way)


def waypoint_action(
    env, data, way: jax.Array, gain: float, gripper: float = -1.0, yaw: jax.Array | None = None
) -> jax.Array:
    """Action [7] moving the TCP towards ``way`` [3] with the hand at the rest pose's
    orientation (turned by ``yaw`` about world z when given): ``clip(gain x error /
    scale)`` for position and rotation (module doc), and the gripper command (-1 closed)."""
    ctrl = env.controller
    tcp = data.site_xpos[env.ids.tcp_site]
    mat = data.site_xmat[env.ids.tcp_site]
    # The rest pose's TCP rotation in the base frame, whose axes are the world's.
    rest_rot = robot.panda_fk_dh(jnp.asarray(robot.REST_Q), tcp=True)[:3, :3]
    if yaw is not None:  # a Python branch, so the experts without a yaw trace as before
        rest_rot = robot.euler_to_mat(jnp.stack([0.0 * yaw, 0.0 * yaw, yaw])) @ rest_rot
    dpos = gain * (way - tcp) / ctrl.pos_scale
    drot = gain * robot.rotation_log(rest_rot @ mat.T) / ctrl.rot_scale
    return jnp.clip(jnp.concatenate([dpos, drot, jnp.asarray([gripper])]), -1.0, 1.0)


def make_expert(env, config: ExpertConfig | None = None) -> Callable[[State, jax.Array], jax.Array]:
    """The expert ``(state, key) -> action [7]`` for a slide-block ``Tabletop`` env (key unused)."""
    cfg = config or ExpertConfig()

    def expert(state: State, key: jax.Array) -> jax.Array:
        del key  # deterministic
        data = state.pipeline_state
        tcp = data.site_xpos[env.ids.tcp_site]
        block_xy = state.info["object_pose"][:2]
        target_xy = state.info["target_pose"][:2]
        way = push_waypoint(tcp, block_xy, target_xy, cfg)
        return waypoint_action(env, data, way, cfg.gain)

    return expert


# -- grasping ---------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class GraspConfig:
    """Settings of the grasp phases (``grasp_waypoint``), metres.

    Attributes:
      grasp_offset: TCP height above the object's centre at the grasp (the pads
        reach 9 mm below the TCP, so 0 keeps the tips above the table for objects
        of 2 cm half width and more).
      approach_height: TCP this far above the grasp point before it descends.
      xy_tol: the TCP counts as above the object within this xy distance (twice
        it once low, so the descent does not turn back on a small drift).
      z_tol: the TCP counts as at the grasp height within this.
      open_width: the gripper counts as open above this finger opening (of 0.08).
      hold_margin: the gripper is closed on the object while the opening is at most
        this above the object's width ...
      squeeze: ... and at most this below it (soft contacts let the pads press into
        the object by a few millimetres; shut on nothing, the opening is 0).
      hold_tol: the object counts as in the hand while its centre is within this
        of the grasp point under the TCP.
      gain: proportional gain on position and rotation errors.
    """

    grasp_offset: float = 0.0
    approach_height: float = 0.08
    xy_tol: float = 0.006
    z_tol: float = 0.01
    open_width: float = 0.075
    hold_margin: float = 0.006
    squeeze: float = 0.02
    hold_tol: float = 0.02
    gain: float = 1.0


def holding(
    tcp: jax.Array, obj: jax.Array, width: jax.Array, half_width: float, cfg: GraspConfig
) -> jax.Array:
    """Whether the gripper holds the object: its centre ``obj`` [3] near the grasp point
    below ``tcp`` [3] and the finger opening ``width`` [] about the object's width
    ``2 half_width`` (closed on it: neither open nor shut on nothing). Read off the
    state, so a memoryless law knows its phase."""
    grasp_point = tcp - jnp.asarray([0.0, 0.0, cfg.grasp_offset])
    near = jnp.linalg.norm(obj - grasp_point) < cfg.hold_tol
    gap = width - 2.0 * half_width
    closed_on = (gap < cfg.hold_margin) & (gap > -cfg.squeeze)
    return near & closed_on


def grasp_waypoint(
    tcp: jax.Array,
    obj: jax.Array,
    width: jax.Array,
    carry: jax.Array,
    half_width: float,
    cfg: GraspConfig,
) -> tuple[jax.Array, jax.Array]:
    """Desired TCP position [3] and gripper command [] (-1 closed, +1 open) of a
    top-down grasp of an object centred at ``obj`` [3], ``2 half_width`` wide between
    the pads; once held (``holding``) the TCP goes to ``carry`` [3].

    Phases, read off the state (TCP, object, finger opening ``width``):

    1. Held: go to ``carry``, gripper closed.
    2. At the grasp point (``obj`` + ``grasp_offset`` up): close, hold still.
    3. Above the object, gripper open: descend to the grasp point.
    4. Above it, gripper not yet open: wait, opening.
    5. Low elsewhere: rise straight up to the approach height (never sweep the object).
    6. High elsewhere: move to ``approach_height`` above the grasp point, opening.
    """
    grasp = obj + jnp.asarray([0.0, 0.0, cfg.grasp_offset])
    rel = tcp - grasp
    xy = jnp.linalg.norm(rel[:2])
    high = rel[2] > cfg.approach_height - cfg.z_tol
    above = xy < jnp.where(high, cfg.xy_tol, 2.0 * cfg.xy_tol)
    at_grasp = (xy < 2.0 * cfg.xy_tol) & (jnp.abs(rel[2]) < cfg.z_tol)
    is_open = width > cfg.open_width
    held = holding(tcp, obj, width, half_width, cfg)
    approach = grasp + jnp.asarray([0.0, 0.0, cfg.approach_height])
    rise = jnp.concatenate([tcp[:2], approach[2:]])
    way = jnp.where(high, approach, rise)
    way = jnp.where(above, jnp.where(is_open, grasp, tcp), way)
    way = jnp.where(at_grasp, grasp, way)
    way = jnp.where(held, carry, way)
    grip = jnp.where(held | at_grasp, -1.0, 1.0)
    return way, grip


@dataclasses.dataclass(frozen=True)
class PlaceConfig(GraspConfig):
    """The grasp phases' settings (``GraspConfig``) plus the turn and the carry of a
    pick-and-place law (``place_waypoint``).

    Attributes:
      yaw_tol: the hand descends onto the object only once turned within this of its
        yaw (modulo half a turn), radians.
      carry_clearance: the object's bottom this far above what it is carried over,
        metres.
      place_clearance: ... and this far above the surface it goes on where the gripper
        opens, metres (above a success band of the object resting there).
      place_tol: lower once the TCP is this close (xy) to above the place centre, metres.
    """

    yaw_tol: float = 0.1
    carry_clearance: float = 0.04
    place_clearance: float = 0.015
    place_tol: float = 0.01


def place_waypoint(
    tcp: jax.Array,
    yaw: jax.Array,
    width: jax.Array,
    obj: jax.Array,
    obj_yaw: jax.Array,
    half_width: float,
    centre: jax.Array,
    carry_z: jax.Array,
    place_z: jax.Array,
    dropped: jax.Array,
    cfg: PlaceConfig,
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Desired TCP position [3], gripper command [] and hand yaw [] of a memoryless
    pick-and-place law: grasp the object at ``obj`` [3] (yaw ``obj_yaw``, ``2
    half_width`` between the pads), carry it at TCP height ``carry_z`` to above
    ``centre`` [3], lower the TCP to ``place_z`` and open.

    The hand turns to the object's yaw, the one of its two (half a turn apart) nearest
    the hand's ``yaw`` (so the fingers close across its width and the target never
    jumps by half a turn). Phases, read off the state:

    1. ``dropped`` (the object lies where it goes) and not held: open, rise to
       ``carry_z``.
    2. Held, above ``centre`` and lowered to ``place_z``: open, hold still.
    3. Held elsewhere: lift straight up to ``carry_z`` (clear of everything before it
       travels), move at it to above ``centre``, lower to ``place_z``, gripper closed.
    4. Otherwise: ``grasp_waypoint``'s phases (approach open, descend, close), the
       descent held back while the hand is not yet turned within ``yaw_tol``.
    """
    turn = wrap_half_turn(obj_yaw - yaw)
    held = holding(tcp, obj, width, half_width, cfg)
    lifted = tcp[2] > carry_z - 0.02
    over = jnp.linalg.norm(tcp[:2] - centre[:2]) < cfg.place_tol
    carry_xy = jnp.where(lifted | over, centre[:2], tcp[:2])
    carry = jnp.concatenate([carry_xy, jnp.where(over, place_z, carry_z)[None]])
    way, grip = grasp_waypoint(tcp, obj, width, carry, half_width, cfg)
    # Not turned yet: no descent onto the object (the open pads would land on it).
    descending = ~held & (grip > 0.0) & (jnp.abs(turn) > cfg.yaw_tol)
    way = jnp.where(descending, way.at[2].set(jnp.maximum(way[2], tcp[2])), way)
    placed = held & over & (tcp[2] < place_z + cfg.z_tol)
    release = placed | (dropped & ~held)
    hold_z = jnp.where(placed, tcp[2], jnp.maximum(tcp[2], carry_z))
    hold = jnp.concatenate([tcp[:2], hold_z[None]])
    return jnp.where(release, hold, way), jnp.where(release, 1.0, grip), yaw + turn


def make_turning_expert(
    env, waypoint: Callable[..., tuple[jax.Array, jax.Array, jax.Array]], gain: float
) -> Callable[[State, jax.Array], jax.Array]:
    """The expert ``(state, key) -> action [7]`` (key unused) of a waypoint law that turns
    the hand: ``waypoint(tcp [3], yaw [], width [], q)`` gives the TCP waypoint [3], the
    gripper command [] and the hand's yaw [] from the TCP, the hand's yaw about world z
    (``geometry.hand_yaw``), the finger opening and the task's part of ``qpos``;
    ``waypoint_action`` turns them into the action, the hand pointing down at the rest
    pose's orientation turned by that yaw."""

    def expert(state: State, key: jax.Array) -> jax.Array:
        del key  # deterministic
        data = state.pipeline_state
        tcp = data.site_xpos[env.ids.tcp_site]
        yaw = hand_yaw(data.site_xmat[env.ids.tcp_site])
        width = data.qpos[np.asarray(env.ids.finger_qpos)].sum()
        way, grip, yaw_to = waypoint(tcp, yaw, width, env.task_q(data.qpos))
        return waypoint_action(env, data, way, gain, grip, yaw=yaw_to)

    return expert
