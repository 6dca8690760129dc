"""Imitation policies: BC, BESO-ACT (EDM score diffusion) and Diffusion Policy (DDPM UNet).

``representation="disentangled"`` gives DisBC / DisDP (shared and private
camera embeddings, DisDP Sec. 3.3); ``camera_dropout`` the BESO-ACT-dropout
baseline.

``PolicyConfig`` picks the kind; ``init``, ``update``, ``act`` and
``make_train_chunk`` are the pure learner functions (see ``learner``).
"""

from mjxrobust.agents.imitation.config import (
    PolicyConfig,
    ddpm_schedule,
    default_config,
    edm_config,
    tiny_config,
)
from mjxrobust.agents.imitation.learner import (
    TrainState,
    act,
    check_batch,
    check_camera_mask,
    check_obs,
    disentanglement_losses,
    embedding_gradients,
    gradient_probes,
    init,
    loss_fn,
    make_lr_schedule,
    make_optimizer,
    make_train_chunk,
    param_counts,
    sample_camera_mask,
    update,
)
from mjxrobust.agents.imitation.networks import (
    DisentangleHeads,
    ObservationEncoder,
    PolicyNet,
    disentangled_tokens,
    global_condition,
    make_image_encoder,
    mask_cameras,
    observation_tokens,
)

__all__ = [
    "DisentangleHeads",
    "ObservationEncoder",
    "PolicyConfig",
    "PolicyNet",
    "TrainState",
    "act",
    "check_batch",
    "check_camera_mask",
    "check_obs",
    "ddpm_schedule",
    "default_config",
    "disentangled_tokens",
    "disentanglement_losses",
    "edm_config",
    "embedding_gradients",
    "global_condition",
    "gradient_probes",
    "init",
    "loss_fn",
    "make_image_encoder",
    "make_lr_schedule",
    "make_optimizer",
    "make_train_chunk",
    "param_counts",
    "mask_cameras",
    "observation_tokens",
    "sample_camera_mask",
    "tiny_config",
    "update",
]
