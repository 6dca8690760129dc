"""LeRobot v3.0 datasets both ways (``mjxrobust.data.lerobot``, ``train.lerobot``).

The round trip store -> LeRobot -> store gives every array back bit for bit and the
frames within the video codec's error; lerobot's own ``LeRobotDataset`` reads the
export, and a dataset written by lerobot's own writer imports.

These tests need the ``lerobot`` extra (pyarrow, pandas, PyAV) and lerobot itself, which
CI installs in an environment of their own (``.ci/run``'s LeRobot step); elsewhere they
are skipped, unless ``MJXROBUST_REQUIRE_LEROBOT=1`` (set by that step) makes a missing
package an error, so the step cannot pass by skipping them.
"""

from __future__ import annotations

import dataclasses
import importlib
import json
import os

import numpy as np
import pytest

from mjxrobust.data import load_store, save_store
from mjxrobust.data.store import _flatten


def _need(name: str):
    if os.environ.get("MJXROBUST_REQUIRE_LEROBOT") == "1":
        return importlib.import_module(name)  # an ImportError fails the run
    return pytest.importorskip(name, reason=f"{name} is absent (the lerobot test environment)")


for _name in ("pyarrow", "pandas", "av"):
    _need(_name)

from mjxrobust.data import lerobot as lr  # noqa: E402

E, T, H, W = 3, 12, 64, 64
CAMS = ("scene", "wrist")
FPS = 10
TASK = "Push the T-shaped block onto the T-shaped target."


def _frames(rng) -> np.ndarray:
    """Smooth frames [E, T, C, H, W, 3] with a square moving over a gradient, as a
    scene camera sees them (noise would measure the codec on what it is not for)."""
    y, x = np.mgrid[0:H, 0:W]
    out = np.empty((E, T, len(CAMS), H, W, 3), np.uint8)
    for e in range(E):
        for t in range(T):
            for c in range(len(CAMS)):
                img = np.stack([x * 3, y * 3, np.full_like(x, 60 + 40 * c)], -1)
                cx, cy = (8 + 3 * t + 5 * e) % (W - 16), (10 + 2 * t + 7 * c) % (H - 16)
                img[cy : cy + 16, cx : cx + 16] = rng.integers(0, 255, 3)
                out[e, t, c] = np.clip(img, 0, 255)
    return out


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    """A synthetic Push-T-like store: every kind of array a collected store holds."""
    rng = np.random.default_rng(0)
    steps = {
        "qpos": rng.normal(size=(E, T, 5)).astype(np.float32),
        "qvel": rng.normal(size=(E, T, 5)).astype(np.float32),
        "action": rng.normal(size=(E, T, 2)).astype(np.float32),
        "obs": {"proprio": rng.normal(size=(E, T, 2)).astype(np.float32), "rgb": _frames(rng)},
        "info": {"step": np.tile(np.arange(T, dtype=np.int32), (E, 1)),
                 "pose": rng.normal(size=(E, T, 2, 3)).astype(np.float64)},
        "metrics": {"success": rng.random((E, T)) > 0.5},
        "reward": rng.normal(size=(E, T)).astype(np.float32),
    }  # fmt: skip
    episodes = {
        "index": np.arange(E, dtype=np.int64),
        "success": np.array([True, False, True]),
        "variation": {"geom_rgb": rng.random((E, 4, 3)).astype(np.float32)},
    }
    config = {"env_config": {"control_dt": 1 / FPS, "mechanics": "gym-pusht"}, "note": "x"}
    path = tmp_path_factory.mktemp("lerobot") / "store"
    return load_store(save_store(path, "pusht", steps, episodes, config=config))


@pytest.fixture(scope="module")
def exported(store, tmp_path_factory):
    out = tmp_path_factory.mktemp("lerobot") / "dataset"
    calls = []
    lr.export_store(store, out, fps=FPS, camera_names=CAMS, task=TASK, progress=calls.append)
    assert sum(calls) == E + len(CAMS)
    return out


def psnr(a: np.ndarray, b: np.ndarray) -> float:
    mse = np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2)
    return float("inf") if mse == 0 else float(10 * np.log10(255.0**2 / mse))


