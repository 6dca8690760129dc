"""Robustness evaluation: suites, on-device episode metrics, reports, and an end-to-end CLI run."""

from __future__ import annotations

import csv
import dataclasses
import json
import os
import pathlib
import subprocess
import sys

import jax
import numpy as np
import pytest
from brax.envs.base import State

import lab
from envs import registry
from envs.pusht.geometry import COVERAGE_METHOD
from eval import report, robustness
from lab import collect as collect_lib
from lab import runs, suites


@pytest.fixture(scope="module")
def env():
    return registry.make("pusht", render=False)


# -- suites -----------------------------------------------------------------------------


def test_every_suite_is_well_formed(env):
    base = env.default_variation(jax.random.key(0))
    # The tabletop suites refuse Push-T (tests/test_tabletop_variations.py).
    for name in (n for n in suites.names() if n not in suites.TABLETOP_SUITES):
        suite = suites.make_suite(name, env)
        assert suite.name == name and suite.task == "pusht" and suite.conditions
        assert len(set(suite.condition_names)) == len(suite.conditions)
        for cond in suite.conditions:
            assert cond.label and (cond.mask is None or len(cond.mask) == 2)
            variation, mask, scale = jax.eval_shape(
                lambda k, c=cond: c.sample(k, base, 2), jax.random.key(0)
            )
            assert jax.tree.map(lambda x: x.shape, variation) == jax.tree.map(
                lambda x: x.shape, base
            )
            assert mask.shape == (2,) and scale.shape == ()
        json.dumps([c.describe() for c in suite.conditions])
        # All conditions behind one lax.switch: every branch returns the same structure.
        sample_fn = robustness.make_suite_sample_fn(suite, 2, jax.numpy.int32(0))
        jax.eval_shape(lambda k, f=sample_fn: f(k, base), jax.random.key(0))


def test_mask_and_noise_suites_expand_to_the_expected_conditions(env):
    mask = suites.make_suite("pusht-camera-mask", env)
    assert [(c.name, c.mask) for c in mask.conditions] == [
        ("nominal", None),
        ("mask:scene", (0.0, 1.0)),
        ("mask:tool", (1.0, 0.0)),
        ("mask:scene+tool", (0.0, 0.0)),
    ]
    noise = suites.make_suite("pusht-camera-noise", env)
    assert noise.condition_names == ["nominal"] + [
        f"noise:{cam}@{m:.2f}" for cam in ("scene", "tool") for m in (0.75, 0.5, 0.25)
    ]
    tool = [c for c in noise.conditions if c.axis == "tool"]
    assert [c.mask for c in tool] == [(1.0, 0.75), (1.0, 0.5), (1.0, 0.25)]
    assert [c.level for c in tool] == [0.25, 0.5, 0.75]
    assert mask.has_masks and noise.has_masks


def test_ood_colosseum_and_grid_suites(env):
    ood = suites.make_suite("pusht-ood", env)
    assert ood.condition_names == [
        "nominal",
        "object-colour-moderate",
        "object-colour-drastic",
        "scene-camera-lowered",
        "tool-camera-closer",
        "tool-camera-rotated",
    ]
    assert not ood.has_masks
    colosseum = suites.make_suite("pusht-colosseum", env)
    # Colosseum's 7 factors + no variation.
    assert colosseum.condition_names == [
        "no-variation",
        "background-texture",
        "camera-pose",
        "distractors",
        "light-colour",
        "object-colour",
        "table-colour",
        "table-texture",
    ]
    grid = suites.make_suite("pusht-colosseum-mask", env)
    assert len(grid.conditions) == 8 * 3
    assert "distractors x mask:scene" in grid.condition_names
    assert grid.condition_names[:3] == [
        "no-variation",
        "no-variation x mask:scene",
        "no-variation x mask:tool",
    ]
    table = [c for c in grid.conditions if c.name == "table-colour x mask:tool"][0]
    assert table.mask == (1.0, 0.0) and isinstance(table.factors[0], suites.perturb.UniformColour)


def test_unknown_suite_and_condition_names_list_the_valid_ones(env):
    with pytest.raises(ValueError, match="pusht-camera-mask"):
        suites.make_suite("pusht-odd", env)
    with pytest.raises(ValueError, match="mask:scene"):
        suites.make_suite("pusht-camera-mask", env).select(["mask:wrist"])
    with pytest.raises(ValueError, match="masks must lie in"):
        suites.Condition("x", "x", mask=(1.5, 1.0))


