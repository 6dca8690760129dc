"""Command-line smoke runs of the launchers, in subprocesses, at tiny sizes."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from mjxrobust.data import StoreError, load_store

ENV = dict(os.environ, JAX_PLATFORMS="cpu")


def _run(*args: str, cwd=None) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", *args], capture_output=True, text=True, env=ENV, cwd=cwd
    )


@pytest.fixture(scope="module")
def demo_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("demos") / "pusht"
    proc = _run(
        "train.collect", "--episodes", "3", "--steps", "11", "--resolution", "16",
        "--batch-size", "2", "--views", "1", "--frames", "--out", str(out),
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]
    return out


def test_collect_writes_a_valid_store(demo_dir):
    store = load_store(demo_dir, "pusht")
    assert store.num_episodes == 3 and store.num_steps == 11
    # Two batches (2 + 1 episodes) were appended in order.
    np.testing.assert_array_equal(store.episodes["index"], [0, 1, 2])
    assert store.steps["obs"]["rgb"].shape == (3, 11, 2, 16, 16, 3)
    assert store.steps["obs"]["rgb"].dtype == np.uint8
    # The stored proprio is the tip position the expert saw.
    np.testing.assert_allclose(store.steps["obs"]["proprio"], store.steps["info"]["tool_pos"])
    assert store.episodes["variation"]["geom_rgb"].shape[0] == 3
    summary = json.loads((demo_dir / "summary.json").read_text())
    assert summary["episodes"] == 3 and 0.0 <= summary["success_rate"] <= 1.0
    assert (demo_dir / "views.png").stat().st_size > 1000
    assert (demo_dir / "episode0.gif").stat().st_size > 1000
    assert "mu3" in (demo_dir / "report.md").read_text()
    # The benchmark's figures beside the 2 cm / 10 deg success, and how coverage was had.
    assert {"success_cov95", "max_coverage", "dp_score", "final_coverage"} <= set(summary)
    assert summary["coverage"] == store.config["coverage"] == "exact-polygon-v1"
    assert store.episodes["success_cov95"].shape == (3,)
    text = (demo_dir / "report.md").read_text()
    assert "| success (2 cm / 10 deg) at any step |" in text and "| success_cov95 (" in text


def test_collect_refuses_to_overwrite(demo_dir):
    proc = _run("train.collect", "--episodes", "1", "--steps", "12", "--out", str(demo_dir))
    assert proc.returncode != 0 and "overwrite" in proc.stderr
    load_store(demo_dir, "pusht")  # the old store is intact


def test_collect_rejects_a_misspelt_flag():
    proc = _run("train.collect", "--episdes", "3")
    assert proc.returncode != 0 and "episdes" in proc.stderr


def test_collect_rejects_too_short_episodes(tmp_path):
    proc = _run("train.collect", "--episodes", "1", "--steps", "5", "--out", str(tmp_path / "x"))
    assert proc.returncode != 0 and "--steps must exceed 10" in proc.stderr


def test_wrong_env_name_on_load(demo_dir):
    with pytest.raises(StoreError, match="pusht"):
        load_store(demo_dir, "insertion")


def test_bench_render_only_reports_frames_and_the_renderers_scratch():
    from eval import bench

    run = bench.bench_render_only(bench.rendering_env("pusht", 16), 2, 1)
    assert run["camera_frames_per_s"] > 0 and run["seconds_per_batch"] > 0
    # Two envs of two 16x16 cameras: some scratch, far less than a 64x64 batch would need.
    assert 0 < run["scratch_mb"] < 64


@pytest.mark.slow
def test_bench_writes_json(tmp_path):
    out = tmp_path / "bench.json"
    proc = _run(
        "eval.bench", "env", "--num-envs", "2", "--steps", "1", "--repeats", "1",
        "--skip-render", "--out", str(out),
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]
    result = json.loads(out.read_text())
    run = result["runs"][0]["physics"]
    assert result["backend"] == "cpu" and run["physics_steps_per_s"] > 0
    # gym-pusht's mechanics (the default) take ten 10 ms steps per 10 Hz control step.
    assert run["substeps"] == 10
    assert run["physics_steps_per_s"] == pytest.approx(run["env_steps_per_s"] * 10)
