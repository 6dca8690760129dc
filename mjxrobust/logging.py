"""Where training and evaluation metrics go: JSONL, TensorBoard, a progress bar.

The library reports through an injected ``progress_fn(step, metrics)``;
``make_progress_fn`` builds one that fans out to the sinks a run directory
wants. Metric names are namespaced (``train/loss``, ``eval/success``).
"""

from __future__ import annotations

import json
import math
import pathlib
import sys
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from mjxrobust.fileio import atomic_write_text

ProgressFn = Callable[[int, Mapping[str, Any]], None]


def check_finite(step: int, metrics: Mapping[str, Any]) -> None:
    """Raises FloatingPointError naming the first NaN/inf metric and the step."""
    for name, value in metrics.items():
        arr = np.asarray(value)
        if np.issubdtype(arr.dtype, np.floating) and not np.all(np.isfinite(arr)):
            raise FloatingPointError(f"{name} is {arr.tolist()} at step {step}: stopping the run")


def _scalars(metrics: Mapping[str, Any]) -> dict[str, float]:
    return {k: float(np.asarray(v)) for k, v in metrics.items() if np.asarray(v).size == 1}


class JsonlLogger:
    """Appends one JSON object per call to ``metrics.jsonl`` (resumed runs append)."""

    def __init__(self, path: str | pathlib.Path):
        self.path = pathlib.Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)

    def __call__(self, step: int, metrics: Mapping[str, Any]) -> None:
        row = {"step": int(step)}
        for k, v in _scalars(metrics).items():
            row[k] = v if math.isfinite(v) else str(v)
        with self.path.open("a") as f:
            f.write(json.dumps(row) + "\n")

    def read(self) -> list[dict[str, Any]]:
        """All rows logged so far. A torn last line (a run killed mid-write) is dropped
        with a warning; a bad line before it is a ValueError naming the file and line."""
        if not self.path.exists():
            return []
        lines = self.path.read_text().splitlines()
        rows = []
        for i, line in enumerate(lines):
            if not line:
                continue
            try:
                rows.append(json.loads(line))
            except json.JSONDecodeError as err:
                if i < len(lines) - 1:
                    raise ValueError(f"{self.path} line {i + 1} is not JSON ({err})") from None
                print(f"warning: {self.path} ends in a torn line (dropped): {line[:60]!r}",
                      file=sys.stderr)  # fmt: skip
        return rows

    def rewind(self, step: int) -> int:
        """Keeps only the rows up to ``step`` (a resumed run's checkpoint, whose later rows it
        logs again) and drops a torn last line; rewrites the file atomically if that changes
        it. Returns the number of rows dropped."""
        if not self.path.exists():
            return 0
        text = self.path.read_text()
        rows = self.read()
        kept = [r for r in rows if r.get("step", 0) <= step]
        new = "".join(json.dumps(r) + "\n" for r in kept)
        if new != text:
            atomic_write_text(self.path, new)
        return len(rows) - len(kept)


class TensorBoardLogger:
    """Scalars to TensorBoard event files in ``directory``. ``purge_step``: a resumed run's
    first new step; TensorBoard then hides the earlier events from that step on, which
    the run logs again."""

    def __init__(self, directory: str | pathlib.Path, purge_step: int | None = None):
        from tensorboardX import SummaryWriter

        self._writer = SummaryWriter(str(directory), purge_step=purge_step)

    def __call__(self, step: int, metrics: Mapping[str, Any]) -> None:
        for k, v in _scalars(metrics).items():
            self._writer.add_scalar(k, v, int(step))
        self._writer.flush()

    def close(self) -> None:
        self._writer.close()


class ProgressBar:
    """A tqdm bar over steps showing rate, ETA and the latest ``loss``-like metrics."""

    def __init__(self, total: int, initial: int = 0, desc: str = "train", disable: bool = False):
        from tqdm import tqdm

        self._bar = tqdm(total=total, initial=initial, desc=desc, unit="step", disable=disable)
        self._last = initial

    def __call__(self, step: int, metrics: Mapping[str, Any]) -> None:
        self._bar.update(max(0, int(step) - self._last))
        self._last = int(step)
        shown = {k.split("/")[-1]: f"{v:.4g}" for k, v in _scalars(metrics).items() if "loss" in k}
        if shown:
            self._bar.set_postfix(shown, refresh=False)

    def close(self) -> None:
        self._bar.close()


def make_progress_fn(*sinks: ProgressFn, guard: bool = True) -> ProgressFn:
    """One ``progress_fn`` calling every sink; with ``guard`` it first rejects NaN/inf."""

    def progress_fn(step: int, metrics: Mapping[str, Any]) -> None:
        if guard:
            check_finite(step, metrics)
        for sink in sinks:
            sink(step, metrics)

    return progress_fn
