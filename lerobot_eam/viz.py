"""Figures people can read: dataset previews, action-map overlays, and :func:`save_figure`, which
every plot of the package saves through (headless ``Agg`` backend: never opens a window)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # headless; never opens a window
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from lerobot_eam.envs.configuration import TOP_CAMERA, image_key  # noqa: E402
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
    """Grid: one row per episode, frames evenly spaced over it; frame 0 marks the grasp target."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset(repo_id, root=root)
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
            ax.imshow(_to_hwc_uint8(item[TOP_IMAGE_KEY].numpy()))
            ax.set_xticks([])
            ax.set_yticks([])
            if col == 0:
                gx, gy = float(item["grasp_target"][0]), float(item["grasp_target"][1])
                r, c = info_env.world_to_pixel(gx, gy)
                ax.plot(c, r, "x", color="cyan", markersize=9, mew=2)
                ax.set_ylabel(f"episode {row}")
            ax.set_title(f"t={int(item['frame_index'])}", fontsize=8)
    fig.suptitle(f"{repo_id}: top camera; x = expert grasp target (frame 0)", fontsize=10)
    return save_figure(fig, out_path, dpi=110)


def _workspace_from_dataset(ds) -> Workspace:
    from lerobot_eam.envs.configuration import recorded_env_config

    env = recorded_env_config(ds.root)
    if env is None:
        shape = ds.meta.features[TOP_IMAGE_KEY]["shape"]
        return Workspace(height_px=shape[0], width_px=shape[1])
    return env.workspace


def save_map_overlay(
    path: str | Path,
    image,
    map_logits,
    workspace: Workspace,
    decoded_xy: tuple[float, float] | None = None,
    true_xy: tuple[float, float] | None = None,
    title: str | None = None,
) -> Path:
    """Three panels: the input image, the predicted action map, and the map over the image with the
    decoded grasp point (cyan x) and, if known, the true object centre (white circle).

    ``map_logits`` is (H, W); it is shown min-max scaled (only its argmax matters).
    """
    img = _to_hwc_uint8(image)
    m = np.asarray(map_logits, dtype=np.float64)
    m = (m - m.min()) / (np.ptp(m) + 1e-12)
    fig, axes = plt.subplots(1, 3, figsize=(7.5, 2.8))
    axes[0].imshow(img)
    axes[0].set_title("input", fontsize=9)
    axes[1].imshow(m, cmap="viridis")
    axes[1].set_title("action map", fontsize=9)
    axes[2].imshow(img)
    axes[2].imshow(m, cmap="viridis", alpha=0.55)
    if decoded_xy is not None:
        r, c = workspace.world_to_pixel(*decoded_xy)
        for ax in axes[1:]:
            ax.plot(c, r, "x", color="cyan", markersize=10, mew=2)
    if true_xy is not None:
        r, c = workspace.world_to_pixel(*true_xy)
        axes[2].plot(c, r, "o", mfc="none", mec="white", markersize=10, mew=1.5)
    axes[2].set_title("decoded (x)" + (" / true (o)" if true_xy is not None else ""), fontsize=9)
    for ax in axes:
        ax.set_xticks([])
        ax.set_yticks([])
    if title:
        fig.suptitle(title, fontsize=9)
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
