"""The launchers' run directories (``train.rundir``): one experiment each, resumable."""

from __future__ import annotations

import dataclasses
import json
import pathlib
import shutil

import pytest

from mjxrobust.fileio import LockedError
from train import rundir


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
