"""Action maps: targets from grasp points, losses, and decoding maps back to grasp points.

This is the one module that builds training targets and decodes predictions; every pixel <->
world conversion goes through :class:`lerobot_eam.workspace.Workspace` (``pixel_index`` for
targets, ``pixel_to_world`` for decoding, which also applies the camera-yaw compensation).

Frames and units: maps are ``(H, W)`` / ``(B, 1, H, W)`` over the workspace grid, indexed by pixel
``(row, col)`` (row 0 at the top, integer = pixel centre); grasp points are base-frame ``(x, y)`` in
metres.

Target maps (thesis Alg. 1 steps 1-5 and section 7.3), for a target pixel ``(r^, c^)``:

* ``"one_hot"``: 1 at the target pixel, 0 elsewhere.
* ``"gradient"``: 1 at the target pixel; :data:`NEIGHBOUR_VALUE` (0.75) at its adjacent pixels; every
  other pixel ``FAR_SCALE * w`` with ``FAR_SCALE = 0.4`` and (Eq. 7.4)
  ``w = (-L1 - (-L1max)) / (0 - (-L1max)) = 1 - L1 / L1max``, where ``L1`` is the L1 (city-block)
  distance in pixels to the target and ``L1max`` the largest L1 distance from the target to any
  pixel of the grid (so the farthest corner gets 0). "Adjacent" defaults to the 8-neighbourhood
  (the 3x3 block around the target, as adjacency of matrix elements is usually read); the
  4-neighbourhood (L1 == 1) is available via ``neighbourhood=4``. Values outside the
  neighbourhood are < 0.4.

Orientation maps (issue D, thesis 9.2): ``(B, K, H, W)``, channel ``b`` scoring a grasp at the
map angle ``phi_b = b * pi / K`` (:mod:`lerobot_eam.backbones.orientation`; the world yaw <-> map angle
conversion is :meth:`Workspace.yaw_to_map_angle`). The target is the spatial map times an angle
target over the bins (:func:`angle_weights`: ``"linear"``, the two bins around the label's angle
weighted by closeness, or ``"one_hot"``, the nearest bin), at every copy of the angle under the
object's grasp symmetry (a rectangle repeats every pi, a cube every pi / 2). Decoding
(:func:`decode_grasp`) takes the argmax over (angle, pixel), refines the pixel like
:func:`decode_pixel` and the angle by the centroid of the peak bin and its two circular
neighbours, which recovers the label's angle exactly from a ``"linear"`` target.

Grasp height (issue H): a depth policy decodes the height at the map's argmax pixel
(:func:`peak_cells`, the pixel :func:`decode_map` / :func:`decode_grasp` decode): from the depth
image, heights above the table top in metres (:func:`grasp_height_from_top`: the mid height of the
top seen there, the expert's rule), or from a learned height channel (:func:`height_loss` trains it
at the label's pixel, in :data:`LEARNED_HEIGHT_UNIT_M`); :func:`decode_height` does either.

Camera yaw: with ``camera_yaw_rad = theta`` the camera (and a map predicted from its image) shows
the yaw-0 map rotated by ``-theta`` as displayed, i.e. clockwise for positive ``theta``: for
``theta = pi / 2`` the map is ``torch.rot90(map_yaw0, k=-1, dims=(-2, -1))`` (tested). Decoding with
that workspace undoes the rotation.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Literal

import numpy as np
import torch
import torch.nn.functional as F

from .envs.configuration import MIN_GRASP_HEIGHT_M
from .workspace import Workspace

MapKind = Literal["gradient", "one_hot"]
AngleTarget = Literal["linear", "one_hot"]
ANGLE_TARGETS = ("linear", "one_hot")
LossKind = Literal["l1_mse", "peak_l1_mse", "softmax_ce"]

PEAK_VALUE = 1.0
NEIGHBOUR_VALUE = 0.75
FAR_SCALE = 0.4
EDGE_TOLERANCE_M = 1e-6


# ---------------------------------------------------------------------------------------------
# targets
# ---------------------------------------------------------------------------------------------
def maps_from_pixels(
    rows: torch.Tensor | Sequence[int],
    cols: torch.Tensor | Sequence[int],
    height: int,
    width: int,
    kind: MapKind = "gradient",
    neighbourhood: Literal[4, 8] = 8,
    device: torch.device | str | None = None,
) -> torch.Tensor:
    """Target maps for integer target pixels: (B,) rows and cols -> (B, 1, height, width) float32."""
    if kind not in ("gradient", "one_hot"):
        raise ValueError(f"map kind must be 'gradient' or 'one_hot', got {kind!r}")
    if neighbourhood not in (4, 8):
        raise ValueError(f"neighbourhood must be 4 or 8, got {neighbourhood!r}")
    r = torch.as_tensor(rows, dtype=torch.long, device=device).reshape(-1)
    c = torch.as_tensor(cols, dtype=torch.long, device=r.device).reshape(-1)
    if r.shape != c.shape:
        raise ValueError(f"rows and cols must have the same length, got {tuple(r.shape)} and {tuple(c.shape)}")
    if ((r < 0) | (r >= height) | (c < 0) | (c >= width)).any():
        raise ValueError(
            f"target pixels must lie in the {height}x{width} grid, got rows {r.tolist()}, cols {c.tolist()}"
        )
    dr = (torch.arange(height, device=r.device).view(1, height, 1) - r.view(-1, 1, 1)).abs()
    dc = (torch.arange(width, device=r.device).view(1, 1, width) - c.view(-1, 1, 1)).abs()
    l1 = dr + dc
    if kind == "one_hot":
        return (l1 == 0).to(torch.float32).unsqueeze(1)
    l1max = torch.maximum(r, height - 1 - r) + torch.maximum(c, width - 1 - c)
    # clamp: a 1x1 grid has no pixel other than the target.
    far = FAR_SCALE * (1.0 - l1.double() / l1max.clamp(min=1).double().view(-1, 1, 1))
    near = torch.maximum(dr, dc) == 1 if neighbourhood == 8 else l1 == 1
    out = torch.where(near, torch.full_like(far, NEIGHBOUR_VALUE), far)
    out = torch.where(l1 == 0, torch.full_like(far, PEAK_VALUE), out)
    return out.to(torch.float32).unsqueeze(1)


def one_hot_map(workspace: Workspace, x_m: float, y_m: float) -> np.ndarray:
    """(H, W) float32 map: 1 at ``workspace.pixel_index(x, y)``, 0 elsewhere (thesis Alg. 1 steps 1-5)."""
    r, c = workspace.pixel_index(x_m, y_m)
    return maps_from_pixels([r], [c], workspace.height_px, workspace.width_px, "one_hot")[0, 0].numpy()


def gradient_map(workspace: Workspace, x_m: float, y_m: float, neighbourhood: Literal[4, 8] = 8) -> np.ndarray:
    """(H, W) float32 gradient map for base-frame ``(x, y)`` metres (thesis 7.3, see module docstring)."""
    r, c = workspace.pixel_index(x_m, y_m)
    return maps_from_pixels([r], [c], workspace.height_px, workspace.width_px, "gradient", neighbourhood)[0, 0].numpy()


def make_target_maps(
    workspace: Workspace,
    xy: torch.Tensor | np.ndarray | Sequence[Sequence[float]],
    kind: MapKind = "gradient",
    neighbourhood: Literal[4, 8] = 8,
) -> torch.Tensor:
    """Batched targets: base-frame grasp points ``xy`` (B, 2) in metres -> (B, 1, H, W) float32 on ``xy``'s device.

    Points at most :data:`EDGE_TOLERANCE_M` outside the rectangle (float32 rounding of edge points)
    are snapped onto it; farther ones raise :class:`~lerobot_eam.workspace.OutsideWorkspaceError`.
    """
    device = xy.device if isinstance(xy, torch.Tensor) else None
    rows, cols = target_pixels(workspace, xy)
    return maps_from_pixels(rows, cols, workspace.height_px, workspace.width_px, kind, neighbourhood, device=device)


def target_pixels(
    workspace: Workspace, xy: torch.Tensor | np.ndarray | Sequence[Sequence[float]]
) -> tuple[list[int], list[int]]:
    """The pixels (rows, cols) that :func:`make_target_maps` puts the peaks of base-frame points ``xy`` (B, 2) m at."""
    pts = xy.detach().cpu().double().numpy().copy() if isinstance(xy, torch.Tensor) else np.array(xy, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 2:
        raise ValueError(f"xy must have shape (B, 2) (base-frame x, y in metres), got {pts.shape}")
    # float32 actions at the workspace edge land a few 1e-8 m outside it: snap those back
    # (anything farther out still raises in Workspace).
    tol = EDGE_TOLERANCE_M
    for i, (lo, hi) in enumerate([(workspace.x_min_m, workspace.x_max_m), (workspace.y_min_m, workspace.y_max_m)]):
        v = pts[:, i]
        pts[:, i] = np.where((v < lo) & (v >= lo - tol), lo, np.where((v > hi) & (v <= hi + tol), hi, v))
    # Per point through Workspace.pixel_index so rounding and clamping live in one place only.
    pix = [workspace.pixel_index(float(x), float(y)) for x, y in pts]
    return [p[0] for p in pix], [p[1] for p in pix]


def angle_weights(
    map_angle_rad: torch.Tensor | Sequence[float],
    num_angles: int,
    kind: AngleTarget = "linear",
    period_rad: float = math.pi,
) -> torch.Tensor:
    """Angle targets over ``K`` bins: (B,) map angles in radians -> (B, K) float32 on their device.

    ``"linear"``: weight ``max(0, 1 - d / bin)`` with ``d`` the circular distance (mod pi) from the
    bin's angle and ``bin = pi / K``, so the two bins around the angle share 1 and a bin's own
    angle gets 1 alone. ``"one_hot"``: 1 at the nearest bin. ``period_rad`` (pi, or pi / j) adds
    the copies ``angle + i * period_rad``: every grasp of a symmetric object is a target.
    """
    if kind not in ANGLE_TARGETS:
        raise ValueError(f"angle target must be one of {ANGLE_TARGETS}, got {kind!r}")
    copies = round(math.pi / period_rad)
    if copies < 1 or not math.isclose(copies * period_rad, math.pi, rel_tol=1e-9):
        raise ValueError(f"the grasp yaw period must be pi / j for a whole j >= 1, got {period_rad!r} rad")
    phi = torch.as_tensor(map_angle_rad, dtype=torch.float64).reshape(-1)
    bin_rad = math.pi / num_angles
    centres = torch.arange(num_angles, dtype=torch.float64, device=phi.device) * bin_rad
    out = torch.zeros(phi.shape[0], num_angles, dtype=torch.float64, device=phi.device)
    for i in range(copies):
        d = torch.remainder(phi[:, None] + i * period_rad - centres[None], math.pi)
        d = torch.minimum(d, math.pi - d) / bin_rad  # circular distance in bins
        if kind == "linear":
            out = out + (1 - d).clamp(min=0)
        else:
            out = out + F.one_hot(d.argmin(dim=1), num_angles).to(out.dtype)
    return out.clamp(max=1).to(torch.float32)


def make_orientation_targets(
    workspace: Workspace,
    xy: torch.Tensor,
    yaw_rad: torch.Tensor,
    num_angles: int,
    kind: MapKind = "gradient",
    angle_target: AngleTarget = "linear",
    period_rad: float = math.pi,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Orientation targets for base-frame grasps: ``xy`` (B, 2) m, ``yaw_rad`` (B,) base-frame yaw.

    Returns ``(target, peak)``, both (B, K, H, W) on ``xy``'s device: the spatial map
    (:func:`make_target_maps`) times :func:`angle_weights` of the map angle, and the peak block of
    ``"peak_l1_mse"``: the spatial peak block at *every* bin, so the angle profile at the grasp
    pixel weighs as much as the rest of the map (with only the weighted bins there, a map scoring
    every angle high at the grasp pixel would pay for its wrong bins at the rest's tiny weight).
    """
    spatial = make_target_maps(workspace, xy, kind=kind)
    phi = workspace.yaw_to_map_angle(torch.as_tensor(yaw_rad).detach().cpu().double().reshape(-1).numpy())
    w = angle_weights(torch.as_tensor(phi), num_angles, angle_target, period_rad).to(spatial.device)
    if w.shape[0] != spatial.shape[0]:
        raise ValueError(f"got {spatial.shape[0]} grasp points but {w.shape[0]} yaws")
    target = spatial * w[:, :, None, None]
    peak = (spatial > FAR_SCALE).expand_as(target)
    return target, peak


