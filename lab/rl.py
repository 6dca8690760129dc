"""SAC-family experiments on PCB insertion (``python -m train.rl PRESET``): the
curriculum, the training run, model families, evaluation, report and loading.

The run directory holds ``config.json``, ``metrics.jsonl``, TensorBoard events
(``tb/``), orbax checkpoints of the whole run state (agent, environments,
counters, key and, unless too large, the replay buffer; ``--train.save-buffer``),
``eval.json`` and ``report.md``. Re-running the same command resumes from the
latest checkpoint; with the buffer saved the resumed run is the uninterrupted one.

Training is ``mjxrobust.agents.rl``'s synchronous collect + update step over E
environments, one ``lax.scan`` of ``train.chunk`` steps per jitted call; the
only addition is the start-height curriculum (``start_height``), passed to every
reset through ``StartHeight``. The final evaluation runs every episode of a
batch as one jitted rollout (deterministic actions, PAD's test-time adaptation
for ``objective="pad"``) and reports success rate, mean insertion time (of the
successful episodes, seconds) and return.
"""

from __future__ import annotations

import copy
import dataclasses
import functools
import math
import pathlib
import time
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from brax.envs.base import Env, State, Wrapper

from envs import registry
from envs.insertion import env as insertion_env
from envs.insertion import variants
from envs.insertion.env import InsertionConfig
from lab import loop, rundir
from lab.configs.rl import LEGACY_VALUES, ExperimentConfig
from mjxrobust.agents import rl
from mjxrobust.agents.rl import learner
from mjxrobust.checkpoint import Checkpointer, abstract_state
from mjxrobust.fileio import atomic_write_json, atomic_write_text
from mjxrobust.logging import (
    JsonlLogger,
)
from mjxrobust.rollout import episode_keys

# Fields that may change between a run and its resumption (``run_dir``: a run directory
# moved elsewhere resumes there).
RESUMABLE_CHANGES = ("run_dir", "train.env_steps", "train.max_minutes", "eval")
FAST_COMPILE = {"xla_backend_optimization_level": 0}
TASK = "insertion"


# -- run directory ---------------------------------------------------------------------


def prepare_run_dir(cfg: ExperimentConfig, write: bool = True) -> pathlib.Path:
    """Creates the run directory, or checks that an existing one holds the same experiment
    (``lab.rundir``), and (``write``) records the config."""
    return rundir.prepare(
        cfg.resolved_run_dir, cfg, RESUMABLE_CHANGES, ExperimentConfig(), LEGACY_VALUES, write
    )


def check_counts(cfg: ExperimentConfig) -> None:
    """ValueError naming the first count flag out of range, before anything is written."""
    t, e = cfg.train, cfg.eval
    rundir.check_counts({
        "--train.env-steps": (t.env_steps, 1), "--train.chunk": (t.chunk, 1),
        "--train.log-every": (t.log_every, 1), "--train.checkpoint-every": (t.checkpoint_every, 1),
        "--train.keep": (t.keep, 1), "--train.max-minutes": (t.max_minutes, 0),
        "--eval.episodes": (e.episodes, 0), "--eval.steps": (e.steps, 0),
        "--eval.batch-size": (e.batch_size, 1),
    })  # fmt: skip


def load_config(run_dir: str | pathlib.Path) -> ExperimentConfig:
    """The ``ExperimentConfig`` of a run directory's ``config.json``."""
    cfg, _ = rundir.load_config(run_dir, ExperimentConfig, LEGACY_VALUES, kind="rl")
    return cfg.validate()


# -- env, curriculum and training chunk --------------------------------------------------


def make_env(cfg: ExperimentConfig, **overrides: Any) -> Env:
    """The insertion env of the experiment, with ``InsertionConfig`` fields overridden."""
    return registry.make(TASK, **{**dataclasses.asdict(cfg.env), **overrides})


def agent_config(cfg: ExperimentConfig) -> rl.SACConfig:
    """The agent config with the experiment's seed."""
    return dataclasses.replace(cfg.agent, seed=cfg.seed).validate()


def start_height(cfg: ExperimentConfig, env_steps: Any) -> Any:
    """Curriculum height (metres) after ``env_steps`` collected env steps (numpy or traced).

    ``start + (end - start) * min(t / T, 1)`` with ``T = curriculum.env_steps`` (or
    ``train.env_steps``); ``env.start_height`` throughout when the curriculum is off.
    """
    c = cfg.curriculum
    if not c.enabled:
        return jnp.float32(cfg.env.start_height) + 0.0 * env_steps
    horizon = c.env_steps or cfg.train.env_steps
    frac = jnp.minimum(jnp.asarray(env_steps, jnp.float32) / horizon, 1.0)
    return c.start + (c.end - c.start) * frac


