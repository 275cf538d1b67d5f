"""Learning curves over checkpoints: the rates of the models that evaluate several checkpoints of one
training (``eval_step``, :class:`~.specs.ModelSpec`), against the step each evaluated.

Models share a training when their training fields (:func:`~.plan.training_fields`) and seed are
equal: the cache key of their training leaves ``eval_step`` out. A curve needs at least two of them;
the final checkpoint's step is the model's ``steps``.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib.pyplot as plt

from lerobot_eam.experiments.config import ExperimentConfig
from lerobot_eam.experiments.plan import training_fields
from lerobot_eam.experiments.specs import ModelSpec
from lerobot_eam.experiments.store import digest
from lerobot_eam.experiments.tables import METRIC_LABELS
from lerobot_eam.viz import save_figure


def training_key(m: ModelSpec) -> str:
    """What identifies ``m``'s training on any one dataset and replicate."""
    return digest({"seed": m.seed, **training_fields(m)})


def evaluated_step(m: ModelSpec) -> int | None:
    """The training step of the checkpoint ``m`` evaluates (None for an epoch budget's final one)."""
    return m.eval_step if m.eval_step is not None else m.steps


def checkpoint_groups(cfg: ExperimentConfig) -> list[list[ModelSpec]]:
    """The config's models grouped by training, each group in step order; only groups that evaluate
    >= 2 different checkpoints, each at a known step (a curve)."""
    groups: dict[str, list[ModelSpec]] = {}
    for m in cfg.models:
        groups.setdefault(training_key(m), []).append(m)
    return [sorted(g, key=evaluated_step) for g in groups.values()
            if all(evaluated_step(m) is not None for m in g) and len({evaluated_step(m) for m in g}) >= 2]


def checkpoint_curves(cfg: ExperimentConfig, rows: list[dict], metric: str) -> list[dict]:
    """Per (dataset, training, test) with a measured point: ``{"dataset", "test", "label", "points"}``,
    ``points`` = ``[(step, summary of metric over replicates), ...]`` in step order (steps without a
    finished evaluation are left out). ``label`` is the final checkpoint's model's display name, else the
    first model's."""
    by_cell = {(r["dataset"], r["model"], r["test"]): r for r in rows}
    out = []
    for group in checkpoint_groups(cfg):
        final = next((m for m in group if m.eval_step is None), group[0])
        for d in cfg.datasets:
            for t in cfg.tests_for(d.name):
                points = [(evaluated_step(m), by_cell[(d.name, m.name, t.name)][metric]) for m in group
                          if (d.name, m.name, t.name) in by_cell and by_cell[(d.name, m.name, t.name)][metric]["n"]]
                if points:
                    out.append({"dataset": d.name, "test": t.name, "label": final.display, "points": points})
    return out


def plot_checkpoint_curves(cfg: ExperimentConfig, rows: list[dict], metrics: list[str], path: Path) -> Path | None:
    """One panel per metric: the metric (mean ± std over replicates) against the evaluated step, a
    line per (dataset, training, test); None when no curve has a point."""
    curves = {metric: checkpoint_curves(cfg, rows, metric) for metric in metrics}
    metrics = [m for m in metrics if curves[m]]
    if not metrics:
        return None
    fig, axes = plt.subplots(1, len(metrics), figsize=(4.2 * len(metrics) + 0.4, 3.4), squeeze=False)
    for ax, metric in zip(axes[0], metrics, strict=True):
        for c in curves[metric]:
            steps = [s for s, _ in c["points"]]
            ax.errorbar(steps, [p["mean"] for _, p in c["points"]], yerr=[p["std"] for _, p in c["points"]],
                        marker="o", capsize=2,
                        label=f"{cfg.dataset(c['dataset']).display} / {c['label']} / {cfg.test(c['test']).display}")
        ax.set_xlabel("training step of the evaluated checkpoint")
        ax.set_ylabel(metric + " %")
        ax.set_ylim(0, 105)
        ax.set_title(METRIC_LABELS[metric], fontsize=7)
        ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=6)
    fig.suptitle(f"{cfg.title}: rates by checkpoint, mean ± std over replicates", fontsize=8)
    return save_figure(fig, path, dpi=100)


__all__ = ["checkpoint_curves", "checkpoint_groups", "evaluated_step", "plot_checkpoint_curves", "training_key"]
