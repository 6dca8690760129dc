"""Configuration of the imitation policies: BC, BESO-ACT (EDM) and Diffusion Policy (DDPM).

One frozen dataclass covers the three kinds, one section per concern (``encoder``,
``head``, ``diffusion``, ``optim``, ``representation``; ``mjxrobust.configtree`` names
their fields by the flat names of earlier versions too); fields a kind does not use
are ignored by it (the UNet sizes by the transformer kinds, the EDM settings by
``dp_unet``, ...). The sizes the env fixes (``ENV_SIZES``) are None until an
experiment is resolved against its env. ``representation.kind="disentangled"`` turns the transformer
kinds into DisDP's shared/private policies (DisDP Sec. 3.3: "beso" -> DisDP,
"bc" -> DisBC); ``representation.camera_dropout=0.1`` on a plain "beso" is the
BESO-ACT-dropout baseline (Sec. 4.1). ``validate`` checks the whole config at
once and names every problem with the field to change. Presets are plain functions:
``default_config(kind)`` gives the papers' sizes, ``tiny_config(kind)`` a model
small enough for CPU tests.
"""

from __future__ import annotations

import dataclasses
import math
from typing import ClassVar, Literal

import jax

from mjxrobust import configtree
from mjxrobust.diffusion import ddpm, edm

Kind = Literal["bc", "beso", "dp_unet"]
Encoder = Literal["resnet18", "cnn", "dinov2"]
Pool = Literal["spatial_softmax", "avg", "flatten", "projection"]
Sampler = Literal["ddim", "euler", "euler_ancestral"]
NoiseCond = Literal["add", "token"]
LrSchedule = Literal["cosine", "constant"]
Representation = Literal["plain", "disentangled"]
ComputeDtype = Literal["auto", "float32", "bfloat16"]
CameraBatching = Literal["separate", "batched"]

KINDS = ("bc", "beso", "dp_unet")
# Sizes fixed by the env and the data (None until the experiment is resolved against them).
ENV_SIZES = ("num_cams", "proprio_dim", "action_dim", "num_tasks")
ENCODERS = ("resnet18", "cnn", "dinov2")
SAMPLERS = ("ddim", "euler", "euler_ancestral")
REPRESENTATIONS = ("plain", "disentangled")
# Pooling heads each image encoder offers.
POOLS = {
    "resnet18": ("spatial_softmax", "avg"),
    "cnn": ("spatial_softmax", "flatten"),
    "dinov2": ("projection",),  # DINOv2-DP's spatial projection head (Fig. 2)
}


@dataclasses.dataclass(frozen=True)
class EncoderConfig:
    """The image encoder of every camera (one per camera, its parameters ``cam<c>``).

    ``FLAT_NAMES``: the fields' names before the policy config had sections
    (``mjxrobust.configtree``).
    """

    FLAT_NAMES: ClassVar[dict[str, str]] = {"kind": "encoder", "pool": "encoder_pool"}

    kind: Encoder = "resnet18"
    """Image encoder per camera: "resnet18" (GroupNorm), the small "cnn" or a frozen
    "dinov2" ViT with a trainable spatial projection head (DINOv2-DP Sec. II-C)."""
    pool: Pool = "spatial_softmax"
    """Encoder head: "spatial_softmax" (Diffusion Policy), "avg" (resnet18), "flatten"
    (cnn) or "projection" (dinov2: bottleneck block + soft-argmax + Dense, Fig. 2)."""
    feature_dim: int = 64
    """F, features per camera and step after the encoder's final Dense layer."""
    num_keypoints: int = 32
    """K of the spatial soft-argmax head (2K coordinates before the Dense layer)."""
    resnet_widths: tuple[int, ...] = (64, 128, 256, 512)
    """Channels of ResNet-18's four stages (multiples of 16; smaller ones for tests)."""
    resnet_stem_pool: bool = True
    """Keep ResNet-18's stem max-pool (drop it for small images)."""
    cnn_filters: tuple[int, ...] = (32, 64, 128, 256)
    """Output channels of each conv layer of the "cnn" encoder."""
    cnn_strides: tuple[int, ...] = (2, 1, 1, 1)
    """Stride of each conv layer of the "cnn" encoder (same length as ``cnn_filters``)."""
    vit_dim: int = 384
    """dinov2: token width of the ViT (ViT-S/14: 384; the pretrained weights fix it)."""
    vit_depth: int = 12
    """dinov2: transformer blocks of the ViT (ViT-S/14: 12)."""
    vit_heads: int = 6
    """dinov2: attention heads of the ViT (ViT-S/14: 6)."""
    vit_image_size: int = 0
    """dinov2: side the images are resized to, a multiple of 14 (0: the nearest one, 96 -> 98)."""
    dinov2_weights: str = ""
    """dinov2: converted safetensors checkpoint; "" is ``$MJXROBUST_DINOV2`` or the cache
    path of ``mjxrobust.nets.dinov2_weights.default_weights_path``."""
    dinov2_pretrained: bool = True
    """dinov2: load the pretrained backbone at init (False keeps it random: tests, ablations)."""
    compute_dtype: ComputeDtype = "auto"
    """Compute dtype of the ResNet-18 trunks: "bfloat16" runs their convs and norms in
    mixed precision (parameters, statistics, pooling and everything after the trunk stay
    float32), which the accelerators' tensor cores run faster; "auto" is bfloat16 on an
    accelerator and float32 on a CPU (``mjxrobust.precision``). Other encoders stay
    float32 under "auto"; "bfloat16" is for ResNet-18 only."""
    camera_batching: CameraBatching = "separate"
    """How the per-camera encoders run: "separate" calls each camera's encoder on its own
    images (C graphs); "batched" runs all C as one computation over a stacked camera
    axis (``jax.vmap`` over the cameras' parameters and images, which XLA lowers to
    grouped convolutions). The parameters (``cam0 .. cam{C-1}``) and the outputs are
    the same either way; only the speed differs (``docs/benchmarks.md``)."""


