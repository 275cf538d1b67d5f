"""EAMPolicy: action map -> grasp point -> scheduled TCP actions (thesis ch. 7)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import torch
from lerobot.policies.pretrained import PreTrainedPolicy
from torch import Tensor, nn

from lerobot_eam.backbones import make_backbone
from lerobot_eam.envs.schedule import schedule_action
from lerobot_eam.maps import decode_map, eam_loss, make_target_maps

from .configuration_eam import EAMConfig


def prior_logit(workspace, map_type: str, loss: str) -> float:
    """Logit of the best flat map: ``logit(mean target value)`` of a grasp at the workspace centre.

    For ``softmax_ce`` a flat map's level does not matter (softmax is shift invariant): 0.
    """
    if loss == "softmax_ce":
        return 0.0
    p = float(make_target_maps(workspace, [workspace.center_m], kind=map_type).mean())
    return math.log(p / (1 - p))


class EAMPolicy(PreTrainedPolicy):
    """Predicts *where* to grasp: a map aligned with the top image, decoded to (x, y) in the base frame.

    ``forward`` trains the map against the thesis' target map built from the grasp label;
    ``select_action`` decodes the map (once per episode by default) and emits the expert's
    hover / descend / close / lift schedule to that point as absolute 5-D TCP actions.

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
            config.backbone, in_channels=3, base_width=config.base_width, depth=config.depth, kernel_size=config.kernel_size,
            padding_mode=config.padding_mode,
        )
        self.workspace = config.workspace()
        if config.head_init == "prior":
            self.backbone.init_head(bias=prior_logit(self.workspace, config.map_type, config.loss))
        self.schedule = config.schedule.scaled_to_fps(config.fps)
        self._exported: nn.Module | None = None
        self._overlays_written = 0
        self.reset()

    # -- LeRobot API -----------------------------------------------------------------------------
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
        self._grasp_xy: Tensor | None = None
        self.last_map: Tensor | None = None

    def train(self, mode: bool = True):
        self._exported = None  # weights may change: rebuild the plain-conv copy when next needed
        return super().train(mode)

    def load_state_dict(self, *args, **kwargs):
        self._exported = None
        return super().load_state_dict(*args, **kwargs)

    def forward(self, batch: dict[str, Tensor]) -> tuple[Tensor, dict]:
        key = self.config.label_key
        if key not in batch:
            raise KeyError(
                f"training batch has no {key!r} (the grasp label); found {sorted(batch)}. Datasets from "
                "`python -m datasets_gen` have it and the EAM pre-processor carries it through, but with "
                "`lerobot-train --resume=true` LeRobot reloads the pre-processor with its default batch "
                "converter, which drops it: start a fresh training run instead (known limitation)"
            )
        label_xy = batch[key][..., :2].to(torch.float32)
        if label_xy.ndim == 3:  # (B, T, 4) if a delta window was requested
            label_xy = label_xy[:, 0]
        logits = self.predict_map(batch[self.config.image_key])
        target = make_target_maps(self.workspace, label_xy, kind=self.config.map_type).to(logits)
        loss = eam_loss(logits, target, kind=self.config.loss)
        with torch.no_grad():
            decoded = decode_map(self.workspace, logits.detach(), subpixel=self.config.subpixel).to(label_xy)
            err = torch.linalg.vector_norm(decoded - label_xy, dim=-1)
        return loss, {"decode_error_mm": float(err.mean() * 1000), "within_1cm": float((err < 0.01).float().mean())}

    def predict_map(self, images: Tensor) -> Tensor:
        """(B, 3, H, W) float images in [0, 1] -> (B, 1, H, W) map logits; clear errors on bad input."""
        if images.ndim == 3:
            images = images.unsqueeze(0)
        if images.ndim != 4 or images.shape[1] != 3:
            raise ValueError(f"{self.config.image_key} must be (B, 3, H, W), got {tuple(images.shape)}")
        n = self.workspace.height_px
        if tuple(images.shape[-2:]) != (n, n):
            raise ValueError(
                f"{self.config.image_key} is {tuple(images.shape[-2:])} px but this policy was trained on {n}x{n} "
                "images (the action map must match the workspace grid)"
            )
        if not torch.isfinite(images).all():
            raise ValueError(f"{self.config.image_key} contains NaN or inf")
        net = self.backbone
        if not self.training:
            if self._exported is None:
                self._exported = self.backbone.export().eval()
            net = self._exported
        return net(images.to(torch.float32))

    @torch.no_grad()
    def decode(self, batch: dict[str, Tensor]) -> Tensor:
        """Grasp points (B, 2) [x, y] in the base frame, metres, from the batch's top image."""
        logits = self.predict_map(batch[self.config.image_key])
        self.last_map = logits
        xy = decode_map(self.workspace, logits, subpixel=self.config.subpixel)
        if self.config.overlay_dir:
            self._write_overlays(batch[self.config.image_key], logits, xy)
        return xy.to(torch.float32)

    @torch.no_grad()
    def predict_action_chunk(self, batch: dict[str, Tensor], **kwargs) -> Tensor:
        """The remaining schedule from the current step: (B, T_remaining, 5)."""
        xy = self._grasp(batch)
        steps = range(self._step, max(self.schedule.total_steps, self._step + 1))
        return torch.stack([self._actions_at(t, xy) for t in steps], dim=1)

    @torch.no_grad()
    def select_action(self, batch: dict[str, Tensor], **kwargs) -> Tensor:
        xy = self._grasp(batch)
        action = self._actions_at(self._step, xy)
        self._step += 1
        return action

    # -- internals ------------------------------------------------------------------------------
    def _grasp(self, batch: dict[str, Tensor]) -> Tensor:
        state = batch.get("observation.state")
        if state is not None and state.shape[-1] != 5:
            raise ValueError(f"observation.state must be the 5-D TCP state, got {tuple(state.shape)}")
        if self._grasp_xy is None or self.config.replan == "every_step":
            self._grasp_xy = self.decode(batch)
        return self._grasp_xy

    def _actions_at(self, step: int, xy: Tensor) -> Tensor:
        out = []
        for x, y in xy.cpu().numpy():
            grasp = np.array([x, y, self.config.grasp_height_m, self.config.grasp_yaw_rad], dtype=np.float32)
            out.append(schedule_action(self.schedule, step, grasp))
        return torch.from_numpy(np.stack(out)).to(xy.device)

    def _write_overlays(self, images: Tensor, logits: Tensor, xy: Tensor) -> None:
        from lerobot_eam.viz import save_map_overlay

        out = Path(self.config.overlay_dir)
        for b in range(images.shape[0]):
            if self._overlays_written >= self.config.max_overlays:
                return
            stem = out / f"overlay_{self._overlays_written:04d}"
            decoded = tuple(float(v) for v in xy[b])
            save_map_overlay(stem.with_suffix(".png"), images[b].cpu(), logits[b, 0].cpu(), self.workspace, decoded_xy=decoded)
            # The raw arrays, so a report can redraw the overlay with the true object from the env's log.
            np.savez_compressed(
                stem.with_suffix(".npz"),
                image=images[b].cpu().numpy().astype(np.float16),
                map=logits[b, 0].cpu().numpy().astype(np.float32),
                decoded_xy=np.asarray(decoded, dtype=np.float64),
            )
            self._overlays_written += 1
