"""Imitation experiments: the config dataclasses and their named presets.

A preset is a plain function returning an ``ExperimentConfig``; the launcher
(``python -m train.imitation PRESET [--field value ...]``) overrides any field
from the command line, and a misspelt field is an error.

Presets: ``pusht-<method>-<obs>``, ``pusht-quick`` and ``smoke`` on Push-T;
``colosseum-<method>`` (DisDP's five methods, one task-conditioned policy over the
registered tabletop tasks of DisDP's ten, ``data.tasks``), ``libero-<suite>-<method>``
(the same over the ten tasks of one of LIBERO's suites, Object, Spatial or Goal, two
cameras, DisDP's LIBERO recipe), ``boxplace-<suite>-<method>`` (over one suite of
the box pick-and-place stand-ins, four tasks) and their CPU check ``smoke-multitask``.
"""

from __future__ import annotations

import dataclasses
import pathlib
from collections.abc import Callable
from typing import Any, Literal

from envs import registry
from envs.tabletop import boxplace as tabletop_boxplace
from envs.tabletop import libero_scene as tabletop_libero_scene
from lab import rundir
from mjxrobust.agents.imitation.config import (
    ENV_SIZES,
    PolicyConfig,
    default_config,
    tiny_config,
)

ObsMode = Literal["image", "hybrid", "state"]
ActionMode = Literal["absolute", "delta"]
# Fields added since runs began whose value changes what a run does, with the value that
# reproduces runs from before (``lab.rundir``: resuming and loading a run alike).
LEGACY_VALUES = {"action_mode": "absolute"}
# A preset's policy leaves the sizes the env fixes to ``resolve``.
FROM_ENV = dict.fromkeys(ENV_SIZES)


@dataclasses.dataclass(frozen=True)
class DataConfig:
    """Where demonstrations come from.

    Attributes:
      env: registered task name.
      demos: demonstration store directory; collected with the expert if absent.
      num_demos: episodes used for training (the first ones of the store).
      collect_if_missing: collect ``collect_demos`` expert episodes when ``demos`` is
        absent.
      collect_demos: episodes collected then; 0 collects ``num_demos``. More than
        ``num_demos`` keeps the rest out of training (DisDP's LIBERO runs train on 60 % of
        LIBERO's 50 demos per task).
      action_noise: DART noise of that collection (``train.collect --action-noise``).
      tasks: registered task names of a multi-task policy (DisDP Sec. 4); empty for a
        single-task one on ``env``. When given, ``env`` is unused, task ``i`` (the
        policy's ``obs["task"] == i``) has its store at ``demos / tasks[i]`` with
        ``num_demos`` episodes, and ``policy.num_tasks`` must equal ``len(tasks)``.
      collect_steps: steps per collected episode (0: the env's episode length).
      frame_cache: render the camera frames of every stored state once, before training,
        and sample them from device memory instead of rendering each batch (the same
        batches). Costs episodes x steps x cameras x H x W x 3 bytes per task, e.g.
        0.74 GB for 100 tabletop demos of 150 steps, four cameras at 64x64. None (the
        default) decides by the device: on when the frames take at most half of an
        accelerator's memory, off on a CPU or when they do not fit; the run says which.
      mechanics: Push-T's mechanics for training, collection and evaluation
        ("gym-pusht" or "mjx-friction"; "" keeps the env's default, gym-pusht's).
    """

    env: str = "pusht"
    demos: pathlib.Path = pathlib.Path("data/pusht")
    num_demos: int = 200
    collect_if_missing: bool = True
    collect_demos: int = 0
    action_noise: float = 0.0
    tasks: tuple[str, ...] = ()
    collect_steps: int = 0
    frame_cache: bool | None = None
    mechanics: str = ""


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """The training loop.

    Attributes:
      steps: total gradient steps.
      batch_size: samples per step (split over devices).
      chunk: gradient steps per jitted call (a ``lax.scan``). On a CPU use 1:
        XLA's CPU backend runs the convolutions of a scanned update about 20x
        slower than those of a single jitted update.
      log_every: steps between rows of ``metrics.jsonl`` and TensorBoard.
      checkpoint_every: steps between checkpoints (rounded up to whole chunks).
      keep: checkpoints kept.
      max_minutes: wall-clock budget of this invocation's training loop (0 = none);
        when it runs out the loop checkpoints and moves on to the evaluation, and
        re-running the command resumes towards ``steps``.
      override_schedule: let ``steps`` and ``policy.optim.total_steps`` (where a cosine schedule's
        learning rate reaches 0) disagree: train past the schedule's end, and change
        ``policy.optim.total_steps`` when resuming. Off, such a command is refused.
    """

    steps: int = 20_000
    batch_size: int = 256
    chunk: int = 100
    log_every: int = 100
    checkpoint_every: int = 2_000
    keep: int = 3
    max_minutes: float = 0.0
    override_schedule: bool = False


