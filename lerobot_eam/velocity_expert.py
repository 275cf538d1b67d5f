"""Straight-line demonstrations for the thesis' velocity baseline (thesis 5.1, chapters 5-6).

The env starts the TCP at a random pose (``PandaGraspConfig.start_pose="random"``: gripper
pointing straight down at yaw 0, above the workspace, the target's top face in the wrist camera's
view). :class:`VelocityExpert` then moves the TCP along a straight line, at a steady speed and a
steady yaw rate, to a random point of the object's grasp region (drawn like the grasp expert's:
at the object's mid height, yaw aligned with the object modulo its grasp period,
:attr:`~lerobot_eam.envs.configuration.PandaGraspConfig.grasp_yaw_period_rad`), and closes and
lifts there with the grasp schedule's close, lift and hold steps, so that an attempt that does not
lift the object can be dropped like the grasp expert's. The gripper stays perpendicular to the
table throughout. Actions are the env's absolute TCP target [x, y, z, yaw, gripper] (base frame,
m, rad, 0 open .. 1 closed).

Labels (keys and shapes in :mod:`lerobot_eam.velocity_labels`), base frame, from
:func:`velocity_labels`:

- ``velocity[t]`` = the measured TCP's motion from frame t to frame t + 1 (the last frame: to the
  TCP after the last step) times fps: [vx, vy, vz] m/s and [0, 0, wz] rad/s, wz from the yaw
  difference wrapped to [-pi, pi) (the gripper stays perpendicular, so wx = wy = 0). Hence
  ``ee_position[0] + sum(velocity[:t, :3]) / fps == ee_position[t]`` for every frame t, up to
  float32 rounding: the labels integrate back to the demonstrated path.
- ``stop[t]`` = 1 from the first frame whose TCP lies within ``stop_distance_m`` of the grasp
  point, 0 before. It stays 1 after that frame (the thesis' stop freezes its arm there; the frames
  after it are the close and lift the velocity policy plays itself once it stops).
- ``object_position[t]`` = the target's centre, ``ee_position[t]`` = the TCP position (metres).

The stop distance (:data:`~lerobot_eam.velocity_labels.DEFAULT_STOP_DISTANCE_M`, 1 cm) is the
thesis' "grasping distance": a close anywhere within it lands inside the grasp region, below the
object's top face. The approach descends at most about 30 degrees off vertical (start heights
against :data:`~lerobot_eam.envs.placement.START_MAX_OFFSET_M`), so within 1 cm of the grasp
point the TCP is within about half a centimetre of it horizontally, and grasp points keep that
margin from the region's edge (the grasp expert's inner half); vertically it is at most 1 cm above
the object's mid height. A larger distance would label stops above the object or at its edge. The
measured TCP trails the commanded line by about one frame's step, so the first frame within 1 cm
is the first close frame, and stop = 1 on every close, lift and hold frame: enough frames to learn
the stop from (a policy stops at the first of them; the rest are what it then plays itself).

Example:
    >>> env = PandaGraspEnv(PandaGraspConfig(start_pose="random", wrist_camera=True, terminate_on_success=False))
    >>> expert = VelocityExpert(np.random.default_rng(0), schedule=env.config.schedule)
    >>> success, _, grasp, steps = run_expert_episode(env, expert, seed=0)
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from lerobot_eam.envs.panda_grasp import PandaGraspEnv
from lerobot_eam.envs.schedule import GRIPPER_CLOSED, GRIPPER_OPEN, GraspSchedule
from lerobot_eam.expert import ScriptedGraspExpert
from lerobot_eam.velocity_labels import DEFAULT_STOP_DISTANCE_M

# Speed of the straight approach, m/s: at the default 10 Hz about 1 cm per frame, so an approach
# from the start heights (0.2-0.3 m) spans 20-35 frames, well inside the thesis' 150 steps.
APPROACH_SPEED_M_S = 0.1


@dataclass
class VelocityExpert:
    """Plans one straight approach per episode from the env's ground truth and plays it, then grasps.

    ``schedule`` gives the close / lift / hold step counts and the lift height (pass the env
    config's ``schedule`` for an env at another rate than the default); ``grasp_fraction`` as in
    :class:`~lerobot_eam.expert.ScriptedGraspExpert`. Call :meth:`plan` right after ``reset()``:
    the path starts at the TCP's pose then.
    """

    rng: np.random.Generator
    schedule: GraspSchedule = field(default_factory=GraspSchedule)
    grasp_fraction: float = 0.5
    approach_speed_m_s: float = APPROACH_SPEED_M_S
    stop_distance_m: float = DEFAULT_STOP_DISTANCE_M
    grasp: np.ndarray | None = None
    start: np.ndarray | None = None
    approach_steps: int = 0
    path_in_view: bool = False

    def plan(self, env: PandaGraspEnv) -> np.ndarray:
        """The grasp point [x, y, z, yaw] (base frame, m, rad); fixes the straight path to it and
        checks it: ``path_in_view`` tells whether part of the target's top face stays in the wrist
        image, clear of the hand, at every approach step (the whole face leaves it near the grasp,
        where the object passes under the hand)."""
        self.grasp = ScriptedGraspExpert(self.rng, grasp_fraction=self.grasp_fraction).plan(env)
        self.start = env.tcp_state()[:4].astype(np.float64)
        distance_m = float(np.linalg.norm(self.grasp[:3] - self.start[:3]))
        step_m = self.approach_speed_m_s / env.config.fps
        self.approach_steps = max(1, math.ceil(distance_m / step_m))
        # Thesis 5.1: the object stays in the wrist camera's view along the whole approach.
        self.path_in_view = all(
            env.object_in_wrist_view(pose[:3], float(pose[3]), whole=False)
            for pose in map(self.approach_pose, range(self.approach_steps))
        )
        return self.grasp

    def approach_pose(self, step: int) -> np.ndarray:
        """[x, y, z, yaw] the approach commands at ``step`` (< ``approach_steps``): an equal share
        of the line and of the turn per step, the grasp point itself at the last one."""
        f = (step + 1) / self.approach_steps
        return self.start + f * (self.grasp.astype(np.float64) - self.start)

    def action(self, step: int) -> np.ndarray:
        if self.grasp is None:
            raise RuntimeError("call plan(env) after reset() before asking for actions")
        if step < self.approach_steps:
            return np.array([*self.approach_pose(step), GRIPPER_OPEN], dtype=np.float32)
        x, y, z, yaw = (float(v) for v in self.grasp)
        if step < self.approach_steps + self.schedule.close_steps:
            return np.array([x, y, z, yaw, GRIPPER_CLOSED], dtype=np.float32)
        return np.array([x, y, self.schedule.lift_height_m, yaw, GRIPPER_CLOSED], dtype=np.float32)

    @property
    def total_steps(self) -> int:
        """Approach, close, lift and hold steps of the planned episode."""
        s = self.schedule
        return self.approach_steps + s.close_steps + s.lift_steps + s.hold_steps


def velocity_labels(
    tcp_path: np.ndarray, fps: int, grasp_xyz_m: np.ndarray, stop_distance_m: float = DEFAULT_STOP_DISTANCE_M
) -> tuple[np.ndarray, np.ndarray]:
    """(velocity (T, 6), stop (T, 1)) of an episode, float32, from its measured TCP path.

    ``tcp_path``: (T + 1, 4) [x, y, z, yaw] of the TCP at each of the T frames and after the last
    step (base frame, m, rad); ``fps``: the control rate, Hz; ``grasp_xyz_m``: the grasp point.
    See the module docstring for the definitions.
    """
    path = np.asarray(tcp_path, dtype=np.float64)
    if path.ndim != 2 or path.shape[1] != 4 or len(path) < 2:
        raise ValueError(f"tcp_path must be (T + 1, 4) [x, y, z, yaw] with T >= 1, got shape {path.shape}")
    steps = np.diff(path, axis=0)
    dyaw = (steps[:, 3] + math.pi) % (2 * math.pi) - math.pi
    velocity = np.zeros((len(steps), 6))
    velocity[:, :3] = steps[:, :3] * fps
    velocity[:, 5] = dyaw * fps
    within = np.linalg.norm(path[:-1, :3] - np.asarray(grasp_xyz_m, dtype=np.float64)[:3], axis=1) <= stop_distance_m
    stop = np.maximum.accumulate(within.astype(np.float64))[:, None]
    return velocity.astype(np.float32), stop.astype(np.float32)


__all__ = ["APPROACH_SPEED_M_S", "VelocityExpert", "velocity_labels"]
