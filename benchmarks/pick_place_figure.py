"""The pick and place maps of one pick-and-place primitive, with the decoded poses drawn.

Loads a trained pick-and-place EAM checkpoint and one episode's first frame of a task dataset
(``python -m datasets_gen --task ...``), decodes the pick from its ``top_home`` image and the place
given that pick, and writes :func:`lerobot_eam.viz.save_pick_place_overlay`'s figure, printing the
decoded and the expert's poses. Example (the README's figure)::

    python benchmarks/pick_place_figure.py --policy outputs/train/stack_c8/checkpoints/last/pretrained_model \\
        --root outputs/pick_place/stack_test --episode 0 --out docs/pick_place_stack.png
"""

from __future__ import annotations

import argparse
import math

import torch


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--policy", required=True, help="a pick-and-place EAM pretrained_model directory")
    ap.add_argument("--root", required=True, help="a pick-and-place dataset root (python -m datasets_gen --task ...)")
    ap.add_argument("--episode", type=int, default=0)
    ap.add_argument("--out", required=True, help="the PNG to write")
    args = ap.parse_args(argv)

    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from lerobot_eam.envs.features import GRASP_TARGET_KEY, HOME_IMAGE_KEY, PLACE_TARGET_KEY
    from lerobot_eam.policies.eam.modeling_eam import EAMPolicy
    from lerobot_eam.viz import save_pick_place_overlay

    policy = EAMPolicy.from_pretrained(args.policy)
    if not policy.config.pick_place:
        raise SystemExit(f"error: {args.policy} is a grasp-only policy: pass a checkpoint trained with --policy.pick_place=true")
    policy.eval()
    ds = LeRobotDataset("local/pick_place", root=args.root)
    item = ds[int(ds.meta.episodes[args.episode]["dataset_from_index"])]
    image = item[HOME_IMAGE_KEY][None]
    with torch.no_grad():
        pick_logits, _ = policy.predict_outputs(image)
        pick = policy.decode_pose({HOME_IMAGE_KEY: image})
        place_logits, _ = policy.predict_place(image, pick)
        place = policy.decode_place({HOME_IMAGE_KEY: image}, pick)
    path = save_pick_place_overlay(args.out, image[0], pick_logits[0], place_logits[0], policy.workspace, pick[0], place[0],
                                   title=f"episode {args.episode}: pick (cyan), place given the pick (magenta)")

    def fmt(v) -> str:
        return f"x {v[0]:.3f} m, y {v[1]:.3f} m, z {v[2]:.3f} m, yaw {math.degrees(v[3]):.1f} deg"

    print(f"pick:  decoded {fmt(pick[0].tolist())}; expert {fmt(item[GRASP_TARGET_KEY].tolist())}")
    print(f"place: decoded {fmt(place[0].tolist())}; expert {fmt(item[PLACE_TARGET_KEY].tolist())}")
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