@dataclasses.dataclass(frozen=True)
class HeadConfig:
    """The action head: BESO-ACT's transformer (bc, beso) or Diffusion Policy's 1-D UNet (dp_unet)."""

    FLAT_NAMES: ClassVar[dict[str, str]] = {"dtype": "head_dtype"}

    embed_dim: int = 256
    """Transformer width D (bc, beso)."""
    num_heads: int = 4
    """Transformer attention heads (must divide ``embed_dim``)."""
    num_encoder_layers: int = 4
    """Transformer encoder blocks over the observation tokens."""
    num_decoder_layers: int = 4
    """Transformer decoder blocks over the action chunk."""
    dropout: float = 0.1
    """Transformer dropout rate (training only)."""
    causal: bool = False
    """Causal self-attention over the action chunk in the transformer decoder."""
    noise_cond: NoiseCond = "token"
    """How beso's noise level enters the decoder: "token" (BESO, prepended) or "add"."""
    down_dims: tuple[int, ...] = (256, 512, 1024)
    """UNet channels per level (dp_unet); H must be divisible by ``2 ** (levels - 1)``."""
    kernel_size: int = 5
    """UNet temporal kernel size."""
    n_groups: int = 8
    """UNet GroupNorm groups (must divide every entry of ``down_dims``)."""
    step_embed_dim: int = 128
    """UNet diffusion-step embedding size (even, >= 4)."""
    dtype: ComputeDtype = "float32"
    """Compute dtype of the action head (the BESO/BC transformer's attention and MLPs, or
    the DP UNet's convolutions, norms and FiLM): "bfloat16" or "auto" (bfloat16 on an
    accelerator) run them in mixed precision, with float32 parameters, residual stream,
    LayerNorms, attention softmax and output; float32 until a GPU run shows that the
    policies' success holds with it."""


@dataclasses.dataclass(frozen=True)
class DiffusionConfig:
    """The noise processes: EDM's (beso, Karras et al. 2022) and DDPM's (dp_unet)."""

    sigma_data: float = 0.5
    """EDM data standard deviation (beso)."""
    sigma_min: float = 0.005
    """EDM smallest noise level (sampling and log-logistic bound)."""
    sigma_max: float = 1.0
    """EDM largest noise level (sampling prior std and log-logistic bound)."""
    rho: float = 5.0
    """Warp of the Karras sampling schedule."""
    sigma_density: str = "loglogistic"
    """EDM training density of sigma: "loglogistic" (BESO) or "lognormal" (EDM)."""
    num_sampling_steps: int = 3
    """EDM denoising steps at inference (BESO: 3, >= 2)."""
    sampler: Sampler = "ddim"
    """EDM sampler: "ddim" (BESO), "euler" or "euler_ancestral"."""
    num_train_timesteps: int = 100
    """DDPM training steps T (Diffusion Policy: 100)."""
    num_inference_steps: int = 10
    """DDIM steps at inference for dp_unet (1 .. T)."""


