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
