"""Imitation experiments (``python -m train.imitation PRESET``): data set-up,
normalisers, the frame cache, the training run, its evaluation and report.

The run directory holds ``config.json``, ``metrics.jsonl``, TensorBoard events,
orbax checkpoints (latest k), ``eval.json`` and ``report.md``. Re-running the
same command resumes from the latest checkpoint; a finished run whose
``eval.json`` holds the evaluation of its last step with the same ``--eval.*``
settings is not evaluated again. A second command on a run directory in use is
refused, naming the process that holds it; a latest checkpoint that does not restore is
skipped for the newest one that does (and moved to ``checkpoints-skipped/``); and
``--train.steps`` past ``--policy.optim.total-steps`` (where the cosine schedule's rate is 0)
is refused unless ``--train.override-schedule``. Camera frames are rendered
from the stored demo states inside the jitted training step, so image
datasets cost no disk; the final evaluation runs every episode of a batch as
one jitted, receding-horizon rollout. ``--data.frame-cache`` renders every stored
state's frames once before training instead and samples them from device memory
(the same batches, for memory).

Multi-task runs (``--data.tasks``, the ``colosseum-*`` presets; DisDP Sec. 4) keep
one store per task under ``--data.demos``, draw a balanced sub-batch from each
(rendered with that task's own scene) with the task index in ``obs["task"]``, fit
the action and proprio normalisers over all tasks together, and evaluate every
task on its own env; ``eval.json`` and ``report.md`` give each task and the mean.
"""

from __future__ import annotations

import dataclasses
import pathlib
import time
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from envs import registry
from envs.pusht.geometry import COVERAGE_METHOD
from lab import collect as collect_lib
from lab import loop, rundir
from lab.configs import imitation as configs
from lab.configs.imitation import LEGACY_VALUES, ExperimentConfig
from mjxrobust import metrics as metrics_lib
from mjxrobust import sharding
from mjxrobust.agents.imitation import learner
from mjxrobust.checkpoint import Checkpointer
from mjxrobust.data import load_store
from mjxrobust.data import normalize as norm_lib
from mjxrobust.data import sequence as seq_lib
from mjxrobust.data.batches import (
    Sampler,
    make_multitask_sample_batch_fn,
    make_sample_batch_fn,
    per_task_batch_size,
    render_stored_frames,
)
from mjxrobust.env import ProprioFromQpos, TargetActions
from mjxrobust.fileio import atomic_write_json, atomic_write_text, read_json
from mjxrobust.logging import (
    JsonlLogger,
)
from mjxrobust.policy_rollout import ChunkSpec, make_chunk_rollout
from mjxrobust.rollout import episode_keys

# Fields that may change between a run and its resumption (``run_dir``: a run directory
# moved elsewhere resumes there; ``data.frame_cache``: the same batches either way).
RESUMABLE_CHANGES = (
    "run_dir", "train.steps", "train.max_minutes", "train.override_schedule", "eval",
    "data.frame_cache",
)  # fmt: skip


def resumable_changes(cfg: ExperimentConfig) -> tuple[str, ...]:
    """``RESUMABLE_CHANGES``, and ``policy.optim.total_steps`` with ``train.override_schedule``."""
    extra = ("policy.optim.total_steps",) if cfg.train.override_schedule else ()
    return RESUMABLE_CHANGES + extra


def prepare_run_dir(cfg: ExperimentConfig, write: bool = True) -> pathlib.Path:
    """Creates the run directory, or checks that an existing one holds the same experiment
    (``lab.rundir``), and (``write``) records the config."""
    return rundir.prepare(
        cfg.resolved_run_dir, cfg, resumable_changes(cfg), ExperimentConfig(), LEGACY_VALUES, write
    )


def check_counts(cfg: ExperimentConfig) -> None:
    """ValueError naming the first count flag out of range, before anything is written."""
    t, e, d = cfg.train, cfg.eval, cfg.data
    rundir.check_counts({
        "--train.steps": (t.steps, 1), "--train.batch-size": (t.batch_size, 1),
        "--train.chunk": (t.chunk, 1), "--train.log-every": (t.log_every, 1),
        "--train.checkpoint-every": (t.checkpoint_every, 1), "--train.keep": (t.keep, 1),
        "--train.max-minutes": (t.max_minutes, 0), "--eval.episodes": (e.episodes, 0),
        "--eval.steps": (e.steps, 0), "--eval.batch-size": (e.batch_size, 1),
        "--data.num-demos": (d.num_demos, 1), "--data.collect-demos": (d.collect_demos, 0),
        "--data.collect-steps": (d.collect_steps, 0),
    })  # fmt: skip


