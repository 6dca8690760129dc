"""On-disk demonstration store: one directory of `.npy` arrays plus `manifest.json`.

A store keeps, per episode and step, MJX states (``qpos``, ``qvel``), actions,
cheap observations (``proprio``) and optionally rendered frames (uint8), and per
episode the variation params and flags (``success``, episode length). Data are
nested dicts of arrays: ``steps`` leaves have leading dims ``[E, T, ...]`` and
``episodes`` leaves ``[E, ...]``.

Layout of a store directory::

    manifest.json                 written last; its presence marks a complete store
    steps.qpos.npy                one .npy per array, named from its flat key
    steps.obs.proprio.npy
    episodes.variation.table_rgb.npy
    ...

Flat keys join the nested dict path with "/" (``"steps/obs/proprio"``); the
manifest maps each flat key to its file name, dtype and shape, so loading never
guesses names.

Writing is incremental. ``StoreWriter.append`` saves each batch of episodes as
its own chunk file under ``<path>.tmp/chunks/``, so collecting thousands of
episodes never holds all of them in host memory and never rewrites earlier
data. ``close`` consolidates every key into a single ``.npy`` by a streaming copy
into a ``np.lib.format.open_memmap`` (a key written in one batch is just
renamed), deletes the chunks, writes the manifest and renames ``<path>.tmp`` to
``<path>``. A crash therefore leaves at most a ``.tmp`` directory, never a store
that loads half-written. Loading returns one array per key; with ``mmap=True``
every array is a read-only memory map, so frames are paged in only when read.

Nothing is ever unpickled: files are read with ``allow_pickle=False`` and arrays
of Python objects are refused.
"""

from __future__ import annotations

import copy
import dataclasses
import datetime
import glob
import json
import math
import os
import pathlib
import re
import shutil
from collections.abc import Iterable, Mapping
from typing import Any

import numpy as np

import mjxrobust
from mjxrobust.fileio import FileLock

STORE_VERSION: int = 1
"""Version of the on-disk format written by this module."""

MANIFEST_NAME = "manifest.json"
_FORMAT_NAME = "mjxrobust.demo_store"
_GROUPS = ("steps", "episodes")
_TMP_MARKER = ".mjxrobust-store-tmp"
_CHUNK_DIR = "chunks"
_ALLOWED_KINDS = "biufc"  # bool, signed/unsigned int, float, complex
_RECOLLECT = "re-collect it with `python -m train.collect ...`"

PyTree = dict[str, Any]


class StoreError(ValueError):
    """A demonstration store could not be written, read or validated.

    The message says what is wrong (naming the key or file, expected vs found)
    and what to do about it.
    """


# --------------------------------------------------------------------------- #
# Keys, file names, config                                                    #
# --------------------------------------------------------------------------- #


def _flatten(tree: Mapping[str, Any], prefix: str) -> dict[str, Any]:
    """Flattens a nested dict into ``{"prefix/a/b": leaf}`` in insertion order."""
    if not isinstance(tree, Mapping):
        raise StoreError(
            f"{prefix}: expected a dict of arrays, got {type(tree).__name__}; "
            "pass nested dicts whose leaves are arrays"
        )
    flat: dict[str, Any] = {}
    for name, value in tree.items():
        if not isinstance(name, str) or not name or "/" in name:
            raise StoreError(
                f"{prefix}: key {name!r} is not allowed; use non-empty string keys without '/'"
            )
        key = f"{prefix}/{name}"
        if isinstance(value, Mapping):
            flat.update(_flatten(value, key))
        else:
            flat[key] = value
    return flat


def _unflatten(flat: Mapping[str, Any]) -> dict[str, Any]:
    """Inverse of `_flatten` for keys without their group prefix."""
    tree: dict[str, Any] = {}
    for key, value in flat.items():
        *parents, leaf = key.split("/")
        node = tree
        for part in parents:
            node = node.setdefault(part, {})
        node[leaf] = value
    return tree


