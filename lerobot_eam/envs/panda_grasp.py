"""``lerobot_eam/PandaGrasp-v0``: top-down planar grasping with a simulated Franka Panda.

This module holds the simulation (reset, step, IK-driven motion); the other concerns live beside
it: the per-episode scene draws in :mod:`lerobot_eam.envs.placement`, the metrics in
:mod:`lerobot_eam.envs.metrics`, the episode log in :mod:`lerobot_eam.envs.episode_log` and the
cameras in :mod:`lerobot_eam.envs.cameras`.
"""

from __future__ import annotations

import math
import os

os.environ.setdefault("MUJOCO_GL", "egl")  # headless rendering; must precede the first mujoco import

import gymnasium as gym  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from lerobot_eam.envs.cameras import EnvCameras  # noqa: E402
from lerobot_eam.envs.configuration import DEFAULT_FPS, PandaGraspConfig  # noqa: E402
from lerobot_eam.envs.episode_log import append_episode, episode_record  # noqa: E402
from lerobot_eam.envs.features import (  # noqa: E402
    HOME_CAMERA,
    HOME_DEPTH_CAMERA,
    TCP_DIM,
    TCP_FIELDS,
    TOP_CAMERA,
    TOP_DEPTH_CAMERA,
    WRIST_CAMERA,
    action_space,
    observation_space,
)
from lerobot_eam.envs.grasp_geometry import grasp_height_for, grasp_region_half_for  # noqa: E402
from lerobot_eam.envs.ik import TcpIK  # noqa: E402
from lerobot_eam.envs.metrics import GraspOutcome, tcp_in_grasp_region, yaw_from_quat  # noqa: E402
from lerobot_eam.envs.placement import (  # noqa: E402
    sample_distractors,
    sample_start_joints,
    sample_target_pose,
    sample_target_size,
)
from lerobot_eam.envs.scene import (  # noqa: E402
    ARM_JOINTS,
    FINGER_JOINTS,
    FINGER_MAX_OPENING_M,
    PARK_QPOS,
    TABLE_TOP_Z_M,
    TARGET_MASS_KG,
    SceneSpec,
    build_model,
    set_box_size,
)
from lerobot_eam.envs.tasks import is_pick_place  # noqa: E402

SETTLE_STEPS = 50  # physics steps at reset so that objects rest on the table


