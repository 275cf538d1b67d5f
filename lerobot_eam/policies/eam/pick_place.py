"""EAM pick-and-place: training labels, the place map's training and decoding, and the switching action head.

Mixed into :class:`~lerobot_eam.policies.eam.modeling_eam.EAMPolicy`; used only with
``EAMConfig.pick_place`` (a dataset with ``place_target``), so the single-grasp policy, its
parameters and its checkpoints are untouched. Frames and units: picks and places are
[x, y, z, yaw] in the robot base frame (m, rad; z the TCP height above the table top), the
primitive's pick (``grasp_target``, where the gripper closes) and place (``place_target``, where it
opens); maps as in :mod:`.place`.
"""

from __future__ import annotations

import logging
import math
from collections import deque
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import torch
from torch import Tensor

from lerobot_eam.envs.features import GRASP_TARGET_KEY, PLACE_TARGET_KEY, PRIMITIVE_INDEX_KEY, TCP_DIM

from .action_head import PickPlaceActor
from .augment import augment_batch, free_centres, move_discs
from .decode import LEARNED_HEIGHT_UNIT_M, decode_height, peak_cells, values_at_pixels
from .maps import eam_loss, height_loss, make_orientation_targets, prior_logit
from .overlays import write_overlays
from .place import (
    make_place_backbone,
    pick_marker,
    pick_pixels,
    place_height_conv,
    place_height_from_depth,
    place_outputs,
)

TARGET_KEYS = (GRASP_TARGET_KEY, PLACE_TARGET_KEY)


def read_target_table(root: str | Path) -> dict:
    """``grasp_target`` and ``place_target`` of every frame of the dataset at ``root``, by LeRobot's frame ``index``.

    Returns ``{key: float32 (num_frames, 4)}``, row ``i`` = frame ``index == i`` (NaN for an index no
    file holds), read from the dataset's parquet files (these columns only, no image), and under
    ``primitive_index`` the primitives per episode (its largest value + 1) when the dataset has it.
    LeRobot's pre-processor passes only ``observation.*``, ``action`` and metadata such as ``index``
    to a policy, and in a pick-and-place dataset ``action`` changes between the pick and the place.
    """
    files = sorted((Path(root) / "data").rglob("*.parquet"))
    if not files:
        raise FileNotFoundError(f"no parquet data files under {Path(root) / 'data'}: not a LeRobot v3 dataset root")
    has_count = PRIMITIVE_INDEX_KEY in pq.read_schema(files[0]).names
    tables = [pq.read_table(f, columns=["index", *TARGET_KEYS, *([PRIMITIVE_INDEX_KEY] if has_count else [])])
              for f in files]
    index = np.concatenate([t.column("index").to_numpy() for t in tables])
    out = {}
    if has_count:
        prim = np.concatenate([np.asarray(t.column(PRIMITIVE_INDEX_KEY).to_pylist(), dtype=np.int64).reshape(-1)
                               for t in tables])
        out[PRIMITIVE_INDEX_KEY] = int(prim.max()) + 1
    for key in TARGET_KEYS:
        rows = np.concatenate([np.stack(t.column(key).to_numpy(zero_copy_only=False)) for t in tables])
        dense = np.full((int(index.max()) + 1, 4), np.nan, dtype=np.float32)
        dense[index] = rows.reshape(len(index), 4)
        out[key] = torch.from_numpy(dense)
    return out


logger = logging.getLogger(__name__)

# A pick-and-place training whose pick or place yaw error, averaged over its last UNFITTED_WINDOW_BATCHES
# training batches, is above this has not fitted its angle maps: fitted trainings end at 1-2 deg, and
# the env's place tolerance is 10 deg.
UNFITTED_YAW_DEG = 5.0
# What lerobot-train logs of them (forward's info): the mean yaw error of each logged interval's batches, deg.
YAW_ERROR_LOG_KEYS = ("pick_yaw_error_deg", "place_yaw_error_deg")
UNFITTED_WINDOW_BATCHES = 50


