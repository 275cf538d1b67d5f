"""Planar rigid augmentation of EAM training samples: the scene turned about the workspace centre and
shifted, image and labels alike (Transporter Networks and Equivariant Transporter train this way).

A sample's scene is moved by ``T(p) = c + R(theta) (p - c) + t`` in the base frame (``c`` the
workspace centre, ``theta`` counter-clockwise seen from above, ``t`` metres): every label
``[x, y, z, yaw]`` becomes ``[T(x, y), z, yaw + theta]`` and the top image (and depth) is resampled
so that pixel ``q`` shows what the original showed at ``T^-1(q)``, through the one pixel / world
mapping of :class:`~lerobot_eam.workspace.Workspace` (its affine map, so a yawed camera is handled
too). A G-CNN is exactly equivariant to its own rotations only; this teaches the angles between them
and, with few demonstrations, the poses the data lack. Outside the original image the resampled one
repeats its border (the table). A sample whose moved labels would leave the workspace (by
``margin_m``) keeps its original pose.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from torch import Tensor

from lerobot_eam.workspace import Workspace

# Moved labels stay this far inside the workspace's edge (a 4 cm cube's half side).
AUGMENT_MARGIN_M = 0.02


def pixel_affine(workspace: Workspace) -> tuple[np.ndarray, np.ndarray]:
    """``(A, b)`` with ``[row, col] = A @ [x, y] + b`` (base frame m -> continuous pixels), read off
    :meth:`Workspace.world_to_pixel` (which is affine) at the centre and one step along each axis."""
    cx, cy = workspace.center_m
    step = 0.25 * min(workspace.size_m)
    p0 = np.array(workspace.world_to_pixel(cx, cy))
    ax = np.array(workspace.world_to_pixel(cx + step, cy)) - p0
    ay = np.array(workspace.world_to_pixel(cx, cy + step)) - p0
    a = np.stack([ax, ay], axis=1) / step
    return a, p0 - a @ np.array([cx, cy])


def move_labels(labels: Tensor, workspace: Workspace, theta_rad: Tensor, shift_m: Tensor) -> Tensor:
    """Labels (B, >=4) ``[x, y, z, yaw, ...]`` (base frame, m, rad) under the moves ``theta_rad`` (B,)
    and ``shift_m`` (B, 2): ``xy -> T(xy)``, ``yaw -> yaw + theta``, the rest unchanged."""
    c = torch.tensor(workspace.center_m, dtype=labels.dtype, device=labels.device)
    cos, sin = torch.cos(theta_rad).to(labels), torch.sin(theta_rad).to(labels)
    d = labels[:, :2] - c
    xy = c + torch.stack([cos * d[:, 0] - sin * d[:, 1], sin * d[:, 0] + cos * d[:, 1]], dim=1) + shift_m.to(labels)
    out = labels.clone()
    out[:, :2] = xy
    out[:, 3] = labels[:, 3] + theta_rad.to(labels)
    return out


def move_images(images: Tensor, workspace: Workspace, theta_rad: Tensor, shift_m: Tensor) -> Tensor:
    """Images (B, C, H, W) of the workspace grid resampled (bilinear) to show each scene moved by
    ``theta_rad`` (B,) and ``shift_m`` (B, 2), see the module docstring."""
    b, _, h, w = images.shape
    if (h, w) != (workspace.height_px, workspace.width_px):
        raise ValueError(f"images of {h}x{w} px do not match the workspace grid {workspace.height_px}x{workspace.width_px}")
    a, off = pixel_affine(workspace)
    a_inv = np.linalg.inv(a)
    dev, dt = images.device, torch.float64
    rows, cols = torch.meshgrid(torch.arange(h, dtype=dt, device=dev), torch.arange(w, dtype=dt, device=dev), indexing="ij")
    q = torch.stack([rows, cols], dim=-1).reshape(-1, 2)  # output pixel centres
    world = (q - torch.as_tensor(off, dtype=dt, device=dev)) @ torch.as_tensor(a_inv.T, dtype=dt, device=dev)
    c = torch.tensor(workspace.center_m, dtype=dt, device=dev)
    # p = T^-1(world) = c + R(-theta) (world - t - c), per sample
    d = world[None] - shift_m.to(dev, dt)[:, None] - c
    cos, sin = torch.cos(theta_rad).to(dev, dt)[:, None], torch.sin(theta_rad).to(dev, dt)[:, None]
    src = c + torch.stack([cos * d[..., 0] + sin * d[..., 1], -sin * d[..., 0] + cos * d[..., 1]], dim=-1)
    pix = src @ torch.as_tensor(a.T, dtype=dt, device=dev) + torch.as_tensor(off, dtype=dt, device=dev)
    return sample_pixels(images, pix[..., 0].reshape(b, h, w), pix[..., 1].reshape(b, h, w))


def sample_pixels(images: Tensor, rows: Tensor, cols: Tensor) -> Tensor:
    """``images`` (B, C, H, W) read (bilinear, the border repeated beyond it) at the continuous pixel
    positions ``rows``, ``cols`` (B, H', W'; integer = pixel centre): a (B, C, H', W') image."""
    h, w = images.shape[-2:]
    # grid_sample (align_corners=False): x along columns, y along rows, both in [-1, 1] over the pixel edges
    grid = torch.stack([(cols + 0.5) / w * 2 - 1, (rows + 0.5) / h * 2 - 1], dim=-1).to(torch.float32)
    return torch.nn.functional.grid_sample(images.float(), grid, mode="bilinear", padding_mode="border",
                                           align_corners=False).to(images.dtype)


def draw_moves(batch_size: int, max_rotation_deg: float, max_shift_m: float, device: torch.device) -> tuple[Tensor, Tensor]:
    """Per-sample moves: ``theta`` uniform in +-``max_rotation_deg`` (rad out) and a shift uniform in
    +-``max_shift_m`` per axis, from torch's global generator (seeded like every LeRobot training)."""
    theta = (torch.rand(batch_size) * 2 - 1) * math.radians(max_rotation_deg)
    shift = (torch.rand(batch_size, 2) * 2 - 1) * max_shift_m
    return theta.to(device), shift.to(device)


