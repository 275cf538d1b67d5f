"""The env's JSONL episode log (``PandaGraspConfig.episode_log``): one JSON line per finished episode.

How the thesis' metrics get out of ``lerobot-eval``, which only aggregates success: every env
process appends its episodes to the same file, each line the :func:`episode_record` of one episode.
"""

from __future__ import annotations

import json
import os

import numpy as np

from lerobot_eam.envs.metrics import NOT_CLOSED, GraspOutcome


def _rounded_or_none(value: float, digits: int = 3) -> float | None:
    """An error rounded for the log, None for :data:`~lerobot_eam.envs.metrics.NOT_CLOSED`."""
    return None if value == NOT_CLOSED else round(float(value), digits)


def episode_record(seed: int | None, target_pose: np.ndarray, target_half_size_m: np.ndarray, grasp_height_m: float,
                   outcome: GraspOutcome, steps: int) -> dict:
    """One episode's log line: the writing process id, the reset seed, the target's reset pose
    [x, y, yaw] and half size (metres, radians), its grasp height, the TCP's and the commanded
    (x, y) and z at the close, the yaw errors (degrees) and height errors (millimetres) at the close
    (None if the gripper never closed), the reach, aim, thesis-success, stop and success flags
    (success: at any step) and the number of steps."""
    return {
        "pid": os.getpid(),
        "seed": seed,
        "target_pose": [round(float(v), 5) for v in target_pose],
        "target_half_size_m": [round(float(v), 5) for v in target_half_size_m],
        "grasp_height_m": round(grasp_height_m, 5),
        "tcp_xy_at_close": outcome.tcp_xy_at_close,
        "cmd_xy_at_close": outcome.cmd_xy_at_close,
        "yaw_error_deg": _rounded_or_none(outcome.yaw_error_deg),
        "cmd_yaw_error_deg": _rounded_or_none(outcome.cmd_yaw_error_deg),
        "tcp_z_at_close": outcome.tcp_z_at_close,
        "height_error_mm": _rounded_or_none(outcome.height_error_mm, 2),
        "cmd_height_error_mm": _rounded_or_none(outcome.cmd_height_error_mm, 2),
        "is_reached": bool(outcome.is_reached),
        "is_aimed": bool(outcome.is_aimed),
        "is_thesis_success": bool(outcome.is_thesis_success),
        "is_stopped": bool(outcome.is_stopped),
        "is_success": bool(outcome.ever_success),
        "steps": steps,
    }


def append_episode(path: str, record: dict) -> None:
    """Append ``record`` as one line to the JSONL file at ``path`` (parent directories created)."""
    path = os.path.abspath(path)
    os.makedirs(os.path.dirname(path), exist_ok=True)
    # One short O_APPEND write per episode: safe with several env processes on one file.
    with open(path, "a") as f:
        f.write(json.dumps(record) + "\n")
