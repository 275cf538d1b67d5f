"""Does a committed dataset load? Every episode's data and video files read, episode for episode.

A file can be cut short or emptied after its commit (a full disk, an interrupted copy, a bad
sync): LeRobot then fails deep inside ``datasets`` with a traceback that names neither the file
nor the episode, and a resumed writer happily appends to such a dataset. :func:`broken_files`
reads every file the episode index (``meta/episodes``) points at, all of it (each parquet row
group, each video packet), and names those that do not load with the episodes they hold;
:func:`require_loadable` turns them into one error with the fix.
"""

from __future__ import annotations

import json
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

from datasets_gen.config import GenerationError

_INFO = "meta/info.json"
_STATS = "meta/stats.json"
_TASKS = "meta/tasks.parquet"
_EPISODES_DIR = "meta/episodes"
# Frames a video may be short of its index's last timestamp (the end time is exclusive).
_VIDEO_FRAME_SLACK = 1


@dataclass(frozen=True)
class BrokenFile:
    """A committed file that does not load: ``path`` relative to the root, why, and the episodes it holds."""

    path: str
    reason: str
    episodes: tuple[int, ...]

    def describe(self) -> str:
        eps = ", ".join(str(e) for e in self.episodes)
        return f"{self.path} (episode{'s' if len(self.episodes) > 1 else ''} {eps}: {self.reason})"


def _short(e: BaseException) -> str:
    text = str(e).strip().splitlines()
    return (text[0] if text else type(e).__name__)[:160]


def load_index(root: Path) -> tuple[dict, list[dict]]:
    """``meta/info.json`` and the episode index's rows (no stats), in episode order; GenerationError when
    they, or the other metadata LeRobot reads (stats, tasks), do not load."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    try:
        info = json.loads((root / _INFO).read_text())
        if (root / _STATS).exists():
            json.loads((root / _STATS).read_text())
        if (root / _TASKS).exists():
            pq.read_table(root / _TASKS)
        files = sorted((root / _EPISODES_DIR).glob("*/*.parquet"))
        tables = [pq.read_table(f) for f in files]
        names = [c for c in tables[0].column_names if not c.startswith("stats/")] if tables else []
        rows = pa.concat_tables([t.select(names) for t in tables]).to_pylist() if tables else []
    except (OSError, ValueError, KeyError, pa.ArrowException) as e:
        raise GenerationError(
            f"--root {root}: its LeRobot metadata does not load ({_short(e)}), so no episode can be located: "
            "regenerate the dataset into another --root"
        ) from None
    return info, sorted(rows, key=lambda r: r["episode_index"])


def _check_parquet(path: Path, episodes: dict[int, int]) -> str | None:
    """Why the data file at ``path`` does not hold ``episodes`` (episode -> frames), or None."""
    import pyarrow.parquet as pq

    if not path.is_file():
        return "missing"
    if path.stat().st_size == 0:
        return "empty file (0 bytes)"
    try:
        pf = pq.ParquetFile(path)
        counts: dict[int, int] = defaultdict(int)
        for i in range(pf.num_row_groups):
            group = pf.read_row_group(i)  # every column, decompressed: a damaged page fails here
            for e in group.column("episode_index").to_pylist():
                counts[e] += 1
    except Exception as e:  # noqa: BLE001  (pyarrow raises several types for a damaged file)
        return _short(e)
    if dict(counts) != episodes:
        return f"holds frames {dict(sorted(counts.items()))} per episode, the episode index expects {episodes}"
    return None


def _check_video(path: Path, frames: int) -> str | None:
    """Why the video at ``path`` does not hold ``frames`` frames, or None (packets are read, not decoded)."""
    import av

    if not path.is_file():
        return "missing"
    if path.stat().st_size == 0:
        return "empty file (0 bytes)"
    try:
        with av.open(str(path)) as container:
            stream = container.streams.video[0]
            packets = sum(1 for p in container.demux(stream) if p.size)
    except Exception as e:  # noqa: BLE001  (PyAV raises one type per FFmpeg error)
        return _short(e)
    if packets + _VIDEO_FRAME_SLACK < frames:
        return f"holds {packets} frames, the episode index expects {frames}"
    return None


def broken_files(root: Path) -> list[BrokenFile]:
    """Every data and video file of ``root``'s committed episodes that does not load, in path order."""
    info, rows = load_index(root)
    data: dict[str, dict[int, int]] = defaultdict(dict)
    for r in rows:
        rel = info["data_path"].format(chunk_index=r["data/chunk_index"], file_index=r["data/file_index"])
        data[rel][r["episode_index"]] = r["length"]
    found = [
        BrokenFile(rel, why, tuple(sorted(eps))) for rel, eps in data.items() if (why := _check_parquet(root / rel, eps))
    ]
    video_keys = [k for k, ft in info["features"].items() if ft.get("dtype") == "video"]
    for key in video_keys:
        videos: dict[str, list[dict]] = defaultdict(list)
        for r in rows:
            rel = info["video_path"].format(
                video_key=key, chunk_index=r[f"videos/{key}/chunk_index"], file_index=r[f"videos/{key}/file_index"]
            )
            videos[rel].append(r)
        for rel, eps in videos.items():
            frames = round(max(r[f"videos/{key}/to_timestamp"] for r in eps) * info["fps"])
            if why := _check_video(root / rel, frames):
                found.append(BrokenFile(rel, why, tuple(sorted(r["episode_index"] for r in eps))))
    return sorted(found, key=lambda b: b.path)


def unreadable_episodes(broken: list[BrokenFile]) -> list[int]:
    """The episodes the broken files hold, sorted."""
    return sorted({e for b in broken for e in b.episodes})


def describe(broken: list[BrokenFile], limit: int = 8) -> str:
    """The broken files as one line: the first ``limit``, then how many more."""
    shown = "; ".join(b.describe() for b in broken[:limit])
    return shown + (f"; and {len(broken) - limit} more files" if len(broken) > limit else "")


def require_loadable(root: Path) -> None:
    """Raise a GenerationError naming every broken file, and the command that drops their episodes."""
    broken = broken_files(root)
    if broken:
        raise GenerationError(
            f"--root {root} does not load: {len(unreadable_episodes(broken))} committed episode(s) are in files that "
            f"cannot be read: {describe(broken)}. Run `python -m datasets_gen repair --root {root} --drop-unreadable` "
            "to drop them (a --resume with the same flags then regenerates them)"
        )


__all__ = ["BrokenFile", "broken_files", "describe", "load_index", "require_loadable", "unreadable_episodes"]
