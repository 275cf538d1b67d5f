"""Fully convolutional backbones: image (B, C, H, W) -> action-map logits (B, 1, H, W).

One topology (the thesis' shallow UNet, Fig. 7.5) in two flavours:

* ``"unet"``: plain CNN. Per level a block conv-BN-ReLU-conv-BN-ReLU; 2x2 down-sampling
  (anti-aliased blur or max pool, see ``antialias`` below); bilinear x2 up, concatenation with the skip of the same level, block; a final 1x1 conv to one
  channel. Widths double per level: ``base_width * 2**l`` channels at level ``l`` and
  ``base_width * 2**depth`` in the bottleneck.
* a group name (``"C4"``, ``"C8"``, ``"D4"``, ``"D2"``, ``"C2"``, ...): the same topology with a
  :class:`~lerobot_eam.backbones.layers.LiftingConv` as the first conv, group convs on regular fields
  everywhere else, group BN, and at the end a :class:`~lerobot_eam.backbones.layers.GroupPool`
  (max over the group axis) followed by a 1x1 conv on the invariant scalars. The output is a scalar
  map, so ``f(g . x) = g . f(x)`` with ``g`` acting on images only.

Widths: for a G-CNN ``base_width`` counts *regular fields*; a field is |G| channels, so level ``l``
has ``base_width * 2**l * |G|`` channels. Defaults give every backbone 16 channels at the first
level (plain 16; C2 8 fields; C4 and D2 4; C8 and D4 2; D8 and C16 1), i.e. equal activation sizes
and compute per layer, while a G-CNN has about |G| times fewer parameters (weight sharing).

Output: raw logits, no sigmoid; the argmax is the grasp pixel (see :mod:`lerobot_eam.policies.eam.decode`). With
``num_angles = K`` the output has K channels, one per grasp angle over [0, 180) deg, and the argmax
over (angle, pixel) is the grasp; a G-CNN's angle axis is equivariant too (:mod:`.orientation`).
Exact equivariance to 90-degree rotations needs square inputs (H == W); mirrors hold on any
size. H and W must be divisible by ``2**depth``.

Non-grid angles (C8's 45 degrees) are only approximate. The filters rotate well; most of the
error of a deep stack is made where the resolution changes and where ReLUs create harmonics above
what the grid (at the coarse levels: a few pixels per object) can rotate. ``antialias=True``
(for every backbone alike) therefore replaces the 2x2 max pool by a binomial blur at stride 2,
low-passes the bilinear up-sampling, uses the smooth SiLU instead of the ReLU and low-passes the
activations of the coarse levels (from level :data:`LOWPASS_FROM_LEVEL`, a quarter of the
resolution: there the band limit matters most and a filter costs a sixteenth of a full-resolution
one). All kernels are D4-symmetric, so 90-degree rotations and mirrors stay exact. The default,
``antialias=False``, is the thesis' max-pool ReLU topology (what anti-aliasing changes at 45
degrees: ``benchmarks/bench_equivariance.py``, RESULTS.md section "Backbones: equivariance at
init"). Plain convs use He initialisation like the group convs, so
both start from comparable activation scales.
"""

from __future__ import annotations

import math
from typing import Any, Literal

import torch
from torch import nn

from .antialias import BlurPool2d, LowPass2d, SiLULowPass
from .groups import Group, from_name
from .layers import (
    FieldMaxPool2d,
    FieldReLU,
    FieldUpsample,
    GroupBatchNorm,
    GroupConv,
    GroupPool,
    LiftingConv,
    check_padding_mode,
    export_module,
)
from .orientation import OrientationPool, check_num_angles, orientation_fields
from .steerable import FilterBasis

PLAIN_NAMES = ("unet",)
FIRST_LEVEL_CHANNELS = 16
# With antialias, the activations of this level and the coarser ones are low-passed (level 0 = full resolution).
LOWPASS_FROM_LEVEL = 2


