"""The env's observation and action layout, and the keys a LeRobot dataset stores them under.

The action and the TCP state (``obs["agent_pos"]``, a dataset's ``observation.state``) are vectors
of :data:`TCP_FIELDS`; the cameras are keys of ``obs["pixels"]`` and ``obs["depth"]``, stored as
``image_key(camera)``; the expert's grasp is a per-frame label under :data:`GRASP_TARGET_KEY`.
"""

from __future__ import annotations

import math

import numpy as np
from gymnasium import spaces
from lerobot.utils.constants import OBS_IMAGES

from lerobot_eam.workspace import Workspace

# The fields of the env's action and of its TCP state, in order: the TCP position x, y, z (base
# frame, metres), its yaw (radians) and the gripper (0 open .. 1 closed). The action is the
# absolute target of the same quantities.
TCP_FIELDS = ("x", "y", "z", "yaw", "gripper")
TCP_DIM = len(TCP_FIELDS)
# Safe bounds of the action: a margin around the workspace, the TCP never below 1 cm (the finger
# tips reach ~7 mm below it), yaw in [-pi/2, pi/2] (the gripper is symmetric under a half turn).
ACTION_Z_RANGE_M = (0.01, 0.45)
ACTION_XY_MARGIN_M = 0.05

# A generated dataset's label of the expert's grasp point (not an observation), fields
# GRASP_TARGET_FIELDS (base frame, metres, radians).
GRASP_TARGET_KEY = "grasp_target"
GRASP_TARGET_FIELDS = ("x", "y", "z", "yaw")
# A pick-and-place dataset's labels (tasks other than grasp, ``lerobot_eam.envs.tasks``): the
# expert's place, the TCP pose at which the gripper opens, fields PLACE_TARGET_FIELDS (base frame,
# metres, radians), and the frame's primitive (one pick and one place) within the episode, 0, 1, 2.
PLACE_TARGET_KEY = "place_target"
PLACE_TARGET_FIELDS = ("x", "y", "z", "yaw")
PRIMITIVE_INDEX_KEY = "primitive_index"

# Keys of the env's ``obs["pixels"]``; a LeRobot dataset stores camera ``c`` as ``image_key(c)``.
TOP_CAMERA = "top"
HOME_CAMERA = "top_home"
WRIST_CAMERA = "wrist"
# Keys of the env's ``obs["depth"]`` (``config.depth_camera``): the top camera's depth image as
# float32 (H, W, 1) heights above the table top, metres; the dataset stores it as
# ``image_key(TOP_DEPTH_CAMERA)`` etc., flagged as a LeRobot depth map.
TOP_DEPTH_CAMERA = "top_depth"
HOME_DEPTH_CAMERA = "top_home_depth"


def image_key(camera: str) -> str:
    """The LeRobot feature key of an env camera, e.g. ``"observation.images.top_home"``."""
    return f"{OBS_IMAGES}.{camera}"


# What EAM predicts from: the top image taken at reset, with the parked arm outside the view.
HOME_IMAGE_KEY = image_key(HOME_CAMERA)
# The home view's depth (heights above the table top, metres), what a depth policy reads beside it.
HOME_DEPTH_KEY = image_key(HOME_DEPTH_CAMERA)


def action_space(ws: Workspace) -> spaces.Box:
    """The env's action space over workspace ``ws``: float32 :data:`TCP_FIELDS` within the safe bounds
    (``step`` clips actions to them)."""
    m = ACTION_XY_MARGIN_M
    return spaces.Box(
        low=np.array([ws.x_min_m - m, ws.y_min_m - m, ACTION_Z_RANGE_M[0], -math.pi / 2, 0.0], dtype=np.float32),
        high=np.array([ws.x_max_m + m, ws.y_max_m + m, ACTION_Z_RANGE_M[1], math.pi / 2, 1.0], dtype=np.float32),
        dtype=np.float32,
    )


def observation_space(image_size_px: int, cameras: list[str], depth_cameras: list[str]) -> spaces.Dict:
    """The env's observation space: uint8 RGB images of ``cameras`` under ``pixels``, the float32 TCP
    state under ``agent_pos`` and, if ``depth_cameras``, their float32 height maps under ``depth``."""
    n = image_size_px
    image_space = spaces.Box(0, 255, shape=(n, n, 3), dtype=np.uint8)
    obs_spaces = {
        "pixels": spaces.Dict({c: image_space for c in cameras}),
        "agent_pos": spaces.Box(-np.inf, np.inf, shape=(TCP_DIM,), dtype=np.float32),
    }
    if depth_cameras:
        depth_space = spaces.Box(-np.inf, np.inf, shape=(n, n, 1), dtype=np.float32)
        obs_spaces["depth"] = spaces.Dict({c: depth_space for c in depth_cameras})
    return spaces.Dict(obs_spaces)
