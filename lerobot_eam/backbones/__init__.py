"""EAM backbones: plain and group-equivariant (C_n / D_n) shallow UNets, in plain torch.

Use :func:`make_backbone` (``"unet"``, ``"C4"``, ``"C8"``, ``"D4"``, ...); see
:mod:`lerobot_eam.backbones.unet` for the topology and widths, :mod:`.layers` for the G-CNN layers
and their exactness, :mod:`.steerable` for their filter bases, :mod:`.antialias` for the
anti-aliasing layers, :mod:`.groups` for the group conventions.
"""

from .antialias import BlurPool2d, LowPass2d, SiLULowPass, binomial_kernel
from .groups import Group, from_name
from .layers import (
    ChannelBlockPool,
    EquivariantModule,
    FieldMaxPool2d,
    FieldReLU,
    FieldUpsample,
    GroupBatchNorm,
    GroupConv,
    GroupPool,
    LiftingConv,
    export_module,
)
from .steerable import group_filter_basis, steerable_basis
from .unet import EAMBackbone, count_parameters, default_base_width, describe_backbone, make_backbone

__all__ = [
    "BlurPool2d",
    "ChannelBlockPool",
    "EAMBackbone",
    "EquivariantModule",
    "FieldMaxPool2d",
    "FieldReLU",
    "FieldUpsample",
    "Group",
    "GroupBatchNorm",
    "GroupConv",
    "GroupPool",
    "LiftingConv",
    "LowPass2d",
    "SiLULowPass",
    "binomial_kernel",
    "count_parameters",
    "default_base_width",
    "describe_backbone",
    "export_module",
    "from_name",
    "group_filter_basis",
    "make_backbone",
    "steerable_basis",
]
