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
A rollback removes only the files a writer session writes (:data:`WRITER_PATHS`: LeRobot's data,
episode-metadata and video files, its temporary frame images, the metadata files and this
package's temporary files): anything else that appeared in the root since, such as a user's notes
or plots, stays where it is.

The same transaction drops episodes (:mod:`datasets_gen.drop`): there the commit lowers the
record's count, and the files the drop replaced (``obsolete``) are removed once it has happened.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import json
import os
import shutil
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from fnmatch import fnmatchcase
from pathlib import Path, PurePosixPath

PENDING_DIR = ".eam_pending"
_SNAPSHOT_FILES = ("meta/info.json", "meta/stats.json", "meta/tasks.parquet", "README.md")
_EPISODES_META = "meta/episodes"
# What a writer session (LeRobot's writer and this package) may add to a root, as path patterns
# relative to it, matched component by component ("**" as the last one: anything below).
WRITER_PATHS = (
    "data", "data/chunk-*", "data/chunk-*/file-*.parquet",
    "meta", "meta/episodes", "meta/episodes/chunk-*", "meta/episodes/chunk-*/file-*.parquet",
    "meta/info.json", "meta/stats.json", "meta/tasks.parquet", "meta/eam_generation.json", "README.md",
    "videos", "videos/*", "videos/*/chunk-*", "videos/*/chunk-*/file-*.mp4",
    "images", "images/**",
    ".*.tmp", "meta/.*.tmp", "meta/episodes/chunk-*/.*.tmp",
)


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


def written_by_writer(rel: str) -> bool:
    """Whether ``rel`` (a path relative to a root) is one a writer session may have written."""
    parts = PurePosixPath(rel).parts
    for pattern in WRITER_PATHS:
        pat = PurePosixPath(pattern).parts
        if pat[-1] == "**":
            if len(parts) > len(pat) - 1 and all(fnmatchcase(p, q) for p, q in zip(parts, pat[:-1], strict=False)):
                return True
        elif len(parts) == len(pat) and all(fnmatchcase(p, q) for p, q in zip(parts, pat, strict=True)):
            return True
    return False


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


def begin(root: Path, committed: int, commits_at: int, obsolete: Iterable[str] = ()) -> None:
    """Snapshot ``root`` before a write that the record commits by going from ``committed`` to ``commits_at`` episodes.

    ``obsolete``: files (relative to the root) the write replaces, removed once it has committed.
    """
    tmp = root / (PENDING_DIR + ".tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir()
    for rel in _snapshot_files(root):
        shutil.copy2(root / rel, tmp / rel.replace("/", "__"))
    state = {"committed": committed, "commits_at": commits_at, "entries": _entries(root), "obsolete": sorted(obsolete)}
    (tmp / "state.json").write_text(json.dumps(state))
    os.replace(tmp, root / PENDING_DIR)


def begin_episode(root: Path, committed: int) -> None:
    """Snapshot ``root`` before a writer session that will add episode number ``committed``."""
    begin(root, committed, committed + 1)


def end_episode(root: Path) -> None:
    """Drop the snapshot once the record counts the episode (the commit has happened)."""
    finish(root)


def finish(root: Path) -> list[str]:
    """Complete a committed write: remove its obsolete files (and the folders they leave empty), drop the snapshot.

    Returns the removed files, relative to the root.
    """
    pending = root / PENDING_DIR
    state = json.loads((pending / "state.json").read_text())
    removed = []
    for rel in state.get("obsolete", []):
        path = root / rel
        if path.is_file() or path.is_symlink():
            path.unlink()
            removed.append(rel)
            _remove_empty_parents(root, path.parent)
    shutil.rmtree(pending)
    return removed


def _remove_empty_parents(root: Path, folder: Path) -> None:
    while folder != root and written_by_writer(str(folder.relative_to(root))) and not any(folder.iterdir()):
        folder.rmdir()
        folder = folder.parent


@dataclass
class Rollback:
    """What :func:`repair` undid: the paths the interrupted write had added (``removed``), the
    snapshot files it put back (``restored``), and the paths added since the snapshot that no
    writer writes, left in place (``kept``); all relative to the root."""

    removed: list[str] = field(default_factory=list)
    restored: list[str] = field(default_factory=list)
    kept: list[str] = field(default_factory=list)


def repair(root: Path, committed: int) -> Rollback | None:
    """Undo a write the record does not count (or complete one it counts); returns what was rolled back, or None.

    ``committed``: the episodes the generation record counts.
    """
    shutil.rmtree(root / (PENDING_DIR + ".tmp"), ignore_errors=True)
    pending = root / PENDING_DIR
    if not pending.exists():
        return None
    state = json.loads((pending / "state.json").read_text())
    commits_at = state.get("commits_at", state["committed"] + 1)
    if committed == commits_at:  # killed after the commit, before the snapshot was dropped
        finish(root)
        return None
    if committed != state["committed"]:
        raise RuntimeError(
            f"{root}: the generation record counts {committed} episodes but the interrupted write "
            f"started at {state['committed']}; the dataset was changed by something else"
        )
    keep = set(state["entries"])
    undone = Rollback()
    for path in sorted(root.rglob("*"), key=lambda p: len(p.parts), reverse=True):
        rel = str(path.relative_to(root))
        if path.relative_to(root).parts[0] == PENDING_DIR or rel in keep:
            continue
        if not written_by_writer(rel):
            undone.kept.append(rel)
        elif path.is_dir() and not path.is_symlink():
            if not any(path.iterdir()):  # a writer's folder holding something of the user's stays
                path.rmdir()
        else:
            path.unlink()
            undone.removed.append(rel)
    for saved in sorted(pending.iterdir()):
        if saved.name != "state.json":
            rel = saved.name.replace("__", "/")
            dst = root / rel
            dst.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(saved, dst)
            undone.restored.append(rel)
    shutil.rmtree(pending)
    undone.removed.sort()
    kept = set(undone.kept)
    undone.kept = sorted(k for k in kept if str(PurePosixPath(k).parent) not in kept)  # a folder, not its files
    return undone


__all__ = [
    "PENDING_DIR",
    "WRITER_PATHS",
    "Rollback",
    "RootLockedError",
    "begin",
    "begin_episode",
    "compact_episode_metadata",
    "end_episode",
    "finish",
    "lock_path",
    "repair",
    "root_lock",
    "write_atomic",
    "written_by_writer",
]
