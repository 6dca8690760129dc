"""Run directories (``lab.rundir``): one experiment each, resumable, and loaded back."""

from __future__ import annotations

import dataclasses
import json
import pathlib
import shutil

import pytest

from lab import rundir
from mjxrobust.fileio import LockedError


@dataclasses.dataclass(frozen=True)
class Train:
    steps: int = 10
    lr: float = 1e-3


@dataclasses.dataclass(frozen=True)
class Experiment:
    run_dir: pathlib.Path | None = None
    seed: int = 0
    train: Train = Train()


RESUMABLE = ("run_dir", "train.steps")


def _prepare(cfg: Experiment) -> pathlib.Path:
    return rundir.prepare(cfg.run_dir, cfg, RESUMABLE, Experiment())


def test_a_run_directory_holds_one_experiment(tmp_path):
    cfg = Experiment(run_dir=tmp_path / "run")
    assert _prepare(cfg) == tmp_path / "run"
    saved = json.loads((tmp_path / "run" / "config.json").read_text())
    assert saved == {
        "run_dir": str(tmp_path / "run"),
        "seed": 0,
        "train": {"steps": 10, "lr": 1e-3},
    }
    _prepare(cfg)  # the same experiment again
    longer = dataclasses.replace(cfg, train=Train(steps=20))
    _prepare(longer)  # a resumable change, written back
    assert json.loads((tmp_path / "run" / "config.json").read_text())["train"]["steps"] == 20
    with pytest.raises(
        ValueError,
        match=r"different experiment \(fields \['seed'\] differ: seed: 0 in the run, 1 now\)",
    ):
        _prepare(dataclasses.replace(cfg, seed=1))
    with pytest.raises(ValueError, match=r"fields \['train'\] differ"):
        _prepare(dataclasses.replace(cfg, train=Train(lr=1e-4)))


def test_a_moved_run_directory_resumes(tmp_path):
    cfg = Experiment(run_dir=tmp_path / "run")
    _prepare(cfg)
    moved = shutil.copytree(tmp_path / "run", tmp_path / "elsewhere")
    _prepare(dataclasses.replace(cfg, run_dir=moved))
    assert json.loads((moved / "config.json").read_text())["run_dir"] == str(moved)


