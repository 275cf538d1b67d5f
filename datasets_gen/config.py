"""What a generated dataset is: its parameters (:class:`GenerationConfig`), its features, its seeds.

The ``cli`` metadata of the fields makes them the flags of ``python -m datasets_gen``; every
error here names the flag the user typed.
"""

from __future__ import annotations

import hashlib
from dataclasses import asdict, dataclass, field, replace

from datasets_gen.options import cli
from lerobot_eam.envs.configuration import PandaGraspConfig
from lerobot_eam.envs.features import (
    GRASP_TARGET_FIELDS,
    GRASP_TARGET_KEY,
    PLACE_TARGET_FIELDS,
    PLACE_TARGET_KEY,
    PRIMITIVE_INDEX_KEY,
    TCP_DIM,
    TCP_FIELDS,
    image_key,
)
from lerobot_eam.envs.tasks import is_pick_place
from lerobot_eam.velocity_labels import VELOCITY_LABEL_FEATURES

# The names of the state and action vectors a dataset stores (the env's TCP layout).
STATE_NAMES = list(TCP_FIELDS)
# ``grasp``: the EAM demonstrations (hover, descend, close, lift from the parked arm);
# ``velocity``: the velocity baseline's straight approaches from a random start pose, with its labels
# (lerobot_eam.velocity_expert).
EXPERTS = ("grasp", "velocity")
# What a velocity dataset needs of the env, set whatever the env flags say: the random start pose
# and the eye-in-hand camera the velocity policy sees through; no live top image (that policy
# never reads it and it is the costly render of a step).
VELOCITY_ENV = {"start_pose": "random", "wrist_camera": True, "live_camera": False}
# Settings added after datasets were made: left out of the identity at these values (the only
# ones those datasets had), so such datasets keep their identity, and with it ``--resume`` and the
# experiment runner's caches keyed by it.
# The env's such settings: ``OMITTED_AT_DEFAULT`` in lerobot_eam.envs.configuration.
LATE_DEFAULTS = {"expert": "grasp", "record": "tcp", "grasp_fraction": 0.5}
# What the state and action vectors hold (``--record``): ``tcp``, the env's TCP layout
# (:data:`STATE_NAMES`) and the grasp label; ``joints``, a teleoperated robot's recording: the
# Panda's joint positions and joint position targets, no grasp label (:mod:`datasets_gen.joints`,
# the input ``python -m datasets_gen label`` labels).
RECORDS = ("tcp", "joints")


class GenerationError(RuntimeError):
    """Generation cannot proceed (bad parameters, mismatched resume, unreliable expert, busy or unwritable root)."""


def image_side_multiple(expert: str) -> tuple[int, str]:
    """The multiple an image side must be for the default policy of ``expert``'s datasets to train on it, px,
    and why. Read from the policies' own defaults, so the two never disagree."""
    if expert == "velocity":
        from lerobot_eam.policies.cnn_lstm.configuration_cnn_lstm import CNNLSTMConfig

        blocks = len(CNNLSTMConfig.__dataclass_fields__["conv_channels"].default_factory())
        return 2**blocks, f"cnn_lstm's {blocks} conv blocks each halve it"
    from lerobot_eam.policies.eam.configuration_eam import EAMConfig

    depth = EAMConfig.__dataclass_fields__["depth"].default
    return 2**depth, f"EAM's network halves it policy.depth = {depth} times"


def check_image_size(size_px: int, expert: str) -> None:
    """Refuse an ``--image-size`` the default policy of ``expert``'s datasets cannot train on."""
    k, why = image_side_multiple(expert)
    if size_px % k == 0:
        return
    below = size_px // k * k
    nearest = f"{below} or {below + k}" if below else str(k)
    raise GenerationError(
        f"--image-size {size_px} is not a multiple of {k}, so the default policy cannot train on it ({why}): "
        f"pass --image-size {nearest} (any multiple of {k}, e.g. 32, 64, 96, 128)"
    )


