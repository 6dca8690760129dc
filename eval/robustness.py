"""Batch robustness evaluation of trained policies over a perturbation suite.

Example::

    python -m eval.robustness runs/beso1 --suite pusht-ood --episodes 100 --seeds 3
    python -m eval.robustness runs/a runs/b --suite pusht-camera-mask --out reports/mask
    python -m eval.robustness runs/beso1 --suite pusht-camera-noise --video 4
    python -m eval.robustness --policy mypkg.policies:make_policy --env pusht \
        --env-config obs_mode=state render=false --suite pusht-ood --out reports/mine

A policy trained elsewhere is given as ``--policy package.module:factory`` (beside run
directories or alone) and runs on ``--env`` (its config fields set by ``--env-config``);
``eval.outside`` states the protocol. A JAX policy is traced into the same one jitted
rollout as a run's; a PyTorch policy is called on the host between compiled env
chunks of ``Ta`` steps (``HostLoopEval``), its observations handed over by DLPack.

For every run, all episodes of a condition (``--episodes`` per seed times
``--seeds`` eval seeds), and of as many conditions as fit in one call
(``--condition-batch``), run as one jitted, batched rollout sharded over the
visible devices: the condition's variation and camera masks are drawn per
episode inside the jit (``PerturbationWrapper`` puts them into
``state.info``), the policy samples its action chunks inside the jit and runs
receding-horizon (``make_chunk_rollout``), and success, coverage and the STL
metrics are computed on device. One compiled program serves every condition
of a suite: the condition indices are an argument, each selects its sampler with
``lax.switch``, and the rollout is ``vmap``-ed over them. Side by side in one call,
the conditions of a small-batch evaluation (the contact-rich tabletop scenes at
tens of episodes) share the env steps' fixed per-step cost on an accelerator
instead of paying it once each. Every condition sees the same episodes (initial
states and policy noise), so conditions are compared on paired episodes.

Outputs (``RUN_DIR/robustness/<suite>/``, or ``--out``): ``results.json``
(per condition and seed; identical for identical arguments), ``table.md``
(conditions x runs, mean ± std over seeds, best in bold), ``results.csv``,
``success.png`` / ``coverage.png`` (bars per condition), ``noise.png``
(success against noise level, for suites with noisy cameras), ``timing.json``
(seconds per call and condition; each run's compiled program's bytes and the
device's peak bytes, ``mjxrobust.memory``) and, with ``--video K``,
``videos/<run>/<condition>.gif``: K episodes, every camera as the policy saw it.

A multi-task run (``python -m train.imitation colosseum-disdp``) is evaluated on
every one of its tasks: each task's env, the suite built for it and the task's
index fed to the policy; each task gets the reports above in ``<out>/<task>/``,
and ``<out>/results.json``, ``<out>/table.md`` and ``<out>/success.png`` hold the
runs side by side on their means over tasks (conditions by runs: DisDP Tables 2-3's
layout) and, per run, a table of conditions (rows) by tasks and their mean (columns).
Several multi-task runs are compared only over the same task list. A task already
evaluated with the same settings in ``<out>/<task>/`` is reused, so the tasks can
be split over processes (``--tasks``, one share each) and joined by a last call::

    python -m eval.robustness runs/disdp --suite colosseum-mask --out rep --tasks close_box &
    python -m eval.robustness runs/disdp --suite colosseum-mask --out rep --tasks hockey &
    wait; python -m eval.robustness runs/disdp --suite colosseum-mask --out rep

Single-task runs evaluated apart (on other machines, or months ago) are put side by
side by ``--merge``, which reads their ``results.json`` and checks they saw the same
episodes and computed coverage alike (it refuses outputs of the old grid coverage)::

    python -m eval.robustness --merge runs/bc/robustness/pusht-camera-mask \
        runs/beso1/robustness/pusht-camera-mask --out reports/mask
"""

from __future__ import annotations

import dataclasses
import functools
import json
import pathlib
import time
from collections.abc import Callable
from typing import Annotated, Any

import jax
import jax.numpy as jnp
import numpy as np
import tyro
from brax.envs.base import Env, State, Wrapper
from tqdm import tqdm

from envs import registry
from envs.pusht.geometry import COVERAGE_METHOD
from eval import outside, report
from lab import cli, runs, suites
from lab.policy import load_policy
from mjxrobust import memory, perturb, sharding
from mjxrobust import metrics as metrics_lib
from mjxrobust.env import PhysicalFactors, check_env
from mjxrobust.policy_rollout import (
    ChunkSpec,
    host_chunk_rollout,
    make_chunk_rollout,
    make_chunk_stepper,
)
from mjxrobust.rollout import episode_keys

# fold_in stream of an episode key that draws its perturbation (the env's own
# reset uses the key itself, so perturbed and nominal episodes start alike).
PERTURB_STREAM = 0x9E37
# fold_in stream that draws its physical variation (``mjxrobust.physics``).
PHYSICS_STREAM = 0x5EED
FAULTS = "camera_faults"
# Per-episode results, in report order.
METRICS = (
    "success",
    "success_ever",
    *metrics_lib.COVERAGE_KEYS,
    "mu1",
    "mu2t",
    "mu2r",
    "mu3",
    "time_to_success",
)

SampleFn = Callable[[jax.Array, Any, Any], tuple[Any, jax.Array, jax.Array]]
PhysicsFn = Callable[[jax.Array, Any], Any]
# What is evaluated: a run directory of ours, or a policy trained elsewhere.
Evaluated = runs.LoadedRun | outside.LoadedOutside
# Default cap on the episodes of one jitted call when conditions are batched
# (``condition_batch`` 0): it bounds the rendered frames and policy activations a
# call holds at once.
MAX_EPISODES_PER_CALL = 2048


