"""Demonstration stores to and from LeRobot's dataset format v3.0 (``LeRobotDataset``).

The layout is LeRobot's own (``lerobot/datasets/utils.py`` and ``lerobot_dataset.py``
of huggingface/lerobot, codebase version "v3.0", checked against lerobot 0.4.4)::

    meta/info.json                                 codebase_version, fps, features, paths
    meta/stats.json                                min/max/mean/std/count/q01..q99 per feature
    meta/tasks.parquet                             task strings (index) -> task_index
    meta/episodes/chunk-000/file-000.parquet       one row per episode: length, tasks,
                                                   dataset_from/to_index, data/ and videos/
                                                   chunk/file indices, from/to_timestamp,
                                                   stats/<feature>/<stat>
    data/chunk-000/file-000.parquet                one row per frame
    videos/<video_key>/chunk-000/file-000.mp4      the frames of every episode in a row

Per frame: ``observation.state`` (the store's ``obs/proprio``), ``observation.images.<cam>``
(one video per camera of ``obs/rgb``), ``action``, and LeRobot's ``timestamp``,
``frame_index``, ``episode_index``, ``index``, ``task_index``. Every other per-step array
of the store (``qpos``, ``qvel``, info, metrics, reward) is a feature named
``mjxrobust.<key>`` (its "/" as "."), and every per-episode array a column
``mjxrobust/<key>`` of the episodes table, so that an exported store imports back whole:
``meta/mjxrobust.json`` records the env, the collection config and each array's dtype
and shape. Everything but the frames comes back bit for bit; the frames pass through the
video codec (LeRobot's defaults: AV1 by SVT-AV1, yuv420p, a keyframe every 2 frames,
crf 30). An import of a dataset written elsewhere (no ``meta/mjxrobust.json``) maps
``observation.state``, ``action`` and the camera videos back and keeps its other
numeric features under ``lerobot/<name>``.

Written with pyarrow and PyAV (the ``lerobot`` extra), without lerobot itself; the tests
load the export with lerobot's ``LeRobotDataset``.
"""

from __future__ import annotations

import json
import math
import os
import pathlib
import shutil
from collections.abc import Callable, Iterable, Sequence
from fractions import Fraction
from typing import Any

import numpy as np

from mjxrobust.data import store as store_lib

CODEBASE_VERSION = "v3.0"
SIDECAR = "meta/mjxrobust.json"
_FORMAT = "mjxrobust.lerobot_export"
CHUNKS_SIZE = 1000  # files per chunk directory (LeRobot's DEFAULT_CHUNK_SIZE)
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
VIDEO_PATH = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
EPISODES_PATH = "meta/episodes/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
QUANTILES = (0.01, 0.10, 0.50, 0.90, 0.99)  # LeRobot's DEFAULT_QUANTILES
STATE_KEY, ACTION_KEY, IMAGE_KEY = "obs/proprio", "action", "obs/rgb"
DEFAULT_FEATURES = ("timestamp", "frame_index", "episode_index", "index", "task_index")

Progress = Callable[[int], None]


class LeRobotFormatError(ValueError):
    """A store cannot be exported, or a directory is not a LeRobot v3.0 dataset we read."""


def modules():
    """pyarrow, pyarrow.parquet, pandas and av, or an error saying how to install them."""
    try:
        import av
        import pandas
        import pyarrow
        import pyarrow.parquet as pq
    except ImportError as err:
        raise LeRobotFormatError(
            f'LeRobot datasets need pyarrow, pandas and PyAV ({err}): pip install -e ".[lerobot]"'
        ) from None
    return pyarrow, pq, pandas, av


def feature_name(key: str) -> str:
    """The LeRobot feature of a per-step store key."""
    if key == STATE_KEY:
        return "observation.state"
    if key == ACTION_KEY:
        return "action"
    return "mjxrobust." + key.replace("/", ".")


def _flat_steps(store: store_lib.DemoStore) -> dict[str, np.ndarray]:
    return {k.split("/", 1)[1]: v for k, v in store_lib._flatten(store.steps, "steps").items()}


def _flat_episodes(store: store_lib.DemoStore) -> dict[str, np.ndarray]:
    return {
        k.split("/", 1)[1]: v for k, v in store_lib._flatten(store.episodes, "episodes").items()
    }


