"""Opening a dataset root: its lock, the rollback of an interrupted write, the checks before a write.

Every error names the flag that fixes it (``--root``, ``--resume``, ``--object`` ...): the
paths inside a root, or beside it, mean little to the user.
"""

from __future__ import annotations

import json
import logging
import os
import shutil
from pathlib import Path

from datasets_gen import store
from datasets_gen.config import GenerationConfig, GenerationError
from datasets_gen.options import flag_name
from datasets_gen.record import first_episode, read_generation_record, recorded_expert
from lerobot_eam.envs.configuration import GENERATION_FILE, PandaGraspConfig

logger = logging.getLogger(__name__)


def swap_paths(root: Path) -> tuple[Path, Path, Path]:
    """Siblings of ``root``: a dataset being created, a merge being built, the dataset a merge replaces."""
    return (root.parent / f".{root.name}.new", root.parent / f".{root.name}.merging", root.parent / f".{root.name}.old")


def describe_rollback(undone: store.Rollback) -> str:
    what = f"removed {', '.join(undone.removed) or 'nothing'}; restored {', '.join(undone.restored) or 'nothing'}"
    kept = f"; left {', '.join(undone.kept)} in place (not written by the generator)" if undone.kept else ""
    return f"rolled back the write the last run did not finish: {what}{kept}"


def repair_root(root: Path, report: list[str] | None = None) -> dict | None:
    """Bring ``root`` back to its last committed state after a kill; returns its record (None if absent).

    Call with the root's lock held. What a rollback removed and restored is appended to
    ``report`` when one is given, else logged as a warning.
    """
    new, merging, old = swap_paths(root)
    if not root.exists() and old.exists():  # a merge was killed between its two renames
        os.replace(merging if (merging / GENERATION_FILE).exists() else old, root)
    for stale in (new, merging, old):
        shutil.rmtree(stale, ignore_errors=True)
    record = read_generation_record(root) if root.exists() else None
    if record is not None and (undone := store.repair(root, len(record["episodes"]))) is not None:
        line = f"{root}: {describe_rollback(undone)}"
        if report is None:
            logger.warning(line)
        else:
            report.append(line)
    return record


class LockedRoot:
    """``with LockedRoot(root):`` holds the root's lock.

    A busy root, and any filesystem error inside the block, become a :class:`GenerationError`
    naming ``--root`` (the paths inside it, or beside it, mean little to the user).
    """

    def __init__(self, root: Path, name_errors: bool = True) -> None:
        self.root = root
        self._name_errors = name_errors
        self._lock = store.root_lock(root)

    def __enter__(self) -> Path:
        try:
            self._lock.__enter__()
        except store.RootLockedError as e:
            raise GenerationError(
                f"another generator is writing --root {self.root} ({e}, lock {store.lock_path(self.root)}); "
                "wait for it to finish or choose another --root"
            ) from None
        except OSError as e:
            raise GenerationError(f"cannot write --root {self.root}: {e}") from e
        return self.root

    def __exit__(self, exc_type, exc, tb) -> None:
        self._lock.__exit__(exc_type, exc, tb)
        if self._name_errors and isinstance(exc, OSError):
            raise GenerationError(f"cannot write --root {self.root}: {exc}") from exc


def is_empty_dir(root: Path) -> bool:
    return root.is_dir() and not any(root.iterdir())


def _flag_value(name: str, value) -> str:
    """``--object cube``, ``--video`` / ``--no-video``: the flag that sets ``name`` to ``value``."""
    flag = flag_name(name)
    if isinstance(value, bool):
        return flag if value else "--no-" + flag[2:]
    return f"{flag} {value}"


def parameter_differences(recorded: dict, requested: dict) -> list[tuple[str, object, object]]:
    """(name, recorded, requested) of every generation parameter two identities disagree on.

    Env fields an identity leaves out hold their defaults (:meth:`PandaGraspConfig.identity_dict`).
    """
    default_env = PandaGraspConfig()
    diffs = []
    for key in sorted(set(recorded) | set(requested)):
        if key == "env":
            a, b = recorded.get("env", {}), requested.get("env", {})
            for name in sorted(set(a) | set(b)):
                va, vb = a.get(name, getattr(default_env, name, None)), b.get(name, getattr(default_env, name, None))
                if va != vb:
                    diffs.append((name, va, vb))
        elif recorded.get(key) != requested.get(key):
            diffs.append((key, recorded.get(key), requested.get(key)))
    return diffs


