"""Planar symmetry groups C_n (rotations) and D_n (rotations and a mirror) acting on images.

Elements are pairs ``(k, f)`` meaning ``g = r^k s^f``: first the mirror ``s`` (if ``f == 1``),
then a counter-clockwise rotation ``r^k`` by ``k * 360 / n`` degrees. On an image tensor
(``..., H, W``, row 0 at the top as displayed):

* ``s`` is ``torch.flip(x, dims=(-1,))``: a mirror along the *width* axis (column ``j`` <- ``W-1-j``,
  i.e. left and right swapped, about the vertical centre line);
* ``r`` for a quarter turn is ``torch.rot90(x, 1, dims=(-2, -1))``, which is counter-clockwise as
  displayed (the top-right corner moves to the top-left).

Because ``s r s = r^-1`` for any mirror, composition is
``(k1, f1) (k2, f2) = (k1 + (-1)^f1 k2 mod n, f1 xor f2)`` and the image action
:meth:`Group.transform_image` is a homomorphism for every element whose angle is a multiple of
90 degrees (tested). Rotations by other angles (C8's 45 degrees) are not grid operations; layers
handle them through a steerable filter basis (see :mod:`lerobot_eam.backbones.layers`).

Regular-representation feature fields carry one channel per group element, field-major:
channel ``field * |G| + element_index``, with ``element_index = f * n + k``.
"""

from __future__ import annotations

import math
import re
from functools import cached_property

import torch

Element = tuple[int, int]

MAX_ROTATIONS = 32
_NAME_RE = re.compile(r"^([CD])(\d+)$")


