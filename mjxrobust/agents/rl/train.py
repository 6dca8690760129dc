"""Synchronous collection + updates for any brax ``Env``, as pure functions for ``lax.scan``.

``make_train_step(env, config)`` gives ``train_step(run, _) -> (run, metrics)``:
one step of ``E = num_envs`` environments (one visible ``jax.vmap`` over the
unbatched ``env.reset``/``env.step``), insertion of the ``E`` transitions into
the device ring buffer, and ``K = updates_per_step`` SAC updates once the buffer
holds ``learning_starts`` transitions (before that, actions are uniform in
``[-1, 1]``). It is a synchronous stand-in for the paper's Ape-X collection.
Finished environments are reset in place (auto-reset): an episode ends when
``state.done`` is set (termination: not bootstrapped, ``discount = 0``) or after
``episode_length`` steps (truncation: bootstrapped); an env whose
``info["truncation"]`` is set is treated as truncated too. The stored
``next_obs`` is always the true last observation, not the reset one.

Usage (the one jit boundary is the caller's)::

    run = init_run_state(env, config, jax.random.key(config.seed))
    chunk = jax.jit(make_train_chunk(env, config, 100), donate_argnums=0)
    run, metrics = chunk(run)          # 100 env steps, 100 * K updates
    evaluate = jax.jit(make_evaluate(env, num_envs=16, num_steps=200))
    eval_metrics = evaluate(run.agent, jax.random.key(1))

Observations: ``env.reset(key).obs`` is a dict (``rgb`` ``[C, H, W, 3]`` uint8 and
named state vectors); a plain array observation is treated as ``{"state": obs}``.
Actions are in ``[-1, 1]^A``, ``A = env.action_size``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import flax.struct
import jax
import jax.numpy as jnp
from brax.envs.base import Env, State

from mjxrobust.agents.rl import learner, replay
from mjxrobust.agents.rl.config import SACConfig

Metrics = dict[str, jax.Array]


@flax.struct.dataclass
class RunState:
    """Carry of ``train_step``: learner, replay buffer and the E environments."""

    agent: learner.TrainState
    buffer: replay.ReplayBuffer  # transitions {obs, action, reward, discount, next_obs}
    env_state: State  # brax State with leaves [E, ...]
    episode_step: jax.Array  # [E] int32, steps taken in the current episodes
    episode_return: jax.Array  # [E] float32, reward summed over the current episodes
    env_steps: jax.Array  # [] int32, transitions collected so far (E per train_step)
    key: jax.Array  # [] typed PRNG key of actions and resets


def as_obs_dict(obs: Any) -> dict[str, Any]:
    """A dict observation as is; a plain array as ``{"state": obs}``."""
    return dict(obs) if isinstance(obs, dict) else {"state": obs}


def _reset(env: Env, keys: jax.Array) -> State:
    return jax.vmap(env.reset)(keys)


def init_run_state(env: Env, config: SACConfig, key: jax.Array) -> RunState:
    """Learner, empty buffer and ``num_envs`` freshly reset environments.

    Args:
      env: an unbatched brax env with actions in ``[-1, 1]``.
      config: agent config.
      key: PRNG key (e.g. ``jax.random.key(config.seed)``).
    """
    config.validate()
    key_agent, key_env, key_run = jax.random.split(key, 3)
    env_state = _reset(env, jax.random.split(key_env, config.replay.num_envs))
    obs = jax.tree.map(lambda x: x[0], as_obs_dict(env_state.obs))
    agent = learner.init(config, obs, env.action_size, key_agent)
    transition = {
        "obs": obs,
        "action": jnp.zeros((env.action_size,), jnp.float32),
        "reward": jnp.zeros((), jnp.float32),
        "discount": jnp.zeros((), jnp.float32),
        "next_obs": obs,
    }
    e = config.replay.num_envs
    return RunState(
        # Copies: an env may return one array in two places (e.g. obs and pipeline state),
        # and a jitted chunk that donates the run state must not see a buffer twice.
        agent=jax.tree.map(jnp.copy, agent),
        buffer=replay.init_replay(transition, config.replay.replay_capacity),
        env_state=jax.tree.map(jnp.copy, env_state),
        episode_step=jnp.zeros((e,), jnp.int32),
        episode_return=jnp.zeros((e,), jnp.float32),
        env_steps=jnp.zeros((), jnp.int32),
        key=key_run,
    )


def _where_done(done: jax.Array, reset: Any, current: Any) -> Any:
    def select(r, c):
        return jnp.where(done.reshape(done.shape + (1,) * (c.ndim - 1)), r, c)

    return jax.tree.map(select, reset, current)


def _collect(env: Env, config: SACConfig, run: RunState, key: jax.Array):
    """Steps the E envs once; returns (transitions, next env state, episode bookkeeping)."""
    key_policy, key_random, key_reset = jax.random.split(key, 3)
    obs = as_obs_dict(run.env_state.obs)
    e, a = config.replay.num_envs, env.action_size
    policy_action = learner.act(run.agent, obs, key_policy)
    random_action = jax.random.uniform(key_random, (e, a), minval=-1.0, maxval=1.0)
    warmup = run.buffer.size < config.replay.learning_starts
    action = jnp.where(warmup, random_action, policy_action)
    stepped = jax.vmap(env.step)(run.env_state, action)
    episode_step = run.episode_step + 1
    terminated = stepped.done > 0
    truncated = episode_step >= config.replay.episode_length
    if "truncation" in stepped.info:
        truncated = truncated | (stepped.info["truncation"] > 0)
    done = terminated | truncated
    transition = {
        "obs": obs,
        "action": action,
        "reward": stepped.reward.astype(jnp.float32),
        "discount": 1.0 - (terminated & ~truncated).astype(jnp.float32),
        "next_obs": as_obs_dict(stepped.obs),
    }
    episode_return = run.episode_return + transition["reward"]
    next_state = jax.lax.cond(
        jnp.any(done),
        lambda: _where_done(done, _reset(env, jax.random.split(key_reset, e)), stepped),
        lambda: stepped,
    )
    # A reset env starts with done = 0, so the next step is not counted as terminal.
    finished = {
        "episode_return_sum": jnp.sum(jnp.where(done, episode_return, 0.0)),
        "episodes": jnp.sum(done.astype(jnp.float32)),
    }
    bookkeeping = (
        jnp.where(done, 0, episode_step),
        jnp.where(done, 0.0, episode_return),
        finished,
    )
    return transition, next_state, bookkeeping


def _updates(config: SACConfig, agent: learner.TrainState, buffer: replay.ReplayBuffer):
    """K updates on batches sampled from ``buffer`` (a scan when K > 1)."""

    def update_body(agent, _):
        key_batch, key_agent = jax.random.split(agent.key)
        batch = replay.sample(buffer, key_batch, config.replay.batch_size)
        return learner.update(agent.replace(key=key_agent), batch)

    if config.replay.updates_per_step == 1:  # no loop: XLA:CPU is slow on convolutions in loops
        return update_body(agent, None)
    agent, metrics = jax.lax.scan(update_body, agent, length=config.replay.updates_per_step)
    return agent, jax.tree.map(lambda m: jnp.mean(m, 0), metrics)


def make_train_step(
    env: Env, config: SACConfig
) -> Callable[[RunState, Any], tuple[RunState, Metrics]]:
    """Builds ``train_step(run, _) -> (run, metrics)`` for ``jax.lax.scan`` (module docstring).

    Args:
      env: an unbatched brax env (vmapped here), actions in ``[-1, 1]``.
      config: agent config (validated here).

    Returns:
      The step; metrics are the update's ``train/...`` (zeros before
      ``learning_starts``) plus ``collect/episode_return_sum`` and
      ``collect/episodes`` over the episodes that ended this step,
      ``collect/env_steps`` and ``collect/updating`` (1 once updates run).
    """
    config.validate()

    def train_step(run: RunState, _: Any = None) -> tuple[RunState, Metrics]:
        key_collect, key_run = jax.random.split(run.key)
        transition, env_state, (episode_step, episode_return, finished) = _collect(
            env, config, run, key_collect
        )
        buffer = replay.insert(run.buffer, transition)
        updating = buffer.size >= config.replay.learning_starts
        if config.replay.updates_per_step > 0:
            zero_metrics = jax.tree.map(
                jnp.zeros_like, jax.eval_shape(lambda: _updates(config, run.agent, buffer)[1])
            )
            agent, metrics = jax.lax.cond(
                updating,
                lambda: _updates(config, run.agent, buffer),
                lambda: (run.agent, zero_metrics),
            )
        else:
            agent, metrics = run.agent, {}
        run = run.replace(
            agent=agent,
            buffer=buffer,
            env_state=env_state,
            episode_step=episode_step,
            episode_return=episode_return,
            env_steps=run.env_steps + config.replay.num_envs,
            key=key_run,
        )
        metrics = {**metrics, **{f"collect/{k}": v for k, v in finished.items()}}
        metrics["collect/env_steps"] = run.env_steps
        metrics["collect/updating"] = updating.astype(jnp.float32)
        return run, metrics

    return train_step


def make_train_chunk(
    env: Env, config: SACConfig, num_steps: int
) -> Callable[[RunState], tuple[RunState, Metrics]]:
    """``chunk(run) -> (run, metrics)``: ``num_steps`` train steps in one ``lax.scan``.

    Metrics: the means of the per-step ``train/...`` metrics over the steps that
    updated, ``collect/episode_return`` (mean return of the episodes finished in
    the chunk, NaN if none), ``collect/episodes`` and ``collect/env_steps``.
    """
    if num_steps < 1:
        raise ValueError(f"num_steps must be >= 1; got {num_steps}")
    train_step = make_train_step(env, config)

    def chunk(run: RunState) -> tuple[RunState, Metrics]:
        run, m = jax.lax.scan(train_step, run, length=num_steps)
        updating = m.pop("collect/updating")
        weight = updating / jnp.maximum(jnp.sum(updating), 1.0)
        out = {k: jnp.sum(v * weight) for k, v in m.items() if k.startswith("train/")}
        episodes = jnp.sum(m["collect/episodes"])
        out["collect/episode_return"] = jnp.sum(m["collect/episode_return_sum"]) / episodes
        out["collect/episodes"] = episodes
        out["collect/env_steps"] = m["collect/env_steps"][-1]
        return run, out

    return chunk


def make_evaluate(
    env: Env, num_envs: int, num_steps: int, pad_adaptation: bool = False
) -> Callable[[learner.TrainState, jax.Array], Metrics]:
    """``evaluate(agent, key) -> metrics``: one episode of ``num_steps`` in each of E envs.

    Deterministic actions (posterior mean, ``tanh`` of the policy mean); rewards
    after an env's first ``done`` are not counted. With ``pad_adaptation`` (PAD
    agents only) the encoder is adapted by ``learner.pad_adapt`` after every
    step on the E observed transitions, and the adapted encoder acts from then
    on (it is not returned; the caller's agent is unchanged).

    Returns:
      ``{"eval/episode_return": mean over envs, "eval/episode_return_std",
      "eval/pad_loss" (with adaptation: mean over steps)}``.
    """

    def evaluate(agent: learner.TrainState, key: jax.Array) -> Metrics:
        key_reset, key_steps = jax.random.split(key)
        env_state = _reset(env, jax.random.split(key_reset, num_envs))
        pad_state = learner.init_pad_adaptation(agent) if pad_adaptation else None

        def eval_body(carry, key_t):
            agent, pad_state, env_state, alive, ret = carry
            obs = as_obs_dict(env_state.obs)
            action = learner.act(agent, obs, key_t, deterministic=True)
            stepped = jax.vmap(env.step)(env_state, action)
            ret = ret + alive * stepped.reward
            alive = alive * (1.0 - (stepped.done > 0))
            pad_loss = jnp.zeros(())
            if pad_adaptation:
                next_obs = as_obs_dict(stepped.obs)
                agent, pad_state, m = learner.pad_adapt(
                    agent, pad_state, obs, action, next_obs, key_t
                )
                pad_loss = m["eval/pad_loss"]
            return (agent, pad_state, stepped, alive, ret), pad_loss

        init = (agent, pad_state, env_state, jnp.ones(num_envs), jnp.zeros(num_envs))
        keys = jax.random.split(key_steps, num_steps)
        (_, _, _, _, ret), pad_loss = jax.lax.scan(eval_body, init, keys)
        out = {"eval/episode_return": jnp.mean(ret), "eval/episode_return_std": jnp.std(ret)}
        if pad_adaptation:
            out["eval/pad_loss"] = jnp.mean(pad_loss)
        return out

    return evaluate
