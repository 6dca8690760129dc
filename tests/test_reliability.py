"""The launchers refuse bad input before writing anything, survive a damaged checkpoint,
a second process, a torn file and a kill, and leave no silently wrong run behind."""

from __future__ import annotations

import dataclasses
import json
import os
import pathlib
import random
import shutil
import signal
import subprocess
import sys
import time
import tomllib

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs.pusht.geometry import COVERAGE_METHOD
from lab import collect as collect_lib
from lab import imitation, rundir
from lab.configs.imitation import PRESETS, EvalConfig, TrainConfig
from mjxrobust import configtree, fileio
from mjxrobust.agents.imitation import learner
from mjxrobust.checkpoint import Checkpointer
from mjxrobust.data import StoreError, StoreWriter, save_store
from mjxrobust.logging import JsonlLogger

ROOT = pathlib.Path(__file__).resolve().parents[1]
HOLD_LOCK = """
import sys, time
from mjxrobust.fileio import FileLock
lock = FileLock(sys.argv[1], "the thing").acquire()
print("held", flush=True)
time.sleep(600)
"""


def _env() -> dict[str, str]:
    return dict(os.environ, JAX_PLATFORMS="cpu", PYTHONPATH=str(ROOT))


def _holder(path: pathlib.Path) -> subprocess.Popen:
    """A process holding the FileLock at ``path`` until killed."""
    proc = subprocess.Popen(
        [sys.executable, "-c", HOLD_LOCK, str(path)], stdout=subprocess.PIPE, text=True,
        env=_env(),
    )  # fmt: skip
    assert proc.stdout.readline().strip() == "held"
    return proc


@pytest.fixture
def no_loading(monkeypatch):
    """``train`` fails the test if it gets as far as loading or collecting demonstrations:
    a refusal must come before."""

    def reached(*args, **kwargs):
        raise AssertionError("the launcher went on to load demonstrations")

    monkeypatch.setattr(imitation, "load_demos", reached)


@pytest.fixture(scope="module")
def demos(smoke_demos):
    return smoke_demos


def _cfg(demos, run_dir, steps, **train):
    cfg, _ = imitation.resolve(PRESETS["smoke"]())  # the sizes Push-T fixes filled in
    fields = dict(steps=steps, batch_size=4, chunk=1, log_every=1, checkpoint_every=2, keep=3)
    return dataclasses.replace(
        cfg,
        run_dir=run_dir,
        data=dataclasses.replace(cfg.data, demos=demos, num_demos=3),
        train=TrainConfig(**{**fields, **train}),
        eval=EvalConfig(episodes=0),
    )


def _replace(cfg, section, **fields):
    """``cfg`` with fields of one section replaced (the policy's by their flat names)."""
    return dataclasses.replace(
        cfg, **{section: configtree.replace(getattr(cfg, section), **fields)}
    )


def _params(run_dir, cfg, step=None):
    cfg, _ = imitation.resolve(cfg)  # a preset's policy takes its sizes from the env
    template = learner.init(cfg.policy, jax.random.key(0))
    ckpt = Checkpointer(run_dir / "checkpoints")
    try:
        return ckpt.restore(template, step)
    finally:
        ckpt.close()


def _steps(run_dir) -> list[int]:
    return [r["step"] for r in JsonlLogger(run_dir / "metrics.jsonl").read()]


# -- 1: the schedule's length and the run's length ----------------------------------------


def test_training_past_the_cosine_schedule_is_refused_unless_asked(tmp_path, no_loading):
    cfg = _replace(PRESETS["smoke"](), "train", steps=300)
    cfg = dataclasses.replace(cfg, run_dir=tmp_path / "r")
    with pytest.raises(ValueError, match="--train.steps 300 exceeds --policy.optim.total-steps 40"):
        imitation.train(cfg, progress=False)
    assert not (tmp_path / "r" / "config.json").exists()
    imitation.check_schedule(_replace(cfg, "train", override_schedule=True))
    imitation.check_schedule(_replace(cfg, "policy", total_steps=300))
    imitation.check_schedule(_replace(cfg, "policy", lr_schedule="constant"))
    # The schedule's end changes on resume only with the flag.
    imitation.prepare_run_dir(_replace(cfg, "train", steps=40))
    longer = _replace(cfg, "policy", total_steps=300)
    with pytest.raises(ValueError, match=r"policy.optim.total_steps: 40 in the run, 300 now"):
        imitation.prepare_run_dir(longer)
    imitation.prepare_run_dir(_replace(longer, "train", override_schedule=True))