def test_fields_added_since_a_run_began_resume_at_their_default(tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    # A config.json written before ``train.lr`` existed.
    old = {"run_dir": str(run), "seed": 0, "train": {"steps": 10}}
    (run / "config.json").write_text(json.dumps(old))
    _prepare(Experiment(run_dir=run))
    (run / "config.json").write_text(json.dumps(old))
    with pytest.raises(ValueError, match=r"fields \['train'\] differ"):
        _prepare(Experiment(run_dir=run, train=Train(lr=0.5)))


def test_an_added_field_that_changes_the_run_resumes_only_at_its_legacy_value(tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    old = {"run_dir": str(run), "seed": 0, "train": {"steps": 10}}  # before train.lr
    legacy = {"train.lr": 0.1}  # what runs from before did

    def prepare(cfg):
        return rundir.prepare(cfg.run_dir, cfg, RESUMABLE, Experiment(), legacy)

    (run / "config.json").write_text(json.dumps(old))
    with pytest.raises(ValueError, match=r"began before --train\.lr existed, which it ran as 0\.1"):
        prepare(Experiment(run_dir=run))  # the new default 1e-3 would change the run
    prepare(Experiment(run_dir=run, train=Train(lr=0.1)))
    # A run that began with the field resumes at its default as before.
    prepare(Experiment(run_dir=tmp_path / "new"))
    prepare(Experiment(run_dir=tmp_path / "new"))


def test_drop_fields_leaves_its_input_alone():
    d = {"a": {"b": 1, "c": 2}, "d": 3}
    assert rundir.drop_fields(d, ("a.b", "d", "missing", "a.missing")) == {"a": {"c": 2}}
    assert d == {"a": {"b": 1, "c": 2}, "d": 3}


def test_lock_all_holds_every_run_directory_of_a_group_and_releases_them(tmp_path):
    dirs = [tmp_path / f"run-seed{k}" for k in range(3)]
    with rundir.lock_all(dirs):
        for d in dirs:  # each is held: a second lock on any of them is refused
            with pytest.raises(LockedError, match=f"run directory {d}"):
                rundir.lock(d).acquire()
    for d in dirs:  # released on leaving the block
        with rundir.lock(d):
            pass
    with rundir.lock(dirs[1]), pytest.raises(LockedError):  # one held elsewhere:
        with rundir.lock_all(dirs):  # the group is refused and frees what it took
            pass
    with rundir.lock(dirs[0]):
        pass


def test_a_top_level_field_added_since_a_run_began_resumes_at_its_legacy_value(tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    old = {"run_dir": str(run), "train": {"steps": 10, "lr": 1e-3}}  # before seed existed
    legacy = {"seed": 7}

    def prepare(cfg):
        return rundir.prepare(cfg.run_dir, cfg, RESUMABLE, Experiment(), legacy)

    (run / "config.json").write_text(json.dumps(old))
    with pytest.raises(ValueError, match=r"began before --seed existed, which it ran as 7"):
        prepare(Experiment(run_dir=run))
    prepare(Experiment(run_dir=run, seed=7))
    # Without a legacy value a top-level field resumes at its default.
    (run / "config.json").write_text(json.dumps(old))
    _prepare(Experiment(run_dir=run))


def _run_dir_with(tmp_path, config: dict) -> pathlib.Path:
    run = tmp_path / "run"
    (run / "checkpoints").mkdir(parents=True)
    (run / "config.json").write_text(json.dumps(config))
    return run


def test_load_config_reads_back_what_prepare_wrote(tmp_path):
    cfg = Experiment(run_dir=tmp_path / "run", seed=3, train=Train(steps=5, lr=0.25))
    _prepare(cfg)
    (tmp_path / "run" / "checkpoints").mkdir()
    loaded, defaulted = rundir.load_config(tmp_path / "run", Experiment)
    assert loaded == cfg and defaulted == ()


def test_load_config_fills_missing_fields_by_the_one_legacy_scheme(tmp_path):
    run = _run_dir_with(tmp_path, {"train": {"steps": 4}})  # before seed and train.lr
    loaded, defaulted = rundir.load_config(run, Experiment, {"train.lr": 0.1})
    assert loaded == Experiment(seed=0, train=Train(steps=4, lr=0.1))
    assert defaulted == ("run_dir", "seed", "train.lr")
    loaded, _ = rundir.load_config(run, Experiment, {"seed": 9})
    assert loaded.seed == 9 and loaded.train.lr == 1e-3
    with pytest.raises(ValueError, match=r"train: unknown field\(s\) \['lr2'\]"):
        rundir.load_config(_run_dir_with(tmp_path / "b", {"train": {"lr2": 1}}), Experiment)


def test_old_runs_of_both_launchers_load_with_their_legacy_values(tmp_path):
    """An imitation run from before ``action_mode`` acted on absolute targets, an RL run
    from before ``agent.kl_balance`` had no KL balancing: both load as they trained."""
    from lab.configs import imitation as im_configs
    from lab.configs import rl as rl_configs

    im = rundir.as_json(im_configs.smoke())
    del im["action_mode"]
    loaded, defaulted = rundir.load_config(
        _run_dir_with(tmp_path / "im", im), im_configs.ExperimentConfig, im_configs.LEGACY_VALUES
    )
    assert loaded.action_mode == "absolute" and defaulted == ("action_mode",)
    assert loaded.policy == im_configs.smoke().policy
    rl = rundir.as_json(rl_configs.rl_smoke())
    del rl["agent"]["representation"]["kl_balance"]
    loaded, defaulted = rundir.load_config(
        _run_dir_with(tmp_path / "rl", rl), rl_configs.ExperimentConfig, rl_configs.LEGACY_VALUES
    )
    assert loaded.agent.representation.kl_balance is None
    assert defaulted == ("agent.representation.kl_balance",)
    assert rundir.run_kind(tmp_path / "im" / "run") == "imitation"
    assert rundir.run_kind(tmp_path / "rl" / "run") == "rl"
    assert rundir.run_kind(tmp_path) is None


def test_check_run_dir_names_the_run_directories_nearby(tmp_path):
    run = _run_dir_with(tmp_path, {"train": {}})
    with pytest.raises(ValueError, match=r"not a run directory; run directories in .*run"):
        rundir.check_run_dir(tmp_path / "rum")
    with pytest.raises(ValueError, match=r"not an RL run directory; train one with `python -m "
                       r"train.rl PRESET"):  # fmt: skip
        rundir.check_run_dir(tmp_path / "x" / "y", kind="rl")
    assert rundir.check_run_dir(run) == run
