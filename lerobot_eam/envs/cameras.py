"""The env's cameras: offscreen rendering of the top, wrist and overview cameras, the top camera's
depth, robot masks, the perspective top camera's per-episode pose and exact model, and the wrist
camera's geometry (where a base-frame point lands in its image for a planned TCP pose).

Images are square, ``image_size`` pixels a side; pixel (row, col) has row 0 at the top. The top
camera is orthographic (aligned with the workspace) or perspective
(:mod:`lerobot_eam.envs.perspective`: posed and tilted, optionally distorted and jittered).
"""

from __future__ import annotations

import math
import os

import mujoco
import numpy as np

from lerobot_eam.camera_model import CameraModel
from lerobot_eam.envs.features import TOP_CAMERA
from lerobot_eam.envs.ik import tcp_rotation
from lerobot_eam.envs.perspective import PerspectiveCamera
from lerobot_eam.envs.scene import ROBOT_HIDEABLE_GROUP, TABLE_TOP_Z_M, TOP_CAMERA_HEIGHT_M


def make_renderer(model: mujoco.MjModel, size_px: int) -> mujoco.Renderer:
    """A MuJoCo offscreen renderer of ``size_px`` square images; a clear error where offscreen
    rendering is unavailable."""
    try:
        return mujoco.Renderer(model, size_px, size_px)
    except mujoco.FatalError as e:
        raise RuntimeError(
            f"MuJoCo offscreen rendering failed ({e}). Headless machines need MUJOCO_GL=egl (or osmesa) "
            f"set before mujoco is first imported; MUJOCO_GL is {os.environ.get('MUJOCO_GL')!r} here. "
            "Import lerobot_eam before mujoco, or export MUJOCO_GL=egl."
        ) from e


