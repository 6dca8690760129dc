"""Device memory figures for benchmarks and evaluation reports.

Two views, because they answer different questions:

* ``program_memory(compiled)``: what XLA planned for one compiled program
  (``Compiled.memory_analysis()``): its arguments, outputs, the buffers donated
  outputs reuse, and its scratch ("temp"). Deterministic for a program and
  available on every backend, so a CPU run predicts a GPU program's scratch
  only roughly (the compiled programs differ) but a setting's change exactly.
* ``device_peak_bytes()``: the allocator's high-water mark of the process
  (``Device.memory_stats()["peak_bytes_in_use"]``): everything live at once,
  the figure that decides whether a run fits a card. GPUs report it; a CPU
  does not, and then it is None.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import jax


def program_memory(compiled: Any) -> dict[str, int] | None:
    """Bytes of a compiled program: ``{"arguments", "outputs", "aliased", "temp",
    "total"}`` where ``total = arguments + outputs - aliased + temp`` (donated
    arguments whose buffers the outputs reuse are counted once).

    Args:
      compiled: a ``jax.stages.Compiled`` (``jax.jit(f).lower(...).compile()``).

    Returns:
      The figures, or None when the backend gives no analysis.
    """
    analysis = compiled.memory_analysis()
    if analysis is None:
        return None
    figures = {
        "arguments": int(analysis.argument_size_in_bytes),
        "outputs": int(analysis.output_size_in_bytes),
        "aliased": int(analysis.alias_size_in_bytes),
        "temp": int(analysis.temp_size_in_bytes),
    }
    figures["total"] = (
        figures["arguments"] + figures["outputs"] - figures["aliased"] + figures["temp"]
    )
    return figures


def device_peak_bytes(devices: Sequence[Any] | None = None) -> int | None:
    """The largest ``peak_bytes_in_use`` over ``devices`` (default: the local ones).

    Returns:
      Bytes, or None when no device reports memory statistics (a CPU).
    """
    peaks = []
    for device in jax.local_devices() if devices is None else devices:
        stats = device.memory_stats() or {}
        if "peak_bytes_in_use" in stats:
            peaks.append(int(stats["peak_bytes_in_use"]))
    return max(peaks) if peaks else None
