"""What does a velocity-baseline (CNN-LSTM) training step cost, and what would each reduced protocol take?

Trains ``lerobot-train --policy.type=cnn_lstm`` for ``--steps`` steps at batch ``--batch-size`` for every
(encoder, ``n_obs_steps``) pair on a small velocity dataset, reads LeRobot's own per-interval timings
(``updt_s`` forward + backward + step, ``data_s`` loading) from each log, skipping the first interval
(start-up), and prints seconds per step, the ratio against the first ``--n-obs-steps`` value (the
baseline, measured in the same run) and, for each cell of ``--cells`` (``name=episodes``), the wall
time of ``--epochs`` epochs: ``ceil(frames * epochs / batch) * s_per_step`` with the dataset's mean
frames per episode. One training at a time with ``--threads`` torch threads; other jobs on the
machine slow it, so read the ratios before the absolute figures.

Example (15 velocity demonstrations of cubes; the chapter-6 cells)::

    python -m datasets_gen --repo-id t/vel5 --root e2/vel5 --num-locations 5 --grasps-per-location 3 \\
        --expert velocity --object cube --rotation none --seed 0
    python benchmarks/velocity_train_cost.py --root e2/vel5 --encoders cnn C8 --n-obs-steps 8 4 \\
        --cells vel25=75 vel50=150 vel75=225 vel_rot200=800 vel_left75=225 --json-out e2/cost.jsonl
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from lerobot_eam.experiments.store import emit_record, machine_info, machine_kind

TIMING = re.compile(r"step:(\d+) .*?updt_s:([0-9.]+) data_s:([0-9.]+)")


def step_seconds(log: str) -> tuple[float, float]:
    """Mean (updt_s, data_s) over the logged intervals after the first."""
    rows = [(int(s), float(u), float(d)) for s, u, d in TIMING.findall(log)]
    if len(rows) < 2:
        raise SystemExit(f"lerobot-train logged {len(rows)} timing interval(s); raise --steps to at least 3 x --log-every")
    rows = rows[1:]
    return sum(r[1] for r in rows) / len(rows), sum(r[2] for r in rows) / len(rows)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--root", required=True, help="a velocity datasets_gen dataset (--expert velocity)")
    ap.add_argument("--encoders", nargs="+", default=["cnn", "C8"])
    ap.add_argument("--n-obs-steps", nargs="+", type=int, default=[8, 4], help="the first is the baseline")
    ap.add_argument("--steps", type=int, default=40)
    ap.add_argument("--log-every", type=int, default=10)
    ap.add_argument("--batch-size", type=int, default=32)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--epochs", type=int, default=20, help="epochs of the estimated trainings (thesis: 20)")
    ap.add_argument("--cells", nargs="*", default=[], help="name=episodes of the trainings to estimate")
    ap.add_argument("--json-out", help="append one JSON line per (encoder, n_obs_steps)")
    args = ap.parse_args()
    info = json.loads((Path(args.root) / "meta" / "info.json").read_text())
    frames_per_episode = info["total_frames"] / info["total_episodes"]
    cells = {c.split("=")[0]: int(c.split("=")[1]) for c in args.cells}
    env = {**os.environ, "OMP_NUM_THREADS": str(args.threads), "MKL_NUM_THREADS": str(args.threads), "HF_HUB_OFFLINE": "1"}
    train = Path(sys.executable).with_name("lerobot-train")
    baseline: dict[str, float] = {}
    for encoder in args.encoders:
        for n_obs in args.n_obs_steps:
            with tempfile.TemporaryDirectory() as tmp:
                cmd = [str(train), "--policy.type=cnn_lstm", f"--policy.encoder={encoder}", f"--policy.n_obs_steps={n_obs}",
                       f"--dataset.repo_id=bench/{Path(args.root).name}", f"--dataset.root={args.root}",
                       f"--output_dir={tmp}/out", f"--steps={args.steps}", f"--batch_size={args.batch_size}",
                       f"--save_freq={args.steps}", f"--log_freq={args.log_every}", "--num_workers=0", "--seed=1000",
                       "--policy.device=cpu", "--policy.push_to_hub=false", "--wandb.enable=false"]
                t0 = time.perf_counter()
                done = subprocess.run(cmd, env=env, capture_output=True, text=True)
                wall = time.perf_counter() - t0
            if done.returncode:
                sys.stderr.write(done.stdout[-3000:] + done.stderr[-3000:])
                raise SystemExit(f"lerobot-train failed for encoder {encoder}, n_obs_steps {n_obs} (exit {done.returncode})")
            updt, data = step_seconds(done.stdout + done.stderr)
            per_step = updt + data
            baseline.setdefault(encoder, per_step)
            row = {"machine": machine_kind(machine_info()), "encoder": encoder, "n_obs_steps": n_obs,
                   "batch_size": args.batch_size, "threads": args.threads, "steps": args.steps,
                   "updt_s": round(updt, 3), "data_s": round(data, 3), "s_per_step": round(per_step, 3),
                   "ratio_to_baseline": round(per_step / baseline[encoder], 2), "wall_s": round(wall, 1),
                   "estimates_h": {name: round(math.ceil(eps * frames_per_episode * args.epochs / args.batch_size)
                                               * per_step / 3600, 2) for name, eps in cells.items()}}
            emit_record(row, args.json_out)


if __name__ == "__main__":
    main()
