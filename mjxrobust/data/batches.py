"""Training batches drawn on device, with camera frames re-rendered from stored states.

Demonstration stores keep MJX states, so image datasets cost no disk: each
batch gathers the stored ``qpos`` of its observation windows and renders the
cameras inside the same jit as the update (``render_fn`` is injected by the
caller, who knows the task). Low-dimensional streams and actions are
normalised to [-1, 1] with normalisers fitted on the training episodes.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import jax
import jax.numpy as jnp

from mjxrobust.data import normalize as norm_lib
from mjxrobust.data import sequence as seq_lib

RenderFn = Callable[[jax.Array], jax.Array]  # qpos [nq] -> rgb [C, H, W, 3] uint8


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
) -> Callable[[jax.Array], dict[str, Any]]:
    """Builds ``sample_batch_fn(key) -> batch`` for a learner's ``make_train_chunk``.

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

    Returns:
      A pure function of a key giving ``{"obs": {...}, "action": [B, H, Da]}``.
    """
    missing = [k for k in (*lowdim_keys, "action") if k not in normalizers]
    if missing:
        raise ValueError(f"no normaliser for {missing}; fit them on the training episodes")
    lowdim = tuple(sorted(lowdim_keys.items()))

    def sample_batch_fn(key: jax.Array) -> dict[str, Any]:
        rows = seq_lib.sample_index(key, index, batch_size)
        batch = seq_lib.gather_sequences(arrays, rows, spec, dict(lowdim), action_key)
        obs = {k: norm_lib.normalize(normalizers[k], v) for k, v in batch["obs"].items()}
        if render_fn is not None:
            states = seq_lib.gather_states(arrays, rows, spec, {"state": state_key})["state"]
            flat = states.reshape((-1,) + states.shape[2:])
            rgb = jax.vmap(render_fn)(flat)
            obs["rgb"] = rgb.reshape(states.shape[:2] + rgb.shape[1:])
        action = norm_lib.normalize(normalizers["action"], batch["action"])
        return {"obs": obs, "action": action.astype(jnp.float32)}

    return sample_batch_fn
