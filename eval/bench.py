"""Benchmarks, results written as JSON: ``python -m eval.bench env ...``.

``train`` measures imitation training samples/s of a preset per compute dtype
(``eval/bench_train.py``).

``sac`` times our SAC training loop against brax's own SAC on the insertion env
(``eval/bench_sac.py``).

``eval`` times robustness evaluation of a preset's policy over a suite, with the
conditions one call each and side by side (``eval/bench_eval.py``).

``outside`` times one call of a PyTorch policy (through DLPack, between compiled env
chunks) against a JAX policy of the same size, alone and in Push-T rollouts
(``eval/bench_outside.py``).

``profile`` records a preset's compiled training chunk with ``jax.profiler`` and breaks
its device time down by stage, module, primitive and kernel (``eval/bench_profile.py``).

``params`` counts the total and learnable parameters of imitation presets
(shapes only), for comparison with DINOv2-DP's Table I.

``pairs`` counts, per tabletop task, the geom pairs MJX checks for contact every
step, the contacts and constraint rows they make, with the fixtures stopping the
arm and without (``TabletopConfig.fixture_collisions``).

``env`` measures, on the current default device, for every pair of env count
and resolution asked for:

- physics: MJX physics steps/s and control (env) steps/s with rendering off;
- env: env steps/s with the cameras rendered into every observation, and the
  camera frames/s that implies (env steps/s x cameras);
- render: camera frames/s of the renderer alone on fixed states, and of its
  bare ``mjx.ray`` casts (the rest is normals, textures and shading).

With ``--physics`` every env draws, per episode, all the physical factors of the
task's Colosseum config at once (object size, friction, mass: ``lab.suites.
physics_conditions``) and steps and renders under its own model, as an evaluation of
those factors runs it (``eval.robustness.suite_wrapper``); timing a task with and
without the flag gives their cost.

Each figure is the best of ``--repeats`` timed calls of one jitted function,
after a warm-up call that compiles it. A tabletop env's results also carry its
contact counts (``contact_counts``). Example::

    python -m eval.bench env --env pusht --num-envs 1024 4096 --resolution 64 96
    python -m eval.bench env --env hockey --num-envs 1024 --resolution 64 --physics
    python -m eval.bench env --env meat_on_grill --no-fixture-collisions  # the old setting
"""

from __future__ import annotations

import dataclasses
import functools
import json
import pathlib
import platform
import time
from collections.abc import Callable, Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import tyro
from mujoco import mjx

from envs import registry
from lab import cli
from lab import results as results_lib
from mjxrobust import memory
from mjxrobust import render as render_lib


@dataclasses.dataclass(frozen=True)
class EnvBench:
    """Env throughput benchmark.

    Attributes:
      env: registered task name.
      num_envs: env batch sizes to measure.
      resolution: square camera resolutions to measure.
      steps: control steps per timed call.
      repeats: timed calls per measurement (the best is kept).
      out: JSON file to write.
      skip_render: measure physics only.
      show_groups: geom groups the cameras also see (e.g. 4, ``render.SPARE_GROUP``):
        the renderer's cost when a variation puts the spare geoms in view.
      textures: cameras that draw procedural textures (``render.Cameras.textures``),
        the renderer's cost when a variation textures geoms; by default they draw flat.
      physics: every env under its own draw of all the physical factors of the task's
        Colosseum config (object size, friction, mass; a tabletop task that lists some).
      fixture_collisions: a tabletop task's fixtures stop the arm
        (``TabletopConfig.fixture_collisions``); off, the setting before, to time both.
    """

    env: str = "pusht"
    num_envs: tuple[int, ...] = (4096,)
    resolution: tuple[int, ...] = (96,)
    steps: int = 20
    repeats: int = 3
    out: pathlib.Path = pathlib.Path("bench_results/env.json")
    skip_render: bool = False
    show_groups: tuple[int, ...] = ()
    textures: bool = False
    physics: bool = False
    fixture_collisions: bool = True


