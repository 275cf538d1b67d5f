"""The pick-conditioned place map of EAM pick-and-place (Transporter / Equivariant Transporter style).

Frames and units: maps and feature maps are ``(B, C, H, W)`` over the workspace grid (row 0 at the
top, integer = pixel centre, as :mod:`lerobot_eam.workspace`); angles are *map angles*, radians,
counter-clockwise as displayed, 0 along image up (:meth:`Workspace.yaw_to_map_angle`); the place
map has the pick map's ``K`` bins, bin ``b`` at the map angle ``phi_b = b * pi / K``.

The place network (:func:`make_place_backbone`, a second UNet of the pick backbone's kind) maps the
primitive's top image to ``2 * D`` scalar feature channels, *key* and *query*, and without depth one
more, the learned place height. The query features around the pick pixel ``p`` form the held
object's kernel: bin ``b``'s kernel is what the gripper carries when it is turned to ``phi_b``,

    kernel_b(u) = query(p + R(phi_pick - phi_b) u),     u in a ``crop x crop`` pixel window,

(the pick point's neighbourhood turned by the gripper's rotation from the pick angle to ``phi_b``;
bilinear sampling, :func:`pick_kernels`), averaged with its half turn, since a parallel-jaw pick
angle is only defined mod pi (the held objects are symmetric under a half turn). The place logits are the key features correlated with
each kernel, ``logit[b, x] = sum_u key(x + u) . kernel_b(u) / sqrt(D crop^2)`` (:func:`correlate`): bin
``b``'s map scores where the carried object fits when held at ``phi_b``. They are an orientation map
like the pick map and decode through the same decoder (:mod:`.decode`).

Equivariance: with a C_n / D_n backbone the features are invariant scalar fields (group-pooled), so a
scene turned by a grid element ``g`` (with the pick turned alike) gives key, query and kernels turned
by ``g``, and the place map transforms exactly like the pick map
(:func:`~lerobot_eam.backbones.orientation.transform_angle_map`: pixels moved, bins shifted by
``K / 2`` per quarter turn, negated by a mirror), up to float rounding of the sampling positions.

Regular fields (``place_fields="regular"``, Equivariant Transporter's design; a C_n / D_n backbone
with even ``n``). Group pooling keeps only what is invariant at each pixel, so a small object's
orientation survives only in the shape of its blob. Instead key and query are ``D`` *regular* fields
(``D |G|`` channels, field-major as :mod:`lerobot_eam.backbones.groups`): ``Q(x)[h]``, one channel per
group element ``h``, with ``(g . Q)(x)[h] = Q(g^-1 x)[g^-1 h]``. Turning the kernel by
``beta_b = phi_b - phi_pick`` then turns its orientation channels too. For a group rotation
``g = r^j`` (``j = beta_b n / 2 pi`` whole) that is exact: ``kernel_b(u)[h] = query(p + R(-beta_b) u)[r^-j h]``
(:meth:`Group.regular_permutation`). ``beta_b`` is in general no group angle (the pick angle is
continuous; C8's steps are 45 deg, its bins 22.5 deg apart), so the channels are shifted by the two
neighbouring group rotations and mixed linearly,

    S_j = (1 - t) P(r^floor(j)) + t P(r^(floor(j) + 1)),     t = j - floor(j) in [0, 1),

(``P(g)`` the regular permutation of ``g``): the fibre over the circle of rotations is interpolated
like the window over the plane. ``S_j`` is continuous in ``j``, equals ``P(r^j)`` at whole ``j``, and
commutes with every ``P(r^k)`` (shifts along the same axis), and a mirror ``s`` turns it into
``S_-j`` (``P(s) P(r^j) P(s) = P(r^-j)``, both halves of a D_n field shift by ``+j`` in their own
rotation index under ``r^j h``, the mirror maps one half onto the other reversed), so a quarter turn
or a mirror of the scene still moves the whole place map exactly: the sum over ``(u, h)`` of
``key . kernel`` only relabels its terms. The half-turn mean turns the channels by ``r^(n/2)``, a
group element for even ``n`` (exact; an odd ``n`` has no half turn, and :func:`check_pick_place_values`
refuses it). A plain ``unet`` has no orientation channels: ``regular`` is refused there.

Direct maps (``place_fields="direct"``): no key, query or correlation. The place network is a
second network of the pick backbone's kind, with the pick map's own head (``K`` angle maps, the
learned height last without depth). It reads the top image and one more channel that marks the
pick: a Gaussian of 1 px around the pick pixel (:func:`pick_marker`). That says *which* object is
held; *how* it is held is the pick map's convention: the expert grasps every object aligned with
its faces, so the place angle is the target's orientation (mod the held object's symmetry), read by
the backbone's angle channels exactly as the pick angle is read. The marker is an invariant scalar
field, so with a C_n / D_n backbone the place map moves like the pick map, exactly at quarter turns.
"""

