"""What ``python -m datasets_gen label`` reads of the source dataset: its layout, its gripper signal, the
close frame of each episode and the TCP pose there (never writing to it).

The close frame: the gripper signal (one dimension of ``action`` or ``observation.state``) starts
open at an episode's first frame; the close is the first frame at which it has moved at least half
way from that value towards its farthest value in the episode (the closed side: ``auto`` the side
it moves to, or ``high`` / ``low``), provided it moves by at least :data:`MIN_CLOSE_FRACTION` of
the signal's range over the whole dataset (less is noise, no close). A command (0 open .. 1 closed)
crosses at the frame the close is sent; a measured opening a few frames later, once the fingers
are half-way shut. The label is the TCP pose at that frame (:mod:`datasets_gen.kinematics`); an
episode with several closes (pick and place) is labelled at its first.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from datasets_gen.config import GenerationError
from lerobot_eam.envs.metrics import wrap_half_turn

GRIPPER_FEATURES = ("action", "observation.state")
CLOSED_SIDES = ("auto", "high", "low")
MIN_CLOSE_FRACTION = 0.25
INFO_FILE = "meta/info.json"


class LabelError(GenerationError):
    """``label`` cannot proceed; the message names the flag that fixes it (exit status 2)."""


def read_info(root: Path) -> dict:
    """``meta/info.json`` of a LeRobotDataset v3 at ``root``; anything else is a :class:`LabelError` naming ``--root``."""
    path = root / INFO_FILE
    if not path.is_file():
        what = "does not exist" if not root.exists() else f"holds no {INFO_FILE}"
        raise LabelError(f"--root {root} is not a LeRobotDataset: it {what}; pass the dataset's directory (the one "
                         "holding meta/ and data/)")
    try:
        info = json.loads(path.read_text())
        version = str(info["codebase_version"])
        info["features"].items()
    except (OSError, ValueError, KeyError, TypeError, AttributeError) as e:
        raise LabelError(f"--root {root}: {INFO_FILE} is not LeRobot's dataset info ({e!r}): pass a LeRobotDataset") from None
    if not version.startswith("v3"):
        raise LabelError(f"--root {root} is a LeRobotDataset {version}, not v3: convert it with LeRobot's "
                         "`python -m lerobot.datasets.v30.convert_dataset_v21_to_v30` first")
    return info


def vector_names(info: dict, key: str) -> list[str]:
    """The dimension names of float vector feature ``key`` (``d0, d1, ...`` where unnamed); [] if absent."""
    feat = info["features"].get(key)
    if not feat or feat.get("dtype") in ("image", "video") or len(feat.get("shape", ())) != 1:
        return []
    names = feat.get("names")
    if isinstance(names, dict):  # LeRobot's older {"motors": [...]} form
        names = next(iter(names.values()), None)
    n = int(feat["shape"][0])
    return [str(v) for v in names] if isinstance(names, list) and len(names) == n else [f"d{i}" for i in range(n)]


def image_size(info: dict, key: str) -> tuple[int, int]:
    """(width, height) px of image feature ``key`` (LeRobot stores (height, width, channels))."""
    feat = info["features"][key]
    shape, names = list(feat["shape"]), feat.get("names") or []
    if names[:1] == ["channels"]:  # (channels, height, width)
        return int(shape[2]), int(shape[1])
    return int(shape[1]), int(shape[0])


def resolve_image_key(info: dict, key: str | None) -> str:
    """The source's top camera image: ``key``, else ``observation.images.top_home``, else ``observation.images.top``."""
    from lerobot_eam.envs.features import HOME_IMAGE_KEY, TOP_CAMERA, image_key

    images = [k for k, f in info["features"].items() if f.get("dtype") in ("image", "video")]
    if key is None:
        key = next((k for k in (HOME_IMAGE_KEY, image_key(TOP_CAMERA)) if k in images), None)
        if key is None:
            raise LabelError(f"the dataset has no {HOME_IMAGE_KEY} or {image_key(TOP_CAMERA)} image ({', '.join(images) or 'no images'}): "
                             "pass --image-key, the camera the calibration is for")
    elif key not in images:
        raise LabelError(f"--image-key {key} is no image feature of the dataset (it has {', '.join(images) or 'none'})")
    if int(info["features"][key]["shape"][-1]) != 3 and (info["features"][key].get("names") or [""])[0] != "channels":
        raise LabelError(f"--image-key {key} is not an RGB image (shape {info['features'][key]['shape']}): pass the colour camera")
    return key


@dataclass(frozen=True)
class GripperSignal:
    """Dimension ``dim`` (named ``name``) of vector feature ``feature``; ``closed``: which way it closes."""

    feature: str
    dim: int
    name: str
    closed: str = "auto"

    def describe(self) -> dict:
        return {"feature": self.feature, "dim": self.dim, "name": self.name, "closed": self.closed}

    def __str__(self) -> str:
        return f"{self.feature}[{self.dim}] ({self.name!r})"


