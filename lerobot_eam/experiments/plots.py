"""The figures of an experiment report: rates per test, yaw- and height-error distributions, map equivariance, cost.

Every figure is saved through :func:`lerobot_eam.viz.save_figure` (headless backend).
"""

from __future__ import annotations

import textwrap
from pathlib import Path

import matplotlib.pyplot as plt

from lerobot_eam.experiments.config import ExperimentConfig
from lerobot_eam.experiments.errors import error_samples
from lerobot_eam.experiments.tables import METRIC_LABELS
from lerobot_eam.lerobot_cli import HEIGHT_ERROR_KEYS
from lerobot_eam.viz import save_figure

# Issue H's goal for a depth policy: median |height error| at the close <= 5 mm.
HEIGHT_ERROR_GOAL_MM = 5.0


def plot_rates(cfg: ExperimentConfig, rows: list[dict], metric: str, path: Path) -> Path:
    """Grouped bars, one panel per test: x = training data, bars = models; error bar = std,
    dots = min / max over replicates, red star = thesis value."""
    tests = cfg.tests
    panel_w = max(2.6, 0.8 + 0.55 * len(cfg.datasets) * len(cfg.models))
    fig, axes = plt.subplots(1, len(tests), figsize=(panel_w * len(tests) + 0.6, 3.4), squeeze=False, sharey=True)
    width = 0.8 / len(cfg.models)
    for ax, t in zip(axes[0], tests, strict=True):
        for j, m in enumerate(cfg.models):
            xs, means, stds, lo, hi = [], [], [], [], []
            for i, d in enumerate(cfg.datasets):
                r = next((r for r in rows if (r["dataset"], r["model"], r["test"]) == (d.name, m.name, t.name)), None)
                if r is None:  # a test that does not evaluate this dataset's models
                    continue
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
    return save_figure(fig, path, dpi=100, rect=(0, 0.06, 1, 1))


def plot_yaw_errors(cfg: ExperimentConfig, runs: list[dict], path: Path) -> Path | None:
    """Box plots of the per-episode yaw errors at the close (pooled over replicates), one panel per
    test, one box per (training data, model); top row the TCP's error, bottom row the commanded
    one; the dashed line is the test env's ``yaw_tolerance_deg``. None when no run carries yaw errors."""
    rows = (("yaw_error_deg", "TCP yaw error deg"), ("cmd_yaw_error_deg", "commanded yaw error deg"))
    return _plot_error_boxes(cfg, error_samples(cfg, runs), rows, path,
                             lambda env: (env.yaw_tolerance_deg, f"tolerance {env.yaw_tolerance_deg:g} deg"),
                             "yaw error at the close per episode (mod the grasp symmetry), all replicates")


def plot_height_errors(cfg: ExperimentConfig, runs: list[dict], path: Path) -> Path | None:
    """Box plots of the per-episode height errors at the close, mm (|TCP z - the object's grasp height|
    on top, the commanded z's below), laid out like :func:`plot_yaw_errors`; the dashed line is issue
    H's 5 mm goal. None when no run carries height errors or no test varies the object's size."""
    if not any(cfg.test_env(d.name, t.name).varies_object_size for d in cfg.datasets for t in cfg.tests):
        return None
    rows = (("height_error_mm", "TCP height error mm"), ("cmd_height_error_mm", "commanded height error mm"))
    return _plot_error_boxes(cfg, error_samples(cfg, runs, HEIGHT_ERROR_KEYS), rows, path,
                             lambda env: (HEIGHT_ERROR_GOAL_MM, f"{HEIGHT_ERROR_GOAL_MM:g} mm"),
                             "height error at the close per episode, all replicates")


def _plot_error_boxes(cfg: ExperimentConfig, samples: dict, rows: tuple, path: Path, reference, title: str) -> Path | None:
    """Per-episode error boxes: one panel per (row key, test); x = training data, one coloured box per
    model (legend below), as the bars of :func:`plot_rates`; ``reference(test_env) -> (value, label)``
    is the dashed line."""
    if not samples:
        return None
    models, datasets = cfg.models, cfg.datasets
    width = 0.8 / len(models)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    # Wide enough for a two-column legend of long model names under the panels.
    fig_w = max(6.0, (0.8 + 0.45 * len(datasets) * len(models)) * len(cfg.tests) + 0.6)
    fig, axes = plt.subplots(2, len(cfg.tests), figsize=(fig_w, 6.0), squeeze=False, sharey="row")
    for col, t in enumerate(cfg.tests):
        ref, ref_label = reference(cfg.test_env(datasets[0].name, t.name))
        for row, (key, ylabel) in enumerate(rows):
            ax = axes[row, col]
            for j, m in enumerate(models):
                data = [samples.get((d.name, m.name, t.name), {}).get(key, []) for d in datasets]
                # An empty cell keeps its slot (a box of NaN is not drawn), so boxes line up with the data.
                boxes = ax.boxplot([v if v else [float("nan")] for v in data], widths=width * 0.8, patch_artist=True,
                                   positions=[i - 0.4 + width * (j + 0.5) for i in range(len(datasets))],
                                   manage_ticks=False, flierprops={"markersize": 3}, medianprops={"color": "black"})
                for box in boxes["boxes"]:
                    box.set_facecolor(colors[j % len(colors)])
                    box.set_alpha(0.75)
            ax.axhline(ref, ls="--", color="red", lw=1, label=ref_label)
            ax.set_xticks(range(len(datasets)))
            ax.set_xticklabels([d.display for d in datasets], fontsize=7)
            ax.set_xlim(-0.5, len(datasets) - 0.5)
            ax.set_ylim(bottom=0)
            ax.grid(axis="y", alpha=0.3)
            if row == 0:
                ax.set_title(f"test: {t.display}", fontsize=9)
            if col == 0:
                ax.set_ylabel(ylabel, fontsize=8)
    axes[0, -1].legend(fontsize=7)
    handles = [plt.Rectangle((0, 0), 1, 1, facecolor=colors[j % len(colors)], alpha=0.75) for j in range(len(models))]
    legend_rows = (len(models) + 1) // 2
    fig.legend(handles, [m.display for m in models], fontsize=7, loc="lower center", ncol=2)
    fig.suptitle("\n".join(textwrap.wrap(f"{cfg.title}: {title}", int(14 * fig_w))), fontsize=8)
    return save_figure(fig, path, dpi=100, rect=(0, 0.03 + 0.035 * legend_rows, 1, 1))


def plot_equivariance(cfg: ExperimentConfig, eq_rows: list[dict], path: Path) -> Path:
    """Bars of the map-equivariance correlation per model, one panel per rotation angle."""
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
    return save_figure(fig, path, dpi=100)


def plot_cost(cfg: ExperimentConfig, rows: list[dict], timing: dict, path: Path) -> Path:
    """Training wall time per run and select_action latency per model (log scale)."""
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
    return save_figure(fig, path, dpi=100)


__all__ = ["plot_cost", "plot_equivariance", "plot_height_errors", "plot_rates", "plot_yaw_errors"]
