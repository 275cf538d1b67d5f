"""The env's perspective top camera (``camera="perspective"``): its pose from the config fields,
the per-episode pose jitter, the exact :class:`~lerobot_eam.camera_model.CameraModel` of each
render, and the lens distortion applied to MuJoCo's ideal pinhole renders.

Pose: the camera sits at ``(camera_x_m, camera_y_m, camera_z_m)`` (base frame) with its optical
axis tilted ``camera_tilt_deg`` from straight down towards the heading ``camera_pan_deg`` (the
base-frame yaw the image's up direction points along on the table: at tilt 0 and pan 0 the image
is oriented like the orthographic camera's at camera yaw 0, up = base +x, right = base -y); the
image's horizontal axis stays level (no roll) unless jittered.

Distortion: MuJoCo renders ideal pinhole images, so ``camera_k1`` / ``camera_k2`` (OpenCV's radial
coefficients, on normalised coordinates) are applied by resampling: the scene is rendered with the
same focal length over a field of view wide enough for every recorded pixel, and each recorded
pixel takes the colour at its undistorted position (bilinear; depth and segmentation take the
nearest pixel, so no depth is invented at edges).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace

import numpy as np

from lerobot_eam.camera_model import CameraModel

CAMERAS = ("orthographic", "perspective")
PERSPECTIVE = "perspective"
# The config fields that place and shape the perspective camera (the orthographic one has none).
PERSPECTIVE_FIELDS = ("camera_x_m", "camera_y_m", "camera_z_m", "camera_tilt_deg", "camera_pan_deg", "camera_fov_deg",
                      "camera_k1", "camera_k2", "camera_jitter_m", "camera_jitter_deg")
# Bounds of the config fields: the camera must look down at the table, distortion must stay
# invertible over the image, jitter is a perturbation, not a new placement.
MAX_TILT_DEG = 75.0
FOV_RANGE_DEG = (5.0, 120.0)
MAX_DISTORTION = 1.0
MAX_JITTER_M = 0.1
MAX_JITTER_DEG = 10.0


@dataclass(frozen=True)
class PerspectiveCamera:
    """The nominal pose, lens and jitter of the env's perspective top camera (see the module docstring).

    Attributes:
        position_m: camera centre, base frame, metres.
        tilt_deg: angle of the optical axis from straight down, degrees.
        pan_deg: heading of the optical axis on the table (base-frame yaw), degrees.
        roll_deg: rotation of the image about the optical axis, degrees (0: level; only jitter sets it).
        fov_deg: vertical (= horizontal, the images are square) field of view of the ideal pinhole, degrees.
        k1, k2: radial distortion coefficients of the recorded images.
        jitter_m, jitter_deg: per-episode pose jitter: each position coordinate moves by U[-j, j]
            metres, tilt, pan and roll by U[-j, j] degrees.
    """

    position_m: tuple[float, float, float]
    tilt_deg: float
    pan_deg: float
    fov_deg: float
    roll_deg: float = 0.0
    k1: float = 0.0
    k2: float = 0.0
    jitter_m: float = 0.0
    jitter_deg: float = 0.0

    @classmethod
    def from_config(cls, config) -> PerspectiveCamera | None:
        """The camera of a :class:`~lerobot_eam.envs.configuration.PandaGraspConfig`; None for the
        orthographic camera."""
        if config.camera != PERSPECTIVE:
            return None
        return cls(
            position_m=(float(config.camera_x_m), float(config.camera_y_m), float(config.camera_z_m)),
            tilt_deg=float(config.camera_tilt_deg), pan_deg=float(config.camera_pan_deg), fov_deg=float(config.camera_fov_deg),
            k1=float(config.camera_k1), k2=float(config.camera_k2),
            jitter_m=float(config.camera_jitter_m), jitter_deg=float(config.camera_jitter_deg),
        )

    @property
    def distortion(self) -> np.ndarray:
        return np.array([self.k1, self.k2, 0.0, 0.0, 0.0])

    def axes_in_base(self) -> np.ndarray:
        """3x3 whose columns are the camera's OpenCV axes (x right, y down, z forward) in the base frame."""
        tilt, pan, roll = (math.radians(a) for a in (self.tilt_deg, self.pan_deg, self.roll_deg))
        forward = np.array([math.sin(tilt) * math.cos(pan), math.sin(tilt) * math.sin(pan), -math.cos(tilt)])
        right = np.array([math.sin(pan), -math.cos(pan), 0.0])
        down = np.cross(forward, right)
        c, s = math.cos(roll), math.sin(roll)
        return np.column_stack([c * right + s * down, -s * right + c * down, forward])

    def camera_model(self, size_px: int) -> CameraModel:
        """The exact model of this camera's ``size_px`` square recorded images."""
        return CameraModel.from_pose(self.position_m, self.axes_in_base(), self.fov_deg, size_px, size_px, self.distortion)

    def jittered(self, rng: np.random.Generator) -> PerspectiveCamera:
        """This camera moved by one draw of its jitter from ``rng``; itself (and no draw) without jitter."""
        if self.jitter_m == 0.0 and self.jitter_deg == 0.0:
            return self
        dp = rng.uniform(-self.jitter_m, self.jitter_m, size=3)
        da = rng.uniform(-self.jitter_deg, self.jitter_deg, size=3)
        pos = tuple(float(v) for v in np.asarray(self.position_m) + dp)
        return replace(self, position_m=pos, tilt_deg=self.tilt_deg + float(da[0]), pan_deg=self.pan_deg + float(da[1]),
                       roll_deg=self.roll_deg + float(da[2]))

    def mujoco_quat(self) -> np.ndarray:
        """The camera's orientation as MuJoCo's ``cam_quat`` (w, x, y, z): MuJoCo cameras look along
        their -z with y up, i.e. OpenCV's axes with y and z negated."""
        import mujoco  # here, not at import: the config module validates cameras without loading MuJoCo

        axes = self.axes_in_base() * np.array([1.0, -1.0, -1.0])
        quat = np.zeros(4)
        mujoco.mju_mat2Quat(quat, axes.ravel())
        return quat

    def render_geometry(self, size_px: int) -> tuple[int, float]:
        """(side in pixels, vertical field of view in degrees) of the ideal pinhole render that the
        ``size_px`` recorded image is resampled from: the image itself without distortion, else the
        same focal length over a field wide enough for every recorded pixel's undistorted position
        (plus a pixel of margin for the interpolation)."""
        if self.k1 == 0.0 and self.k2 == 0.0:
            return size_px, self.fov_deg
        model = self.camera_model(size_px)
        edge = np.arange(size_px, dtype=np.float64)
        ends = np.full_like(edge, size_px - 1.0)
        border = np.concatenate([np.stack(p, axis=-1) for p in ((edge, 0 * edge), (edge, ends), (0 * edge, edge), (ends, edge))])
        ideal = model.undistort_pixels(border)
        centre = (size_px - 1) / 2
        half = max(float(np.max(np.abs(ideal - centre))) + 1.5, size_px / 2)
        side = 2 * math.ceil(half)
        focal = model.camera_matrix[0, 0]
        return side, math.degrees(2 * math.atan(side / 2 / focal))

    def distortion_maps(self, size_px: int) -> tuple[np.ndarray, np.ndarray] | None:
        """float32 ``(map_u, map_v)`` (size_px, size_px) giving each recorded pixel's position in the
        render of :meth:`render_geometry` (``cv2.remap``-ready); None without distortion."""
        side, _ = self.render_geometry(size_px)
        if side == size_px and self.k1 == 0.0 and self.k2 == 0.0:
            return None
        model = self.camera_model(size_px)
        v, u = np.mgrid[0:size_px, 0:size_px].astype(np.float64)
        ideal = model.undistort_pixels(np.stack([u, v], axis=-1))
        shift = (side - size_px) / 2  # same focal length, centred: only the principal point moves
        return (ideal[..., 0] + shift).astype(np.float32), (ideal[..., 1] + shift).astype(np.float32)

    def check(self, corners_m) -> None:
        """Raise ``ValueError`` naming the field to change unless the camera is a valid one that sees
        every point of ``corners_m`` (base frame; the workspace corners on the table)."""
        if not 0.0 <= self.tilt_deg <= MAX_TILT_DEG:
            raise ValueError(f"camera_tilt_deg must be in [0, {MAX_TILT_DEG:g}] (from straight down), got {self.tilt_deg}")
        lo, hi = FOV_RANGE_DEG
        if not lo <= self.fov_deg <= hi:
            raise ValueError(f"camera_fov_deg must be in [{lo:g}, {hi:g}], got {self.fov_deg}")
        if not (abs(self.k1) <= MAX_DISTORTION and abs(self.k2) <= MAX_DISTORTION):
            raise ValueError(f"camera_k1 and camera_k2 must be within +-{MAX_DISTORTION:g}, got {self.k1}, {self.k2}")
        if not 0.0 <= self.jitter_m <= MAX_JITTER_M:
            raise ValueError(f"camera_jitter_m must be in [0, {MAX_JITTER_M:g}] m, got {self.jitter_m}")
        if not 0.0 <= self.jitter_deg <= MAX_JITTER_DEG:
            raise ValueError(f"camera_jitter_deg must be in [0, {MAX_JITTER_DEG:g}] deg, got {self.jitter_deg}")
        self._check_distortion_invertible()
        n = 256  # any size: visibility is a question of angles
        model = self.camera_model(n)
        for point in np.asarray(corners_m, dtype=np.float64):
            u, v = model.project(point)
            if not (np.isfinite(u) and -0.5 <= u <= n - 0.5 and -0.5 <= v <= n - 0.5):
                raise ValueError(
                    f"the perspective camera at {self.position_m} m (tilt {self.tilt_deg:g} deg, pan {self.pan_deg:g} deg, "
                    f"fov {self.fov_deg:g} deg) does not see the workspace corner ({point[0]:g}, {point[1]:g}) m: "
                    "widen camera_fov_deg, raise camera_z_m or aim camera_tilt_deg / camera_pan_deg at the workspace"
                )

    def _check_distortion_invertible(self) -> None:
        # A recorded pixel must come from one point: the distorted radius must grow with the ideal
        # one until it reaches the image corners' (normalised) radius.
        corner = math.sqrt(2) * math.tan(math.radians(self.fov_deg) / 2)
        r = np.linspace(0.0, 10 * corner, 20001)
        rd = r * (1 + self.k1 * r**2 + self.k2 * r**4)
        falls = np.flatnonzero(np.diff(rd) <= 0)
        if (falls.size and rd[falls[0]] < corner) or rd.max() < corner:
            raise ValueError(
                f"camera_k1={self.k1}, camera_k2={self.k2} fold the image over itself within the field of view: "
                "use smaller distortion coefficients (real lenses: |k1| < 0.3)"
            )



def validate_camera(config) -> None:
    """Raise ``ValueError`` naming the field unless the camera fields of a
    :class:`~lerobot_eam.envs.configuration.PandaGraspConfig` are consistent: a known ``camera``,
    perspective fields left at their defaults for the orthographic camera (set, they mean the user
    forgot ``camera="perspective"``), a perspective camera that sees the whole workspace."""
    if config.camera not in CAMERAS:
        raise ValueError(f"camera must be one of {CAMERAS}, got {config.camera!r}")
    if config.camera != PERSPECTIVE:
        defaults = {f.name: f.default for f in fields(type(config))}
        changed = [name for name in PERSPECTIVE_FIELDS if getattr(config, name) != defaults[name]]
        if changed:
            raise ValueError(
                f"{', '.join(changed)} shape the perspective camera, but camera is {config.camera!r}: "
                f"set camera='{PERSPECTIVE}' (--env.camera={PERSPECTIVE}) or leave them at their defaults"
            )
        return
    ws = config.workspace
    PerspectiveCamera.from_config(config).check([(x, y, 0.0) for x in (ws.x_min_m, ws.x_max_m) for y in (ws.y_min_m, ws.y_max_m)])
