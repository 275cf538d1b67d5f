"""CNNLSTMConfig: the single source of truth of the velocity baseline (LeRobot ``--policy.type=cnn_lstm``)."""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

from lerobot.configs import NormalizationMode, PreTrainedConfig
from lerobot.utils.constants import ACTION, OBS_STATE

from lerobot_eam.envs.configuration import WRIST_CAMERA, GraspSchedule, PandaGraspConfig, image_key
from lerobot_eam.envs.features import TCP_DIM
from lerobot_eam.policies.presets import PolicyConfigMixin, identity_normalization
from lerobot_eam.velocity_labels import VELOCITY_LABEL_FEATURES

logger = logging.getLogger(__name__)

PLAIN_ENCODER = "cnn"
ENCODERS_HINT = "'cnn' or a group name such as 'C8', 'D4' (also 'C4', 'D2', ...)"
VELOCITY_EXPERT_FIX = "python -m datasets_gen --expert velocity ..."

# Thesis chapter 6: 20 epochs at batch 32.
THESIS_EPOCHS = 20
THESIS_BATCH_SIZE = 32


def steps_for_epochs(num_frames: int, batch_size: int = THESIS_BATCH_SIZE, epochs: int = THESIS_EPOCHS) -> int:
    """``--steps`` that make ``lerobot-train`` see every frame ``epochs`` times at ``batch_size``.

    LeRobot samples every frame of every episode once per epoch (its ``EpisodeAwareSampler``) and
    counts optimizer updates, so ``steps = ceil(num_frames * epochs / batch_size)``. The thesis'
    budget (20 epochs, batch 32) on a dataset of ``num_frames`` frames
    (``meta/info.json``'s ``total_frames``) is therefore ``--steps=steps_for_epochs(num_frames)
    --batch_size=32``; the policy logs that figure when training starts.

    Example:
        >>> steps_for_epochs(3200)
        2000
    """
    if num_frames < 1 or batch_size < 1 or epochs < 1:
        raise ValueError(f"need num_frames, batch_size and epochs >= 1, got {num_frames}, {batch_size}, {epochs}")
    return math.ceil(num_frames * epochs / batch_size)