@dataclasses.dataclass(frozen=True)
class EvalConfig:
    """The evaluation after training.

    Attributes:
      episodes: evaluation episodes (drawn from the "eval" seed split); 0 skips it.
      steps: env steps per episode; 0 keeps the env's episode length.
      batch_size: episodes per jitted rollout.
      mechanics: Push-T mechanics the policy is also evaluated under, on the same
        episodes (a physics variation, e.g. "mjx-friction"); the report's robustness
        table sets each beside the nominal. Empty for none.
    """

    episodes: int = 1000
    steps: int = 0
    batch_size: int = 1000
    mechanics: tuple[str, ...] = ()


@dataclasses.dataclass(frozen=True)
class ExperimentConfig:
    """One imitation experiment: data, policy, training, evaluation.

    Attributes:
      name: the preset's name (the default run directory is ``runs/<name>``).
      run_dir: run directory; re-running with the same one resumes.
      seed: drives initialisation, batches and evaluation.
      seeds: train these seeds side by side in one compiled program (``vmap`` over a
        seed axis, the demonstrations shared; ``seed`` is then unused). Seed ``k`` has
        its own run directory ``<run dir>-seed<k>`` holding what a run of ``--seed k``
        alone holds, so evaluation, suites and resuming treat it as one.
      obs_mode: "image" (cameras only), "hybrid" (cameras + TCP position) or "state"
        (no cameras; TCP position and block pose, Diffusion Policy's low-dim Push-T).
      action_mode: the env's action space the policy predicts in: "delta" (offsets of the
        tool target from the tool, the default: centimetre moves keep their resolution
        after normalisation) or "absolute" (position targets, the benchmark's).
      policy: the policy and its optimiser.
      data: demonstrations.
      train: the training loop.
      eval: the final evaluation.
    """

    name: str = "pusht-beso-image"
    run_dir: pathlib.Path | None = None
    seed: int = 0
    seeds: tuple[int, ...] = ()
    obs_mode: ObsMode = "image"
    action_mode: ActionMode = "delta"
    policy: PolicyConfig = dataclasses.field(default_factory=lambda: default_config("beso"))
    data: DataConfig = DataConfig()
    train: TrainConfig = TrainConfig()
    eval: EvalConfig = EvalConfig()

    @property
    def resolved_run_dir(self) -> pathlib.Path:
        return self.run_dir or pathlib.Path("runs") / self.name

    def seed_runs(self) -> tuple[ExperimentConfig, ...]:
        """The runs of ``--seeds`` (``lab.rundir.seed_runs``); ``(self,)`` without."""
        return rundir.seed_runs(self)

    @property
    def task_names(self) -> tuple[str, ...]:
        """The tasks trained on: ``data.tasks``, or ``(data.env,)`` for a single task."""
        return self.data.tasks or (self.data.env,)

    @property
    def multitask(self) -> bool:
        """Whether the policy is task-conditioned over ``data.tasks``."""
        return bool(self.data.tasks)

    def validate(self) -> ExperimentConfig:
        """Checks the data and policy settings together; returns the config when valid.

        Raises:
          ValueError: naming the fields to change.
        """
        self.policy.validate()
        if rundir.check_seeds(self.seeds):
            raise ValueError(rundir.check_seeds(self.seeds)[0])
        tasks, n = self.data.tasks, self.policy.num_tasks
        registry.check_names(self.task_names)
        if self.data.collect_demos and self.data.collect_demos < self.data.num_demos:
            raise ValueError(
                f"--data.collect-demos {self.data.collect_demos} is below --data.num-demos "
                f"{self.data.num_demos}: collect at least the demos trained on (0 collects "
                "exactly those)"
            )
        if len(set(tasks)) != len(tasks):
            raise ValueError(f"--data.tasks repeats a task: {list(tasks)}")
        if n is not None and n != len(tasks):
            raise ValueError(
                f"--policy.num-tasks {n} must equal the {len(tasks)} tasks of --data.tasks "
                f"{list(tasks)} (0 for a single-task policy)"
            )
        if self.data.mechanics:
            config_cls = registry.spec(self.data.env).config_cls
            if self.multitask or "mechanics" not in {
                f.name for f in dataclasses.fields(config_cls)
            }:
                raise ValueError(
                    f"--data.mechanics is for single-task Push-T runs; {list(self.task_names)} "
                    "have no mechanics to choose"
                )
            dataclasses.replace(config_cls(), mechanics=self.data.mechanics).validate()
        if self.eval.mechanics:
            config_cls = registry.spec(self.data.env).config_cls
            fields = {f.name for f in dataclasses.fields(config_cls)}
            if self.multitask or "mechanics" not in fields:
                raise ValueError(
                    f"--eval.mechanics is for single-task Push-T runs; {list(self.task_names)} "
                    "have no mechanics to vary"
                )
            for m in self.eval.mechanics:
                dataclasses.replace(config_cls(), mechanics=m).validate()
        return self


