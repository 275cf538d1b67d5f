"""Scripted IK expert (thesis 5.1 / 7.3): uses the ground-truth object pose.

Gripper perpendicular to the table, straight-line paths, a random grasp point inside the object's
graspable region, yaw aligned with the object; hover, descend, close, lift (the shared
:func:`lerobot_eam.envs.schedule.schedule_action`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from lerobot_eam.envs.metrics import wrap_half_turn
from lerobot_eam.envs.panda_grasp import PandaGraspEnv
from lerobot_eam.envs.schedule import GraspSchedule, schedule_action


@dataclass
class ScriptedGraspExpert:
    """Plans one grasp per episode from the env's ground truth and plays the schedule.

    ``grasp_fraction`` scales the env's grasp region (0.5 = the inner half) so that sampled grasp
    points keep a margin from its edge. The grasp height is the episode's object's
    (:meth:`~lerobot_eam.envs.panda_grasp.PandaGraspEnv.grasp_height_now`: its mid height, never
    below the table clearance; the config's fixed ``grasp_height_m`` for fixed-size objects). ``schedule`` is in
    control steps of the env it runs in: for an env at another rate than
    :data:`~lerobot_eam.envs.schedule.DEFAULT_FPS` pass that env config's ``schedule``.

    Example:
        >>> expert = ScriptedGraspExpert(np.random.default_rng(0))
        >>> obs, info = env.reset(seed=0)
        >>> grasp = expert.plan(env.unwrapped)          # [x, y, z, yaw]
        >>> action = expert.action(0)
    """

    rng: np.random.Generator
    schedule: GraspSchedule = field(default_factory=GraspSchedule)
    grasp_fraction: float = 0.5
    grasp: np.ndarray | None = None

    def plan(self, env: PandaGraspEnv) -> np.ndarray:
        x, y, z, yaw = env.target_pose_now()
        gx, gy = env.grasp_region_half_m()
        u = self.rng.uniform(-gx, gx) * self.grasp_fraction
        v = self.rng.uniform(-gy, gy) * self.grasp_fraction
        c, s = math.cos(yaw), math.sin(yaw)
        gx_w, gy_w = x + c * u - s * v, y + s * u + c * v
        # Fingers close along the TCP's y axis; aligning the TCP x axis with the object's x axis
        # squeezes a rectangle across its short side. The equivalent yaw nearest 0 keeps the
        # wrist's turn short and the label unique.
        period = env.config.grasp_yaw_period_rad
        grasp_yaw = wrap_half_turn((yaw + period / 2) % period - period / 2)
        self.grasp = np.array([gx_w, gy_w, env.grasp_height_now(), grasp_yaw], dtype=np.float32)
        return self.grasp

    def action(self, step: int) -> np.ndarray:
        if self.grasp is None:
            raise RuntimeError("call plan(env) after reset() before asking for actions")
        return schedule_action(self.schedule, step, self.grasp)

    @property
    def total_steps(self) -> int:
        """Steps of the planned episode (the schedule's: the same for every plan)."""
        return self.schedule.total_steps


def run_expert_episode(env: PandaGraspEnv, expert, seed: int, record=None):
    """Roll out one expert episode; ``record(obs, action, info)`` is called per step before it runs.

    ``expert``: anything with ``plan(env)`` (called after the reset), ``action(step)`` and
    ``total_steps`` (read after the plan), e.g. :class:`ScriptedGraspExpert` or
    :class:`lerobot_eam.velocity_expert.VelocityExpert`.

    Returns (success, reached, grasp, frames) where frames counts the steps taken.
    """
    obs, info = env.reset(seed=seed)
    grasp = expert.plan(env)
    success = reached = False
    steps = expert.total_steps
    for t in range(steps):
        action = expert.action(t)
        if record is not None:
            record(obs, action, info)
        obs, _, terminated, truncated, info = env.step(action)
        success = success or info["is_success"]
        reached = reached or info["is_reached"]
        if terminated or truncated:
            break
    return success, reached, grasp, t + 1
