"""Data parallelism over a ``jax.sharding.Mesh`` axis ``data``.

Batches and env batches are split along their leading axis over every
visible device; parameters and optimiser state are replicated. The same code
runs on one device, on many, and on several hosts after
``jax.distributed.initialize()``; nothing here writes communication by hand.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

DATA_AXIS = "data"


def make_mesh(devices: list | None = None) -> Mesh:
    """A 1-D mesh named ``data`` over ``devices`` (default: all devices)."""
    devices = jax.devices() if devices is None else devices
    return Mesh(np.asarray(devices), (DATA_AXIS,))


def device_counts(requested: Sequence[int]) -> list[int]:
    """Device counts for a scaling measurement, 0 read as every visible device;
    ValueError for a count this host does not have."""
    have = jax.device_count()
    counts = [n or have for n in requested]
    bad = [n for n in counts if not 1 <= n <= have]
    if bad:
        raise ValueError(f"--devices {bad}: this host has {have} device(s)")
    return counts


def data_sharding(mesh: Mesh) -> NamedSharding:
    """Leading axis split over ``data``, the rest replicated."""
    return NamedSharding(mesh, PartitionSpec(DATA_AXIS))


def replicated(mesh: Mesh) -> NamedSharding:
    """Every device holds the whole array."""
    return NamedSharding(mesh, PartitionSpec())


def check_divisible(size: int, mesh: Mesh, what: str) -> None:
    """ValueError unless ``size`` splits evenly over the mesh's devices."""
    n = mesh.devices.size
    if size % n:
        raise ValueError(f"{what} = {size} must be a multiple of the {n} devices in the mesh")


def pad_batch(x: jax.Array, size: int) -> jax.Array:
    """``x`` padded along its leading axis to ``size`` rows with copies of its first row
    (a fixed batch shape for one compiled program; the padded rows' results are dropped)."""
    pad = size - x.shape[0]
    return jnp.concatenate([x, jnp.repeat(x[:1], pad, axis=0)]) if pad else x


def shard_batch(tree: Any, mesh: Mesh) -> Any:
    """Constrains (inside jit) or places (outside) a pytree's leading axes over ``data``."""
    sharding = data_sharding(mesh)
    if isinstance(jax.tree.leaves(tree)[0], jax.core.Tracer):
        return jax.lax.with_sharding_constraint(tree, sharding)
    return jax.device_put(tree, sharding)


def replicate(tree: Any, mesh: Mesh) -> Any:
    """Places a pytree on every device of the mesh."""
    return jax.device_put(tree, replicated(mesh))
