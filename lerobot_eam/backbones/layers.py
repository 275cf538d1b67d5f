"""Group-equivariant layers (G-CNN) for C_n / D_n in plain torch.

Tensors between regular layers are plain ``(B, fields * |G|, H, W)`` tensors, field-major
(channel ``field * |G| + element_index``, see :mod:`lerobot_eam.backbones.groups`). Scalar
("trivial") tensors are ordinary images. A layer ``f`` is equivariant when
``f(g . x) == g . f(x)``, where ``g .`` on a regular tensor permutes each field's group axis by
the regular representation and moves the pixels (:meth:`Group.transform_regular`).

Filters: each conv's base filters are free ``k x k`` taps or a steerable basis
(:mod:`lerobot_eam.backbones.steerable`, which also states their exactness).

Exactness of the other layers under rotations by multiples of 90 degrees and mirrors:

* pointwise activations (ReLU, SiLU), :class:`GroupBatchNorm` (statistics shared over each field's group axis and all
  pixels) and :class:`GroupPool`: exact for every element, any grid;
* :class:`FieldMaxPool2d` (2x2, stride 2): exact on even-sized grids (the 2x2 tiling maps onto
  itself); on odd sizes the last row/column is dropped asymmetrically, so it refuses them;
* :class:`FieldUpsample` x2: nearest is exact; bilinear with ``align_corners=False`` is exact up to
  float rounding (its sampling positions and border clamping are mirror symmetric);
* the anti-aliasing layers (:mod:`lerobot_eam.backbones.antialias`): exact for every element,
  like the max pool.

Every module has ``export()`` returning an equivalent plain torch module (an ``nn.Conv2d`` with
the expanded weight, an ``nn.BatchNorm2d`` with repeated statistics, ...), in eval mode, for
inference at the cost of an ordinary CNN. In training the expanded weights are rebuilt on every
forward so gradients flow to the base filters.
"""

from __future__ import annotations

import copy
import math
from typing import Literal

import torch
import torch.nn.functional as F
from torch import nn

from .groups import Group
from .steerable import FilterBasis, check_kernel_size, group_filter_basis, resolve_basis

# How a 'same' padding fills the border, as ``nn.Conv2d`` names it; all commute with the square's
# rotations and flips.
PADDING_MODES = ("zeros", "reflect", "replicate", "circular")


def check_padding_mode(padding_mode: str) -> None:
    """Refuse a padding mode not in :data:`PADDING_MODES`."""
    if padding_mode not in PADDING_MODES:
        raise ValueError(f"padding_mode must be one of {PADDING_MODES}, got {padding_mode!r}")


# ---------------------------------------------------------------------------------------------
# base class
# ---------------------------------------------------------------------------------------------
class EquivariantModule(nn.Module):
    """Base of the G-CNN modules: knows its group and can :meth:`export` itself."""

    group: Group

    def export(self) -> nn.Module:
        """An equivalent plain torch module in eval mode (no group machinery at inference)."""
        raise NotImplementedError


def export_module(module: nn.Module) -> nn.Module:
    """Deep copy of ``module`` with every :class:`EquivariantModule` inside replaced by its export, in eval mode."""
    if isinstance(module, EquivariantModule):
        return module.export()
    out = copy.deepcopy(module)
    _export_children(out)
    return out.eval()


def _export_children(module: nn.Module) -> None:
    for name, child in module.named_children():
        if isinstance(child, (EquivariantModule, FieldReLU, FieldMaxPool2d, FieldUpsample)):
            setattr(module, name, child.export())
        else:
            _export_children(child)


