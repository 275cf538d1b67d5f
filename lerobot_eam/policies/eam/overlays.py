"""Overlay files of decoded EAM maps: a PNG (input, map, decoded target) and the raw arrays per decode."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from torch import Tensor

from lerobot_eam.workspace import Workspace


def write_overlays(config, workspace: Workspace, images: Tensor, logits: Tensor, targets: Tensor, written: int,
                   prefix: str = "overlay") -> int:
    """Write ``<overlay_dir>/<prefix>_NNNN.png`` and ``.npz`` per batch element; returns the new count written.

    ``images`` (B, 3, H, W) in [0, 1], ``logits`` (B, K, H, W), ``targets`` (B, 4) [x, y, z, yaw] (base
    frame, m, rad), as decoded. Stops at ``config.max_overlays`` files in all (``written`` so far).
    """
    from lerobot_eam.viz import save_map_overlay

    out = Path(config.overlay_dir)
    for b in range(images.shape[0]):
        if written >= config.max_overlays:
            break
        stem = out / f"{prefix}_{written:04d}"
        decoded = tuple(float(v) for v in targets[b, :2])
        yaw = float(targets[b, 3]) if config.predict_yaw else None
        save_map_overlay(stem.with_suffix(".png"), images[b].cpu(), logits[b].cpu(), workspace,
                         decoded_xy=decoded, decoded_yaw_rad=yaw)
        # The raw arrays, so a report can redraw the overlay with the true object from the env's log.
        np.savez_compressed(
            stem.with_suffix(".npz"),
            image=images[b].cpu().numpy().astype(np.float16),
            map=logits[b].cpu().numpy().astype(np.float32),
            decoded_xy=np.asarray(decoded, dtype=np.float64),
            decoded_z_m=np.float64(targets[b, 2]),
            **({} if yaw is None else {"decoded_yaw_rad": np.float64(yaw)}),
        )
        written += 1
    return written
