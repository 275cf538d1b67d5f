"""Configuration of the Panda grasping env: the single source of truth for its parameters.

The LeRobot env config (`eam_panda`, ``lerobot_eam.envs.lerobot_env``) inherits these fields, so
``lerobot-eval --env.type=eam_panda --env.object=rect --env.rotation=random --env.region=full
--env.distractors=3`` sets exactly the fields below. The EAM policy config takes its defaults
for what it shares with the env (workspace, camera yaw, control rate, grasp height, image key)
from here, and checks them against the env config a training dataset records
(:data:`GENERATION_FILE`, read by :func:`recorded_env_config`).
"""

from __future__ import annotations

import json
import logging
import math
from dataclasses import dataclass, fields
from pathlib import Path

from lerobot_eam.envs.features import (
    HOME_CAMERA,
    HOME_DEPTH_CAMERA,
    HOME_DEPTH_KEY,
    HOME_IMAGE_KEY,
    TOP_CAMERA,
    TOP_DEPTH_CAMERA,
    WRIST_CAMERA,
    image_key,
)
from lerobot_eam.envs.grasp_geometry import (
    GRIPPER_OPENING_M,
    MAX_SIZE_JITTER,
    MIN_FINGER_CLEARANCE_M,
    MIN_GRASP_HEIGHT_M,
    OBJECT_HALF_SIZES_M,
    OBJECT_HEIGHT_RANGE_M,
    grasp_height_for,
)
from lerobot_eam.envs.perspective import CAMERAS, PERSPECTIVE, PERSPECTIVE_FIELDS, validate_camera
from lerobot_eam.envs.regions import region_box_m
from lerobot_eam.envs.schedule import DEFAULT_FPS, GraspSchedule
from lerobot_eam.envs.tasks import GRASP_TASK, canonical_task, episode_steps, task_object, validate_task
from lerobot_eam.workspace import IMAGE_SIZE_PX, Workspace, WorkspaceConfig

logger = logging.getLogger(__name__)

OBJECTS = ("cube", "rect")
ROTATIONS = ("none", "90", "random")
START_POSES = ("home", "random")
RANDOM_HEIGHT = "random"

# A generated dataset's record of its generation parameters, env config included, relative to
# the dataset root (written by ``datasets_gen``).
GENERATION_FILE = "meta/eam_generation.json"


# Fields added after datasets were recorded without them, whose defaults behave as before: at their
# defaults a generation identity leaves them out, so those datasets keep their identity (they
# still ``--resume``) and the experiment caches keyed by it keep their names.
OMITTED_AT_DEFAULT = ("object_height", "size_jitter", "depth_camera", "start_pose", "camera", *PERSPECTIVE_FIELDS, "markers",
                      "task")


