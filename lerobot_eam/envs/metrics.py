"""The grasp metrics of an episode, as :class:`~lerobot_eam.envs.panda_grasp.PandaGraspEnv`
reports them in ``info`` and in its episode log.

:class:`GraspOutcome` holds what has been judged of the episode so far: the thesis' reach metric
extended by the yaw (``is_reached``), the policy's aim (``is_aimed``), the yaw and height errors at
the moment the gripper is told to close, the velocity baseline's stop and success, and the lift
success. Positions are base frame, metres; yaws radians; errors degrees and millimetres.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from lerobot_eam.envs.grasp_geometry import grasp_region_half_for, object_frame_offset_m

# The yaw and height errors before the gripper closes: a float (vector envs batch info by type)
# that no error takes, not NaN (NaN != NaN would fail gymnasium's determinism check of ``info``).
NOT_CLOSED = -1.0


def wrap_half_turn(angle_rad: float) -> float:
    """Wrap an angle to [-pi/2, pi/2) (parallel-jaw grasps are symmetric under a half turn)."""
    return (angle_rad + math.pi / 2) % math.pi - math.pi / 2


def yaw_error_deg(yaw_a_rad: float, yaw_b_rad: float, period_rad: float) -> float:
    """Angle between two grasp yaws, degrees in [0, period/2]: their difference reduced modulo
    ``period_rad`` (a grasp's symmetry period, e.g.
    :attr:`~lerobot_eam.envs.configuration.PandaGraspConfig.grasp_yaw_period_rad`)."""
    d = (yaw_a_rad - yaw_b_rad) % period_rad
    return math.degrees(min(d, period_rad - d))


def yaw_from_quat(quat_wxyz: np.ndarray) -> float:
    """Yaw (rotation about base z, radians) of an orientation given as a unit quaternion (w, x, y, z)."""
    w, x, y, z = quat_wxyz
    return math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def in_grasp_region(obj: str, half_size_m, pose_xy_yaw, px: float, py: float) -> bool:
    """Whether base-frame point (px, py) lies in the grasp region
    (:func:`~lerobot_eam.envs.grasp_geometry.grasp_region_half_for`) of an ``obj`` of those half
    extents at base-frame pose (x, y, yaw)."""
    u, v = object_frame_offset_m(px, py, *pose_xy_yaw)
    gx, gy = grasp_region_half_for(obj, half_size_m)
    return bool(abs(u) <= gx and abs(v) <= gy)


def tcp_in_grasp_region(obj: str, half_size_m, target_now_xyz_yaw, tcp_xyz) -> bool:
    """Whether the TCP at ``tcp_xyz`` is inside the grasp region of the target as it lies now,
    (x, y, z, yaw) of its centre, and below its top face: the thesis' "reached" test."""
    x, y, z, yaw = target_now_xyz_yaw
    top_z = z + half_size_m[2]
    return in_grasp_region(obj, half_size_m, (x, y, yaw), tcp_xyz[0], tcp_xyz[1]) and bool(tcp_xyz[2] <= top_z)


@dataclass
class GraspOutcome:
    """What the env has judged of one episode's grasp (a fresh one at every reset).

    Attributes:
        is_success: the target is lifted and has been held for the config's ``success_hold_steps``.
        ever_success: ``is_success`` held at some step of the episode.
        held_steps: consecutive steps the target has been lifted and held so far.
        is_reached, is_aimed, yaw_error_deg, cmd_yaw_error_deg, height_error_mm,
            cmd_height_error_mm: judged when the gripper is first told to close
            (:meth:`judge_close`; the errors are :data:`NOT_CLOSED` until then).
        is_stopped: the gripper has been told to close (a velocity policy's stop).
        is_thesis_success: the TCP was inside the target's grasp region, below its top face, at
            the stop or, without one, at the episode's last step.
        tcp_xy_at_close, cmd_xy_at_close, tcp_z_at_close: the TCP's and the commanded position at
            the close, rounded to 0.01 mm for the episode log; None before.
    """

    is_success: bool = False
    ever_success: bool = False
    held_steps: int = 0
    is_reached: bool = False
    is_aimed: bool = False
    is_stopped: bool = False
    is_thesis_success: bool = False
    yaw_error_deg: float = NOT_CLOSED
    cmd_yaw_error_deg: float = NOT_CLOSED
    height_error_mm: float = NOT_CLOSED
    cmd_height_error_mm: float = NOT_CLOSED
    tcp_xy_at_close: list[float] | None = None
    cmd_xy_at_close: list[float] | None = None
    tcp_z_at_close: float | None = None

    def judge_close(self, *, obj: str, half_size_m, target_now_xyz_yaw, target_reset_xy_yaw, tcp_xyz, tcp_yaw_rad: float,
                    cmd_xyz, cmd_yaw_rad: float, grasp_height_m: float, period_rad: float, tolerance_deg: float) -> None:
        """The reach and aim metrics at the moment the gripper is told to close.

        Reach: where the TCP is, its yaw judged against the target as it lies now (the fingers may
        already have turned it). Aim: the command against the reset pose it was planned from, free
        of the arm's physics (a gripper landing off-yaw can push a correctly aimed object away).
        Both need the yaw error within ``tolerance_deg`` (modulo ``period_rad``); the height errors
        are against ``grasp_height_m``, the object's grasp height.
        """
        self.yaw_error_deg = yaw_error_deg(tcp_yaw_rad, float(target_now_xyz_yaw[3]), period_rad)
        reached = tcp_in_grasp_region(obj, half_size_m, target_now_xyz_yaw, tcp_xyz)
        self.is_reached = reached and self.yaw_error_deg <= tolerance_deg
        self.tcp_xy_at_close = [round(float(v), 5) for v in tcp_xyz[:2]]
        self.cmd_xy_at_close = [round(float(v), 5) for v in cmd_xyz[:2]]
        self.cmd_yaw_error_deg = yaw_error_deg(cmd_yaw_rad, float(target_reset_xy_yaw[2]), period_rad)
        aimed = in_grasp_region(obj, half_size_m, target_reset_xy_yaw, cmd_xyz[0], cmd_xyz[1])
        self.is_aimed = aimed and self.cmd_yaw_error_deg <= tolerance_deg
        tcp_z = float(tcp_xyz[2])
        self.tcp_z_at_close = round(tcp_z, 5)
        self.height_error_mm = abs(tcp_z - grasp_height_m) * 1000.0
        self.cmd_height_error_mm = abs(float(cmd_xyz[2]) - grasp_height_m) * 1000.0

    def update_hold(self, holding: bool, hold_steps: int) -> None:
        """Count one more step of lifting and holding the target (``holding``) or restart the count;
        success is ``hold_steps`` of them in a row."""
        self.held_steps = self.held_steps + 1 if holding else 0
        self.is_success = self.held_steps >= hold_steps
        self.ever_success = self.ever_success or self.is_success

    def info(self) -> dict:
        """The metrics of the env's ``info``, in its order (see the env's docstring)."""
        return {
            "is_success": bool(self.is_success),
            "is_reached": bool(self.is_reached),
            "is_aimed": bool(self.is_aimed),
            "is_thesis_success": bool(self.is_thesis_success),
            "is_stopped": bool(self.is_stopped),
            "yaw_error_deg": float(self.yaw_error_deg),
            "cmd_yaw_error_deg": float(self.cmd_yaw_error_deg),
            "height_error_mm": float(self.height_error_mm),
            "cmd_height_error_mm": float(self.cmd_height_error_mm),
        }
