"""Camera-to-base calibration from one image of the marker board (:mod:`lerobot_eam.marker_board`):
the board's corners are found in the image, matched to their known base-frame positions and the
camera is solved for; the result is a :class:`~lerobot_eam.camera_model.CameraModel` with its
reprojection errors.

Intrinsics from one view of a planar target. A single view of a plane fixes the camera's pose
and, from the board's foreshortening, one focal length, but not a free principal point and aspect
ratio as well: those trade off against the pose. So there are two ways:

* fixed intrinsics (:func:`solve_pose`): the camera matrix and distortion are known, and only the
  pose is solved (``cv2.solvePnP``, IPPE for a plane, refined by Levenberg-Marquardt). The sim's
  camera is known exactly from its config fields, and a real camera's intrinsics are best measured
  once from many views (OpenCV's or ROS' camera calibration) and passed in (``--intrinsics``): the
  extrinsics, what changes when the camera moves, are then as accurate as the corners.
* estimated intrinsics (:func:`solve_camera`): ``cv2.calibrateCamera`` on the one view with the
  principal point fixed at the image centre, square pixels, no tangential distortion and no k3 —
  what a real sensor's lens nearly is, and what one view can support — so the focal length, k1,
  k2 and the pose are estimated. The focal length needs a tilted view of the board (a board seen
  square-on shows no foreshortening); its standard deviation is reported.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from lerobot_eam.camera_model import CalibrationError, CameraModel
from lerobot_eam.marker_board import MarkerBoard
from lerobot_eam.workspace import Workspace

# A pose from fewer corners is not worth writing down (a full board has 49).
MIN_CORNERS = 12
# Corner refinement stops below a thousandth of a pixel; the solvers run to convergence.
_REFINE_CRITERIA = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_MAX_ITER, 100, 1e-3)
_SOLVE_CRITERIA = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_MAX_ITER, 300, 1e-14)
FIXED, ESTIMATED = "fixed", "estimated"


@dataclass(frozen=True)
class BoardDetection:
    """The board corners found in one image: corner ids (N,) and their pixels (N, 2) ``(u, v)``."""

    ids: np.ndarray
    pixels: np.ndarray
    width_px: int
    height_px: int


@dataclass(frozen=True)
class Calibration:
    """A solved camera and how well it explains the corners it was solved from.

    Attributes:
        camera: the calibrated camera, for images of the detection's size.
        residuals_px: reprojected minus detected pixel of each corner (N, 2).
        intrinsics: :data:`FIXED` (given) or :data:`ESTIMATED` (solved from the image).
        focal_std_px: the focal length's standard deviation when estimated, pixels.
    """

    camera: CameraModel
    residuals_px: np.ndarray
    intrinsics: str
    focal_std_px: float | None = None

    @property
    def rms_error_px(self) -> float:
        """Root-mean-square reprojection error, pixels."""
        return float(np.sqrt(np.mean(np.sum(self.residuals_px**2, axis=1))))

    @property
    def max_error_px(self) -> float:
        return float(np.max(np.linalg.norm(self.residuals_px, axis=1)))


def detect_board(image: np.ndarray, board: MarkerBoard, what: str = "the image") -> BoardDetection:
    """The board's corners in an RGB or grayscale uint8 ``image``: OpenCV's ChArUco detector, then
    ``cv2.cornerSubPix`` on each corner (OpenCV 4.13's ChArUco corners sit half a pixel off the
    saddle points; the refinement puts them on it, to a few hundredths of a pixel on a render).
    A :class:`CalibrationError` naming the fix when fewer than :data:`MIN_CORNERS` are found."""
    gray = image if image.ndim == 2 else cv2.cvtColor(np.ascontiguousarray(image[..., :3]), cv2.COLOR_RGB2GRAY)
    corners, ids, _, _ = cv2.aruco.CharucoDetector(board.cv_board()).detectBoard(gray)
    found = 0 if ids is None else len(ids)
    height, width = gray.shape
    if found < MIN_CORNERS:
        raise CalibrationError(
            f"found {found} of the board's {board.num_corners} corners in {what} ({width}x{height} px), at least "
            f"{MIN_CORNERS} are needed: show the whole board ({board.squares}x{board.squares} squares of "
            f"{board.square_m * 1000:g} mm, {board.dictionary}), lit evenly and in focus, its squares at least ~12 px "
            "wide (a larger image or --render-size), and check that the board flags match the print"
        )
    ids = ids.reshape(-1)
    pixels = corners.reshape(-1, 2).astype(np.float32)
    # Half the distance to the nearest other corner bounds the window to one square's saddle.
    spacing = np.linalg.norm(pixels[:, None] - pixels[None], axis=-1) + np.eye(len(pixels)) * 1e9
    half_window = int(np.clip(0.3 * np.min(spacing), 2, 15))
    refined = cv2.cornerSubPix(gray, pixels.reshape(-1, 1, 2).copy(), (half_window, half_window), (-1, -1), _REFINE_CRITERIA)
    return BoardDetection(ids, refined.reshape(-1, 2).astype(np.float64), width, height)


def solve_pose(points_m: np.ndarray, pixels: np.ndarray, intrinsics: CameraModel) -> Calibration:
    """The pose of a camera with ``intrinsics`` (camera matrix, distortion, image size; its pose is
    ignored) from base-frame ``points_m`` (N, 3) on a plane and their ``pixels`` (N, 2)."""
    obj, img = _checked(points_m, pixels)
    k, dist = intrinsics.camera_matrix, intrinsics.distortion
    ok, rvec, tvec = cv2.solvePnP(obj, img, k, dist, flags=cv2.SOLVEPNP_IPPE)
    if not ok:
        raise CalibrationError("the board's pose could not be solved (cv2.solvePnP): check the board flags and the image")
    rvec, tvec = cv2.solvePnPRefineLM(obj, img, k, dist, rvec, tvec, _SOLVE_CRITERIA)
    camera = CameraModel(intrinsics.width_px, intrinsics.height_px, k, dist, cv2.Rodrigues(rvec)[0], tvec.reshape(3))
    return Calibration(camera, camera.project(obj) - img, FIXED)


def solve_camera(points_m: np.ndarray, pixels: np.ndarray, width_px: int, height_px: int) -> Calibration:
    """Focal length, k1, k2 and pose from one view of a plane (module docstring: principal point at
    the centre, square pixels, no tangential distortion, no k3), ``cv2.calibrateCamera``."""
    obj, img = _checked(points_m, pixels)
    z0 = float(obj[0, 2])
    if np.ptp(obj[:, 2]) > 1e-9:
        raise CalibrationError("the calibration points must lie on one horizontal plane (a flat board)")
    plane = obj - np.array([0.0, 0.0, z0])  # calibrateCamera's planar initialisation wants z = 0
    centre = np.array([(width_px - 1) / 2, (height_px - 1) / 2])
    f0 = _focal_from_homography(plane[:, :2], img, centre)
    k0 = np.array([[f0, 0.0, centre[0]], [0.0, f0, centre[1]], [0.0, 0.0, 1.0]])
    flags = (cv2.CALIB_USE_INTRINSIC_GUESS | cv2.CALIB_FIX_PRINCIPAL_POINT | cv2.CALIB_FIX_ASPECT_RATIO
             | cv2.CALIB_ZERO_TANGENT_DIST | cv2.CALIB_FIX_K3)
    _, k, dist, rvecs, tvecs, std, _, _ = cv2.calibrateCameraExtended(
        [plane.astype(np.float32)], [img.astype(np.float32)], (width_px, height_px), k0, np.zeros(5), flags=flags,
        criteria=_SOLVE_CRITERIA)
    rot = cv2.Rodrigues(rvecs[0])[0]
    t = tvecs[0].reshape(3) - z0 * rot[:, 2]  # back from the shifted plane to the base frame
    camera = CameraModel(width_px, height_px, k, np.asarray(dist).reshape(-1)[:5], rot, t)
    std = np.asarray(std).reshape(-1)
    # With the aspect ratio fixed OpenCV reports the focal length's deviation under fy (index 1).
    return Calibration(camera, camera.project(obj) - img, ESTIMATED, focal_std_px=float(max(std[0], std[1])))


def _checked(points_m, pixels) -> tuple[np.ndarray, np.ndarray]:
    obj = np.asarray(points_m, dtype=np.float64).reshape(-1, 3)
    img = np.asarray(pixels, dtype=np.float64).reshape(-1, 2)
    if len(obj) != len(img):
        raise CalibrationError(f"{len(obj)} board points but {len(img)} pixels")
    if len(obj) < MIN_CORNERS:
        raise CalibrationError(f"{len(obj)} board corners, at least {MIN_CORNERS} are needed for a calibration")
    return obj, img


def _focal_from_homography(plane_xy: np.ndarray, pixels: np.ndarray, centre: np.ndarray) -> float:
    """A focal length from the plane-to-image homography, principal point ``centre`` and square
    pixels (Zhang's two constraints, least squares): the columns h1, h2 of ``K^-1 H`` are
    orthogonal and of equal length. A board seen square-on gives none: 60 degrees of view then."""
    h, _ = cv2.findHomography(plane_xy, pixels - centre)
    (a1, a2, a3), (b1, b2, b3) = h[:, 0], h[:, 1]
    # With K = diag(f, f, 1): w (a1 b1 + a2 b2) + a3 b3 = 0 and w (a1^2 + a2^2 - b1^2 - b2^2) + a3^2 - b3^2 = 0, w = 1/f^2.
    coef = np.array([a1 * b1 + a2 * b2, a1**2 + a2**2 - b1**2 - b2**2])
    rhs = -np.array([a3 * b3, a3**2 - b3**2])
    w = float(coef @ rhs / max(float(coef @ coef), 1e-300))
    if w <= 0 or not math.isfinite(w):
        return float(np.max(centre) + 0.5) / math.tan(math.radians(30))
    return 1.0 / math.sqrt(w)


def table_errors_m(truth: CameraModel, estimate: CameraModel, workspace: Workspace, z_m: float = 0.0,
                   points_per_side: int = 11) -> np.ndarray:
    """How far the estimate puts table points, metres: a ``points_per_side``-squared grid over the
    workspace at height ``z_m`` is imaged by the true camera and each pixel de-projected onto the
    plane by the estimate; the distances to the true points (grid order)."""
    xs = np.linspace(workspace.x_min_m, workspace.x_max_m, points_per_side)
    ys = np.linspace(workspace.y_min_m, workspace.y_max_m, points_per_side)
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    points = np.stack([gx.ravel(), gy.ravel(), np.full(gx.size, z_m)], axis=-1)
    estimate = estimate.resized(truth.width_px, truth.height_px)
    back = estimate.pixels_to_plane(truth.project(points), z_m)
    return np.linalg.norm(back - points, axis=1)


def draw_overlay(image: np.ndarray, detection: BoardDetection, calibration: Calibration) -> np.ndarray:
    """An RGB copy of ``image`` with each detected corner (green circle) and its reprojection (red
    cross): what to look at when a calibration is refused."""
    out = image.copy() if image.ndim == 3 else cv2.cvtColor(image, cv2.COLOR_GRAY2RGB)
    radius = max(2, round(max(out.shape[:2]) / 200))
    for (u, v), (du, dv) in zip(detection.pixels, calibration.residuals_px, strict=True):
        cv2.circle(out, (round(u), round(v)), radius, (0, 255, 0), 1, cv2.LINE_AA)
        cv2.drawMarker(out, (round(u + du), round(v + dv)), (255, 0, 0), cv2.MARKER_CROSS, 2 * radius, 1)
    return out