@dataclasses.dataclass(frozen=True)
class RobustnessConfig:
    """Robustness evaluation.

    Attributes:
      run_dirs: run directories of ``python -m train.imitation``.
      suite: suite name (``lab/suites.py``).
      episodes: episodes per seed and condition; 0 takes the suite's
        (``suites.default_episodes``: DisDP's 25 for the LIBERO suites, else 100).
      seeds: number of evaluation seeds; seed i is ``seed + i`` of the "eval" split.
      seed: first evaluation seed.
      steps: env steps per episode; 0 keeps the env's episode length.
      conditions: evaluate only these conditions of the suite (default all).
      out: output directory; default ``RUN_DIR/robustness/<suite>`` (one run only).
      video: episodes per condition shown in a GIF grid (0 for none).
      video_conditions: conditions that get a video (default all).
      batch_size: episodes of one condition per jitted call; 0 runs all of a condition's
        episodes at once.
      condition_batch: conditions evaluated side by side in one jitted call; 0 picks as
        many as keep a call within 2,048 episodes (all, for small evaluations), 1 runs
        them one by one. The results depend on it only through float rounding.
      plots: write the PNG plots (needs matplotlib; the tables and JSON do not).
      tasks: of a multi-task run, evaluate only these tasks (default all). A task whose
        ``<out>/<task>/results.json`` already holds these very settings (suite,
        conditions, episodes, seeds, steps, runs and their checkpoints) is not evaluated
        again: an interrupted evaluation resumes, and one split over processes (a
        ``--tasks`` each, same ``--out``) is joined by a last call without ``--tasks``,
        which writes the tables over all tasks.
      merge: instead of evaluating, join these earlier outputs of one suite (single-task
        runs evaluated apart: other processes, machines or days, same episodes, seeds
        and steps) into one report in ``--out``; no run directories then. Conditions
        keep the order of their first appearance over the outputs.
      policy: policies trained elsewhere, each ``package.module:factory`` (protocol in
        ``eval.outside``, ``docs/outside_policies.md``), evaluated beside the run
        directories (or alone, with ``--out``).
      env: the registered env the ``--policy`` policies run on.
      env_config: its config fields for them, ``field=value`` each (e.g.
        ``obs_mode=state``); the factory sees the contract of the env so configured.
      action_horizon: actions of a chunk executed per call of a ``--policy`` policy; 0
        keeps the policy's own.
    """

    run_dirs: Annotated[tuple[pathlib.Path, ...], tyro.conf.Positional] = ()
    suite: str = "pusht-ood"
    episodes: int = 0
    seeds: int = 3
    seed: int = 0
    steps: int = 0
    conditions: tuple[str, ...] = ()
    out: pathlib.Path | None = None
    video: int = 0
    video_conditions: tuple[str, ...] = ()
    batch_size: int = 0
    condition_batch: int = 0
    plots: bool = True
    tasks: tuple[str, ...] = ()
    merge: tuple[pathlib.Path, ...] = ()
    policy: tuple[str, ...] = ()
    env: str = "pusht"
    env_config: tuple[str, ...] = ()
    action_horizon: int = 0

    def resolved(self) -> RobustnessConfig:
        """The config with ``episodes`` 0 replaced by the suite's default."""
        if self.episodes or self.suite not in suites.SUITES:
            return self
        return dataclasses.replace(self, episodes=suites.default_episodes(self.suite))

    def validate(self) -> None:
        """ValueError on flags that cannot work."""
        if not self.episodes and not self.merge and self.suite in suites.SUITES:
            return self.resolved().validate()
        if self.merge:
            if self.run_dirs or self.policy or self.out is None:
                raise ValueError(
                    "--merge joins earlier outputs: pass --out DIR and no run directories"
                )
            return
        if not self.run_dirs and not self.policy:
            raise ValueError("give at least one run directory or --policy package.module:factory")
        if self.suite not in suites.SUITES:
            raise ValueError(f"unknown suite {self.suite!r}; suites: {', '.join(suites.names())}")
        for name in ("episodes", "seeds"):
            if getattr(self, name) < 1:
                raise ValueError(f"--{name} must be >= 1, got {getattr(self, name)}")
        for name in ("steps", "video", "batch_size", "condition_batch", "action_horizon"):
            if getattr(self, name) < 0:
                raise ValueError(f"--{name.replace('_', '-')} must be >= 0")
        if len(self.run_dirs) + len(self.policy) > 1 and self.out is None:
            raise ValueError("several runs are compared in one report: pass --out DIR")
        if self.policy and self.out is None:
            raise ValueError("a --policy has no run directory to write into: pass --out DIR")
        if not self.policy and (self.env_config or self.action_horizon):
            raise ValueError("--env-config and --action-horizon are for --policy policies; a "
                             "run directory is evaluated on its own env and horizons")  # fmt: skip
        if self.policy and self.tasks:
            raise ValueError("--tasks selects tasks of multi-task runs; a --policy runs on "
                             "one env (--env)")  # fmt: skip
        if self.video > self.episodes or (self.batch_size and self.video > self.batch_size):
            raise ValueError(f"--video {self.video} exceeds --episodes or --batch-size")


