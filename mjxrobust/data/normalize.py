"""Min-max normalisation of low-dimensional streams to [-1, 1].

This is Diffusion Policy's ``LinearNormalizer`` in its ``"limits"`` mode
(``output_min=-1, output_max=1, range_eps=1e-4, fit_offset=True``): per feature,

    normalize(x)   = 2 * (x - low) / (high - low) - 1
    unnormalize(y) = (y + 1) * (high - low) / 2 + low

with ``low``/``high`` the per-feature min/max of the fitting data, so the data
minimum maps to -1 and the maximum to +1. A feature whose range is below
``eps`` (a constant joint, a fixed gripper) would divide by ~0; like Diffusion
Policy it is given the range of the output interval instead, ``high - low = 2``
(unit scale) with ``low = min - 1``, so the stored constant maps to exactly 0,
deviations from it pass through unscaled, and nothing is ever NaN.

A normaliser tree is a nested dict whose leaves are `Normalizer` pytrees (e.g.
``{"action": ..., "obs": {"proprio": ...}}``); `to_dict` / `from_dict` turn it
into plain JSON and back, bit-exact in float32, so the stats can be saved
beside a checkpoint.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import flax.struct
import jax.numpy as jnp
import numpy as np

_LEAF_TAG = "__normalizer__"
_MODE = "limits"


@flax.struct.dataclass
class Normalizer:
    """Per-feature min-max limits of one stream.

    Attributes:
        low: Value mapped to -1, shape = feature shape (e.g. ``[Da]``), float32.
        high: Value mapped to +1, same shape; ``high > low`` everywhere.
    """

    low: jnp.ndarray  # [...feature] float32
    high: jnp.ndarray  # [...feature] float32

    @property
    def feature_shape(self) -> tuple[int, ...]:
        """Shape of one feature vector (the trailing dims it normalises)."""
        return tuple(self.low.shape)


NormalizerTree = Normalizer | Mapping[str, Any]


def fit_normalizer(x: Any, eps: float = 1e-4, batch_ndim: int = 1) -> Normalizer:
    """Fits min-max limits over the leading `batch_ndim` axes of `x`.

    Args:
        x: Data ``[N, ...feature]`` (or ``[E, T, ...feature]`` with
            ``batch_ndim=2``); numpy or jax, any real dtype.
        eps: Features whose range ``max - min`` is below `eps` get
            ``low = min - 1, high = min + 1`` (unit scale, as Diffusion Policy),
            so they normalise to 0 at their value instead of dividing by ~0.
        batch_ndim: Number of leading axes reduced over.

    Returns:
        A `Normalizer` with float32 ``low``/``high`` of the feature shape.

    Raises:
        ValueError: `x` has fewer than `batch_ndim` axes or no samples.
    """
    x = jnp.asarray(x)
    if batch_ndim < 1 or x.ndim < batch_ndim:
        raise ValueError(
            f"fit_normalizer: x has shape {x.shape}; need at least batch_ndim={batch_ndim} "
            "leading sample axes (pass [N, ...feature])"
        )
    if math.prod(x.shape[:batch_ndim]) == 0:
        raise ValueError(f"fit_normalizer: x of shape {x.shape} has no samples to fit")
    x = x.astype(jnp.float32)
    axes = tuple(range(batch_ndim))
    x_min, x_max = jnp.min(x, axis=axes), jnp.max(x, axis=axes)
    flat = (x_max - x_min) < eps
    low = jnp.where(flat, x_min - 1.0, x_min)
    high = jnp.where(flat, x_min + 1.0, x_max)
    return Normalizer(low=low, high=high)


def fit_joint_normalizer(parts: Any, eps: float = 1e-4, batch_ndim: int = 1) -> Normalizer:
    """One normaliser over several datasets of the same feature shape (the union of
    their samples), e.g. the actions of every task of a multi-task policy, whose action
    space is shared.

    Args:
        parts: sequence of arrays ``[..., *feature]`` whose leading ``batch_ndim`` axes
            are samples; the leading sizes may differ between parts.
        eps: as ``fit_normalizer``.
        batch_ndim: leading sample axes of every part.

    Raises:
        ValueError: no parts, or parts of different feature shapes.
    """
    parts = [jnp.asarray(p) for p in parts]
    if not parts:
        raise ValueError("fit_joint_normalizer: no datasets given")
    features = {p.shape[batch_ndim:] for p in parts}
    if len(features) != 1:
        raise ValueError(f"fit_joint_normalizer: parts have different feature shapes {features}")
    (feature,) = features
    flat = [p.reshape((-1,) + feature) for p in parts]
    return fit_normalizer(jnp.concatenate(flat), eps=eps, batch_ndim=1)


def _check_feature(n: Normalizer, x: jnp.ndarray, fn: str) -> None:
    """Raises ValueError unless `x` ends in the normaliser's feature shape."""
    feature = n.feature_shape
    if x.ndim < len(feature) or tuple(x.shape[x.ndim - len(feature) :]) != feature:
        raise ValueError(
            f"{fn}: x has shape {x.shape}, which does not end in the normaliser's feature "
            f"shape {feature}"
        )