def check_schedule(cfg: ExperimentConfig) -> None:
    """ValueError when the run would train past ``policy.optim.total_steps``, where the cosine
    schedule's learning rate is 0, unless ``train.override_schedule`` says so."""
    p, t = cfg.policy, cfg.train
    if (
        p.optim.lr_schedule == "cosine"
        and t.steps > p.optim.total_steps
        and not t.override_schedule
    ):
        raise ValueError(
            f"--train.steps {t.steps} exceeds --policy.optim.total-steps {p.optim.total_steps}, where the "
            "cosine learning-rate schedule reaches 0, so the steps after it would not train: "
            f"pass --policy.optim.total-steps {t.steps} for a new run, or --train.override-schedule "
            "to train past the schedule's end (or, resuming a run, to give it another "
            "--policy.optim.total-steps from here on)"
        )


def demos_path(cfg: ExperimentConfig, task: str) -> pathlib.Path:
    """The task's store: ``data.demos``, or ``data.demos / task`` for a multi-task run."""
    return cfg.data.demos / task if cfg.multitask else cfg.data.demos


def collect_config(cfg: ExperimentConfig, task: str) -> collect_lib.CollectConfig:
    """How a missing store of the task is collected: ``data.collect_demos`` (0:
    ``data.num_demos``) expert episodes with the run's action noise and episode length,
    at ``demos_path``."""
    d = cfg.data
    return collect_lib.CollectConfig(
        env=task,
        episodes=d.collect_demos or d.num_demos,
        out=demos_path(cfg, task),
        # A multi-task run renders no views: each would compile one more renderer.
        views=0 if cfg.multitask else 1,
        action_noise=d.action_noise,
        steps=d.collect_steps,
        mechanics=d.mechanics,
    )


def load_demos(cfg: ExperimentConfig, task: str | None = None):
    """The first ``num_demos`` episodes of the task's store (default: the single task),
    collecting them first if asked to."""
    d, task = cfg.data, task or cfg.data.env
    path = demos_path(cfg, task)
    if not (path / "manifest.json").exists():
        if not d.collect_if_missing:
            raise ValueError(f"no demonstration store at {path}; run `python -m train.collect`")
        collect_lib.collect(collect_config(cfg, task))
    store = load_store(path, task)
    if store.num_episodes < d.num_demos:
        raise ValueError(
            f"{path} has {store.num_episodes} episodes, fewer than --data.num-demos "
            f"{d.num_demos}; collect more or lower it"
        )
    return store.select(slice(0, d.num_demos))


def _has_modes(task: str) -> bool:
    """Whether the task's env takes ``obs_mode`` and ``action_mode`` (Push-T does; the
    tabletop tasks observe everything and act in end-effector deltas)."""
    fields = {f.name for f in dataclasses.fields(registry.spec(task).config_cls)}
    return {"obs_mode", "action_mode"} <= fields


def make_env(cfg: ExperimentConfig, task: str | None = None, **overrides):
    """The task's env (default: the single task) with the policy's cameras and modes
    (``overrides``: further env config fields, e.g. Push-T's ``mechanics``)."""
    task, res = task or cfg.data.env, cfg.policy.image_size
    modes = {"obs_mode": cfg.obs_mode, "action_mode": cfg.action_mode} if _has_modes(task) else {}
    if not modes and cfg.action_mode != "delta":
        raise ValueError(
            f"{task} acts in end-effector deltas only; pass --action-mode delta "
            f"(got {cfg.action_mode!r})"
        )
    render = cfg.obs_mode != "state"
    overrides = collect_lib.env_overrides(task, cfg.data.mechanics) | overrides
    return registry.make(task, render=render, height=res, width=res, **modes, **overrides)


