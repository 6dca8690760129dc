"""The experiment layer (``lab``): one loader of trained policies."""

from __future__ import annotations

import json

import pytest

import lab
from lab import rundir
from lab.configs import imitation as im_configs
from lab.configs import rl as rl_configs


def _run_dir(tmp_path, name, config) -> str:
    run = tmp_path / name
    (run / "checkpoints").mkdir(parents=True)
    (run / "config.json").write_text(json.dumps(rundir.as_json(config)))
    return run


def test_load_policy_refuses_what_is_not_a_run_of_the_kind_asked_for(tmp_path):
    im = _run_dir(tmp_path, "im", im_configs.smoke())
    rl = _run_dir(tmp_path, "rl", rl_configs.rl_smoke())
    with pytest.raises(ValueError, match=r"holds an RL run \(trained by `python -m train.rl`\), "
                       r"not an imitation run; evaluate it with `python -m eval.rl_robustness`"):  # fmt: skip
        lab.load_policy(rl, kind="imitation")
    with pytest.raises(ValueError, match=r"holds an imitation run .*`python -m eval.robustness`"):
        lab.load_policy(im, kind="rl")
    with pytest.raises(ValueError, match=r"not a run directory; run directories in .*im, .*rl"):
        lab.load_policy(tmp_path / "elsewhere")
    with pytest.raises(ValueError, match="not an RL run directory"):
        lab.load_policy(tmp_path / "elsewhere", kind="rl")
    with pytest.raises(ValueError, match="holds no checkpoint; train the run first"):
        lab.load_policy(im)


def test_the_error_tail_says_what_is_wrong_without_a_traceback(monkeypatch, tmp_path):
    from lab import cli

    with pytest.raises(SystemExit) as exit_:
        with cli.error_tail():
            raise ValueError("--steps must be >= 1, got 0")
    assert exit_.value.code == "error: --steps must be >= 1, got 0"
    assert exit_.value.__cause__ is None and exit_.value.__suppress_context__
    with pytest.raises(SystemExit, match="error: loss is nan"):
        with cli.error_tail(FloatingPointError):
            raise FloatingPointError("loss is nan")
    with pytest.raises(FloatingPointError):  # not one it was told of: a traceback
        with cli.error_tail():
            raise FloatingPointError("loss is nan")
    with pytest.raises(KeyboardInterrupt):  # no run to resume
        with cli.error_tail():
            raise KeyboardInterrupt
    seen = []
    monkeypatch.setattr(rundir, "exit_interrupted", lambda d, unit: seen.append((d, unit)))
    with cli.error_tail(resume=lambda: (tmp_path, "env step")):
        raise KeyboardInterrupt
    assert seen == [(tmp_path, "env step")]
