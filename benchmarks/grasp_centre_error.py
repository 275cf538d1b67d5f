"""Where do trained EAM policies put the grasp on held-out objects, with and without decode smoothing?

For each checkpoint, decodes every episode's home image (and depth) of a held-out ``datasets_gen``
dataset and measures the decoded grasp (x, y) against the object's centre (the generation record's
``target_pose``), split into the object's long axis ("along") and across it, for each
``--sigmas`` value of ``--policy.decode_smoothing_px``; also the decode's time per batch of one.
The expert grasps anywhere in the middle of the grasp region, so the labels themselves spread
along a rectangle; the centre is what a grasp should aim for.

Example (the height experiment's data: 75 locations of random heights and sizes; 40 held out)::

    python -m datasets_gen --repo-id t/htest --root sweep/htest --num-locations 40 --object rect \\
        --rotation random --object-height random --size-jitter 0.3 --depth-camera --no-live-camera --seed 73100
    python benchmarks/grasp_centre_error.py --root sweep/htest --sigmas 0 1 1.5 2 3 \\
        --checkpoints results/_shared/train/eam-C8_rect_n75_s0_*/checkpoints/last/pretrained_model
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch
from train_decode_error import home_images

import lerobot_eam  # noqa: F401  (registers `eam`)
from lerobot_eam.experiments.store import emit_record, machine_info, machine_kind
from lerobot_eam.policies.eam.modeling_eam import EAMPolicy


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--root", required=True, help="held-out datasets_gen dataset (its record holds each object's pose)")
    ap.add_argument("--checkpoints", nargs="+", required=True, help="pretrained_model directories")
    ap.add_argument("--sigmas", nargs="+", type=float, default=[0.0, 1.0, 2.0], help="decode_smoothing_px values, px")
    ap.add_argument("--json-out", help="append one JSON line per (checkpoint, sigma)")
    args = ap.parse_args()
    torch.set_num_threads(1)
    record = json.loads((Path(args.root) / "meta" / "eam_generation.json").read_text())
    pose = np.array([e["target_pose"] for e in record["episodes"]])  # x_m, y_m, yaw_rad of each object
    for ckpt in args.checkpoints:
        policy = EAMPolicy.from_pretrained(ckpt)
        policy.eval()
        _, _, images, _ = home_images(args.root, policy.config.use_depth)
        for sigma in args.sigmas:
            policy.config.decode_smoothing_px = sigma
            with torch.no_grad():
                xy = policy.decode_pose(images)[:, :2].double().numpy()
                one = {k: v[:1] for k, v in images.items()}
                t0 = time.perf_counter()
                for _ in range(20):
                    policy.decode_pose(one)
                ms = (time.perf_counter() - t0) / 20 * 1000
            d = xy - pose[:, :2]
            c, s = np.cos(pose[:, 2]), np.sin(pose[:, 2])
            along, across = d[:, 0] * c + d[:, 1] * s, -d[:, 0] * s + d[:, 1] * c
            row = {"machine": machine_kind(machine_info()), "checkpoint": ckpt, "root": args.root,
                   "decode_smoothing_px": sigma, "episodes": len(d),
                   "centre_error_mm_median": round(float(np.median(np.hypot(*d.T))) * 1000, 1),
                   "along_mm_median_abs": round(float(np.median(np.abs(along))) * 1000, 1),
                   "across_mm_median_abs": round(float(np.median(np.abs(across))) * 1000, 1),
                   "decode_ms_batch1": round(ms, 1)}
            emit_record(row, args.json_out)


if __name__ == "__main__":
    main()
