"""A jit-able scripted insertion expert: centre, align yaw, descend with force feedback.

A memoryless law over the current state (the env's own target pose ``ctrl``, the
measured TCP pose relative to the insertion pose and the F/T reading):

1. Centre and align: the target pose's xy and yaw go to the insertion site's
   (moves limited by the action range, 2 mm and 1 deg a step).
2. Height: while the measured TCP is not within ``xy_tol`` and ``yaw_tol`` of
   the site, the target height goes to ``hover`` above the board top (descending
   from the start height meanwhile); once aligned it goes to ``push_depth``
   below the insertion pose, so the compliant tool pushes the leads through.
3. Force feedback: a contact force above ``contact_force`` while the lead tips
   are still on the board top (not in the holes) means the leads hit the board:
   the target lifts to ``hover + lift`` so the tool re-centres before descending.

The action is the target change divided by the env's action scale and clipped
to [-1, 1]. No state is kept between calls: ``expert(state, key)`` vmaps over
environments and runs inside one jitted rollout.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np
from brax.envs.base import State

from mjxrobust.metrics import wrap_angle


@dataclasses.dataclass(frozen=True)
class ExpertConfig:
    """Thresholds of the insertion expert (metres, radians, newtons).

    Attributes:
      hover: lead-tip height above the board top while aligning.
      xy_tol: horizontal TCP error below which the expert descends into the holes.
      yaw_tol: yaw error below which the expert descends into the holes.
      push_depth: how far below the insertion pose the target goes when inserting.
      contact_force: Fz that, with the tips still on the board top, means blocked.
      lift: extra height of the target when blocked.
    """

    hover: float = 0.001
    xy_tol: float = 0.0001
    yaw_tol: float = float(np.deg2rad(0.5))
    push_depth: float = 0.001
    contact_force: float = 3.0
    lift: float = 0.002


def make_expert(env, config: ExpertConfig | None = None) -> Callable[[State, jax.Array], jax.Array]:
    """The expert ``(state, key) -> action [4]`` for an ``Insertion`` env (key unused)."""
    cfg = config or ExpertConfig()
    depth = float(env.insert_depth)
    scale = env.action_scale

    def expert(state: State, key: jax.Array) -> jax.Array:
        del key  # deterministic
        ctrl = state.pipeline_state.ctrl  # [4] target (x, y, z, yaw), world frame
        rel = state.info["rel_pose"]  # [6] TCP pose relative to the true insertion pose
        fz = state.obs["force"][2]
        aligned = (jnp.linalg.norm(rel[:2]) < cfg.xy_tol) & (
            jnp.abs(wrap_angle(rel[5])) < cfg.yaw_tol
        )
        on_board = rel[2] > depth - 0.0003  # tips at (or above) the board top
        blocked = (fz > cfg.contact_force) & on_board
        z = jnp.where(aligned, -depth - cfg.push_depth, cfg.hover)
        z = jnp.where(blocked, cfg.hover + cfg.lift, z)
        desired = jnp.stack([0.0, 0.0, z, 0.0])
        return jnp.clip((desired - ctrl) / scale, -1.0, 1.0)

    return expert
