"""The fused latents of a trained RL insertion run by part type (Fig. 5 of MVDeepMDP).

``python -m eval.inspect RUN_DIR`` on a ``python -m train.rl`` run comes here. It
rolls the run's policy out on every electronic part type (``variants.PARTS``,
default 1-7; the run's own layout, the eval-split initial poses of
``eval.rl_robustness``, deterministic actions, no PAD adaptation), records the
agent's fused latent ``z`` at every step of every episode until it ends, and
writes to ``RUN_DIR/inspect/`` (or ``--out``):

* ``fused_latents.png`` (Fig. 5 of MVDeepMDP, Sec. IV-E): a 2-D projection of all
  recorded ``z``, one colour per part type; t-SNE when scikit-learn is importable,
  else PCA, as the title says. ``z`` is the joint posterior mean: the PoE or gPoE
  mean (Eq. 2-3, 5-6), or the concatenated per-modality means for "concat" fusion
  (SAC, DrQ, SVEA, PAD, DeepMDP, DBC).
* ``fused_latents.npz``: ``z [N, Dz]``, ``part [N]`` and the projected
  ``points [N, 2]``, for plotting elsewhere.

A part type changes the compiled MJX model; parts are grouped by model family
(``eval.rl_robustness.model_groups``), and each group is one compiled, batched
rollout that takes the model as an argument.
"""

from __future__ import annotations

import dataclasses
import pathlib
from collections.abc import Callable, Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import tyro
from brax.envs.base import Env
from tqdm import tqdm

from envs.insertion import variants
from eval import rl_robustness
from lab import cli, rundir
from lab import rl as rl_lab
from lab.configs.rl import ExperimentConfig
from lab.plots import ProjectFn, project_2d, save_figure
from lab.policy import load_policy
from mjxrobust import viz
from mjxrobust.agents import rl
from mjxrobust.agents.rl import learner
from mjxrobust.agents.rl import networks as nets
from mjxrobust.rollout import episode_keys

PICTURE = "fused_latents"


@dataclasses.dataclass(frozen=True)
class InspectRLConfig:
    """The fused-latent picture of one ``python -m train.rl`` run (Fig. 5 of MVDeepMDP).

    Attributes:
      run_dir: the run directory (``python -m train.rl PRESET --run-dir DIR``).
      out: where the picture goes (default ``RUN_DIR/inspect``).
      parts: electronic part types to roll out on (``envs.insertion.variants.PARTS``).
      episodes: episodes per part type (eval-split initial poses, the same for every part).
      steps: env steps per episode; 0 = the run's evaluation length.
      seed: seed of the eval-split episode keys and of the projection.
      checkpoint: checkpoint (env step) to load (default: the latest).
      fast_compile: compile with XLA's backend optimisation off (faster CPU compiles).
    """

    run_dir: tyro.conf.Positional[pathlib.Path]
    out: pathlib.Path | None = None
    parts: tuple[int, ...] = tuple(variants.PARTS)
    episodes: int = 4
    steps: int = 0
    seed: int = 0
    checkpoint: int | None = None
    fast_compile: bool = False

    def validate(self) -> None:
        """ValueError naming the flag to change."""
        if self.episodes < 1 or self.steps < 0:
            raise ValueError(f"--episodes must be >= 1 and --steps >= 0; got "
                             f"{self.episodes} and {self.steps}")  # fmt: skip
        check_parts(self.parts)


def check_parts(parts: Sequence[int]) -> None:
    """ValueError unless ``parts`` is a non-empty list of distinct known part types."""
    unknown = [p for p in parts if p not in variants.PARTS]
    if unknown or not parts or len(set(parts)) != len(parts):
        raise ValueError(
            f"--parts {list(parts)}: give distinct part types from "
            f"{sorted(variants.PARTS)} (unknown: {unknown})"
        )


def is_rl_run(path: str | pathlib.Path) -> bool:
    """Whether ``path`` holds the ``config.json`` of ``train.rl`` (``lab.rundir.run_kind``)."""
    return rundir.run_kind(path) == "rl"


def rl_run_in(args: Sequence[str]) -> bool:
    """Whether a command-line argument names an RL run directory (``eval.inspect``'s dispatch)."""
    return any(not a.startswith("-") and is_rl_run(a) for a in args)


# -- latents -------------------------------------------------------------------------------


