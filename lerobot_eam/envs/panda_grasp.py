"""``lerobot_eam/PandaGrasp-v0``: top-down planar grasping with a simulated Franka Panda."""

from __future__ import annotations

import json
import math
import os

os.environ.setdefault("MUJOCO_GL", "egl")  # headless rendering; must precede the first mujoco import

import gymnasium as gym  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402
from gymnasium import spaces  # noqa: E402

from lerobot_eam.envs.configuration import (  # noqa: E402
    DEFAULT_FPS,
    HOME_CAMERA,
    HOME_DEPTH_CAMERA,
    OBJECT_HEIGHT_RANGE_M,
    RANDOM_HEIGHT,
    TOP_CAMERA,
    TOP_DEPTH_CAMERA,
    WRIST_CAMERA,
    PandaGraspConfig,
    grasp_height_for,
    grasp_region_half_for,
    object_frame_offset_m,
)
from lerobot_eam.envs.ik import TcpIK, tcp_rotation  # noqa: E402
from lerobot_eam.envs.scene import (  # noqa: E402
    ARM_JOINTS,
    DISTRACTOR_PALETTE,
    FINGER_JOINTS,
    FINGER_MAX_OPENING_M,
    PARK_QPOS,
    TABLE_TOP_Z_M,
    TARGET_MASS_KG,
    TOP_CAMERA_HEIGHT_M,
    SceneSpec,
    build_model,
    set_box_size,
)

# Safe bounds of the action [x, y, z, yaw, gripper]: a margin around the workspace, the TCP never
# below 1 cm (the finger tips reach ~7 mm below it), yaw in [-pi/2, pi/2] (the gripper is
# symmetric under a half turn).
ACTION_Z_RANGE_M = (0.01, 0.45)
ACTION_XY_MARGIN_M = 0.05
SETTLE_STEPS = 50  # physics steps at reset so that objects rest on the table
# The yaw errors of ``info`` before the gripper closes: a float (vector envs batch info by type) that
# no error takes, not NaN (NaN != NaN would fail gymnasium's determinism check of ``info``).
NOT_CLOSED = -1.0
# The random start pose (``start_pose="random"``): TCP height above the table and horizontal
# distance from the target's centre, metres. Low enough that the 64 px wrist image resolves the
# object, high enough for a straight approach that descends mostly vertically onto it.
START_HEIGHT_RANGE_M = (0.20, 0.30)
START_MAX_OFFSET_M = 0.10
START_IK_ITERATIONS = 60
START_MAX_TRIES = 200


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
    w, x, y, z = quat_wxyz
    return math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def _rounded_or_none(value: float, digits: int = 3) -> float | None:
    """A yaw error rounded for the JSON log, None for :data:`NOT_CLOSED`."""
    return None if value == NOT_CLOSED else round(float(value), digits)


def _make_renderer(model: mujoco.MjModel, size_px: int) -> mujoco.Renderer:
    try:
        return mujoco.Renderer(model, size_px, size_px)
    except mujoco.FatalError as e:
        raise RuntimeError(
            f"MuJoCo offscreen rendering failed ({e}). Headless machines need MUJOCO_GL=egl (or osmesa) "
            f"set before mujoco is first imported; MUJOCO_GL is {os.environ.get('MUJOCO_GL')!r} here. "
            "Import lerobot_eam before mujoco, or export MUJOCO_GL=egl."
        ) from e


