"""Training batches drawn on device, with camera frames re-rendered from stored states.

Demonstration stores keep MJX states, so image datasets cost no disk: each
batch gathers the stored ``qpos`` of its observation windows and renders the
cameras inside the same jit as the update (``render_fn`` is injected by the
caller, who knows the task). Low-dimensional streams and actions are
normalised to [-1, 1] with normalisers fitted on the training episodes.

Multi-task training (DisDP Sec. 4: one policy over ten Colosseum tasks) keeps one
store per task, since the tasks' states differ in size: ``make_multitask_sample_batch_fn``
draws an equal sub-batch from every task's own sampler (each rendering with its
own task's scene) and concatenates them, with ``obs["task"]`` the task index.

A sampler keeps its arrays apart from its code (``Sampler``): the jitted train step
takes them as an argument. Device arrays a jitted function closes over are compiled
into the program as constants, so a store (and above all a frame cache of several
GB) would be copied into the executable, its compile slowed for minutes and the
device made to hold it twice.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import jax
import jax.numpy as jnp

from mjxrobust.data import normalize as norm_lib
from mjxrobust.data import sequence as seq_lib

RenderFn = Callable[[jax.Array], jax.Array]  # qpos [nq] -> rgb [C, H, W, 3] uint8
Batch = dict[str, Any]


@dataclasses.dataclass(frozen=True)
class Sampler:
    """A batch sampler: the pure ``fn(data, key) -> batch`` and the device arrays
    ``data`` (a pytree) it reads. Jitted code calls ``fn`` with ``data`` passed in as
    an argument (``learner.make_train_chunk``). It is deliberately not callable with a
    key alone: jitting such a call would close over ``data`` again."""

    fn: Callable[[Any, jax.Array], Batch]
    data: Any


def make_sample_batch_fn(
    arrays: Mapping[str, Any],
    index: jax.Array,
    spec: seq_lib.SequenceSpec,
    normalizers: Mapping[str, norm_lib.Normalizer],
    batch_size: int,
    lowdim_keys: Mapping[str, str],
    action_key: str = "action",
    render_fn: RenderFn | None = None,
    state_key: str = "qpos",
    frame_key: str | None = None,
) -> Sampler:
    """Builds the ``Sampler`` of one store for a learner's ``make_train_chunk``.

    Args:
      arrays: nested dict of step arrays ``[E, T, ...]`` already on device.
      index: ``[N, 2]`` (episode, start) rows of the training episodes.
      spec: To, H and Ta.
      normalizers: one per low-dim stream name and ``"action"``.
      batch_size: B.
      lowdim_keys: ``{name: path}`` of low-dim observation streams, e.g.
        ``{"proprio": "obs/proprio"}`` (empty for image-only policies).
      action_key: path of the actions.
      render_fn: when given, ``obs["rgb"]`` is rendered from the stored states.
      state_key: path of the stored states ``render_fn`` reads.
      frame_key: instead of ``render_fn``, the path of frames ``[E, T, C, H, W, 3]``
        rendered beforehand (``render_stored_frames``); ``obs["rgb"]`` is gathered from
        them, the same windows as the states.

    Returns:
      A ``Sampler`` over ``{"arrays": arrays, "index": index}`` whose ``fn(data, key)``
      gives ``{"obs": {...}, "action": [B, H, Da]}``.
    """
    if render_fn is not None and frame_key is not None:
        raise ValueError("give render_fn or frame_key, not both: the frames come from one")
    missing = [k for k in (*lowdim_keys, "action") if k not in normalizers]
    if missing:
        raise ValueError(f"no normaliser for {missing}; fit them on the training episodes")
    lowdim = tuple(sorted(lowdim_keys.items()))

    @jax.named_scope("sample_batch")  # a profile's name for this stage (eval.bench profile)
    def sample_batch_fn(data: Any, key: jax.Array) -> Batch:
        arrays = data["arrays"]
        rows = seq_lib.sample_index(key, data["index"], batch_size)
        batch = seq_lib.gather_sequences(arrays, rows, spec, dict(lowdim), action_key)
        obs = {k: norm_lib.normalize(normalizers[k], v) for k, v in batch["obs"].items()}
        if render_fn is not None:
            states = seq_lib.gather_states(arrays, rows, spec, {"state": state_key})["state"]
            flat = states.reshape((-1,) + states.shape[2:])
            with jax.named_scope("render"):
                rgb = jax.vmap(render_fn)(flat)
            obs["rgb"] = rgb.reshape(states.shape[:2] + rgb.shape[1:])
        elif frame_key is not None:
            obs["rgb"] = seq_lib.gather_states(arrays, rows, spec, {"rgb": frame_key})["rgb"]
        action = norm_lib.normalize(normalizers["action"], batch["action"])
        return {"obs": obs, "action": action.astype(jnp.float32)}

    return Sampler(sample_batch_fn, {"arrays": arrays, "index": index})


def render_stored_frames(render_fn: RenderFn, states: jax.Array, chunk: int = 256) -> jax.Array:
    """Every stored state's frames, rendered once: ``[E, T, ...]`` states to ``[E, T, C, H,
    W, 3]`` frames, for ``make_sample_batch_fn(frame_key=...)``.

    Trades device memory (``E * T * C * H * W * 3`` bytes) for the render in every
    training step. The renderer is a pure function of the state, so the batches are the
    ones ``render_fn`` gives in the step. Episodes go through ``lax.map`` about
    ``chunk`` states at a time, which bounds the renderer's scratch memory: its rays
    times the scene's geoms. On an H100 a 15,000-state tabletop store (four 64x64
    cameras) peaked at 3.8 GB and compiled in 12 s at 256 states, against 12.5 GB and
    26 s at 1,024; either renders in under a second.
    """
    if states.ndim < 2:
        raise ValueError(f"states must be [E, T, ...]; got shape {states.shape}")
    per_episode = jax.vmap(render_fn)
    episodes = max(1, chunk // states.shape[1])
    return jax.jit(lambda s: jax.lax.map(per_episode, s, batch_size=episodes))(states)


def per_task_batch_size(batch_size: int, num_tasks: int) -> int:
    """Rows each task contributes to a balanced multi-task batch.

    Raises:
      ValueError: if ``batch_size`` is not a positive multiple of ``num_tasks``.
    """
    if num_tasks < 1:
        raise ValueError(f"num_tasks must be >= 1; got {num_tasks}")
    if batch_size < num_tasks or batch_size % num_tasks:
        raise ValueError(
            f"batch_size {batch_size} must be a positive multiple of the {num_tasks} tasks, so "
            f"every task gets an equal share; use e.g. {max(1, batch_size // num_tasks) * num_tasks}"
        )
    return batch_size // num_tasks


def make_multitask_sample_batch_fn(task_samplers: Sequence[Sampler]) -> Sampler:
    """Builds a balanced multi-task ``Sampler``.

    Task ``i``'s rows come from ``task_samplers[i]`` (a ``make_sample_batch_fn`` over its
    own store, with its own ``render_fn``) drawn with ``fold_in(key, i)``; the sub-batches
    are concatenated in task order and ``obs["task"]`` [B] int32 holds each row's task
    index.

    Args:
      task_samplers: one sampler per task, each giving ``B / num_tasks`` rows of the same
        observation streams and action shape.

    Returns:
      A ``Sampler`` over the tuple of the tasks' data whose ``fn(data, key)`` gives
      ``{"obs": {..., "task": [B]}, "action": [B, H, Da]}``.
    """
    if not task_samplers:
        raise ValueError("make_multitask_sample_batch_fn needs at least one task sampler")
    fns = tuple(s.fn for s in task_samplers)

    def sample_batch_fn(data: Any, key: jax.Array) -> Batch:
        pairs = enumerate(zip(fns, data, strict=True))
        parts = [fn(d, jax.random.fold_in(key, i)) for i, (fn, d) in pairs]
        for i, part in enumerate(parts):
            b = part["action"].shape[0]
            part["obs"]["task"] = jnp.full((b,), i, jnp.int32)
        return jax.tree.map(lambda *xs: jnp.concatenate(xs, axis=0), *parts)

    return Sampler(sample_batch_fn, tuple(s.data for s in task_samplers))
