"""Diffusion for action generation: score-based EDM (BESO) and discrete DDPM / DDIM.

The two formulations share sampler names (``sample_ddim``), so they are used
through their modules::

    from mjxrobust.diffusion import ddpm, edm
"""

from mjxrobust.diffusion import ddpm, edm
from mjxrobust.diffusion.ddpm import DDPMSchedule, make_schedule
from mjxrobust.diffusion.edm import EDMConfig, beso_config

__all__ = ["DDPMSchedule", "EDMConfig", "beso_config", "ddpm", "edm", "make_schedule"]
