"""``eval.bench eval``: robustness-evaluation throughput per condition batching (CPU, tiny)."""

from __future__ import annotations

import json

import pytest

from eval import bench_eval


def test_max_mean_difference_by_hand():
    a = {"x": {"success": 0.5, "time_to_success": None}, "y": {"success": 1.0}}
    b = {"x": {"success": 0.25, "time_to_success": 3.0}, "y": {"success": 0.875}}
    assert bench_eval.max_mean_difference(a, b) == {"success": 0.25}


@pytest.mark.slow
def test_eval_bench_times_both_settings_with_equal_results(tmp_path):
    out = tmp_path / "eval.json"
    cfg = bench_eval.EvalBench(
        preset="smoke", suite="pusht-camera-mask", episodes=2, seeds=1, steps=24,
        condition_batch=(1, 0), devices=(0,), out=out,
    )  # fmt: skip
    results = bench_eval.run_eval_bench(cfg)
    assert json.loads(out.read_text()) == results
    assert results["conditions"] == 4 and results["episodes_per_condition"] == 2
    one, batched = results["runs"]
    assert one["num_devices"] == batched["num_devices"] == 1  # 0: every device, here one
    assert (one["calls"], one["conditions_per_call"]) == (4, 1)
    assert (batched["calls"], batched["conditions_per_call"]) == (1, 4)
    for r in (one, batched):
        assert r["episodes"] == 8 and r["episodes_per_s_after_compile"] > 0
    # The four conditions side by side give the one-by-one numbers up to float rounding
    # (the batched policy's matmuls round differently, and 24 contact steps carry that
    # to about 3e-4 in mu2t), while the conditions themselves differ by far more.
    gap = batched["max_mean_difference_to_first"]
    assert {"success", "final_coverage", "mu1", "mu2t"} <= set(gap)
    assert gap["success"] == 0.0
    assert all(v <= 1e-3 for v in gap.values()), str(gap)
    means = batched["condition_means"]
    assert abs(means["nominal"]["mu2t"] - means["mask:scene"]["mu2t"]) > 0.1
    # Both programs take the same params and keys, and the conditions of their call as
    # int32 indices (1 or 4 of them); the side-by-side one returns the episodes of four
    # conditions where the other returns one's.
    mem_one, mem_batched = one["program_memory"], batched["program_memory"]
    assert mem_batched["arguments"] - mem_one["arguments"] == 3 * 4
    assert mem_batched["outputs"] > mem_one["outputs"] > 0
    assert one["device_peak_bytes"] is None  # a CPU reports no peak


def test_unknown_preset_is_named():
    with pytest.raises(ValueError, match="unknown preset 'nope'"):
        bench_eval.random_run("nope")
