"""Batched, jitted evaluation rollouts of an action-chunk policy (receding horizon).

A chunk policy ``act_fn(obs_history, key) -> actions [H, Da]`` sees the last
``To`` observations of one env (a pytree like the env's observation with a
leading time axis ``[To, ...]``, oldest first) and predicts ``H`` actions. As in
Diffusion Policy (Chi et al., 2023), the chunk is aligned with the observation
window: ``actions[0]`` belongs to the oldest observation, so the actions
executed are ``actions[To-1 : To-1+Ta]``, one per env step, after which the
policy is called again on the new window. At the start of an episode the first
observation is repeated ``To`` times.

Design: one flat ``lax.scan`` over the ``num_steps`` env steps (the single
loop inside the single ``jit``). Its carry holds the env states, the
observation histories and the current chunk of every env. On steps with
``t % Ta == 0`` a ``lax.cond`` replaces the chunk by the one from policy call
``t // Ta``; step ``t`` then executes ``chunk[To-1 + t % Ta]``. The predicate
depends on the step index only, never on an env, so it stays a real branch
(the policy runs once per ``Ta`` steps, not every step) even when the whole
rollout is ``vmap``-ed again. A last partial chunk needs no mask or padding:
the env is stepped exactly ``num_steps`` times and the env step and the policy
each appear once in the compiled program.

Keys: each episode key is split into a reset key and a policy key, as in
:func:`mjxrobust.rollout.make_rollout`; policy call ``c`` of that episode uses
``fold_in(policy_key, c)``, so calls get distinct keys and equal episode keys
give identical rollouts.

A policy that cannot be traced (a PyTorch module) runs between compiled env chunks
instead: ``make_chunk_stepper`` gives the two jit-able pieces, ``start(keys)`` (reset
and first history) and ``execute(carry, chunk)`` (``Ta`` env steps under one chunk,
a ``lax.scan``), and ``host_chunk_rollout`` is the loop between them, one host call
of the policy per chunk. The schedule, the chunk alignment and the records are the
ones above, so both give the same episodes for the same actions.
"""

from __future__ import annotations

import dataclasses
import numbers
from collections.abc import Callable
from typing import Any

import flax.struct
import jax
import jax.numpy as jnp
from brax.envs.base import Env, State

ActFn = Callable[[Any, jax.Array], jax.Array]
# A policy called on the host between compiled chunks: (histories [E, To, ...], call) -> [E, H, Da].
HostPolicy = Callable[[Any, int], jax.Array]
ObsFn = Callable[[State], Any]
RecordFn = Callable[[State, jax.Array], Any]


