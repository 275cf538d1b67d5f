"""Test helper: a tiny velocity dataset with the features of ``python -m datasets_gen --expert velocity``.

Built with ``LeRobotDataset.create`` from the real env's wrist camera, with labels consistent
with its frames (:mod:`lerobot_eam.velocity_labels`): each episode commands the TCP along the
env's straight line from its start pose to a point above the cube; ``velocity`` is the TCP motion
from each frame to the next (m/s, rad/s), ``stop`` turns 1 within ``STOP_DISTANCE_M`` of the grasp
point, ``object_position`` is the cube's centre and ``ee_position`` the TCP. Tests only: the real
generator is the data helper's ``--expert velocity``.
"""

from __future__ import annotations

import math

import numpy as np
from lerobot.datasets import LeRobotDataset

from lerobot_eam.envs.configuration import WRIST_CAMERA, PandaGraspConfig, image_key
from lerobot_eam.envs.panda_grasp import PandaGraspEnv
from lerobot_eam.velocity_labels import (
    EE_POSITION_KEY,
    OBJECT_POSITION_KEY,
    STOP_KEY,
    VELOCITY_KEY,
    VELOCITY_LABEL_FEATURES,
)

STATE_NAMES = ["x", "y", "z", "yaw", "gripper"]
STOP_DISTANCE_M = 0.03
STOP_FRAMES = 3  # frames with the stop on at the end of an episode
TARGETS = [(0.45, 0.05, 0.0), (0.55, -0.08, 0.3), (0.5, 0.1, -0.2)]


def velocity_features(image_size: int = 64) -> dict:
    img = {"dtype": "image", "shape": (image_size, image_size, 3), "names": ["height", "width", "channels"]}
    return {
        image_key(WRIST_CAMERA): img,
        "observation.state": {"dtype": "float32", "shape": (5,), "names": STATE_NAMES},
        "action": {"dtype": "float32", "shape": (5,), "names": STATE_NAMES},
        **{k: dict(v) for k, v in VELOCITY_LABEL_FEATURES.items()},
    }


def make_velocity_dataset(root, repo_id: str = "test/velocity", num_episodes: int = 2, max_frames: int = 24) -> LeRobotDataset:
    """``num_episodes`` straight-line approaches to cubes at :data:`TARGETS` (x, y, yaw), at most ``max_frames`` frames each."""
    cfg = PandaGraspConfig(object="cube", wrist_camera=True, live_camera=False, home_camera=False)
    env = PandaGraspEnv(cfg)
    ds = LeRobotDataset.create(repo_id, fps=cfg.fps, features=velocity_features(cfg.image_size), root=root, use_videos=False)
    try:
        for e in range(num_episodes):
            x, y, yaw = TARGETS[e % len(TARGETS)]
            obs, _ = env.reset(seed=e, options={"target_pose": [x, y, yaw]})
            goal = np.array([x, y, cfg.grasp_height_m, yaw, 0.0], dtype=np.float32)
            frames = []
            for _ in range(max_frames):
                state = obs["agent_pos"].copy()
                image = obs["pixels"][WRIST_CAMERA]
                obj = env.target_pose_now()[:3].astype(np.float32)
                obs, *_ = env.step(goal)
                nxt = obs["agent_pos"]
                velocity = np.zeros(6, dtype=np.float32)
                velocity[:3] = (nxt[:3] - state[:3]) * cfg.fps
                velocity[5] = math.remainder(float(nxt[3] - state[3]), 2 * math.pi) * cfg.fps
                stop = float(np.linalg.norm(state[:3] - goal[:3]) < STOP_DISTANCE_M)
                frames.append({
                    image_key(WRIST_CAMERA): image, "observation.state": state, "action": goal,
                    VELOCITY_KEY: velocity, STOP_KEY: np.array([stop], dtype=np.float32),
                    OBJECT_POSITION_KEY: obj, EE_POSITION_KEY: state[:3].copy(), "task": "grasp the cube",
                })
                if sum(f[STOP_KEY][0] for f in frames) >= STOP_FRAMES:
                    break
            for frame in frames:
                ds.add_frame(frame)
            ds.save_episode()
    finally:
        env.close()
        ds.finalize()
    return ds