class Group:
    """The cyclic group C_n or the dihedral group D_n (order n or 2n) acting on the image plane.

    Args:
        n: number of rotations (rotation step ``360 / n`` degrees), 1 <= n <= 32.
        dihedral: include the mirror ``s`` (D_n) or not (C_n).
    """

    def __init__(self, n: int, dihedral: bool = False) -> None:
        if not isinstance(n, int) or not 1 <= n <= MAX_ROTATIONS:
            raise ValueError(f"number of rotations must be an int in [1, {MAX_ROTATIONS}], got {n!r}")
        self.n = n
        self.dihedral = bool(dihedral)
        self.name = f"{'D' if dihedral else 'C'}{n}"

    # -- bookkeeping ------------------------------------------------------------------------
    @property
    def order(self) -> int:
        return self.n * (2 if self.dihedral else 1)

    @cached_property
    def elements(self) -> tuple[Element, ...]:
        """All elements ``(k, f)`` in index order ``index = f * n + k``."""
        return tuple((k, f) for f in range(2 if self.dihedral else 1) for k in range(self.n))

    def index(self, g: Element) -> int:
        k, f = g
        if f not in (0, 1) or (f == 1 and not self.dihedral):
            raise ValueError(f"{g} is not an element of {self.name}")
        return f * self.n + (k % self.n)

    def element(self, i: int) -> Element:
        return self.elements[i]

    def compose(self, a: Element, b: Element) -> Element:
        """The product ``a b`` (apply ``b`` first, then ``a``)."""
        (k1, f1), (k2, f2) = a, b
        return ((k1 + (-k2 if f1 else k2)) % self.n, f1 ^ f2)

    def inverse(self, a: Element) -> Element:
        k, f = a
        # A mirror-rotation r^k s is an involution; a rotation inverts its angle.
        return (k % self.n, 1) if f else ((-k) % self.n, 0)

    @cached_property
    def cayley_table(self) -> torch.Tensor:
        """``table[i, j] = index(e_i e_j)``, a (|G|, |G|) long tensor."""
        els = self.elements
        return torch.tensor([[self.index(self.compose(a, b)) for b in els] for a in els], dtype=torch.long)

    @cached_property
    def left_inverse_table(self) -> torch.Tensor:
        """``table[i, j] = index(e_i^-1 e_j)``: row ``i`` is the regular permutation of element ``i``."""
        els = self.elements
        return torch.tensor(
            [[self.index(self.compose(self.inverse(a), b)) for b in els] for a in els], dtype=torch.long
        )

    def regular_permutation(self, g: Element | int) -> torch.Tensor:
        """Permutation ``p`` of the group axis with ``(rho_reg(g) v)[h] = v[p[h]]``, ``p[h] = index(g^-1 h)``."""
        i = g if isinstance(g, int) else self.index(g)
        return self.left_inverse_table[i]

    # -- geometry ---------------------------------------------------------------------------
    def angle_rad(self, g: Element | int) -> float:
        """Counter-clockwise rotation angle of ``r^k`` (the mirror, if any, is applied before it)."""
        k, _ = self.element(g) if isinstance(g, int) else g
        return 2.0 * math.pi * (k % self.n) / self.n

    @property
    def exact_rotations(self) -> int:
        """How many rotations of this group are grid operations (multiples of 90 deg): 1, 2 or 4."""
        return math.gcd(self.n, 4)

    def split_rotation(self, g: Element | int) -> tuple[int, int]:
        """Split ``r^k`` into ``quarter_turns`` exact 90-degree turns and a ``residual`` of group steps.

        ``angle = quarter_turns * 90 deg + residual * 360 / n deg`` with ``0 <= residual < n / exact_rotations``;
        the residual is nonzero only for rotations that are not multiples of 90 degrees.
        """
        k, _ = self.element(g) if isinstance(g, int) else g
        step = self.n // self.exact_rotations  # group steps per exact rotation
        q, residual = divmod(k % self.n, step)
        return q * (4 // self.exact_rotations), residual

    def is_exact(self, g: Element | int) -> bool:
        """True when ``g`` maps the pixel grid onto itself (multiple of 90 degrees, optionally mirrored)."""
        return self.split_rotation(g)[1] == 0

    @property
    def all_exact(self) -> bool:
        """True for C1, C2, C4, D1, D2, D4: every element is a grid operation."""
        return self.n == self.exact_rotations

    def transform_image(self, x: torch.Tensor, g: Element | int) -> torch.Tensor:
        """Apply ``g`` spatially to the last two axes (scalar fields): ``rot90^q(flip^f(x))``.

        Only for elements that are grid operations (see :meth:`is_exact`); square inputs are
        needed for rotations by +-90 degrees to keep the shape.
        """
        el = self.element(g) if isinstance(g, int) else g
        q, residual = self.split_rotation(el)
        if residual:
            raise ValueError(
                f"{el} of {self.name} rotates by {math.degrees(self.angle_rad(el)):.1f} deg, not a grid operation"
            )
        if el[1]:
            x = torch.flip(x, dims=(-1,))
        return torch.rot90(x, q, dims=(-2, -1)) if q % 4 else x

    def transform_regular(self, x: torch.Tensor, g: Element | int) -> torch.Tensor:
        """Apply ``g`` to a (B, fields*|G|, H, W) regular feature tensor: permute each field's group axis, then move pixels."""
        b, c, h, w = x.shape
        if c % self.order:
            raise ValueError(f"{c} channels are not a whole number of {self.name} regular fields (|G| = {self.order})")
        perm = self.regular_permutation(g).to(x.device)
        x = x.reshape(b, c // self.order, self.order, h, w)[:, :, perm].reshape(b, c, h, w)
        return self.transform_image(x, g)

    # -- misc -------------------------------------------------------------------------------
    def __repr__(self) -> str:
        return f"Group({self.name}, order={self.order})"

    def __eq__(self, other: object) -> bool:
        return isinstance(other, Group) and (self.n, self.dihedral) == (other.n, other.dihedral)

    def __hash__(self) -> int:
        return hash((self.n, self.dihedral))

    @staticmethod
    def from_name(name: str) -> Group:
        """``"C4"``, ``"C8"``, ``"D4"``, ... -> :class:`Group`. Raises ``ValueError`` for anything else."""
        return from_name(name)


def from_name(name: str) -> Group:
    """Parse a group name ``C<n>`` or ``D<n>`` (1 <= n <= 32, case-insensitive) into a :class:`Group`."""
    m = _NAME_RE.match(name.strip().upper()) if isinstance(name, str) else None
    if m is None:
        raise ValueError(
            f"unknown group name {name!r}: expected 'C<n>' (rotations) or 'D<n>' (rotations + mirror), "
            f"e.g. 'C4', 'C8', 'D4', with 1 <= n <= {MAX_ROTATIONS}"
        )
    n = int(m.group(2))
    if not 1 <= n <= MAX_ROTATIONS:
        raise ValueError(f"unsupported group {name!r}: n must be in [1, {MAX_ROTATIONS}]")
    return Group(n, dihedral=m.group(1) == "D")
