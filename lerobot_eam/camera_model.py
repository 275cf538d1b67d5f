"""A calibrated pinhole camera in the robot base frame: projection, de-projection onto the table,
the table-to-image homography, the rectification map onto the workspace grid, and
``calibration.json``, the file that carries it.

Conventions:

* base frame: the robot base (x forward, y left, z up, metres); the table top is the plane z = 0.
* camera frame: OpenCV's, x to the image right, y to the image bottom, z along the optical axis.
  A base-frame point ``p`` is ``R @ p + t`` in the camera frame (:attr:`CameraModel.rotation`,
  :attr:`CameraModel.translation_m`).
* pixels: ``(u, v)`` = (column, row), integer coordinates at pixel *centres*, so an image ``W``
  pixels wide spans u in [-0.5, W - 0.5]: OpenCV's convention and :mod:`lerobot_eam.workspace`'s.
* lens distortion: OpenCV's radial-tangential model on normalised coordinates,
  ``(k1, k2, p1, p2, k3)``.
* depth: z-depth, the distance along the optical axis in metres (what RealSense-type RGB-D
  cameras and MuJoCo's depth renders report), not the range along each pixel's ray.

A calibration holds for images of one size (:attr:`CameraModel.width_px` x
:attr:`CameraModel.height_px`); :func:`load_calibration` refuses another size instead of guessing.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from lerobot_eam.workspace import Workspace

CALIBRATION_FORMAT = "lerobot_eam.calibration/1"
DISTORTION_NAMES = ("k1", "k2", "p1", "p2", "k3")
CALIBRATE_COMMAND = "python -m lerobot_eam.calibrate"
_UNDISTORT_ITERATIONS = 50


class CalibrationError(ValueError):
    """A calibration is missing, unreadable, of another image size, or not good enough; the message
    names the problem and the fix."""


@dataclass(frozen=True)
class CameraModel:
    """A pinhole camera with lens distortion, posed in the robot base frame.

    Attributes:
        width_px, height_px: the size of the images the intrinsics are for, pixels.
        camera_matrix: 3x3 intrinsics ``[[fx, 0, cx], [0, fy, cy], [0, 0, 1]]``, pixels.
        distortion: ``(k1, k2, p1, p2, k3)``, OpenCV's order; all zero for an ideal lens.
        rotation: 3x3 rotation from the base frame to the camera frame.
        translation_m: the base origin in the camera frame, metres (``x_cam = R x_base + t``).
    """

    width_px: int
    height_px: int
    camera_matrix: np.ndarray
    distortion: np.ndarray = field(default_factory=lambda: np.zeros(5))
    rotation: np.ndarray = field(default_factory=lambda: np.eye(3))
    translation_m: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def __post_init__(self) -> None:
        for name, shape in (("camera_matrix", (3, 3)), ("distortion", (len(DISTORTION_NAMES),)), ("rotation", (3, 3)), ("translation_m", (3,))):
            value = np.asarray(getattr(self, name), dtype=np.float64)
            if value.shape != shape or not np.all(np.isfinite(value)):
                raise CalibrationError(f"camera {name} must be {shape} finite numbers, got {value.tolist()}")
            object.__setattr__(self, name, value)
        if self.width_px < 1 or self.height_px < 1:
            raise CalibrationError(f"camera image size must be positive, got {self.width_px}x{self.height_px}")
        if not np.allclose(self.rotation @ self.rotation.T, np.eye(3), atol=1e-6) or np.linalg.det(self.rotation) < 0:
            raise CalibrationError(f"camera rotation is not a rotation matrix: {self.rotation.tolist()}")
        if self.camera_matrix[0, 0] <= 0 or self.camera_matrix[1, 1] <= 0:
            raise CalibrationError(f"camera focal lengths must be positive, got {self.camera_matrix.tolist()}")

    # -- construction ---------------------------------------------------------------------------
    @classmethod
    def from_pose(cls, position_m, camera_axes_in_base, fov_deg: float, width_px: int, height_px: int,
                  distortion=(0.0, 0.0, 0.0, 0.0, 0.0)) -> CameraModel:
        """An ideal-centred camera at ``position_m`` (base frame) whose OpenCV axes are the columns of
        ``camera_axes_in_base``, with vertical field of view ``fov_deg`` and square pixels (the
        principal point at the image centre, ``((W - 1) / 2, (H - 1) / 2)``)."""
        axes = np.asarray(camera_axes_in_base, dtype=np.float64)
        f = 0.5 * height_px / math.tan(math.radians(fov_deg) / 2)
        k = np.array([[f, 0.0, (width_px - 1) / 2], [0.0, f, (height_px - 1) / 2], [0.0, 0.0, 1.0]])
        return cls(width_px, height_px, k, np.asarray(distortion, dtype=np.float64), axes.T,
                   -axes.T @ np.asarray(position_m, dtype=np.float64))

    def resized(self, width_px: int, height_px: int) -> CameraModel:
        """The same camera with its images resampled to ``width_px`` x ``height_px`` (the whole
        sensor scaled, as a renderer does at another resolution; not a crop). Exact for the
        pinhole model: focal lengths scale, pixel-centre coordinates map by
        ``u' + 0.5 = s (u + 0.5)``, distortion acts on normalised coordinates and is unchanged."""
        sx, sy = width_px / self.width_px, height_px / self.height_px
        k = self.camera_matrix.copy()
        k[0, 0], k[0, 2] = k[0, 0] * sx, (k[0, 2] + 0.5) * sx - 0.5
        k[1, 1], k[1, 2] = k[1, 1] * sy, (k[1, 2] + 0.5) * sy - 0.5
        return CameraModel(width_px, height_px, k, self.distortion, self.rotation, self.translation_m)

    # -- geometry -------------------------------------------------------------------------------
    @property
    def position_m(self) -> np.ndarray:
        """The camera centre in the base frame, metres."""
        return -self.rotation.T @ self.translation_m

    @property
    def has_distortion(self) -> bool:
        return bool(np.any(self.distortion != 0.0))

    def distort_normalised(self, xy: np.ndarray) -> np.ndarray:
        """Ideal normalised coordinates (N, 2) (``x/z, y/z``) -> distorted normalised coordinates."""
        k1, k2, p1, p2, k3 = self.distortion
        x, y = xy[..., 0], xy[..., 1]
        r2 = x * x + y * y
        radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
        yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
        return np.stack([xd, yd], axis=-1)

    def undistort_normalised(self, xy_distorted: np.ndarray) -> np.ndarray:
        """Distorted normalised coordinates -> ideal ones, the inverse of :meth:`distort_normalised`
        (Newton's method from the distorted point, which converges where the distortion is
        invertible: to ~1e-15 in a few steps for real lenses)."""
        target = np.asarray(xy_distorted, dtype=np.float64)
        if not self.has_distortion:
            return target.copy()
        k1, k2, p1, p2, k3 = self.distortion
        xy = target.copy()
        for _ in range(_UNDISTORT_ITERATIONS):
            x, y = xy[..., 0], xy[..., 1]
            r2 = x * x + y * y
            radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
            d_radial = k1 + r2 * (2 * k2 + 3 * k3 * r2)  # d radial / d r2
            # The Jacobian of distort_normalised: [[a, b], [b, c]] (it is symmetric).
            a = radial + 2 * x * x * d_radial + 2 * p1 * y + 6 * p2 * x
            b = 2 * x * y * d_radial + 2 * p1 * x + 2 * p2 * y
            c = radial + 2 * y * y * d_radial + 6 * p1 * y + 2 * p2 * x
            ex, ey = np.moveaxis(self.distort_normalised(xy) - target, -1, 0)
            det = a * c - b * b
            step = np.stack([(c * ex - b * ey) / det, (a * ey - b * ex) / det], axis=-1)
            xy = xy - step
            if np.all(np.abs(step) < 1e-12):  # a billionth of a pixel at any real focal length
                break
        return xy

    def normalised_to_pixels(self, xy: np.ndarray) -> np.ndarray:
        k = self.camera_matrix
        return np.stack([k[0, 0] * xy[..., 0] + k[0, 1] * xy[..., 1] + k[0, 2], k[1, 1] * xy[..., 1] + k[1, 2]], axis=-1)

    def pixels_to_normalised(self, uv: np.ndarray) -> np.ndarray:
        k = self.camera_matrix
        y = (uv[..., 1] - k[1, 2]) / k[1, 1]
        return np.stack([(uv[..., 0] - k[0, 2] - k[0, 1] * y) / k[0, 0], y], axis=-1)

    def project(self, points_m) -> np.ndarray:
        """Base-frame points (..., 3) -> pixels (..., 2) ``(u, v)``, lens distortion included;
        NaN for points on or behind the camera plane."""
        p = np.asarray(points_m, dtype=np.float64) @ self.rotation.T + self.translation_m
        z = p[..., 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            xy = p[..., :2] / np.where(z > 1e-9, z, np.nan)[..., None]
        return self.normalised_to_pixels(self.distort_normalised(xy))

    def rays(self, uv) -> np.ndarray:
        """Pixels (..., 2) -> base-frame directions (..., 3) of their rays from :attr:`position_m`,
        scaled to unit z-depth (``position + d * ray`` is the point at z-depth ``d``)."""
        xy = self.undistort_normalised(self.pixels_to_normalised(np.asarray(uv, dtype=np.float64)))
        cam = np.concatenate([xy, np.ones(xy.shape[:-1] + (1,))], axis=-1)
        return cam @ self.rotation  # R^T applied to row vectors

    def pixels_to_plane(self, uv, z_m: float = 0.0) -> np.ndarray:
        """Pixels (..., 2) -> the base-frame points (..., 3) where their rays meet the horizontal
        plane ``z = z_m`` (the table top at 0); NaN where a ray does not reach it (parallel or
        behind the camera)."""
        rays = self.rays(uv)
        c = self.position_m
        with np.errstate(divide="ignore", invalid="ignore"):
            s = (z_m - c[2]) / rays[..., 2]
        s = np.where(s > 0, s, np.nan)
        return c + s[..., None] * rays

    def deproject_depth(self, depth_m: np.ndarray) -> np.ndarray:
        """A z-depth image (H, W) or (H, W, 1), metres -> the base-frame point (H, W, 3) each pixel
        shows (its z is the height above the table top); NaN where the depth is not finite."""
        depth = np.asarray(depth_m, dtype=np.float64)
        depth = depth[..., 0] if depth.ndim == 3 else depth
        self.check_image_size(depth.shape[1], depth.shape[0], "the depth image")
        v, u = np.mgrid[0 : self.height_px, 0 : self.width_px].astype(np.float64)
        return self.position_m + depth[..., None] * self.rays(np.stack([u, v], axis=-1))

    def plane_homography(self, z_m: float = 0.0) -> np.ndarray:
        """The 3x3 homography from base-frame (x, y, 1) on the plane ``z = z_m`` to *undistorted*
        pixels (u, v, 1) (apply :meth:`distort_pixels` after it for a camera with distortion):
        ``K [r1 r2 r3 z + t]``, normalised to H[2, 2] = 1."""
        r = self.rotation
        h = self.camera_matrix @ np.column_stack([r[:, 0], r[:, 1], r[:, 2] * z_m + self.translation_m])
        return h / h[2, 2]

    def distort_pixels(self, uv_ideal) -> np.ndarray:
        """Pixels of an ideal (distortion-free) camera with these intrinsics -> the pixels this
        camera records."""
        return self.normalised_to_pixels(self.distort_normalised(self.pixels_to_normalised(np.asarray(uv_ideal, dtype=np.float64))))

    def undistort_pixels(self, uv) -> np.ndarray:
        """Recorded pixels -> those of the ideal camera with these intrinsics (inverse of :meth:`distort_pixels`)."""
        return self.normalised_to_pixels(self.undistort_normalised(self.pixels_to_normalised(np.asarray(uv, dtype=np.float64))))

    def workspace_remap(self, workspace: Workspace, z_m: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """The rectification onto ``workspace``'s grid: float32 ``(map_u, map_v)`` of the grid's
        shape, the image pixel each grid cell centre (at height ``z_m``) projects to, lens
        distortion included, ready for ``cv2.remap(image, map_u, map_v, ...)``. Cells the camera
        does not see get -1 (outside the image)."""
        rows, cols = np.mgrid[0 : workspace.height_px, 0 : workspace.width_px].astype(np.float64)
        x, y = workspace.pixel_to_world(rows, cols)
        uv = self.project(np.stack([x, y, np.full_like(x, z_m)], axis=-1))
        uv = np.where(np.isfinite(uv), uv, -1.0)
        return uv[..., 0].astype(np.float32), uv[..., 1].astype(np.float32)

    def check_image_size(self, width_px: int, height_px: int, what: str = "the image") -> None:
        """Raise :class:`CalibrationError` unless ``what`` is ``width_px`` x ``height_px`` = this camera's size."""
        if (width_px, height_px) != (self.width_px, self.height_px):
            raise CalibrationError(
                f"{what} is {width_px}x{height_px} px but the calibration is for {self.width_px}x{self.height_px} px "
                f"images: calibrate at the size the camera records (`{CALIBRATE_COMMAND} --render --env.image_size=... "
                f"--out calibration.json` in the sim, `--image <a {width_px}x{height_px} photo>` for a real camera)"
            )

    # -- calibration.json -----------------------------------------------------------------------
    def to_dict(self) -> dict:
        """The camera's fields of ``calibration.json`` (see :func:`save_calibration`)."""
        return {
            "image_width_px": self.width_px,
            "image_height_px": self.height_px,
            "camera_matrix": self.camera_matrix.tolist(),
            "distortion": dict(zip(DISTORTION_NAMES, self.distortion.tolist(), strict=True)),
            "rotation_base_to_camera": self.rotation.tolist(),
            "translation_base_to_camera_m": self.translation_m.tolist(),
            "camera_position_m": self.position_m.tolist(),
        }

    @classmethod
    def from_dict(cls, d: dict) -> CameraModel:
        dist = d.get("distortion", {})
        return cls(
            int(d["image_width_px"]), int(d["image_height_px"]), np.array(d["camera_matrix"], dtype=np.float64),
            np.array([float(dist.get(k, 0.0)) for k in DISTORTION_NAMES]),
            np.array(d["rotation_base_to_camera"], dtype=np.float64), np.array(d["translation_base_to_camera_m"], dtype=np.float64),
        )


def save_calibration(path: str | Path, camera: CameraModel, **record) -> dict:
    """Write ``calibration.json``: the ``format`` tag, the camera (:meth:`CameraModel.to_dict`) and
    ``record`` (the reprojection error and how it was measured, the board, the source). Written to a
    temporary file and renamed, so an interrupted write never leaves half a calibration behind."""
    data = {"format": CALIBRATION_FORMAT, **camera.to_dict(), **record}
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    with os.fdopen(fd, "w") as f:
        json.dump(data, f, indent=2)
        f.write("\n")
    os.replace(tmp, path)
    return data


def load_calibration(path: str | Path, image_size: tuple[int, int] | None = None) -> CameraModel:
    """The camera of a ``calibration.json``; with ``image_size`` = (width, height), refuses a
    calibration made for images of another size. Every failure is a :class:`CalibrationError`
    whose message names the file and the fix."""
    path = Path(path)
    fix = f"make one with `{CALIBRATE_COMMAND} --render <env flags> --out {path}` (sim) or `--image <photo> --out {path}`"
    if not path.is_file():
        raise CalibrationError(f"no calibration file at {path}: {fix}")
    try:
        data = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise CalibrationError(f"{path} is not a readable calibration ({e}): {fix}") from e
    if not isinstance(data, dict) or data.get("format") != CALIBRATION_FORMAT:
        found = data.get("format") if isinstance(data, dict) else type(data).__name__
        raise CalibrationError(f"{path} is not a {CALIBRATION_FORMAT} file (format {found!r}): {fix}")
    try:
        camera = CameraModel.from_dict(data)
    except (KeyError, TypeError, ValueError) as e:
        raise CalibrationError(f"{path}: malformed calibration ({e!r}): {fix}") from e
    if image_size is not None:
        camera.check_image_size(int(image_size[0]), int(image_size[1]), f"the image (calibration {path})")
    return camera
