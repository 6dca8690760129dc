"""Tests for the normalisers (mjxrobust.data.normalize) and the sequence sampler
(mjxrobust.data.sequence)."""

from __future__ import annotations

import functools
import json
import pathlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjxrobust.data.normalize import (
    Normalizer,
    fit_normalizer,
    fit_normalizers,
    from_dict,
    normalize,
    normalize_tree,
    to_dict,
    unnormalize,
    unnormalize_tree,
)
from mjxrobust.data.sequence import (
    SequenceSpec,
    gather_sequences,
    gather_states,
    make_index,
    sample_batch,
    sample_index,
    split_episodes,
    to_device,
)
from mjxrobust.data.store import load_store, save_store

# --------------------------------------------------------------------------- #
# Normaliser                                                                  #
# --------------------------------------------------------------------------- #


def test_min_maps_to_minus_one_and_max_to_plus_one():
    x = np.array([[0.0, 10.0], [2.0, 20.0], [4.0, 15.0]], np.float32)
    n = fit_normalizer(x)
    # low = column mins [0, 10], high = column maxes [4, 20].
    np.testing.assert_array_equal(n.low, [0.0, 10.0])
    np.testing.assert_array_equal(n.high, [4.0, 20.0])
    # 2 * (x - low) / (high - low) - 1:
    #   [0, 10] -> [-1, -1];  [2, 20] -> [0, 1];  [4, 15] -> [1, 0].
    np.testing.assert_array_equal(normalize(n, x), [[-1.0, -1.0], [0.0, 1.0], [1.0, 0.0]])
    # Extra leading dims broadcast: x[None] [1, 3, 2] normalises the same way.
    np.testing.assert_array_equal(normalize(n, x[None])[0], normalize(n, x))


def test_round_trip_within_1e6():
    x = np.random.default_rng(0).uniform(-2.0, 3.0, size=(64, 3, 2)).astype(np.float32)
    n = fit_normalizer(x)
    assert n.feature_shape == (3, 2)
    y = normalize(n, x)
    assert float(jnp.min(y)) == -1.0 and float(jnp.max(y)) == 1.0
    np.testing.assert_allclose(unnormalize(n, y), x, rtol=0, atol=1e-6)


def test_constant_and_near_constant_features_map_to_zero():
    # Column 0 spans [0, 2]; column 1 is constant 7; column 2 spans 5e-5 < eps = 1e-4.
    x = np.array([[0.0, 7.0, 3.0], [2.0, 7.0, 3.00005]], np.float32)
    n = fit_normalizer(x)
    # Flat columns get low = min - 1, high = min + 1 (range 2: unit scale).
    np.testing.assert_array_equal(n.low[1:], [6.0, np.float32(3.0) - 1])
    np.testing.assert_array_equal(n.high[1:], [8.0, np.float32(3.0) + 1])
    y = np.asarray(normalize(n, x))
    assert np.all(np.isfinite(y))
    np.testing.assert_array_equal(y[:, 1], [0.0, 0.0])
    np.testing.assert_allclose(y[:, 2], [0.0, 5e-5], atol=1e-6)
    # Unit scale: 7.5 is 0.5 above the constant, so it maps to 0.5.
    np.testing.assert_allclose(normalize(n, np.array([1.0, 7.5, 3.0]))[1], 0.5)
    np.testing.assert_allclose(unnormalize(n, y), x, atol=1e-6)


def test_batch_ndim_fits_over_episodes_and_steps():
    x = np.arange(2 * 3 * 2, dtype=np.float32).reshape(2, 3, 2)
    # Over [E, T]: column 0 holds 0, 2, ..., 10; column 1 holds 1, 3, ..., 11.
    n = fit_normalizer(x, batch_ndim=2)
    np.testing.assert_array_equal(n.low, [0.0, 1.0])
    np.testing.assert_array_equal(n.high, [10.0, 11.0])


def test_normaliser_errors():
    with pytest.raises(ValueError, match="no samples"):
        fit_normalizer(np.zeros((0, 2)))
    n = fit_normalizer(np.array([[0.0, 1.0], [1.0, 2.0]]))
    with pytest.raises(ValueError, match="feature shape"):
        normalize(n, np.zeros((4, 3)))
    with pytest.raises(ValueError, match="no normaliser for obs/rgb"):
        normalize_tree({"obs": {"proprio": n}}, {"obs": {"proprio": np.zeros(2), "rgb": 0}})