def fused_latent(agent: learner.TrainState, obs: dict[str, jax.Array]) -> jax.Array:
    """The joint posterior mean ``z [B, Dz]`` of a batched observation, all modalities present.

    PoE / gPoE: the fused Gaussian's mean (MVDeepMDP Eq. 2-3, 5-6); concat: the
    per-modality means side by side. It is the actor's input in deterministic acting.
    """
    spec = agent.spec
    mask = jnp.ones((jax.tree.leaves(obs)[0].shape[0], spec.num_modalities))
    # The key only draws the encoder's samples, which the mean does not use.
    enc = nets.encode(spec.config, spec.encoder, agent.params["encoder"], obs, mask,
                      jax.random.key(0), sample=False)  # fmt: skip
    return enc.fused_mean


def make_latent_rollout(env: Env, num_steps: int) -> Callable:
    """``fn(agent, sys, keys [E]) -> (z [E, T, Dz], alive [E, T])``: one episode per key.

    Deterministic actions on the MJX model ``sys`` (``lab.rl.with_model``); ``z``
    is ``fused_latent`` of the observation at each step ``t < T = num_steps``,
    ``alive`` whether the episode had not ended (success or failure) before ``t``.
    """

    def fn(agent: learner.TrainState, sys: Any, keys: jax.Array):
        e = rl_lab.with_model(env, sys)
        state = jax.vmap(e.reset)(keys)
        key_steps = jax.random.fold_in(keys[0], 1)

        def latent_body(carry, t):
            state, alive = carry
            obs = rl.as_obs_dict(state.obs)
            z = fused_latent(agent, obs)
            action = learner.act(agent, obs, jax.random.fold_in(key_steps, t), deterministic=True)
            nxt = jax.vmap(e.step)(state, action)
            return (nxt, alive & (nxt.done <= 0)), (z, alive)

        alive = jnp.ones(keys.shape[0], bool)
        steps = jnp.arange(num_steps, dtype=jnp.int32)
        _, (z, alive) = jax.lax.scan(latent_body, (state, alive), steps)
        return jnp.swapaxes(z, 0, 1), jnp.swapaxes(alive, 0, 1)

    return fn


def collect_latents(
    exp: ExperimentConfig,
    agent: learner.TrainState,
    parts: Sequence[int],
    episodes: int,
    steps: int,
    seed: int,
    compile_options: dict[str, Any] | None = None,
    progress: bool = False,
) -> tuple[np.ndarray, np.ndarray]:
    """Fused latents of ``episodes`` episodes of ``steps`` steps on each part type.

    Each part runs in the experiment's env with ``part`` swapped (``block`` 0); parts
    of one model family share one compiled rollout (``model_groups``). Steps after an
    episode's end are dropped.

    Args:
      exp: the run's experiment config.
      agent: its agent (trained, or fresh from ``learner.init``).
      parts: part types (``variants.PARTS`` keys).
      episodes: episodes per part (eval-split keys ``0..episodes-1`` of ``seed``).
      steps: env steps per episode.
      seed: seed of the episode keys.
      compile_options: XLA compile options (e.g. ``lab.rl.FAST_COMPILE``).
      progress: show a progress bar over the model families.

    Returns:
      ``(z [N, Dz] float32, part [N] int)``, the parts in ``parts`` order.
    """
    check_parts(parts)
    envs = [rl_lab.make_env(exp, part=p, block=0) for p in parts]
    keys = episode_keys(seed, "eval", 0, episodes)
    found: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    groups = rl_robustness.model_groups(envs)
    for idx, models in tqdm(groups, desc="fused latents", unit="family", disable=not progress):
        fn = make_latent_rollout(envs[idx[0]], steps)
        compiled = jax.jit(fn).lower(agent, models[0], keys).compile(compile_options)
        for i, model in zip(idx, models, strict=True):
            z, alive = (np.asarray(x) for x in compiled(agent, model, keys))
            found[i] = (z[alive], np.full(int(alive.sum()), parts[i]))
    z = np.concatenate([found[i][0] for i in range(len(parts))])
    return z.astype(np.float32), np.concatenate([found[i][1] for i in range(len(parts))])


# -- the picture ---------------------------------------------------------------------------


def latent_name(config: rl.SACConfig) -> str:
    """What ``z`` is, for the title."""
    if config.encoder.fusion == "concat":
        return "concatenated per-modality means"
    return f"{'gPoE' if config.encoder.fusion == 'gpoe' else 'PoE'} mean"


