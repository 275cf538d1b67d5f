"""EAMPolicy: action map -> grasp point -> scheduled TCP actions (thesis ch. 7)."""

from __future__ import annotations

import logging
from collections import deque
from pathlib import Path

import numpy as np
import torch
from lerobot.policies.pretrained import PreTrainedPolicy
from torch import Tensor, nn

from lerobot_eam.backbones import make_backbone
from lerobot_eam.envs.schedule import schedule_action
from lerobot_eam.policies.images import metre_depth, unit_float_images
from lerobot_eam.rectify import Rectifier

from .augment import augment_batch
from .config_checks import DEPTH_UNIT_HINT, MAX_DEPTH_M, MAX_Z_DEPTH_M, calibration_camera, rectify_plane_m
from .configuration_eam import EAMConfig
from .decode import (
    LEARNED_HEIGHT_UNIT_M,
    angle_scores,
    decode_grasp,
    decode_height,
    decode_map,
    peak_cells,
    smooth_logits,
    yaw_error_rad,
)
from .maps import eam_loss, height_loss, make_orientation_targets, make_target_maps, prior_logit
from .overlays import write_overlays
from .pick_place import PickPlaceMixin

logger = logging.getLogger(__name__)

# A training whose mean decode error over its last NO_PEAK_WINDOW_BATCHES batches is above this
# learnt no usable peak: well above what trainings that lift end at, and beyond the rectangle's
# grasp region across its short side.
NO_PEAK_DECODE_ERROR_MM = 20.0
NO_PEAK_WINDOW_BATCHES = 50
# The network reads depth in decimetres: the 2-10 cm objects are 0.2-1, the range of the RGB channels.
DEPTH_INPUT_UNIT_M = 0.1


__all__ = ["EAMPolicy", "prior_logit", "yaw_error_rad"]


