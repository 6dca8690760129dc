"""RL experiments on PCB insertion (MVDeepMDP paper, Sec. IV): config dataclasses and presets.

A preset is a plain function returning an ``ExperimentConfig``; the launcher
(``python -m train.rl PRESET [--field value ...]``) overrides any field from the
command line, and a misspelt field is an error.

Every method preset trains on electronic part 1 and PCB layout 1 (Sec. IV-B)
with the two tool cameras and the three state streams (pose, twist, F/T), each
its own modality ("the feature extractor design outlined in Section III-B for
all the algorithms", Sec. IV-C). The start height rises linearly from 2 mm to
20 mm over training (Sec. IV-B). The cameras are the paper's 128 x 128, and the image
encoders' four conv layers (the paper's 32-64-128-256 filters and spatial softmax) use
strides 2-2-2-1, which the paper does not give: they leave a 16 x 16 map for the
keypoints and cost about a fourteenth of strides 2-1-1-1 (``docs/benchmarks.md``).
Sizes we chose where the paper is silent:
episodes of 150 steps (15 s at 10 Hz, above the paper's longest mean insertion
time of 13.85 s), 8 envs with 8 updates per step (one update per collected
transition, as the paper's single robot), and a replay buffer that holds all
50,000 training transitions (9.8 GB at 128 x 128; ``--env.height 64 --env.width 64``
for the earlier runs' 64 px, 2.5 GB).
"""

from __future__ import annotations

import dataclasses
import pathlib
from collections.abc import Callable
from typing import Literal

from envs.insertion.env import POSE_ERROR_FIELDS, InsertionConfig
from lab import rundir
from mjxrobust.agents.rl.config import SACConfig, default_config, tiny_config

# Fields added since runs began whose new default changes the objective, with the value
# that reproduces those runs (``lab.rundir``: resuming and loading a run alike). Runs from
# before the target-pose estimation error observed the exact insertion pose (error 0).
LEGACY_VALUES = {
    "agent.representation.kl_balance": None,
    **{f"env.{name}": 0.0 for name in POSE_ERROR_FIELDS},
}

STATE_KEYS = ("proprio", "twist", "force")
SaveBuffer = Literal["auto", "always", "never"]


@dataclasses.dataclass(frozen=True)
class CurriculumConfig:
    """The start-height curriculum (Sec. IV-B): linear in collected env steps.

    ``h(t) = start + (end - start) * min(t / env_steps, 1)`` metres, evaluated at
    every train step from the env steps collected before it and passed to
    every reset of that step (``Insertion.reset_at``).

    Attributes:
      start: lead-tip height above the board at the start of training, metres.
      end: height reached at the end of the ramp, metres (evaluation uses ``env.start_height``).
      env_steps: env steps over which the height rises; 0 = ``train.env_steps``.
        Fix it when a run may be extended by raising ``train.env_steps``.
      enabled: False trains at ``env.start_height`` throughout.
    """

    start: float = 0.002
    end: float = 0.02
    env_steps: int = 0
    enabled: bool = True


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """The training loop (all counts in collected env steps, E per train step).

    Attributes:
      env_steps: total env steps to collect (the paper: 50,000).
      chunk: train steps (each E env steps and K updates) per jitted call (a ``lax.scan``).
      log_every: env steps between rows of ``metrics.jsonl`` and TensorBoard.
      checkpoint_every: env steps between checkpoints (rounded up to whole chunks).
      keep: checkpoints kept.
      max_minutes: wall-clock budget of this invocation's training loop (0 = none); when
        it runs out the loop checkpoints and moves on to the evaluation, and re-running
        the command resumes towards ``env_steps``.
      save_buffer: whether checkpoints hold the replay buffer. "auto": when it is at most
        ``buffer_limit_gb`` (then a resumed run continues exactly as an uninterrupted
        one); "never": a resumed run starts from an empty buffer, collecting
        ``agent.replay.learning_starts`` random transitions again before updating.
      buffer_limit_gb: the "auto" threshold, GiB.
      fast_compile: compile with XLA's backend optimisation off (level 0): CPU compiles
        about 2.5x faster, programs run slower. For smoke runs and tests.
    """

    env_steps: int = 50_000
    chunk: int = 25
    log_every: int = 1_000
    checkpoint_every: int = 10_000
    keep: int = 2
    max_minutes: float = 0.0
    save_buffer: SaveBuffer = "auto"
    buffer_limit_gb: float = 4.0
    fast_compile: bool = False