class StartHeight(Wrapper):
    """Resets the insertion env with its lead tips ``height`` metres above the board."""

    def __init__(self, env: Env, height: jax.Array):
        super().__init__(env)
        self.height = height

    def reset(self, rng: jax.Array) -> State:
        return self.env.reset_at(rng, self.height)


def make_chunk(env: Env, cfg: ExperimentConfig) -> Callable:
    """``chunk(run) -> (run, metrics)``: ``train.chunk`` train steps in one ``lax.scan``.

    Like ``rl.make_train_chunk`` but every step's resets start at the curriculum
    height of ``run.env_steps``. Metrics: means of ``train/...`` over the updating
    steps, ``collect/episode_return`` (absent if no episode ended),
    ``collect/episodes``, ``collect/env_steps`` and ``collect/start_height``.
    """
    agent_cfg = agent_config(cfg)

    def train_body(run: rl.RunState, _):
        height = start_height(cfg, run.env_steps)
        run, m = rl.make_train_step(StartHeight(env, height), agent_cfg)(run, None)
        return run, dict(m, **{"collect/start_height": height})

    def chunk(run: rl.RunState):
        run, m = jax.lax.scan(train_body, run, length=cfg.train.chunk)
        updating = m.pop("collect/updating")
        weight = updating / jnp.maximum(jnp.sum(updating), 1.0)
        out = {k: jnp.sum(v * weight) for k, v in m.items() if k.startswith("train/")}
        out["collect/episodes"] = jnp.sum(m["collect/episodes"])
        out["collect/episode_return_sum"] = jnp.sum(m["collect/episode_return_sum"])
        out["collect/env_steps"] = m["collect/env_steps"][-1]
        out["collect/start_height"] = m["collect/start_height"][-1]
        out["collect/updating"] = jnp.max(updating)
        return run, out

    return chunk


def compile_for(
    fn: Callable, cfg: ExperimentConfig, *args, donate_argnums=(), fast: bool = True
) -> Callable:
    """``jit(fn)`` compiled for ``args``, at XLA's optimisation level 0 when
    ``train.fast_compile`` (and ``fast``)."""
    lowered = jax.jit(fn, donate_argnums=donate_argnums).lower(*args)
    return lowered.compile(FAST_COMPILE if cfg.train.fast_compile and fast else None)


def abstract_run_state(env: Env, cfg: ExperimentConfig) -> rl.RunState:
    """The run state's structure, shapes and dtypes without running ``init`` (typed keys
    concrete, as the checkpointer needs them)."""
    return abstract_state(lambda key: rl.init_run_state(env, agent_config(cfg), key))


def buffer_bytes(run: Any) -> int:
    """Bytes of the replay buffer's arrays (shapes suffice: works on abstract states)."""
    leaves = jax.tree.leaves(run.buffer)
    return int(sum(math.prod(x.shape) * np.dtype(x.dtype).itemsize for x in leaves))


def keeps_buffer(cfg: ExperimentConfig, run: Any) -> bool:
    """Whether checkpoints hold the replay buffer (``train.save_buffer``)."""
    mode = cfg.train.save_buffer
    if mode != "auto":
        return mode == "always"
    return buffer_bytes(run) <= cfg.train.buffer_limit_gb * 2**30


def strong_types(tree: Any) -> Any:
    """Leaves without JAX's weak types: a fresh and a restored run state (orbax restores
    strong types) then lower to one program, so resuming hits the compilation cache."""

    def strong(x):
        if jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key) or not x.weak_type:
            return x
        return jnp.asarray(x, dtype=x.dtype)

    return jax.tree.map(strong, tree)


def _size(x: Any) -> int:
    return math.prod(x.shape)


def saved_state(run: Any, with_buffer: bool) -> Any:
    """What a checkpoint holds: the run state without zero-size arrays (orbax cannot
    write them; MJX data has some, e.g. ``act``) and, unless ``with_buffer``, the buffer."""
    run = run if with_buffer else run.replace(buffer=None)
    return jax.tree.map(lambda x: None if _size(x) == 0 else x, run)


