"""The filter bases of the G-CNN convs in :mod:`lerobot_eam.backbones.layers`.

For an output field, the filter used by the channel of element ``h`` is ``h`` applied spatially to
the field's base filter (and, for group convs, to its group axis), so
``conv(g.x, h.psi) = g.conv(x, g^-1 h.psi)`` gives equivariance. The base filter is one of:

* Groups whose rotations are all multiples of 90 degrees (C1, C2, C4, D1, D2, D4) use free
  ``k x k`` filters transformed with ``torch.rot90`` / ``torch.flip``: a pure permutation of filter
  taps, so the layers are exactly equivariant (up to float summation order, ~1e-7 relative) on
  square inputs with 'same' zero padding.
* Other groups (C8's 45 degrees, C3, C6, ...) use a *steerable* basis: each filter is a linear
  combination of Gaussian rings times circular harmonics, ``exp(-(|p| - rho)^2 / 2 sigma^2) *
  {cos, sin}(m phi)`` inside the disk ``|p| <= (k-1)/2 + 0.5``, ``rho = 0..(k-1)/2`` px,
  ``sigma = 0.6`` px, ``m <= rho + 1`` (``m = 0`` only at the centre): 6 functions for 3x3, 13 for 5x5. A rotated filter is the same continuous
  function evaluated at rotated coordinates, so any angle is computed analytically rather than
  by interpolating taps; the band limit keeps the sampled functions close to their continuous
  versions, which is what makes the 45-degree rotation meaningful on a 3x3 grid. This was chosen
  over bilinear interpolation of free filters because interpolation low-passes the rotated
  filters (rotated and unrotated copies would differ in smoothness, a systematic error), and
  because rotations then compose exactly (45 + 45 = 90 by construction). To keep the 90-degree
  subgroup exact, an element rotating by ``q * 90 + residual`` is built as ``rot90^q`` of the
  basis rotated analytically by the residual only; hence C8's 90-degree rotations are exactly
  equivariant and only the 45-degree ones are approximate (the input's own rotation is not a grid
  operation anyway). Mirrors in D_n with n not in {1, 2, 4} are evaluated analytically as well
  (equal to the grid flip up to float64 rounding). A shallow C8 stack (lift, ReLU, group conv) is
  close to equivariant at 45 degrees and far closer than plain convs with the same channels
  (``tests/test_backbones.py`` asserts the bound); every further ReLU adds frequencies that a 3x3
  grid cannot rotate, so the error of deep stacks grows unless the features are low-passed (see
  :mod:`lerobot_eam.backbones.antialias` and :mod:`lerobot_eam.backbones.unet`).

:func:`resolve_basis` picks between them (``"auto"``: free where the group allows it).
"""

from __future__ import annotations

import math
from typing import Literal

import torch

from .groups import Group

# How a conv's base filters are parametrised: "free" k x k taps, the "steerable" basis, or "auto".
FilterBasis = Literal["auto", "free", "steerable"]

# Width (standard deviation) of the Gaussian rings of the steerable basis, pixels.
RING_SIGMA_PX = 0.6


