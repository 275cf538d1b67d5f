"""Serial generation of one slice of the episode list into a root (the caller holds its lock).

Every episode is recorded by the scripted expert, then written in its own LeRobot writer session
and committed by the generation record (:mod:`datasets_gen.store`); the progress bar counts an
episode only after its commit. SIGINT finishes the current episode, commits it and stops.
"""

from __future__ import annotations

import contextlib
import logging
import os
import shutil
import signal
import threading
from pathlib import Path

import datasets
import numpy as np
from tqdm import tqdm

from datasets_gen import store
from datasets_gen.config import (
    GRASP_TARGET_KEY,
    GenerationConfig,
    GenerationError,
    Shard,
    dataset_features,
    derive_seed,
)
from datasets_gen.joints import complete_joint_action, record_joint_frame
from datasets_gen.pick_place import record_pick_place
from datasets_gen.record import recorded_keys, write_card, write_record
from datasets_gen.root import check_committed, check_record, repair_root, swap_paths
from lerobot_eam.envs.configuration import PandaGraspConfig
from lerobot_eam.envs.features import image_key
from lerobot_eam.envs.panda_grasp import PandaGraspEnv
from lerobot_eam.envs.pick_place import PickPlaceEnv
from lerobot_eam.envs.tasks import is_pick_place
from lerobot_eam.expert import ScriptedGraspExpert, run_expert_episode
from lerobot_eam.velocity_expert import VelocityExpert, velocity_labels
from lerobot_eam.velocity_labels import EE_POSITION_KEY, OBJECT_POSITION_KEY, STOP_KEY, VELOCITY_KEY

logger = logging.getLogger(__name__)

MAX_ATTEMPTS_PER_EPISODE = 20


def missing_keys(cfg: GenerationConfig, record: dict, start: int, stop: int) -> list[tuple[int, int]]:
    """The (location, grasp) pairs of episodes ``start:stop`` the record does not hold, in episode-list order.

    Usually the tail after the committed episodes; also any ``repair --drop-unreadable`` dropped.
    """
    have = recorded_keys(record)
    return [k for k in cfg.episode_keys()[start:stop] if k not in have]


def generate_slice(
    cfg: GenerationConfig, start: int, stop: int, resume: bool, progress: bool, shard: Shard | str | None = None
) -> dict:
    """Episodes ``start:stop`` of ``cfg.episode_keys()`` into ``cfg.root``; the caller holds the root's lock."""
    root = Path(cfg.root)
    record = repair_root(root)
    check_record(root, record, cfg, start, stop, resume)
    if record is not None:
        check_committed(root, record)  # never append to a dataset that does not load
    else:
        record = {"identity": cfg.identity(), "num_episodes": stop - start, "first_episode": start,
                  "episodes": [], "failed_attempts": 0}
        if shard is not None:
            record["shard"] = str(shard)
        _create_empty(root, cfg, record)
    record["num_episodes"] = stop - start
    write_card(root, cfg, record)
    todo = missing_keys(cfg, record, start, stop)
    if not todo:
        return record

    env_cls = PickPlaceEnv if is_pick_place(cfg.env.task) else PandaGraspEnv
    env = env_cls(PandaGraspConfig.from_dict({**cfg.env.to_dict(), "terminate_on_success": False}))
    bar = tqdm(total=stop - start, initial=len(record["episodes"]), desc=f"demos -> {cfg.repo_id}", unit="ep",
               disable=not progress)
    with DeferredSigint() as sigint:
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
        cfg.repo_id, fps=cfg.env.fps, features=dataset_features(cfg.env, cfg.video, cfg.expert, cfg.record), root=new,
        use_videos=cfg.video, robot_type="panda",
    )
    ds.finalize()
    write_record(new, record)
    os.replace(new, root)


def load_episode_index(root: Path):
    """The episode metadata of ``root`` without its ``stats/`` columns, as LeRobot's
    ``load_episodes`` returns it (a ``datasets.Dataset`` with the same columns and rows)."""
    import pyarrow as pa
    import pyarrow.parquet as pq
    from lerobot.datasets.utils import EPISODES_DIR

    paths = sorted((Path(root) / EPISODES_DIR).glob("*/*.parquet"))
    if not paths:
        raise FileNotFoundError(f"no episode metadata under {Path(root) / EPISODES_DIR}")
    tables = []
    for path in paths:
        names = [n for n in pq.read_schema(path).names if not n.startswith("stats/")]
        tables.append(pq.read_table(path, columns=names))
    return datasets.Dataset(datasets.table.InMemoryTable(pa.concat_tables(tables)))


