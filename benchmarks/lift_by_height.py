"""Which objects an experiment's models lift, by object height: where a fixed grasp height fails.

    python benchmarks/lift_by_height.py results/height [--models unet_rgb,C8_rgb] [--bins 2,2.5,3,4,6,10]

Reads the run records in ``<exp_dir>/runs/`` and each evaluation's episode log (``eval_dir`` in the
record, under the results cache: records restored on a fresh clone point at logs that are gone and
are skipped). For every model it prints, per bin of the target's full height (cm, from the episode
log's ``target_half_size_m``), the test episodes and the percentage lifted (``is_success``), over all
replicates, and the tallest object it failed to lift.
"""

from __future__ import annotations

import argparse
import json
from collections import defaultdict
from pathlib import Path

from lerobot_eam.lerobot_cli import EPISODE_LOG, evaluated_episodes


def lift_by_height(exp_dir: Path, models: set[str] | None, edges_cm: list[float]) -> dict[str, dict]:
    """``{model: {"bins": [(lo, hi, episodes, lifted)], "tallest_fail_cm": float | None, "missing_logs": int}}``."""
    out: dict[str, dict] = defaultdict(lambda: {"counts": defaultdict(lambda: [0, 0]), "fails": [], "missing_logs": 0})
    for path in sorted((exp_dir / "runs").glob("*.json")):
        run = json.loads(path.read_text())
        model = run["model"]["name"]
        if models and model not in models:
            continue
        for test in run.get("tests", {}).values():
            eval_dir = Path(test.get("eval_dir", ""))
            if not (eval_dir / EPISODE_LOG).exists():
                out[model]["missing_logs"] += 1
                continue
            first, last = test["seeds"]
            for ep in evaluated_episodes(eval_dir, first, last - first + 1):
                height_cm = 200.0 * ep["target_half_size_m"][2]
                k = next((i for i in range(len(edges_cm) - 1) if height_cm < edges_cm[i + 1]), len(edges_cm) - 2)
                out[model]["counts"][k][0] += 1
                out[model]["counts"][k][1] += bool(ep["is_success"])
                if not ep["is_success"]:
                    out[model]["fails"].append(height_cm)
    return {m: {"bins": [(edges_cm[k], edges_cm[k + 1], *v["counts"][k]) for k in sorted(v["counts"])],
                "tallest_fail_cm": max(v["fails"], default=None), "missing_logs": v["missing_logs"]}
            for m, v in out.items()}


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
        print(f"{model}: lifted {cells}; tallest object not lifted: {tallest}{skipped}")


if __name__ == "__main__":
    main()