def _basis_spec(kernel_size: int) -> list[tuple[float, int, str]]:
    """(ring radius px, frequency m, 'cos' | 'sin') for every basis function."""
    spec: list[tuple[float, int, str]] = [(0.0, 0, "cos")]
    for rho in range(1, (kernel_size - 1) // 2 + 1):
        spec.append((float(rho), 0, "cos"))
        for m in range(1, rho + 2):
            spec += [(float(rho), m, "cos"), (float(rho), m, "sin")]
    return spec


def _sample_basis_raw(kernel_size: int, angle_rad: float, mirror: bool) -> torch.Tensor:
    """Unnormalised basis functions evaluated at ``g^-1 p`` for ``g = r_angle s^mirror``, float64 (nb, k, k)."""
    c = (kernel_size - 1) / 2
    idx = torch.arange(kernel_size, dtype=torch.float64)
    # Cartesian filter coordinates with u to the right and v up, so that positive angles are
    # counter-clockwise as displayed, like torch.rot90(k=1).
    v, u = torch.meshgrid(c - idx, idx - c, indexing="ij")
    cos_a, sin_a = math.cos(angle_rad), math.sin(angle_rad)
    u, v = cos_a * u + sin_a * v, -sin_a * u + cos_a * v  # R(-angle) p
    if mirror:
        u = -u  # s = mirror along the width axis (torch.flip(dims=(-1,)))
    radius = torch.sqrt(u * u + v * v)
    phi = torch.atan2(v, u)
    inside = radius <= c + 0.5 + 1e-9
    out = []
    for rho, m, kind in _basis_spec(kernel_size):
        ring = torch.exp(-((radius - rho) ** 2) / (2 * RING_SIGMA_PX**2))
        if m == 0:
            harmonic = torch.ones_like(phi)
        else:
            harmonic = torch.cos(m * phi) if kind == "cos" else torch.sin(m * phi)
            # The angle is undefined at the centre; a continuous m > 0 harmonic vanishes there.
            harmonic = torch.where(radius < 1e-9, torch.zeros_like(phi), harmonic)
        out.append(torch.where(inside, ring * harmonic, torch.zeros_like(phi)))
    return torch.stack(out)


def steerable_basis(kernel_size: int, angle_rad: float = 0.0, mirror: bool = False) -> torch.Tensor:
    """The steerable filter basis transformed by ``r_angle s^mirror``, shape (nb, k, k), float64.

    Each function has unit L2 norm in the canonical orientation; transformed versions reuse the
    same constants (so they are exactly the transformed continuous functions, sampled). A
    rotation by ``pi / 2`` agrees with ``torch.rot90(basis, 1, (-2, -1))`` and ``mirror=True`` with
    ``torch.flip(basis, (-1,))`` up to float64 rounding.
    """
    check_kernel_size(kernel_size)
    norms = _sample_basis_raw(kernel_size, 0.0, False).flatten(1).norm(dim=1)
    return _sample_basis_raw(kernel_size, angle_rad, mirror) / norms[:, None, None]


def group_filter_basis(group: Group, kernel_size: int) -> torch.Tensor:
    """Basis transformed by each group element, (|G|, nb, k, k) float32.

    Element ``(k, f)`` rotating by ``q * 90 deg + residual`` is ``rot90^q`` of the basis transformed
    analytically by ``r_residual s^f``, so the 90-degree rotations relate exactly (bitwise) by
    ``torch.rot90``.
    """
    out = []
    for g in group.elements:
        q, residual = group.split_rotation(g)
        b = steerable_basis(kernel_size, 2 * math.pi * residual / group.n, mirror=bool(g[1]))
        out.append(torch.rot90(b.float(), q, dims=(-2, -1)))
    return torch.stack(out).contiguous()


def check_kernel_size(kernel_size: int) -> None:
    """Refuse a kernel size other than an odd positive int (the convs pad to 'same' size)."""
    if not isinstance(kernel_size, int) or kernel_size < 1 or kernel_size % 2 == 0:
        raise ValueError(f"kernel_size must be an odd positive int (3, 5, ...) for 'same' padding, got {kernel_size!r}")


def resolve_basis(group: Group, basis: FilterBasis) -> str:
    """The basis a conv of ``group`` uses, ``"free"`` or ``"steerable"``: ``"auto"`` is free exactly
    when every rotation of the group is a multiple of 90 degrees; free filters for other groups are refused."""
    if basis == "auto":
        return "free" if group.all_exact else "steerable"
    if basis == "free" and not group.all_exact:
        raise ValueError(f"free filters need all rotations of {group.name} to be multiples of 90 deg; use 'steerable'")
    if basis not in ("free", "steerable"):
        raise ValueError(f"basis must be 'auto', 'free' or 'steerable', got {basis!r}")
    return basis