# ---------------------------------------------------------------------------------------------
# losses
# ---------------------------------------------------------------------------------------------
def eam_loss(
    pred_logits: torch.Tensor,
    target: torch.Tensor,
    kind: LossKind = "l1_mse",
    activation: Literal["sigmoid", "identity"] = "sigmoid",
    reduction: Literal["mean", "sum", "none"] = "mean",
    peak: torch.Tensor | None = None,
) -> torch.Tensor:
    """Loss between predicted maps (raw backbone logits) and target maps, both (B, 1 or K, H, W).

    * ``"l1_mse"`` (thesis Eq. 7.7): per sample ``mean|p - t| + mean (p - t)^2`` over pixels, with
      ``p = sigmoid(logits)`` by default. The thesis regresses map values directly; the sigmoid
      keeps predictions in (0, 1), the range of the targets, while the backbone stays a raw-logit
      model shared with ``"softmax_ce"`` (argmax decoding is unaffected: sigmoid is monotone).
      ``activation="identity"`` regresses the raw output instead.
    * ``"peak_l1_mse"``: the same per-pixel ``|p - t| + (p - t)^2``, averaged separately over the
      peak block (pixels whose target exceeds :data:`FAR_SCALE`: the target pixel and its
      neighbours; the one pixel of a one-hot map) and over the rest of the map, and the two means
      summed. In ``"l1_mse"`` the 9 peak pixels of a 64 x 64 gradient map carry 9 / 4096 of the
      loss, so a map can fit the broad ramp and still have its argmax anywhere on a flat top; here
      the peak weighs as much as the whole ramp.
    * ``"softmax_ce"``: image-wide softmax over all H*W pixels and cross-entropy with the target
      normalised to a distribution; with one-hot targets this is Transporter's loss.

    ``reduction``: ``"mean"`` / ``"sum"`` over the batch, or ``"none"`` for (B,) per-sample losses.
    Orientation maps (K channels) are one map over (angle, pixel) for all three; ``peak`` (bool,
    the target's shape) overrides ``"peak_l1_mse"``'s peak block (:func:`make_orientation_targets`).
    """
    if pred_logits.ndim != 4:
        raise ValueError(f"pred_logits must be (B, 1 or K, H, W), got {tuple(pred_logits.shape)}")
    if target.shape != pred_logits.shape:
        raise ValueError(f"target shape {tuple(target.shape)} != pred_logits shape {tuple(pred_logits.shape)}")
    if not torch.isfinite(target).all():
        raise ValueError("target map contains NaN or inf")
    target = target.to(pred_logits.dtype)
    if kind in ("l1_mse", "peak_l1_mse"):
        if activation == "sigmoid":
            p = torch.sigmoid(pred_logits)
        elif activation == "identity":
            p = pred_logits
        else:
            raise ValueError(f"activation must be 'sigmoid' or 'identity', got {activation!r}")
        diff = (p - target).flatten(1)
        if kind == "l1_mse":
            per_sample = diff.abs().mean(1) + diff.pow(2).mean(1)
        else:
            err = diff.abs() + diff.pow(2)
            peak = (target > FAR_SCALE if peak is None else peak).flatten(1).to(err.dtype)
            # clamp: a map may have no peak pixel (all-zero target) or nothing else (a 1x1 grid).
            per_sample = (err * peak).sum(1) / peak.sum(1).clamp(min=1) + (err * (1 - peak)).sum(1) / (
                1 - peak
            ).sum(1).clamp(min=1)
    elif kind == "softmax_ce":
        t = target.flatten(1)
        if (t < 0).any():
            raise ValueError("softmax_ce needs non-negative target maps")
        mass = t.sum(1, keepdim=True)
        if (mass <= 0).any():
            raise ValueError("softmax_ce needs target maps with positive total mass")
        per_sample = -(t / mass * F.log_softmax(pred_logits.flatten(1), dim=1)).sum(1)
    else:
        raise ValueError(f"loss kind must be 'l1_mse', 'peak_l1_mse' or 'softmax_ce', got {kind!r}")
    if reduction == "mean":
        return per_sample.mean()
    if reduction == "sum":
        return per_sample.sum()
    if reduction == "none":
        return per_sample
    raise ValueError(f"reduction must be 'mean', 'sum' or 'none', got {reduction!r}")