def part_label(part: int) -> str:
    """Legend label of a part type: ``Type 2 (TO-92 transistor, ...)``."""
    return f"Type {part} ({variants.PARTS[part].name})"


def save_scatter(
    path: pathlib.Path, points: np.ndarray, part: np.ndarray, parts: Sequence[int], seed: int,
    title: str,
) -> pathlib.Path:  # fmt: skip
    """Scatter of 2-D points, one colour per part type, drawn in a random order so that
    overlapping clusters show every colour (Fig. 5 of MVDeepMDP).

    Args:
      path: PNG to write.
      points: [N, 2]; part: [N] part type of each point; parts: the legend's part types.
      seed: seed of the draw order; title: figure title.
    """
    plt = viz.pyplot()
    colour = {p: f"C{j % 10}" for j, p in enumerate(parts)}
    order = np.random.default_rng(seed).permutation(len(points))
    fig, ax = plt.subplots(figsize=(6.5, 5.5))
    ax.scatter(points[order, 0], points[order, 1], s=10, alpha=0.7,
               c=[colour[int(p)] for p in part[order]])  # fmt: skip
    for p in parts:  # legend entries only
        ax.scatter([], [], s=10, color=colour[p], label=part_label(p))
    ax.legend(fontsize=7, loc="best")
    ax.set_title(title, fontsize=8)
    return save_figure(fig, plt, path)


def write_picture(
    out: pathlib.Path,
    z: np.ndarray,
    part: np.ndarray,
    parts: Sequence[int],
    title: str,
    seed: int,
    project_fn: ProjectFn | None = None,
) -> dict[str, pathlib.Path]:
    """Writes ``fused_latents.png`` and ``.npz`` to ``out``; returns ``{name: path}``.

    Args:
      out: output directory.
      z: [N, Dz] latents; part: [N] their part types; parts: the legend's part types.
      title: the first title lines (run, method, step); projection and counts are added.
      seed: seed of the projection.
      project_fn: ``(x, seed) -> (points [N, 2], name)``; None: ``project_2d`` (t-SNE or PCA).
    """
    points, method = (project_fn or project_2d)(z, seed)
    png = save_scatter(
        out / f"{PICTURE}.png", points, part, parts, seed,
        f"{title}\n{method} of {len(z)} points, coloured by part type (MVDeepMDP Fig. 5)",
    )  # fmt: skip
    npz = out / f"{PICTURE}.npz"
    np.savez(npz, z=z, part=part, points=np.asarray(points, np.float32))
    return {PICTURE: png, f"{PICTURE}_data": npz}


def inspect_run(cfg: InspectRLConfig, progress: bool = True) -> dict[str, pathlib.Path]:
    """Rolls the run out on every part and writes its picture; returns ``{name: path}``.

    Raises:
      ValueError: bad flags, or a directory that is not an RL run (or has no checkpoint).
    """
    cfg.validate()  # bad flags fail before anything loads
    loaded = load_policy(cfg.run_dir, cfg.checkpoint, kind="rl")
    exp, agent, step = loaded.config, loaded.agent, loaded.step
    steps = cfg.steps or rl_lab.eval_steps(exp)
    options = rl_lab.FAST_COMPILE if cfg.fast_compile else None
    z, part = collect_latents(exp, agent, cfg.parts, cfg.episodes, steps, cfg.seed, options,
                              progress)  # fmt: skip
    method = rl_robustness.METHOD_LABELS.get(exp.name, exp.name)
    title = (
        f"{pathlib.Path(cfg.run_dir).resolve().name} ({method}, env step {step})\n"
        f"fused latent z: {latent_name(exp.agent)}, Dz = {z.shape[1]}; "
        f"{cfg.episodes} episodes x {steps} steps per part"
    )
    out = cfg.out or pathlib.Path(cfg.run_dir) / "inspect"
    return write_picture(out, z, part, cfg.parts, title, cfg.seed)


def main() -> None:
    """``python -m eval.inspect RUN_DIR [flags]`` for an RL run."""
    cfg = tyro.cli(InspectRLConfig, prog="python -m eval.inspect")
    with cli.error_tail():
        written = inspect_run(cfg)
    for name, path in written.items():
        print(f"{name}: {path}")
