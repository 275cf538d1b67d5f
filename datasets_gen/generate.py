"""Record scripted-expert demonstrations as a LeRobotDataset v3.

Crash safety (:mod:`datasets_gen.store`): every episode is written in its own LeRobot writer
session and committed by the generation record (``meta/eam_generation.json``); the progress bar
counts an episode only after its commit. A SIGKILL at any point leaves a dataset that loads and
holds exactly the counted episodes once reopened (any later run, ``python -m datasets_gen repair``
or :func:`open_dataset` rolls back an episode that was being written; a kill outside that short
write leaves a dataset LeRobot loads as it is); ``--resume`` completes it with no duplicate or partial
episode. SIGINT finishes the current episode, commits it and stops. One process at a time writes a
root (an ``fcntl`` lock beside it).

Scale-out: the episodes are the ordered list of (location, grasp) pairs, each seeded from
``(seed, location, grasp, attempt)`` alone, so any contiguous slice of that list can be generated
on its own (``shard``: slice i of N, on any machine; ``workers``: N slices in N local processes)
and the slices merged in order (:mod:`datasets_gen.merge`) equal a serial run episode for episode.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import shutil
import signal
import threading
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import datasets
import numpy as np
from tqdm import tqdm

from datasets_gen import store
from datasets_gen.options import cli
from lerobot_eam.envs.configuration import GENERATION_FILE, PandaGraspConfig, image_key
from lerobot_eam.envs.panda_grasp import PandaGraspEnv
from lerobot_eam.expert import ScriptedGraspExpert, run_expert_episode
from lerobot_eam.velocity_expert import VelocityExpert, velocity_labels
from lerobot_eam.velocity_labels import (
    EE_POSITION_KEY,
    OBJECT_POSITION_KEY,
    STOP_KEY,
    VELOCITY_KEY,
    VELOCITY_LABEL_FEATURES,
)

logger = logging.getLogger(__name__)

STATE_NAMES = ["x", "y", "z", "yaw", "gripper"]
GRASP_TARGET_KEY = "grasp_target"
MAX_ATTEMPTS_PER_EPISODE = 20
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
LATE_DEFAULTS = {"expert": "grasp"}


class GenerationError(RuntimeError):
    """Generation cannot proceed (bad parameters, mismatched resume, unreliable expert, busy or unwritable root)."""


@dataclass
class GenerationConfig:
    """Everything that determines a generated dataset; recorded in its card.

    ``num_locations`` object placements, each grasped ``grasps_per_location`` times at different
    random grasp points (thesis 5.1): episodes = num_locations * grasps_per_location.
    The ``cli`` metadata makes these fields the flags of ``python -m datasets_gen``.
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

    def __post_init__(self) -> None:
        if self.expert not in EXPERTS:
            raise GenerationError(f"--expert must be one of {EXPERTS}, got {self.expert!r}")
        if self.expert == "velocity":
            self.env = replace(self.env, **VELOCITY_ENV)
        if self.num_locations < 1:
            raise GenerationError(f"--num-locations must be >= 1, got {self.num_locations}")
        if self.grasps_per_location < 1:
            raise GenerationError(f"--grasps-per-location must be >= 1, got {self.grasps_per_location}")
        if self.checkpoint_every < 1:
            raise GenerationError(f"checkpoint_every must be >= 1, got {self.checkpoint_every}")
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
        if d["expert"] == LATE_DEFAULTS["expert"]:
            d.pop("expert")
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


def recorded_expert(record: dict) -> str:
    """The expert a generation record's dataset was made with (records without one: ``grasp``)."""
    return record["identity"].get("expert", LATE_DEFAULTS["expert"])


def dataset_features(env_cfg: PandaGraspConfig, video: bool, expert: str = "grasp") -> dict:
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
    feats["observation.state"] = {"dtype": "float32", "shape": (5,), "names": STATE_NAMES}
    feats["action"] = {"dtype": "float32", "shape": (5,), "names": STATE_NAMES}
    # Not an observation: the expert's grasp point, the label EAM maps are built from.
    feats[GRASP_TARGET_KEY] = {"dtype": "float32", "shape": (4,), "names": ["x", "y", "z", "yaw"]}
    if expert == "velocity":
        feats.update({k: {**v, "shape": tuple(v["shape"])} for k, v in VELOCITY_LABEL_FEATURES.items()})
    return feats