@dataclasses.dataclass(frozen=True)
class OptimConfig:
    """AdamW, its learning-rate schedule, gradient clipping and the EMA of the parameters."""

    lr: float = 1e-4
    """Peak AdamW learning rate."""
    weight_decay: float = 1e-6
    """AdamW decoupled weight decay."""
    adam_b1: float = 0.95
    """AdamW first-moment decay (Diffusion Policy: 0.95)."""
    adam_b2: float = 0.999
    """AdamW second-moment decay."""
    warmup_steps: int = 500
    """Linear warm-up steps from 0 to ``lr``."""
    total_steps: int = 100_000
    """Steps of the warm-up + cosine schedule; the rate is 0 from here on."""
    lr_schedule: LrSchedule = "cosine"
    """After the warm-up: "cosine" decay to 0 at ``total_steps`` or "constant" ``lr``."""
    grad_clip: float = 1.0
    """Clip gradients to this global norm."""
    ema_decay: float = 0.999
    """EMA decay d: ``ema <- d * ema + (1 - d) * params`` after every update."""


@dataclasses.dataclass(frozen=True)
class RepresentationConfig:
    """The observation tokens and the training-time augmentations that make them robust
    (DisDP's disentangled embeddings, camera dropout, image shifts)."""

    FLAT_NAMES: ClassVar[dict[str, str]] = {"kind": "representation"}

    kind: Representation = "plain"
    """Observation tokens (bc, beso): "plain", one per camera feature, or
    "disentangled", a shared ``v`` and a private ``u`` embedding per camera (DisDP
    Eq. 5) trained with the losses of Eq. 10-14 (bc -> DisBC, beso -> DisDP)."""
    disent_dim: int = 64
    """D, width of the shared and the private embeddings (equal, for Eq. 13's inner
    product) and so of every observation token, projected proprio included."""
    lambda_disent: float = 1.0
    """Weight of ``L_disent = L_shared + L_private`` (Eq. 12) in Eq. 14 (the paper gives
    no value)."""
    lambda_ortho: float = 1.0
    """Weight of the orthogonality loss ``L_ortho`` (Eq. 13) in Eq. 14 (the paper gives
    no value)."""
    contrastive_temperature: float = 0.1
    """InfoNCE temperature tau of Eq. 10-11 (cosine similarity / tau; not in the paper)."""
    camera_dropout: float = 0.0
    """Training-time camera dropout: each camera of each sample is dropped (its images
    of all ``To`` steps zeroed, Eq. 2 with M = 0) with this probability, and one
    dropped camera is restored when all would be (BESO-ACT-dropout: 0.1)."""
    image_shift: int = 0
    """Training-time random shift of the camera images by up to this many pixels each way
    (DrQ's edge-padded crop, ``representation.augment.random_shift``; one draw per sample,
    shared by its cameras and ``To`` steps). Diffusion Policy trains Push-T on random
    84 px crops of 96 px frames for the same reason: 200 demonstrations are few frames.
    0 turns it off; evaluation always sees the frames unshifted."""


