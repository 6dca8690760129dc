"""Where a compiled training chunk spends its device time: ``python -m eval.bench profile``.

Builds the chunk that ``train.imitation`` (or ``train.rl``) compiles for a preset,
warms it up, records ``--chunks`` calls with ``jax.profiler.trace`` and reads the
trace back (``jax.profiler.ProfileData``, no TensorBoard needed). Every device kernel
is charged to the HLO instruction that launched it, and through that instruction's
``op_name`` metadata to the JAX scope that made it: the renderer, the batch sampler,
the optimiser, the EMA, or a Flax module path (``PolicyNet/ObservationEncoder/cam*``),
split into convolutions, matrix products and the rest, forward and backward apart
(``transpose(...)`` in the path). The breakdown also gives the device's busy share of
the traced wall time, so idle gaps and host round trips show up as the remainder.

    python -m eval.bench profile --preset pusht-beso-image --demos data/pusht
    python -m eval.bench profile --preset insertion-sac --image-size 128
"""

from __future__ import annotations

import collections
import dataclasses
import glob
import json
import pathlib
import re
import tempfile
import time
from collections.abc import Callable, Iterable
from typing import Any

import jax

# Scope names ``with jax.named_scope(...)`` puts into op_name; see learner.update and
# mjxrobust.data.batches.
STAGES = ("render", "sample_batch", "optimizer", "ema")
# Path components that name a transformation, not a module: the inner name of
# ``transpose(jvp(PolicyNet))`` is a Flax module, that of ``jit(train_chunk)`` a function.
_WRAPS_MODULE = re.compile(r"^(?:transpose|jvp|vmap|custom_jvp_call|custom_vjp_call)\((.*)\)$")
_SKIP = re.compile(r"^(?:(?:pjit|jit|checkpoint|remat|cond|while|scan)(?:\(.*\))?|"
                   r"branch_\d+(?:_fun)?|body|cond_fn|body_fn|eval_jaxpr)$")  # fmt: skip


@dataclasses.dataclass(frozen=True)
class ProfileBench:
    """Device-time breakdown of a preset's compiled training chunk.

    Attributes:
      preset: a ``train.imitation`` or ``train.rl`` preset.
      demos: imitation demonstration store (collected with the expert if absent); for
        multi-task presets, the folder of every task's store.
      num_demos: episodes per task store to sample from (imitation).
      tasks: imitation multi-task presets: train on these tasks only (the batch keeps
        ``--batch-size`` rows), so a profile needs only their demos.
      batch_size: training batch (0: the preset's).
      image_size: camera resolution (0: the preset's).
      compute_dtype: trunk compute dtype (empty: the preset's).
      frame_cache: render the frames once before training (imitation).
      cnn_strides: RL image encoders' conv strides (empty: the preset's).
      camera_batching: imitation ``PolicyConfig.camera_batching`` (empty: the preset's).
      head_dtype: imitation ``PolicyConfig.head_dtype`` (empty: the preset's).
      seeds: training seeds side by side in one compiled program (``vmap`` over the
        seed axis); samples/s and updates/s then count every seed's.
      chunk: updates (imitation) or train steps (RL) per call.
      chunks: calls traced.
      top: kernels and scopes listed in the printed tables.
      out: JSON file to write.
    """

    preset: str = "pusht-beso-image"
    demos: pathlib.Path = pathlib.Path("data/pusht")
    num_demos: int = 200
    tasks: tuple[str, ...] = ()
    batch_size: int = 0
    image_size: int = 0
    compute_dtype: str = ""
    frame_cache: bool = False
    cnn_strides: tuple[int, ...] = ()
    camera_batching: str = ""
    head_dtype: str = ""
    seeds: int = 1
    chunk: int = 20
    chunks: int = 3
    top: int = 12
    out: pathlib.Path = pathlib.Path("bench_results/profile.json")


