"""Run directories: one experiment per directory, resumable, and its config loaded back.

``train.imitation`` and ``train.rl`` keep an experiment's config in
``RUN_DIR/config.json``. Re-running a command checks that the directory holds the same
experiment, up to the fields that may change between a run and its resumption (a
longer training, another wall-clock budget, other evaluation settings, and the
directory's own path, so a run moved elsewhere resumes there), and to config fields
added since the run began whose new defaults the command keeps.

A launcher calls ``prepare(..., write=False)`` first and records the config only once
the run's inputs have loaded, so a start that fails (a wrong demo path, say) leaves no config behind to refuse
the corrected command. ``lock`` keeps a second process out of a directory in use, and
``check_counts`` refuses a negative or zero count before anything is written.

``load_config`` reads a run's ``config.json`` back into its config dataclass, the one
reader of every run kind (``run_kind``). Fields added since a run was written get a
value by one scheme, the config module's ``LEGACY_VALUES`` ("field" or
"section.field" -> the value that reproduces runs from before), both when a run
resumes (``with_new_defaults``) and when it is loaded; other added fields take
today's default. Configs saved before the policy's fields moved into sections
(``policy.lr`` -> ``policy.optim.lr``) are read in today's layout by ``upgrade``, for
both as well.
"""

from __future__ import annotations

import contextlib
import copy
import dataclasses
import json
import math
import os
import pathlib
import sys
import types
import typing
from collections.abc import Iterable, Iterator
from typing import Any, Literal

import jax
import jax.numpy as jnp
import numpy as np

from mjxrobust import configtree
from mjxrobust.fileio import FileLock, atomic_write_json, read_json


def as_json(cfg: Any) -> dict[str, Any]:
    """A config dataclass as the JSON of ``config.json`` (paths and other objects as strings)."""
    return json.loads(json.dumps(dataclasses.asdict(cfg), default=str))


def drop_fields(d: dict[str, Any], fields: Iterable[str]) -> dict[str, Any]:
    """A copy of ``d`` without ``fields`` ("key", "section.key", "policy.optim.lr", ...)."""
    d = copy.deepcopy(d)
    for field in fields:
        *parents, key = field.split(".")
        node = d
        for part in parents:
            node = node.get(part) if isinstance(node, dict) else None
        if isinstance(node, dict):
            node.pop(key, None)
    return d


def with_new_defaults(
    old: dict[str, Any],
    new: dict[str, Any],
    defaults: dict[str, Any],
    legacy: dict[str, Any] | None = None,
    where: str = "",
) -> dict[str, Any]:
    """``old`` (a saved config) with the fields added to the configs since it was written,
    where ``new`` holds their default (``defaults``), so runs from before still resume.

    ``legacy`` (a field's dotted path, "key" or "section.key" -> value) names added
    fields whose default changes what a run does, with the value that reproduces runs
    from before: those take that value, so resuming such a run with the new default is
    a different experiment (ValueError in ``prepare``) unless the command passes the
    legacy value."""
    legacy = legacy or {}
    out = dict(old)
    for key, value in new.items():
        path = f"{where}.{key}" if where else key
        if isinstance(value, dict):
            if isinstance(old.get(key), dict):
                base = defaults.get(key)
                base = base if isinstance(base, dict) else {}
                out[key] = with_new_defaults(old[key], value, base, legacy, path)
        elif key not in old and path in legacy:
            out[key] = legacy[path]
        elif key not in old and key in defaults and defaults[key] == value:
            out[key] = value
    return out


def _saved_has(saved: dict[str, Any], field: str) -> bool:
    """Whether a saved config holds ``field`` (a dotted path)."""
    node: Any = saved
    for part in field.split("."):
        if not isinstance(node, dict) or part not in node:
            return False
        node = node[part]
    return True


def upgrade(cls: type, data: Any) -> Any:
    """A saved config's JSON ``data`` in today's layout of dataclass ``cls``: at every
    level, the flat keys of a config that has since gained sections (``PolicyConfig``'s
    ``lr`` -> ``optim.lr``) moved into them (``mjxrobust.configtree.nest``). The one
    migration of layouts, for loading a run and for resuming it alike."""
    if not isinstance(data, dict) or not dataclasses.is_dataclass(cls):
        return data
    hints = typing.get_type_hints(cls)
    subs = configtree.sections(cls)
    flat = set(data) - set(hints) or any(
        k in subs and not isinstance(v, dict) for k, v in data.items()
    )
    if subs and flat:
        try:
            data = configtree.nest(cls, data)
        except TypeError:  # sections of sections: no flat layout to come from
            pass
    return {k: upgrade(_dataclass_of(hints[k]), v) if k in hints else v for k, v in data.items()}


