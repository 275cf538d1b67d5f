"""``--record joints``: demonstrations recorded in joint space, the way a teleoperated robot records them.

A real arm's recorder logs what the robot reports and what it was sent: the joint positions and
the gripper opening (``observation.state``) and the joint position targets and the gripper command
(``action``), with no grasp label. The generator records the same episodes as with ``--record tcp``
(the same seeds, scenes and motions: only what is written differs) with:

- ``observation.state`` = :data:`JOINT_STATE_NAMES`: the 7 arm joint angles (rad) at the frame
  and the gripper opening (m, the distance between the fingers: 0.08 open, 0 shut);
- ``action`` = :data:`JOINT_ACTION_NAMES`: the 7 joint position targets (rad) the step sent to the
  arm's servos (the IK solution of the frame's TCP target, under the env's speed limits) and the
  gripper command (0 open .. 1 closed, the TCP action's).

The state dimensions are named after the joints of the Panda model (``lerobot_eam.envs.scene``),
so ``python -m datasets_gen label`` finds them in an MJCF model by name.
"""

from __future__ import annotations

import numpy as np

from lerobot_eam.envs.scene import ARM_JOINTS, FINGER_JOINTS

JOINT_STATE_NAMES = [*ARM_JOINTS, "gripper_opening_m"]
JOINT_ACTION_NAMES = [*ARM_JOINTS, "gripper"]
# An action's joint targets are those the env sends during the frame's step, known once it has run.
_PENDING = np.nan


def joint_state(env) -> np.ndarray:
    """float32 [7 arm joint angles (rad), gripper opening (m)] of ``env``'s arm now."""
    model, data = env.model, env.data
    arm = [data.qpos[model.joint(j).qposadr[0]] for j in ARM_JOINTS]
    opening = sum(float(data.qpos[model.joint(j).qposadr[0]]) for j in FINGER_JOINTS)
    return np.array([*arm, opening], dtype=np.float32)


def record_joint_frame(frame: dict, frames: list[dict], env, tcp_action: np.ndarray) -> None:
    """Give ``frame`` (recorded before its step) the joint-space state and the gripper command; the
    previous frame's step has now run, so its joint targets are filled in (:func:`complete_joint_action`)."""
    if frames:
        complete_joint_action(frames[-1], env)
    frame["observation.state"] = joint_state(env)
    frame["action"] = np.array([*[_PENDING] * len(ARM_JOINTS), tcp_action[4]], dtype=np.float32)


def complete_joint_action(frame: dict, env) -> None:
    """Fill ``frame``'s joint targets with those its step sent to the arm (its last substep's servo targets)."""
    action = frame["action"]
    if np.isnan(action[: len(ARM_JOINTS)]).all():
        action[: len(ARM_JOINTS)] = env.data.ctrl[: len(ARM_JOINTS)]


__all__ = ["JOINT_ACTION_NAMES", "JOINT_STATE_NAMES", "complete_joint_action", "joint_state", "record_joint_frame"]
