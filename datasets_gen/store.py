"""Crash-safe writes into a LeRobotDataset directory: one lock per root, one transaction per episode.

Why a transaction: LeRobot's writer keeps its data and episode-metadata parquet files open
(``pq.ParquetWriter``) and writes their footers only in ``finalize()``, and it buffers episode
metadata in memory, so a writer killed after ``save_episode()`` leaves footer-less parquet files
that no reader opens and that cannot be repaired. Each episode is therefore written in its own
writer session (``LeRobotDataset.resume`` -> ``save_episode`` -> ``finalize``; a resumed writer
always starts new data, metadata and video files and never rewrites old ones), bracketed by:

1. :func:`begin_episode`: a snapshot of the small files a session rewrites (``meta/info.json``,
   ``meta/stats.json``, ``meta/tasks.parquet``, the card ``README.md``, the episode-metadata
   parquet, kept to one file by :func:`compact_episode_metadata`) and the list of every path in the dataset, in
   ``<root>/.eam_pending`` (made complete, then renamed into place);
2. the writer session;
3. the commit: the generation record (``meta/eam_generation.json``, replaced atomically) counts
   the episode; then the snapshot is dropped.

:func:`repair` runs on reopen: when the record does not count the episode the snapshot was taken
for, every path the session added is removed and the snapshot restored, so the dataset is
exactly the committed one. Nothing is copied per episode beyond those small metadata files.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import json
import os
import shutil
from collections.abc import Iterator
from pathlib import Path

PENDING_DIR = ".eam_pending"
_SNAPSHOT_FILES = ("meta/info.json", "meta/stats.json", "meta/tasks.parquet", "README.md")
_EPISODES_META = "meta/episodes"


class RootLockedError(RuntimeError):
    """Another process holds the lock of this dataset root."""


def lock_path(root: Path) -> Path:
    """The lock file of ``root``: ``.<name>.lock`` beside it (LeRobot's own convention for metadata locks)."""
    return root.parent / f".{root.name}.lock"


@contextlib.contextmanager
def root_lock(root: Path) -> Iterator[None]:
    """Hold an exclusive ``fcntl`` lock on ``root`` for the duration; fail at once if another process has it.

    The lock file is removed on release. A process that opened it just before is caught by the
    inode check below (it would otherwise hold a lock on a file no longer at that path).
    """
    path = lock_path(root)
    root.parent.mkdir(parents=True, exist_ok=True)
    while True:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as e:
            holder = os.pread(fd, 32, 0).decode(errors="replace").strip() or "unknown"
            os.close(fd)
            if e.errno in (errno.EAGAIN, errno.EACCES):
                raise RootLockedError(f"pid {holder}") from None
            raise
        try:
            same = os.fstat(fd).st_ino == os.stat(path).st_ino
        except FileNotFoundError:
            same = False
        if same:
            break
        os.close(fd)
    try:
        os.ftruncate(fd, 0)
        os.pwrite(fd, str(os.getpid()).encode(), 0)
        yield
    finally:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(path)
        os.close(fd)


def write_atomic(path: Path, text: str) -> None:
    """Replace ``path`` with ``text`` in one rename: a reader (or a kill) sees the old or the new file."""
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def _entries(root: Path) -> list[str]:
    return sorted(
        str(p.relative_to(root)) for p in root.rglob("*") if p.relative_to(root).parts[0] not in (PENDING_DIR, PENDING_DIR + ".tmp")
    )


def _snapshot_files(root: Path) -> list[str]:
    episodes = sorted(str(p.relative_to(root)) for p in (root / _EPISODES_META).glob("*/*.parquet"))
    return [rel for rel in _SNAPSHOT_FILES if (root / rel).exists()] + episodes


def compact_episode_metadata(root: Path) -> None:
    """Gather the rows of every ``meta/episodes`` file into ``chunk-000/file-000.parquet``.

    A resumed LeRobot writer starts a new episode-metadata file, so one session per episode
    would leave one file per episode, and opening the metadata (what every session does first)
    reads them all: O(episodes) per episode. The rows are small (indices and per-episode stats),
    so rewriting them into one file keeps every session's start-up constant. Only the
    ``meta/episodes/*`` location columns change; the data and video files are untouched.
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    files = sorted((root / _EPISODES_META).glob("*/*.parquet"))
    if len(files) < 2:
        return
    tables = [pq.read_table(f) for f in files]
    names = tables[0].column_names
    table = pa.concat_tables([t.select(names) for t in tables])
    for col in ("meta/episodes/chunk_index", "meta/episodes/file_index"):
        i = names.index(col)
        table = table.set_column(i, col, pa.array([0] * table.num_rows, type=table.schema.field(col).type))
    target = root / _EPISODES_META / "chunk-000" / "file-000.parquet"
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = target.with_name(".file-000.parquet.tmp")
    pq.write_table(table, tmp, compression="snappy")
    os.replace(tmp, target)
    for f in files:
        if f != target:
            f.unlink()


def begin_episode(root: Path, committed: int) -> None:
    """Snapshot ``root`` before a writer session that will add episode number ``committed``."""
    tmp = root / (PENDING_DIR + ".tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir()
    for rel in _snapshot_files(root):
        shutil.copy2(root / rel, tmp / rel.replace("/", "__"))
    (tmp / "state.json").write_text(json.dumps({"committed": committed, "entries": _entries(root)}))
    os.replace(tmp, root / PENDING_DIR)


def end_episode(root: Path) -> None:
    """Drop the snapshot once the record counts the episode (the commit has happened)."""
    shutil.rmtree(root / PENDING_DIR)


def repair(root: Path, committed: int) -> bool:
    """Undo a writer session the record does not count; returns True when something was rolled back.

    ``committed``: the episodes the generation record counts.
    """
    shutil.rmtree(root / (PENDING_DIR + ".tmp"), ignore_errors=True)
    pending = root / PENDING_DIR
    if not pending.exists():
        return False
    state = json.loads((pending / "state.json").read_text())
    if committed == state["committed"] + 1:  # killed after the commit, before the snapshot was dropped
        shutil.rmtree(pending)
        return False
    if committed != state["committed"]:
        raise RuntimeError(
            f"{root}: the generation record counts {committed} episodes but the interrupted write "
            f"started at {state['committed']}; the dataset was changed by something else"
        )
    keep = set(state["entries"])
    for path in sorted(root.rglob("*"), key=lambda p: len(p.parts), reverse=True):
        rel = path.relative_to(root)
        if rel.parts[0] == PENDING_DIR or str(rel) in keep:
            continue
        if path.is_dir() and not path.is_symlink():
            shutil.rmtree(path)
        else:
            path.unlink()
    for saved in pending.iterdir():
        if saved.name != "state.json":
            dst = root / saved.name.replace("__", "/")
            dst.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(saved, dst)
    shutil.rmtree(pending)
    return True


__all__ = [
    "PENDING_DIR",
    "RootLockedError",
    "begin_episode",
    "compact_episode_metadata",
    "end_episode",
    "lock_path",
    "repair",
    "root_lock",
    "write_atomic",
]