def test_nested_dict_normalisers():
    rng = np.random.default_rng(1)
    data = {
        "action": rng.uniform(-5, 5, size=(40, 2)).astype(np.float32),
        "obs": {"proprio": rng.uniform(0, 1, size=(40, 3)).astype(np.float32)},
    }
    norms = fit_normalizers(data)
    assert isinstance(norms["action"], Normalizer)
    assert isinstance(norms["obs"]["proprio"], Normalizer)
    np.testing.assert_array_equal(norms["action"].low, data["action"].min(0))
    np.testing.assert_array_equal(norms["obs"]["proprio"].high, data["obs"]["proprio"].max(0))
    y = normalize_tree(norms, data)
    np.testing.assert_array_equal(y["action"], normalize(norms["action"], data["action"]))
    assert float(jnp.min(y["obs"]["proprio"])) == -1.0
    back = unnormalize_tree(norms, y)
    np.testing.assert_allclose(back["action"], data["action"], atol=1e-6)
    np.testing.assert_allclose(back["obs"]["proprio"], data["obs"]["proprio"], atol=1e-6)
    # A subset of the keys is fine (e.g. only the actions), and works under jit.
    only = jax.jit(normalize_tree)(norms, {"action": data["action"]})
    np.testing.assert_allclose(only["action"], y["action"], atol=1e-6)


def test_to_dict_from_dict_exact_through_json():
    rng = np.random.default_rng(2)
    # Values with long float32 expansions (0.1, 1/3) and a constant feature.
    x = rng.normal(size=(10, 2, 3)).astype(np.float32) / np.float32(3.0)
    x[:, 0, 0] = np.float32(0.1)
    norms = {"action": fit_normalizer(x), "obs": {"proprio": fit_normalizer(x[:, 1])}}
    text = json.dumps(to_dict(norms))
    back = from_dict(json.loads(text))
    for got, want in [
        (back["action"], norms["action"]),
        (back["obs"]["proprio"], norms["obs"]["proprio"]),
    ]:
        assert got.low.dtype == jnp.float32 and got.low.shape == want.low.shape
        # Bit-exact: compare the raw float32 bits.
        np.testing.assert_array_equal(
            np.asarray(got.low).view(np.uint32), np.asarray(want.low).view(np.uint32)
        )
        np.testing.assert_array_equal(
            np.asarray(got.high).view(np.uint32), np.asarray(want.high).view(np.uint32)
        )
    # A single Normalizer round-trips too, and a bad entry is refused.
    single = from_dict(json.loads(json.dumps(to_dict(norms["action"]))))
    np.testing.assert_array_equal(single.high, norms["action"].high)
    bad = to_dict(norms["action"])
    bad["high"] = bad["low"]
    with pytest.raises(ValueError, match="high > low"):
        from_dict(bad)


# --------------------------------------------------------------------------- #
# Sequence spec, index and split                                              #
# --------------------------------------------------------------------------- #


def test_spec_validation():
    spec = SequenceSpec(obs_horizon=2, pred_horizon=16, action_horizon=8)
    assert (spec.pad_before, spec.pad_after) == (1, 7)
    assert spec.action_slice == slice(1, 9)
    SequenceSpec(2, 9, 8)  # H = To - 1 + Ta exactly: allowed
    with pytest.raises(ValueError, match="pred_horizon H=8"):
        SequenceSpec(2, 8, 8)  # 8 < 2 - 1 + 8 = 9
    with pytest.raises(ValueError, match="obs_horizon"):
        SequenceSpec(0, 4, 2)
    with pytest.raises(ValueError, match="action_horizon"):
        SequenceSpec(2, 4, 0)
    with pytest.raises(ValueError, match="pred_horizon"):
        SequenceSpec(2, 4.0, 2)


def test_make_index_rows_and_errors():
    spec = SequenceSpec(2, 4, 2)
    # T = 6: starts -1 .. 6 - 4 + 1 = 3, 5 per episode.
    want = [[e, s] for e in (0, 1) for s in (-1, 0, 1, 2, 3)]
    np.testing.assert_array_equal(make_index(2, 6, spec), want)
    np.testing.assert_array_equal(
        make_index(3, 6, spec, episode_ids=[2]), [[2, s] for s in (-1, 0, 1, 2, 3)]
    )
    # H = 8, To = Ta = 1: T - H + To + Ta - 1 = 0 samples for T = 6.
    with pytest.raises(ValueError, match="too short"):
        make_index(1, 6, SequenceSpec(1, 8, 1))
    with pytest.raises(ValueError, match="episode_ids"):
        make_index(2, 6, spec, episode_ids=[2])


