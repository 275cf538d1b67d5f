"""Drop episodes from a generated dataset (``python -m datasets_gen repair --drop-unreadable``).

LeRobot numbers episodes and frames contiguously and reads every parquet file under ``data/`` in
path order, so dropping an episode renumbers the ones after it: every data file that holds an
episode from the first dropped one on is rewritten, with the kept rows only and their new
``episode_index`` and ``index``, into new files after the last existing one (path order stays
frame order). The episode index, ``info.json``, ``stats.json`` (aggregated again from the kept
episodes' own stats) and the generation record follow. Video files are never re-encoded: a kept
episode keeps its segment, and a file left with no kept episode goes.

The write is one :mod:`datasets_gen.store` transaction: the record's lower count commits it, and
only then are the replaced files removed; a kill before that is rolled back on the next open.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

from datasets_gen import store
from datasets_gen.config import GenerationError
from datasets_gen.record import config_from_record, write_card, write_record
from datasets_gen.verify import load_index

# Stats that move with a constant shift of the values (std and count do not).
_SHIFTED_STATS = ("min", "max", "mean", "q01", "q10", "q50", "q90", "q99")


def _data_path(info: dict, row: dict) -> str:
    return info["data_path"].format(chunk_index=row["data/chunk_index"], file_index=row["data/file_index"])


def _next_file(root: Path, info: dict) -> tuple[int, int]:
    """The (chunk, file) index after the last data file of ``root``."""
    from lerobot.datasets.utils import update_chunk_file_indices

    last = (0, -1)
    for p in (root / "data").glob("chunk-*/file-*.parquet"):
        last = max(last, (int(p.parent.name.split("-")[1]), int(p.stem.split("-")[1])))
    if last[1] < 0:
        return 0, 0
    return update_chunk_file_indices(last[0], last[1], info["chunks_size"])


def _episode_stats(row: dict) -> dict:
    """The per-episode stats of an episode-index row as LeRobot's ``aggregate_stats`` takes them."""
    import numpy as np

    stats: dict[str, dict] = {}
    for key, value in row.items():
        if key.startswith("stats/"):
            feature, stat = key[len("stats/"):].rsplit("/", 1)
            stats.setdefault(feature, {})[stat] = np.asarray(value, dtype=np.int64 if stat == "count" else np.float64)
    return stats


def _video_path(info: dict, key: str, row: dict) -> str:
    return info["video_path"].format(
        video_key=key, chunk_index=row[f"videos/{key}/chunk_index"], file_index=row[f"videos/{key}/file_index"]
    )


def _shift_stats(row: dict, feature: str, offset: int) -> None:
    for stat in _SHIFTED_STATS:
        key = f"stats/{feature}/{stat}"
        if key in row:
            row[key] = [v + offset for v in row[key]]


