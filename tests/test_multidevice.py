"""Data parallelism end to end on forced host devices: a run sharded over two devices
trains like the one-device run of the same global batch. (An evaluation sharded over
four host devices is checked against one device in ``test_robustness.py``; the
benchmarks' device counts in ``test_bench_train.py``.)"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

TWO = "--xla_force_host_platform_device_count=2"


def _run(args, cache, **env):
    full = dict(os.environ, JAX_PLATFORMS="cpu", JAX_COMPILATION_CACHE_DIR=str(cache))
    proc = subprocess.run([sys.executable, "-m", *args], capture_output=True, text=True,
                          env=full | env)  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]
    return proc


def _rows(run_dir):
    return [json.loads(x) for x in (run_dir / "metrics.jsonl").read_text().splitlines()]


def test_two_devices_train_like_one(trained_run, tmp_path):
    """On the test run's smoke demos and compilation cache: the one-device run is the
    smoke run's own program, loaded rather than compiled again."""
    tmp, _ = trained_run
    common = ["train.imitation", "smoke", "--data.demos", str(tmp / "demos"),
              "--train.steps", "6", "--train.log-every", "2", "--eval.episodes", "0"]  # fmt: skip
    _run([*common, "--run-dir", str(tmp_path / "one")], tmp / "cache")
    _run([*common, "--run-dir", str(tmp_path / "two")], tmp / "cache", XLA_FLAGS=TWO)
    one, two = _rows(tmp_path / "one"), _rows(tmp_path / "two")
    assert [r["step"] for r in one] == [r["step"] for r in two] == [2, 4, 6]
    # The same global batch of 8, split 4 + 4: the same updates up to the order of the
    # sums across devices.
    for a, b in zip(one, two, strict=True):
        for k in ("train/loss", "train/grad_norm"):
            assert b[k] == pytest.approx(a[k], rel=1e-4), (a["step"], k)
    # Later steps differ from the first: the comparison can fail.
    assert one[0]["train/loss"] != pytest.approx(one[-1]["train/loss"], rel=1e-3)

    bad = subprocess.run([sys.executable, "-m", "eval.bench", "train", "--preset", "smoke",
                          "--devices", "3", "--out", str(tmp_path / "x.json")],
                         capture_output=True, text=True, env=dict(os.environ, JAX_PLATFORMS="cpu"))  # fmt: skip
    assert bad.returncode != 0 and "--devices [3]: this host has 1 device(s)" in bad.stderr
