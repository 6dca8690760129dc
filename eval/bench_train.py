"""Imitation training throughput, in samples/s: ``python -m eval.bench train ...``.

For every compute dtype asked for, builds the preset's data pipeline (demos from
``--demos``, camera frames re-rendered from the stored states inside the step, as
``train.imitation`` does), compiles one ``learner.make_train_chunk`` of ``--chunk``
updates and times ``--repeats`` calls of it after a warm-up call. The figure is
what ``train.imitation`` logs as ``train/samples_per_s``, without a run directory,
checkpoints or evaluation, so settings can be compared in a minute each. Each row
also records the compiled chunk's bytes and the device's peak bytes
(``mjxrobust.memory``).

``--devices 1 0`` measures on one device and on all of them, ``--batch-size`` on each
(data parallel over a ``jax.sharding`` mesh of the first ``n`` devices, as training
shards its batch), and records each count's scaling efficiency
``throughput(n) / (n * throughput(1))``.
"""

from __future__ import annotations

import dataclasses
import json
import math
import pathlib
import platform
import time
from typing import Any

import jax


@dataclasses.dataclass(frozen=True)
class TrainBench:
    """Imitation training throughput of a preset.

    Attributes:
      preset: ``train.imitation`` preset.
      demos: demonstration store (collected with the expert if absent).
      num_demos: episodes of the store to sample from.
      compute_dtype: ResNet trunk dtypes to measure (``PolicyConfig.compute_dtype``).
      frame_cache: ``--data.frame-cache`` settings to measure with each dtype (frames
        rendered in the step, or once before training).
      batch_size: training batch per device.
      devices: device counts to measure on (0: every visible device), the first ``n``
        devices each, with ``batch_size`` per device: the weak scaling that the scaling
        efficiency ``throughput(n) / (n * throughput(1))`` compares.
      chunk: updates per timed call.
      repeats: timed calls (the best is kept).
      out: JSON file to write (rewritten after every measurement).
      tasks: multi-task presets: these of the preset's tasks only (the batch keeps
        ``batch_size`` rows), so a measurement needs only their demos.
      image_size: camera resolution (0: the preset's).
      camera_batching: ``PolicyConfig.camera_batching`` ("": the preset's).
      head_dtype: ``PolicyConfig.head_dtype`` of the action head ("": the preset's).
      seeds: learners trained side by side in one program (``vmap`` over a seed axis,
        the data shared); samples/s counts every seed's samples.
    """

    preset: str = "pusht-beso-image"
    demos: pathlib.Path = pathlib.Path("data/pusht")
    num_demos: int = 200
    compute_dtype: tuple[str, ...] = ("float32", "bfloat16")
    frame_cache: tuple[bool, ...] = (False,)
    batch_size: int = 256
    devices: tuple[int, ...] = (0,)
    chunk: int = 50
    repeats: int = 3
    out: pathlib.Path = pathlib.Path("bench_results/train.json")
    tasks: tuple[str, ...] = ()
    image_size: int = 0
    camera_batching: str = ""
    head_dtype: str = ""
    seeds: int = 1
    mechanics: str = ""


def experiment(
    cfg: TrainBench, compute_dtype: str, frame_cache: bool = False, num_devices: int = 1
):
    """The preset with the benchmark's data, batch (``batch_size`` on each of
    ``num_devices``), compute dtype and frame cache."""
    from lab.configs.imitation import PRESETS

    if cfg.preset not in PRESETS:
        raise ValueError(f"unknown preset {cfg.preset!r}; presets: {', '.join(sorted(PRESETS))}")
    if cfg.chunk < 1 or cfg.repeats < 1 or cfg.batch_size < 1:
        raise ValueError("--chunk, --repeats and --batch-size must be >= 1")
    exp = PRESETS[cfg.preset]()
    overrides: dict[str, Any] = {"compute_dtype": compute_dtype}
    if cfg.image_size:
        overrides["image_size"] = cfg.image_size
    if cfg.camera_batching:
        overrides["camera_batching"] = cfg.camera_batching
    if cfg.head_dtype:
        overrides["head_dtype"] = cfg.head_dtype
    if cfg.seeds < 1:
        raise ValueError(f"--seeds must be >= 1, got {cfg.seeds}")
    data = dataclasses.replace(
        exp.data, demos=cfg.demos, num_demos=cfg.num_demos, frame_cache=frame_cache,
        mechanics=cfg.mechanics or exp.data.mechanics,
    )  # fmt: skip
    if cfg.tasks:
        unknown = [t for t in cfg.tasks if t not in exp.data.tasks]
        if unknown:
            raise ValueError(f"--tasks {unknown} are not tasks of {cfg.preset}: {exp.data.tasks}")
        data = dataclasses.replace(data, env=cfg.tasks[0], tasks=cfg.tasks)
    policy = exp.policy.replace(**overrides).validate()
    return dataclasses.replace(
        exp,
        policy=policy,
        data=data,
        train=dataclasses.replace(
            exp.train, batch_size=cfg.batch_size * num_devices, chunk=cfg.chunk
        ),
    )