class EAMPolicy(PickPlaceMixin, PreTrainedPolicy):
    """Predicts *where* and *how* to grasp: a map aligned with the top image, decoded to (x, y, yaw).

    ``forward`` trains the map against the thesis' target map built from the grasp label (times
    an angle target over the map's angle bins with ``predict_yaw``); ``select_action`` decodes the
    map (once per episode by default) and emits the expert's hover / descend / close / lift
    schedule to that grasp as absolute 5-D TCP actions, the decoded yaw in every one. With
    ``use_depth`` the depth image is a 4th input channel and the grasp z is decoded at the chosen
    pixel (``height_source``); without it z is the fixed ``grasp_height_m``. With ``pick_place``
    a second network gives the pick-conditioned place map and the action head picks or places by
    the gripper state (:mod:`.pick_place`).

    Example:
        lerobot-train --policy.type=eam --policy.backbone=C8 --dataset.repo_id=me/rect75 \\
            --dataset.root=hub/me/rect75 --policy.push_to_hub=false --steps=600
    """

    config_class = EAMConfig
    name = "eam"

    def __init__(self, config: EAMConfig, dataset_stats: dict | None = None, dataset_meta=None, **kwargs):
        super().__init__(config)
        config.validate_features()
        if dataset_meta is not None:  # LeRobot's training start; evaluation loads without a dataset
            config.validate_dataset(dataset_meta)
        self.config = config
        self.backbone = make_backbone(
            config.backbone, in_channels=3 + int(config.use_depth), base_width=config.base_width, depth=config.depth,
            kernel_size=config.kernel_size, padding_mode=config.padding_mode, antialias=config.antialias,
            num_angles=config.num_angles if config.predict_yaw else None, height_channel=self.learns_height,
        )
        self.workspace = config.workspace()
        camera = calibration_camera(config)  # --policy.calibration: every image read is rectified onto the grid
        self._rectifier = None if camera is None else Rectifier(camera, self.workspace, rectify_plane_m(config))
        if config.head_init == "prior":
            self.backbone.init_head(bias=prior_logit(
                self.workspace, config.map_type, config.loss, config.num_angles if config.predict_yaw else None,
                config.angle_target, config.grasp_yaw_period_rad, config.map_sigma_px,
            ), weight_std=config.head_init_std)
            if self.learns_height:  # start at the fixed height: the nominal object's grasp
                self.backbone.init_height_head(bias=config.grasp_height_m / LEARNED_HEIGHT_UNIT_M)
        self.schedule = config.schedule.scaled_to_fps(config.fps)
        # The eval-time plain-conv copy of the backbone, in a dict so that nn.Module does not
        # register it: it must never enter state_dict() / parameters() (save_pretrained would write
        # it and from_pretrained refuse the file). Keyed by a fingerprint of the weights.
        self._export_cache: dict[int, tuple[tuple, nn.Module]] = {}
        self._overlays_written = 0
        # Decode errors of the latest training batches: LeRobot saves a checkpoint at the last step
        # (and every save_freq), and that is where a training that learnt no peak is reported.
        self._recent_decode_errors_mm: deque[float] = deque(maxlen=NO_PEAK_WINDOW_BATCHES)
        self._init_pick_place(dataset_meta)
        self.reset()

    @property
    def learns_height(self) -> bool:
        """Whether the backbone has the learned height channel (``use_depth`` and ``height_source="learned"``)."""
        return self.config.use_depth and self.config.height_source == "learned"

    # -- LeRobot API -----------------------------------------------------------------------------
    def _save_pretrained(self, save_directory: Path, state_dict: dict[str, Tensor] | None = None) -> None:
        super()._save_pretrained(save_directory, state_dict=state_dict)
        self.warn_if_no_peak()
        self.warn_if_yaw_unfitted()

    def warn_if_no_peak(self) -> float | None:
        """Log a warning when the latest training batches decode far from their labels.

        Returns the mean decode error (mm) over the last ``NO_PEAK_WINDOW_BATCHES`` training
        batches, or None before any training step. Above ``NO_PEAK_DECODE_ERROR_MM`` the map has
        no usable peak: the policy would grasp at the wrong place.
        """
        if not self._recent_decode_errors_mm:
            return None
        mean_mm = sum(self._recent_decode_errors_mm) / len(self._recent_decode_errors_mm)
        if mean_mm > NO_PEAK_DECODE_ERROR_MM:
            if (self.config.loss, self.config.map_type) == ("softmax_ce", "gaussian"):
                fix = "Train longer (--steps), or check that the images show the object the labels point at"
            else:
                fix = ("Train with the default recipe, --policy.loss=softmax_ce --policy.map_type=gaussian (sigmoid "
                       "maps can stay flat for hundreds of steps from some initialisations), or train longer")
            logger.warning(
                "EAM decode error on the last %d training batches is %.1f mm (> %.0f mm): the action map "
                "has no usable peak. %s", len(self._recent_decode_errors_mm), mean_mm, NO_PEAK_DECODE_ERROR_MM, fix,
            )
        return mean_mm

    @classmethod
    def _load_as_safetensor(cls, model, model_file: str, map_location: str, strict: bool):
        # Always strict: LeRobot loads with strict=False, which would silently keep random weights
        # for any tensor missing from a truncated or mismatched checkpoint.
        try:
            return super()._load_as_safetensor(model, model_file, map_location, strict=True)
        except Exception as e:
            raise RuntimeError(
                f"cannot load EAM weights from {model_file}: {e}\nThe file is corrupt, or was saved "
                "for another backbone / width / depth than its config.json describes."
            ) from e

    def get_optim_params(self):
        return self.parameters()

    def reset(self) -> None:
        """Call at the start of every episode: forgets the decoded grasp and restarts the schedule."""
        self._step = 0
        self._grasp: Tensor | None = None  # (B, 4) [x, y, z, yaw], base frame, m and rad
        self.last_map: Tensor | None = None
        self.last_place_map: Tensor | None = None
        self._actor = self._new_actor()  # pick_place: the per-episode pick / place state

    def train(self, mode: bool = True):
        self._export_cache.clear()  # weights will change: rebuild the plain-conv copy when next needed
        return super().train(mode)

    def exported_backbone(self) -> nn.Module:
        """The backbone as plain convs (what eval runs), rebuilt whenever a weight or buffer changed."""
        return self._exported(self.backbone)

    def _exported(self, net: nn.Module) -> nn.Module:
        """``net.export()`` in eval mode, cached per network until one of its weights or buffers changes.

        The fingerprint covers in-place updates (optimizer steps, ``load_state_dict``: the tensors'
        version counters) and ``.to()`` (storage, device, dtype), so the copy never goes stale.
        """
        tensors = [*net.parameters(), *net.buffers()]
        key = tuple((t.data_ptr(), t._version, t.device, t.dtype) for t in tensors)
        cached = self._export_cache.get(id(net))
        if cached is None or cached[0] != key:
            cached = self._export_cache[id(net)] = (key, net.export().eval())
        return cached[1]

    def forward(self, batch: dict[str, Tensor]) -> tuple[Tensor, dict]:
        if self.config.pick_place:
            return self.forward_pick_place(batch)
        key = self.config.label_key
        if key not in batch:
            raise KeyError(
                f"training batch has no {key!r} (the grasp label: its [..., :2] is the grasp x, y in the base "
                f"frame, m, [..., 3] the yaw, rad); found {sorted(batch)}. LeRobot's pre-processor keeps only "
                "observation.*, action and its metadata keys, so use --policy.label_key=action (the default: every "
                "action frame of a datasets_gen demonstration holds the grasp x, y and yaw)"
            )
        label = batch[key].to(torch.float32)
        if label.ndim == 3:  # (B, T, D) if a delta window was requested
            label = label[:, 0]
        depth, images = self._depth(batch), self._image(batch)
        if self.training:  # the configured rigid augmentation (none by default)
            images, depth, (label,) = augment_batch(self.config, self.workspace, images, depth, [label])
        label_xy = label[..., :2]
        logits, height = self.predict_outputs(images, depth)
        cfg = self.config
        if cfg.predict_yaw:
            target, peak = make_orientation_targets(self.workspace, label_xy, label[..., 3], cfg.num_angles,
                                                    cfg.map_type, cfg.angle_target, cfg.grasp_yaw_period_rad,
                                                    cfg.map_sigma_px)
            loss = eam_loss(logits, target.to(logits), kind=cfg.loss, peak=peak)
        else:
            target = make_target_maps(self.workspace, label_xy, kind=cfg.map_type, sigma_px=cfg.map_sigma_px).to(logits)
            loss = eam_loss(logits, target, kind=cfg.loss)
        # The schedule holds z at the grasp height while it descends and closes (below the hover height).
        has_height = label[..., 2] < self.schedule.hover_height_m
        if height is not None:
            loss = loss + cfg.height_loss_weight * height_loss(height, self.workspace, label_xy, label[..., 2], has_height)
        with torch.no_grad():
            grasp = self._decode_pose(logits.detach(), depth, None if height is None else height.detach()).to(label)
            err = torch.linalg.vector_norm(grasp[:, :2] - label_xy, dim=-1)
        decode_error_mm = float(err.mean() * 1000)
        if self.training:
            self._recent_decode_errors_mm.append(decode_error_mm)
        info = {"decode_error_mm": decode_error_mm, "within_1cm": float((err < 0.01).float().mean())}
        if cfg.predict_yaw:
            info["yaw_error_deg"] = float(self._yaw_error(grasp[:, 3], label[..., 3]).mean().rad2deg())
        if cfg.use_depth and bool(has_height.any()):
            info["height_error_mm"] = float((grasp[:, 2] - label[..., 2]).abs()[has_height].mean() * 1000)
        return loss, info

    def predict_map(self, images: Tensor, depth_m: Tensor | None = None) -> Tensor:
        """(B, 3, H, W) images (and with ``use_depth`` (B, 1, H, W) depth, m) -> (B, K or 1, H, W) map logits.

        K = num_angles with predict_yaw; see :meth:`predict_outputs` for the inputs' checks.
        """
        return self.predict_outputs(images, depth_m)[0]

    def predict_outputs(self, images: Tensor, depth_m: Tensor | None = None) -> tuple[Tensor, Tensor | None]:
        """The map logits (B, K or 1, H, W) and the learned height channel (B, 1, H, W) or None; clear errors.

        Images are float in [0, 1] (what LeRobot's dataset and ``preprocess_observation`` give), or
        uint8, converted by LeRobot's own rule ``/ 255``. Other integer dtypes and float values
        outside [0, 1] (e.g. a 0..255 float image) are rejected: scaled wrongly they would silently
        give another grasp point. ``depth_m`` (``use_depth`` only, required then): heights above the
        table top, metres, the image's size; a depth map in millimetres is rejected.
        """
        net = self.backbone if self.training else self.exported_backbone()
        out = net(self._network_input(images, depth_m))
        if self.learns_height:
            return out[:, :-1], out[:, -1:]
        return out, None

    def _network_input(self, images: Tensor, depth_m: Tensor | None) -> Tensor:
        """The checked (B, 3 (+1 depth), H, W) input of the networks (see :meth:`predict_outputs`)."""
        images = unit_float_images(images, self.config.image_key)
        if images.ndim == 3:
            images = images.unsqueeze(0)
        if images.ndim != 4 or images.shape[1] != 3:
            raise ValueError(f"{self.config.image_key} must be (B, 3, H, W), got {tuple(images.shape)}")
        n = self.workspace.height_px
        if tuple(images.shape[-2:]) != (n, n):
            raise ValueError(
                f"{self.config.image_key} is {tuple(images.shape[-2:])} px but this policy was trained on {n}x{n} "
                f"images (the action map must match the workspace grid): evaluate with --env.image_size={n}"
            )
        weight = next(self.backbone.parameters())
        images = images.to(device=weight.device, dtype=weight.dtype)
        if self.config.use_depth:
            depth_m = self._checked_depth(depth_m, images)
            images = torch.cat([images, depth_m.to(images) / DEPTH_INPUT_UNIT_M], dim=1)
        elif depth_m is not None:
            raise ValueError("this policy was trained without depth (use_depth=false): pass no depth image")
        return images

    def _checked_depth(self, depth_m: Tensor | None, images: Tensor) -> Tensor:
        key = self.config.depth_key
        if depth_m is None:
            raise ValueError(
                f"this policy reads depth (use_depth=true) but got no {key!r}: evaluate with --env.depth_camera=true, "
                "or train on a dataset made with `python -m datasets_gen --depth-camera`"
            )
        depth_m = metre_depth(depth_m, key, MAX_DEPTH_M, DEPTH_UNIT_HINT)
        if depth_m.ndim == 3:
            depth_m = depth_m.unsqueeze(0)
        want = (images.shape[0], 1, *images.shape[-2:])
        if tuple(depth_m.shape) != want:
            raise ValueError(
                f"{key} must be (B, 1, H, W) of the image's size {want}, got {tuple(depth_m.shape)}: render depth "
                "with the RGB camera (--env.depth_camera=true at the policy's image size)"
            )
        return depth_m

    @torch.no_grad()
    def decode(self, batch: dict[str, Tensor]) -> Tensor:
        """Grasps (B, 3) [x, y, yaw] in the base frame (m, rad) from the batch's top image (and depth).

        Without ``predict_yaw`` the yaw is the fixed ``grasp_yaw_rad``. :meth:`decode_pose` adds z.
        """
        return self.decode_pose(batch)[:, [0, 1, 3]]

    @torch.no_grad()
    def decode_pose(self, batch: dict[str, Tensor]) -> Tensor:
        """Grasps (B, 4) [x, y, z, yaw] in the base frame (m, rad): z above the table top.

        z is decoded at the chosen pixel with ``use_depth`` (``height_source``), else ``grasp_height_m``.
        """
        images, depth = self._image(batch), self._depth(batch)
        logits, height = self.predict_outputs(images, depth)
        self.last_map = logits
        grasp = self._decode_pose(logits, depth, height)
        if self.config.overlay_dir:
            self._overlays_written = write_overlays(self.config, self.workspace, images, logits, grasp, self._overlays_written)
        return grasp.to(torch.float32)

    def _decode_pose(self, logits: Tensor, depth_m: Tensor | None, height: Tensor | None) -> Tensor:
        """(B, 4) [x, y, z, yaw], float64: the (smoothed) map's grasp and its height at its argmax pixel."""
        logits = smooth_logits(logits, self.config.decode_smoothing_px, self.config.loss)
        grasp = self._decode_logits(logits)
        if self.config.use_depth:
            _, rows, cols = peak_cells(logits)
            depth_m = None if depth_m is None else depth_m.reshape(grasp.shape[0], 1, *depth_m.shape[-2:])
            z = decode_height(self.config.height_source, rows, cols, depth_m=depth_m, height_map=height).to(grasp)
        else:
            z = torch.full_like(grasp[:, 0], self.config.grasp_height_m)
        return torch.cat([grasp[:, :2], z[:, None], grasp[:, 2:]], dim=1)

    def _yaw_error(self, yaw_rad: Tensor, label_rad: Tensor) -> Tensor:
        return yaw_error_rad(yaw_rad, label_rad, self.config.grasp_yaw_period_rad)

    def _decode_logits(self, logits: Tensor) -> Tensor:
        cfg = self.config
        if not cfg.predict_yaw:
            xy = decode_map(self.workspace, logits, subpixel=cfg.subpixel, dtype=torch.float64)
            return torch.cat([xy, torch.full_like(xy[:, :1], cfg.grasp_yaw_rad)], dim=1)
        xy, yaw = decode_grasp(self.workspace, angle_scores(logits, cfg.loss), subpixel=cfg.subpixel, dtype=torch.float64,
                               log_refine=cfg.loss == "softmax_ce")
        # The symmetric copy of the grasp nearest yaw 0: the least turn of the gripper from home.
        p = cfg.grasp_yaw_period_rad
        return torch.cat([xy, (torch.remainder(yaw + p / 2, p) - p / 2)[:, None]], dim=1)

    @torch.no_grad()
    def predict_action_chunk(self, batch: dict[str, Tensor], **kwargs) -> Tensor:
        """The remaining schedule from the current step: (B, T_remaining, 5); with ``pick_place`` the next action (B, 1, 5)."""
        if self.config.pick_place:
            return self._pick_place_action(batch, advance=False)[:, None]
        grasp = self._episode_grasp(batch)
        steps = range(self._step, max(self.schedule.total_steps, self._step + 1))
        return torch.stack([self._actions_at(t, grasp) for t in steps], dim=1)

    @torch.no_grad()
    def select_action(self, batch: dict[str, Tensor], **kwargs) -> Tensor:
        if self.config.pick_place:
            return self._pick_place_action(batch, advance=True)
        grasp = self._episode_grasp(batch)
        action = self._actions_at(self._step, grasp)
        self._step += 1
        return action

    # -- internals ------------------------------------------------------------------------------
    def _episode_grasp(self, batch: dict[str, Tensor]) -> Tensor:
        state = batch.get("observation.state")
        if state is not None and state.shape[-1] != 5:
            raise ValueError(f"observation.state must be the 5-D TCP state, got {tuple(state.shape)}")
        if self._grasp is not None and self.config.replan == "once":
            images = self._image(batch)
            n = images.shape[0] if images.ndim == 4 else 1
            if n != self._grasp.shape[0]:
                raise ValueError(
                    f"select_action got a batch of {n} observations, but this episode's grasps were decoded "
                    f"for {self._grasp.shape[0]} (replan=once): call policy.reset() at the start of every "
                    "episode, before the first select_action of a new batch"
                )
        if self._grasp is None or self.config.replan == "every_step":
            self._grasp = self.decode_pose(batch)
        return self._grasp

    def _image(self, batch: dict[str, Tensor]) -> Tensor:
        key = self.config.image_key
        if key not in batch:
            raise KeyError(
                f"EAM reads the top image {key!r}, which the batch lacks; it has {sorted(batch)}. Pass that "
                "observation, or set --policy.image_key to the key holding the top-down workspace image"
            )
        if self._rectifier is None:
            return batch[key]
        return self._rectifier.image(unit_float_images(batch[key], key), key)

    def _depth(self, batch: dict[str, Tensor]) -> Tensor | None:
        """The batch's depth with ``use_depth`` (heights above the table, m; a calibrated camera's z-depth
        rectified into them), else None; missing depth is reported by :meth:`predict_outputs`."""
        key = self.config.depth_key
        depth = batch.get(key) if self.config.use_depth else None
        if depth is None or self._rectifier is None:
            return depth
        return self._rectifier.heights(metre_depth(depth, key, MAX_Z_DEPTH_M, DEPTH_UNIT_HINT), key)

    def _actions_at(self, step: int, grasp: Tensor) -> Tensor:
        out = []
        for xyz_yaw in grasp.cpu().numpy().astype(np.float32):
            out.append(schedule_action(self.schedule, step, xyz_yaw))
        return torch.from_numpy(np.stack(out)).to(grasp.device)