def with_physics_factors(env: Any) -> Any:
    """``env`` whose every episode draws all the physical factors of its task's Colosseum
    config (``lab.suites.physics_conditions``), through the evaluation's wrapper;
    ValueError for a task whose config lists none."""
    from eval import robustness
    from lab import suites

    task = suites.task_of(env)
    conds = suites.physics_conditions(env, task) if task in suites.COLOSSEUM_PARTS else ()
    if not conds:
        with_physics = sorted(suites.COLOSSEUM_PHYSICS)
        raise ValueError(f"--physics: {task!r} has no physical factors; tasks with some: "
                         f"{', '.join(with_physics)}")  # fmt: skip
    every = suites.Condition(
        "physics", "all physical factors", physics=tuple(f for c in conds for f in c.physics)
    )
    suite = suites.Suite("bench-physics", task, "all physical factors", (every,))
    return robustness.suite_wrapper(env, suite, len(env.camera_names), jnp.int32(0))


def physics_factor_names(name: str) -> list[str]:
    """The physical factors ``--physics`` turns on for task ``name``."""
    from lab import suites

    return sorted(suites.COLOSSEUM_PHYSICS.get(name, {}))


def env_overrides(name: str, fixture_collisions: bool = True) -> dict[str, Any]:
    """Config overrides of env ``name`` for the bench: ``fixture_collisions`` where its
    config has the field (the tabletop tasks), else none; turning it off for an env
    without it is an error, not a silent no-op."""
    fields = {f.name for f in dataclasses.fields(registry.spec(name).config_cls)}
    if "fixture_collisions" in fields:
        return {"fixture_collisions": fixture_collisions}
    if not fixture_collisions:
        raise ValueError(f"--no-fixture-collisions: env {name!r} has no fixture collisions")
    return {}


def contact_counts(mj_model: Any) -> dict[str, int]:
    """What a model's contact detection costs MJX every step: the geom pairs that pass
    its contype / conaffinity and body filters (``collision_driver.geom_pairs``, which
    ``mjx.collision`` runs each step), the contacts they make (each pair's collision
    function emits a fixed number) and the constraint rows of ``mjx.make_data``."""
    from mujoco.mjx._src import collision_driver  # the filter MJX itself applies

    d = mjx.make_data(mj_model)
    return {
        "geom_pairs": sum(1 for _ in collision_driver.geom_pairs(mj_model)),
        "contacts": int(d._impl.ncon),
        "constraint_rows": int(d._impl.nefc),
    }


def rendering_env(
    name: str,
    res: int,
    show_groups: Sequence[int] = (),
    textures: bool = False,
    overrides: dict[str, Any] | None = None,
) -> Any:
    """The rendering env ``name`` at ``res`` px whose cameras also see ``show_groups``
    and, with ``textures``, draw procedural textures: built once per resolution and
    shared by the three renderer measurements. ``overrides``: more config fields."""
    env = registry.make(name, render=True, height=res, width=res, **(overrides or {}))
    if show_groups:
        env.cameras = render_lib.show_groups(env.cameras, show_groups)
    if textures:
        env.cameras = render_lib.show_textures(env.cameras)
    return env


def _time(fn: Callable[[], Any], repeats: int) -> tuple[float, float]:
    """(compile + first call seconds, best seconds of ``repeats`` calls)."""
    t0 = time.perf_counter()
    jax.block_until_ready(fn())
    first = time.perf_counter() - t0
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn())
        best = min(best, time.perf_counter() - t0)
    return first, best