class PerturbationWrapper(Wrapper):
    """Draws each episode's variation and camera faults at reset and keeps them in ``info``.

    ``sample_fn(key, base_variation, geom_xpos) -> (variation, mask [C], noise_scale [])``
    draws from the episode key's ``PERTURB_STREAM`` (``geom_xpos``: the reset state's
    geom centres, or None for a pipeline state without them); the variation replaces
    ``state.info["variation"]`` (which the env's renderer reads on every step)
    and the reset observation is rendered again under it. The camera faults go
    to ``state.info["camera_faults"]`` (``perturb.CameraFaults``), advanced every
    step, for ``perturbed_obs`` to apply between env and policy. The wrapped
    env must offer ``observe(data, info) -> obs``.

    With ``physics_fn(key, nominal) -> PhysicsVariation`` (``mjxrobust.physics``, drawn
    from the episode key's ``PHYSICS_STREAM``) the episode also gets its own object
    sizes, frictions and masses: the env's ``with_physics(state, physics)`` keeps them
    in its state, and its steps and renders use the model they give.
    """

    def __init__(self, env: Env, sample_fn: SampleFn, physics_fn: PhysicsFn | None = None):
        super().__init__(env)
        check_env(env, "PerturbationWrapper")  # it re-renders with observe(data, info)
        if physics_fn is not None and not isinstance(env, PhysicalFactors):
            raise TypeError(
                f"{type(env).__name__} has no with_physics(state, physics): it cannot take "
                "physical factors (object size, friction, mass)"
            )
        self.sample_fn = sample_fn
        self.physics_fn = physics_fn

    def reset(self, rng: jax.Array) -> State:
        state = self.env.reset(rng)
        k_var, k_noise = jax.random.split(jax.random.fold_in(rng, PERTURB_STREAM))
        # the reset state's geom centres, for distractors that keep clear of the objects
        xpos = getattr(state.pipeline_state, "geom_xpos", None)
        variation, mask, noise_scale = self.sample_fn(k_var, state.info["variation"], xpos)
        faults = perturb.CameraFaults(
            mask=mask, noise_scale=noise_scale, key=k_noise, step=jnp.zeros((), jnp.int32)
        )
        info = dict(state.info, variation=variation, **{FAULTS: faults})
        if self.physics_fn is not None:
            k_phys = jax.random.fold_in(rng, PHYSICS_STREAM)
            physics = self.physics_fn(k_phys, self.env.nominal_physics())
            return self.env.with_physics(state.replace(info=info), physics)
        return state.replace(obs=self.env.observe(state.pipeline_state, info), info=info)

    def step(self, state: State, action: jax.Array) -> State:
        faults = state.info[FAULTS]
        nxt = self.env.step(state, action)
        info = dict(
            nxt.info,
            variation=state.info["variation"],
            **{FAULTS: faults.replace(step=faults.step + 1)},
        )
        return nxt.replace(info=info)


def perturbed_obs(state: State) -> dict[str, Any]:
    """The observation through the episode's camera faults (the policy's view)."""
    return perturb.perturb_observation(state.obs, state.info[FAULTS])


def make_suite_sample_fn(suite: suites.Suite, num_cams: int, cond: jax.Array) -> SampleFn:
    """``sample_fn`` of condition ``cond`` (a traced index) of the suite, via ``lax.switch``."""
    branches = [
        (lambda key, base, xpos, c=c: c.sample(key, base, num_cams, xpos)) for c in suite.conditions
    ]

    def sample_fn(key: jax.Array, base: Any, geom_xpos: jax.Array | None = None):
        return jax.lax.switch(cond, branches, key, base, geom_xpos)

    return sample_fn


def make_suite_physics_fn(suite: suites.Suite, cond: jax.Array) -> PhysicsFn | None:
    """``physics_fn`` of condition ``cond`` (a traced index) of the suite, via
    ``lax.switch``; None for a suite without physical factors (the env stays nominal)."""
    if not suite.has_physics:
        return None
    branches = [(lambda key, base, c=c: c.sample_physics(key, base)) for c in suite.conditions]

    def physics_fn(key: jax.Array, base: Any):
        return jax.lax.switch(cond, branches, key, base)

    return physics_fn


def suite_wrapper(env: Env, suite: suites.Suite, num_cams: int, cond: jax.Array) -> Env:
    """The env under condition ``cond`` of the suite (``PerturbationWrapper``)."""
    return PerturbationWrapper(
        env, make_suite_sample_fn(suite, num_cams, cond), make_suite_physics_fn(suite, cond)
    )


def metrics_record(state: State, action: jax.Array) -> dict[str, Any]:
    """Per-step record: metrics, info (without the variation, camera faults and physical
    variation) and qpos."""
    del action
    info = {k: v for k, v in state.info.items() if k not in ("variation", FAULTS, "physics")}
    return {"metrics": dict(state.metrics), "info": info, "qpos": state.pipeline_state.qpos}


def episode_metrics(task: str, records: dict, final: State) -> dict[str, jax.Array]:
    """Per-episode results [E] from step records [T, E, ...] and final states, on device.

    The jit-able twin of ``lab.collect.episode_summary``: STL metrics of the
    task's object over the recorded steps and the final state, success at the
    end, success at any step, the coverage figures (``metrics.coverage_metrics``,
    when the task reports a coverage) and steps to the first success (-1 if never).
    """
    spec = registry.spec(task)
    rec_info = records["info"]
    info = jax.tree.map(
        lambda r, f: jnp.concatenate([jnp.swapaxes(r, 0, 1), f[:, None]], 1),
        rec_info,
        {k: final.info[k] for k in rec_info},
    )
    pos, rot, tpos, trot, rot_kind = spec.stl_inputs(info)
    stl = metrics_lib.stl_metrics(
        pos, rot, tpos, trot, interval=spec.stl_interval, rot_kind=rot_kind
    )
    success = jnp.concatenate(
        [jnp.swapaxes(records["metrics"]["success"], 0, 1), final.metrics["success"][:, None]], 1
    )
    out = {k: stl[k] for k in ("mu1", "mu2t", "mu2r", "mu3", "time_to_success")}
    out["success"] = success[:, -1] > 0
    out["success_ever"] = jnp.max(success, axis=1) > 0
    if "coverage" in final.metrics:
        steps = jnp.swapaxes(records["metrics"]["coverage"], 0, 1)
        coverage = jnp.concatenate([steps, final.metrics["coverage"][:, None]], 1)
        out.update(metrics_lib.coverage_metrics(coverage))
    return out