def augment(workspace: Workspace, images: Tensor, depth: Tensor | None, labels: list[Tensor],
            max_rotation_deg: float, max_shift_m: float, margin_m: float) -> tuple[Tensor, Tensor | None, list[Tensor]]:
    """One draw of moves for the batch, applied to ``images`` (B, C, H, W), ``depth`` (B, 1, H, W) or
    None and each of ``labels`` (B, >=4); samples whose moved labels would come within ``margin_m``
    of the workspace's edge keep their pose."""
    theta, shift = draw_moves(images.shape[0], max_rotation_deg, max_shift_m, images.device)
    moved = [move_labels(lb.to(torch.float64), workspace, theta, shift) for lb in labels]
    inside = torch.ones(images.shape[0], dtype=torch.bool, device=images.device)
    for m in moved:
        inside &= ((m[:, 0] >= workspace.x_min_m + margin_m) & (m[:, 0] <= workspace.x_max_m - margin_m)
                   & (m[:, 1] >= workspace.y_min_m + margin_m) & (m[:, 1] <= workspace.y_max_m - margin_m))
    theta, shift = torch.where(inside, theta, 0.0), torch.where(inside[:, None], shift, 0.0)
    out_labels = [move_labels(lb, workspace, theta, shift) for lb in labels]
    out_depth = None if depth is None else move_images(depth, workspace, theta, shift)
    return move_images(images, workspace, theta, shift), out_depth, out_labels


