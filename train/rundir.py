"""Run directories of the training launchers: one experiment per directory, resumable.

``train.imitation`` and ``train.rl`` keep an experiment's config in
``RUN_DIR/config.json``. Re-running a command checks that the directory holds the same
experiment, up to the fields that may change between a run and its resumption (a
longer training, another wall-clock budget, other evaluation settings, and the
directory's own path, so a run moved elsewhere resumes there), and to config fields
added since the run began whose new defaults the command keeps.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import pathlib
from collections.abc import Iterable
from typing import Any


def as_json(cfg: Any) -> dict[str, Any]:
    """A config dataclass as the JSON of ``config.json`` (paths and other objects as strings)."""
    return json.loads(json.dumps(dataclasses.asdict(cfg), default=str))


def drop_fields(d: dict[str, Any], fields: Iterable[str]) -> dict[str, Any]:
    """A copy of ``d`` without ``fields`` ("section" or "section.key")."""
    d = copy.deepcopy(d)
    for field in fields:
        part, _, key = field.partition(".")
        if key:
            d.get(part, {}).pop(key, None)
        else:
            d.pop(part, None)
    return d


def with_new_defaults(
    old: dict[str, Any],
    new: dict[str, Any],
    defaults: dict[str, Any],
    legacy: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """``old`` (a saved config) with the fields added to the configs since it was written,
    where ``new`` holds their default (``defaults``), so runs from before still resume.

    ``legacy`` ("section.key" -> value) names added fields whose default changes what a
    run does, with the value that reproduces runs from before: those take that value, so
    resuming such a run with the new default is a different experiment (ValueError in
    ``prepare``) unless the command passes the legacy value."""
    legacy = legacy or {}
    out = dict(old)
    for section, fields in new.items():
        if not isinstance(fields, dict) or not isinstance(old.get(section), dict):
            continue
        out[section] = dict(old[section])
        base = defaults.get(section, {})
        for key, value in fields.items():
            if key in old[section] or key not in base:
                continue
            if f"{section}.{key}" in legacy:
                out[section][key] = legacy[f"{section}.{key}"]
            elif base[key] == value:
                out[section][key] = value
    return out


def prepare(
    run_dir: pathlib.Path,
    cfg: Any,
    resumable: Iterable[str],
    defaults: Any,
    legacy: dict[str, Any] | None = None,
) -> pathlib.Path:
    """Creates ``run_dir`` for ``cfg``, or checks that it holds the same experiment up to
    ``resumable`` fields (ValueError naming the fields that differ), then writes
    ``cfg`` to its ``config.json``. ``defaults`` is the config class's default instance;
    ``legacy`` as ``with_new_defaults``'."""
    run_dir.mkdir(parents=True, exist_ok=True)
    path = run_dir / "config.json"
    new = as_json(cfg)
    if path.exists():
        saved = json.loads(path.read_text())
        old = with_new_defaults(saved, new, as_json(defaults), legacy)
        old, cur = drop_fields(old, resumable), drop_fields(new, resumable)
        if old != cur:
            diff = sorted(k for k in set(old) | set(cur) if old.get(k) != cur.get(k))
            hints = [
                f" (it began before --{k.replace('_', '-')} existed, which it ran as {v})"
                for k, v in (legacy or {}).items()
                if k.partition(".")[2] not in saved.get(k.partition(".")[0], {})
                and k.partition(".")[0] in diff
            ]
            raise ValueError(
                f"{run_dir} holds a different experiment (fields {diff} differ)"
                f"{''.join(hints)}; pass another --run-dir or delete it"
            )
    path.write_text(json.dumps(new, indent=2) + "\n")
    return run_dir
