"""Aggregating run JSONs into tables, plots and a RESULTS.md section (no training, no evaluation).

Statistics over replicates (one value per replicate = that model's rate over its test episodes):
mean, sample standard deviation (``ddof=1``; 0 for a single replicate), min and max. Rates are
percent of episodes.
"""

from __future__ import annotations

import json
import os
import shutil
import time
from pathlib import Path

import numpy as np

from lerobot_eam.experiments.config import ExperimentConfig

REPO_ROOT = Path(__file__).resolve().parents[2]
METRIC_LABELS = {
    "is_reached": "is_reached % (thesis metric: TCP in grasp region at close)",
    "is_aimed": "is_aimed % (commanded grasp point in grasp region)",
    "is_success": "is_success % (lifted and held)",
    "grasp_err_mm": "grasp error mm (median TCP-to-object-centre at close)",
}
REUSED_NOTE = (
    "\\* at least one replicate's checkpoint came from the shared cache (trained by an earlier invocation or "
    "another experiment with the same dataset and training config); its training time is the one recorded "
    "when it was trained (the run JSONs hold the machine and thread count of each training)."
)
YAW_NOTE = (
    "EAM predicts (x, y) only and grasps with a fixed yaw of 0 (gripper fingers closing across the "
    "vertical rectangle's short side). A rotated rectangle can therefore be *reached* (the thesis' metric: "
    "TCP inside the grasp region when the gripper closes) and still not be lifted: under rotation, "
    "is_success measures that fixed-yaw limitation, not the accuracy of the map."
)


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
    from lerobot_eam.pipeline import seeded_episodes  # lazy: keeps report imports light

    if not evaluation.get("eval_dir") or not evaluation.get("seeds"):
        return None
    first, last = evaluation["seeds"]
    errors_m = [
        float(np.hypot(r["tcp_xy_at_close"][0] - r["target_pose"][0], r["tcp_xy_at_close"][1] - r["target_pose"][1]))
        for r in seeded_episodes(Path(evaluation["eval_dir"]) / "episodes.jsonl")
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
            print(f"[experiments] skipping unreadable {p}: {e}")
    return runs


def _cell_runs(runs: list[dict], dataset: str, model: str, replicates: int) -> list[dict]:
    return sorted(
        (r for r in runs if r["dataset"]["name"] == dataset and r["model"]["name"] == model and r["replicate"] < replicates),
        key=lambda r: r["replicate"],
    )


def aggregate(cfg: ExperimentConfig, runs: list[dict]) -> list[dict]:
    """One row per (dataset, model, test): rate summaries over replicates, thesis value, wall times."""
    rows = []
    for d in cfg.datasets:
        for m in cfg.models:
            cell = _cell_runs(runs, d.name, m.name, cfg.replicates)
            for t in cfg.tests if cfg.evaluate else []:
                evals = [r["tests"][t.name] for r in cell if t.name in r.get("tests", {})]
                ref = cfg.thesis_value(d.name, m.name, t.name, "is_reached")
                ref_s = cfg.thesis_value(d.name, m.name, t.name, "is_success")
                rows.append({
                    "dataset": d.name, "model": m.name, "test": t.name,
                    "is_reached": summarize(e["is_reached_pct"] for e in evals),
                    "is_success": summarize(e["is_success_pct"] for e in evals),
                    # Logged since the metric exists; older evaluations show a dash.
                    "is_aimed": summarize(e.get("is_aimed_pct") for e in evals),
                    "grasp_err_mm": summarize(grasp_error_mm(e) for e in evals),
                    "episodes": [e["n"] for e in evals],
                    "train_s": summarize(r["model"].get("train_s") for r in cell),
                    "train_reused": any(r["model"].get("reused") for r in cell),
                    "eval_s": summarize(e.get("eval_s") for e in evals),
                    "thesis_is_reached": None if ref is None else ref.value,
                    "thesis_is_success": None if ref_s is None else ref_s.value,
                    "thesis_is_aimed": None,  # the thesis reports reach only
                    "thesis_source": (ref or ref_s).source if (ref or ref_s) else None,
                })
    return rows


def aggregate_equivariance(cfg: ExperimentConfig, runs: list[dict]) -> list[dict]:
    """One row per (dataset, model, angle) with score summaries over replicates."""
    rows = []
    for d in cfg.datasets:
        for m in cfg.models:
            cell = [r for r in _cell_runs(runs, d.name, m.name, cfg.replicates) if "equivariance" in r.get("analysis", {})]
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


def render_table(cfg: ExperimentConfig, rows: list[dict], eq_rows: list[dict], timing: dict | None) -> str:
    """The markdown body of ``table.md`` (no top heading)."""
    d_, m_, t_ = (lambda n: cfg.dataset(n).display), (lambda n: cfg.model(n).display), (lambda n: cfg.test(n).display)
    reps = cfg.replicates
    evaluation = (f"{cfg.eval_episodes} `lerobot-eval` episodes per test condition and replicate" if cfg.evaluate
                  else "no `lerobot-eval` (map analysis only)")
    lines = [
        f"{cfg.description}",
        "",
        f"Protocol: {reps} replicate(s) per cell (each its own dataset seed, training seed and block of eval seeds), "
        f"{evaluation}, always the final checkpoint (`checkpoints/last`, never a selected one). Cells: mean ± sample "
        "std over replicates [min, max]; a single replicate shows its value only.",
        "",
    ]
    if rows:
        show_train = any(r["train_s"]["n"] for r in rows)
        has_thesis = any(r["thesis_is_reached"] is not None or r["thesis_is_success"] is not None for r in rows)
        header = ["training data", "model", "test", METRIC_LABELS["is_reached"]]
        header += ["thesis %"] if has_thesis else []
        show_err = any(r["grasp_err_mm"]["n"] for r in rows)
        header += [METRIC_LABELS["is_aimed"], METRIC_LABELS["is_success"]]
        header += [METRIC_LABELS["grasp_err_mm"]] if show_err else []
        header += ["replicates x episodes"]
        header += ["train s / run"] if show_train else []
        lines += ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
        for r in rows:
            eps = sorted(set(r["episodes"]))
            reps_cell = f"{len(r['episodes'])}/{reps} x {eps[0] if len(eps) == 1 else eps}" if r["episodes"] else f"0/{reps}"
            cells = [d_(r["dataset"]), m_(r["model"]), t_(r["test"]), fmt_stat(r["is_reached"])]
            if has_thesis:
                ref = r["thesis_is_reached"]
                cells.append(_fmt_value(ref) if ref is not None else (_fmt_value(r["thesis_is_success"]) + " (lift)"
                                                                       if r["thesis_is_success"] is not None else "–"))
            cells += [fmt_stat(r["is_aimed"]), fmt_stat(r["is_success"])]
            cells += [fmt_stat(r["grasp_err_mm"])] if show_err else []
            cells.append(reps_cell)
            if show_train:
                cells.append(fmt_stat(r["train_s"], 0) + (" *" if r["train_reused"] else ""))
            lines.append("| " + " | ".join(cells) + " |")
        lines.append("")
        if show_train and any(r["train_reused"] for r in rows):
            lines += [REUSED_NOTE, ""]
        sources = sorted({r["thesis_source"] for r in rows if r["thesis_source"]})
        if sources:
            lines += [f"Thesis numbers: {', '.join(sources)} (CoppeliaSim; success there = TCP inside the grasp region, "
                      "no lift, i.e. our is_reached).", ""]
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
    lines += [f"- **{t.display}**: `{json.dumps(t.env)}`" for t in cfg.tests]
    lines += ["", "Training data:", ""]
    lines += [f"- **{d.display}**: {d.num_locations} locations x {d.grasps_per_location} grasp(s), env `{json.dumps(d.env)}`, "
              f"seeds {d.seed}..{d.seed + cfg.replicates - 1}" for d in cfg.datasets]
    notes = list(cfg.notes)
    if cfg.evaluate and any(m.policy == "eam" for m in cfg.models):
        notes.append(YAW_NOTE)
    if notes:
        lines += ["", "Notes:", ""] + [f"- {n}" for n in notes]
    lines.append("")
    return "\n".join(lines)


# ---------------------------------------------------------------------------------------------
# plots
# ---------------------------------------------------------------------------------------------
def plot_rates(cfg: ExperimentConfig, rows: list[dict], metric: str, path: Path) -> Path:
    """Grouped bars, one panel per test: x = training data, bars = models; error bar = std,
    dots = min / max over replicates, red star = thesis value."""
    import matplotlib.pyplot as plt

    from lerobot_eam import viz  # noqa: F401  (headless backend)

    tests = cfg.tests
    panel_w = max(2.6, 0.8 + 0.55 * len(cfg.datasets) * len(cfg.models))
    fig, axes = plt.subplots(1, len(tests), figsize=(panel_w * len(tests) + 0.6, 3.4), squeeze=False, sharey=True)
    width = 0.8 / len(cfg.models)
    for ax, t in zip(axes[0], tests, strict=True):
        for j, m in enumerate(cfg.models):
            xs, means, stds, lo, hi = [], [], [], [], []
            for i, d in enumerate(cfg.datasets):
                r = next(r for r in rows if (r["dataset"], r["model"], r["test"]) == (d.name, m.name, t.name))
                s = r[metric]
                x = i - 0.4 + width * (j + 0.5)
                if s["n"]:
                    xs.append(x)
                    means.append(s["mean"])
                    stds.append(s["std"])
                    lo.append(s["min"])
                    hi.append(s["max"])
                ref = r[f"thesis_{metric}"]
                if ref is not None:
                    ax.plot(x, ref, "*", color="red", markersize=9, zorder=5, label="thesis" if i == 0 and j == 0 else None)
            ax.bar(xs, means, width * 0.95, yerr=stds, capsize=2, label=m.display)
            ax.plot(xs, lo, ".", color="black", markersize=3)
            ax.plot(xs, hi, ".", color="black", markersize=3)
        ax.set_xticks(range(len(cfg.datasets)))
        ax.set_xticklabels([d.display for d in cfg.datasets], fontsize=7, rotation=15)
        ax.set_title(f"test: {t.display}", fontsize=9)
        ax.set_ylim(0, 105)
        ax.grid(axis="y", alpha=0.3)
    axes[0, 0].set_ylabel(metric + " %")
    handles, labels = axes[0, 0].get_legend_handles_labels()
    fig.legend(handles, labels, fontsize=7, loc="lower right")
    fig.suptitle(f"{cfg.title}: {METRIC_LABELS[metric]}, mean ± std over replicates, dots min/max", fontsize=8)
    fig.tight_layout(rect=(0, 0.06, 1, 1))
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def plot_equivariance(cfg: ExperimentConfig, eq_rows: list[dict], path: Path) -> Path:
    """Bars of the map-equivariance correlation per model, one panel per rotation angle."""
    import matplotlib.pyplot as plt

    from lerobot_eam import viz  # noqa: F401

    angles = sorted({r["angle"] for r in eq_rows}, key=float)
    fig, axes = plt.subplots(1, len(angles), figsize=(3.2 * len(angles) + 0.5, 3.2), squeeze=False, sharey=True)
    width = 0.8 / len(cfg.models)
    for ax, angle in zip(axes[0], angles, strict=True):
        for j, m in enumerate(cfg.models):
            xs, means, stds = [], [], []
            for i, d in enumerate(cfg.datasets):
                r = next((r for r in eq_rows if (r["dataset"], r["model"], r["angle"]) == (d.name, m.name, angle)), None)
                if r is not None:
                    xs.append(i - 0.4 + width * (j + 0.5))
                    means.append(r["corr"]["mean"])
                    stds.append(r["corr"]["std"])
            ax.bar(xs, means, width * 0.95, yerr=stds, capsize=2, label=m.display)
        ax.set_xticks(range(len(cfg.datasets)))
        ax.set_xticklabels([d.display for d in cfg.datasets], fontsize=7)
        ax.set_title(f"rotation {angle} deg", fontsize=9)
        ax.set_ylim(min(0.0, *(r["corr"]["min"] for r in eq_rows)), 1.02)
        ax.grid(axis="y", alpha=0.3)
    axes[0, 0].set_ylabel("corr(map(g x), g map(x))")
    axes[0, -1].legend(fontsize=7)
    fig.suptitle(f"{cfg.title}: map equivariance (1 = equivariant), mean ± std over replicates", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def plot_cost(cfg: ExperimentConfig, rows: list[dict], timing: dict, path: Path) -> Path:
    """Training wall time per run and select_action latency per model (log scale)."""
    import matplotlib.pyplot as plt

    from lerobot_eam import viz  # noqa: F401

    fig, axes = plt.subplots(1, 2, figsize=(8, 3.2), squeeze=False)
    width = 0.8 / len(cfg.models)
    for j, m in enumerate(cfg.models):
        xs, train, lat = [], [], []
        for i, d in enumerate(cfg.datasets):
            r = next((r for r in rows if r["dataset"] == d.name and r["model"] == m.name), None)
            t = timing["results"].get(f"{d.name}__{m.name}")
            xs.append(i - 0.4 + width * (j + 0.5))
            train.append(r["train_s"]["mean"] if r and r["train_s"]["n"] else 0.0)
            lat.append(t["first_call_ms"] if t else 0.0)
        axes[0, 0].bar(xs, train, width * 0.95, label=m.display)
        axes[0, 1].bar(xs, lat, width * 0.95, label=m.display)
    for ax, ylabel in zip(axes[0], ("train s / run", "first select_action ms"), strict=True):
        ax.set_xticks(range(len(cfg.datasets)))
        ax.set_xticklabels([d.display for d in cfg.datasets], fontsize=7)
        ax.set_ylabel(ylabel)
        ax.set_yscale("log")
        ax.grid(axis="y", alpha=0.3)
    axes[0, 1].legend(fontsize=7)
    fig.suptitle(f"{cfg.title}: cost on this CPU", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


# ---------------------------------------------------------------------------------------------
# report and RESULTS.md section
# ---------------------------------------------------------------------------------------------
def _read_json(path: Path) -> dict | None:
    try:
        return json.loads(Path(path).read_text())
    except (FileNotFoundError, json.JSONDecodeError):
        return None


def write_report(cfg: ExperimentConfig, exp_dir: str | Path) -> dict:
    """Re-aggregate ``exp_dir/runs/*.json`` into ``table.md``, plots and ``results_section.md``.

    Runs nothing: missing cells show as dashes. Returns the paths written and the rows.
    """
    exp_dir = Path(exp_dir)
    runs = load_runs(exp_dir)
    rows = aggregate(cfg, runs)
    eq_rows = aggregate_equivariance(cfg, runs)
    timing = _read_json(exp_dir / "analysis" / "timing.json")
    body = render_table(cfg, rows, eq_rows, timing)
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
    if eq_rows:
        plots.append(plot_equivariance(cfg, eq_rows, exp_dir / "equivariance.png"))
    if timing:
        plots.append(plot_cost(cfg, rows, timing, exp_dir / "cost.png"))
    maps = _read_json(exp_dir / "analysis" / "maps.json")
    map_files = [Path(p) for p in maps["files"] if Path(p).exists()] if maps else []
    section = render_results_section(cfg, exp_dir, body, plots, map_files, runs)
    return {"table": table, "plots": plots, "maps": map_files, "section": section, "rows": rows,
            "equivariance": eq_rows, "runs": len(runs), "body": body, "run_records": runs}


def publish(cfg: ExperimentConfig, exp_dir: str | Path, results_md: str | Path, docs_dir: str | Path,
            planned_runs: int) -> Path:
    """Put ``cfg``'s report into ``results_md`` (RESULTS.md): its plots and map grids are copied to
    ``docs_dir/<name>/`` (``results/`` is not committed) and its section replaces the text between
    ``<!-- experiment:<name> -->`` and ``<!-- /experiment:<name> -->``, or is appended.

    Refuses ``--quick`` results (smoke runs are not results) and an experiment with no finished run.
    """
    if cfg.quick_mode:
        raise ValueError(f"{cfg.results_name}: quick results are smoke runs, not results; publish the full experiment")
    exp_dir, results_md, docs_dir = Path(exp_dir), Path(results_md), Path(docs_dir) / cfg.name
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
    status = ("" if out["runs"] >= planned_runs else
              f"**Incomplete: {out['runs']} of {planned_runs} runs finished**; missing cells show as dashes and "
              "spreads cover the finished replicates only.\n\n")
    section_path = render_results_section(cfg, exp_dir, status + out["body"], plots, maps, out["run_records"],
                                          link_base=results_md.parent)
    section = section_path.read_text().replace(f"## {_title(cfg)}", f"### {_title(cfg)}", 1).rstrip() + "\n"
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
    manifest = _read_json(exp_dir / "manifest.json") or {"invocations": []}
    inv = manifest["invocations"]
    machines = {(i["machine"]["node"], i["machine"]["cores"], i["machine"]["machine"]) for i in inv}
    machines |= {(r["machine"]["node"], r["machine"]["cores"], r["machine"]["machine"]) for r in runs}
    compute = sum(run_compute_s(r) for r in runs)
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
        lines.append("Machine: " + "; ".join(f"{n} ({m}, {c} cores, CPU only)" for n, c, m in sorted(machines, key=str)) + ".")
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


def _outside_fill_text(cfg: ExperimentConfig) -> str:
    fill = cfg.equivariance.outside_fill if cfg.equivariance is not None else "table"
    return "the table colour (median of the image's outer ring)" if fill == "table" else "black"


def run_compute_s(run: dict) -> float:
    """Seconds of training plus evaluation behind a run record, from the cache entries' own timings."""
    evals = sum((t.get("eval_s") or 0.0) for t in (run.get("tests") or {}).values())
    return float((run.get("model") or {}).get("train_s") or 0.0) + float(evals)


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


__all__ = [
    "aggregate",
    "aggregate_equivariance",
    "fmt_stat",
    "load_runs",
    "plot_rates",
    "publish",
    "render_results_section",
    "render_table",
    "summarize",
    "write_report",
]