# ---------------------------------------------------------------------------------------------
# the generation record and the card
# ---------------------------------------------------------------------------------------------
def read_generation_record(root: Path) -> dict | None:
    path = Path(root) / GENERATION_FILE
    if not path.exists():
        return None
    return json.loads(path.read_text())


def first_episode(record: dict) -> int:
    """Position of the record's first episode in its config's episode list (0 unless a shard)."""
    return record.get("first_episode", 0)


def config_from_record(record: dict, root: Path) -> GenerationConfig:
    """The :class:`GenerationConfig` a record was generated with (``num_locations`` from its episode count)."""
    ident = record["identity"]
    total = first_episode(record) + record["num_episodes"]
    return GenerationConfig(
        repo_id=ident["repo_id"], root=str(root), num_locations=max(1, total // ident["grasps_per_location"]),
        grasps_per_location=ident["grasps_per_location"], seed=ident["seed"], video=ident["video"],
        env=PandaGraspConfig.from_dict(ident["env"]), expert=recorded_expert(record),
    )


def write_record(root: Path, record: dict) -> None:
    store.write_atomic(root / GENERATION_FILE, json.dumps(record, indent=1))


VELOCITY_CARD_LINE = (
    "- `velocity` [vx, vy, vz, wx, wy, wz] (m/s, rad/s: the TCP's motion to the next frame), `stop` (1 from the first "
    "frame within grasping distance of the grasp point), `object_position`, `ee_position` (m): labels, base frame"
)


def write_card(root: Path, cfg: GenerationConfig, record: dict) -> None:
    params = {**cfg.identity(), "num_locations": cfg.num_locations}
    shard = f" (shard {record['shard']}, episodes from {first_episode(record)})" if "shard" in record else ""
    lines = [
        f"# {cfg.repo_id}",
        "",
        "Scripted-expert grasp demonstrations recorded with `python -m datasets_gen` (lerobot-eam).",
        "LeRobotDataset v3. Every episode is one successful pick (failed attempts are dropped).",
        "",
        f"- episodes: {record['num_episodes']}{shard} ({len(record['episodes'])} recorded, "
        f"{record['failed_attempts']} failed expert attempts dropped)",
        f"- expert: `{cfg.expert}`",
        f"- features: {', '.join(dataset_features(cfg.env, cfg.video, cfg.expert))}",
        "- `grasp_target`: [x, y, z, yaw] of the expert's grasp point (base frame, m, rad); a label, not an observation",
        *([VELOCITY_CARD_LINE] if cfg.expert == "velocity" else []),
        "",
        "## Generation parameters",
        "",
        "```json",
        json.dumps(params, indent=2, sort_keys=True),
        "```",
        "",
    ]
    store.write_atomic(root / "README.md", "\n".join(lines))


# ---------------------------------------------------------------------------------------------
# opening a root: lock, repair, checks
# ---------------------------------------------------------------------------------------------
def swap_paths(root: Path) -> tuple[Path, Path, Path]:
    """Siblings of ``root``: a dataset being created, a merge being built, the dataset a merge replaces."""
    return (root.parent / f".{root.name}.new", root.parent / f".{root.name}.merging", root.parent / f".{root.name}.old")


def repair_root(root: Path) -> dict | None:
    """Bring ``root`` back to its last committed state after a kill; returns its record (None if absent).

    Call with the root's lock held.
    """
    new, merging, old = swap_paths(root)
    if not root.exists() and old.exists():  # a merge was killed between its two renames
        os.replace(merging if (merging / GENERATION_FILE).exists() else old, root)
    for stale in (new, merging, old):
        shutil.rmtree(stale, ignore_errors=True)
    record = read_generation_record(root) if root.exists() else None
    if record is not None and store.repair(root, len(record["episodes"])):
        logger.info("%s: rolled back an episode that was being written when the last run stopped", root)
    return record


class LockedRoot:
    """``with LockedRoot(root):`` holds the root's lock.

    A busy root, and any filesystem error inside the block, become a :class:`GenerationError`
    naming ``--root`` (the paths inside it, or beside it, mean little to the user).
    """

    def __init__(self, root: Path, name_errors: bool = True) -> None:
        self.root = root
        self._name_errors = name_errors
        self._lock = store.root_lock(root)

    def __enter__(self) -> Path:
        try:
            self._lock.__enter__()
        except store.RootLockedError as e:
            raise GenerationError(
                f"another generator is writing --root {self.root} ({e}, lock {store.lock_path(self.root)}); "
                "wait for it to finish or choose another --root"
            ) from None
        except OSError as e:
            raise GenerationError(f"cannot write --root {self.root}: {e}") from e
        return self.root

    def __exit__(self, exc_type, exc, tb) -> None:
        self._lock.__exit__(exc_type, exc, tb)
        if self._name_errors and isinstance(exc, OSError):
            raise GenerationError(f"cannot write --root {self.root}: {exc}") from exc


def check_record(root: Path, record: dict | None, cfg: GenerationConfig, start: int, stop: int, resume: bool) -> None:
    if root.exists() and not resume:
        raise GenerationError(f"{root} already exists: pass --resume to complete it, or choose another --root/--repo-id")
    if root.exists() and record is None:
        raise GenerationError(f"{root} exists but was not written by datasets_gen ({GENERATION_FILE} missing)")
    if record is None:
        return
    if recorded_expert(record) != cfg.expert:
        raise GenerationError(
            f"--root {root} holds --expert {recorded_expert(record)} demonstrations and --resume asks for --expert "
            f"{cfg.expert}: one dataset never mixes experts; pass --expert {recorded_expert(record)} or choose another --root"
        )
    if record["identity"] != json.loads(json.dumps(cfg.identity())):
        raise GenerationError(
            f"--resume with different parameters than {root} was generated with: "
            f"recorded {record['identity']}, requested {cfg.identity()}"
        )
    if first_episode(record) != start:
        held = f"shard {record['shard']}" if "shard" in record else "a whole dataset"
        raise GenerationError(
            f"--root {root} holds {held} starting at episode {first_episode(record)}, but this run would start "
            f"at episode {start}: resume it with the --shard and --num-locations it was generated with"
        )
    have = len(record["episodes"])
    if have > stop - start:
        per = cfg.grasps_per_location
        raise GenerationError(
            f"--resume asks for {stop - start} episodes ({cfg.num_locations} locations x {per}) but {root} already "
            f"holds {have} ({have // per} locations): pass --num-locations {(start + have) // per} or more to extend "
            "it, or choose another --root for a smaller dataset"
        )


def open_dataset(root: str | Path):
    """The dataset at ``root`` as a ``LeRobotDataset``, after rolling back an episode a kill left half-written."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root = Path(root)
    with LockedRoot(root):
        record = repair_root(root)
    if record is None:
        raise GenerationError(f"{root} holds no dataset written by datasets_gen ({GENERATION_FILE} missing)")
    return LeRobotDataset(record["identity"]["repo_id"], root=root)


# ---------------------------------------------------------------------------------------------
# serial generation of one slice of the episode list
# ---------------------------------------------------------------------------------------------
def generate(
    cfg: GenerationConfig,
    resume: bool = False,
    progress: bool = True,
    workers: int = 1,
    shard: Shard | None = None,
) -> dict:
    """Generate (or, with ``resume``, complete) the dataset at ``cfg.root``; returns the generation record.

    ``shard``: generate only that slice of the episode list (a dataset to merge with the others
    through :func:`datasets_gen.merge.merge`). ``workers`` > 1: generate in that many processes
    and merge the slices into ``cfg.root``.
    """
    if workers < 1:
        raise GenerationError(f"--workers must be >= 1, got {workers}")
    if workers > 1 and shard is not None:
        raise GenerationError("--workers and --shard do not combine: run one --shard per process or machine")
    if workers > 1:
        from datasets_gen.parallel import generate_parallel

        return generate_parallel(cfg, workers, resume=resume, progress=progress)
    start, stop = shard.episode_range(cfg.num_episodes) if shard else (0, cfg.num_episodes)
    if start == stop:
        raise GenerationError(f"--shard {shard} of {cfg.num_episodes} episodes is empty: use fewer shards")
    root = Path(cfg.root)
    with LockedRoot(root):
        return generate_slice(cfg, start, stop, resume=resume, progress=progress, shard=shard)


def generate_slice(
    cfg: GenerationConfig, start: int, stop: int, resume: bool, progress: bool, shard: Shard | str | None = None
) -> dict:
    """Episodes ``start:stop`` of ``cfg.episode_keys()`` into ``cfg.root``; the caller holds the root's lock."""
    root = Path(cfg.root)
    record = repair_root(root)
    check_record(root, record, cfg, start, stop, resume)
    if record is None:
        record = {"identity": cfg.identity(), "num_episodes": stop - start, "first_episode": start,
                  "episodes": [], "failed_attempts": 0}
        if shard is not None:
            record["shard"] = str(shard)
        _create_empty(root, cfg, record)
    record["num_episodes"] = stop - start
    write_card(root, cfg, record)
    todo = cfg.episode_keys()[start + len(record["episodes"]) : stop]
    if not todo:
        return record

    env = PandaGraspEnv(PandaGraspConfig.from_dict({**cfg.env.to_dict(), "terminate_on_success": False}))
    bar = tqdm(total=stop - start, initial=len(record["episodes"]), desc=f"demos -> {cfg.repo_id}", unit="ep",
               disable=not progress)
    with _DeferredSigint() as sigint:
        try:
            for loc, g in todo:
                frames, episode = _run_expert(env, cfg, loc, g, record)
                _append_episode(root, cfg, record, frames, episode)
                bar.update(1)
                bar.set_postfix(failed=record["failed_attempts"])
                if sigint.requested:
                    break
        finally:
            bar.close()
            env.close()
    if sigint.requested and len(record["episodes"]) < stop - start:
        raise KeyboardInterrupt(
            f"interrupted: {len(record['episodes'])}/{stop - start} episodes committed at {root} (--resume completes it)"
        )
    return record


def _create_empty(root: Path, cfg: GenerationConfig, record: dict) -> None:
    """An empty dataset with its record, published at ``root`` in one rename (a kill leaves no half-made root)."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    new, _, _ = swap_paths(root)
    ds = LeRobotDataset.create(
        cfg.repo_id, fps=cfg.env.fps, features=dataset_features(cfg.env, cfg.video, cfg.expert), root=new,
        use_videos=cfg.video, robot_type="panda",
    )
    ds.finalize()
    write_record(new, record)
    os.replace(new, root)


def _append_episode(root: Path, cfg: GenerationConfig, record: dict, frames: list[dict], episode: dict) -> None:
    """One writer session for one episode, committed by the record (see :mod:`datasets_gen.store`)."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    committed = len(record["episodes"])
    store.begin_episode(root, committed)
    try:
        # The writer never decodes video; naming the backend skips LeRobot's torchcodec probe (0.4 s and
        # ~80 lines of load errors per call here).
        ds = LeRobotDataset.resume(cfg.repo_id, root=root, video_backend="pyav")
        try:
            for frame in frames:
                ds.add_frame(frame)
            # One "Map" bar per saved episode would drown our own; LeRobot's loaders re-enable
            # them on exit, so switch them off right here.
            datasets.disable_progress_bars()
            ds.save_episode()
        finally:
            ds.finalize()
        store.compact_episode_metadata(root)
        images = root / "images"
        if images.is_dir() and not any(p.is_file() for p in images.rglob("*")):
            shutil.rmtree(images)  # the writer's temporary PNG folders, empty once the episode is embedded
        record["episodes"].append(episode)
        write_card(root, cfg, record)
        write_record(root, record)  # the commit
    except BaseException:
        if len(record["episodes"]) > committed:
            record["episodes"].pop()
        store.repair(root, committed)
        raise
    store.end_episode(root)


def _run_expert(env: PandaGraspEnv, cfg: GenerationConfig, loc: int, grasp_idx: int, record: dict) -> tuple[list[dict], dict]:
    """Frames and record entry of one successful expert episode for (location, grasp); failed attempts are dropped."""
    location_seed = derive_seed(cfg.seed, loc)
    task = env.task
    velocity = cfg.expert == "velocity"
    for attempt in range(MAX_ATTEMPTS_PER_EPISODE):
        rng = np.random.default_rng(derive_seed(cfg.seed, loc, grasp_idx, attempt))
        expert_cls = VelocityExpert if velocity else ScriptedGraspExpert
        expert = expert_cls(rng, schedule=cfg.env.schedule)
        frames: list[dict] = []

        def keep(obs, action, info, _frames=frames, _expert=expert):
            frame = {image_key(k): v for k, v in {**obs["pixels"], **obs.get("depth", {})}.items()}
            frame["observation.state"] = obs["agent_pos"].astype(np.float32)
            frame["action"] = action.astype(np.float32)
            frame[GRASP_TARGET_KEY] = _expert.grasp.astype(np.float32)
            if velocity:
                frame[OBJECT_POSITION_KEY] = env.target_pose_now()[:3].astype(np.float32)
                frame[EE_POSITION_KEY] = frame["observation.state"][:3].copy()
            frame["task"] = task
            _frames.append(frame)

        # The env seed depends on the location only: every grasp of a location sees the same scene
        # (and, for the velocity expert, starts from the same pose, thesis 5.1).
        success, reached, grasp, _ = run_expert_episode(env, expert, seed=location_seed, record=keep)
        if velocity and success:
            success = expert.path_in_view  # never seen false, but a demonstration must keep it
        if velocity and success:
            _add_velocity_labels(frames, env, grasp, cfg.env.fps)
        if success:
            return frames, {
                "location": loc,
                "grasp": grasp_idx,
                "attempt": attempt,
                "env_seed": location_seed,
                "target_pose": [round(float(v), 6) for v in env.target_pose],
                "grasp_target": [round(float(v), 6) for v in grasp],
                # Only where sizes vary: the records of fixed-size datasets stay as they were.
                **({"target_half_size_m": [round(float(v), 6) for v in env.target_half_size_m]}
                   if cfg.env.varies_object_size else {}),
            }
        record["failed_attempts"] += 1
    raise GenerationError(
        f"the expert failed {MAX_ATTEMPTS_PER_EPISODE} times at location {loc} (seed {location_seed}); "
        "check the env parameters (region, object, distractors)"
    )


def _add_velocity_labels(frames: list[dict], env: PandaGraspEnv, grasp: np.ndarray, fps: int) -> None:
    """The velocity and stop labels of a recorded episode, from its recorded TCP states and the
    TCP after the last step (what the env's state is once the rollout ends)."""
    path = np.stack([f["observation.state"][:4] for f in frames] + [env.tcp_state()[:4]])
    vel, stop = velocity_labels(path, fps, grasp[:3])
    for frame, v, s in zip(frames, vel, stop, strict=True):
        frame[VELOCITY_KEY], frame[STOP_KEY] = v, s


class _DeferredSigint:
    """Turns SIGINT into a flag so an episode is never cut in half while it is being written."""

    def __init__(self, message: str = "finishing the current episode (Ctrl-C again to abort)") -> None:
        self.requested = False
        self._message = message

    def __enter__(self):
        self._previous = signal.getsignal(signal.SIGINT)
        if threading.current_thread() is threading.main_thread():
            signal.signal(signal.SIGINT, self._handle)
        return self

    def _handle(self, signum, frame) -> None:
        if self.requested:  # a second Ctrl-C: give up immediately
            raise KeyboardInterrupt
        self.requested = True
        logger.warning("interrupt: %s", self._message)

    def __exit__(self, *exc) -> None:
        if threading.current_thread() is threading.main_thread():
            signal.signal(signal.SIGINT, self._previous)


__all__ = [
    "EXPERTS",
    "GENERATION_FILE",
    "GenerationConfig",
    "GenerationError",
    "LockedRoot",
    "Shard",
    "check_record",
    "config_from_record",
    "dataset_features",
    "derive_seed",
    "first_episode",
    "generate",
    "generate_slice",
    "open_dataset",
    "read_generation_record",
    "recorded_expert",
    "repair_root",
    "swap_paths",
    "write_card",
    "write_record",
]
