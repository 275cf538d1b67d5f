"""Grasp point -> per-step TCP actions, shared by the scripted expert and the EAM action head."""

from __future__ import annotations

import numpy as np

from lerobot_eam.envs.configuration import GraspSchedule

GRIPPER_OPEN = 0.0
GRIPPER_CLOSED = 1.0


def schedule_action(schedule: GraspSchedule, step: int, grasp_xyz_yaw: np.ndarray) -> np.ndarray:
    """The 5-D action [x, y, z, yaw, gripper] (base frame, m, rad, 0 open..1 closed) at ``step``.

    Each phase holds one waypoint; the env moves the TCP there along a straight line under its
    speed limit, so a phase of constant action *is* a straight-line path.

    Example:
        >>> schedule_action(GraspSchedule(), 0, np.array([0.5, 0.0, 0.02, 0.0]))
        array([0.5 , 0.  , 0.12, 0.  , 0.  ], dtype=float32)
    """
    x, y, z, yaw = (float(v) for v in grasp_xyz_yaw)
    s = schedule
    t1 = s.approach_steps
    t2 = t1 + s.descend_steps
    t3 = t2 + s.close_steps
    if step < t1:
        wp = (x, y, s.hover_height_m, yaw, GRIPPER_OPEN)
    elif step < t2:
        wp = (x, y, z, yaw, GRIPPER_OPEN)
    elif step < t3:
        wp = (x, y, z, yaw, GRIPPER_CLOSED)
    else:
        wp = (x, y, s.lift_height_m, yaw, GRIPPER_CLOSED)
    return np.asarray(wp, dtype=np.float32)
