"""Grasp-angle bins of an orientation action map and how the symmetry groups act on them.

An orientation map has ``K`` channels, one a grasp angle ``phi_b = b * pi / K`` (``b = 0 .. K-1``)
over ``[0, pi)``: a parallel-jaw grasp at ``phi`` and ``phi + pi`` is the same grasp. Angles are
in the *map frame*: counter-clockwise as displayed, like :mod:`.groups`' rotations; the world
yaw <-> map angle conversion is :meth:`lerobot_eam.workspace.Workspace.yaw_to_map_angle`.

Group action on bins. An element ``g = r^k s^f`` (mirror first, then the rotation by
``2 pi k / n``) maps the angle ``phi`` to ``(-1)^f phi + 2 pi k / n`` (the mirror along the width
axis negates display angles), i.e. bin ``b`` to

    g . b = ((-1)^f b + k * 2K / n) mod K,

which needs ``2K / n`` to be a whole number: ``K`` a multiple of ``n / 2`` (of ``n`` for odd ``n``).
A scene transformed by ``g`` must give the map ``out'(g p)[g . b] = out(p)[b]``: moved pixels,
permuted angle axis (:func:`transform_angle_map`). A quarter turn shifts the axis by ``K / 2``.

The equivariant head (:class:`OrientationPool`) reads ``m = 2K / n`` regular fields as
orientations, as equivariant grasp / transport networks do: channel ``h`` of field ``i`` scores
the angle ``h . phi_i`` (the field's base angle ``phi_i = i * pi / K`` moved by ``h``), and bin ``b``
takes the max over every ``(i, h)`` with ``h . phi_i = phi_b``. That pools the fibre pairs ``h`` and
``h r^(n/2)``, which differ by ``pi``: 2 channels a bin for C_n, 4 for D_n. Equivariance follows
from the regular representation: ``(rho(g) v)[h] = v[g^-1 h]`` turns the set of ``(i, h)`` with
``h . phi_i = phi_b`` into the set for ``g^-1 . b``.

Example:
    >>> pool = OrientationPool(from_name("C8"), num_angles=8)
    >>> pool.in_fields, pool.index.shape         # 2 fields of 8 channels -> 8 bins, 2 channels each
    (2, torch.Size([8, 2]))
"""

from __future__ import annotations

import math

import torch
from torch import nn

from .groups import Element, Group
from .layers import EquivariantModule

MAX_ANGLES = 64


def check_num_angles(group: Group | None, num_angles: int) -> None:
    """Raise ``ValueError`` naming the valid choices unless ``num_angles`` bins suit ``group`` (None: plain CNN)."""
    if not isinstance(num_angles, int) or isinstance(num_angles, bool) or not 1 <= num_angles <= MAX_ANGLES:
        raise ValueError(f"num_angles must be an int in [1, {MAX_ANGLES}], got {num_angles!r}")
    if group is None:
        return
    n = group.n
    step = n // 2 if n % 2 == 0 else n
    if (2 * num_angles) % n:
        raise ValueError(
            f"{group.name}'s smallest rotation, {360 / n:g} deg, is not a whole number of {180 / num_angles:g}-deg "
            f"angle bins (num_angles={num_angles} over 180 deg): num_angles must be a multiple of {step} for {group.name} "
            f"(e.g. {step}, {2 * step}, {4 * step})"
        )


def orientation_fields(group: Group, num_angles: int) -> int:
    """Regular fields the head feeds to :class:`OrientationPool`: ``2K / n``."""
    check_num_angles(group, num_angles)
    return 2 * num_angles // group.n


def bin_action(group: Group, g: Element | int, num_angles: int) -> torch.Tensor:
    """(K,) long: ``out[b] = g . b``, the bin the angle of bin ``b`` moves to under ``g``."""
    check_num_angles(group, num_angles)
    k, f = group.element(g) if isinstance(g, int) else g
    b = torch.arange(num_angles)
    shift = (k % group.n) * 2 * num_angles // group.n
    return ((-b if f else b) + shift) % num_angles


def transform_angle_map(x: torch.Tensor, group: Group, g: Element | int) -> torch.Tensor:
    """The map a scene transformed by ``g`` should give: (B, K, H, W) -> ``out'[g . b] = move(out[b])``.

    Only for grid elements (multiples of 90 degrees, mirrors), like :meth:`Group.transform_image`.
    """
    if x.ndim != 4:
        raise ValueError(f"orientation maps are (B, K, H, W), got shape {tuple(x.shape)}")
    act = bin_action(group, g, x.shape[1]).to(x.device)
    out = torch.empty_like(x)
    out[:, act] = x
    return group.transform_image(out, g)


def angle_bin_channels(group: Group, num_angles: int) -> torch.Tensor:
    """(K, 2 or 4) long: the input channels (field-major regular layout) :class:`OrientationPool` pools per bin."""
    m = orientation_fields(group, num_angles)
    members: list[list[int]] = [[] for _ in range(num_angles)]
    for i in range(m):
        for h in range(group.order):
            members[int(bin_action(group, h, num_angles)[i % num_angles])].append(i * group.order + h)
    sizes = {len(c) for c in members}
    if len(sizes) != 1:  # every bin is reached equally often (module docstring); guard the algebra
        raise AssertionError(f"uneven orientation pooling for {group.name}, K={num_angles}: {sorted(sizes)}")
    return torch.tensor(members, dtype=torch.long)


class ChannelGatherMax(nn.Module):
    """Plain-torch export of :class:`OrientationPool`: ``out[:, b] = max_j x[:, index[b, j]]``."""

    def __init__(self, index: torch.Tensor) -> None:
        super().__init__()
        self.register_buffer("index", index.clone(), persistent=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        k, c = self.index.shape
        b, _, h, w = x.shape
        return x[:, self.index.reshape(-1)].reshape(b, k, c, h, w).amax(dim=2)


class OrientationPool(EquivariantModule):
    """``2K / n`` regular fields -> ``K`` grasp-angle channels over [0, pi) (module docstring).

    The output transforms as an orientation map: ``pool(g . x) = transform_angle_map(pool(x), g)``.
    """

    def __init__(self, group: Group, num_angles: int) -> None:
        super().__init__()
        self.group = group
        self.num_angles = num_angles
        self.in_fields = orientation_fields(group, num_angles)
        self.register_buffer("index", angle_bin_channels(group, num_angles), persistent=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        expected = self.in_fields * self.group.order
        if x.ndim != 4 or x.shape[1] != expected:
            raise ValueError(f"OrientationPool expects (B, {expected}, H, W), got {tuple(x.shape)}")
        return ChannelGatherMax.forward(self, x)

    def export(self) -> nn.Module:
        return ChannelGatherMax(self.index).to(self.index.device).eval()

    def extra_repr(self) -> str:
        return f"{self.in_fields}x{self.group.name} -> {self.num_angles} angles of {math.degrees(math.pi / self.num_angles):g} deg"