def _file_names(keys: Iterable[str]) -> dict[str, str]:
    """Maps flat keys to unique, filesystem-safe ``.npy`` file names.

    "/" becomes "."; characters outside ``[A-Za-z0-9_-]`` become "_"; a clash
    (e.g. ``"a.b"`` vs ``"a/b"``) gets a numeric suffix.
    """
    names: dict[str, str] = {}
    taken: set[str] = set()
    for key in keys:
        stem = ".".join(re.sub(r"[^A-Za-z0-9_-]", "_", part) for part in key.split("/"))
        name, n = f"{stem}.npy", 1
        while name.lower() in taken:  # case-insensitive filesystems
            n += 1
            name = f"{stem}-{n}.npy"
        taken.add(name.lower())
        names[key] = name
    return names


def _check_json(value: Any, where: str) -> None:
    """Raises StoreError naming the first value under `where` that is not plain JSON."""
    if value is None or isinstance(value, bool | int | str):
        return
    if isinstance(value, float):
        if not math.isfinite(value):
            raise StoreError(f"{where} is {value}, which JSON cannot hold; use a finite number")
        return
    if isinstance(value, list | tuple):
        for i, item in enumerate(value):
            _check_json(item, f"{where}[{i}]")
        return
    if isinstance(value, Mapping):
        for name, item in value.items():
            if not isinstance(name, str):
                raise StoreError(f"{where} has non-string key {name!r}; JSON keys must be strings")
            _check_json(item, f"{where}[{name!r}]")
        return
    raise StoreError(
        f"{where} is a {type(value).__module__}.{type(value).__qualname__}, which is not "
        "JSON-serialisable; convert it to a plain Python value (e.g. float(x), x.tolist(), str(x))"
    )


def _config_dict(config: Any) -> dict[str, Any]:
    """Returns `config` as a JSON-ready dict (a dataclass instance is converted)."""
    if config is None:
        return {}
    if dataclasses.is_dataclass(config) and not isinstance(config, type):
        config = dataclasses.asdict(config)
    if not isinstance(config, Mapping):
        raise StoreError(f"config must be a dict or dataclass, got {type(config).__name__}")
    _check_json(config, "config")
    return json.loads(json.dumps(config))


# --------------------------------------------------------------------------- #
# The in-memory store                                                         #
# --------------------------------------------------------------------------- #


@dataclasses.dataclass(frozen=True)
class DemoStore:
    """A loaded demonstration store.

    Attributes:
        path: Directory the store was loaded from.
        env_name: Name of the environment the demonstrations were collected in.
        manifest: The parsed manifest (format version, shapes, dtypes, config...).
        steps: Nested dict of arrays with leading dims ``[E, T, ...]``.
        episodes: Nested dict of arrays with leading dims ``[E, ...]``.
    """

    path: pathlib.Path
    env_name: str
    manifest: dict
    steps: dict
    episodes: dict

    @property
    def num_episodes(self) -> int:
        """Number of episodes E."""
        return int(self.manifest["num_episodes"])

    @property
    def num_steps(self) -> int:
        """Number of steps per episode T."""
        return int(self.manifest["num_steps"])

    @property
    def config(self) -> dict:
        """The config dict the collector recorded."""
        return self.manifest["config"]

    def select(self, episode_idx: int | slice | Iterable[int] | np.ndarray) -> DemoStore:
        """Returns an in-memory subset of episodes.

        A slice keeps memory-mapped arrays as views; integer or boolean indices
        copy the chosen episodes into memory.

        Args:
            episode_idx: An int, a slice, a sequence of ints or a bool mask of
                length E.

        Returns:
            A DemoStore over the chosen episodes (episode axis kept), whose
            manifest copy records the new ``num_episodes`` and shapes.

        Raises:
            IndexError: An index is out of range for the store's E episodes.
        """
        if isinstance(episode_idx, slice):
            count = len(range(self.num_episodes)[episode_idx])
        else:
            try:
                episode_idx = np.arange(self.num_episodes)[np.asarray(episode_idx)].reshape(-1)
            except IndexError as err:
                raise IndexError(
                    f"episode index {episode_idx!r} is invalid for a store of "
                    f"{self.num_episodes} episodes: {err}"
                ) from None
            count = len(episode_idx)

        def pick(x: np.ndarray) -> np.ndarray:
            return x[episode_idx]

        manifest = copy.deepcopy(self.manifest)
        manifest["num_episodes"] = count
        for entry in manifest["arrays"].values():
            entry["shape"][0] = count
        return dataclasses.replace(
            self,
            manifest=manifest,
            steps=_tree_map(pick, self.steps),
            episodes=_tree_map(pick, self.episodes),
        )


