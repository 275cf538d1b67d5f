"""Anti-aliasing layers of the backbones: binomial low-passes, plain torch.

Anti-aliasing is what makes deep C8 stacks useful at 45 degrees: a 2x2 max pool and a ReLU pass
frequencies above the (coarse) grid's Nyquist limit, which alias into patterns no grid filter can
rotate by 45 degrees. Blurring before sub-sampling (Zhang 2019; escnn's
``PointwiseMaxPoolAntialiased`` / ``PointwiseAvgPoolAntialiased`` do the same with a Gaussian), a
smooth activation (SiLU: a ReLU's kink is what creates the harmonics, cf. the alias-free
generators of Karras et al. 2021) and a low-pass after the activations of the coarse levels
remove most of it. Binomial kernels were chosen over truncated Gaussians of similar width because
they are short, exactly symmetric and sum to one in float32.

Exactness: the separable binomial kernels are D4-symmetric and the padding is symmetric, so
:class:`LowPass2d`, :class:`SiLULowPass` and :class:`BlurPool2d` (binomial blur at stride 2,
sampled at the 2x2 cell centres ``2 i + 0.5``, even H, W only) commute with rotations by multiples
of 90 degrees and with mirrors for every group element (up to float summation order), like the
max pool (:class:`~lerobot_eam.backbones.layers.FieldMaxPool2d`). Each has ``export()``, like
the G-CNN modules.
"""

from __future__ import annotations

import copy
import math

import torch
import torch.nn.functional as F
from torch import nn

from .layers import check_padding_mode


def binomial_kernel(taps: int) -> torch.Tensor:
    """Normalised 1-D binomial kernel (row ``taps - 1`` of Pascal's triangle), float32: a sampled Gaussian
    of variance ``(taps - 1) / 4`` px^2 whose separable 2-D product is symmetric under the square's
    rotations and flips."""
    if not isinstance(taps, int) or taps < 2:
        raise ValueError(f"a binomial kernel needs an int >= 2 taps, got {taps!r}")
    k = torch.tensor([math.comb(taps - 1, i) for i in range(taps)], dtype=torch.float32)
    return k / k.sum()


class _BinomialFilter(nn.Module):
    """Depthwise binomial filter with a given stride and symmetric padding (shared machinery).

    The kernel is the outer product of :func:`binomial_kernel` with itself, applied as one 2-D
    depthwise conv: on CPU one conv call over a (taps x taps) kernel costs less than the two 1-D
    passes of the separable form (and less than a 2x2 max pool).
    """

    def __init__(self, taps: int, stride: int, pad_px: int, padding_mode: str) -> None:
        super().__init__()
        check_padding_mode(padding_mode)
        self.taps, self.stride, self.pad_px, self.padding_mode = taps, stride, pad_px, padding_mode
        k = binomial_kernel(taps)
        self.register_buffer("kernel", torch.outer(k, k), persistent=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        c = x.shape[1]
        kernel = self.kernel.to(x.dtype).expand(c, 1, self.taps, self.taps)
        p = self.pad_px
        if p and self.padding_mode != "zeros":
            x = F.pad(x, [p, p, p, p], mode=self.padding_mode)
            p = 0
        return F.conv2d(x, kernel, stride=self.stride, padding=p, groups=c)

    def export(self) -> nn.Module:
        return copy.deepcopy(self).eval()

    def extra_repr(self) -> str:
        return f"taps={self.taps}, stride={self.stride}, padding_mode={self.padding_mode}"


class LowPass2d(_BinomialFilter):
    """'Same'-size binomial low-pass per channel (odd ``taps``, default 3: ``[1, 2, 1] / 4`` per axis).

    Placed after an activation it removes part of the high frequencies the nonlinearity creates, which a
    k x k grid filter cannot rotate by 45 degrees; the kernel is D4-symmetric and the padding follows
    ``padding_mode``, so it commutes exactly with rot90 and mirrors.
    """

    def __init__(self, taps: int = 3, padding_mode: str = "zeros") -> None:
        if not isinstance(taps, int) or taps < 3 or taps % 2 == 0:
            raise ValueError(f"LowPass2d needs an odd number of taps >= 3, got {taps!r}")
        super().__init__(taps, 1, taps // 2, padding_mode)


class SiLULowPass(nn.Module):
    """SiLU followed by :class:`LowPass2d`: one module, so a block's parameter names do not move.

    The anti-aliased backbones' activation at the coarse levels: SiLU is smooth (a ReLU's kink
    is what creates the harmonics), and the low-pass removes what is left above the coarse
    grid's band before the next filter must rotate it.
    """

    def __init__(self, taps: int = 5, padding_mode: str = "zeros") -> None:
        super().__init__()
        self.act = nn.SiLU()
        self.lowpass = LowPass2d(taps, padding_mode)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.lowpass(self.act(x))

    def export(self) -> nn.Module:
        return copy.deepcopy(self).eval()


class BlurPool2d(_BinomialFilter):
    """Anti-aliased x2 down-sampling: binomial low-pass (even ``taps``, default 4: ``[1, 3, 3, 1] / 8``)
    evaluated at stride 2 (Zhang 2019, "Making convolutional networks shift-invariant again").

    Output pixel ``i`` averages the input around ``2 i + 0.5`` px, the centre of the 2x2 cell a
    max pool would read, so on even H, W the sampling grid maps onto itself under rot90 and
    mirrors (exactly equivariant, like :class:`FieldMaxPool2d`). Unlike a 2x2 max it does not pass
    frequencies above the coarse grid's Nyquist limit, which is what keeps 45-degree rotations of
    the coarse levels meaningful. Refuses odd sizes.
    """

    def __init__(self, taps: int = 4, padding_mode: str = "zeros") -> None:
        if not isinstance(taps, int) or taps < 2 or taps % 2:
            raise ValueError(f"BlurPool2d needs an even number of taps >= 2 (centred between pixels), got {taps!r}")
        super().__init__(taps, 2, taps // 2 - 1, padding_mode)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if x.shape[-1] % 2 or x.shape[-2] % 2:
            raise ValueError(f"BlurPool2d needs even H and W, got {tuple(x.shape[-2:])}")
        return super().forward(x)