def restore_run(ckpt: Checkpointer, abstract: rl.RunState, with_buffer: bool, step=None):
    """Restores a run state written from ``saved_state``: zero-size arrays and (without
    ``with_buffer``) the buffer come back as zeros, an empty buffer. Returns
    ``(run, extra, step)``."""
    restored, extra, step = ckpt.restore(saved_state(abstract, with_buffer), step)
    if not with_buffer:
        restored = restored.replace(buffer=jax.tree.map(lambda _: None, abstract.buffer))

    def fill(a, r):
        return jnp.zeros(a.shape, a.dtype) if r is None else r

    run = jax.tree.map(fill, abstract, restored, is_leaf=lambda x: x is None)
    return run, extra, step


# -- training loop -----------------------------------------------------------------------


def train(cfg: ExperimentConfig, progress: bool = True) -> dict[str, Any]:
    """Trains (or resumes) the experiment, evaluates it and writes the report; with
    ``--seeds``, every seed side by side in one program (``ExperimentConfig.seeds``)."""
    cfg.validate()
    check_counts(cfg)
    runs = cfg.seed_runs()
    run_dirs = [prepare_run_dir(c, write=False) for c in runs]
    with rundir.lock_all(run_dirs):
        results = _train(runs, run_dirs, progress)
    if not cfg.seeds:
        return results[0]
    return rundir.seeds_summary(cfg, results)


def _train(
    cfgs: tuple[ExperimentConfig, ...], run_dirs: list[pathlib.Path], progress: bool
) -> list[dict[str, Any]]:
    """Trains the runs ``cfgs`` (one, or the seeds of one experiment, stacked on a
    leading axis and trained by one ``vmap``-ed chunk), then evaluates each."""
    cfg = cfgs[0]
    env = make_env(cfg)
    agent_cfg = agent_config(cfg)
    abstract = abstract_run_state(env, cfg)
    keep_buffer = keeps_buffer(cfg, abstract)
    init = None
    runs, ckpts = [], []
    for c, run_dir in zip(cfgs, run_dirs, strict=True):
        prepare_run_dir(c)  # the inputs built: record the config
        ckpt = Checkpointer(run_dir / "checkpoints", max_to_keep=c.train.keep)
        if ckpt.latest_step is not None:
            run, _, step = restore_run(ckpt, abstract, keep_buffer)
            ckpt.set_aside(ckpt.skipped)
            print(f"resuming {run_dir} from env step {step}")
        else:
            if init is None:
                init = compile_for(
                    lambda k: rl.init_run_state(env, agent_cfg, k), cfg, jax.random.key(0)
                )
            run = strong_types(init(jax.random.key(c.seed)))
        runs.append(run)
        ckpts.append(ckpt)
    rundir.check_same_step(run_dirs, [int(x.env_steps) for x in runs], "env steps")
    stacked = len(runs) > 1
    chunk_fn = make_chunk(env, cfg)
    if stacked:
        run = rundir.stack_seeds(runs)
        chunk_fn = jax.vmap(chunk_fn)
    else:
        run = runs[0]
    # XLA:CPU's backend at optimisation level 0 (``train.fast_compile``) miscompiles the
    # vmapped chunk: one seed's parameters turn NaN after a few chunks (jaxlib 0.10.2,
    # ``tests/test_train_rl.py``), so side-by-side seeds compile at the default level.
    chunk = compile_for(chunk_fn, cfg, run, donate_argnums=0, fast=not stacked)
    members = [loop.Member(c, k, d) for c, k, d in zip(cfgs, ckpts, run_dirs, strict=True)]
    run = loop.run_loop(loop_spec(cfg, keep_buffer), chunk, run, members, stacked, progress)
    results = []
    for i, m in enumerate(members):
        m.ckpt.close()
        one = rundir.seed_slice(run, i) if stacked else run
        steps = int(one.env_steps)
        if m.cfg.eval.episodes == 0:
            results.append({"env_steps": steps, "updates": int(one.agent.step)})
            continue
        result = evaluate(m.cfg, env, one.agent, progress)
        result.update(env_steps=steps, updates=int(one.agent.step), buffer_saved=keep_buffer)
        write_report(m.run_dir, m.cfg, result)
        results.append(result)
    return results


