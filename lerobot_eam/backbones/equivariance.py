"""Measuring rotation equivariance of a backbone (used by the tests and benchmarks/bench_equivariance.py).

The error of a map-valued network ``f`` under a rotation ``g`` by ``angle`` is
``||f(g x) - g f(x)|| / ||g f(x) - mean||`` inside a disk of radius 19 px, for band-limited random
RGB images in a soft disk whose rotated versions are sampled analytically (so only the network and
the bilinear resampling of its output contribute).
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn


def analytic_image(batch: int, n: int, seed: int, angle: float, fmax: float = 0.06, radius: float = 28.8):
    """Band-limited random RGB image in a soft disk, sampled at coordinates rotated by ``angle``.

    Sampling the continuous image directly (instead of interpolating the unrotated one) makes
    the rotated input exact, so the measurement only sees the network's error and the output's
    bilinear resampling.
    """
    gen = torch.Generator().manual_seed(seed)
    nf = 12
    k = torch.randn(batch, 3, nf, 2, generator=gen)
    k = k / k.norm(dim=-1, keepdim=True) * (torch.rand(batch, 3, nf, 1, generator=gen) * fmax * 2 * math.pi)
    phase = torch.rand(batch, 3, nf, generator=gen) * 2 * math.pi
    i = torch.arange(n, dtype=torch.float32) - (n - 1) / 2
    row, col = torch.meshgrid(i, i, indexing="ij")
    u, v = col, -row  # u right, v up: positive angles counter-clockwise as displayed
    c, s = math.cos(angle), math.sin(angle)
    u, v = c * u + s * v, -s * u + c * v  # image rotated by +angle: sample at R(-angle) p
    img = torch.cos(k[..., 0, None, None] * u + k[..., 1, None, None] * v + phase[..., None, None]).sum(2) / math.sqrt(
        nf
    )
    return img * ((radius - torch.sqrt(u**2 + v**2)) / 3).clamp(0, 1)


def rotate_bilinear(x: torch.Tensor, angle: float) -> torch.Tensor:
    """Counter-clockwise rotation (as displayed) about the image centre, bilinear, zeros outside."""
    c, s = math.cos(angle), math.sin(angle)
    theta = torch.tensor([[c, -s, 0.0], [s, c, 0.0]], dtype=x.dtype).expand(x.shape[0], 2, 3)
    grid = F.affine_grid(theta, list(x.shape), align_corners=False)
    return F.grid_sample(x, grid, mode="bilinear", padding_mode="zeros", align_corners=False)


def disk_mask(n: int, radius: float) -> torch.Tensor:
    i = torch.arange(n) - (n - 1) / 2
    return torch.sqrt(i[:, None] ** 2 + i[None, :] ** 2) <= radius


def rotation_error(net: nn.Module, angle: float, seed: int, n: int = 64) -> float:
    """||f(g x) - g f(x)|| / ||g f(x) - mean|| inside a disk of radius 19 px (scalar output maps)."""
    net.eval()  # fresh BN (identity) keeps the zero background at zero: no square-border effects
    with torch.no_grad():
        a = net(analytic_image(4, n, seed, angle))
        b = rotate_bilinear(net(analytic_image(4, n, seed, 0.0)), angle)
    m = disk_mask(n, 19.0)
    return ((a - b)[..., m].norm() / (b[..., m] - b[..., m].mean()).norm()).item()


def mean_rotation_error(build, angle: float = math.pi / 4, seeds: int = 8) -> float:
    errs = []
    for s in range(seeds):
        torch.manual_seed(1000 + s)  # each network from its own fixed seed: deterministic measurement
        errs.append(rotation_error(build(), angle, s))
    return sum(errs) / len(errs)