def env_sizes(cfg: ExperimentConfig, env: Any) -> dict[str, int]:
    """The policy sizes (``ENV_SIZES``) that the env and the data fix: the cameras of
    the env's observation spec (``env.observation_size["rgb"]``; none with
    ``obs_mode="state"``), its proprio features (none with ``obs_mode="image"``), its
    ``action_size``, and the tasks of ``data.tasks``.

    Raises:
      ValueError: when the observations the ``obs_mode`` needs are not in the spec.
    """
    spec = env.observation_size
    sizes = {"action_dim": int(env.action_size), "num_tasks": len(cfg.data.tasks)}
    for key, field, skip in (("rgb", "num_cams", "state"), ("proprio", "proprio_dim", "image")):
        if cfg.obs_mode == skip:
            sizes[field] = 0
        elif key not in spec:
            raise ValueError(
                f"--obs-mode {cfg.obs_mode} needs {key!r} observations, which the env "
                f"{type(env).__name__} does not give (its observations: {sorted(spec)})"
            )
        else:
            sizes[field] = int(spec[key][0])
    return sizes


def resolve(cfg: ExperimentConfig, env: Any, task: str | None = None) -> ExperimentConfig:
    """``cfg`` with the policy sizes the env fixes (``env_sizes``) filled in, validated:
    what a run records in ``config.json``. A size the config already sets must equal
    the env's; resolving against every task's env in turn checks that they agree.

    Raises:
      ValueError: naming each flag whose value contradicts the env (``task``, or
        ``data.env``, named as the env), or any other invalid setting.
    """
    sizes = env_sizes(cfg, env)
    policy = cfg.policy
    wrong = [
        f"--policy.{name.replace('_', '-')} {getattr(policy, name)} "
        f"({'--data.tasks' if name == 'num_tasks' else 'the env'} gives {value})"
        for name, value in sizes.items()
        if getattr(policy, name) is not None and getattr(policy, name) != value
    ]
    if wrong:
        raise ValueError(
            f"{'; '.join(wrong)}: the env {task or cfg.data.env} fixes these sizes "
            f"(obs mode {cfg.obs_mode!r}); leave them out, they are filled in from it"
        )
    return dataclasses.replace(cfg, policy=policy.replace(**sizes).validate()).validate()


def _pusht(name: str, kind: str, obs_mode: ObsMode) -> ExperimentConfig:
    """The papers' policy on Push-T, executing Ta = 4 of the H = 16 predicted actions.

    Fewer than Diffusion Policy's Ta = 8: the scripted expert moves the tool up to 4 cm
    per step, so 8 open-loop steps carry it a third of the workspace. Camera presets
    train on images randomly shifted by up to 4 px (``image_shift``), as Diffusion
    Policy trains Push-T on random crops. The measurements behind both:
    ``docs/pusht.md``, "Action chunks and image shifts".
    """
    policy = default_config(kind).replace(
        image_size=96,
        action_horizon=4,
        image_shift=0 if obs_mode == "state" else 4,
        total_steps=TrainConfig().steps,
    )
    return ExperimentConfig(name=name, obs_mode=obs_mode, policy=policy)


def smoke() -> ExperimentConfig:
    """A run that finishes in about a minute on a CPU: tiny nets, a few demos and steps."""
    policy = tiny_config("beso", **FROM_ENV, image_size=16, total_steps=40, warmup_steps=5)
    return ExperimentConfig(
        name="smoke",
        obs_mode="hybrid",
        policy=policy,
        data=DataConfig(demos=pathlib.Path("data/pusht-smoke"), num_demos=4),
        train=TrainConfig(
            steps=40, batch_size=8, chunk=1, log_every=10, checkpoint_every=20, keep=2
        ),
        eval=EvalConfig(episodes=4, steps=24, batch_size=4),
    )