def check_mechanics(store, env) -> None:
    """Refuses demos made under other mechanics than the env's (Push-T's ``mechanics``;
    stores that predate the field were made by "mjx-friction")."""
    if not hasattr(env.config, "mechanics"):
        return
    made = store.config.get("env_config", {}).get("mechanics", "mjx-friction")
    if made != env.config.mechanics:
        raise ValueError(
            f"{store.path} holds demonstrations made with mechanics {made!r}, but this run's "
            f"env steps {env.config.mechanics!r}; collect them again under the env's mechanics "
            "(python -m train.collect --overwrite, or another --data.demos directory)"
        )


def task_arrays(cfg: ExperimentConfig, store, env) -> dict[str, Any]:
    """One task's device arrays ``[E, T, ...]``: ``qpos``, ``action`` in the policy's
    action space and (unless image-only) ``obs/proprio``."""
    check_mechanics(store, env)
    for key in ("qpos", "action"):
        if key not in store.steps:
            raise ValueError(
                f"{store.path} has no steps/{key}: training renders the frames from the "
                "stored states and fits the stored actions (a dataset imported from elsewhere "
                "without them cannot train here); collect demos with `python -m train.collect`"
            )
    arrays = seq_lib.to_device(store.steps, ["qpos", "action"])
    if isinstance(env, TargetActions):
        stored_mode = store.config.get("env_config", {}).get("action_mode", "absolute")
        if stored_mode != "absolute":
            raise ValueError(
                f"{store.path} holds {stored_mode!r} actions; collect demonstrations with the "
                "env's default absolute targets (python -m train.collect)"
            )
        to_action = jax.jit(jax.vmap(jax.vmap(env.action_from_target)))
        arrays["action"] = to_action(arrays["qpos"], arrays["action"])
    # Otherwise the expert acted in the env's own action space: the stored actions are it.
    if cfg.obs_mode != "image":
        if isinstance(env, ProprioFromQpos):
            # Recomputed from the stored states, so one store serves every observation mode.
            proprio = jax.jit(jax.vmap(jax.vmap(env.proprio_from_qpos)))(arrays["qpos"])
        else:
            proprio = jnp.asarray(store.steps["obs"]["proprio"])
        arrays["obs"] = {"proprio": proprio}
    return arrays


def fit_normalizers(parts: list[dict[str, Any]]) -> dict[str, Any]:
    """Action (and proprio) normalisers over every task's episodes together: the action
    space is shared, so one scale serves all tasks."""
    norms = {"action": norm_lib.fit_joint_normalizer([a["action"] for a in parts], batch_ndim=2)}
    if "obs" in parts[0]:
        norms["proprio"] = norm_lib.fit_joint_normalizer(
            [a["obs"]["proprio"] for a in parts], batch_ndim=2
        )
    return norms


def training_render_fn(env):
    """``qpos -> rgb`` of the task's cameras in its training scene."""
    variation = env.default_variation(jax.random.key(0))

    def render_fn(qpos):
        return env.render_qpos(qpos, variation).rgb

    return render_fn


def frame_cache_bytes(cfg: ExperimentConfig, parts: list[dict]) -> int:
    """Device bytes of every stored state's frames (uint8, the policy's cameras)."""
    states = sum(a["qpos"].shape[0] * a["qpos"].shape[1] for a in parts)
    return states * cfg.policy.num_cams * cfg.policy.image_size**2 * 3


def check_frame_cache_fits(cfg: ExperimentConfig, parts: list[dict], limit: int | None) -> None:
    """ValueError, before rendering anything, when the frames would take more than 80%
    of the device's memory ``limit`` (bytes; None: unknown, not checked)."""
    need = frame_cache_bytes(cfg, parts)
    if limit and need > 0.8 * limit:
        raise ValueError(
            f"--data.frame-cache needs {need / 2**30:.1f} GB of device memory for the frames, "
            f"over 80% of the device's {limit / 2**30:.1f} GB: train without it (frames "
            "rendered in the step), or with fewer --data.num-demos or a smaller "
            "--policy.image-size"
        )


# Share of an accelerator's memory the frame cache may take when ``data.frame_cache`` is
# None (decided by the device): the rest is for the model, its activations and scratch.
AUTO_FRAME_CACHE_SHARE = 0.5


