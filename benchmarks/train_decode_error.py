"""Train EAM in-process exactly as ``lerobot-train`` orders it, then report the decode error on the training images.

Same initialisation (``set_seed`` then ``make_policy``), data order (``EpisodeAwareSampler`` with
the seed), optimizer preset and gradient clipping as ``lerobot-train --policy.type=eam``, so a
training that fails there (e.g. one that learns no peak) fails here, faster: each episode's
frames share one home image and label, so the script trains on the frame-0 home image of the
episode LeRobot would have sampled. Prints the loss and training-batch decode error every
``--log-every`` steps, then the decode error (mm, base frame) of the trained map on every
episode's home image.

Example (the sample_sizes training that learnt no peak with l1_mse: D4, seed 1002, replicate 2
of 75 rectangles, i.e. a dataset generated with ``--num-locations 75 --object rect --seed 2``)::

    python -m datasets_gen --repo-id t/rect75s2 --root outputs/rect75s2 --num-locations 75 --object rect --seed 2
    python benchmarks/train_decode_error.py --root outputs/rect75s2 --backbone D4 --seed 1002 --loss l1_mse
    python benchmarks/train_decode_error.py --root outputs/rect75s2 --backbone D4 --seed 1002 --loss peak_l1_mse
"""

from __future__ import annotations

import argparse
import json
import platform
import time

import numpy as np
import torch
from lerobot.datasets import EpisodeAwareSampler
from lerobot.datasets.lerobot_dataset import LeRobotDataset
from lerobot.policies import make_policy
from lerobot.utils.constants import ACTION
from lerobot.utils.random_utils import set_seed

import lerobot_eam  # noqa: F401  (registers `eam`)
from lerobot_eam.envs.configuration import HOME_IMAGE_KEY
from lerobot_eam.policies.eam.configuration_eam import EAMConfig


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--root", required=True, help="a datasets_gen dataset")
    ap.add_argument("--backbone", default="D4")
    ap.add_argument("--loss", default="l1_mse")
    ap.add_argument("--seed", type=int, default=1002, help="lerobot-train --seed")
    ap.add_argument("--steps", type=int, default=400)
    ap.add_argument("--batch-size", type=int, default=16)
    ap.add_argument("--threads", type=int, default=1, help="torch threads (the experiments run 1 per job)")
    ap.add_argument("--log-every", type=int, default=50)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    t0 = time.time()
    set_seed(args.seed)
    ds = LeRobotDataset("eam/train_decode_error", root=args.root)
    eps = ds.meta.episodes
    starts, ends = list(eps["dataset_from_index"]), list(eps["dataset_to_index"])
    episode_of_frame = np.zeros(ds.num_frames, dtype=np.int64)
    images, actions = [], []
    for e, (first, last) in enumerate(zip(starts, ends, strict=True)):
        item = ds[first]
        images.append(item[HOME_IMAGE_KEY])
        actions.append(item[ACTION])  # x, y of every action frame = the grasp point (the EAM label)
        episode_of_frame[first:last] = e
    images, actions = torch.stack(images), torch.stack(actions)

    cfg = EAMConfig(device="cpu", backbone=args.backbone, loss=args.loss, push_to_hub=False)
    policy = make_policy(cfg=cfg, ds_meta=ds.meta)
    preset = cfg.get_optimizer_preset()
    opt = preset.build(policy.get_optim_params())
    sampler = EpisodeAwareSampler(eps["dataset_from_index"], eps["dataset_to_index"], episode_indices_to_use=ds.episodes,
                                  shuffle=True, seed=args.seed, absolute_to_relative_idx=ds.absolute_to_relative_idx)

    def batches():
        while True:
            order = list(sampler)
            for i in range(0, len(order), args.batch_size):
                yield episode_of_frame[order[i : i + args.batch_size]]

    history = []
    policy.train()
    for step, e in zip(range(1, args.steps + 1), batches(), strict=False):
        loss, info = policy.forward({HOME_IMAGE_KEY: images[e], ACTION: actions[e]})
        loss.backward()
        torch.nn.utils.clip_grad_norm_(policy.parameters(), preset.grad_clip_norm)
        opt.step()
        opt.zero_grad()
        history.append((float(loss.detach()), info["decode_error_mm"]))
        if step % args.log_every == 0 or step == args.steps:
            recent = history[-args.log_every :]
            print(f"step {step} loss {np.mean([h[0] for h in recent]):.4f} "
                  f"training-batch decode error {np.mean([h[1] for h in recent]):.1f} mm", flush=True)
    policy.eval()
    with torch.no_grad():
        xy = policy.decode({HOME_IMAGE_KEY: images})
    err_mm = torch.linalg.vector_norm(xy - actions[:, :2], dim=-1) * 1000
    print(json.dumps({
        "machine": platform.node(), "backbone": args.backbone, "loss": args.loss, "seed": args.seed, "steps": args.steps,
        "decode_error_mm_mean": round(float(err_mm.mean()), 1), "decode_error_mm_median": round(float(err_mm.median()), 1),
        "episodes_over_20mm": int((err_mm > 20).sum()), "episodes": len(err_mm), "wall_s": round(time.time() - t0),
    }))


if __name__ == "__main__":
    main()
