"""EAMConfig: the single source of truth of the EAM policy (LeRobot ``--policy.type=eam``)."""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from pathlib import Path

from lerobot.configs import FeatureType, NormalizationMode, PreTrainedConfig
from lerobot.utils.constants import ACTION, OBS_STATE

from lerobot_eam.envs.configuration import (
    GENERATION_FILE,
    HOME_DEPTH_KEY,
    HOME_IMAGE_KEY,
    GraspSchedule,
    PandaGraspConfig,
    recorded_env_config,
)
from lerobot_eam.envs.features import GRASP_TARGET_KEY, TCP_DIM
from lerobot_eam.envs.schedule import PickPlaceSchedule
from lerobot_eam.policies.presets import PolicyConfigMixin, identity_normalization
from lerobot_eam.workspace import Workspace, WorkspaceConfig

from .config_checks import (
    check_augment_values,
    check_calibration_for_dataset,
    check_calibration_size,
    check_depth_stats,
    check_task,
    resolve_calibration,
)

logger = logging.getLogger(__name__)

BACKBONES_HINT = "'unet' or a group name such as 'C4', 'C8', 'D4'"
LOSSES = ("l1_mse", "peak_l1_mse", "softmax_ce")
REPLAN_MODES = ("once", "every_step")
HEAD_INITS = ("prior", "default")
def default_antialias(backbone: str) -> bool:
    """``EAMConfig.antialias`` when not given: on for the groups with rotations that are not grid
    operations (C8, C16, D8...), off for ``unet`` and the exact groups (C4, D4)."""
    from lerobot_eam.backbones import from_name

    return backbone != "unet" and not from_name(backbone).all_exact


