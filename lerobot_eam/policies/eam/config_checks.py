"""Checks of an :class:`~.configuration_eam.EAMConfig` against its training dataset, and its camera
calibration (``--policy.calibration``): kept apart so the config module stays the list of settings."""

from __future__ import annotations

import json
import logging
import math
from pathlib import Path

import numpy as np

from lerobot_eam.camera_model import CALIBRATE_COMMAND, CalibrationError, CameraModel, load_calibration
from lerobot_eam.envs.features import PLACE_TARGET_KEY

logger = logging.getLogger(__name__)

# Depth in metres above the table: no point of a top view reaches this (the camera is 1.5 m up, the
# tallest object 10 cm), while any object in millimetres (LeRobot's default unit) is >= 20.
MAX_DEPTH_M = 1.0
# A perspective camera's z-depth in metres (before rectification): a table-top camera sees nothing
# this far, while its z-depth in millimetres (>= 100 for anything 10 cm away) is beyond it.
MAX_Z_DEPTH_M = 20.0
DEPTH_UNIT_HINT = (
    "depth must be heights above the table in metres; LeRobotDataset returns depth in millimetres unless "
    "depth_output_unit='m': train with --dataset.depth_output_unit=m (the configs/train_eam_*.json set it)"
)
CALIBRATION_HINT = (
    f"make one with `{CALIBRATE_COMMAND} --render <the dataset's --env.* camera flags> --out calibration.json` "
    f"(sim) or `{CALIBRATE_COMMAND} --image photo.png --out calibration.json` (a real camera; docs/camera.md)"
)


# Rigid augmentation: a shift beyond this moves most labels out of the 50 cm workspace.
MAX_AUGMENT_SHIFT_M = 0.1


def check_augment_values(cfg) -> None:
    """``augment_rotation_deg`` in [0, 180] and ``augment_shift_m`` in [0, MAX_AUGMENT_SHIFT_M]."""
    if not (math.isfinite(cfg.augment_rotation_deg) and 0.0 <= cfg.augment_rotation_deg <= 180.0):
        raise ValueError("policy.augment_rotation_deg must be degrees in [0, 180] (0: no turns; 180: any), "
                         f"got {cfg.augment_rotation_deg!r}")
    if not (math.isfinite(cfg.augment_shift_m) and 0.0 <= cfg.augment_shift_m <= MAX_AUGMENT_SHIFT_M):
        raise ValueError(f"policy.augment_shift_m must be metres in [0, {MAX_AUGMENT_SHIFT_M}] (0: no shifts), "
                         f"got {cfg.augment_shift_m!r}")


def resolve_calibration(cfg) -> None:
    """Read ``cfg.calibration`` (a ``calibration.json`` path) into ``cfg.calibration_data`` and clear
    the path, so a saved config carries the calibration itself (evaluation needs no file) and a path
    given at evaluation (``--policy.calibration``) replaces the stored one. Raises
    :class:`~lerobot_eam.camera_model.CalibrationError` naming the flag and the command that makes one."""
    if cfg.rectify_height_m is not None and not 0.0 <= cfg.rectify_height_m <= 0.2:
        raise ValueError(f"policy.rectify_height_m must be a height above the table in [0, 0.2] m, got {cfg.rectify_height_m}")
    if cfg.calibration is None:
        if cfg.calibration_data is not None:
            CameraModel.from_dict(cfg.calibration_data)  # a stored calibration must still be one
        return
    path = Path(cfg.calibration)
    if not path.is_file():
        raise CalibrationError(f"--policy.calibration={path}: no such file; {CALIBRATION_HINT}")
    load_calibration(path)  # the format checks, with their messages
    data = json.loads(path.read_text())
    data["file"] = str(path)
    if cfg.calibration_data is not None and cfg.calibration_data != data:
        logger.info("policy.calibration: %s replaces the calibration stored in the policy config", path)
    cfg.calibration_data, cfg.calibration = data, None


def calibration_camera(cfg) -> CameraModel | None:
    """The camera of the config's calibration, None without one."""
    return None if cfg.calibration_data is None else CameraModel.from_dict(cfg.calibration_data)


