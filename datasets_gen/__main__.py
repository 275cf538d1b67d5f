"""``python -m datasets_gen [generate flags]``, or the sub-commands ``merge``, ``repair``, ``push``.

The generate flags are built from :class:`GenerationConfig`, the env fields of
:class:`PandaGraspConfig` listed in ``ENV_FLAGS`` and :class:`RunOptions`: each default is the
dataclass field's own.
"""

from __future__ import annotations

import argparse
import os
import sys
from dataclasses import dataclass, field
from pathlib import Path

from datasets_gen import options
from datasets_gen.config import GenerationConfig, GenerationError
from datasets_gen.options import cli
from lerobot_eam.envs.configuration import OBJECTS, ROTATIONS, PandaGraspConfig
from lerobot_eam.envs.tasks import TASKS

GENERATION_FLAGS = ("repo_id", "expert", "num_locations", "grasps_per_location", "seed", "video", "checkpoint_every")
# The env fields a dataset is generated with; the other PandaGraspConfig fields keep their defaults.
ENV_FLAGS = {
    "task": cli("grasp: pick and lift the red object; stack | place | pyramid: pick-and-place tasks (docs/env.md)",
                choices=TASKS),
    "object": cli("target shape", choices=OBJECTS),
    "object_height": cli("target height in metres (0.02-0.10) or 'random' (uniform 2-10 cm per episode); "
                         "default: the object's own 4 cm"),
    "size_jitter": cli("footprint jitter: cube side / rectangle length and width scaled by U[1-j, 1+j], j in [0, 0.4]"),
    "rotation": cli("target yaw at reset", choices=ROTATIONS),
    "region": cli("full | lower20 | left | right | box:x_min,x_max,y_min,y_max"),
    "distractors": cli("other shapes in the scene, 0-8"),
    "image_size": cli("side of the top image, px"),
    "fps": cli("control rate, Hz"),
    "live_camera": cli("record the live top image of every frame (observation.images.top, what ACT and other image "
                       "policies read); --no-live-camera records only the reset-time top_home view, all EAM reads, "
                       "and skips a render per step"),
    "wrist_camera": cli("also record an eye-in-hand image"),
    "depth_camera": cli("also record the top camera's depth as heights above the table top, metres"),
}


@dataclass
class RunOptions:
    """How a generation runs (none of it changes the dataset's content)."""

    hub_dir: str | None = field(
        default=None, metadata=cli("local hub directory (dataset goes to <hub-dir>/<repo-id>; default $HF_LEROBOT_HOME)")
    )
    root: str | None = field(default=None, metadata=cli("explicit dataset directory (overrides --hub-dir)"))
    resume: bool = field(default=False, metadata=cli("complete an existing dataset to the requested count", action="store_true"))
    workers: int = field(default=1, metadata=cli("generate in N processes and merge (same episodes as one process)"))
    shard: str | None = field(
        default=None, metadata=cli("generate only part i of N ('i/N', 0-based) into --root; combine the parts with `merge`")
    )
    no_progress: bool = field(default=False, metadata=cli("no progress bar", action="store_true"))


def default_hub_dir() -> str:
    from lerobot.utils.constants import HF_LEROBOT_HOME

    return str(HF_LEROBOT_HOME)


def _generate_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m datasets_gen",
        description="Record scripted-expert grasp demonstrations (--expert grasp) or the velocity baseline's straight "
        "approaches (--expert velocity) as a LeRobotDataset v3 "
        "(sub-commands: `merge` combines shards, `repair` rolls back a killed write, `push` publishes a dataset).",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    options.add_fields(p, GenerationConfig, GENERATION_FLAGS)
    options.add_fields(p, PandaGraspConfig, ENV_FLAGS, extra=ENV_FLAGS)
    options.add_fields(p, RunOptions, [f for f in RunOptions.__dataclass_fields__])
    return p


def _merge_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m datasets_gen merge",
        description="Merge datasets generated with --shard i/N (any order) into one, keeping the generation record and card.",
    )
    p.add_argument("--roots", nargs="+", required=True, help="the shard datasets")
    p.add_argument("--root", required=True, help="the merged dataset (must not exist)")
    return p


def _repair_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m datasets_gen repair",
        description="Roll back the episode a killed generator was writing (what every run does first; only files the "
        "generator writes are removed), then read every committed episode file and name those that do not load.",
    )
    p.add_argument("--root", required=True, help="the dataset")
    p.add_argument("--drop-unreadable", action="store_true",
                   help="drop the episodes whose files do not load, listing them (a --resume regenerates them)")
    return p


def _push_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m datasets_gen push", description="Publish an existing dataset into a local hub dir.")
    p.add_argument("--root", required=True, help="existing dataset directory")
    p.add_argument("--hub-dir", required=True, help="local hub directory; the dataset goes to <hub-dir>/<repo-id>")
    p.add_argument("--repo-id", required=True)
    p.add_argument("--to-hub", action="store_true", help="also upload to the Hugging Face Hub (needs network)")
    p.add_argument("--overwrite", action="store_true")
    return p


def _generate(argv: list[str]) -> tuple[dict, str]:
    from datasets_gen.generate import Shard, generate

    a = _generate_parser().parse_args(argv)
    run = RunOptions(**options.values(a, RunOptions, RunOptions.__dataclass_fields__))
    root = run.root or os.path.join(run.hub_dir or default_hub_dir(), a.repo_id)
    try:
        env_cfg = PandaGraspConfig(**options.values(a, PandaGraspConfig, ENV_FLAGS))
    except ValueError as e:
        raise GenerationError(options.name_flags(str(e), ENV_FLAGS)) from None
    cfg = GenerationConfig(root=str(Path(root)), env=env_cfg, **options.values(a, GenerationConfig, GENERATION_FLAGS))
    shard = Shard.parse(run.shard) if run.shard else None
    record = generate(cfg, resume=run.resume, progress=not run.no_progress, workers=run.workers, shard=shard)
    return record, root


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    try:
        if argv and argv[0] == "push":
            from datasets_gen.push import push

            a = _push_parser().parse_args(argv[1:])
            push(a.root, a.hub_dir, a.repo_id, to_hub=a.to_hub, overwrite=a.overwrite)
            return 0
        if argv and argv[0] == "merge":
            from datasets_gen.merge import merge

            a = _merge_parser().parse_args(argv[1:])
            record, root = merge(a.roots, a.root), a.root
        elif argv and argv[0] == "repair":
            from datasets_gen.root import repair

            a = _repair_parser().parse_args(argv[1:])
            record, report = repair(a.root, drop_unreadable=a.drop_unreadable)
            root = a.root
            for line in report:
                print(f"[datasets_gen] {line}")
        else:
            record, root = _generate(argv[1:] if argv and argv[0] == "generate" else argv)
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