def env_of(run: Evaluated) -> Env:
    """The env a run (its task, cameras, observation and action modes) or an outside
    policy (``--env``, ``--env-config``) is evaluated on."""
    return run.env if isinstance(run, outside.LoadedOutside) else runs.make_run_env(run)


def task_of(run: Evaluated) -> str:
    """The registered task a run or an outside policy is evaluated on."""
    return run.env_name if isinstance(run, outside.LoadedOutside) else run.config.data.env


def chunk_spec(run: Evaluated) -> ChunkSpec:
    """The receding-horizon schedule (To, H, Ta) of a run's or an outside policy."""
    if isinstance(run, outside.LoadedOutside):
        return run.spec
    p = run.policy
    return ChunkSpec(p.obs_horizon, p.pred_horizon, p.action_horizon)


def params_of(run: Evaluated) -> Any:
    """The params passed to the compiled evaluation (None for a torch policy)."""
    if isinstance(run, outside.LoadedOutside):
        return run.policy.params if isinstance(run.policy, outside.JaxPolicy) else None
    return run.params


def is_host_policy(run: Evaluated) -> bool:
    """Whether the policy runs on the host between compiled env chunks (a torch policy)."""
    return isinstance(run, outside.LoadedOutside) and isinstance(run.policy, outside.TorchPolicy)


def _check_cameras(run: Evaluated, env: Env, suite: suites.Suite, num_video: int) -> None:
    if (suite.has_masks or num_video) and "rgb" not in env.observation_size:
        raise ValueError(f"run {run.name} sees no cameras: no camera faults or videos")
    suites.check_env_shows(suite, env)


def results_and_replay(task: str, init: State, final: State, records: Any, num_video: int):
    """One condition's ``episode_metrics`` and, for ``num_video`` > 0, what its first
    episodes need to be shown (``make_eval_fn``'s ``replay``), from a rollout's
    initial and final states and records [T, E, ...]."""
    results = episode_metrics(task, records, final)
    if not num_video:
        return results, None
    first = jax.tree.map(lambda x: x[:num_video], init.info)
    replay = {
        "qpos": jnp.swapaxes(records["qpos"][:, :num_video], 0, 1),
        "variation": first["variation"],
        "faults": first[FAULTS],
    }
    if "physics" in first:
        replay["physics"] = first["physics"]
    return results, replay


def make_eval_fn(
    run: Evaluated, env: Env, suite: suites.Suite, steps: int, num_video: int = 0
) -> Callable:
    """``fn(params, keys [E], conds [G]) -> (results, replay)``, one jit for every condition.

    The episodes ``keys`` run under each of the ``G`` suite conditions ``conds``
    (indices), all in one rollout batch of ``G * E`` envs. ``results`` are
    ``episode_metrics`` (dict of [G, E]). ``replay`` holds what the first
    ``num_video`` episodes of each condition need to be shown as the policy saw
    them (None when 0): their generalised positions ``qpos`` [G, K, T, nq] before
    every action, and their ``variation`` and ``faults`` (see ``make_frames_fn``),
    leaves [G, K, ...]. ``run`` is a run directory's policy or an outside JAX policy
    (traced in like a run's; a torch policy takes ``HostLoopEval``).
    """
    spec = chunk_spec(run)
    num_cams = len(env.camera_names)
    _check_cameras(run, env, suite, num_video)
    obs_fn = perturbed_obs if suite.has_masks else None
    jax_outside = isinstance(run, outside.LoadedOutside)
    if jax_outside and not isinstance(run.policy, outside.JaxPolicy):
        raise TypeError(f"{run.name} is a {run.policy.framework} policy: use HostLoopEval")

    def eval_condition(params, keys, cond):
        wrapped = suite_wrapper(env, suite, num_cams, cond)
        if jax_outside:  # (params, obs [E, To, ...], keys [E]) -> [E, H, Da]
            act_fn = functools.partial(run.policy.apply, params)
        else:
            act_fn = runs.make_run_act_fn(run, params)
        rollout = make_chunk_rollout(
            wrapped, act_fn, spec, steps, metrics_record, obs_fn, batched=jax_outside
        )
        init, final, records = rollout(keys)
        return results_and_replay(task_of(run), init, final, records, num_video)

    def eval_fn(params, keys, conds):
        # Under the vmap the condition index is batched: lax.switch becomes a select
        # over the samplers, which run once per episode at reset; the rollout's
        # policy-call lax.cond depends on the step only and stays a branch.
        return jax.vmap(eval_condition, in_axes=(None, None, 0))(params, keys, conds)

    return jax.jit(eval_fn)