def parse_op_names(hlo_text: str) -> dict[str, str]:
    """``instruction name -> op_name`` from a compiled module's text.

    An instruction without metadata of its own (a fusion, say) takes the first
    ``op_name`` found in the computation it calls.
    """
    first_in_comp: dict[str, str] = {}
    own: dict[str, str] = {}
    calls: dict[str, str] = {}
    comp = None
    head = re.compile(r"^\s*(?:ENTRY\s+)?%?([\w.\-]+)\s*(?:\(.*\))?.*\{\s*$")
    inst = re.compile(r"^\s*(?:ROOT\s+)?%?([\w.\-]+)\s*=")
    for line in hlo_text.splitlines():
        if "=" not in line.split("{", 1)[0] and line.rstrip().endswith("{"):
            m = head.match(line)
            comp = m.group(1) if m else None
            continue
        m = inst.match(line)
        if not m:
            continue
        name = m.group(1)
        meta = re.search(r'op_name="([^"]*)"', line)
        if meta:
            own[name] = meta.group(1)
            if comp is not None:
                first_in_comp.setdefault(comp, meta.group(1))
        called = re.search(r"calls=%?([\w.\-]+)", line)
        if called:
            calls[name] = called.group(1)
    out = dict(own)
    for name, comp_name in calls.items():
        if name not in out and comp_name in first_in_comp:
            out[name] = first_in_comp[comp_name]
    # A fusion's kernel is named after its instruction with "_" for "."; kernels replayed
    # from a CUDA command buffer carry the buffer, not the instruction, as their HLO op.
    out.update({k.replace(".", "_"): v for k, v in out.items() if "." in k})
    return out


def classify(op_name: str, depth: int = 3) -> dict[str, str]:
    """Where an op belongs: ``{"stage", "scope", "prim", "pass"}``.

    ``stage`` is one of ``STAGES`` when a named scope of that name encloses the op, else
    "model" if a Flax module path is present, else "other". ``scope`` is the module
    path (``depth`` components, camera indices folded into ``cam*``), ``prim`` the
    primitive class (conv, matmul, other) and ``pass`` "backward" under a transpose.
    """
    parts = [p for p in op_name.split("/") if p]
    backward = any(p.startswith("transpose(") for p in parts)
    prim_name = parts[-1] if parts else ""
    prim = (
        "conv"
        if prim_name.startswith("conv_general_dilated")
        else "matmul"
        if prim_name.startswith("dot_general")
        else "other"
    )
    modules = []
    for p in parts[:-1]:
        while (m := _WRAPS_MODULE.match(p)) is not None:
            p = m.group(1)
        if p and not _SKIP.match(p):
            modules.append(p)
    stage = next((s for s in STAGES if s in modules), None)
    if stage is None:
        stage = "model" if any(m[:1].isupper() for m in modules) else "other"
    scope = "/".join(re.sub(r"cam\d+", "cam*", m) for m in modules[:depth])
    if stage == "model" and any("norm" in m.lower() for m in modules):
        prim = "norm" if prim == "other" else prim
    return {
        "stage": stage,
        "scope": scope,
        "prim": prim,
        "pass": "backward" if backward else "forward",
    }


def _merged_length(intervals: Iterable[tuple[float, float]]) -> float:
    total, end = 0.0, -float("inf")
    for s, e in sorted(intervals):
        if s > end:
            total += e - s
            end = e
        elif e > end:
            total += e - end
            end = e
    return total


def device_events(xplane: str) -> list[dict[str, Any]]:
    """Kernel events of every GPU/TPU plane: name, start, duration, hlo_op, hlo_module."""
    from jax.profiler import ProfileData

    data = ProfileData.from_file(xplane)
    events = []
    for plane in data.planes:
        if not plane.name.startswith("/device:"):
            continue
        for line in plane.lines:
            # Stream lines hold the kernels; XLA's "XLA Ops"/"XLA Modules" lines repeat them.
            if line.name.startswith(("XLA Modules", "XLA Ops", "Steps", "XLA TraceMe")):
                continue
            for ev in line.events:
                stats = dict(ev.stats)
                events.append(
                    {
                        "name": ev.name,
                        "start_ns": ev.start_ns,
                        "duration_ns": ev.duration_ns,
                        "hlo_op": str(stats.get("hlo_op", "")),
                        "hlo_module": str(stats.get("hlo_module", "")),
                    }
                )
    return events