from __future__ import annotations

import math

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn

from lerobot_eam.backbones import EAMBackbone, Group, GroupConv, GroupPool, from_name, make_backbone
from lerobot_eam.workspace import Workspace

# What the key and query features are (module docstring): group-pooled scalars or regular fields.
PLACE_FIELDS = ("scalar", "regular", "direct")
# Largest disc about the pick that place training turns and moves, metres: the env keeps other objects' bounding
# circles MIN_OBJECT_GAP_M + FINGER_CLEARANCE_M (4.5 cm) beyond the held one's (<= 4.8 cm).
MAX_HELD_RADIUS_M = 0.09
# Width of the pick marker of direct place maps, pixels (the pick map's Gaussian target's).
PICK_MARKER_SIGMA_PX = 1.0


class RegularPlaceHead(nn.Module):
    """``2 D`` regular fields (a 1x1 group conv: key, query) and, with ``height_channel``, one invariant scalar last."""

    def __init__(self, group: Group, in_fields: int, feature_dim: int, height_channel: bool) -> None:
        super().__init__()
        self.fields = GroupConv(in_fields, 2 * feature_dim, group, kernel_size=1, bias=True)
        self.height = nn.Sequential(GroupPool(group, "max"), nn.Conv2d(in_fields, 1, 1)) if height_channel else None

    def forward(self, x: Tensor) -> Tensor:
        out = self.fields(x)
        return out if self.height is None else torch.cat([out, self.height(x)], dim=1)


def place_height_conv(net: EAMBackbone) -> nn.Conv2d:
    """The 1x1 conv whose last output channel is the place network's learned height."""
    head = net.head
    if net.height_channel:  # a direct place map: the pick backbone's own height head
        return net.height_head if isinstance(net.height_head, nn.Conv2d) else net.height_head[-1]
    if isinstance(head, RegularPlaceHead):
        return head.height[-1]
    return head if isinstance(head, nn.Conv2d) else head[-1]


def make_place_backbone(name: str, in_channels: int, feature_dim: int, height_channel: bool, fields: str = "scalar",
                        num_angles: int | None = None, **kwargs) -> EAMBackbone:
    """The place network: a UNet like the pick backbone whose head gives ``2 * feature_dim`` (+1) feature maps.

    ``fields="scalar"``: channels ``[0, D)`` are the key, ``[D, 2D)`` the query features, and with
    ``height_channel`` the last one the learned place height in
    :data:`~lerobot_eam.policies.eam.decode.LEARNED_HEIGHT_UNIT_M`; a G-CNN's head pools the group axis
    first (invariant scalars: they turn with the scene like an image). ``fields="regular"`` (G-CNN
    only): ``[0, D |G|)`` key and ``[D |G|, 2 D |G|)`` query regular fields (module docstring), the
    height channel still an invariant scalar. ``fields="direct"``: the pick backbone with ``num_angles``
    angle maps (and the height last), reading ``in_channels`` + 1 channels (the pick marker last).
    ``kwargs`` are :func:`~lerobot_eam.backbones.make_backbone`'s.
    """
    if fields not in PLACE_FIELDS:
        raise ValueError(f"place fields must be one of {PLACE_FIELDS}, got {fields!r}")
    if fields == "direct":
        if num_angles is None:
            raise ValueError("direct place maps are orientation maps: give num_angles")
        return make_backbone(name, in_channels=in_channels + 1, num_angles=num_angles, height_channel=height_channel, **kwargs)
    net = make_backbone(name, in_channels=in_channels, num_angles=None, **kwargs)
    if fields == "regular":
        if net.group is None:
            raise ValueError(f"regular place fields need a G-CNN backbone (C_n / D_n), got {name!r}")
        net.head = RegularPlaceHead(net.group, net.widths[0], feature_dim, height_channel)
        return net
    out = 2 * feature_dim + int(height_channel)
    conv = nn.Conv2d(net.widths[0], out, kernel_size=1)
    net.head = conv if net.group is None else nn.Sequential(GroupPool(net.group, "max"), conv)
    return net


