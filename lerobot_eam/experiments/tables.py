"""Statistics over replicates and the markdown table of an experiment (no training, no evaluation).

Statistics over replicates (one value per replicate = that model's rate over its test episodes):
mean, sample standard deviation (``ddof=1``; 0 for a single replicate), min and max. Rates are
percent of episodes.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path

import numpy as np

from lerobot_eam.envs.tasks import is_pick_place
from lerobot_eam.experiments.config import ExperimentConfig
from lerobot_eam.experiments.specs import METRICS
from lerobot_eam.experiments.table_notes import REUSED_NOTE, YAW_METRIC_NOTE, YAW_NOTE
from lerobot_eam.lerobot_cli import EPISODE_LOG, env_fields, seeded_episodes

logger = logging.getLogger(__name__)

METRIC_LABELS = {
    "is_reached": "is_reached % (thesis metric: TCP in grasp region at close)",
    "is_aimed": "is_aimed % (commanded grasp point in grasp region)",
    "is_success": "is_success % (lifted and held)",
    "is_thesis_success": "is_thesis_success % (thesis ch. 6: TCP in grasp region when stopped, or at 150 steps)",
    "stopping_accuracy": "stopping accuracy % (thesis Eq. 6.1: stopped / thesis successes)",
    "grasp_err_mm": "grasp error mm (median TCP-to-object-centre at close)",
    "yaw_err_deg": "yaw error deg (median, TCP vs object at close)",
    "cmd_yaw_err_deg": "commanded yaw error deg (median, vs object at reset)",
    "latency_ms": "select_action ms (median call, per run)",
    "height_err_mm": "height error mm (median, TCP z vs the object's grasp height at close)",
    "cmd_height_err_mm": "commanded height error mm (median)",
}
THESIS_REPLICATES = 4  # thesis 8.1 / ch. 6: four instances of each model



# ---------------------------------------------------------------------------------------------
# statistics
# ---------------------------------------------------------------------------------------------
def summarize(values) -> dict:
    """``{"n", "mean", "std", "min", "max"}`` of ``values`` (std: sample std, ddof=1; 0 if n == 1)."""
    v = np.asarray([x for x in values if x is not None], dtype=np.float64)
    if v.size == 0:
        return {"n": 0, "mean": None, "std": None, "min": None, "max": None}
    return {
        "n": int(v.size),
        "mean": float(v.mean()),
        "std": float(v.std(ddof=1)) if v.size > 1 else 0.0,
        "min": float(v.min()),
        "max": float(v.max()),
    }


def grasp_error_mm(evaluation: dict) -> float | None:
    """Median distance (mm, base frame, x-y plane) from the TCP to the object's centre when the
    gripper closed, over one evaluation's episodes; read from its env episode log.

    ``is_reached`` only says whether the TCP was inside the grasp region; this says by how much a
    policy misses, e.g. a policy that grasps a rectangle near its ends lifts it and is not
    reached. None when the log is gone (``results/_shared`` deleted) or no episode closed.
    """
    if not evaluation.get("eval_dir") or not evaluation.get("seeds"):
        return None
    first, last = evaluation["seeds"]
    errors_m = [
        float(np.hypot(r["tcp_xy_at_close"][0] - r["target_pose"][0], r["tcp_xy_at_close"][1] - r["target_pose"][1]))
        for r in seeded_episodes(Path(evaluation["eval_dir"]) / EPISODE_LOG)
        if first <= r["seed"] <= last and r.get("tcp_xy_at_close") is not None
    ]
    return 1000.0 * float(np.median(errors_m)) if errors_m else None


def load_runs(exp_dir: Path) -> list[dict]:
    """Every run record in ``exp_dir/runs`` (unreadable files are reported, not fatal)."""
    runs = []
    for p in sorted((Path(exp_dir) / "runs").glob("*.json")):
        try:
            runs.append(json.loads(p.read_text()))
        except json.JSONDecodeError as e:
            logger.warning("skipping unreadable %s: %s", p, e)
    return runs


def cell_runs(runs: list[dict], dataset: str, model: str, replicates: int) -> list[dict]:
    """The finished runs of one (dataset, model) cell, its first ``replicates`` replicates, in replicate order."""
    return sorted(
        (r for r in runs if r["dataset"]["name"] == dataset and r["model"]["name"] == model and r["replicate"] < replicates),
        key=lambda r: r["replicate"],
    )


def aggregate(cfg: ExperimentConfig, runs: list[dict]) -> list[dict]:
    """One row per (dataset, model, test): rate summaries over replicates, thesis value, wall times."""
    rows = []
    for d in cfg.datasets:
        for m in (m for m in cfg.models if cfg.runs_cell(d.name, m.name)):
            cell = cell_runs(runs, d.name, m.name, cfg.replicates)
            for t in cfg.tests_for(d.name) if cfg.evaluate else []:
                evals = [r["tests"][t.name] for r in cell if t.name in r.get("tests", {})]
                refs = {k: cfg.thesis_value(d.name, m.name, t.name, k) for k in METRICS}
                rows.append({
                    "dataset": d.name, "model": m.name, "test": t.name,
                    "is_reached": summarize(e["is_reached_pct"] for e in evals),
                    "is_success": summarize(e["is_success_pct"] for e in evals),
                    "picks_lifted": summarize(e.get("picks_lifted_pct") for e in evals),
                    "places_ok": summarize(e.get("places_ok_pct") for e in evals),
                    # Logged since the metric exists; older evaluations show a dash.
                    "is_aimed": summarize(e.get("is_aimed_pct") for e in evals),
                    "grasp_err_mm": summarize(e["median_grasp_error_mm"] if "median_grasp_error_mm" in e else grasp_error_mm(e)
                                              for e in evals),
                    # Medians per evaluation; evaluations from before the yaw errors were logged show a dash.
                    "yaw_err_deg": summarize(e.get("median_yaw_error_deg") for e in evals),
                    "cmd_yaw_err_deg": summarize(e.get("median_cmd_yaw_error_deg") for e in evals),
                    # Thesis ch. 6 metrics: None in logs from before they existed.
                    "is_thesis_success": summarize(e.get("is_thesis_success_pct") for e in evals),
                    "stopping_accuracy": summarize(None if e.get("stopping_accuracy") is None else 100.0 * e["stopping_accuracy"]
                                                   for e in evals),
                    "latency_ms": summarize(((r.get("analysis") or {}).get("latency") or {}).get("median_call_ms") for r in cell),
                    "height_err_mm": summarize(e.get("median_height_error_mm") for e in evals),
                    "cmd_height_err_mm": summarize(e.get("median_cmd_height_error_mm") for e in evals),
                    "episodes": [e["n"] for e in evals],
                    "train_s": summarize(r["model"].get("train_s") for r in cell),
                    "train_reused": any(r["model"].get("reused") for r in cell),
                    "eval_s": summarize(e.get("eval_s") for e in evals),
                    **{f"thesis_{k}": None if ref is None else ref.value for k, ref in refs.items()},
                    "thesis_is_aimed": None,  # the thesis reports reach only
                    "thesis_source": next((ref.source for ref in refs.values() if ref), None),
                })
    return rows


def aggregate_equivariance(cfg: ExperimentConfig, runs: list[dict]) -> list[dict]:
    """One row per (dataset, model, angle) with score summaries over replicates."""
    rows = []
    for d in cfg.datasets:
        for m in cfg.models:
            cell = [r for r in cell_runs(runs, d.name, m.name, cfg.replicates) if "equivariance" in r.get("analysis", {})]
            if not cell:
                continue
            for angle in cell[0]["analysis"]["equivariance"]["scores"]:
                scores = [r["analysis"]["equivariance"]["scores"][angle] for r in cell]
                rows.append({
                    "dataset": d.name, "model": m.name, "angle": angle,
                    "corr": summarize(s["corr"] for s in scores),
                    "rel_l2": summarize(s["rel_l2"] for s in scores),
                    "peak_px": summarize(s["peak_px"] for s in scores),
                    "scenes": cell[0]["analysis"]["equivariance"]["scenes"],
                })
    return rows


# ---------------------------------------------------------------------------------------------
# table
# ---------------------------------------------------------------------------------------------
def fmt_stat(s: dict, digits: int = 1) -> str:
    """``mean ± std [min, max]``, or a dash when nothing was measured yet."""
    if not s or s["n"] == 0:
        return "–"
    if s["n"] == 1:
        return f"{s['mean']:.{digits}f}"
    return f"{s['mean']:.{digits}f} ± {s['std']:.{digits}f} [{s['min']:.{digits}f}, {s['max']:.{digits}f}]"


def _fmt_value(v, suffix: str = "") -> str:
    return "–" if v is None else f"{v:g}{suffix}"


def render_table(cfg: ExperimentConfig, rows: list[dict], eq_rows: list[dict], timing: dict | None,
                 pooled: list[str] | None = None) -> str:
    """The markdown body of ``table.md`` (no top heading); ``pooled``: the lines of
    :func:`.errors.render_pooled`, placed after the main table."""
    d_, m_, t_ = (lambda n: cfg.dataset(n).display), (lambda n: cfg.model(n).display), (lambda n: cfg.test(n).display)
    reps = cfg.replicates
    evaluation = (f"{cfg.eval_episodes} `lerobot-eval` episodes per test condition and replicate" if cfg.evaluate
                  else "no `lerobot-eval` (map analysis only)")
    lines = [
        f"{cfg.description}",
        "",
        *([f"**Reduced protocol** (against the thesis'): {'; '.join(cfg.reduced_protocol)}.", ""] if cfg.reduced_protocol else []),
        ("" if reps >= THESIS_REPLICATES else f"**{reps} replicate(s) per cell, not the thesis' {THESIS_REPLICATES}** (cost: see the notes). ")
        + f"Protocol: {reps} replicate(s) per cell (each its own dataset seed, training seed and block of eval seeds), "
        f"{evaluation}, always the final checkpoint (`checkpoints/last`, never a selected one). Cells: mean ± sample "
        "std over replicates [min, max]; a single replicate shows its value only.",
        "",
    ]
    if rows and any(is_pick_place(d.env.task) for d in cfg.datasets):
        lines += _pick_place_table(cfg, rows)
    elif rows:
        show_train = any(r["train_s"]["n"] for r in rows)
        has_thesis = any(r["thesis_is_reached"] is not None or r["thesis_is_success"] is not None for r in rows)
        header = ["training data", "model", "test", METRIC_LABELS["is_reached"]]
        header += ["thesis %"] if has_thesis else []
        show_err = any(r["grasp_err_mm"]["n"] for r in rows)
        show_yaw = any(r["yaw_err_deg"]["n"] or r["cmd_yaw_err_deg"]["n"] for r in rows)
        # Thesis ch. 6 columns: only where a velocity policy is compared (other tables keep their columns).
        ch6 = [k for k in ("is_thesis_success", "stopping_accuracy") if any(m.policy == "cnn_lstm" for m in cfg.models)
               and any(r[k]["n"] for r in rows)]
        ch6_ref = {k: any(r[f"thesis_{k}"] is not None for r in rows) for k in ch6}
        for k in ch6:
            header += [METRIC_LABELS[k]] + (["thesis %"] if ch6_ref[k] else [])
        # Every evaluation logs heights; the columns are shown where the height varies.
        show_height = any(r.get("height_err_mm", {}).get("n") for r in rows) and any(
            cfg.test_env(r["dataset"], r["test"]).varies_object_size for r in rows)
        header += [METRIC_LABELS["is_aimed"], METRIC_LABELS["is_success"]]
        header += [METRIC_LABELS["grasp_err_mm"]] if show_err else []
        header += [METRIC_LABELS["yaw_err_deg"], METRIC_LABELS["cmd_yaw_err_deg"]] if show_yaw else []
        header += [METRIC_LABELS["height_err_mm"], METRIC_LABELS["cmd_height_err_mm"]] if show_height else []
        header += ["replicates x episodes"]
        header += ["train s / run"] if show_train else []
        show_latency = any(r["latency_ms"]["n"] for r in rows)
        header += [METRIC_LABELS["latency_ms"]] if show_latency else []
        lines += ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
        for r in rows:
            cells = [d_(r["dataset"]), m_(r["model"]), t_(r["test"]), fmt_stat(r["is_reached"])]
            if has_thesis:
                ref = r["thesis_is_reached"]
                cells.append(_fmt_value(ref) if ref is not None else (_fmt_value(r["thesis_is_success"]) + " (lift)"
                                                                       if r["thesis_is_success"] is not None else "–"))
            for k in ch6:
                cells += [fmt_stat(r[k])] + ([_fmt_value(r[f"thesis_{k}"])] if ch6_ref[k] else [])
            cells += [fmt_stat(r["is_aimed"]), fmt_stat(r["is_success"])]
            cells += [fmt_stat(r["grasp_err_mm"])] if show_err else []
            cells += [fmt_stat(r["yaw_err_deg"]), fmt_stat(r["cmd_yaw_err_deg"])] if show_yaw else []
            cells += [fmt_stat(r["height_err_mm"]), fmt_stat(r["cmd_height_err_mm"])] if show_height else []
            cells += [_reps_cell(r, reps)] + ([_train_cell(r)] if show_train else [])
            cells += [fmt_stat(r["latency_ms"], 2)] if show_latency else []
            lines.append("| " + " | ".join(cells) + " |")
        lines.append("")
        if show_train and any(r["train_reused"] for r in rows):
            lines += [REUSED_NOTE, ""]
        sources = sorted({r["thesis_source"] for r in rows if r["thesis_source"]})
        if sources and ch6:
            lines += [f"Thesis numbers: {', '.join(sources)} (CoppeliaSim, ch. 6: success = TCP inside the grasp region "
                      "when the stop fires, or at 150 steps, no lift: our is_thesis_success; stopping accuracy Eq. 6.1).", ""]
        elif sources:
            lines += [f"Thesis numbers: {', '.join(sources)} (CoppeliaSim; success there = TCP inside the grasp region, "
                      "no lift, i.e. our is_reached).", ""]
    lines += pooled or []
    if eq_rows:
        lines += [
            "Map equivariance: for scene images x and a rotation g of the image plane, map(g x) against g map(x) "
            "(90 deg: torch.rot90, exact on the grid; other angles: bilinear rotation of disk-masked images, outside "
            f"the disk filled with {_outside_fill_text(cfg)}, compared inside the disk). corr = Pearson correlation (1 = equivariant), rel. L2 = ||map(g x) - g map(x)|| / "
            "||g map(x) - mean||, peak shift = distance between the two argmax pixels (px).",
            "",
            "| training data | model | rotation | corr | rel. L2 | peak shift px | replicates x scenes |",
            "|---|---|---|---|---|---|---|",
        ]
        for r in eq_rows:
            lines.append(f"| {d_(r['dataset'])} | {m_(r['model'])} | {r['angle']} deg | {fmt_stat(r['corr'], 3)} | "
                         f"{fmt_stat(r['rel_l2'], 3)} | {fmt_stat(r['peak_px'], 2)} | {r['corr']['n']} x {r['scenes']} |")
        lines.append("")
    if timing:
        lines += [
            f"Cost: training wall time per run (mean over replicates, `lerobot-train` subprocess incl. start-up), and "
            f"`select_action` latency of the replicate-0 checkpoints measured round-robin in one process "
            f"({timing['threads']} torch thread(s), {next(iter(timing['results'].values()))['episodes']} episodes each; "
            "first call = the call after `reset()`, which runs the network; per step = mean over all calls).",
            "",
            "| training data | model | parameters | train s / run | first call ms (median) | per step ms (mean) |",
            "|---|---|---|---|---|---|",
        ]
        for d in cfg.datasets:
            for m in cfg.models:
                t = timing["results"].get(f"{d.name}__{m.name}")
                row = next((r for r in rows if r["dataset"] == d.name and r["model"] == m.name), None)
                if t is None:
                    continue
                train = (fmt_stat(row["train_s"], 0) + (" *" if row["train_reused"] else "")) if row else "–"
                lines.append(f"| {d.display} | {m.display} | {t['params'] / 1e6:.2f} M | {train} | "
                             f"{t['first_call_ms']:.1f} | {t['per_step_ms']:.2f} |")
        lines.append("")
    lines += ["Models:", ""]
    lines += [f"- **{m.display}**: {m.describe()}" for m in cfg.models]
    lines += ["", "Test conditions (env overrides on top of the training data's env):", ""]
    lines += [f"- **{t.display}**: `{json.dumps(t.env)}`" + ("" if t.datasets is None else
              f" (models trained on {', '.join(cfg.dataset(n).display for n in t.datasets)})") for t in cfg.tests]
    lines += ["", "Training data:", ""]
    lines += [f"- **{d.display}**: {d.num_locations} locations x {d.grasps_per_location} grasp(s), env `{json.dumps(env_fields(d.env))}`, "
              f"seeds {d.seed}..{d.seed + cfg.replicates - 1}" + ("" if d.expert == "grasp" else
              f"; `--expert {d.expert}` demonstrations for the cnn_lstm models, the grasp expert's of the same placements for the others")
              + ("" if d.grasp_fraction == 0.5 else f"; expert grasp points from `--grasp-fraction {d.grasp_fraction:g}` of the grasp region")
              for d in cfg.datasets]
    notes = list(cfg.notes)
    yaw_judged = [r["yaw_err_deg"]["n"] > 0 for r in rows if r["is_reached"]["n"]]
    if yaw_judged and any(yaw_judged):
        notes.append(YAW_METRIC_NOTE)
    if cfg.evaluate and any(m.policy == "eam" for m in cfg.models) and yaw_judged and not all(yaw_judged):
        notes.append(YAW_NOTE)
    if notes:
        lines += ["", "Notes:", ""] + [f"- {n}" for n in notes]
    lines.append("")
    return "\n".join(lines)


def _reps_cell(row: dict, replicates: int) -> str:
    eps = sorted(set(row["episodes"]))
    return f"{len(row['episodes'])}/{replicates} x {eps[0] if len(eps) == 1 else eps}" if eps else f"0/{replicates}"


def _train_cell(row: dict) -> str:
    return fmt_stat(row["train_s"], 0) + (" *" if row["train_reused"] else "")


def _pick_place_table(cfg: ExperimentConfig, rows: list[dict]) -> list[str]:
    """The table of a pick-and-place experiment: whole-task success, the per-step rates and, where the
    config gives them, other papers' success rates on a like task beside each dataset's rows."""
    ran = [r for r in rows if r["episodes"]]  # the cells this experiment runs (a subset of the cross product)
    papers = [p for p in cfg.papers if any(r["dataset"] == p.dataset for r in ran)]
    header = ["training data", "model", "test", "is_success % (whole task, judged after the last release)",
              "picks lifted % (of the task's picks)", "places within tolerance % (of the task's places)",
              "replicates x episodes", "train s / run"] + (["other papers' success % (their simulator and robot)"] if papers else [])
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for r in ran:
        cells = [cfg.dataset(r["dataset"]).display, cfg.model(r["model"]).display, cfg.test(r["test"]).display,
                 *(fmt_stat(r[k]) for k in ("is_success", "picks_lifted", "places_ok")), _reps_cell(r, cfg.replicates),
                 _train_cell(r)]
        if papers:
            cells.append(", ".join(f"{_fmt_value(p.value)} ({p.label})" for p in papers if p.dataset == r["dataset"]) or "–")
        lines.append("| " + " | ".join(cells) + " |")
    lines.append("")
    if papers:
        sources = dict.fromkeys(f"{p.label}: {p.source}" for p in papers)
        lines += ["Other papers' figures (as published, not re-run here): " + "; ".join(sources) + ".", ""]
    return lines + ([REUSED_NOTE, ""] if any(r["train_reused"] for r in rows) else [])


def _outside_fill_text(cfg: ExperimentConfig) -> str:
    fill = cfg.equivariance.outside_fill if cfg.equivariance is not None else "table"
    return "the table colour (median of the image's outer ring)" if fill == "table" else "black"


__all__ = [
    "METRIC_LABELS",
    "aggregate",
    "aggregate_equivariance",
    "cell_runs",
    "fmt_stat",
    "grasp_error_mm",
    "load_runs",
    "render_table",
    "summarize",
]