def test_split_episodes_disjoint_covering_deterministic():
    train, val = split_episodes(10, 0.2, seed=0)
    # round(10 * 0.2) = 2 validation episodes.
    assert len(val) == 2 and len(train) == 8
    assert not set(train) & set(val)
    assert sorted([*train, *val]) == list(range(10))
    again = split_episodes(10, 0.2, seed=0)
    np.testing.assert_array_equal(again[1], val)
    others = {tuple(split_episodes(10, 0.2, seed=s)[1]) for s in range(20)}
    assert len(others) > 1  # the seed matters
    # At least one val episode, at least one train episode; none for fraction 0.
    assert len(split_episodes(3, 0.01, seed=0)[1]) == 1
    assert len(split_episodes(3, 0.99, seed=0)[0]) == 1
    assert len(split_episodes(3, 0.0, seed=0)[1]) == 0
    for args in [(0, 0.1), (5, 1.0), (5, -0.1), (1, 0.5)]:
        with pytest.raises(ValueError):
            split_episodes(*args, seed=0)


# --------------------------------------------------------------------------- #
# Sequence semantics                                                          #
# --------------------------------------------------------------------------- #


def counting_arrays(num_episodes: int, num_steps: int) -> dict[str, np.ndarray]:
    """obs[e, t] = 10 e + t and action[e, t] = 100 + 10 e + t, as [E, T, 1]."""
    t = np.arange(num_steps, dtype=np.float32)
    e = 10 * np.arange(num_episodes, dtype=np.float32)[:, None]
    return {
        "obs": {"proprio": (e + t)[..., None]},
        "action": (100 + e + t)[..., None],
    }


def test_hand_built_windows():
    spec = SequenceSpec(obs_horizon=2, pred_horizon=4, action_horizon=2)
    arrays = counting_arrays(2, 6)
    index = make_index(2, 6, spec)
    batch = gather_sequences(arrays, index, spec, ("obs/proprio",), "action")
    # pad_before = To - 1 = 1, pad_after = Ta - 1 = 1: starts s = -1 .. 6 - 4 + 1 = 3.
    # obs = data[clip(s + 0..1)], action = data[clip(s + 0..3)], clip to [0, 5]:
    want_obs_0 = [[0, 0], [0, 1], [1, 2], [2, 3], [3, 4]]
    want_act_0 = [
        [100, 100, 101, 102],  # s = -1: step -1 repeats step 0
        [100, 101, 102, 103],
        [101, 102, 103, 104],
        [102, 103, 104, 105],
        [103, 104, 105, 105],  # s = 3: step 6 repeats step 5
    ]
    # Episode 1 is episode 0 shifted by 10: it never sees episode 0's values.
    want_obs = np.array(want_obs_0 + [[v + 10 for v in w] for w in want_obs_0])
    want_act = np.array(want_act_0 + [[v + 10 for v in w] for w in want_act_0])
    assert batch["obs"]["proprio"].shape == (10, 2, 1)
    assert batch["action"].shape == (10, 4, 1)
    np.testing.assert_array_equal(batch["obs"]["proprio"][..., 0], want_obs)
    np.testing.assert_array_equal(batch["action"][..., 0], want_act)
    assert float(jnp.min(batch["obs"]["proprio"][5:])) >= 10
    assert float(jnp.min(batch["action"][5:])) >= 110
    # Executed actions action[To-1 : To-1+Ta] = action[1:3] start at the current step t = s + 1.
    np.testing.assert_array_equal(
        batch["action"][:5, spec.action_slice, 0],
        [[100, 101], [101, 102], [102, 103], [103, 104], [104, 105]],
    )