def default_base_width(name: str) -> int:
    """Width giving 16 channels at the first level: 16 for ``"unet"``, ``max(1, 16 // |G|)`` fields otherwise."""
    group = _parse_name(name)
    return FIRST_LEVEL_CHANNELS if group is None else max(1, FIRST_LEVEL_CHANNELS // group.order)


def _parse_name(name: str) -> Group | None:
    if not isinstance(name, str):
        raise ValueError(f"backbone name must be a string, got {name!r}")
    if name.strip().lower() in PLAIN_NAMES:
        return None
    try:
        return from_name(name)
    except ValueError as e:
        raise ValueError(
            f"unknown backbone {name!r}: expected 'unet' or a group name such as 'C4', 'C8', 'D4' ({e})"
        ) from None


def count_parameters(module: nn.Module) -> int:
    """Number of trainable scalars in ``module``."""
    return sum(p.numel() for p in module.parameters() if p.requires_grad)


class EAMBackbone(nn.Module):
    """Shallow UNet, plain or group-equivariant (see the module docstring).

    Args:
        name: ``"unet"`` or a group name (``"C4"``, ``"C8"``, ``"D4"``, ...).
        in_channels: image channels (3 for RGB).
        base_width: plain: channels of the first level; G-CNN: regular fields of the first level
            (``base_width * |G|`` channels). ``None`` -> :func:`default_base_width` (16 channels).
        depth: number of 2x2 down-sampling levels (the bottleneck works at ``H / 2**depth``).
        kernel_size: odd conv size (3 or 5), 'same' padding.
        padding_mode: how that padding fills the border (``nn.Conv2d``'s names). ``"zeros"`` (the
            thesis' CNNs) makes the image border visible on any background, so a network can learn
            absolute positions from it; ``"reflect"`` / ``"replicate"`` hide it on a uniform table,
            which keeps the map translation-equivariant away from the training positions.
        group_pool: ``"max"`` or ``"mean"`` over the group axis before the 1x1 head (G-CNN only).
        upsample: ``"bilinear"`` (``align_corners=False``) or ``"nearest"``.
        basis: filter parametrisation of the group convs (``"auto"``: free k x k taps when every
            rotation is a multiple of 90 degrees, the steerable ring basis otherwise, e.g. C8).
        antialias: reduce aliasing for non-grid rotations (default ``False``; for every backbone
            alike, so the plain UNet keeps the G-CNNs' topology): 2x2 max pooling becomes a
            ``[1, 3, 3, 1]`` binomial blur at stride 2 (:class:`BlurPool2d`), the x2 up-sampling is
            followed by a ``[1, 2, 1]`` low-pass, the ReLUs become SiLUs, and from level
            :data:`LOWPASS_FROM_LEVEL` on each SiLU is followed by a ``[1, 4, 6, 4, 1]`` low-pass
            (:class:`SiLULowPass`). All kernels are D4-symmetric, so 90-degree rotations and mirrors
            stay exact and ``export()`` stays exact; what it buys is a much smaller 45-degree error
            of C8 / C16 (see the module docstring). ``False`` is the thesis' max-pool topology.
        num_angles: ``None``: one scalar map (the grasp point only). ``K``: ``K`` maps, one per grasp
            angle ``b * 180 / K`` deg (:mod:`.orientation`); a plain net's head has ``K`` channels,
            a G-CNN's reads ``2K / n`` regular fields as orientations, so rotating the scene by a
            group rotation also shifts the angle axis.
        height_channel: append one more output channel, a per-pixel value from its own 1x1 head on
            the last features (a G-CNN's after a group pool: an invariant scalar field, so it moves
            with the scene like an image). EAM reads it as the grasp height
            (``EAMConfig.height_source="learned"``).

    Input (B, in_channels, H, W) float (a G-CNN reads every input channel as a scalar field, e.g.
    RGB and a depth channel); output (B, 1 or num_angles, H, W) logits, plus the height channel last.
    """

    def __init__(
        self,
        name: str = "unet",
        in_channels: int = 3,
        base_width: int | None = None,
        depth: int = 3,
        kernel_size: int = 3,
        group_pool: Literal["max", "mean"] = "max",
        upsample: Literal["bilinear", "nearest"] = "bilinear",
        basis: FilterBasis = "auto",
        padding_mode: str = "zeros",
        num_angles: int | None = None,
        antialias: bool = False,
        height_channel: bool = False,
    ) -> None:
        super().__init__()
        group = _parse_name(name)
        if num_angles is not None:
            check_num_angles(group, num_angles)
        check_padding_mode(padding_mode)
        if base_width is None:
            base_width = default_base_width(name)
        if not isinstance(in_channels, int) or in_channels < 1:
            raise ValueError(f"in_channels must be a positive int, got {in_channels!r}")
        if not isinstance(base_width, int) or base_width < 1:
            raise ValueError(f"base_width must be a positive int, got {base_width!r}")
        if not isinstance(depth, int) or not 1 <= depth <= 6:
            raise ValueError(f"depth must be an int in [1, 6], got {depth!r}")
        if not isinstance(kernel_size, int) or kernel_size < 1 or kernel_size % 2 == 0:
            raise ValueError(f"kernel_size must be odd (3, 5, ...), got {kernel_size!r}")
        self.name = group.name if group is not None else "unet"
        self.group = group
        self.in_channels = in_channels
        self.base_width = base_width
        self.depth = depth
        self.kernel_size = kernel_size
        if not isinstance(antialias, bool):
            raise ValueError(f"antialias must be True or False, got {antialias!r}")
        self.padding_mode = padding_mode
        self.antialias = antialias
        self.exported = False
        widths = [base_width * 2**level for level in range(depth + 1)]
        self.widths = widths
        k = kernel_size

        def activation(level: int) -> nn.Module:
            if not antialias:
                return nn.ReLU() if group is None else FieldReLU()
            return SiLULowPass(5, padding_mode) if level >= LOWPASS_FROM_LEVEL else nn.SiLU()

        def block(cin: int, cout: int, level: int, first: bool = False) -> nn.Sequential:
            if group is None:
                return nn.Sequential(
                    nn.Conv2d(cin, cout, k, padding=k // 2, bias=False, padding_mode=padding_mode),
                    nn.BatchNorm2d(cout),
                    activation(level),
                    nn.Conv2d(cout, cout, k, padding=k // 2, bias=False, padding_mode=padding_mode),
                    nn.BatchNorm2d(cout),
                    activation(level),
                )
            conv1 = LiftingConv if first else GroupConv
            return nn.Sequential(
                conv1(cin, cout, group, k, bias=False, basis=basis, padding_mode=padding_mode),
                GroupBatchNorm(cout, group),
                activation(level),
                GroupConv(cout, cout, group, k, bias=False, basis=basis, padding_mode=padding_mode),
                GroupBatchNorm(cout, group),
                activation(level),
            )

        self.encoders = nn.ModuleList(
            [block(in_channels, widths[0], 0, first=True)] + [block(widths[lv - 1], widths[lv], lv) for lv in range(1, depth)]
        )
        self.bottleneck = block(widths[depth - 1], widths[depth], depth)
        # Deepest first, consuming the skip of the same level.
        self.decoders = nn.ModuleList(
            [block(widths[lv + 1] + widths[lv], widths[lv], lv) for lv in reversed(range(depth))]
        )
        self.pool = BlurPool2d(4, padding_mode) if antialias else FieldMaxPool2d()
        self.up = nn.Sequential(FieldUpsample(upsample), LowPass2d(3, padding_mode)) if antialias else FieldUpsample(upsample)
        self.num_angles = num_angles
        if group is None:
            head = nn.Conv2d(widths[0], num_angles or 1, kernel_size=1)
            self.head = head
        elif num_angles is None:
            head = nn.Conv2d(widths[0], 1, kernel_size=1)
            self.head = nn.Sequential(GroupPool(group, group_pool), head)
        else:
            # Regular fields read as orientations (orientation.py): the angle axis turns with the scene.
            head = GroupConv(widths[0], orientation_fields(group, num_angles), group, 1, bias=True, basis=basis)
            self.head = nn.Sequential(head, OrientationPool(group, num_angles))
        self.height_channel = height_channel
        self.height_head: nn.Module | None = None
        if height_channel:
            height = nn.Conv2d(widths[0], 1, kernel_size=1)
            self.height_head = height if group is None else nn.Sequential(GroupPool(group, group_pool), height)
        if group is None:
            # He init like the group convs (torch's default shrinks activations ~2.4x per layer), so
            # plain and G-CNN backbones start from comparable activation scales.
            for m in self.modules():
                if isinstance(m, nn.Conv2d) and m is not head and m is not self.height_head:
                    nn.init.kaiming_normal_(m.weight, mode="fan_in", nonlinearity="relu")

    # -- info -------------------------------------------------------------------------------
    @property
    def group_order(self) -> int:
        return 1 if self.group is None else self.group.order

    @property
    def channels(self) -> list[int]:
        """Channels per level, first level to bottleneck (fields * |G| for a G-CNN)."""
        return [w * self.group_order for w in self.widths]

    @property
    def num_parameters(self) -> int:
        return count_parameters(self)

    @property
    def divisor(self) -> int:
        return 2**self.depth

    # -- forward ----------------------------------------------------------------------------
    def check_input(self, x: torch.Tensor) -> None:
        """Raise ``ValueError`` naming the sizes unless ``x`` is (B, in_channels, H, W) with H, W divisible by 2**depth."""
        if not isinstance(x, torch.Tensor) or x.ndim != 4:
            shape = tuple(x.shape) if hasattr(x, "shape") else type(x).__name__
            raise ValueError(f"{self.name} backbone expects a 4-D (B, C, H, W) tensor, got shape {shape}")
        _, c, h, w = x.shape
        if c != self.in_channels:
            raise ValueError(
                f"{self.name} backbone expects {self.in_channels} input channels, got {c} (shape {tuple(x.shape)})"
            )
        if h % self.divisor or w % self.divisor:
            raise ValueError(
                f"{self.name} backbone with depth {self.depth} needs H and W divisible by 2**{self.depth} = "
                f"{self.divisor}, got H={h}, W={w}"
            )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        self.check_input(x)
        skips = []
        for enc in self.encoders:
            x = enc(x)
            skips.append(x)
            x = self.pool(x)
        x = self.bottleneck(x)
        for dec, skip in zip(self.decoders, reversed(skips), strict=True):
            # Concatenating two field-major regular tensors is again field-major regular.
            x = dec(torch.cat([self.up(x), skip], dim=1))
        if self.height_head is None:
            return self.head(x)
        return torch.cat([self.head(x), self.height_head(x)], dim=1)

    @property
    def out_channels(self) -> int:
        """1 (a scalar grasp map) or ``num_angles`` (one map per grasp angle, see :mod:`.orientation`),
        plus 1 with ``height_channel``."""
        return (self.num_angles or 1) + int(self.height_channel)

    @property
    def head_conv(self) -> nn.Module:
        """The final 1x1 conv: after the group pool (scalar map), or before the orientation pool."""
        if isinstance(self.head, nn.Conv2d):
            return self.head
        return self.head[0] if self.num_angles else self.head[-1]

    @torch.no_grad()
    def init_head(self, bias: float, weight_std: float = 1e-3) -> None:
        """Start from a flat map of logit ``bias``: head weights ~ N(0, weight_std), head bias = ``bias``.

        Only the head is touched, so a G-CNN stays equivariant (its head acts on invariant scalars).
        With near-zero head weights the first updates fit the flat background instead of undoing a
        random offset; Adam's per-parameter step sizes let the small weights grow at the usual rate.

        Example:
            >>> net = make_backbone("C8")
            >>> net.init_head(bias=-1.2)   # sigmoid(-1.2) ~ 0.23, the mean of a gradient map
        """
        if not math.isfinite(bias):
            raise ValueError(f"head bias must be finite, got {bias!r}")
        if weight_std < 0:
            raise ValueError(f"weight_std must be >= 0, got {weight_std!r}")
        conv = self.head_conv
        nn.init.normal_(conv.weight, 0.0, weight_std)
        conv.bias.fill_(bias)

    @torch.no_grad()
    def init_height_head(self, bias: float, weight_std: float = 1e-3) -> None:
        """Start the height channel flat at ``bias`` (like :meth:`init_head`); needs ``height_channel``."""
        if self.height_head is None:
            raise ValueError("this backbone has no height channel (height_channel=False)")
        conv = self.height_head if isinstance(self.height_head, nn.Conv2d) else self.height_head[-1]
        nn.init.normal_(conv.weight, 0.0, weight_std)
        conv.bias.fill_(bias)

    # -- export -----------------------------------------------------------------------------
    def export(self) -> EAMBackbone:
        """An equivalent copy made of plain torch modules (expanded conv weights, repeated BN stats), in eval mode.

        The copy matches ``self.eval()`` (not train-mode BN, whose per-channel batch statistics differ).
        For ``"unet"`` it is simply a copy.
        """
        out = export_module(self)
        out.exported = True
        return out

    def extra_repr(self) -> str:
        return (
            f"name={self.name}, in_channels={self.in_channels}, base_width={self.base_width}, depth={self.depth}, "
            f"kernel_size={self.kernel_size}, padding_mode={self.padding_mode}, antialias={self.antialias}, "
            f"channels={self.channels}, out_channels={self.out_channels}, height_channel={self.height_channel}"
            f"{', exported' if self.exported else ''}"
        )


def make_backbone(name: str, in_channels: int = 3, **kwargs: Any) -> EAMBackbone:
    """Build a backbone by name: ``"unet"`` or a group name (``"C4"``, ``"C8"``, ``"D4"``, ...).

    ``kwargs``: ``base_width``, ``depth`` (default 3), ``kernel_size`` (default 3), ``group_pool``,
    ``upsample``, ``basis``, ``padding_mode``, ``antialias``, ``num_angles``, ``height_channel`` (see
    :class:`EAMBackbone`).
    """
    return EAMBackbone(name, in_channels=in_channels, **kwargs)


def describe_backbone(name: str, in_channels: int = 3, **kwargs: Any) -> dict[str, Any]:
    """Sizes of a backbone without training it: name, group order, widths, channels per level, parameters."""
    net = make_backbone(name, in_channels=in_channels, **kwargs)
    return {
        "name": net.name,
        "group_order": net.group_order,
        "base_width": net.base_width,
        "depth": net.depth,
        "kernel_size": net.kernel_size,
        "widths": list(net.widths),
        "channels": net.channels,
        "num_parameters": net.num_parameters,
        "num_parameters_exported": count_parameters(net.export()),
    }