class PickPlaceMixin:
    """The pick-and-place part of ``EAMPolicy`` (module docstring); needs the policy's backbone helpers."""

    def _init_pick_place(self, dataset_meta) -> None:
        cfg = self.config
        self._target_table: dict[str, Tensor] | None = None  # a plain dict: never in state_dict()
        self.place_net = None
        # Yaw errors of the latest training batches, per map: reported where LeRobot saves a checkpoint.
        self._recent_yaw_errors_deg = {name: deque(maxlen=UNFITTED_WINDOW_BATCHES) for name in ("pick", "place")}
        if not cfg.pick_place:
            return
        if dataset_meta is not None:  # LeRobot's training start (validate_dataset has checked the task)
            self._target_table = read_target_table(dataset_meta.root)
            count = self._target_table.pop(PRIMITIVE_INDEX_KEY, None)
            if cfg.primitives is None and count is not None:
                cfg.primitives = count  # saved with the config: evaluation has no dataset
        # Without depth the release height is learned (an invariant output channel); with it, depth decides.
        self.place_net = make_place_backbone(
            cfg.backbone, in_channels=3 + int(cfg.use_depth), feature_dim=cfg.place_feature_dim,
            height_channel=not cfg.use_depth, fields=cfg.place_fields, base_width=cfg.base_width, depth=cfg.depth, kernel_size=cfg.kernel_size,
            padding_mode=cfg.padding_mode, antialias=cfg.antialias, num_angles=cfg.num_angles if cfg.place_fields == "direct" else None,
        )
        if cfg.place_fields == "direct" and cfg.head_init == "prior":  # the pick map's start: flat at the best constant
            self.place_net.init_head(bias=prior_logit(self.workspace, cfg.map_type, cfg.loss, cfg.num_angles, cfg.angle_target,
                                                      cfg.grasp_yaw_period_rad, cfg.map_sigma_px), weight_std=cfg.head_init_std)
        if not cfg.use_depth:  # start the learned release height flat at the grasp height
            conv = place_height_conv(self.place_net)
            with torch.no_grad():
                conv.weight[-1].normal_(0.0, cfg.head_init_std)
                conv.bias[-1].fill_(cfg.grasp_height_m / LEARNED_HEIGHT_UNIT_M)
        self.pick_place_schedule = cfg.pick_place_schedule.scaled_to_fps(cfg.fps)

    def _new_actor(self) -> PickPlaceActor | None:
        cfg = self.config
        if not cfg.pick_place:
            return None
        return PickPlaceActor(self._pick_rows, self._place_rows, self.pick_place_schedule,
                              (cfg.holding_gripper_min, cfg.holding_gripper_max), cfg.primitives)

    # -- training ------------------------------------------------------------------------------
    def pick_place_labels(self, batch: dict[str, Tensor]) -> tuple[Tensor, Tensor]:
        """The batch's picks and places, each (B, 4) float32: from the batch itself, else by frame ``index``."""
        if all(k in batch for k in TARGET_KEYS):
            got = [batch[k].to(torch.float32) for k in TARGET_KEYS]
            return got[0].reshape(-1, 4), got[1].reshape(-1, 4)
        if self._target_table is None or "index" not in batch:
            raise KeyError(
                f"the training batch has no {list(TARGET_KEYS)} and this policy holds no label table (it reads one "
                "from the dataset when LeRobot builds it with the dataset's metadata, as lerobot-train does): train "
                "with lerobot-train on a pick-and-place dataset (`python -m datasets_gen --task stack ...`)"
            )
        index = batch["index"].reshape(-1).long().cpu()
        pick, place = (self._target_table[k][index] for k in TARGET_KEYS)
        if torch.isnan(pick).any() or torch.isnan(place).any():
            raise ValueError(f"frames {index.tolist()} are not in the label table read at training start")
        device = self._image(batch).device
        return pick.to(device), place.to(device)

    def forward_pick_place(self, batch: dict[str, Tensor]) -> tuple[Tensor, dict]:
        """Pick loss on ``grasp_target`` + ``place_loss_weight`` x place loss on ``place_target`` (the true pick given)."""
        cfg, ws = self.config, self.workspace
        pick, place = self.pick_place_labels(batch)
        depth, images = self._depth(batch), self._image(batch)
        if self.training:  # the configured rigid augmentation (none by default)
            images, depth, (pick, place) = augment_batch(cfg, ws, images, depth, [pick, place])
        x = self._network_input(images, depth)
        out = self.backbone(x) if self.training else self.exported_backbone()(x)
        logits, height = (out[:, :-1], out[:, -1:]) if self.learns_height else (out, None)
        place_in, place_picks = x, pick
        if self.training and cfg.place_held_radius_m:
            place_in, place_picks = self._held_moved(images, depth, pick, place)
        place_logits, place_h = self._place_logits(place_in, place_picks)
        every = torch.ones(pick.shape[0], dtype=torch.bool, device=pick.device)
        losses, info = [], {}
        for name, lg, h, label, weight in (("pick", logits, height, pick, 1.0), ("place", place_logits, place_h, place, cfg.place_loss_weight)):
            target, peak = make_orientation_targets(ws, label[:, :2], label[:, 3], cfg.num_angles, cfg.map_type,
                                                    cfg.angle_target, cfg.grasp_yaw_period_rad, cfg.map_sigma_px)
            loss = eam_loss(lg, target.to(lg), kind=cfg.loss, peak=peak)
            if h is not None:
                loss = loss + cfg.height_loss_weight * height_loss(h, ws, label[:, :2], label[:, 2], every)
            losses.append(weight * loss)
            info[f"{name}_loss"] = float(loss.detach())
            with torch.no_grad():
                got = self._decode_logits(lg.detach()).to(label)
                err = torch.linalg.vector_norm(got[:, :2] - label[:, :2], dim=-1)
                info[f"{name}_decode_error_mm"] = float(err.mean() * 1000)
                info[f"{name}_yaw_error_deg"] = float(self._yaw_error(got[:, 2], label[:, 3]).mean().rad2deg())
        if self.training:
            self._recent_decode_errors_mm.append(info["pick_decode_error_mm"])
            for name, recent in self._recent_yaw_errors_deg.items():
                recent.append(info[f"{name}_yaw_error_deg"])
        info["decode_error_mm"] = info["pick_decode_error_mm"]
        return losses[0] + losses[1], info

    def warn_if_yaw_unfitted(self) -> dict[str, float]:
        """Log a warning when the latest training batches' pick or place yaw is far from its labels.

        Returns each map's mean yaw error (deg) over the last ``UNFITTED_WINDOW_BATCHES`` training
        batches ({} before any). Above ``UNFITTED_YAW_DEG`` the angle maps have not fitted the
        demonstrations, and places miss the env's 10-deg tolerance: from some initialisations the
        place yaw stays on such a plateau far beyond the usual step count, while another ``--seed``
        on the same demonstrations fits it (RESULTS "Pick and place").
        """
        means = {name: sum(r) / len(r) for name, r in self._recent_yaw_errors_deg.items() if r}
        for name, mean_deg in means.items():
            if mean_deg > UNFITTED_YAW_DEG:
                logger.warning(
                    "EAM %s yaw error on the last %d training batches is %.1f deg (> %.0f deg): the %s map's "
                    "angles have not fitted the demonstrations. Train again with another --seed, or longer (--steps)",
                    name, len(self._recent_yaw_errors_deg[name]), mean_deg, UNFITTED_YAW_DEG, name)
        return means

    def _held_moved(self, images: Tensor, depth: Tensor | None, picks: Tensor, places: Tensor) -> tuple[Tensor, Tensor]:
        """The place network's training input and picks: the held object's disc (``place_held_radius_m``
        about each pick) turned by a random angle and, with ``place_held_move``, put down at a random
        free spot, in image and depth (:func:`.augment.move_discs`); the picks moved with it."""
        cfg, ws = self.config, self.workspace
        rows, cols, _ = pick_pixels(ws, picks[:, [0, 1, 3]])
        angle = torch.rand(picks.shape[0]) * 2 * math.pi
        radius_px = cfg.place_held_radius_m / min(ws.metres_per_px)
        to_rows, to_cols, picks = rows, cols, picks.clone()
        if cfg.place_held_move:
            place_rows, place_cols, _ = pick_pixels(ws, places[:, [0, 1, 3]])
            to_rows, to_cols, found = free_centres(ws.height_px, ws.width_px, place_rows, place_cols, radius_px)
            to_rows, to_cols = torch.where(found, to_rows, rows.float().cpu()), torch.where(found, to_cols, cols.float().cpu())
            x_m, y_m = ws.pixel_to_world(to_rows.double().numpy(), to_cols.double().numpy())
            picks[:, 0], picks[:, 1] = torch.as_tensor(x_m).to(picks), torch.as_tensor(y_m).to(picks)
        moved = [None if t is None else move_discs(t, rows, cols, angle.to(t.device), radius_px, to_rows, to_cols)
                 for t in (images, depth)]
        return self._network_input(*moved), picks

    def _place_logits(self, x: Tensor, picks: Tensor) -> tuple[Tensor, Tensor | None]:
        """Place logits (B, K, H, W) and the learned release height (B, 1, H, W) or None, given the network input and picks (B, 4)."""
        rows, cols, phi = pick_pixels(self.workspace, picks[:, [0, 1, 3]])
        net = self.place_net if self.training else self._exported(self.place_net)
        if self.config.place_fields == "direct":
            out = net(torch.cat([x, pick_marker(rows, cols, *x.shape[-2:]).to(x)], dim=1))
            return (out, None) if self.config.use_depth else (out[:, :-1], out[:, -1:])
        group = self.place_net.group if self.config.place_fields == "regular" else None  # None: scalar fields
        return place_outputs(net(x), rows, cols, phi, self.config.num_angles, self.config.place_crop_px,
                             self.config.place_feature_dim, group)

    # -- acting --------------------------------------------------------------------------------
    def predict_place(self, images: Tensor, picks: Tensor, depth_m: Tensor | None = None) -> tuple[Tensor, Tensor | None]:
        """Place logits (B, K, H, W) (and the learned height or None) from the top image (B, 3, H, W) and picks (B, 4)."""
        return self._place_logits(self._network_input(images, depth_m), picks.to(torch.float32))

    @torch.no_grad()
    def decode_place(self, batch: dict[str, Tensor], picks: Tensor) -> Tensor:
        """Places (B, 4) [x, y, z, yaw] (base frame, m, rad) for the picks (B, 4) [x, y, z, yaw] made in ``batch``'s scene.

        x, y and yaw decode through the pick map's decoder; z is :func:`place_height_from_depth` of the
        depth at the place pixel with ``use_depth``, else the learned channel there.
        """
        images, depth = self._image(batch), self._depth(batch)
        logits, height = self.predict_place(images, picks, depth)
        self.last_place_map = logits
        got = self._decode_logits(logits)
        _, rows, cols = peak_cells(logits)
        if self.config.use_depth:
            depth_m = self._checked_depth(depth, images if images.ndim == 4 else images[None])
            surface = values_at_pixels(depth_m.to(got), rows, cols)
            z = place_height_from_depth(surface, picks[:, 2].to(got), self.config.place_clearance_m)
        else:
            z = decode_height("learned", rows, cols, height_map=height).to(got)
        place = torch.cat([got[:, :2], z[:, None], got[:, 2:]], dim=1).to(torch.float32)
        if self.config.overlay_dir:
            self._overlays_written = write_overlays(self.config, self.workspace, images if images.ndim == 4 else images[None],
                                                    logits, place, self._overlays_written, prefix="place")
        return place

    def _pick_place_action(self, batch: dict[str, Tensor], advance: bool) -> Tensor:
        state = batch.get("observation.state")
        if state is None or state.shape[-1] != TCP_DIM:
            raise ValueError(
                "a pick-and-place policy reads the gripper from observation.state (the 5-D TCP state "
                f"[x, y, z, yaw, gripper]) to choose pick or place; got {None if state is None else tuple(state.shape)}"
            )
        return self._actor.next_action(batch, state.reshape(-1, TCP_DIM), advance=advance)

    def _rows_of(self, batch: dict[str, Tensor], rows: Tensor) -> dict[str, Tensor]:
        keys = [self.config.image_key] + ([self.config.depth_key] if self.config.use_depth else [])
        sub = {}
        for k in keys:
            if k in batch:
                v = batch[k] if batch[k].ndim == 4 else batch[k][None]
                sub[k] = v[rows.to(v.device)]
        return sub

    def _pick_rows(self, batch: dict[str, Tensor], rows: Tensor) -> Tensor:
        return self.decode_pose(self._rows_of(batch, rows))

    def _place_rows(self, batch: dict[str, Tensor], rows: Tensor, picks: Tensor) -> Tensor:
        return self.decode_place(self._rows_of(batch, rows), picks)
