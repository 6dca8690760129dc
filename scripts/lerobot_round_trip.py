"""The round trip of a demo store through LeRobot v3.0, measured (docs/lerobot.md).

    python scripts/lerobot_round_trip.py STORE WORKDIR > round_trip.json

Exports STORE with ``train.lerobot`` (AV1 at crf 30, then H.264 at crf 23), imports each
back, and reports whether every array but the frames came back identical, the frames'
PSNR (all, per camera, per frame), file sizes, times, and whether lerobot's
``LeRobotDataset`` (when installed) loads the export with the store's actions and states.
"""

import json
import pathlib
import subprocess
import sys
import time

import numpy as np

from mjxrobust.data import load_store
from mjxrobust.data.store import _flatten

src = pathlib.Path(sys.argv[1])
work = pathlib.Path(sys.argv[2])
work.mkdir(exist_ok=True)
store = load_store(src)


def psnr(a, b):
    mse = np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2)
    return float("inf") if mse == 0 else 10 * np.log10(255**2 / mse)


def size(p):
    return sum(f.stat().st_size for f in pathlib.Path(p).rglob("*") if f.is_file())


res = {
    "store_bytes": size(src),
    "rgb_bytes": int(store.steps["obs"]["rgb"].nbytes),
    "episodes": store.num_episodes,
    "steps": store.num_steps,
}
for codec, crf in [("libsvtav1", 30), ("libx264", 23)]:
    out = work / f"ds-{codec}"
    cmd = [
        sys.executable,
        "-m",
        "train.lerobot",
        "export",
        str(src),
        str(out),
        "--overwrite",
        "--codec",
        codec,
        "--crf",
        str(crf),
        "--task",
        "Push the T-shaped block onto the T-shaped target.",
    ]
    t = time.perf_counter()
    subprocess.run(cmd, check=True, capture_output=True)
    te = time.perf_counter() - t
    back = work / f"back-{codec}"
    cmd = [sys.executable, "-m", "train.lerobot", "import", str(out), str(back), "--overwrite"]
    t = time.perf_counter()
    subprocess.run(cmd, check=True, capture_output=True)
    ti = time.perf_counter() - t
    b = load_store(back)
    A = _flatten(store.steps, "steps") | _flatten(store.episodes, "episodes")
    B = _flatten(b.steps, "steps") | _flatten(b.episodes, "episodes")
    exact = (
        all(
            A[k].dtype == B[k].dtype and A[k].shape == B[k].shape and np.array_equal(A[k], B[k])
            for k in A
            if k != "steps/obs/rgb"
        )
        and list(A) == list(B)
        and b.config == store.config
    )
    ra, rb = A["steps/obs/rgb"], B["steps/obs/rgb"]
    per_frame = [
        psnr(ra[e, t, c], rb[e, t, c])
        for e in range(ra.shape[0])
        for t in range(ra.shape[1])
        for c in range(ra.shape[2])
    ]
    vids = {p.parent.parent.name: p.stat().st_size for p in out.rglob("*.mp4")}
    r = {
        "export_s": te,
        "import_s": ti,
        "exact_non_frame_arrays": exact,
        "n_arrays": len(A) - 1,
        "psnr_all": psnr(ra, rb),
        "psnr_per_cam": [psnr(ra[:, :, c], rb[:, :, c]) for c in range(ra.shape[2])],
        "psnr_frame_min": min(per_frame),
        "psnr_frame_median": float(np.median(per_frame)),
        "max_abs_err": int(np.abs(ra.astype(int) - rb.astype(int)).max()),
        "dataset_bytes": size(out),
        "video_bytes": vids,
        "data_parquet_bytes": (out / "data/chunk-000/file-000.parquet").stat().st_size,
    }
    try:
        from lerobot.datasets.lerobot_dataset import LeRobotDataset

        ds = LeRobotDataset("local/pusht", root=out)
        ok = len(ds) == store.num_episodes * store.num_steps
        for i in [0, 299, 301, 1199]:
            e, t = divmod(i, store.num_steps)
            it = ds[i]
            ok &= np.array_equal(it["action"].numpy(), store.steps["action"][e, t])
            ok &= np.array_equal(
                it["observation.state"].numpy(), store.steps["obs"]["proprio"][e, t]
            )
            img = np.round(it["observation.images.scene"].numpy().transpose(1, 2, 0) * 255)
            ok &= psnr(img, rb[e, t, 0]) > 45
        r["lerobot_loader"] = {
            "ok": bool(ok),
            "len": len(ds),
            "fps": ds.fps,
            "video_backend": ds.video_backend,
        }
    except ImportError as err:
        r["lerobot_loader"] = str(err)
    res[codec] = r
print(json.dumps(res, indent=1, default=float))
