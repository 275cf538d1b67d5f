"""Which grasp-height decoding a depth policy should use: the depth top at the peak or a learned channel.

    python benchmarks/bench_height_decoding.py CHECKPOINT [--episodes 50] [--seed 5000]

``CHECKPOINT`` is a ``pretrained_model/`` directory of an EAM policy trained with
``--policy.use_depth=true``. With ``--policy.height_source=learned`` its backbone has the learned
height channel, and its map gives the pixel at which both decodings are read, so they are compared
on the same pixels; with the default ``depth`` source only the depth decoding is reported. On ``--episodes`` fresh env resets (seeds ``--seed`` + i, the checkpoint's own
env: the generation record of its training dataset, read from ``train_config.json``) it prints,
against the object's grasp height (``env.grasp_height_now()``, the expert's), the median and 90th
percentile of |error| (mm) of

* ``depth``: :func:`lerobot_eam.policies.eam.decode.grasp_height_from_top` of the depth image at the peak pixel
  (nothing learned: the expert's rule applied to the height the camera measures there), and
* ``learned``: the backbone's height channel at the peak pixel,

and how often the peak pixel lies on the object's top (depth above 1 cm: where the depth rule can
be right at all). The ``@centre`` rows read both at the object's centre pixel instead: the height
decoding alone, as if the map were exact.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402
import torch  # noqa: E402
from tqdm import tqdm  # noqa: E402

from lerobot_eam.envs.configuration import recorded_env_config  # noqa: E402
from lerobot_eam.envs.features import HOME_CAMERA, HOME_DEPTH_CAMERA  # noqa: E402
from lerobot_eam.envs.panda_grasp import PandaGraspEnv  # noqa: E402
from lerobot_eam.policies.eam.decode import decode_height, peak_cells  # noqa: E402
from lerobot_eam.policies.eam.modeling_eam import EAMPolicy  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("checkpoint", type=Path)
    ap.add_argument("--episodes", type=int, default=50)
    ap.add_argument("--seed", type=int, default=5000)
    args = ap.parse_args()

    policy = EAMPolicy.from_pretrained(args.checkpoint).eval()
    if not policy.config.use_depth:
        raise SystemExit(f"{args.checkpoint} reads no depth: train with --policy.use_depth=true")
    dataset_root = json.loads((args.checkpoint / "train_config.json").read_text())["dataset"]["root"]
    env_cfg = recorded_env_config(dataset_root)
    if env_cfg is None or not env_cfg.depth_camera:
        raise SystemExit(f"the training dataset {dataset_root} records no env with depth_camera")
    env = PandaGraspEnv(env_cfg.to_dict() | {"live_camera": False})
    sources = ["depth", *(["learned"] if policy.learns_height else [])]
    errors: dict[str, list[float]] = {f"{s}{at}": [] for at in ("", "@centre") for s in sources}
    on_top, xy_errors_mm = 0, []
    for i in tqdm(range(args.episodes), desc="episodes"):
        obs, info = env.reset(seed=args.seed + i)
        image = torch.from_numpy(obs["pixels"][HOME_CAMERA]).permute(2, 0, 1)[None].float() / 255
        depth = torch.from_numpy(obs["depth"][HOME_DEPTH_CAMERA]).permute(2, 0, 1)[None]
        with torch.no_grad():
            logits, height = policy.predict_outputs(image, depth)
        _, rows, cols = peak_cells(logits)
        truth = env.grasp_height_now()
        decoded_xy = policy.workspace.pixel_to_world(float(rows[0]), float(cols[0]))
        xy_errors_mm.append(1000 * float(np.hypot(*(np.asarray(decoded_xy) - info["target_pose"][:2]))))
        on_top += int(float(depth[0, 0, rows[0], cols[0]]) > 0.01)
        centre = [torch.as_tensor([v]) for v in policy.workspace.pixel_index(*info["target_pose"][:2])]
        for source in sources:
            for at, (r, c) in (("", (rows, cols)), ("@centre", centre)):
                z = float(decode_height(source, r, c, depth_m=depth, height_map=height)[0])
                errors[f"{source}{at}"].append(abs(z - truth) * 1000)
    print(f"{args.episodes} episodes, env {env_cfg.object} object_height={env_cfg.object_height} "
          f"size_jitter={env_cfg.size_jitter}; peak pixel on the object's top in {on_top}, "
          f"its distance to the object's centre median {np.median(xy_errors_mm):.1f} mm")
    for source, errs in errors.items():
        e = np.asarray(errs)
        print(f"  {source:15s} |height error| median {np.median(e):.2f} mm, p90 {np.percentile(e, 90):.2f} mm, "
              f"max {e.max():.2f} mm, <= 5 mm in {int((e <= 5).sum())}/{len(e)}")


if __name__ == "__main__":
    main()