def _chunk_metrics(metrics: dict[str, Any], rate: float | None) -> dict[str, float]:
    """Host-side chunk metrics: the mean return of the finished episodes (dropped when none)."""
    m = {k: float(v) for k, v in jax.device_get(metrics).items()}
    episodes, total = m.pop("collect/episodes"), m.pop("collect/episode_return_sum")
    if episodes > 0:
        m["collect/episode_return"] = total / episodes
    m["collect/episodes"] = episodes
    if not m.pop("collect/updating"):  # before learning_starts the update metrics are zeros
        m = {k: v for k, v in m.items() if not k.startswith("train/")}
    if rate is not None:
        m["train/env_steps_per_s"] = rate
    return m


def loop_spec(cfg: ExperimentConfig, keep_buffer: bool) -> loop.LoopSpec:
    """The host loop of an RL run: it counts collected env steps and logs the chunk's
    metrics (``_chunk_metrics``) with the collection rate (env steps/s); its checkpoints
    hold ``saved_state``."""
    t = cfg.train
    return loop.LoopSpec(
        name=cfg.name, total=t.env_steps, unit="env step", log_every=t.log_every,
        checkpoint_every=t.checkpoint_every, max_minutes=t.max_minutes,
        count=lambda run: int(run.env_steps), row=_chunk_metrics,
        saved=lambda run: saved_state(run, keep_buffer),
        extra={"buffer_saved": keep_buffer, "name": cfg.name},
    )  # fmt: skip


# -- evaluation --------------------------------------------------------------------------


def family(config: InsertionConfig) -> tuple[InsertionConfig, ...]:
    """The variants whose models share ``config``'s structure: the layouts of its part, or
    the blocks with its peg grid (in that order)."""
    if config.block:
        grid = (variants.BLOCKS[config.block].rows, variants.BLOCKS[config.block].cols)
        same = [b for b, o in variants.BLOCKS.items() if (o.rows, o.cols) == grid]
        return tuple(dataclasses.replace(config, block=b) for b in same)
    return tuple(dataclasses.replace(config, layout=lo) for lo in variants.LAYOUTS)


@functools.lru_cache(maxsize=32)
def family_model(config: InsertionConfig) -> Any:
    """``config``'s MJX model as a member of its ``family`` stack (``stack_models``: the
    static collision bounds are the family's largest, which only widens the broad phase), so
    every variant of a family is one argument type of one compiled evaluation."""
    members = family(config)
    stacked, axes = insertion_env.stack_models(list(members))
    j = members.index(config)
    return jax.tree.map(
        lambda a, s: s if a is None else s[j], axes, stacked, is_leaf=lambda x: x is None
    )


def with_model(env: Env, model: Any) -> Env:
    """A shallow copy of the insertion env stepping the MJX model ``model`` (e.g. a traced
    argument, so one compiled rollout serves several variants of one structure)."""
    out = copy.copy(env)
    out.model = model
    return out


def make_episode_eval(env: Env, num_steps: int, pad_adaptation: bool = False) -> Callable:
    """``fn(agent, sys, keys [E]) -> per-episode results [E]``: one episode per key.

    Deterministic actions; an episode ends at its first ``done`` (success or failure)
    or after ``num_steps``. With ``pad_adaptation`` the encoder adapts after every
    step on the E transitions (``learner.pad_adapt``), as ``rl.make_evaluate`` does.

    Results: ``success`` (bool), ``success_step`` (steps until success, -1 if never),
    ``insertion_time`` (seconds until success, NaN if never), ``episode_return``,
    ``left_workspace`` and ``force_exceeded`` (bool, the failure that ended it).
    """
    dt = float(env.config.control_dt)

    def fn(agent: learner.TrainState, sys: Any, keys: jax.Array) -> dict[str, jax.Array]:
        e = with_model(env, sys)
        state = jax.vmap(e.reset)(keys)
        pad_state = learner.init_pad_adaptation(agent) if pad_adaptation else None
        n = keys.shape[0]
        key_steps = jax.random.fold_in(keys[0], 1)

        def eval_body(carry, t):
            agent, pad_state, state, alive, ret, first, fail = carry
            obs = rl.as_obs_dict(state.obs)
            action = learner.act(agent, obs, jax.random.fold_in(key_steps, t), deterministic=True)
            nxt = jax.vmap(e.step)(state, action)
            ret = ret + alive * nxt.reward
            hit = (alive > 0) & (nxt.metrics["success"] > 0)
            first = jnp.where(hit & (first < 0), t + 1, first)
            fail = jnp.where(
                alive[:, None] > 0,
                jnp.stack([nxt.metrics["left_workspace"], nxt.metrics["force_exceeded"]], -1),
                fail,
            )
            alive = alive * (1.0 - (nxt.done > 0))
            if pad_adaptation:
                agent, pad_state, _ = learner.pad_adapt(
                    agent,
                    pad_state,
                    obs,
                    action,
                    rl.as_obs_dict(nxt.obs),
                    jax.random.fold_in(key_steps, t),
                )
            return (agent, pad_state, nxt, alive, ret, first, fail), None

        init = (agent, pad_state, state, jnp.ones(n), jnp.zeros(n),
                jnp.full((n,), -1, jnp.int32), jnp.zeros((n, 2)))  # fmt: skip
        carry, _ = jax.lax.scan(eval_body, init, jnp.arange(num_steps, dtype=jnp.int32))
        _, _, _, _, ret, first, fail = carry
        return {
            "success": first >= 0,
            "success_step": first,
            "insertion_time": jnp.where(first >= 0, first * dt, jnp.nan),
            "episode_return": ret,
            "left_workspace": fail[:, 0] > 0,
            "force_exceeded": fail[:, 1] > 0,
        }

    return fn