def use_frame_cache(cfg: ExperimentConfig, parts: list[dict], limit: int | None) -> bool:
    """Whether to render the frames once: ``data.frame_cache`` when set; when None, on
    an accelerator whose memory ``limit`` (bytes) holds the frames in at most
    ``AUTO_FRAME_CACHE_SHARE`` of it, saying what was chosen and why."""
    if not cfg.policy.num_cams:
        return False
    if cfg.data.frame_cache is not None:
        return cfg.data.frame_cache
    need = frame_cache_bytes(cfg, parts)
    if not limit:  # a CPU: no memory figure, and no renderer bottleneck to remove
        return False
    fits = need <= AUTO_FRAME_CACHE_SHARE * limit
    print(f"frame cache {'on' if fits else 'off'} (automatic): the frames take "
          f"{need / 2**30:.1f} GB of the device's {limit / 2**30:.1f} GB"
          + ("" if fits else f", over {AUTO_FRAME_CACHE_SHARE:.0%}; frames are rendered "
             "in every step (--data.frame-cache True to force it)"))  # fmt: skip
    return fits


def with_frame_cache(cfg: ExperimentConfig, envs, parts: list[dict]) -> list[dict]:
    """With the frame cache (``use_frame_cache``), every task's arrays gain ``"rgb"``: its
    stored states' frames, rendered once; else unchanged. Says what that cost, since it
    is part of the run's startup."""
    stats = jax.devices()[0].memory_stats() or {}  # none on a CPU
    if not use_frame_cache(cfg, parts, stats.get("bytes_limit")):
        return parts
    check_frame_cache_fits(cfg, parts, stats.get("bytes_limit"))
    t0 = time.perf_counter()
    # One store after another: the renderer's scratch stays with the process's allocator
    # through training, and side by side the stores' scratch would add up.
    frames = [
        render_stored_frames(training_render_fn(e), a["qpos"])
        for e, a in zip(envs, parts, strict=True)
    ]
    jax.block_until_ready(frames)
    gb = sum(f.nbytes for f in frames) / 2**30
    print(f"frame cache: {len(frames)} store(s) rendered once, {gb:.2f} GB, "
          f"in {time.perf_counter() - t0:.1f} s")  # fmt: skip
    return [dict(a, rgb=f) for a, f in zip(parts, frames, strict=True)]


def _task_sampler(cfg: ExperimentConfig, store, env, arrays, norms, batch_size: int):
    """``key -> batch`` of one task's store: its frames gathered from ``arrays["rgb"]``
    (``with_frame_cache``) or rendered in the step by its own env."""
    p = cfg.policy
    spec = seq_lib.SequenceSpec(p.obs_horizon, p.pred_horizon, p.action_horizon)
    lowdim = {"proprio": "obs/proprio"} if "obs" in arrays else {}
    index = jnp.asarray(seq_lib.make_index(store.num_episodes, store.num_steps, spec))
    render_fn = frame_key = None
    if "rgb" in arrays:
        frame_key = "rgb"
    elif p.num_cams:
        render_fn = training_render_fn(env)
    return make_sample_batch_fn(
        arrays, index, spec, norms, batch_size, lowdim, render_fn=render_fn, frame_key=frame_key
    )


def build_data(cfg: ExperimentConfig, store, env, mesh):
    """The ``Sampler`` (its batches split over the mesh) and normalisers of one task."""
    arrays = task_arrays(cfg, store, env)
    norms = fit_normalizers([arrays])
    (arrays,) = with_frame_cache(cfg, [env], [arrays])
    sample = _task_sampler(cfg, store, env, arrays, norms, cfg.train.batch_size)
    return _on_mesh(sample, mesh), norms


def build_multitask_data(cfg: ExperimentConfig, stores, envs, mesh):
    """``build_data`` over every task: a balanced batch of ``batch_size / num_tasks`` rows
    per task (each from its own store, with ``obs["task"]``) and joint normalisers."""
    per_task = per_task_batch_size(cfg.train.batch_size, len(stores))
    parts = [task_arrays(cfg, s, e) for s, e in zip(stores, envs, strict=True)]
    norms = fit_normalizers(parts)
    parts = with_frame_cache(cfg, envs, parts)
    fns = [
        _task_sampler(cfg, s, e, a, norms, per_task)
        for s, e, a in zip(stores, envs, parts, strict=True)
    ]
    sample = make_multitask_sample_batch_fn(fns)
    return _on_mesh(sample, mesh), norms


