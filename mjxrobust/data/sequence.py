"""Sequence sampling for diffusion-policy training (Diffusion Policy's SequenceSampler).

A training sample is an observation history of ``To`` steps and an action
chunk of ``H`` steps that share one window start ``s``::

    obs[k]    = data[clip(s + k, 0, T - 1)]     k = 0 .. To - 1
    action[j] = data[clip(s + j, 0, T - 1)]     j = 0 .. H - 1

The current step is ``t = s + To - 1``: the history is ``obs[t-To+1 .. t]`` and
the chunk starts at ``t - To + 1``, so its first ``To - 1`` actions are the past
and the executed ones are ``action[To-1 : To-1+Ta]``. Exactly as Diffusion
Policy's ``SequenceSampler(sequence_length=H, pad_before=To-1, pad_after=Ta-1)``,
the starts run over ``s = -(To-1) .. T - H + Ta - 1`` and steps outside the
episode repeat its first or last step (edge padding), so every step
``t = 0 .. T - H + Ta + To - 2`` is a current step once and episodes are never
crossed. That is ``T - H + To + Ta - 1`` samples per episode.

Worked example, T = 6, To = 2, H = 4, Ta = 2 (pad_before 1, pad_after 1),
``obs[t] = t`` and ``action[t] = 100 + t``; starts s = -1 .. 6 - 4 + 1 = 3::

    s   t   obs      action                 executed action[1:3]
    -1  0   [0, 0]   [100, 100, 101, 102]   [100, 101]
     0  1   [0, 1]   [100, 101, 102, 103]   [101, 102]
     1  2   [1, 2]   [101, 102, 103, 104]   [102, 103]
     2  3   [2, 3]   [102, 103, 104, 105]   [103, 104]
     3  4   [3, 4]   [103, 104, 105, 105]   [104, 105]

The arrays stay whole on device ``[E, T, ...]``; an index ``[N, 2]`` of
(episode, start) rows (`make_index`) names the samples, and `gather_sequences`
is a pure ``jnp`` gather, so sampling a batch is one jitted call.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

KeySpec = Sequence[str] | Mapping[str, str]


@dataclasses.dataclass(frozen=True)
class SequenceSpec:
    """Horizons of a diffusion-policy sample.

    Diffusion Policy executes ``action[To-1 : To-1+Ta]`` of each predicted
    chunk; it does not assert that this slice fits and silently executes fewer
    than ``Ta`` actions when it does not. We require it:
    ``H >= To - 1 + Ta`` (Push-T defaults To=2, Ta=8, H=16 pass). This also
    keeps ``pad_before`` and ``pad_after`` below ``H``, so Diffusion Policy's
    clamping of the pads to ``H - 1`` never applies.

    Attributes:
        obs_horizon: To, observation steps per sample (>= 1).
        pred_horizon: H, action steps predicted per sample.
        action_horizon: Ta, action steps executed per prediction (>= 1).

    Raises:
        ValueError: A horizon is not a positive int, or ``H < To - 1 + Ta``.
    """

    obs_horizon: int
    pred_horizon: int
    action_horizon: int

    def __post_init__(self):
        for name in ("obs_horizon", "pred_horizon", "action_horizon"):
            value = getattr(self, name)
            if not isinstance(value, int | np.integer) or isinstance(value, bool) or value < 1:
                raise ValueError(f"SequenceSpec.{name} must be an int >= 1, got {value!r}")
        to, h, ta = self.obs_horizon, self.pred_horizon, self.action_horizon
        if h < to - 1 + ta:
            raise ValueError(
                f"SequenceSpec: pred_horizon H={h} must be >= obs_horizon - 1 + action_horizon "
                f"= {to} - 1 + {ta} = {to - 1 + ta}, so that the executed actions "
                f"action[To-1 : To-1+Ta] lie inside the chunk; raise H or lower To/Ta"
            )

    @property
    def pad_before(self) -> int:
        """Steps of edge padding before an episode: To - 1."""
        return self.obs_horizon - 1

    @property
    def pad_after(self) -> int:
        """Steps of edge padding after an episode: Ta - 1."""
        return self.action_horizon - 1

    @property
    def action_slice(self) -> slice:
        """The executed part of a chunk: ``slice(To - 1, To - 1 + Ta)``."""
        return slice(self.obs_horizon - 1, self.obs_horizon - 1 + self.action_horizon)

    def num_windows(self, episode_len: int) -> int:
        """Samples per episode of `episode_len` steps: ``T - H + To + Ta - 1`` (may be <= 0)."""
        return episode_len - self.pred_horizon + self.pad_before + self.pad_after + 1


def make_index(
    num_episodes: int,
    episode_len: int,
    spec: SequenceSpec,
    episode_ids: Sequence[int] | np.ndarray | None = None,
) -> np.ndarray:
    """Lists every sample of every episode as an (episode, start) row.

    Rows are episode-major with starts ascending,
    ``start = -(To-1) .. T - H + Ta - 1`` (negative starts are the padded
    beginnings; see the module docstring).

    Args:
        num_episodes: E, episodes in the arrays.
        episode_len: T, steps per episode (all episodes have the same length).
        spec: The horizons.
        episode_ids: Episodes to index (e.g. a train split), or None for all.

    Returns:
        int32 array ``[N, 2]``, ``N = len(episode_ids) * spec.num_windows(T)``.

    Raises:
        ValueError: An episode id is out of range, or T is too short to give
            one sample.
    """
    ids = np.arange(num_episodes) if episode_ids is None else np.asarray(episode_ids)
    if ids.ndim != 1 or (ids.size and (ids.min() < 0 or ids.max() >= num_episodes)):
        raise ValueError(
            f"make_index: episode_ids must be a 1-D list of ids in [0, {num_episodes}), "
            f"got {ids.tolist()}"
        )
    n = spec.num_windows(episode_len)
    if n < 1:
        raise ValueError(
            f"make_index: episodes of {episode_len} steps are too short for {spec}: need "
            f"T >= H - To - Ta + 2 = {episode_len - n + 1} for one sample"
        )
    starts = np.arange(-spec.pad_before, -spec.pad_before + n)
    rows = np.stack(np.broadcast_arrays(ids[:, None], starts[None, :]), axis=-1)
    return rows.reshape(-1, 2).astype(np.int32)


def split_episodes(
    num_episodes: int, val_fraction: float, seed: int
) -> tuple[np.ndarray, np.ndarray]:
    """Splits episode ids into disjoint train and validation sets.

    As Diffusion Policy's ``get_val_mask``: ``round(E * val_fraction)``
    validation episodes, at least 1 and at most ``E - 1`` when
    ``val_fraction > 0``, none when it is 0; chosen by a seeded permutation.

    Args:
        num_episodes: E.
        val_fraction: Fraction of episodes for validation, in [0, 1).
        seed: Seed of the choice (same seed, same split).

    Returns:
        ``(train_ids, val_ids)``, sorted int64 arrays covering ``0 .. E-1``.

    Raises:
        ValueError: E < 1, a fraction outside [0, 1), or val_fraction > 0 with
            E < 2.
    """
    if num_episodes < 1:
        raise ValueError(f"split_episodes: num_episodes must be >= 1, got {num_episodes}")
    if not 0.0 <= val_fraction < 1.0:
        raise ValueError(f"split_episodes: val_fraction must be in [0, 1), got {val_fraction}")
    num_val = 0
    if val_fraction > 0:
        if num_episodes < 2:
            raise ValueError("split_episodes: a validation split needs at least 2 episodes")
        num_val = min(max(1, round(num_episodes * val_fraction)), num_episodes - 1)
    perm = np.random.default_rng(seed).permutation(num_episodes)
    return np.sort(perm[num_val:]), np.sort(perm[:num_val])


def _lookup(arrays: Mapping[str, Any], path: str) -> Any:
    """Finds `path` in `arrays`: a flat "a/b" key or a path through nested dicts."""
    if path in arrays:
        return arrays[path]
    node: Any = arrays
    for part in path.split("/"):
        if not isinstance(node, Mapping) or part not in node:
            raise KeyError(f"key {path!r} is not in the arrays (top-level keys: {sorted(arrays)})")
        node = node[part]
    return node


def _named(keys: KeySpec, what: str) -> dict[str, str]:
    """Maps output names to paths: a Mapping as given, a sequence by last path component."""
    if isinstance(keys, str):
        keys = (keys,)
    if isinstance(keys, Mapping):
        return dict(keys)
    named: dict[str, str] = {}
    for path in keys:
        name = path.rsplit("/", 1)[-1]
        if name in named:
            raise ValueError(
                f"{what}: {named[name]!r} and {path!r} would both be named {name!r}; "
                "pass a dict {name: path} instead"
            )
        named[name] = path
    return named


def _window(arr: Any, index: jnp.ndarray, length: int) -> jnp.ndarray:
    """Gathers ``arr[e, clip(s + k, 0, T-1)]`` for k < length: ``[E, T, ...] -> [B, length, ...]``."""
    arr = jnp.asarray(arr)
    if arr.ndim < 2:
        raise ValueError(f"expected an array [E, T, ...], got shape {arr.shape}")
    steps = jnp.clip(index[:, 1:2] + jnp.arange(length), 0, arr.shape[1] - 1)
    return arr[index[:, 0:1], steps]


def _check_index(index: Any) -> jnp.ndarray:
    index = jnp.asarray(index)
    if index.ndim != 2 or index.shape[1] != 2:
        raise ValueError(f"index must have shape [B, 2] (episode, start), got {index.shape}")
    return index


def gather_sequences(
    arrays: Mapping[str, Any],
    index: Any,
    spec: SequenceSpec,
    obs_keys: KeySpec,
    action_key: str = "action",
) -> dict[str, Any]:
    """Gathers observation histories and action chunks for rows of an index.

    Pure ``jnp``; jit it with `spec`, `obs_keys` and `action_key` static (e.g.
    ``jax.jit(gather_sequences, static_argnums=(2, 3, 4))`` with a tuple of
    keys). Dtypes are kept (frames stay uint8). Rows must come from
    `make_index` for these arrays; out-of-range episodes are clamped, not
    reported, under jit.

    Args:
        arrays: Nested dict (or flat "/"-keyed dict) of arrays ``[E, T, ...]``,
            e.g. ``DemoStore.steps`` or the output of `to_device`.
        index: Rows ``[B, 2]`` of (episode, start) from `make_index`.
        spec: The horizons.
        obs_keys: Paths of the observation streams (e.g.
            ``("obs/proprio", "obs/rgb")``), named in the output by their last
            component (``"proprio"``, ``"rgb"``), or a dict ``{name: path}``.
        action_key: Path of the actions ``[E, T, Da]``.

    Returns:
        ``{"obs": {name: [B, To, ...]}, "action": [B, H, Da]}``.

    Raises:
        KeyError: A path is missing. ValueError: the index is not ``[B, 2]``,
            arrays differ in E or T, or two obs keys share a name.
    """
    index = _check_index(index)
    named = _named(obs_keys, "gather_sequences")
    leaves = {name: _lookup(arrays, path) for name, path in named.items()}
    action = _lookup(arrays, action_key)
    _check_lead(dict(leaves, **{f"<action {action_key}>": action}))
    return {
        "obs": {name: _window(x, index, spec.obs_horizon) for name, x in leaves.items()},
        "action": _window(action, index, spec.pred_horizon),
    }


def gather_states(
    arrays: Mapping[str, Any],
    index: Any,
    spec: SequenceSpec,
    state_keys: KeySpec = ("qpos",),
) -> dict[str, Any]:
    """Gathers stored states for the To observation steps of each row.

    The re-rendering hook: with ``qpos`` (and whatever else the renderer
    reads) for ``obs[t-To+1 .. t]``, a caller can render the camera frames of a
    sample under a freshly sampled variation instead of storing frames. Same
    windows and padding as the observations of `gather_sequences`.

    Args:
        arrays: Nested or flat dict of arrays ``[E, T, ...]``.
        index: Rows ``[B, 2]`` of (episode, start) from `make_index`.
        spec: The horizons.
        state_keys: Paths of the state arrays (named by last component), or a
            dict ``{name: path}``.

    Returns:
        ``{name: [B, To, ...]}``, e.g. ``{"qpos": [B, To, nq]}``.

    Raises:
        KeyError: A path is missing. ValueError: bad index or shapes.
    """
    index = _check_index(index)
    leaves = {name: _lookup(arrays, p) for name, p in _named(state_keys, "gather_states").items()}
    _check_lead(leaves)
    return {name: _window(x, index, spec.obs_horizon) for name, x in leaves.items()}


def _check_lead(leaves: Mapping[str, Any]) -> None:
    """Raises ValueError unless all arrays share their leading ``[E, T]``."""
    leads = {name: tuple(np.shape(x)[:2]) for name, x in leaves.items()}
    if len(set(leads.values())) > 1:
        raise ValueError(f"arrays must share their leading [E, T] dims, got {leads}")


def sample_index(key: jax.Array, index: Any, batch_size: int) -> jnp.ndarray:
    """Draws `batch_size` rows of `index` uniformly, with replacement.

    Args:
        key: PRNG key.
        index: ``[N, 2]`` from `make_index` (best placed on device once).
        batch_size: B.

    Returns:
        ``[B, 2]`` rows of `index`.

    Raises:
        ValueError: The index is empty or not ``[N, 2]``.
    """
    index = _check_index(index)
    if index.shape[0] == 0:
        raise ValueError("sample_index: the index is empty; there are no samples to draw")
    rows = jax.random.randint(key, (batch_size,), 0, index.shape[0])
    return index[rows]


def sample_batch(
    key: jax.Array,
    arrays: Mapping[str, Any],
    index: Any,
    batch_size: int,
    spec: SequenceSpec,
    obs_keys: KeySpec,
    action_key: str = "action",
) -> dict[str, Any]:
    """Samples a training batch: `sample_index` then `gather_sequences`.

    Pure; jit it with `batch_size`, `spec`, `obs_keys` and `action_key` static.
    For re-rendering, call `sample_index` and pass the same rows to
    `gather_sequences` and `gather_states`.

    Args:
        key: PRNG key; same key, same batch.
        arrays: Nested or flat dict of arrays ``[E, T, ...]`` on device.
        index: ``[N, 2]`` from `make_index`.
        batch_size: B.
        spec: The horizons.
        obs_keys: See `gather_sequences`.
        action_key: See `gather_sequences`.

    Returns:
        ``{"obs": {name: [B, To, ...]}, "action": [B, H, Da]}``.
    """
    rows = sample_index(key, index, batch_size)
    return gather_sequences(arrays, rows, spec, obs_keys, action_key)


def to_device(
    store: Any,
    keys: Sequence[str],
    dtype_map: Mapping[str, Any] | None = None,
    device: Any = None,
) -> dict[str, Any]:
    """Copies only the needed step arrays of a store onto the device.

    With a memory-mapped store, only these keys are ever read from disk.
    Float arrays become float32 unless `dtype_map` says otherwise; integer
    arrays, frames (uint8) and bools keep their dtype.

    Args:
        store: A ``DemoStore`` (its ``.steps`` is used) or a nested dict of
            arrays ``[E, T, ...]``.
        keys: Step paths relative to ``steps``, e.g. ``["action", "obs/proprio",
            "obs/rgb", "qpos"]``.
        dtype_map: Optional ``{path: dtype}`` overriding the default cast.
        device: A ``jax.Device`` or ``Sharding`` for ``jax.device_put``; None
            for the default device.

    Returns:
        A nested dict mirroring the store layout with only `keys`, as jax
        arrays.

    Raises:
        KeyError: A key is missing from the store, or `dtype_map` names a key
            not in `keys`.
    """
    steps = getattr(store, "steps", store)
    dtype_map = dict(dtype_map or {})
    if unknown := sorted(set(dtype_map) - set(keys)):
        raise KeyError(f"to_device: dtype_map names {unknown}, which are not in keys {list(keys)}")
    out: dict[str, Any] = {}
    for path in keys:
        arr = _lookup(steps, path)
        dtype = dtype_map.get(path)
        if dtype is None:
            dtype = np.float32 if np.issubdtype(arr.dtype, np.floating) else arr.dtype
        host = np.asarray(arr).astype(dtype, copy=False)
        node = out
        *parents, leaf = path.split("/")
        for part in parents:
            node = node.setdefault(part, {})
        node[leaf] = jax.device_put(host, device)
    return out
