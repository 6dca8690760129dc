"""Scripted-expert demonstrations collected in batch (``python -m train.collect``), and
the episode summaries that training and evaluation report alike.

Every batch of episodes is one jitted rollout (vmap over envs, scan over
steps) on the default device; the episodes are appended to a demonstration
store (``mjxrobust.data``) that becomes visible only once complete. Next to the
store's arrays the command writes ``summary.json``, ``report.md`` and
``views.png`` (the cameras at the first and last step of a few episodes) and
``episode0.gif`` (the first episode through both cameras, at double speed).
"""

from __future__ import annotations

import dataclasses
import pathlib
import time
from typing import Any

import jax
import numpy as np
from tqdm import tqdm

from envs import registry
from lab import rundir
from mjxrobust import metrics as metrics_lib
from mjxrobust import viz
from mjxrobust.data import StoreWriter, load_store
from mjxrobust.env import BatchEnv
from mjxrobust.fileio import atomic_write_json, atomic_write_text
from mjxrobust.rollout import default_record, episode_keys, make_rollout

# Host memory one batch of rendered frames may take.
FRAME_BYTES_PER_BATCH = 2 * 2**30


@dataclasses.dataclass(frozen=True)
class CollectConfig:
    """Demonstration collection.

    Attributes:
      env: registered task name.
      episodes: number of episodes to collect.
      out: directory of the demonstration store to write.
      seed: experiment seed; episodes use the "train" split of it.
      batch_size: episodes per jitted rollout; 0 picks 4096 on an accelerator, 50 on CPU
        (README: larger CPU batches of the contact-rich tabletop scenes can hang).
      frames: also store the rendered camera frames (uint8) of every step.
      resolution: camera image side in pixels (square images).
      steps: control steps per episode; 0 keeps the env's episode length.
      overwrite: replace an existing store at ``out``.
      views: episodes shown in ``views.png`` (0 for none).
      action_noise: std of Gaussian noise on the executed actions (action units,
        metres for Push-T) while the expert's clean actions are stored (DART):
        the demos then cover recoveries from a learned policy's small errors.
      mechanics: Push-T's mechanics ("gym-pusht" or "mjx-friction"; "" keeps the
        env's default). The store records them, and training refuses demos made under
        other mechanics than its env's.
      variation: a tabletop task's RLBench variation for every episode (open drawer's
        drawer, meat on grill's meat, reach and drag's colour); -1 draws one per
        episode. The store records each episode's variation and instruction index.
    """

    env: str = "pusht"
    episodes: int = 200
    out: pathlib.Path = pathlib.Path("data/pusht")
    seed: int = 0
    batch_size: int = 0
    frames: bool = False
    resolution: int = 96
    steps: int = 0
    overwrite: bool = False
    views: int = 4
    action_noise: float = 0.0
    mechanics: str = ""
    variation: int = -1


def env_overrides(task: str, mechanics: str, variation: int = -1) -> dict[str, Any]:
    """``{"mechanics": mechanics}`` for a task whose env config has mechanics ({} when
    ``mechanics`` is ""), ``{"variation": variation}`` for a fixed variation (>= 0); a
    clear error for a task without them."""
    fields = {f.name for f in dataclasses.fields(registry.spec(task).config_cls)}
    out: dict[str, Any] = {}
    if mechanics:
        if "mechanics" not in fields:
            raise ValueError(f"--mechanics is for Push-T; {task} has no mechanics to choose")
        out["mechanics"] = mechanics
    if variation != -1:
        if "variation" not in fields:
            raise ValueError(f"--variation is for the tabletop tasks; {task} has no variations")
        out["variation"] = variation
    return out


