"""Flax (linen) networks: image encoders, spatial soft-argmax, transformer, 1-D UNet.

Images are channels-last ``[..., H, W, 3]``; ``uint8`` pixels are scaled to
[0, 1] inside the encoders, float images are taken as already in [0, 1].
"""

import math
from typing import Any

from jax import tree_util

from mjxrobust.nets.cnn import ConvEncoder, to_float_image
from mjxrobust.nets.resnet import BasicBlock, ResNet18
from mjxrobust.nets.spatial import SpatialSoftmax, spatial_soft_argmax
from mjxrobust.nets.transformer import (
    ActionDecoder,
    DecoderBlock,
    EncoderBlock,
    EncoderDecoder,
    NoiseEmbedding,
    ObsEncoder,
)
from mjxrobust.nets.unet1d import (
    ConditionalResidualBlock1D,
    ConditionalUnet1D,
    Conv1dBlock,
    sinusoidal_embedding,
)


def count_params(params: Any) -> int:
    """Total number of scalars in a parameter pytree.

    Args:
      params: any pytree of arrays or ``jax.ShapeDtypeStruct`` leaves (so the
        output of ``jax.eval_shape(model.init, ...)`` works without allocating).

    Returns:
      The sum of the leaves' element counts.
    """
    return sum(math.prod(leaf.shape) for leaf in tree_util.tree_leaves(params))


__all__ = [
    "ActionDecoder",
    "BasicBlock",
    "ConditionalResidualBlock1D",
    "ConditionalUnet1D",
    "Conv1dBlock",
    "ConvEncoder",
    "DecoderBlock",
    "EncoderBlock",
    "EncoderDecoder",
    "NoiseEmbedding",
    "ObsEncoder",
    "ResNet18",
    "SpatialSoftmax",
    "count_params",
    "sinusoidal_embedding",
    "spatial_soft_argmax",
    "to_float_image",
]
