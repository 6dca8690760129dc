"""Demonstration stores to and from LeRobot datasets (v3.0): ``python -m train.lerobot``.

Examples::

    python -m train.lerobot export data/pusht data/pusht-lerobot
    python -m train.lerobot import data/pusht-lerobot data/pusht-back

``export`` takes the frame rate from the env's control rate (``1 / control_dt`` of the
store's env config) and the camera names from the registered env; ``import`` restores
an export of ours whole and needs ``--env`` for a dataset written elsewhere. The format
and what maps to what: ``mjxrobust.data.lerobot``. Needs the ``lerobot`` extra
(``pip install -e ".[lerobot]"``: pyarrow, pandas and PyAV).
"""

from __future__ import annotations

import dataclasses
import json
import pathlib
from typing import Any

import tyro
from tqdm import tqdm

from envs import registry
from lab import cli
from mjxrobust.data import lerobot as lerobot_lib
from mjxrobust.data import load_store


@dataclasses.dataclass(frozen=True)
class Export:
    """A demonstration store as a LeRobot v3.0 dataset.

    Attributes:
      store: the demonstration store (``python -m train.collect``; ``--frames`` for videos).
      out: the dataset directory to write.
      task: the task string of every episode ("" names it after the env).
      codec: video encoder (LeRobot's default libsvtav1; libx264 also decodes everywhere).
      crf: the encoder's constant rate factor (LeRobot's default 30; lower is closer).
      gop: frames between keyframes (LeRobot's default 2, for quick random access).
      overwrite: replace an existing dataset at ``out``.
    """

    store: tyro.conf.Positional[pathlib.Path]
    out: tyro.conf.Positional[pathlib.Path]
    task: str = ""
    codec: str = "libsvtav1"
    crf: int = 30
    gop: int = 2
    overwrite: bool = False


@dataclasses.dataclass(frozen=True)
class Import:
    """A LeRobot v3.0 dataset as a demonstration store.

    Attributes:
      dataset: the dataset's root directory (``meta/info.json`` under it).
      store: the store directory to write.
      env: the registered env of the demos; required for a dataset not exported by us.
      overwrite: replace an existing store at ``store``.
    """

    dataset: tyro.conf.Positional[pathlib.Path]
    store: tyro.conf.Positional[pathlib.Path]
    env: str = ""
    overwrite: bool = False


def env_fps(env_config: dict[str, Any], where: str) -> int:
    """LeRobot's integer fps from the env config's ``control_dt`` (seconds per step)."""
    dt = env_config.get("control_dt")
    if not isinstance(dt, int | float) or dt <= 0:
        raise ValueError(f"{where}: the env config has no positive control_dt (got {dt!r})")
    fps = round(1.0 / dt)
    if abs(fps * dt - 1.0) > 1e-6:
        raise ValueError(
            f"{where}: control_dt {dt} s is not 1/n s; LeRobot datasets have an integer fps"
        )
    return fps


def camera_names(env_name: str, env_config: dict[str, Any]) -> tuple[str, ...]:
    """The cameras of ``obs/rgb``, in order, of the registered env built with the store's
    config (without its renderer)."""
    if env_name not in registry.TASKS:
        raise ValueError(
            f"env {env_name!r} of the store is not registered; cannot name its cameras"
        )
    return tuple(registry.make(env_name, **(env_config | {"render": False})).camera_names)


def run_export(cfg: Export, progress: bool = True) -> dict[str, Any]:
    """Exports the store; returns what was written (files and their sizes)."""
    lerobot_lib.modules()  # the extra's packages, before any work
    store = load_store(cfg.store)
    env_config = store.config.get("env_config", {})
    fps = env_fps(env_config, str(cfg.store))
    has_frames = "rgb" in store.steps.get("obs", {})
    cams = camera_names(store.env_name, env_config) if has_frames else ()
    if cfg.crf < 0 or cfg.gop < 1:
        raise ValueError(f"--crf must be >= 0 and --gop >= 1, got {cfg.crf} and {cfg.gop}")
    work = store.num_episodes + len(cams)  # the episodes' rows, then each camera's video
    with tqdm(total=work, desc="export", disable=not progress) as bar:
        out = lerobot_lib.export_store(
            store, cfg.out, fps=fps, camera_names=cams, task=cfg.task or store.env_name,
            codec=cfg.codec, crf=cfg.crf, gop=cfg.gop, overwrite=cfg.overwrite,
            progress=bar.update,
        )  # fmt: skip
    files = {
        str(p.relative_to(out)): p.stat().st_size for p in sorted(out.rglob("*")) if p.is_file()
    }
    return {"dataset": str(out), "episodes": store.num_episodes, "fps": fps,
            "cameras": list(cams), "bytes": files}  # fmt: skip


def run_import(cfg: Import, progress: bool = True) -> dict[str, Any]:
    """Imports the dataset; returns the store's path, env and size."""
    lerobot_lib.modules()
    if cfg.env and cfg.env not in registry.TASKS:
        raise ValueError(f"--env {cfg.env!r} is not a registered env: {sorted(registry.TASKS)}")
    with tqdm(unit="ep", desc="import", disable=not progress) as bar:
        out = lerobot_lib.import_dataset(
            cfg.dataset, cfg.store, env_name=cfg.env or None, overwrite=cfg.overwrite,
            progress=bar.update,
        )  # fmt: skip
    store = load_store(out)
    return {"store": str(out), "env": store.env_name, "episodes": store.num_episodes,
            "steps": store.num_steps}  # fmt: skip


def main() -> None:
    cfg = tyro.extras.subcommand_cli_from_dict(
        {"export": Export, "import": Import}, description=__doc__.split("\n\n")[0]
    )
    with cli.error_tail():  # StoreError and LeRobotFormatError are ValueErrors
        result = run_export(cfg) if isinstance(cfg, Export) else run_import(cfg)
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