def breakdown(events: list[dict[str, Any]], op_names: dict[str, str], calls: int,
              top: int = 12) -> dict[str, Any]:  # fmt: skip
    """Device time per stage, per (scope, primitive, pass) and per kernel, in ms per call."""
    if not events:
        return {"device_events": 0}
    start = min(e["start_ns"] for e in events)
    end = max(e["start_ns"] + e["duration_ns"] for e in events)
    busy = _merged_length((e["start_ns"], e["start_ns"] + e["duration_ns"]) for e in events)
    stage, scope, kernel, unknown = (collections.Counter() for _ in range(4))
    for e in events:
        ms = e["duration_ns"] / 1e6 / calls
        op_name = op_names.get(e["hlo_op"]) or op_names.get(e["name"], "")
        if not op_name:
            unknown[f"{e['hlo_module']}:{e['hlo_op']}:{e['name'][:40]}"] += ms
        c = classify(op_name)
        stage[f"{c['stage']}/{c['pass']}"] += ms
        scope[f"{c['scope'] or c['stage']} [{c['prim']}, {c['pass']}]"] += ms
        kernel[e["name"][:90]] += ms
    kernel_ms = sum(stage.values())
    return {
        "device_events": len(events),
        "calls": calls,
        "wall_ms_per_call": (end - start) / 1e6 / calls,
        "busy_ms_per_call": busy / 1e6 / calls,
        "kernel_ms_per_call": kernel_ms,
        "busy_fraction": busy / max(end - start, 1.0),
        "stages_ms": dict(stage.most_common()),
        "scopes_ms": dict(scope.most_common(top * 3)),
        "kernels_ms": dict(kernel.most_common(top)),
        # Kernels whose HLO instruction carries no op_name (module:instruction:kernel).
        "unattributed_ms": dict(unknown.most_common(top)),
    }


def markdown(result: dict[str, Any], top: int = 12) -> str:
    """The breakdown as Markdown tables (stage shares, then the top scopes and kernels)."""
    b = result["breakdown"]
    if not b.get("device_events"):
        return f"{result['preset']}: no device kernels in the trace (CPU backend?)\n"
    per = b["kernel_ms_per_call"] or 1.0
    lines = [
        f"**{result['preset']}** ({result['setting']}): {b['wall_ms_per_call']:.1f} ms per call "
        f"of {result['updates_per_call']} updates, device busy {100 * b['busy_fraction']:.0f}% "
        f"of it; {result['samples_per_s']:.0f} samples/s, {result['updates_per_s']:.1f} "
        "updates/s (timed outside the profiler)\n",
        "| stage / pass | ms per call | share of kernel time |",
        "| --- | --- | --- |",
    ]
    for k, v in b["stages_ms"].items():
        lines.append(f"| {k} | {v:.2f} | {100 * v / per:.1f}% |")
    lines += ["", "| scope [primitive, pass] | ms per call | share |", "| --- | --- | --- |"]
    for k, v in list(b["scopes_ms"].items())[:top]:
        lines.append(f"| `{k}` | {v:.2f} | {100 * v / per:.1f}% |")
    lines += ["", "| kernel | ms per call | share |", "| --- | --- | --- |"]
    for k, v in list(b["kernels_ms"].items())[:top]:
        lines.append(f"| `{k}` | {v:.2f} | {100 * v / per:.1f}% |")
    return "\n".join(lines) + "\n"


def trace_calls(fn: Callable[[Any], Any], state: Any, calls: int) -> tuple[Any, str, float]:
    """Runs ``state = fn(state)`` ``calls`` times under the profiler; returns the final
    state, the trace's xplane file and the traced wall seconds."""
    trace_dir = tempfile.mkdtemp(prefix="mjxrobust-profile-")
    with jax.profiler.trace(trace_dir):
        t0 = time.perf_counter()
        for _ in range(calls):
            state = fn(state)
        jax.block_until_ready(state)
        wall = time.perf_counter() - t0
    files = sorted(glob.glob(f"{trace_dir}/**/*.xplane.pb", recursive=True))
    if not files:
        raise RuntimeError(f"the profiler wrote no trace under {trace_dir}")
    return state, files[-1], wall


def _imitation_chunk(cfg: ProfileBench):
    from eval import bench_train
    from lab.configs.imitation import PRESETS

    exp = PRESETS[cfg.preset]()
    tb = bench_train.TrainBench(
        preset=cfg.preset,
        demos=cfg.demos,
        num_demos=cfg.num_demos,
        batch_size=cfg.batch_size or exp.train.batch_size,
        chunk=cfg.chunk,
        tasks=cfg.tasks,
        image_size=cfg.image_size,
        camera_batching=cfg.camera_batching,
        head_dtype=cfg.head_dtype,
    )
    built = bench_train.build_chunk(tb, cfg.compute_dtype or exp.policy.encoder.compute_dtype,
                                    cfg.frame_cache, 1, seeds=cfg.seeds)  # fmt: skip
    chunk, state, data, batch = built["chunk"], built["state"], built["data"], built["batch"]

    def step(s):
        return chunk(s, data)[0]

    return step, state, chunk, cfg.chunk * cfg.seeds, cfg.chunk * batch * cfg.seeds


