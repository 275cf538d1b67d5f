"""Which objects an experiment's models lift, by object height, and why lifted grasps were not "reached".

    python benchmarks/lift_by_height.py results/height [--models unet_rgb,C8_rgb] [--bins 2,2.5,3,4,6,10]

Reads the run records in ``<exp_dir>/runs/`` and each evaluation's episode log (``eval_dir`` in the
record, under the results cache: records restored on a fresh clone point at logs that are gone and
are skipped). For every training dataset and model it prints, over all replicates:

- per bin of the target's full height (cm, from the episode log's ``target_half_size_m``), the test
  episodes and the percentage lifted (``is_success``), and the tallest object it failed to lift;
- the episodes not ``is_reached`` at the close, by cause, each split into lifted / not lifted: the
  TCP's yaw error over the env's ``yaw_tolerance_deg``, else its xy outside the grasp region
  (:func:`~lerobot_eam.envs.configuration.grasp_region_half_for`) across the object's short side
  (object y) or along it (object x), else neither (the object moved before the close, or the TCP
  was above its top). The offsets are taken against the object's pose at reset (the log's
  ``target_pose``), the env judges against its pose at the close, so a pushed object shows as
  ``other`` or as a miss it was not.
"""

from __future__ import annotations

import argparse
import json
from collections import defaultdict
from collections.abc import Iterator
from pathlib import Path

from lerobot_eam.envs.configuration import PandaGraspConfig
from lerobot_eam.envs.grasp_geometry import grasp_region_half_for, object_frame_offset_m
from lerobot_eam.lerobot_cli import EPISODE_LOG, evaluated_episodes

MISS_CAUSES = ("yaw", "across", "along", "other")


def _episodes(exp_dir: Path, models: set[str] | None, missing: dict[str, int]) -> Iterator[tuple[str, dict, dict]]:
    """``("<dataset> <model>", test env, episode)`` of every logged test episode; counts evaluations
    whose log is gone in ``missing[cell]``."""
    for path in sorted((exp_dir / "runs").glob("*.json")):
        run = json.loads(path.read_text())
        model = run["model"]["name"]
        if models and model not in models:
            continue
        cell = f"{run['dataset']['name']} {model}"
        env = run["dataset"]["spec"].get("env", {})
        for test in run.get("tests", {}).values():
            eval_dir = Path(test.get("eval_dir", ""))
            if not (eval_dir / EPISODE_LOG).exists():
                missing[cell] += 1
                continue
            first, last = test["seeds"]
            for ep in evaluated_episodes(eval_dir, first, last - first + 1):
                yield cell, {**env, **test.get("env", {})}, ep


def miss_cause(env: dict, ep: dict) -> str:
    """Why an episode was not ``is_reached`` (one of :data:`MISS_CAUSES`, see the module docstring)."""
    if ep["yaw_error_deg"] > env.get("yaw_tolerance_deg", PandaGraspConfig.yaw_tolerance_deg):
        return "yaw"
    u, v = object_frame_offset_m(*ep["tcp_xy_at_close"], *ep["target_pose"])
    gx, gy = grasp_region_half_for(env.get("object", PandaGraspConfig.object), ep["target_half_size_m"])
    return "across" if abs(v) > gy else "along" if abs(u) > gx else "other"


def lift_by_height(exp_dir: Path, models: set[str] | None, edges_cm: list[float]) -> dict[str, dict]:
    """``{"<dataset> <model>": {"bins": [(lo, hi, episodes, lifted)], "tallest_fail_cm": float | None,
    "misses": {cause: [lifted, not lifted]}, "episodes": int, "missing_logs": int}}``."""
    out: dict[str, dict] = defaultdict(lambda: {"counts": defaultdict(lambda: [0, 0]), "fails": [],
                                                "misses": {c: [0, 0] for c in MISS_CAUSES}, "episodes": 0})
    missing: dict[str, int] = defaultdict(int)
    for cell, env, ep in _episodes(exp_dir, models, missing):
        r = out[cell]
        height_cm = 200.0 * ep["target_half_size_m"][2]
        k = next((i for i in range(len(edges_cm) - 1) if height_cm < edges_cm[i + 1]), len(edges_cm) - 2)
        r["episodes"] += 1
        r["counts"][k][0] += 1
        r["counts"][k][1] += bool(ep["is_success"])
        if not ep["is_success"]:
            r["fails"].append(height_cm)
        if not ep["is_reached"] and ep.get("yaw_error_deg") is not None:
            r["misses"][miss_cause(env, ep)][0 if ep["is_success"] else 1] += 1
    return {m: {"bins": [(edges_cm[k], edges_cm[k + 1], *v["counts"][k]) for k in sorted(v["counts"])],
                "tallest_fail_cm": max(v["fails"], default=None), "misses": v["misses"],
                "episodes": v["episodes"], "missing_logs": missing[m]}
            for m, v in sorted(out.items())}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("exp_dir", type=Path, help="an experiment's results directory, e.g. results/height")
    ap.add_argument("--models", default=None, help="comma-separated model names (default: all)")
    ap.add_argument("--bins", default="2,2.5,3,4,6,10.01", help="bin edges of the object's height, cm")
    args = ap.parse_args()
    if not (args.exp_dir / "runs").is_dir():
        raise SystemExit(f"{args.exp_dir}/runs not found: pass an experiment's results directory "
                         "(python -m lerobot_eam.experiments run <name> writes results/<name>/)")
    edges = [float(e) for e in args.bins.split(",")]
    for model, r in lift_by_height(args.exp_dir, set(args.models.split(",")) if args.models else None, edges).items():
        cells = ", ".join(f"[{lo:g}, {hi:g}) cm: {100.0 * ok / n:.0f} % of {n}" for lo, hi, n, ok in r["bins"] if n)
        tallest = "none" if r["tallest_fail_cm"] is None else f"{r['tallest_fail_cm']:.1f} cm"
        skipped = f"; {r['missing_logs']} evaluation(s) without a log skipped" if r["missing_logs"] else ""
        misses = ", ".join(f"{c} {ok + no} ({ok} lifted)" for c, (ok, no) in r["misses"].items())
        n_miss = sum(ok + no for ok, no in r["misses"].values())
        print(f"{model}: lifted {cells}; tallest object not lifted: {tallest}{skipped}")
        print(f"{model}: not reached {n_miss} of {r['episodes']}: {misses}")


if __name__ == "__main__":
    main()
