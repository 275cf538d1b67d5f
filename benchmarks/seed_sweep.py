"""Does a training recipe learn on every seed? Many in-process EAM trainings, one table.

Runs ``benchmarks/train_decode_error.py`` (``lerobot-train``'s initialisation, data order, optimizer
and gradient clipping, in-process) for every (recipe, dataset, backbone, seed) cell, ``--jobs``
at a time with one torch thread each, and appends each record to ``--out`` (JSON lines). A re-run
skips the cells already there, so the sweep can be stopped and resumed. Then prints, per recipe,
dataset and backbone: the trainings that plateaued (final decode error over the last 50 training
batches above the policy's no-peak warning threshold), and the held-out decode error (``--test-root``)
pooled over seeds.

Recipes (``--recipes``): ``default`` is the policy's defaults; ``peak_l1_mse`` is the sigmoid map
regressed with the peak-weighted L1 + MSE on the thesis' gradient target, integer-pixel decoding.

Example (10 and 75 locations of randomly rotated rectangles, a held-out set of 40)::

    python -m datasets_gen --repo-id t/r10 --root sweep/r10 --num-locations 10 --object rect --rotation random --seed 71010
    python -m datasets_gen --repo-id t/r75 --root sweep/r75 --num-locations 75 --object rect --rotation random --seed 71075
    python -m datasets_gen --repo-id t/rtest --root sweep/rtest --num-locations 40 --object rect --rotation random --seed 71100
    python benchmarks/seed_sweep.py --roots sweep/r10 sweep/r75 --test-root sweep/rtest \\
        --backbones unet C8 D4 --seeds 1000-1007 --jobs 2 --out sweep/default.jsonl
"""

from __future__ import annotations

import argparse
import concurrent.futures
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

SCRIPT = Path(__file__).with_name("train_decode_error.py")
RECIPES = {
    "default": [],
    "peak_l1_mse": ["--loss", "peak_l1_mse", "--map-type", "gradient", "--no-subpixel"],
}


def seed_range(text: str) -> list[int]:
    """``"1000-1007"`` -> [1000, ..., 1007]; ``"1000,1003"`` -> [1000, 1003]."""
    out: list[int] = []
    for part in text.split(","):
        lo, _, hi = part.partition("-")
        out += list(range(int(lo), int(hi or lo) + 1))
    return out


def cell_key(recipe: str, root: str, backbone: str, seed: int) -> str:
    return f"{recipe}|{Path(root).name}|{backbone}|{seed}"


def run_cell(recipe: str, root: str, backbone: str, seed: int, args: argparse.Namespace) -> dict:
    cmd = [sys.executable, str(SCRIPT), "--root", root, "--backbone", backbone, "--seed", str(seed),
           "--steps", str(args.steps), "--threads", "1", "--log-every", str(args.steps), *RECIPES[recipe]]
    if args.test_root:
        cmd += ["--test-root", args.test_root]
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env)
    if proc.returncode != 0:
        raise RuntimeError(f"{cell_key(recipe, root, backbone, seed)} failed:\n{proc.stderr[-2000:]}")
    record = json.loads(proc.stdout.strip().splitlines()[-1])
    return {"cell": cell_key(recipe, root, backbone, seed), "recipe": recipe, "dataset": Path(root).name, **record}


def summarise(records: list[dict]) -> str:
    groups: dict[tuple, list[dict]] = {}
    for r in records:
        groups.setdefault((r["recipe"], r["dataset"], r["backbone"]), []).append(r)
    has_test = any("test_decode_error_mm_median" in r for r in records)
    head = "| recipe | dataset | backbone | trainings | plateaued | worst final-window decode error mm |"
    head += " held-out decode error mm, median of seeds (worst seed) | held-out yaw error deg, median |" if has_test else ""
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for (recipe, ds, bb), rs in sorted(groups.items()):
        row = (f"| {recipe} | {ds} | {bb} | {len(rs)} | {sum(r['plateaued'] for r in rs)} | "
               f"{max(r['final_window_decode_error_mm'] for r in rs):.1f} |")
        if has_test:
            med = [r["test_decode_error_mm_median"] for r in rs]
            yaw = [r.get("test_yaw_error_deg_median", float("nan")) for r in rs]
            row += f" {np.median(med):.1f} ({max(med):.1f}) | {np.median(yaw):.1f} |"
        lines.append(row)
    return "\n".join(lines)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--roots", nargs="+", required=True, help="datasets_gen datasets to train on")
    ap.add_argument("--test-root", help="held-out dataset: decode error of every trained map on its home images")
    ap.add_argument("--backbones", nargs="+", default=["unet", "C8", "D4"])
    ap.add_argument("--seeds", type=seed_range, default=seed_range("1000-1007"), help="e.g. 1000-1007 or 1001,1002")
    ap.add_argument("--recipes", nargs="+", default=["default"], choices=sorted(RECIPES))
    ap.add_argument("--steps", type=int, default=400, help="training steps of batch 16 (the shipped configs' 400)")
    ap.add_argument("--jobs", type=int, default=max(1, os.cpu_count() or 1))
    ap.add_argument("--out", required=True, help="JSON-lines file of records; cells already in it are skipped")
    ap.add_argument("--report-only", action="store_true", help="print the table of the records in --out, run nothing")
    args = ap.parse_args()
    out = Path(args.out)
    done = [json.loads(line) for line in out.read_text().splitlines() if line.strip()] if out.exists() else []
    have = {r["cell"] for r in done}
    # Seed-major order: a sweep stopped early still covers every recipe, dataset and backbone.
    todo = [(rc, root, bb, s) for s in args.seeds for rc in args.recipes for root in args.roots for bb in args.backbones
            if cell_key(rc, root, bb, s) not in have]
    print(f"[seed_sweep] {len(have)} cells done, {len(todo)} to run with {args.jobs} jobs", flush=True)
    if args.report_only:
        print(summarise(done))
        return 0
    failed = 0
    with concurrent.futures.ProcessPoolExecutor(args.jobs) as pool:
        futures = {pool.submit(run_cell, *cell, args): cell for cell in todo}
        for i, fut in enumerate(concurrent.futures.as_completed(futures), 1):
            try:
                rec = fut.result()
            except RuntimeError as e:
                failed += 1
                print(f"[seed_sweep] {e}", file=sys.stderr, flush=True)
                continue
            with out.open("a") as f:
                f.write(json.dumps(rec) + "\n")
            done.append(rec)
            print(f"[seed_sweep] {i}/{len(todo)} {rec['cell']}: final-window decode error "
                  f"{rec['final_window_decode_error_mm']} mm{' PLATEAU' if rec['plateaued'] else ''} ({rec['wall_s']} s)",
                  flush=True)
    print(summarise(done))
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
