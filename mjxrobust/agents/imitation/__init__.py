"""Imitation policies: BC, BESO-ACT (EDM score diffusion) and Diffusion Policy (DDPM UNet).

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
    check_obs,
    init,
    loss_fn,
    make_lr_schedule,
    make_optimizer,
    make_train_chunk,
    update,
)
from mjxrobust.agents.imitation.networks import (
    ObservationEncoder,
    PolicyNet,
    global_condition,
    make_image_encoder,
    observation_tokens,
)

__all__ = [
    "ObservationEncoder",
    "PolicyConfig",
    "PolicyNet",
    "TrainState",
    "act",
    "check_batch",
    "check_obs",
    "ddpm_schedule",
    "default_config",
    "edm_config",
    "global_condition",
    "init",
    "loss_fn",
    "make_image_encoder",
    "make_lr_schedule",
    "make_optimizer",
    "make_train_chunk",
    "observation_tokens",
    "tiny_config",
    "update",
]