def drop_episodes(root: Path, record: dict, drop: list[int]) -> list[dict]:
    """Remove dataset episodes ``drop`` from ``root`` (its lock held, nothing pending); returns their record entries."""
    import pyarrow as pa
    import pyarrow.compute as pc
    import pyarrow.parquet as pq
    from lerobot.datasets.compute_stats import aggregate_stats
    from lerobot.datasets.io_utils import write_stats, write_table_one_row_group_per_episode
    from lerobot.datasets.utils import update_chunk_file_indices

    info, _ = load_index(root)
    meta_files = sorted((root / "meta/episodes").glob("*/*.parquet"))
    table = pa.concat_tables([pq.read_table(f) for f in meta_files])
    rows = sorted(table.to_pylist(), key=lambda r: r["episode_index"])
    gone = set(drop)
    keep = [r for r in rows if r["episode_index"] not in gone]
    if not keep:
        raise GenerationError(
            f"every committed episode of --root {root} is in a file that cannot be read, so none would be left: "
            "regenerate the dataset into another --root"
        )
    first = min(gone)

    # Frames and files of the kept episodes after the first dropped one move; record where to.
    new_index = {r["episode_index"]: i for i, r in enumerate(keep)}
    old_from = {r["episode_index"]: r["dataset_from_index"] for r in keep}
    new_from, pos = {}, 0
    for r in keep:
        new_from[r["episode_index"]], pos = pos, pos + r["length"]
    rewritten = sorted({_data_path(info, r) for r in rows if r["episode_index"] >= first})
    video_keys = [k for k, ft in info["features"].items() if ft.get("dtype") == "video"]
    kept_videos = {_video_path(info, k, r) for k in video_keys for r in keep}
    dropped_videos = {_video_path(info, k, r) for k in video_keys for r in rows if r["episode_index"] in gone}
    obsolete = [*rewritten, *sorted(dropped_videos - kept_videos)]

    committed, episodes = len(record["episodes"]), list(record["episodes"])
    store.begin(root, committed, committed - len(gone), obsolete)
    try:
        chunk, file = _next_file(root, info)
        moved = {}  # old episode -> its new (chunk, file)
        for rel in rewritten:
            eps = {r["episode_index"] for r in keep if _data_path(info, r) == rel}
            if not eps:
                continue  # only dropped episodes: possibly unreadable, never read
            data = pq.read_table(root / rel)
            data = data.filter(pc.is_in(data.column("episode_index"), pa.array(sorted(eps), pa.int64())))
            old_ep = data.column("episode_index").to_pylist()
            idx = [i - old_from[e] + new_from[e] for i, e in zip(data.column("index").to_pylist(), old_ep, strict=True)]
            data = data.set_column(data.schema.get_field_index("index"), "index", pa.array(idx, pa.int64()))
            data = data.set_column(data.schema.get_field_index("episode_index"), "episode_index",
                                   pa.array([new_index[e] for e in old_ep], pa.int64()))
            target = root / info["data_path"].format(chunk_index=chunk, file_index=file)
            target.parent.mkdir(parents=True, exist_ok=True)
            write_table_one_row_group_per_episode(data, target)
            moved.update(dict.fromkeys(eps, (chunk, file)))
            chunk, file = update_chunk_file_indices(chunk, file, info["chunks_size"])

        for r in keep:
            old = r["episode_index"]
            _shift_stats(r, "episode_index", new_index[old] - old)
            _shift_stats(r, "index", new_from[old] - r["dataset_from_index"])
            r["episode_index"], r["dataset_from_index"] = new_index[old], new_from[old]
            r["dataset_to_index"] = new_from[old] + r["length"]
            if old in moved:
                r["data/chunk_index"], r["data/file_index"] = moved[old]
            r["meta/episodes/chunk_index"], r["meta/episodes/file_index"] = 0, 0
        target = root / "meta/episodes/chunk-000/file-000.parquet"
        tmp = target.with_name(".file-000.parquet.tmp")
        pq.write_table(pa.Table.from_pylist(keep, schema=table.schema), tmp, compression="snappy")
        os.replace(tmp, target)
        for f in meta_files:
            if f != target:
                f.unlink()

        stats = aggregate_stats([_episode_stats(r) for r in keep])
        write_stats({k: v for k, v in stats.items() if k in info["features"]}, root)
        info.update(total_episodes=len(keep), total_frames=pos, splits={"train": f"0:{len(keep)}"})
        store.write_atomic(root / "meta/info.json", json.dumps(info, indent=4, ensure_ascii=False))

        dropped = [e for i, e in enumerate(record["episodes"]) if i in gone]
        record["episodes"] = [e for i, e in enumerate(record["episodes"]) if i not in gone]
        write_card(root, config_from_record(record, root), record)
        write_record(root, record)  # the commit
    except BaseException:
        record["episodes"] = episodes
        store.repair(root, committed)
        raise
    store.finish(root)
    return dropped


__all__ = ["drop_episodes"]