class EnvCameras:
    """The renderers of one env and what it computes from them.

    ``model`` / ``data`` are the env's (rendered as they are at each call); ``image_size_px`` is the
    side of the top and wrist images, ``render_size_px`` that of the overview frames
    (:meth:`overview`, created at the first call). ``wrist`` says whether the model has the wrist
    camera; ``top`` is the perspective top camera the model was built with (None: orthographic).
    """

    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData, image_size_px: int, render_size_px: int,
                 wrist: bool, top: PerspectiveCamera | None = None) -> None:
        self.model, self.data = model, data
        self.image_size_px, self.render_size_px = image_size_px, render_size_px
        self.wrist_cam = model.camera("wrist").id if wrist else None
        self.top, self._top_cam = top, model.camera(TOP_CAMERA).id
        self._top_now = top
        self._tcp_site = model.site("tcp").id
        self._robot_geoms = np.array(
            [g for g in range(model.ngeom) if model.body(model.geom_bodyid[g]).name.startswith("panda0_")]
        )
        self._hand_mask: np.ndarray | None = None
        self._renderer = make_renderer(model, image_size_px)
        self._overview_renderer: mujoco.Renderer | None = None
        self._distortion = top.distortion_maps(image_size_px) if top else None
        side = top.render_geometry(image_size_px)[0] if top else image_size_px
        self._top_renderer = make_renderer(model, side) if side != image_size_px else self._renderer
        # What ``hide_robot`` renders with: the scene without the robot's geom group (a scene built
        # with ``SceneSpec.hideable_robot``; elsewhere the arm stays in the image).
        self._no_robot = mujoco.MjvOption()
        self._no_robot.geomgroup[ROBOT_HIDEABLE_GROUP] = 0

    def new_episode(self, rng: np.random.Generator) -> None:
        """Pose the perspective top camera for a new episode: one draw of its jitter from ``rng``
        (nothing drawn, nothing moved without jitter or with the orthographic camera). Takes effect
        at the next ``mj_forward`` / ``mj_step``."""
        if self.top is None:
            return
        self._top_now = self.top.jittered(rng)
        self.model.cam_pos[self._top_cam] = self._top_now.position_m
        self.model.cam_quat[self._top_cam] = self._top_now.mujoco_quat()

    def top_camera_model(self) -> CameraModel:
        """The exact :class:`~lerobot_eam.camera_model.CameraModel` of the perspective top camera's
        images as rendered now (this episode's pose, read back from the simulation)."""
        if self.top is None:
            raise RuntimeError("the orthographic top camera has no pinhole model: its image is the workspace grid")
        axes = self.data.cam_xmat[self._top_cam].reshape(3, 3) * np.array([1.0, -1.0, -1.0])  # MuJoCo -> OpenCV axes
        return CameraModel.from_pose(self.data.cam_xpos[self._top_cam], axes, self.top.fov_deg, self.image_size_px,
                                     self.image_size_px, self.top.distortion)

    def image(self, camera: str, hide_robot: bool = False) -> np.ndarray:
        """The RGB image of ``camera``, uint8 (H, W, 3), a fresh array; ``hide_robot``: without the arm
        (a scene built with ``SceneSpec.hideable_robot``)."""
        if camera == TOP_CAMERA and self._distortion is not None:
            return self._render_top("rgb", hide_robot)
        self._renderer.update_scene(self.data, camera, scene_option=self._no_robot if hide_robot else None)
        return self._renderer.render().copy()

    def top_depth(self, hide_robot: bool = False) -> np.ndarray:
        """The top camera's depth image, float32 (H, W, 1), metres.

        Orthographic camera: heights above the table top (it looks straight down from
        ``TOP_CAMERA_HEIGHT_M``, so the height is the camera's z minus a pixel's depth).
        Perspective camera: z-depth, the distance along the optical axis, as an RGB-D camera
        reports it (:meth:`CameraModel.deproject_depth` turns it into base-frame points).
        ``hide_robot`` as for :meth:`image`.
        """
        depth = self._render_in_mode(TOP_CAMERA, "depth", hide_robot)
        if self.top is not None:
            return depth.astype(np.float32)[..., None]
        return (TOP_CAMERA_HEIGHT_M - TABLE_TOP_Z_M - depth).astype(np.float32)[..., None]

    def overview(self) -> np.ndarray:
        """A frame of the ``overview`` camera, uint8 (render_size, render_size, 3): the env's ``render()``."""
        if self._overview_renderer is None:
            self._overview_renderer = make_renderer(self.model, self.render_size_px)
        self._overview_renderer.update_scene(self.data, "overview")
        return self._overview_renderer.render().copy()

    def close(self) -> None:
        """Free the renderers."""
        for r in {id(r): r for r in (self._renderer, self._top_renderer, self._overview_renderer)}.values():
            if r is not None:
                r.close()
        self._overview_renderer = None

    def _render_in_mode(self, camera: str, mode: str, hide_robot: bool = False) -> np.ndarray:
        """One render of ``camera`` in the renderer's ``"depth"`` or ``"segmentation"`` mode."""
        if camera == TOP_CAMERA and self._distortion is not None:
            return self._render_top(mode, hide_robot)
        getattr(self._renderer, f"enable_{mode}_rendering")()
        try:
            self._renderer.update_scene(self.data, camera, scene_option=self._no_robot if hide_robot else None)
            return self._renderer.render()
        finally:
            getattr(self._renderer, f"disable_{mode}_rendering")()

    def _render_top(self, mode: str, hide_robot: bool = False) -> np.ndarray:
        """The distorted perspective top image in ``mode`` (``"rgb"``, ``"depth"``, ``"segmentation"``):
        the wide ideal render resampled through the distortion maps (module docstring of
        :mod:`lerobot_eam.envs.perspective`), bilinear for colour, nearest for the rest."""
        r = self._top_renderer
        if mode != "rgb":
            getattr(r, f"enable_{mode}_rendering")()
        try:
            r.update_scene(self.data, TOP_CAMERA, scene_option=self._no_robot if hide_robot else None)
            ideal = r.render()
        finally:
            if mode != "rgb":
                getattr(r, f"disable_{mode}_rendering")()
        map_u, map_v = self._distortion
        if mode == "rgb":
            import cv2  # only a distorted camera needs OpenCV

            return cv2.remap(ideal, map_u, map_v, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        side = ideal.shape[0]
        rows = np.clip(np.rint(map_v).astype(int), 0, side - 1)
        cols = np.clip(np.rint(map_u).astype(int), 0, side - 1)
        return ideal[rows, cols]

    def robot_mask(self, camera: str) -> np.ndarray:
        """Pixels (bool, H x W) of ``camera``'s image showing any robot geom (segmentation render)."""
        seg = self._render_in_mode(camera, "segmentation")
        return np.isin(seg[..., 0], self._robot_geoms) & (seg[..., 1] == mujoco.mjtObj.mjOBJ_GEOM)

    def wrist_hand_mask(self) -> np.ndarray:
        """Wrist-image pixels (bool, H x W) showing the robot: the hand and the fingers, open.

        Fixed for the rigidly mounted camera, so rendered once, at the first call (from the env's
        reset, fingers open), and dilated by a pixel.
        """
        if self._hand_mask is None:
            robot = self.robot_mask("wrist")
            grown = robot.copy()
            grown[1:] |= robot[:-1]
            grown[:-1] |= robot[1:]
            grown[:, 1:] |= grown[:, :-1].copy()
            grown[:, :-1] |= grown[:, 1:].copy()
            self._hand_mask = grown
        return self._hand_mask

    def wrist_pixel(self, point_m: np.ndarray, tcp_position_m: np.ndarray, tcp_yaw_rad: float) -> np.ndarray | None:
        """(row, col) of a base-frame point in the wrist image for a TCP at that pose pointing
        straight down (pixels, float; row 0 at the top), or None when the point is behind the camera.

        The camera is rigidly mounted on the hand, so its pose follows from the TCP's; this is how
        a planned path is checked for keeping the object in view before the arm moves.
        """
        if self.wrist_cam is None:
            raise RuntimeError("this env has no wrist camera: set wrist_camera=True (or start_pose='random')")
        r_tcp = self.data.site_xmat[self._tcp_site].reshape(3, 3)
        r_cam = self.data.cam_xmat[self.wrist_cam].reshape(3, 3)
        offset = r_tcp.T @ (self.data.cam_xpos[self.wrist_cam] - self.data.site_xpos[self._tcp_site])
        r_plan = tcp_rotation(tcp_yaw_rad)
        cam_pos = np.asarray(tcp_position_m, dtype=np.float64) + r_plan @ offset
        local = (r_plan @ r_tcp.T @ r_cam).T @ (np.asarray(point_m, dtype=np.float64) - cam_pos)
        if local[2] >= 0.0:  # MuJoCo cameras look along their -z
            return None
        n = self.image_size_px
        focal_px = 0.5 * n / math.tan(math.radians(self.model.cam_fovy[self.wrist_cam]) / 2)
        return np.array([n / 2 - focal_px * local[1] / -local[2], n / 2 + focal_px * local[0] / -local[2]])

    def top_face_in_wrist_view(self, box_xyz_yaw, half_size_m, tcp_position_m: np.ndarray, tcp_yaw_rad: float,
                               whole: bool = True) -> bool:
        """Whether the top face of a box with centre and yaw ``box_xyz_yaw`` (base frame) and those
        half extents is in the wrist image, clear of the open hand, for a TCP at that pose: all of
        its 9 corners, edge midpoints and centre (``whole``) or at least one of them."""
        x, y, z, yaw = box_xyz_yaw
        hx, hy, hz = half_size_m
        c, s = math.cos(yaw), math.sin(yaw)
        hand = self.wrist_hand_mask()
        n = self.image_size_px
        seen = []
        for u in (-hx, 0.0, hx):
            for v in (-hy, 0.0, hy):
                px = self.wrist_pixel(np.array([x + c * u - s * v, y + s * u + c * v, z + hz]), tcp_position_m, tcp_yaw_rad)
                seen.append(px is not None and bool(np.all((px >= 0) & (px < n))) and not hand[int(px[0]), int(px[1])])
        return all(seen) if whole else any(seen)