class HostLoopEval:
    """``make_eval_fn``'s ``fn(params, keys [E], conds [G]) -> (results, replay)`` for a
    torch policy, which cannot be traced: compiled env chunks with the policy called
    on the host between them.

    Three compiled programs, each ``vmap``-ed over the ``G`` conditions as
    ``make_eval_fn``'s one: ``start`` (reset under each condition's perturbation, first
    histories), ``execute`` (``Ta`` env steps of all ``G * E`` envs under one chunk,
    a ``lax.scan``; a twin for a last partial chunk) and ``finish`` (the episode
    metrics and the video replay). The loop between them is
    ``mjxrobust.policy_rollout.host_chunk_rollout``; each policy call gets the
    histories of all ``G * E`` envs as one batch (``eval.outside.torch_call``).
    ``compile`` builds the programs ahead of the first call; ``params`` is unused.
    """

    def __init__(
        self, run: outside.LoadedOutside, env: Env, suite: suites.Suite, steps: int,
        num_video: int = 0,
    ):  # fmt: skip
        _check_cameras(run, env, suite, num_video)
        self.spec, self.steps, self.action_size = run.spec, steps, env.action_size
        self.policy_call = outside.torch_call(run.policy, batch_dims=2)
        num_cams = len(env.camera_names)
        obs_fn = perturbed_obs if suite.has_masks else None
        task = task_of(run)

        def stepper(cond):
            wrapped = suite_wrapper(env, suite, num_cams, cond)
            return make_chunk_stepper(wrapped, self.spec, metrics_record, obs_fn)

        def start(keys, conds):
            return jax.vmap(lambda c: stepper(c)[0](keys))(conds)

        def execute(carry, chunk, conds, num_steps):
            return jax.vmap(lambda ca, ch, c: stepper(c)[1](ca, ch, num_steps))(carry, chunk, conds)

        def finish(init, final, parts):
            records = jax.tree.map(lambda *r: jnp.concatenate(r, axis=1), *parts)
            return jax.vmap(lambda i, f, r: results_and_replay(task, i, f, r, num_video))(
                init, final, records
            )

        self._fns = {"start": start, "execute": execute, "finish": finish}
        self._compiled: dict[Any, Any] = {}

    def chunk_lengths(self) -> list[int]:
        """Env steps executed per policy call: ``Ta``, and a shorter last one if any."""
        ta = self.spec.action_horizon
        return [min(ta, self.steps - first) for first in range(0, self.steps, ta)]

    def compile(self, keys: jax.Array, conds: jax.Array) -> HostLoopEval:
        """Compiles the three programs for ``keys`` and ``conds`` of these shapes."""
        f, c = self._fns, self._compiled  # c: "start", "finish", and a chunk per length
        c["start"] = jax.jit(f["start"]).lower(keys, conds).compile()
        init, carry = c["start"].out_info
        chunk_shape = (conds.shape[0], keys.shape[0], self.spec.pred_horizon, self.action_size)
        chunk = jax.ShapeDtypeStruct(chunk_shape, jnp.float32)
        parts = []
        for n in self.chunk_lengths():
            if n not in c:
                fn = jax.jit(functools.partial(f["execute"], num_steps=n))
                c[n] = fn.lower(carry, chunk, conds).compile()
            parts.append(c[n].out_info[1])
        c["finish"] = jax.jit(f["finish"]).lower(init, carry.state, parts).compile()
        return self

    @property
    def execute_program(self) -> Any:
        """The compiled env chunk of the first call (``Ta`` steps, the loop's body), for
        its memory."""
        return self._compiled[self.chunk_lengths()[0]]

    def __call__(self, params: Any, keys: jax.Array, conds: jax.Array):
        del params  # the torch module holds its own weights
        if not self._compiled:
            self.compile(keys, conds)
        c = self._compiled
        init, final, parts = host_chunk_rollout(
            lambda k: c["start"](k, conds),
            lambda carry, chunk, n: c[n](carry, chunk, conds),
            self.policy_call,
            keys,
            self.spec,
            self.steps,
        )
        return c["finish"](init, final, parts)


def make_frames_fn(env: Env, masked: bool) -> Callable:
    """``frames(replay) -> [K, T, C, H, W, 3]`` uint8: the cameras as the policy saw them.

    Re-renders the recorded states under each episode's variation and applies
    its camera faults with the noise key of every step, which reproduces the
    observations of the rollout (the renderer is a pure function of qpos and
    the variation). Needs the env's ``render_qpos(qpos, variation)``.
    """
    check_env(env, "videos")  # frames from render_qpos(qpos, variation)

    def episode(qpos, variation, faults, physics):
        def frame(q, t):
            if physics is None:
                obs = {"rgb": env.render_qpos(q, variation).rgb}
            else:  # the episode's own object sizes
                obs = {"rgb": env.render_qpos_under(q, variation, physics).rgb}
            if masked:
                obs = perturb.perturb_observation(obs, faults.replace(step=t))
            return obs["rgb"]

        return jax.vmap(frame)(qpos, jnp.arange(qpos.shape[0], dtype=jnp.int32))

    def frames(replay):
        physics = replay.get("physics")
        if physics is None:
            return jax.vmap(lambda q, v, f: episode(q, v, f, None))(
                replay["qpos"], replay["variation"], replay["faults"]
            )
        return jax.vmap(episode)(replay["qpos"], replay["variation"], replay["faults"], physics)

    return jax.jit(frames)


def condition_keys(cfg: RobustnessConfig) -> jax.Array:
    """Keys [S * N] of every condition: ``--episodes`` eval-split episodes of each seed."""
    parts = [episode_keys(cfg.seed + s, "eval", 0, cfg.episodes) for s in range(cfg.seeds)]
    return jnp.concatenate(parts)


def compile_eval_fn(
    eval_fn, params, keys: jax.Array, batch: int, per_call: int, mesh
) -> tuple[Any, float]:
    """Compiles ``eval_fn`` (a jitted ``make_eval_fn`` or a ``HostLoopEval``) for batches
    of ``batch`` sharded keys under ``per_call`` conditions; returns it and the seconds."""
    t0 = time.perf_counter()
    example = sharding.shard_batch(sharding.pad_batch(keys[:batch], batch), mesh)
    conds = jnp.zeros((per_call,), jnp.int32)
    if isinstance(eval_fn, HostLoopEval):
        return eval_fn.compile(example, conds), time.perf_counter() - t0
    compiled = eval_fn.lower(params, example, conds).compile()
    return compiled, time.perf_counter() - t0


