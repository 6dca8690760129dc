"""Configuration of the SAC family: SAC, DrQ, SVEA, PAD, DeepMDP, DBC and MVDeepMDP.

One frozen dataclass covers every learner, one section per concern (``encoder``,
``critic``, ``optim``, ``representation``, ``replay``; ``mjxrobust.configtree`` names
their fields by the flat names of earlier versions too); ``objective`` picks the
representation objective added to SAC (MVDeepMDP Sec. IV-C lists the
baselines) and ``fusion`` how the per-modality Gaussian encoders (Sec. III-B)
are joined. ``validate`` names every problem with the field to change.
Presets are plain functions: ``default_config(objective)`` gives the paper's
sizes, ``tiny_config(objective)`` a model small enough for CPU tests.
"""

from __future__ import annotations

import dataclasses
from typing import ClassVar, Literal

from mjxrobust import configtree, precision

Objective = Literal["none", "drq", "svea", "pad", "deepmdp", "dbc", "mvdeepmdp"]
Fusion = Literal["concat", "poe", "gpoe"]
StateFusion = Literal["separate", "concat"]

OBJECTIVES = ("none", "drq", "svea", "pad", "deepmdp", "dbc", "mvdeepmdp")
FUSIONS = ("concat", "poe", "gpoe")
STATE_FUSIONS = ("separate", "concat")


@dataclasses.dataclass(frozen=True)
class SACEncoderConfig:
    """The per-modality Gaussian encoders (Sec. III-B) and how their posteriors are joined.

    ``FLAT_NAMES``: the fields' names before the agent config had sections
    (``mjxrobust.configtree``).
    """

    FLAT_NAMES: ClassVar[dict[str, str]] = {"hidden_dims": "encoder_hidden_dims"}

    fusion: Fusion = "concat"
    """Joining the per-modality posteriors: "concat" (latents side by side), "poe"
    (Eq. 2-3) or "gpoe" (Eq. 5-6)."""
    prior_expert: bool = False
    """PoE/gPoE also multiply in the prior expert N(0, I) (Eq. 1's i = 0)."""
    state_fusion: StateFusion = "separate"
    """"separate": one encoder per state key (the paper); "concat": one encoder over the
    concatenated state keys (Sec. IV-G ablation)."""
    symlog: bool = False
    """Apply ``sign(x) log(|x| + 1)`` to the state inputs (Sec. IV-G ablation)."""
    latent_dim: int = 128
    """D, size of each modality's Gaussian latent (Sec. III-B: 128)."""
    sample_latent: bool = True
    """Feed the critic a reparameterised sample of the latent (False: its mean). Acting
    uses the mean when ``deterministic``."""
    log_var_min: float = -10.0
    """Soft lower bound of the encoders' and models' log-variances."""
    log_var_max: float = 4.0
    """Soft upper bound of the encoders' and models' log-variances."""
    cnn_filters: tuple[int, ...] = (32, 64, 128, 256)
    """Channels of the image encoder's conv layers (Sec. III-B: 32, 64, 128, 256)."""
    cnn_strides: tuple[int, ...] = (2, 1, 1, 1)
    """Stride of each conv layer (same length as ``cnn_filters``). The paper gives none;
    at 128 px cameras (2, 2, 2, 1) does about a fourteenth of the conv work and keeps a
    16 x 16 keypoint map (``docs/benchmarks.md``)."""
    compute_dtype: str = "auto"
    """Compute dtype of the image encoders' convs and norms ("auto": bfloat16 on an
    accelerator, float32 on a CPU; ``mjxrobust.precision``). Parameters, losses and
    everything after the convs stay float32."""
    hidden_dims: tuple[int, ...] = (512, 512)
    """Dense layers of the state encoders (Sec. III-B: 2 x 512, LayerNorm + SiLU)."""