def _tree_map(fn, tree: dict) -> dict:
    """Applies `fn` to every leaf of a nested dict."""
    return {k: _tree_map(fn, v) if isinstance(v, dict) else fn(v) for k, v in tree.items()}


# --------------------------------------------------------------------------- #
# Writing                                                                     #
# --------------------------------------------------------------------------- #


@dataclasses.dataclass
class _KeySpec:
    """What every batch of one key must match, and where its chunks went."""

    file: str
    dtype: np.dtype
    trailing: tuple[int, ...]  # shape after the episode axis (T included for steps)
    chunks: list[pathlib.Path] = dataclasses.field(default_factory=list)
    num_episodes: int = 0


def _as_array(key: str, value: Any) -> np.ndarray:
    """Converts a leaf (numpy, jax, list...) to a numpy array of an allowed dtype."""
    try:
        arr = np.asarray(value)
    except (TypeError, ValueError) as err:
        raise StoreError(
            f"{key}: cannot convert to an array ({err}); pass a numeric array"
        ) from None
    if arr.dtype.kind not in _ALLOWED_KINDS:
        raise StoreError(
            f"{key}: dtype {arr.dtype} cannot be stored; stores hold bool, int, uint, float "
            "or complex arrays only: convert it (e.g. .astype(np.float32))"
        )
    if not arr.dtype.isnative:
        arr = arr.astype(arr.dtype.newbyteorder("="))
    return arr


def _batch_arrays(steps: Mapping, episodes: Mapping) -> tuple[dict[str, np.ndarray], int]:
    """Flattens and checks one batch; returns ``({flat_key: array}, E_b)``."""
    flat_steps = {k: _as_array(k, v) for k, v in _flatten(steps, "steps").items()}
    flat_eps = {k: _as_array(k, v) for k, v in _flatten(episodes, "episodes").items()}
    if not flat_steps:
        raise StoreError("steps is empty; append at least one per-step array such as actions")
    lead_key, lead = next(iter(flat_steps.items()))
    if lead.ndim < 2:
        raise StoreError(f"{lead_key}: shape {lead.shape} lacks the leading [E, T] dims")
    num_eps, num_steps = lead.shape[:2]
    for key, arr in flat_steps.items():
        if arr.shape[:2] != (num_eps, num_steps):
            raise StoreError(
                f"{key}: leading dims {arr.shape[:2]} differ from {lead_key}'s "
                f"{(num_eps, num_steps)}; every steps array must be [E, T, ...] with the same E, T"
            )
    for key, arr in flat_eps.items():
        if arr.shape[:1] != (num_eps,):
            raise StoreError(
                f"{key}: leading dim {arr.shape[:1]} differs from the batch's {num_eps} "
                f"episodes (from {lead_key}); every episodes array must be [E, ...]"
            )
    return {**flat_steps, **flat_eps}, num_eps


def _check_interrupted_replace(path: pathlib.Path) -> None:
    """Refuses to start over a replacement that a killed writer left half done: the old
    store set aside as ``<path>.old-<pid>`` and ``path`` missing, the new one (complete:
    it has its manifest) possibly still at ``<path>.tmp``. Says how to recover."""
    if (path / MANIFEST_NAME).is_file():
        return
    old = sorted(path.parent.glob(f"{glob.escape(path.name)}.old-*"))
    if not old:
        return
    tmp = path.with_name(path.name + ".tmp")
    new = tmp if (tmp / MANIFEST_NAME).is_file() and not (tmp / _TMP_MARKER).exists() else None
    keep_new = f"`mv {tmp} {path}` to keep the new store, or " if new else ""
    raise StoreError(
        f"a writer was stopped while replacing the store at {path}: the previous store is "
        f"at {old[-1]}"
        + (f" and the new, complete one at {tmp}" if new else "")
        + f"; {keep_new}`mv {old[-1]} {path}` to keep the previous one, then delete the "
        "other and run again"
    )


