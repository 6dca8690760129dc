"""``python -m train.rl`` and ``python -m eval.rl_robustness``: the rl-smoke preset end to end,
exact resumption, the start-height curriculum by hand, clear errors, and the transfer tables.

The command-line runs share one persistent XLA compilation cache: the resumed runs and the
robustness evaluation compile the programs of the smoke run again, and load them from it.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import subprocess
import sys

import jax
import numpy as np
import pytest

from train import rl as train_rl
from train.configs import rl as rl_configs


def _cli(tmp, *args):
    env = dict(os.environ, JAX_PLATFORMS="cpu", JAX_COMPILATION_CACHE_DIR=str(tmp / "cache"))
    return subprocess.run([sys.executable, "-m", *args], capture_output=True, text=True, env=env)


@pytest.fixture(scope="module")
def smoke(tmp_path_factory):
    """The rl-smoke preset trained and evaluated once: ``(tmp, run_dir, process)``."""
    tmp = tmp_path_factory.mktemp("rl")
    run_dir = tmp / "smoke"
    proc = _cli(tmp, "train.rl", "rl-smoke", "--run-dir", str(run_dir))
    return tmp, run_dir, proc


def test_smoke_preset_end_to_end(smoke):
    _, run_dir, proc = smoke
    assert proc.returncode == 0, proc.stderr[-3000:]
    for name in ("config.json", "metrics.jsonl", "eval.json", "report.md", "checkpoints", "tb"):
        assert (run_dir / name).exists(), name
    result = json.loads((run_dir / "eval.json").read_text())
    cfg = rl_configs.rl_smoke()
    assert result["episodes"] == cfg.eval.episodes
    assert result["env_steps"] == cfg.train.env_steps
    # 64 train steps of 4 envs; updates start once 32 transitions are in: steps 8..64.
    assert result["updates"] == 57
    assert 0.0 <= result["success_rate"] <= 1.0
    t = result["mean_insertion_time_s"]
    assert (t is None) == (result["success_rate"] == 0.0)
    assert t is None or 0.0 < t <= cfg.eval.steps * cfg.env.control_dt
    assert math.isfinite(result["episode_return"]) and result["buffer_saved"] is True
    assert result["start_height"] == pytest.approx(0.02)
    rows = [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]
    assert rows[-1]["step"] == 256 and "train/critic_loss" in rows[-1]
    assert rows[-1]["collect/start_height"] == pytest.approx(0.002 + 0.018 * 252 / 256, rel=1e-5)
    assert "success rate" in (run_dir / "report.md").read_text()


def test_resume_matches_uninterrupted_run(smoke):
    tmp, run_dir, proc = smoke
    assert proc.returncode == 0, proc.stderr[-3000:]
    half = tmp / "half"
    first = _cli(tmp, "train.rl", "rl-smoke", "--run-dir", str(half),
                 "--train.env-steps", "128", "--eval.episodes", "0")  # fmt: skip
    assert first.returncode == 0, first.stderr[-3000:]
    second = _cli(tmp, "train.rl", "rl-smoke", "--run-dir", str(half), "--eval.episodes", "0")
    assert second.returncode == 0, second.stderr[-3000:]
    assert "resuming" in second.stdout and "from env step 128" in second.stdout
    _, straight, step_a = train_rl.load_agent(run_dir)
    _, resumed, step_b = train_rl.load_agent(half)
    assert step_a == step_b == 256 and int(straight.step) == int(resumed.step) == 57
    jax.tree.map(
        lambda a, b: np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-6, atol=1e-7),
        (straight.params, straight.log_alpha),
        (resumed.params, resumed.log_alpha),
    )


def test_curriculum_schedule_by_hand():
    cfg = rl_configs.rl_smoke()  # 2 mm -> 20 mm over 256 env steps
    # h(t) = 0.002 + 0.018 * min(t / 256, 1): t = 0, 64, 128, 256, 1000.
    expected = [0.002, 0.002 + 0.018 / 4, 0.011, 0.02, 0.02]
    got = [float(train_rl.start_height(cfg, t)) for t in (0, 64, 128, 256, 1000)]
    np.testing.assert_allclose(got, expected, rtol=1e-6)
    # Horizon 0 follows train.env_steps (here 512): half way at 256.
    c = dataclasses.replace(cfg.curriculum, env_steps=0)
    cfg2 = dataclasses.replace(
        cfg, curriculum=c, train=dataclasses.replace(cfg.train, env_steps=512)
    )
    assert float(train_rl.start_height(cfg2, 256)) == pytest.approx(0.011)
    off = dataclasses.replace(cfg, curriculum=dataclasses.replace(c, enabled=False))
    assert float(train_rl.start_height(off, 100)) == pytest.approx(cfg.env.start_height)


def test_every_preset_validates_and_names_its_method():
    assert {"insertion-sac", "insertion-mvdeepmdp-gpoe", "insertion-mvdeepmdp-concat-symlog",
            "insertion-sac-state", "rl-smoke"} <= set(rl_configs.PRESETS)  # fmt: skip
    for name, fn in rl_configs.PRESETS.items():
        cfg = fn()
        assert cfg.name == name
        assert cfg.agent.uses_images == cfg.env.render
    gpoe, symlog = (
        rl_configs.PRESETS["insertion-mvdeepmdp-gpoe"](),
        rl_configs.PRESETS["insertion-mvdeepmdp-concat-symlog"](),
    )
    assert (gpoe.agent.objective, gpoe.agent.fusion, gpoe.agent.state_fusion) == (
        "mvdeepmdp", "gpoe", "separate")  # fmt: skip
    assert symlog.agent.symlog and symlog.agent.state_fusion == "concat"


def test_bad_configs_give_clear_errors(tmp_path):
    cfg = rl_configs.rl_smoke()
    bad = dataclasses.replace(cfg, agent=dataclasses.replace(cfg.agent, image_keys=("rgb",)))
    with pytest.raises(ValueError, match="--env.render True"):
        bad.validate()
    run = dataclasses.replace(cfg, run_dir=tmp_path / "r")
    train_rl.prepare_run_dir(run)
    other = dataclasses.replace(run, seed=3)
    with pytest.raises(ValueError, match=r"different experiment \(fields \['seed'\]"):
        train_rl.prepare_run_dir(other)
    train_rl.prepare_run_dir(
        dataclasses.replace(run, eval=dataclasses.replace(run.eval, episodes=1))
    )


def test_bad_preset_and_misspelt_field_exit_with_a_message(tmp_path):
    proc = _cli(tmp_path, "train.rl", "insertion-nope")
    assert proc.returncode != 0 and "insertion-nope" in proc.stderr
    proc = _cli(tmp_path, "train.rl", "rl-smoke", "--train.env-stepz", "3")
    assert proc.returncode != 0 and "env-stepz" in proc.stderr
    proc = _cli(tmp_path, "eval.rl_robustness", str(tmp_path), "--suite", "insertion-nope")
    assert proc.returncode != 0 and "unknown suite 'insertion-nope'" in proc.stderr


def test_rl_robustness_table_on_the_smoke_run(smoke):
    tmp, run_dir, proc = smoke
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = tmp / "layouts"
    # 8 episodes of 20 steps, fast compile: the program of the smoke run's own evaluation.
    args = ["eval.rl_robustness", str(run_dir), "--suite", "insertion-layouts", "--episodes",
            "8", "--conditions", "layout-1", "layout-2", "--fast-compile", "--out", str(out)]  # fmt: skip
    res = _cli(tmp, *args)
    assert res.returncode == 0, res.stderr[-3000:]
    table = (out / "paper_table.md").read_text()
    for text in ("Success rate [%]", "Mean time [s]", "Layout 1", "Layout 2", "MVDeepMDP"):
        assert text in table
    assert "Layout 3" not in table
    result = json.loads((out / "results.json").read_text())
    assert [c["name"] for c in result["conditions"]] == ["layout-1", "layout-2"]
    cells = result["runs"][0]["results"]
    for name in ("layout-1", "layout-2"):
        assert 0.0 <= cells[name]["mean"]["success"] <= 1.0
        assert cells[name]["per_seed"][0]["episodes"] == 8
    # Layout 1 is the training variant: the same episodes as the run's own evaluation.
    own = json.loads((run_dir / "eval.json").read_text())
    assert cells["layout-1"]["mean"]["success"] == pytest.approx(own["success_rate"])
    assert cells["layout-1"]["mean"]["episode_return"] == pytest.approx(
        own["episode_return"], rel=1e-5
    )
    for name in ("table.md", "results.csv", "timing.json"):
        assert (out / name).exists()


def test_model_families_group_stackable_variants():
    from envs.insertion.env import InsertionConfig

    fam = train_rl.family(InsertionConfig(block=5, render=False))
    assert [c.block for c in fam] == [1, 5]  # the single round pegs
    assert [c.layout for c in train_rl.family(InsertionConfig(part=3, render=False))] == [1, 2, 3]