@PreTrainedConfig.register_subclass("eam")
@dataclass
class EAMConfig(PolicyConfigMixin, PreTrainedConfig, WorkspaceConfig):
    """Spatially Equivariant Action Maps (thesis ch. 7): the settings of ``--policy.type=eam``.

    A fully convolutional backbone maps the top image (``image_key``) to an action map aligned with
    it: with ``predict_yaw`` ``num_angles`` x H x W, one map per grasp angle over [0, 180) deg,
    otherwise 1 x H x W. Its peak is decoded through the workspace mapping to a grasp (x, y, yaw)
    in the base frame, z from depth or fixed; the action head plays the expert's hover / descend /
    close / lift schedule to it. The label is the grasp x, y (and yaw) every ``action`` frame of a
    ``datasets_gen`` demonstration holds; the default image, ``observation.images.top_home``, is
    the unoccluded top view taken at reset, repeated in every frame.

    Args:
        backbone: ``"unet"`` or a group name (``"C4"``, ``"C8"``, ``"D4"``...), see
            :func:`lerobot_eam.backbones.make_backbone`.
        base_width: first-level width (plain: channels; G-CNN: regular fields). ``None``: 16 channels.
        depth: down-sampling levels; image sides must be divisible by ``2**depth``.
        kernel_size: conv kernel size, pixels.
        padding_mode: conv padding, ``"zeros"``, ``"reflect"``, ``"replicate"`` or ``"circular"``.
        antialias: the anti-aliased backbone (blur pooling, low-passed up-sampling, SiLU); ``None``:
            on for groups whose rotations are not grid operations (C8, C16, D8...), off otherwise.
        head_init: ``"prior"`` starts the map flat at the best constant (near-zero 1x1 head weights
            of std ``head_init_std``, bias ``logit(mean target)``, 0 for ``softmax_ce``);
            ``"default"`` keeps torch's init.
        map_type: target map: ``"gaussian"`` (at the label's continuous pixel position, width
            ``map_sigma_px`` pixels: it carries the sub-pixel position), ``"gradient"`` (thesis 7.3
            L1 map) or ``"one_hot"`` (thesis Alg. 1), :mod:`lerobot_eam.policies.eam.maps`.
        loss: ``"softmax_ce"`` (one softmax over angles x pixels, cross-entropy with the target
            normalised to a distribution, as Transporter trains its pick map), ``"peak_l1_mse"``
            (sigmoid map, L1 + MSE averaged separately over the target's peak block and the rest)
            or ``"l1_mse"`` (thesis Eq. 7.7).
        subpixel: refine the decoded peak to a fraction of a pixel
            (:func:`lerobot_eam.policies.eam.decode.decode_pixel`).
        decode_smoothing_px: blur the map's scores by a Gaussian of this many pixels before
            decoding, so the grasp lands at the middle of the grasp region the demonstrations
            spread over (:func:`lerobot_eam.policies.eam.decode.smooth_logits`); 0 decodes the raw map.
        augment_rotation_deg, augment_shift_m: train on each scene turned by up to this many degrees about
            the workspace centre and shifted up to this many metres per axis, images and labels alike
            (:mod:`~lerobot_eam.policies.eam.augment`); 0 and 0 train on the data as recorded.
        predict_yaw: decode the grasp yaw from the map's angle axis; ``False`` is the thesis'
            fixed-yaw head (one map, yaw ``grasp_yaw_rad``).
        num_angles: angle bins ``K`` over [0, 180) deg; a G-CNN's rotations must move whole bins
            (C_n / D_n: K a multiple of n / 2).
        angle_target: ``"linear"`` (the two bins around the label's angle, by closeness) or
            ``"one_hot"`` (the nearest bin).
        grasp_yaw_period_deg: the objects' grasp symmetry, degrees (180 rectangle, 90 cube); ``None``:
            read from the training dataset's generation record when training starts, and saved.
        label_key: batch key whose ``[..., :2]`` is the grasp (x, y), m, and ``[..., 3]`` the yaw,
            rad, base frame (``"action"``).
        workspace_*, camera_yaw_deg: the workspace rectangle (base frame, m) and camera yaw
            (:class:`~lerobot_eam.workspace.WorkspaceConfig`); they must be the env's.
        replan: ``"once"`` (decode on the first frame of an episode, the thesis' protocol) or
            ``"every_step"``.
        grasp_height_m / grasp_yaw_rad: the fixed grasp height (TCP z above the table top, m)
            without depth, and the fixed yaw (rad) without ``predict_yaw``.
        schedule, fps: the hover / descend / close / lift schedule (the expert's), in steps at
            :data:`~lerobot_eam.envs.configuration.DEFAULT_FPS`, scaled to the env's rate ``fps`` (Hz).
        use_depth, depth_key: RGB-D input: the depth image (heights above the table top, m) is a
            4th input channel (a scalar field for the G-CNNs) and the grasp height is decoded at the
            chosen pixel by ``height_source``: ``"depth"`` (the mid height of the top seen there)
            or ``"learned"`` (an extra output channel, L1-trained with ``height_loss_weight``).
        overlay_dir, max_overlays: write an overlay PNG (input, map, decoded grasp) per decode.
        pick_place: pick-and-place (a dataset with ``place_target``): a pick map as above and a place
            map conditioned on the pick (:mod:`~lerobot_eam.policies.eam.place`: a second network's
            query features in a ``place_crop_px`` window around the pick, turned over the angle bins
            and correlated with its ``place_feature_dim`` key features), trained with the true pick
            and weighted by ``place_loss_weight``; the place z is the depth at the place pixel plus
            the pick's z plus ``place_clearance_m`` with ``use_depth``, else a learned channel.
            ``place_fields``: key / query as ``"scalar"`` (group-pooled) or ``"regular"`` (G-CNN orientation) fields, or ``"direct"`` (no correlation: the place orientation map from the image and a pick marker).
            ``place_held_radius_m`` > 0: the place map trains on images whose disc of that radius about the pick is turned
            at random and, with ``place_held_move``, moved to a free spot (:func:`~.augment.move_discs`).
            ``select_action`` picks or places by the gripper state (holding: between ``holding_gripper_min``
            and ``holding_gripper_max``, 0 open .. 1 closed), plays the expert's ``pick_place_schedule`` and stops
            after ``primitives`` primitives (None: read from the dataset's ``primitive_index`` at training start,
            and saved) (:mod:`~lerobot_eam.policies.eam.action_head`).
        calibration, calibration_data, rectify_height_m: a perspective camera's ``calibration.json``
            (path; read into ``calibration_data``, saved with the config, and the path cleared) and the
            plane height (m above the table; None: ``2 * grasp_height_m``, the nominal object's top) its images are rectified onto the
            workspace grid from (:mod:`lerobot_eam.rectify`). A new path at evaluation replaces the data.

    At training start :meth:`validate_dataset` checks the settings shared with the env (workspace,
    camera yaw, fps, grasp height, image size) against the dataset's generation record.
    """

    n_obs_steps: int = 1
    # The network sees images in [0, 1] (its BatchNorm takes care of scale) and the action
    # head emits absolute base-frame targets, so nothing is normalized.
    normalization_mapping: dict[str, NormalizationMode] = field(default_factory=identity_normalization)

    backbone: str = "unet"
    base_width: int | None = None
    depth: int = 3
    kernel_size: int = 3
    padding_mode: str = "zeros"
    antialias: bool | None = None
    head_init: str = "prior"
    head_init_std: float = 1e-3
    map_type: str = "gaussian"
    map_sigma_px: float = 1.0
    loss: str = "softmax_ce"
    image_key: str = HOME_IMAGE_KEY
    label_key: str = ACTION
    predict_yaw: bool = True
    num_angles: int = 8
    angle_target: str = "linear"
    grasp_yaw_period_deg: float | None = None
    use_depth: bool = False
    depth_key: str = HOME_DEPTH_KEY
    height_source: str = "depth"
    height_loss_weight: float = 1.0

    subpixel: bool = True
    decode_smoothing_px: float = 0.0
    augment_rotation_deg: float = 0.0
    augment_shift_m: float = 0.0
    replan: str = "once"
    grasp_height_m: float = PandaGraspConfig().grasp_height_m
    grasp_yaw_rad: float = 0.0
    schedule: GraspSchedule = field(default_factory=GraspSchedule)
    fps: int = PandaGraspConfig.fps
    overlay_dir: str | None = None
    max_overlays: int = 100

    pick_place: bool = False
    place_crop_px: int = 17
    place_feature_dim: int = 4
    place_fields: str = "scalar"
    place_loss_weight: float = 1.0
    place_held_radius_m: float = 0.0
    place_held_move: bool = False
    place_clearance_m: float = 0.003
    pick_place_schedule: PickPlaceSchedule = field(default_factory=PickPlaceSchedule)
    primitives: int | None = None
    holding_gripper_min: float = 0.15
    holding_gripper_max: float = 0.95

    calibration: str | None = None
    calibration_data: dict | None = None
    rectify_height_m: float | None = None

    # Thesis 8.1: Adam, lr 1e-3, weight decay 1e-7.
    optimizer_lr: float = 1e-3
    optimizer_weight_decay: float = 1e-7

    def _check_values(self) -> None:
        from lerobot_eam.backbones import from_name
        from lerobot_eam.backbones.layers import PADDING_MODES
        from lerobot_eam.backbones.orientation import check_num_angles

        from .decode import HEIGHT_SOURCES
        from .maps import ANGLE_TARGETS, MAP_KINDS

        if self.label_key == GRASP_TARGET_KEY:
            # The dataset feature is dropped by LeRobot's batch converter; `action` holds the same x, y.
            logger.info("policy.label_key=%r: reading the same grasp x, y from 'action'", GRASP_TARGET_KEY)
            self.label_key = ACTION
        if self.label_key == ACTION and self.normalization_mapping.get("ACTION") != NormalizationMode.IDENTITY:
            raise ValueError("policy.normalization_mapping ACTION must be IDENTITY: the grasp label is read from action, in metres")

        group = None
        if self.backbone != "unet":
            try:
                group = from_name(self.backbone)
            except ValueError as e:
                raise ValueError(f"policy.backbone must be {BACKBONES_HINT}, got {self.backbone!r}: {e}") from None
        if self.antialias is None:
            self.antialias = default_antialias(self.backbone)
        if self.padding_mode not in PADDING_MODES:
            raise ValueError(f"policy.padding_mode must be one of {PADDING_MODES}, got {self.padding_mode!r}")
        if self.head_init not in HEAD_INITS:
            raise ValueError(f"policy.head_init must be one of {HEAD_INITS}, got {self.head_init!r}")
        if not (math.isfinite(self.head_init_std) and self.head_init_std >= 0):
            raise ValueError(f"policy.head_init_std must be a finite number >= 0 (e.g. 0.001), got {self.head_init_std!r}")
        if self.head_init != "prior" and self.head_init_std != EAMConfig.head_init_std:
            raise ValueError(f"policy.head_init_std sets the \"prior\" head init; with head_init={self.head_init!r} "
                             "it has no effect: drop it or use --policy.head_init=prior")
        if self.map_type not in MAP_KINDS:
            raise ValueError(f"policy.map_type must be one of {MAP_KINDS}, got {self.map_type!r}")
        if not (math.isfinite(self.decode_smoothing_px) and 0 <= self.decode_smoothing_px <= 8):
            raise ValueError("policy.decode_smoothing_px must be a number of pixels in [0, 8] (0: no smoothing), "
                             f"got {self.decode_smoothing_px!r}")
        if not (math.isfinite(self.map_sigma_px) and self.map_sigma_px > 0):
            raise ValueError(f"policy.map_sigma_px must be a positive number of pixels (e.g. 1.0), got {self.map_sigma_px!r}")
        if self.loss not in LOSSES:
            raise ValueError(f"policy.loss must be one of {LOSSES}, got {self.loss!r}")
        if self.predict_yaw:
            try:
                check_num_angles(group, self.num_angles)
            except ValueError as e:
                raise ValueError(f"policy.num_angles: {e}") from None
        if self.angle_target not in ANGLE_TARGETS:
            raise ValueError(f"policy.angle_target must be one of {ANGLE_TARGETS}, got {self.angle_target!r}")
        if self.grasp_yaw_period_deg is not None:
            copies = 180 / self.grasp_yaw_period_deg if self.grasp_yaw_period_deg > 0 else 0
            if copies < 1 or not math.isclose(copies, round(copies)):
                raise ValueError(
                    f"policy.grasp_yaw_period_deg must be 180 / j for a whole j (180 for a rectangle, 90 for a cube) "
                    f"or null (from the dataset), got {self.grasp_yaw_period_deg!r}"
                )
        if self.height_source not in HEIGHT_SOURCES:
            raise ValueError(f"policy.height_source must be one of {HEIGHT_SOURCES}, got {self.height_source!r}")
        if self.height_source != "depth" and not self.use_depth:
            raise ValueError(
                f"policy.height_source={self.height_source!r} decodes the grasp height from an RGB-D input: set "
                "--policy.use_depth=true (without depth the policy grasps at --policy.grasp_height_m)"
            )
        if not (self.height_loss_weight >= 0 and math.isfinite(self.height_loss_weight)):
            raise ValueError(f"policy.height_loss_weight must be finite and >= 0, got {self.height_loss_weight!r}")
        if self.replan not in REPLAN_MODES:
            raise ValueError(f"policy.replan must be one of {REPLAN_MODES}, got {self.replan!r}")
        if self.depth < 1:
            raise ValueError(f"policy.depth must be >= 1, got {self.depth}")
        if self.n_obs_steps != 1:
            raise ValueError(f"EAM predicts from a single image: n_obs_steps must be 1, got {self.n_obs_steps}")
        check_augment_values(self)
        if self.pick_place:
            from .place import check_pick_place_values

            check_pick_place_values(self)
        resolve_calibration(self)

    # -- LeRobot contract ----------------------------------------------------------------------
    @property
    def observation_delta_indices(self) -> None:
        return None

    @property
    def action_delta_indices(self) -> None:
        # No action chunks: the label is the grasp point, so LeRobot never decodes extra frames.
        return None

    def validate_features(self) -> None:
        images = self.image_features
        if self.image_key not in images:
            raise ValueError(
                f"EAM needs the top image {self.image_key!r} among the input features, found "
                f"{sorted(images) or 'no image features'}; set --policy.image_key to one of them"
            )
        shape = tuple(images[self.image_key].shape)
        if len(shape) != 3 or shape[0] != 3:
            raise ValueError(f"{self.image_key} must be an RGB image (3, H, W), got shape {shape}")
        _, h, w = shape
        k = 2**self.depth
        if h % k or w % k:
            raise ValueError(
                f"{self.image_key} is {h}x{w} px, not divisible by 2**depth = {k}: use another "
                f"--policy.depth or image size"
            )
        if h != w:
            raise ValueError(f"the action map must be square like the workspace image, got {h}x{w}")
        check_calibration_size(self, w, h)
        if self.use_depth:
            if self.depth_key not in images:
                raise ValueError(
                    f"policy.use_depth=true reads the depth image {self.depth_key!r}, but the input features have "
                    f"none ({sorted(images)}): generate the dataset with `python -m datasets_gen --depth-camera ...`, "
                    "or train with --policy.use_depth=false"
                )
            got_depth = tuple(images[self.depth_key].shape)
            if got_depth != (1, h, w):
                raise ValueError(
                    f"{self.depth_key} must be a depth map of {self.image_key}'s size, (1, {h}, {w}), got shape "
                    f"{got_depth}: record both with the same --image-size"
                )
        action = self.output_features.get(ACTION) if self.output_features else None
        got = None if action is None else tuple(action.shape)
        if self.predict_yaw and got is not None and len(got) == 1 and got[0] < 4:
            raise ValueError(
                f"policy.predict_yaw=true learns the grasp yaw from action[..., 3], but the dataset's action has "
                f"shape {got}: it holds no yaw labels. Train with --policy.predict_yaw=false (fixed yaw "
                "--policy.grasp_yaw_rad), or on a datasets_gen dataset (actions [x, y, z, yaw, gripper])"
            )
        if got != (TCP_DIM,):
            raise ValueError(f"EAM emits 5-D actions [x, y, z, yaw, gripper]; the dataset's action has shape {got}")
        state = self.input_features.get(OBS_STATE)
        if state is not None and state.type is FeatureType.STATE and tuple(state.shape) != (TCP_DIM,):
            raise ValueError(f"observation.state must be the 5-D TCP state, got shape {tuple(state.shape)}")

    def validate_dataset(self, dataset_meta) -> None:
        """Refuse a training dataset whose env disagrees with this config; LeRobot's training start.

        ``dataset_meta`` is LeRobot's ``LeRobotDatasetMetadata`` (``.root``, ``.fps``). ``fps``
        must be the dataset's. The workspace rectangle, camera yaw, grasp height, image size and
        grasp yaw period (of its object; filled in here when ``grasp_yaw_period_deg`` is None)
        must be those of the env config in the dataset's generation record (the grasp height only
        without ``use_depth``: a depth policy decodes it per episode)
        (:data:`~lerobot_eam.envs.configuration.GENERATION_FILE`): otherwise the policy would
        decode its maps into another scene than the images show. A dataset without that record
        (not made by ``datasets_gen``, or merged with ``lerobot-edit-dataset``) trains, with a
        warning. Raises ``ValueError`` naming each disagreeing value on both sides.
        """
        root = Path(dataset_meta.root)
        name = getattr(dataset_meta, "repo_id", None) or root.name
        check_task(self, dataset_meta, name)
        # (this config's side, its value, the dataset's side, its value, the flag that fixes it)
        found: list[tuple[str, object, str, object, str | None]] = []
        if int(dataset_meta.fps) != self.fps:
            found.append(("policy.fps", self.fps, "fps (meta/info.json)", int(dataset_meta.fps), "fps"))
        env = recorded_env_config(root)
        if env is None:
            logger.warning(
                "dataset %s (%s) has no %s (not made by datasets_gen, or edited with lerobot-edit-dataset, "
                "which keeps only LeRobot's metadata): training anyway, but nothing checks that this policy's "
                "workspace and camera yaw %s are those its images were rendered with",
                name, root, GENERATION_FILE, self.workspace_settings(),
            )
        else:
            period_deg = math.degrees(env.grasp_yaw_period_rad)
            if self.grasp_yaw_period_deg is None:
                self.grasp_yaw_period_deg = period_deg  # saved with the config: evaluation has no dataset
            shared = {**self.workspace_settings(), "grasp_yaw_period_deg": self.grasp_yaw_period_deg}
            recorded = {**env.workspace_settings(), "grasp_yaw_period_deg": period_deg}
            if not self.use_depth:
                shared["grasp_height_m"], recorded["grasp_height_m"] = self.grasp_height_m, env.grasp_height_m
            found += [
                (f"policy.{k}", v, f"env {k}", recorded[k], k)
                for k, v in shared.items()
                if not math.isclose(v, recorded[k], abs_tol=1e-9)
            ]
            if env.image_size != self.image_size_px:
                found.append((f"{self.image_key} size, px", self.image_size_px, "env.image_size", env.image_size, None))
        check_calibration_for_dataset(self, env, name)
        if self.use_depth:
            check_depth_stats(self, dataset_meta)
        if not found:
            return
        lines = [f"  {mine} = {a}, but the dataset's {theirs} = {b}" for mine, a, theirs, b, _ in found]
        flags = " ".join(f"--policy.{flag}={b}" for _, _, _, b, flag in found if flag)
        fix = (
            f"Train with the dataset's values ({flags}) or on a dataset generated with this policy's."
            if flags
            else "The dataset's images do not match its own record: regenerate it."
        )
        raise ValueError(
            f"the EAM policy config disagrees with dataset {name} ({root}; env from {GENERATION_FILE}):\n"
            + "\n".join(lines)
            + f"\n{fix}"
        )

    # -- derived -------------------------------------------------------------------------------
    @property
    def grasp_yaw_period_rad(self) -> float:
        """The grasp symmetry period in radians (pi when neither set nor read from a dataset)."""
        return math.radians(self.grasp_yaw_period_deg) if self.grasp_yaw_period_deg is not None else math.pi

    @property
    def image_size_px(self) -> int:
        return int(self.image_features[self.image_key].shape[1])

    def workspace(self, image_size_px: int | None = None) -> Workspace:
        return self.make_workspace(image_size_px or self.image_size_px)