@dataclasses.dataclass(frozen=True)
class CriticConfig:
    """The actor, the critics and the entropy temperature of SAC."""

    hidden_dims: tuple[int, ...] = (512, 512)
    """Dense layers of the actor and of each critic (Sec. III-B: 2 x 512, ReLU)."""
    log_std_min: float = -5.0
    """Lower bound of the actor's pre-tanh log-std."""
    log_std_max: float = 2.0
    """Upper bound of the actor's pre-tanh log-std."""
    discount: float = 0.99
    """gamma of the TD target (and of DBC's bisimulation metric)."""
    tau: float = 0.005
    """Polyak rate: ``target <- (1 - tau) target + tau online`` after every update."""
    init_temperature: float = 0.1
    """Initial entropy temperature alpha."""
    target_entropy: float | None = None
    """Target entropy of the temperature loss; None: ``-|A|``."""


@dataclasses.dataclass(frozen=True)
class SACOptimConfig:
    """The optimisers (AdamW for the networks, Adam for the temperature)."""

    lr: float = 3e-4
    """AdamW learning rate of encoder, critic, models and actor (Sec. IV-B: 3e-4)."""
    weight_decay: float = 0.01
    """AdamW decoupled weight decay (Sec. IV-B: 0.01)."""
    temperature_lr: float = 3e-4
    """Adam learning rate of log(alpha) (no weight decay: it would pull alpha to 1)."""
    grad_clip: float = 0.0
    """Clip each optimiser's gradients to this global norm (0: off)."""


@dataclasses.dataclass(frozen=True)
class SACRepresentationConfig:
    """The representation objectives added to SAC and their augmentations (MVDeepMDP
    Eq. 9-11, DeepMDP, DBC, DrQ, SVEA, PAD)."""

    rep_coef: float = 1.0
    """Weight of the representation loss added to the critic's (encoder-side) loss."""
    beta: float = 1.0
    """beta of MVDeepMDP Eq. 11, the weight of the transition KL (paper: 1)."""
    kl_balance: float | None = 0.95
    """KL balancing of Eq. 9's gradient (DreamerV2, Hafner et al. 2021, Sec. 2): this
    share trains the transition models towards the stopped posterior, the rest the
    encoders towards the stopped prior; the KL's value is unchanged. None: the plain
    KL, whose gradient into the encoders collapsed the posterior onto the prior (KL
    about 0.003), so that the sampled latent carried no state: the agent learned
    nothing on a 1-D point mass (3 of 3 seeds, ``tests/test_rl.py``) nor on insertion.
    On the point mass, 0.95 learned within 200-300 train steps on 3 of 3 seeds; 0.8
    (DreamerV2's) in one of four runs only at 600; 1.0 (no KL gradient into the
    encoders) as fast as SAC."""
    model_hidden_dims: tuple[int, ...] = (512, 512)
    """Dense layers of the transition, reward and inverse-dynamics models (LayerNorm + SiLU)."""
    num_augmentations: int = 2
    """DrQ's K = M: augmented copies averaged in the target and in the Q loss."""
    image_pad: int = 4
    """Random-shift range in pixels (DrQ, SVEA, PAD adaptation)."""
    svea_alpha: float = 0.5
    """SVEA weight of the Q loss on shifted (un-convolved) observations."""
    svea_beta: float = 0.5
    """SVEA weight of the Q loss on randomly convolved observations."""
    pad_lr: float = 1e-4
    """Adam learning rate of PAD's test-time encoder adaptation."""
    pad_batch_size: int = 8
    """Augmented copies of each observed transition in one PAD adaptation step."""
    modality_dropout: float = 0.0
    """Training-time probability of masking each modality (one always kept)."""


@dataclasses.dataclass(frozen=True)
class ReplayConfig:
    """Collection and replay: the envs stepped together, the buffer and the updates."""

    batch_size: int = 256
    """Transitions per gradient update."""
    replay_capacity: int = 100_000
    """Transitions the ring buffer holds."""
    num_envs: int = 16
    """E, environments stepped together by ``make_train_step``."""
    updates_per_step: int = 1
    """K, gradient updates after every step of the E environments."""
    learning_starts: int = 1000
    """Transitions collected with uniform random actions before updates start."""
    episode_length: int = 1000
    """Steps after which an episode is truncated (bootstrapped) and reset."""


