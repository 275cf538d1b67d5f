"""Per-episode errors at the close (yaw in degrees, height in mm) and per-place errors of
pick-and-place tasks (mm, degrees), pooled over an experiment's replicates.

The run records keep every test episode's errors (:data:`~lerobot_eam.lerobot_cli.YAW_ERROR_KEYS`,
:data:`~lerobot_eam.lerobot_cli.HEIGHT_ERROR_KEYS`) and every released primitive's
(:data:`~lerobot_eam.lerobot_cli.PLACE_ERROR_KEYS`); :mod:`.tables` summarises the per-replicate
medians, this module the episodes of all replicates together (the box plots of :mod:`.plots` and the
pooled tables of the report).
"""

from __future__ import annotations

import numpy as np

from lerobot_eam.experiments.config import ExperimentConfig
from lerobot_eam.experiments.tables import cell_runs
from lerobot_eam.lerobot_cli import HEIGHT_ERROR_KEYS, PLACE_ERROR_KEYS, YAW_ERROR_KEYS
from lerobot_eam.policies.eam.pick_place import UNFITTED_YAW_DEG, YAW_ERROR_LOG_KEYS


def error_samples(cfg: ExperimentConfig, runs: list[dict],
                  keys: tuple[str, ...] = YAW_ERROR_KEYS) -> dict[tuple[str, str, str], dict[str, list[float]]]:
    """Per (dataset, model, test): every episode's errors at the close under each of ``keys`` (the
    yaw errors in degrees, :data:`YAW_ERROR_KEYS`, or the height errors in mm,
    :data:`HEIGHT_ERROR_KEYS`), pooled over replicates; episodes whose gripper never closed and runs
    from before the errors were logged contribute nothing (a cell without any is left out)."""
    out = {}
    for d in cfg.datasets:
        for m in cfg.models:
            cell = cell_runs(runs, d.name, m.name, cfg.replicates)
            for t in cfg.tests_for(d.name) if cfg.evaluate else []:
                evals = [r["tests"][t.name] for r in cell if t.name in r.get("tests", {})]
                pooled = {k: [float(v) for e in evals for v in (e.get(k) or []) if v is not None] for k in keys}
                if any(pooled.values()):
                    out[(d.name, m.name, t.name)] = pooled
    return out


def pooled_errors(cfg: ExperimentConfig, runs: list[dict]) -> list[dict]:
    """Per (dataset, model, test): the TCP's yaw error (degrees) and, where the test varies the object's
    size, height error (mm) at the close, every episode of every replicate pooled (the median of all
    the replicates x episodes test grasps, which the per-replicate medians of :func:`aggregate` do not
    give); for pick-and-place tasks also every released object's place errors (``place_err_mm``,
    ``place_yaw_err_deg``). Each error: ``{"n", "median", "p90"}``, or None where none was logged."""
    yaw, height = error_samples(cfg, runs), error_samples(cfg, runs, HEIGHT_ERROR_KEYS)
    place = error_samples(cfg, runs, PLACE_ERROR_KEYS)
    out = []
    for key in dict.fromkeys([*yaw, *height, *place]):
        d, m, t = key
        row = {"dataset": d, "model": m, "test": t}
        sized = cfg.test_env(d, t).varies_object_size
        for name, values in (("yaw_err_deg", yaw.get(key, {}).get("yaw_error_deg")),
                             ("height_err_mm", height.get(key, {}).get("height_error_mm") if sized else None),
                             ("place_err_mm", place.get(key, {}).get("place_error_mm")),
                             ("place_yaw_err_deg", place.get(key, {}).get("place_yaw_error_deg"))):
            row[name] = ({"n": len(values), "median": float(np.median(values)), "p90": float(np.percentile(values, 90))}
                         if values else None)
        if any(row[k] for k in ERROR_COLUMNS):
            out.append(row)
    return out


# The pooled tables' columns: the errors at the close, then the place errors.
CLOSE_COLUMNS = (("yaw_err_deg", "yaw error deg"), ("height_err_mm", "height error mm"))
PLACE_COLUMNS = (("place_err_mm", "place error mm"), ("place_yaw_err_deg", "place yaw error deg"))
ERROR_COLUMNS = tuple(k for k, _ in CLOSE_COLUMNS + PLACE_COLUMNS)


def render_pooled(cfg: ExperimentConfig, pooled: list[dict]) -> list[str]:
    """The markdown lines of :func:`pooled_errors`' tables: the errors at the close, then the place
    errors (each left out when no episode logged it)."""
    close = ("Errors at the close per episode, pooled over the replicates (TCP vs object; episodes whose gripper "
             "never closed are left out): median and 90th percentile of all the cell's test grasps.", "episodes")
    places = ("Place errors per released object, pooled over the replicates: the object at rest against its "
              "nearest goal slot (centre distance; yaw modulo the object's symmetry), median and 90th percentile "
              "of all the cell's places.", "places")
    return _table(cfg, pooled, CLOSE_COLUMNS, *close) + _table(cfg, pooled, PLACE_COLUMNS, *places)


def _table(cfg: ExperimentConfig, pooled: list[dict], columns, intro: str, count: str) -> list[str]:
    cols = [(k, label) for k, label in columns if any(r[k] for r in pooled)]
    rows = [r for r in pooled if any(r[k] for k, _ in cols)]
    if not rows:
        return []
    lines = [intro, "",
             "| training data | model | test | " + " | ".join(f"{label} median (p90) | {count}" for _, label in cols) + " |",
             "|---|---|---|" + "---|---|" * len(cols)]
    for r in rows:
        cells = [cfg.dataset(r["dataset"]).display, cfg.model(r["model"]).display, cfg.test(r["test"]).display]
        for k, _ in cols:
            e = r[k]
            cells += [f"{e['median']:.1f} ({e['p90']:.1f})", str(e["n"])] if e else ["–", "0"]
        lines.append("| " + " | ".join(cells) + " |")
    return lines + [""]


def render_yaw_fit(cfg: ExperimentConfig, runs: list[dict]) -> list[str]:
    """Per run whose training logged them (EAM pick-and-place): the pick and place maps' yaw errors on
    the training batches of the last logged interval, and whether both are within
    :data:`UNFITTED_YAW_DEG` (an angle map on a plateau above it is the main cause of a low replicate)."""
    lines = []
    for d in cfg.datasets:
        for m in cfg.models:
            for r in cell_runs(runs, d.name, m.name, cfg.replicates):
                fit = r["model"].get("final_yaw_errors_deg") or {}
                if not fit:
                    continue
                cells = [f"{fit[k]:.1f}" if k in fit else "–" for k in YAW_ERROR_LOG_KEYS]
                fitted = "yes" if all(v <= UNFITTED_YAW_DEG for v in fit.values()) else "**no**"
                lines.append(f"| {d.display} | {m.display} | {r['replicate']} | " + " | ".join(cells) + f" | {fitted} |")
    if not lines:
        return []
    return [f"Angle maps' fit at the end of training, per run that logged it: the yaw error on the training batches of the "
            f"last `--log_freq` interval (lerobot-train's `{'` / `'.join(YAW_ERROR_LOG_KEYS)}`); above "
            f"{UNFITTED_YAW_DEG:g} deg a map has not fitted its demonstrations, and the checkpoint warns (docs/policy.md).", "",
            "| training data | model | replicate | pick yaw deg | place yaw deg | both within "
            f"{UNFITTED_YAW_DEG:g} deg |", "|---|---|---|---|---|---|", *lines, ""]


__all__ = ["error_samples", "pooled_errors", "render_pooled", "render_yaw_fit"]