def pusht_quick() -> ExperimentConfig:
    """The README's default: collect 500 demos, train a small state BC policy, evaluate
    100 episodes on the gym-pusht mechanics and again on the "mjx-friction" ones.

    Sized for a 2-core CPU (docs/pusht.md, "The default experiment"): Diffusion Policy's
    low-dim observations (TCP and block pose) over the last 4 steps, a 2+2-layer
    transformer of width 64 regressing 8 delta actions and executing 4, 10,000 steps of
    batch 64 on 500 expert demos with DART noise of 1 cm. On a GPU the image presets are
    the ones to run.
    """
    policy = (
        PolicyConfig(kind="bc")
        .replace(
            # The gym-pusht tool lags its target (a PD law): the policy sees its velocity
            # over a few steps (docs/pusht.md, "The default experiment").
            obs_horizon=4,
            pred_horizon=8,
            action_horizon=4,
            embed_dim=64,
            num_heads=4,
            num_encoder_layers=2,
            num_decoder_layers=2,
            dropout=0.0,
            lr=1e-3,
            warmup_steps=100,
            total_steps=10_000,
        )
        .validate()
    )
    return ExperimentConfig(
        name="pusht-quick",
        obs_mode="state",
        policy=policy,
        data=DataConfig(demos=pathlib.Path("data/pusht-quick"), num_demos=500, action_noise=0.01),
        train=TrainConfig(steps=10_000, batch_size=64, chunk=1, checkpoint_every=2000),
        eval=EvalConfig(episodes=100, batch_size=100, mechanics=("mjx-friction",)),
    )


# The robust-representation methods on top of a kind: (kind, PolicyConfig overrides).
# DisDP Sec. 4.1's five methods are bc, disbc, beso, beso-dropout and disdp;
# DINOv2-DP Table I compares dp-resnet (= dp-unet, ResNet-18 trained end to end) with
# dp-dinov2 (frozen ViT-S/14, only the spatial projection head learns).
METHODS: dict[str, tuple[str, dict]] = {
    "bc": ("bc", {}),
    "beso": ("beso", {}),
    "dp-unet": ("dp_unet", {}),
    "disbc": ("bc", {"representation": "disentangled"}),
    "disdp": ("beso", {"representation": "disentangled"}),
    "beso-dropout": ("beso", {"camera_dropout": 0.1}),
    "dp-resnet": ("dp_unet", {}),
    # A 256-wide projection puts the head at 0.355M learnable parameters per camera,
    # next to Table I's 0.361M (64 wide, Diffusion Policy's ResNet feature size: 0.207M).
    "dp-dinov2": (
        "dp_unet",
        {"encoder": "dinov2", "encoder_pool": "projection", "feature_dim": 256},
    ),
}
# Methods that need cameras (no "state" variant).
_IMAGE_ONLY = ("disbc", "disdp", "beso-dropout", "dp-resnet", "dp-dinov2")


def _method(method: str, obs_mode: ObsMode) -> ExperimentConfig:
    kind, overrides = METHODS[method]
    cfg = _pusht(f"pusht-{method}-{obs_mode}", kind, obs_mode)
    return dataclasses.replace(cfg, policy=cfg.policy.replace(**overrides).validate())


# DisDP Sec. 4.2's ten Colosseum tasks, by registry name.
DISDP_TASKS = (
    "basketball_in_hoop",
    "close_box",
    "close_laptop_lid",
    "hockey",
    "meat_on_grill",
    "move_hanger",
    "open_drawer",
    "reach_and_drag",
    "scoop_with_spatula",
    "slide_block_to_target",
)
COLOSSEUM_METHODS = ("bc", "disbc", "beso", "beso-dropout", "disdp")
# Per-task rows of a colosseum batch (the batch is this times the task count).
COLOSSEUM_TASK_BATCH = 64
COLOSSEUM_EPOCHS = 200  # DisDP Sec. 4.2
# LIBERO's suites (envs.tabletop.libero_scene.SUITES) and the stand-ins' suites
# (envs.tabletop.boxplace.SUITES) by their short names ("object", "spatial", "goal").
LIBERO_SUITES = tuple(s.removeprefix("libero_") for s in tabletop_libero_scene.SUITES)
BOXPLACE_SUITES = tuple(s.removeprefix("boxplace_") for s in tabletop_boxplace.SUITES)


