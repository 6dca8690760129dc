"""Orbax checkpoints of train-state pytrees, with the JSON needed to rebuild them.

A run directory keeps ``checkpoints/<step>/`` orbax step directories (the
latest ``max_to_keep``; orbax writes each into a temporary directory and
renames it, so a crash never leaves a half checkpoint that restores), each
holding the train state and a small JSON item (e.g. normaliser stats); typed
PRNG keys are written as their raw data and re-wrapped on restore. Runs
resume by restoring the latest step into a freshly initialised state of the
same structure. When the latest checkpoint does not restore (a truncated or deleted
file), ``restore`` falls back to the newest one that does and says which it skipped
and why; ``set_aside`` moves the skipped ones out of the way of the next save.
"""

from __future__ import annotations

import pathlib
import shutil
import sys
from collections.abc import Callable
from typing import Any

import jax
import orbax.checkpoint as ocp


def _is_key(x: Any) -> bool:
    return hasattr(x, "dtype") and jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key)


def abstract_state(init_fn: Callable[[jax.Array], Any]) -> Any:
    """The structure, shapes and dtypes of ``init_fn(key)`` without running it
    (``jax.eval_shape``), with every typed PRNG key made a concrete placeholder key:
    restoring re-wraps key data like the target's keys, which must be real keys."""
    abstract = jax.eval_shape(init_fn, jax.random.key(0))

    def concrete_key(x):
        if _is_key(x):
            key = jax.random.key(0)
            return key if x.shape == () else jax.random.split(key, x.shape)
        return x

    return jax.tree.map(concrete_key, abstract)


def _keys_to_data(tree: Any) -> Any:
    """Typed PRNG keys as their raw uint32 data (what orbax can write)."""
    return jax.tree.map(lambda x: jax.random.key_data(x) if _is_key(x) else x, tree)


def _data_to_keys(tree: Any, like: Any) -> Any:
    """Raw key data back into typed keys wherever ``like`` holds a typed key."""
    return jax.tree.map(
        lambda x, t: jax.random.wrap_key_data(x, impl=jax.random.key_impl(t)) if _is_key(t) else x,
        tree,
        like,
    )


def _reason(err: Exception) -> str:
    """An exception's type and first line (orbax's messages run to pages)."""
    text = str(err).strip()
    return f"{type(err).__name__}: {text.splitlines()[0]}" if text else type(err).__name__


class Checkpointer:
    """Saves and restores ``(state pytree, extra JSON)`` pairs by step.

    Args:
      directory: where the step directories live (created if missing).
      max_to_keep: how many of the latest checkpoints to keep.
    """

    def __init__(self, directory: str | pathlib.Path, max_to_keep: int = 3):
        if max_to_keep < 1:
            raise ValueError(f"max_to_keep must be >= 1, got {max_to_keep}")
        self.directory = pathlib.Path(directory).absolute()
        options = ocp.CheckpointManagerOptions(
            max_to_keep=max_to_keep, create=True, enable_async_checkpointing=False
        )
        self._manager = ocp.CheckpointManager(
            self.directory, options=options, item_names=("state", "extra")
        )
        self.skipped: list[int] = []  # steps the last ``restore`` skipped

    @property
    def latest_step(self) -> int | None:
        """The newest complete checkpoint's step, or None."""
        return self._manager.latest_step()

    @property
    def all_steps(self) -> list[int]:
        """Steps of the kept checkpoints, oldest first."""
        return sorted(self._manager.all_steps())

    def save(self, step: int, state: Any, extra: dict[str, Any] | None = None) -> None:
        """Writes ``state`` (a pytree of arrays) and ``extra`` (JSON) at ``step``, then waits."""
        args = ocp.args.Composite(
            state=ocp.args.StandardSave(_keys_to_data(state)),
            extra=ocp.args.JsonSave(extra or {}),
        )
        self._manager.save(step, args=args, force=True)
        self._manager.wait_until_finished()

    def restore(self, target: Any, step: int | None = None) -> tuple[Any, dict[str, Any], int]:
        """Restores into the structure, shapes and dtypes of ``target``.

        Args:
          target: a pytree like the saved state (e.g. a freshly initialised one).
          step: which checkpoint; when None the latest that restores: a checkpoint that
            fails (a missing or truncated file) is skipped with a line on stderr saying
            which and why, and the next older one is tried.

        Returns:
          (state, extra, step).

        Raises:
          FileNotFoundError: if there is no checkpoint to restore.
          ValueError: if no checkpoint restores (each one's error in the message).
        """
        if step is not None:
            try:
                return self._restore_step(target, step)
            except FileNotFoundError:
                raise
            except Exception as err:  # orbax and tensorstore raise many kinds
                raise ValueError(
                    f"checkpoint {self.directory / str(step)} does not restore ({_reason(err)})"
                ) from err
        steps = self.all_steps[::-1]
        if not steps:
            raise FileNotFoundError(f"no checkpoint in {self.directory}")
        errors, self.skipped = [], []
        for s in steps:
            try:
                out = self._restore_step(target, s)
            except Exception as err:  # orbax and tensorstore raise many kinds
                reason = _reason(err)
                errors.append(f"{s} ({reason})")
                self.skipped.append(s)
                print(f"skipping checkpoint {self.directory / str(s)}: it does not restore "
                      f"({reason})", file=sys.stderr)  # fmt: skip
                continue
            if errors:
                print(f"restored checkpoint {s} instead", file=sys.stderr)
            return out
        raise ValueError(f"no checkpoint in {self.directory} restores: {'; '.join(errors)}")

    def _restore_step(self, target: Any, step: int) -> tuple[Any, dict[str, Any], int]:
        abstract = jax.tree.map(ocp.utils.to_shape_dtype_struct, _keys_to_data(target))
        args = ocp.args.Composite(
            state=ocp.args.StandardRestore(abstract), extra=ocp.args.JsonRestore()
        )
        restored = self._manager.restore(step, args=args)
        if restored["extra"] is None:
            raise ValueError(f"checkpoint {step} has no extra item")
        state = _data_to_keys(restored["state"], target)
        return state, dict(restored["extra"] or {}), step

    def set_aside(self, steps: list[int]) -> pathlib.Path | None:
        """Moves the checkpoints of ``steps`` (e.g. ``skipped``) into
        ``<directory>-skipped/`` so training can save those steps again; returns that
        directory (None when ``steps`` is empty)."""
        if not steps:
            return None
        dest = self.directory.parent / f"{self.directory.name}-skipped"
        dest.mkdir(exist_ok=True)
        for s in steps:
            src = self.directory / str(s)
            target = dest / str(s)
            if target.exists():
                shutil.rmtree(target)
            src.rename(target)
        self._manager.reload()
        print(f"moved unrestorable checkpoint(s) {steps} to {dest}", file=sys.stderr)
        return dest

    def close(self) -> None:
        """Releases orbax's resources."""
        self._manager.close()