# -- metrics and reports ----------------------------------------------------------------


def test_conditions_are_grouped_into_balanced_calls():
    groups = robustness.condition_groups
    assert groups(7, 7) == [list(range(7))]
    assert groups(7, 4) == [[0, 1, 2, 3], [4, 5, 6]]
    assert groups(7, 5) == [[0, 1, 2, 3], [4, 5, 6]]  # two calls either way: of 4 and 3
    assert groups(5, 1) == [[0], [1], [2], [3], [4]]
    assert groups(1, 8) == [[0]]
    with pytest.raises(ValueError):
        groups(0, 2)
    cfg = robustness.RobustnessConfig(run_dirs=("r",))
    per_call = robustness.conditions_per_call
    # 2,048 episodes a call by default: 600 a condition -> 3 a call, balanced over 7.
    assert robustness.MAX_EPISODES_PER_CALL == 2048
    assert per_call(cfg, 7, 600) == 3 and groups(7, 3) == [[0, 1, 2], [3, 4, 5], [6]]
    assert per_call(cfg, 19, 40) == 19
    assert per_call(cfg, 4, 4096) == 1
    assert per_call(dataclasses.replace(cfg, condition_batch=5), 7, 40) == 4
    with pytest.raises(ValueError, match="--condition-batch"):
        dataclasses.replace(cfg, condition_batch=-1).validate()


def test_episode_metrics_match_collect_episode_summary():
    # Synthetic records of 3 episodes x 25 steps: a block sliding onto the goal.
    e, t = 3, 25
    rng = np.random.default_rng(0)
    goal = np.array([0.0, 0.0, np.pi / 4], np.float32)
    start = rng.uniform(-0.1, 0.1, (e, 1, 3)).astype(np.float32)
    speed = np.array([1.0, 0.5, 0.0], np.float32)[:, None, None]  # reaches, halfway, still
    frac = np.linspace(0, 1, t + 1, dtype=np.float32)[None, :, None] * speed
    poses = start + frac * (goal - start)  # [E, T+1, 3]
    success = (np.linalg.norm(poses[..., :2] - goal[:2], axis=-1) < 0.02).astype(np.float32)
    # Coverage rising to a peak at step 20 and falling after: 0.97, 0.9, 0.3 at the peak.
    peak = np.array([0.97, 0.9, 0.3], np.float32)[:, None]
    coverage = peak * (1 - np.abs(np.arange(t + 1) - 20) / 40).astype(np.float32)[None]
    target = np.broadcast_to(goal, (e, t + 1, 3))
    info = {"block_pose": poses, "target_pose": target}
    records = {
        "info": {k: np.swapaxes(v[:, :t], 0, 1) for k, v in info.items()},  # [T, E, ...]
        "metrics": {
            "success": np.swapaxes(success[:, :t], 0, 1),
            "coverage": np.swapaxes(coverage[:, :t], 0, 1),
        },
    }
    final = State(
        pipeline_state=None,
        obs={},
        reward=np.zeros(e),
        done=np.zeros(e),
        metrics={"success": success[:, t], "coverage": coverage[:, t]},
        info={k: v[:, t] for k, v in info.items()},
    )
    host = {"info": {k: np.swapaxes(v, 0, 1) for k, v in records["info"].items()},
            "metrics": {k: np.swapaxes(v, 0, 1) for k, v in records["metrics"].items()}}  # fmt: skip
    want = collect_lib.episode_summary("pusht", host, final)
    got = jax.jit(robustness.episode_metrics, static_argnums=0)("pusht", records, final)
    assert set(got) <= set(want)
    for k in got:
        np.testing.assert_allclose(np.asarray(got[k]), want[k], rtol=1e-6, err_msg=k)
    assert want["success"].tolist() == [True, False, False]
    # The benchmark's figures, by hand: only the first episode passes 0.95; the peaks;
    # Diffusion Policy's score min(peak / 0.95, 1); the last step's 0.875 of the peak.
    assert want["success_cov95"].tolist() == [True, False, False]
    np.testing.assert_allclose(want["max_coverage"], [0.97, 0.9, 0.3], rtol=1e-6)
    np.testing.assert_allclose(want["dp_score"], [1.0, 0.9 / 0.95, 0.3 / 0.95], rtol=1e-6)
    np.testing.assert_allclose(want["final_coverage"], 0.875 * peak[:, 0], rtol=1e-6)
    assert {"success_cov95", "max_coverage", "dp_score", "final_coverage"} <= set(got)