# Registered tasks left out of the presets while their expert fails too often for its
# demos to teach the task (none now: every expert of docs/results.md succeeds at the end
# of at least 0.97 of 1,000 episodes).
EXPERT_PENDING: tuple[str, ...] = ()


def colosseum_tasks() -> tuple[str, ...]:
    """DisDP's ten tasks that are registered now and whose expert works (not in
    ``EXPERT_PENDING``), in DisDP's order."""
    return tuple(t for t in DISDP_TASKS if t in registry.TASKS and t not in EXPERT_PENDING)


def _epoch_steps(policy: PolicyConfig, batch_size: int, num_demos: int, tasks, steps: int) -> int:
    """Gradient steps per pass over every training window of every task's demos."""
    windows = steps - policy.pred_horizon + policy.obs_horizon + policy.action_horizon - 1
    return -(-len(tasks) * num_demos * windows // batch_size)


def _multitask(
    name: str,
    method: str,
    tasks: tuple[str, ...],
    *,
    image_size: int,
    num_demos: int,
    demos: pathlib.Path,
    eval_episodes: int,
    epochs: int = COLOSSEUM_EPOCHS,
    episode_steps: int = 150,
    collect_demos: int = 0,
) -> ExperimentConfig:
    """One task-conditioned ``method`` policy over ``tasks`` (image observations, delta
    actions, ``COLOSSEUM_TASK_BATCH`` rows per task in a batch, ``epochs`` epochs of
    every task's ``num_demos`` demos of ``episode_steps`` steps, of ``collect_demos``
    collected)."""
    kind, overrides = METHODS[method]
    policy = default_config(kind).replace(image_size=image_size, **overrides)
    batch = COLOSSEUM_TASK_BATCH * len(tasks)
    steps = epochs * _epoch_steps(policy, batch, num_demos, tasks, episode_steps)
    policy = policy.replace(total_steps=steps).validate()
    return ExperimentConfig(
        name=name,
        obs_mode="image",
        action_mode="delta",
        policy=policy,
        data=DataConfig(
            env=tasks[0],
            demos=demos,
            num_demos=num_demos,
            tasks=tasks,
            collect_demos=collect_demos,
        ),
        train=TrainConfig(steps=steps, batch_size=batch, chunk=100, checkpoint_every=2_000),
        eval=EvalConfig(episodes=eval_episodes, batch_size=eval_episodes),
    )


def colosseum(method: str) -> ExperimentConfig:
    """DisDP's multi-task Colosseum setting (Sec. 4, 4.2) for one of its five methods.

    One policy over DisDP's ten tasks that are registered (``colosseum_tasks``; the
    resolved list is saved in ``config.json``), conditioned on a learned task embedding
    (``num_tasks``; DisDP conditions on the language instruction). From the paper: 100
    demos per task, cameras 0-3 (left shoulder, right shoulder, wrist, front; no
    overhead), image observations only (Eq. 2: language and images), 200 epochs, and 25
    rollouts x 3 seeds per task (75 eval episodes per task). The paper gives no sizes of
    its own beyond these, so we choose: 128 px images (RLBench's and The Colosseum's
    camera resolution), BESO-ACT's horizons To=2, H=16, Ta=8 (our default),
    ResNet-18 per camera with average pooling, 64 rows per task in a batch, and 200
    epochs as ``200 x ceil(tasks x 100 x windows / batch)`` steps with ``windows = T -
    H + To + Ta - 1 = 143`` per 150-step episode: 224 steps an epoch, 44,800 in all,
    whatever the task count. Evaluation episodes keep the env's 150-step limit (DisDP:
    at most 300).
    """
    return _multitask(
        f"colosseum-{method}",
        method,
        colosseum_tasks(),
        image_size=128,
        num_demos=100,
        demos=pathlib.Path("data/colosseum"),
        eval_episodes=75,
    )


LIBERO_DEMOS = 50  # LIBERO's demonstrations per task
LIBERO_TRAIN_DEMOS = 30  # the 60 % of them DisDP trains on (Sec. 4.2)
LIBERO_EPOCHS = 50  # DisDP Sec. 4.2
LIBERO_IMAGE = 128  # LIBERO's camera resolution
LIBERO_EVAL_EPISODES = 75  # DisDP's 25 rollouts x 3 seeds per task


def libero(suite: str, method: str) -> ExperimentConfig:
    """One of DisDP's five methods on one of LIBERO's suites as DisDP trains it (Sec. 4.2).

    One task-conditioned policy over the suite's ten tasks (``libero-<suite>-00`` ..
    ``-09``, ``envs.tabletop.libero_scene``), seen through LIBERO's two cameras (0 agent
    view, 1 eye-in-hand) at its 128 px. From the paper: LIBERO's 50 demos per task
    (collected into ``data/libero-<suite>/<task>`` when missing), of which 60 % train
    (the first 30), 50 epochs, 260-step episodes, 25 rollouts x 3 seeds per task (75
    evaluation episodes per task; ``python -m eval.robustness RUN --suite
    libero-<suite>`` gives the three seeds apart). The rest as ``colosseum`` (horizons,
    encoder, 64 rows per task in a batch): 50 epochs are ``50 x ceil(10 x 30 x 253 /
    640)`` = 5,950 steps, ``253 = 260 - H + To + Ta - 1`` windows per demo.
    """
    tasks = tuple(t.name for t in tabletop_libero_scene.SUITES[f"libero_{suite}"])
    return _multitask(
        f"libero-{suite}-{method}",
        method,
        tasks,
        image_size=LIBERO_IMAGE,
        num_demos=LIBERO_TRAIN_DEMOS,
        demos=pathlib.Path(f"data/libero-{suite}"),
        eval_episodes=LIBERO_EVAL_EPISODES,
        epochs=LIBERO_EPOCHS,
        episode_steps=tabletop_libero_scene.EPISODE_STEPS,
        collect_demos=LIBERO_DEMOS,
    )


def boxplace(suite: str, method: str) -> ExperimentConfig:
    """One of DisDP's five methods on a suite of the box pick-and-place stand-ins
    (``envs.tabletop.boxplace``, not LIBERO's tasks): one task-conditioned policy over the
    suite's four tasks, LIBERO's two cameras at 128 px, 50 demos per task, all trained
    on, 50 evaluation episodes per task; the rest as ``colosseum`` (horizons, encoder, 64
    rows per task in a batch, 200 epochs)."""
    tasks = tuple(t.name for t in tabletop_boxplace.SUITES[f"boxplace_{suite}"])
    return _multitask(
        f"boxplace-{suite}-{method}",
        method,
        tasks,
        image_size=LIBERO_IMAGE,
        num_demos=LIBERO_DEMOS,
        demos=pathlib.Path(f"data/boxplace-{suite}"),
        eval_episodes=50,
    )


def smoke_multitask() -> ExperimentConfig:
    """A two-task run for tests (slide block to target, close laptop lid): 4 cameras at
    16 px, tiny nets, 1 demo of 24 steps per task, 4 steps of batch 4, 2 eval episodes of 24 steps
    (the STL metrics need more than one 20-step interval)."""
    tasks = ("slide_block_to_target", "close_laptop_lid")
    policy = tiny_config("beso", **FROM_ENV, total_steps=4, warmup_steps=1)
    return ExperimentConfig(
        name="smoke-multitask",
        obs_mode="image",
        action_mode="delta",
        policy=policy,
        data=DataConfig(
            env=tasks[0],
            demos=pathlib.Path("data/smoke-multitask"),
            num_demos=1,
            tasks=tasks,
            collect_steps=24,
        ),  # fmt: skip
        train=TrainConfig(steps=4, batch_size=4, chunk=1, log_every=2, checkpoint_every=2, keep=2),
        eval=EvalConfig(episodes=2, steps=24, batch_size=2),
    )


PRESETS: dict[str, Callable[[], ExperimentConfig]] = {
    f"pusht-{method}-{mode}": (lambda m=method, o=mode: _method(m, o))
    for method in METHODS
    for mode in ("image", "hybrid", "state")
    if not (mode == "state" and method in _IMAGE_ONLY)
}
PRESETS["smoke"] = smoke
PRESETS["pusht-quick"] = pusht_quick
PRESETS["smoke-multitask"] = smoke_multitask
PRESETS.update({f"colosseum-{m}": (lambda m=m: colosseum(m)) for m in COLOSSEUM_METHODS})
PRESETS.update(
    {
        f"libero-{suite}-{m}": (lambda s=suite, m=m: libero(s, m))
        for suite in LIBERO_SUITES
        for m in COLOSSEUM_METHODS
    }
)
PRESETS.update(
    {
        f"boxplace-{suite}-{m}": (lambda s=suite, m=m: boxplace(s, m))
        for suite in BOXPLACE_SUITES
        for m in COLOSSEUM_METHODS
    }
)