class PandaGraspEnv(gym.Env):
    """Franka Panda grasping one target box among distractors, seen by an aligned top camera.

    Observation (dict):
        ``pixels``: ``{"top": uint8 (H, W, 3)}`` live top image if ``config.live_camera``; plus ``"top_home"`` (image taken at
        reset, arm parked outside the view) if ``config.home_camera``; plus ``"wrist"`` if
        ``config.wrist_camera``.
        ``agent_pos``: float32 [x, y, z, yaw, gripper] of the TCP (base frame, m, rad;
        gripper 0 open .. 1 closed, measured from the finger joints).
        ``depth`` (only if ``config.depth_camera``): ``{"top_depth": float32 (H, W, 1)}`` the live top
        camera's depth as heights above the table top (base-frame z, metres; the table is 0) if
        ``config.live_camera``, plus ``"top_home_depth"`` (taken at reset) if ``config.home_camera``.
        Pixel (r, c) is the same point as in the RGB images.
    Action: float32 [x, y, z, yaw, gripper]: absolute TCP target in the base frame, clipped to
        safe bounds. ``step`` moves the commanded TCP towards it along a straight line under the
        speed limits, solves IK with mink and runs the physics.
    Info: ``is_success`` (target lifted >= ``success_lift_m`` and held between the fingers for
        ``success_hold_steps`` steps), ``is_reached`` (the thesis metric extended by the yaw: when
        the gripper was told to close, the TCP was inside the target's grasp region *and* its yaw
        within ``config.yaw_tolerance_deg`` of the target's), ``is_aimed`` (the commanded (x, y) at
        that moment was inside the grasp region of the object's reset pose *and* the commanded yaw
        within the tolerance of its reset yaw: the policy's aim, whatever the arm then hit),
        ``yaw_error_deg`` (the TCP's yaw against the target's current yaw at that moment) and
        ``cmd_yaw_error_deg`` (the commanded yaw against the target's reset yaw), both degrees in
        [0, period/2] modulo the target's
        :attr:`~lerobot_eam.envs.configuration.PandaGraspConfig.grasp_yaw_period_rad`, and
        :data:`NOT_CLOSED` until the gripper closes; ``height_error_mm`` (|TCP z - the object's
        grasp height| at that moment, :meth:`grasp_height_now`) and ``cmd_height_error_mm`` (the
        same for the commanded z), millimetres, :data:`NOT_CLOSED` until the gripper closes;
        ``target_pose`` [x, y, yaw] at reset, ``ik_error_m``.
        The thesis' velocity-baseline metrics (chapter 6): ``is_stopped`` (the gripper has been
        told to close: a velocity policy's stop) and ``is_thesis_success`` (the TCP was inside the
        target's grasp region, below its top face, at that first close, or, if it never closed,
        after step ``config.episode_length``; no yaw condition, as in the thesis).

        Object size: ``config.object_height`` / ``config.size_jitter`` draw the target's size at
        every reset (:attr:`target_half_size_m`); the compiled model's box is resized in place.

        Because of the yaw condition, a fixed-yaw grasp of a rotated rectangle is neither reached
        nor aimed once the rotation exceeds the tolerance, even with the TCP on the object's centre
        (before the condition existed it counted as reached when the arm was not pushed off).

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
        self.config = config
        self.render_mode = render_mode
        self.metadata = {**self.metadata, "render_fps": config.fps}
        self.workspace = config.workspace
        self.task = f"grasp the red {'cube' if config.object == 'cube' else 'rectangle'}"
        self.task_description = self.task

        scene = SceneSpec(
            workspace=self.workspace,
            target_half_size_m=config.object_half_size_m,
            num_distractors=config.distractors,
            # The random start pose is checked against the wrist camera's view, rendered or not.
            wrist_camera=config.wrist_camera or config.start_pose == "random",
            render_width_px=config.render_size,
            render_height_px=config.render_size,
        )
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
        self._wrist_cam = self.model.camera("wrist").id if scene.wrist_camera else None
        self._hand_mask: np.ndarray | None = None
        self._distractor_geoms = [self.model.geom(f"distractor_{i}_geom").id for i in range(config.distractors)]
        self._distractor_qpos_adr = [
            self.model.joint(f"distractor_{i}_joint").qposadr[0] for i in range(config.distractors)
        ]
        self._robot_geoms = np.array(
            [g for g in range(self.model.ngeom) if self.model.body(self.model.geom_bodyid[g]).name.startswith("panda0_")]
        )

        n = config.image_size
        self._renderer = _make_renderer(self.model, n)
        self._render_renderer: mujoco.Renderer | None = None

        ws = self.workspace
        self.action_space = spaces.Box(
            low=np.array(
                [ws.x_min_m - ACTION_XY_MARGIN_M, ws.y_min_m - ACTION_XY_MARGIN_M, ACTION_Z_RANGE_M[0], -math.pi / 2, 0.0],
                dtype=np.float32,
            ),
            high=np.array(
                [ws.x_max_m + ACTION_XY_MARGIN_M, ws.y_max_m + ACTION_XY_MARGIN_M, ACTION_Z_RANGE_M[1], math.pi / 2, 1.0],
                dtype=np.float32,
            ),
            dtype=np.float32,
        )
        image_space = spaces.Box(0, 255, shape=(n, n, 3), dtype=np.uint8)
        cams = {c: image_space for c in config.camera_names}
        obs_spaces = {
            "pixels": spaces.Dict(cams),
            "agent_pos": spaces.Box(-np.inf, np.inf, shape=(5,), dtype=np.float32),
        }
        if config.depth_camera:
            depth_space = spaces.Box(-np.inf, np.inf, shape=(n, n, 1), dtype=np.float32)
            obs_spaces["depth"] = spaces.Dict({c: depth_space for c in config.depth_camera_names})
        self.observation_space = spaces.Dict(obs_spaces)
        self._home_image: np.ndarray | None = None
        self._home_depth: np.ndarray | None = None
        self._target_pose = np.zeros(3)
        self._distractor_poses: list[tuple[float, float, float, float]] = []

    # ------------------------------------------------------------------ sampling
    def _footprint_half_extent(self, half_x: float, half_y: float, yaw: float) -> tuple[float, float]:
        c, s = abs(math.cos(yaw)), abs(math.sin(yaw))
        return half_x * c + half_y * s, half_x * s + half_y * c

    def _sample_target_yaw(self) -> float:
        if self.config.rotation == "none":
            return 0.0
        if self.config.rotation == "90":
            return math.pi / 2
        return float(self.np_random.uniform(-math.pi / 2, math.pi / 2))

    def _sample_target_size(self) -> np.ndarray:
        """Half extents (object x, y, z) of this episode's target, metres (see the config's
        ``object_height`` and ``size_jitter``); draws nothing for a fixed-size object."""
        cfg = self.config
        hx, hy, hz = cfg.object_half_size_m
        if cfg.object_height == RANDOM_HEIGHT:
            hz = float(self.np_random.uniform(*OBJECT_HEIGHT_RANGE_M)) / 2
        if cfg.size_jitter > 0:
            lo, hi = 1.0 - cfg.size_jitter, 1.0 + cfg.size_jitter
            # A cube keeps a square footprint: its quarter-turn grasp symmetry depends on it.
            kx, ky = (float(self.np_random.uniform(lo, hi)),) * 2 if cfg.object == "cube" else self.np_random.uniform(lo, hi, 2)
            hx, hy = hx * kx, hy * ky
        return np.array([hx, hy, hz], dtype=np.float64)

    def _sample_target(self) -> np.ndarray:
        hx, hy, _ = self._target_half_size_m
        yaw = self._sample_target_yaw()
        ex, ey = self._footprint_half_extent(hx, hy, yaw)
        ws = self.workspace
        rx0, rx1, ry0, ry1 = self.config.region_box_m()
        # The whole object stays inside the image; its centre inside the region.
        lo_x, hi_x = max(rx0, ws.x_min_m + ex), min(rx1, ws.x_max_m - ex)
        lo_y, hi_y = max(ry0, ws.y_min_m + ey), min(ry1, ws.y_max_m - ey)
        if lo_x > hi_x or lo_y > hi_y:
            raise ValueError(
                f"region {self.config.region!r} is too small for a {self.config.object} that must lie fully "
                "inside the workspace"
            )
        return np.array([self.np_random.uniform(lo_x, hi_x), self.np_random.uniform(lo_y, hi_y), yaw])

    def _sample_distractors(self) -> list[tuple[float, float, float, float]]:
        """(x, y, yaw, bounding radius) per distractor; sizes and colours are written to the model."""
        hx, hy, _ = self._target_half_size_m
        placed = [(self._target_pose[0], self._target_pose[1], math.hypot(hx, hy))]
        ws = self.workspace
        poses = []
        for i, g in enumerate(self._distractor_geoms):
            is_box = self.model.geom_type[g] == mujoco.mjtGeom.mjGEOM_BOX
            half_h = float(self.np_random.uniform(0.012, 0.03))
            if is_box:
                half = self.np_random.uniform(0.012, 0.035, size=2)
                self.model.geom_size[g] = [half[0], half[1], half_h]
                radius = float(np.hypot(*half))
            else:
                r = float(self.np_random.uniform(0.012, 0.03))
                self.model.geom_size[g] = [r, half_h, 0.0]
                radius = r
            # Keep the broad phase consistent with the new size.
            self.model.geom_rbound[g] = float(np.linalg.norm([radius, half_h]))
            self.model.geom_aabb[g, 3:] = [radius, radius, half_h]
            colour = DISTRACTOR_PALETTE[int(self.np_random.integers(len(DISTRACTOR_PALETTE)))]
            self.model.geom_rgba[g] = colour
            for _ in range(500):
                x = float(self.np_random.uniform(ws.x_min_m + radius, ws.x_max_m - radius))
                y = float(self.np_random.uniform(ws.y_min_m + radius, ws.y_max_m - radius))
                if all(math.hypot(x - px, y - py) > radius + pr + 0.015 for px, py, pr in placed):
                    break
            else:
                raise RuntimeError(f"could not place distractor {i} without overlap; use fewer distractors")
            yaw = float(self.np_random.uniform(-math.pi, math.pi))
            placed.append((x, y, radius))
            poses.append((x, y, yaw, half_h))
        return poses

    # ------------------------------------------------------------------ gym API
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        self._log_episode()
        super().reset(seed=seed)
        self._reset_seed = seed
        size = self._sample_target_size()
        if not np.array_equal(size, self._target_half_size_m):
            set_box_size(self.model, self._target_geom, size, mass_kg=TARGET_MASS_KG, data=self.data)
            self._target_half_size_m = size
        mujoco.mj_resetData(self.model, self.data)
        self.data.qpos[self._arm_qpos_idx] = PARK_QPOS
        self.data.qpos[self._finger_qpos_idx] = FINGER_MAX_OPENING_M
        self.data.ctrl[:7] = PARK_QPOS
        self.data.ctrl[7:9] = FINGER_MAX_OPENING_M
        self.ik.reset(PARK_QPOS)

        if options and "target_pose" in options:
            # Explicit placement (tests, evaluation grids): [x, y, yaw] in the base frame.
            x, y, yaw = (float(v) for v in options["target_pose"])
            if not self.workspace.contains(x, y):
                raise ValueError(f"target_pose ({x:.3f}, {y:.3f}) m is outside the workspace")
            self._target_pose = np.array([x, y, yaw])
        else:
            self._target_pose = self._sample_target()
        hz = self._target_half_size_m[2]
        a = self._target_qpos_adr
        self.data.qpos[a : a + 3] = [self._target_pose[0], self._target_pose[1], TABLE_TOP_Z_M + hz]
        self.data.qpos[a + 3 : a + 7] = [math.cos(self._target_pose[2] / 2), 0, 0, math.sin(self._target_pose[2] / 2)]

        self._distractor_poses = self._sample_distractors()
        for adr, (x, y, yaw, half_h) in zip(self._distractor_qpos_adr, self._distractor_poses, strict=True):
            self.data.qpos[adr : adr + 3] = [x, y, TABLE_TOP_Z_M + half_h]
            self.data.qpos[adr + 3 : adr + 7] = [math.cos(yaw / 2), 0, 0, math.sin(yaw / 2)]

        mujoco.mj_forward(self.model, self.data)
        for _ in range(SETTLE_STEPS):
            mujoco.mj_step(self.model, self.data)

        # Rendered with the arm parked, before a random start moves it into the view.
        self._home_image = self._render_camera("top")
        self._home_depth = self._render_height() if self.config.depth_camera else None
        self._cmd_arm_q = PARK_QPOS.copy() if self.config.start_pose == "home" else self._place_at_random_start()
        self._cmd_pos = self.data.site_xpos[self._tcp_site].copy()
        self._cmd_yaw = 0.0
        self._target_z0 = float(self.data.xpos[self._target_body][2])
        self._held_steps = 0
        self._gripper_closed = False
        self._is_reached = False
        self._is_success = False
        self._ever_success = False
        self._closed_at_xy: list[float] | None = None
        self._closed_cmd_xy: list[float] | None = None
        self._yaw_error_deg = NOT_CLOSED
        self._cmd_yaw_error_deg = NOT_CLOSED
        self._height_error_mm = self._cmd_height_error_mm = NOT_CLOSED
        self._closed_tcp_z: float | None = None
        self._is_aimed = False
        self._is_stopped = False
        self._is_thesis_success = False
        self._steps = 0
        self._ik_error_m = 0.0
        if self.config.start_pose == "home":
            live, live_depth = self._home_image, self._home_depth
        else:
            live = self._render_camera("top") if self.config.live_camera else None
            live_depth = self._render_height() if self.config.depth_camera and self.config.live_camera else None
        return self._observation(live, live_depth), self._info()

    def step(self, action):
        action = np.asarray(action, dtype=np.float64).reshape(-1)
        if action.shape != (5,):
            raise ValueError(f"action must have 5 values [x, y, z, yaw, gripper], got shape {action.shape}")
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
        if grip >= 0.5 and not self._is_stopped:
            # The thesis' stop: the first close freezes its arm, so where the TCP is now decides.
            self._is_stopped = True
            self._is_thesis_success = self._tcp_in_grasp_region()
        n = self.config.physics_substeps
        for i in range(n):
            # Interpolating joint targets over the substeps keeps the servo torques smooth.
            self.data.ctrl[:7] = q_prev + (q_new - q_prev) * ((i + 1) / n)
            self.data.ctrl[7:9] = finger
            mujoco.mj_step(self.model, self.data)
        self._cmd_arm_q = q_new

        lifted = float(self.data.xpos[self._target_body][2]) - self._target_z0 >= self.config.success_lift_m
        near_tcp = np.linalg.norm(self.data.xpos[self._target_body] - self.data.site_xpos[self._tcp_site]) < 0.05
        self._held_steps = self._held_steps + 1 if (lifted and near_tcp and self._gripper_closed) else 0
        self._is_success = self._held_steps >= self.config.success_hold_steps
        self._ever_success = self._ever_success or self._is_success
        self._steps += 1
        if self._steps == self.config.episode_length and not self._is_stopped:
            self._is_thesis_success = self._tcp_in_grasp_region()
        terminated = bool(self._is_success and self.config.terminate_on_success)
        live = self.config.live_camera
        depth = self._render_height() if live and self.config.depth_camera else None
        obs = self._observation(self._render_camera("top") if live else None, depth)
        return obs, float(self._is_success), terminated, False, self._info()

    def render(self):
        if self._render_renderer is None:
            s = self.config.render_size
            self._render_renderer = _make_renderer(self.model, s)
        self._render_renderer.update_scene(self.data, "overview")
        return self._render_renderer.render().copy()

    def _log_episode(self) -> None:
        if not self.config.episode_log or getattr(self, "_steps", 0) == 0:
            return
        rec = {
            "pid": os.getpid(),
            "seed": self._reset_seed,
            "target_pose": [round(float(v), 5) for v in self._target_pose],
            "target_half_size_m": [round(float(v), 5) for v in self._target_half_size_m],
            "grasp_height_m": round(self.grasp_height_now(), 5),
            "tcp_xy_at_close": self._closed_at_xy,
            "cmd_xy_at_close": self._closed_cmd_xy,
            "yaw_error_deg": _rounded_or_none(self._yaw_error_deg),
            "cmd_yaw_error_deg": _rounded_or_none(self._cmd_yaw_error_deg),
            "tcp_z_at_close": self._closed_tcp_z,
            "height_error_mm": _rounded_or_none(self._height_error_mm, 2),
            "cmd_height_error_mm": _rounded_or_none(self._cmd_height_error_mm, 2),
            "is_reached": bool(self._is_reached),
            "is_aimed": bool(self._is_aimed),
            "is_thesis_success": bool(self._is_thesis_success),
            "is_stopped": bool(self._is_stopped),
            "is_success": bool(self._ever_success),
            "steps": self._steps,
        }
        path = os.path.abspath(self.config.episode_log)
        os.makedirs(os.path.dirname(path), exist_ok=True)
        # One short O_APPEND write per episode: safe with several env processes on one file.
        with open(path, "a") as f:
            f.write(json.dumps(rec) + "\n")
        self._steps = 0

    def close(self):
        self._log_episode()
        for r in (self._renderer, self._render_renderer):
            if r is not None:
                r.close()
        self._render_renderer = None

    # ------------------------------------------------------------------ helpers
    def _render_camera(self, camera: str) -> np.ndarray:
        self._renderer.update_scene(self.data, camera)
        return self._renderer.render().copy()

    def _render_height(self) -> np.ndarray:
        """The top camera's depth as heights above the table top, float32 (H, W, 1), metres.

        The camera is orthographic and looks straight down from ``TOP_CAMERA_HEIGHT_M``, so a
        pixel's depth is its distance along -z and the height is the camera's z minus it.
        """
        depth = self._render_in_mode("top", "depth")
        return (TOP_CAMERA_HEIGHT_M - TABLE_TOP_Z_M - depth).astype(np.float32)[..., None]

    def _render_in_mode(self, camera: str, mode: str) -> np.ndarray:
        """One render of ``camera`` in the renderer's ``"depth"`` or ``"segmentation"`` mode."""
        getattr(self._renderer, f"enable_{mode}_rendering")()
        try:
            self._renderer.update_scene(self.data, camera)
            return self._renderer.render()
        finally:
            getattr(self._renderer, f"disable_{mode}_rendering")()

    def _observation(self, top: np.ndarray | None, top_depth: np.ndarray | None = None) -> dict:
        pixels = {TOP_CAMERA: top} if self.config.live_camera else {}
        if self.config.home_camera:
            pixels[HOME_CAMERA] = self._home_image.copy()  # a fresh array per observation (users keep them)
        if self.config.wrist_camera:
            pixels[WRIST_CAMERA] = self._render_camera("wrist")
        obs = {"pixels": pixels, "agent_pos": self.tcp_state()}
        if self.config.depth_camera:
            depth = {TOP_DEPTH_CAMERA: top_depth} if self.config.live_camera else {}
            if self.config.home_camera:
                depth[HOME_DEPTH_CAMERA] = self._home_depth.copy()
            obs["depth"] = depth
        return obs

    def tcp_state(self) -> np.ndarray:
        """[x, y, z, yaw, gripper] of the TCP (base frame, m, rad, 0 open..1 closed), float32."""
        pos = self.data.site_xpos[self._tcp_site]
        xmat = self.data.site_xmat[self._tcp_site].reshape(3, 3)
        yaw = math.atan2(xmat[1, 0], xmat[0, 0])
        opening = float(np.sum(self.data.qpos[self._finger_qpos_idx]))
        gripper = 1.0 - opening / (2 * FINGER_MAX_OPENING_M)
        return np.array([pos[0], pos[1], pos[2], yaw, gripper], dtype=np.float32)

    def grasp_region_half_m(self) -> tuple[float, float]:
        """Half extents (along object x, y) of the target's grasp region, object frame, metres.

        The region a TCP must be inside for the thesis' "reached" metric
        (:func:`~lerobot_eam.envs.configuration.grasp_region_half_for`), of this episode's target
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
        (:func:`~lerobot_eam.envs.configuration.grasp_height_for`). The expert grasps there; for a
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

    def _in_grasp_region(self, px: float, py: float, x: float, y: float, yaw: float) -> bool:
        """Whether base-frame point (px, py) lies in the grasp region of an object at (x, y, yaw)."""
        u, v = object_frame_offset_m(px, py, x, y, yaw)
        gx, gy = self.grasp_region_half_m()
        return bool(abs(u) <= gx and abs(v) <= gy)

    def _tcp_in_grasp_region(self) -> bool:
        x, y, z, yaw = self.target_pose_now()
        tcp = self.data.site_xpos[self._tcp_site]
        top_z = z + self._target_half_size_m[2]
        return self._in_grasp_region(tcp[0], tcp[1], x, y, yaw) and bool(tcp[2] <= top_z)

    def _judge_close(self, target_pos: np.ndarray, target_yaw: float) -> None:
        """The reach and aim metrics at the moment the gripper is told to close (see the class docstring)."""
        period, tol = self.config.grasp_yaw_period_rad, self.config.yaw_tolerance_deg
        # Thesis metric: where the TCP is at that moment; the yaw is judged against the object as
        # it lies then (the fingers may already have turned it).
        self._yaw_error_deg = yaw_error_deg(float(self.tcp_state()[3]), float(self.target_pose_now()[3]), period)
        self._is_reached = self._tcp_in_grasp_region() and self._yaw_error_deg <= tol
        self._closed_at_xy = [round(float(v), 5) for v in self.data.site_xpos[self._tcp_site][:2]]
        # The policy's own accuracy, free of the arm's physics: the command against the reset pose
        # it was planned from (a gripper landing off-yaw can push a correctly aimed object away).
        self._closed_cmd_xy = [round(float(v), 5) for v in target_pos[:2]]
        self._cmd_yaw_error_deg = yaw_error_deg(target_yaw, float(self._target_pose[2]), period)
        in_region = self._in_grasp_region(target_pos[0], target_pos[1], *self._target_pose)
        self._is_aimed = in_region and self._cmd_yaw_error_deg <= tol
        ideal_z = self.grasp_height_now()
        tcp_z = float(self.data.site_xpos[self._tcp_site][2])
        self._closed_tcp_z = round(tcp_z, 5)
        self._height_error_mm = abs(tcp_z - ideal_z) * 1000.0
        self._cmd_height_error_mm = abs(float(target_pos[2]) - ideal_z) * 1000.0

    def _info(self) -> dict:
        return {
            "is_success": bool(self._is_success),
            "is_reached": bool(self._is_reached),
            "is_aimed": bool(self._is_aimed),
            "is_thesis_success": bool(self._is_thesis_success),
            "is_stopped": bool(self._is_stopped),
            "yaw_error_deg": float(self._yaw_error_deg),
            "cmd_yaw_error_deg": float(self._cmd_yaw_error_deg),
            "height_error_mm": float(self._height_error_mm),
            "cmd_height_error_mm": float(self._cmd_height_error_mm),
            "target_pose": self._target_pose.astype(np.float32),
            "ik_error_m": float(self._ik_error_m),
        }

    def _place_at_random_start(self) -> np.ndarray:
        """Put the arm at a random start pose (``start_pose="random"``); returns its 7 joint angles.

        Rejection sampling from ``np_random``: a TCP position above the target (height
        :data:`START_HEIGHT_RANGE_M`, within :data:`START_MAX_OFFSET_M` horizontally, inside the
        workspace) pointing straight down at yaw 0, kept when IK reaches it within 2 mm and the
        target's top face lies inside the wrist image.
        """
        ws, (tx, ty, _) = self.workspace, self._target_pose
        for _ in range(START_MAX_TRIES):
            r = START_MAX_OFFSET_M * math.sqrt(self.np_random.uniform())
            a = self.np_random.uniform(-math.pi, math.pi)
            pos = np.array([
                float(np.clip(tx + r * math.cos(a), ws.x_min_m, ws.x_max_m)),
                float(np.clip(ty + r * math.sin(a), ws.y_min_m, ws.y_max_m)),
                self.np_random.uniform(*START_HEIGHT_RANGE_M),
            ])
            self.ik.reset(PARK_QPOS)
            q = self.ik.solve(pos, 0.0, iterations=START_IK_ITERATIONS)
            if self.ik.position_error_m(pos) < 2e-3 and self.object_in_wrist_view(pos, 0.0):
                break
        else:
            raise RuntimeError(f"no random start pose sees the target at ({tx:.3f}, {ty:.3f}) m from the wrist camera")
        self.ik.reset(q)
        self.data.qpos[self._arm_qpos_idx] = q
        self.data.qvel[:] = 0.0
        self.data.ctrl[:7] = q
        mujoco.mj_forward(self.model, self.data)
        return q

    def wrist_pixel(self, point_m: np.ndarray, tcp_position_m: np.ndarray, tcp_yaw_rad: float) -> np.ndarray | None:
        """(row, col) of a base-frame point in the wrist image for a TCP at that pose pointing
        straight down (pixels, float; row 0 at the top), or None when the point is behind the camera.

        The camera is rigidly mounted on the hand, so its pose follows from the TCP's; this is how
        a planned path is checked for keeping the object in view before the arm moves.
        """
        if self._wrist_cam is None:
            raise RuntimeError("this env has no wrist camera: set wrist_camera=True (or start_pose='random')")
        r_tcp = self.data.site_xmat[self._tcp_site].reshape(3, 3)
        r_cam = self.data.cam_xmat[self._wrist_cam].reshape(3, 3)
        offset = r_tcp.T @ (self.data.cam_xpos[self._wrist_cam] - self.data.site_xpos[self._tcp_site])
        r_plan = tcp_rotation(tcp_yaw_rad)
        cam_pos = np.asarray(tcp_position_m, dtype=np.float64) + r_plan @ offset
        local = (r_plan @ r_tcp.T @ r_cam).T @ (np.asarray(point_m, dtype=np.float64) - cam_pos)
        if local[2] >= 0.0:  # MuJoCo cameras look along their -z
            return None
        n = self.config.image_size
        focal_px = 0.5 * n / math.tan(math.radians(self.model.cam_fovy[self._wrist_cam]) / 2)
        return np.array([n / 2 - focal_px * local[1] / -local[2], n / 2 + focal_px * local[0] / -local[2]])

    def object_in_wrist_view(self, tcp_position_m: np.ndarray, tcp_yaw_rad: float, whole: bool = True) -> bool:
        """Whether the target's top face (as it lies now) is in the wrist image, clear of the open
        hand, for a TCP at that pose: all of its 9 corners, edge midpoints and centre
        (``whole``) or at least one of them (near the grasp the object passes under the hand and
        out of the camera's side of the image)."""
        x, y, z, yaw = self.target_pose_now()
        hx, hy, hz = self.target_half_size_m
        c, s = math.cos(yaw), math.sin(yaw)
        hand = self._wrist_hand_mask()
        n = self.config.image_size
        seen = []
        for u in (-hx, 0.0, hx):
            for v in (-hy, 0.0, hy):
                px = self.wrist_pixel(np.array([x + c * u - s * v, y + s * u + c * v, z + hz]), tcp_position_m, tcp_yaw_rad)
                seen.append(px is not None and bool(np.all((px >= 0) & (px < n))) and not hand[int(px[0]), int(px[1])])
        return all(seen) if whole else any(seen)

    def _wrist_hand_mask(self) -> np.ndarray:
        """Wrist-image pixels (bool, H x W) showing the robot: the hand and the fingers, open.

        Fixed for the rigidly mounted camera, so rendered once, at the first call (from
        :meth:`reset`, fingers open), and dilated by a pixel.
        """
        if self._hand_mask is None:
            robot = self._robot_mask("wrist")
            grown = robot.copy()
            grown[1:] |= robot[:-1]
            grown[:-1] |= robot[1:]
            grown[:, 1:] |= grown[:, :-1].copy()
            grown[:, :-1] |= grown[:, 1:].copy()
            self._hand_mask = grown
        return self._hand_mask

    def _robot_mask(self, camera: str) -> np.ndarray:
        """Pixels (bool, H x W) of ``camera``'s image showing any robot geom (segmentation render)."""
        seg = self._render_in_mode(camera, "segmentation")
        return np.isin(seg[..., 0], self._robot_geoms) & (seg[..., 1] == mujoco.mjtObj.mjOBJ_GEOM)

    def robot_pixels_in_view(self) -> int:
        """Number of top-camera pixels showing any robot geom (segmentation render)."""
        return int(self._robot_mask("top").sum())