def _stats(x: np.ndarray, axis: tuple[int, ...]) -> dict[str, list]:
    """LeRobot's statistics of ``x`` over ``axis`` (``compute_stats.get_feature_stats``)."""
    x = x.astype(np.float64)
    out = {
        "min": x.min(axis), "max": x.max(axis), "mean": x.mean(axis), "std": x.std(axis),
        "count": np.array([math.prod(x.shape[a] for a in axis)]),
    }  # fmt: skip
    for q in QUANTILES:
        out[f"q{round(q * 100):02d}"] = np.quantile(x, q, axis=axis)
    return {k: np.asarray(v).tolist() for k, v in out.items()}


def _image_stats(frames: np.ndarray) -> dict[str, list]:
    """Per-channel statistics of uint8 frames [N, H, W, 3], in [0, 1], shaped (3, 1, 1)."""
    stats = _stats(frames.reshape(-1, 3) / 255.0, (0,))
    return {
        k: (v if k == "count" else np.asarray(v).reshape(3, 1, 1).tolist())
        for k, v in stats.items()
    }


def _aggregate_stats(parts: list[dict[str, list]]) -> dict[str, list]:
    """Statistics of the union of ``parts`` from theirs, as LeRobot aggregates episodes'
    (``compute_stats.aggregate_feature_stats``): exact min, max, mean, std and count,
    count-weighted quantiles."""
    get = {k: np.stack([np.asarray(p[k], np.float64) for p in parts]) for k in parts[0]}
    counts = get["count"].reshape(-1, *([1] * (get["mean"].ndim - 1)))
    total = counts.sum(0)
    mean = (get["mean"] * counts).sum(0) / total
    var = ((get["std"] ** 2 + (get["mean"] - mean) ** 2) * counts).sum(0) / total
    out = {"min": get["min"].min(0), "max": get["max"].max(0), "mean": mean,
           "std": np.sqrt(var), "count": get["count"].sum(0).astype(np.int64)}  # fmt: skip
    for k in parts[0]:
        if k.startswith("q"):
            out[k] = (get[k] * counts).sum(0) / total
    return {k: np.asarray(v).tolist() for k, v in out.items()}


def _encode_video(
    av: Any,
    path: pathlib.Path,
    episodes: Iterable[np.ndarray],
    shape: tuple[int, int],
    fps: int,
    codec: str,
    crf: int,
    gop: int,
) -> None:
    """Episodes of frames [T, H, W, 3] uint8 one after another as one video, frame i at
    time i / fps (LeRobot's ``encode_video_frames`` options: yuv420p, ``g``, ``crf``).
    One episode is in memory at a time."""
    path.parent.mkdir(parents=True, exist_ok=True)
    os.environ.setdefault("SVT_LOG", "1")  # SVT-AV1: errors only, not its banner per video
    with av.open(str(path), "w") as container:
        stream = container.add_stream(codec, rate=fps, options={"g": str(gop), "crf": str(crf)})
        stream.pix_fmt = "yuv420p"
        stream.height, stream.width = shape
        stream.time_base = Fraction(1, fps)
        i = 0
        for frames in episodes:
            for image in frames:
                frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(image), format="rgb24")
                frame.pts = i
                i += 1
                container.mux(stream.encode(frame))
        container.mux(stream.encode())


def decode_video(path: pathlib.Path, fps: int) -> np.ndarray:
    """Every frame of a video, [N, H, W, 3] uint8, in the order of their timestamps."""
    av = modules()[3]
    frames = {}
    with av.open(str(path)) as container:
        for frame in container.decode(video=0):
            frames[round(float(frame.time) * fps)] = frame.to_ndarray(format="rgb24")
    if sorted(frames) != list(range(len(frames))):
        raise LeRobotFormatError(f"{path}: frame timestamps are not 0, 1/fps, 2/fps, ...")
    return np.stack([frames[i] for i in range(len(frames))])


def _column(pa: Any, values: np.ndarray) -> Any:
    """An arrow column of [N] scalars or [N, D] fixed-size lists (datasets' ``Value`` and
    ``Sequence(length=D)``)."""
    if values.ndim == 1:
        return pa.array(values)
    flat = pa.array(np.ascontiguousarray(values).reshape(-1))
    return pa.FixedSizeListArray.from_arrays(flat, values.shape[1])