@dataclass
class GenerationConfig:
    """Everything that determines a generated dataset; recorded in its card.

    ``num_locations`` object placements, each grasped ``grasps_per_location`` times at different
    random grasp points (thesis 5.1): episodes = num_locations * grasps_per_location.
    """

    repo_id: str = field(metadata=cli("dataset id 'user/name'"))
    root: str
    num_locations: int = field(default=75, metadata=cli("object placements"))
    grasps_per_location: int = field(default=1, metadata=cli("expert grasps (random grasp points) per placement"))
    seed: int = field(default=0, metadata=cli("base seed; every location, grasp and attempt derives its own from it"))
    video: bool = field(default=False, metadata=cli("store images as AV1 video instead of PNG frames"))
    env: PandaGraspConfig = field(default_factory=PandaGraspConfig)
    checkpoint_every: int = field(
        default=5, metadata=cli("ignored, kept for old command lines: every episode is committed as it is recorded")
    )
    expert: str = field(
        default="grasp",
        metadata=cli("grasp: EAM's hover-descend-grasp from the parked arm; velocity: straight approaches from a "
                     "random start pose with velocity and stop labels (sets --wrist-camera)", choices=EXPERTS),
    )
    grasp_fraction: float = field(
        default=0.5,
        metadata=cli("share of the object's grasp region the expert draws its grasp points from, per axis: 0.5 its "
                     "inner half (labels spread up to +-2 cm along a rectangle), 0 always its centre"),
    )
    record: str = field(
        default="tcp",
        metadata=cli("tcp: state and action are TCP poses [x, y, z, yaw, gripper] with the grasp_target label; joints: "
                     "as a teleoperated robot records, the Panda's 7 joint positions + gripper opening (m) and joint "
                     "position targets + gripper command, no grasp_target (label it with `python -m datasets_gen label`)",
                     choices=RECORDS),
    )

    def __post_init__(self) -> None:
        if self.expert not in EXPERTS:
            raise GenerationError(f"--expert must be one of {EXPERTS}, got {self.expert!r}")
        if self.expert == "velocity" and is_pick_place(self.env.task):
            raise GenerationError(f"--expert velocity records grasps only: drop --task {self.env.task} or use --expert grasp")
        if is_pick_place(self.env.task) and self.grasps_per_location != 1:
            raise GenerationError(f"--grasps-per-location must be 1 for --task {self.env.task} (its expert is "
                                  "deterministic given the scene): use --num-locations for more episodes")
        if not 0.0 <= self.grasp_fraction <= 1.0:
            raise GenerationError(f"--grasp-fraction must be in [0, 1] (0: the object's centre), got {self.grasp_fraction}")
        if is_pick_place(self.env.task) and self.grasp_fraction != LATE_DEFAULTS["grasp_fraction"]:
            raise GenerationError(f"--grasp-fraction applies to grasp demonstrations: the --task {self.env.task} expert "
                                  "always grasps the object's centre; drop --grasp-fraction")
        if self.record not in RECORDS:
            raise GenerationError(f"--record must be one of {RECORDS}, got {self.record!r}")
        if self.record == "joints" and (self.expert != "grasp" or is_pick_place(self.env.task)):
            raise GenerationError("--record joints records grasp demonstrations (--expert grasp, --task grasp) only: "
                                  "drop --expert / --task, or drop --record joints")
        if self.expert == "velocity":
            self.env = replace(self.env, **VELOCITY_ENV)
        if self.num_locations < 1:
            raise GenerationError(f"--num-locations must be >= 1, got {self.num_locations}")
        if self.grasps_per_location < 1:
            raise GenerationError(f"--grasps-per-location must be >= 1, got {self.grasps_per_location}")
        if self.checkpoint_every < 1:
            raise GenerationError(f"--checkpoint-every must be >= 1, got {self.checkpoint_every}")
        if "/" not in self.repo_id or self.repo_id.startswith("/") or self.repo_id.count("/") != 1:
            raise GenerationError(f"--repo-id must look like 'user/name', got {self.repo_id!r}")

    @property
    def num_episodes(self) -> int:
        return self.num_locations * self.grasps_per_location

    def episode_keys(self) -> list[tuple[int, int]]:
        """(location, grasp) of every episode, in dataset order."""
        return [(loc, g) for loc in range(self.num_locations) for g in range(self.grasps_per_location)]

    def identity(self) -> dict:
        """The parameters that must match for ``--resume`` to extend a dataset (and for a merge)."""
        d = asdict(self)
        for k in ("root", "checkpoint_every", "num_locations"):
            d.pop(k)
        for name, value in LATE_DEFAULTS.items():
            if d[name] == value:
                d.pop(name)
        d["env"] = self.env.identity_dict()
        return d


