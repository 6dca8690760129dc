"""The one host loop of imitation and RL training (``lab.loop``), on a counting chunk."""

from __future__ import annotations

import json

import numpy as np
import pytest

from lab import loop


class Saves:
    """A checkpointer that records what it was given."""

    def __init__(self):
        self.saved = []

    def save(self, step, state, extra):
        self.saved.append((step, state, extra))


def _spec(total=10, **kw):
    base = dict(
        name="run", total=total, unit="step", log_every=4, checkpoint_every=6, max_minutes=0,
        count=lambda s: int(s["step"]), row=lambda m, rate: dict(m, rate=rate is not None),
        saved=lambda s: {"kept": int(s["step"])}, extra={"k": 1},
    )  # fmt: skip
    return loop.LoopSpec(**{**base, **kw})


def _chunk(nan_at=None, by=2):
    def chunk(state):
        step = state["step"] + by
        loss = float("nan") if step == nan_at else 1.0 / step
        return {"step": np.asarray(step)}, {"train/loss": np.asarray(loss)}

    return chunk


def _rows(run_dir):
    return [json.loads(x) for x in (run_dir / "metrics.jsonl").read_text().splitlines()]


def test_logs_and_checkpoints_at_their_cadence_and_at_the_end(tmp_path):
    member = loop.Member(None, Saves(), tmp_path / "a")
    state = loop.run_loop(_spec(), _chunk(), {"step": 0}, [member], False, False)
    assert int(state["step"]) == 10
    # Chunks end at 2, 4, ..., 10: rows once 4 steps passed and at the end.
    assert [r["step"] for r in _rows(tmp_path / "a")] == [4, 8, 10]
    assert [r["train/loss"] for r in _rows(tmp_path / "a")] == pytest.approx([1 / 4, 1 / 8, 0.1])
    assert [s for s, _, _ in member.ckpt.saved] == [6, 10]
    assert member.ckpt.saved[-1][1:] == ({"kept": 10}, {"k": 1})
    # The first chunk (its compile) has no rate, the later ones have.
    assert all(r["rate"] for r in _rows(tmp_path / "a"))


def test_a_nan_stops_the_run_before_its_checkpoint(tmp_path):
    member = loop.Member(None, Saves(), tmp_path / "a")
    with pytest.raises(FloatingPointError, match="train/loss is nan at step 8"):
        loop.run_loop(_spec(), _chunk(nan_at=8), {"step": 0}, [member], False, False)
    assert [s for s, _, _ in member.ckpt.saved] == [6]  # the last good one
    assert [r["step"] for r in _rows(tmp_path / "a")] == [4]


def test_the_budget_ends_the_run_checkpointed(tmp_path, capsys):
    member = loop.Member(None, Saves(), tmp_path / "a")
    spec = _spec(total=100, max_minutes=1e-9, unit="env step")
    state = loop.run_loop(spec, _chunk(), {"step": 0}, [member], False, False)
    assert int(state["step"]) == 2 and [s for s, _, _ in member.ckpt.saved] == [2]
    assert [r["step"] for r in _rows(tmp_path / "a")] == [2]
    assert "run: the 1e-09 min budget ran out at env step 2" in capsys.readouterr().out


def test_stacked_seeds_each_get_their_rows_and_checkpoints(tmp_path):
    members = [loop.Member(None, Saves(), tmp_path / f"s{k}") for k in range(2)]

    def chunk(state):  # two seeds on a leading axis, their losses apart
        step = state["step"] + 5
        return {"step": step}, {"train/loss": np.stack([step[0] * 1.0, step[1] * 10.0])}

    spec = _spec(count=lambda s: int(s["step"]), saved=lambda s: int(s["step"]))
    loop.run_loop(spec, chunk, {"step": np.zeros(2, int)}, members, True, False)
    assert [r["train/loss"] for r in _rows(tmp_path / "s0")] == [5.0, 10.0]
    assert [r["train/loss"] for r in _rows(tmp_path / "s1")] == [50.0, 100.0]
    assert [(s, x) for s, x, _ in members[1].ckpt.saved] == [(10, 10)]
