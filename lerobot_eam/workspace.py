"""The one mapping between the planar workspace (robot base frame) and the image / action-map grid.

Everything that turns a Cartesian grasp point into a pixel or back goes through :class:`Workspace`:
the env's top camera, the expert's labels, the action-map targets and the policy's decoder.

Conventions (match the env's orthographic top camera, see ``lerobot_eam.envs.scene``):

* base frame: x forward (away from the robot), y to the robot's left, metres;
* pixel (row, col): row 0 is the top of the image, col 0 the left; integer (r, c) is the
  *centre* of pixel r, c, so continuous coordinates range over [-0.5, H - 0.5];
* with ``camera_yaw_rad = 0`` image up is base +x and image left is base +y, so

      row = (x_max - x) / (x_max - x_min) * H - 0.5
      col = (y_max - y) / (y_max - y_min) * W - 0.5

  which is the thesis' Eq. 7.1 (normalised position -> [h, w]) scaled to the grid, and
  :meth:`Workspace.pixel_to_world` is its Alg. 1 (p = (X1 - X0) / W * w + X0, with X0 the
  far/left edge so that the mapping matches image coordinates).

Camera-yaw compensation (thesis 8.1): when the camera is yawed by ``theta`` about the
workspace centre, the map it produces is the base-frame map rotated by ``theta``; decoding
rotates the pixel offset from the image centre by ``-theta`` before Alg. 1, which is the same as
rotating the map by ``-theta`` first.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

# Default side of the square top image = action map, pixels (the env config's ``image_size``).
IMAGE_SIZE_PX = 64


class OutsideWorkspaceError(ValueError):
    """A point (world or pixel) lies outside the workspace rectangle / image grid."""


@dataclass(frozen=True)
class Workspace:
    """Axis-aligned planar workspace in the robot base frame and its H x W pixel grid.

    Attributes:
        x_min_m, x_max_m: extent along base x (forward), metres.
        y_min_m, y_max_m: extent along base y (left), metres.
        height_px, width_px: size of the image / action map.
        camera_yaw_rad: yaw of the top camera about the workspace centre (thesis 8.1).

    Example:
        >>> ws = Workspace()
        >>> ws.world_to_pixel(0.5, 0.0)
        (31.5, 31.5)
        >>> ws.pixel_to_world(31.5, 31.5)
        (0.5, 0.0)
    """

    x_min_m: float = 0.25
    x_max_m: float = 0.75
    y_min_m: float = -0.25
    y_max_m: float = 0.25
    height_px: int = IMAGE_SIZE_PX
    width_px: int = IMAGE_SIZE_PX
    camera_yaw_rad: float = 0.0

    def __post_init__(self) -> None:
        if not (self.x_max_m > self.x_min_m and self.y_max_m > self.y_min_m):
            raise ValueError(
                f"Workspace needs x_max > x_min and y_max > y_min, got x [{self.x_min_m}, {self.x_max_m}], "
                f"y [{self.y_min_m}, {self.y_max_m}]"
            )
        if self.height_px < 1 or self.width_px < 1:
            raise ValueError(f"Workspace grid must be at least 1x1 px, got {self.height_px}x{self.width_px}")

    # -- derived geometry -------------------------------------------------------------------
    @property
    def center_m(self) -> tuple[float, float]:
        return (0.5 * (self.x_min_m + self.x_max_m), 0.5 * (self.y_min_m + self.y_max_m))

    @property
    def size_m(self) -> tuple[float, float]:
        """(extent along x, extent along y) in metres."""
        return (self.x_max_m - self.x_min_m, self.y_max_m - self.y_min_m)

    @property
    def metres_per_px(self) -> tuple[float, float]:
        """(metres per row, metres per column)."""
        return (self.size_m[0] / self.height_px, self.size_m[1] / self.width_px)

    # -- containment ----------------------------------------------------------------------
    def contains(self, x_m: float, y_m: float, margin_m: float = 0.0) -> bool:
        return (
            self.x_min_m + margin_m <= x_m <= self.x_max_m - margin_m
            and self.y_min_m + margin_m <= y_m <= self.y_max_m - margin_m
        )

    # -- the mapping ------------------------------------------------------------------------
    def _rotate_offset(self, du: np.ndarray, dv: np.ndarray, angle_rad: float) -> tuple[np.ndarray, np.ndarray]:
        if angle_rad == 0.0:
            return du, dv
        c, s = math.cos(angle_rad), math.sin(angle_rad)
        return c * du - s * dv, s * du + c * dv

    def world_to_pixel(self, x_m, y_m):
        """Base-frame (x, y) in metres -> continuous pixel (row, col).

        Accepts scalars (returns a tuple of floats) or arrays (returns a tuple of arrays).
        Raises :class:`OutsideWorkspaceError` for a point outside the workspace rectangle.
        """
        scalar = np.isscalar(x_m) and np.isscalar(y_m)
        x = np.asarray(x_m, dtype=np.float64)
        y = np.asarray(y_m, dtype=np.float64)
        if not np.all(np.isfinite(x)) or not np.all(np.isfinite(y)):
            raise OutsideWorkspaceError(f"world point is not finite: x={x_m}, y={y_m}")
        eps = 1e-9
        outside = (x < self.x_min_m - eps) | (x > self.x_max_m + eps) | (y < self.y_min_m - eps) | (y > self.y_max_m + eps)
        if np.any(outside):
            bad = (x[outside].ravel()[0], y[outside].ravel()[0]) if x.ndim else (float(x), float(y))
            raise OutsideWorkspaceError(
                f"point (x={bad[0]:.4f} m, y={bad[1]:.4f} m) is outside the workspace "
                f"x [{self.x_min_m}, {self.x_max_m}] m, y [{self.y_min_m}, {self.y_max_m}] m"
            )
        cx, cy = self.center_m
        # Offsets in "image axes" (u down the rows, v along the columns), metres.
        du, dv = cx - x, cy - y
        # A camera yawed by theta sees the scene rotated by -theta.
        du, dv = self._rotate_offset(du, dv, -self.camera_yaw_rad)
        row = du / self.size_m[0] * self.height_px + 0.5 * self.height_px - 0.5
        col = dv / self.size_m[1] * self.width_px + 0.5 * self.width_px - 0.5
        if scalar:
            return float(row), float(col)
        return row, col

    def pixel_to_world(self, row, col):
        """Continuous pixel (row, col) -> base-frame (x, y) in metres (thesis Alg. 1).

        Accepts scalars or arrays like :meth:`world_to_pixel`. Raises
        :class:`OutsideWorkspaceError` for a pixel outside the H x W grid.
        """
        scalar = np.isscalar(row) and np.isscalar(col)
        r = np.asarray(row, dtype=np.float64)
        c = np.asarray(col, dtype=np.float64)
        eps = 1e-9
        if not np.all(np.isfinite(r)) or not np.all(np.isfinite(c)):
            raise OutsideWorkspaceError(f"pixel is not finite: row={row}, col={col}")
        if np.any((r < -0.5 - eps) | (r > self.height_px - 0.5 + eps) | (c < -0.5 - eps) | (c > self.width_px - 0.5 + eps)):
            raise OutsideWorkspaceError(
                f"pixel (row={row}, col={col}) is outside the {self.height_px}x{self.width_px} grid"
            )
        du = (r + 0.5 - 0.5 * self.height_px) * self.size_m[0] / self.height_px
        dv = (c + 0.5 - 0.5 * self.width_px) * self.size_m[1] / self.width_px
        du, dv = self._rotate_offset(du, dv, self.camera_yaw_rad)
        cx, cy = self.center_m
        x, y = cx - du, cy - dv
        if scalar:
            return float(x), float(y)
        return x, y

    def yaw_to_map_angle(self, yaw_rad):
        """Base-frame grasp yaw -> map angle in [0, pi): counter-clockwise as displayed, 0 along image up.

        Image up is base +x and image left base +y, so a yaw ``psi`` points at ``psi + 90 deg`` from
        image right as displayed; the map angle drops the constant quarter turn, so ``phi = psi`` at
        ``camera_yaw_rad = 0``, and a camera yawed by ``theta`` sees it at ``psi - theta``. Mod pi: a
        parallel-jaw grasp at ``psi + pi`` is the same grasp. Scalars or arrays, like the other maps.
        """
        phi = np.mod(np.asarray(yaw_rad, dtype=np.float64) - self.camera_yaw_rad, math.pi)
        return float(phi) if np.isscalar(yaw_rad) else phi

    def map_angle_to_yaw(self, map_angle_rad):
        """Map angle -> base-frame grasp yaw in [-pi/2, pi/2) (the inverse of :meth:`yaw_to_map_angle`)."""
        psi = np.mod(np.asarray(map_angle_rad, dtype=np.float64) + self.camera_yaw_rad + math.pi / 2, math.pi) - math.pi / 2
        return float(psi) if np.isscalar(map_angle_rad) else psi

    def pixel_index(self, x_m: float, y_m: float) -> tuple[int, int]:
        """The integer pixel (row, col) whose cell contains base-frame (x, y), clamped to the grid."""
        row, col = self.world_to_pixel(x_m, y_m)
        r = min(max(int(math.floor(row + 0.5)), 0), self.height_px - 1)
        c = min(max(int(math.floor(col + 0.5)), 0), self.width_px - 1)
        return r, c


@dataclass
class WorkspaceConfig:
    """Config fields that define the workspace; shared by the env and the policy configs.

    Defaults are :class:`Workspace`'s. The env config renders its camera over this rectangle and
    the policy config decodes its maps into it, so the two must agree: the policy checks its
    values against the env config recorded in the training dataset when training starts
    (:meth:`lerobot_eam.policies.eam.configuration_eam.EAMConfig.validate_dataset`).

    The image grid size comes from the camera (env) or the image feature (policy), so it is an
    argument of :meth:`make_workspace`, not a field.

    Attributes:
        workspace_x_min_m, workspace_x_max_m, workspace_y_min_m, workspace_y_max_m: the workspace
            rectangle in the base frame, metres.
        camera_yaw_deg: yaw of the top camera about the workspace centre, degrees (thesis 8.1).
    """

    workspace_x_min_m: float = Workspace.x_min_m
    workspace_x_max_m: float = Workspace.x_max_m
    workspace_y_min_m: float = Workspace.y_min_m
    workspace_y_max_m: float = Workspace.y_max_m
    camera_yaw_deg: float = math.degrees(Workspace.camera_yaw_rad)

    def workspace_settings(self) -> dict[str, float]:
        """The fields above by name: what an env config and a policy config must agree on."""
        return {f.name: getattr(self, f.name) for f in fields(WorkspaceConfig)}

    def make_workspace(self, image_size_px: int) -> Workspace:
        return Workspace(
            x_min_m=self.workspace_x_min_m,
            x_max_m=self.workspace_x_max_m,
            y_min_m=self.workspace_y_min_m,
            y_max_m=self.workspace_y_max_m,
            height_px=image_size_px,
            width_px=image_size_px,
            camera_yaw_rad=math.radians(self.camera_yaw_deg),
        )
