"""Nested config dataclasses: their flat field names, and replacing fields by those names.

A config such as ``PolicyConfig`` keeps one frozen dataclass per concern (its encoder,
head, diffusion, optimiser, representation) as fields of the whole. Earlier versions
kept every field at one level; each nested field keeps its old flat name, so
``replace`` takes either spelling and old saved configs load (``nest``): a field ``x``
of a section is ``x`` (``lr`` -> ``optim.lr``) unless the section's class renames it in
its ``FLAT_NAMES`` (field -> old name: ``EncoderConfig``'s ``kind`` was ``encoder``).
Flat names must be unique over the whole tree (``flat_names`` raises otherwise).
"""

from __future__ import annotations

import dataclasses
import functools
import typing
from typing import Any

Path = tuple[str, ...]


def sections(cls: type) -> dict[str, type]:
    """The fields of dataclass ``cls`` that are dataclasses themselves: name -> class."""
    hints = typing.get_type_hints(cls)
    return {
        f.name: hints[f.name]
        for f in dataclasses.fields(cls)
        if dataclasses.is_dataclass(hints[f.name])
    }


@functools.cache
def flat_names(cls: type) -> dict[str, Path]:
    """Every leaf field of the section tree of ``cls`` by its flat name -> its path
    (``"lr"`` -> ``("optim", "lr")``); top-level leaves map to themselves.

    Raises:
      TypeError: when a flat name is ambiguous, or a section has sections of its own.
    """
    subs = sections(cls)
    out: dict[str, Path] = {
        f.name: (f.name,) for f in dataclasses.fields(cls) if f.name not in subs
    }
    for section, sub in subs.items():
        if sections(sub):
            raise TypeError(f"{cls.__name__}.{section}: sections nest one level deep")
        renamed = getattr(sub, "FLAT_NAMES", {})
        for f in dataclasses.fields(sub):
            flat = renamed.get(f.name, f.name)
            if flat in out:
                raise TypeError(f"{cls.__name__}: flat name {flat!r} is ambiguous")
            out[flat] = (section, f.name)
    return out


def get(cfg: Any, name: str) -> Any:
    """The value of the field of flat name ``name`` in ``cfg``'s section tree."""
    value = cfg
    for part in flat_names(type(cfg))[name]:
        value = getattr(value, part)
    return value


def dotted(cls: type, name: str) -> str:
    """The path of the field of flat name ``name``, as its flag spells it after
    ``--policy.`` / ``--agent.`` ("optim.lr")."""
    return ".".join(flat_names(cls)[name])


def nest(cls: type, data: dict[str, Any]) -> dict[str, Any]:
    """``data`` (JSON of a ``cls``) with flat keys moved to their sections: the
    migration of configs saved before ``cls`` had sections. Keys it does not know, and
    keys already nested, are kept as they are (the loader names unknown ones)."""
    subs = sections(cls)
    names = flat_names(cls)
    out: dict[str, Any] = {}
    moved: dict[str, dict[str, Any]] = {}
    for key, value in data.items():
        if key in subs and isinstance(value, dict):
            moved.setdefault(key, {}).update(nest(subs[key], value))
            continue
        path = names.get(key)
        if path is None or len(path) == 1:
            out[key] = value
            continue
        moved.setdefault(path[0], {})[path[1]] = value
    out.update(moved)
    return out


def replace(cfg: Any, **changes: Any) -> Any:
    """``dataclasses.replace`` over the section tree: each keyword is a field by its flat
    name (``lr=1e-3``, ``encoder="cnn"``) or a whole section (``optim=OptimConfig()``).

    Raises:
      TypeError: naming a keyword that is no field.
    """
    cls = type(cfg)
    names = flat_names(cls)
    subs = sections(cls)
    top: dict[str, Any] = {}
    inner: dict[str, dict[str, Any]] = {}
    for key, value in changes.items():
        if key in subs and dataclasses.is_dataclass(value):
            top[key] = value
        elif key in names:
            path = names[key]
            if len(path) == 1:
                top[key] = value
            else:
                inner.setdefault(path[0], {})[path[1]] = value
        else:
            raise TypeError(f"{cls.__name__} has no field {key!r}; fields: {sorted(names)}")
    for section, fields in inner.items():
        base = top.get(section, getattr(cfg, section))
        top[section] = dataclasses.replace(base, **fields)
    return dataclasses.replace(cfg, **top)


def count_leaves(cls: type) -> int:
    """Leaf fields of the section tree of ``cls`` (sections not counted)."""
    return len(set(flat_names(cls).values()))
