"""Load a trained imitation run: its experiment config, EMA params and normalisers.

A run directory (``python -m train.imitation``) holds ``config.json`` (the
resolved ``ExperimentConfig``) and ``checkpoints/<step>/`` orbax steps whose
extra JSON keeps the normaliser stats. ``load_run`` rebuilds the config,
restores the latest (or a given) checkpoint into a freshly initialised train
state and returns what evaluation needs; ``make_run_env`` and
``make_run_act_fn`` build the run's env and ``act_fn(obs_history, key)``.

A multi-task run (``data.tasks``) is evaluated one task at a time:
``for_task(run, task)`` gives the run as seen on that task (its env, and the
task's index fed to the policy).
"""

from __future__ import annotations

import dataclasses
import pathlib
from typing import Any

from lab import imitation, rundir
from lab.configs.imitation import LEGACY_VALUES, ExperimentConfig
from mjxrobust.agents.imitation import learner
from mjxrobust.agents.imitation.config import PolicyConfig
from mjxrobust.checkpoint import Checkpointer, abstract_state
from mjxrobust.data import normalize as norm_lib


@dataclasses.dataclass(frozen=True)
class LoadedRun:
    """A trained run, ready to evaluate.

    Attributes:
      run_dir: the run directory.
      name: a short label (the directory's name).
      config: the experiment config of ``config.json``.
      policy: the policy config with the experiment's seed, as trained.
      params: the EMA params of the checkpoint.
      normalizers: the normaliser tree of the checkpoint.
      step: the checkpoint's training step.
      defaulted: config fields absent from ``config.json`` (older runs) that got
        a legacy value or today's default.
      task_index: the task the policy is told (``for_task``); None for a single-task
        run, or a multi-task run not yet narrowed to one task.
    """

    run_dir: pathlib.Path
    name: str
    config: ExperimentConfig
    policy: PolicyConfig
    params: Any
    normalizers: Any
    step: int
    defaulted: tuple[str, ...] = ()
    task_index: int | None = None
    kind: str = "imitation"

    def make_env(self):
        """The run's task env (``make_run_env``)."""
        return make_run_env(self)

    def act_fn(self, params: Any | None = None):
        """``act_fn(obs_history, key) -> actions [H, Da]`` for one env (``make_run_act_fn``)."""
        return make_run_act_fn(self, params)


def run_tasks(run: LoadedRun) -> tuple[str, ...]:
    """The tasks of a multi-task run, in task-index order; () for a single-task run."""
    return run.config.data.tasks


def for_task(run: LoadedRun, task: str) -> LoadedRun:
    """A multi-task run narrowed to ``task``: its env is that task's and the policy is
    told the task's index (``data.env`` becomes ``task``).

    Raises:
      ValueError: if ``task`` is not one of the run's tasks.
    """
    tasks = run_tasks(run)
    if task not in tasks:
        raise ValueError(f"{run.run_dir} was not trained on {task!r}; its tasks: {list(tasks)}")
    data = dataclasses.replace(run.config.data, env=task)
    config = dataclasses.replace(run.config, data=data)
    return dataclasses.replace(run, config=config, task_index=tasks.index(task))


def load_config(run_dir: str | pathlib.Path) -> tuple[ExperimentConfig, tuple[str, ...]]:
    """The run's ``ExperimentConfig`` from ``config.json`` and the fields that defaulted."""
    cfg, defaulted = rundir.load_config(run_dir, ExperimentConfig, LEGACY_VALUES)
    cfg.policy.validate()
    return cfg, defaulted


def check_run_dir(run_dir: str | pathlib.Path) -> pathlib.Path:
    """The path if it is a run directory, else ValueError naming the run directories nearby."""
    return rundir.check_run_dir(run_dir)


def _abstract_state(policy: PolicyConfig) -> Any:
    """The train state's structure, shapes and dtypes, without running ``init`` (which takes
    half a minute op by op on a CPU); typed keys stay concrete for the checkpointer."""
    return abstract_state(lambda key: learner.init(policy, key))


def load_run(run_dir: str | pathlib.Path, step: int | None = None) -> LoadedRun:
    """Loads a run's config, EMA params and normalisers (latest checkpoint unless ``step``).

    Raises:
      ValueError: if ``run_dir`` is not a run directory, its config does not
        parse, it has no checkpoint, or the checkpoint lacks normalisers.
    """
    run_dir = check_run_dir(run_dir)
    cfg, defaulted = load_config(run_dir)
    policy = dataclasses.replace(cfg.policy, seed=cfg.seed)
    ckpt = Checkpointer(run_dir / "checkpoints")
    try:
        if ckpt.latest_step is None:
            raise ValueError(f"{run_dir}/checkpoints holds no checkpoint; train the run first")
        if step is not None and step not in ckpt.all_steps:
            raise ValueError(f"{run_dir} has no checkpoint {step}; steps: {ckpt.all_steps}")
        state, extra, step = ckpt.restore(_abstract_state(policy), step)
    finally:
        ckpt.close()
    if "normalizers" not in extra:
        raise ValueError(f"checkpoint {step} of {run_dir} has no normaliser stats")
    return LoadedRun(
        run_dir=run_dir,
        name=run_dir.resolve().name,
        config=cfg,
        policy=policy,
        params=state.ema_params,
        normalizers=norm_lib.from_dict(extra["normalizers"]),
        step=int(step),
        defaulted=defaulted,
    )


def make_run_env(run: LoadedRun):
    """The run's task env, with its cameras, observation and action modes."""
    return imitation.make_env(run.config)


def make_run_act_fn(run: LoadedRun, params: Any | None = None):
    """``act_fn(obs_history, key) -> actions [H, Da]`` in env units (``params`` default: EMA)."""
    params = run.params if params is None else params
    if run.policy.num_tasks > 0 and run.task_index is None:
        raise ValueError(f"{run.run_dir} is a multi-task run: pick a task with for_task()")
    return imitation.make_act_fn(
        run.policy, params, run.normalizers, run.config.obs_mode, run.task_index
    )