def build_chunk(
    cfg: TrainBench,
    compute_dtype: str,
    frame_cache: bool = False,
    num_devices: int = 1,
    seeds: int = 1,
) -> dict[str, Any]:
    """The preset's compiled training chunk and its inputs, as ``train.imitation`` builds
    them: ``{"exp", "chunk", "state", "data", "batch", "data_seconds", "compile_seconds"}``;
    a multi-task preset samples every task's store under ``--demos``, as in training.
    With ``seeds > 1`` the state holds that many seeds' learners stacked on a leading
    axis and the chunk trains them side by side (``vmap``) on the same data."""
    from lab import imitation
    from mjxrobust import sharding
    from mjxrobust.agents.imitation import learner

    exp = experiment(cfg, compute_dtype, frame_cache, num_devices)
    mesh = sharding.make_mesh(jax.devices()[:num_devices])
    sharding.check_divisible(exp.train.batch_size, mesh, "--batch-size")
    exp, envs = imitation.resolve(exp)
    stores = [imitation.load_demos(exp, t) for t in exp.task_names]
    t0 = time.perf_counter()
    if exp.data.tasks:
        sample, _ = imitation.build_multitask_data(exp, stores, envs, mesh)
    else:
        sample, _ = imitation.build_data(exp, stores[0], envs[0], mesh)
    data_s = time.perf_counter() - t0
    chunk_fn = learner.make_train_chunk(exp.policy, sample.fn, cfg.chunk)
    if seeds > 1:
        keys = jax.random.split(jax.random.key(0), seeds)
        state = jax.jit(jax.vmap(lambda k: learner.init(exp.policy, k)))(keys)
        chunk_fn = jax.vmap(chunk_fn, in_axes=(0, None))
    else:
        state = learner.init(exp.policy, jax.random.key(0))
    state = sharding.replicate(state, mesh)
    t0 = time.perf_counter()
    chunk = jax.jit(chunk_fn, donate_argnums=0)
    chunk = chunk.lower(state, sample.data).compile()
    compile_s = time.perf_counter() - t0
    return {"exp": exp, "chunk": chunk, "state": state, "data": sample.data,
            "batch": exp.train.batch_size, "data_seconds": data_s,
            "compile_seconds": compile_s}  # fmt: skip


def bench_one(
    cfg: TrainBench, compute_dtype: str, frame_cache: bool = False, num_devices: int = 1
) -> dict[str, Any]:
    """Samples/s of one compiled training chunk of the preset at ``compute_dtype`` on the
    first ``num_devices`` devices (``build_chunk``)."""
    from mjxrobust import memory

    built = build_chunk(cfg, compute_dtype, frame_cache, num_devices, seeds=cfg.seeds)
    exp, chunk, state, data = built["exp"], built["chunk"], built["state"], built["data"]
    data_s, compile_s = built["data_seconds"], built["compile_seconds"]
    t0 = time.perf_counter()
    state, metrics = chunk(state, data)
    jax.block_until_ready(metrics)
    first_s = compile_s + time.perf_counter() - t0
    best = math.inf
    for _ in range(cfg.repeats):
        t = time.perf_counter()
        state, metrics = chunk(state, data)
        jax.block_until_ready(metrics)
        best = min(best, time.perf_counter() - t)
    samples = cfg.chunk * exp.train.batch_size * cfg.seeds
    return {
        "compute_dtype": compute_dtype,
        "frame_cache": frame_cache,
        "camera_batching": exp.policy.encoder.camera_batching,
        "head_dtype": exp.policy.head.dtype,
        "seeds": cfg.seeds,
        "num_devices": num_devices,
        "batch_size": exp.train.batch_size,
        "data_seconds": data_s,
        "samples_per_s": samples / best,
        "steps_per_s": cfg.chunk / best,
        "seconds_per_chunk": best,
        "compile_seconds": compile_s,
        "first_call_seconds": first_s,
        "loss": float(jax.numpy.mean(metrics["train/loss"])),
        # The chunk's program (state, data, scratch) and the process's peak so far,
        # which includes the data pipeline's arrays and the earlier settings' buffers.
        "program_memory": memory.program_memory(chunk),
        "device_peak_bytes": memory.device_peak_bytes(),
    }


def run_train_bench(cfg: TrainBench) -> dict[str, Any]:
    """Every compute dtype, frame-cache setting and device count of ``cfg``; prints and
    records each, with its scaling efficiency against the one-device row of its
    setting when that was measured first."""
    results: dict[str, Any] = {
        "benchmark": "train",
        "preset": cfg.preset,
        "batch_size_per_device": cfg.batch_size,
        "chunk": cfg.chunk,
        "device": jax.devices()[0].device_kind,
        "num_devices": jax.device_count(),
        "jax": jax.__version__,
        "python": platform.python_version(),
        "runs": [],
    }
    from mjxrobust import sharding

    counts = sharding.device_counts(cfg.devices)
    for dtype in cfg.compute_dtype:
        for cache in cfg.frame_cache:
            for n in counts:
                row = bench_one(cfg, dtype, cache, n)
                one = [r for r in results["runs"] if (r["compute_dtype"], r["frame_cache"],
                       r["num_devices"]) == (dtype, cache, 1)]  # fmt: skip
                if one:
                    row["scaling_efficiency"] = row["samples_per_s"] / (n * one[0]["samples_per_s"])
                print(json.dumps(row), flush=True)
                results["runs"].append(row)
                cfg.out.parent.mkdir(parents=True, exist_ok=True)
                cfg.out.write_text(json.dumps(results, indent=2) + "\n")
    return results