def normalize(n: Normalizer, x: Any) -> jnp.ndarray:
    """Maps `x` into [-1, 1] by the fitted limits.

    Args:
        n: The stream's `Normalizer`.
        x: Data ``[..., *feature]``; any leading dims (B, To, ...).

    Returns:
        ``2 * (x - low) / (high - low) - 1``, same shape, float32.

    Raises:
        ValueError: The trailing dims of `x` are not ``n.feature_shape``.
    """
    x = jnp.asarray(x)
    _check_feature(n, x, "normalize")
    return (x - n.low) / (n.high - n.low) * 2.0 - 1.0


def unnormalize(n: Normalizer, x: Any) -> jnp.ndarray:
    """Inverse of `normalize`.

    Args:
        n: The stream's `Normalizer`.
        x: Normalised data ``[..., *feature]``.

    Returns:
        ``(x + 1) * (high - low) / 2 + low``, same shape, float32.

    Raises:
        ValueError: The trailing dims of `x` are not ``n.feature_shape``.
    """
    x = jnp.asarray(x)
    _check_feature(n, x, "unnormalize")
    return (x + 1.0) * ((n.high - n.low) * 0.5) + n.low


def fit_normalizers(tree: Mapping[str, Any], eps: float = 1e-4, batch_ndim: int = 1) -> dict:
    """Fits a `Normalizer` to every leaf of a nested dict of arrays.

    Args:
        tree: Nested dict of arrays ``[N, ...feature]`` (e.g.
            ``{"action": [N, Da], "obs": {"proprio": [N, Do]}}``).
        eps: See `fit_normalizer`.
        batch_ndim: See `fit_normalizer`.

    Returns:
        A dict of the same structure with `Normalizer` leaves.
    """
    if not isinstance(tree, Mapping):
        raise ValueError(f"fit_normalizers: expected a dict of arrays, got {type(tree).__name__}")
    return {
        k: fit_normalizers(v, eps, batch_ndim)
        if isinstance(v, Mapping)
        else fit_normalizer(v, eps, batch_ndim)
        for k, v in tree.items()
    }


def _map_tree(fn, norms: NormalizerTree, tree: Any, where: str) -> Any:
    """Applies ``fn(normalizer, leaf)`` over `tree`, whose keys must all be in `norms`."""
    if isinstance(norms, Normalizer):
        if isinstance(tree, Mapping):
            raise ValueError(f"{where or 'tree'}: has one normaliser but the data is a dict")
        return fn(norms, tree)
    if not isinstance(tree, Mapping):
        raise ValueError(f"{where or 'tree'}: has a dict of normalisers but the data is an array")
    out = {}
    for k, v in tree.items():
        if k not in norms:
            raise ValueError(
                f"no normaliser for {where + '/' if where else ''}{k}; normalisers exist for "
                f"{sorted(norms)} (fit one for it, or leave it out of the data)"
            )
        out[k] = _map_tree(fn, norms[k], v, f"{where}/{k}" if where else k)
    return out


