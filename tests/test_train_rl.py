"""``python -m train.rl`` and ``python -m eval.rl_robustness``: the rl-smoke preset end to end,
exact resumption, the start-height curriculum by hand, clear errors, and the transfer tables.

One command-line run in a subprocess (the smoke preset) covers the launcher; everything else
calls the launchers' ``main()`` in this process. The resumed run trains here while the smoke
subprocess runs, so the two use both cores. The smoke run writes a persistent XLA compilation
cache that the robustness evaluation (the program of the smoke run's own evaluation) loads.
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
import json
import math
import os
import pathlib
import subprocess
import sys

import jax
import numpy as np
import pytest

from eval import rl_robustness
from lab import rl as rl_lab
from lab.configs import rl as rl_configs
from lab.policy import load_policy
from train import rl as rl_cli


@contextlib.contextmanager
def _argv(*args):
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(sys, "argv", [str(a) for a in args])
        yield


def _main(main, *args) -> str:
    """``python -m MODULE ARGS`` in this process: ``main()`` with ``sys.argv``; its stdout."""
    out = io.StringIO()
    with _argv(*args), contextlib.redirect_stdout(out):
        main()
    return out.getvalue()


def _main_fails(capsys, main, *args) -> tuple[int, str]:
    """``(exit status, stderr)`` of a ``main()`` that exits the way ``python -m`` would: a
    ``SystemExit`` message is printed to stderr with status 1."""
    capsys.readouterr()
    with _argv(*args), pytest.raises(SystemExit) as info:
        main()
    code, err = info.value.code, capsys.readouterr().err
    if isinstance(code, str):
        return 1, err + code + "\n"
    return code or 0, err


@pytest.fixture(scope="module")
def smoke_process(tmp_path_factory):
    """``python -m train.rl rl-smoke`` started in a subprocess: ``(tmp, run_dir, Popen)``."""
    tmp = tmp_path_factory.mktemp("rl")
    run_dir = tmp / "smoke"
    env = dict(os.environ, JAX_PLATFORMS="cpu", JAX_COMPILATION_CACHE_DIR=str(tmp / "cache"))
    args = [sys.executable, "-m", "train.rl", "rl-smoke", "--run-dir", str(run_dir)]
    proc = subprocess.Popen(
        args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env
    )
    yield tmp, run_dir, proc
    if proc.poll() is None:  # a failure before anything waited for it
        proc.kill()
        proc.communicate()


@pytest.fixture(scope="module")
def resumed(smoke_process):
    """The smoke run stopped at 128 env steps and resumed to 256 (``main()`` twice on one
    run directory, in this process while the smoke subprocess runs): ``(run_dir, stdout)``."""
    half = smoke_process[0] / "half"
    _main(rl_cli.main, "train.rl", "rl-smoke", "--run-dir", half,
          "--train.env-steps", "128", "--eval.episodes", "0")  # fmt: skip
    return half, _main(rl_cli.main, "train.rl", "rl-smoke", "--run-dir", half,
                       "--eval.episodes", "0")  # fmt: skip


@pytest.fixture(scope="module")
def smoke(smoke_process):
    """The finished smoke run: ``(tmp, run_dir, CompletedProcess)``."""
    tmp, run_dir, proc = smoke_process
    stdout, stderr = proc.communicate()
    return tmp, run_dir, subprocess.CompletedProcess(proc.args, proc.returncode, stdout, stderr)


# First in the file, and ``resumed`` before ``smoke``: the resumed run trains while the smoke
# subprocess does.
@pytest.mark.slow
def test_resume_matches_uninterrupted_run(resumed, smoke):
    _, run_dir, proc = smoke
    assert proc.returncode == 0, proc.stderr[-3000:]
    half, stdout = resumed
    assert "resuming" in stdout and "from env step 128" in stdout
    _, straight, step_a = rl_lab.load_agent(run_dir)
    _, resumed, step_b = rl_lab.load_agent(half)
    assert step_a == step_b == 256 and int(straight.step) == int(resumed.step) == 57
    jax.tree.map(
        lambda a, b: np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-6, atol=1e-7),
        (straight.params, straight.log_alpha),
        (resumed.params, resumed.log_alpha),
    )


@pytest.mark.slow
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
    # lab.load_policy tells the RL run by its config and loads the agent of its last step.
    policy = load_policy(run_dir)
    assert policy.kind == "rl" and policy.step == 256 and int(policy.agent.step) == 57
    assert policy.config.name == "rl-smoke" and policy.defaulted == ()
    with pytest.raises(ValueError, match="holds an RL run .*evaluate it with `python -m eval.rl_"):
        load_policy(run_dir, kind="imitation")


def test_curriculum_schedule_by_hand():
    cfg = rl_configs.rl_smoke()  # 2 mm -> 20 mm over 256 env steps
    # h(t) = 0.002 + 0.018 * min(t / 256, 1): t = 0, 64, 128, 256, 1000.
    expected = [0.002, 0.002 + 0.018 / 4, 0.011, 0.02, 0.02]
    got = [float(rl_lab.start_height(cfg, t)) for t in (0, 64, 128, 256, 1000)]
    np.testing.assert_allclose(got, expected, rtol=1e-6)
    # Horizon 0 follows train.env_steps (here 512): half way at 256.
    c = dataclasses.replace(cfg.curriculum, env_steps=0)
    cfg2 = dataclasses.replace(
        cfg, curriculum=c, train=dataclasses.replace(cfg.train, env_steps=512)
    )
    assert float(rl_lab.start_height(cfg2, 256)) == pytest.approx(0.011)
    off = dataclasses.replace(cfg, curriculum=dataclasses.replace(c, enabled=False))
    assert float(rl_lab.start_height(off, 100)) == pytest.approx(cfg.env.start_height)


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
    assert (gpoe.agent.objective, gpoe.agent.encoder.fusion, gpoe.agent.encoder.state_fusion) == (
        "mvdeepmdp", "gpoe", "separate")  # fmt: skip
    assert symlog.agent.encoder.symlog and symlog.agent.encoder.state_fusion == "concat"


def test_bad_configs_give_clear_errors(tmp_path):
    cfg = rl_configs.rl_smoke()
    bad = dataclasses.replace(cfg, agent=dataclasses.replace(cfg.agent, image_keys=("rgb",)))
    with pytest.raises(ValueError, match="--env.render True"):
        bad.validate()
    run = dataclasses.replace(cfg, run_dir=tmp_path / "r")
    rl_lab.prepare_run_dir(run)
    other = dataclasses.replace(run, seed=3)
    with pytest.raises(ValueError, match=r"different experiment \(fields \['seed'\]"):
        rl_lab.prepare_run_dir(other)
    rl_lab.prepare_run_dir(dataclasses.replace(run, eval=dataclasses.replace(run.eval, episodes=1)))


def test_bad_preset_and_misspelt_field_exit_with_a_message(tmp_path, capsys):
    code, err = _main_fails(capsys, rl_cli.main, "train.rl", "insertion-nope")
    assert code != 0 and "insertion-nope" in err
    code, err = _main_fails(capsys, rl_cli.main, "train.rl", "rl-smoke", "--train.env-stepz", "3")
    assert code != 0 and "env-stepz" in err
    code, err = _main_fails(capsys, rl_robustness.main, "eval.rl_robustness", tmp_path,
                            "--suite", "insertion-nope")  # fmt: skip
    assert code != 0 and "unknown suite 'insertion-nope'" in err


@pytest.mark.slow
def test_rl_robustness_table_on_the_smoke_run(smoke, compilation_cache):
    tmp, run_dir, proc = smoke
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = tmp / "layouts"
    # 8 episodes of 20 steps, fast compile: the program of the smoke run's own evaluation.
    common = ["eval.rl_robustness", str(run_dir), "--suite", "insertion-layouts", "--episodes",
              "8", "--fast-compile"]  # fmt: skip
    args = [*common, "--conditions", "layout-1", "layout-2", "--out", str(out)]
    with compilation_cache(tmp / "cache"):
        _main(rl_robustness.main, *args)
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
    # Layout 3 evaluated apart (the same compiled program), then joined with --merge.
    out3, merged = tmp / "layout3", tmp / "merged"
    with compilation_cache(tmp / "cache"):
        _main(rl_robustness.main, *common, "--conditions", "layout-3", "--out", str(out3))
    _main(rl_robustness.main, "eval.rl_robustness", "--merge", str(out3), str(out),
          "--out", str(merged))  # fmt: skip
    joined = json.loads((merged / "results.json").read_text())
    assert [c["name"] for c in joined["conditions"]] == ["layout-1", "layout-2", "layout-3"]
    assert len(joined["runs"]) == 1
    part3 = json.loads((out3 / "results.json").read_text())["runs"][0]["results"]
    assert joined["runs"][0]["results"] == {**cells, **part3}
    assert "Layout 3" in (merged / "paper_table.md").read_text()


def test_merge_refuses_outputs_that_do_not_fit_together():
    def part(run: str, conds: list[str], episodes: int = 8) -> dict:
        cell = {"per_seed": [], "mean": {"success": 0.5}, "std": {}}
        return {"suite": "insertion-layouts", "episodes_per_seed": episodes, "seeds": [0],
                "split": "eval", "steps": 20, "conditions": [{"name": c} for c in conds],
                "runs": [{"run_dir": run, "results": {c: cell for c in conds}}]}  # fmt: skip

    both = rl_robustness.merge_results(
        [part("b", ["layout-3", "layout-1"]), part("a", ["layout-1", "layout-3"])]
    )
    assert [c["name"] for c in both["conditions"]] == ["layout-1", "layout-3"]
    assert [r["run_dir"] for r in both["runs"]] == ["b", "a"]
    with pytest.raises(ValueError, match="episodes_per_seed"):
        rl_robustness.merge_results(
            [part("a", ["layout-1"]), part("b", ["layout-1"], episodes=100)]
        )
    with pytest.raises(ValueError, match=r"run a lacks condition\(s\) \['layout-2'\]"):
        rl_robustness.merge_results([part("a", ["layout-1"]), part("b", ["layout-2"])])
    with pytest.raises(ValueError, match="not an insertion suite"):
        rl_robustness.merge_results([{**part("a", ["layout-1"]), "suite": "pusht-ood"}])
    with pytest.raises(ValueError, match="--out"):
        rl_robustness.RLRobustnessConfig(merge=(pathlib.Path("x"),)).validate()


def test_model_families_group_stackable_variants():
    from envs.insertion.env import InsertionConfig

    fam = rl_lab.family(InsertionConfig(block=5, render=False))
    assert [c.block for c in fam] == [1, 5]  # the single round pegs
    assert [c.layout for c in rl_lab.family(InsertionConfig(part=3, render=False))] == [1, 2, 3]


@pytest.mark.slow
def test_inspect_draws_the_fused_latents_of_the_smoke_run(smoke, capsys):
    import imageio.v3 as iio

    from eval import inspect as inspect_lib

    tmp, run_dir, proc = smoke
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = tmp / "inspect"
    # One part type, 2 episodes of 5 steps: one compiled rollout (MVDeepMDP Fig. 5's picture).
    stdout = _main(inspect_lib.main, "eval.inspect", run_dir, "--parts", "3", "--episodes", "2",
                   "--steps", "5", "--fast-compile", "--out", out)  # fmt: skip
    assert "fused_latents:" in stdout
    img = iio.imread(out / "fused_latents.png")
    assert img.ndim == 3 and min(img.shape[:2]) >= 200 and img.std() > 0
    assert (out / "fused_latents.png").stat().st_size > 10_000
    code, err = _main_fails(capsys, inspect_lib.main, "eval.inspect", run_dir, "--parts", "9")
    assert code != 0 and "unknown: [9]" in err
    code, err = _main_fails(capsys, inspect_lib.main, "eval.inspect", tmp / "nope")
    assert code != 0 and "not a run directory" in err


@pytest.mark.slow
def test_seeds_side_by_side_end_where_each_ends_alone(smoke, tmp_path, capsys):
    """``--seeds 0 3`` trains both seeds in one vmapped program, each in its own run
    directory; stopped at 128 env steps and resumed, seed 0 ends where the smoke run
    (seed 0 alone, uninterrupted) ends, and seed 3 elsewhere."""
    base = tmp_path / "group"
    args = ("train.rl", "rl-smoke", "--run-dir", base, "--seeds", "0", "3", "--eval.episodes", "0")
    _main(rl_cli.main, *args, "--train.env-steps", "128")
    out = _main(rl_cli.main, *args)
    assert "resuming" in out and "from env step 128" in out
    summary = json.loads((tmp_path / "group-seeds.json").read_text())
    assert summary["seeds"] == [0, 3] and summary["over_seeds"]["env_steps"]["mean"] == 256
    cfg0, alone0, _ = rl_lab.load_agent(base.with_name("group-seed0"))
    cfg3, alone3, step3 = rl_lab.load_agent(base.with_name("group-seed3"))
    assert (cfg0.seed, cfg3.seed, cfg0.seeds, step3) == (0, 3, (), 256)
    _, straight, _ = rl_lab.load_agent(smoke[1])

    # Equal up to rounding: the smoke run compiled at XLA's optimisation level 0, the
    # seeds' program at the default level (train/rl.py says why), and 57 updates carry
    # the rounding differences to ~1e-5; another seed differs by more than 1e-2.
    def close(a, b):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-3, atol=1e-4)

    jax.tree.map(close, straight.params, alone0.params)
    far = [np.max(np.abs(np.asarray(a) - np.asarray(b)))
           for a, b in zip(jax.tree.leaves(straight.params), jax.tree.leaves(alone3.params), strict=True)]  # fmt: skip
    assert max(far) > 1e-2
    # A seed without the others' checkpoints cannot join them.
    code, err = _main_fails(capsys, rl_cli.main, "train.rl", "rl-smoke", "--run-dir", base,
                            "--seeds", "0", "4", "--eval.episodes", "0")  # fmt: skip
    assert code == 1 and "different env steps" in err and "group-seed4: 0" in err
    code, err = _main_fails(capsys, rl_cli.main, "train.rl", "rl-smoke", "--seeds", "1", "1")
    assert code == 1 and "--seeds repeats a seed" in err