class PandaGraspEnv(gym.Env):
    """Franka Panda grasping one target box among distractors, seen by a top camera: aligned with
    the workspace (orthographic, the default) or a posed perspective one (``config.camera``).

    Observation (dict):
        ``pixels``: ``{"top": uint8 (H, W, 3)}`` live top image if ``config.live_camera``; plus
        ``"top_home"`` (image taken at reset, arm parked outside the view) if ``config.home_camera``;
        plus ``"wrist"`` if ``config.wrist_camera``.
        ``agent_pos``: float32 [x, y, z, yaw, gripper] of the TCP (base frame, m, rad; gripper 0
        open .. 1 closed, measured from the finger joints), fields
        :data:`~lerobot_eam.envs.features.TCP_FIELDS`.
        ``depth`` (only if ``config.depth_camera``): ``{"top_depth": float32 (H, W, 1)}`` the live top
        camera's depth (orthographic: heights above the table top, base-frame z, metres; perspective:
        z-depth, metres) if ``config.live_camera``, plus ``"top_home_depth"`` (taken at reset) if
        ``config.home_camera``. Pixel (r, c) is the same point as in the RGB images.
    Action: float32 [x, y, z, yaw, gripper]: absolute TCP target in the base frame, clipped to
        safe bounds. ``step`` moves the commanded TCP towards it along a straight line under the
        speed limits, solves IK with mink and runs the physics.
    Info (kept by :class:`~lerobot_eam.envs.metrics.GraspOutcome`): ``is_success`` (target lifted
        >= ``success_lift_m`` and held between the fingers for ``success_hold_steps`` steps),
        ``is_reached`` (the thesis metric extended by the yaw: when the gripper was told to close,
        the TCP was inside the target's grasp region *and* its yaw within
        ``config.yaw_tolerance_deg`` of the target's), ``is_aimed`` (the commanded (x, y) at that
        moment was inside the grasp region of the object's reset pose *and* the commanded yaw
        within the tolerance of its reset yaw: the policy's aim, whatever the arm then hit),
        ``yaw_error_deg`` (the TCP's yaw against the target's current yaw at that moment) and
        ``cmd_yaw_error_deg`` (the commanded yaw against the target's reset yaw), both degrees in
        [0, period/2] modulo the target's
        :attr:`~lerobot_eam.envs.configuration.PandaGraspConfig.grasp_yaw_period_rad`;
        ``height_error_mm`` (|TCP z - the object's grasp height| at that moment,
        :meth:`grasp_height_now`) and ``cmd_height_error_mm`` (the same for the commanded z),
        millimetres; all four errors :data:`~lerobot_eam.envs.metrics.NOT_CLOSED` until the gripper
        closes; ``target_pose`` [x, y, yaw] at reset, ``ik_error_m``.
        The thesis' velocity-baseline metrics (chapter 6): ``is_stopped`` (the gripper has been
        told to close: a velocity policy's stop) and ``is_thesis_success`` (the TCP was inside the
        target's grasp region, below its top face, at that first close, or, if it never closed,
        after step ``config.episode_length``; no yaw condition, as in the thesis).

        Object size: ``config.object_height`` / ``config.size_jitter`` draw the target's size at
        every reset (:attr:`target_half_size_m`); the compiled model's box is resized in place.

        Because of the yaw condition, a fixed-yaw grasp of a rotated rectangle is neither reached
        nor aimed once the rotation exceeds the tolerance, even with the TCP on the object's centre.

    Example:
        >>> env = gym.make("lerobot_eam/PandaGrasp-v0", object="rect", rotation="random")
        >>> obs, info = env.reset(seed=0)
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": DEFAULT_FPS}

    def __init__(self, config: PandaGraspConfig | dict | None = None, render_mode: str | None = "rgb_array", **overrides):
        super().__init__()
        if config is None:
            config = PandaGraspConfig(**overrides)
        elif isinstance(config, dict):
            config = PandaGraspConfig.from_dict({**config, **overrides})
        elif overrides:
            config = PandaGraspConfig.from_dict({**config.to_dict(), **overrides})
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be 'rgb_array' or None, got {render_mode!r}")
        if is_pick_place(config.task) and type(self) is PandaGraspEnv:
            raise ValueError(f"task={config.task} runs in lerobot_eam.envs.pick_place.PickPlaceEnv, not PandaGraspEnv")
        self.config = config
        self.render_mode = render_mode
        self.metadata = {**self.metadata, "render_fps": config.fps}
        self.workspace = config.workspace
        self.task = f"grasp the red {'cube' if config.object == 'cube' else 'rectangle'}"
        self.task_description = self.task

        scene = SceneSpec.for_env(config)
        self.model = build_model(scene)
        self.model.opt.timestep = config.control_dt_s / config.physics_substeps
        self.data = mujoco.MjData(self.model)
        robot_model = build_model(SceneSpec(workspace=self.workspace, include_objects=False))
        self.ik = TcpIK(robot_model)

        self._arm_qpos_idx = np.array([self.model.joint(j).qposadr[0] for j in ARM_JOINTS])
        self._finger_qpos_idx = np.array([self.model.joint(j).qposadr[0] for j in FINGER_JOINTS])
        self._target_qpos_adr = self.model.joint("target_joint").qposadr[0]
        self._target_body = self.model.body("target").id
        self._target_geom = self.model.geom("target_geom").id
        self._target_half_size_m = np.array(config.object_half_size_m, dtype=np.float64)
        self._tcp_site = self.model.site("tcp").id
        self._distractor_geoms = [self.model.geom(f"distractor_{i}_geom").id for i in range(config.distractors)]
        self._distractor_qpos_adr = [self.model.joint(f"distractor_{i}_joint").qposadr[0] for i in range(config.distractors)]
        n = config.image_size
        self.cameras = EnvCameras(self.model, self.data, n, config.render_size, wrist=scene.wrist_camera,
                                  top=scene.top_camera)

        self.action_space = action_space(self.workspace)
        self.observation_space = observation_space(n, config.camera_names, config.depth_camera_names)
        self._home_image: np.ndarray | None = None
        self._home_depth: np.ndarray | None = None
        self._target_pose = np.zeros(3)
        self._distractor_poses: list[tuple[float, float, float, float]] = []
        self._outcome = GraspOutcome()
        self._steps = 0

    # ------------------------------------------------------------------ gym API
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        self._log_episode()
        super().reset(seed=seed)
        self._reset_seed = seed
        size = sample_target_size(self.np_random, self.config)
        if not np.array_equal(size, self._target_half_size_m):
            set_box_size(self.model, self._target_geom, size, mass_kg=TARGET_MASS_KG, data=self.data)
            self._target_half_size_m = size
        mujoco.mj_resetData(self.model, self.data)
        self.data.qpos[self._arm_qpos_idx] = PARK_QPOS
        self.data.qpos[self._finger_qpos_idx] = FINGER_MAX_OPENING_M
        self.data.ctrl[:7] = PARK_QPOS
        self.data.ctrl[7:9] = FINGER_MAX_OPENING_M
        self.ik.reset(PARK_QPOS)
        self._place_objects(options)
        self.cameras.new_episode(self.np_random)  # the perspective camera's jitter, if any
        mujoco.mj_forward(self.model, self.data)
        for _ in range(SETTLE_STEPS):
            mujoco.mj_step(self.model, self.data)

        # Rendered with the arm parked, before a random start moves it into the view.
        self._home_image = self.cameras.image(TOP_CAMERA)
        self._home_depth = self.cameras.top_depth() if self.config.depth_camera else None
        self._cmd_arm_q = PARK_QPOS.copy() if self.config.start_pose == "home" else self._place_at_random_start()
        self._cmd_pos = self.data.site_xpos[self._tcp_site].copy()
        self._cmd_yaw = 0.0
        self._target_z0 = float(self.data.xpos[self._target_body][2])
        self._gripper_closed = False
        self._outcome = GraspOutcome()
        self._steps = 0
        self._ik_error_m = 0.0
        if self.config.start_pose == "home":
            live, live_depth = self._home_image, self._home_depth
        else:
            live = self.cameras.image(TOP_CAMERA) if self.config.live_camera else None
            live_depth = self.cameras.top_depth() if self.config.depth_camera and self.config.live_camera else None
        return self._observation(live, live_depth), self._info()

    def step(self, action):
        action = np.asarray(action, dtype=np.float64).reshape(-1)
        if action.shape != (TCP_DIM,):
            raise ValueError(f"action must have {TCP_DIM} values [{', '.join(TCP_FIELDS)}], got shape {action.shape}")
        if not np.all(np.isfinite(action)):
            raise ValueError(f"action contains NaN or inf: {action}")
        action = np.clip(action, self.action_space.low, self.action_space.high)
        target_pos, target_yaw, grip = action[:3], float(action[3]), float(action[4])

        dt = self.config.control_dt_s
        delta = target_pos - self._cmd_pos
        # One scale factor for the whole step keeps the path a straight line under both limits.
        scale = min(
            1.0,
            self.config.max_tcp_speed_m_s * dt / max(float(np.linalg.norm(delta)), 1e-12),
            self.config.max_tcp_z_speed_m_s * dt / max(abs(float(delta[2])), 1e-12),
        )
        self._cmd_pos = self._cmd_pos + delta * scale
        dyaw = target_yaw - self._cmd_yaw
        self._cmd_yaw += float(np.clip(dyaw, -self.config.max_yaw_rate_rad_s * dt, self.config.max_yaw_rate_rad_s * dt))

        q_prev = self._cmd_arm_q
        q_new = self.ik.solve(self._cmd_pos, self._cmd_yaw)
        self._ik_error_m = self.ik.position_error_m(self._cmd_pos)
        finger = FINGER_MAX_OPENING_M * (1.0 - grip)
        closing_now = grip >= 0.5 and not self._gripper_closed
        self._gripper_closed = grip >= 0.5
        if closing_now:
            self._judge_close(target_pos, target_yaw)
        if grip >= 0.5 and not self._outcome.is_stopped:
            # The thesis' stop: the first close freezes its arm, so where the TCP is now decides.
            self._outcome.is_stopped = True
            self._outcome.is_thesis_success = self._tcp_in_grasp_region()
        n = self.config.physics_substeps
        for i in range(n):
            # Interpolating joint targets over the substeps keeps the servo torques smooth.
            self.data.ctrl[:7] = q_prev + (q_new - q_prev) * ((i + 1) / n)
            self.data.ctrl[7:9] = finger
            mujoco.mj_step(self.model, self.data)
        self._cmd_arm_q = q_new

        lifted = float(self.data.xpos[self._target_body][2]) - self._target_z0 >= self.config.success_lift_m
        near_tcp = np.linalg.norm(self.data.xpos[self._target_body] - self.data.site_xpos[self._tcp_site]) < 0.05
        self._outcome.update_hold(bool(lifted and near_tcp and self._gripper_closed), self.config.success_hold_steps)
        self._steps += 1
        if self._steps == self.config.episode_length and not self._outcome.is_stopped:
            self._outcome.is_thesis_success = self._tcp_in_grasp_region()
        is_success = self._outcome.is_success
        terminated = bool(is_success and self.config.terminate_on_success)
        live = self.config.live_camera
        depth = self.cameras.top_depth() if live and self.config.depth_camera else None
        obs = self._observation(self.cameras.image(TOP_CAMERA) if live else None, depth)
        return obs, float(is_success), terminated, False, self._info()

    def _place_objects(self, options: dict | None) -> None:
        """Pose the target (``options["target_pose"]`` or drawn) and the distractors for a new episode."""
        if options and "target_pose" in options:
            # Explicit placement (tests, evaluation grids): [x, y, yaw] in the base frame.
            x, y, yaw = (float(v) for v in options["target_pose"])
            if not self.workspace.contains(x, y):
                raise ValueError(f"target_pose ({x:.3f}, {y:.3f}) m is outside the workspace")
            self._target_pose = np.array([x, y, yaw])
        else:
            self._target_pose = sample_target_pose(self.np_random, self.config, self.workspace, self._target_half_size_m)
        hz = self._target_half_size_m[2]
        a = self._target_qpos_adr
        self.data.qpos[a : a + 3] = [self._target_pose[0], self._target_pose[1], TABLE_TOP_Z_M + hz]
        self.data.qpos[a + 3 : a + 7] = [math.cos(self._target_pose[2] / 2), 0, 0, math.sin(self._target_pose[2] / 2)]

        self._distractor_poses = sample_distractors(
            self.np_random, self.model, self._distractor_geoms, self.workspace, self._target_pose, self._target_half_size_m
        )
        for adr, (x, y, yaw, half_h) in zip(self._distractor_qpos_adr, self._distractor_poses, strict=True):
            self.data.qpos[adr : adr + 3] = [x, y, TABLE_TOP_Z_M + half_h]
            self.data.qpos[adr + 3 : adr + 7] = [math.cos(yaw / 2), 0, 0, math.sin(yaw / 2)]

    def render(self):
        return self.cameras.overview()

    def _log_episode(self) -> None:
        """Append the finished episode to ``config.episode_log`` (if set and the episode took a step)."""
        if not self.config.episode_log or self._steps == 0:
            return
        record = episode_record(self._reset_seed, self._target_pose, self._target_half_size_m, self.grasp_height_now(),
                                self._outcome, self._steps)
        append_episode(self.config.episode_log, record)
        self._steps = 0

    def close(self):
        self._log_episode()
        self.cameras.close()

    # ------------------------------------------------------------------ helpers
    def _observation(self, top: np.ndarray | None, top_depth: np.ndarray | None = None) -> dict:
        pixels = {TOP_CAMERA: top} if self.config.live_camera else {}
        if self.config.home_camera:
            pixels[HOME_CAMERA] = self._home_image.copy()  # a fresh array per observation (users keep them)
        if self.config.wrist_camera:
            pixels[WRIST_CAMERA] = self.cameras.image(WRIST_CAMERA)
        obs = {"pixels": pixels, "agent_pos": self.tcp_state()}
        if self.config.depth_camera:
            depth = {TOP_DEPTH_CAMERA: top_depth} if self.config.live_camera else {}
            if self.config.home_camera:
                depth[HOME_DEPTH_CAMERA] = self._home_depth.copy()
            obs["depth"] = depth
        return obs

    def tcp_state(self) -> np.ndarray:
        """[x, y, z, yaw, gripper] of the TCP (base frame, m, rad, 0 open..1 closed), float32
        (:data:`~lerobot_eam.envs.features.TCP_FIELDS`)."""
        pos = self.data.site_xpos[self._tcp_site]
        xmat = self.data.site_xmat[self._tcp_site].reshape(3, 3)
        yaw = math.atan2(xmat[1, 0], xmat[0, 0])
        opening = float(np.sum(self.data.qpos[self._finger_qpos_idx]))
        gripper = 1.0 - opening / (2 * FINGER_MAX_OPENING_M)
        return np.array([pos[0], pos[1], pos[2], yaw, gripper], dtype=np.float32)

    def grasp_region_half_m(self) -> tuple[float, float]:
        """Half extents (along object x, y) of the target's grasp region, object frame, metres.

        The region a TCP must be inside for the thesis' "reached" metric
        (:func:`~lerobot_eam.envs.grasp_geometry.grasp_region_half_for`), of this episode's target
        (:attr:`target_half_size_m`).
        """
        return grasp_region_half_for(self.config.object, self._target_half_size_m)

    @property
    def target_half_size_m(self) -> np.ndarray:
        """Half extents (object x, y, z) of this episode's target, metres (drawn at reset)."""
        return self._target_half_size_m.copy()

    def grasp_height_now(self) -> float:
        """The TCP height at which to grasp this episode's target, base-frame z above the table top,
        metres: its mid height, never below the table clearance
        (:func:`~lerobot_eam.envs.grasp_geometry.grasp_height_for`). The expert grasps there; for a
        fixed-size object it equals the config's ``grasp_height_m``."""
        return grasp_height_for(self._target_half_size_m[2])

    @property
    def target_pose(self) -> np.ndarray:
        """[x, y, yaw] of the target as placed at reset (base frame, m, rad)."""
        return self._target_pose.copy()

    def target_pose_now(self) -> np.ndarray:
        """Current [x, y, z, yaw] of the target (base frame, m, rad)."""
        pos = self.data.xpos[self._target_body]
        a = self._target_qpos_adr
        return np.array([pos[0], pos[1], pos[2], yaw_from_quat(self.data.qpos[a + 3 : a + 7])])

    def _tcp_in_grasp_region(self) -> bool:
        tcp = self.data.site_xpos[self._tcp_site]
        return tcp_in_grasp_region(self.config.object, self._target_half_size_m, self.target_pose_now(), tcp)

    def _judge_close(self, target_pos: np.ndarray, target_yaw: float) -> None:
        """The reach and aim metrics at the moment the gripper is told to close (see the class docstring)."""
        self._outcome.judge_close(
            obj=self.config.object,
            half_size_m=self._target_half_size_m,
            target_now_xyz_yaw=self.target_pose_now(),
            target_reset_xy_yaw=self._target_pose,
            tcp_xyz=self.data.site_xpos[self._tcp_site],
            tcp_yaw_rad=float(self.tcp_state()[3]),
            cmd_xyz=target_pos,
            cmd_yaw_rad=target_yaw,
            grasp_height_m=self.grasp_height_now(),
            period_rad=self.config.grasp_yaw_period_rad,
            tolerance_deg=self.config.yaw_tolerance_deg,
        )

    def _info(self) -> dict:
        return {
            **self._outcome.info(),
            "target_pose": self._target_pose.astype(np.float32),
            "ik_error_m": float(self._ik_error_m),
        }

    def _place_at_random_start(self) -> np.ndarray:
        """Put the arm at a random start pose (``start_pose="random"``,
        :func:`~lerobot_eam.envs.placement.sample_start_joints`); returns its 7 joint angles."""
        q = sample_start_joints(self.np_random, self.ik, self.workspace, self._target_pose, self.object_in_wrist_view)
        self.ik.reset(q)
        self.data.qpos[self._arm_qpos_idx] = q
        self.data.qvel[:] = 0.0
        self.data.ctrl[:7] = q
        mujoco.mj_forward(self.model, self.data)
        return q

    def wrist_pixel(self, point_m: np.ndarray, tcp_position_m: np.ndarray, tcp_yaw_rad: float) -> np.ndarray | None:
        """(row, col) of a base-frame point in the wrist image for a TCP at that pose pointing straight
        down, or None behind the camera (:meth:`~lerobot_eam.envs.cameras.EnvCameras.wrist_pixel`)."""
        return self.cameras.wrist_pixel(point_m, tcp_position_m, tcp_yaw_rad)

    def object_in_wrist_view(self, tcp_position_m: np.ndarray, tcp_yaw_rad: float, whole: bool = True) -> bool:
        """Whether the target's top face (as it lies now) is in the wrist image, clear of the open
        hand, for a TCP at that pose: all of its 9 corners, edge midpoints and centre
        (``whole``) or at least one of them (near the grasp the object passes under the hand and
        out of the camera's side of the image)."""
        return self.cameras.top_face_in_wrist_view(self.target_pose_now(), self.target_half_size_m, tcp_position_m,
                                                   tcp_yaw_rad, whole)

    def robot_pixels_in_view(self) -> int:
        """Number of top-camera pixels showing any robot geom (segmentation render)."""
        return int(self.cameras.robot_mask(TOP_CAMERA).sum())