@dataclass(frozen=True)
class Shard:
    """Part ``index`` of ``count`` (0-based) of a dataset's episode list: a contiguous slice."""

    index: int
    count: int

    def __post_init__(self) -> None:
        if self.count < 1 or not 0 <= self.index < self.count:
            raise GenerationError(f"--shard must be 'i/N' with 0 <= i < N, got {self.index}/{self.count}")

    @classmethod
    def parse(cls, text: str) -> Shard:
        try:
            i, n = (int(v) for v in text.split("/"))
        except ValueError:
            raise GenerationError(f"--shard must be 'i/N' (e.g. 0/4), got {text!r}") from None
        return cls(i, n)

    def episode_range(self, num_episodes: int) -> tuple[int, int]:
        return self.index * num_episodes // self.count, (self.index + 1) * num_episodes // self.count

    def __str__(self) -> str:
        return f"{self.index}/{self.count}"


def derive_seed(*parts: int) -> int:
    """A stable 32-bit seed from integers (independent streams per location / grasp / attempt)."""
    h = hashlib.sha256(("eam:" + ":".join(str(p) for p in parts)).encode()).digest()
    return int.from_bytes(h[:4], "little")


def dataset_features(env_cfg: PandaGraspConfig, video: bool, expert: str = "grasp", record: str = "tcp") -> dict:
    """The LeRobot features of a dataset of ``env_cfg``'s env, ``expert``'s demonstrations, recorded as ``record``."""
    n = env_cfg.image_size
    img = {"dtype": "video" if video else "image", "shape": (n, n, 3), "names": ["height", "width", "channels"]}
    feats = {image_key(c): dict(img) for c in env_cfg.camera_names}
    # Depth follows LeRobot's convention (``lerobot.utils.feature_utils.hw_to_dataset_features``): a
    # one-channel camera feature flagged ``is_depth_map``; float32 frames record ``depth_unit`` "m"
    # (LeRobot returns them in ``depth_output_unit``, millimetres by default). Always raw TIFF frames,
    # also with --video: LeRobot's depth video codes depth in [0.01, 10] m, and the table's height is 0.
    depth = {"dtype": "image", "shape": (n, n, 1), "names": ["height", "width", "channels"],
             "info": {"is_depth_map": True}}
    feats.update({image_key(c): dict(depth, info=dict(depth["info"])) for c in env_cfg.depth_camera_names})
    if record == "joints":
        from datasets_gen.joints import JOINT_ACTION_NAMES, JOINT_STATE_NAMES

        feats["observation.state"] = {"dtype": "float32", "shape": (len(JOINT_STATE_NAMES),), "names": JOINT_STATE_NAMES}
        feats["action"] = {"dtype": "float32", "shape": (len(JOINT_ACTION_NAMES),), "names": JOINT_ACTION_NAMES}
        return feats  # no label: what `python -m datasets_gen label` derives
    feats["observation.state"] = {"dtype": "float32", "shape": (TCP_DIM,), "names": STATE_NAMES}
    feats["action"] = {"dtype": "float32", "shape": (TCP_DIM,), "names": STATE_NAMES}
    # Not an observation: the expert's grasp point, the label EAM maps are built from.
    feats[GRASP_TARGET_KEY] = {"dtype": "float32", "shape": (len(GRASP_TARGET_FIELDS),), "names": list(GRASP_TARGET_FIELDS)}
    if is_pick_place(env_cfg.task):
        # The primitive's place (the TCP pose where the gripper opens) and the primitive's index.
        feats[PLACE_TARGET_KEY] = {"dtype": "float32", "shape": (len(PLACE_TARGET_FIELDS),), "names": list(PLACE_TARGET_FIELDS)}
        feats[PRIMITIVE_INDEX_KEY] = {"dtype": "int64", "shape": (1,), "names": None}
    if expert == "velocity":
        feats.update({k: {**v, "shape": tuple(v["shape"])} for k, v in VELOCITY_LABEL_FEATURES.items()})
    return feats


__all__ = [
    "EXPERTS",
    "GRASP_TARGET_KEY",
    "LATE_DEFAULTS",
    "RECORDS",
    "STATE_NAMES",
    "VELOCITY_ENV",
    "GenerationConfig",
    "GenerationError",
    "Shard",
    "check_image_size",
    "dataset_features",
    "derive_seed",
    "image_side_multiple",
]
