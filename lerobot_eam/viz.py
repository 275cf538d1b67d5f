"""Figures people can read: dataset previews, action-map overlays, and :func:`save_figure`, which
every plot of the package saves through (headless ``Agg`` backend: never opens a window)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # headless; never opens a window
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from lerobot_eam.envs.features import GRASP_TARGET_KEY, HOME_IMAGE_KEY, TOP_CAMERA, image_key  # noqa: E402
from lerobot_eam.envs.grasp_geometry import FINGER_WIDTH_M, GRIPPER_OPENING_M  # noqa: E402
from lerobot_eam.workspace import Workspace  # noqa: E402

TOP_IMAGE_KEY = image_key(TOP_CAMERA)


def _to_hwc_uint8(img) -> np.ndarray:
    a = np.asarray(img)
    if a.ndim == 3 and a.shape[0] in (1, 3) and a.shape[-1] not in (1, 3):
        a = np.transpose(a, (1, 2, 0))
    if a.dtype != np.uint8:
        a = np.clip(a * 255.0 if a.max() <= 1.0 else a, 0, 255).astype(np.uint8)
    return a


def dataset_preview(root: str | Path, repo_id: str, out_path: str | Path, num_episodes: int = 4, num_frames: int = 5) -> Path:
    """Grid: one row per episode, frames evenly spaced over it; frame 0 marks the grasp target.

    Shows the live top camera, or ``top_home`` for a dataset recorded without it (``--no-live-camera``).
    """
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset(repo_id, root=root)
    key = _preview_image_key(ds)
    info_env = _workspace_from_dataset(ds)
    hf = ds.hf_dataset.with_format("numpy")
    ep_idx = np.asarray(hf["episode_index"])
    n_eps = min(num_episodes, ds.num_episodes)
    fig, axes = plt.subplots(n_eps, num_frames, figsize=(2.0 * num_frames, 2.1 * n_eps), squeeze=False)
    for row in range(n_eps):
        idx = np.nonzero(ep_idx == row)[0]
        picks = np.linspace(0, len(idx) - 1, num_frames).round().astype(int)
        for col, k in enumerate(picks):
            item = ds[int(idx[k])]
            ax = axes[row, col]
            ax.imshow(_to_hwc_uint8(item[key].numpy()))
            ax.set_xticks([])
            ax.set_yticks([])
            if col == 0:
                gx, gy = float(item[GRASP_TARGET_KEY][0]), float(item[GRASP_TARGET_KEY][1])
                r, c = info_env.world_to_pixel(gx, gy)
                ax.plot(c, r, "x", color="cyan", markersize=9, mew=2)
                ax.set_ylabel(f"episode {row}")
            ax.set_title(f"t={int(item['frame_index'])}", fontsize=8)
    view = "top camera" if key == TOP_IMAGE_KEY else "top view at reset"
    fig.suptitle(f"{repo_id}: {view}; x = expert grasp target (frame 0)", fontsize=10)
    return save_figure(fig, out_path, dpi=110)


def _preview_image_key(ds) -> str:
    return TOP_IMAGE_KEY if TOP_IMAGE_KEY in ds.meta.features else HOME_IMAGE_KEY


def _workspace_from_dataset(ds) -> Workspace:
    from lerobot_eam.envs.configuration import recorded_env_config

    env = recorded_env_config(ds.root)
    if env is None:
        shape = ds.meta.features[_preview_image_key(ds)]["shape"]
        return Workspace(height_px=shape[0], width_px=shape[1])
    return env.workspace


def world_to_pixel_affine(workspace: Workspace, points_xy_m) -> np.ndarray:
    """Base-frame points (N, 2) [x, y] in metres -> (N, 2) continuous pixel [row, col].

    The affine map :meth:`Workspace.world_to_pixel` defines, read off it at the workspace centre
    and two points inside, so that shapes reaching past the workspace edge (a gripper drawn at an
    object near it) can be drawn; inside the workspace it equals ``world_to_pixel``.
    """
    cx, cy = workspace.center_m
    d = 0.25 * min(workspace.size_m)
    p0 = np.array(workspace.world_to_pixel(cx, cy))
    jac = np.stack([np.array(workspace.world_to_pixel(cx + d, cy)) - p0,
                    np.array(workspace.world_to_pixel(cx, cy + d)) - p0], axis=1) / d
    pts = np.asarray(points_xy_m, dtype=np.float64).reshape(-1, 2)
    return p0 + (pts - [cx, cy]) @ jac.T


def gripper_segments_px(workspace: Workspace, xy_m: tuple[float, float], yaw_rad: float,
                        opening_m: float = GRIPPER_OPENING_M, finger_width_m: float = FINGER_WIDTH_M) -> dict:
    """A parallel-jaw grasp at base-frame ``xy_m`` and TCP yaw ``yaw_rad`` as pixel segments, by
    default the env's gripper (its open span and finger width, metres).

    Returns ``{"fingers": [(2, 2), (2, 2)], "closing": (2, 2)}``, each segment's two ends as
    [row, col]: the finger bars lie along the TCP's x axis at +-``opening_m / 2`` along its y axis
    (the fingers close along the TCP y axis, across the grasped side); the closing line joins the
    finger centres. In the image a yaw ``psi`` lies at ``psi + 90 deg - camera_yaw``
    counter-clockwise from image right (image up is base +x at camera yaw 0).
    """
    c = np.asarray(xy_m, dtype=np.float64)
    along = np.array([np.cos(yaw_rad), np.sin(yaw_rad)])  # TCP x axis, base frame
    across = np.array([-along[1], along[0]])  # TCP y axis: the closing direction
    ends = [c + k * 0.5 * opening_m * across for k in (-1.0, 1.0)]
    fingers = [world_to_pixel_affine(workspace, [e - 0.5 * finger_width_m * along, e + 0.5 * finger_width_m * along])
               for e in ends]
    return {"fingers": fingers, "closing": world_to_pixel_affine(workspace, ends)}


def box_outline_px(workspace: Workspace, xy_m: tuple[float, float], yaw_rad: float,
                   half_size_m: tuple[float, float]) -> np.ndarray:
    """The footprint of a box (half sizes along its own x, y) at ``xy_m`` with yaw ``yaw_rad``:
    (5, 2) [row, col], a closed polygon."""
    hx, hy = half_size_m
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    corners = np.array([[hx, hy], [-hx, hy], [-hx, -hy], [hx, -hy], [hx, hy]])
    rot = np.array([[c, -s], [s, c]])
    return world_to_pixel_affine(workspace, np.asarray(xy_m) + corners @ rot.T)


def _display_map(map_logits) -> np.ndarray:
    """An (H, W) or (K, H, W) (K grasp-angle channels) map as one (H, W) map, min-max scaled:
    the max over K (the best angle's score per pixel)."""
    m = np.asarray(map_logits, dtype=np.float64)
    if m.ndim == 3:
        m = m.max(axis=0)
    if m.ndim != 2:
        raise ValueError(f"map_logits must be (H, W) or (K, H, W), got shape {m.shape}")
    return (m - m.min()) / (np.ptp(m) + 1e-12)


def _draw_gripper(ax, workspace: Workspace, xy_m: tuple[float, float], yaw_rad: float, colour: str, prefix: str = "") -> None:
    """The parallel-jaw gripper of :func:`gripper_segments_px` on ``ax``: two finger bars (gid
    ``<prefix>finger``) and the dashed closing line (gid ``<prefix>closing``)."""
    seg = gripper_segments_px(workspace, xy_m, yaw_rad)
    for bar in seg["fingers"]:
        ax.plot(bar[:, 1], bar[:, 0], "-", color=colour, lw=2.5, gid=f"{prefix}finger")
    ax.plot(seg["closing"][:, 1], seg["closing"][:, 0], "--", color=colour, lw=1, gid=f"{prefix}closing")


def draw_map_overlay(
    image,
    map_logits,
    workspace: Workspace,
    decoded_xy: tuple[float, float] | None = None,
    true_xy: tuple[float, float] | None = None,
    title: str | None = None,
    decoded_yaw_rad: float | None = None,
    true_yaw_rad: float | None = None,
    true_half_size_m: tuple[float, float] | None = None,
):
    """The figure :func:`save_map_overlay` saves (open; the caller closes it)."""
    img = _to_hwc_uint8(image)
    m = _display_map(map_logits)
    fig, axes = plt.subplots(1, 3, figsize=(7.5, 2.8))
    axes[0].imshow(img)
    axes[0].set_title("input", fontsize=9)
    axes[1].imshow(m, cmap="viridis")
    axes[1].set_title("action map" + (" (max over angles)" if np.ndim(map_logits) == 3 else ""), fontsize=9)
    axes[2].imshow(img)
    axes[2].imshow(m, cmap="viridis", alpha=0.55)
    if decoded_xy is not None:
        r, c = workspace.world_to_pixel(*decoded_xy)
        for ax in axes[1:]:
            ax.plot(c, r, "x", color="cyan", markersize=10, mew=2)
            if decoded_yaw_rad is not None:
                _draw_gripper(ax, workspace, decoded_xy, decoded_yaw_rad, "cyan")
    if true_xy is not None:
        if true_yaw_rad is not None and true_half_size_m is not None:
            box = box_outline_px(workspace, true_xy, true_yaw_rad, true_half_size_m)
            axes[2].plot(box[:, 1], box[:, 0], "-", color="white", lw=1.2, gid="true_object")
        else:
            r, c = workspace.world_to_pixel(*true_xy)
            axes[2].plot(c, r, "o", mfc="none", mec="white", markersize=10, mew=1.5, gid="true_object")
    decoded = "decoded (x" + (", gripper" if decoded_yaw_rad is not None else "") + ")"
    true = " / true (" + ("outline" if true_yaw_rad is not None and true_half_size_m is not None else "o") + ")"
    axes[2].set_title(decoded + (true if true_xy is not None else ""), fontsize=9)
    h, w = m.shape
    for ax in axes:
        ax.set_xticks([])
        ax.set_yticks([])
        ax.set_xlim(-0.5, w - 0.5)  # shapes reaching past the image edge must not rescale it
        ax.set_ylim(h - 0.5, -0.5)
    if title:
        fig.suptitle(title, fontsize=9)
    return fig


def save_map_overlay(path: str | Path, image, map_logits, workspace: Workspace, decoded_xy: tuple[float, float] | None = None,
                     true_xy: tuple[float, float] | None = None, title: str | None = None, decoded_yaw_rad: float | None = None,
                     true_yaw_rad: float | None = None, true_half_size_m: tuple[float, float] | None = None) -> Path:
    """Three panels: the input image, the predicted action map, and the map over the image with the
    decoded grasp point (cyan x) and, if known, the true object (white: its outline when its yaw
    and half sizes are given, else a circle at its centre).

    ``map_logits`` is (H, W) or (K, H, W) with K grasp-angle channels (shown: the max over K),
    min-max scaled (only its argmax matters). With ``decoded_yaw_rad`` (base frame, rad) the
    decoded grasp is drawn as an oriented parallel-jaw gripper (:func:`gripper_segments_px`: two
    finger bars and the dashed closing line). ``true_half_size_m``: the object's half sizes along
    its own x, y, metres. All positions go through ``workspace``'s pixel <-> world mapping.
    """
    fig = draw_map_overlay(image, map_logits, workspace, decoded_xy, true_xy, title, decoded_yaw_rad, true_yaw_rad,
                           true_half_size_m)
    return save_figure(fig, path, dpi=90)


def save_figure(fig, path: str | Path, dpi: int, rect: tuple[float, float, float, float] | None = None) -> Path:
    """Lay out ``fig`` (``rect``: the area, in figure fractions, the axes may fill), write it to
    ``path`` (parent directories created) at ``dpi`` and close it; returns ``path``."""
    fig.tight_layout(rect=rect)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path


def save_pick_place_overlay(path: str | Path, image, pick_map, place_map, workspace: Workspace, pick, place,
                            title: str | None = None) -> Path:
    """Three panels of one pick-and-place primitive: the input image with the decoded pick (cyan) and
    place (magenta) grippers, the pick map and the place map over the image, each with its gripper.

    ``pick_map`` / ``place_map``: (H, W) or (K, H, W) logits (shown: the max over the K angle bins);
    ``pick`` / ``place``: the decoded [x, y, z, yaw] (base frame, m, rad).
    """
    return save_figure(draw_pick_place_overlay(image, pick_map, place_map, workspace, pick, place, title), path, dpi=90)


def draw_pick_place_overlay(image, pick_map, place_map, workspace: Workspace, pick, place, title: str | None = None):
    """The figure :func:`save_pick_place_overlay` saves (open; the caller closes it)."""
    img = _to_hwc_uint8(image)
    fig, axes = plt.subplots(1, 3, figsize=(7.5, 2.8))
    poses = {"pick": (pick, "cyan"), "place": (place, "magenta")}
    panels = [("input, decoded pick / place", None, ("pick", "place")),
              ("pick map (max over angles)", pick_map, ("pick",)),
              ("place map, given the pick", place_map, ("place",))]
    for ax, (label, logits, drawn) in zip(axes, panels, strict=True):
        ax.imshow(img)
        if logits is not None:
            ax.imshow(_display_map(logits), cmap="viridis", alpha=0.6)
        for name in drawn:
            target, colour = poses[name]
            _draw_gripper(ax, workspace, (float(target[0]), float(target[1])), float(target[3]), colour, prefix=f"{name}_")
        ax.set_title(label, fontsize=9)
        ax.set_xticks([])
        ax.set_yticks([])
        ax.set_xlim(-0.5, img.shape[1] - 0.5)
        ax.set_ylim(img.shape[0] - 0.5, -0.5)
    if title:
        fig.suptitle(title, fontsize=9)
    return fig