def _check_target(path: pathlib.Path, overwrite: bool, flag: str = "overwrite=True") -> None:
    """Refuses to write where data would be lost without the caller's consent (``flag``:
    how the caller spells the consent, for the message)."""
    if not path.exists():
        return
    if not path.is_dir():
        raise StoreError(f"{path} exists and is not a directory; choose another store path")
    if not any(path.iterdir()):
        return
    if not (path / MANIFEST_NAME).is_file():
        raise StoreError(
            f"{path} is a non-empty directory that is not a demonstration store (no "
            f"{MANIFEST_NAME}); refusing to replace it even with {flag}: choose another path"
        )
    if not overwrite:
        raise StoreError(
            f"a store already exists at {path}; pass {flag} to replace it, or choose another path"
        )


class StoreWriter:
    """Writes a store incrementally, batch of episodes by batch.

    Each `append` saves the batch's arrays as chunk files under ``<path>.tmp``, so
    collecting thousands of episodes never needs host memory for all of them at
    once. `close` consolidates each key into one ``.npy``, writes
    ``manifest.json`` last and renames the directory into place (atomic: a
    crash never leaves a half store that loads). An existing store at `path` is
    replaced only at that point, so a failed collection keeps the old one.

    Usable as a context manager: on a clean exit the writer is closed; on an
    exception the tmp directory is removed and the exception re-raised.

    Example:
        with StoreWriter("data/pusht", "pusht", config=cfg) as writer:
            for batch in batches:
                writer.append(batch.steps, batch.episodes)
    """

    def __init__(
        self,
        path: str | os.PathLike,
        env_name: str,
        config: Mapping[str, Any] | None = None,
        overwrite: bool = False,
        overwrite_flag: str = "overwrite=True",
    ):
        """Prepares ``<path>.tmp``; nothing appears at `path` until `close`. Holds the
        lock ``<path>.lock`` until then, so a second writer of `path` is refused.

        Args:
            path: Store directory to create.
            env_name: Environment the demonstrations come from (checked on load).
            config: JSON-serialisable dict (or dataclass) recorded in the manifest.
            overwrite: Replace an existing store at `path` on close.
            overwrite_flag: How the caller spells `overwrite` in messages (a CLI flag).

        Raises:
            StoreError: `path` holds a store and not `overwrite`, or holds other
                data, or `env_name`/`config` are invalid, or a killed writer left a
                replacement half done.
            LockedError: Another writer of `path` is open (named in the message).
        """
        if not isinstance(env_name, str) or not env_name:
            raise StoreError(f"env_name must be a non-empty string, got {env_name!r}")
        self.path = pathlib.Path(path)
        self.env_name = env_name
        self.overwrite = overwrite
        self._flag = overwrite_flag
        self._config = _config_dict(config)
        _check_target(self.path, overwrite, overwrite_flag)
        self._tmp = self.path.with_name(self.path.name + ".tmp")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._lock = FileLock(self.path.with_name(self.path.name + ".lock"), f"store {self.path}")
        self._lock.acquire()  # before touching <path>.tmp, which another writer may fill
        try:
            _check_interrupted_replace(self.path)
            self._prepare_tmp()
        except BaseException:
            self._lock.release()
            raise
        self._specs: dict[str, _KeySpec] = {}
        self._num_steps: int | None = None
        self._num_batches = 0
        self._done = False

    def _prepare_tmp(self) -> None:
        """Creates the tmp dir, clearing one a crashed writer left behind."""
        if self._tmp.exists():
            if (self._tmp / MANIFEST_NAME).is_file() and not (self._tmp / _TMP_MARKER).exists():
                raise StoreError(
                    f"{self._tmp} is a complete store that a stopped writer did not move into "
                    f"place: `mv {self._tmp} {self.path}` to keep it (after moving away what is "
                    f"at {self.path}), or delete it; then run again"
                )
            if not (self._tmp / _TMP_MARKER).is_file():
                raise StoreError(
                    f"{self._tmp} exists and was not made by a StoreWriter; "
                    "move it away or choose another store path"
                )
            shutil.rmtree(self._tmp)
        (self._tmp / _CHUNK_DIR).mkdir(parents=True)
        (self._tmp / _TMP_MARKER).touch()

    @property
    def num_episodes(self) -> int:
        """Episodes appended so far."""
        return next(iter(self._specs.values())).num_episodes if self._specs else 0

    def append(self, steps: Mapping[str, Any], episodes: Mapping[str, Any]) -> None:
        """Adds a batch of episodes.

        Args:
            steps: Nested dict of arrays ``[E_b, T, ...]`` (numpy or jax).
            episodes: Nested dict of arrays ``[E_b, ...]``.

        Raises:
            StoreError: The writer is closed; the keys, trailing shapes or
                dtypes differ from earlier batches; or leading dims disagree.
                Nothing of a rejected batch is written.
        """
        if self._done:
            raise StoreError(f"the writer for {self.path} is closed; open a new StoreWriter")
        arrays, num_eps = _batch_arrays(steps, episodes)
        if not self._specs:
            names = _file_names(arrays)
            for key, arr in arrays.items():
                self._specs[key] = _KeySpec(names[key], arr.dtype, arr.shape[1:])
        self._check_batch(arrays)
        for key, arr in arrays.items():
            spec = self._specs[key]
            chunk = self._tmp / _CHUNK_DIR / f"{spec.file[:-4]}.{self._num_batches:06d}.npy"
            np.save(chunk, arr, allow_pickle=False)
            spec.chunks.append(chunk)
            spec.num_episodes += num_eps
        self._num_batches += 1

    def _check_batch(self, arrays: Mapping[str, np.ndarray]) -> None:
        """Checks a batch against the key set, dtypes and shapes of the first."""
        missing = [k for k in self._specs if k not in arrays]
        extra = [k for k in arrays if k not in self._specs]
        if missing or extra:
            raise StoreError(
                f"batch {self._num_batches} keys differ from the first batch's: missing "
                f"{missing}, unexpected {extra}; every batch must have the same keys"
            )
        for key, arr in arrays.items():
            spec = self._specs[key]
            if arr.dtype != spec.dtype:
                raise StoreError(
                    f"{key}: dtype {arr.dtype} in batch {self._num_batches}, but earlier "
                    f"batches have {spec.dtype}; cast it to {spec.dtype}"
                )
            if arr.shape[1:] != spec.trailing:
                raise StoreError(
                    f"{key}: shape {arr.shape} in batch {self._num_batches}, but earlier "
                    f"batches have [E_b, *{list(spec.trailing)}]; only the episode axis may vary"
                )

    def close(self) -> pathlib.Path:
        """Consolidates chunks, writes the manifest and moves the store into place.

        Returns:
            The store directory (pass it to `load_store`); its manifest is
            ``<path>/manifest.json``.

        Raises:
            StoreError: No episodes were appended, or `path` was taken meanwhile.
                The tmp directory is removed in that case.
        """
        if self._done:
            raise StoreError(f"the writer for {self.path} is already closed")
        try:
            if not self._num_batches:
                raise StoreError(
                    f"no episodes were appended to {self.path}; call append(...) before close()"
                )
            for spec in self._specs.values():
                _consolidate(self._tmp / spec.file, spec)
            shutil.rmtree(self._tmp / _CHUNK_DIR)
            manifest = self._manifest()
            (self._tmp / MANIFEST_NAME).write_text(json.dumps(manifest, indent=2) + "\n")
            (self._tmp / _TMP_MARKER).unlink()
            _check_target(self.path, self.overwrite, self._flag)
            _move_into_place(self._tmp, self.path)
        except BaseException:
            self.abort()
            raise
        self._done = True
        self._lock.release()
        return self.path

    def _manifest(self) -> dict[str, Any]:
        """Builds the manifest dict for the consolidated arrays."""
        arrays = {
            key: {
                "file": spec.file,
                "dtype": spec.dtype.str,
                "shape": [spec.num_episodes, *spec.trailing],
            }
            for key, spec in self._specs.items()
        }
        num_steps = next(s.trailing[0] for k, s in self._specs.items() if k.startswith("steps/"))
        return {
            "format": _FORMAT_NAME,
            "version": STORE_VERSION,
            "env_name": self.env_name,
            "created": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
            "mjxrobust_version": mjxrobust.__version__,
            "num_episodes": self.num_episodes,
            "num_steps": int(num_steps),
            "config": self._config,
            "arrays": arrays,
        }

    def abort(self) -> None:
        """Discards everything written so far (removes ``<path>.tmp``)."""
        self._done = True
        shutil.rmtree(self._tmp, ignore_errors=True)
        self._lock.release()

    def __enter__(self) -> StoreWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> bool:
        if exc_type is not None:
            self.abort()
        elif not self._done:
            self.close()
        return False