def _lerobot_dtype(dtype: np.dtype) -> str:
    return "bool" if dtype == np.bool_ else np.dtype(dtype).name


def export_store(
    store: store_lib.DemoStore,
    out: str | pathlib.Path,
    *,
    fps: int,
    camera_names: Sequence[str],
    task: str,
    robot_type: str | None = None,
    codec: str = "libsvtav1",
    crf: int = 30,
    gop: int = 2,
    overwrite: bool = False,
    progress: Progress | None = None,
) -> pathlib.Path:
    """Writes ``store`` as a LeRobot v3.0 dataset at ``out`` (layout: module docstring).

    Args:
      store: the demonstration store.
      out: dataset directory to create (written at ``<out>.tmp``, then renamed).
      fps: frames per second (the env's control rate, ``1 / control_dt``).
      camera_names: names of the cameras of ``obs/rgb`` [E, T, C, H, W, 3], in order.
      task: the task string every frame's ``task_index`` 0 names.
      robot_type: LeRobot's ``robot_type`` in ``info.json``.
      codec, crf, gop: the video encoder, its constant rate factor and keyframe interval.
      overwrite: replace an existing dataset at ``out``.
      progress: called with 1 after each episode's rows and after each camera's video
        (``num_episodes + len(camera_names)`` calls in all).
    """
    pa, pq, pd, av = modules()
    out = pathlib.Path(out)
    if fps < 1:
        raise LeRobotFormatError(f"fps must be >= 1, got {fps}")
    if out.exists() and any(out.iterdir()):
        if not overwrite:
            raise LeRobotFormatError(f"{out} exists; pass --overwrite to replace it")
        if not (out / "meta" / "info.json").is_file():
            raise LeRobotFormatError(
                f"{out} is a non-empty directory that is not a LeRobot dataset (no "
                "meta/info.json); refusing to replace it: choose another path"
            )
    steps, episodes = _flat_steps(store), _flat_episodes(store)
    num_eps, num_steps = store.num_episodes, store.num_steps
    if ACTION_KEY not in steps:
        raise LeRobotFormatError(f"{store.path} has no steps/action; LeRobot needs actions")
    rgb = steps.pop(IMAGE_KEY, None)
    if rgb is not None:
        if rgb.dtype != np.uint8 or rgb.ndim != 6 or rgb.shape[-1] != 3:
            raise LeRobotFormatError(
                f"steps/{IMAGE_KEY} has dtype {rgb.dtype} shape {list(rgb.shape)}; expected "
                "uint8 [E, T, C, H, W, 3]"
            )
        if len(camera_names) != rgb.shape[2]:
            raise LeRobotFormatError(
                f"{len(camera_names)} camera names {list(camera_names)} for the "
                f"{rgb.shape[2]} cameras of steps/{IMAGE_KEY}"
            )
    tmp = out.with_name(out.name + ".tmp")
    shutil.rmtree(tmp, ignore_errors=True)

    try:
        features: dict[str, dict] = {}
        video_keys = [f"observation.images.{c}" for c in camera_names] if rgb is not None else []
        for key in video_keys:
            h, w = rgb.shape[3:5]
            features[key] = {
                "dtype": "video", "shape": [h, w, 3], "names": ["height", "width", "channels"],
                "info": {
                    "video.height": h, "video.width": w, "video.codec": codec_name(codec),
                    "video.pix_fmt": "yuv420p", "video.is_depth_map": False, "video.fps": fps,
                    "video.channels": 3, "has_audio": False,
                },
            }  # fmt: skip
        columns: dict[str, np.ndarray] = {}  # [E, T, D] or [E, T]
        arrays = {}
        for key, arr in steps.items():
            name = feature_name(key)
            trailing = arr.shape[2:]
            flat = arr.reshape(num_eps, num_steps, -1) if trailing else arr
            columns[name] = flat
            features[name] = {
                "dtype": _lerobot_dtype(arr.dtype),
                "shape": [math.prod(trailing)] if trailing else [1],
                "names": None,
            }
            arrays["steps/" + key] = {
                "feature": name,
                "dtype": arr.dtype.str,
                "shape": list(trailing),
            }
        for name, dtype in zip(
            DEFAULT_FEATURES, ("float32", "int64", "int64", "int64", "int64"), strict=True
        ):
            features[name] = {"dtype": dtype, "shape": [1], "names": None}
        for key, arr in episodes.items():
            arrays["episodes/" + key] = {
                "feature": "mjxrobust/" + key,
                "dtype": arr.dtype.str,
                "shape": list(arr.shape[1:]),
            }
        if rgb is not None:
            arrays["steps/" + IMAGE_KEY] = {
                "feature": video_keys,
                "dtype": rgb.dtype.str,
                "shape": list(rgb.shape[2:]),
            }

        frame = np.arange(num_steps)
        episode_rows: list[dict[str, Any]] = []
        data_table = []
        image_stats = {key: [] for key in video_keys}
        for e in range(num_eps):
            start = e * num_steps
            row: dict[str, Any] = {
                "episode_index": e, "tasks": [task], "length": num_steps,
                "data/chunk_index": 0, "data/file_index": 0,
                "dataset_from_index": start, "dataset_to_index": start + num_steps,
            }  # fmt: skip
            for i, key in enumerate(video_keys):
                row[f"videos/{key}/chunk_index"] = 0
                row[f"videos/{key}/file_index"] = 0
                row[f"videos/{key}/from_timestamp"] = start / fps
                row[f"videos/{key}/to_timestamp"] = (start + num_steps) / fps
                image_stats[key].append(_image_stats(np.asarray(rgb[e, :, i])))
            row["meta/episodes/chunk_index"] = 0
            row["meta/episodes/file_index"] = 0
            cols = {name: np.asarray(arr[e]) for name, arr in columns.items()}
            cols["timestamp"] = (frame / fps).astype(np.float32)
            cols["frame_index"] = frame.astype(np.int64)
            cols["episode_index"] = np.full(num_steps, e, np.int64)
            cols["index"] = (start + frame).astype(np.int64)
            cols["task_index"] = np.zeros(num_steps, np.int64)
            for name, values in cols.items():
                stats = _stats(values.reshape(num_steps, -1), (0,))
                for stat, value in stats.items():
                    row[f"stats/{name}/{stat}"] = value
            for key in video_keys:
                for stat, value in image_stats[key][-1].items():
                    row[f"stats/{key}/{stat}"] = value
            for key, arr in episodes.items():
                value = np.asarray(arr[e])
                row["mjxrobust/" + key] = value.reshape(-1).tolist() if value.ndim else value.item()
            episode_rows.append(row)
            data_table.append(cols)
            if progress:
                progress(1)

        # Per-frame table, one file (LeRobot splits at 100 MB: the low-dim tables stay far below).
        order = [k for k in features if features[k]["dtype"] != "video"]
        table = pa.table({
            name: _column(pa, np.concatenate([c[name] for c in data_table])) for name in order
        })  # fmt: skip
        (tmp / "data/chunk-000").mkdir(parents=True)
        pq.write_table(table, tmp / DATA_PATH.format(chunk_index=0, file_index=0))
        for i, key in enumerate(video_keys):
            _encode_video(
                av, tmp / VIDEO_PATH.format(video_key=key, chunk_index=0, file_index=0),
                (rgb[e, :, i] for e in range(num_eps)), rgb.shape[3:5], fps, codec, crf, gop,
            )  # fmt: skip
            if progress:
                progress(1)
        episodes_file = tmp / EPISODES_PATH.format(chunk_index=0, file_index=0)
        episodes_file.parent.mkdir(parents=True)
        pq.write_table(pa.Table.from_pylist(episode_rows), episodes_file)
        pd.DataFrame({"task_index": [0]}, index=[task]).to_parquet(tmp / "meta/tasks.parquet")

        stats = {}
        for name in order:
            values = table.column(name).combine_chunks()
            flat = values.flatten() if pa.types.is_fixed_size_list(values.type) else values
            stats[name] = _stats(flat.to_numpy(zero_copy_only=False).reshape(len(table), -1), (0,))
        for key in video_keys:
            stats[key] = _aggregate_stats(image_stats[key])
        info = {
            "codebase_version": CODEBASE_VERSION,
            "robot_type": robot_type,
            "total_episodes": num_eps,
            "total_frames": num_eps * num_steps,
            "total_tasks": 1,
            "chunks_size": CHUNKS_SIZE,
            "data_files_size_in_mb": 100,
            "video_files_size_in_mb": 200,
            "fps": fps,
            "splits": {"train": f"0:{num_eps}"},
            "data_path": DATA_PATH,
            "video_path": VIDEO_PATH if video_keys else None,
            "features": features,
        }
        sidecar = {
            "format": _FORMAT,
            "env_name": store.env_name,
            "config": store.config,
            "num_steps": num_steps,
            "cameras": list(camera_names) if rgb is not None else [],
            "arrays": arrays,
        }
        for rel, value in [
            ("meta/info.json", info),
            ("meta/stats.json", stats),
            (SIDECAR, sidecar),
        ]:
            (tmp / rel).write_text(json.dumps(value, indent=4) + "\n")
        if out.exists():
            shutil.rmtree(out)
        tmp.rename(out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out


def codec_name(codec: str) -> str:
    """The codec's canonical name, as LeRobot's ``get_video_info`` records it."""
    return {"libsvtav1": "av1", "libaom-av1": "av1", "libx264": "h264", "libx265": "hevc"}.get(
        codec, codec
    )


def _read_info(path: pathlib.Path) -> dict[str, Any]:
    file = path / "meta" / "info.json"
    if not file.is_file():
        raise LeRobotFormatError(
            f"{path} is not a LeRobot dataset: {file} is missing (export one with "
            "`python -m train.lerobot export STORE OUT`)"
        )
    try:
        info = json.loads(file.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise LeRobotFormatError(f"{file} is not valid JSON ({err})") from None
    version = info.get("codebase_version")
    if version != CODEBASE_VERSION:
        raise LeRobotFormatError(
            f"{file}: codebase_version {version!r}, expected {CODEBASE_VERSION!r}; convert it "
            "with lerobot's lerobot/datasets/v30/convert_dataset_v21_to_v30.py"
        )
    for field in ("fps", "features", "data_path", "total_episodes"):
        if field not in info:
            raise LeRobotFormatError(f"{file} lacks {field!r}")
    return info


def import_dataset(
    path: str | pathlib.Path,
    out: str | pathlib.Path,
    *,
    env_name: str | None = None,
    overwrite: bool = False,
    progress: Progress | None = None,
) -> pathlib.Path:
    """Writes the LeRobot v3.0 dataset at ``path`` as a demonstration store at ``out``.

    An export of ours comes back whole (its ``meta/mjxrobust.json`` names every array);
    another dataset maps ``observation.state`` to ``obs/proprio``, ``action`` to
    ``action``, its videos (in ``info.json``'s order) to ``obs/rgb`` [E, T, C, H, W, 3]
    and its other numeric features to ``lerobot/<name>`` (features of dtype "image",
    PNG frames inside the tables, and strings are not read: the store's config lists
    them). A store holds episodes of one length, so episodes of different lengths are
    refused.

    Args:
      path: the dataset's root (``meta/info.json`` under it).
      out: store directory to create.
      env_name: the store's env; required for a dataset without ``meta/mjxrobust.json``,
        and must match it for one with it.
      overwrite: replace an existing store at ``out``.
      progress: called with the number of episodes done.
    """
    pa, pq, _, _ = modules()
    path = pathlib.Path(path)
    info = _read_info(path)
    sidecar_file = path / SIDECAR
    sidecar = json.loads(sidecar_file.read_text()) if sidecar_file.is_file() else None
    if sidecar is not None and sidecar.get("format") != _FORMAT:
        raise LeRobotFormatError(f"{sidecar_file} is not an mjxrobust export record")
    if sidecar is None and not env_name:
        raise LeRobotFormatError(
            f"{path} was not exported by mjxrobust (no {SIDECAR}): name the env its demos "
            "belong to with --env"
        )
    if sidecar is not None and env_name and env_name != sidecar["env_name"]:
        raise LeRobotFormatError(
            f"{path} holds demos of env {sidecar['env_name']!r}, not --env {env_name!r}"
        )
    env_name = env_name or sidecar["env_name"]
    fps = int(info["fps"])
    features = info["features"]
    episode_files = sorted((path / "meta" / "episodes").glob("*/*.parquet"))
    if not episode_files:
        raise LeRobotFormatError(f"{path}/meta/episodes holds no parquet file: no episodes")
    eps = pa.concat_tables([pq.read_table(f) for f in episode_files]).to_pylist()
    eps.sort(key=lambda r: r["episode_index"])
    if not eps:
        raise LeRobotFormatError(f"{path} has no episodes")
    lengths = sorted({r["length"] for r in eps})
    if len(lengths) > 1:
        raise LeRobotFormatError(
            f"{path} has episodes of lengths {lengths[:5]}...: a store holds episodes of one "
            "length (pad or trim them to one length first)"
        )
    num_eps, num_steps = len(eps), lengths[0]
    data_files = sorted((path / "data").glob("*/*.parquet"))
    if not data_files:
        raise LeRobotFormatError(f"{path}/data holds no parquet file")
    table = pa.concat_tables([pq.read_table(f) for f in data_files])
    table = table.sort_by([("episode_index", "ascending"), ("frame_index", "ascending")])
    if len(table) != num_eps * num_steps:
        raise LeRobotFormatError(
            f"{path}: the data tables hold {len(table)} frames, the episodes table "
            f"{num_eps} x {num_steps}"
        )

    def column(name: str) -> np.ndarray:
        values = table.column(name).combine_chunks()
        if pa.types.is_fixed_size_list(values.type) or pa.types.is_list(values.type):
            values = values.flatten()
        return values.to_numpy(zero_copy_only=False).reshape(num_eps, num_steps, -1)

    video_keys = [k for k, f in features.items() if f["dtype"] == "video"]

    def frames_of(key: str) -> np.ndarray:
        """[E, T, H, W, 3] of one camera, each episode cut from its video by timestamps."""
        out_frames, cache = [], {}
        for row in eps:
            file = path / info["video_path"].format(
                video_key=key, chunk_index=row[f"videos/{key}/chunk_index"],
                file_index=row[f"videos/{key}/file_index"],
            )  # fmt: skip
            if file not in cache:
                cache = {file: decode_video(file, fps)}
            first = round(row[f"videos/{key}/from_timestamp"] * fps)
            frames = cache[file][first : first + num_steps]
            if len(frames) != num_steps:
                raise LeRobotFormatError(
                    f"{file} has {len(frames)} frames of episode {row['episode_index']} from "
                    f"t = {first / fps} s, the episode {num_steps}"
                )
            out_frames.append(frames)
        return np.stack(out_frames)

    steps: dict[str, np.ndarray] = {}
    episodes: dict[str, np.ndarray] = {}
    if sidecar is not None:
        for key, entry in sidecar["arrays"].items():
            group, rest = key.split("/", 1)
            dtype, shape = np.dtype(entry["dtype"]), tuple(entry["shape"])
            if group == "steps" and isinstance(entry["feature"], list):
                cams = [frames_of(k) for k in entry["feature"]]
                steps[rest] = np.stack(cams, axis=2).astype(dtype)
            elif group == "steps":
                steps[rest] = (
                    column(entry["feature"]).astype(dtype).reshape(num_eps, num_steps, *shape)
                )
            else:
                values = np.asarray([r[entry["feature"]] for r in eps], dtype=dtype)
                episodes[rest] = values.reshape(num_eps, *shape)
        config = dict(sidecar["config"])
    else:
        skipped = [n for n, f in features.items() if f["dtype"] in ("image", "string")]
        for name, ft in features.items():
            if ft["dtype"] in ("video", "image", "string") or name in DEFAULT_FEATURES:
                continue
            key = {"observation.state": STATE_KEY, "action": ACTION_KEY}.get(
                name, "lerobot/" + name.replace("/", "_")
            )
            steps[key] = column(name).astype(ft["dtype"]).reshape(num_eps, num_steps, *ft["shape"])
        if video_keys:
            steps[IMAGE_KEY] = np.stack([frames_of(k) for k in video_keys], axis=2)
        episodes["index"] = np.asarray([r["episode_index"] for r in eps], np.int64)
        # Images kept in the tables (dtype "image", PNG bytes) and strings are not read.
        config = {"lerobot": {"source": str(path), "fps": fps, "cameras": video_keys,
                              "skipped_features": skipped}}  # fmt: skip
    if progress:
        progress(num_eps)
    nested = {
        "steps": store_lib._unflatten(steps), "episodes": store_lib._unflatten(episodes)
    }  # fmt: skip
    return store_lib.save_store(
        out, env_name, nested["steps"], nested["episodes"], config=config, overwrite=overwrite
    )
