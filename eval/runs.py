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
import json
import pathlib
import types
import typing
from typing import Any

from mjxrobust.agents.imitation import learner
from mjxrobust.agents.imitation.config import PolicyConfig
from mjxrobust.checkpoint import Checkpointer, abstract_state
from mjxrobust.data import normalize as norm_lib
from train import imitation
from train.configs.imitation import ExperimentConfig

# Fields that runs written before the field existed did not have, with the
# value those runs used (which may differ from today's default).
LEGACY_VALUES = {"action_mode": "absolute"}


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


def _convert(tp: Any, value: Any, where: str, defaulted: list[str]) -> Any:
    """``value`` (parsed JSON) as type ``tp``: dataclasses, paths, tuples, optionals."""
    origin = typing.get_origin(tp)
    if dataclasses.is_dataclass(tp):
        return _build(tp, value, where, defaulted)
    if origin in (typing.Union, types.UnionType):
        if value is None:
            return None
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        return _convert(args[0], value, where, defaulted) if len(args) == 1 else value
    if tp is pathlib.Path:
        return pathlib.Path(value)
    if origin is tuple:
        args = typing.get_args(tp)
        elem = args[0] if args else Any
        return tuple(_convert(elem, v, where, defaulted) for v in value)
    if tp is float and isinstance(value, int):
        return float(value)
    return value


def _build(cls: type, data: Any, where: str, defaulted: list[str]) -> Any:
    """The dataclass ``cls`` from a JSON dict; unknown keys are an error, missing ones default."""
    if not isinstance(data, dict):
        raise ValueError(f"{where}: expected an object, got {type(data).__name__}")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise ValueError(
            f"{where}: unknown field(s) {unknown} (a run from another version of the code?); "
            f"valid fields: {sorted(fields)}"
        )
    kwargs = {}
    for name in fields:
        path = f"{where}.{name}" if where else name
        if name in data:
            kwargs[name] = _convert(hints[name], data[name], path, defaulted)
        else:
            defaulted.append(path)
            if name in LEGACY_VALUES:
                kwargs[name] = LEGACY_VALUES[name]
    return cls(**kwargs)


def load_config(run_dir: str | pathlib.Path) -> tuple[ExperimentConfig, tuple[str, ...]]:
    """The run's ``ExperimentConfig`` from ``config.json`` and the fields that defaulted."""
    run_dir = check_run_dir(run_dir)
    try:
        data = json.loads((run_dir / "config.json").read_text())
    except json.JSONDecodeError as err:
        raise ValueError(f"{run_dir / 'config.json'} is not valid JSON ({err})") from None
    defaulted: list[str] = []
    cfg = _build(ExperimentConfig, data, "", defaulted)
    cfg.policy.validate()
    return cfg, tuple(defaulted)


def _run_dirs_near(path: pathlib.Path) -> list[str]:
    parent = path.parent if path.parent.is_dir() else pathlib.Path(".")
    return sorted(
        str(p)
        for p in parent.iterdir()
        if (p / "config.json").exists() and (p / "checkpoints").is_dir()
    )


def check_run_dir(run_dir: str | pathlib.Path) -> pathlib.Path:
    """The path if it is a run directory, else ValueError naming the run directories nearby."""
    path = pathlib.Path(run_dir)
    if not (path / "config.json").is_file() or not (path / "checkpoints").is_dir():
        nearby = _run_dirs_near(path)
        hint = (
            f"run directories in {path.parent}: {', '.join(nearby)}"
            if nearby
            else ("train one with `python -m train.imitation PRESET --run-dir DIR`")
        )
        what = "does not exist" if not path.exists() else "holds no config.json and checkpoints/"
        raise ValueError(f"{path} {what}, so it is not a run directory; {hint}")
    return path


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
