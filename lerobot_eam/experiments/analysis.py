"""Analyses that load trained checkpoints in-process: map equivariance, map grids, latency.

* :func:`equivariance_scores`: for an image ``x`` and a rotation ``g`` of the *image plane*,
  compare ``map(g x)`` with ``g map(x)``. Multiples of 90 degrees are ``torch.rot90`` (exact on
  the pixel grid, so an exactly equivariant net scores corr 1, rel. L2 0); other angles (C8's 45
  degrees) rotate disk-masked images (outside the disk: the table colour, see
  :func:`outside_colour`) bilinearly about the image centre and compare inside the disk shrunk
  by a margin (the resampling is not exact, so even an ideal net scores slightly
  below 1 there). The rotation and disk helpers are :mod:`lerobot_eam.backbones.equivariance`'s,
  which measure the backbones at init on synthetic images; here they measure trained
  checkpoints on rendered scenes.
* :func:`save_map_grid`: thesis Fig. 8.5 / 8.6 / 8.9 / 8.12 style grids (rows = models,
  columns = scenes).
* :func:`time_policies`: ``select_action`` latency on env observations, all checkpoints
  round-robin in one process (this machine has slow phases: only same-run ratios are reliable).

Frames: images and maps are (row, col) pixel grids of the top camera (row 0 = far edge of the
workspace, image up = base +x, image left = base +y); grasp targets are base-frame metres.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time
from pathlib import Path

import numpy as np
import torch

from lerobot_eam.backbones.equivariance import disk_mask, rotate_bilinear
from lerobot_eam.envs.configuration import HOME_CAMERA, PandaGraspConfig
from lerobot_eam.experiments.config import ExperimentConfig
from lerobot_eam.experiments.plan import SCENE_SEED, ExperimentPaths, Unit, unit_inputs
from lerobot_eam.experiments.specs import EquivarianceSpec
from lerobot_eam.experiments.store import digest, machine_info, read_json, write_json
from lerobot_eam.lerobot_cli import env_fields
from lerobot_eam.viz import save_figure

logger = logging.getLogger(__name__)


# ---------------------------------------------------------------------------------------------
# scenes and policies
# ---------------------------------------------------------------------------------------------
def home_scenes(env: PandaGraspConfig, seeds: list[int]) -> tuple[np.ndarray, np.ndarray]:
    """Home (reset-time, unoccluded) top images of ``env`` at ``seeds``: uint8 (N, H, W, 3), and the
    targets' [x, y, yaw] (N, 3), base frame, metres / radians."""
    from lerobot_eam.envs.panda_grasp import PandaGraspEnv

    sim = PandaGraspEnv(env)
    try:
        images, targets = [], []
        for s in seeds:
            obs, info = sim.reset(seed=int(s))
            images.append(obs["pixels"][HOME_CAMERA])
            targets.append(np.asarray(info["target_pose"], dtype=np.float64))
    finally:
        sim.close()
    return np.stack(images), np.stack(targets)


def images_to_tensor(images: np.ndarray) -> torch.Tensor:
    """uint8 (N, H, W, 3) -> float32 (N, 3, H, W) in [0, 1], what LeRobot feeds policies."""
    return torch.from_numpy(np.ascontiguousarray(images)).permute(0, 3, 1, 2).float() / 255.0


def load_policy(checkpoint: str | Path):
    """(policy in eval mode, pre-processor, post-processor) of a ``lerobot-train`` checkpoint, on CPU."""
    from lerobot.configs.policies import PreTrainedConfig
    from lerobot.policies.factory import get_policy_class, make_pre_post_processors

    import lerobot_eam  # noqa: F401  (registers the eam policy type)

    checkpoint = str(checkpoint)
    cfg = PreTrainedConfig.from_pretrained(checkpoint)
    policy = get_policy_class(cfg.type).from_pretrained(checkpoint).eval()
    pre, post = make_pre_post_processors(
        policy.config, pretrained_path=checkpoint, preprocessor_overrides={"device_processor": {"device": "cpu"}}
    )
    return policy, pre, post


def load_eam(checkpoint: str | Path):
    from lerobot_eam.policies.eam.modeling_eam import EAMPolicy

    return EAMPolicy.from_pretrained(str(checkpoint)).eval()


# ---------------------------------------------------------------------------------------------
# equivariance
# ---------------------------------------------------------------------------------------------
def _quarter_turns(angle_deg: float) -> int | None:
    q = angle_deg / 90.0
    return int(round(q)) % 4 if abs(q - round(q)) < 1e-9 else None


