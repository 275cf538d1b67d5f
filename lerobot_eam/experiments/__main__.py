"""CLI: ``python -m lerobot_eam.experiments {run,report,list}``.

    python -m lerobot_eam.experiments list
    python -m lerobot_eam.experiments run configs/experiments/sample_sizes.json [--quick] [--jobs 2] [--out results]
    python -m lerobot_eam.experiments run sample_sizes --quick          # a bare name means configs/experiments/<name>.json
    python -m lerobot_eam.experiments report sample_sizes [--quick]      # re-aggregate run JSONs, run nothing
    python -m lerobot_eam.experiments publish sample_sizes               # its section (and plots) into RESULTS.md

``publish`` also copies the run records (to be committed) to ``docs/results/<name>/records/``;
``run`` / ``report`` / ``publish`` restore from there what ``--out`` lacks, so an experiment run in
pieces on fresh clones resumes where the last published piece stopped (:mod:`.archive`).

Exit status: 0 when every run finished, 1 when some failed (their JSONs are missing, so a re-run
retries them), 2 for a bad config.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import shlex
import sys
from pathlib import Path

os.environ.setdefault("HF_HUB_OFFLINE", "1")

from lerobot_eam.experiments import ConfigError, ExperimentConfig, load_config  # noqa: E402
from lerobot_eam.experiments.archive import DOCS_RESULTS, records_dir, restore_records  # noqa: E402
from lerobot_eam.experiments.plan import ExperimentPaths, is_finished, plan_units  # noqa: E402
from lerobot_eam.lerobot_cli import REPO_ROOT, log_package_to  # noqa: E402

CONFIG_DIR = REPO_ROOT / "configs" / "experiments"


def resolve_config(arg: str) -> Path:
    """A config path, or the name of a file in ``configs/experiments/``."""
    p = Path(arg)
    if p.suffix == ".json" or p.exists():
        return p
    candidate = CONFIG_DIR / f"{arg}.json"
    if candidate.exists():
        return candidate
    known = ", ".join(sorted(q.stem for q in CONFIG_DIR.glob("*.json")))
    raise ConfigError(f"no experiment config {arg!r}: not a file and not one of {known}")


def _load(arg: str, quick: bool) -> ExperimentConfig:
    cfg = load_config(resolve_config(arg))
    return cfg.for_quick() if quick else cfg


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    ap = argparse.ArgumentParser(prog="python -m lerobot_eam.experiments", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="generate, train, evaluate (resumable) and report one experiment")
    run.add_argument("config", help="path to a JSON config, or a name in configs/experiments/")
    run.add_argument("--quick", action="store_true", help="smoke mode: tiny sizes, results in <out>/<name>_quick/")
    run.add_argument("--jobs", type=int, default=1, help="parallel processes for datasets and runs (OMP threads = cores / jobs)")
    run.add_argument("--out", default="results", help="results root (default: results)")
    run.add_argument("--no-progress", action="store_true", help="no progress bars")
    run.add_argument("--docs", default=str(DOCS_RESULTS),
                     help="published records to resume from: runs published there are not run again (default: docs/results)")
    run.add_argument("--replicates", type=int, default=None,
                     help="run only the first K replicates of every cell (a partial run: `publish` marks it incomplete; "
                          "a later full run skips what this one finished)")
    run.add_argument("--datasets", default=None,
                     help="comma-separated dataset names: run only their cells (a partial run, like --replicates)")
    run.add_argument("--models", default=None,
                     help="comma-separated model names: run only their cells (a partial run, like --replicates)")
    rep = sub.add_parser("report", help="re-aggregate existing run JSONs into table.md, plots and results_section.md")
    rep.add_argument("config")
    rep.add_argument("--quick", action="store_true")
    rep.add_argument("--out", default="results")
    rep.add_argument("--docs", default=str(DOCS_RESULTS), help="published records to re-report with (default: docs/results)")
    pub = sub.add_parser("publish", help="re-aggregate, copy the plots to docs/results/<name>/ and put the section into RESULTS.md")
    pub.add_argument("config")
    pub.add_argument("--out", default="results")
    pub.add_argument("--results-md", default=str(REPO_ROOT / "RESULTS.md"))
    pub.add_argument("--docs", default=str(DOCS_RESULTS), help="plots and run records go to <docs>/<name>/ (default: docs/results)")
    lst = sub.add_parser("list", help="the experiment configs and how many of their runs are finished")
    lst.add_argument("--out", default="results")
    lst.add_argument("--docs", default=str(DOCS_RESULTS), help="published records (default: docs/results)")
    args = ap.parse_args(argv)
    log_package_to(sys.stderr)

    try:
        if args.command == "list":
            return _list(Path(args.out), Path(args.docs))
        cfg = _load(args.config, getattr(args, "quick", False))
    except ConfigError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2

    if args.command == "report":
        from lerobot_eam.experiments.report import write_report

        exp_dir = Path(args.out).resolve() / cfg.results_name
        restore_records(cfg, exp_dir, args.docs)
        out = write_report(cfg, exp_dir)
        print(f"[experiments] {cfg.results_name}: {out['runs']} run JSON(s) -> {out['table']}, {out['section']}")
        print(out["table"].read_text())
        return 0

    if args.command == "publish":
        from lerobot_eam.experiments.report import publish

        try:
            path = publish(cfg, Path(args.out).resolve() / cfg.results_name, Path(args.results_md), Path(args.docs),
                           planned_runs=len(plan_units(cfg)))
        except ValueError as e:
            print(f"error: {e}", file=sys.stderr)
            return 2
        print(f"[experiments] {cfg.name}: section written into {path}")
        return 0

    if args.jobs < 1:
        print("error: --jobs must be >= 1", file=sys.stderr)
        return 2
    if args.replicates is not None:
        if not 1 <= args.replicates <= cfg.replicates:
            print(f"error: --replicates must be in [1, {cfg.replicates}] for {cfg.name}, got {args.replicates}", file=sys.stderr)
            return 2
        cfg = dataclasses.replace(cfg, replicates=args.replicates)
    for kind, arg in (("datasets", args.datasets), ("models", args.models)):
        if arg is not None:
            cfg = _only(cfg, kind, arg)
            if cfg is None:
                return 2
    from lerobot_eam.experiments.runner import run_experiment

    command = "python -m lerobot_eam.experiments " + shlex.join(argv)
    summary = run_experiment(cfg, out=args.out, jobs=args.jobs, command=command, progress=not args.no_progress,
                             docs_root=args.docs)
    ran, skipped, failed = len(summary.ran), len(summary.skipped), len(summary.failed)
    print(f"[experiments] {cfg.results_name}: {ran + skipped + failed} runs, {ran + failed} to run, {skipped} finished "
          f"(skipped); ran {ran}, skipped {skipped}, failed {failed} in {summary.wall_s:.0f} s -> {summary.exp_dir / 'table.md'}")
    return 1 if failed else 0


def _only(cfg: ExperimentConfig, kind: str, arg: str) -> ExperimentConfig | None:
    """``cfg`` with only the comma-separated ``kind`` ("datasets" or "models") named in ``arg``
    (:meth:`ExperimentConfig.subset`); None (after printing why) for an unknown name or no cell left."""
    wanted = [n for n in arg.split(",") if n]
    known = [x.name for x in getattr(cfg, kind)]
    if [n for n in wanted if n not in known] or not wanted:
        print(f"error: --{kind} {arg!r}: {cfg.name} has {kind} {', '.join(known)}", file=sys.stderr)
        return None
    try:
        return cfg.subset(**{kind: set(wanted)})
    except ConfigError as e:
        print(f"error: --{kind} {arg!r}: {e}", file=sys.stderr)
        return None


def _list(out: Path, docs: Path) -> int:
    for path in sorted(CONFIG_DIR.glob("*.json")):
        try:
            cfg = load_config(path)
        except ConfigError as e:
            print(f"{path.stem:14s} INVALID: {e}")
            continue
        for c in (cfg, cfg.for_quick()):
            paths = ExperimentPaths.of(c, out)
            units = plan_units(c)
            # Published records count as finished: `run` restores them instead of running them again.
            published = ExperimentPaths(out=paths.out, exp_dir=records_dir(c, docs), shared=paths.shared)
            done = sum(is_finished(c, u, paths) or (not c.quick_mode and is_finished(c, u, published)) for u in units)
            tag = "quick" if c.quick_mode else "full"
            print(f"{c.results_name:20s} {tag:5s} {done:3d}/{len(units):3d} runs finished  "
                  f"[{len(c.datasets)} datasets x {len(c.models)} models x {c.replicates} reps; {len(c.tests)} tests]"
                  + (f"  {cfg.title}" + (f" (thesis {cfg.thesis_section})" if cfg.thesis_section else "") if not c.quick_mode else ""))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