def _on_mesh(sampler: Sampler, mesh) -> Sampler:
    """The sampler with its data on every device of the mesh and its batches split over
    the mesh's ``data`` axis."""
    fn = sampler.fn
    return Sampler(
        lambda data, key: sharding.shard_batch(fn(data, key), mesh),
        sharding.replicate(sampler.data, mesh),
    )


def resolve(cfg: ExperimentConfig) -> tuple[ExperimentConfig, list]:
    """``(cfg, envs)``: the config resolved against each task's env
    (``lab.configs.imitation.resolve``: the sizes the envs fix filled in, or checked),
    and those envs."""
    envs = [make_env(cfg, t) for t in cfg.task_names]
    for task, env in zip(cfg.task_names, envs, strict=True):
        cfg = configs.resolve(cfg, env, task)
    return cfg, envs


def train(cfg: ExperimentConfig, progress: bool = True) -> dict[str, Any]:
    """Trains (or resumes) the experiment, evaluates it and writes the report."""
    cfg.validate()
    check_counts(cfg)
    check_schedule(cfg)
    if cfg.multitask:
        per_task_batch_size(cfg.train.batch_size, len(cfg.task_names))
    cfg, envs = resolve(cfg)
    runs = cfg.seed_runs()
    run_dirs = [prepare_run_dir(c, write=False) for c in runs]
    with rundir.lock_all(run_dirs):
        results = _train(runs, run_dirs, envs, progress)
    return rundir.seeds_summary(cfg, results) if cfg.seeds else results[0]


def _train(
    cfgs: tuple[ExperimentConfig, ...], run_dirs: list[pathlib.Path], envs: list, progress: bool
) -> list[dict[str, Any]]:
    """Trains the runs ``cfgs`` (one, or the seeds of one experiment stacked on a leading
    axis and trained by one ``vmap``-ed chunk on the same data, resolved against ``envs``,
    the tasks' envs), then evaluates each."""
    done = [finished_run(d, c) for c, d in zip(cfgs, run_dirs, strict=True)]
    if all(r is not None for r in done):
        return done
    cfg = cfgs[0]
    mesh = sharding.make_mesh()
    sharding.check_divisible(cfg.train.batch_size, mesh, "--train.batch-size")
    stores = [load_demos(cfg, t) for t in cfg.task_names]
    if cfg.multitask:
        sampler, norms = build_multitask_data(cfg, stores, envs, mesh)
    else:
        sampler, norms = build_data(cfg, stores[0], envs[0], mesh)
    states, members = [], []
    for c, run_dir in zip(cfgs, run_dirs, strict=True):
        policy = dataclasses.replace(c.policy, seed=c.seed)
        state = learner.init(policy, jax.random.key(c.seed))
        prepare_run_dir(c)  # the inputs loaded: record the config
        ckpt = Checkpointer(run_dir / "checkpoints", max_to_keep=c.train.keep)
        if ckpt.latest_step is not None:
            state, _, step = ckpt.restore(state)
            ckpt.set_aside(ckpt.skipped)
            print(f"resuming {run_dir} from step {step}")
        states.append(state)
        members.append(loop.Member(c, ckpt, run_dir))
    rundir.check_same_step(run_dirs, [int(x.step) for x in states], "steps")
    stacked = len(states) > 1
    chunk_fn = learner.make_train_chunk(policy, sampler.fn, cfg.train.chunk)
    if stacked:
        state, chunk_fn = rundir.stack_seeds(states), jax.vmap(chunk_fn, in_axes=(0, None))
    else:
        state = states[0]
    state = sharding.replicate(state, mesh)
    chunk = jax.jit(chunk_fn, donate_argnums=0)
    data = sampler.data
    spec = loop_spec(cfg, norms)
    state = loop.run_loop(spec, lambda s: chunk(s, data), state, members, stacked, progress)
    results = []
    for i, m in enumerate(members):
        m.ckpt.close()
        one = rundir.seed_slice(state, i) if stacked else state
        results.append(_evaluate_run(m.cfg, m.run_dir, policy, envs, one, norms, mesh, progress))
    return results


