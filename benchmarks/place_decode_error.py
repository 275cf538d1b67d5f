"""How far a pick-and-place EAM's place lands from the expert's, given the expert's pick.

For each primitive of each episode of task datasets (``python -m datasets_gen --task ...``), decodes
the place from the primitive's first ``top_home`` image conditioned on the expert's own pick
(``grasp_target``; what training feeds the place map) and compares it with the expert's
``place_target``: the xy distance (mm) and the yaw difference modulo the held object's symmetry
(``--yaw-period-deg``: 90 for cubes, 180 for the rectangle), per primitive (``primitive_index``; the
pyramid has three; its first place may take either base slot, and is compared with the one the expert
took). Run it on the training dataset (fit) and on a held-out one (generalisation)::

    python benchmarks/place_decode_error.py --policy outputs/train/stack_c8/checkpoints/last/pretrained_model \\
        --roots outputs/pick_place/stack outputs/pick_place/stack_test --yaw-period-deg 90
"""

from __future__ import annotations

import argparse
import math

import numpy as np
import torch


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--policy", required=True, help="a pick-and-place EAM pretrained_model directory")
    ap.add_argument("--roots", nargs="+", required=True, help="pick-and-place dataset roots")
    ap.add_argument("--yaw-period-deg", type=float, default=90.0, help="the held object's yaw symmetry (cube 90, rectangle 180)")
    args = ap.parse_args(argv)

    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from lerobot_eam.envs.features import GRASP_TARGET_KEY, HOME_IMAGE_KEY, PLACE_TARGET_KEY, PRIMITIVE_INDEX_KEY
    from lerobot_eam.policies.eam.modeling_eam import EAMPolicy

    policy = EAMPolicy.from_pretrained(args.policy)
    policy.eval()
    period = math.radians(args.yaw_period_deg)
    for root in args.roots:
        ds = LeRobotDataset("local/pick_place", root=root)
        primitive = np.asarray(ds.hf_dataset[PRIMITIVE_INDEX_KEY]).reshape(-1)
        errors: dict[int, list[tuple[float, float]]] = {}
        for e in range(ds.num_episodes):
            lo, hi = int(ds.meta.episodes[e]["dataset_from_index"]), int(ds.meta.episodes[e]["dataset_to_index"])
            for k in np.unique(primitive[lo:hi]):
                item = ds[lo + int(np.argmax(primitive[lo:hi] == k))]  # the primitive's first frame
                with torch.no_grad():
                    place = policy.decode_place({HOME_IMAGE_KEY: item[HOME_IMAGE_KEY][None]}, item[GRASP_TARGET_KEY][None].float())[0]
                truth = item[PLACE_TARGET_KEY].float()
                d = (float(place[3] - truth[3]) + period / 2) % period - period / 2
                errors.setdefault(int(k), []).append((1000 * float(torch.linalg.vector_norm(place[:2] - truth[:2])), abs(math.degrees(d))))
        for k, pairs in sorted(errors.items()):
            xy, yaw = np.array(pairs).T
            print(f"{root}: primitive {k}: {len(xy)} episodes; place xy error mm median {np.median(xy):.1f} (max {xy.max():.1f}); "
                  f"yaw error deg median {np.median(yaw):.1f} (max {yaw.max():.1f}); "
                  f"within 15 mm and 10 deg: {int(np.sum((xy <= 15) & (yaw <= 10)))}/{len(xy)}"
                  + (f"; beyond 15 mm: {int(np.sum(xy > 15))}, {xy[xy > 15].min():.1f}-{xy.max():.1f} mm" if (xy > 15).any() else ""))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
