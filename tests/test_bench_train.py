"""``eval.bench train`` on the session's smoke demos: one compiled chunk, timed."""

from __future__ import annotations

import dataclasses
import json
import math

import jax
import pytest

from eval import bench_train


@pytest.mark.slow
def test_train_bench_times_the_smoke_preset_and_writes_json(
    trained_run, tmp_path, compilation_cache
):
    """The smoke run's own data, batch and chunk: the benchmark builds the program the
    run trained with, which it loads from the run's compilation cache."""
    tmp, _ = trained_run
    out = tmp_path / "train.json"
    cfg = bench_train.TrainBench(
        preset="smoke",
        demos=tmp / "demos",
        num_demos=4,
        compute_dtype=("float32",),
        frame_cache=(False, True),
        batch_size=8,
        chunk=1,
        repeats=2,
        out=out,
    )
    with compilation_cache(tmp / "cache"):
        results = bench_train.run_train_bench(cfg)
    assert json.loads(out.read_text()) == results
    row, cached = results["runs"]
    assert row["compute_dtype"] == "float32" and row["samples_per_s"] > 0
    assert row["samples_per_s"] == pytest.approx(8 * row["steps_per_s"])
    assert math.isfinite(row["loss"])
    # Frames rendered once before training: the same batches, so the same loss.
    assert (row["frame_cache"], cached["frame_cache"]) == (False, True)
    assert cached["samples_per_s"] > 0 and cached["loss"] == pytest.approx(row["loss"], rel=1e-5)
    for r in (row, cached):
        mem = r["program_memory"]
        # The state is donated: its buffers are both an argument and an output.
        assert 0 < mem["aliased"] <= min(mem["arguments"], mem["outputs"])
        assert r["device_peak_bytes"] is None  # a CPU reports no peak
    # The cached frames are an argument of the chunk: the stored states' images.
    assert cached["program_memory"]["arguments"] > row["program_memory"]["arguments"]


def test_device_counts_get_a_batch_per_device_and_their_scaling_efficiency(monkeypatch, tmp_path):
    # bench_one stood in for by a device count's throughput: 100 samples/s per device,
    # less 10% for each device beyond the first.
    def fake(cfg, dtype, cache, n):
        rate = 100.0 * n * (1 - 0.1 * (n - 1))
        return {"compute_dtype": dtype, "frame_cache": cache, "num_devices": n,
                "batch_size": cfg.batch_size * n, "samples_per_s": rate}  # fmt: skip

    monkeypatch.setattr(bench_train, "bench_one", fake)
    monkeypatch.setattr(jax, "device_count", lambda: 4)
    cfg = bench_train.TrainBench(preset="smoke", compute_dtype=("float32",), batch_size=8,
                                 devices=(1, 2, 0), out=tmp_path / "t.json")  # fmt: skip
    rows = bench_train.run_train_bench(cfg)["runs"]
    assert [(r["num_devices"], r["batch_size"]) for r in rows] == [(1, 8), (2, 16), (4, 32)]
    assert "scaling_efficiency" not in rows[0]
    assert [r["scaling_efficiency"] for r in rows[1:]] == pytest.approx([0.9, 0.7])
    with pytest.raises(ValueError, match=r"--devices \[8\]: this host has 4 device"):
        bench_train.run_train_bench(dataclasses.replace(cfg, devices=(8,)))


@pytest.mark.parametrize(
    "overrides, message",
    [
        ({"preset": "nope"}, "unknown preset"),
        ({"chunk": 0}, "--chunk"),
        ({"compute_dtype": ("bfloat16",)}, "resnet18 encoder only"),  # smoke uses the cnn
    ],
)
def test_train_bench_rejects_bad_settings(overrides, message):
    cfg = bench_train.TrainBench(**{"preset": "smoke", **overrides})
    with pytest.raises(ValueError, match=message):
        bench_train.experiment(cfg, cfg.compute_dtype[0])
