"""Compute dtypes by name, with "auto" for mixed precision where it pays.

"auto" is bfloat16 on accelerators, whose tensor cores run bf16 convolutions and
matrix products several times faster than float32 (``docs/benchmarks.md``), and
float32 on a CPU, where bf16 brings no speed and would change every CPU reference
test. Parameters, optimiser state, normalisation statistics and losses stay float32
whatever the compute dtype: only a trunk's activations and kernels run in it.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

COMPUTE_DTYPES = ("auto", "float32", "bfloat16")


def compute_dtype(name: str, backend: str | None = None) -> jnp.dtype:
    """The dtype ``name`` stands for on ``backend`` (default: JAX's default backend).

    Raises:
      ValueError: for a name outside ``COMPUTE_DTYPES``.
    """
    if name not in COMPUTE_DTYPES:
        raise ValueError(f"compute dtype must be one of {COMPUTE_DTYPES}; got {name!r}")
    if name == "auto":
        backend = backend or jax.default_backend()
        return jnp.dtype(jnp.float32 if backend == "cpu" else jnp.bfloat16)
    return jnp.dtype(name)
