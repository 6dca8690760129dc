"""LeRobot's Diffusion Policy on our demo stores (``lab.lerobot_dp``, ``eval.lerobot_dp``).

The windows and statistics are checked against hand-computed cases everywhere; the
training and the outside-policy factory need torch, lerobot and diffusers, which CI
installs in the LeRobot step's environment of its own (``.ci/run``), where
``MJXROBUST_REQUIRE_LEROBOT=1`` makes a missing package a failure.
"""

from __future__ import annotations

import importlib
import os

import numpy as np
import pytest

from lab import lerobot_dp


def test_windows_clamp_and_pad_as_lerobots_delta_timestamps():
    # T = 5, two observations, horizon 4: observations t-1, t (t-1 clamped to 0 at the
    # start); actions from the oldest observation, past the end copies of the last, padded.
    obs, act, pad = lerobot_dp.window_indices(5, 2, 4)
    np.testing.assert_array_equal(obs[0], [0, 0])
    np.testing.assert_array_equal(obs[3], [2, 3])
    np.testing.assert_array_equal(act[0], [0, 0, 1, 2])  # t-1 = -1 clamped
    np.testing.assert_array_equal(pad[0], [False] * 4)  # LeRobot pads the end only
    np.testing.assert_array_equal(act[4], [3, 4, 4, 4])
    np.testing.assert_array_equal(pad[4], [False, False, True, True])


def test_stats_are_lerobots_pusht_mapping():
    rgb = np.zeros((1, 2, 2, 4, 4, 3), np.uint8)
    rgb[..., 0, :, :, 0] = 255  # camera 0: red channel full
    arrays = {
        "rgb": rgb,
        "proprio": np.array([[[1.0, -2.0], [3.0, 4.0]]], np.float32),
        "action": np.array([[[0.0, 5.0], [2.0, 1.0]]], np.float32),
    }
    stats = lerobot_dp.fit_stats(arrays, ("scene", "tool"))
    np.testing.assert_allclose(stats["observation.images.scene"]["mean"], [1, 0, 0])
    np.testing.assert_allclose(stats["observation.images.tool"]["std"], [0, 0, 0])
    assert stats["observation.state"] == {"min": [1.0, -2.0], "max": [3.0, 4.0]}
    assert stats["action"] == {"min": [0.0, 1.0], "max": [2.0, 5.0]}


def _need(name: str):
    if os.environ.get("MJXROBUST_REQUIRE_LEROBOT") == "1":
        return importlib.import_module(name)
    return pytest.importorskip(name, reason=f"{name} is absent (the lerobot test environment)")


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """Three optimizer steps of a small LeRobot Diffusion Policy on a synthetic Push-T
    store (its two 96 px cameras, 2-D state and action)."""
    for name in ("torch", "diffusers", "lerobot"):
        _need(name)
    from mjxrobust.data import save_store

    rng = np.random.default_rng(0)
    E, T = 2, 12
    steps = {
        "qpos": rng.normal(size=(E, T, 5)).astype(np.float32),
        "action": rng.uniform(-0.1, 0.1, size=(E, T, 2)).astype(np.float32),
        "obs": {
            "proprio": rng.uniform(-0.2, 0.2, size=(E, T, 2)).astype(np.float32),
            "rgb": rng.integers(0, 255, size=(E, T, 2, 96, 96, 3), dtype=np.uint8),
        },
    }
    path = save_store(tmp_path_factory.mktemp("dp") / "store", "pusht", steps, {})
    out = tmp_path_factory.mktemp("dp") / "policy"
    cfg = lerobot_dp.DPTrainConfig(steps=3, batch_size=4, horizon=8, n_action_steps=4,
                                   down_dims=(16, 32), log_every=1, device="cpu")  # fmt: skip
    record = lerobot_dp.train(path, out, cfg, progress=False)
    return out, record, steps


def test_training_writes_a_policy_lerobot_loads(trained):
    out, record, _ = trained
    assert record["steps"] == 3 and record["samples"] == 12
    assert [r["step"] for r in record["loss"]] == [1, 2, 3]
    assert all(np.isfinite(r["loss"]) for r in record["loss"])
    assert (out / "config.json").is_file() and (out / "stats.json").is_file()


def test_module_returns_the_chunk_in_the_rollouts_alignment(trained):
    import torch

    out, _, steps = trained
    module = lerobot_dp.DPModule(out)
    obs = {
        "rgb": torch.as_tensor(steps["obs"]["rgb"][:, :2]),  # [B=2, To=2, C, H, W, 3]
        "proprio": torch.as_tensor(steps["obs"]["proprio"][:, :2]),
    }
    with torch.inference_mode():
        actions = module(obs)
    assert actions.shape == (2, 1 + 4, 2) and actions.dtype == torch.float32
    # the front pad repeats the first executed action; LeRobot clips its samples to
    # [-1, 1], so actions lie within the store's action range
    torch.testing.assert_close(actions[:, 0], actions[:, 1])
    lo, hi = steps["action"].min((0, 1)), steps["action"].max((0, 1))
    assert np.all(actions.numpy() >= lo - 1e-5) and np.all(actions.numpy() <= hi + 1e-5)


def test_factory_loads_through_the_outside_policy_probe(trained, monkeypatch):
    from eval import lerobot_dp as factory
    from eval import outside

    out, _, _ = trained
    monkeypatch.setenv(factory.ENV_VAR, str(out))
    loaded = outside.load("eval.lerobot_dp:make_policy", "pusht")  # probes one batch
    assert loaded.policy.obs_horizon == 2 and loaded.policy.action_horizon == 4
    assert loaded.policy.pred_horizon == 5
    with pytest.raises(ValueError, match="trained on 2 cameras"):
        outside.load("eval.lerobot_dp:make_policy", "pusht", {"height": 64, "width": 64})
    monkeypatch.delenv(factory.ENV_VAR)
    with pytest.raises(ValueError, match=factory.ENV_VAR):
        outside.load("eval.lerobot_dp:make_policy", "pusht")