@dataclass
class PandaGraspConfig(WorkspaceConfig):
    """Parameters of ``lerobot_eam/PandaGrasp-v0``.

    Attributes:
        task: ``"grasp"`` (the default: pick and lift the target) or a pick-and-place task,
            ``"stack"``, ``"place"``, ``"pyramid"`` (:mod:`lerobot_eam.envs.tasks`; the gym id
            ``"PandaGrasp-v0"`` also means grasp). A task fixes its object (``place``: the rectangle).
        object: target shape, ``"cube"`` (4 cm) or ``"rect"`` (9 x 3 x 4 cm box).
        object_height: the target's height: None (the default) keeps the object's own 4 cm; a number
            (or its string, as the CLI gives it) is a height in metres within
            :data:`OBJECT_HEIGHT_RANGE_M`; ``"random"`` draws it uniformly from that range at every
            reset (from the reset seed's generator, so a seed always gives the same object).
        size_jitter: footprint variation, a fraction in [0, :data:`MAX_SIZE_JITTER`]: at each reset
            the cube's side, or the rectangle's length and width independently, are scaled by a
            factor drawn uniformly from [1 - size_jitter, 1 + size_jitter]. 0 (the default) keeps
            today's objects. The bound keeps the grasped side within the gripper opening with a
            margin (see :data:`MAX_SIZE_JITTER`).
        depth_camera: also observe the top camera's depth, metres (``obs["depth"]``: ``"top_depth"``
            live if ``live_camera``, ``"top_home_depth"`` at reset if ``home_camera``; float32
            (H, W, 1)): heights above the table top (the table is 0) from the orthographic camera,
            z-depth (distance along the optical axis, as an RGB-D camera reports it) from the
            perspective one.
        rotation: target yaw at reset: ``"none"`` (0), ``"90"`` (pi/2), ``"random"`` (U[-pi/2, pi/2]).
        distractors: number of other shapes (boxes/cylinders of random size and non-red colour)
            placed anywhere in the workspace without overlapping the target.
        region: where the target spawns: ``"full"``, ``"lower20"`` (the lower 20 % of the image,
            i.e. the strip nearest the robot, thesis 8.3), ``"left"`` / ``"right"`` (image halves),
            or ``"box:x_min,x_max,y_min,y_max"`` in metres (base frame).
        image_size: side of the square top image = action map, pixels.
        workspace_*: the workspace rectangle in the base frame, metres.
        camera_yaw_deg: yaw of the top camera about the workspace centre (thesis 8.1). With the
            perspective camera it turns only the workspace grid (the map a rectifying policy builds).
        camera: the top camera: ``"orthographic"`` (the default: straight down, its image exactly
            the workspace, the thesis' Assumption 1) or ``"perspective"``, a pinhole camera (the
            orthographic view stays in the scene as camera ``top_orthographic``).
        camera_x_m, camera_y_m, camera_z_m, camera_tilt_deg, camera_pan_deg, camera_fov_deg: the
            perspective camera's centre (base frame, metres; by default beyond the workspace's far
            edge, off to the side, 85 cm up), its optical axis' tilt from straight down and heading
            on the table (base-frame yaw the image's up points along; default 34 deg towards the
            workspace centre), its field of view (degrees; :mod:`lerobot_eam.envs.perspective`).
        camera_k1, camera_k2: radial lens distortion of its images (OpenCV's k1, k2), applied by
            resampling MuJoCo's ideal render.
        camera_jitter_m, camera_jitter_deg: per-episode pose jitter, drawn at every reset from the
            reset seed's generator (after the objects): each position coordinate moves by
            U[-j, j] metres, tilt, pan and roll by U[-j, j] degrees.
        markers: lay the calibration board (:mod:`lerobot_eam.marker_board`) on the table, visual
            only: what ``python -m lerobot_eam.calibrate --render`` photographs.
        live_camera: return the live top image every step (key ``top``). Off, steps render
            nothing and only ``top_home`` (rendered once, at reset) is returned: all a map
            policy that plans once from the home view reads, and much cheaper per step
            (offscreen rendering dominates a step on CPU).
        home_camera: also return the top image taken at reset (key ``top_home``): once the arm
            moves it hides the workspace, and EAM predicts from the unoccluded home view.
        wrist_camera: also return an eye-in-hand image (key ``wrist``), same size.
        fps: control rate, Hz; each step runs ``physics_substeps`` MuJoCo steps of 1/(fps*substeps) s.
        max_tcp_speed_m_s / max_tcp_z_speed_m_s / max_yaw_rate_rad_s: speed limits of the
            straight-line TCP motion (overall, vertical, yaw). The vertical limit is the lower
            one because a fast lift near the robot base swings the folded arm enough to shake a
            rectangle out of the fingers.
        start_pose: where the TCP starts at reset: ``"home"`` (the parked arm, outside the top
            camera's view) or ``"random"`` (thesis 5.1: the gripper pointing straight down at yaw 0,
            at a random position above the workspace from which the whole top face of the target
            projects into the wrist camera's image; drawn from the reset seed, after the objects).
            Either way ``top_home`` is rendered with the arm parked, before it moves to a random
            start, so EAM sees the same unoccluded view.
        episode_length: steps before truncation (``max_episode_steps``). The thesis' success
            (``is_thesis_success``) is also judged at this step when the gripper never closed.
        terminate_on_success: end the episode once the object is lifted and held.
        render_size: side of ``render()`` frames (overview camera), pixels.
        yaw_tolerance_deg: the largest grasp yaw error, degrees, that ``is_reached`` and
            ``is_aimed`` accept (errors reduced modulo :attr:`grasp_yaw_period_rad`). The default
            is the largest yaw offset at which the scripted expert still lifts every randomly
            rotated rectangle (``benchmarks/bench_yaw_tolerance.py``; RESULTS.md, section
            "Yaw tolerance").
        episode_log: if set, a JSONL file to which every finished episode appends its seed, true
            target pose and half size, TCP and commanded (x, y) at the close, the TCP's and the
            commanded yaw error at the close (``yaw_error_deg``, ``cmd_yaw_error_deg``), the TCP's
            and the commanded height error at the close against the object's grasp height
            (``height_error_mm``, ``cmd_height_error_mm``), ``is_reached``, ``is_aimed``,
            ``is_thesis_success``, ``is_stopped`` and ``is_success`` (how the thesis' metrics get
            out of ``lerobot-eval``, which only aggregates success).
    """

    task: str = GRASP_TASK
    object: str = "cube"
    object_height: str | None = None
    size_jitter: float = 0.0
    rotation: str = "none"
    distractors: int = 0
    region: str = "full"
    image_size: int = IMAGE_SIZE_PX
    live_camera: bool = True
    home_camera: bool = True
    wrist_camera: bool = False
    depth_camera: bool = False
    fps: int = DEFAULT_FPS
    physics_substeps: int = 50
    max_tcp_speed_m_s: float = 0.6
    max_tcp_z_speed_m_s: float = 0.25
    max_yaw_rate_rad_s: float = 3.0
    start_pose: str = "home"
    episode_length: int = 45
    terminate_on_success: bool = True
    render_size: int = 256
    success_lift_m: float = 0.05
    success_hold_steps: int = 2
    yaw_tolerance_deg: float = 20.0
    episode_log: str | None = None
    camera: str = "orthographic"
    camera_x_m: float = 1.0
    camera_y_m: float = 0.3
    camera_z_m: float = 0.85
    camera_tilt_deg: float = 34.0
    camera_pan_deg: float = -148.0
    camera_fov_deg: float = 45.0
    camera_k1: float = 0.0
    camera_k2: float = 0.0
    camera_jitter_m: float = 0.0
    camera_jitter_deg: float = 0.0
    markers: bool = False

    def __post_init__(self) -> None:
        if isinstance(self.object_height, (int, float)) and not isinstance(self.object_height, bool):
            # One spelling for the record: the CLI gives a string, Python callers may pass a number.
            self.object_height = repr(float(self.object_height))
        self.task = canonical_task(self.task)
        self.object = task_object(self.task, self.object)
        self.validate()

    def validate(self) -> None:
        if self.object not in OBJECTS:
            raise ValueError(f"object must be one of {OBJECTS}, got {self.object!r}")
        self.object_height_m  # noqa: B018  (validates object_height)
        if not (isinstance(self.size_jitter, (int, float)) and 0.0 <= self.size_jitter <= MAX_SIZE_JITTER):
            raise ValueError(
                f"size_jitter must be a fraction in [0, {MAX_SIZE_JITTER}] (the grasped side must fit the "
                f"{GRIPPER_OPENING_M * 100:g} cm gripper opening with {MIN_FINGER_CLEARANCE_M * 1000:g} mm per "
                f"finger to spare), got {self.size_jitter!r}"
            )
        if self.rotation not in ROTATIONS:
            raise ValueError(f"rotation must be one of {ROTATIONS}, got {self.rotation!r}")
        if not isinstance(self.distractors, int) or self.distractors < 0 or self.distractors > 8:
            raise ValueError(f"distractors must be an integer in [0, 8], got {self.distractors!r}")
        if not (self.live_camera or self.home_camera or self.wrist_camera):
            raise ValueError("live_camera, home_camera and wrist_camera are all off: the env would observe no image")
        if self.depth_camera and not (self.live_camera or self.home_camera):
            raise ValueError("depth_camera needs live_camera or home_camera: depth comes from the top camera")
        if self.image_size < 8 or self.image_size > 1024:
            raise ValueError(f"image_size must be in [8, 1024] px, got {self.image_size}")
        if self.fps <= 0 or self.physics_substeps <= 0:
            raise ValueError(f"fps and physics_substeps must be positive, got {self.fps}, {self.physics_substeps}")
        if self.start_pose not in START_POSES:
            raise ValueError(f"start_pose must be one of {START_POSES}, got {self.start_pose!r}")
        if self.episode_length < 1:
            raise ValueError(f"episode_length must be >= 1, got {self.episode_length}")
        half_period_deg = math.degrees(self.grasp_yaw_period_rad) / 2
        if not 0.0 <= self.yaw_tolerance_deg <= half_period_deg:
            raise ValueError(
                f"yaw_tolerance_deg must be in [0, {half_period_deg:g}] for a {self.object} (a yaw error is at "
                f"most half its grasp period), got {self.yaw_tolerance_deg}"
            )
        self.workspace  # noqa: B018  (validates the rectangle)
        self.region_box_m()  # validates the region string
        validate_camera(self)
        validate_task(self)

    @property
    def camera_names(self) -> list[str]:
        """The keys of ``obs["pixels"]``, in order (datasets store them as ``observation.images.<key>``)."""
        return (
            ([TOP_CAMERA] if self.live_camera else [])
            + ([HOME_CAMERA] if self.home_camera else [])
            + ([WRIST_CAMERA] if self.wrist_camera else [])
        )

    @property
    def depth_camera_names(self) -> list[str]:
        """The keys of ``obs["depth"]``, in order (empty unless ``depth_camera``); a dataset stores them
        as ``observation.images.<key>``, flagged as depth maps."""
        if not self.depth_camera:
            return []
        return ([TOP_DEPTH_CAMERA] if self.live_camera else []) + ([HOME_DEPTH_CAMERA] if self.home_camera else [])

    @property
    def workspace(self) -> Workspace:
        return self.make_workspace(self.image_size)

    @property
    def object_height_m(self) -> float | None:
        """The fixed target height, metres; None for ``object_height="random"``. Validates the field."""
        value = self.object_height
        if value is None:
            return 2 * OBJECT_HALF_SIZES_M[self.object][2]
        if value == RANDOM_HEIGHT:
            return None
        lo, hi = OBJECT_HEIGHT_RANGE_M
        try:
            height = float(value)
        except (TypeError, ValueError):
            height = math.nan
        if not lo <= height <= hi:  # also refuses NaN
            raise ValueError(
                f"object_height must be a height in metres within [{lo}, {hi}] or {RANDOM_HEIGHT!r} "
                f"(uniform over that range per episode), got {value!r}"
            )
        return height

    @property
    def object_half_size_m(self) -> tuple[float, float, float]:
        """Nominal half extents (object x, y, z) of the target, metres: the object's footprint and
        :attr:`object_height_m` (the middle of :data:`OBJECT_HEIGHT_RANGE_M` for ``"random"``).
        The env draws each episode's size around it (``PandaGraspEnv.target_half_size_m``)."""
        hx, hy, _ = OBJECT_HALF_SIZES_M[self.object]
        height = self.object_height_m
        if height is None:
            height = sum(OBJECT_HEIGHT_RANGE_M) / 2
        return hx, hy, round(height / 2, 9)  # round: (0.02 + 0.10) / 4 is not 0.03 in floats

    @property
    def varies_object_size(self) -> bool:
        """Whether the target's size is drawn per episode (random height or size jitter)."""
        return self.object_height == RANDOM_HEIGHT or self.size_jitter > 0

    @property
    def grasp_yaw_period_rad(self) -> float:
        """Period of the target's grasp yaw, radians: a parallel-jaw grasp at yaw and yaw + pi is
        the same grasp, and a cube also looks the same after a quarter turn, so grasps at yaw and
        yaw + period are equivalent (pi/2 for the cube, pi for the rectangle). Labels and yaw
        errors are reduced modulo this period."""
        return math.pi / 2 if self.object == "cube" else math.pi

    @property
    def episode_steps(self) -> int:
        """Steps before truncation (``max_episode_steps``): ``episode_length``, per primitive scaled
        for a pick-and-place task (:func:`~lerobot_eam.envs.tasks.episode_steps`)."""
        return episode_steps(self.task, self.episode_length)

    @property
    def control_dt_s(self) -> float:
        return 1.0 / self.fps

    @property
    def grasp_height_m(self) -> float:
        """Fixed TCP height of a grasp, base-frame z above the table top, metres: the nominal target's
        grasp height (:func:`grasp_height_for`; with ``object_height="random"`` that of the range's
        middle height, the best single height for a uniform draw). The expert grasps each episode's
        own object at ``PandaGraspEnv.grasp_height_now()``, which equals this for fixed-size
        objects; the EAM policy, which decodes (x, y) and yaw but not the height, takes its
        default from here."""
        return grasp_height_for(self.object_half_size_m[2])

    @property
    def schedule(self) -> GraspSchedule:
        """The expert's grasp schedule at this env's control rate."""
        return GraspSchedule().scaled_to_fps(self.fps)

    def region_box_m(self) -> tuple[float, float, float, float]:
        """Spawn region of the objects' centres as (x_min, x_max, y_min, y_max), base frame, metres
        (:func:`~lerobot_eam.envs.regions.region_box_m`)."""
        return region_box_m(self.region, self.workspace)

    def to_dict(self) -> dict:
        return {f.name: getattr(self, f.name) for f in fields(PandaGraspConfig)}

    def identity_dict(self) -> dict:
        """:meth:`to_dict` without the fields of :data:`OMITTED_AT_DEFAULT` that hold their default (a
        perspective camera's fields are all kept): what a dataset's generation identity records."""
        default, kept = PandaGraspConfig(), PERSPECTIVE_FIELDS if self.camera == PERSPECTIVE else ()
        return {k: v for k, v in self.to_dict().items() if k not in OMITTED_AT_DEFAULT or k in kept or v != getattr(default, k)}

    @classmethod
    def from_dict(cls, values: dict) -> PandaGraspConfig:
        names = {f.name for f in fields(cls)}
        unknown = set(values) - names
        if unknown:
            raise ValueError(f"unknown PandaGraspConfig fields: {sorted(unknown)}")
        return cls(**values)