def _rl_chunk(cfg: ProfileBench):
    from lab import rl as rl_lab
    from lab.configs.rl import PRESETS
    from mjxrobust.agents import rl

    exp = PRESETS[cfg.preset]()
    env_cfg = exp.env
    if cfg.image_size:
        env_cfg = dataclasses.replace(env_cfg, height=cfg.image_size, width=cfg.image_size)
    agent = exp.agent
    if cfg.batch_size:
        agent = agent.replace(batch_size=cfg.batch_size)
    if cfg.cnn_strides:
        agent = agent.replace(cnn_strides=cfg.cnn_strides)
    if cfg.compute_dtype:
        agent = agent.replace(compute_dtype=cfg.compute_dtype)
    exp = dataclasses.replace(
        exp, env=env_cfg, agent=agent, train=dataclasses.replace(exp.train, chunk=cfg.chunk)
    )
    env = rl_lab.make_env(exp)
    agent_cfg = rl_lab.agent_config(exp)
    keys = jax.random.split(jax.random.key(exp.seed), cfg.seeds)
    init = rl_lab.compile_for(jax.vmap(lambda k: rl.init_run_state(env, agent_cfg, k)), exp, keys)
    run = rl_lab.strong_types(init(keys))
    chunk = rl_lab.compile_for(jax.vmap(rl_lab.make_chunk(env, exp)), exp, run, donate_argnums=0)
    # Fill the replay buffer past learning_starts, so the traced calls update.
    while int(run.env_steps[0]) < agent_cfg.replay.learning_starts + agent_cfg.replay.num_envs:
        run, _ = chunk(run)
    updates = cfg.chunk * agent_cfg.replay.updates_per_step * cfg.seeds

    def step(r):
        return chunk(r)[0]

    return step, run, chunk, updates, updates * agent_cfg.replay.batch_size


def run_profile_bench(cfg: ProfileBench) -> dict[str, Any]:
    """Profiles the preset's chunk; prints and writes the breakdown."""
    from lab.configs import imitation, rl

    if cfg.chunk < 1 or cfg.chunks < 1 or cfg.seeds < 1:
        raise ValueError("--chunk, --chunks and --seeds must be >= 1")
    if cfg.preset in imitation.PRESETS:
        step, state, compiled, updates, samples = _imitation_chunk(cfg)
    elif cfg.preset in rl.PRESETS:
        step, state, compiled, updates, samples = _rl_chunk(cfg)
    else:
        names = sorted({*imitation.PRESETS, *rl.PRESETS})
        raise ValueError(f"unknown preset {cfg.preset!r}; presets: {', '.join(names)}")
    state = step(state)  # warm-up (compiled already; first-call costs stay out)
    jax.block_until_ready(state)
    t0 = time.perf_counter()  # the speed, timed outside the profiler
    for _ in range(cfg.chunks):
        state = step(state)
    jax.block_until_ready(state)
    timed = time.perf_counter() - t0
    state, xplane, wall = trace_calls(step, state, cfg.chunks)
    events = device_events(xplane)
    result = {
        "benchmark": "profile",
        "preset": cfg.preset,
        "setting": ", ".join(
            f"{k}={v}"
            for k, v in (
                ("dtype", cfg.compute_dtype or "preset"),
                ("frame_cache", cfg.frame_cache),
                ("cnn_strides", cfg.cnn_strides or "preset"),
                ("camera_batching", cfg.camera_batching or "preset"),
                ("head_dtype", cfg.head_dtype or "preset"),
                ("seeds", cfg.seeds),
                ("image_size", cfg.image_size or "preset"),
                ("batch", cfg.batch_size or "preset"),
            )
        ),  # fmt: skip
        "device": jax.devices()[0].device_kind,
        "jax": jax.__version__,
        "updates_per_call": updates,
        "samples_per_s": samples * cfg.chunks / timed,
        "updates_per_s": updates * cfg.chunks / timed,
        "seconds_per_call": timed / cfg.chunks,
        "traced_wall_s": wall,
        "breakdown": breakdown(events, parse_op_names(compiled.as_text()), cfg.chunks, cfg.top),
    }
    text = markdown(result, cfg.top)
    print(text, flush=True)
    cfg.out.parent.mkdir(parents=True, exist_ok=True)
    cfg.out.write_text(json.dumps(result, indent=2) + "\n")
    cfg.out.with_suffix(".md").write_text(text)
    return result
