"""``load_policy(run_dir)``: any trained run, imitation or RL, loaded for evaluation.

A run directory's ``config.json`` says which launcher wrote it (``lab.rundir.run_kind``);
the run comes back as ``lab.runs.LoadedRun`` (``train.imitation``) or
``lab.rl.LoadedAgent`` (``train.rl``). Both carry ``kind``, ``run_dir``, ``name``,
``config``, ``step`` and ``defaulted``, and give ``make_env()`` and ``act_fn()``: an
imitation policy acts on one env's observation history with an action chunk, an RL
agent on a batch of observations with one action each.
"""

from __future__ import annotations

import pathlib

from lab import rl, rundir, runs

# What evaluates each kind of run, for the hint of a run of the other kind.
NAMES = {"imitation": "an imitation run", "rl": "an RL run"}
EVAL_COMMANDS = {"imitation": "python -m eval.robustness", "rl": "python -m eval.rl_robustness"}


def load_policy(
    run_dir: str | pathlib.Path, step: int | None = None, kind: rundir.RunKind | None = None
) -> runs.LoadedRun | rl.LoadedAgent:
    """The run's latest (or given) checkpoint, whichever launcher trained it (or, with
    ``kind``, only a run of that kind).

    Raises:
      ValueError: if ``run_dir`` is not a run directory (naming those nearby), is a run
        of another ``kind``, its config does not parse, or it has no such checkpoint.
    """
    found = rundir.run_kind(rundir.check_run_dir(run_dir, "rl" if kind == "rl" else None))
    if kind is not None and found is not None and found != kind:
        raise ValueError(
            f"{run_dir} holds {NAMES[found]} (trained by `{rundir.TRAIN_COMMANDS[found]}`), "
            f"not {NAMES[kind]}; evaluate it with `{EVAL_COMMANDS[found]}`"
        )
    if (kind or found) == "rl":
        return rl.load(run_dir, step)
    return runs.load_run(run_dir, step)
