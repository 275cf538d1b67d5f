"""``python -m datasets_gen [generate flags]``, or the sub-commands ``merge``, ``repair``, ``push``, ``label``.

The generate flags are built from :class:`GenerationConfig`, the env fields of
:class:`PandaGraspConfig` listed in ``ENV_FLAGS`` and :class:`RunOptions`: each default is the
dataclass field's own.
"""

from __future__ import annotations

import argparse
import os
import re
import sys
from dataclasses import dataclass, field
from pathlib import Path

from datasets_gen import options
from datasets_gen.config import GenerationConfig, GenerationError
from datasets_gen.options import cli
from lerobot_eam.envs.configuration import OBJECTS, ROTATIONS, PandaGraspConfig
from lerobot_eam.envs.perspective import CAMERAS
from lerobot_eam.envs.tasks import TASKS

GENERATION_FLAGS = ("repo_id", "expert", "record", "num_locations", "grasps_per_location", "grasp_fraction", "seed", "video", "checkpoint_every")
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
    "depth_camera": cli("also record the top camera's depth, metres: heights above the table top from the "
                        "orthographic camera, z-depth (along the optical axis) from the perspective one"),
    # The perspective top camera (docs/camera.md); refused with the orthographic one. At their
    # defaults they stay out of the generation identity, so orthographic datasets keep theirs.
    "camera": cli("top camera: orthographic (straight down, the image is the workspace; the published experiments) "
                  "or perspective (a posed pinhole camera, --camera-* below)", choices=CAMERAS),
    "camera_x_m": cli("perspective camera centre x, base frame, m"),
    "camera_y_m": cli("perspective camera centre y, base frame, m"),
    "camera_z_m": cli("perspective camera centre z (height above the table top), m"),
    "camera_tilt_deg": cli("optical axis' angle from straight down, deg"),
    "camera_pan_deg": cli("optical axis' heading on the table, base-frame yaw, deg (the image's up points that way)"),
    "camera_fov_deg": cli("vertical (= horizontal) field of view, deg"),
    "camera_k1": cli("radial lens distortion k1 (OpenCV, normalised coordinates)"),
    "camera_k2": cli("radial lens distortion k2 (OpenCV, normalised coordinates)"),
    "camera_jitter_m": cli("per-episode camera position jitter: each coordinate moves by U[-j, j] m"),
    "camera_jitter_deg": cli("per-episode camera tilt / pan / roll jitter: each by U[-j, j] deg"),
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
        "(sub-commands: `merge` combines shards, `repair` rolls back a killed write, `push` publishes a dataset, "
        "`label` labels a dataset recorded elsewhere).",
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


def _label_parser() -> argparse.ArgumentParser:
    from datasets_gen.label import LabelOptions

    p = argparse.ArgumentParser(
        prog="python -m datasets_gen label",
        description="Bring your own dataset: derive each episode's grasp (x, y, z, yaw) from the TCP at the frame the "
        "gripper closes (a Cartesian observation.state, or forward kinematics of joint positions through --mjcf) and "
        "write a new dataset with the top image rectified onto the workspace grid, which EAM trains on "
        "(docs/camera.md). The source is never modified; episodes without a label are listed with the reason.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    options.add_fields(p, LabelOptions, LabelOptions.__dataclass_fields__)
    return p


def _label(argv: list[str]) -> int:
    from datasets_gen.label import LabelOptions, label

    a = _label_parser().parse_args(argv)
    opts = LabelOptions(**options.values(a, LabelOptions, LabelOptions.__dataclass_fields__))
    record = label(opts, progress=not opts.no_progress)
    lab = record["label"]
    for s in lab["skipped"]:
        print(f"[datasets_gen] not labelled: source episode {s['source_episode']}: {s['reason']}")
    print(f"[datasets_gen] {record['num_episodes']} of {lab['source_episodes']} episodes labelled at {opts.out} "
          f"({len(lab['skipped'])} skipped)")
    return 0


def env_error(message: str) -> str:
    """An env config error as the generator's user reads it: ``camera='perspective' (--env.camera=perspective)``
    (``lerobot-eval``'s flag) becomes ``--camera perspective`` and every field of ``ENV_FLAGS`` its flag
    (``camera_tilt_deg`` -> ``--camera-tilt-deg``; the bare word "camera" only where it names the field)."""
    message = re.sub(r"(\w+)='([\w.-]+)' \(--env\.\1=\2\)", lambda m: f"{options.flag_name(m[1])} {m[2]}", message)
    message = re.sub(r"--env\.(\w+)=(\S+?)(?=[)\s,;]|$)", lambda m: f"{options.flag_name(m[1])} {m[2]}", message)
    message = re.sub(r"(?<![\w.-])camera (is|must)\b", r"--camera \1", message)
    for name in sorted(set(ENV_FLAGS) - {"camera"}, key=len, reverse=True):
        # Whole words only, not already a flag and not part of another word.
        message = re.sub(rf"(?<![\w.-]){name}(?![\w-])", options.flag_name(name), message)
    return message


def _generate(argv: list[str]) -> tuple[dict, str]:
    from datasets_gen.generate import Shard, generate

    a = _generate_parser().parse_args(argv)
    run = RunOptions(**options.values(a, RunOptions, RunOptions.__dataclass_fields__))
    root = run.root or os.path.join(run.hub_dir or default_hub_dir(), a.repo_id)
    try:
        env_cfg = PandaGraspConfig(**options.values(a, PandaGraspConfig, ENV_FLAGS))
    except ValueError as e:
        raise GenerationError(env_error(str(e))) from None
    cfg = GenerationConfig(root=str(Path(root)), env=env_cfg, **options.values(a, GenerationConfig, GENERATION_FLAGS))
    shard = Shard.parse(run.shard) if run.shard else None
    record = generate(cfg, resume=run.resume, progress=not run.no_progress, workers=run.workers, shard=shard)
    return record, root


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    try:
        if argv and argv[0] == "label":
            return _label(argv[1:])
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