def recorded_env_config(dataset_root: str | Path) -> PandaGraspConfig | None:
    """The env config a dataset was generated with, from its :data:`GENERATION_FILE`.

    None when the dataset has no record: datasets not made by ``datasets_gen``, or made by it and
    then edited with LeRobot's tools (``lerobot-edit-dataset --operation.type merge`` keeps only
    LeRobot's own metadata). Fields the record has and this version does not know are ignored
    with a warning, fields it lacks take their defaults.
    """
    path = Path(dataset_root) / GENERATION_FILE
    if not path.is_file():
        return None
    try:
        env = json.loads(path.read_text())["identity"]["env"]
    except (json.JSONDecodeError, KeyError, TypeError) as e:
        raise ValueError(f"{path} is not a generation record with an env config ({e!r}): regenerate the dataset") from e
    known = {f.name for f in fields(PandaGraspConfig)}
    unknown = sorted(set(env) - known)
    if unknown:
        logger.warning("%s: ignoring env fields this version does not know: %s", path, unknown)
    return PandaGraspConfig(**{k: v for k, v in env.items() if k in known})


# The config's own names, then the ones it re-exports from their homes (``lerobot_eam.envs.features``,
# ``lerobot_eam.envs.grasp_geometry``) for modules that read them beside the config.
__all__ = [
    "DEFAULT_FPS",
    "GENERATION_FILE",
    "OBJECTS",
    "CAMERAS",
    "RANDOM_HEIGHT",
    "ROTATIONS",
    "START_POSES",
    "GraspSchedule",
    "PandaGraspConfig",
    "recorded_env_config",
    "HOME_CAMERA",
    "HOME_DEPTH_KEY",
    "HOME_IMAGE_KEY",
    "MIN_GRASP_HEIGHT_M",
    "WRIST_CAMERA",
    "grasp_height_for",
    "image_key",
]