@dataclasses.dataclass(frozen=True)
class SACConfig:
    """Observation, network, objective, optimiser and collection settings of one agent.

    Observations are dicts: every key of ``image_keys`` holds ``[C, H, W, 3]``
    uint8 frames, one modality per camera; every key of ``state_keys`` a
    ``[D_k]`` float vector, one modality each (``state_fusion="separate"``) or
    one concatenated modality (``"concat"``, the Sec. IV-G ablation). Actions
    are in ``[-1, 1]^A`` (tanh-squashed).
    """

    objective: Objective = "none"
    """Representation objective: "none" (SAC), "drq", "svea", "pad", "deepmdp", "dbc",
    "mvdeepmdp" (MVDeepMDP Eq. 9-11)."""
    image_keys: tuple[str, ...] = ("rgb",)
    """Observation keys holding [C, H, W, 3] uint8 camera frames (absent keys are skipped)."""
    state_keys: tuple[str, ...] = ()
    """Observation keys holding state vectors (pose, twist, force, ...), in this order."""
    seed: int = 0
    """Seed of ``jax.random.key`` for init, collection and updates."""
    encoder: SACEncoderConfig = SACEncoderConfig()
    """The encoders and their fusion."""
    critic: CriticConfig = CriticConfig()
    """The actor-critic."""
    optim: SACOptimConfig = SACOptimConfig()
    """The optimisers."""
    representation: SACRepresentationConfig = SACRepresentationConfig()
    """The representation objective's settings."""
    replay: ReplayConfig = ReplayConfig()
    """Collection, replay and updates."""

    @property
    def uses_images(self) -> bool:
        """Whether an image key is configured (shapes come from the observations)."""
        return len(self.image_keys) > 0

    def replace(self, **changes) -> SACConfig:
        """A copy with fields replaced, each by its flat name (``lr=1e-3``,
        ``num_envs=8``) or a whole section; ``mjxrobust.configtree.replace``. Not
        validated."""
        return configtree.replace(self, **changes)

    def validate(self) -> SACConfig:
        """Checks the config; returns it unchanged when valid.

        Raises:
          ValueError: listing every problem found, each naming the field(s) to change.
        """
        problems = _check_choices(self) + _check_sizes(self) + _check_rates(self)
        if problems:
            raise ValueError("invalid SACConfig:\n  - " + "\n  - ".join(problems))
        return self


def _name(name: str) -> str:
    """A field's flag path after ``--agent.`` ("replay.batch_size")."""
    return configtree.dotted(SACConfig, name)


def _check_choices(c: SACConfig) -> list[str]:
    problems = []
    e = c.encoder
    if c.objective not in OBJECTIVES:
        problems.append(f"objective must be one of {OBJECTIVES}; got {c.objective!r}")
    if e.fusion not in FUSIONS:
        problems.append(f"encoder.fusion must be one of {FUSIONS}; got {e.fusion!r}")
    if e.state_fusion not in STATE_FUSIONS:
        problems.append(
            f"encoder.state_fusion must be one of {STATE_FUSIONS}; got {e.state_fusion!r}"
        )
    if c.objective == "mvdeepmdp" and e.fusion == "concat":
        problems.append(
            "objective='mvdeepmdp' needs a joint posterior: set encoder.fusion='poe' or 'gpoe'"
        )
    if not c.image_keys and not c.state_keys:
        problems.append("no modality: set image_keys and/or state_keys")
    if set(c.image_keys) & set(c.state_keys):
        problems.append("image_keys and state_keys overlap")
    return problems