def _stepper(env: Any, num_envs: int, steps: int) -> Callable[[], Any]:
    """A call running ``steps`` random-action steps of ``num_envs`` envs from fixed states.

    The reset is jitted and run once outside; only the steps are timed.
    """
    key = jax.random.key(0)
    state = jax.jit(jax.vmap(env.reset))(jax.random.split(key, num_envs))

    @jax.jit
    def run(state, key):
        def step_body(s, k):
            a = jax.random.uniform(k, (num_envs, env.action_size), minval=-0.2, maxval=0.2)
            s = jax.vmap(env.step)(s, a)
            # Read every observation, or XLA drops the unused camera renders.
            seen = sum(jnp.mean(x, dtype=jnp.float32) for x in jax.tree.leaves(s.obs))
            return s, jnp.sum(s.reward) + seen

        state, rewards = jax.lax.scan(step_body, state, jax.random.split(key, steps))
        return rewards.sum()

    return lambda: run(state, key)


def bench_physics(
    name: str,
    num_envs: int,
    steps: int,
    repeats: int,
    physics: bool = False,
    overrides: dict[str, Any] | None = None,
) -> dict[str, float]:
    """Env and MJX physics steps/s with rendering off (``physics``: under the task's
    physical factors, ``with_physics_factors``; ``overrides``: config fields)."""
    env = registry.make(name, render=False, **(overrides or {}))
    env = with_physics_factors(env) if physics else env
    compile_s, best = _time(_stepper(env, num_envs, steps), repeats)
    env_steps = num_envs * steps / best
    return {
        "env_steps_per_s": env_steps,
        "physics_steps_per_s": env_steps * env.n_substeps,  # a wrapper hands it on
        "substeps": env.n_substeps,
        "compile_s": compile_s,
    }


def bench_env_render(env: Any, num_envs: int, steps: int, repeats: int) -> dict:
    """Env steps/s with every camera rendered into each observation."""
    compile_s, best = _time(_stepper(env, num_envs, steps), repeats)
    env_steps = num_envs * steps / best
    cams = len(env.camera_names)
    return {
        "env_steps_per_s": env_steps,
        "camera_frames_per_s": env_steps * cams,
        "compile_s": compile_s,
    }


def _reset_states(env: Any, num_envs: int) -> Any:
    """Initial states of ``num_envs`` envs (fixed seed), the renderer's input."""
    return jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.key(1), num_envs))


def bench_render_only(env: Any, num_envs: int, repeats: int) -> dict:
    """Camera frames/s of the renderer alone, on fixed states."""
    states = _reset_states(env, num_envs)
    data, var = states.pipeline_state, states.info["variation"]

    def checksum(d, v):
        return render_lib.render(env.model, d, env.cameras, v).rgb.sum(dtype=jnp.int32)

    render = jax.jit(jax.vmap(checksum)).lower(data, var).compile()
    _, best = _time(lambda: render(data, var), repeats)
    frames = num_envs * len(env.camera_names)
    # XLA's scratch for one batch: the renderer's share of an env step's device memory.
    scratch = memory.program_memory(render)["temp"]
    return {"camera_frames_per_s": frames / best, "seconds_per_batch": best,
            "scratch_mb": scratch / 1e6}  # fmt: skip


def bench_ray_only(env: Any, num_envs: int, repeats: int) -> dict:
    """Camera frames/s of the bare ``mjx.ray`` casts (no normals, textures, shading).

    Set beside ``render_only`` it splits the renderer's time between ray casting
    and the rest.
    """
    states = _reset_states(env, num_envs)
    data = states.pipeline_state
    cams = env.cameras
    ids = np.asarray(cams.cam_ids)

    def cast(d):
        def one_cam(pos, mat, rays):
            vec = rays.reshape(-1, 3) @ mat.T
            ray = functools.partial(mjx.ray, env.model, d, pos, geomgroup=cams.geomgroup)
            dist, gid = jax.vmap(ray)(vec)
            return jnp.sum(dist) + jnp.sum(gid)

        mats = d.cam_xmat[ids]
        return jnp.sum(jax.vmap(one_cam)(d.cam_xpos[ids], mats, cams.rays_cam))

    fn = jax.jit(jax.vmap(cast))
    _, best = _time(lambda: fn(data), repeats)
    return {"camera_frames_per_s": num_envs * len(ids) / best, "seconds_per_batch": best}