def test_seed_summaries_and_aggregates_by_hand():
    ep = {
        "success": np.array([1, 0, 1, 1]),
        "success_ever": np.array([1, 1, 1, 1]),
        "mu1": np.array([0.5, 0.5, 0.0, 1.0]),
        "time_to_success": np.array([4, -1, 6, 8]),
    }
    s = robustness.summarize_seed(ep)
    # 3 of 4 succeed; time to success averages the 3 that reached the goal: (4+6+8)/3.
    assert s == {"success": 0.75, "success_ever": 1.0, "mu1": 0.5, "time_to_success": 6.0,
                 "episodes": 4}  # fmt: skip
    never = robustness.summarize_seed(dict(ep, time_to_success=np.array([-1, -1, -1, -1])))
    assert never["time_to_success"] is None
    mean, std = robustness.aggregate([s, dict(s, success=0.25), never])
    # success over seeds (0.75, 0.25, 0.75): mean 7/12, population std sqrt(2/9 * 0.25^2 * 2).
    assert mean["success"] == pytest.approx(7 / 12)
    assert std["success"] == pytest.approx(np.std([0.75, 0.25, 0.75]))
    assert mean["time_to_success"] == 6.0 and std["time_to_success"] == 0.0


def _fake_result(means: dict[str, list[float]]) -> dict:
    """A results dict with one condition per key and one run per list entry."""
    names = [f"run{j}" for j in range(len(next(iter(means.values()))))]
    conds = [{"name": c, "label": c.title(), "axis": None, "level": 0.0, "factors": [],
              "mask": None} for c in means]  # fmt: skip
    runs_ = []
    for j, name in enumerate(names):
        res = {c: {"per_seed": [{"seed": 0, "success": v[j], "episodes": 2}],
                   "mean": {"success": v[j]}, "std": {"success": 0.0}}
               for c, v in means.items()}  # fmt: skip
        runs_.append({"name": name, "results": res})
    return {"suite": "s", "conditions": conds, "runs": runs_}


def test_markdown_table_bolds_the_best_run_per_condition():
    lines = report.markdown_table(
        _fake_result({"nominal": [0.5, 0.75], "drop": [0.2, 0.2]}), "success"
    )
    assert lines[2] == "| Condition | run0 | run1 |"
    assert lines[4] == "| Nominal | 0.500 ± 0.000 | **0.750 ± 0.000** |"
    # All runs tied: none is best, so none is bold (a row of zeros stays plain).
    assert lines[5] == "| Drop | 0.200 ± 0.000 | 0.200 ± 0.000 |"
    three = report.markdown_table(_fake_result({"drop": [0.2, 0.4, 0.4]}), "success")
    assert three[4] == "| Drop | 0.200 ± 0.000 | **0.400 ± 0.000** | **0.400 ± 0.000** |"
    single = report.markdown_table(_fake_result({"nominal": [0.5]}), "success")
    assert "**" not in "\n".join(single)


def _part(run: str, step: int, means: dict[str, float], episodes: int = 2) -> dict:
    """One output's results dict: one run of ``_fake_result`` renamed, with its run
    directory, checkpoint step and evaluation settings."""
    result = _fake_result({c: [v] for c, v in means.items()})
    result["runs"][0].update(name=run, run_dir=f"/runs/{run}", checkpoint_step=step)
    return {**result, "task": "pusht", "episodes_per_seed": episodes, "seeds": [0],
            "split": "eval", "steps": 12, "version": 1}  # fmt: skip