def test_layout_is_lerobots_v30(exported):
    info = json.loads((exported / "meta/info.json").read_text())
    assert info["codebase_version"] == "v3.0" and info["fps"] == FPS
    assert info["total_episodes"] == E and info["total_frames"] == E * T
    for name in (
        "observation.state",
        "action",
        "timestamp",
        "frame_index",
        "episode_index",
        "index",
        "task_index",
        "observation.images.scene",
        "observation.images.wrist",
    ):
        assert name in info["features"], name  # fmt: skip
    assert info["features"]["observation.images.scene"]["shape"] == [H, W, 3]
    assert info["features"]["mjxrobust.info.pose"]["shape"] == [6]
    for cam in CAMS:
        assert (exported / f"videos/observation.images.{cam}/chunk-000/file-000.mp4").is_file()
    assert (exported / "data/chunk-000/file-000.parquet").is_file()
    assert (exported / "meta/tasks.parquet").is_file()
    assert (exported / "meta/episodes/chunk-000/file-000.parquet").is_file()


def test_round_trip_gives_arrays_back_exactly_and_frames_within_the_codec(
    store, exported, tmp_path
):
    back = load_store(lr.import_dataset(exported, tmp_path / "back"))
    assert back.env_name == store.env_name and back.config == store.config
    a = _flatten(store.steps, "steps") | _flatten(store.episodes, "episodes")
    b = _flatten(back.steps, "steps") | _flatten(back.episodes, "episodes")
    assert list(a) == list(b)
    for key in a:
        assert a[key].dtype == b[key].dtype and a[key].shape == b[key].shape, key
        if key != "steps/obs/rgb":
            np.testing.assert_array_equal(a[key], b[key], err_msg=key)
    # AV1 at LeRobot's crf 30 on yuv420p: measured 37-38 dB on these frames.
    assert psnr(a["steps/obs/rgb"], b["steps/obs/rgb"]) > 32
    # the frames stay in their episode and step: each is closer to its own original
    # than to the next step's
    frames_a, frames_b = a["steps/obs/rgb"], b["steps/obs/rgb"]
    assert psnr(frames_a[:, :-1], frames_b[:, :-1]) > psnr(frames_a[:, 1:], frames_b[:, :-1]) + 5


def test_bad_inputs_are_named(store, exported, tmp_path):
    with pytest.raises(lr.LeRobotFormatError, match="meta/info.json is missing"):
        lr.import_dataset(tmp_path, tmp_path / "s")
    with pytest.raises(lr.LeRobotFormatError, match="pass --overwrite"):
        lr.export_store(store, exported, fps=FPS, camera_names=CAMS, task=TASK)
    with pytest.raises(lr.LeRobotFormatError, match="2 camera names .* for the 2 cameras|1 camera"):
        lr.export_store(store, tmp_path / "d", fps=FPS, camera_names=CAMS[:1], task=TASK)
    with pytest.raises(lr.LeRobotFormatError, match="not --env 'insertion'"):
        lr.import_dataset(exported, tmp_path / "s", env_name="insertion")
    # episodes of different lengths: a store cannot hold them
    import shutil

    import pyarrow as pa
    import pyarrow.parquet as pq

    ragged = shutil.copytree(exported, tmp_path / "ragged")
    file = ragged / "meta/episodes/chunk-000/file-000.parquet"
    table = pq.read_table(file)
    lengths = pa.array([T - 1] + [T] * (E - 1), pa.int64())
    pq.write_table(
        table.set_column(table.schema.get_field_index("length"), "length", lengths), file
    )
    with pytest.raises(lr.LeRobotFormatError, match=rf"episodes of lengths \[{T - 1}, {T}\]"):
        lr.import_dataset(ragged, tmp_path / "s")
    old = tmp_path / "old"
    (old / "meta").mkdir(parents=True)
    (old / "meta/info.json").write_text(json.dumps({"codebase_version": "v2.1"}))
    with pytest.raises(lr.LeRobotFormatError, match="codebase_version 'v2.1', expected 'v3.0'"):
        lr.import_dataset(old, tmp_path / "s")