def _dataclass_of(tp: Any) -> Any:
    """The dataclass of a field's type (``X`` or ``X | None``), else the type itself."""
    if typing.get_origin(tp) in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        return args[0] if len(args) == 1 else tp
    return tp


def _differences(old: Any, new: Any, where: str = "") -> list[str]:
    """``"field: A in the run, B now"`` for every leaf where two config dicts differ."""
    if isinstance(old, dict) and isinstance(new, dict):
        out = []
        for k in sorted(set(old) | set(new), key=str):
            path = f"{where}.{k}" if where else str(k)
            if k not in old:
                out.append(f"{path}: absent in the run, {json.dumps(new[k])} now")
            elif k not in new:
                out.append(f"{path}: {json.dumps(old[k])} in the run, absent now")
            else:
                out.extend(_differences(old[k], new[k], path))
        return out
    return [] if old == new else [f"{where}: {json.dumps(old)} in the run, {json.dumps(new)} now"]


def prepare(
    run_dir: pathlib.Path,
    cfg: Any,
    resumable: Iterable[str],
    defaults: Any,
    legacy: dict[str, Any] | None = None,
    write: bool = True,
) -> pathlib.Path:
    """Creates ``run_dir`` for ``cfg``, or checks that it holds the same experiment up to
    ``resumable`` fields (ValueError naming each field that differs and both values),
    then (with ``write``) records ``cfg`` in its ``config.json`` (``write_config``). A
    launcher checks first with ``write=False`` and writes once the run's inputs loaded.
    ``defaults`` is the config class's default instance; ``legacy`` as
    ``with_new_defaults``'."""
    run_dir.mkdir(parents=True, exist_ok=True)
    path = run_dir / "config.json"
    new = as_json(cfg)
    if not path.exists() and latest_checkpoint(run_dir) is not None:
        raise ValueError(
            f"{run_dir} holds checkpoints but no config.json, so nothing says which "
            "experiment they belong to; restore its config.json, or pass another --run-dir"
        )
    if path.exists():
        saved = upgrade(type(cfg), read_json(path))
        old = with_new_defaults(saved, new, as_json(defaults), legacy)
        old, cur = drop_fields(old, resumable), drop_fields(new, resumable)
        if old != cur:
            diff = sorted(k for k in set(old) | set(cur) if old.get(k) != cur.get(k))
            hints = [
                f" (it began before --{k.replace('_', '-')} existed, which it ran as {v})"
                for k, v in (legacy or {}).items()
                if not _saved_has(saved, k) and k.partition(".")[0] in diff
            ]
            raise ValueError(
                f"{run_dir} holds a different experiment (fields {diff} differ: "
                f"{'; '.join(_differences(old, cur))})"
                f"{''.join(hints)}; pass another --run-dir or delete it"
            )
    if write:
        write_config(run_dir, cfg)
    return run_dir


def write_config(run_dir: pathlib.Path, cfg: Any) -> None:
    """Records ``cfg`` in ``run_dir/config.json`` (atomically), after ``prepare`` checked it."""
    atomic_write_json(run_dir / "config.json", as_json(cfg))


def lock(run_dir: pathlib.Path) -> FileLock:
    """The lock of ``run_dir`` (``run_dir/.lock``), to hold while a run writes there:
    ``with rundir.lock(d): ...`` (LockedError naming the process that holds it)."""
    run_dir.mkdir(parents=True, exist_ok=True)
    return FileLock(run_dir / ".lock", f"run directory {run_dir}")


@contextlib.contextmanager
def lock_all(run_dirs: Iterable[pathlib.Path]) -> Iterator[None]:
    """Holds the lock of every run directory of a group (``lock``), e.g. the seeds
    trained side by side, for the ``with`` block."""
    with contextlib.ExitStack() as stack:
        for d in run_dirs:
            stack.enter_context(lock(d))
        yield


def check_counts(counts: dict[str, tuple[float, float]]) -> None:
    """ValueError naming the first flag whose value is below its minimum
    (``{"--train.steps": (value, 1), ...}``)."""
    for flag, (value, minimum) in counts.items():
        if not value >= minimum:
            raise ValueError(f"{flag} must be >= {minimum:g}, got {value}")