def eval_steps(cfg: ExperimentConfig) -> int:
    """Env steps per evaluation episode."""
    return cfg.eval.steps or cfg.agent.replay.episode_length


def uses_pad(cfg: ExperimentConfig) -> bool:
    """Whether evaluation adapts the encoder (PAD agents with ``eval.pad_adaptation``)."""
    return cfg.agent.objective == "pad" and cfg.eval.pad_adaptation


def run_episodes(fn: Callable, agent, sys, seed: int, episodes: int, batch: int) -> dict:
    """Per-episode results [episodes] of eval-split episodes ``0..episodes-1`` of ``seed``,
    in calls of ``batch`` episodes (the last one padded, its extra results dropped)."""
    parts = []
    for first in range(0, episodes, batch):
        count = min(batch, episodes - first)
        keys = episode_keys(seed, "eval", first, batch)  # padded: same shape every call
        out = fn(agent, sys, keys)
        parts.append({k: np.asarray(v)[:count] for k, v in out.items()})
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


def summarize(ep: dict[str, np.ndarray]) -> dict[str, Any]:
    """Success rate, mean insertion time over the successes (None if none), return stats."""
    times = ep["insertion_time"][ep["success"]]
    return {
        "episodes": int(len(ep["success"])),
        "success_rate": float(np.mean(ep["success"])),
        "mean_insertion_time_s": float(np.mean(times)) if times.size else None,
        "std_insertion_time_s": float(np.std(times)) if times.size else None,
        "episode_return": float(np.mean(ep["episode_return"])),
        "episode_return_std": float(np.std(ep["episode_return"])),
        "left_workspace_rate": float(np.mean(ep["left_workspace"])),
        "force_exceeded_rate": float(np.mean(ep["force_exceeded"])),
    }


def evaluate(cfg: ExperimentConfig, env: Env, agent, progress: bool = True) -> dict[str, Any]:
    """The final evaluation: ``eval.episodes`` episodes at ``env.start_height``."""
    batch = min(cfg.eval.batch_size, cfg.eval.episodes)
    fn = make_episode_eval(env, eval_steps(cfg), uses_pad(cfg))
    keys = episode_keys(cfg.seed, "eval", 0, batch)
    t0 = time.perf_counter()
    model = family_model(env.config)  # the program eval.rl_robustness compiles too
    compiled = compile_for(fn, cfg, agent, model, keys)
    compile_s = time.perf_counter() - t0
    ep = run_episodes(compiled, agent, model, cfg.seed, cfg.eval.episodes, batch)
    seconds = time.perf_counter() - t0 - compile_s
    out = summarize(ep)
    out.update(
        steps_per_episode=eval_steps(cfg),
        control_dt=float(env.config.control_dt),
        start_height=float(env.config.start_height),
        pad_adaptation=uses_pad(cfg),
        compile_seconds=compile_s,
        episodes_per_second=cfg.eval.episodes / max(seconds, 1e-9),
        device=jax.devices()[0].device_kind,
    )
    if progress:
        print(f"evaluation: success {out['success_rate']:.2f} over {out['episodes']} episodes")
    return out


def _fmt(x: float | None, spec: str = ".2f") -> str:
    return "n/a" if x is None else format(x, spec)