def run_env_bench(cfg: EnvBench) -> dict[str, Any]:
    """Runs every measurement of ``cfg`` and returns the JSON-ready results."""
    results: dict[str, Any] = {
        "benchmark": "env",
        "env": cfg.env,
        "device": jax.devices()[0].device_kind,
        "backend": jax.default_backend(),
        "num_devices": jax.device_count(),
        "jax": jax.__version__,
        "python": platform.python_version(),
        "steps": cfg.steps,
        "physics_factors": physics_factor_names(cfg.env) if cfg.physics else [],
        "runs": [],
    }
    overrides = env_overrides(cfg.env, cfg.fixture_collisions)
    if overrides:
        results["fixture_collisions"] = cfg.fixture_collisions
        results["contact_counts"] = contact_counts(
            registry.make(cfg.env, render=False, **overrides).mj_model
        )
    for n in cfg.num_envs:
        physics = bench_physics(cfg.env, n, cfg.steps, cfg.repeats, cfg.physics, overrides)
        run = {"num_envs": n, "physics": physics}
        results_lib.record(cfg.out, results, run)
        if cfg.skip_render:
            continue
        for res in cfg.resolution:
            env = rendering_env(cfg.env, res, cfg.show_groups, cfg.textures, overrides)
            stepped = with_physics_factors(env) if cfg.physics else env
            run = {
                "num_envs": n,
                "resolution": res,
                "show_groups": list(cfg.show_groups),
                "textures": cfg.textures,
                "env_with_render": bench_env_render(stepped, n, cfg.steps, cfg.repeats),
                "render_only": bench_render_only(env, n, cfg.repeats),
                "ray_only": bench_ray_only(env, n, cfg.repeats),
            }
            results_lib.record(cfg.out, results, run)
    return results


@dataclasses.dataclass(frozen=True)
class PairsBench:
    """Contact pairs per tabletop task with the fixtures stopping the arm and without.

    Attributes:
      tasks: registered tabletop task names; empty: the ten Colosseum tasks.
      out: JSON file to write; a Markdown table goes beside it (``.md``).
    """

    tasks: tuple[str, ...] = ()
    out: pathlib.Path = pathlib.Path("bench_results/pairs.json")