def condition_groups(num_conditions: int, per_call: int) -> list[list[int]]:
    """The condition indices of each call: ``ceil(C / per_call)`` calls of near-equal size
    (the last call is padded to ``per_call`` by ``_run_batches``)."""
    if num_conditions < 1 or per_call < 1:
        raise ValueError(f"need conditions and per_call >= 1, got {num_conditions}, {per_call}")
    calls = -(-num_conditions // per_call)
    size = -(-num_conditions // calls)
    return [list(range(i, min(i + size, num_conditions))) for i in range(0, num_conditions, size)]


def conditions_per_call(cfg: RobustnessConfig, num_conditions: int, batch: int) -> int:
    """Conditions side by side in one call: ``--condition-batch``, or (0) as many as keep
    ``per_call * batch`` within ``MAX_EPISODES_PER_CALL``, and at least one."""
    want = cfg.condition_batch or max(1, MAX_EPISODES_PER_CALL // batch)
    per_call = min(want, num_conditions)
    # Balanced calls: 7 conditions at 4 per call become calls of 4 and 3, compiled for 4.
    return len(condition_groups(num_conditions, per_call)[0])


def _run_batches(eval_fn, params, keys, conds: list[int], per_call: int, batch: int, mesh):
    """All episodes of the conditions ``conds`` (padded to ``per_call`` with the last) in
    calls of ``batch`` (padded) episodes: per-episode results, leaves [len(conds), total],
    and the replay of the first call (leaves [per_call, ...])."""
    padded = jnp.asarray(conds + conds[-1:] * (per_call - len(conds)), jnp.int32)
    parts, replay = [], None
    for first in range(0, keys.shape[0], batch):
        chunk = keys[first : first + batch]
        out, rep = eval_fn(
            params, sharding.shard_batch(sharding.pad_batch(chunk, batch), mesh), padded
        )
        n = chunk.shape[0]
        parts.append(jax.tree.map(lambda x, n=n: np.asarray(x)[: len(conds), :n], out))
        replay = rep if replay is None else replay
    return {k: np.concatenate([p[k] for p in parts], axis=1) for k in parts[0]}, replay


def summarize_seed(ep: dict[str, np.ndarray]) -> dict[str, float | int | None]:
    """Means over one seed's episodes; time to success over the successful ones (None if none)."""
    out: dict[str, float | int | None] = {}
    for k in METRICS:
        if k not in ep:
            continue
        x = np.asarray(ep[k], np.float64)
        if k == "time_to_success":
            reached = x[x >= 0]
            out[k] = float(reached.mean()) if reached.size else None
        else:
            out[k] = float(x.mean())
    out["episodes"] = int(len(ep["success"]))
    return out


def aggregate(per_seed: list[dict[str, Any]]) -> tuple[dict[str, Any], dict[str, Any]]:
    """Mean and (population) std over seeds of every metric; None where no seed has a value."""
    mean, std = {}, {}
    for k in METRICS:
        vals = [s[k] for s in per_seed if s.get(k) is not None]
        present = any(k in s for s in per_seed)
        if not present:
            continue
        mean[k] = float(np.mean(vals)) if vals else None
        std[k] = float(np.std(vals)) if vals else None
    return mean, std


def _batch_size(cfg: RobustnessConfig, total: int, mesh) -> int:
    n = mesh.devices.size
    batch = min(cfg.batch_size or total, total)
    return -(-batch // n) * n  # rounded up to a multiple of the devices


def evaluate_run(cfg: RobustnessConfig, run, suite, mesh, bar, video_dir=None) -> tuple:
    """Results and timings of one run over every condition of the suite; with
    ``--video``, GIFs of the chosen conditions under ``video_dir``."""
    env = suites.env_for(suite, env_of(run))
    steps = cfg.steps or env.config.episode_steps
    filmed = set(suite.select(cfg.video_conditions).condition_names) if cfg.video else set()
    host = is_host_policy(run)
    if host:  # DLPack hands over one device's buffers: a torch policy runs on one device
        mesh = sharding.make_mesh(jax.devices()[:1])
        eval_fn = HostLoopEval(run, env, suite, steps, cfg.video)
    else:
        eval_fn = make_eval_fn(run, env, suite, steps, cfg.video)
    frames_fn = make_frames_fn(env, suite.has_masks) if cfg.video else None
    params = sharding.replicate(params_of(run), mesh)
    keys = condition_keys(cfg)
    batch = _batch_size(cfg, keys.shape[0], mesh)
    # Conditions share a call only when a call holds all of a condition's episodes.
    per_call = (
        conditions_per_call(cfg, len(suite.conditions), batch) if batch == keys.shape[0] else 1
    )
    bar.set_postfix_str(f"{run.name}: compiling")
    eval_fn, compile_seconds = compile_eval_fn(eval_fn, params, keys, batch, per_call, mesh)
    results = {}
    program = eval_fn.execute_program if host else eval_fn
    timing = {"compile_seconds": compile_seconds, "conditions_per_call": per_call,
              "program_memory": memory.program_memory(program),
              "conditions": {}, "calls": []}  # fmt: skip
    if host:  # the memory above is of one env chunk, between two policy calls
        timing["host_loop"] = {"policy_calls_per_batch": len(eval_fn.chunk_lengths()),
                               "envs_per_policy_call": per_call * batch}  # fmt: skip
    for group in condition_groups(len(suite.conditions), per_call):
        names = [suite.conditions[i].name for i in group]
        more = f" + {len(names) - 1} more" if len(names) > 1 else ""
        bar.set_postfix_str(f"{run.name}: {names[0]}{more}")
        t0 = time.perf_counter()
        ep, replay = _run_batches(eval_fn, params, keys, group, per_call, batch, mesh)
        seconds = time.perf_counter() - t0
        timing["calls"].append({"conditions": names, "seconds": seconds,
                                "episodes": keys.shape[0] * len(group)})  # fmt: skip
        for g, name in enumerate(names):
            per_seed = []
            for s in range(cfg.seeds):
                part = {k: v[g, s * cfg.episodes : (s + 1) * cfg.episodes] for k, v in ep.items()}
                per_seed.append({"seed": cfg.seed + s, **summarize_seed(part)})
            mean, std = aggregate(per_seed)
            results[name] = {"per_seed": per_seed, "mean": mean, "std": std}
            # A call's time, shared evenly by its conditions.
            timing["conditions"][name] = {
                "seconds": seconds / len(names),
                "episodes_per_s": keys.shape[0] * len(names) / seconds,
            }
            if name in filmed:
                mine = jax.tree.map(lambda x, g=g: x[g], replay)
                path = video_dir / run.name / f"{report.slug(name)}.gif"
                report.save_video_grid(path, np.asarray(frames_fn(mine)))
            bar.update(1)
    return results, timing


def _unique_names(loaded: list) -> list:
    """Runs with distinct names (a repeated directory name gets its parent's prefixed; a
    repeated outside policy name its position among the ``--policy`` flags)."""
    names = [r.name for r in loaded]
    out = []
    for i, r in enumerate(loaded):
        if names.count(r.name) > 1:
            if isinstance(r, outside.LoadedOutside):
                r = dataclasses.replace(r, name=f"{r.name}#{i}")
            else:
                r = dataclasses.replace(r, name=f"{r.run_dir.resolve().parent.name}/{r.name}")
        out.append(r)
    return out


def load_outside(cfg: RobustnessConfig) -> list[outside.LoadedOutside]:
    """The ``--policy`` policies on ``--env``, each probed against its contract."""
    env_config = outside.parse_env_config(cfg.env, cfg.env_config)
    horizon = cfg.action_horizon or None
    return [outside.load(source, cfg.env, env_config, horizon) for source in cfg.policy]


def robustness(cfg: RobustnessConfig, progress: bool = True) -> dict[str, Any]:
    """Evaluates every run on the suite and writes the reports; returns ``results.json``'s
    dict (of a multi-task run: per task and their mean, ``report.multitask_results``)."""
    cfg = cfg.resolved()
    cfg.validate()
    loaded = [load_policy(d, kind="imitation") for d in cfg.run_dirs]
    task_lists = {runs.run_tasks(r) for r in loaded}
    if cfg.policy:
        if task_lists - {()}:
            raise ValueError("a --policy runs on one env: evaluate multi-task runs apart")
        check_suite_tasks(cfg.suite, (cfg.env,))
        return _evaluate_suite(cfg, _unique_names(loaded + load_outside(cfg)), cfg.out, progress)
    loaded = _unique_names(loaded)
    if len(task_lists) != 1:
        raise ValueError(
            "the runs were trained on different task lists "
            f"({sorted(map(list, task_lists))}); compare runs over the same tasks"
        )
    (tasks,) = task_lists
    check_suite_tasks(cfg.suite, tasks or (task_of(loaded[0]),))
    if not tasks:
        if cfg.tasks:
            raise ValueError("--tasks selects tasks of a multi-task run; these runs have one")
        return _evaluate_suite(cfg, loaded, cfg.out, progress)
    unknown = [t for t in cfg.tasks if t not in tasks]
    if unknown:
        raise ValueError(f"--tasks {unknown} not among the runs' tasks {list(tasks)}")
    out_dir = cfg.out or loaded[0].run_dir / "robustness" / cfg.suite
    per_task = {}
    for task in tasks:
        narrowed = [runs.for_task(r, task) for r in loaded]
        done = finished_result(cfg, narrowed, out_dir / task)
        if done is not None:
            print(f"{task}: reusing {out_dir / task / 'results.json'} (same settings)")
            per_task[task] = done
        elif not cfg.tasks or task in cfg.tasks:
            per_task[task] = _evaluate_suite(cfg, narrowed, out_dir / task, progress)
    missing = [t for t in tasks if t not in per_task]
    if missing:
        print(f"{len(per_task)} of {len(tasks)} tasks evaluated in {out_dir}; the tables over "
              f"all tasks wait for {missing}")  # fmt: skip
        return {"tasks": per_task, "missing": missing}
    result = report.multitask_results(per_task)
    report.write_multitask(out_dir, result, plots=cfg.plots)
    print(f"per-task and mean tables of {len(tasks)} tasks in {out_dir}")
    return result


def check_suite_tasks(suite: str, tasks: tuple[str, ...]) -> None:
    """ValueError unless ``tasks`` are the tasks whose mean ``suite`` reports
    (``suites.suite_tasks``: a LIBERO suite's ten, one multi-task run over them); any
    tasks for the other suites."""
    want = suites.suite_tasks(suite)
    if want is None or set(tasks) == set(want):
        return
    raise ValueError(
        f"suite {suite} reports the mean over its ten tasks ({', '.join(want)}); the runs "
        f"were trained on {list(tasks)}: evaluate a run over those ten (the presets "
        f"{suite}-<method>), or a single task with --suite libero-mask"
    )


def finished_result(cfg: RobustnessConfig, loaded: list, out_dir: pathlib.Path) -> dict | None:
    """``out_dir/results.json`` if it holds exactly what ``_evaluate_suite(cfg, loaded)``
    would write there (the episode keys depend on these settings alone), else None."""
    path = pathlib.Path(out_dir) / "results.json"
    if not path.exists():
        return None
    try:
        old = json.loads(path.read_text())
    except json.JSONDecodeError:
        return None
    env = runs.make_run_env(loaded[0])
    suite = suites.make_suite(cfg.suite, env).select(cfg.conditions)
    want = {
        "version": report.VERSION,
        "suite": suite.name,
        "task": suite.task,
        "episodes_per_seed": cfg.episodes,
        "seeds": [cfg.seed + s for s in range(cfg.seeds)],
        "steps": cfg.steps or env.config.episode_steps,
        "conditions": json.loads(json.dumps([c.describe() for c in suite.conditions])),
        "runs": [[r.name, str(r.run_dir), r.step] for r in loaded],
    }
    have = {k: old.get(k) for k in want if k != "runs"}
    have["runs"] = [[r.get("name"), r.get("run_dir"), r.get("checkpoint_step")]
                    for r in old.get("runs", [])]  # fmt: skip
    return old if have == want else None


def _evaluate_suite(cfg: RobustnessConfig, loaded: list, out_dir, progress: bool) -> dict:
    """The suite over single-task runs (or runs narrowed to one task); reports in
    ``out_dir`` (default ``RUN_DIR/robustness/<suite>``)."""
    envs = [env_of(r) for r in loaded]
    suite = suites.make_suite(cfg.suite, envs[0]).select(cfg.conditions)
    suite.select(cfg.video_conditions)  # unknown names fail before anything runs
    for r in loaded:
        if task_of(r) != suite.task:
            what = (f"--policy {r.source} runs on {task_of(r)} (--env)"
                    if isinstance(r, outside.LoadedOutside)
                    else f"{r.run_dir} is a {task_of(r)} run")  # fmt: skip
            raise ValueError(f"suite {suite.name} is for {suite.task}; {what}")
    out_dir = out_dir or loaded[0].run_dir / "robustness" / suite.name
    mesh = sharding.make_mesh()
    bar = tqdm(total=len(loaded) * len(suite.conditions), unit="cond",
               desc=f"robustness {suite.name}", disable=not progress)  # fmt: skip
    per_run, timing, t0 = {}, {}, time.perf_counter()
    for run in loaded:
        per_run[run.name], timing[run.name] = evaluate_run(
            cfg, run, suite, mesh, bar, out_dir / "videos"
        )
    bar.close()
    steps = cfg.steps or envs[0].config.episode_steps
    result = report.results_dict(cfg, suite, loaded, per_run, steps,
                                 coverage=envs[0].coverage_method)  # fmt: skip
    made = {getattr(e.config, "mechanics", None) for e in envs}
    if len(made) > 1:
        raise ValueError(f"the runs' envs step different mechanics {sorted(map(str, made))}; "
                         "evaluate them apart")  # fmt: skip
    result["mechanics"] = made.pop()
    total_eps = len(loaded) * len(suite.conditions) * cfg.episodes * cfg.seeds
    seconds = time.perf_counter() - t0
    compile_s = sum(t["compile_seconds"] for t in timing.values())
    timing = {
        "runs": timing,
        "episodes": total_eps,
        "seconds": seconds,
        "compile_seconds": compile_s,
        "episodes_per_s": total_eps / seconds,
        "episodes_per_s_after_compile": total_eps / max(seconds - compile_s, 1e-9),
        "device": jax.devices()[0].device_kind,
        "num_devices": jax.device_count(),
        "device_peak_bytes": memory.device_peak_bytes(),
    }
    report.write_all(out_dir, result, timing, plots=cfg.plots)
    print(f"{total_eps} episodes in {seconds:.1f} s, {compile_s:.1f} s of it compiling "
          f"({timing['episodes_per_s']:.1f} episodes/s, "
          f"{timing['episodes_per_s_after_compile']:.1f} after compiling); reports in {out_dir}")  # fmt: skip
    return result


# What outputs must share to be merged: the episodes (keys) they were evaluated on and
# the mechanics that stepped them (absent from outputs older than the field).
SAME_IN_MERGE = (
    "version", "suite", "task", "episodes_per_seed", "seeds", "split", "steps", "mechanics",
)  # fmt: skip


def check_coverage_method(parts: list[dict], dirs: list[pathlib.Path]) -> None:
    """ValueError naming the first output with coverage figures not computed by this
    version's method (``envs.pusht.geometry.COVERAGE_METHOD``). An output without the
    ``coverage`` field predates it: its figures come from the 2.5 mm grid, whose error
    near the goal reaches a few percent of the T's area."""
    for part, d in zip(parts, dirs, strict=True):
        means = [c.get("mean", {}) for r in part.get("runs", []) for c in r["results"].values()]
        has_coverage = any(k in m for m in means for k in metrics_lib.COVERAGE_KEYS)
        method = part.get("coverage")
        if not has_coverage or method == COVERAGE_METHOD:
            continue
        made = (
            "the old 2.5 mm grid coverage (its results.json has no 'coverage' field)"
            if method is None
            else f"coverage {method!r}"
        )
        raise ValueError(
            f"{d} was computed with {made}, this version with {COVERAGE_METHOD!r}: outputs "
            "of different coverage methods do not merge; evaluate that run again "
            "(python -m eval.robustness RUN_DIR --suite ...) and merge the new output"
        )


def merge(cfg: RobustnessConfig, progress: bool = True) -> dict[str, Any]:
    """``--merge``: joins the outputs' ``results.json`` (``report.merge_results``) and
    writes every report of the joined result to ``--out``."""
    cfg.validate()
    parts, timings = report.read_outputs(list(cfg.merge))
    check_coverage_method(parts, list(cfg.merge))
    result = report.merge_results(parts, SAME_IN_MERGE)
    report.write_all(cfg.out, result, {"merged": timings}, plots=cfg.plots)
    if progress:
        print(f"{result['suite']}: {len(result['conditions'])} conditions x "
              f"{len(result['runs'])} run(s) merged from {len(parts)} outputs into {cfg.out}")  # fmt: skip
    return result


def main() -> None:
    cfg = tyro.cli(RobustnessConfig)
    with cli.error_tail():
        merge(cfg) if cfg.merge else robustness(cfg)


if __name__ == "__main__":
    main()