# ---------------------------------------------------------------------------------------------
# decoding
# ---------------------------------------------------------------------------------------------
def _as_batched_maps(maps: torch.Tensor | np.ndarray) -> tuple[torch.Tensor, bool]:
    m = torch.as_tensor(maps)
    if m.ndim == 2:
        m, single = m[None], True
    elif m.ndim == 4 and m.shape[1] == 1:
        m, single = m[:, 0], False
    else:
        raise ValueError(f"maps must be (H, W) or (B, 1, H, W), got shape {tuple(m.shape)}")
    if m.shape[0] == 0 or m.shape[1] == 0 or m.shape[2] == 0:
        raise ValueError(f"maps must be non-empty, got shape {tuple(m.shape)}")
    if not m.is_floating_point():
        m = m.float()
    if torch.isnan(m).any():
        raise ValueError("cannot decode a map containing NaN")
    peak = m.flatten(1).amax(1)
    if not torch.isfinite(peak).all():
        raise ValueError("cannot decode a map whose maximum is not finite (+inf, or all -inf)")
    return m, single


def decode_pixel(maps: torch.Tensor | np.ndarray, subpixel: bool = False) -> tuple[torch.Tensor, torch.Tensor]:
    """Peak pixel of each map: (H, W) or (B, 1, H, W) -> ``(rows, cols)``, each (B,) (or 0-d for one (H, W) map).

    Without ``subpixel`` the integer argmax (long; first one on ties). With ``subpixel`` (float64) a
    separable parabola through the peak and its two neighbours along each axis refines it,
    ``offset = 0.5 * (v[-1] - v[+1]) / (v[-1] - 2 v[0] + v[+1])``, limited to +-0.5 px (the peak's own
    cell) and 0 on the grid border or where the curvature is not negative; results stay inside
    ``[-0.5, H - 0.5] x [-0.5, W - 0.5]``. The parabola is exact for log-Gaussian peaks (Gaussian
    logits) and slightly biased towards the pixel centre for Gaussian-valued ones.
    """
    m, single = _as_batched_maps(maps)
    b, h, w = m.shape
    flat = m.reshape(b, -1).argmax(1)
    rows, cols = flat // w, flat % w
    if subpixel:
        rows, cols = _refine(m, rows, cols, axis=1), _refine(m, rows, cols, axis=2)
    if single:
        return rows[0], cols[0]
    return rows, cols