def move_discs(images: Tensor, rows: Tensor, cols: Tensor, angle_rad: Tensor, radius_px: float,
               to_rows: Tensor | None = None, to_cols: Tensor | None = None) -> Tensor:
    """Images (B, C, H, W) with the disc of ``radius_px`` about pixel ``(rows, cols)`` (B,) (continuous,
    integer = pixel centre) turned by ``angle_rad`` (B,), counter-clockwise as displayed, about its centre
    (bilinear) and put down centred at ``(to_rows, to_cols)`` (default: where it was); where it was and
    is no longer, the image's per-channel median (the table). The rest is unchanged.

    Place training moves the held object this way: its place is the slot's pose modulo the object's
    symmetry, whatever the object's own yaw and wherever it lies (the expert holds every object
    aligned with its faces), so from few demonstrations the place map must not learn either as a
    cue. The env lays objects out with their bounding circles 4.5 cm apart, so a disc a little wider
    than the held object's circle holds it and the table only.
    """
    b, _, h, w = images.shape
    dev, dt = images.device, torch.float32
    rows, cols = rows.to(dev, dt).view(b, 1, 1), cols.to(dev, dt).view(b, 1, 1)
    to_rows = rows if to_rows is None else to_rows.to(dev, dt).view(b, 1, 1)
    to_cols = cols if to_cols is None else to_cols.to(dev, dt).view(b, 1, 1)
    grid_r = torch.arange(h, dtype=dt, device=dev).view(1, h, 1)
    grid_c = torch.arange(w, dtype=dt, device=dev).view(1, 1, w)
    r, c = grid_r - to_rows, grid_c - to_cols  # offsets from the new centre
    cos, sin = torch.cos(angle_rad).to(dev, dt).view(b, 1, 1), torch.sin(angle_rad).to(dev, dt).view(b, 1, 1)
    # output pixel <- source turned by -angle about the old centre
    moved = sample_pixels(images, rows + cos * r + sin * c, cols - sin * r + cos * c)
    table = images.flatten(2).median(dim=2).values[:, :, None, None].expand_as(images)
    was = ((grid_r - rows) ** 2 + (grid_c - cols) ** 2 <= radius_px * radius_px)[:, None]
    now = (r * r + c * c <= radius_px * radius_px)[:, None]
    return torch.where(now, moved, torch.where(was, table, images))


def free_centres(height_px: int, width_px: int, avoid_rows: Tensor, avoid_cols: Tensor, radius_px: float,
                 tries: int = 32) -> tuple[Tensor, Tensor, Tensor]:
    """Per sample, a random pixel centre (rows, cols) (B,) whose ``radius_px`` disc lies inside the image
    and is at least ``2 radius_px`` from ``(avoid_rows, avoid_cols)`` (the place: the disc then misses
    the slot's object), and whether one was found in ``tries`` draws (B,) bool (else the first draw)."""
    b = avoid_rows.shape[0]
    rr = radius_px + torch.rand(b, tries) * (height_px - 1 - 2 * radius_px)
    cc = radius_px + torch.rand(b, tries) * (width_px - 1 - 2 * radius_px)
    ok = (rr - avoid_rows.float().cpu()[:, None]) ** 2 + (cc - avoid_cols.float().cpu()[:, None]) ** 2 >= (2 * radius_px) ** 2
    first = ok.float().argmax(dim=1)  # the first free draw; draw 0 where none is
    return rr[torch.arange(b), first], cc[torch.arange(b), first], ok.any(dim=1)


def augment_batch(cfg, workspace: Workspace, images: Tensor, depth: Tensor | None,
                  labels: list[Tensor]) -> tuple[Tensor, Tensor | None, list[Tensor]]:
    """:func:`augment` with an :class:`~.configuration_eam.EAMConfig`'s ``augment_rotation_deg`` and
    ``augment_shift_m``; the inputs unchanged when both are 0."""
    if not (cfg.augment_rotation_deg or cfg.augment_shift_m):
        return images, depth, labels
    return augment(workspace, images, depth, labels, cfg.augment_rotation_deg, cfg.augment_shift_m, AUGMENT_MARGIN_M)


__all__ = ["AUGMENT_MARGIN_M", "augment", "augment_batch", "draw_moves", "move_images", "move_labels", "pixel_affine",
           "free_centres", "move_discs", "sample_pixels"]
