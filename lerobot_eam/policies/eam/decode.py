"""Decoding EAM maps: the one place a predicted map becomes a base-frame grasp (x, y, z, yaw).

Maps are ``(H, W)`` / ``(B, C, H, W)`` over the workspace grid (row 0 at the top, integer = pixel
centre); :meth:`lerobot_eam.workspace.Workspace.pixel_to_world` turns pixels into base-frame metres
and applies the camera-yaw compensation (thesis 8.1): with ``camera_yaw_rad = theta`` a map
predicted from the rotated camera is the yaw-0 map rotated by ``-theta``, and decoding with that
workspace undoes it.

The grasp height is decoded at the map's argmax pixel (:func:`peak_cells`): from the depth image
(heights above the table top, m: :func:`grasp_height_from_top`, the expert's rule) or from a learned
height channel in :data:`LEARNED_HEIGHT_UNIT_M` (:func:`decode_height`).
"""

from __future__ import annotations

import math
from typing import Literal

import numpy as np
import torch

from lerobot_eam.envs.configuration import MIN_GRASP_HEIGHT_M
from lerobot_eam.workspace import Workspace

LossKind = Literal["l1_mse", "peak_l1_mse", "softmax_ce"]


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
        v_lo, v0, v_hi = mm[bi, lo, cols], mm[bi, rows, cols], mm[bi, hi, cols]
    else:
        v_lo, v0, v_hi = mm[bi, rows, lo], mm[bi, rows, cols], mm[bi, rows, hi]
    curv = v_lo - 2 * v0 + v_hi
    ok = (idx > 0) & (idx < size - 1) & (curv < 0) & torch.isfinite(v_lo) & torch.isfinite(v_hi)
    offset = torch.where(ok, 0.5 * (v_lo - v_hi) / torch.where(ok, curv, torch.ones_like(curv)), torch.zeros_like(curv))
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


def smooth_logits(logits: torch.Tensor, sigma_px: float, loss: LossKind) -> torch.Tensor:
    """Map logits (B, K, H, W) whose scores (:func:`angle_scores`) are blurred over the grid by a
    Gaussian of ``sigma_px`` pixels, each angle bin on its own; ``sigma_px <= 0`` returns ``logits``.

    Why: the expert grasps anywhere in the middle of an object's grasp region, so a trained map's
    scores form a plateau over that region (a rectangle's is ~5 px long) whose argmax wanders along
    it; the blurred plateau peaks at its centre. A Gaussian peak keeps its vertex (the blur of a
    Gaussian is a wider Gaussian at the same place), and the kernel is symmetric under 90-degree
    turns and flips, so C4 / D4 equivariance of the decoded grasp stays exact. Returned as logits of
    the same kind (log-probabilities for ``softmax_ce``, logits of the blurred sigmoid otherwise),
    so :func:`decode_map`, :func:`decode_grasp` and :func:`peak_cells` decode them unchanged.
    """
    if sigma_px <= 0:
        return logits
    r = max(1, math.ceil(3 * sigma_px))
    x = torch.arange(-r, r + 1, dtype=torch.float64, device=logits.device)
    g = torch.exp(-0.5 * (x / sigma_px) ** 2)
    g = (g / g.sum()).to(torch.float32)
    scores = angle_scores(logits.float(), loss)
    b, k, h, w = scores.shape
    t = scores.reshape(b * k, 1, h, w)
    t = torch.nn.functional.conv2d(t, g.view(1, 1, 1, -1), padding=(0, r))
    t = torch.nn.functional.conv2d(t, g.view(1, 1, -1, 1), padding=(r, 0)).reshape(b, k, h, w)
    tiny = torch.finfo(torch.float32).tiny
    if loss == "softmax_ce":
        return torch.log(t.clamp_min(tiny))
    return torch.logit(t.clamp(tiny, 1 - 1e-7))


def decode_grasp(
    workspace: Workspace,
    scores: torch.Tensor,
    subpixel: bool = False,
    dtype: torch.dtype = torch.float32,
    log_refine: bool = False,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Grasp of each orientation map: (B, K, H, W) scores -> ``(xy (B, 2) m, yaw (B,) rad)``, base frame.

    ``scores`` are non-negative and comparable across bins (:func:`angle_scores`). The argmax over
    (angle, pixel) gives the bin ``b`` and pixel; the pixel is refined on bin ``b``'s map like
    :func:`decode_pixel` (on ``log(scores)`` with ``log_refine``: the paraboloid a softmax-trained
    Gaussian target gives, whose vertex the parabola finds exactly), the angle (for K >= 3) by the centroid of ``v[b-1], v[b], v[b+1]``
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
        peak_map = m[bi, bins][:, None]
        rows, cols = decode_pixel(torch.log(peak_map) if log_refine else peak_map, subpixel=True)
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


def yaw_error_rad(yaw_rad: torch.Tensor, label_rad: torch.Tensor, period_rad: float = math.pi) -> torch.Tensor:
    """|yaw - label| reduced mod the grasp symmetry ``period_rad`` into [0, period / 2], radians."""
    d = torch.remainder(yaw_rad - label_rad, period_rad)
    return torch.minimum(d, period_rad - d)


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
# grasp height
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