class _GroupConvBase(EquivariantModule):
    """Shared machinery of :class:`LiftingConv` and :class:`GroupConv`."""

    def __init__(
        self,
        in_channels: int,
        out_fields: int,
        group: Group,
        kernel_size: int,
        bias: bool,
        basis: FilterBasis,
        lead_shape: tuple[int, ...],
        fan_in_channels: int,
        padding_mode: str = "zeros",
    ) -> None:
        super().__init__()
        check_kernel_size(kernel_size)
        check_padding_mode(padding_mode)
        self.padding_mode = padding_mode
        if in_channels < 1 or out_fields < 1:
            raise ValueError(
                f"need at least one input channel/field and one output field, got {in_channels}, {out_fields}"
            )
        self.group = group
        self.kernel_size = kernel_size
        self.out_fields = out_fields
        self.basis = resolve_basis(group, basis)
        if self.basis == "free":
            self.weight = nn.Parameter(torch.empty(*lead_shape, kernel_size, kernel_size))
            std = math.sqrt(2.0 / (fan_in_channels * kernel_size**2))
        else:
            fb = group_filter_basis(group, kernel_size)
            self.register_buffer("filter_basis", fb, persistent=False)
            self.weight = nn.Parameter(torch.empty(*lead_shape, fb.shape[1]))
            # Unit-norm basis functions: expected filter energy equals that of a He-initialised free filter.
            std = math.sqrt(2.0 / (fan_in_channels * fb.shape[1]))
        nn.init.normal_(self.weight, 0.0, std)
        self.bias = nn.Parameter(torch.zeros(out_fields)) if bias else None

    @property
    def padding(self) -> int:
        return self.kernel_size // 2

    def expanded_bias(self) -> torch.Tensor | None:
        # One bias per field, shared by its |G| channels: a per-channel bias would break equivariance.
        # expand (backward: a sum) rather than repeat_interleave (backward: an index_add).
        return None if self.bias is None else self.bias[:, None].expand(-1, self.group.order).reshape(-1)

    def expanded_weight(self) -> torch.Tensor:
        raise NotImplementedError

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        expected = self.in_channels_expanded
        if x.ndim != 4 or x.shape[1] != expected:
            raise ValueError(f"{type(self).__name__} expects (B, {expected}, H, W), got {tuple(x.shape)}")
        if self.padding_mode == "zeros":
            return F.conv2d(x, self.expanded_weight(), self.expanded_bias(), padding=self.padding)
        x = F.pad(x, [self.padding] * 4, mode=self.padding_mode)
        return F.conv2d(x, self.expanded_weight(), self.expanded_bias())

    @property
    def in_channels_expanded(self) -> int:
        raise NotImplementedError

    def export(self) -> nn.Conv2d:
        w = self.expanded_weight().detach()
        conv = nn.Conv2d(w.shape[1], w.shape[0], self.kernel_size, padding=self.padding, bias=self.bias is not None,
                         padding_mode=self.padding_mode)
        conv = conv.to(device=w.device, dtype=w.dtype)
        with torch.no_grad():
            conv.weight.copy_(w)
            if self.bias is not None:
                conv.bias.copy_(self.expanded_bias())
        return conv.eval()


class LiftingConv(_GroupConvBase):
    """Trivial (ordinary image) channels -> regular fields.

    Output channel ``o * |G| + h`` correlates the input with ``h . psi_o`` (base filter ``psi_o`` moved
    spatially by ``h``), so ``f(g . x) = g . f(x)`` with the regular action on the output.

    Args:
        in_channels: input image channels (e.g. 3 for RGB).
        out_fields: regular output fields; the output has ``out_fields * |G|`` channels.
        group: the symmetry group.
        kernel_size: odd filter size, 'same' padding.
        bias: one learnable bias per field.
        basis: ``"free"`` (k x k taps, only for C1/C2/C4/D1/D2/D4), ``"steerable"`` or ``"auto"``.
        padding_mode: how the 'same' padding fills the border, as ``nn.Conv2d`` names it
            (``"zeros"``, ``"reflect"``, ``"replicate"``, ``"circular"``); all four commute with the
            square's rotations and flips, so equivariance is kept.
    """

    def __init__(self, in_channels: int, out_fields: int, group: Group, kernel_size: int = 3, bias: bool = True,
                 basis: FilterBasis = "auto", padding_mode: str = "zeros") -> None:
        lead_shape, fan_in = (out_fields, in_channels), in_channels
        super().__init__(in_channels, out_fields, group, kernel_size, bias, basis, lead_shape, fan_in, padding_mode)
        self.in_channels = in_channels

    @property
    def in_channels_expanded(self) -> int:
        return self.in_channels

    def expanded_weight(self) -> torch.Tensor:
        """(out_fields * |G|, in_channels, k, k)."""
        g = self.group
        if self.basis == "free":
            w = torch.stack([g.transform_image(self.weight, i) for i in range(g.order)], dim=1)
        else:
            w = torch.einsum("oij,hjpq->ohipq", self.weight, self.filter_basis)
        return w.reshape(self.out_fields * g.order, self.in_channels, self.kernel_size, self.kernel_size)

    def extra_repr(self) -> str:
        return f"{self.in_channels} -> {self.out_fields}x{self.group.name}, k={self.kernel_size}, basis={self.basis}"