def outside_colour(images: torch.Tensor, ring_px: int = 2) -> torch.Tensor:
    """(N, 3, 1, 1) median colour of each image's outer ``ring_px`` ring: the table, robust to an object there."""
    n = images.shape[-1]
    ring = torch.ones(n, n, dtype=torch.bool)
    ring[ring_px:-ring_px, ring_px:-ring_px] = False
    return images[..., ring].median(dim=-1).values[..., None, None]


def _fill_outside(images: torch.Tensor, inside: torch.Tensor, fill: torch.Tensor) -> torch.Tensor:
    """``images`` where ``inside`` (H, W, 1 or 0) is 1, ``fill`` (N, 3, 1, 1) elsewhere."""
    return images * inside + fill * (1 - inside)


def equivariance_scores(predict_map, images: torch.Tensor, angles_deg, disk_margin_px: float = 2.0,
                        outside_fill: str = "table") -> dict:
    """Per angle: how well ``predict_map`` commutes with rotating the image plane.

    Args:
        predict_map: (N, 3, H, W) float images -> (N, 1, H, W) map logits.
        images: (N, 3, H, W) float images in [0, 1], square.
        angles_deg: rotations to test (counter-clockwise as displayed).
        outside_fill: non-grid angles only: the image outside the disk (and in the corners a
            rotation leaves empty) becomes ``"table"`` (:func:`outside_colour`) or ``"black"``.

    Returns ``{"<angle>": {"corr", "rel_l2", "peak_px", "n"}}``, means over images of: the Pearson
    correlation of ``a = map(g x)`` and ``b = g map(x)`` over the compared pixels; the relative
    error ``||a - b|| / ||b - mean(b)||``; and the distance between their argmax pixels (where
    the decoded grasp moves), pixels.
    """
    n = images.shape[-1]
    if images.ndim != 4 or images.shape[-2] != n:
        raise ValueError(f"images must be (N, 3, H, H), got {tuple(images.shape)}")
    out = {}
    with torch.no_grad():
        for angle in angles_deg:
            q = _quarter_turns(angle)
            if q is not None:
                mask = torch.ones(n, n, dtype=torch.bool)
                a = predict_map(torch.rot90(images, q, dims=(-2, -1)))
                b = torch.rot90(predict_map(images), q, dims=(-2, -1))
            else:
                # 1 px inside the inscribed circle: bilinear rotation blends zeros in at the rim.
                inside = disk_mask(n, n / 2 - 1).to(images.dtype)
                if outside_fill == "table":
                    fill = outside_colour(images)
                elif outside_fill == "black":
                    fill = torch.zeros_like(images[..., :1, :1])
                else:
                    raise ValueError(f"outside_fill must be 'table' or 'black', got {outside_fill!r}")

                x = _fill_outside(images, inside, fill)
                rad = math.radians(angle)
                # The disk is rotation invariant, so re-filling after the rotation only replaces
                # the corners the rotation left empty: g x stays a rotation of x inside the disk.
                a = predict_map(_fill_outside(rotate_bilinear(x, rad), inside, fill))
                b = rotate_bilinear(predict_map(x), rad)
                mask = disk_mask(n, n / 2 - disk_margin_px)
            a, b = a[:, 0].double(), b[:, 0].double()
            corr, rel, peak = [], [], []
            rows, cols = torch.meshgrid(torch.arange(n), torch.arange(n), indexing="ij")
            for ai, bi in zip(a, b, strict=True):
                am, bm = ai[mask], bi[mask]
                da, db = am - am.mean(), bm - bm.mean()
                corr.append(float((da * db).sum() / (da.norm() * db.norm()).clamp(min=1e-12)))
                rel.append(float((am - bm).norm() / db.norm().clamp(min=1e-12)))
                ia, ib = int(torch.argmax(am)), int(torch.argmax(bm))
                ra, ca = rows[mask][ia], cols[mask][ia]
                rb, cb = rows[mask][ib], cols[mask][ib]
                peak.append(float(math.hypot(ra - rb, ca - cb)))
            out[f"{angle:g}"] = {"corr": float(np.mean(corr)), "rel_l2": float(np.mean(rel)),
                                 "peak_px": float(np.mean(peak)), "n": len(corr)}
    return out