def dp_reference(arrays: dict, spec: SequenceSpec) -> tuple[np.ndarray, np.ndarray]:
    """Diffusion Policy's SequenceSampler, written out on a concatenated buffer.

    Episodes are laid end to end (episode_ends = T, 2T, ...). For each window
    start idx in [-pad_before, T - H + pad_after] the buffer slice
    [max(idx, 0), min(idx + H, T)) is copied into a length-H sequence at
    offset max(-idx, 0), and the rows before/after it repeat its first/last
    element. Observations are the first To rows, actions all H.
    """
    obs, act = arrays["obs"]["proprio"], arrays["action"]
    num_episodes, num_steps = act.shape[:2]
    obs_buf, act_buf = obs.reshape(-1, *obs.shape[2:]), act.reshape(-1, *act.shape[2:])
    to, h, ta = spec.obs_horizon, spec.pred_horizon, spec.action_horizon
    pad_before, pad_after = to - 1, ta - 1  # as Diffusion Policy's image/lowdim datasets
    out_obs, out_act = [], []
    for e in range(num_episodes):
        first = e * num_steps
        for idx in range(-pad_before, num_steps - h + pad_after + 1):
            lo, hi = max(idx, 0), min(idx + h, num_steps)
            before, after = lo - idx, (idx + h) - hi
            seqs = []
            for buf in (obs_buf, act_buf):
                piece = buf[first + lo : first + hi]
                seqs.append(
                    np.concatenate(
                        [np.repeat(piece[:1], before, 0), piece, np.repeat(piece[-1:], after, 0)]
                    )
                )
            out_obs.append(seqs[0][:to])
            out_act.append(seqs[1])
    return np.stack(out_obs), np.stack(out_act)


@functools.partial(jax.jit, static_argnums=(2, 3, 4))
def jit_gather(arrays, index, spec, obs_keys, action_key):
    return gather_sequences(arrays, index, spec, obs_keys, action_key)


@pytest.mark.parametrize(
    "num_steps,to,h,ta",
    [(6, 2, 4, 2), (7, 1, 1, 1), (5, 3, 8, 2), (9, 2, 16, 8), (10, 4, 6, 3)],
)
def test_jit_gather_matches_diffusion_policy_reference(num_steps, to, h, ta):
    spec = SequenceSpec(to, h, ta)
    rng = np.random.default_rng(num_steps + to + h + ta)
    arrays = {
        "obs": {"proprio": rng.normal(size=(3, num_steps, 2)).astype(np.float32)},
        "action": rng.normal(size=(3, num_steps, 2)).astype(np.float32),
    }
    index = make_index(3, num_steps, spec)
    want_obs, want_act = dp_reference(arrays, spec)
    assert len(index) == len(want_obs) == 3 * (num_steps - h + to + ta - 1)
    got = jit_gather(jax.device_put(arrays), jnp.asarray(index), spec, ("obs/proprio",), "action")
    np.testing.assert_array_equal(got["obs"]["proprio"], want_obs)
    np.testing.assert_array_equal(got["action"], want_act)


def test_sample_batch_deterministic_and_drawn_from_index():
    spec = SequenceSpec(2, 4, 2)
    arrays = jax.device_put(counting_arrays(3, 6))
    train, _ = split_episodes(3, 0.34, seed=0)
    index = jnp.asarray(make_index(3, 6, spec, episode_ids=train))
    sample = jax.jit(sample_batch, static_argnums=(3, 4, 5, 6))
    args = (arrays, index, 32, spec, ("obs/proprio",), "action")
    a, b = sample(jax.random.key(0), *args), sample(jax.random.key(0), *args)
    c = sample(jax.random.key(1), *args)
    np.testing.assert_array_equal(a["action"], b["action"])
    assert not np.array_equal(a["action"], c["action"])
    rows = sample_index(jax.random.key(0), index, 32)
    assert rows.shape == (32, 2)
    index_rows = {tuple(r) for r in np.asarray(index).tolist()}
    assert {tuple(r) for r in np.asarray(rows).tolist()} <= index_rows
    np.testing.assert_array_equal(
        a["action"], gather_sequences(arrays, rows, spec, ("obs/proprio",))["action"]
    )
    # Every sampled action chunk comes from a training episode: values 100 + 10 e + t.
    episodes = (np.asarray(a["action"])[..., 0] - 100) // 10
    assert set(np.unique(episodes)) <= set(train.tolist())
    with pytest.raises(ValueError, match="empty"):
        sample_index(jax.random.key(0), jnp.zeros((0, 2), jnp.int32), 4)