@dataclasses.dataclass(frozen=True)
class PolicyConfig:
    """Observation, network, diffusion and optimiser settings of one imitation policy.

    Shapes follow Diffusion Policy's schema: an observation history of ``To``
    steps of ``C`` cameras (``[B, To, C, H, W, 3]`` uint8) and optional
    proprioception (``[B, To, Dp]``), and a predicted chunk ``[B, H, Da]`` of
    which ``action[To-1 : To-1+Ta]`` is executed.
    """

    kind: Kind = "beso"
    """Policy: "bc" (MSE chunk regression), "beso" (EDM score diffusion) or "dp_unet" (DDPM)."""
    num_cams: int | None = None
    """C, cameras per observation step (0 = proprio-only); None: the env's (``ENV_SIZES``)."""
    image_size: int = 96
    """Image height = width in pixels."""
    proprio_dim: int | None = None
    """Dp, proprioceptive features per step (0 = image-only, > 0 = hybrid); None: the env's."""
    obs_horizon: int = 2
    """To, observation steps the policy conditions on."""
    pred_horizon: int = 16
    """H, actions predicted per chunk."""
    action_horizon: int = 8
    """Ta, actions executed per chunk (``action[To-1 : To-1+Ta]``)."""
    action_dim: int | None = None
    """Da, action dimensions; None: the env's."""
    num_tasks: int | None = None
    """Tasks of a multi-task policy (0: single-task; None: those of the experiment). When > 0 the observation carries
    ``obs["task"]`` [B] int32, the task's index, and a learned embedding row per task
    (``nn.Embed``, DisDP Sec. 3.1's language instruction ``L_k`` as an offline stand-in,
    as LIBERO's task ids) enters the network: one extra observation token of the
    transformer kinds, or concatenated to dp_unet's global condition. Camera masks and
    dropout never touch it."""
    seed: int = 0
    """Seed of ``jax.random.key`` for init, noise, dropout and batch sampling."""
    encoder: EncoderConfig = EncoderConfig()
    """The image encoder of each camera."""
    head: HeadConfig = HeadConfig()
    """The action head (transformer or UNet)."""
    diffusion: DiffusionConfig = DiffusionConfig()
    """The noise processes of beso (EDM) and dp_unet (DDPM)."""
    optim: OptimConfig = OptimConfig()
    """The optimiser, its schedule and the EMA."""
    representation: RepresentationConfig = RepresentationConfig()
    """The observation tokens and their training-time augmentations."""

    @property
    def disentangled(self) -> bool:
        """Whether the cameras give shared and private embeddings (DisDP, DisBC)."""
        return self.representation.kind == "disentangled"

    @property
    def token_dim(self) -> int:
        """Width of the transformer's observation tokens: ``disent_dim`` or F."""
        return self.representation.disent_dim if self.disentangled else self.encoder.feature_dim

    @property
    def num_obs_tokens(self) -> int:
        """Transformer observation tokens: per step one per camera (two, ``v`` and ``u``,
        when disentangled), plus one proprio."""
        per_cam = 2 if self.disentangled else 1
        per_step = self.obs_horizon * (per_cam * self.num_cams + (self.proprio_dim > 0))
        return per_step + (self.num_tasks > 0)  # one task token for the whole history

    @property
    def global_cond_dim(self) -> int:
        """Size of dp_unet's global condition: ``To * (C * F + Dp)`` (+ F with tasks)."""
        task = self.token_dim if self.num_tasks > 0 else 0
        return (
            self.obs_horizon * (self.num_cams * self.encoder.feature_dim + self.proprio_dim) + task
        )

    def replace(self, **changes) -> PolicyConfig:
        """A copy with fields replaced, each by its flat name (``lr=1e-3``,
        ``encoder="cnn"``, ``num_cams=4``) or a whole section (``optim=OptimConfig()``);
        ``mjxrobust.configtree.replace``. Not validated."""
        return configtree.replace(self, **changes)

    @property
    def resolved(self) -> bool:
        """Whether every size the env fixes (``ENV_SIZES``) is set."""
        return all(getattr(self, name) is not None for name in ENV_SIZES)

    def require_resolved(self) -> PolicyConfig:
        """The config if ``resolved``, else ValueError naming the sizes still unset."""
        unset = [name for name in ENV_SIZES if getattr(self, name) is None]
        if unset:
            raise ValueError(
                f"policy sizes {unset} are unset: they come from the env, filled in when the "
                "experiment is resolved against it (lab.configs.imitation.resolve), or pass "
                "them (tiny_config's defaults, --policy.num-cams ...)"
            )
        return self

    def validate(self) -> PolicyConfig:
        """Checks the config; returns it unchanged when valid.

        Raises:
          ValueError: listing every problem found, each naming the field(s) to change.
        """
        problems = (
            _check_choices(self)
            + _check_observations(self)
            + _check_networks(self)
            + _check_diffusion(self)
            + _check_optimiser(self)
            + _check_representation(self)
            + _check_dtypes(self)
        )
        if problems:
            raise ValueError("invalid PolicyConfig:\n  - " + "\n  - ".join(problems))
        return self


