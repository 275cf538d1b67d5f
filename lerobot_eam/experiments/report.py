"""An experiment's report: ``table.md``, plots, ``results_section.md`` and its RESULTS.md section.

Re-aggregates the run JSONs (:mod:`.tables`, :mod:`.plots`); runs nothing.
"""

from __future__ import annotations

import os
import shutil
import time
from pathlib import Path

from lerobot_eam.experiments.archive import archive_records, restore_records
from lerobot_eam.experiments.checkpoints import checkpoint_groups, plot_checkpoint_curves
from lerobot_eam.experiments.config import ExperimentConfig
from lerobot_eam.experiments.curves import curve_summary, plot_loss_curves, render_loss_table
from lerobot_eam.experiments.errors import pooled_errors, render_pooled, render_yaw_fit
from lerobot_eam.experiments.plots import plot_cost, plot_equivariance, plot_height_errors, plot_rates, plot_yaw_errors
from lerobot_eam.experiments.store import machine_kind, read_json
from lerobot_eam.experiments.tables import aggregate, aggregate_equivariance, load_runs, render_table
from lerobot_eam.lerobot_cli import REPO_ROOT


def write_report(cfg: ExperimentConfig, exp_dir: str | Path) -> dict:
    """Re-aggregate ``exp_dir/runs/*.json`` into ``table.md``, plots and ``results_section.md``.

    Runs nothing: missing cells show as dashes. Returns the paths written and the rows.
    """
    exp_dir = Path(exp_dir)
    runs = load_runs(exp_dir)
    rows = aggregate(cfg, runs)
    eq_rows = aggregate_equivariance(cfg, runs)
    timing = read_json(exp_dir / "analysis" / "timing.json")
    body = render_table(cfg, rows, eq_rows, timing, render_pooled(cfg, pooled_errors(cfg, runs)) + render_yaw_fit(cfg, runs))
    curves = _loss_curves(cfg, runs) if cfg.loss_curve else []
    summaries = [(label, s) for label, s in ((label, curve_summary(c)) for label, c in curves) if s is not None]
    if summaries:
        body = body.rstrip("\n") + "\n\n" + "\n".join(render_loss_table(summaries))
    heading = f"# {_title(cfg)}" + (" — QUICK smoke run, not a result" if cfg.quick_mode else "")
    table = exp_dir / "table.md"
    exp_dir.mkdir(parents=True, exist_ok=True)
    table.write_text(heading + "\n\n" + body)
    plots = []
    if rows and any(r["is_reached"]["n"] for r in rows):
        plots.append(plot_rates(cfg, rows, "is_reached", exp_dir / "reached.png"))
        plots.append(plot_rates(cfg, rows, "is_success", exp_dir / "success.png"))
        if any(r["is_aimed"]["n"] for r in rows):
            plots.append(plot_rates(cfg, rows, "is_aimed", exp_dir / "aimed.png"))
        yaw_plot = plot_yaw_errors(cfg, runs, exp_dir / "yaw_errors.png")
        plots += [yaw_plot] if yaw_plot else []
        height_plot = plot_height_errors(cfg, runs, exp_dir / "height_errors.png")
        plots += [height_plot] if height_plot else []
    if any(m.policy == "cnn_lstm" for m in cfg.models):
        for metric in ("is_thesis_success", "stopping_accuracy"):
            if any(r[metric]["n"] for r in rows):
                plots.append(plot_rates(cfg, rows, metric, exp_dir / f"{metric}.png"))
    if curves:
        plots.append(plot_loss_curves(curves, f"{cfg.title}: training loss", exp_dir / "loss_curve.png"))
    if checkpoint_groups(cfg):
        metrics = ["is_success", "is_reached"] + (["is_thesis_success"] if any(m.policy == "cnn_lstm" for m in cfg.models) else [])
        curve_plot = plot_checkpoint_curves(cfg, rows, metrics, exp_dir / "checkpoints.png")
        plots += [curve_plot] if curve_plot else []
    if eq_rows:
        plots.append(plot_equivariance(cfg, eq_rows, exp_dir / "equivariance.png"))
    if timing:
        plots.append(plot_cost(cfg, rows, timing, exp_dir / "cost.png"))
    maps = read_json(exp_dir / "analysis" / "maps.json")
    map_files = [Path(p) for p in maps["files"] if Path(p).exists()] if maps else []
    section = render_results_section(cfg, exp_dir, body, plots, map_files, runs)
    return {"table": table, "plots": plots, "maps": map_files, "section": section, "rows": rows,
            "equivariance": eq_rows, "runs": len(runs), "body": body, "run_records": runs}