def test_merge_joins_runs_and_condition_splits_and_refuses_what_does_not_fit():
    merge = lambda parts: report.merge_results(parts, robustness.SAME_IN_MERGE)  # noqa: E731
    joined = merge([_part("bc", 10, {"nominal": 0.5}), _part("bc", 10, {"drop": 0.25}),
                    _part("beso", 20, {"nominal": 0.75, "drop": 0.5})])  # fmt: skip
    assert [c["name"] for c in joined["conditions"]] == ["nominal", "drop"]
    assert [r["name"] for r in joined["runs"]] == ["bc", "beso"]
    assert [[r["results"][c]["mean"]["success"] for c in ("nominal", "drop")]
            for r in joined["runs"]] == [[0.5, 0.25], [0.75, 0.5]]  # fmt: skip
    table = report.markdown_table(joined, "success")
    assert table[2] == "| Condition | bc | beso |" and "**0.750 ± 0.000**" in table[4]
    # The same preset trained twice (another checkpoint): told apart by its step.
    again = merge([_part("beso", 20, {"nominal": 0.75}), _part("beso", 5, {"nominal": 0.1})])
    assert [r["name"] for r in again["runs"]] == ["beso@20", "beso@5"]
    with pytest.raises(ValueError, match="episodes_per_seed"):
        merge([_part("bc", 10, {"nominal": 0.5}), _part("beso", 20, {"nominal": 0.5}, 200)])
    with pytest.raises(ValueError, match=r"run /runs/bc lacks condition\(s\) \['drop'\]"):
        merge([_part("bc", 10, {"nominal": 0.5}), _part("beso", 20, {"drop": 0.5})])
    with pytest.raises(ValueError, match=r"\['nominal'\] in two outputs"):
        merge([_part("bc", 10, {"nominal": 0.5}), _part("bc", 10, {"nominal": 0.5})])
    other = _part("beso", 20, {"nominal": 0.5})
    other["conditions"][0]["level"] = 0.5
    with pytest.raises(ValueError, match="'nominal' is defined differently"):
        merge([_part("bc", 10, {"nominal": 0.5}), other])
    with pytest.raises(ValueError, match="only single-task outputs merge"):
        merge([{**_part("bc", 10, {"nominal": 0.5}), "tasks": ["a", "b"]}])
    with pytest.raises(ValueError, match="--out"):
        robustness.RobustnessConfig(merge=(pathlib.Path("x"),)).validate()


def _coverage_part(run: str, coverage: str | None) -> dict:
    """A Push-T output with coverage figures, made with ``coverage`` (None: the field is
    absent, as in outputs of the 2.5 mm grid)."""
    part = _part(run, 10, {"nominal": 0.5})
    cell = part["runs"][0]["results"]["nominal"]
    for k in ("success_cov95", "max_coverage", "final_coverage"):
        cell["per_seed"][0][k] = cell["mean"][k] = 0.25
        cell["std"][k] = 0.0
    part["description"] = "Push-T"
    return part if coverage is None else {**part, "coverage": coverage}


def _write_output(folder: pathlib.Path, part: dict) -> pathlib.Path:
    folder.mkdir(parents=True)
    (folder / "results.json").write_text(json.dumps(part))
    return folder


def test_merge_refuses_outputs_of_the_old_grid_coverage(tmp_path):
    new = _write_output(tmp_path / "new", _coverage_part("bc", COVERAGE_METHOD))
    old = _write_output(tmp_path / "old", _coverage_part("beso", None))
    other = _write_output(tmp_path / "other", _coverage_part("dp", "grid-2.5mm"))
    cfg = lambda *dirs: robustness.RobustnessConfig(  # noqa: E731
        merge=dirs, out=tmp_path / "merged", plots=False
    )
    # Old beside new, and old beside old alike: an output without the field is refused.
    for dirs in ((new, old), (old, old)):
        with pytest.raises(ValueError, match="old 2.5 mm grid coverage") as err:
            robustness.merge(cfg(*dirs), progress=False)
        assert str(old) in str(err.value) and "exact-polygon-v1" in str(err.value)
    with pytest.raises(ValueError, match="'grid-2.5mm'"):
        robustness.merge(cfg(new, other), progress=False)
    # Outputs of this version merge and keep the field; outputs without coverage figures
    # (a task without coverage) need none.
    twin = _write_output(tmp_path / "twin", _coverage_part("dp", COVERAGE_METHOD))
    joined = robustness.merge(cfg(new, twin), progress=False)
    assert joined["coverage"] == COVERAGE_METHOD and len(joined["runs"]) == 2
    plain = [_write_output(tmp_path / n, {**_part(n, 10, {"nominal": 0.5}), "description": "d"})
             for n in ("a", "b")]  # fmt: skip
    assert len(robustness.merge(cfg(*plain), progress=False)["runs"]) == 2
    table = (tmp_path / "merged" / "table.md").read_text()
    assert "### Success rate (2 cm / 10 deg, end of episode)" in table  # Push-T names its rule