def _check_sizes(c: SACConfig) -> list[str]:
    problems = []
    e, r, b = c.encoder, c.representation, c.replay
    for name in ("latent_dim", "batch_size", "replay_capacity", "num_envs", "episode_length"):
        if configtree.get(c, name) < 1:
            problems.append(f"{_name(name)} must be >= 1; got {configtree.get(c, name)}")
    if b.updates_per_step < 0:
        problems.append(f"replay.updates_per_step must be >= 0; got {b.updates_per_step}")
    if e.compute_dtype not in precision.COMPUTE_DTYPES:
        problems.append(
            f"encoder.compute_dtype must be one of {precision.COMPUTE_DTYPES}; "
            f"got {e.compute_dtype!r}"
        )
    if len(e.cnn_filters) != len(e.cnn_strides) or not e.cnn_filters:
        problems.append(
            "encoder.cnn_filters and encoder.cnn_strides must be non-empty and of equal length"
        )
    for name in ("encoder_hidden_dims", "model_hidden_dims", "hidden_dims"):
        if not configtree.get(c, name):
            problems.append(f"{_name(name)} must name at least one layer")
    if r.num_augmentations < 1:
        problems.append(f"representation.num_augmentations must be >= 1; got {r.num_augmentations}")
    if r.image_pad < 0 or r.pad_batch_size < 1:
        problems.append(
            "representation.image_pad must be >= 0 and representation.pad_batch_size >= 1"
        )
    if b.replay_capacity < b.num_envs:
        problems.append(
            "replay.replay_capacity must hold at least one step of replay.num_envs transitions"
        )
    if not e.log_var_min < e.log_var_max or not c.critic.log_std_min < c.critic.log_std_max:
        problems.append(
            "need encoder.log_var_min < encoder.log_var_max and "
            "critic.log_std_min < critic.log_std_max"
        )
    return problems


def _check_rates(c: SACConfig) -> list[str]:
    problems = []
    a, r = c.critic, c.representation
    if not 0.0 <= a.discount <= 1.0:
        problems.append(f"critic.discount must be in [0, 1]; got {a.discount}")
    if not 0.0 < a.tau <= 1.0:
        problems.append(f"critic.tau must be in (0, 1]; got {a.tau}")
    if not a.init_temperature > 0.0:
        problems.append(f"critic.init_temperature must be > 0; got {a.init_temperature}")
    for name in ("lr", "temperature_lr", "pad_lr"):
        if not configtree.get(c, name) > 0.0:
            problems.append(f"{_name(name)} must be > 0; got {configtree.get(c, name)}")
    if r.kl_balance is not None and not 0.0 <= r.kl_balance <= 1.0:
        problems.append(f"representation.kl_balance must be in [0, 1] or None, got {r.kl_balance}")
    for name in ("weight_decay", "grad_clip", "rep_coef", "beta", "svea_alpha", "svea_beta"):
        if configtree.get(c, name) < 0.0:
            problems.append(f"{_name(name)} must be >= 0; got {configtree.get(c, name)}")
    if not 0.0 <= r.modality_dropout < 1.0:
        problems.append(
            f"representation.modality_dropout must be in [0, 1); got {r.modality_dropout}"
        )
    return problems


def default_config(objective: Objective = "none", **overrides) -> SACConfig:
    """The paper's sizes (Sec. III-B, IV-B) for ``objective``.

    ``"mvdeepmdp"`` defaults to gPoE fusion (MVDeepMDP-PoE: pass ``fusion="poe"``).

    Args:
      objective: representation objective.
      **overrides: any other field, by its flat name (``SACConfig.replace``; a misspelt
        name is a ``TypeError``).
    """
    fusion = "gpoe" if objective == "mvdeepmdp" else "concat"
    return SACConfig(objective=objective).replace(**{"fusion": fusion, **overrides}).validate()


def tiny_config(objective: Objective = "none", **overrides) -> SACConfig:
    """A model small enough for CPU tests: 2-layer 8/8-filter CNN, 32-unit layers, D = 8."""
    fields = {
        "latent_dim": 8,
        "cnn_filters": (8, 8),
        "cnn_strides": (2, 1),
        "encoder_hidden_dims": (32, 32),
        "model_hidden_dims": (32, 32),
        "hidden_dims": (32, 32),
        "batch_size": 16,
        "replay_capacity": 256,
        "num_envs": 4,
        "learning_starts": 16,
        "episode_length": 20,
        "pad_batch_size": 4,
        "image_pad": 2,
        **overrides,
    }
    return default_config(objective, **fields)
