"""Robustness-evaluation throughput: ``python -m eval.bench eval ...``.

Times ``eval.robustness``'s jitted evaluation of a preset's policy over a suite,
once per ``--condition-batch`` setting (1: the conditions one call each; 0: side by
side in as few calls as the per-call cap allows), on the first ``n`` devices for each ``--devices`` count (the episodes sharded over them,
as ``eval.robustness`` does on every visible device).
The policy is the preset's network at its random initialisation with unit action
limits: its actions are meaningless, but its compute per call and the env's are
those of a trained run of the preset, and no demos or training are needed. The
per-condition results of every setting are compared: batching conditions must not
change them.

Example::

    python -m eval.bench eval --preset colosseum-beso --task slide_block_to_target \\
        --suite colosseum-mask --episodes 20 --seeds 2 --image-size 64
"""

from __future__ import annotations

import dataclasses
import pathlib
import platform
import time
from typing import Any

import jax
import jax.numpy as jnp
from tqdm import tqdm

from eval import robustness
from lab import results as results_lib
from lab import runs, suites
from mjxrobust import memory, sharding
from mjxrobust.agents.imitation import learner
from mjxrobust.data import normalize as norm_lib


@dataclasses.dataclass(frozen=True)
class EvalBench:
    """Robustness-evaluation throughput of a preset per condition batching.

    Attributes:
      preset: ``train.imitation`` preset whose policy and env are timed.
      task: of a multi-task preset, the task evaluated (default its first).
      suite: ``eval.robustness`` suite.
      episodes: episodes per seed and condition.
      seeds: evaluation seeds.
      steps: env steps per episode; 0 keeps the env's episode length.
      image_size: camera resolution (0 keeps the preset's).
      condition_batch: ``--condition-batch`` settings to time, in order.
      devices: device counts to time each setting on (0: every visible device), the
        episodes sharded over the first ``n`` devices; the same episodes each time.
      out: JSON file to write (rewritten after every setting).
    """

    preset: str = "colosseum-beso"
    task: str = ""
    suite: str = "colosseum-mask"
    episodes: int = 20
    seeds: int = 2
    steps: int = 0
    image_size: int = 0
    condition_batch: tuple[int, ...] = (1, 0)
    devices: tuple[int, ...] = (0,)
    out: pathlib.Path = pathlib.Path("bench_results/eval.json")


def random_run(preset: str, task: str = "", image_size: int = 0) -> runs.LoadedRun:
    """A ``LoadedRun`` of ``preset`` with freshly initialised params and unit action
    limits, narrowed to ``task`` (default the first) if the preset is multi-task."""
    from lab import imitation
    from lab.configs.imitation import PRESETS

    if preset not in PRESETS:
        raise ValueError(f"unknown preset {preset!r}; presets: {', '.join(sorted(PRESETS))}")
    cfg, _ = imitation.resolve(PRESETS[preset]())
    policy = cfg.policy
    if image_size:
        policy = dataclasses.replace(policy, image_size=image_size)
    policy = dataclasses.replace(policy, seed=cfg.seed)
    cfg = dataclasses.replace(cfg, policy=policy)
    params = jax.jit(lambda key: learner.init(policy, key).ema_params)(jax.random.key(cfg.seed))

    def unit(dim: int) -> norm_lib.Normalizer:
        return norm_lib.Normalizer(low=-jnp.ones((dim,)), high=jnp.ones((dim,)))

    run = runs.LoadedRun(
        run_dir=pathlib.Path(preset),
        name=preset,
        config=cfg,
        policy=policy,
        params=params,
        normalizers={"action": unit(policy.action_dim)},
        step=0,
    )
    tasks = runs.run_tasks(run)
    run = runs.for_task(run, task or tasks[0]) if tasks else run
    if cfg.obs_mode != "image":  # the proprio stream is normalised too (train.imitation)
        obs = jax.eval_shape(runs.make_run_env(run).reset, jax.random.key(0)).obs
        norms = dict(run.normalizers, proprio=unit(obs["proprio"].shape[-1]))
        run = dataclasses.replace(run, normalizers=norms)
    return run


def max_mean_difference(a: dict[str, dict], b: dict[str, dict]) -> dict[str, float]:
    """Per metric, the largest |difference| of two results' condition means (metrics that
    are None in either, e.g. time to success without a success, are skipped)."""
    gap: dict[str, float] = {}
    for cond, means in a.items():
        for k, v in means.items():
            w = b[cond].get(k)
            if v is not None and w is not None:
                gap[k] = max(gap.get(k, 0.0), abs(float(v) - float(w)))
    return gap


def run_eval_bench(cfg: EvalBench) -> dict[str, Any]:
    """Times every ``condition_batch`` setting of ``cfg`` on every device count; returns
    the JSON-ready results."""
    run = random_run(cfg.preset, cfg.task, cfg.image_size)
    env = runs.make_run_env(run)
    suite = suites.make_suite(cfg.suite, env)
    counts = sharding.device_counts(cfg.devices)
    results: dict[str, Any] = {
        "benchmark": "eval",
        "preset": cfg.preset,
        "task": run.config.data.env,
        "suite": suite.name,
        "conditions": len(suite.conditions),
        "episodes_per_condition": cfg.episodes * cfg.seeds,
        "image_size": run.policy.image_size,
        "device": jax.devices()[0].device_kind,
        "backend": jax.default_backend(),
        "num_devices": jax.device_count(),
        "jax": jax.__version__,
        "python": platform.python_version(),
        "runs": [],
    }
    reference = None
    for n, cb in [(n, cb) for n in counts for cb in cfg.condition_batch]:
        mesh = sharding.make_mesh(jax.devices()[:n])
        rcfg = robustness.RobustnessConfig(
            run_dirs=(run.run_dir,), suite=cfg.suite, episodes=cfg.episodes,
            seeds=cfg.seeds, steps=cfg.steps, condition_batch=cb, plots=False,
        )  # fmt: skip
        rcfg.validate()
        bar = tqdm(total=len(suite.conditions), unit="cond",
                   desc=f"{n} device(s), condition batch {cb}")  # fmt: skip
        t0 = time.perf_counter()
        per_cond, timing = robustness.evaluate_run(rcfg, run, suite, mesh, bar)
        total = time.perf_counter() - t0
        bar.close()
        rollout_s = sum(c["seconds"] for c in timing["calls"])
        episodes = len(suite.conditions) * cfg.episodes * cfg.seeds
        means = {c: r["mean"] for c, r in per_cond.items()}
        reference = means if reference is None else reference
        gap = max_mean_difference(means, reference)
        results_lib.record(
            cfg.out,
            results,
            {
                "num_devices": n,
                "condition_batch": cb,
                "conditions_per_call": timing["conditions_per_call"],
                "calls": len(timing["calls"]),
                "compile_seconds": timing["compile_seconds"],
                "program_memory": timing["program_memory"],
                "device_peak_bytes": memory.device_peak_bytes(),
                "rollout_seconds": rollout_s,
                "seconds": total,
                "episodes": episodes,
                "episodes_per_s_after_compile": episodes / rollout_s,
                # Per-condition means against the first setting's. Within float rounding
                # on a CPU; an accelerator's kernels differ with the batch shape, and
                # contact-rich rollouts can carry such differences on to other outcomes.
                "max_mean_difference_to_first": gap,
                "condition_means": means,
            },
        )
    return results
