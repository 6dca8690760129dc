"""Our SAC training loop against brax's own SAC on the same insertion env, in env steps/s.

``python -m eval.bench sac`` runs, for every env count asked for, both trainers on
the PCB insertion task with state observations (pose, twist and force/torque
concatenated, no cameras), with the same batch size, replay sizes, network widths
and updates per collected transition:

- ours: ``agents.rl.make_train_chunk`` (collection, replay insert and
  ``updates_per_step`` SAC updates per env step, ``lax.scan``-ned), jitted once;
  timed over ``--timed-env-steps`` env steps (whole train steps) after the replay
  buffer passed ``learning_starts`` and the chunk compiled;
- brax: ``brax.training.agents.sac.train`` on the same ``brax.envs.base.Env``
  (brax's own episode, vmap and auto-reset wrappers); its ``training/sps`` of the
  last training epoch (the first one includes compilation).

The two agents differ in one place we cannot align: ours encodes the state with
an MLP encoder into a latent shared by actor and critic (the MVDeepMDP paper's
feature extractor), brax feeds the raw state to both. Network sizes are written
into the result file.

brax 0.14's trainers call ``jax.device_put_replicated``, which current JAX
removed; ``_replicated_shim`` puts a few-line stand-in back for the duration of
brax's call (this benchmark only, not the library).
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import json
import math
import pathlib
import platform
import time
from collections.abc import Iterator
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

STATE_KEYS = ("proprio", "twist", "force")


@dataclasses.dataclass(frozen=True)
class SacBench:
    """Our SAC loop vs brax SAC on insertion with state observations.

    Attributes:
      num_envs: parallel env counts to measure (the paper's setting is 8).
      updates_per_transition: SAC updates per collected env step; each train step
        collects ``num_envs`` transitions and runs ``round(num_envs * this)`` updates
        (the paper: 1, one update per transition of its single robot).
      batch_size: SAC minibatch.
      hidden: actor and critic hidden widths (both trainers); our state encoder has
        one hidden layer of ``hidden[0]``.
      latent_dim: our encoder's latent size.
      learning_starts: transitions collected before updates begin (both).
      replay_capacity: replay buffer size (both).
      timed_env_steps: env steps per timed measurement, rounded up to whole train steps
        (``timed_train_steps``): every env count is timed over about the same number
        of transitions and updates (500 train steps at 8 envs, 32 at 128).
      episode_length: env steps per episode (both).
      skip_brax: measure ours only.
      out: JSON file to write (rewritten after every measurement).
    """

    num_envs: tuple[int, ...] = (8, 128)
    updates_per_transition: float = 1.0
    batch_size: int = 256
    hidden: tuple[int, ...] = (256, 256)
    latent_dim: int = 64
    learning_starts: int = 1024
    replay_capacity: int = 100_000
    timed_env_steps: int = 4000
    episode_length: int = 150
    skip_brax: bool = False
    out: pathlib.Path = pathlib.Path("bench_results/sac.json")

    def validate(self) -> SacBench:
        problems = []
        if not self.num_envs or min(self.num_envs) < 1:
            problems.append("--num-envs needs positive env counts")
        if self.updates_per_transition <= 0:
            problems.append("--updates-per-transition must be > 0")
        if self.timed_env_steps < 1 or self.batch_size < 1 or self.episode_length < 1:
            problems.append("--timed-env-steps, --batch-size and --episode-length must be >= 1")
        if self.learning_starts < self.batch_size:
            problems.append("--learning-starts must be >= --batch-size")
        if self.replay_capacity < self.learning_starts:
            problems.append("--replay-capacity must be >= --learning-starts")
        if not self.hidden or min(self.hidden) < 1:
            problems.append("--hidden needs positive widths")
        if problems:
            raise ValueError("invalid benchmark:\n  - " + "\n  - ".join(problems))
        return self


def updates_per_step(cfg: SacBench, num_envs: int) -> int:
    """SAC updates per train step of ``num_envs`` transitions (at least one)."""
    return max(1, round(num_envs * cfg.updates_per_transition))


def make_state_env():
    """The insertion env without cameras (part 1, layout 1)."""
    from envs.insertion.env import Insertion, InsertionConfig

    return Insertion(InsertionConfig(render=False))


def flat_state_env(env):
    """``env`` with its state streams concatenated into one vector ``obs`` (brax's SAC
    networks take an array; the insertion env's ``step`` never reads ``state.obs``) and
    the incoming metrics carried through ``step``, as brax's own envs do."""
    from brax.envs.base import Wrapper

    def flat(state):
        return state.replace(obs=jnp.concatenate([jnp.ravel(state.obs[k]) for k in STATE_KEYS]))

    class FlatState(Wrapper):
        def reset(self, rng):
            return flat(self.env.reset(rng))

        def step(self, state, action):
            out = self.env.step(state, action)
            # brax's wrappers add metrics (e.g. "reward") at reset and expect them back.
            return flat(out.replace(metrics={**state.metrics, **out.metrics}))

        @property
        def observation_size(self) -> int:
            sizes = self.env.observation_size
            return int(sum(math.prod(sizes[k]) for k in STATE_KEYS))

    return FlatState(env)


def our_config(cfg: SacBench, num_envs: int):
    """Our SAC agent on the concatenated state, sized like brax's."""
    from mjxrobust.agents.rl.config import default_config

    return default_config(
        "none",
        image_keys=(),
        state_keys=STATE_KEYS,
        state_fusion="concat",
        latent_dim=cfg.latent_dim,
        encoder_hidden_dims=(cfg.hidden[0],),
        hidden_dims=tuple(cfg.hidden),
        num_envs=num_envs,
        updates_per_step=updates_per_step(cfg, num_envs),
        batch_size=cfg.batch_size,
        replay_capacity=cfg.replay_capacity,
        learning_starts=cfg.learning_starts,
        episode_length=cfg.episode_length,
    )


def timed_train_steps(cfg: SacBench, num_envs: int) -> int:
    """Train steps of ``num_envs`` env steps each in one timed measurement."""
    return -(-cfg.timed_env_steps // num_envs)


def bench_ours(cfg: SacBench, num_envs: int) -> dict[str, Any]:
    """Env steps/s of ``agents.rl.make_train_chunk`` once updates run."""
    from mjxrobust.agents import rl

    env, agent_cfg = make_state_env(), our_config(cfg, num_envs)
    run = jax.jit(lambda k: rl.init_run_state(env, agent_cfg, k))(jax.random.key(0))
    warm_steps = -(-cfg.learning_starts // num_envs) + 1
    t0 = time.perf_counter()
    warm = jax.jit(rl.make_train_chunk(env, agent_cfg, warm_steps), donate_argnums=0)
    run, _ = warm(run)
    jax.block_until_ready(run)
    steps = timed_train_steps(cfg, num_envs)
    timed = jax.jit(rl.make_train_chunk(env, agent_cfg, steps), donate_argnums=0)
    timed = timed.lower(run).compile()
    setup = time.perf_counter() - t0
    best = math.inf
    for _ in range(2):
        t = time.perf_counter()
        run, metrics = timed(run)
        jax.block_until_ready((run, metrics))
        best = min(best, time.perf_counter() - t)
    env_steps = steps * num_envs
    return {
        "env_steps_per_s": env_steps / best,
        "updates_per_s": steps * agent_cfg.replay.updates_per_step / best,
        "timed_env_steps": env_steps,
        "seconds": best,
        "setup_seconds": setup,
        "finite": bool(np.isfinite(float(metrics["train/critic_loss"]))),
    }


@contextlib.contextmanager
def _replicated_shim() -> Iterator[None]:
    """``jax.device_put_replicated`` for brax 0.14 under a JAX that removed it: stack the
    leaves along a new leading device axis, which ``jax.pmap`` splits over ``devices``."""
    had = hasattr(jax, "device_put_replicated")
    if not had:

        def device_put_replicated(x, devices):
            return jax.tree.map(lambda a: jnp.stack([jnp.asarray(a)] * len(devices)), x)

        jax.device_put_replicated = device_put_replicated
    try:
        yield
    finally:
        if not had:
            del jax.device_put_replicated


def bench_brax(cfg: SacBench, num_envs: int) -> dict[str, Any]:
    """brax's SAC on the same env: ``training/sps`` of its last training epoch."""
    from brax.training.agents.sac import networks as sac_networks
    from brax.training.agents.sac import train as sac

    updates = updates_per_step(cfg, num_envs)
    prefill = -(-cfg.learning_starts // num_envs) * num_envs
    epoch_env_steps = timed_train_steps(cfg, num_envs) * num_envs
    records: list[dict[str, float]] = []

    def progress(step, metrics):
        if "training/sps" in metrics:
            records.append({"step": int(step), "sps": float(metrics["training/sps"])})

    t0 = time.perf_counter()
    with _replicated_shim():
        sac.train(
            environment=flat_state_env(make_state_env()),
            num_timesteps=prefill + 2 * epoch_env_steps,
            episode_length=cfg.episode_length,
            num_envs=num_envs,
            num_eval_envs=num_envs,
            batch_size=cfg.batch_size,
            grad_updates_per_step=updates,
            min_replay_size=cfg.learning_starts,
            max_replay_size=cfg.replay_capacity,
            num_evals=3,  # two training epochs: the first compiles, the second is timed
            network_factory=functools.partial(
                sac_networks.make_sac_networks, hidden_layer_sizes=tuple(cfg.hidden)
            ),
            progress_fn=progress,
            seed=0,
        )
    if not records:
        raise RuntimeError("brax SAC reported no training epochs")
    return {
        "env_steps_per_s": records[-1]["sps"],
        "updates_per_s": records[-1]["sps"] / num_envs * updates,
        "timed_env_steps": epoch_env_steps,
        "epochs": records,
        "total_seconds": time.perf_counter() - t0,
    }


def run_sac_bench(cfg: SacBench) -> dict[str, Any]:
    """Both trainers for every env count; the JSON is rewritten after each measurement."""
    cfg.validate()
    import brax

    results: dict[str, Any] = {
        "benchmark": "sac",
        "device": jax.devices()[0].device_kind,
        "backend": jax.default_backend(),
        "jax": jax.__version__,
        "brax": brax.__version__,
        "python": platform.python_version(),
        "config": {k: str(v) for k, v in dataclasses.asdict(cfg).items()},
        "networks": {
            "ours": f"state MLP encoder ({cfg.hidden[0]},) -> latent {cfg.latent_dim}; "
            f"actor and twin critic MLPs {tuple(cfg.hidden)} on the latent",
            "brax": f"actor and twin critic MLPs {tuple(cfg.hidden)} on the raw state",
        },
        "shim": "jax.device_put_replicated stand-in for brax's trainer (bench only)",
        "runs": [],
    }
    for n in cfg.num_envs:
        row: dict[str, Any] = {"num_envs": n, "updates_per_step": updates_per_step(cfg, n)}
        row["ours"] = bench_ours(cfg, n)
        if not cfg.skip_brax:
            row["brax"] = bench_brax(cfg, n)
            row["ours_over_brax"] = row["ours"]["env_steps_per_s"] / row["brax"]["env_steps_per_s"]
        print(json.dumps(row), flush=True)
        results["runs"].append(row)
        cfg.out.parent.mkdir(parents=True, exist_ok=True)
        cfg.out.write_text(json.dumps(results, indent=2) + "\n")
    return results
