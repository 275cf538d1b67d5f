"""Published run records: committed copies of an experiment's run JSONs, so a fresh clone resumes it.

``results/`` (datasets, checkpoints, evaluations, run records) is not committed and does not
survive a new machine. ``publish`` therefore also copies every run record, the invocation
manifest and the timing analysis to ``docs/results/<name>/records/``, and ``run``, ``report`` and
``publish`` first restore from there what ``results/<name>/`` lacks. A restored record counts as
finished only while its ``unit_key`` matches the current plan (same data, model, tests and
metrics), so a changed config still re-runs its cells; the report of a fresh clone covers every
published run. Restored records point at cache entries that no longer exist: every figure the
tables and plots show is held by the record itself (rates, median errors, per-episode yaw and
height errors, wall times).

Example: ``run rotation_grasp --replicates 2`` on one machine, ``publish rotation_grasp``, commit;
on a fresh clone ``run rotation_grasp`` skips those replicates and runs the other two.
"""

from __future__ import annotations

import logging
import shutil
from pathlib import Path

from lerobot_eam.experiments.config import ExperimentConfig
from lerobot_eam.experiments.store import merge_invocations, read_json, write_json
from lerobot_eam.lerobot_cli import REPO_ROOT

logger = logging.getLogger(__name__)

DOCS_RESULTS = REPO_ROOT / "docs" / "results"
RECORDS = "records"
MANIFEST = "manifest.json"
ANALYSES = ("timing.json",)  # analysis/*.json whose figures the report reads (map grids are images, published apart)


def records_dir(cfg: ExperimentConfig, docs_root: str | Path = DOCS_RESULTS) -> Path:
    """``docs/results/<name>/records``: where ``publish`` keeps ``cfg``'s run records."""
    return Path(docs_root) / cfg.name / RECORDS


def _merge_manifest(src: Path, dst: Path, name: str) -> None:
    """Union of both manifests' invocations, one entry per invocation (:func:`.store.merge_invocations`)."""
    theirs, mine = read_json(src), read_json(dst)
    if theirs is None:
        return
    mine = mine or {"experiment": name, "invocations": []}
    merged = merge_invocations(mine["invocations"], theirs.get("invocations", []))
    if merged != mine["invocations"]:
        mine["invocations"] = merged
        write_json(dst, mine)


def restore_records(cfg: ExperimentConfig, exp_dir: str | Path, docs_root: str | Path = DOCS_RESULTS) -> int:
    """Copy the published run records ``exp_dir/runs`` lacks into it; returns how many.

    Records already there are kept (a local re-run is newer than the published one). Quick
    (smoke) runs are never published, so nothing is restored for them.
    """
    src = records_dir(cfg, docs_root)
    if cfg.quick_mode or not src.is_dir():
        return 0
    exp_dir, restored = Path(exp_dir), 0
    for record in sorted((src / "runs").glob("*.json")):
        dst = exp_dir / "runs" / record.name
        if not dst.exists():
            dst.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(record, dst)
            restored += 1
    _merge_manifest(src / MANIFEST, exp_dir / MANIFEST, cfg.name)
    for name in ANALYSES:
        dst = exp_dir / "analysis" / name
        if (src / name).exists() and not dst.exists():
            dst.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src / name, dst)
    if restored:
        logger.info("%s: restored %d published run record(s) from %s", cfg.name, restored, src)
    return restored


def _portable(text: str, exp_dir: Path) -> str:
    """``text`` with the machine's cache paths made relative to the results root (``results/...``).

    A results root whose cache folder is a symlink (a cache shared between results roots) also has
    records holding the link's resolved target; those become ``results/<link name>/...`` as well.
    """
    out = exp_dir.resolve().parent
    for link in sorted(p for p in out.iterdir() if p.is_symlink()):
        text = text.replace(str(link.resolve()), f"results/{link.name}")
    return text.replace(str(out), "results")


def archive_records(cfg: ExperimentConfig, exp_dir: str | Path, docs_root: str | Path = DOCS_RESULTS) -> Path:
    """Replace ``docs/results/<name>/records`` with ``exp_dir``'s run records, manifest and timing analysis."""
    exp_dir, dst = Path(exp_dir), records_dir(cfg, docs_root)
    if dst.exists():
        shutil.rmtree(dst)
    (dst / "runs").mkdir(parents=True)
    for record in sorted((exp_dir / "runs").glob("*.json")):
        (dst / "runs" / record.name).write_text(_portable(record.read_text(), exp_dir))
    if (exp_dir / MANIFEST).exists():
        (dst / MANIFEST).write_text(_portable((exp_dir / MANIFEST).read_text(), exp_dir))
    for name in ANALYSES:
        if (exp_dir / "analysis" / name).exists():
            shutil.copy2(exp_dir / "analysis" / name, dst / name)
    return dst


__all__ = ["DOCS_RESULTS", "archive_records", "records_dir", "restore_records"]