def checkpoint_equivariance(checkpoint: Path, envs: list[PandaGraspConfig], spec: EquivarianceSpec, seed0: int) -> dict:
    """:func:`equivariance_scores` of an EAM checkpoint on ``spec.scenes`` home images per env."""
    policy = load_eam(checkpoint)
    seeds = [seed0 + i for i in range(spec.scenes)]
    images = torch.cat([images_to_tensor(home_scenes(env, seeds)[0]) for env in envs])
    scores = equivariance_scores(policy.predict_map, images, spec.angles_deg, spec.disk_margin_px, spec.outside_fill)
    return {**dataclasses.asdict(spec), "scores": scores, "scenes": int(images.shape[0]), "scenes_per_test": spec.scenes,
            "scene_seeds": [seeds[0], seeds[-1]]}


# ---------------------------------------------------------------------------------------------
# map grids
# ---------------------------------------------------------------------------------------------
def save_map_grid(path: Path, images: np.ndarray, rows: list[tuple[str, np.ndarray]], targets_px: list[tuple[float, float]],
                  title: str) -> Path:
    """Row 0: the input images; then one row per model: its map (min-max scaled per scene) over the
    image, the decoded argmax (cyan x) and the true object centre (white o).

    ``rows``: (label, maps (N, H, W) logits); ``targets_px``: (row, col) of the object per scene.
    """
    import matplotlib.pyplot as plt

    n_scenes = images.shape[0]
    fig, axes = plt.subplots(1 + len(rows), n_scenes, figsize=(1.7 * n_scenes + 1.2, 1.7 * (1 + len(rows))), squeeze=False)
    for j in range(n_scenes):
        axes[0, j].imshow(images[j])
        axes[0, j].set_title(f"scene {j}", fontsize=8)
        for i, (_, maps) in enumerate(rows, start=1):
            m = np.asarray(maps[j], dtype=np.float64)
            m = (m - m.min()) / (np.ptp(m) + 1e-12)
            ax = axes[i, j]
            ax.imshow(m, cmap="viridis")
            r, c = np.unravel_index(int(np.argmax(m)), m.shape)
            ax.plot(c, r, "x", color="cyan", markersize=7, mew=1.5)
            tr, tc = targets_px[j]
            ax.plot(tc, tr, "o", mfc="none", mec="white", markersize=8, mew=1.0)
    axes[0, 0].set_ylabel("input", fontsize=8)
    for i, (label, _) in enumerate(rows, start=1):
        axes[i, 0].set_ylabel(label, fontsize=8)
    for ax in axes.flat:
        ax.set_xticks([])
        ax.set_yticks([])
    fig.suptitle(title, fontsize=8)
    return save_figure(fig, path, dpi=90)


# ---------------------------------------------------------------------------------------------
# latency
# ---------------------------------------------------------------------------------------------
def time_policies(checkpoints: dict[str, Path], env: PandaGraspConfig, episodes: int, seed0: int) -> dict[str, dict]:
    """``select_action`` latency of each checkpoint on env observations, round-robin per episode.

    After one untimed warm-up episode, each episode is run to its end by each policy in turn from
    the same seed; per policy:
    ``first_call_ms`` (median over episodes of the first call after ``reset()``, which runs the
    network for both EAM and ACT), ``per_step_ms`` (mean over all steps: EAM decodes once per
    episode, ACT re-plans every ``n_action_steps``, a cnn_lstm runs its network every step),
    ``median_call_ms`` (median over all calls), ``steps``, ``params``. Times are wall clock
    of ``select_action`` under ``torch.inference_mode`` (pre/post-processing excluded), ms.
    """
    from lerobot.envs.utils import preprocess_observation

    from lerobot_eam.envs.panda_grasp import PandaGraspEnv

    loaded = {label: load_policy(ckpt) for label, ckpt in checkpoints.items()}
    sim = PandaGraspEnv(env)
    first = {label: [] for label in loaded}
    every = {label: [] for label in loaded}
    try:
        # Episode -1 is an untimed warm-up: first calls build caches (EAM exports its G-CNN to plain convs).
        for ep in range(-1, episodes):
            for label, (policy, pre, post) in loaded.items():
                obs, _ = sim.reset(seed=seed0 + max(ep, 0))
                policy.reset()
                for step in range(sim.config.episode_length):
                    batch = preprocess_observation(obs)
                    batch["task"] = [sim.task]
                    batch = pre(batch)
                    t0 = time.perf_counter()
                    with torch.inference_mode():
                        action = policy.select_action(batch)
                    dt = time.perf_counter() - t0
                    if ep >= 0:
                        (first[label] if step == 0 else every[label]).append(dt)
                    action = post(action)
                    obs, _, terminated, truncated, _ = sim.step(action.cpu().numpy()[0])
                    if terminated or truncated:
                        break
    finally:
        sim.close()
    out = {}
    for label, (policy, _, _) in loaded.items():
        all_calls = first[label] + every[label]
        out[label] = {
            "first_call_ms": 1000 * float(np.median(first[label])),
            "per_step_ms": 1000 * float(np.mean(all_calls)),
            "median_call_ms": 1000 * float(np.median(all_calls)),
            "steps": len(all_calls),
            "episodes": episodes,
            "params": int(sum(p.numel() for p in policy.parameters())),
        }
    return out


