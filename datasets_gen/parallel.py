"""``--workers N``: the remaining episodes split into N contiguous slices, one process each, then merged.

Each worker is a serial generator (:func:`datasets_gen.serial.generate_slice`) writing its slice
into ``<root>.parts/episodes-<start>-<stop>``, with the same per-episode crash safety as a serial
run; a killed run leaves those parts, and ``--resume`` with the same ``--workers`` completes them.
The parts (and an existing partial dataset at ``root``) are merged in episode order by
:func:`datasets_gen.merge.merge_locked` (LeRobot's ``aggregate_datasets``).
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import ctypes
import dataclasses
import json
import logging
import multiprocessing
import shutil
import signal
import sys
import time
from pathlib import Path

from tqdm import tqdm

from datasets_gen.config import GenerationConfig, GenerationError
from datasets_gen.merge import merge_locked
from datasets_gen.record import GENERATION_FILE, write_card
from datasets_gen.root import LockedRoot, check_committed, check_record, repair_root
from datasets_gen.serial import DeferredSigint, generate_slice, missing_keys

logger = logging.getLogger(__name__)
_POLL_S = 0.5


def parts_dir(root: Path) -> Path:
    return root.with_name(root.name + ".parts")


def split_range(start: int, stop: int, n: int) -> list[tuple[int, int]]:
    """``[start, stop)`` cut into at most ``n`` contiguous non-empty slices of near-equal length."""
    bounds = [start + i * (stop - start) // n for i in range(n + 1)]
    return [(a, b) for a, b in zip(bounds[:-1], bounds[1:], strict=True) if b > a]


def generate_parallel(cfg: GenerationConfig, workers: int, resume: bool, progress: bool) -> dict:
    """Generate ``cfg`` (or complete it, with ``resume``) in ``workers`` processes; returns the merged record."""
    root = Path(cfg.root)
    with LockedRoot(root):
        return _generate_parallel_locked(cfg, root, workers, resume, progress)


def _generate_parallel_locked(cfg: GenerationConfig, root: Path, workers: int, resume: bool, progress: bool) -> dict:
    record = repair_root(root)
    parts = parts_dir(root)
    if parts.exists() and not resume:
        raise GenerationError(
            f"{parts} holds the parts of an interrupted --workers run for --root {root}: pass --resume to "
            f"complete them, or delete {parts}"
        )
    check_record(root, record, cfg, 0, cfg.num_episodes, resume)
    if record is not None:
        check_committed(root, record)
        record = _fill_dropped(cfg, root, record, progress)
    done = len(record["episodes"]) if record else 0
    ranges = split_range(done, cfg.num_episodes, workers)
    if not ranges:
        write_card(root, cfg, record)
        return record
    part_roots = [parts / f"episodes-{a:06d}-{b:06d}" for a, b in ranges]
    if parts.exists():
        stray = sorted({p.name for p in parts.iterdir() if not p.name.startswith(".")} - {p.name for p in part_roots})
        if stray:
            raise GenerationError(
                f"{parts} holds parts {stray} of an interrupted run with another --workers or --num-locations: "
                f"rerun with those, or delete {parts}"
            )
    parts.mkdir(parents=True, exist_ok=True)

    t0 = time.perf_counter()
    bar = tqdm(total=cfg.num_episodes, initial=done, desc=f"demos -> {cfg.repo_id} ({len(ranges)} workers)",
               unit="ep", disable=not progress)
    pool = concurrent.futures.ProcessPoolExecutor(
        max_workers=len(ranges), mp_context=multiprocessing.get_context("spawn"), initializer=_die_with_parent
    )
    with DeferredSigint("the workers finish their current episode; --resume completes the run"), pool:
        futures = [
            pool.submit(_work, dataclasses.replace(cfg, root=str(p)), a, b, f"{i}/{len(ranges)}")
            for i, (p, (a, b)) in enumerate(zip(part_roots, ranges, strict=True))
        ]
        pending, t_first = set(futures), None
        while pending:
            _, pending = concurrent.futures.wait(pending, timeout=_POLL_S)
            bar.n = done + sum(_committed(p) for p in part_roots)
            bar.refresh()
            if t_first is None and bar.n > done:
                t_first = time.perf_counter()
        bar.close()
        statuses = [f.result() for f in futures]  # a worker's GenerationError surfaces here
    if "interrupted" in statuses:
        raise KeyboardInterrupt(
            f"interrupted: {bar.n}/{cfg.num_episodes} episodes committed in {parts}; rerun with --resume and "
            f"--workers {workers} to complete and merge them"
        )
    t_workers = time.perf_counter()
    merged = merge_locked(([root] if record is not None else []) + part_roots, root)
    shutil.rmtree(parts)
    logger.info(
        "%d workers: first episode committed after %.1f s, all %d after %.1f s, merged in %.1f s",
        len(ranges), (t_first or t_workers) - t0, cfg.num_episodes - done, t_workers - t0, time.perf_counter() - t_workers,
    )
    return merged


def _fill_dropped(cfg: GenerationConfig, root: Path, record: dict, progress: bool) -> dict:
    """Regenerate, serially and in place, the episodes ``repair --drop-unreadable`` dropped before the
    root's last one, so the episodes still to do are one contiguous tail the workers can split."""
    position = {k: i for i, k in enumerate(cfg.episode_keys())}
    end = max((position[(e["location"], e["grasp"])] + 1 for e in record["episodes"]), default=0)
    if not missing_keys(cfg, record, 0, end):
        return record
    logger.info("%s: regenerating the dropped episodes before episode %d in this process", root, end)
    return generate_slice(cfg, 0, end, resume=True, progress=progress)


def _committed(part: Path) -> int:
    try:
        return len(json.loads((part / GENERATION_FILE).read_text())["episodes"])
    except (FileNotFoundError, json.JSONDecodeError):
        return 0


def _work(cfg: GenerationConfig, start: int, stop: int, label: str) -> str:
    """One worker: episodes ``start:stop`` into its part, resumed if a killed run left it."""
    try:
        with LockedRoot(Path(cfg.root)):
            generate_slice(cfg, start, stop, resume=True, progress=False, shard=label)
    except KeyboardInterrupt:
        return "interrupted"
    return "done"


def _die_with_parent() -> None:
    """Workers end with the parent (Linux): an orphan would keep generating into a part nobody merges."""
    if sys.platform.startswith("linux"):
        with contextlib.suppress(OSError, AttributeError):
            ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG


__all__ = ["generate_parallel", "parts_dir", "split_range"]