def _consolidate(dest: pathlib.Path, spec: _KeySpec) -> None:
    """Joins a key's chunk files into one ``.npy`` at `dest`, streaming through mmap."""
    if len(spec.chunks) == 1:
        spec.chunks[0].rename(dest)
        return
    out = np.lib.format.open_memmap(
        dest, mode="w+", dtype=spec.dtype, shape=(spec.num_episodes, *spec.trailing)
    )
    start = 0
    for chunk in spec.chunks:
        part = np.load(chunk, mmap_mode="r", allow_pickle=False)
        out[start : start + len(part)] = part
        start += len(part)
        del part
        chunk.unlink()
    out.flush()
    del out


def _move_into_place(tmp: pathlib.Path, path: pathlib.Path) -> None:
    """Renames `tmp` to `path`, replacing an existing store only after it is set aside."""
    if not path.exists():
        tmp.rename(path)
        return
    old = path.with_name(f"{path.name}.old-{os.getpid()}")
    path.rename(old)
    try:
        tmp.rename(path)
    except BaseException:
        old.rename(path)
        raise
    shutil.rmtree(old)


def save_store(
    path: str | os.PathLike,
    env_name: str,
    steps: Mapping[str, Any],
    episodes: Mapping[str, Any],
    config: Mapping[str, Any] | None = None,
    overwrite: bool = False,
) -> pathlib.Path:
    """Writes a whole store in one call (a `StoreWriter` with a single batch).

    Args:
        path: Store directory to create.
        env_name: Environment the demonstrations come from.
        steps: Nested dict of arrays ``[E, T, ...]``.
        episodes: Nested dict of arrays ``[E, ...]``.
        config: JSON-serialisable dict recorded in the manifest.
        overwrite: Replace an existing store at `path`.

    Returns:
        The store directory.

    Raises:
        StoreError: On any invalid input or an existing store without `overwrite`.
    """
    with StoreWriter(path, env_name, config=config, overwrite=overwrite) as writer:
        writer.append(steps, episodes)
        return writer.close()


