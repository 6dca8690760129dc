"""Checkpoint round trips and the metric sinks."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import struct

from mjxrobust.checkpoint import Checkpointer
from mjxrobust.logging import JsonlLogger, TensorBoardLogger, check_finite, make_progress_fn


@struct.dataclass
class TinyState:
    params: dict  # {"w": [3, 2] f32, "b": [2] f32}
    step: jax.Array  # [] int32
    key: jax.Array  # [2] uint32 raw key
    typed_key: jax.Array  # [] typed key


def _state(seed: int) -> TinyState:
    k = jax.random.key(seed)
    return TinyState(
        params={"w": jax.random.normal(k, (3, 2)), "b": jnp.arange(2.0)},
        step=jnp.asarray(seed, jnp.int32),
        key=jax.random.key_data(k),
        typed_key=jax.random.fold_in(k, 1),
    )


def test_round_trip_restores_values_and_extra(tmp_path):
    ck = Checkpointer(tmp_path / "ck")
    saved = _state(5)
    ck.save(5, saved, {"normalizer": {"low": [0.0, 1.0]}})
    restored, extra, step = ck.restore(_state(0))
    assert step == 5 and extra == {"normalizer": {"low": [0.0, 1.0]}}
    assert jax.dtypes.issubdtype(restored.typed_key.dtype, jax.dtypes.prng_key)
    np.testing.assert_array_equal(
        jax.random.key_data(saved.typed_key), jax.random.key_data(restored.typed_key)
    )
    plain = lambda s: jax.tree.leaves(s.replace(typed_key=None))  # noqa: E731
    for a, b in zip(plain(saved), plain(restored), strict=True):
        np.testing.assert_array_equal(a, b)
        assert a.dtype == b.dtype
    assert isinstance(restored, TinyState)
    ck.close()


def test_keeps_latest_k_and_reopens(tmp_path):
    ck = Checkpointer(tmp_path / "ck", max_to_keep=2)
    for s in (1, 2, 3):
        ck.save(s, _state(s))
    assert ck.all_steps == [2, 3] and ck.latest_step == 3
    ck.close()
    again = Checkpointer(tmp_path / "ck", max_to_keep=2)  # a resumed run sees them
    restored, _, step = again.restore(_state(0))
    assert step == 3 and int(restored.step) == 3
    again.close()


def test_restore_without_checkpoint_fails_clearly(tmp_path):
    with pytest.raises(FileNotFoundError, match="no checkpoint"):
        Checkpointer(tmp_path / "empty").restore(_state(0))
    with pytest.raises(ValueError, match="max_to_keep"):
        Checkpointer(tmp_path / "x", max_to_keep=0)


def test_check_finite_names_the_term():
    check_finite(3, {"train/loss": 1.0, "count": 2})
    with pytest.raises(FloatingPointError, match=r"train/ortho.*step 7"):
        check_finite(7, {"train/loss": 1.0, "train/ortho": float("nan")})


def test_jsonl_and_tensorboard_sinks(tmp_path):
    jl = JsonlLogger(tmp_path / "metrics.jsonl")
    tb = TensorBoardLogger(tmp_path / "tb")
    fn = make_progress_fn(jl, tb)
    fn(1, {"train/loss": jnp.asarray(0.5)})
    fn(2, {"train/loss": 0.25, "eval/success": 1.0})
    rows = jl.read()
    assert rows == [
        {"step": 1, "train/loss": 0.5},
        {"step": 2, "train/loss": 0.25, "eval/success": 1.0},
    ]
    tb.close()
    assert any((tmp_path / "tb").iterdir())
    with pytest.raises(FloatingPointError):
        fn(3, {"train/loss": float("inf")})
    assert len(jl.read()) == 2  # the bad row never reached the sinks
