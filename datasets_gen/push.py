"""Publish an existing dataset into a local hub directory (and, explicitly, to the real Hub)."""

from __future__ import annotations

import shutil
from pathlib import Path

from datasets_gen.config import GenerationError
from datasets_gen.root import LockedRoot, check_committed, repair_root
from datasets_gen.store import PENDING_DIR


def push(root: str, hub_dir: str, repo_id: str, to_hub: bool = False, overwrite: bool = False) -> Path:
    """Copy ``root`` to ``<hub_dir>/<repo_id>`` and check that it loads from there.

    With ``to_hub`` also uploads with ``LeRobotDataset.push_to_hub`` (needs network and a token).
    """
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    src = Path(root)
    if not (src / "meta" / "info.json").exists():
        raise GenerationError(f"{src} is not a LeRobotDataset (meta/info.json missing)")
    with LockedRoot(src):
        record = repair_root(src)  # never publish an episode a killed generator left half-written
        if record is not None:
            check_committed(src, record)  # nor one whose files no longer load
    dst = Path(hub_dir) / repo_id
    if dst.resolve() != src.resolve():
        if dst.exists():
            if not overwrite:
                raise GenerationError(f"{dst} already exists: pass --overwrite to replace it")
            shutil.rmtree(dst)
        dst.parent.mkdir(parents=True, exist_ok=True)
        tmp = dst.parent / f".{dst.name}.pushing"
        shutil.rmtree(tmp, ignore_errors=True)
        shutil.copytree(src, tmp, ignore=shutil.ignore_patterns(PENDING_DIR, PENDING_DIR + ".tmp"))
        tmp.replace(dst)
    ds = LeRobotDataset(repo_id, root=dst)
    print(f"[datasets_gen] {repo_id}: {ds.num_episodes} episodes, {ds.num_frames} frames at {dst}")
    if to_hub:
        ds.push_to_hub()
        print(f"[datasets_gen] pushed {repo_id} to the Hugging Face Hub")
    return dst
