"""``eval.bench train`` on the session's smoke demos: one compiled chunk, timed."""

from __future__ import annotations

import json
import math

import pytest

from eval import bench_train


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