@PreTrainedConfig.register_subclass("cnn_lstm")
@dataclass
class CNNLSTMConfig(PolicyConfigMixin, PreTrainedConfig):
    """The thesis' velocity baseline (ch. 5.2, Fig. 5.5 / 5.6): eye-in-hand image -> CNN -> LSTM -> velocities + stop.

    Per frame the encoder maps the wrist image (``image_key``, RGB float in [0, 1]) to a feature
    map; a fully connected layer (``feature_dim``, ReLU) feeds an LSTM (``lstm_hidden_size``);
    one linear layer outputs the TCP velocity [vx, vy, vz, wx, wy, wz] (base frame, m/s, rad/s),
    the stop logit and the auxiliary object and TCP positions (base frame, m). The labels are the
    ``velocity`` / ``stop`` / ``object_position`` / ``ee_position`` features of a velocity dataset
    (:mod:`lerobot_eam.velocity_labels`).

    Temporal model: LeRobot observation windows. Each training sample is the window of the
    ``n_obs_steps`` frames ending at a sampled frame (``observation_delta_indices``); the LSTM runs
    over it from a zero state and every frame of the window is a term of the loss. LeRobot pads a
    window that reaches before the episode start by repeating frame 0 and marks it
    ``*_is_pad``; the LSTM keeps its zero state through those pads, so a window covering the
    episode start starts exactly as an evaluation episode does after ``reset()``. Truncated
    back-propagation over consecutive episode chunks was not chosen because ``lerobot-train``
    samples frames shuffled (one sampler for every policy) and cannot feed a policy an episode's
    chunks in order. Consequence: with ``n_obs_steps`` at least the episode length every window
    sees the whole history up to its last frame, as ``select_action`` does (its LSTM state runs
    from ``reset()`` on); with shorter windows the network learns from at most ``n_obs_steps``
    frames of history while evaluation carries the state through the whole episode. A window
    decodes ``n_obs_steps`` images per sample, which sets the data-loading cost.

    Args:
        encoder: ``"cnn"`` (plain convs) or a group name (``"C8"``, ``"D4"``, ...): a G-CNN whose
            first conv lifts the trivial RGB input to regular fields, with regular fields
            (group conv, group BN, pointwise ReLU, then 2x2 max pool: thesis 5.2 moves the pool
            after the ReLU) in every hidden layer; the regular feature map is flattened into the
            fully connected layer (thesis Fig. 5.6).
        conv_channels: channels of each conv block (each block halves the image side). For a
            G-CNN a block has ``channels / |G|`` regular fields, so every encoder has the same
            activation sizes (the thesis adjusts the first FC layer to the G-CNN's output; here
            the channel counts are equal instead) and a G-CNN about |G| x fewer free parameters.
        kernel_size: odd conv size.
        feature_dim: width of the fully connected layer between the encoder and the LSTM.
        lstm_hidden_size: LSTM hidden (and cell) state size.
        n_obs_steps: frames per training window (see "Temporal model").
        stop_loss_weight: lambda of Eq. 5.2, the weight of the stop BCE (thesis: 0.4).
        stop_threshold: the stop fires when sigmoid(stop logit) >= this.
        image_key: the eye-in-hand camera, ``observation.images.wrist`` (env ``--env.wrist_camera=true``).
        fps: the env's control rate, Hz; ``select_action`` integrates the velocity over ``1 / fps``.
            Must be the dataset's.
        schedule: the expert's grasp schedule (:class:`~lerobot_eam.envs.configuration.GraspSchedule`,
            steps at :data:`~lerobot_eam.envs.configuration.DEFAULT_FPS`, scaled to ``fps``); once
            the stop fires the policy plays its close and lift phases at the TCP of that moment.
        optimizer_lr / optimizer_weight_decay: Adam, thesis ch. 6: 4e-4 and 1e-7. The thesis'
            batch 32 and 20 epochs are ``lerobot-train`` flags: ``--batch_size=32
            --steps=<steps_for_epochs(total_frames)>`` (:func:`steps_for_epochs`).
    """

    n_obs_steps: int = 8
    # Images stay in [0, 1] (the thesis' RGB normalisation; BatchNorm follows the first
    # conv); the state is read as the absolute TCP and the action is an absolute target.
    normalization_mapping: dict[str, NormalizationMode] = field(default_factory=identity_normalization)

    encoder: str = PLAIN_ENCODER
    conv_channels: list[int] = field(default_factory=lambda: [16, 32, 64])
    kernel_size: int = 3
    feature_dim: int = 256
    lstm_hidden_size: int = 128
    stop_loss_weight: float = 0.4
    stop_threshold: float = 0.5
    image_key: str = image_key(WRIST_CAMERA)
    fps: int = PandaGraspConfig.fps
    schedule: GraspSchedule = field(default_factory=GraspSchedule)

    optimizer_lr: float = 4e-4
    optimizer_weight_decay: float = 1e-7

    def _check_values(self) -> None:
        order = self.group_order()
        if not self.conv_channels or any(not isinstance(c, int) or c < 1 for c in self.conv_channels):
            raise ValueError(f"policy.conv_channels must be a non-empty list of positive ints, got {self.conv_channels!r}")
        bad = [c for c in self.conv_channels if c % order]
        if bad:
            raise ValueError(
                f"policy.conv_channels {self.conv_channels} must be multiples of |{self.encoder}| = {order} (each block "
                f"holds channels / {order} regular fields); e.g. --policy.conv_channels=[{order * 2},{order * 4},{order * 8}]"
            )
        if not isinstance(self.kernel_size, int) or self.kernel_size < 1 or self.kernel_size % 2 == 0:
            raise ValueError(f"policy.kernel_size must be an odd positive int (3, 5), got {self.kernel_size!r}")
        for name in ("feature_dim", "lstm_hidden_size", "n_obs_steps", "fps"):
            if not isinstance(getattr(self, name), int) or getattr(self, name) < 1:
                raise ValueError(f"policy.{name} must be a positive int, got {getattr(self, name)!r}")
        if not self.stop_loss_weight >= 0:
            raise ValueError(f"policy.stop_loss_weight (lambda of Eq. 5.2) must be >= 0, got {self.stop_loss_weight!r}")
        if not 0 < self.stop_threshold < 1:
            raise ValueError(f"policy.stop_threshold must be in (0, 1) (a probability), got {self.stop_threshold!r}")

    def group_order(self) -> int:
        """|G| of the encoder (1 for ``"cnn"``); raises ``ValueError`` naming ``policy.encoder``."""
        from lerobot_eam.backbones import from_name

        if self.encoder == PLAIN_ENCODER:
            return 1
        try:
            return from_name(self.encoder).order
        except ValueError as e:
            raise ValueError(f"policy.encoder must be {ENCODERS_HINT}, got {self.encoder!r}: {e}") from None

    # -- LeRobot contract ----------------------------------------------------------------------
    @property
    def observation_delta_indices(self) -> list[int]:
        # The window of n_obs_steps frames ending at the sampled one (see "Temporal model").
        return list(range(1 - self.n_obs_steps, 1))

    @property
    def action_delta_indices(self) -> None:
        return None  # trained on the velocity labels, not on action chunks

    def validate_features(self) -> None:
        images = self.image_features
        if self.image_key not in images:
            raise ValueError(
                f"cnn_lstm reads the eye-in-hand image {self.image_key!r}, but the input features have "
                f"{sorted(images) or 'no image'}: train on a velocity dataset ({VELOCITY_EXPERT_FIX}, which records "
                "the wrist camera) or set --policy.image_key"
            )
        shape = tuple(images[self.image_key].shape)
        side = 2 ** len(self.conv_channels)
        if len(shape) != 3 or shape[0] != 3 or shape[1] != shape[2] or shape[1] % side:
            raise ValueError(
                f"{self.image_key} must be a square RGB image (3, N, N) with N divisible by 2**len(conv_channels) = "
                f"{side}, got {shape}"
            )
        action = self.output_features.get(ACTION) if self.output_features else None
        if action is None or tuple(action.shape) != (TCP_DIM,):
            got = None if action is None else tuple(action.shape)
            raise ValueError(f"cnn_lstm emits the env's 5-D TCP target [x, y, z, yaw, gripper]; the dataset's action is {got}")
        state = self.input_features.get(OBS_STATE)
        if state is None or tuple(state.shape) != (TCP_DIM,):
            got = None if state is None else tuple(state.shape)
            raise ValueError(
                f"cnn_lstm integrates its velocity from the TCP in observation.state [x, y, z, yaw, gripper], shape (5,); got {got}"
            )

    def validate_dataset(self, dataset_meta) -> None:
        """Refuse a training dataset without the velocity labels or at another fps; LeRobot's training start.

        ``dataset_meta`` is LeRobot's ``LeRobotDatasetMetadata``. Raises ``ValueError`` naming the
        missing or misshaped label keys (an EAM grasp dataset has none of them) and the command
        that generates a velocity dataset. Logs the ``--steps`` of the thesis' 20 epochs at batch 32.
        """
        name = getattr(dataset_meta, "repo_id", None) or str(dataset_meta.root)
        features = dataset_meta.features
        missing = [k for k in VELOCITY_LABEL_FEATURES if k not in features]
        if missing:
            raise ValueError(
                f"dataset {name} ({dataset_meta.root}) lacks the velocity labels {missing} that cnn_lstm trains on "
                f"(it has {sorted(features)}): generate a velocity dataset with {VELOCITY_EXPERT_FIX}"
            )
        wrong = {k: tuple(features[k]["shape"]) for k, spec in VELOCITY_LABEL_FEATURES.items()
                 if tuple(features[k]["shape"]) != tuple(spec["shape"])}
        if wrong:
            want = {k: VELOCITY_LABEL_FEATURES[k]["shape"] for k in wrong}
            raise ValueError(f"dataset {name}: velocity labels of shapes {wrong}, expected {want}; regenerate it with {VELOCITY_EXPERT_FIX}")
        if int(dataset_meta.fps) != self.fps:
            raise ValueError(
                f"policy.fps = {self.fps} but dataset {name} is recorded at {dataset_meta.fps} fps: the velocity is "
                f"integrated over 1 / fps. Train with --policy.fps={int(dataset_meta.fps)}"
            )
        logger.info(
            "dataset %s: %d frames; the thesis' 20 epochs at batch %d are --steps=%d --batch_size=%d",
            name, dataset_meta.total_frames, THESIS_BATCH_SIZE, steps_for_epochs(dataset_meta.total_frames), THESIS_BATCH_SIZE,
        )