def _loss_curves(cfg: ExperimentConfig, runs: list[dict]) -> list[tuple[str, list]]:
    """(label, ``[[step, loss], ...]``) of every run with a logged loss, in config order."""
    out = []
    for d in cfg.datasets:
        for m in cfg.models:
            for r in sorted((r for r in runs if r["dataset"]["name"] == d.name and r["model"]["name"] == m.name),
                            key=lambda r: r["replicate"]):
                if r["model"].get("loss_curve"):
                    out.append((f"{d.display} / {m.display} r{r['replicate']}", r["model"]["loss_curve"]))
    return out


def publish(cfg: ExperimentConfig, exp_dir: str | Path, results_md: str | Path, docs_dir: str | Path,
            planned_runs: int) -> Path:
    """Put ``cfg``'s report into ``results_md`` (RESULTS.md): its plots and map grids are copied to
    ``docs_dir/<name>/`` (``results/`` is not committed), its run records to
    ``docs_dir/<name>/records/`` (:mod:`.archive`: a fresh clone resumes and re-reports from them,
    restored here first), and its section replaces the text between
    ``<!-- experiment:<name> -->`` and ``<!-- /experiment:<name> -->``, or is appended.

    Refuses ``--quick`` results (smoke runs are not results) and an experiment with no finished run.
    """
    if cfg.quick_mode:
        raise ValueError(f"{cfg.results_name}: quick results are smoke runs, not results; publish the full experiment")
    docs_root = Path(docs_dir)
    exp_dir, results_md, docs_dir = Path(exp_dir), Path(results_md), docs_root / cfg.name
    restore_records(cfg, exp_dir, docs_root)
    out = write_report(cfg, exp_dir)
    if not out["runs"]:
        raise ValueError(f"{exp_dir}: no finished run to publish (run `python -m lerobot_eam.experiments run {cfg.name}` first)")
    if docs_dir.exists():
        shutil.rmtree(docs_dir)  # figures of an older publish must not linger
    docs_dir.mkdir(parents=True)
    copies = []
    for src in [*out["plots"], *out["maps"]]:
        dst = docs_dir / Path(src).name
        shutil.copy2(src, dst)
        copies.append(dst)
    plots, maps = copies[: len(out["plots"])], copies[len(out["plots"]):]
    archive_records(cfg, exp_dir, docs_root)
    status = ("" if out["runs"] >= planned_runs else
              f"**Incomplete: {out['runs']} of {planned_runs} runs finished**; missing cells show as dashes and "
              "spreads cover the finished replicates only.\n\n")
    section_path = render_results_section(cfg, exp_dir, status + out["body"], plots, maps, out["run_records"],
                                          link_base=results_md.parent)
    section = section_path.read_text().replace(f"## {_title(cfg)}", f"### {_title(cfg)}", 1).rstrip() + "\n"
    section = section.replace(str(exp_dir.resolve().parent), "results")  # the commands' --out, as on any clone
    begin, end = f"<!-- experiment:{cfg.name} -->", f"<!-- /experiment:{cfg.name} -->"
    text = results_md.read_text() if results_md.exists() else ""
    block = f"{begin}\n{section}{end}"
    if begin in text and end in text:
        i, j = text.index(begin), text.index(end) + len(end)
        text = text[:i] + block + text[j:]
    else:
        text = text.rstrip() + "\n\n" + block + "\n"
    tmp = results_md.with_name(f".{results_md.name}.tmp")
    tmp.write_text(text)
    os.replace(tmp, results_md)
    return results_md


def _title(cfg: ExperimentConfig) -> str:
    return f"{cfg.title} (thesis {cfg.thesis_section})" if cfg.thesis_section else cfg.title


def _link(path: Path, link_base: Path) -> str:
    """Relative to ``link_base`` when inside it (RESULTS.md at the repo root), else absolute."""
    path, base = Path(path).resolve(), Path(link_base).resolve()
    return os.path.relpath(path, base) if path.is_relative_to(base) else str(path)


