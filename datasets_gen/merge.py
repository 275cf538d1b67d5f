"""Merge generated datasets (shards, worker parts) into one, keeping the generation record and the card.

The episodes are copied by LeRobot's own ``aggregate_datasets`` (``lerobot.datasets.aggregate``,
what ``lerobot-edit-dataset --operation.type merge`` runs), which drops everything outside
LeRobot's metadata; this module checks that the parts belong together (same generation
parameters, contiguous slices of one episode list, each complete), orders them, and writes the
merged ``meta/eam_generation.json`` and ``README.md``.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
from pathlib import Path

from datasets_gen.config import GenerationError
from datasets_gen.options import flag_name
from datasets_gen.record import (
    GENERATION_FILE,
    config_from_record,
    first_episode,
    read_generation_record,
    write_card,
    write_record,
)
from datasets_gen.root import LockedRoot, check_committed, parameter_differences, repair_root, swap_paths


def merge(roots: list[str | Path], out: str | Path) -> dict:
    """Merge the datasets at ``roots`` (in any order) into ``out``; returns the merged generation record.

    ``out`` may be one of ``roots`` (it is then replaced by the merged dataset in two renames,
    repaired on the next open if a kill falls between them).
    """
    out = Path(out)
    roots = [Path(r) for r in roots]
    if not roots:
        raise GenerationError("merge needs at least one --roots dataset")
    with contextlib.ExitStack() as stack:
        stack.enter_context(LockedRoot(out))  # outermost: a filesystem error names the output
        for path in dict.fromkeys(roots):
            if path != out:
                stack.enter_context(LockedRoot(path, name_errors=False))
        for path in roots:
            repair_root(path)
        return merge_locked(roots, out)


def _check_parts(roots: list[Path], records: list[dict | None]) -> list[int]:
    """Indices of ``roots`` in episode order; raises unless they tile one episode list from 0."""
    for path, rec in zip(roots, records, strict=True):
        if rec is None:
            raise GenerationError(
                f"{path} was not written by datasets_gen ({GENERATION_FILE} missing): merge plain LeRobot datasets "
                "with `lerobot-edit-dataset --operation.type merge`"
            )
        if len(rec["episodes"]) < rec["num_episodes"]:
            shard = f" --shard {rec['shard']}" if "shard" in rec else ""
            raise GenerationError(
                f"{path} is incomplete ({len(rec['episodes'])}/{rec['num_episodes']} episodes): "
                f"complete it first with --resume{shard}"
            )
    ref = records[0]["identity"]
    for path, rec in zip(roots[1:], records[1:], strict=True):
        if diffs := parameter_differences(ref, rec["identity"]):
            said = "; ".join(f"{flag_name(n)}: {a} != {b}" for n, a, b in diffs)
            raise GenerationError(
                f"{roots[0]} and {path} were generated with different parameters ({said}): merge only the shards of "
                "one run"
            )
    order = sorted(range(len(roots)), key=lambda i: first_episode(records[i]))
    pos = 0
    for i in order:
        start = first_episode(records[i])
        if start != pos:
            what = "a gap" if start > pos else "an overlap"
            raise GenerationError(
                f"{roots[i]} starts at episode {start} but the parts before it end at {pos} ({what}): pass every "
                "shard of one --num-locations run exactly once"
            )
        pos += len(records[i]["episodes"])
    return order


def merge_locked(roots: list[Path], out: Path) -> dict:
    """:func:`merge` with every lock already held and the sources repaired."""
    from lerobot.datasets.aggregate import aggregate_datasets

    records = [read_generation_record(r) if r.exists() else None for r in roots]
    order = _check_parts(roots, records)
    for path, rec in zip(roots, records, strict=True):
        check_committed(path, rec)  # LeRobot's merge would fail deep inside on an unreadable file
    if out.exists() and out not in roots:
        raise GenerationError(f"{out} already exists: choose another --root for the merged dataset")
    ordered = [records[i] for i in order]
    merged = {
        "identity": ordered[0]["identity"],
        "num_episodes": sum(len(r["episodes"]) for r in ordered),
        "first_episode": 0,
        "episodes": [e for r in ordered for e in r["episodes"]],
        "failed_attempts": sum(r["failed_attempts"] for r in ordered),
    }
    _, merging, old = swap_paths(out)
    shutil.rmtree(merging, ignore_errors=True)
    repo_id = merged["identity"]["repo_id"]
    aggregate_datasets(
        repo_ids=[repo_id] * len(order), aggr_repo_id=repo_id, roots=[roots[i] for i in order], aggr_root=merging
    )
    write_card(merging, config_from_record(merged, out), merged)
    write_record(merging, merged)
    if out.exists():
        os.replace(out, old)
        os.replace(merging, out)
        shutil.rmtree(old)
    else:
        out.parent.mkdir(parents=True, exist_ok=True)
        os.replace(merging, out)
    return json.loads(json.dumps(merged))


__all__ = ["merge", "merge_locked"]
