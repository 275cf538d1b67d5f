"""The grasp schedule: its phase durations (:class:`GraspSchedule`) and the per-step TCP actions
it turns a grasp point into (:func:`schedule_action`), shared by the scripted expert and the EAM
action head."""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

# Control rate of the env (Hz) and the rate the grasp schedule's step counts are given at.
DEFAULT_FPS = 10

GRIPPER_OPEN = 0.0
GRIPPER_CLOSED = 1.0


@dataclass
class GraspSchedule:
    """Fixed-duration hover / descend / close / lift / hold schedule, in control steps at :data:`DEFAULT_FPS`.

    The scripted expert and the EAM action head both turn one grasp point into per-step actions
    through :func:`schedule_action`, so demonstrations and policy rollouts execute exactly the
    same motion.

    Heights are TCP heights above the table top (base-frame z), metres.
    """

    hover_height_m: float = 0.12
    lift_height_m: float = 0.22
    approach_steps: int = 16
    descend_steps: int = 6
    close_steps: int = 6
    lift_steps: int = 9
    hold_steps: int = 4

    def scaled_to_fps(self, fps: int) -> GraspSchedule:
        """The same motion at another control rate, Hz (the step counts above are at :data:`DEFAULT_FPS`)."""
        k = fps / DEFAULT_FPS
        steps = ("approach_steps", "descend_steps", "close_steps", "lift_steps", "hold_steps")
        return replace(self, **{name: max(1, round(getattr(self, name) * k)) for name in steps})

    @property
    def total_steps(self) -> int:
        """Control steps of the whole schedule."""
        return self.approach_steps + self.descend_steps + self.close_steps + self.lift_steps + self.hold_steps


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