@dataclasses.dataclass(frozen=True)
class EvalConfig:
    """The evaluation after training (episodes from the "eval" seed split).

    Attributes:
      episodes: evaluation episodes (the paper: 100 trials); 0 skips it.
      steps: env steps per episode; 0 = ``agent.replay.episode_length``.
      batch_size: episodes per jitted rollout.
      pad_adaptation: PAD agents adapt their encoder at test time (Sec. IV-C); ignored
        by the other objectives.
    """

    episodes: int = 100
    steps: int = 0
    batch_size: int = 100
    pad_adaptation: bool = True


@dataclasses.dataclass(frozen=True)
class ExperimentConfig:
    """One RL experiment: env, agent, curriculum, training, evaluation.

    Attributes:
      name: the preset's name (the default run directory is ``runs/<name>``).
      run_dir: run directory; re-running with the same one resumes.
      seed: drives initialisation, collection, updates and evaluation (replaces
        ``agent.seed``).
      seeds: train these seeds side by side in one compiled program (``vmap`` over a
        seed axis; ``seed`` is then unused). Seed ``k`` has its own run directory
        ``<run dir>-seed<k>`` with the config, checkpoints, metrics and report of a run
        of ``--seed k`` alone, so evaluation, robustness suites and resuming treat it as
        one; it ends where training it alone ends.
      env: the insertion task (part, layout, block, cameras); its ``start_height`` is
        the evaluation height, training follows ``curriculum``.
      agent: the SAC-family agent.
      curriculum: the start-height curriculum.
      train: the training loop.
      eval: the final evaluation.
    """

    name: str = "insertion-mvdeepmdp-gpoe"
    run_dir: pathlib.Path | None = None
    seed: int = 0
    seeds: tuple[int, ...] = ()
    env: InsertionConfig = InsertionConfig()
    agent: SACConfig = dataclasses.field(default_factory=lambda: default_config("mvdeepmdp"))
    curriculum: CurriculumConfig = CurriculumConfig()
    train: TrainConfig = TrainConfig()
    eval: EvalConfig = EvalConfig()

    @property
    def resolved_run_dir(self) -> pathlib.Path:
        return self.run_dir or pathlib.Path("runs") / self.name

    def seed_runs(self) -> tuple[ExperimentConfig, ...]:
        """The runs of ``--seeds`` (``lab.rundir.seed_runs``); ``(self,)`` without."""
        return rundir.seed_runs(self)

    def validate(self) -> ExperimentConfig:
        """Checks the combination; ValueError naming the fields to change."""
        self.agent.validate()
        self.env.validate()
        problems = []
        problems += rundir.check_seeds(self.seeds)
        if self.agent.uses_images and not self.env.render:
            problems.append("agent.image_keys needs camera frames: set --env.render True")
        if self.train.env_steps < self.agent.replay.num_envs:
            problems.append("train.env_steps must cover one step of agent.replay.num_envs envs")
        for name in ("chunk", "log_every", "checkpoint_every", "keep"):
            if getattr(self.train, name) < 1:
                problems.append(f"train.{name} must be >= 1")
        if self.eval.episodes < 0 or self.eval.steps < 0 or self.eval.batch_size < 1:
            problems.append("eval.episodes and eval.steps must be >= 0, eval.batch_size >= 1")
        c = self.curriculum
        if c.enabled and not (0.0 < c.start <= 0.05 and 0.0 < c.end <= 0.05):
            problems.append("curriculum.start and curriculum.end must be in (0, 0.05] m")
        if c.env_steps < 0:
            problems.append("curriculum.env_steps must be >= 0")
        if problems:
            raise ValueError("invalid experiment:\n  - " + "\n  - ".join(problems))
        return self