def test_cli_fps_and_cameras_come_from_the_env(tmp_path):
    from train import lerobot as cli

    assert cli.env_fps({"control_dt": 0.1}, "s") == 10
    assert cli.env_fps({"control_dt": 0.05}, "s") == 20
    with pytest.raises(ValueError, match="not 1/n s"):
        cli.env_fps({"control_dt": 0.3}, "s")
    assert cli.camera_names("pusht", {}) == ("scene", "tool")


def test_cli_exports_and_imports(store, tmp_path):
    from train import lerobot as cli

    done = cli.run_export(cli.Export(store.path, tmp_path / "ds", task=TASK), progress=False)
    assert done["fps"] == FPS and done["cameras"] == ["scene", "tool"]
    assert done["bytes"]["videos/observation.images.tool/chunk-000/file-000.mp4"] > 0
    back = cli.run_import(cli.Import(tmp_path / "ds", tmp_path / "back"), progress=False)
    assert back == {"store": str(tmp_path / "back"), "env": "pusht", "episodes": E, "steps": T}
    with pytest.raises(ValueError, match="--env 'nope' is not a registered env"):
        cli.run_import(cli.Import(tmp_path / "ds", tmp_path / "b2", env="nope"), progress=False)


# --------------------------------------------------------------------------- #
# lerobot's own loader and writer                                             #
# --------------------------------------------------------------------------- #


@pytest.fixture(scope="module")
def lerobot_dataset():
    _need("lerobot")
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    return LeRobotDataset


def test_lerobot_loads_the_export(store, exported, lerobot_dataset):
    from lerobot.datasets.compute_stats import get_feature_stats

    ours = {cam: lr.decode_video(exported / f"videos/observation.images.{cam}/chunk-000/"
                                 "file-000.mp4", FPS) for cam in CAMS}  # fmt: skip
    ds = lerobot_dataset("local/pusht", root=exported)
    assert len(ds) == E * T and ds.num_episodes == E and ds.fps == FPS
    assert ds.meta.video_keys == [f"observation.images.{c}" for c in CAMS]
    for e, t in [(0, 0), (1, 5), (2, T - 1)]:
        item = ds[e * T + t]
        assert item["episode_index"].item() == e and item["frame_index"].item() == t
        assert item["task"] == TASK
        np.testing.assert_array_equal(item["action"].numpy(), store.steps["action"][e, t])
        np.testing.assert_array_equal(
            item["observation.state"].numpy(), store.steps["obs"]["proprio"][e, t]
        )
        np.testing.assert_array_equal(item["mjxrobust.qpos"].numpy(), store.steps["qpos"][e, t])
        for c, cam in enumerate(CAMS):
            image = item[f"observation.images.{cam}"].numpy()  # [3, H, W] in [0, 1]
            assert image.shape == (3, H, W)
            decoded = np.round(image.transpose(1, 2, 0) * 255)
            # lerobot finds the frame our importer cuts at this episode and step
            assert psnr(decoded, ours[cam][e * T + t]) > 45
            assert psnr(decoded, store.steps["obs"]["rgb"][e, t, c]) > 28
    # stats.json against lerobot's own statistics of the same actions
    ref = get_feature_stats(
        np.asarray(store.steps["action"]).reshape(-1, 2), axis=0, keepdims=False
    )
    for k in ("min", "max", "mean", "std", "count"):
        np.testing.assert_allclose(ds.meta.stats["action"][k], ref[k], rtol=1e-5, atol=1e-7)
    # the cameras' per-channel statistics in [0, 1] over every frame, against numpy's
    pixels = np.asarray(store.steps["obs"]["rgb"][:, :, 1]).reshape(-1, 3) / 255.0
    wrist = ds.meta.stats["observation.images.wrist"]
    np.testing.assert_allclose(wrist["mean"].reshape(3), pixels.mean(0), rtol=1e-6)
    np.testing.assert_allclose(wrist["std"].reshape(3), pixels.std(0), rtol=1e-6)
    np.testing.assert_allclose(wrist["max"].reshape(3), pixels.max(0), rtol=1e-6)