def test_gather_states_windows_and_key_naming():
    spec = SequenceSpec(3, 4, 2)
    arrays = counting_arrays(1, 5)
    arrays["qpos"] = np.stack(
        [arrays["obs"]["proprio"][..., 0], -arrays["obs"]["proprio"][..., 0]], -1
    )
    index = make_index(1, 5, spec)
    states = gather_states(arrays, index, spec)
    # pad_before 2: first row s = -2 -> steps clip([-2, -1, 0]) = [0, 0, 0];
    # last row s = 5 - 4 + 1 = 2 -> steps [2, 3, 4].
    assert states["qpos"].shape == (len(index), 3, 2)
    np.testing.assert_array_equal(states["qpos"][0, :, 0], [0, 0, 0])
    np.testing.assert_array_equal(states["qpos"][-1, :, 1], [-2, -3, -4])
    # Same windows as the observations.
    obs = gather_sequences(arrays, index, spec, {"state": "obs/proprio"})["obs"]["state"]
    np.testing.assert_array_equal(states["qpos"][..., 0], obs[..., 0])
    with pytest.raises(ValueError, match="both be named"):
        gather_states(
            {"a": {"x": arrays["qpos"]}, "b": {"x": arrays["qpos"]}}, index, spec, ("a/x", "b/x")
        )
    with pytest.raises(KeyError, match="qvel"):
        gather_states(arrays, index, spec, ("qvel",))


# --------------------------------------------------------------------------- #
# Through a real store                                                        #
# --------------------------------------------------------------------------- #


def test_store_round_trip_to_device_and_gather(tmp_path: pathlib.Path):
    num_episodes, num_steps = 3, 6
    rng = np.random.default_rng(3)
    counting = counting_arrays(num_episodes, num_steps)
    steps = {
        "qpos": rng.normal(size=(num_episodes, num_steps, 5)),  # float64 on disk
        "qvel": rng.normal(size=(num_episodes, num_steps, 5)).astype(np.float32),
        "action": np.repeat(counting["action"], 2, axis=-1),
        "obs": {
            "proprio": np.repeat(counting["obs"]["proprio"], 2, axis=-1),
            "rgb": rng.integers(0, 256, size=(num_episodes, num_steps, 2, 4, 4, 3), dtype=np.uint8),
        },
    }
    path = save_store(tmp_path / "demos", "pusht", steps, {"success": np.ones(num_episodes, bool)})
    store = load_store(path, env_name="pusht", mmap=True)
    keys = ["action", "obs/proprio", "obs/rgb", "qpos"]
    arrays = to_device(store, keys)
    assert "qvel" not in arrays
    assert arrays["obs"]["rgb"].dtype == jnp.uint8  # frames stay uint8
    assert arrays["qpos"].dtype == jnp.float32  # float64 -> float32
    assert to_device(store, ["action"], {"action": jnp.bfloat16})["action"].dtype == jnp.bfloat16
    spec = SequenceSpec(2, 4, 2)
    index = jnp.asarray(make_index(store.num_episodes, store.num_steps, spec))
    batch = jit_gather(arrays, index, spec, ("obs/proprio", "obs/rgb"), "action")
    assert batch["obs"]["rgb"].shape == (15, 2, 2, 4, 4, 3)
    assert batch["obs"]["rgb"].dtype == jnp.uint8
    # Row 0 is (episode 0, s = -1): rgb steps [0, 0]; row 14 is (episode 2, s = 3): steps [3, 4].
    np.testing.assert_array_equal(batch["obs"]["rgb"][0], steps["obs"]["rgb"][0, [0, 0]])
    np.testing.assert_array_equal(batch["obs"]["rgb"][14], steps["obs"]["rgb"][2, [3, 4]])
    # Action of row 14: 100 + 20 + [3, 4, 5, 5].
    np.testing.assert_array_equal(batch["action"][14, :, 0], [123, 124, 125, 125])
    qpos = gather_states(arrays, index, spec)["qpos"]
    np.testing.assert_allclose(qpos[14], steps["qpos"][2, [3, 4]].astype(np.float32))
    # Normalise the gathered batch with stats fitted over [E, T].
    norms = fit_normalizers({"action": arrays["action"]}, batch_ndim=2)
    # action spans 100 .. 125 -> row 14's 123 maps to 2 * 23 / 25 - 1 = 0.84.
    np.testing.assert_allclose(
        normalize_tree(norms, {"action": batch["action"]})["action"][14, 0], 0.84, atol=1e-6
    )
