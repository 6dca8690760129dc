"""The chunked host loop of every training run, imitation and RL alike.

A run trains in jitted chunks (one ``lax.scan`` of updates per call); between chunks
this loop, on the host, stops the run at the first NaN or inf metric (before any
checkpoint, so the last good one is kept), moves the progress bar, logs a row every
``log_every`` counts, checkpoints every ``checkpoint_every`` counts, and ends the run
early, checkpointed, when its ``max_minutes`` budget runs out. Seeds trained side by
side (``stacked``: every member's state on a leading seed axis) each get their own
rows and checkpoints, as if trained alone.
"""

from __future__ import annotations

import dataclasses
import pathlib
import time
from collections.abc import Callable
from typing import Any

from lab import rundir
from mjxrobust.logging import ProgressBar, check_finite


@dataclasses.dataclass
class Member:
    """One run of a training loop: its config, checkpointer and run directory."""

    cfg: Any
    ckpt: Any
    run_dir: pathlib.Path


def member_logs(members: list[Member], step: int) -> list[tuple[Any, Any]]:
    """Per member, ``(tensorboard logger, log_fn(step, metrics))`` writing its
    ``metrics.jsonl`` and ``tb/``, both rewound to ``step`` (rows after the checkpoint
    are logged again)."""
    from mjxrobust.logging import JsonlLogger, TensorBoardLogger, make_progress_fn

    logs = []
    for m in members:
        jsonl = JsonlLogger(m.run_dir / "metrics.jsonl")
        jsonl.rewind(step)
        tb = TensorBoardLogger(m.run_dir / "tb", purge_step=step + 1)
        logs.append((tb, make_progress_fn(jsonl, tb, guard=False)))
    return logs


@dataclasses.dataclass(frozen=True)
class LoopSpec:
    """What the host loop needs to know of a training run.

    Attributes:
      name: the run's name, on the progress bar and in messages.
      total: the count the run trains to (``train.steps``, ``train.env_steps``).
      unit: what it counts ("step", "env step"), in messages.
      log_every: counts between logged rows.
      checkpoint_every: counts between checkpoints.
      max_minutes: wall-clock budget of the loop (0: none).
      count: one member's state -> its count.
      row: ``(one member's chunk metrics, counts per second or None) -> logged row``;
        the rate is None for the first chunk, whose time is mostly its compile.
      saved: one member's state -> what its checkpoint holds.
      extra: JSON written beside every checkpoint.
    """

    name: str
    total: int
    unit: str
    log_every: int
    checkpoint_every: int
    max_minutes: float
    count: Callable[[Any], int]
    row: Callable[[Any, float | None], dict[str, Any]]
    saved: Callable[[Any], Any] = lambda state: state
    extra: dict[str, Any] = dataclasses.field(default_factory=dict)


def run_loop(
    spec: LoopSpec,
    chunk: Callable[[Any], tuple[Any, Any]],
    state: Any,
    members: list[Member],
    stacked: bool,
    progress: bool,
) -> Any:
    """Runs ``state, metrics = chunk(state)`` until ``spec.total`` or the budget; returns
    the last state. Raises FloatingPointError naming the first non-finite metric."""

    def part(tree, i):
        return rundir.seed_slice(tree, i) if stacked else tree

    step = spec.count(part(state, 0))
    logs = member_logs(members, step)
    desc = spec.name if not stacked else f"{spec.name} x{len(members)} seeds"
    bar = ProgressBar(spec.total, initial=step, desc=desc, disable=not progress)
    last_saved = last_logged = step
    t0, rate_from = time.perf_counter(), None
    deadline = t0 + 60.0 * spec.max_minutes if spec.max_minutes > 0 else float("inf")
    while step < spec.total:
        state, metrics = chunk(state)
        step = spec.count(part(state, 0))
        now = time.perf_counter()
        rate = None if rate_from is None else (step - rate_from[1]) / max(now - rate_from[0], 1e-9)
        rate_from = rate_from or (now, step)  # the first chunk includes the compile
        rows = [spec.row(part(metrics, i), rate) for i in range(len(members))]
        for row in rows:
            check_finite(step, row)  # before any checkpoint: the last good one is kept
        bar(step, rows[0])
        out_of_time = time.perf_counter() >= deadline
        done = step >= spec.total or out_of_time
        if step - last_logged >= spec.log_every or done:
            for (_, log_fn), row in zip(logs, rows, strict=True):
                log_fn(step, row)
            last_logged = step
        if step - last_saved >= spec.checkpoint_every or done:
            for i, m in enumerate(members):
                m.ckpt.save(step, spec.saved(part(state, i)), spec.extra)
            last_saved = step
        if out_of_time and step < spec.total:
            print(f"\n{spec.name}: the {spec.max_minutes} min budget ran out at {spec.unit} {step}")
            break
    bar.close()
    for tb, _ in logs:
        tb.close()
    return state
