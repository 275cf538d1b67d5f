"""EAM training targets and losses: grasp labels -> target maps, and the loss between maps.

Frames and units: maps are ``(H, W)`` / ``(B, C, H, W)`` over the workspace grid, indexed by pixel
``(row, col)`` (row 0 at the top, integer = pixel centre); grasp points are base-frame ``(x, y)`` in
metres. Every pixel <-> world conversion goes through :class:`lerobot_eam.workspace.Workspace`;
decoding a map back to a grasp lives in :mod:`lerobot_eam.policies.eam.decode`.

Target maps (thesis Alg. 1 steps 1-5 and section 7.3), for a target pixel ``(r^, c^)``:

* ``"one_hot"``: 1 at the target pixel, 0 elsewhere.
* ``"gradient"``: 1 at the target pixel; :data:`NEIGHBOUR_VALUE` (0.75) at its 8 (or 4) adjacent
  pixels; every other pixel ``FAR_SCALE * (1 - L1 / L1max)`` (Eq. 7.4), ``L1`` the city-block
  distance in pixels to the target and ``L1max`` the largest one on the grid.
* ``"gaussian"``: ``exp(-d^2 / (2 sigma^2))`` with ``d`` the distance in pixels from each pixel
  centre to the label's *continuous* pixel position (not its cell's centre), ``sigma`` =
  ``sigma_px``. The map holds where inside its cell the label lies, so a decoder can recover it
  to a fraction of a pixel: with ``softmax_ce`` the optimal logits are ``-d^2 / (2 sigma^2)`` plus
  a constant, a paraboloid whose vertex :func:`~lerobot_eam.policies.eam.decode.decode_pixel`
  finds exactly.

Orientation maps: ``(B, K, H, W)``, channel ``b`` scoring a grasp at the map angle
``phi_b = b * pi / K`` (:mod:`lerobot_eam.backbones.orientation`; world yaw <-> map angle is
:meth:`Workspace.yaw_to_map_angle`). The target is the spatial map times an angle target over the
bins (:func:`angle_weights`) at every copy of the angle under the object's grasp symmetry.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Literal

import numpy as np
import torch
import torch.nn.functional as F

from lerobot_eam.workspace import Workspace

from .decode import LEARNED_HEIGHT_UNIT_M, LossKind, values_at_pixels

MapKind = Literal["gradient", "one_hot", "gaussian"]
MAP_KINDS = ("gradient", "one_hot", "gaussian")
AngleTarget = Literal["linear", "one_hot"]
ANGLE_TARGETS = ("linear", "one_hot")

PEAK_VALUE = 1.0
NEIGHBOUR_VALUE = 0.75
FAR_SCALE = 0.4
EDGE_TOLERANCE_M = 1e-6
# Width of the "gaussian" target, pixels: its 3x3 peak block holds ~80 % of the mass.
DEFAULT_SIGMA_PX = 1.0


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
        raise ValueError(f"integer-pixel map kind must be 'gradient' or 'one_hot', got {kind!r}")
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


def gaussian_maps(
    rows_px: np.ndarray | Sequence[float],
    cols_px: np.ndarray | Sequence[float],
    height: int,
    width: int,
    sigma_px: float = DEFAULT_SIGMA_PX,
    device: torch.device | str | None = None,
) -> torch.Tensor:
    """Gaussian targets at continuous pixel positions: (B,) rows and cols (px) -> (B, 1, height, width) float32, peak 1."""
    if not (math.isfinite(sigma_px) and sigma_px > 0):
        raise ValueError(f"the gaussian target's sigma must be a positive number of pixels, got {sigma_px!r}")
    r = torch.as_tensor(np.asarray(rows_px, dtype=np.float64), device=device).reshape(-1, 1, 1)
    c = torch.as_tensor(np.asarray(cols_px, dtype=np.float64), device=r.device).reshape(-1, 1, 1)
    if r.shape != c.shape:
        raise ValueError(f"rows and cols must have the same length, got {r.shape[0]} and {c.shape[0]}")
    d2 = (torch.arange(height, device=r.device, dtype=torch.float64).view(1, height, 1) - r) ** 2 + (
        torch.arange(width, device=r.device, dtype=torch.float64).view(1, 1, width) - c
    ) ** 2
    return torch.exp(-d2 / (2 * sigma_px**2)).to(torch.float32).unsqueeze(1)


def make_target_maps(
    workspace: Workspace,
    xy: torch.Tensor | np.ndarray | Sequence[Sequence[float]],
    kind: MapKind = "gradient",
    neighbourhood: Literal[4, 8] = 8,
    sigma_px: float = DEFAULT_SIGMA_PX,
) -> torch.Tensor:
    """Batched targets: base-frame grasp points ``xy`` (B, 2) in metres -> (B, 1, H, W) float32 on ``xy``'s device.

    Points at most :data:`EDGE_TOLERANCE_M` outside the rectangle (float32 rounding of edge points)
    are snapped onto it; farther ones raise :class:`~lerobot_eam.workspace.OutsideWorkspaceError`.
    ``sigma_px`` is the width of the ``"gaussian"`` target (pixels); the other kinds ignore it.
    """
    device = xy.device if isinstance(xy, torch.Tensor) else None
    if kind == "gaussian":
        pts = _snapped_points(workspace, xy)
        rows, cols = workspace.world_to_pixel(pts[:, 0], pts[:, 1])
        return gaussian_maps(rows, cols, workspace.height_px, workspace.width_px, sigma_px, device=device)
    rows, cols = target_pixels(workspace, xy)
    return maps_from_pixels(rows, cols, workspace.height_px, workspace.width_px, kind, neighbourhood, device=device)


def target_pixels(
    workspace: Workspace, xy: torch.Tensor | np.ndarray | Sequence[Sequence[float]]
) -> tuple[list[int], list[int]]:
    """The pixels (rows, cols) that :func:`make_target_maps` puts the peaks of base-frame points ``xy`` (B, 2) m at."""
    pts = _snapped_points(workspace, xy)
    # Per point through Workspace.pixel_index so rounding and clamping live in one place only.
    pix = [workspace.pixel_index(float(x), float(y)) for x, y in pts]
    return [p[0] for p in pix], [p[1] for p in pix]


def _snapped_points(workspace: Workspace, xy: torch.Tensor | np.ndarray | Sequence[Sequence[float]]) -> np.ndarray:
    """``xy`` as a (B, 2) float64 array, points within :data:`EDGE_TOLERANCE_M` outside the rectangle snapped onto it."""
    pts = xy.detach().cpu().double().numpy().copy() if isinstance(xy, torch.Tensor) else np.array(xy, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 2:
        raise ValueError(f"xy must have shape (B, 2) (base-frame x, y in metres), got {pts.shape}")
    # float32 actions at the workspace edge land a few 1e-8 m outside it: snap those back
    # (anything farther out still raises in Workspace).
    tol = EDGE_TOLERANCE_M
    for i, (lo, hi) in enumerate([(workspace.x_min_m, workspace.x_max_m), (workspace.y_min_m, workspace.y_max_m)]):
        v = pts[:, i]
        pts[:, i] = np.where((v < lo) & (v >= lo - tol), lo, np.where((v > hi) & (v <= hi + tol), hi, v))
    return pts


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
    sigma_px: float = DEFAULT_SIGMA_PX,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Orientation targets for base-frame grasps: ``xy`` (B, 2) m, ``yaw_rad`` (B,) base-frame yaw.

    Returns ``(target, peak)``, both (B, K, H, W) on ``xy``'s device: the spatial map
    (:func:`make_target_maps`) times :func:`angle_weights` of the map angle, and the peak block of
    ``"peak_l1_mse"``: the spatial peak block at *every* bin, so the angle profile at the grasp
    pixel weighs as much as the rest of the map (with only the weighted bins there, a map scoring
    every angle high at the grasp pixel would pay for its wrong bins at the rest's tiny weight).
    """
    spatial = make_target_maps(workspace, xy, kind=kind, sigma_px=sigma_px)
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


def prior_logit(workspace, map_type: str, loss: str, num_angles: int | None = None, angle_target: str = "linear",
                period_rad: float = math.pi, sigma_px: float = DEFAULT_SIGMA_PX) -> float:
    """Logit of the best flat map: ``logit(mean target value)`` of a grasp at the workspace centre.

    With ``num_angles`` the mean is over the (angle, pixel) target of a yaw-0 grasp. For
    ``softmax_ce`` a flat map's level does not matter (softmax is shift invariant): 0.
    """
    if loss == "softmax_ce":
        return 0.0
    p = float(make_target_maps(workspace, [workspace.center_m], kind=map_type, sigma_px=sigma_px).mean())
    if num_angles is not None:
        p *= float(angle_weights([0.0], num_angles, angle_target, period_rad).mean())
    return math.log(p / (1 - p))
