"""The env's perspective top camera: what it renders is what its camera model says, its depth is
z-depth, its jitter comes from the reset seed, and the orthographic default is untouched."""

import math
import re

import numpy as np
import pytest

import lerobot_eam  # noqa: F401  (registers the gym id)
from lerobot_eam.calibration import detect_board
from lerobot_eam.envs.configuration import PandaGraspConfig
from lerobot_eam.envs.panda_grasp import PandaGraspEnv
from lerobot_eam.envs.perspective import PERSPECTIVE_FIELDS
from lerobot_eam.envs.scene import ORTHOGRAPHIC_CAMERA, env_marker_board

DISTORTED = {"camera_k1": -0.15, "camera_k2": 0.03}


def _env(**fields) -> PandaGraspEnv:
    return PandaGraspEnv(PandaGraspConfig(camera="perspective", **fields))


def test_the_orthographic_default_keeps_every_dataset_identity():
    # Datasets recorded before the camera fields existed must keep their identity (and --resume).
    identity = PandaGraspConfig().identity_dict()
    assert not {"camera", "markers", *PERSPECTIVE_FIELDS} & set(identity)
    # A perspective dataset records where its camera was, defaults included.
    perspective = PandaGraspConfig(camera="perspective").identity_dict()
    assert perspective["camera"] == "perspective" and set(PERSPECTIVE_FIELDS) <= set(perspective)


def test_the_default_perspective_camera_is_tilted_and_off_centre():
    cfg = PandaGraspConfig(camera="perspective")
    ws = cfg.workspace
    assert cfg.camera_tilt_deg >= 30
    assert not ws.contains(cfg.camera_x_m, cfg.camera_y_m)


@pytest.mark.parametrize("fields, named", [
    ({"camera_tilt_deg": 40.0}, "camera='perspective'"),
    ({"camera": "fisheye"}, "camera must be one of"),
    ({"camera": "perspective", "camera_fov_deg": 15.0}, "widen camera_fov_deg"),
    ({"camera": "perspective", "camera_k1": -0.9}, "fold the image"),
    ({"camera": "perspective", "camera_jitter_deg": 45.0}, "camera_jitter_deg must be in"),
])
def test_inconsistent_camera_fields_are_refused_naming_the_field(fields, named):
    with pytest.raises(ValueError, match=re.escape(named)):
        PandaGraspConfig(**fields)


@pytest.mark.parametrize("lens", [{}, DISTORTED], ids=["ideal", "distorted"])
def test_board_corners_render_where_the_camera_model_projects_them(lens):
    env = _env(image_size=384, markers=True, **lens)
    try:
        # The target at the workspace corner farthest from the camera, where it hides no corner.
        obs, _ = env.reset(seed=0, options={"target_pose": [0.27, -0.23, 0.0]})
        camera = env.cameras.top_camera_model()
        board = env_marker_board(env.workspace)
        found = detect_board(obs["pixels"]["top_home"], board)
        errors = np.linalg.norm(camera.project(board.corners_m(found.ids)) - found.pixels, axis=1)
    finally:
        env.close()
    assert len(found.ids) == board.num_corners
    assert np.sqrt(np.mean(errors**2)) < 0.15 and errors.max() < 0.5, errors


def test_depth_is_z_depth_that_deprojects_onto_the_table_and_the_object_top():
    env = _env(image_size=128, depth_camera=True)
    try:
        x, y = 0.55, 0.05
        obs, _ = env.reset(seed=0, options={"target_pose": [x, y, 0.0]})
        camera = env.cameras.top_camera_model()
        points = camera.deproject_depth(obs["depth"]["top_home_depth"])
        height = 2 * env.target_half_size_m[2]
        u, v = camera.project([x, y, height])
        top = points[round(v), round(u)]
        # Table pixels: every pixel whose de-projection lands inside the workspace, away from the cube.
        on_ws = np.array([env.workspace.contains(px, py, margin_m=0.01) for px, py in points[..., :2].reshape(-1, 2)])
        far = np.hypot(points[..., 0] - x, points[..., 1] - y).reshape(-1) > 0.08
        table_z = points[..., 2].reshape(-1)[on_ws & far]
    finally:
        env.close()
    assert abs(top[2] - height) < 0.002 and np.hypot(top[0] - x, top[1] - y) < 0.02, top
    assert table_z.size > 1000 and np.max(np.abs(table_z)) < 0.001


def test_pose_jitter_is_drawn_from_the_reset_seed_after_the_objects():
    jittered, steady = _env(camera_jitter_m=0.03, camera_jitter_deg=3.0), _env()
    try:
        poses = {}
        for seed in (3, 3, 4):
            obs, info = jittered.reset(seed=seed)
            poses.setdefault(seed, []).append(jittered.cameras.top_camera_model())
            _, steady_info = steady.reset(seed=seed)
            # Same objects with or without jitter: the camera is drawn after them.
            np.testing.assert_array_equal(info["target_pose"], steady_info["target_pose"])
        nominal = steady.cameras.top_camera_model()
    finally:
        jittered.close()
        steady.close()
    a, b = poses[3]
    np.testing.assert_array_equal(a.rotation, b.rotation)
    np.testing.assert_array_equal(a.position_m, b.position_m)
    moved = poses[4][0].position_m - nominal.position_m
    assert 0 < np.max(np.abs(moved)) <= 0.03 + 1e-9
    assert not np.allclose(poses[4][0].position_m, a.position_m)
    turned = math.degrees(math.acos(np.clip((np.trace(a.rotation @ nominal.rotation.T) - 1) / 2, -1, 1)))
    assert 0 < turned <= 3.0 * math.sqrt(3) + 1e-6


def test_a_perspective_scene_keeps_the_orthographic_view_as_a_reference():
    perspective, orthographic = _env(), PandaGraspEnv(PandaGraspConfig())
    try:
        perspective.reset(seed=1)
        obs, _ = orthographic.reset(seed=1)
        reference = perspective.cameras.image(ORTHOGRAPHIC_CAMERA)
    finally:
        perspective.close()
        orthographic.close()
    np.testing.assert_array_equal(reference, obs["pixels"]["top_home"])


def test_lerobot_eval_flags_set_the_perspective_camera():
    import draccus

    from lerobot_eam.envs.lerobot_env import EamPandaEnvConfig

    cfg = draccus.parse(EamPandaEnvConfig, args=["--camera=perspective", "--camera_tilt_deg=36", "--camera_jitter_m=0.02"])
    env = cfg.gym_kwargs["config"]
    assert (env["camera"], env["camera_tilt_deg"], env["camera_jitter_m"]) == ("perspective", 36.0, 0.02)