def rectify_plane_m(cfg) -> float:
    """The height above the table (m) images are rectified from: ``rectify_height_m``, else the nominal
    object's top, twice the grasp height (the expert grasps at mid height): the face an orthographic
    camera sees lands exactly where that camera shows it (:mod:`lerobot_eam.rectify`)."""
    return 2 * cfg.grasp_height_m if cfg.rectify_height_m is None else cfg.rectify_height_m


def check_calibration_size(cfg, width_px: int, height_px: int) -> None:
    """Refuse a calibration made for images of another size than the policy's input image."""
    camera = calibration_camera(cfg)
    if camera is not None and (camera.width_px, camera.height_px) != (width_px, height_px):
        source = cfg.calibration_data.get("file", "the stored calibration")
        raise CalibrationError(
            f"policy.calibration ({source}) is for {camera.width_px}x{camera.height_px} px images but {cfg.image_key} "
            f"is {width_px}x{height_px} px: calibrate at the dataset's size (`{CALIBRATE_COMMAND} --render "
            f"--env.image_size={width_px} ... --out calibration.json`), or record the dataset and evaluate with "
            f"--env.image_size={camera.width_px}"
        )


def check_calibration_for_dataset(cfg, env, name: str) -> None:
    """Refuse a perspective-camera dataset (its generation record's env, ``env``) trained without a
    calibration, and a calibration with an orthographic one (its images are the grid already)."""
    if env is None:
        return
    perspective = getattr(env, "camera", "orthographic") == "perspective"
    if perspective and cfg.calibration_data is None:
        raise CalibrationError(
            f"dataset {name} was recorded with a perspective top camera (its generation record's env.camera), whose "
            "pixels are no table positions: train with --policy.calibration=calibration.json; " + CALIBRATION_HINT
        )
    if not perspective and cfg.calibration_data is not None:
        raise CalibrationError(
            f"dataset {name} was recorded with the orthographic top camera (its images are the workspace grid), but "
            "--policy.calibration was given: drop it at training (pass it at evaluation, for a perspective camera)"
        )


def check_task(cfg, dataset_meta, name: str) -> None:
    """A place dataset's ``action`` is no grasp label, and a grasp dataset has no place: refuse both."""
    is_place = PLACE_TARGET_KEY in (getattr(dataset_meta, "features", None) or {})
    if cfg.pick_place and not is_place:
        raise ValueError(
            f"policy.pick_place=true trains a pick and a place map, but dataset {name} is a grasp dataset (no "
            f"{PLACE_TARGET_KEY!r} feature): train it with --policy.pick_place=false (configs/train_eam_c8.json), "
            "or generate a pick-and-place dataset with `python -m datasets_gen --task stack|place|pyramid`"
        )
    if is_place and not cfg.pick_place:
        raise ValueError(
            f"dataset {name} is a pick-and-place dataset (it has {PLACE_TARGET_KEY!r}), but policy.pick_place=false "
            "trains a single grasp: train with --policy.pick_place=true (configs/train_eam_c8_pick_place.json)"
        )


def check_depth_stats(cfg, dataset_meta) -> None:
    """Refuse depth statistics in millimetres before the first step, not with a batch error after the
    data loader has started (LeRobot rescales them to the unit its dataset returns depth in). A
    calibrated camera's depth is z-depth, compared with :data:`MAX_Z_DEPTH_M`."""
    stats = (getattr(dataset_meta, "stats", None) or {}).get(cfg.depth_key)
    limit = MAX_DEPTH_M if cfg.calibration_data is None else MAX_Z_DEPTH_M
    if stats is not None and "max" in stats and float(np.max(stats["max"])) > limit:
        raise ValueError(
            f"{cfg.depth_key} reaches {float(np.max(stats['max'])):g} in the dataset's statistics as loaded: "
            + DEPTH_UNIT_HINT
        )


__all__ = [
    "CALIBRATION_HINT",
    "DEPTH_UNIT_HINT",
    "MAX_DEPTH_M",
    "MAX_Z_DEPTH_M",
    "calibration_camera",
    "check_augment_values",
    "check_calibration_for_dataset",
    "check_calibration_size",
    "check_depth_stats",
    "check_task",
    "rectify_plane_m",
    "resolve_calibration",
]