def latest_checkpoint(run_dir: pathlib.Path) -> int | None:
    """The newest complete step directory under ``run_dir/checkpoints`` (orbax names a step
    being written ``<step>.orbax-checkpoint-tmp-...``), without opening orbax."""
    d = run_dir / "checkpoints"
    steps = [int(p.name) for p in d.iterdir() if p.name.isdigit()] if d.is_dir() else []
    return max(steps, default=None)


def exit_interrupted(run_dir: pathlib.Path, unit: str) -> None:
    """Ends the process after Ctrl-C with one line saying where the run resumes from.
    ``os._exit``: orbax's and TensorBoard's threads would print tracebacks at shutdown
    (every metric row and checkpoint on disk is complete, each written whole)."""
    step = latest_checkpoint(run_dir)
    where = f"from {unit} {step}" if step is not None else "from the start (no checkpoint yet)"
    print(f"\ninterrupted: re-run the same command to resume {run_dir} {where}", file=sys.stderr)
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(130)


# -- loading a run's config ------------------------------------------------------------

RunKind = Literal["imitation", "rl"]
# The launcher that trains each kind of run, for the hint of a wrong directory.
TRAIN_COMMANDS = {"imitation": "python -m train.imitation", "rl": "python -m train.rl"}


def run_kind(run_dir: str | pathlib.Path) -> RunKind | None:
    """Which launcher wrote ``run_dir/config.json``: "rl" (``train.rl``: an "agent"
    entry), "imitation" (``train.imitation``: a "policy"), None when it is neither or
    does not read."""
    try:
        data = json.loads((pathlib.Path(run_dir) / "config.json").read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(data, dict):
        return None
    if "policy" in data:
        return "imitation"
    return "rl" if "agent" in data else None


def _run_dirs_near(path: pathlib.Path) -> list[str]:
    parent = path.parent if path.parent.is_dir() else pathlib.Path(".")
    return sorted(
        str(p)
        for p in parent.iterdir()
        if (p / "config.json").exists() and (p / "checkpoints").is_dir()
    )


def check_run_dir(run_dir: str | pathlib.Path, kind: RunKind | None = None) -> pathlib.Path:
    """The path if it is a run directory (of ``kind``, when given), else ValueError
    naming the run directories nearby, or the command that trains one."""
    path = pathlib.Path(run_dir)
    if not (path / "config.json").is_file() or not (path / "checkpoints").is_dir():
        nearby = _run_dirs_near(path)
        commands = [TRAIN_COMMANDS[kind]] if kind else list(TRAIN_COMMANDS.values())
        hint = (
            f"run directories in {path.parent}: {', '.join(nearby)}"
            if nearby
            else "train one with " + " or ".join(f"`{c} PRESET --run-dir DIR`" for c in commands)
        )
        what = "does not exist" if not path.exists() else "holds no config.json and checkpoints/"
        name = {"rl": "an RL run directory", "imitation": "an imitation run directory"}
        raise ValueError(f"{path} {what}, so it is not {name.get(kind, 'a run directory')}; {hint}")
    return path


def _convert(tp: Any, value: Any, where: str, legacy: dict[str, Any], defaulted: list) -> Any:
    """``value`` (parsed JSON) as type ``tp``: dataclasses, paths, tuples, optionals."""
    origin = typing.get_origin(tp)
    if dataclasses.is_dataclass(tp):
        return from_json(tp, value, legacy, where, defaulted)
    if origin in (typing.Union, types.UnionType):
        if value is None:
            return None
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        return _convert(args[0], value, where, legacy, defaulted) if len(args) == 1 else value
    if tp is pathlib.Path:
        return pathlib.Path(value)
    if origin is tuple:
        args = typing.get_args(tp)
        elem = args[0] if args else Any
        return tuple(_convert(elem, v, where, legacy, defaulted) for v in value)
    if tp is float and isinstance(value, int):
        return float(value)
    return value


def from_json(
    cls: type,
    data: Any,
    legacy: dict[str, Any] | None = None,
    where: str = "",
    defaulted: list[str] | None = None,
) -> Any:
    """The dataclass ``cls`` from a JSON dict (``as_json``'s inverse). Unknown keys are
    an error; a missing one takes its ``legacy`` value ("field" or "section.field",
    as ``with_new_defaults``) or today's default, and its path is added to ``defaulted``."""
    legacy = legacy or {}
    defaulted = [] if defaulted is None else defaulted
    if not isinstance(data, dict):
        raise ValueError(f"{where or 'config'}: expected an object, got {type(data).__name__}")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise ValueError(
            f"{where or 'config'}: unknown field(s) {unknown} (a run from another version of "
            f"the code?); valid fields: {sorted(fields)}"
        )
    kwargs = {}
    for name in fields:
        path = f"{where}.{name}" if where else name
        if name in data:
            kwargs[name] = _convert(hints[name], data[name], path, legacy, defaulted)
        else:
            defaulted.append(path)
            if path in legacy:
                kwargs[name] = legacy[path]
    return cls(**kwargs)


def load_config(
    run_dir: str | pathlib.Path,
    cls: type,
    legacy: dict[str, Any] | None = None,
    kind: RunKind | None = None,
) -> tuple[Any, tuple[str, ...]]:
    """``(config, defaulted)``: the run's ``config.json`` as the dataclass ``cls``
    (``from_json``) and the fields it lacked, which took their ``legacy`` value or
    today's default. ValueError when ``run_dir`` is not a run directory (of ``kind``)
    or its ``config.json`` does not parse."""
    run_dir = check_run_dir(run_dir, kind)
    try:
        data = json.loads((run_dir / "config.json").read_text())
    except json.JSONDecodeError as err:
        raise ValueError(f"{run_dir / 'config.json'} is not valid JSON ({err})") from None
    defaulted: list[str] = []
    cfg = from_json(cls, upgrade(cls, data), legacy, "", defaulted)
    return cfg, tuple(defaulted)


# -- seeds side by side ------------------------------------------------------------------


def seed_runs(cfg: Any) -> tuple[Any, ...]:
    """The runs of an experiment config's ``seeds``: one config per seed, as ``--seed k``
    alone with run directory ``<run dir>-seed<k>``; ``(cfg,)`` without ``seeds``."""
    if not cfg.seeds:
        return (cfg,)
    base = cfg.resolved_run_dir
    return tuple(
        dataclasses.replace(cfg, seed=k, seeds=(), run_dir=base.with_name(f"{base.name}-seed{k}"))
        for k in cfg.seeds
    )


def check_seeds(seeds: tuple[int, ...]) -> list[str]:
    """Problems with ``--seeds`` (a repeated seed), for a config's ``validate``."""
    return [f"--seeds repeats a seed: {list(seeds)}"] if len(set(seeds)) != len(seeds) else []


def check_same_step(run_dirs: list[pathlib.Path], steps: list[int], unit: str) -> None:
    """ValueError when the seeds' runs, to be trained side by side, stand at different
    ``unit`` counts (one resumed further than another), naming each run's count."""
    if len(set(steps)) > 1:
        raise ValueError(
            f"the seeds' runs stand at different {unit} ("
            + ", ".join(f"{d}: {s}" for d, s in zip(run_dirs, steps, strict=True))
            + "); resume each alone with --seed k --run-dir DIR, or start them afresh"
        )


def stack_seeds(trees: list[Any]) -> Any:
    """Pytrees of identical structure stacked on a new leading seed axis."""
    return jax.tree.map(lambda *xs: jnp.stack(xs), *trees)


def seed_slice(tree: Any, i: int) -> Any:
    """Seed ``i``'s part of a pytree stacked on a leading seed axis."""
    return jax.tree.map(lambda x: x[i], tree)


def seeds_summary(cfg: Any, results: list[dict[str, Any]]) -> dict[str, Any]:
    """Each seed's result and, over the seeds, the mean and standard deviation of every
    finite scalar they share; written to ``<run dir>-seeds.json`` beside the seeds' runs."""
    per_seed = {str(k): r for k, r in zip(cfg.seeds, results, strict=True)}
    stats = {}
    for key in sorted(set.intersection(*(set(r) for r in results))):
        values = [r[key] for r in results]
        numbers = all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values)
        if numbers and all(math.isfinite(v) for v in values):
            stats[key] = {"mean": float(np.mean(values)), "std": float(np.std(values))}
    base = cfg.resolved_run_dir
    out = {"seeds": list(cfg.seeds), "run_dirs": [str(c.resolved_run_dir) for c in seed_runs(cfg)],
           "over_seeds": stats, "per_seed": per_seed}  # fmt: skip
    atomic_write_json(base.with_name(f"{base.name}-seeds.json"), out)
    return out