class GroupConv(_GroupConvBase):
    """Regular fields -> regular fields.

    Base filter ``psi[o, i]`` has a group axis (one k x k filter per input element). The filter
    from input channel ``(i, h')`` to output channel ``(o, h)`` is ``h . psi[o, i, h^-1 h']``: the base
    filter moved spatially by ``h`` and its group axis permuted by the regular representation of
    ``h`` (a cyclic shift for C_n, the dihedral Cayley permutation for D_n).

    Args:
        in_fields / out_fields: regular fields in and out (channels = fields * |G|).
        group, kernel_size, bias, basis, padding_mode: as in :class:`LiftingConv`.
    """

    def __init__(self, in_fields: int, out_fields: int, group: Group, kernel_size: int = 3, bias: bool = True,
                 basis: FilterBasis = "auto", padding_mode: str = "zeros") -> None:
        lead_shape, fan_in = (out_fields, in_fields, group.order), in_fields * group.order
        super().__init__(in_fields, out_fields, group, kernel_size, bias, basis, lead_shape, fan_in, padding_mode)
        self.in_fields = in_fields

    @property
    def in_channels_expanded(self) -> int:
        return self.in_fields * self.group.order

    def expanded_weight(self) -> torch.Tensor:
        """(out_fields * |G|, in_fields * |G|, k, k)."""
        g, k = self.group, self.kernel_size
        table = g.left_inverse_table.to(self.weight.device)  # table[h, h'] = index(h^-1 h')
        if self.basis == "free":
            # Each table[h] is a permutation, so every weight entry is gathered once per h.
            w = torch.stack([g.transform_image(self.weight[:, :, table[h]], h) for h in range(g.order)], dim=1)
            return w.reshape(self.out_fields * g.order, self.in_fields * g.order, k, k)
        # Steer first, permute second: f[o, i, g', h] is slice g' of the base filter steered by h,
        # and the output filter (o, h) <- (i, h') is f[o, i, table[h, h'], h]. Gathering the weight by
        # the whole table instead (each entry |G| times) makes its backward an index_put with
        # duplicate indices, which multi-threaded CPU torch accumulates by atomic adds in a
        # run-dependent order: same seed, different weights. Here the gather reads every entry of
        # f exactly once, so its backward adds each gradient to zero and is bitwise reproducible.
        f = torch.einsum("oigj,hjpq->oighpq", self.weight, self.filter_basis)
        steer = torch.arange(g.order, device=table.device)[:, None]
        w = f[:, :, table, steer]  # (o, i, h, h', k, k)
        return w.transpose(1, 2).reshape(self.out_fields * g.order, self.in_fields * g.order, k, k)

    def extra_repr(self) -> str:
        return f"{self.in_fields}x{self.group.name} -> {self.out_fields}x{self.group.name}, k={self.kernel_size}, basis={self.basis}"


class GroupBatchNorm(EquivariantModule):
    """BatchNorm over regular fields: one mean/var/affine per field, shared across its group axis.

    Implemented as ``BatchNorm3d`` over the ``(B, fields, |G|, H, W)`` view, so statistics pool the
    batch, all |G| channels of a field and all pixels; exactly equivariant in train and eval mode.
    """

    def __init__(self, fields: int, group: Group, eps: float = 1e-5, momentum: float | None = 0.1) -> None:
        super().__init__()
        self.group = group
        self.fields = fields
        self.bn = nn.BatchNorm3d(fields, eps=eps, momentum=momentum)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b, c, h, w = _check_regular(x, self.fields, self.group, type(self).__name__)
        return self.bn(x.reshape(b, self.fields, self.group.order, h, w)).view(b, c, h, w)

    def export(self) -> nn.BatchNorm2d:
        n = self.group.order
        src = self.bn
        bn = nn.BatchNorm2d(self.fields * n, eps=src.eps, momentum=src.momentum)
        bn = bn.to(device=src.weight.device, dtype=src.weight.dtype)
        with torch.no_grad():
            bn.running_mean.copy_(src.running_mean.repeat_interleave(n))
            bn.running_var.copy_(src.running_var.repeat_interleave(n))
            bn.num_batches_tracked.copy_(src.num_batches_tracked)
            bn.weight.copy_(src.weight.repeat_interleave(n))
            bn.bias.copy_(src.bias.repeat_interleave(n))
        return bn.eval()

    def extra_repr(self) -> str:
        return f"{self.fields}x{self.group.name}"


