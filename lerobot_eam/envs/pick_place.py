"""The pick-and-place tasks ``stack``, ``place``, ``pyramid`` (:mod:`lerobot_eam.envs.tasks`) in the
Panda env: gym ids ``lerobot_eam/PandaStack-v0`` etc., LeRobot ``--env.type=eam_panda --env.task=stack``.

:class:`PickPlaceEnv` is the grasp env (same robot, cameras, action and observation) with the
task's objects and judgement: reset lays out the red target, the movable blocks and the flat goal
patch; every step judges picks, places and the whole task (:mod:`lerobot_eam.envs.task_outcome`);
each completed release re-renders the home view (``top_home``, and ``top_home_depth``) with the arm
hidden, so that a policy sees the scene its next primitive starts from.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np

from lerobot_eam.envs.configuration import PandaGraspConfig
from lerobot_eam.envs.episode_log import append_episode, episode_record
from lerobot_eam.envs.features import TOP_CAMERA
from lerobot_eam.envs.grasp_geometry import OBJECT_HALF_SIZES_M
from lerobot_eam.envs.metrics import yaw_from_quat
from lerobot_eam.envs.panda_grasp import PandaGraspEnv
from lerobot_eam.envs.placement import MIN_OBJECT_GAP_M, PLACEMENT_TRIES, footprint_half_extent, sample_target_yaw
from lerobot_eam.envs.scene import TABLE_TOP_Z_M
from lerobot_eam.envs.task_outcome import ObjectState, PickPlaceOutcome, Slot, stable_steps_needed
from lerobot_eam.envs.tasks import (
    GRASP_TASK,
    PATCH_THICKNESS_M,
    PRIMITIVES,
    TASK_BLOCKS,
    is_pick_place,
    pyramid_slots_local,
)

# Objects' centres keep this much more than MIN_OBJECT_GAP_M between their bounding circles: the
# open fingers (4 cm either side of the TCP, 1 cm pads) must reach any object without touching its
# neighbours.
FINGER_CLEARANCE_M = 0.03
# The fingers count as open (a release completed) at this measured gripper state or below (0 open .. 1 closed).
GRIPPER_OPEN_STATE = 0.1
# MuJoCo no-slip passes per step, by task (with the finger pads of lerobot_eam.envs.scene). The pass
# solves friction without the soft constraints' regularisation, so a held cube creeps less in the
# fingers: pyramid expert 19/20 seeded scenes with it, 15/20 without (the cubes end toppled or off
# their slot). With the rectangle it does the opposite (place: 15/20 with it, 19/20 without), so
# ``place`` runs without it. It costs ~20-25 % of a step.
NOSLIP_ITERATIONS = {"stack": 5, "place": 0, "pyramid": 5}
TASK_DESCRIPTIONS = {
    "stack": "put the red cube on the blue cube",
    "place": "put the red rectangle into the green outline",
    "pyramid": "build a pyramid of the three cubes on the green marker",
}


def _quat_yaw(yaw: float) -> list[float]:
    return [math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]


class PickPlaceEnv(PandaGraspEnv):
    """The Panda env running a pick-and-place task (``config.task`` of :data:`~lerobot_eam.envs.tasks.PRIMITIVES`).

    Objects (:attr:`object_names`): ``target`` (the red cube, or rectangle for ``place``), then
    ``block_0`` (blue), ``block_1`` (yellow) as the task has them; poses at reset follow the
    config's ``rotation`` (every object's and the goal's yaw) and ``region`` (their centres), none
    within reach of another's fingers. The goal (:meth:`slots`) is judged every step.

    Info (beside the grasp env's keys, which describe the target's first close): ``is_success``
    (the whole task: every slot filled, the gripper told open and the TCP away, for
    :data:`~lerobot_eam.envs.tasks.STABLE_S`), ``primitive`` (releases so far), ``picks_lifted``,
    ``places_ok`` (slots filled now), ``num_primitives``, ``goal_pose`` [x, y, yaw] (the blue cube at
    reset for ``stack``, the patch otherwise). The episode log adds per-primitive records.

    Example:
        >>> env = gym.make("lerobot_eam/PandaStack-v0", rotation="random")
        >>> obs, info = env.reset(seed=0)
    """

    def __init__(self, config: PandaGraspConfig | dict | None = None, render_mode: str | None = "rgb_array",
                 **overrides):
        super().__init__(config, render_mode, **overrides)
        task = self.config.task
        if not is_pick_place(task):
            raise ValueError(f"task={task} is not a pick-and-place task: use PandaGraspEnv for {GRASP_TASK!r}")
        self.task = self.task_description = TASK_DESCRIPTIONS[task]
        self.object_names = ["target"] + [f"block_{i}" for i in range(TASK_BLOCKS[task])]
        self._bodies = [self.model.body(n).id for n in self.object_names]
        self._qpos_adr = [self.model.joint(f"{n}_joint").qposadr[0] for n in self.object_names]
        self._dof_adr = [self.model.joint(f"{n}_joint").dofadr[0] for n in self.object_names]
        self._half = [self._target_half_size_m.copy()] + [np.array(OBJECT_HALF_SIZES_M["cube"])] * TASK_BLOCKS[task]
        self._patch = self.model.geom("goal_patch").id if task != "stack" else None
        if self._patch is not None:
            # Compiled at the world frame's orientation, the patch is flagged to share it
            # (geom_sameframe), and MuJoCo would then ignore the yaw reset writes to geom_quat: the
            # goal would be drawn unturned while judged at its yaw.
            self.model.geom_sameframe[self._patch] = mujoco.mjtSameFrame.mjSAMEFRAME_NONE
        self._robot_body = np.array([self.model.body(b).name.startswith("panda0_") for b in range(self.model.nbody)])
        self.model.opt.noslip_iterations = NOSLIP_ITERATIONS[task]
        self._goal_pose = np.zeros(3)
        self._stable_needed = stable_steps_needed(self.config.fps)
        self._task_outcome = PickPlaceOutcome(num_slots=len(self.slots_spec()))

    # ------------------------------------------------------------------ layout and goal
    def _place_objects(self, options: dict | None) -> None:
        """Lay out the task's objects and goal patch (drawn from ``np_random`` in a fixed order)."""
        rng = self.np_random
        footprints = [(h[0], h[1]) for h in self._half]
        patch = self.model.geom_size[self._patch][:2].copy() if self._patch is not None else None
        if patch is not None:
            footprints.append((float(patch[0]), float(patch[1])))
        poses = self._sample_layout(rng, footprints)
        for (x, y, yaw), adr, half in zip(poses, self._qpos_adr, self._half, strict=False):
            self.data.qpos[adr : adr + 3] = [x, y, TABLE_TOP_Z_M + half[2]]
            self.data.qpos[adr + 3 : adr + 7] = _quat_yaw(yaw)
        if patch is not None:
            x, y, yaw = poses[-1]
            self.model.geom_pos[self._patch] = [x, y, TABLE_TOP_Z_M + PATCH_THICKNESS_M / 2]
            self.model.geom_quat[self._patch] = _quat_yaw(yaw)
        self._target_pose = np.array(poses[0])
        self._target_close_judged = False
        self._goal_pose = np.array(poses[-1] if patch is not None else poses[1])
        self._distractor_poses = []
        self._task_outcome = PickPlaceOutcome(num_slots=len(self.slots_spec()))

    def _sample_layout(self, rng: np.random.Generator, footprints: list[tuple[float, float]]) -> list[tuple]:
        """(x, y, yaw) per footprint (half extents, metres): yaws by ``rotation``, centres uniform in
        ``region`` with the footprint inside the workspace, bounding circles apart by the gaps."""
        ws, (rx0, rx1, ry0, ry1) = self.workspace, self.config.region_box_m()
        placed: list[tuple[float, float, float]] = []
        poses = []
        for i, (hx, hy) in enumerate(footprints):
            yaw = sample_target_yaw(rng, self.config.rotation)
            ex, ey = footprint_half_extent(hx, hy, yaw)
            radius = math.hypot(hx, hy)
            for _ in range(PLACEMENT_TRIES):
                x = float(rng.uniform(max(rx0, ws.x_min_m + ex), min(rx1, ws.x_max_m - ex)))
                y = float(rng.uniform(max(ry0, ws.y_min_m + ey), min(ry1, ws.y_max_m - ey)))
                gap = MIN_OBJECT_GAP_M + FINGER_CLEARANCE_M
                if all(math.hypot(x - px, y - py) > radius + pr + gap for px, py, pr in placed):
                    break
            else:
                raise ValueError(f"region {self.config.region!r} is too small to lay out the {self.config.task} "
                                 f"task's {len(footprints)} objects apart (object {i}): use a larger region")
            placed.append((x, y, radius))
            poses.append((x, y, yaw))
        return poses

    def slots_spec(self) -> list[str]:
        """Names of the task's slots, in the expert's order."""
        return {"stack": ["on_blue"], "place": ["outline"], "pyramid": ["base_0", "base_1", "top"]}[self.config.task]

    def slots(self) -> list[Slot]:
        """Where the task wants its objects now (base frame): ``stack``, on the blue cube as it lies;
        ``place``, in the outline; ``pyramid``, the marker's two base slots and the top one."""
        task, cube = self.config.task, OBJECT_HALF_SIZES_M["cube"]
        if task == "stack":
            b = self.object_pose_now(1)
            z = b[2] + self._half[1][2] + self._half[0][2]
            return [Slot(np.array([b[0], b[1], z]), float(b[3]), math.pi / 2)]
        x, y, yaw = self._goal_pose
        if task == "place":
            return [Slot(np.array([x, y, TABLE_TOP_Z_M + self._half[0][2]]), yaw, math.pi)]
        c, s = math.cos(yaw), math.sin(yaw)
        # The fingers close along the marker's local x, clear of the neighbouring base cube.
        return [Slot(np.array([x + c * u - s * v, y + s * u + c * v, TABLE_TOP_Z_M + w]), yaw, math.pi / 2, yaw + math.pi / 2)
                for u, v, w in pyramid_slots_local(cube)]

    def slot_fillers(self) -> list[int]:
        """Indices (into :attr:`object_names`) of the objects that may fill the slots: the red target
        for ``stack`` and ``place``, any cube for ``pyramid``."""
        return list(range(len(self.object_names))) if self.config.task == "pyramid" else [0]

    def expert_order(self) -> list[tuple[int, int]]:
        """(object index, slot index) per primitive, in the order the expert moves them."""
        return [(k, k) for k in range(PRIMITIVES[self.config.task])]

    def object_pose_now(self, i: int) -> np.ndarray:
        """Current [x, y, z, yaw] of object ``i`` of :attr:`object_names` (base frame, m, rad)."""
        pos, a = self.data.xpos[self._bodies[i]], self._qpos_adr[i]
        return np.array([pos[0], pos[1], pos[2], yaw_from_quat(self.data.qpos[a + 3 : a + 7])])

    def object_half_size_m(self, i: int) -> np.ndarray:
        """Half extents (object x, y, z) of object ``i``, metres."""
        return self._half[i].copy()

    def _object_states(self) -> list[ObjectState]:
        touched = set()
        for c in self.data.contact[: self.data.ncon]:
            b1, b2 = self.model.geom_bodyid[c.geom1], self.model.geom_bodyid[c.geom2]
            if self._robot_body[b1] != self._robot_body[b2]:
                touched.add(int(b2 if self._robot_body[b1] else b1))
        states = []
        for i, body in enumerate(self._bodies):
            d = self._dof_adr[i]
            states.append(ObjectState(xyz=self.data.xpos[body].copy(), yaw=float(self.object_pose_now(i)[3]),
                                      up_cos=float(self.data.xmat[body][8]),
                                      speed_m_s=float(np.linalg.norm(self.data.qvel[d : d + 3])), touched=body in touched))
        return states

    # ------------------------------------------------------------------ gym API
    def step(self, action):
        obs, _, _, truncated, _ = super().step(action)
        closed = float(np.clip(np.asarray(action, dtype=np.float64).reshape(-1)[4], 0.0, 1.0)) >= 0.5
        states, tcp = self._object_states(), self.tcp_state()
        released = self._task_outcome.update(states, self.slots(), self.slot_fillers(),
                                             self.data.site_xpos[self._tcp_site].copy(), float(tcp[3]), closed,
                                             float(tcp[4]) <= GRIPPER_OPEN_STATE,
                                             self.config.success_lift_m, self._stable_needed)
        if released and self.config.home_camera:
            self._render_home()
            obs = self._observation(obs["pixels"].get(TOP_CAMERA), obs.get("depth", {}).get("top_depth"))
        info = self._info()
        success = info["is_success"]
        return obs, float(success), bool(success and self.config.terminate_on_success), truncated, info

    def _judge_close(self, target_pos: np.ndarray, target_yaw: float) -> None:
        """The grasp env's close metrics (reach, aim, yaw and height errors against the target) at the
        target's first close only: the first close with the TCP nearer the target than any other task
        object. Later primitives close on other objects, which those metrics would misjudge."""
        if self._target_close_judged:
            return
        tcp_xy = self.data.site_xpos[self._tcp_site][:2]
        nearest = int(np.argmin([np.linalg.norm(self.object_pose_now(i)[:2] - tcp_xy) for i in range(len(self._bodies))]))
        if nearest == 0:
            self._target_close_judged = True
            super()._judge_close(target_pos, target_yaw)

    def _render_home(self) -> None:
        """The home view of the scene as it is now, the arm hidden (what the next primitive starts from)."""
        self._home_image = self.cameras.image(TOP_CAMERA, hide_robot=True)
        self._home_depth = self.cameras.top_depth(hide_robot=True) if self.config.depth_camera else None

    def _info(self) -> dict:
        return {
            **super()._info(),
            **self._task_outcome.info(),
            "num_primitives": PRIMITIVES[self.config.task],
            "goal_pose": self._goal_pose.astype(np.float32),
        }

    def _log_episode(self) -> None:
        """Append the finished episode (grasp fields of the target's first close, task fields, the
        layout at reset) to ``config.episode_log``."""
        if not self.config.episode_log or self._steps == 0:
            return
        record = episode_record(self._reset_seed, self._target_pose, self._target_half_size_m, self.grasp_height_now(),
                                self._outcome, self._steps)
        record.update(task=self.config.task, goal_pose=[round(float(v), 5) for v in self._goal_pose],
                      **self._task_outcome.record())
        append_episode(self.config.episode_log, record)
        self._steps = 0


__all__ = ["PickPlaceEnv", "TASK_DESCRIPTIONS"]