def _refine(m: torch.Tensor, rows: torch.Tensor, cols: torch.Tensor, axis: int) -> torch.Tensor:
    b, h, w = m.shape
    size = h if axis == 1 else w
    idx = rows if axis == 1 else cols
    lo, hi = (idx - 1).clamp(min=0), (idx + 1).clamp(max=size - 1)
    bi = torch.arange(b, device=m.device)
    mm = m.double()
    if axis == 1:
        vm, v0, vp = mm[bi, lo, cols], mm[bi, rows, cols], mm[bi, hi, cols]
    else:
        vm, v0, vp = mm[bi, rows, lo], mm[bi, rows, cols], mm[bi, rows, hi]
    curv = vm - 2 * v0 + vp
    ok = (idx > 0) & (idx < size - 1) & (curv < 0) & torch.isfinite(vm) & torch.isfinite(vp)
    offset = torch.where(ok, 0.5 * (vm - vp) / torch.where(ok, curv, torch.ones_like(curv)), torch.zeros_like(curv))
    return idx.double() + offset.clamp(-0.5, 0.5)


def decode_map(
    workspace: Workspace,
    maps: torch.Tensor | np.ndarray,
    subpixel: bool = False,
    dtype: torch.dtype = torch.float32,
) -> torch.Tensor:
    """Grasp point of each map in the base frame: (B, 1, H, W) -> (B, 2) ``(x, y)`` metres, (H, W) -> (2,).

    argmax (optionally sub-pixel refined, see :func:`decode_pixel`) -> ``workspace.pixel_to_world``,
    which applies the camera-yaw compensation. The result is on the maps' device in ``dtype``.
    Raises ``ValueError`` for NaN maps or maps whose size differs from the workspace grid.
    """
    m, single = _as_batched_maps(maps)
    if tuple(m.shape[1:]) != (workspace.height_px, workspace.width_px):
        raise ValueError(
            f"map size {tuple(m.shape[1:])} does not match the workspace grid "
            f"({workspace.height_px}, {workspace.width_px})"
        )
    rows, cols = decode_pixel(m[:, None], subpixel=subpixel)
    x, y = workspace.pixel_to_world(rows.cpu().double().numpy(), cols.cpu().double().numpy())
    out = torch.as_tensor(np.stack([x, y], axis=-1), dtype=dtype, device=m.device)
    return out[0] if single else out