def test_push_t_tables_name_both_success_rules():
    part = _coverage_part("bc", COVERAGE_METHOD)
    lines = report.markdown_table(part, "success_cov95")
    assert lines[0] == "### success_cov95: coverage > 0.95 at any step (the benchmark's rule)"
    title = report.markdown_table(part, "success")[0]
    assert title == "### Success rate (2 cm / 10 deg, end of episode)"
    stl = report.stl_table(part)
    assert stl[2] == ("| Condition | Run | Success (2 cm / 10 deg) | success_cov95 | "
                      "max_coverage | final_coverage |")  # fmt: skip
    # A task without a second rule keeps the plain heading.
    tabletop = {**part, "task": "close_box"}
    assert report.markdown_table(tabletop, "success")[0] == "### Success rate"


# -- end to end -------------------------------------------------------------------------


def _env_vars(tmp):
    # A persistent compilation cache lets the rerun skip the XLA compile.
    return dict(os.environ, JAX_PLATFORMS="cpu", JAX_COMPILATION_CACHE_DIR=str(tmp / "cache"))


def _run(args, tmp, **env):
    proc = subprocess.run(
        [sys.executable, "-m", *args], capture_output=True, text=True, env=_env_vars(tmp) | env
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    return proc


CONDITIONS = ["nominal", "noise:scene@0.25"]


def _robustness_args(run_dir, *extra):
    return ["eval.robustness", str(run_dir), "--suite", "pusht-camera-noise", "--episodes", "2",
            "--seeds", "1", "--steps", "12", "--conditions", *CONDITIONS, *extra]  # fmt: skip


@pytest.mark.slow
def test_robustness_cli_writes_reports_and_is_deterministic(trained_run):
    tmp, run_dir = trained_run
    _run(_robustness_args(run_dir, "--video", "1"), tmp)
    out = run_dir / "robustness" / "pusht-camera-noise"
    for name in ("results.json", "table.md", "results.csv", "success.png", "coverage.png",
                 "noise.png", "timing.json"):  # fmt: skip
        assert (out / name).stat().st_size > 0, name
    first = (out / "results.json").read_bytes()
    result = json.loads(first)
    assert [c["name"] for c in result["conditions"]] == CONDITIONS
    (r,) = result["runs"]
    assert r["name"] == "smoke" and r["checkpoint_step"] == 40
    for cond in CONDITIONS:
        (seed,) = r["results"][cond]["per_seed"]
        assert seed["episodes"] == 2 and 0.0 <= seed["success"] <= 1.0
        assert {"final_coverage", "mu1", "mu2t", "mu2r", "mu3"} <= set(seed)
        assert {"success_cov95", "max_coverage", "dp_score"} <= set(seed)
        assert seed["max_coverage"] >= seed["final_coverage"]
    assert result["coverage"] == COVERAGE_METHOD
    table = (out / "table.md").read_text().splitlines()
    assert "### success_cov95: coverage > 0.95 at any step (the benchmark's rule)" in table
    start = table.index("### Success rate (2 cm / 10 deg, end of episode)")
    assert table[start + 2] == "| Condition | smoke |"
    rows = table[start + 4 : start + 6]
    assert [row.split(" | ")[0] for row in rows] == ["| Nominal", "| scene noisy, M = 0.25"]
    assert table[start + 6] == ""
    with (out / "results.csv").open() as f:
        assert [(row["condition"], row["seed"]) for row in csv.DictReader(f)] == [
            ("nominal", "0"),
            ("noise:scene@0.25", "0"),
        ]
    _check_videos(out / "videos" / "smoke")
    # Same arguments, fresh process (its program loaded from the compilation cache):
    # byte-identical results.
    stamp = (out / "timing.json").stat().st_mtime_ns
    _run(_robustness_args(run_dir, "--video", "1"), tmp)
    assert (out / "timing.json").stat().st_mtime_ns != stamp  # it did evaluate again
    assert (out / "results.json").read_bytes() == first
    # The default ran both conditions side by side in one call.
    timing = json.loads((out / "timing.json").read_text())
    assert timing["runs"]["smoke"]["conditions_per_call"] == 2
    mem = timing["runs"]["smoke"]["program_memory"]
    assert min(mem["arguments"], mem["outputs"], mem["temp"]) > 0
    assert timing["device_peak_bytes"] is None  # a CPU reports no peak
    assert [c["conditions"] for c in timing["runs"]["smoke"]["calls"]] == [CONDITIONS]
    # Sharded over 4 (forced host) devices, 2 episodes padded to 4, and one condition per
    # call: the same numbers.
    four = tmp / "four"
    flags = "--xla_force_host_platform_device_count=4"
    _run(_robustness_args(run_dir, "--out", str(four), "--condition-batch", "1"), tmp,
         XLA_FLAGS=flags)  # fmt: skip
    timing = json.loads((four / "timing.json").read_text())
    assert timing["num_devices"] == 4
    assert [c["conditions"] for c in timing["runs"]["smoke"]["calls"]] == [[c] for c in CONDITIONS]
    sharded = json.loads((four / "results.json").read_text())["runs"][0]["results"]
    for cond in CONDITIONS:
        want, got = r["results"][cond]["mean"], sharded[cond]["mean"]
        assert set(want) == set(got)
        for k, v in want.items():
            assert got[k] == pytest.approx(v, abs=1e-5), (cond, k)
    # --merge: the 4-device output posing as another run, beside the first one.
    other = json.loads((four / "results.json").read_text())
    other["runs"][0].update(name="elsewhere", run_dir="/elsewhere/smoke")
    (four / "results.json").write_text(json.dumps(other))
    merged = tmp / "merged"
    _run(["eval.robustness", "--merge", str(out), str(four), "--out", str(merged)], tmp)
    joined = json.loads((merged / "results.json").read_text())
    assert [r["name"] for r in joined["runs"]] == ["smoke", "elsewhere"]
    assert joined["runs"][0]["results"] == r["results"]
    assert joined["runs"][1]["results"] == sharded
    assert "| Condition | smoke | elsewhere |" in (merged / "table.md").read_text()
    assert set(json.loads((merged / "timing.json").read_text())["merged"]) == {str(out), str(four)}


def _check_videos(folder):
    import imageio.v3 as iio

    nominal = iio.imread(folder / "nominal.gif")
    noisy = iio.imread(folder / f"{report.slug('noise:scene@0.25')}.gif")
    # Up to 12 steps (the GIF writer merges repeated frames); one episode row; the two
    # 16 px cameras upscaled to 96 px, 2 px apart.
    assert 2 <= nominal.shape[0] <= 12 and nominal.shape[1:] == (96, 194, 3)
    assert noisy.shape[1:] == nominal.shape[1:]
    # First frame: same initial state, so only the noisy scene camera differs.
    diff = np.abs(nominal[0].astype(int) - noisy[0].astype(int)).mean(axis=(0, -1))
    assert diff[:96].mean() > 20 and diff[98:].mean() < 3


@pytest.mark.slow
def test_bad_run_dirs_and_flags_are_reported(trained_run):
    tmp, run_dir = trained_run
    with pytest.raises(ValueError, match="run directories in .*smoke"):
        runs.check_run_dir(run_dir.parent / "smok")
    cfg = robustness.RobustnessConfig(run_dirs=(run_dir, run_dir), suite="pusht-ood")
    with pytest.raises(ValueError, match="--out"):
        cfg.validate()
    with pytest.raises(ValueError, match="pusht-camera-noise"):
        robustness.RobustnessConfig(run_dirs=(run_dir,), suite="ood").validate()
    with pytest.raises(ValueError, match="tool-camera-rotated"):
        robustness.robustness(
            robustness.RobustnessConfig(run_dirs=(run_dir,), conditions=("rotated",)),
            progress=False,
        )
    loaded = runs.load_run(run_dir)
    assert loaded.step == 40 and loaded.config.name == "smoke" and not loaded.defaulted
    policy = lab.load_policy(run_dir)  # the one loader: an imitation run by its config
    assert policy.kind == "imitation" and policy.step == 40 and policy.config == loaded.config
    jax.tree.map(np.testing.assert_array_equal, policy.params, loaded.params)
    with pytest.raises(ValueError, match="holds an imitation run .*`python -m eval.robustness`"):
        lab.load_policy(run_dir, kind="rl")
