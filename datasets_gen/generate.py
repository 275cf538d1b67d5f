"""Record scripted-expert demonstrations as a LeRobotDataset v3: :func:`generate`, and the names other code imports.

Crash safety (:mod:`datasets_gen.store`): every episode is written in its own LeRobot writer
session and committed by the generation record (``meta/eam_generation.json``); the progress bar
counts an episode only after its commit. A SIGKILL at any point leaves a dataset that loads and
holds exactly the counted episodes once reopened (any later run, ``python -m datasets_gen repair``
or :func:`open_dataset` rolls back an episode that was being written, and only the files the
writer wrote; a kill outside that short write leaves a dataset LeRobot loads as it is);
``--resume`` completes it with no duplicate or partial episode, and refuses a dataset whose
committed files do not load (``repair --drop-unreadable`` drops those episodes, a ``--resume``
regenerates them). SIGINT finishes the current episode, commits it and stops. One process at a
time writes a root (an ``fcntl`` lock beside it).

Scale-out: the episodes are the ordered list of (location, grasp) pairs, each seeded from
``(seed, location, grasp, attempt)`` alone, so any contiguous slice of that list can be generated
on its own (``shard``: slice i of N, on any machine; ``workers``: N slices in N local processes,
:mod:`datasets_gen.parallel`) and the slices merged in order (:mod:`datasets_gen.merge`) equal a
serial run (:mod:`datasets_gen.serial`) episode for episode.

Where things live: parameters, features and seeds in :mod:`datasets_gen.config`, the generation
record and card in :mod:`datasets_gen.record`, opening a root (lock, rollback, checks) in
:mod:`datasets_gen.root`, the integrity check in :mod:`datasets_gen.verify`; this module
re-exports their public names.
"""

from __future__ import annotations

from pathlib import Path

from datasets_gen.config import (
    EXPERTS,
    GRASP_TARGET_KEY,
    LATE_DEFAULTS,
    STATE_NAMES,
    VELOCITY_ENV,
    GenerationConfig,
    GenerationError,
    Shard,
    check_image_size,
    dataset_features,
    derive_seed,
)
from datasets_gen.parallel import generate_parallel
from datasets_gen.record import (
    GENERATION_FILE,
    config_from_record,
    first_episode,
    read_generation_record,
    recorded_expert,
    write_card,
    write_record,
)
from datasets_gen.root import LockedRoot, check_record, open_dataset, repair_root, swap_paths
from datasets_gen.serial import MAX_ATTEMPTS_PER_EPISODE, generate_slice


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
    and merge the slices into ``cfg.root``. An ``--image-size`` the default policy cannot train
    on is refused before anything is written.
    """
    check_image_size(cfg.env.image_size, cfg.expert)
    if workers < 1:
        raise GenerationError(f"--workers must be >= 1, got {workers}")
    if workers > 1 and shard is not None:
        raise GenerationError("--workers and --shard do not combine: run one --shard per process or machine")
    if workers > 1:
        return generate_parallel(cfg, workers, resume=resume, progress=progress)
    start, stop = shard.episode_range(cfg.num_episodes) if shard else (0, cfg.num_episodes)
    if start == stop:
        raise GenerationError(f"--shard {shard} of {cfg.num_episodes} episodes is empty: use fewer shards")
    with LockedRoot(Path(cfg.root)):
        return generate_slice(cfg, start, stop, resume=resume, progress=progress, shard=shard)


__all__ = [
    "EXPERTS",
    "GENERATION_FILE",
    "GRASP_TARGET_KEY",
    "LATE_DEFAULTS",
    "MAX_ATTEMPTS_PER_EPISODE",
    "STATE_NAMES",
    "VELOCITY_ENV",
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