def _check_choices(c: PolicyConfig) -> list[str]:
    out = []
    if c.kind not in KINDS:
        out.append(f"kind must be one of {KINDS}; got {c.kind!r}")
    if c.encoder.kind not in ENCODERS:
        out.append(f"encoder.kind must be one of {ENCODERS}; got {c.encoder.kind!r}")
    elif c.encoder.pool not in POOLS[c.encoder.kind]:
        out.append(
            f"encoder.pool for {c.encoder.kind!r} must be one of {POOLS[c.encoder.kind]}; "
            f"got {c.encoder.pool!r}"
        )
    if c.diffusion.sampler not in SAMPLERS:
        out.append(f"sampler must be one of {SAMPLERS}; got {c.diffusion.sampler!r}")
    if c.optim.lr_schedule not in ("cosine", "constant"):
        out.append(f"lr_schedule must be 'cosine' or 'constant'; got {c.optim.lr_schedule!r}")
    if c.head.noise_cond not in ("add", "token"):
        out.append(f"noise_cond must be 'add' or 'token'; got {c.head.noise_cond!r}")
    return out


def _check_observations(c: PolicyConfig) -> list[str]:
    out = []
    if c.num_tasks is not None and c.num_tasks < 0:
        out.append(f"num_tasks must be >= 0 (0 = single-task); got {c.num_tasks}")
    cams, proprio = c.num_cams, c.proprio_dim
    if (cams is not None and cams < 0) or (proprio is not None and proprio < 0):
        out.append(f"num_cams and proprio_dim must be >= 0; got {cams}, {proprio}")
    elif cams == 0 and proprio == 0:
        out.append("the policy observes nothing: set num_cams >= 1 or proprio_dim >= 1")
    if cams != 0 and c.image_size < 1:
        out.append(f"image_size must be >= 1; got {c.image_size}")
    if c.action_dim is not None and c.action_dim < 1:
        out.append(f"action_dim must be >= 1; got {c.action_dim}")
    if c.obs_horizon < 1 or c.action_horizon < 1:
        out.append(
            f"obs_horizon and action_horizon must be >= 1; got {c.obs_horizon}, {c.action_horizon}"
        )
    elif c.pred_horizon < c.obs_horizon - 1 + c.action_horizon:
        out.append(
            f"pred_horizon H={c.pred_horizon} must be >= obs_horizon - 1 + action_horizon = "
            f"{c.obs_horizon - 1 + c.action_horizon}, so the executed actions "
            "action[To-1 : To-1+Ta] lie inside the chunk"
        )
    return out


def _check_networks(c: PolicyConfig) -> list[str]:
    out = []
    if c.encoder.feature_dim < 1 or c.encoder.num_keypoints < 1:
        out.append(
            f"feature_dim and num_keypoints must be >= 1; got {c.encoder.feature_dim}, {c.encoder.num_keypoints}"
        )
    if c.encoder.kind == "resnet18" and (
        len(c.encoder.resnet_widths) != 4 or any(w < 16 or w % 16 for w in c.encoder.resnet_widths)
    ):
        out.append(f"resnet_widths must be 4 multiples of 16; got {c.encoder.resnet_widths}")
    if c.encoder.kind == "cnn" and (
        not c.encoder.cnn_filters or len(c.encoder.cnn_filters) != len(c.encoder.cnn_strides)
    ):
        out.append(
            f"cnn_filters and cnn_strides must be non-empty and of equal length; got "
            f"{c.encoder.cnn_filters} and {c.encoder.cnn_strides}"
        )
    if c.encoder.kind == "dinov2":
        if (
            c.encoder.vit_dim < 1
            or c.encoder.vit_heads < 1
            or c.encoder.vit_dim % c.encoder.vit_heads
            or c.encoder.vit_depth < 1
        ):
            out.append(
                f"vit_heads={c.encoder.vit_heads} must divide vit_dim={c.encoder.vit_dim}, vit_depth >= 1; "
                f"got depth {c.encoder.vit_depth}"
            )
        if c.encoder.vit_dim % 64:
            # The head's bottleneck has vit_dim / 4 channels under GroupNorm(channels // 16).
            out.append(f"vit_dim must be a multiple of 64; got {c.encoder.vit_dim}")
        if c.encoder.vit_image_size < 0 or c.encoder.vit_image_size % 14:
            out.append(
                f"vit_image_size must be 0 or a multiple of 14; got {c.encoder.vit_image_size}"
            )
    if c.kind in ("bc", "beso"):
        if c.head.embed_dim < 1 or c.head.num_heads < 1 or c.head.embed_dim % c.head.num_heads:
            out.append(
                f"num_heads={c.head.num_heads} must divide embed_dim={c.head.embed_dim} (both >= 1)"
            )
        if not 0.0 <= c.head.dropout < 1.0:
            out.append(f"dropout must be in [0, 1); got {c.head.dropout}")
    if c.kind == "dp_unet":
        factor = 2 ** (len(c.head.down_dims) - 1)
        if not c.head.down_dims:
            out.append("down_dims must have at least one level")
        elif c.pred_horizon % factor:
            out.append(
                f"pred_horizon H={c.pred_horizon} must be divisible by {factor}: the UNet with "
                f"{len(c.head.down_dims)} down_dims halves the time axis {len(c.head.down_dims) - 1} times"
            )
        if c.head.n_groups < 1 or any(d % c.head.n_groups for d in c.head.down_dims):
            out.append(
                f"n_groups={c.head.n_groups} must divide every down_dims entry {c.head.down_dims}"
            )
        if c.head.step_embed_dim < 4 or c.head.step_embed_dim % 2:
            out.append(f"step_embed_dim must be even and >= 4; got {c.head.step_embed_dim}")
    return out