def normalize_tree(norms: NormalizerTree, tree: Any) -> Any:
    """Normalises every leaf of `tree` by the matching leaf of `norms`.

    Args:
        norms: Normaliser tree (from `fit_normalizers`), possibly with more
            keys than `tree`.
        tree: Nested dict of arrays ``[..., *feature]``.

    Returns:
        A dict of the same structure as `tree` with normalised leaves.

    Raises:
        ValueError: A key of `tree` has no normaliser, or a shape mismatch.
    """
    return _map_tree(normalize, norms, tree, "")


def unnormalize_tree(norms: NormalizerTree, tree: Any) -> Any:
    """Inverse of `normalize_tree`; same arguments and errors."""
    return _map_tree(unnormalize, norms, tree, "")


def _leaf_to_dict(n: Normalizer, where: str) -> dict[str, Any]:
    low = np.asarray(n.low, dtype=np.float32)
    high = np.asarray(n.high, dtype=np.float32)
    if not (np.all(np.isfinite(low)) and np.all(np.isfinite(high))):
        raise ValueError(
            f"normaliser {where or '<root>'} has non-finite limits; refit on finite data"
        )
    # float32 -> Python float (float64) is exact and JSON keeps float64 exactly.
    return {
        _LEAF_TAG: _MODE,
        "shape": list(low.shape),
        "low": low.astype(np.float64).tolist(),
        "high": high.astype(np.float64).tolist(),
    }


def to_dict(norms: NormalizerTree, _where: str = "") -> dict[str, Any]:
    """Converts a normaliser tree to a JSON-serialisable dict.

    Each `Normalizer` becomes ``{"__normalizer__": "limits", "shape": [...],
    "low": nested list, "high": nested list}``; dicts stay dicts. Values are
    float32 written as Python floats, so `from_dict` restores them bit-exactly
    after ``json.dumps``/``json.loads``.

    Args:
        norms: A `Normalizer` or a nested dict of them.

    Returns:
        A dict of plain Python lists, floats and strings.

    Raises:
        ValueError: A limit is non-finite, or a key is not a string or starts
            with "__".
    """
    if isinstance(norms, Normalizer):
        return _leaf_to_dict(norms, _where)
    if not isinstance(norms, Mapping):
        raise ValueError(
            f"to_dict: {_where or '<root>'} is a {type(norms).__name__}, not a normaliser"
        )
    out = {}
    for k, v in norms.items():
        if not isinstance(k, str) or k.startswith("__"):
            raise ValueError(f"to_dict: key {k!r} must be a string not starting with '__'")
        out[k] = to_dict(v, f"{_where}/{k}" if _where else k)
    return out


def _leaf_from_dict(d: Mapping[str, Any], where: str) -> Normalizer:
    if d.get(_LEAF_TAG) != _MODE:
        raise ValueError(f"from_dict: {where}: unknown normaliser mode {d.get(_LEAF_TAG)!r}")
    try:
        shape = tuple(int(s) for s in d["shape"])
        low = np.asarray(d["low"], dtype=np.float64)
        high = np.asarray(d["high"], dtype=np.float64)
    except (KeyError, TypeError, ValueError) as err:
        raise ValueError(f"from_dict: {where}: malformed normaliser entry ({err})") from None
    if low.shape != shape or high.shape != shape:
        raise ValueError(
            f"from_dict: {where}: low {low.shape} / high {high.shape} do not match shape {shape}"
        )
    if not np.all(high > low):
        raise ValueError(f"from_dict: {where}: needs high > low for every feature")
    return Normalizer(low=jnp.asarray(low, jnp.float32), high=jnp.asarray(high, jnp.float32))


def from_dict(d: Mapping[str, Any], _where: str = "") -> NormalizerTree:
    """Rebuilds a normaliser tree written by `to_dict`.

    Args:
        d: The dict (e.g. from ``json.load``).

    Returns:
        A `Normalizer` or nested dict of them, float32.

    Raises:
        ValueError: The dict is not in `to_dict`'s format.
    """
    where = _where or "<root>"
    if not isinstance(d, Mapping):
        raise ValueError(f"from_dict: {where} is a {type(d).__name__}, expected a dict")
    if _LEAF_TAG in d:
        return _leaf_from_dict(d, where)
    return {k: from_dict(v, f"{_where}/{k}" if _where else k) for k, v in d.items()}
