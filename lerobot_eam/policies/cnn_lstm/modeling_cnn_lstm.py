"""CNNLSTMPolicy: wrist image -> CNN / G-CNN -> LSTM -> TCP velocity + stop (thesis ch. 5.2).

The network, its loss (Eq. 5.2), how training windows reach it and how ``select_action`` turns a
velocity into the env's absolute TCP target are described on :class:`CNNLSTMPolicy`.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import torch
import torch.nn.functional as F
from lerobot.policies.pretrained import PreTrainedPolicy
from lerobot.utils.constants import OBS_STATE
from torch import Tensor, nn

from lerobot_eam.backbones import FieldMaxPool2d, FieldReLU, GroupBatchNorm, GroupConv, LiftingConv, from_name
from lerobot_eam.envs.schedule import GRIPPER_OPEN, schedule_action
from lerobot_eam.policies.images import unit_float_images
from lerobot_eam.velocity_labels import (
    EE_POSITION_KEY,
    OBJECT_POSITION_KEY,
    STOP_KEY,
    VELOCITY_KEY,
    VELOCITY_LABEL_FEATURES,
)

from .configuration_cnn_lstm import PLAIN_ENCODER, VELOCITY_EXPERT_FIX, CNNLSTMConfig

logger = logging.getLogger(__name__)

# The regression targets of Eq. 5.2's MSE, in the order of the head's outputs; the stop logit
# follows the velocity.
REGRESSION_KEYS = (VELOCITY_KEY, OBJECT_POSITION_KEY, EE_POSITION_KEY)
HEAD_LAYOUT = ((VELOCITY_KEY, 6), (STOP_KEY, 1), (OBJECT_POSITION_KEY, 3), (EE_POSITION_KEY, 3))


def make_encoder(encoder: str, channels: list[int], kernel_size: int = 3, in_channels: int = 3) -> nn.Sequential:
    """The conv stack of Fig. 5.5 (``"cnn"``) or Fig. 5.6 (a group name), image (B, 3, N, N) -> (B, channels[-1], N / 2**L, N / 2**L).

    Each block is conv (no bias) -> BN -> ReLU -> 2x2 max pool. For a group ``G`` the first conv
    lifts the trivial RGB representation to ``channels[0] / |G|`` regular fields, the others are
    group convs between regular fields, BN is shared over each field's group axis, and the output
    is a regular field map (channel ``field * |G| + element``): rotating the input by a 90-degree
    element ``g`` of ``G`` (or mirroring it, for D_n) moves its pixels and permutes each field's
    group axis by ``g``'s regular representation, exactly
    (:meth:`~lerobot_eam.backbones.groups.Group.transform_regular`). ReLU and max pool commute,
    so the thesis' move of the pool after the ReLU in its G-CNN changes nothing.
    """
    k = kernel_size
    blocks: list[nn.Module] = []
    if encoder == PLAIN_ENCODER:
        cin = in_channels
        for c in channels:
            blocks += [nn.Conv2d(cin, c, k, padding=k // 2, bias=False), nn.BatchNorm2d(c), nn.ReLU(), nn.MaxPool2d(2)]
            cin = c
        return nn.Sequential(*blocks)
    group = from_name(encoder)
    fields = [c // group.order for c in channels]
    for i, f in enumerate(fields):
        conv = LiftingConv(in_channels, f, group, k, bias=False) if i == 0 else GroupConv(fields[i - 1], f, group, k, bias=False)
        blocks += [conv, GroupBatchNorm(f, group), FieldReLU(), FieldMaxPool2d()]
    return nn.Sequential(*blocks)


def velocity_loss(outputs: dict[str, Tensor], labels: dict[str, Tensor], mask: Tensor, stop_weight: float) -> tuple[Tensor, dict]:
    """Eq. 5.2 over the frames where ``mask`` is true: MSE(velocity, object and TCP positions) + ``stop_weight`` * BCE(stop).

    ``outputs`` / ``labels``: per key (:data:`HEAD_LAYOUT`) tensors (..., D); ``outputs[STOP_KEY]`` is
    the stop logit, ``labels[STOP_KEY]`` 0 / 1. The MSE is the mean over the 12 regression values
    of every masked-in frame (SI units: m/s, rad/s, m), the BCE the mean over their stop labels.
    """
    if not bool(mask.any()):
        raise ValueError("no frame of this batch carries labels (all are padding): nothing to train on")
    pred = torch.cat([outputs[k][mask] for k in REGRESSION_KEYS], dim=-1)
    target = torch.cat([labels[k][mask] for k in REGRESSION_KEYS], dim=-1).to(pred)
    mse = F.mse_loss(pred, target)
    stop_logit, stop = outputs[STOP_KEY][mask], labels[STOP_KEY][mask].to(pred)
    bce = F.binary_cross_entropy_with_logits(stop_logit, stop)
    with torch.no_grad():
        stop_accuracy = ((stop_logit >= 0) == (stop >= 0.5)).float().mean()
        speed_error = torch.linalg.vector_norm(outputs[VELOCITY_KEY][mask][:, :3] - labels[VELOCITY_KEY][mask][:, :3].to(pred), dim=-1)
    info = {"mse": float(mse.detach()), "bce": float(bce.detach()), "stop_accuracy": float(stop_accuracy),
            "velocity_error_m_s": float(speed_error.mean())}
    return mse + stop_weight * bce, info


def read_label_table(root: str | Path) -> dict[str, Tensor]:
    """The velocity labels of every frame of the dataset at ``root``, by LeRobot's global frame ``index``.

    Returns ``{key: float32 (num_frames, D)}`` for the keys of
    :data:`~lerobot_eam.velocity_labels.VELOCITY_LABEL_FEATURES`, row ``i`` = frame ``index == i``,
    read from the dataset's parquet files (the label columns only, no image).
    """
    files = sorted((Path(root) / "data").rglob("*.parquet"))
    if not files:
        raise FileNotFoundError(f"no parquet data files under {Path(root) / 'data'}: not a LeRobot v3 dataset root")
    tables = [pq.read_table(f, columns=["index", *VELOCITY_LABEL_FEATURES]) for f in files]
    index = np.concatenate([t.column("index").to_numpy() for t in tables])
    out = {}
    for key, spec in VELOCITY_LABEL_FEATURES.items():
        rows = np.concatenate([np.stack(t.column(key).to_numpy(zero_copy_only=False)) for t in tables])
        dense = np.full((int(index.max()) + 1, spec["shape"][0]), np.nan, dtype=np.float32)
        dense[index] = rows.reshape(len(index), -1)
        out[key] = torch.from_numpy(dense)
    return out


class CNNLSTMPolicy(PreTrainedPolicy):
    """The thesis' velocity baseline as a LeRobot policy (``--policy.type=cnn_lstm``).

    Network: per frame ``make_encoder`` -> flatten -> linear (``feature_dim``) -> ReLU -> LSTM
    cell (``lstm_hidden_size``) -> one linear layer giving, in this order, the TCP velocity
    [vx, vy, vz, wx, wy, wz] (base frame, m/s, rad/s), the stop logit and the object's and the
    TCP's positions (base frame, m).

    Training (``forward``): the batch holds windows of ``n_obs_steps`` wrist images (B, T, 3, N, N)
    (:class:`CNNLSTMConfig`, "Temporal model"); the loss is :func:`velocity_loss` over every window
    frame that is not padding. The labels are not observations, and LeRobot's pre-processor passes
    only ``observation.*``, ``action``, ``*_is_pad`` and a fixed set of metadata keys on to the
    policy, so the policy reads them itself: at training start (``dataset_meta`` given) it loads
    the dataset's label columns (:func:`read_label_table`) and looks up each window frame by the
    frame ``index`` that LeRobot keeps. A batch that carries the label keys itself (B, T, D) or
    (B, D) (the current frame only) is used as it is.

    Acting (``select_action``): one LSTM step per call on the current wrist image; the state
    carries over between calls and ``reset()`` clears it. The action is the env's absolute TCP
    target: the last commanded target plus velocity / ``fps`` (x, y, z; the yaw plus wz / fps; the
    first step after ``reset()`` starts from the TCP of ``observation.state``), gripper open: the
    measured TCP lags a moving target, so integrating onto it would fall short of the demonstrated
    path. The first step whose stop probability reaches ``stop_threshold`` fixes the commanded TCP
    (x, y, z, yaw) as the grasp, and from then on the policy plays the close and lift
    phases of the expert's :class:`~lerobot_eam.envs.configuration.GraspSchedule` there
    (:func:`~lerobot_eam.envs.schedule.schedule_action`): the env judges the thesis' metric at the
    close (``is_reached``) and physical success at the lift (``is_success``).

    Example:
        lerobot-train --policy.type=cnn_lstm --policy.encoder=C8 --dataset.repo_id=me/vel \\
            --dataset.root=hub/me/vel --batch_size=32 --steps=2000 --policy.push_to_hub=false
    """

    config_class = CNNLSTMConfig
    name = "cnn_lstm"

    def __init__(self, config: CNNLSTMConfig, dataset_stats: dict | None = None, dataset_meta=None, **kwargs):
        super().__init__(config)
        # Label lookup for training; a plain dict, so it never enters state_dict().
        self._label_table: dict[str, Tensor] | None = None
        if dataset_meta is not None:  # LeRobot's training start; evaluation loads without a dataset
            # First: a dataset of another task (no labels, no wrist camera) is named as such.
            config.validate_dataset(dataset_meta)
            self._label_table = read_label_table(dataset_meta.root)
        config.validate_features()
        self.config = config
        self.image_size_px = int(config.image_features[config.image_key].shape[1])
        self.encoder = make_encoder(config.encoder, config.conv_channels, config.kernel_size)
        side = self.image_size_px // 2 ** len(config.conv_channels)
        self.fc = nn.Sequential(nn.Flatten(), nn.Linear(config.conv_channels[-1] * side * side, config.feature_dim), nn.ReLU())
        self.lstm = nn.LSTMCell(config.feature_dim, config.lstm_hidden_size)
        self.head = nn.Linear(config.lstm_hidden_size, sum(d for _, d in HEAD_LAYOUT))
        self.schedule = config.schedule.scaled_to_fps(config.fps)
        # Where the stop's close phase starts in the schedule's step count.
        self._close_step = self.schedule.approach_steps + self.schedule.descend_steps
        self.reset()

    # -- LeRobot API -----------------------------------------------------------------------------
    @classmethod
    def _load_as_safetensor(cls, model, model_file: str, map_location: str, strict: bool):
        # LeRobot loads with strict=False, which would keep random weights for a missing tensor.
        return super()._load_as_safetensor(model, model_file, map_location, strict=True)

    def get_optim_params(self):
        return self.parameters()

    def reset(self) -> None:
        """Call at the start of every episode: clears the LSTM state and any fired stop."""
        self._state: tuple[Tensor, Tensor] | None = None  # (h, c), each (B, lstm_hidden_size)
        self._grasp: Tensor | None = None  # (B, 4) [x, y, z, yaw] where the stop fired, base frame, m, rad
        self._steps_since_stop: Tensor | None = None  # (B,) long, -1 while the stop has not fired
        # (B, 4) [x, y, z, yaw] commanded so far, base frame, m, rad: the velocities integrate onto the
        # last target, not onto the measured TCP, which lags a moving target (servo lag) and would
        # make every step fall short of the demonstrated path.
        self._target: Tensor | None = None

    def forward(self, batch: dict[str, Tensor]) -> tuple[Tensor, dict]:
        images = self._images(batch)
        if images.ndim == 4:  # a single frame per sample (n_obs_steps=1 without LeRobot's window axis)
            images = images[:, None]
        b, t = images.shape[:2]
        pad = batch.get(f"{self.config.image_key}_is_pad")
        valid = torch.ones(b, t, dtype=torch.bool, device=images.device) if pad is None else ~pad.to(images.device).bool().view(b, t)
        labels, labelled = self._window_labels(batch, b, t, valid)
        outputs = self._split(self._run_windows(images, valid))
        return velocity_loss(outputs, labels, valid & labelled, self.config.stop_loss_weight)

    @torch.no_grad()
    def predict_action_chunk(self, batch: dict[str, Tensor], **kwargs) -> Tensor:
        """The next action (B, 1, 5): one LSTM step, so it advances the episode like ``select_action``."""
        return self.select_action(batch)[:, None]

    @torch.no_grad()
    def select_action(self, batch: dict[str, Tensor], **kwargs) -> Tensor:
        images = self._images(batch)
        if images.ndim == 3:
            images = images[None]
        state = batch.get(OBS_STATE)
        if state is None or state.shape[-1] != 5:
            got = None if state is None else tuple(state.shape)
            raise ValueError(f"select_action needs observation.state, the TCP [x, y, z, yaw, gripper] (B, 5), got {got}")
        state = state.reshape(-1, 5).to(images.device, torch.float32)
        n = images.shape[0]
        if self._state is not None and self._state[0].shape[0] != n:
            raise ValueError(
                f"select_action got a batch of {n} observations, but this episode's LSTM state holds "
                f"{self._state[0].shape[0]}: call policy.reset() at the start of every episode"
            )
        if self._state is None:
            zeros = images.new_zeros(n, self.config.lstm_hidden_size)
            self._state = (zeros, zeros.clone())
            self._grasp = state.new_zeros(n, 4)
            self._steps_since_stop = torch.full((n,), -1, dtype=torch.long, device=images.device)
            self._target = state[:, :4].clone()
        self._state = self.lstm(self.fc(self.encoder(images)), self._state)
        out = self._split(self.head(self._state[0]))
        fires = (torch.sigmoid(out[STOP_KEY][:, 0]) >= self.config.stop_threshold) & (self._steps_since_stop < 0)
        self._grasp[fires] = self._target[fires]
        self._steps_since_stop[fires] = 0
        return self._actions(out[VELOCITY_KEY])

    # -- internals ------------------------------------------------------------------------------
    def _images(self, batch: dict[str, Tensor]) -> Tensor:
        key = self.config.image_key
        if key not in batch:
            raise KeyError(
                f"cnn_lstm reads the eye-in-hand image {key!r}, which the batch lacks (it has {sorted(batch)}): "
                "evaluate with --env.wrist_camera=true, or set --policy.image_key"
            )
        images = unit_float_images(batch[key], key)
        n = self.image_size_px
        if images.ndim not in (3, 4, 5) or tuple(images.shape[-3:]) != (3, n, n):
            raise ValueError(f"{key} must be (..., 3, {n}, {n}) as in training, got {tuple(images.shape)}")
        weight = self.head.weight
        return images.to(device=weight.device, dtype=weight.dtype)

    def _run_windows(self, images: Tensor, valid: Tensor) -> Tensor:
        """(B, T, 3, N, N) windows -> (B, T, outputs); the state stays zero through invalid (leading pad) frames."""
        b, t = images.shape[:2]
        features = self.fc(self.encoder(images.flatten(0, 1))).view(b, t, -1)
        h = features.new_zeros(b, self.config.lstm_hidden_size)
        c = torch.zeros_like(h)
        outs = []
        for i in range(t):
            h_new, c_new = self.lstm(features[:, i], (h, c))
            keep = valid[:, i, None]
            h, c = torch.where(keep, h_new, h), torch.where(keep, c_new, c)
            outs.append(self.head(h))
        return torch.stack(outs, dim=1)

    @staticmethod
    def _split(out: Tensor) -> dict[str, Tensor]:
        parts = torch.split(out, [d for _, d in HEAD_LAYOUT], dim=-1)
        return {k: p for (k, _), p in zip(HEAD_LAYOUT, parts, strict=True)}

    def _window_labels(self, batch: dict[str, Tensor], b: int, t: int, valid: Tensor) -> tuple[dict[str, Tensor], Tensor]:
        """Labels (B, T, D) per key and a (B, T) mask of the frames that have them."""
        device = valid.device
        if all(k in batch for k in VELOCITY_LABEL_FEATURES):
            labels = {k: batch[k].to(device, torch.float32) for k in VELOCITY_LABEL_FEATURES}
            # LeRobot's dataset returns a (1,)-shaped feature such as `stop` as a scalar per frame.
            labels = {k: v[..., None] if v.ndim == 1 else v for k, v in labels.items()}
            if labels[VELOCITY_KEY].ndim == 3:
                return labels, torch.ones(b, t, dtype=torch.bool, device=device)
            # The current frame's labels only: it is the window's last frame.
            labelled = torch.zeros(b, t, dtype=torch.bool, device=device)
            labelled[:, -1] = True
            return {k: v[:, None].expand(b, t, -1) for k, v in labels.items()}, labelled
        if self._label_table is None or "index" not in batch:
            missing = [k for k in VELOCITY_LABEL_FEATURES if k not in batch]
            raise KeyError(
                f"the training batch has no velocity labels {missing} and this policy holds no label table (it "
                "reads one from the dataset when LeRobot builds it with the dataset's metadata, as lerobot-train "
                f"does). Train with lerobot-train on a velocity dataset ({VELOCITY_EXPERT_FIX})"
            )
        index = batch["index"].reshape(b, 1).long().cpu()
        frames = (index - (t - 1) + torch.arange(t)).clamp(min=0)  # padded frames are masked out below
        labels = {k: table[frames].to(device) for k, table in self._label_table.items()}
        labelled = ~torch.isnan(labels[VELOCITY_KEY]).any(-1)
        return {k: torch.nan_to_num(v) for k, v in labels.items()}, labelled & valid

    def _actions(self, velocity: Tensor) -> Tensor:
        """(B, 5) absolute TCP targets: the last target + velocity / fps with the gripper open, or the stop's close / lift."""
        dt = 1.0 / self.config.fps
        target = self._target
        action = torch.cat([
            target[:, :3] + velocity[:, :3] * dt,
            target[:, 3:4] + velocity[:, 5:6] * dt,
            torch.full_like(target[:, :1], GRIPPER_OPEN),
        ], dim=1)
        moving = self._steps_since_stop < 0
        self._target[moving] = action[moving, :4]
        stopped = (self._steps_since_stop >= 0).nonzero().flatten().tolist()
        for i in stopped:
            step = self._close_step + int(self._steps_since_stop[i])
            scheduled = schedule_action(self.schedule, step, self._grasp[i].cpu().numpy())
            action[i] = torch.from_numpy(scheduled).to(action)
        self._steps_since_stop[stopped] += 1
        return action
