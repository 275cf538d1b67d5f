"""Inverse kinematics for the TCP with mink, on a robot-only copy of the scene.

The IK runs on a model without the objects so that free joints never enter the QP; the
resulting 7 arm joint angles are the position targets of the full model's actuators.
"""

from __future__ import annotations

import math

import mink
import mujoco
import numpy as np

from lerobot_eam.envs.scene import ARM_JOINTS, PARK_QPOS

# Rotation of the `tcp` site pointing straight down at yaw 0: x along base +x, fingers opening
# along base y, approach axis (+z) along base -z.
R_DOWN = np.diag([1.0, -1.0, -1.0])


def tcp_rotation(yaw_rad: float) -> np.ndarray:
    """Rotation matrix (base frame) of the TCP pointing down, turned by ``yaw_rad`` about base z."""
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return rz @ R_DOWN


class TcpIK:
    """Solves arm joint angles that put the ``tcp`` site at a top-down pose.

    Units: positions in metres (base frame), yaw in radians about base z, joint angles in rad.

    Example:
        >>> ik = TcpIK(robot_model)
        >>> q = ik.solve(np.array([0.5, 0.0, 0.1]), yaw_rad=0.0)   # 7 joint angles
    """

    def __init__(self, robot_model: mujoco.MjModel, iterations: int = 3, dt_s: float = 0.1) -> None:
        self.model = robot_model
        self.configuration = mink.Configuration(robot_model)
        self.iterations = iterations
        self.dt_s = dt_s
        self._arm_qpos_idx = np.array([robot_model.joint(j).qposadr[0] for j in ARM_JOINTS])
        self.frame_task = mink.FrameTask("tcp", "site", position_cost=1.0, orientation_cost=1.0, lm_damping=1e-6)
        # Redundancy resolution: pull only the shoulder yaw (q1) towards the target's bearing and
        # the upper-arm / forearm rolls (q3, q5) towards 0, i.e. a planar elbow-up arm. Left free,
        # the nearly aligned q1/q3 axes drifted by 1 rad during a 10 cm descent near the base and
        # the resulting hand wobble shook grasped objects loose.
        posture_cost = np.zeros(robot_model.nv)
        for name in ("robot:panda0_joint1", "robot:panda0_joint3", "robot:panda0_joint5"):
            posture_cost[robot_model.joint(name).dofadr[0]] = 3e-2
        self.posture_task = mink.PostureTask(robot_model, cost=posture_cost)
        self.limits = [mink.ConfigurationLimit(robot_model)]
        self.reset()

    def reset(self, arm_qpos: np.ndarray = PARK_QPOS) -> None:
        q = self.configuration.q.copy()
        q[self._arm_qpos_idx] = arm_qpos
        self.configuration.update(q)
        self.posture_task.set_target(q)

    @property
    def arm_qpos(self) -> np.ndarray:
        return self.configuration.q[self._arm_qpos_idx].copy()

    def tcp_position(self) -> np.ndarray:
        return self.configuration.get_transform_frame_to_world("tcp", "site").translation()

    def solve(self, position_m: np.ndarray, yaw_rad: float, iterations: int | None = None) -> np.ndarray:
        """Warm-started IK towards a TCP pose; returns the 7 arm joint angles (rad)."""
        target = mink.SE3.from_rotation_and_translation(mink.SO3.from_matrix(tcp_rotation(yaw_rad)), position_m)
        self.frame_task.set_target(target)
        nominal = self.configuration.q.copy()
        nominal[self._arm_qpos_idx[[0, 2, 4]]] = (math.atan2(position_m[1], position_m[0]), 0.0, 0.0)
        self.posture_task.set_target(nominal)
        for _ in range(iterations or self.iterations):
            v = mink.solve_ik(
                self.configuration,
                [self.frame_task, self.posture_task],
                self.dt_s,
                solver="daqp",
                damping=1e-3,
                limits=self.limits,
            )
            self.configuration.integrate_inplace(v, self.dt_s)
        return self.arm_qpos

    def position_error_m(self, position_m: np.ndarray) -> float:
        return float(np.linalg.norm(self.tcp_position() - position_m))
