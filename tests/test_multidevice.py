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


@pytest.mark.slow
def test_two_devices_train_like_one(trained_run, tmp_path):
    """On the test run's smoke demos and compilation cache: the one-device run is the
    smoke run's own program, loaded rather than compiled again."""
    tmp, _ = trained_run
    common = ["train.imitation", "smoke", "--data.demos", str(tmp / "demos"),
              "--train.steps", "4", "--train.log-every", "1", "--eval.episodes", "0"]  # fmt: skip
    _run([*common, "--run-dir", str(tmp_path / "one")], tmp / "cache")
    _run([*common, "--run-dir", str(tmp_path / "two")], tmp / "cache", XLA_FLAGS=TWO)
    one, two = _rows(tmp_path / "one"), _rows(tmp_path / "two")
    assert [r["step"] for r in one] == [r["step"] for r in two] == [1, 2, 3, 4]
    # The same global batch of 8, split 4 + 4. The first step's loss and gradient norm
    # come from the initial parameters: equal up to the order of the sums across
    # devices. (A batch split wrongly changes the loss; gradients summed rather than
    # averaged over devices change the norm, though not Adam's updates.)
    for k in ("train/loss", "train/grad_norm"):
        assert two[0][k] == pytest.approx(one[0][k], rel=1e-5), k
    # Adam's first update is about lr * sign(g) per parameter, so a gradient element
    # within rounding of zero moves by +-lr on either side: later steps agree to about
    # 1e-3 (seen: 7e-4 on the smoke demos), not to rounding.
    for a, b in zip(one[1:], two[1:], strict=True):
        for k in ("train/loss", "train/grad_norm"):
            assert b[k] == pytest.approx(a[k], rel=1e-2), (a["step"], k)
    # The losses span more than that tolerance: the comparison can fail.
    losses = [r["train/loss"] for r in one]
    assert (max(losses) - min(losses)) / max(losses) > 2e-2

    bad = subprocess.run([sys.executable, "-m", "eval.bench", "train", "--preset", "smoke",
                          "--devices", "3", "--out", str(tmp_path / "x.json")],
                         capture_output=True, text=True, env=dict(os.environ, JAX_PLATFORMS="cpu"))  # fmt: skip
    assert bad.returncode != 0 and "--devices [3]: this host has 1 device(s)" in bad.stderr