def check_record(root: Path, record: dict | None, cfg: GenerationConfig, start: int, stop: int, resume: bool) -> None:
    """Refuse a write into ``root`` that would not extend its dataset with ``cfg``'s episodes ``start:stop``.

    An absent root or an empty directory is a new dataset, with or without ``resume``.
    """
    if root.exists() and not root.is_dir():
        raise GenerationError(f"--root {root} is a file: choose a directory (absent or empty) as --root")
    if record is None:
        if root.exists() and not is_empty_dir(root):
            held = sorted(p.name for p in root.iterdir())
            shown = ", ".join(held[:5]) + (f" and {len(held) - 5} more" if len(held) > 5 else "")
            what = "a LeRobot dataset" if (root / "meta" / "info.json").exists() else "files"
            raise GenerationError(
                f"--root {root} holds {what} not written by datasets_gen ({shown}; no {GENERATION_FILE}), and the "
                "generator never writes among them: choose another --root (an absent or empty directory)"
            )
        return
    if not resume:
        raise GenerationError(f"{root} already exists: pass --resume to complete it, or choose another --root/--repo-id")
    if recorded_expert(record) != cfg.expert:
        raise GenerationError(
            f"--root {root} holds --expert {recorded_expert(record)} demonstrations and --resume asks for --expert "
            f"{cfg.expert}: one dataset never mixes experts; pass --expert {recorded_expert(record)} or choose another --root"
        )
    diffs = parameter_differences(record["identity"], json.loads(json.dumps(cfg.identity())))
    if diffs:
        said = "; ".join(f"{flag_name(n)}: {a} != {b}" for n, a, b in diffs)
        fix = " ".join(_flag_value(n, a) for n, a, _ in diffs)
        raise GenerationError(
            f"--resume with different parameters than --root {root} was generated with (recorded != requested): "
            f"{said}; pass {fix} to complete it, or choose another --root"
        )
    if first_episode(record) != start:
        held = f"shard {record['shard']}" if "shard" in record else "a whole dataset"
        raise GenerationError(
            f"--root {root} holds {held} starting at episode {first_episode(record)}, but this run would start "
            f"at episode {start}: resume it with the --shard and --num-locations it was generated with"
        )
    per = cfg.grasps_per_location
    have = len(record["episodes"])
    extent = max((e["location"] * per + e["grasp"] + 1 - start for e in record["episodes"]), default=0)
    if max(have, extent) > stop - start:
        need = -(-(start + max(have, extent)) // per)
        raise GenerationError(
            f"--resume asks for {stop - start} episodes ({cfg.num_locations} locations x {per}) but {root} already "
            f"holds {have} (up to location {need - 1}): pass --num-locations {need} or more to extend "
            "it, or choose another --root for a smaller dataset"
        )


def check_committed(root: Path, record: dict) -> None:
    """Refuse a dataset that does not load: an unreadable file, or an episode index the record disagrees with."""
    from datasets_gen.verify import load_index, require_loadable

    info, rows = load_index(root)
    if not len(rows) == info.get("total_episodes") == len(record["episodes"]):
        raise GenerationError(
            f"--root {root}: the generation record lists {len(record['episodes'])} episodes but LeRobot's metadata "
            f"{len(rows)} (info.json: {info.get('total_episodes')}); it was edited by another tool: regenerate it "
            "into another --root"
        )
    require_loadable(root)


def open_dataset(root: str | Path):
    """The dataset at ``root`` as a ``LeRobotDataset``, after rolling back an episode a kill left half-written.

    Raises :class:`GenerationError` naming the files when a committed episode does not load.
    """
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root = Path(root)
    with LockedRoot(root):
        record = repair_root(root)
        if record is None:
            raise GenerationError(f"{root} holds no dataset written by datasets_gen ({GENERATION_FILE} missing)")
        check_committed(root, record)
    return LeRobotDataset(record["identity"]["repo_id"], root=root)


def repair(root: str | Path, drop_unreadable: bool = False) -> tuple[dict, list[str]]:
    """``python -m datasets_gen repair``: roll back an interrupted write, then verify every committed episode file.

    With ``drop_unreadable`` the episodes in files that do not load are dropped (a ``--resume``
    regenerates them); without it they are named in a :class:`GenerationError`. Returns the
    record and the lines telling what was done.
    """
    from datasets_gen.drop import drop_episodes
    from datasets_gen.verify import broken_files, describe, unreadable_episodes

    root = Path(root)
    report: list[str] = []
    with LockedRoot(root):
        record = repair_root(root, report)
        if record is None:
            raise GenerationError(f"--root {root} holds no dataset written by datasets_gen ({GENERATION_FILE} missing)")
        broken = broken_files(root)
        if broken and not drop_unreadable:
            raise GenerationError(
                f"--root {root}: {len(unreadable_episodes(broken))} committed episode(s) are in files that cannot be "
                f"read: {describe(broken)}. Pass --drop-unreadable to drop those episodes (a --resume with the same "
                "flags then regenerates them)"
            )
        if broken:
            dropped = drop_episodes(root, record, unreadable_episodes(broken))
            report.append(f"dropped {len(dropped)} unreadable episode(s) from {root}: {describe(broken)}")
            report.append("their (location, grasp): " + ", ".join(f"({e['location']}, {e['grasp']})" for e in dropped)
                          + "; a --resume with the generation flags regenerates them")
        check_committed(root, record)
    if not report:
        report.append(f"{root}: nothing to roll back, every committed episode file loads")
    return record, report


__all__ = [
    "LockedRoot",
    "check_committed",
    "check_record",
    "describe_rollback",
    "is_empty_dir",
    "open_dataset",
    "parameter_differences",
    "repair",
    "repair_root",
    "swap_paths",
]