@dataclasses.dataclass(frozen=True)
class ChunkSpec:
    """Receding-horizon schedule of a chunk policy (Diffusion Policy's To, H, Ta).

    Attributes:
      obs_horizon: To, how many of the latest observations the policy sees.
      pred_horizon: H, actions predicted per call; ``actions[0]`` belongs to
        the oldest observation of the window.
      action_horizon: Ta, actions executed per call, ``actions[To-1 : To-1+Ta]``.
    """

    obs_horizon: int
    pred_horizon: int
    action_horizon: int

    def __post_init__(self):
        for name in ("obs_horizon", "pred_horizon", "action_horizon"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < 1:
                raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
        need = self.obs_horizon - 1 + self.action_horizon
        if self.pred_horizon < need:
            raise ValueError(
                f"pred_horizon must be >= obs_horizon - 1 + action_horizon = {need} so that "
                f"the executed actions [To-1, To-1+Ta) lie inside the chunk, "
                f"got pred_horizon={self.pred_horizon}"
            )

    @property
    def first_action(self) -> int:
        """Index in the chunk of the first executed action, ``To - 1``."""
        return self.obs_horizon - 1


@flax.struct.dataclass
class ChunkCarry:
    """Carry of the step scan; every leaf has the env axis E first."""

    state: State  # env states [E, ...]
    history: Any  # observation pytree, leaves [E, To, ...], oldest first
    chunk: jax.Array  # current action chunk [E, H, Da]


def init_obs_history(obs: Any, obs_horizon: int) -> Any:
    """History ``[To, ...]`` of one env at the start of an episode: ``obs`` repeated To times."""
    return jax.tree.map(lambda x: jnp.repeat(jnp.asarray(x)[None], obs_horizon, axis=0), obs)


def push_obs(history: Any, obs: Any) -> Any:
    """Drops the oldest observation of a history ``[To, ...]`` and appends ``obs`` as the newest."""
    return jax.tree.map(lambda h, x: jnp.concatenate([h[1:], jnp.asarray(x)[None]]), history, obs)


def default_chunk_record(state: State, action: jax.Array) -> dict[str, Any]:
    """Per-step record of an evaluation: metrics and info (but the variation)."""
    info = {k: v for k, v in state.info.items() if k != "variation"}
    return {"metrics": dict(state.metrics), "info": info}


def _state_obs(state: State) -> Any:
    return state.obs


def _chunk_shape(act_fn: ActFn, history: Any, keys: jax.Array, spec: ChunkSpec):
    """Shape and dtype of the batched chunks [E, H, ...]; ValueError if H is wrong."""
    out = jax.eval_shape(act_fn, history, keys)
    if not hasattr(out, "shape") or len(out.shape) < 2 or out.shape[1] != spec.pred_horizon:
        got = getattr(out, "shape", type(out).__name__)
        raise ValueError(
            f"act_fn must return one array of actions [H={spec.pred_horizon}, ...] per env; "
            f"batched over envs it returned {got}"
        )
    return out


def make_chunk_rollout(
    env: Env,
    act_fn: ActFn,
    spec: ChunkSpec,
    num_steps: int,
    record_fn: RecordFn | None = None,
    obs_fn: ObsFn | None = None,
    batched: bool = False,
) -> Callable[[jax.Array], tuple[State, State, Any]]:
    """Builds ``rollout(keys [E]) -> (initial states, final states, records [num_steps, E, ...])``.

    Every ``Ta`` env steps ``act_fn`` is called on each env's last ``To``
    observations and ``actions[To-1 : To-1+Ta]`` are executed one per step; if
    ``num_steps`` is not a multiple of ``Ta`` the last chunk is cut short.
    ``record_fn`` sees the state *before* each action and the action taken, as
    in :func:`mjxrobust.rollout.make_rollout`. The returned function is not
    jitted: wrap it in ``jax.jit`` (the one jit boundary of the evaluation).

    Args:
      env: an unbatched brax env.
      act_fn: ``(obs_history, key) -> actions [H, Da]`` for one env, where
        ``obs_history`` is ``obs_fn(state)`` with a leading axis ``[To, ...]``.
      spec: the observation, prediction and action horizons.
      num_steps: env steps per episode (one per executed action).
      record_fn: what to keep of each step (default: metrics and info).
      obs_fn: ``state -> observation pytree`` the policy sees (default
        ``state.obs``), e.g. to select streams or apply a perturbation.
      batched: ``act_fn`` takes the whole batch, ``(histories [E, To, ...], keys [E])
        -> [E, H, Da]`` (a policy written for batches, e.g. one from elsewhere),
        instead of one env's history and key.
    """
    if not isinstance(spec, ChunkSpec):
        raise TypeError(f"spec must be a ChunkSpec, got {type(spec).__name__}")
    if isinstance(num_steps, bool) or not isinstance(num_steps, numbers.Integral) or num_steps < 1:
        raise ValueError(f"num_steps must be an integer >= 1, got {num_steps!r}")
    record_fn = default_chunk_record if record_fn is None else record_fn
    obs_fn = _state_obs if obs_fn is None else obs_fn
    to, ta = spec.obs_horizon, spec.action_horizon

    def observe(states: State) -> Any:
        return jax.vmap(obs_fn)(states)

    def rollout(keys: jax.Array) -> tuple[State, State, Any]:
        pairs = jax.vmap(jax.random.split)(keys)
        reset_keys, policy_keys = pairs[:, 0], pairs[:, 1]
        states = jax.vmap(env.reset)(reset_keys)
        history = jax.vmap(lambda o: init_obs_history(o, to))(observe(states))

        batch_act = act_fn if batched else jax.vmap(act_fn)

        def call_policy(hist: Any, call: jax.Array) -> jax.Array:
            call_keys = jax.vmap(lambda k: jax.random.fold_in(k, call))(policy_keys)
            return batch_act(hist, call_keys)

        shape = _chunk_shape(batch_act, history, policy_keys, spec)
        carry = ChunkCarry(state=states, history=history, chunk=jnp.zeros(shape.shape, shape.dtype))

        def step_body(carry: ChunkCarry, t: jax.Array) -> tuple[ChunkCarry, Any]:
            chunk = jax.lax.cond(
                t % ta == 0,
                lambda: call_policy(carry.history, t // ta),
                lambda: carry.chunk,
            )
            action = chunk[:, spec.first_action + t % ta]
            record = jax.vmap(record_fn)(carry.state, action)
            state = jax.vmap(env.step)(carry.state, action)
            history = jax.vmap(push_obs)(carry.history, observe(state))
            return ChunkCarry(state=state, history=history, chunk=chunk), record

        final, records = jax.lax.scan(step_body, carry, jnp.arange(num_steps))
        return states, final.state, records

    return rollout


@flax.struct.dataclass
class StepCarry:
    """What a host-stepped rollout keeps between two policy calls; env axis E first."""

    state: State  # env states [E, ...]
    history: Any  # observation pytree, leaves [E, To, ...], oldest first
    policy_keys: jax.Array  # each episode's policy key [E] (for policies that sample)


def make_chunk_stepper(
    env: Env,
    spec: ChunkSpec,
    record_fn: RecordFn | None = None,
    obs_fn: ObsFn | None = None,
) -> tuple[Callable[[jax.Array], tuple[State, StepCarry]], Callable[..., tuple[StepCarry, Any]]]:
    """The jit-able pieces of a chunk rollout whose policy runs outside the jit.

    ``start(keys [E]) -> (initial states, carry)`` resets the envs (keys split into
    reset and policy keys as in ``make_chunk_rollout``) and fills the histories;
    ``execute(carry, chunk [E, H, Da], num_steps) -> (carry, records [num_steps, E, ...])``
    steps every env ``num_steps`` times (``Ta``, or fewer for a last partial chunk)
    under ``chunk[:, To-1 : To-1+num_steps]`` in one ``lax.scan``. Wrap each in
    ``jax.jit`` (``num_steps`` static): they are the two compiled programs of the loop
    ``host_chunk_rollout`` runs. Arguments as for ``make_chunk_rollout``.
    """
    if not isinstance(spec, ChunkSpec):
        raise TypeError(f"spec must be a ChunkSpec, got {type(spec).__name__}")
    record_fn = default_chunk_record if record_fn is None else record_fn
    obs_fn = _state_obs if obs_fn is None else obs_fn

    def start(keys: jax.Array) -> tuple[State, StepCarry]:
        pairs = jax.vmap(jax.random.split)(keys)
        states = jax.vmap(env.reset)(pairs[:, 0])
        history = jax.vmap(lambda o: init_obs_history(o, spec.obs_horizon))(
            jax.vmap(obs_fn)(states)
        )
        return states, StepCarry(state=states, history=history, policy_keys=pairs[:, 1])

    def execute(carry: StepCarry, chunk: jax.Array, num_steps: int) -> tuple[StepCarry, Any]:
        if not 1 <= num_steps <= spec.action_horizon:
            raise ValueError(f"num_steps must be in [1, Ta={spec.action_horizon}], got {num_steps}")
        actions = jnp.swapaxes(chunk[:, spec.first_action : spec.first_action + num_steps], 0, 1)

        def step_body(c: StepCarry, action: jax.Array) -> tuple[StepCarry, Any]:
            record = jax.vmap(record_fn)(c.state, action)
            state = jax.vmap(env.step)(c.state, action)
            history = jax.vmap(push_obs)(c.history, jax.vmap(obs_fn)(state))
            return c.replace(state=state, history=history), record

        return jax.lax.scan(step_body, carry, actions)

    return start, execute


def host_chunk_rollout(
    start: Callable[[jax.Array], tuple[State, StepCarry]],
    execute: Callable[[StepCarry, jax.Array, int], tuple[StepCarry, Any]],
    policy: HostPolicy,
    keys: jax.Array,
    spec: ChunkSpec,
    num_steps: int,
) -> tuple[State, State, list[Any]]:
    """The host loop of an untraceable policy: compiled ``start``, then per call the
    policy on the host and one compiled ``execute`` of ``Ta`` env steps.

    ``start`` and ``execute`` are ``make_chunk_stepper``'s pieces, jitted (or their
    ``vmap``-ed twins). ``policy(histories, call) -> chunks [E, H, Da]`` (a JAX array)
    is called ``ceil(num_steps / Ta)`` times. Returns (initial states, final states,
    the records of each call, [n_c, E, ...] each, in order: concatenated along the
    first axis they are ``make_chunk_rollout``'s [num_steps, E, ...]).
    """
    init, carry = start(keys)
    parts = []
    for call, first in enumerate(range(0, num_steps, spec.action_horizon)):
        chunk = policy(carry.history, call)  # on the host: not traced
        carry, records = execute(carry, chunk, min(spec.action_horizon, num_steps - first))
        parts.append(records)
    return init, carry.state, parts