def _batch_size(cfg: CollectConfig, env: BatchEnv, steps: int) -> int:
    size = cfg.batch_size or (50 if jax.default_backend() == "cpu" else 4096)
    if cfg.frames:
        per_episode = steps * int(np.prod(env.observation_size["rgb"]))
        size = min(size, max(1, FRAME_BYTES_PER_BATCH // per_episode))
    return min(size, cfg.episodes)


def _flat(tree: Any) -> dict[str, np.ndarray]:
    """A variation pytree as a flat dict of arrays named by their field paths."""
    leaves = jax.tree_util.tree_flatten_with_path(tree)[0]
    out = {}
    for path, leaf in leaves:
        name = ".".join(str(getattr(p, "name", getattr(p, "key", p))) for p in path)
        out[name or "value"] = np.asarray(leaf)
    return out


def episode_summary(name: str, records: dict, final: Any) -> dict[str, np.ndarray]:
    """Per-episode flags, STL metrics and (a task with coverage) the coverage figures of
    ``metrics.coverage_metrics``, [E], from step records [E, T, ...] and final states."""
    spec = registry.spec(name)
    info = jax.tree.map(
        lambda r, f: np.concatenate([r, np.asarray(f)[:, None]], 1),
        records["info"],
        {k: v for k, v in final.info.items() if k in records["info"]},
    )
    pos, rot, tpos, trot, rot_kind = spec.stl_inputs(info)
    stl = metrics_lib.stl_metrics(
        pos, rot, tpos, trot, interval=spec.stl_interval, rot_kind=rot_kind
    )
    success = np.concatenate(
        [records["metrics"]["success"], np.asarray(final.metrics["success"])[:, None]], 1
    )
    out = {k: np.asarray(v) for k, v in stl.items()}
    out["success"] = success[:, -1] > 0
    out["success_ever"] = success.max(-1) > 0
    if "coverage" in final.metrics:  # Push-T's covered fraction of the goal
        coverage = np.concatenate(
            [records["metrics"]["coverage"], np.asarray(final.metrics["coverage"])[:, None]], 1
        )
        out.update(metrics_lib.coverage_metrics(coverage))
    return out


def collect(cfg: CollectConfig, progress: bool = True) -> dict[str, Any]:
    """Runs the collection and returns the summary written to ``summary.json``."""
    rundir.check_counts({
        "--episodes": (cfg.episodes, 1), "--batch-size": (cfg.batch_size, 0),
        "--resolution": (cfg.resolution, 1), "--steps": (cfg.steps, 0), "--views": (cfg.views, 0),
    })  # fmt: skip
    env = registry.make(
        cfg.env, render=cfg.frames, height=cfg.resolution, width=cfg.resolution,
        **env_overrides(cfg.env, cfg.mechanics, cfg.variation),
    )  # fmt: skip
    steps = cfg.steps or env.config.episode_steps
    interval = registry.spec(cfg.env).stl_interval
    if steps <= interval:
        raise ValueError(
            f"--steps must exceed {interval} (one STL sampling interval of {cfg.env}), got {steps}"
        )
    expert = registry.make_expert(cfg.env, env)

    if cfg.action_noise < 0:
        raise ValueError(f"--action-noise must be >= 0, got {cfg.action_noise}")
    rollout = jax.jit(make_rollout(env, expert, steps, default_record, cfg.action_noise))
    batch = _batch_size(cfg, env, steps)
    config = {"collect": {k: str(v) for k, v in dataclasses.asdict(cfg).items()}}
    config["env_config"] = dataclasses.asdict(env.config)
    coverage_method = env.coverage_method
    if coverage_method is not None:  # how the stored coverage figures were computed
        config["coverage"] = coverage_method
    start = time.perf_counter()
    summaries = []
    writer = StoreWriter(
        cfg.out, cfg.env, config=config, overwrite=cfg.overwrite, overwrite_flag="--overwrite"
    )
    with writer:
        bar = tqdm(total=cfg.episodes, unit="ep", desc=f"collect {cfg.env}", disable=not progress)
        for first in range(0, cfg.episodes, batch):
            count = min(batch, cfg.episodes - first)
            # A short last batch runs whole (the episodes after the last are dropped):
            # one compiled rollout serves every batch.
            init, final, records = rollout(episode_keys(cfg.seed, "train", first, batch))
            init, final = jax.tree.map(lambda x, n=count: x[:n], (init, final))
            records = jax.tree.map(lambda x, n=count: np.swapaxes(np.asarray(x), 0, 1)[:n], records)
            summary = episode_summary(cfg.env, records, final)
            episodes = {
                "variation": _flat(init.info["variation"]),
                "index": np.arange(first, first + count, dtype=np.int64),
                **summary,
            }
            for key in ("task_variation", "instruction"):  # a tabletop episode's
                if key in init.info:
                    episodes[key] = np.asarray(init.info[key])
            writer.append(records, episodes)
            summaries.append(summary)
            bar.update(count)
        bar.close()
    elapsed = time.perf_counter() - start
    merged = {k: np.concatenate([s[k] for s in summaries]) for k in summaries[0]}
    result = summarize_run(cfg, merged, elapsed, steps)
    if coverage_method is not None:
        result["coverage"] = coverage_method
    write_reports(cfg, result)
    if cfg.views:
        write_views(cfg, env.config)
    return result


def summarize_episodes(ep: dict[str, np.ndarray]) -> dict[str, Any]:
    """Batch means of per-episode results from ``episode_summary``."""
    keys = ("mu1", "mu2t", "mu2r", "mu3", "success", "time_to_success")
    out = {
        "success_rate": float(np.mean(ep["success"])),
        "success_ever_rate": float(np.mean(ep["success_ever"])),
    }
    for k in metrics_lib.COVERAGE_KEYS:
        if k in ep:
            out[k] = float(np.mean(ep[k]))
    out["stl"] = metrics_lib.summarize({k: ep[k] for k in keys})
    return out


def summarize_run(cfg: CollectConfig, ep: dict, elapsed: float, steps: int) -> dict[str, Any]:
    """Batch means of the per-episode results, plus what ran where."""
    return {
        "env": cfg.env,
        "episodes": int(cfg.episodes),
        "steps_per_episode": steps,
        **summarize_episodes(ep),
        "seconds": elapsed,
        "episodes_per_second": cfg.episodes / elapsed,
        "device": str(jax.devices()[0].device_kind),
        "backend": jax.default_backend(),
    }


def write_reports(cfg: CollectConfig, result: dict[str, Any]) -> None:
    """``summary.json`` and a short ``report.md`` next to the store's arrays."""
    out = pathlib.Path(cfg.out)
    atomic_write_json(out / "summary.json", result)
    stl = result["stl"]
    lines = [
        f"# Expert demonstrations: {result['env']}",
        "",
        f"{result['episodes']} episodes x {result['steps_per_episode']} steps, "
        f"collected in {result['seconds']:.1f} s on {result['device']} ({result['backend']}).",
        "",
        "| metric | value |",
        "| --- | --- |",
        *success_rows(result["env"], result),
        f"| mu1 (motion) | {stl['mu1']:.3f} |",
        f"| mu2t (translation accuracy) | {stl['mu2t']:.3f} |",
        f"| mu2r (rotation accuracy) | {stl['mu2r']:.3f} |",
        f"| mu3 (time within target) | {stl['mu3']:.3f} |",
        f"| mean steps to success | {stl['time_to_success']:.1f} |",
        "",
    ]
    atomic_write_text(out / "report.md", "\n".join(lines))


# Report labels of ``coverage_metrics``' means (Push-T's benchmark figures).
COVERAGE_LABELS = {
    "success_cov95": "success_cov95 (coverage > 0.95 at any step, the benchmark's rule)",
    "max_coverage": "max_coverage (mean of each episode's largest coverage)",
    "dp_score": "dp_score (mean max of min(coverage / 0.95, 1), Diffusion Policy's score)",
    "final_coverage": "final_coverage (coverage at the end)",
}


def success_rows(task: str, result: dict[str, Any]) -> list[str]:
    """Markdown rows of a summary's success rates, the task's rule named where another
    rule sits beside it, then the coverage figures when the task reports coverage."""
    rule = registry.spec(task).success_rule if task in registry.TASKS else ""
    named = f" ({rule})" if rule else ""
    rows = [
        f"| success{named} at the end of the episode | {result['success_rate']:.3f} |",
        f"| success{named} at any step | {result['success_ever_rate']:.3f} |",
    ]
    return rows + [
        f"| {label} | {result[k]:.3f} |" for k, label in COVERAGE_LABELS.items() if k in result
    ]


def write_views(cfg: CollectConfig, env_config: Any) -> pathlib.Path:
    """``views.png`` (every camera at the first and last step of the first episodes)
    and ``episode0.gif``."""
    store = load_store(cfg.out, cfg.env)
    n = min(cfg.views, store.num_episodes)
    env = registry.make(cfg.env, **(dataclasses.asdict(env_config) | {"render": True}))
    qpos = np.asarray(store.steps["qpos"][:n])[:, [0, -1]].reshape(2 * n, -1)  # start, end
    # The first episode as an animation, every other step (5 Hz), to see the pushing.
    episode = np.asarray(store.steps["qpos"][0, ::2])
    variation = env.default_variation(jax.random.key(0))
    # One rendering call (one compile) for the grid and the animation together.
    render = jax.jit(jax.vmap(lambda q: env.render_qpos(q, variation).rgb))
    rendered = np.asarray(render(np.concatenate([qpos, episode])))
    frames, movie = rendered[: 2 * n], rendered[2 * n :]
    titles = [f"ep {i} {t}" for i in range(n) for t in ("start", "end")]
    out = pathlib.Path(cfg.out)
    viz.save_episode_gif(out / "episode0.gif", movie, fps=10.0)
    return viz.save_camera_grid(out / "views.png", frames, titles, env.camera_names)
