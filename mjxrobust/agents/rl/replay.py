"""A device ring buffer of transitions, as a pytree: ``init_replay``, ``insert``, ``sample``.

Why not ``brax.training.replay_buffers.UniformSamplingQueue``: it ravels each
transition into one flat vector of a single dtype, so uint8 camera frames are
stored as float32 (4x the memory); once full, every insert ``jnp.roll``s the
whole buffer (a copy of all of it per step) instead of overwriting in place;
it keeps its PRNG key inside the buffer state rather than taking one; and its
size checks mutate Python state outside jit. Here every leaf keeps its own
dtype and shape ``[N, ...]``, inserts write ``E`` rows at ``position`` modulo
``N`` with one scatter, and ``sample`` takes an explicit key.
"""

from __future__ import annotations

from typing import Any

import flax.struct
import jax
import jax.numpy as jnp


@flax.struct.dataclass
class ReplayBuffer:
    """Ring buffer state; ``data`` leaves are ``[capacity, ...]`` (the transition's shape)."""

    data: Any  # pytree of [N, ...] arrays, one row per transition, dtypes kept
    position: jax.Array  # [] int32, row the next insert writes first
    size: jax.Array  # [] int32, rows filled so far (<= N)

    @property
    def capacity(self) -> int:
        """N, rows the buffer holds (static)."""
        return jax.tree.leaves(self.data)[0].shape[0]


def init_replay(example: Any, capacity: int) -> ReplayBuffer:
    """An empty buffer for transitions shaped like ``example`` (one transition, no batch axis).

    Args:
      example: pytree of arrays (or ``jax.ShapeDtypeStruct``) of one transition.
      capacity: N >= 1 rows.

    Returns:
      A zero-filled buffer with ``position = size = 0``.
    """
    if capacity < 1:
        raise ValueError(f"capacity must be >= 1; got {capacity}")
    data = jax.tree.map(lambda x: jnp.zeros((capacity, *x.shape), x.dtype), example)
    return ReplayBuffer(data=data, position=jnp.zeros((), jnp.int32), size=jnp.zeros((), jnp.int32))


def insert(buffer: ReplayBuffer, batch: Any) -> ReplayBuffer:
    """Writes ``E`` transitions at ``position, ..., position + E - 1`` modulo N.

    When the buffer is full the oldest rows are overwritten first (FIFO).

    Args:
      buffer: the buffer.
      batch: pytree like the buffer's data with leaves ``[E, ...]``, ``E <= N``.

    Returns:
      The buffer with the rows written, ``position`` advanced by E modulo N and
      ``size = min(size + E, N)``.
    """
    capacity = buffer.capacity
    num = jax.tree.leaves(batch)[0].shape[0]
    if num > capacity:
        raise ValueError(f"cannot insert {num} transitions into a buffer of {capacity}")
    rows = (buffer.position + jnp.arange(num)) % capacity

    def write(store: jax.Array, new: jax.Array) -> jax.Array:
        if store.shape[1:] != new.shape[1:]:
            raise ValueError(f"transition leaf {new.shape[1:]} != buffer {store.shape[1:]}")
        return store.at[rows].set(new.astype(store.dtype), unique_indices=True)

    return buffer.replace(
        data=jax.tree.map(write, buffer.data, batch),
        position=(buffer.position + num) % capacity,
        size=jnp.minimum(buffer.size + num, capacity),
    )


def sample(buffer: ReplayBuffer, key: jax.Array, batch_size: int) -> Any:
    """``batch_size`` transitions drawn uniformly with replacement from the filled rows.

    Args:
      buffer: a buffer with ``size >= 1`` (an empty one returns its zero rows).
      key: a ``jax.random.key``.
      batch_size: B.

    Returns:
      Pytree like the buffer's data with leaves ``[B, ...]``.
    """
    idx = jax.random.randint(key, (batch_size,), 0, jnp.maximum(buffer.size, 1))
    return jax.tree.map(lambda x: x[idx], buffer.data)