def _evaluate_run(cfg, run_dir, policy, envs, state, norms, mesh, progress) -> dict[str, Any]:
    """Evaluates one trained run and writes its report (nothing with ``eval.episodes`` 0)."""
    policy = dataclasses.replace(policy, seed=cfg.seed)
    if cfg.eval.episodes == 0:
        return {"step": int(state.step)}
    # A run that was finished and evaluated with these settings returned above
    # (``finished_run``); here the checkpoint is new or its evaluation is.
    if cfg.multitask:
        result = evaluate_tasks(cfg, policy, envs, state.ema_params, norms, mesh, progress)
    else:
        result = evaluate(cfg, policy, envs[0], state.ema_params, norms, mesh, progress)
        for m in cfg.eval.mechanics:  # the physics variation: same policy and episodes
            env = make_env(cfg, mechanics=m)
            result.setdefault("mechanics_variation", {})[m] = evaluate(
                cfg, policy, env, state.ema_params, norms, mesh, progress
            )
    result["train_steps"] = int(state.step)
    result["eval_config"] = rundir.as_json(cfg)["eval"]
    write_report(run_dir, cfg, result)
    return result


def finished_run(run_dir: pathlib.Path, cfg: ExperimentConfig) -> dict[str, Any] | None:
    """The run's ``eval.json`` when its latest checkpoint has trained all ``train.steps``
    and that file evaluated it with ``cfg.eval``: re-running a finished command then
    loads no demonstrations and builds no model. Else None."""
    ckpt = Checkpointer(run_dir / "checkpoints", max_to_keep=cfg.train.keep)
    step = ckpt.latest_step
    ckpt.close()
    if step is None or step < cfg.train.steps or cfg.eval.episodes == 0:
        return None
    previous = finished_evaluation(run_dir, cfg, step)
    if previous is not None:
        eval_json = run_dir / "eval.json"
        print(f"{run_dir} is finished: {eval_json} holds step {step} with these --eval settings")
        if not (run_dir / "report.md").exists():
            write_report(run_dir, cfg, previous)
    return previous


def finished_evaluation(
    run_dir: pathlib.Path, cfg: ExperimentConfig, step: int
) -> dict[str, Any] | None:
    """The run's ``eval.json`` if it evaluated training step ``step`` with ``cfg.eval``
    (re-running a finished command then costs no evaluation), else None."""
    path = run_dir / "eval.json"
    if not path.exists():
        return None
    try:
        result = read_json(path)
    except ValueError as err:
        print(f"warning: {err}: evaluating again")
        return None
    same = (
        result.get("train_steps") == step
        and result.get("eval_config") == rundir.as_json(cfg)["eval"]
        # Coverage of an earlier method (no "coverage" field: the 2.5 mm grid) is redone.
        and ("final_coverage" not in result or result.get("coverage") == COVERAGE_METHOD)
    )
    return result if same else None


def loop_spec(cfg: ExperimentConfig, norms) -> loop.LoopSpec:
    """The host loop of an imitation run: it counts learner steps and logs the chunk's
    metrics with the training throughput (samples/s), its checkpoints keep the
    normaliser stats beside the train state."""
    t = cfg.train

    def row(metrics, rate):  # rate: learner steps per second, from the second chunk on
        if rate is None:
            return metrics
        return dict(metrics, **{"train/samples_per_s": rate * t.batch_size})

    return loop.LoopSpec(
        name=cfg.name, total=t.steps, unit="step", log_every=t.log_every,
        checkpoint_every=t.checkpoint_every, max_minutes=t.max_minutes,
        count=lambda state: int(state.step), row=row,
        extra={"normalizers": norm_lib.to_dict(norms)},
    )  # fmt: skip


def make_act_fn(policy, params, norms, obs_mode: str, task: int | None = None):
    """``act_fn(obs_history, key) -> actions [H, Da]`` in env units, for one env; a
    multi-task policy is told the task index ``task``."""
    if (policy.num_tasks > 0) != (task is not None):
        raise ValueError(
            f"a policy of {policy.num_tasks} tasks needs a task index (and a single-task one "
            f"none); got task={task}"
        )
    if task is not None and not 0 <= task < policy.num_tasks:
        raise ValueError(f"task index {task} is outside the policy's {policy.num_tasks} tasks")

    def act_fn(history, key):
        obs = {"rgb": history["rgb"][None]} if "rgb" in history else {}
        if obs_mode != "image":
            obs["proprio"] = norm_lib.normalize(norms["proprio"], history["proprio"])[None]
        if task is not None:
            obs["task"] = jnp.full((1,), task, jnp.int32)
        chunk = learner.act(policy, params, obs, key)[0]
        return norm_lib.unnormalize(norms["action"], chunk)

    return act_fn