# --------------------------------------------------------------------------- #
# Loading and validation                                                      #
# --------------------------------------------------------------------------- #


def _read_manifest(path: pathlib.Path) -> dict[str, Any]:
    """Reads and parses ``manifest.json``; checks the format and version."""
    if not path.is_dir():
        raise StoreError(
            f"no demonstration store at {path}: not a directory; collect one "
            "with `python -m train.collect ...` or fix the path"
        )
    file = path / MANIFEST_NAME
    if not file.is_file():
        raise StoreError(
            f"{file} is missing: the store is incomplete (its writer never closed) or not a "
            f"store; {_RECOLLECT}"
        )
    try:
        manifest = json.loads(file.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise StoreError(f"{file} is not valid JSON ({err}); {_RECOLLECT}") from None
    if not isinstance(manifest, dict) or manifest.get("format") != _FORMAT_NAME:
        raise StoreError(f"{file} is not a demonstration-store manifest; {_RECOLLECT}")
    version = manifest.get("version")
    if version != STORE_VERSION:
        if isinstance(version, int) and version > STORE_VERSION:
            hint = "this store was written by a newer mjxrobust: upgrade mjxrobust"
        else:
            hint = f"this store has an old or unknown format: {_RECOLLECT}"
        raise StoreError(f"{file}: expected version {STORE_VERSION}, found {version!r}: {hint}")
    return manifest


def _check_manifest_fields(manifest: dict[str, Any], where: pathlib.Path) -> None:
    """Checks the manifest's field types and internal consistency of shapes."""

    def bad(what: str) -> StoreError:
        return StoreError(f"{where / MANIFEST_NAME}: {what}; the store is corrupt: {_RECOLLECT}")

    for field, kind in [
        ("env_name", str),
        ("num_episodes", int),
        ("num_steps", int),
        ("config", dict),
        ("arrays", dict),
    ]:
        if not isinstance(manifest.get(field), kind) or isinstance(manifest[field], bool):
            raise bad(f"field {field!r} is missing or not a {kind.__name__}")
    lead = {
        "steps": [manifest["num_episodes"], manifest["num_steps"]],
        "episodes": [manifest["num_episodes"]],
    }
    if not any(k.startswith("steps/") for k in manifest["arrays"]):
        raise bad("no steps arrays are listed")
    for key, entry in manifest["arrays"].items():
        group = key.split("/", 1)[0]
        if group not in _GROUPS or "/" not in key:
            raise bad(f"array key {key!r} is not under 'steps/' or 'episodes/'")
        if not isinstance(entry, dict) or not {"file", "dtype", "shape"} <= set(entry):
            raise bad(f"entry for {key} lacks 'file', 'dtype' or 'shape'")
        name, shape = entry["file"], entry["shape"]
        if not isinstance(name, str) or not re.fullmatch(r"[A-Za-z0-9_.-]+\.npy", name):
            raise bad(f"file name {name!r} of {key} is not a plain .npy name in the store")
        if not isinstance(shape, list) or not all(type(d) is int and d >= 0 for d in shape):
            raise bad(f"shape {shape!r} of {key} is not a list of non-negative ints")
        if shape[: len(lead[group])] != lead[group]:
            raise bad(
                f"{key} has shape {shape}, which does not start with {group} dims "
                f"{lead[group]} (num_episodes, num_steps)"
            )
        _manifest_dtype(key, entry, where)


def _manifest_dtype(key: str, entry: dict[str, Any], where: pathlib.Path) -> np.dtype:
    """Parses a manifest dtype string, refusing dtypes a store never holds."""
    try:
        dtype = np.dtype(entry["dtype"])
    except (TypeError, ValueError):
        dtype = None
    if dtype is None or dtype.kind not in _ALLOWED_KINDS:
        raise StoreError(
            f"{where / MANIFEST_NAME}: {key} has dtype {entry['dtype']!r}, which a store never "
            f"holds (Python objects are never unpickled); {_RECOLLECT}"
        )
    return dtype


def _read_npy_header(file: pathlib.Path, key: str) -> tuple[tuple[int, ...], np.dtype]:
    """Reads shape and dtype from a ``.npy`` header without touching the data."""
    if not file.is_file():
        raise StoreError(f"{key}: file {file.name} listed in the manifest is missing; {_RECOLLECT}")
    try:
        with open(file, "rb") as fh:
            version = np.lib.format.read_magic(fh)
            if version == (1, 0):
                shape, _, dtype = np.lib.format.read_array_header_1_0(fh)
            elif version == (2, 0):
                shape, _, dtype = np.lib.format.read_array_header_2_0(fh)
            else:
                raise ValueError(f"unsupported .npy format version {version}")
            offset = fh.tell()
    except (ValueError, TypeError, OSError, SyntaxError) as err:
        raise StoreError(
            f"{key}: {file.name} is not a readable .npy file ({err}); {_RECOLLECT}"
        ) from None
    if dtype.hasobject:
        raise StoreError(
            f"{key}: {file.name} holds pickled Python objects (dtype {dtype}); refusing to "
            f"load it, stores hold numeric arrays only: {_RECOLLECT}"
        )
    expected = offset + math.prod(shape) * dtype.itemsize
    if file.stat().st_size != expected:
        raise StoreError(
            f"{key}: {file.name} has {file.stat().st_size} bytes, expected {expected} for shape "
            f"{list(shape)} {dtype}: the file is truncated or corrupt; {_RECOLLECT}"
        )
    return shape, dtype


def _check_files(path: pathlib.Path, manifest: dict[str, Any]) -> None:
    """Checks that every listed file exists with the manifest's shape and dtype."""
    for key, entry in manifest["arrays"].items():
        shape, dtype = _read_npy_header(path / entry["file"], key)
        want_dtype = _manifest_dtype(key, entry, path)
        if list(shape) != entry["shape"]:
            raise StoreError(
                f"{key}: {entry['file']} has shape {list(shape)}, the manifest expects "
                f"{entry['shape']}: the store is inconsistent; {_RECOLLECT}"
            )
        if dtype != want_dtype:
            raise StoreError(
                f"{key}: {entry['file']} has dtype {dtype}, the manifest expects "
                f"{want_dtype}: the store is inconsistent; {_RECOLLECT}"
            )


def _select_keys(manifest: dict[str, Any], keys: Iterable[str] | None) -> list[str]:
    """Resolves `keys` (flat keys or "/"-prefixes such as "steps/obs") to array keys."""
    available = list(manifest["arrays"])
    if keys is None:
        return available
    if isinstance(keys, str):
        keys = [keys]
    chosen: list[str] = []
    for want in keys:
        want = want.rstrip("/")
        hits = [k for k in available if k == want or k.startswith(want + "/")]
        if not hits:
            raise StoreError(f"key {want!r} is not in the store; available keys: {available}")
        chosen += [k for k in hits if k not in chosen]
    return [k for k in available if k in chosen]


def load_store(
    path: str | os.PathLike,
    env_name: str | None = None,
    mmap: bool = True,
    keys: Iterable[str] | None = None,
) -> DemoStore:
    """Loads a store after validating all of it.

    Checks, before reading any data: the manifest exists, parses and has
    version `STORE_VERSION`; the env name matches (when given); every listed
    file exists, is a plain numeric ``.npy`` of the manifest's shape and dtype
    and is not truncated; steps arrays share ``[E, T]`` and episodes arrays
    ``[E]``. Unlisted files in the directory are ignored.

    Args:
        path: Store directory.
        env_name: Expected environment name, or None to accept any.
        mmap: Return read-only memory-mapped arrays (data paged in on access);
            False reads every selected array into memory.
        keys: Flat keys or prefixes to load (e.g. ``["steps/qpos", "episodes"]``);
            None loads all. All arrays are validated either way.

    Returns:
        The DemoStore.

    Raises:
        StoreError: Anything is missing or inconsistent; the message names the
            key or file and says what to do.
    """
    path = pathlib.Path(path)
    manifest = _read_manifest(path)
    _check_manifest_fields(manifest, path)
    if env_name is not None and manifest["env_name"] != env_name:
        raise StoreError(
            f"{path} holds demonstrations of env {manifest['env_name']!r}, expected "
            f"{env_name!r}; pass the store collected for {env_name!r}"
        )
    _check_files(path, manifest)
    flat: dict[str, dict[str, np.ndarray]] = {group: {} for group in _GROUPS}
    for key in _select_keys(manifest, keys):
        file = path / manifest["arrays"][key]["file"]
        try:
            arr = np.load(file, mmap_mode="r" if mmap else None, allow_pickle=False)
        except (ValueError, OSError) as err:
            raise StoreError(f"{key}: cannot read {file.name} ({err}); {_RECOLLECT}") from None
        group, rest = key.split("/", 1)
        flat[group][rest] = arr
    return DemoStore(
        path=path,
        env_name=manifest["env_name"],
        manifest=manifest,
        steps=_unflatten(flat["steps"]),
        episodes=_unflatten(flat["episodes"]),
    )