@contextlib.contextmanager
def episode_index_loader():
    """Within the block, LeRobot's writer loads the episode metadata with :func:`load_episode_index`.

    ``LeRobotDataset.resume`` loads it through ``datasets.Dataset.from_parquet``, which converts every
    column, the per-episode statistics included, into an Arrow cache before keeping the index
    columns: most of the time a generated episode takes. The writer reads only those index columns.
    """
    from lerobot.datasets import dataset_metadata

    original = dataset_metadata.load_episodes
    dataset_metadata.load_episodes = load_episode_index
    try:
        yield
    finally:
        dataset_metadata.load_episodes = original


def _append_episode(root: Path, cfg: GenerationConfig, record: dict, frames: list[dict], episode: dict) -> None:
    """One writer session for one episode, committed by the record (see :mod:`datasets_gen.store`)."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    committed = len(record["episodes"])
    store.begin_episode(root, committed)
    try:
        # The writer never decodes video; naming the backend skips LeRobot's torchcodec probe (0.4 s and
        # ~80 lines of load errors per call here).
        with episode_index_loader():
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
    if is_pick_place(cfg.env.task):
        return record_pick_place(env, cfg, loc, grasp_idx, record, MAX_ATTEMPTS_PER_EPISODE)
    location_seed = derive_seed(cfg.seed, loc)
    task = env.task
    velocity = cfg.expert == "velocity"
    joints = cfg.record == "joints"
    for attempt in range(MAX_ATTEMPTS_PER_EPISODE):
        rng = np.random.default_rng(derive_seed(cfg.seed, loc, grasp_idx, attempt))
        expert_cls = VelocityExpert if velocity else ScriptedGraspExpert
        expert = expert_cls(rng, schedule=cfg.env.schedule, grasp_fraction=cfg.grasp_fraction)
        frames: list[dict] = []

        def keep(obs, action, info, _frames=frames, _expert=expert):
            frame = {image_key(k): v for k, v in {**obs["pixels"], **obs.get("depth", {})}.items()}
            if joints:  # what a teleoperated robot records: no label (datasets_gen.joints)
                record_joint_frame(frame, _frames, env, action)
            else:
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
        if joints and success:
            complete_joint_action(frames[-1], env)  # the last step's targets, before the next reset
        if success:
            return frames, {
                "location": loc,
                "grasp": grasp_idx,
                "attempt": attempt,
                "env_seed": location_seed,
                "target_pose": [round(float(v), 6) for v in env.target_pose],
                GRASP_TARGET_KEY: [round(float(v), 6) for v in grasp],
                # Only where sizes vary: the records of fixed-size datasets stay as they were.
                **({"target_half_size_m": [round(float(v), 6) for v in env.target_half_size_m]}
                   if cfg.env.varies_object_size else {}),
            }
        record["failed_attempts"] += 1
    raise GenerationError(
        f"the expert failed {MAX_ATTEMPTS_PER_EPISODE} times at location {loc} (seed {location_seed}); "
        "check --region, --object, --object-height, --size-jitter and --distractors"
    )


def _add_velocity_labels(frames: list[dict], env: PandaGraspEnv, grasp: np.ndarray, fps: int) -> None:
    """The velocity and stop labels of a recorded episode, from its recorded TCP states and the
    TCP after the last step (what the env's state is once the rollout ends)."""
    path = np.stack([f["observation.state"][:4] for f in frames] + [env.tcp_state()[:4]])
    vel, stop = velocity_labels(path, fps, grasp[:3])
    for frame, v, s in zip(frames, vel, stop, strict=True):
        frame[VELOCITY_KEY], frame[STOP_KEY] = v, s


class DeferredSigint:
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


__all__ = ["MAX_ATTEMPTS_PER_EPISODE", "DeferredSigint", "generate_slice", "missing_keys"]