def pick_pixels(workspace: Workspace, pick_xy_yaw: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """Picks (B, >= 3) [x, y, ..., yaw] (base frame, m, rad; yaw last) -> continuous (rows, cols) px and map angles, rad.

    Each output is (B,) float64 on the picks' device; points just outside the workspace are not
    clamped (the kernel samples zeros beyond the border, as the padding does).
    """
    p = pick_xy_yaw.detach().double().cpu().numpy()
    rows, cols = workspace.world_to_pixel(np.clip(p[:, 0], workspace.x_min_m, workspace.x_max_m),
                                          np.clip(p[:, 1], workspace.y_min_m, workspace.y_max_m))
    phi = workspace.yaw_to_map_angle(p[:, -1])
    dev = pick_xy_yaw.device
    return (torch.as_tensor(np.asarray(rows), device=dev), torch.as_tensor(np.asarray(cols), device=dev),
            torch.as_tensor(np.asarray(phi), device=dev))


def pick_marker(rows: Tensor, cols: Tensor, height_px: int, width_px: int) -> Tensor:
    """(B, 1, H, W) float64: a unit-peak Gaussian of :data:`PICK_MARKER_SIGMA_PX` at each pick's continuous pixel."""
    r = torch.arange(height_px, dtype=torch.float64, device=rows.device)[None, :, None]
    c = torch.arange(width_px, dtype=torch.float64, device=rows.device)[None, None, :]
    d2 = (r - rows.double()[:, None, None]) ** 2 + (c - cols.double()[:, None, None]) ** 2
    return torch.exp(-d2 / (2 * PICK_MARKER_SIGMA_PX**2))[:, None]


def pick_kernels(query: Tensor, rows: Tensor, cols: Tensor, pick_angle: Tensor, num_angles: int, crop: int,
                 group: Group | None = None) -> Tensor:
    """The held object's kernels: (B, D, H, W) query features -> (B, K, D, crop, crop) (module docstring).

    ``rows`` / ``cols`` (B,): the pick point, continuous pixels; ``pick_angle`` (B,): its map angle,
    rad. Bin ``b``'s kernel samples ``query`` bilinearly at ``p + R(pick_angle - b pi / K) u`` for the
    integer offsets ``u`` of a ``crop x crop`` window centred on ``p`` (``crop`` odd), zeros outside
    the image, averaged with its half turn (``u -> -u``): the pick angle is defined mod pi. With a
    ``group`` the ``D`` channels are regular fields of it and each kernel's orientation channels are
    shifted too, by ``S_j`` for the turn ``j = (b pi / K - pick_angle) n / 2 pi`` group steps, and
    by ``r^(n/2)`` for the half turn (:func:`shift_orientations`, module docstring).
    """
    if crop < 1 or crop % 2 == 0:
        raise ValueError(f"the place crop must be an odd number of pixels, got {crop!r}")
    b, d, h, w = query.shape
    dt = torch.float64
    half = crop // 2
    off = torch.arange(-half, half + 1, dtype=dt, device=query.device)
    dr, dc = torch.meshgrid(off, off, indexing="ij")  # (crop, crop) row and column offsets, px
    bins = torch.arange(num_angles, dtype=dt, device=query.device) * (math.pi / num_angles)
    alpha = pick_angle.to(query.device, dt)[:, None] - bins[None]  # (B, K): the gripper's turn, CCW as displayed
    c, s = torch.cos(alpha)[..., None, None], torch.sin(alpha)[..., None, None]
    # A CCW turn by alpha as displayed (x right = col, y up = -row): row' = c dr - s dc, col' = s dr + c dc.
    r = rows.to(query.device, dt)[:, None, None, None] + c * dr - s * dc
    q = cols.to(query.device, dt)[:, None, None, None] + s * dr + c * dc
    # grid_sample's normalised coordinates (align_corners=False): pixel centre i -> (2 i + 1) / n - 1.
    grid = torch.stack([(2 * q + 1) / w - 1, (2 * r + 1) / h - 1], dim=-1)  # (B, K, crop, crop, 2) as (x, y)
    grid = grid.reshape(b, num_angles * crop, crop, 2).to(query.dtype)
    k = F.grid_sample(query, grid, mode="bilinear", padding_mode="zeros", align_corners=False)  # (B, D, K*crop, crop)
    k = k.reshape(b, d, num_angles, crop, crop).transpose(1, 2)
    if group is not None:
        steps = -alpha * (group.n / (2 * math.pi))  # the kernel's turn phi_b - phi_pick, in group rotations
        k = shift_orientations(k, group, steps)
        # The half turn below is r^(n/2) on the channels too: exact, a group element for even n.
        return (k + shift_orientations(k.flip(-2, -1), group, torch.full_like(steps, group.n / 2))) / 2
    # A parallel-jaw pick angle is only defined mod pi, and turning it by pi turns the window by pi:
    # the mean of the window and its half turn (u -> -u, both axes flipped) is the same for either.
    return (k + k.flip(-2, -1)) / 2


def rotation_permutations(group: Group, dtype: torch.dtype, device: torch.device) -> Tensor:
    """(n, |G|, |G|): ``P[j] @ v = (rho_reg(r^j) v)``, i.e. ``P[j, h, h'] = [h' == index(r^-j h)]``, one per rotation."""
    perms = torch.stack([group.regular_permutation((j, 0)) for j in range(group.n)])  # (n, |G|)
    return F.one_hot(perms, group.order).to(device=device, dtype=dtype)


def shift_orientations(k: Tensor, group: Group, steps: Tensor) -> Tensor:
    """Turn the orientation channels of regular-field kernels (B, K, D |G|, c, c) by ``steps`` (B, K) group rotations.

    ``out[.., f, h] = sum_h' S[h, h'] k[.., f, h']`` with ``S = (1 - t) P[j0] + t P[j0 + 1]``,
    ``j0 = floor(steps)``, ``t = steps - j0`` (:func:`rotation_permutations`; module docstring): the
    regular action of ``r^steps`` for whole ``steps``, linear interpolation between the two
    neighbouring rotations otherwise. Mixes channels only, never pixels.
    """
    b, nk, c, h, w = k.shape
    if c % group.order:
        raise ValueError(f"{c} kernel channels are not a whole number of {group.name} regular fields (|G| = {group.order})")
    j0 = torch.floor(steps)
    t = (steps - j0).to(k.dtype)[..., None, None]
    j0 = j0.long() % group.n
    perms = rotation_permutations(group, k.dtype, k.device)
    mix = (1 - t) * perms[j0] + t * perms[(j0 + 1) % group.n]  # (B, K, |G|, |G|)
    fields = k.reshape(b, nk, c // group.order, group.order, h, w)
    return torch.einsum("bkgh,bkfhuv->bkfguv", mix, fields).reshape(b, nk, c, h, w)


def correlate(key: Tensor, kernels: Tensor) -> Tensor:
    """Place logits: (B, D, H, W) key features and (B, K, D, c, c) kernels -> (B, K, H, W).

    ``out[b, k, x] = sum_u key[b, :, x + u] . kernels[b, k, :, u] / sqrt(D c^2)`` (cross-correlation,
    zero padding, per sample). The scale is scaled dot-product attention's: the initial logits are
    O(1) whatever the crop and feature sizes. (Dividing by ``D c^2``, a mean, starts them so flat that
    on a synthetic scene 15 Adam steps lowered the place loss 9.4 -> 8.3 instead of 11.4 -> 4.0.)
    """
    b, d, h, w = key.shape
    _, k, _, c, _ = kernels.shape
    out = F.conv2d(key.reshape(1, b * d, h, w), kernels.reshape(b * k, d, c, c), padding=c // 2, groups=b)
    return out.reshape(b, k, h, w) / math.sqrt(d * c * c)


def place_outputs(features: Tensor, rows: Tensor, cols: Tensor, pick_angle: Tensor, num_angles: int, crop: int,
                  feature_dim: int, group: Group | None = None) -> tuple[Tensor, Tensor | None]:
    """The place network's output (B, 2D (+1), H, W) and the picks -> place logits (B, K, H, W) and height (B, 1, H, W) or None.

    With ``group`` (``place_fields="regular"``) the key and query are ``D`` regular fields each,
    ``D |G|`` channels, and the correlation's scale is ``sqrt(D |G| crop^2)``.
    """
    d = feature_dim * (1 if group is None else group.order)
    key, query = features[:, :d], features[:, d : 2 * d]
    height = features[:, 2 * d :] if features.shape[1] > 2 * d else None
    return correlate(key, pick_kernels(query, rows, cols, pick_angle, num_angles, crop, group)), height


def place_height_from_depth(surface_m: Tensor, pick_z_m: Tensor, clearance_m: float) -> Tensor:
    """Release height (TCP z above the table top, m) for a held object onto a surface ``surface_m`` high.

    The object was picked standing on the table, so the TCP holds it ``pick_z_m`` above its bottom;
    released at ``surface + pick_z + clearance`` its bottom is ``clearance`` above the surface (the top
    the depth image shows at the place pixel: the table, a target patch, or the cube to stack on).
    """
    return surface_m + pick_z_m + clearance_m


def check_pick_place_values(cfg) -> None:
    """Refuse ``EAMConfig`` pick-and-place settings that cannot work, naming the flag (``pick_place=true`` only)."""
    if not cfg.predict_yaw:
        raise ValueError("policy.pick_place=true places at a decoded yaw: it needs --policy.predict_yaw=true")
    if cfg.replan != "once":
        raise ValueError("policy.pick_place=true re-plans at every pick and place by itself: leave --policy.replan=once")
    if not (isinstance(cfg.place_crop_px, int) and cfg.place_crop_px >= 3 and cfg.place_crop_px % 2):
        raise ValueError(f"policy.place_crop_px must be an odd number of pixels >= 3 (e.g. 17), got {cfg.place_crop_px!r}")
    if not (isinstance(cfg.place_feature_dim, int) and cfg.place_feature_dim >= 1):
        raise ValueError(f"policy.place_feature_dim must be an int >= 1, got {cfg.place_feature_dim!r}")
    if cfg.place_fields not in PLACE_FIELDS:
        raise ValueError(f"policy.place_fields must be one of {PLACE_FIELDS}, got {cfg.place_fields!r}")
    if cfg.place_fields == "regular" and cfg.backbone == "unet":
        raise ValueError("policy.place_fields=regular correlates a G-CNN's regular fields (one orientation channel per "
                         "group element); a plain unet has none: use --policy.backbone=C8 (C4, D4, ...) or "
                         "--policy.place_fields=scalar")
    if cfg.place_fields == "regular" and from_name(cfg.backbone).n % 2:
        raise ValueError(f"policy.place_fields=regular averages each kernel with its half turn (a parallel-jaw pick "
                         f"is defined mod 180 deg), which {cfg.backbone} does not contain: use an even n (C4, C8, D4, "
                         "...) or --policy.place_fields=scalar")
    if not (math.isfinite(cfg.place_held_radius_m) and 0 <= cfg.place_held_radius_m <= MAX_HELD_RADIUS_M):
        raise ValueError(f"policy.place_held_radius_m must be metres in [0, {MAX_HELD_RADIUS_M}] (0: off; about the held "
                         f"object's bounding radius plus a margin, e.g. 0.055), got {cfg.place_held_radius_m!r}")
    if cfg.place_held_move and not cfg.place_held_radius_m:
        raise ValueError("policy.place_held_move=true moves the held object's disc: give its radius, e.g. "
                         "--policy.place_held_radius_m=0.055")
    for name in ("place_loss_weight", "place_clearance_m"):
        if not (math.isfinite(getattr(cfg, name)) and getattr(cfg, name) >= 0):
            raise ValueError(f"policy.{name} must be finite and >= 0, got {getattr(cfg, name)!r}")
    if not 0 < cfg.holding_gripper_min < cfg.holding_gripper_max <= 1:
        raise ValueError("policy.holding_gripper_min / _max must satisfy 0 < min < max <= 1 (gripper 0 open .. 1 "
                         f"closed), got {cfg.holding_gripper_min!r}, {cfg.holding_gripper_max!r}")