def test_a_dataset_written_by_lerobot_imports(lerobot_dataset, tmp_path):
    """lerobot's writer (``LeRobotDataset.create``, ``add_frame``, ``save_episode``):
    our importer reads its layout and statistics columns as lerobot writes them."""
    rng = np.random.default_rng(1)
    features = {
        "observation.state": {"dtype": "float32", "shape": (2,), "names": None},
        "action": {"dtype": "float32", "shape": (2,), "names": None},
        "observation.images.scene": {
            "dtype": "video", "shape": (H, W, 3), "names": ["height", "width", "channels"]
        },
    }  # fmt: skip
    ds = lerobot_dataset.create("local/theirs", fps=FPS, features=features,
                                root=tmp_path / "theirs", use_videos=True)  # fmt: skip
    frames = _frames(rng)[:2, :, 0]
    states = rng.normal(size=(2, T, 2)).astype(np.float32)
    actions = rng.normal(size=(2, T, 2)).astype(np.float32)
    for e in range(2):
        for t in range(T):
            ds.add_frame({"observation.state": states[e, t], "action": actions[e, t],
                          "observation.images.scene": frames[e, t], "task": TASK})  # fmt: skip
        ds.save_episode()
    ds.finalize()
    with pytest.raises(lr.LeRobotFormatError, match="name the env .* with --env"):
        lr.import_dataset(tmp_path / "theirs", tmp_path / "s")
    back = load_store(lr.import_dataset(tmp_path / "theirs", tmp_path / "s", env_name="pusht"))
    assert back.env_name == "pusht" and back.num_episodes == 2 and back.num_steps == T
    np.testing.assert_array_equal(back.steps["obs"]["proprio"], states)
    np.testing.assert_array_equal(back.steps["action"], actions)
    assert back.steps["obs"]["rgb"].shape == (2, T, 1, H, W, 3)
    assert psnr(back.steps["obs"]["rgb"][:, :, 0], frames) > 30
    # our export names the same columns lerobot's writer does (and adds its own)
    theirs = json.loads((tmp_path / "theirs/meta/info.json").read_text())
    import pyarrow.parquet as pq

    ours_dir = tmp_path / "ours"
    lr.export_store(back, ours_dir, fps=FPS, camera_names=("scene",), task=TASK)
    ours = json.loads((ours_dir / "meta/info.json").read_text())
    assert set(theirs) == set(ours)
    for name in ("observation.state", "action", "timestamp", "frame_index", "index"):
        assert theirs["features"][name]["dtype"] == ours["features"][name]["dtype"], name
        assert list(theirs["features"][name]["shape"]) == ours["features"][name]["shape"], name
    cols = {p: pq.read_schema(d / "meta/episodes/chunk-000/file-000.parquet").names
            for p, d in [("theirs", tmp_path / "theirs"), ("ours", ours_dir)]}  # fmt: skip
    assert set(cols["theirs"]) <= set(cols["ours"]), set(cols["theirs"]) - set(cols["ours"])


def test_train_imitation_trains_on_an_imported_export(exported, tmp_path):
    """An export imported back is a store ``train.imitation`` trains on (the smoke preset
    on low-dim state, so no renderer is compiled): two steps, a checkpoint."""
    from lab import imitation
    from lab.configs.imitation import PRESETS, EvalConfig, TrainConfig

    demos = lr.import_dataset(exported, tmp_path / "pusht")
    cfg = PRESETS["smoke"]()  # no cameras and the state's 6 features: from the env
    cfg = dataclasses.replace(
        cfg, run_dir=tmp_path / "run", obs_mode="state",
        data=dataclasses.replace(cfg.data, demos=demos, num_demos=E),
        train=TrainConfig(steps=2, batch_size=4, chunk=1, log_every=1, checkpoint_every=2),
        eval=EvalConfig(episodes=0),
    )  # fmt: skip
    imitation.train(cfg, progress=False)
    assert (tmp_path / "run" / "checkpoints").is_dir()
