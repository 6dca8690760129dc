"""The expert rollout that the tabletop task test modules share as their module fixture,
the colliding geom pairs their collision tests read, and the jitted LIBERO scenes and
hold actions of the LIBERO test modules.

One jitted vmapped env step and one jitted vmapped expert, called from a host loop:
a ``lax.scan`` over vmapped MJX steps compiles far slower on XLA:CPU, and a test
module compiles this once (``conftest.py`` keeps a module on one pytest-xdist worker).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from types import SimpleNamespace

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from envs.tabletop import libero_env
from envs.tabletop.env import Tabletop, TabletopConfig, build_mj_model


def libero_sim(task: str, seed: int, num_envs: int = 3) -> tuple:
    """``(env, reset, step, keys)``: the non-rendering LIBERO ``task`` env, its jitted
    batched reset and step, and ``num_envs`` episode keys from ``PRNGKey(seed)``."""
    env = Tabletop(libero_env.LiberoConfig(task=task, render=False))
    keys = jax.random.split(jax.random.PRNGKey(seed), num_envs)
    return env, jax.jit(jax.vmap(env.reset)), jax.jit(jax.vmap(env.step)), keys


def hold_actions(n: int) -> jax.Array:
    """[n, 7] actions that keep the arm still, gripper closed."""
    return jnp.tile(jnp.asarray([0.0] * 6 + [-1.0]), (n, 1))


class ExpertRollout:
    """``num_episodes`` expert episodes of ``steps`` steps of the non-rendering ``task`` env
    (episode limit ``steps``), from ``PRNGKey(seed)``; ``variation`` fixes a task's RLBench
    variation (-1: drawn per episode).

    ``env``, the jitted batched ``step_b``, the episode ``keys`` and the ``start`` states
    are there at once (a batched reset compiles in seconds); the rollout, which compiles
    the env's step and the expert (most of a tabletop test module's time), runs on the
    first read of its results: the ``final`` states and per step [E, T, ...] (numpy)
    ``success``, ``qpos``, the finger opening ``width`` and the TCP position ``tcp``. So a
    module's tests of the reset states, layouts and geometry run without it (the tier
    that skips ``slow`` tests), and its expert tests share one rollout.
    """

    def __init__(
        self,
        task: str,
        make_expert: Callable,
        num_episodes: int,
        steps: int,
        seed: int,
        variation: int = -1,
    ) -> None:
        self.env = Tabletop(
            TabletopConfig(task=task, render=False, episode_steps=steps, variation=variation)
        )
        self.steps = steps
        self.step_b = jax.jit(jax.vmap(self.env.step))
        self.keys = jax.random.split(jax.random.PRNGKey(seed), num_episodes)
        self.start = jax.jit(jax.vmap(self.env.reset))(self.keys)
        self._make_expert = make_expert
        self._rollout: SimpleNamespace | None = None

    def _rolled_out(self) -> SimpleNamespace:
        if self._rollout is None:
            expert = jax.jit(jax.vmap(self._make_expert(self.env)))
            success, qpos, width, tcp = [], [], [], []
            state = self.start
            for _ in range(self.steps):
                state = self.step_b(state, expert(state, self.keys))
                success.append(np.asarray(state.metrics["success"]))
                qpos.append(np.asarray(state.pipeline_state.qpos))
                width.append(np.asarray(state.obs["proprio"][:, 7]))
                tcp.append(np.asarray(state.obs["proprio"][:, :3]))
            self._rollout = SimpleNamespace(
                final=state,
                success=np.stack(success, 1),
                qpos=np.stack(qpos, 1),
                width=np.stack(width, 1),
                tcp=np.stack(tcp, 1),
            )
        return self._rollout

    final = property(lambda self: self._rolled_out().final)
    success = property(lambda self: self._rolled_out().success)
    qpos = property(lambda self: self._rolled_out().qpos)
    width = property(lambda self: self._rolled_out().width)
    tcp = property(lambda self: self._rolled_out().tcp)


def expert_rollout(
    task: str, make_expert: Callable, num_episodes: int, steps: int, seed: int, variation: int = -1
) -> ExpertRollout:
    """The expert rollout of ``ExpertRollout`` (its env and reset states at once, the
    rollout on the first read of its results)."""
    return ExpertRollout(task, make_expert, num_episodes, steps, seed, variation)


def colliding_pairs(m: mujoco.MjModel) -> set[tuple[str, str]]:
    """Name pairs (sorted) of the geoms on different bodies that MuJoCo's contype /
    conaffinity filter lets collide: ``contype_i & conaffinity_j or contype_j &
    conaffinity_i``."""
    ct, ca, body = m.geom_contype, m.geom_conaffinity, m.geom_bodyid
    return {
        tuple(sorted((m.geom(i).name, m.geom(j).name)))
        for i in range(m.ngeom)
        for j in range(i + 1, m.ngeom)
        if ((ct[i] & ca[j]) or (ct[j] & ca[i])) and body[i] != body[j]
    }


def check_whole_layout(
    world: np.ndarray,
    pieces: np.ndarray,
    region_x: tuple[float, float],
    region_y: tuple[float, float],
    yaw_bounds: tuple[float, float],
) -> np.ndarray:
    """Checks layouts placed as a whole (``geometry.place_layout``) with numpy: the base
    recovered from the first piece of each layout ``world`` [N, n, 3] (x, y, yaw) lies in
    the region and the yaw bounds, spread over them (where they are not a point), and
    every piece is ``pieces`` [n, 3] of the base frame rotated and moved with it (a
    piece without a yaw of its own, a target patch, has NaN for it in ``world``).
    Returns the bases [N, 3]."""
    world, pieces = np.asarray(world, np.float64), np.asarray(pieces, np.float64)
    yaw = world[:, 0, 2] - pieces[0, 2]
    c, s = np.cos(yaw), np.sin(yaw)
    rot = np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)  # [N, 2, 2]
    xy = world[:, 0, :2] - np.einsum("nij,j->ni", rot, pieces[0, :2])
    for values, (lo, hi) in ((xy[:, 0], region_x), (xy[:, 1], region_y), (yaw, yaw_bounds)):
        assert values.min() >= lo - 1e-5 and values.max() <= hi + 1e-5
        if hi > lo:
            assert np.ptp(values) > 0.8 * (hi - lo)  # actually random over the range
    expect = xy[:, None, :] + np.einsum("nij,kj->nki", rot, pieces[:, :2])
    np.testing.assert_allclose(world[:, :, :2], expect, atol=1e-5)
    has_yaw = ~np.isnan(world[0, :, 2])
    np.testing.assert_allclose(
        world[:, has_yaw, 2], yaw[:, None] + pieces[None, has_yaw, 2], atol=1e-5
    )
    return np.concatenate([xy, yaw[:, None]], axis=1)


def fixtures_off(env: Tabletop) -> mujoco.MjModel:
    """``env``'s MuJoCo model with its task's fixtures touching its objects only
    (``fixture_collisions`` off): the pairs a task module's collision test describes;
    ``test_tabletop_fixtures.py`` checks what the setting adds."""
    return build_mj_model(dataclasses.replace(env.task, fixture_collisions=False))