def angle_scores(logits: torch.Tensor, loss: LossKind) -> torch.Tensor:
    """What a loss trains the map logits towards, comparable across bins: sigmoid, or softmax for CE.

    The angle refinement of :func:`decode_grasp` weighs bins by these scores; for ``softmax_ce``
    the per-pixel ``exp(logit - max)`` is the image-wide softmax up to one constant.
    """
    if loss == "softmax_ce":
        return torch.exp(logits - logits.flatten(1).amax(1)[:, None, None, None])
    return torch.sigmoid(logits)


def decode_grasp(
    workspace: Workspace,
    scores: torch.Tensor,
    subpixel: bool = False,
    dtype: torch.dtype = torch.float32,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Grasp of each orientation map: (B, K, H, W) scores -> ``(xy (B, 2) m, yaw (B,) rad)``, base frame.

    ``scores`` are non-negative and comparable across bins (:func:`angle_scores`). The argmax over
    (angle, pixel) gives the bin ``b`` and pixel; the pixel is refined on bin ``b``'s map like
    :func:`decode_pixel`, the angle (for K >= 3) by the centroid of ``v[b-1], v[b], v[b+1]``
    (circular) minus their minimum, ``offset = (v[b+1] - v[b-1]) / sum``, within +-0.5 bin:
    exact for the ``"linear"`` angle target. The map angle ``(b + offset) * pi / K`` goes to the
    base-frame yaw in [-pi/2, pi/2) through :meth:`Workspace.map_angle_to_yaw`.
    """
    if scores.ndim != 4:
        raise ValueError(f"orientation maps must be (B, K, H, W), got shape {tuple(scores.shape)}")
    b, k, h, w = scores.shape
    if (h, w) != (workspace.height_px, workspace.width_px):
        raise ValueError(f"map size {(h, w)} does not match the workspace grid ({workspace.height_px}, {workspace.width_px})")
    m = scores.float() if not scores.is_floating_point() else scores
    bins, r0, c0 = peak_cells(m)
    pix = r0 * w + c0
    bi = torch.arange(b, device=m.device)
    if subpixel:  # on the peak bin's map, whose argmax is the peak pixel
        rows, cols = decode_pixel(m[bi, bins][:, None], subpixel=True)
    else:
        rows, cols = pix // w, pix % w
    x, y = workspace.pixel_to_world(rows.cpu().double().numpy(), cols.cpu().double().numpy())
    offset = torch.zeros(b, dtype=torch.float64, device=m.device)
    if k >= 3:
        fibre = m[bi, :, r0, c0].double()  # (B, K) at the peak pixel
        v = torch.stack([fibre[bi, (bins - 1) % k], fibre[bi, bins], fibre[bi, (bins + 1) % k]], dim=1)
        v = v - v.amin(dim=1, keepdim=True)
        total = v.sum(1)
        offset = torch.where(total > 0, (v[:, 2] - v[:, 0]) / total.clamp(min=1e-30), offset).clamp(-0.5, 0.5)
    phi = ((bins.double() + offset) * math.pi / k).cpu().numpy()
    yaw = torch.as_tensor(workspace.map_angle_to_yaw(phi), dtype=dtype, device=m.device)
    xy = torch.as_tensor(np.stack([x, y], axis=-1), dtype=dtype, device=m.device)
    return xy, yaw


def peak_cells(maps: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The argmax cell of each map over (channel, pixel): (B, C, H, W) -> ``(channels, rows, cols)``, each (B,) long.

    The first maximum on ties, like :func:`decode_pixel`; a monotone activation (sigmoid,
    :func:`angle_scores`) leaves it unchanged, so on raw logits it is the pixel that
    :func:`decode_map` / :func:`decode_grasp` decode (before their sub-pixel refinement).
    """
    if maps.ndim != 4:
        raise ValueError(f"maps must be (B, C, H, W), got shape {tuple(maps.shape)}")
    m = maps.float() if not maps.is_floating_point() else maps
    _as_batched_maps(m.amax(1, keepdim=True))  # NaN / inf checks
    _, _, h, w = m.shape
    flat = m.reshape(m.shape[0], -1).argmax(1)
    pix = flat % (h * w)
    return flat // (h * w), pix // w, pix % w


# ---------------------------------------------------------------------------------------------
# grasp height (issue H)
# ---------------------------------------------------------------------------------------------
HEIGHT_SOURCES = ("depth", "learned")
# The learned height channel holds heights in decimetres: the 1-5 cm grasp heights are 0.1-0.5,
# the scale of the map logits its head shares the features with.
LEARNED_HEIGHT_UNIT_M = 0.1


def values_at_pixels(images: torch.Tensor, rows: torch.Tensor, cols: torch.Tensor) -> torch.Tensor:
    """``images[b, 0, rows[b], cols[b]]``: (B, 1, H, W) and integer (B,) rows / cols -> (B,), same dtype."""
    if images.ndim != 4 or images.shape[1] != 1:
        raise ValueError(f"expected one channel per image, (B, 1, H, W), got shape {tuple(images.shape)}")
    bi = torch.arange(images.shape[0], device=images.device)
    return images[bi, 0, rows.to(images.device).long(), cols.to(images.device).long()]


def grasp_height_from_top(top_height_m: torch.Tensor) -> torch.Tensor:
    """Grasp height (TCP z above the table top, m) of a box whose top is ``top_height_m`` above the table.

    A top-down camera sees only the top, so for an object standing on the table its mid height is
    half of it; never below the table clearance. The expert's rule
    (:func:`lerobot_eam.envs.configuration.grasp_height_for`), element-wise.
    """
    return (torch.as_tensor(top_height_m) / 2).clamp(min=MIN_GRASP_HEIGHT_M)


def decode_height(
    source: str,
    rows: torch.Tensor,
    cols: torch.Tensor,
    depth_m: torch.Tensor | None = None,
    height_map: torch.Tensor | None = None,
) -> torch.Tensor:
    """Grasp heights (B,), base-frame z above the table top, metres, at the chosen pixels ``(rows, cols)``.

    ``source="depth"``: :func:`grasp_height_from_top` of ``depth_m`` (B, 1, H, W), the top camera's
    heights above the table (m), at the pixel. ``"learned"``: the backbone's height channel
    ``height_map`` (B, 1, H, W, in units of :data:`LEARNED_HEIGHT_UNIT_M`) at the pixel, never
    below the table clearance.
    """
    if source == "depth":
        if depth_m is None:
            raise ValueError("height source 'depth' needs the depth image")
        return grasp_height_from_top(values_at_pixels(depth_m, rows, cols))
    if source == "learned":
        if height_map is None:
            raise ValueError("height source 'learned' needs the backbone's height channel")
        return (values_at_pixels(height_map, rows, cols) * LEARNED_HEIGHT_UNIT_M).clamp(min=MIN_GRASP_HEIGHT_M)
    raise ValueError(f"height source must be one of {HEIGHT_SOURCES}, got {source!r}")


def height_loss(
    height_map: torch.Tensor,
    workspace: Workspace,
    xy: torch.Tensor,
    z_m: torch.Tensor,
    valid: torch.Tensor,
) -> torch.Tensor:
    """L1 loss of the learned height channel at the labels' pixels, in :data:`LEARNED_HEIGHT_UNIT_M`.

    ``height_map`` (B, 1, H, W); ``xy`` (B, 2) base-frame grasp points and ``z_m`` (B,) their grasp
    heights, metres; ``valid`` (B,) bool: the samples whose ``z_m`` is a grasp height (0 when none is).
    The label pixel is :meth:`Workspace.pixel_index`'s, the pixel a target map peaks at
    (:func:`make_target_maps`).
    """
    rows, cols = target_pixels(workspace, xy)
    pred = values_at_pixels(height_map, torch.as_tensor(rows), torch.as_tensor(cols))
    err = (pred - z_m.to(pred) / LEARNED_HEIGHT_UNIT_M).abs() * valid.to(pred)
    return err.sum() / valid.sum().clamp(min=1)