def _check_diffusion(c: PolicyConfig) -> list[str]:
    out = []
    if c.kind == "beso":
        try:
            edm_config(c)
        except ValueError as err:
            out.append(f"EDM settings (sigma_*, rho, sigma_density): {err}")
        if c.diffusion.num_sampling_steps < 2:
            out.append(f"num_sampling_steps must be >= 2; got {c.diffusion.num_sampling_steps}")
    if (
        c.kind == "dp_unet"
        and not 1 <= c.diffusion.num_inference_steps <= c.diffusion.num_train_timesteps
    ):
        out.append(
            f"num_inference_steps must be in 1..num_train_timesteps={c.diffusion.num_train_timesteps}; "
            f"got {c.diffusion.num_inference_steps}"
        )
    return out


def _check_optimiser(c: PolicyConfig) -> list[str]:
    out = []
    if not (
        math.isfinite(c.optim.lr)
        and c.optim.lr > 0
        and c.optim.weight_decay >= 0
        and c.optim.grad_clip > 0
    ):
        out.append(
            f"need lr > 0, weight_decay >= 0, grad_clip > 0; got {c.optim.lr}, {c.optim.weight_decay}, "
            f"{c.optim.grad_clip}"
        )
    if not (0 <= c.optim.adam_b1 < 1 and 0 <= c.optim.adam_b2 < 1):
        out.append(
            f"adam_b1 and adam_b2 must be in [0, 1); got {c.optim.adam_b1}, {c.optim.adam_b2}"
        )
    if not 0 <= c.optim.warmup_steps < c.optim.total_steps:
        out.append(
            f"need 0 <= warmup_steps < total_steps; got {c.optim.warmup_steps}, {c.optim.total_steps}"
        )
    if not 0.0 <= c.optim.ema_decay < 1.0:
        out.append(f"ema_decay must be in [0, 1); got {c.optim.ema_decay}")
    return out


def _check_representation(c: PolicyConfig) -> list[str]:
    out = []
    r, cams = c.representation, c.num_cams
    if r.kind not in REPRESENTATIONS:
        out.append(f"representation.kind must be one of {REPRESENTATIONS}; got {r.kind!r}")
    elif c.disentangled:
        if c.kind not in ("bc", "beso"):
            out.append(
                "representation.kind='disentangled' needs kind 'bc' (DisBC) or 'beso' (DisDP); "
                f"got kind={c.kind!r}"
            )
        if cams is not None and cams < 2:
            out.append(
                "representation.kind='disentangled' needs num_cams >= 2 (shared embeddings are "
                f"contrasted across cameras); got num_cams={cams}"
            )
        if r.disent_dim < 1:
            out.append(f"representation.disent_dim must be >= 1; got {r.disent_dim}")
    for name in ("lambda_disent", "lambda_ortho"):
        value = getattr(r, name)
        if not (math.isfinite(value) and value >= 0):
            out.append(f"representation.{name} must be finite and >= 0; got {value}")
    tau = r.contrastive_temperature
    if not (math.isfinite(tau) and tau > 0):
        out.append(f"representation.contrastive_temperature must be finite and > 0; got {tau}")
    if r.image_shift < 0 or (r.image_shift and 2 * r.image_shift >= c.image_size):
        out.append(
            f"representation.image_shift must be in [0, image_size / 2); got {r.image_shift}"
        )
    elif r.image_shift and cams == 0:
        out.append(f"representation.image_shift={r.image_shift} needs cameras (num_cams >= 1)")
    if not 0.0 <= r.camera_dropout < 1.0:
        out.append(f"representation.camera_dropout must be in [0, 1); got {r.camera_dropout}")
    elif r.camera_dropout > 0 and cams is not None and cams < 2:
        out.append(
            f"representation.camera_dropout={r.camera_dropout} needs num_cams >= 2 (one camera "
            f"always stays, so a single camera is never dropped); got num_cams={cams}"
        )
    return out


