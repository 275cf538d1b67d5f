"""Storage helpers of the experiment runner: cache-key digests, atomic JSON, locks, machine info."""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import json
import os
import platform
from pathlib import Path


def digest(obj) -> str:
    """A short stable hash of a JSON-able object (cache keys)."""
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()[:10]


def write_json(path: Path, obj) -> None:
    """Write atomically: a reader (or a killed writer) never sees half a file."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(obj, indent=1, default=str))
    os.replace(tmp, path)


def read_json(path: Path) -> dict | None:
    """The JSON object in ``path``, or None when it is missing or unreadable."""
    try:
        return json.loads(Path(path).read_text())
    except (FileNotFoundError, json.JSONDecodeError):
        return None


def emit_record(record: dict, jsonl_path: str | Path | None = None) -> None:
    """Print ``record`` as one JSON line and, with ``jsonl_path``, append the same line there (a benchmark's records)."""
    line = json.dumps(record)
    print(line, flush=True)
    if jsonl_path:
        with open(jsonl_path, "a") as f:
            f.write(line + "\n")


@contextlib.contextmanager
def locked(lock_dir: Path, name: str):
    """An exclusive inter-process lock on a cache entry (released when the process dies)."""
    lock_dir.mkdir(parents=True, exist_ok=True)
    with open(lock_dir / f"{name}.lock", "w") as f:
        fcntl.flock(f, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


def cpu_model() -> str:
    """The CPU's model name (``/proc/cpuinfo``), else the architecture: a machine named by its kind."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def machine_kind(machine: dict) -> str:
    """``machine_info()`` as a phrase: cores, CPU (records from before the CPU was kept: architecture)."""
    return f"{machine.get('cores', '?')}-core {machine.get('cpu') or machine.get('machine', 'CPU')}"


def machine_info() -> dict:
    """Where a measurement was taken, by kind: CPU model, architecture, cores, Python, platform."""
    return {
        "cpu": cpu_model(),
        "machine": platform.machine(),
        "cores": os.cpu_count(),
        "python": platform.python_version(),
        "platform": platform.platform(),
    }


def threads_per_job(jobs: int) -> int:
    """Cores / jobs torch threads per process, capped by an ``OMP_NUM_THREADS`` the caller set."""
    threads = max(1, (os.cpu_count() or 1) // max(1, jobs))
    user = os.environ.get("OMP_NUM_THREADS")
    if user and user.isdigit() and 0 < int(user) < threads:
        threads = int(user)
    return threads


def invocation_key(inv: dict) -> tuple:
    """Which invocation of the runner a manifest entry describes: its start time, machine and jobs.

    Not the command, whose ``--out`` a published copy names relatively, nor the wall time, which a
    running invocation updates after every run (each update is the same invocation, later).
    """
    return inv.get("started_at"), machine_kind(inv.get("machine") or {}), inv.get("jobs")


def merge_invocations(*lists: list[dict]) -> list[dict]:
    """One entry per :func:`invocation_key`, the latest state of each (the longest wall time), oldest first."""
    latest: dict[tuple, dict] = {}
    for inv in (i for entries in lists for i in entries):
        key = invocation_key(inv)
        if key not in latest or float(inv.get("wall_s") or 0.0) >= float(latest[key].get("wall_s") or 0.0):
            latest[key] = inv
    return sorted(latest.values(), key=lambda i: i.get("started_at") or "")


__all__ = ["digest", "emit_record", "invocation_key", "locked", "machine_info", "merge_invocations", "read_json", "threads_per_job",
           "write_json"]


def link_dataset(link: Path, root: str | Path) -> None:
    """Point ``link`` at the dataset ``root`` (relative symlink); a real directory there is kept."""
    if link.is_symlink() or not link.exists():  # a directory there is an older main job's dataset
        link.parent.mkdir(parents=True, exist_ok=True)
        link.unlink(missing_ok=True)
        link.symlink_to(os.path.relpath(root, link.parent))