# ---------------------------------------------------------------------------------------------
# post-run analyses of an experiment (replicate 0 of every cell)
# ---------------------------------------------------------------------------------------------
def run_post_analyses(cfg: ExperimentConfig, paths: ExperimentPaths, threads: int) -> None:
    """Map grids (``cfg.map_grid``) and latency timing (``cfg.timing``) into ``<exp>/analysis/``.

    Uses the replicate-0 checkpoint of every cell; skipped when the outputs exist for the same
    checkpoints and settings.
    """
    if cfg.map_grid is None and cfg.timing is None:
        return
    torch.set_num_threads(threads)
    out = paths.exp_dir / "analysis"
    ckpts = {}
    for d in cfg.datasets:
        for m in cfg.models:
            ckpts[(d.name, m.name)] = unit_inputs(cfg, Unit(d.name, m.name, 0), paths)[1].checkpoint
    if cfg.map_grid is not None:
        eam_cells = [(d, m) for (d, m) in ckpts if cfg.model(m).policy == "eam"]
        key = digest({"ckpts": [str(ckpts[c]) for c in eam_cells], "spec": dataclasses.asdict(cfg.map_grid),
                      "tests": [env_fields(cfg.test_env(cfg.datasets[0].name, t.name)) for t in cfg.tests]})
        meta = read_json(out / "maps.json")
        if meta is None or meta.get("key") != key or not all(Path(p).exists() for p in meta["files"]):
            logger.info("map grids for %d models x %d tests", len(eam_cells), len(cfg.tests))
            policies = {c: load_eam(ckpts[c]) for c in eam_cells}
            seeds = [SCENE_SEED + i for i in range(cfg.map_grid.scenes)]
            files = []
            for t in cfg.tests:
                env = cfg.test_env(eam_cells[0][0], t.name)
                images, targets = home_scenes(env, seeds)
                ws = env.workspace
                x = images_to_tensor(images)
                with torch.no_grad():
                    rows = [(f"{cfg.dataset(d).display}\n{cfg.model(m).display}" if len(cfg.datasets) > 1 else cfg.model(m).display,
                             policies[(d, m)].predict_map(x)[:, 0].numpy()) for (d, m) in eam_cells]
                targets_px = [ws.world_to_pixel(float(tx), float(ty)) for tx, ty, _ in targets]
                files.append(str(save_map_grid(out / f"maps_{t.name}.png", images, rows, targets_px,
                                               f"{cfg.title}: predicted maps\ntest: {t.display} (x decoded, o true centre)")))
            write_json(out / "maps.json", {"key": key, "files": files, "scene_seeds": [seeds[0], seeds[-1]]})
    if cfg.timing is not None:
        key = digest({"ckpts": {f"{d}__{m}": str(p) for (d, m), p in ckpts.items()}, "spec": dataclasses.asdict(cfg.timing)})
        meta = read_json(out / "timing.json")
        if meta is None or meta.get("key") != key:
            env = cfg.test_env(cfg.datasets[0].name, cfg.tests[0].name)
            logger.info("timing select_action of %d checkpoints, %d episodes each", len(ckpts), cfg.timing.episodes)
            results = time_policies({f"{d}__{m}": p for (d, m), p in ckpts.items()}, env, cfg.timing.episodes, SCENE_SEED)
            write_json(out / "timing.json", {"key": key, "env": env_fields(env), "threads": threads, "machine": machine_info(),
                                             "results": results})


__all__ = [
    "checkpoint_equivariance",
    "equivariance_scores",
    "home_scenes",
    "images_to_tensor",
    "load_policy",
    "run_post_analyses",
    "save_map_grid",
    "time_policies",
]
