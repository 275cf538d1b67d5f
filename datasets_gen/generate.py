"""Record scripted-expert demonstrations as a LeRobotDataset v3.

Crash safety: the published dataset at ``root`` is only ever replaced by a *finalized* copy.
Episodes are written into a staging copy next to it (``.<name>.staging``), finalized every
``checkpoint_every`` episodes and swapped in with two renames; a half-done swap is repaired on
the next run. SIGINT finishes the current episode and publishes everything recorded; SIGKILL
leaves the last published dataset (loadable, at most ``checkpoint_every - 1`` episodes behind),
and ``--resume`` completes it to the requested count without duplicates.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import signal
import threading
from dataclasses import asdict, dataclass, field
from pathlib import Path

import datasets
import numpy as np
from tqdm import tqdm

from lerobot_eam.envs.configuration import GraspSchedule, PandaGraspConfig
from lerobot_eam.envs.panda_grasp import PandaGraspEnv
from lerobot_eam.expert import ScriptedGraspExpert, run_expert_episode

GENERATION_FILE = "meta/eam_generation.json"
STATE_NAMES = ["x", "y", "z", "yaw", "gripper"]
GRASP_TARGET_KEY = "grasp_target"
MAX_ATTEMPTS_PER_EPISODE = 20


class GenerationError(RuntimeError):
    """Generation cannot proceed (bad parameters, mismatched resume, unreliable expert)."""


@dataclass
class GenerationConfig:
    """Everything that determines a generated dataset; recorded in its card.

    ``num_locations`` object placements, each grasped ``grasps_per_location`` times at different
    random grasp points (thesis 5.1): episodes = num_locations * grasps_per_location.
    """

    repo_id: str
    root: str
    num_locations: int = 75
    grasps_per_location: int = 1
    seed: int = 0
    video: bool = False
    env: PandaGraspConfig = field(default_factory=PandaGraspConfig)
    checkpoint_every: int = 5

    def __post_init__(self) -> None:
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

    def identity(self) -> dict:
        """The parameters that must match for ``--resume`` to extend a dataset."""
        d = asdict(self)
        for k in ("root", "checkpoint_every", "num_locations"):
            d.pop(k)
        return d


def derive_seed(*parts: int) -> int:
    """A stable 32-bit seed from integers (independent streams per location / grasp / attempt)."""
    h = hashlib.sha256(("eam:" + ":".join(str(p) for p in parts)).encode()).digest()
    return int.from_bytes(h[:4], "little")


def dataset_features(env_cfg: PandaGraspConfig, video: bool) -> dict:
    n = env_cfg.image_size
    img = {"dtype": "video" if video else "image", "shape": (n, n, 3), "names": ["height", "width", "channels"]}
    feats = {f"observation.images.{c}": dict(img) for c in env_cfg.camera_names}
    feats["observation.state"] = {"dtype": "float32", "shape": (5,), "names": STATE_NAMES}
    feats["action"] = {"dtype": "float32", "shape": (5,), "names": STATE_NAMES}
    # Not an observation: the expert's grasp point, the label EAM maps are built from.
    feats[GRASP_TARGET_KEY] = {"dtype": "float32", "shape": (4,), "names": ["x", "y", "z", "yaw"]}
    return feats


def _staging_paths(root: Path) -> tuple[Path, Path]:
    return root.parent / f".{root.name}.staging", root.parent / f".{root.name}.old"


def repair_interrupted_swap(root: Path) -> None:
    """Finish a publish that was killed between its two renames."""
    staging, old = _staging_paths(root)
    if not root.exists() and old.exists():
        if staging.exists() and (staging / ".complete").exists():
            os.replace(staging, root)
        else:
            os.replace(old, root)
    if old.exists() and root.exists():
        shutil.rmtree(old)


def _publish(staging: Path, root: Path) -> None:
    images = staging / "images"
    if images.is_dir() and not any(p.is_file() for p in images.rglob("*")):
        shutil.rmtree(images)  # the writer's temporary PNG folders, empty once episodes are embedded
    (staging / ".complete").touch()
    _, old = _staging_paths(root)
    if root.exists():
        os.replace(root, old)
    os.replace(staging, root)
    (root / ".complete").unlink(missing_ok=True)
    if old.exists():
        shutil.rmtree(old)


def read_generation_record(root: Path) -> dict | None:
    path = root / GENERATION_FILE
    if not path.exists():
        return None
    return json.loads(path.read_text())


def _write_card(root: Path, cfg: GenerationConfig, record: dict) -> None:
    params = {**cfg.identity(), "num_locations": cfg.num_locations}
    lines = [
        f"# {cfg.repo_id}",
        "",
        "Scripted-expert grasp demonstrations recorded with `python -m datasets_gen` (lerobot-eam).",
        "LeRobotDataset v3. Every episode is one successful pick (failed attempts are dropped).",
        "",
        f"- episodes: {record['num_episodes']} ({len(record['episodes'])} recorded, "
        f"{record['failed_attempts']} failed expert attempts dropped)",
        f"- features: {', '.join(dataset_features(cfg.env, cfg.video))}",
        "- `grasp_target`: [x, y, z, yaw] of the expert's grasp point (base frame, m, rad); a label, not an observation",
        "",
        "## Generation parameters",
        "",
        "```json",
        json.dumps(params, indent=2, sort_keys=True),
        "```",
        "",
    ]
    (root / "README.md").write_text("\n".join(lines))


def generate(cfg: GenerationConfig, resume: bool = False, progress: bool = True) -> dict:
    """Generate (or, with ``resume``, complete) the dataset; returns the generation record."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root = Path(cfg.root)
    repair_interrupted_swap(root)
    staging, _ = _staging_paths(root)
    if staging.exists():
        shutil.rmtree(staging)  # an unfinished batch from a killed run: its episodes were never published

    record = read_generation_record(root) if root.exists() else None
    if root.exists() and not resume:
        raise GenerationError(f"{root} already exists: pass --resume to complete it, or choose another --root/--repo-id")
    if root.exists() and record is None:
        raise GenerationError(f"{root} exists but was not written by datasets_gen ({GENERATION_FILE} missing)")
    if record is not None and record["identity"] != json.loads(json.dumps(cfg.identity())):
        raise GenerationError(
            f"--resume with different parameters than {root} was generated with: "
            f"recorded {record['identity']}, requested {cfg.identity()}"
        )
    if record is None:
        record = {"identity": cfg.identity(), "episodes": [], "failed_attempts": 0}
    record["num_episodes"] = cfg.num_episodes
    done = len(record["episodes"])
    todo = [
        (loc, g)
        for loc in range(cfg.num_locations)
        for g in range(cfg.grasps_per_location)
    ][done:]

    env = PandaGraspEnv(PandaGraspConfig.from_dict({**cfg.env.to_dict(), "terminate_on_success": False}))
    features = dataset_features(cfg.env, cfg.video)
    bar = tqdm(total=cfg.num_episodes, initial=done, desc=f"demos -> {cfg.repo_id}", unit="ep", disable=not progress)

    with _DeferredSigint() as sigint:
        try:
            while todo and not sigint.requested:
                batch, todo = todo[: cfg.checkpoint_every], todo[cfg.checkpoint_every :]
                if root.exists():
                    shutil.copytree(root, staging)
                    ds = LeRobotDataset.resume(cfg.repo_id, root=staging)
                else:
                    ds = LeRobotDataset.create(
                        cfg.repo_id, fps=cfg.env.fps, features=features, root=staging, use_videos=cfg.video,
                        robot_type="panda",
                    )
                published = len(record["episodes"])
                try:
                    for loc, g in batch:
                        record["episodes"].append(_record_episode(env, ds, cfg, loc, g, record))
                        bar.update(1)
                        bar.set_postfix(failed=record["failed_attempts"])
                        if sigint.requested:
                            break
                    ds.finalize()
                except BaseException:
                    # Never publish a batch that died half-way; the published dataset stays as it was.
                    del record["episodes"][published:]
                    ds.finalize()
                    shutil.rmtree(staging, ignore_errors=True)
                    raise
                (staging / GENERATION_FILE).write_text(json.dumps(record, indent=1))
                _write_card(staging, cfg, record)
                _publish(staging, root)
        finally:
            bar.close()
            env.close()
    if sigint.requested:
        raise KeyboardInterrupt(f"interrupted: {len(record['episodes'])}/{cfg.num_episodes} episodes published at {root}")
    return record


