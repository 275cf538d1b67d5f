"""Input images of this package's policies: LeRobot's float [0, 1] convention, checked."""

from __future__ import annotations

import torch
from torch import Tensor


def unit_float_images(images: Tensor, key: str) -> Tensor:
    """``images`` as float in [0, 1]: float images are checked, uint8 ones read as ``value / 255``.

    Float in [0, 1] is what LeRobot's dataset and ``preprocess_observation`` give; uint8 is
    converted by LeRobot's own rule. Other integer dtypes, NaN / inf and float values outside
    [0, 1] (e.g. a 0..255 float image) raise ``ValueError`` naming ``key``: scaled wrongly they
    would silently give another prediction.
    """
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
