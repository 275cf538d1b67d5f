"""``python -m datasets_gen [generate flags]`` or ``python -m datasets_gen push ...``."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from lerobot_eam.envs.configuration import PandaGraspConfig


def default_hub_dir() -> str:
    from lerobot.utils.constants import HF_LEROBOT_HOME

    return str(HF_LEROBOT_HOME)


def _generate_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m datasets_gen",
        description="Record scripted-expert grasp demonstrations as a LeRobotDataset v3 "
        "(sub-command `push` publishes an existing one).",
    )
    p.add_argument("--repo-id", required=True, help="dataset id 'user/name'")
    p.add_argument("--hub-dir", default=None, help="local hub directory (dataset goes to <hub-dir>/<repo-id>; default $HF_LEROBOT_HOME)")
    p.add_argument("--root", default=None, help="explicit dataset directory (overrides --hub-dir)")
    p.add_argument("--num-locations", type=int, default=75, help="object placements")
    p.add_argument("--grasps-per-location", type=int, default=1, help="expert grasps (random grasp points) per placement")
    p.add_argument("--object", default="cube", choices=["cube", "rect"])
    p.add_argument("--rotation", default="none", choices=["none", "90", "random"])
    p.add_argument("--region", default="full", help="full | lower20 | left | right | box:x_min,x_max,y_min,y_max")
    p.add_argument("--distractors", type=int, default=0)
    p.add_argument("--image-size", type=int, default=64, help="side of the top image, px")
    p.add_argument("--fps", type=int, default=10, help="control rate, Hz")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--video", action=argparse.BooleanOptionalAction, default=False, help="store images as AV1 video (default: PNG frames)")
    p.add_argument("--wrist-camera", action=argparse.BooleanOptionalAction, default=False, help="also record an eye-in-hand image")
    p.add_argument("--resume", action="store_true", help="complete an existing dataset to the requested count")
    p.add_argument("--checkpoint-every", type=int, default=5, help="publish a finalized dataset every N episodes")
    p.add_argument("--no-progress", action="store_true")
    return p


def _push_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m datasets_gen push", description="Publish an existing dataset into a local hub dir.")
    p.add_argument("--root", required=True, help="existing dataset directory")
    p.add_argument("--hub-dir", required=True, help="local hub directory; the dataset goes to <hub-dir>/<repo-id>")
    p.add_argument("--repo-id", required=True)
    p.add_argument("--to-hub", action="store_true", help="also upload to the Hugging Face Hub (needs network)")
    p.add_argument("--overwrite", action="store_true")
    return p


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    from datasets_gen.generate import GenerationConfig, GenerationError, generate

    try:
        if argv and argv[0] == "push":
            from datasets_gen.push import push

            a = _push_parser().parse_args(argv[1:])
            push(a.root, a.hub_dir, a.repo_id, to_hub=a.to_hub, overwrite=a.overwrite)
            return 0
        if argv and argv[0] == "generate":
            argv = argv[1:]
        a = _generate_parser().parse_args(argv)
        root = a.root or os.path.join(a.hub_dir or default_hub_dir(), a.repo_id)
        env_cfg = PandaGraspConfig(
            object=a.object,
            rotation=a.rotation,
            region=a.region,
            distractors=a.distractors,
            image_size=a.image_size,
            fps=a.fps,
            wrist_camera=a.wrist_camera,
        )
        cfg = GenerationConfig(
            repo_id=a.repo_id,
            root=str(Path(root)),
            num_locations=a.num_locations,
            grasps_per_location=a.grasps_per_location,
            seed=a.seed,
            video=a.video,
            env=env_cfg,
            checkpoint_every=a.checkpoint_every,
        )
        record = generate(cfg, resume=a.resume, progress=not a.no_progress)
    except (GenerationError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as e:
        print(f"\n[datasets_gen] {e}", file=sys.stderr)
        return 130
    print(
        f"[datasets_gen] {len(record['episodes'])} episodes at {root} "
        f"({record['failed_attempts']} failed expert attempts dropped)"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