def evaluate(
    cfg, policy, env, params, norms, mesh, progress: bool, task: str | None = None
) -> dict[str, Any]:
    """Success, coverage and STL metrics over ``cfg.eval.episodes`` eval-split episodes
    of one task (default: the single task; a multi-task policy is told its index)."""
    del progress
    name = task or cfg.data.env
    index = cfg.task_names.index(name) if cfg.multitask else None
    steps = cfg.eval.steps or env.config.episode_steps
    spec = ChunkSpec(policy.obs_horizon, policy.pred_horizon, policy.action_horizon)

    def run_episodes(params, keys):  # params an argument: a closure would compile them in
        act_fn = make_act_fn(policy, params, norms, cfg.obs_mode, index)
        return make_chunk_rollout(env, act_fn, spec, steps)(keys)

    rollout = jax.jit(run_episodes)
    batch = min(cfg.eval.batch_size, cfg.eval.episodes)
    sharding.check_divisible(batch, mesh, "--eval.batch-size")
    parts, t0 = [], time.perf_counter()
    for first in range(0, cfg.eval.episodes, batch):
        keys = sharding.shard_batch(episode_keys(cfg.seed, "eval", first, batch), mesh)
        _, final, records = rollout(params, keys)
        records = jax.tree.map(lambda x: np.swapaxes(np.asarray(x), 0, 1), records)
        parts.append(collect_lib.episode_summary(name, records, final))
    seconds = time.perf_counter() - t0
    ep = {k: np.concatenate([p[k] for p in parts])[: cfg.eval.episodes] for k in parts[0]}
    summary = collect_lib.summarize_episodes(ep)
    if env.coverage_method is not None:  # how the coverage was computed
        summary["coverage"] = env.coverage_method
    summary.update(
        episodes=int(cfg.eval.episodes),
        steps_per_episode=steps,
        eval_seconds=seconds,
        episodes_per_second=cfg.eval.episodes / seconds,
        device=jax.devices()[0].device_kind,
        num_devices=jax.device_count(),
    )
    if hasattr(env.config, "mechanics"):
        summary["mechanics"] = env.config.mechanics
    return summary