class GroupPool(EquivariantModule):
    """Regular fields -> one invariant scalar channel per field (max or mean over the group axis).

    The output transforms only spatially: ``pool(g . x) = transform_image(pool(x), g)``.
    """

    def __init__(self, group: Group, mode: Literal["max", "mean"] = "max") -> None:
        super().__init__()
        if mode not in ("max", "mean"):
            raise ValueError(f"GroupPool mode must be 'max' or 'mean', got {mode!r}")
        self.group = group
        self.mode = mode

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b, c, h, w = _check_regular(x, None, self.group, type(self).__name__)
        v = x.reshape(b, c // self.group.order, self.group.order, h, w)
        return v.amax(dim=2) if self.mode == "max" else v.mean(dim=2)

    def export(self) -> nn.Module:
        return ChannelBlockPool(self.group.order, self.mode).eval()

    def extra_repr(self) -> str:
        return f"{self.group.name}, mode={self.mode}"


class ChannelBlockPool(nn.Module):
    """Plain-torch export of :class:`GroupPool`: reduce consecutive blocks of ``block`` channels."""

    def __init__(self, block: int, mode: Literal["max", "mean"] = "max") -> None:
        super().__init__()
        self.block = block
        self.mode = mode

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b, c, h, w = x.shape
        v = x.reshape(b, c // self.block, self.block, h, w)
        return v.amax(dim=2) if self.mode == "max" else v.mean(dim=2)


def _check_regular(x: torch.Tensor, fields: int | None, group: Group, who: str) -> tuple[int, int, int, int]:
    if x.ndim != 4:
        raise ValueError(f"{who} expects a 4-D (B, C, H, W) tensor, got shape {tuple(x.shape)}")
    c = x.shape[1]
    if (fields is not None and c != fields * group.order) or c % group.order:
        want = f"{fields} x {group.order}" if fields is not None else f"a multiple of {group.order}"
        raise ValueError(f"{who} expects {want} channels ({group.name} regular fields), got {c}")
    return tuple(x.shape)


# ---------------------------------------------------------------------------------------------
# pointwise / resampling layers (plain torch; documented equivariance)
# ---------------------------------------------------------------------------------------------
class FieldReLU(nn.ReLU):
    """Pointwise ReLU: commutes with any permutation of channels and pixels, so exactly equivariant for regular fields."""

    def export(self) -> nn.ReLU:
        return nn.ReLU(inplace=self.inplace).eval()


class FieldMaxPool2d(nn.MaxPool2d):
    """2x2 max pooling, stride 2: exactly equivariant to 90-degree rotations and mirrors on even H, W.

    Refuses odd sizes, where the dropped last row/column would break the symmetry.
    """

    def __init__(self) -> None:
        super().__init__(kernel_size=2, stride=2)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if x.shape[-1] % 2 or x.shape[-2] % 2:
            raise ValueError(f"FieldMaxPool2d needs even H and W, got {tuple(x.shape[-2:])}")
        return super().forward(x)

    def export(self) -> nn.MaxPool2d:
        return nn.MaxPool2d(2, 2).eval()


class FieldUpsample(nn.Upsample):
    """x2 upsampling per channel. ``"nearest"`` is exactly rot90/mirror equivariant; ``"bilinear"``
    (``align_corners=False``) is too up to float rounding, since its sampling positions
    ``(i + 0.5) / 2 - 0.5`` and border clamping are symmetric under ``i -> 2N - 1 - i``."""

    def __init__(self, mode: Literal["bilinear", "nearest"] = "bilinear") -> None:
        if mode not in ("bilinear", "nearest"):
            raise ValueError(f"FieldUpsample mode must be 'bilinear' or 'nearest', got {mode!r}")
        super().__init__(scale_factor=2, mode=mode, align_corners=False if mode == "bilinear" else None)

    def export(self) -> nn.Upsample:
        return nn.Upsample(scale_factor=2, mode=self.mode, align_corners=self.align_corners).eval()