def _check_dtypes(c: PolicyConfig) -> list[str]:
    out = []
    e = c.encoder
    if e.compute_dtype not in ("auto", "float32", "bfloat16"):
        out.append(
            f"encoder.compute_dtype must be 'auto', 'float32' or 'bfloat16'; got {e.compute_dtype!r}"
        )
    elif e.compute_dtype == "bfloat16" and e.kind != "resnet18":
        out.append(
            f"encoder.compute_dtype={e.compute_dtype!r} applies to the resnet18 encoder only"
        )
    if c.head.dtype not in ("auto", "float32", "bfloat16"):
        out.append(f"head.dtype must be 'auto', 'float32' or 'bfloat16'; got {c.head.dtype!r}")
    if e.camera_batching not in ("separate", "batched"):
        out.append(
            f"encoder.camera_batching must be 'separate' or 'batched'; got {e.camera_batching!r}"
        )
    return out


def edm_config(config: PolicyConfig) -> edm.EDMConfig:
    """The EDM noise settings of a beso config.

    Args:
      config: policy config.

    Returns:
      ``edm.EDMConfig`` with its sigma_data, sigma_min, sigma_max, rho and density.
    """
    return edm.EDMConfig(
        sigma_data=config.diffusion.sigma_data,
        sigma_min=config.diffusion.sigma_min,
        sigma_max=config.diffusion.sigma_max,
        rho=config.diffusion.rho,
        sigma_density=config.diffusion.sigma_density,
    )


def ddpm_schedule(config: PolicyConfig) -> ddpm.DDPMSchedule:
    """The ``squaredcos_cap_v2`` schedule of a dp_unet config (``num_train_timesteps`` steps).

    Built as a constant even when called under ``jit`` (``make_schedule`` goes
    through the host, which a tracer cannot).
    """
    with jax.ensure_compile_time_eval():
        return ddpm.make_schedule(config.diffusion.num_train_timesteps)


def default_config(kind: Kind) -> PolicyConfig:
    """Papers' sizes: ResNet-18 per camera; Push-T horizons To=2, H=16, Ta=8.

    ``dp_unet`` follows Diffusion Policy's image UNet (spatial soft-argmax
    ResNet-18, down_dims (256, 512, 1024)); ``bc`` and ``beso`` use the
    BESO-ACT transformer with average-pooled ResNet-18 features.

    Args:
      kind: "bc", "beso" or "dp_unet".

    Returns:
      The validated config.
    """
    pool = "spatial_softmax" if kind == "dp_unet" else "avg"
    return PolicyConfig(kind=kind).replace(encoder_pool=pool).validate()


def tiny_config(kind: Kind, **overrides) -> PolicyConfig:
    """A CPU-sized config for tests and smoke runs: 2 cameras of 16x16, To=2, H=8, Ta=4.

    Small "cnn" encoders, F=16 (and D=16 shared / private embeddings when
    disentangled), a one-layer transformer of width 32, a two-level UNet
    (16, 32), lr 1e-3 with a short warm-up.

    Args:
      kind: "bc", "beso" or "dp_unet".
      **overrides: fields to replace, by their flat names (``PolicyConfig.replace``; a
        misspelt name is a TypeError).

    Returns:
      The validated config.
    """
    base = PolicyConfig(kind=kind).replace(
        encoder="cnn",
        encoder_pool="spatial_softmax",
        feature_dim=16,
        num_keypoints=8,
        cnn_filters=(8, 16),
        cnn_strides=(2, 1),
        num_cams=2,
        image_size=16,
        proprio_dim=3,
        obs_horizon=2,
        pred_horizon=8,
        action_horizon=4,
        action_dim=2,
        embed_dim=32,
        num_heads=2,
        num_encoder_layers=1,
        num_decoder_layers=1,
        dropout=0.1,
        down_dims=(16, 32),
        kernel_size=3,
        n_groups=4,
        step_embed_dim=16,
        lr=1e-3,
        warmup_steps=10,
        total_steps=1000,
        ema_decay=0.9,
        disent_dim=16,
        num_tasks=0,
    )
    return base.replace(**overrides).validate()