def _record_episode(env: PandaGraspEnv, ds, cfg: GenerationConfig, loc: int, grasp_idx: int, record: dict) -> dict:
    """Record one successful expert episode for (location, grasp); failed attempts are dropped."""
    location_seed = derive_seed(cfg.seed, loc)
    task = env.task
    for attempt in range(MAX_ATTEMPTS_PER_EPISODE):
        expert = ScriptedGraspExpert(
            np.random.default_rng(derive_seed(cfg.seed, loc, grasp_idx, attempt)),
            schedule=_schedule_for(cfg.env),
        )
        frames: list[dict] = []

        def keep(obs, action, info, _frames=frames, _expert=expert):
            frame = {f"observation.images.{k}": v for k, v in obs["pixels"].items()}
            frame["observation.state"] = obs["agent_pos"].astype(np.float32)
            frame["action"] = action.astype(np.float32)
            frame[GRASP_TARGET_KEY] = _expert.grasp.astype(np.float32)
            frame["task"] = task
            _frames.append(frame)

        # The env seed depends on the location only: every grasp of a location sees the same scene.
        success, reached, grasp, _ = run_expert_episode(env, expert, seed=location_seed, record=keep)
        if success:
            for frame in frames:
                ds.add_frame(frame)
            # One "Map" bar per saved episode would drown our own; LeRobot's loaders re-enable
            # them on exit, so switch them off right here.
            datasets.disable_progress_bars()
            ds.save_episode()
            return {
                "location": loc,
                "grasp": grasp_idx,
                "attempt": attempt,
                "env_seed": location_seed,
                "target_pose": [round(float(v), 6) for v in env.target_pose],
                "grasp_target": [round(float(v), 6) for v in grasp],
            }
        record["failed_attempts"] += 1
    raise GenerationError(
        f"the expert failed {MAX_ATTEMPTS_PER_EPISODE} times at location {loc} (seed {location_seed}); "
        "check the env parameters (region, object, distractors)"
    )


def _schedule_for(env_cfg: PandaGraspConfig) -> GraspSchedule:
    return GraspSchedule().scaled_to_fps(env_cfg.fps)


class _DeferredSigint:
    """Turns SIGINT into a flag so an episode is never cut in half while it is being written."""

    def __init__(self) -> None:
        self.requested = False

    def __enter__(self):
        self._previous = signal.getsignal(signal.SIGINT)
        if threading.current_thread() is threading.main_thread():
            signal.signal(signal.SIGINT, self._handle)
        return self

    def _handle(self, signum, frame) -> None:
        if self.requested:  # a second Ctrl-C: give up immediately
            raise KeyboardInterrupt
        self.requested = True
        print("\n[datasets_gen] interrupt: finishing the current episode and publishing (Ctrl-C again to abort)")

    def __exit__(self, *exc) -> None:
        if threading.current_thread() is threading.main_thread():
            signal.signal(signal.SIGINT, self._previous)