def resolve_gripper(info: dict, spec: str | None, closed: str) -> GripperSignal:
    """The gripper signal: ``spec`` = ``FEATURE:DIM`` (DIM an index or a dimension name), else the first
    dimension named like ``gripper`` of ``action``, else of ``observation.state``."""
    if closed not in CLOSED_SIDES:
        raise LabelError(f"--gripper-closed must be one of {CLOSED_SIDES}, got {closed!r}")
    names = {k: vector_names(info, k) for k in GRIPPER_FEATURES}
    if spec is None:
        for key in GRIPPER_FEATURES:
            dim = next((i for i, n in enumerate(names[key]) if "gripper" in n.lower()), None)
            if dim is not None:
                return GripperSignal(key, dim, names[key][dim], closed)
        shown = "; ".join(f"{k}: {', '.join(v) or 'absent'}" for k, v in names.items())
        raise LabelError(f"the dataset has no gripper signal: no action or observation.state dimension is named like "
                         f"'gripper' ({shown}); pass --gripper FEATURE:DIM, the dimension that opens and closes the "
                         "gripper (e.g. --gripper action:7)")
    key, _, dim_s = spec.rpartition(":")
    vec = vector_names(info, key)
    if not vec:
        raise LabelError(f"--gripper {spec}: {key or '(none)'} is no vector feature of the dataset; pass "
                         f"--gripper FEATURE:DIM with FEATURE one of {', '.join(k for k in names if names[k])}")
    dim = int(dim_s) if dim_s.lstrip("-").isdigit() else (vec.index(dim_s) if dim_s in vec else None)
    if dim is None or not -len(vec) <= dim < len(vec):
        raise LabelError(f"--gripper {spec}: {key} has no dimension {dim_s!r} (its {len(vec)}: {', '.join(vec)})")
    dim %= len(vec)
    return GripperSignal(key, dim, vec[dim], closed)


def check_signal_range(values: np.ndarray, gripper: GripperSignal) -> float:
    """The signal's range over the whole dataset; a constant (or non-finite) one is no gripper signal."""
    finite = values[np.isfinite(values)]
    span = float(finite.max() - finite.min()) if finite.size else 0.0
    if span <= 1e-9:
        raise LabelError(f"the dataset has no gripper signal: {gripper} never changes over the whole dataset; pass "
                         "--gripper FEATURE:DIM, the dimension that opens and closes the gripper")
    return span


def close_frame(signal: np.ndarray, closed: str, min_change: float) -> tuple[int | None, str]:
    """(index of the close frame, "") of one episode's gripper signal, or (None, why there is none)."""
    s = np.asarray(signal, dtype=np.float64)
    if not np.all(np.isfinite(s)):
        return None, "non-finite gripper values"
    d = s - s[0]
    far = {"high": d.max(), "low": d.min()}.get(closed, d[np.argmax(np.abs(d))])
    if abs(far) < min_change or (closed == "high" and far <= 0) or (closed == "low" and far >= 0):
        side = "" if closed == "auto" else f" {'up' if closed == 'high' else 'down'}"
        return None, (f"the gripper never closes: its signal moves at most {abs(far):.3g}{side} from the first frame's "
                      f"{s[0]:.3g} (a close moves it >= {min_change:.3g}; --gripper, --gripper-closed)")
    return int(np.argmax(d * np.sign(far) >= abs(far) / 2)), ""


@dataclass
class EpisodeLabel:
    """One labelled episode: the grasp [x, y, z, yaw] (base frame, m, rad; yaw in [-pi/2, pi/2)), its close
    frame, and per frame the TCP [x, y, z, yaw] and the gripper, 0 open .. 1 closed."""

    source_episode: int
    close: int
    grasp: np.ndarray
    tcp: np.ndarray
    gripper: np.ndarray


def label_episode(index: int, states: np.ndarray, signal: np.ndarray, gripper_state: np.ndarray | None, poses,
                  closed: str, min_change: float, workspace) -> EpisodeLabel | str:
    """The :class:`EpisodeLabel` of one episode (``states`` (T, D), ``signal`` (T,)), or the reason it has none.

    ``poses``: a :class:`~datasets_gen.kinematics.CartesianState` or ``JointKinematics``;
    ``gripper_state``: the state's own gripper (T,) in the env's 0 open .. 1 closed, copied; None:
    the signal normalised over the episode (0 at its first frame, 1 at its farthest)."""
    close, why = close_frame(signal, closed, min_change)
    if close is None:
        return why
    grasp, why = poses.pose(states[close])
    if grasp is None:
        return f"frame {close} (the close): {why}"
    if not workspace.contains(grasp[0], grasp[1]):
        return (f"the grasp ({grasp[0]:.3f}, {grasp[1]:.3f}) m at frame {close} is outside the workspace x "
                f"[{workspace.x_min_m}, {workspace.x_max_m}], y [{workspace.y_min_m}, {workspace.y_max_m}] m (--workspace-*)")
    tcp = np.empty((len(states), 4))
    for t, state in enumerate(states):
        # Other frames' range and tilt are not the label's business (the arm may approach tilted).
        pose, why = (grasp, "") if t == close else poses.pose(state, check=False)
        if pose is None:
            return f"frame {t}: {why}"
        tcp[t] = pose
    if gripper_state is None:
        d = np.asarray(signal, dtype=np.float64) - signal[0]
        gripper_state = np.clip(d / d[np.argmax(np.abs(d))], 0.0, 1.0)
    grasp = np.array([*grasp[:3], wrap_half_turn(float(grasp[3]))])
    return EpisodeLabel(index, close, grasp, tcp, np.asarray(gripper_state, dtype=np.float64))


__all__ = [
    "CLOSED_SIDES",
    "GRIPPER_FEATURES",
    "MIN_CLOSE_FRACTION",
    "EpisodeLabel",
    "GripperSignal",
    "LabelError",
    "check_signal_range",
    "close_frame",
    "image_size",
    "label_episode",
    "read_info",
    "resolve_gripper",
    "resolve_image_key",
    "vector_names",
]
