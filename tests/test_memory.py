"""mjxrobust.memory: program figures on hand-sized programs, the peak over devices."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import pytest

from mjxrobust import memory


def test_program_memory_counts_arguments_and_outputs_of_a_known_program():
    x = jnp.zeros((1000,), jnp.float32)  # 4,000 bytes
    compiled = jax.jit(lambda a: jnp.concatenate([a, a])).lower(x).compile()
    assert memory.program_memory(compiled) == {
        "arguments": 4000, "outputs": 8000, "aliased": 0, "temp": 0, "total": 12000
    }  # fmt: skip


def test_program_memory_counts_a_donated_buffer_once():
    x = jnp.zeros((1000,), jnp.float32)
    compiled = jax.jit(lambda a: a + 1.0, donate_argnums=0).lower(x).compile()
    figures = memory.program_memory(compiled)
    assert figures["aliased"] == 4000
    assert figures["total"] == 4000 + figures["temp"]


class _Device:
    def __init__(self, stats):
        self._stats = stats

    def memory_stats(self):
        return self._stats


def test_device_peak_bytes_is_the_largest_reported_peak():
    devices = [_Device({"peak_bytes_in_use": 5, "bytes_in_use": 1}), _Device(None),
               _Device({"peak_bytes_in_use": 7})]  # fmt: skip
    assert memory.device_peak_bytes(devices) == 7


def test_device_peak_bytes_is_none_without_statistics():
    assert memory.device_peak_bytes([_Device(None), _Device({"bytes_in_use": 3})]) is None


@pytest.mark.skipif(jax.default_backend() != "cpu", reason="the CPU reports no statistics")
def test_device_peak_bytes_on_this_cpu_is_none():
    assert memory.device_peak_bytes() is None