def write_report(run_dir: pathlib.Path, cfg: ExperimentConfig, result: dict[str, Any]) -> None:
    """A short ``report.md``, then ``eval.json``, each written atomically."""
    a, e = cfg.agent, cfg.env
    rows = JsonlLogger(run_dir / "metrics.jsonl").read()
    rates = [r["train/env_steps_per_s"] for r in rows if "train/env_steps_per_s" in r]
    rate = f"{rates[-1]:.0f} env steps/s at the end" if rates else "throughput not measured"
    obs = ("cameras " + f"{e.height}x{e.width} + " if a.uses_images else "") + ", ".join(
        a.state_keys
    )
    fusion = a.encoder.fusion + (f", state {a.encoder.state_fusion}" if a.state_keys else "")
    lines = [
        f"# {cfg.name}",
        "",
        f"Objective {a.objective} ({fusion}{', symlog' if a.encoder.symlog else ''}) on insertion "
        f"part {e.part}, layout {e.layout}, block {e.block}; observations: {obs}. "
        f"{result['env_steps']} env steps, {result['updates']} updates ({rate}) on "
        f"{result['device']}; start height {cfg.curriculum.start * 1e3:g} -> "
        f"{cfg.curriculum.end * 1e3:g} mm.",
        "",
        f"Evaluation: {result['episodes']} episodes of up to {result['steps_per_episode']} steps "
        f"from {result['start_height'] * 1e3:g} mm"
        f"{', PAD adaptation' if result['pad_adaptation'] else ''}.",
        "",
        "| metric | value |",
        "| --- | --- |",
        f"| success rate [%] | {100 * result['success_rate']:.0f} |",
        f"| mean insertion time [s] | {_fmt(result['mean_insertion_time_s'])} |",
        f"| return | {result['episode_return']:.2f} ± {result['episode_return_std']:.2f} |",
        f"| left workspace [%] | {100 * result['left_workspace_rate']:.0f} |",
        f"| force limit exceeded [%] | {100 * result['force_exceeded_rate']:.0f} |",
        "",
    ]
    atomic_write_text(run_dir / "report.md", "\n".join(lines))
    atomic_write_json(run_dir / "eval.json", result)


# -- loading a trained run ---------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class LoadedAgent:
    """A trained RL run, ready to evaluate (``lab.load_policy``).

    Attributes:
      run_dir: the run directory.
      name: a short label (the directory's name).
      config: the experiment config of ``config.json``.
      agent: the agent ``TrainState`` of the checkpoint.
      step: the checkpoint's env step.
      defaulted: config fields absent from ``config.json`` (older runs) that got
        a legacy value or today's default.
    """

    run_dir: pathlib.Path
    name: str
    config: ExperimentConfig
    agent: Any
    step: int
    defaulted: tuple[str, ...] = ()
    kind: str = "rl"

    def make_env(self) -> Env:
        """The run's insertion env."""
        return make_env(self.config)

    def act_fn(self) -> Callable:
        """``act_fn(obs, key) -> actions [E, Da]``: deterministic actions of a batch of
        env observations (``State.obs``), as evaluation takes them."""
        agent = self.agent
        return lambda obs, key: learner.act(agent, rl.as_obs_dict(obs), key, deterministic=True)


def load(run_dir: str | pathlib.Path, step: int | None = None) -> LoadedAgent:
    """The run's latest (or given) checkpoint as a ``LoadedAgent``."""
    cfg, defaulted = rundir.load_config(run_dir, ExperimentConfig, LEGACY_VALUES, kind="rl")
    cfg.validate()
    env = make_env(cfg)
    ckpt = Checkpointer(pathlib.Path(run_dir) / "checkpoints")
    try:
        if ckpt.latest_step is None:
            raise ValueError(f"{run_dir}/checkpoints holds no checkpoint; train the run first")
        if step is not None and step not in ckpt.all_steps:
            raise ValueError(f"{run_dir} has no checkpoint {step}; steps: {ckpt.all_steps}")
        abstract = abstract_run_state(env, cfg)
        run, _, step = restore_run(ckpt, abstract, keeps_buffer(cfg, abstract), step)
    finally:
        ckpt.close()
    path = pathlib.Path(run_dir)
    return LoadedAgent(path, path.resolve().name, cfg, run.agent, int(step), defaulted)


def load_agent(run_dir: str | pathlib.Path, step: int | None = None):
    """``(config, agent TrainState, env step)`` of a run's latest (or given) checkpoint."""
    loaded = load(run_dir, step)
    return loaded.config, loaded.agent, loaded.step
