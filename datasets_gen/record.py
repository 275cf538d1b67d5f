"""The generation record (``meta/eam_generation.json``) and the dataset card (``README.md``).

The record is the commit of every write (:mod:`datasets_gen.store`): ``episodes[i]`` describes
the dataset's episode ``i`` (its location, grasp, attempt, seeds and labels), ``num_episodes`` is
the count the generator was asked for, ``first_episode`` where a shard's slice starts in the
episode list, ``identity`` the parameters :meth:`GenerationConfig.identity` returns.
"""

from __future__ import annotations

import json
from pathlib import Path

from datasets_gen import store
from datasets_gen.config import LATE_DEFAULTS, GenerationConfig, dataset_features
from lerobot_eam.envs.configuration import GENERATION_FILE, PandaGraspConfig
from lerobot_eam.envs.tasks import is_pick_place


def read_generation_record(root: Path) -> dict | None:
    path = Path(root) / GENERATION_FILE
    if not path.exists():
        return None
    return json.loads(path.read_text())


def write_record(root: Path, record: dict) -> None:
    store.write_atomic(root / GENERATION_FILE, json.dumps(record, indent=1))


def first_episode(record: dict) -> int:
    """Position of the record's first episode in its config's episode list (0 unless a shard)."""
    return record.get("first_episode", 0)


def recorded_expert(record: dict) -> str:
    """The expert a generation record's dataset was made with (records without one: ``grasp``)."""
    return record["identity"].get("expert", LATE_DEFAULTS["expert"])


def config_from_record(record: dict, root: Path) -> GenerationConfig:
    """The :class:`GenerationConfig` a record was generated with (``num_locations`` from its episode count)."""
    ident = record["identity"]
    total = first_episode(record) + record["num_episodes"]
    return GenerationConfig(
        repo_id=ident["repo_id"], root=str(root), num_locations=max(1, total // ident["grasps_per_location"]),
        grasps_per_location=ident["grasps_per_location"], seed=ident["seed"], video=ident["video"],
        env=PandaGraspConfig.from_dict(ident["env"]), expert=recorded_expert(record),
        record=ident.get("record", LATE_DEFAULTS["record"]),
    )


def recorded_keys(record: dict) -> set[tuple[int, int]]:
    """The (location, grasp) pairs the record's episodes hold."""
    return {(e["location"], e["grasp"]) for e in record["episodes"]}


PICK_PLACE_CARD_LINE = (
    "- `place_target`: [x, y, z, yaw] of the TCP where the expert opens the gripper, `primitive_index`: the frame's "
    "primitive (one pick and one place); `grasp_target` is that primitive's pick, `observation.images.top_home` the "
    "view at its start, arm hidden"
)
VELOCITY_CARD_LINE = (
    "- `velocity` [vx, vy, vz, wx, wy, wz] (m/s, rad/s: the TCP's motion to the next frame), `stop` (1 from the first "
    "frame within grasping distance of the grasp point), `object_position`, `ee_position` (m): labels, base frame"
)

JOINTS_CARD_LINE = (
    "- recorded in joint space (`--record joints`): `observation.state` = 7 Panda joint angles (rad) + gripper opening "
    "(m), `action` = 7 joint position targets (rad) + gripper command (0 open .. 1 closed); no grasp label "
    "(`python -m datasets_gen label` derives one)"
)


def write_card(root: Path, cfg: GenerationConfig, record: dict) -> None:
    params = {**cfg.identity(), "num_locations": cfg.num_locations}
    shard = f" (shard {record['shard']}, episodes from {first_episode(record)})" if "shard" in record else ""
    lines = [
        f"# {cfg.repo_id}",
        "",
        f"Scripted-expert {cfg.env.task} demonstrations recorded with `python -m datasets_gen` (lerobot-eam).",
        "LeRobotDataset v3. Every episode is one successful "
        + ("pick (failed attempts are dropped)." if not is_pick_place(cfg.env.task) else
           "whole task, one pick and one place per primitive (failed attempts are dropped)."),
        "",
        f"- episodes: {record['num_episodes']}{shard} ({len(record['episodes'])} recorded, "
        f"{record['failed_attempts']} failed expert attempts dropped)",
        f"- task: `{cfg.env.task}`",
        f"- expert: `{cfg.expert}`",
        f"- features: {', '.join(dataset_features(cfg.env, cfg.video, cfg.expert, cfg.record))}",
        *([JOINTS_CARD_LINE] if cfg.record == "joints" else [
            "- `grasp_target`: [x, y, z, yaw] of the expert's grasp point (base frame, m, rad); a label, not an observation"]),
        *([PICK_PLACE_CARD_LINE] if is_pick_place(cfg.env.task) else []),
        *([VELOCITY_CARD_LINE] if cfg.expert == "velocity" else []),
        "",
        "## Generation parameters",
        "",
        "```json",
        json.dumps(params, indent=2, sort_keys=True),
        "```",
        "",
    ]
    store.write_atomic(root / "README.md", "\n".join(lines))


__all__ = [
    "GENERATION_FILE",
    "config_from_record",
    "first_episode",
    "read_generation_record",
    "recorded_expert",
    "recorded_keys",
    "write_card",
    "write_record",
]
