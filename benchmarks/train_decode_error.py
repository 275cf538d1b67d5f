"""Train EAM in-process exactly as ``lerobot-train`` orders it, then report the decode error on the training images.

Same initialisation (``set_seed`` then ``make_policy``), data order (``EpisodeAwareSampler`` with
the seed), optimizer preset and gradient clipping as ``lerobot-train --policy.type=eam``, so a
training that fails there (e.g. one that learns no peak) fails here, faster: each episode's
frames share one home image and label, so the script trains on the frame-0 home image of the
episode LeRobot would have sampled. Prints the loss and training-batch decode error every
``--log-every`` steps, then the decode error (mm, base frame) of the trained map on every
episode's home image, and with ``--test-root`` also on every home image of another dataset
(e.g. the whole workspace, to measure how a model trained on one strip generalises off it;
``test_dx_mm_mean`` is the mean signed base-frame x error there, negative = towards the robot).

``--padding-mode`` takes one conv padding mode for the whole backbone, or ``depth + 1``
comma-separated modes, one per resolution level (0 = full resolution ... ``depth`` = the
bottleneck; a decoder block uses its level's mode), to find at which resolution a padding
mode matters. The per-level form rewrites the convs' ``padding_mode`` after construction
(eval's exported plain-conv copy inherits it); it exists only in this script.

Example (the sample_sizes training that learnt no peak with l1_mse: D4, seed 1002, replicate 2
of 75 rectangles, i.e. a dataset generated with ``--num-locations 75 --object rect --seed 2``)::

    python -m datasets_gen --repo-id t/rect75s2 --root outputs/rect75s2 --num-locations 75 --object rect --seed 2
    python benchmarks/train_decode_error.py --root outputs/rect75s2 --backbone D4 --seed 1002 --loss l1_mse
    python benchmarks/train_decode_error.py --root outputs/rect75s2 --backbone D4 --seed 1002 --loss peak_l1_mse

The rotation_grasp_vertical C8 training (75 vertical rectangles, seed 0) that learnt no peak, and
the same initialisation with another data order or a zero head (``--policy.head_init_std=0``)::

    python -m datasets_gen --repo-id t/v75 --root outputs/v75 --num-locations 75 --object rect --seed 0
    python benchmarks/train_decode_error.py --root outputs/v75 --backbone C8 --seed 1000 --loss peak_l1_mse
    python benchmarks/train_decode_error.py --root outputs/v75 --backbone C8 --seed 1000 --loss peak_l1_mse --sampler-seed 1001
    python benchmarks/train_decode_error.py --root outputs/v75 --backbone C8 --seed 1000 --loss peak_l1_mse --head-std 0

Translation test (trained on the lower 20 % strip, tested on the whole workspace; fixed yaw)::

    python -m datasets_gen --repo-id t/l20 --root outputs/l20 --object cube --region lower20 --num-locations 75 --seed 0
    python -m datasets_gen --repo-id t/full --root outputs/full --object cube --region full --num-locations 40 --seed 500
    python benchmarks/train_decode_error.py --root outputs/l20 --test-root outputs/full --backbone D4 \
        --seed 1000 --loss l1_mse --no-predict-yaw --padding-mode reflect
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch
from lerobot.datasets import EpisodeAwareSampler
from lerobot.datasets.lerobot_dataset import LeRobotDataset
from lerobot.policies import make_policy
from lerobot.utils.constants import ACTION
from lerobot.utils.random_utils import set_seed

import lerobot_eam  # noqa: F401  (registers `eam`)
from lerobot_eam.envs.features import HOME_DEPTH_KEY, HOME_IMAGE_KEY
from lerobot_eam.experiments.store import emit_record, machine_info, machine_kind
from lerobot_eam.policies.eam.configuration_eam import EAMConfig
from lerobot_eam.policies.eam.modeling_eam import NO_PEAK_DECODE_ERROR_MM, NO_PEAK_WINDOW_BATCHES


def home_images(root: str, depth: bool = False) -> tuple[LeRobotDataset, np.ndarray, dict[str, torch.Tensor], torch.Tensor]:
    """The dataset at ``root``, each frame's episode index, every episode's frame-0 home image (and
    with ``depth`` its home depth, metres) keyed as the policy reads them, and every episode's action."""
    ds = LeRobotDataset("eam/train_decode_error", root=root, **({"depth_output_unit": "m"} if depth else {}))
    eps = ds.meta.episodes
    episode_of_frame = np.zeros(ds.num_frames, dtype=np.int64)
    keys = [HOME_IMAGE_KEY, *([HOME_DEPTH_KEY] if depth else [])]
    images, actions = {k: [] for k in keys}, []
    for e, (first, last) in enumerate(zip(eps["dataset_from_index"], eps["dataset_to_index"], strict=True)):
        item = ds[first]
        for k in keys:
            images[k].append(item[k])
        actions.append(item[ACTION])  # x, y of every action frame = the grasp point (the EAM label)
        episode_of_frame[first:last] = e
    return ds, episode_of_frame, {k: torch.stack(v) for k, v in images.items()}, torch.stack(actions)