def test_the_logged_rate_is_not_zero_inside_the_schedule():
    """What item 1 guards against, measured on the schedule itself: the rate is positive
    up to ``total_steps`` and 0 after it, so only a run within it trains throughout."""
    policy = PRESETS["smoke"]().policy
    lr = learner.make_lr_schedule(policy)
    assert all(float(lr(s)) > 0 for s in range(1, policy.optim.total_steps))
    assert float(lr(policy.optim.total_steps + 10)) == 0.0


# -- 2: a damaged latest checkpoint ---------------------------------------------------------


def _tiny_checkpoints(directory) -> dict:
    ck = Checkpointer(directory, max_to_keep=3)
    state = {"w": jnp.arange(64.0), "key": jax.random.key(3)}
    for step in (1, 2):
        ck.save(step, dict(state, w=state["w"] * step), {"step": step})
    ck.close()
    return state


def _largest_file(d: pathlib.Path) -> pathlib.Path:
    return max((p for p in d.rglob("*") if p.is_file()), key=lambda p: p.stat().st_size)


@pytest.mark.parametrize("damage", ["truncate-state", "delete-extra-metadata"])
def test_restore_falls_back_to_the_newest_checkpoint_that_restores(tmp_path, capsys, damage):
    state = _tiny_checkpoints(tmp_path / "ck")
    latest = tmp_path / "ck" / "2"
    if damage == "truncate-state":
        f = _largest_file(latest / "state")
        f.write_bytes(f.read_bytes()[: f.stat().st_size // 2])
    else:
        (latest / "extra" / "metadata").unlink()
    ck = Checkpointer(tmp_path / "ck", max_to_keep=3)
    restored, extra, step = ck.restore(state)
    assert step == 1 and extra == {"step": 1} and ck.skipped == [2]
    np.testing.assert_array_equal(restored["w"], np.arange(64.0))
    assert f"skipping checkpoint {latest}" in capsys.readouterr().err
    # Set aside, the step can be saved again and restores.
    ck.set_aside(ck.skipped)
    assert ck.all_steps == [1] and (tmp_path / "ck-skipped" / "2").is_dir()
    ck.save(2, dict(state, w=state["w"] * 7), {"step": 2})
    restored, _, step = ck.restore(state)
    assert step == 2 and float(restored["w"][1]) == 7.0
    ck.close()


def test_no_restorable_checkpoint_is_one_error_naming_each(tmp_path):
    state = _tiny_checkpoints(tmp_path / "ck")
    for step in (1, 2):
        (tmp_path / "ck" / str(step) / "extra" / "metadata").unlink()
    ck = Checkpointer(tmp_path / "ck")
    with pytest.raises(ValueError, match=r"no checkpoint in .* restores: 2 \(.*; 1 \("):
        ck.restore(state)
    ck.close()


# -- 3: locks -------------------------------------------------------------------------------


def test_a_lock_names_its_holder_and_dies_with_it(tmp_path):
    path = tmp_path / "x.lock"
    proc = _holder(path)
    try:
        with pytest.raises(fileio.LockedError, match=rf"the thing is in use by pid {proc.pid} "):
            fileio.FileLock(path, "the thing").acquire()
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    assert path.exists()  # left by the killed holder, but holding nothing
    with fileio.FileLock(path, "the thing"):
        with pytest.raises(fileio.LockedError, match=f"pid {os.getpid()}"):
            fileio.FileLock(path, "the thing").acquire()
    assert not path.exists()


def test_a_second_training_of_one_run_directory_is_refused(tmp_path, no_loading):
    cfg = _cfg(tmp_path / "demos", tmp_path / "r", 2)
    with rundir.lock(tmp_path / "r"):
        with pytest.raises(
            fileio.LockedError, match=f"run directory .* in use by pid {os.getpid()}"
        ):
            imitation.train(cfg, progress=False)
    assert not (tmp_path / "r" / "config.json").exists()


def _episodes(n: int, value: float):
    steps = {
        "qpos": np.full((n, 3, 2), value, np.float32),
        "action": np.zeros((n, 3, 1), np.float32),
    }
    return steps, {"success": np.zeros(n, bool)}


def test_a_second_writer_of_one_store_is_refused(tmp_path):
    first = StoreWriter(tmp_path / "s", "pusht")
    first.append(*_episodes(2, 1.0))
    with pytest.raises(fileio.LockedError, match=f"store .* in use by pid {os.getpid()}"):
        StoreWriter(tmp_path / "s", "pusht")
    first.append(*_episodes(1, 1.0))
    first.close()
    from mjxrobust.data import load_store

    store = load_store(tmp_path / "s", "pusht")
    assert store.num_episodes == 3 and np.all(store.steps["qpos"] == 1.0)
    StoreWriter(tmp_path / "s", "pusht", overwrite=True).abort()  # the lock went with close


# -- 4: counts -------------------------------------------------------------------------------

BAD_COUNTS = [
    ("train", "steps", -5, "--train.steps must be >= 1, got -5"),
    ("train", "steps", 0, "--train.steps must be >= 1, got 0"),
    ("train", "batch_size", 0, "--train.batch-size must be >= 1, got 0"),
    ("train", "chunk", 0, "--train.chunk must be >= 1, got 0"),
    ("train", "log_every", 0, "--train.log-every must be >= 1"),
    ("train", "checkpoint_every", -1, "--train.checkpoint-every must be >= 1"),
    ("train", "keep", 0, "--train.keep must be >= 1"),
    ("train", "max_minutes", -1.0, "--train.max-minutes must be >= 0"),
    ("eval", "episodes", -1, "--eval.episodes must be >= 0, got -1"),
    ("eval", "batch_size", 0, "--eval.batch-size must be >= 1, got 0"),
    ("eval", "steps", -3, "--eval.steps must be >= 0"),
    ("data", "num_demos", -1, "--data.num-demos must be >= 1, got -1"),
    ("data", "num_demos", 0, "--data.num-demos must be >= 1, got 0"),
]


@pytest.mark.parametrize(("section", "field", "value", "message"), BAD_COUNTS)
def test_every_count_is_checked_before_anything_is_written(
    tmp_path, no_loading, section, field, value, message
):
    run_dir = tmp_path / "r"
    run_dir.mkdir()
    (run_dir / "eval.json").write_text('{"success_rate": 0.9}\n')  # a finished run's result
    cfg = _replace(
        dataclasses.replace(PRESETS["smoke"](), run_dir=run_dir), section, **{field: value}
    )
    with pytest.raises(ValueError, match=message):
        imitation.train(cfg, progress=False)
    assert sorted(p.name for p in run_dir.iterdir()) == ["eval.json"]
    assert (run_dir / "eval.json").read_text() == '{"success_rate": 0.9}\n'


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [("batch_size", -2, "--batch-size must be >= 0, got -2"), ("episodes", 0, "--episodes"),
     ("resolution", 0, "--resolution must be >= 1"), ("views", -1, "--views must be >= 0")],
)  # fmt: skip
def test_collect_counts_are_checked(tmp_path, field, value, message):
    cfg = collect_lib.CollectConfig(out=tmp_path / "s", **{field: value})
    with pytest.raises(ValueError, match=message):
        collect_lib.collect(cfg, progress=False)
    assert not any(tmp_path.iterdir())


# -- 5: a failed start, atomic and torn files ------------------------------------------------


def test_a_failed_start_leaves_no_config_to_refuse_the_corrected_command(demos, tmp_path):
    junk = tmp_path / "not-a-store"
    junk.mkdir()
    (junk / "notes.txt").write_text("hello")
    cfg = _cfg(junk, tmp_path / "r", 2)
    cfg = _replace(cfg, "data", collect_if_missing=False)
    with pytest.raises(ValueError, match="no demonstration store"):
        imitation.train(cfg, progress=False)
    assert not (tmp_path / "r" / "config.json").exists()
    corrected = _replace(cfg, "data", demos=demos)
    imitation.prepare_run_dir(corrected, write=False)  # not refused: nothing recorded


def test_a_truncated_config_or_eval_json_is_named_or_redone(tmp_path, capsys):
    cfg = dataclasses.replace(PRESETS["smoke"](), run_dir=tmp_path / "r")
    imitation.prepare_run_dir(cfg)
    text = (tmp_path / "r" / "config.json").read_text()
    (tmp_path / "r" / "config.json").write_text(text[: len(text) // 2])
    with pytest.raises(ValueError, match=r"config.json is not valid JSON"):
        imitation.prepare_run_dir(cfg)
    (tmp_path / "r" / "eval.json").write_text('{"train_steps": 4')
    assert imitation.finished_evaluation(tmp_path / "r", cfg, 4) is None
    assert "eval.json is not valid JSON" in capsys.readouterr().out


def test_atomic_write_keeps_the_old_file_when_the_write_fails(tmp_path, monkeypatch):
    path = tmp_path / "eval.json"
    fileio.atomic_write_json(path, {"a": 1})

    def fail(*args):
        raise OSError("disk full")

    monkeypatch.setattr(os, "replace", fail)
    with pytest.raises(OSError, match="disk full"):
        fileio.atomic_write_json(path, {"a": 2})
    assert json.loads(path.read_text()) == {"a": 1} and os.listdir(tmp_path) == ["eval.json"]


def test_a_torn_metrics_line_is_dropped_and_the_report_still_written(tmp_path, capsys):
    """A finished run whose metrics.jsonl ends in a torn line, and whose report.md was lost:
    re-running writes the report (before: a JSON error after the evaluation, for good)."""
    cfg = dataclasses.replace(PRESETS["smoke"](), run_dir=tmp_path / "r")
    run_dir = imitation.prepare_run_dir(cfg)
    ck = Checkpointer(run_dir / "checkpoints")
    ck.save(cfg.train.steps, {"x": jnp.zeros(2)})
    ck.close()
    good = {"step": 40, "train/loss": 0.5, "train/samples_per_s": 123.0}
    (run_dir / "metrics.jsonl").write_text(json.dumps(good) + '\n{"step": 41, "train/lo')
    assert JsonlLogger(run_dir / "metrics.jsonl").read() == [good]
    assert "torn line" in capsys.readouterr().err
    result = {
        "success_rate": 0.5, "final_coverage": 0.7, "train_steps": cfg.train.steps,
        "stl": {"mu1": 0.1, "mu2t": 0.2, "mu2r": 0.3, "mu3": 0.4}, "episodes": 4,
        "steps_per_episode": 24, "episodes_per_second": 2.0, "device": "cpu",
        "eval_config": rundir.as_json(cfg)["eval"], "coverage": COVERAGE_METHOD,
    }  # fmt: skip
    fileio.atomic_write_json(run_dir / "eval.json", result)
    assert imitation.finished_run(run_dir, cfg) == result
    assert "123 samples/s" in (run_dir / "report.md").read_text()


def test_a_torn_line_in_the_middle_is_an_error_naming_the_file(tmp_path):
    (tmp_path / "m.jsonl").write_text('{"step": 1}\n{"st\n{"step": 3}\n')
    with pytest.raises(ValueError, match=r"m.jsonl line 2 is not JSON"):
        JsonlLogger(tmp_path / "m.jsonl").read()


# -- 6: the smaller items ----------------------------------------------------------------------


@pytest.mark.slow
def test_resuming_logs_no_row_twice_and_skips_a_damaged_checkpoint(demos, tmp_path, capsys):
    """A run whose last checkpoint (4) was lost after its rows 3 and 4 were logged resumes
    from 2 and logs 3 and 4 once; a truncated checkpoint 4 is skipped the same way, by
    training and by ``lab.runs.load_run``, with the same final params as the first run."""
    from lab import runs

    cfg = _cfg(demos, tmp_path / "r", 4)
    run_dir = tmp_path / "r"
    imitation.train(cfg, progress=False)
    first, _, _ = _params(run_dir, cfg)
    assert _steps(run_dir) == [1, 2, 3, 4]
    shutil.rmtree(run_dir / "checkpoints" / "4")  # killed after logging 3, 4, before saving 4
    imitation.train(cfg, progress=False)
    assert _steps(run_dir) == [1, 2, 3, 4]
    f = _largest_file(run_dir / "checkpoints" / "4" / "state")
    f.write_bytes(f.read_bytes()[:8])
    capsys.readouterr()
    loaded = runs.load_run(run_dir)
    assert loaded.step == 2 and "skipping checkpoint" in capsys.readouterr().err
    imitation.train(cfg, progress=False)  # resumes from 2, sets 4 aside
    assert "resuming" in capsys.readouterr().out
    assert _steps(run_dir) == [1, 2, 3, 4] and (run_dir / "checkpoints-skipped" / "4").is_dir()
    again, _, step = _params(run_dir, cfg)
    assert step == 4
    for x, y in zip(jax.tree.leaves(first.params), jax.tree.leaves(again.params), strict=True):
        np.testing.assert_allclose(x, y, rtol=1e-5, atol=1e-6)


def test_a_refusal_names_each_field_and_both_values(tmp_path):
    cfg = dataclasses.replace(PRESETS["smoke"](), run_dir=tmp_path / "r")
    imitation.prepare_run_dir(cfg)
    other = _replace(_replace(cfg, "policy", lr=5e-4), "data", action_noise=0.01)
    with pytest.raises(ValueError) as err:
        imitation.prepare_run_dir(other)
    assert "data.action_noise: 0.0 in the run, 0.01 now" in str(err.value)
    assert f"policy.optim.lr: {cfg.policy.optim.lr} in the run, 0.0005 now" in str(err.value)


def test_checkpoints_without_config_json_are_refused(tmp_path):
    cfg = dataclasses.replace(PRESETS["smoke"](), run_dir=tmp_path / "r")
    imitation.prepare_run_dir(cfg)
    ck = Checkpointer(tmp_path / "r" / "checkpoints")
    ck.save(2, {"x": jnp.zeros(2)})
    ck.close()
    (tmp_path / "r" / "config.json").unlink()
    with pytest.raises(ValueError, match="holds checkpoints but no config.json"):
        imitation.prepare_run_dir(dataclasses.replace(cfg, seed=7))


def test_collect_refusal_names_the_cli_flag(tmp_path):
    save_store(tmp_path / "s", "pusht", *_episodes(1, 0.0))
    with pytest.raises(ValueError, match="pass --overwrite to replace it"):
        collect_lib.collect(collect_lib.CollectConfig(out=tmp_path / "s", episodes=1, steps=24))


def test_a_replacement_killed_between_its_renames_says_how_to_recover(tmp_path, monkeypatch):
    import mjxrobust.data.store as store_mod

    save_store(tmp_path / "s", "pusht", *_episodes(1, 0.0))
    writer = StoreWriter(tmp_path / "s", "pusht", overwrite=True)
    writer.append(*_episodes(2, 1.0))

    def first_rename_only(tmp, path):  # killed after setting the old store aside
        path.rename(path.with_name(f"{path.name}.old-123"))

    monkeypatch.setattr(store_mod, "_move_into_place", first_rename_only)
    writer.close()
    assert (tmp_path / "s.tmp" / "manifest.json").is_file() and not (tmp_path / "s").exists()
    with pytest.raises(StoreError) as err:
        StoreWriter(tmp_path / "s", "pusht")
    message = str(err.value)
    assert f"`mv {tmp_path / 's.tmp'} {tmp_path / 's'}` to keep the new store" in message
    assert f"`mv {tmp_path / 's.old-123'} {tmp_path / 's'}` to keep the previous one" in message


# -- 7: hygiene ---------------------------------------------------------------------------------


def test_the_license_is_an_spdx_expression():
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    assert project["license"] == "Apache-2.0"


def test_commands_print_no_warp_import_failure():
    proc = subprocess.run(
        [sys.executable, "-m", "train.collect", "--help"], capture_output=True, text=True,
        env=_env(), cwd=ROOT,
    )  # fmt: skip
    assert proc.returncode == 0 and "usage" in proc.stdout
    assert "Failed to import" not in proc.stdout + proc.stderr


# -- the CLI: Ctrl-C and SIGKILL at a random point ------------------------------------------------


def _smoke_argv(run_dir, demos) -> list[str]:
    return [sys.executable, "-m", "train.imitation", "smoke", "--run-dir", str(run_dir),
            "--data.demos", str(demos), "--data.num-demos", "3", "--train.steps", "8",
            "--train.batch-size", "4", "--train.log-every", "1", "--train.checkpoint-every", "2",
            "--train.keep", "3", "--eval.episodes", "0"]  # fmt: skip


# Runs ``python -m MODULE ARGS`` with Ctrl-C's default handler, which a background shell
# may have switched off (Python then installs none); a preexec_fn would fork a threaded
# process.
WITH_SIGINT = (
    "import runpy, signal, sys; signal.signal(signal.SIGINT, signal.default_int_handler); "
    "sys.argv = sys.argv[1:]; runpy.run_module(sys.argv[0], run_name='__main__', alter_sys=True)"
)


def _run_until_rows(argv, run_dir, rows: int, sig: int) -> subprocess.CompletedProcess:
    """Starts ``argv``, sends ``sig`` once it has written metrics.jsonl (a resumed run
    rewrites it first) with at least ``rows`` rows, and waits for it to end."""
    metrics = run_dir / "metrics.jsonl"
    start = time.time()
    assert argv[1] == "-m"
    argv = [argv[0], "-c", WITH_SIGINT, *argv[2:]]
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=_env(), cwd=ROOT)  # fmt: skip
    deadline = start + 300
    while proc.poll() is None and time.time() < deadline:
        fresh = metrics.exists() and metrics.stat().st_mtime >= start
        if fresh and metrics.read_text().count("\n") >= rows:
            proc.send_signal(sig)
            break
        time.sleep(0.02)
    out, err = proc.communicate(timeout=300)
    return subprocess.CompletedProcess(argv, proc.returncode, out, err)


@pytest.mark.slow  # four smoke runs, three of them CLI: about 3.5 min on a 2-core CPU
def test_sigkill_at_a_random_point_then_rerun_equals_an_uninterrupted_run(demos, tmp_path):
    """Killed (SIGKILL) after a random number of logged rows, then interrupted (SIGINT),
    the re-run command finishes with every metric row once and the uninterrupted run's
    params; the Ctrl-C ends in one line saying where the run resumes, no traceback."""
    rng = random.Random(os.urandom(8))
    kill_at, stop_at = rng.randint(1, 7), rng.randint(1, 7)
    run_dir = tmp_path / "r"
    argv = _smoke_argv(run_dir, demos)
    killed = _run_until_rows(argv, run_dir, kill_at, signal.SIGKILL)
    where = f"(killed after {kill_at} rows, interrupted after {stop_at})"
    assert killed.returncode in (-signal.SIGKILL, 0), where + killed.stderr[-2000:]
    stopped = _run_until_rows(argv, run_dir, stop_at, signal.SIGINT)
    assert stopped.returncode in (130, 0), where + stopped.stderr[-3000:]  # 0: it had finished
    if stopped.returncode == 130:
        assert "Traceback" not in stopped.stderr, where + stopped.stderr[-3000:]
        assert "interrupted: re-run the same command to resume" in stopped.stderr, where
    final = subprocess.run(argv, capture_output=True, text=True, env=_env(), cwd=ROOT)
    assert final.returncode == 0, where + final.stderr[-3000:]
    rows = JsonlLogger(run_dir / "metrics.jsonl").read()
    assert [r["step"] for r in rows] == list(range(1, 9)), where

    straight_cfg = PRESETS["smoke"]()
    straight_cfg = dataclasses.replace(
        straight_cfg, run_dir=tmp_path / "straight",
        data=dataclasses.replace(straight_cfg.data, demos=demos, num_demos=3),
        train=dataclasses.replace(straight_cfg.train, steps=8, batch_size=4, log_every=1,
                                  checkpoint_every=2, keep=3),
        eval=EvalConfig(episodes=0),
    )  # fmt: skip
    imitation.train(straight_cfg, progress=False)
    straight_rows = JsonlLogger(tmp_path / "straight" / "metrics.jsonl").read()
    np.testing.assert_allclose(
        [r["train/loss"] for r in rows], [r["train/loss"] for r in straight_rows], rtol=1e-4
    )
    a, _, step_a = _params(run_dir, straight_cfg)
    b, _, step_b = _params(tmp_path / "straight", straight_cfg)
    assert step_a == step_b == 8
    for x, y in zip(jax.tree.leaves(a.params), jax.tree.leaves(b.params), strict=True):
        np.testing.assert_allclose(x, y, rtol=1e-5, atol=1e-6, err_msg=where)
