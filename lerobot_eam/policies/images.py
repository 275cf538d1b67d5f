"""Input images of this package's policies: LeRobot's float [0, 1] convention, checked."""

from __future__ import annotations

import torch
from torch import Tensor

# Rendering and sensor noise put the bare table a fraction of a millimetre off 0; nothing seen from
# above lies farther below the table top than this, metres.
MAX_BELOW_TABLE_M = 0.002


def unit_float_images(images: Tensor, key: str) -> Tensor:
    """``images`` as float in [0, 1]: float images are checked, uint8 ones read as ``value / 255``.

    Float in [0, 1] is what LeRobot's dataset and ``preprocess_observation`` give; uint8 is
    converted by LeRobot's own rule. Other integer dtypes, NaN / inf and float values outside
    [0, 1] (e.g. a 0..255 float image) raise ``ValueError`` naming ``key``: scaled wrongly they
    would silently give another prediction.
    """
    if images.numel() == 0:
        raise ValueError(f"{key} holds no image (shape {tuple(images.shape)}): pass a batch of at least one observation")
    if images.dtype == torch.uint8:
        return images.to(torch.float32) / 255
    if not images.is_floating_point():
        raise ValueError(f"{key} must be float in [0, 1] or uint8 (read as / 255), got dtype {images.dtype}")
    if not torch.isfinite(images).all():
        raise ValueError(f"{key} contains NaN or inf")
    lo, hi = float(images.min()), float(images.max())
    if lo < 0 or hi > 1:
        raise ValueError(
            f"{key} must be float in [0, 1] (or uint8), got values in [{lo:g}, {hi:g}]; divide a 0..255 "
            "image by 255 (LeRobot's preprocess_observation does this for env images)"
        )
    return images


def metre_depth(depth: Tensor, key: str, max_m: float, unit_hint: str) -> Tensor:
    """``depth`` checked as float heights above the table in metres, at most ``max_m``.

    Raises ``ValueError`` naming ``key`` for integer dtypes, NaN / inf, values above ``max_m``
    (``unit_hint`` says how to get metres: a dataset read in millimetres lands there) and values more
    than :data:`MAX_BELOW_TABLE_M` below the table.
    """
    if not depth.is_floating_point():
        raise ValueError(f"{key} must be float heights above the table in metres, got dtype {depth.dtype}")
    if not torch.isfinite(depth).all():
        raise ValueError(f"{key} contains NaN or inf")
    hi = float(depth.max()) if depth.numel() else 0.0
    if hi > max_m:
        raise ValueError(f"{key} reaches {hi:g}, above {max_m:g} m: {unit_hint}")
    lo = float(depth.min()) if depth.numel() else 0.0
    if lo < -MAX_BELOW_TABLE_M:
        raise ValueError(
            f"{key} goes down to {lo:g} m, below the table top: depth must be heights above the table in metres "
            "(0 on the table, positive on objects), not distances from the camera or negated heights"
        )
    return depth