def run_pairs_bench(cfg: PairsBench) -> dict[str, Any]:
    """``contact_counts`` of every task of ``cfg`` in both settings; writes the JSON and
    a Markdown table (before -> after per column)."""
    from envs.tabletop import tasks as tabletop_tasks

    names = cfg.tasks or tuple(n for n, t in tabletop_tasks.TASKS.items() if isinstance(t, type))
    rows = []
    for name in names:
        env_overrides(name)  # refuses an env without the setting
        counts = {
            key: contact_counts(registry.make(name, render=False, fixture_collisions=on).mj_model)
            for key, on in (("before", False), ("after", True))
        }
        rows.append({"task": name, **counts})
    results = {"benchmark": "pairs", "runs": rows}
    cfg.out.parent.mkdir(parents=True, exist_ok=True)
    cfg.out.write_text(json.dumps(results, indent=2) + "\n")
    keys = ("geom_pairs", "contacts", "constraint_rows")
    lines = ["| task | " + " | ".join(k.replace("_", " ") for k in keys) + " |",
             "| --- |" + " --- |" * len(keys)]  # fmt: skip
    for r in rows:
        cells = [f"{r['before'][k]} -> {r['after'][k]}" for k in keys]
        lines.append(f"| {r['task']} | " + " | ".join(cells) + " |")
    cfg.out.with_suffix(".md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return results


@dataclasses.dataclass(frozen=True)
class ParamsBench:
    """Parameter counts of imitation presets (DINOv2-DP Table I's P_T and P_L).

    Shapes only (``jax.eval_shape``): nothing is allocated and no pretrained
    weights are read.

    Attributes:
      presets: ``train.imitation`` preset names.
      out: JSON file to write; a Markdown table goes beside it (``.md``).
    """

    presets: tuple[str, ...] = (
        "pusht-dp-resnet-image",
        "pusht-dp-resnet-hybrid",
        "pusht-dp-dinov2-image",
        "pusht-dp-dinov2-hybrid",
    )
    out: pathlib.Path = pathlib.Path("bench_results/params.json")


def preset_param_counts(preset: str) -> dict[str, Any]:
    """Total and learnable parameters of a preset's policy, whole and per camera encoder."""
    from lab import imitation
    from lab.configs.imitation import PRESETS
    from mjxrobust.agents.imitation import networks
    from mjxrobust.nets import projection

    if preset not in PRESETS:
        raise ValueError(f"unknown preset {preset!r}; presets: {', '.join(sorted(PRESETS))}")
    policy = imitation.resolve(PRESETS[preset]())[0].policy.replace(dinov2_pretrained=False)
    obs, actions, level = networks.dummy_inputs(policy)
    shapes = jax.eval_shape(
        lambda: networks.PolicyNet(policy).init(
            {"params": jax.random.key(0)}, obs, actions, level, False
        )["params"]
    )
    total, learnable = projection.count_params(shapes)
    encoders = shapes.get("obs_encoder", {})
    cams = sorted(k for k in encoders if k.startswith("cam"))
    enc_total, enc_learn = projection.count_params({c: encoders[c] for c in cams})
    return {
        "preset": preset,
        "kind": policy.kind,
        "encoder": policy.encoder.kind,
        "num_cams": policy.num_cams,
        "total": total,
        "learnable": learnable,
        "encoder_total_per_camera": enc_total // max(len(cams), 1),
        "encoder_learnable_per_camera": enc_learn // max(len(cams), 1),
    }


def run_params_bench(cfg: ParamsBench) -> dict[str, Any]:
    """Counts every preset of ``cfg``; writes the JSON and a Markdown table."""
    rows = [preset_param_counts(p) for p in cfg.presets]
    results = {"benchmark": "params", "runs": rows}
    cfg.out.parent.mkdir(parents=True, exist_ok=True)
    cfg.out.write_text(json.dumps(results, indent=2) + "\n")
    lines = [
        "| preset | encoder | P_T policy | P_L policy | P_T per camera encoder "
        "| P_L per camera encoder |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for r in rows:
        lines.append(
            f"| {r['preset']} | {r['encoder']} | {r['total'] / 1e6:.2f}M "
            f"| {r['learnable'] / 1e6:.2f}M | {r['encoder_total_per_camera'] / 1e6:.3f}M "
            f"| {r['encoder_learnable_per_camera'] / 1e6:.3f}M |"
        )
    cfg.out.with_suffix(".md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return results


def main() -> None:
    from eval.bench_eval import EvalBench, run_eval_bench
    from eval.bench_outside import OutsideBench, run_outside_bench
    from eval.bench_profile import ProfileBench, run_profile_bench
    from eval.bench_sac import SacBench, run_sac_bench
    from eval.bench_train import TrainBench, run_train_bench

    cfg = tyro.extras.subcommand_cli_from_dict(
        {
            "env": EnvBench,
            "eval": EvalBench,
            "outside": OutsideBench,
            "pairs": PairsBench,
            "params": ParamsBench,
            "profile": ProfileBench,
            "sac": SacBench,
            "train": TrainBench,
        }  # fmt: skip
    )
    run = {EvalBench: run_eval_bench, TrainBench: run_train_bench, ParamsBench: run_params_bench,
           PairsBench: run_pairs_bench,
           SacBench: run_sac_bench, EnvBench: run_env_bench,
           ProfileBench: run_profile_bench, OutsideBench: run_outside_bench}[type(cfg)]  # fmt: skip
    with cli.error_tail():
        run(cfg)


if __name__ == "__main__":
    main()