def mean_over_tasks(per_task: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """The unweighted mean of every task's success, coverage and STL metrics (DisDP
    Tables 1-3's average column); coverage only when every task reports one."""
    results = list(per_task.values())
    out = {
        k: float(np.mean([r[k] for r in results]))
        for k in ("success_rate", "success_ever_rate", *metrics_lib.COVERAGE_KEYS)
        if all(k in r for r in results)
    }
    out["stl"] = {k: float(np.mean([r["stl"][k] for r in results])) for k in results[0]["stl"]}
    return out


def evaluate_tasks(cfg, policy, envs, params, norms, mesh, progress: bool) -> dict[str, Any]:
    """``evaluate`` on every task of a multi-task run (each task's own env and episodes,
    its index fed to the policy): ``{"tasks": {task: result}, "mean": ..., ...}``."""
    per_task = {
        t: evaluate(cfg, policy, env, params, norms, mesh, progress, task=t)
        for t, env in zip(cfg.task_names, envs, strict=True)
    }
    first = next(iter(per_task.values()))
    seconds = sum(r["eval_seconds"] for r in per_task.values())
    return {
        "tasks": per_task,
        "mean": mean_over_tasks(per_task),
        "episodes": first["episodes"],
        "steps_per_episode": first["steps_per_episode"],
        "eval_seconds": seconds,
        "episodes_per_second": first["episodes"] * len(per_task) / seconds,
        "device": first["device"],
        "num_devices": first["num_devices"],
    }


def _metric_rows(result: dict[str, Any], task: str = "") -> list[tuple[str, str]]:
    """(metric, value) rows of one result: success (named by the task's rule where
    another sits beside it), the coverage figures when present, STL."""
    rule = registry.spec(task).success_rule if task in registry.TASKS else ""
    name = f"success ({rule}, end of episode)" if rule else "success"
    rows = [(name, f"{result['success_rate']:.3f}")]
    rows += [(label, f"{result[k]:.3f}") for k, label in collect_lib.COVERAGE_LABELS.items()
             if k in result]  # fmt: skip
    return rows + [(k, f"{result['stl'][k]:.3f}") for k in ("mu1", "mu2t", "mu2r", "mu3")]


def _multitask_table(result: dict[str, Any]) -> list[str]:
    """Rows = metrics, columns = tasks and their mean."""
    columns = {**result["tasks"], "mean": result["mean"]}
    cells = {name: dict(_metric_rows(r)) for name, r in columns.items()}
    metrics = [m for m, _ in _metric_rows(result["mean"])]
    lines = ["| metric | " + " | ".join(columns) + " |", "| --- |" + " --- |" * len(columns)]
    for m in metrics:
        lines.append(f"| {m} | " + " | ".join(cells[c].get(m, "n/a") for c in columns) + " |")
    return lines


def write_report(run_dir: pathlib.Path, cfg: ExperimentConfig, result: dict[str, Any]) -> None:
    """``report.md`` and then ``eval.json`` (the mark of a finished run), each written
    atomically (a multi-task run: one column per task and their mean)."""
    rows = jsonl_rate(run_dir)
    if cfg.multitask:
        atomic_write_text(run_dir / "report.md", "\n".join(_multitask_report(cfg, result, rows)))
        atomic_write_json(run_dir / "eval.json", result)
        return
    lines = [
        f"# {cfg.name}",
        "",
        f"{cfg.policy.kind} policy, {cfg.obs_mode} observations, {cfg.action_mode} actions, "
        f"{cfg.data.num_demos} demos, {result['train_steps']} steps of batch {cfg.train.batch_size} "
        f"({_rate_text(rows)}) on {result['device']}.",
        "",
        f"Evaluation: {result['episodes']} episodes of {result['steps_per_episode']} steps "
        f"({result['episodes_per_second']:.3g} episodes/s).",
        "",
        "| metric | value |",
        "| --- | --- |",
        *(f"| {m} | {v} |" for m, v in _metric_rows(result, cfg.data.env)),
        "",
        *_mechanics_table(result),
    ]
    atomic_write_text(run_dir / "report.md", "\n".join(lines))
    atomic_write_json(run_dir / "eval.json", result)


def _mechanics_table(result: dict[str, Any]) -> list[str]:
    """The robustness table of ``--eval.mechanics``: rows = metrics, columns = the nominal
    mechanics and each variation (empty without variations)."""
    variations = result.get("mechanics_variation", {})
    if not variations:
        return []
    columns = {f"{result.get('mechanics', 'nominal')} (nominal)": result, **variations}
    cells = {name: dict(_metric_rows(r)) for name, r in columns.items()}
    lines = [
        "Robustness to the mechanics (physics variation): the same policy and episodes, "
        "stepped by other mechanics.",
        "",
        "| metric | " + " | ".join(columns) + " |",
        "| --- |" + " --- |" * len(columns),
    ]
    for m, _ in _metric_rows(result):
        lines.append(f"| {m} | " + " | ".join(cells[c].get(m, "n/a") for c in columns) + " |")
    return lines + [""]


def _multitask_report(cfg: ExperimentConfig, result: dict[str, Any], rate: float) -> list[str]:
    return [
        f"# {cfg.name}",
        "",
        f"{cfg.policy.kind} policy over {len(cfg.task_names)} tasks, {cfg.obs_mode} "
        f"observations, {cfg.data.num_demos} demos per task, {result['train_steps']} steps "
        f"of batch {cfg.train.batch_size} ({_rate_text(rate)}) on {result['device']}.",
        "",
        f"Evaluation: {result['episodes']} episodes of {result['steps_per_episode']} steps "
        f"per task ({result['episodes_per_second']:.3g} episodes/s).",
        "",
        *_multitask_table(result),
        "",
    ]


def _rate_text(rate: float) -> str:
    if rate != rate:  # NaN: a single jitted chunk, whose time is mostly its compile
        return "throughput not measured: one training chunk"
    return f"{rate:.0f} samples/s at the end"


def jsonl_rate(run_dir: pathlib.Path) -> float:
    """The last logged training throughput (samples/s), or NaN."""
    rows = JsonlLogger(run_dir / "metrics.jsonl").read()
    rates = [r["train/samples_per_s"] for r in rows if "train/samples_per_s" in r]
    return float(rates[-1]) if rates else float("nan")