def render_results_section(cfg: ExperimentConfig, exp_dir: Path, body: str | None = None, plots: list[Path] | None = None,
                           map_files: list[Path] | None = None, runs: list[dict] | None = None,
                           link_base: Path = REPO_ROOT) -> Path:
    """Write ``exp_dir/results_section.md``: a RESULTS.md section with the table (thesis numbers
    beside ours), the command that produced it, the machine, the wall time and the plots.

    Image links are relative to ``link_base`` (the repository root, where RESULTS.md lives).
    Called by :func:`write_report`; callable alone (it re-reads the runs when not given them).
    """
    exp_dir = Path(exp_dir)
    if body is None or runs is None:
        return write_report(cfg, exp_dir)["section"]
    manifest = read_json(exp_dir / "manifest.json") or {"invocations": []}
    inv = manifest["invocations"]
    machines = {machine_kind(i["machine"]) for i in inv} | {machine_kind(r["machine"]) for r in runs}
    compute = runs_compute_s(runs)
    compute_note = (f"the {len(runs)} run(s) cost {compute:.0f} s of single-thread compute summed (training + "
                    "evaluation, counted once where a cache entry was reused)")
    lines = [f"## {_title(cfg)}" + (" — QUICK smoke run" if cfg.quick_mode else ""), ""]
    inv = current_invocations(inv, runs)
    if inv:
        cmds = sorted({i["command"] for i in inv})
        wall = sum(i["wall_s"] for i in inv)
        jobs = sorted({f"{i['jobs']} job(s) x {i['threads_per_job']} thread(s)" for i in inv})
        lines.append("Command" + ("s" if len(cmds) > 1 else "") + ": " + ", ".join(f"`{c}`" for c in cmds)
                     + f" (resumable; {len(inv)} invocation(s), {', '.join(jobs)}).")
        lines.append("")
        lines.append(f"Wall time: {wall:.0f} s ({_hms(wall)}) of the invocation(s) that wrote these run records; "
                     f"{compute_note}.")
    else:
        lines.append(f"Re-aggregated with `python -m lerobot_eam.experiments report {cfg.name}`; {compute_note}.")
    lines.append("")
    if machines:
        lines.append("Machine: " + "; ".join(f"{m}, CPU only" for m in sorted(machines)) + ".")
        lines.append("")
    lines.append(body)
    for p in plots or []:
        lines.append(f"![{p.stem}]({_link(p, link_base)})")
        lines.append("")
    for p in map_files or []:
        lines.append(f"![{p.stem}]({_link(p, link_base)})")
        lines.append("")
    path = exp_dir / "results_section.md"
    path.write_text("\n".join(lines))
    return path


def run_compute_s(run: dict) -> float:
    """Seconds of training plus evaluation behind a run record, from the cache entries' own timings."""
    evals = sum((t.get("eval_s") or 0.0) for t in (run.get("tests") or {}).values())
    return float((run.get("model") or {}).get("train_s") or 0.0) + float(evals)


def runs_compute_s(runs: list[dict]) -> float:
    """:func:`run_compute_s` summed over ``runs``, each training counted once: runs that evaluate
    checkpoints of one training (models differing only in ``eval_step``) share its ``train_dir``."""
    seen, total = set(), 0.0
    for run in runs:
        train_dir = (run.get("model") or {}).get("train_dir")
        total += run_compute_s(run)
        if train_dir is not None and train_dir in seen:
            total -= float(run["model"].get("train_s") or 0.0)
        seen.add(train_dir)
    return total


def current_invocations(invocations: list[dict], runs: list[dict]) -> list[dict]:
    """The invocations during which at least one of ``runs`` finished.

    A manifest keeps every invocation, also those whose runs were later redone (e.g. after a
    change of training recipe): their wall time must not be counted for the current table.
    Invocations or runs without timestamps (older manifests) are kept.
    """
    def stamp(text: str | None) -> float | None:
        try:
            return time.mktime(time.strptime(text, "%Y-%m-%d %H:%M:%S")) if text else None
        except ValueError:
            return None

    finished = [stamp(r.get("finished_at")) for r in runs]
    if not finished or any(f is None for f in finished):
        return list(invocations)
    kept = []
    for inv in invocations:
        start = stamp(inv.get("started_at"))
        if start is None or any(start <= f <= start + float(inv.get("wall_s") or 0.0) + 1.0 for f in finished):
            kept.append(inv)
    return kept


def _hms(seconds: float) -> str:
    h, rem = divmod(int(round(seconds)), 3600)
    return f"{h} h {rem // 60:02d} min" if h else f"{rem // 60} min {rem % 60:02d} s"


__all__ = ["current_invocations", "publish", "render_results_section", "run_compute_s", "runs_compute_s", "write_report"]
