"""Rectification: a calibrated camera's images warped onto the workspace grid the action map is defined on.

EAM's maps, the G-CNNs' equivariance and the decoder all assume the thesis' Assumption 1: pixel
(row, col) of the input *is* a table position (:class:`~lerobot_eam.workspace.Workspace`). A
:class:`Rectifier` turns the image of any calibrated camera (:class:`~lerobot_eam.camera_model.CameraModel`:
tilted, off-centre, with lens distortion) into that grid: each grid cell takes the colour of the
image pixel its centre projects to (bilinear), and the camera's z-depth into the height above the
table of the point that pixel shows (nearest pixel, so no height is invented at object edges).

The plane: a grid cell is projected from the height ``plane_z_m`` above the table, so whatever lies
in that plane is rectified exactly onto its orthographic position, and a point ``dz`` above or below
it lands ``dz * tan(view angle)`` away from it (0.7 for a 34 deg view). The policy's default plane is
the nominal object's top (twice the grasp height): the top face, all the orthographic camera sees of
a box, lands where that camera shows it (measured: its centroid within 0.12 px), and the near side
faces, which only the tilted camera sees, appear beside it towards the camera (darker: lit from
above). The table (and a lower object's top) shifts by its height below the plane times that
tangent, the same in every episode from one camera pose.

Used by the EAM policy (``--policy.calibration``, every image it reads) and by ``python -m
datasets_gen label`` (the rectified images it writes), so both warp the same way.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor

from lerobot_eam.camera_model import CALIBRATE_COMMAND, CalibrationError, CameraModel
from lerobot_eam.workspace import Workspace


class Rectifier:
    """Warps ``camera``'s images (its size) onto ``workspace``'s grid (see the module docstring).

    Args:
        camera: the calibrated camera (base frame), for images of ``camera.width_px`` x ``camera.height_px``.
        workspace: the grid: the map's rectangle in the base frame, its size in cells and camera yaw.
        plane_z_m: the height above the table top the grid cells are projected from, m.
    """

    def __init__(self, camera: CameraModel, workspace: Workspace, plane_z_m: float) -> None:
        self.camera, self.workspace, self.plane_z_m = camera, workspace, float(plane_z_m)
        map_u, map_v = camera.workspace_remap(workspace, self.plane_z_m)
        w, h = camera.width_px, camera.height_px
        # grid_sample with align_corners=True puts -1 / +1 on the first / last pixel centres.
        grid = np.stack([2 * map_u / max(w - 1, 1) - 1, 2 * map_v / max(h - 1, 1) - 1], axis=-1)
        self._grid = torch.from_numpy(grid.astype(np.float32))[None]  # (1, rows, cols, 2)
        # Depth: the nearest pixel of each cell and that pixel's ray, so a z-depth d there is the
        # base-frame point position + d * ray, whose z is the height.
        iu = np.clip(np.rint(map_u), 0, w - 1).astype(np.int64)
        iv = np.clip(np.rint(map_v), 0, h - 1).astype(np.int64)
        rays = camera.rays(np.stack([iu, iv], axis=-1).astype(np.float64))
        self._index = torch.from_numpy((iv * w + iu).ravel())
        self._ray_z = torch.from_numpy(rays[..., 2].astype(np.float32))
        self._camera_z_m = float(camera.position_m[2])
        self._on_device: dict[tuple, tuple[Tensor, Tensor, Tensor]] = {}

    @property
    def grid_shape(self) -> tuple[int, int]:
        """(rows, cols) of the rectified images: the workspace grid."""
        return self.workspace.height_px, self.workspace.width_px

    def _tensors(self, device: torch.device, dtype: torch.dtype) -> tuple[Tensor, Tensor, Tensor]:
        key = (device, dtype)
        if key not in self._on_device:
            self._on_device[key] = (self._grid.to(device, dtype), self._index.to(device), self._ray_z.to(device, dtype))
        return self._on_device[key]

    def check_size(self, width_px: int, height_px: int, what: str) -> None:
        """Raise :class:`CalibrationError` naming the flags unless ``what`` is the calibration's size."""
        if (width_px, height_px) != (self.camera.width_px, self.camera.height_px):
            raise CalibrationError(
                f"{what} is {width_px}x{height_px} px but the calibration (--policy.calibration) is for "
                f"{self.camera.width_px}x{self.camera.height_px} px images: record and evaluate at the calibration's "
                f"size (--env.image_size={self.camera.width_px}), or calibrate at {width_px} px "
                f"(`{CALIBRATE_COMMAND} --render --env.image_size={width_px} ... --out calibration.json`; a real camera: "
                f"`--image <a {width_px}x{height_px} photo>`)"
            )

    def image(self, images: Tensor, what: str = "the image") -> Tensor:
        """(B, C, H, W) or (C, H, W) camera images, float (any range) or uint8 (read as value / 255)
        -> float (B, C, rows, cols) on the workspace grid, bilinear; cells outside the image take the
        nearest border pixel."""
        if images.dtype == torch.uint8:
            images = images.float() / 255.0
        if images.ndim == 3:
            images = images[None]
        if images.ndim != 4 or not images.is_floating_point():
            raise ValueError(f"{what} must be (B, C, H, W) float or uint8, got {tuple(images.shape)} {images.dtype}")
        self.check_size(images.shape[-1], images.shape[-2], what)
        grid, _, _ = self._tensors(images.device, images.dtype)
        return F.grid_sample(images, grid.expand(images.shape[0], -1, -1, -1), mode="bilinear",
                             padding_mode="border", align_corners=True)

    def heights(self, depth_m: Tensor, what: str = "the depth image") -> Tensor:
        """(B, 1, H, W), (1, H, W) or (H, W) float z-depth, m (along the optical axis) -> (B, 1, rows, cols)
        heights above the table top, m, of the points the grid cells see (nearest pixel)."""
        if not depth_m.is_floating_point():
            raise ValueError(f"{what} must be float z-depth in metres, got dtype {depth_m.dtype}")
        if depth_m.ndim == 2:
            depth_m = depth_m[None]
        if depth_m.ndim == 3:
            depth_m = depth_m[None]
        if depth_m.ndim != 4 or depth_m.shape[1] != 1:
            raise ValueError(f"{what} must be (B, 1, H, W) z-depth, got {tuple(depth_m.shape)}")
        self.check_size(depth_m.shape[-1], depth_m.shape[-2], what)
        _, index, ray_z = self._tensors(depth_m.device, depth_m.dtype)
        d = depth_m.flatten(1)[:, index].reshape(depth_m.shape[0], 1, *self.grid_shape)
        return self._camera_z_m + d * ray_z

    def image_np(self, image: np.ndarray) -> np.ndarray:
        """One (H, W, C) uint8 image -> the (rows, cols, C) uint8 rectified image (rounded)."""
        t = torch.from_numpy(np.ascontiguousarray(image)).permute(2, 0, 1)
        out = self.image(t)[0].permute(1, 2, 0).numpy()
        return np.clip(np.rint(out * 255.0), 0, 255).astype(np.uint8)

    def heights_np(self, depth_m: np.ndarray) -> np.ndarray:
        """One (H, W) or (H, W, 1) z-depth image, m -> (rows, cols, 1) float32 heights above the table, m."""
        d = np.asarray(depth_m, dtype=np.float32)
        d = d[..., 0] if d.ndim == 3 else d
        return self.heights(torch.from_numpy(d))[0].permute(1, 2, 0).numpy()


__all__ = ["Rectifier"]