# The methods of Sec. IV-C and the ablations of Sec. IV-G: (objective, SACConfig overrides).
METHODS: dict[str, tuple[str, dict]] = {
    "sac": ("none", {}),
    "drq": ("drq", {}),
    "svea": ("svea", {}),
    "pad": ("pad", {}),
    "deepmdp": ("deepmdp", {}),
    "dbc": ("dbc", {}),
    "mvdeepmdp-poe": ("mvdeepmdp", {"fusion": "poe"}),
    "mvdeepmdp-gpoe": ("mvdeepmdp", {"fusion": "gpoe"}),
    # Sec. IV-G (2): state streams concatenated into one modality; (3) the same with symlog.
    "mvdeepmdp-concat": ("mvdeepmdp", {"fusion": "gpoe", "state_fusion": "concat"}),
    "mvdeepmdp-concat-symlog": (
        "mvdeepmdp",
        {"fusion": "gpoe", "state_fusion": "concat", "symlog": True},
    ),
}

PAPER_AGENT = {
    "state_keys": STATE_KEYS,
    "num_envs": 8,
    "updates_per_step": 8,
    "replay_capacity": 50_000,
    "learning_starts": 1_000,
    "episode_length": 150,
    "cnn_strides": (2, 2, 2, 1),
}

CAMERA = 128  # the paper's camera side, pixels


def _insertion(method: str) -> ExperimentConfig:
    objective, overrides = METHODS[method]
    agent = default_config(objective, **{**PAPER_AGENT, **overrides})
    env = InsertionConfig(height=CAMERA, width=CAMERA)
    return ExperimentConfig(name=f"insertion-{method}", env=env, agent=agent).validate()


def insertion_sac_state() -> ExperimentConfig:
    """SAC on the state streams only (pose, twist, F/T), no cameras: the state-based reference."""
    agent = default_config("none", **{**PAPER_AGENT, "image_keys": ()})
    env = InsertionConfig(render=False)
    return ExperimentConfig(name="insertion-sac-state", env=env, agent=agent).validate()


def rl_smoke() -> ExperimentConfig:
    """About a CPU minute: tiny MVDeepMDP-gPoE over the three state streams, 256 env steps.

    No cameras (add ``--env.render True --env.height 16 --env.width 16 --agent.image-keys
    rgb`` for the image path). The curriculum's horizon is fixed, so a run stopped
    early and resumed with a larger ``--train.env-steps`` sees the same schedule.
    """
    agent = tiny_config(
        "mvdeepmdp",
        image_keys=(),
        state_keys=STATE_KEYS,
        latent_dim=4,
        encoder_hidden_dims=(16,),
        model_hidden_dims=(16,),
        hidden_dims=(16,),
        num_envs=4,
        batch_size=16,
        replay_capacity=512,
        learning_starts=32,
        episode_length=20,
    )
    return ExperimentConfig(
        name="rl-smoke",
        env=InsertionConfig(render=False),
        agent=agent,
        curriculum=CurriculumConfig(env_steps=256),
        train=TrainConfig(
            env_steps=256,
            chunk=8,
            log_every=32,
            checkpoint_every=64,
            keep=2,
            fast_compile=True,
        ),
        eval=EvalConfig(episodes=8, steps=20, batch_size=8),
    ).validate()


PRESETS: dict[str, Callable[[], ExperimentConfig]] = {
    f"insertion-{method}": (lambda m=method: _insertion(m)) for method in METHODS
}
PRESETS["insertion-sac-state"] = insertion_sac_state
PRESETS["rl-smoke"] = rl_smoke