def set_level_padding(backbone: torch.nn.Module, modes: list[str]) -> None:
    """Give every conv of resolution level ``l`` (encoder ``l``, decoder of level ``l``, bottleneck = ``depth``) ``modes[l]``."""
    depth = backbone.depth
    if len(modes) != depth + 1:
        raise SystemExit(f"--padding-mode: give 1 or depth + 1 = {depth + 1} comma-separated modes, got {len(modes)}")
    blocks = [*zip(range(depth), backbone.encoders, strict=True), (depth, backbone.bottleneck),
              *zip(reversed(range(depth)), backbone.decoders, strict=True)]
    for level, block in blocks:
        for m in block.modules():
            if hasattr(m, "padding_mode"):
                m.padding_mode = modes[level]  # nn.Conv2d and the group convs both read it in forward / export


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--root", required=True, help="a datasets_gen dataset")
    ap.add_argument("--backbone", default="D4")
    ap.add_argument("--loss", help="--policy.loss (default: the policy's)")
    ap.add_argument("--seed", type=int, default=1002, help="lerobot-train --seed")
    ap.add_argument("--steps", type=int, default=400)
    ap.add_argument("--batch-size", type=int, default=16)
    ap.add_argument("--threads", type=int, default=1, help="torch threads (the experiments run 1 per job)")
    ap.add_argument("--log-every", type=int, default=50)
    ap.add_argument("--test-root", help="also report the decode error on this dataset's home images")
    ap.add_argument("--padding-mode", default="zeros",
                    help="conv padding (zeros, reflect, replicate, circular), or depth + 1 comma-separated modes, "
                         "one per level, full resolution first")
    ap.add_argument("--depth", type=int, default=3)
    ap.add_argument("--predict-yaw", action=argparse.BooleanOptionalAction, default=True,
                    help="--no-predict-yaw: the thesis' fixed-yaw head (one map), as the translation test trains")
    ap.add_argument("--antialias", action=argparse.BooleanOptionalAction, default=None,
                    help="--policy.antialias: the anti-aliased backbone (blur pooling, SiLU, low-passes); "
                         "default: the policy's (on for C8, C16, D8..., off for unet, C4, D4)")
    ap.add_argument("--map-type", help="--policy.map_type (default: the policy's)")
    ap.add_argument("--sigma-px", type=float, help="--policy.map_sigma_px (default: the policy's)")
    ap.add_argument("--subpixel", action=argparse.BooleanOptionalAction, default=None,
                    help="--policy.subpixel (default: the policy's)")
    ap.add_argument("--use-depth", action="store_true", help="--policy.use_depth=true (a --depth-camera dataset)")
    ap.add_argument("--json-out", help="append the final record as one JSON line to this file")
    ap.add_argument("--sampler-seed", type=int,
                    help="shuffle the episodes with this seed instead of --seed (same init, another data order)")
    ap.add_argument("--head-std", type=float,
                    help="--policy.head_init_std: std of the prior head's weights (default: the config's, 1e-3)")
    ap.add_argument("--dead-units", action="store_true",
                    help="also log the share of ReLU channels that are zero on the whole training batch "
                         "(dead units: a backbone that cannot carry the object's position to the head)")
    ap.add_argument("--save-maps", help="write the test (else training) home images, labels, decoded grasps and "
                                        "sigmoid maps to this .npz, for inspection")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    t0 = time.time()
    set_seed(args.seed)
    ds, episode_of_frame, images, actions = home_images(args.root, args.use_depth)
    eps = ds.meta.episodes
    modes = args.padding_mode.split(",")

    overrides = {"loss": args.loss, "antialias": args.antialias, "map_type": args.map_type,
                 "map_sigma_px": args.sigma_px, "subpixel": args.subpixel, "head_init_std": args.head_std}
    cfg = EAMConfig(device="cpu", backbone=args.backbone, push_to_hub=False, depth=args.depth,
                    padding_mode=modes[0], predict_yaw=args.predict_yaw, use_depth=args.use_depth,
                    **{k: v for k, v in overrides.items() if v is not None})
    policy = make_policy(cfg=cfg, ds_meta=ds.meta)
    if len(modes) > 1:
        set_level_padding(policy.backbone, modes)
    preset = cfg.get_optimizer_preset()
    opt = preset.build(policy.get_optim_params())
    sampler = EpisodeAwareSampler(eps["dataset_from_index"], eps["dataset_to_index"], episode_indices_to_use=ds.episodes,
                                  shuffle=True, seed=args.seed if args.sampler_seed is None else args.sampler_seed, absolute_to_relative_idx=ds.absolute_to_relative_idx)

    def batches():
        while True:
            order = list(sampler)
            for i in range(0, len(order), args.batch_size):
                yield episode_of_frame[order[i : i + args.batch_size]]

    dead: list[float] = []  # per ReLU call of the step: share of channels zero on every pixel of every image
    if args.dead_units:
        def count_dead(_module, _inputs, out):
            dead.append(float((out.detach().amax(dim=(0, 2, 3)) <= 0).float().mean()))

        for m in policy.backbone.modules():
            if isinstance(m, torch.nn.ReLU):
                m.register_forward_hook(count_dead)

    history = []
    policy.train()
    for step, e in zip(range(1, args.steps + 1), batches(), strict=False):
        loss, info = policy.forward({**{k: v[e] for k, v in images.items()}, ACTION: actions[e]})
        loss.backward()
        torch.nn.utils.clip_grad_norm_(policy.parameters(), preset.grad_clip_norm)
        opt.step()
        opt.zero_grad()
        history.append((float(loss.detach()), info["decode_error_mm"], float(np.mean(dead)) if dead else None))
        dead.clear()
        if step % args.log_every == 0 or step == args.steps:
            recent = history[-args.log_every :]
            dead_txt = f", dead ReLU channels {100 * np.mean([h[2] for h in recent]):.1f} %" if args.dead_units else ""
            print(f"step {step} loss {np.mean([h[0] for h in recent]):.4f} "
                  f"training-batch decode error {np.mean([h[1] for h in recent]):.1f} mm{dead_txt}", flush=True)
    policy.eval()

    def decode_errors(imgs: dict[str, torch.Tensor], acts: torch.Tensor, prefix: str) -> dict:
        with torch.no_grad():
            grasp = policy.decode(imgs)
        d_mm = (grasp[:, :2] - acts[:, :2]) * 1000
        err_mm = torch.linalg.vector_norm(d_mm, dim=-1)
        yaw = {}
        if args.predict_yaw:
            period = float(np.radians(cfg.grasp_yaw_period_deg))
            d_yaw = (grasp[:, 2] - acts[:, 3] + period / 2) % period - period / 2
            yaw = {f"{prefix}yaw_error_deg_median": round(float(d_yaw.abs().median()) * 180 / np.pi, 1)}
        return {**yaw, f"{prefix}decode_error_mm_mean": round(float(err_mm.mean()), 1),
                f"{prefix}decode_error_mm_median": round(float(err_mm.median()), 1),
                f"{prefix}dx_mm_mean": round(float(d_mm[:, 0].mean()), 1),
                f"{prefix}episodes_over_20mm": int((err_mm > 20).sum()), f"{prefix}episodes": len(err_mm)}

    window = history[-NO_PEAK_WINDOW_BATCHES:]
    record = {"machine": machine_kind(machine_info()), "root": args.root,
              "backbone": args.backbone, "seed": args.seed, "steps": args.steps, "padding_mode": args.padding_mode,
              "depth": args.depth, "predict_yaw": args.predict_yaw, "loss": cfg.loss, "map_type": cfg.map_type,
              "map_sigma_px": cfg.map_sigma_px, "subpixel": cfg.subpixel, "antialias": cfg.antialias,
              "use_depth": cfg.use_depth, "sampler_seed": args.sampler_seed, "head_std": cfg.head_init_std,
              "final_window_decode_error_mm": round(float(np.mean([h[1] for h in window])), 1),
              "plateaued": bool(np.mean([h[1] for h in window]) > NO_PEAK_DECODE_ERROR_MM),
              **decode_errors(images, actions, "")}
    if args.test_root:
        _, _, test_images, test_actions = home_images(args.test_root, args.use_depth)
        record.update(decode_errors(test_images, test_actions, "test_"))
    if args.save_maps:
        imgs, acts = (test_images, test_actions) if args.test_root else (images, actions)
        with torch.no_grad():
            maps = torch.sigmoid(policy.predict_map(imgs[HOME_IMAGE_KEY], imgs.get(HOME_DEPTH_KEY)))
            xy = policy.decode(imgs)[:, :2]
        np.savez_compressed(args.save_maps, images=imgs[HOME_IMAGE_KEY].numpy(), label_xy_m=acts[:, :2].numpy(), decoded_xy_m=xy.numpy(),
                            maps=maps.numpy())
    record["wall_s"] = round(time.time() - t0)
    emit_record(record, args.json_out)


if __name__ == "__main__":
    main()
