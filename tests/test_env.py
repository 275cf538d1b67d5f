"""The Panda grasp env: camera alignment, reproducibility, API contract, clear errors."""

import json
import math

import gymnasium as gym
import numpy as np
import pytest
from conftest import red_mask

import lerobot_eam  # noqa: F401  (registers the gym id)
from lerobot_eam.envs.configuration import PandaGraspConfig
from lerobot_eam.envs.grasp_geometry import grasp_region_half_for, object_frame_offset_m
from lerobot_eam.envs.metrics import NOT_CLOSED
from lerobot_eam.envs.panda_grasp import PandaGraspEnv

# Cube centres at the workspace centre and near each corner (the 4 cm cube must fit inside).
CORNER_INSET_M = 0.03
PLACEMENTS = [
    (0.5, 0.0),
    (0.25 + CORNER_INSET_M, -0.25 + CORNER_INSET_M),
    (0.25 + CORNER_INSET_M, 0.25 - CORNER_INSET_M),
    (0.75 - CORNER_INSET_M, -0.25 + CORNER_INSET_M),
    (0.75 - CORNER_INSET_M, 0.25 - CORNER_INSET_M),
]


def _centroid(mask: np.ndarray) -> tuple[float, float]:
    rows, cols = np.nonzero(mask)
    assert rows.size > 0, "target not visible"
    return float(rows.mean()), float(cols.mean())


@pytest.mark.parametrize("x,y", PLACEMENTS)
def test_rendered_object_appears_at_world_to_pixel(cube_env, x, y):
    obs, _ = cube_env.reset(seed=0, options={"target_pose": [x, y, 0.0]})
    row, col = _centroid(red_mask(obs["pixels"]["top"]))
    er, ec = cube_env.workspace.world_to_pixel(x, y)
    assert abs(row - er) <= 1.0 and abs(col - ec) <= 1.0, (row, col, er, ec)


def test_yawed_camera_and_workspace_mapping_agree():
    env = PandaGraspEnv(PandaGraspConfig(object="cube", camera_yaw_deg=90.0))
    try:
        for x, y in [(0.6, 0.15), (0.35, -0.1)]:
            obs, _ = env.reset(seed=0, options={"target_pose": [x, y, 0.0]})
            row, col = _centroid(red_mask(obs["pixels"]["top"]))
            er, ec = env.workspace.world_to_pixel(x, y)
            assert abs(row - er) <= 1.0 and abs(col - ec) <= 1.0
    finally:
        env.close()


def test_arm_does_not_occlude_the_workspace_at_reset(cube_env):
    for seed in range(3):
        cube_env.reset(seed=seed)
        assert cube_env.robot_pixels_in_view() == 0


def test_reset_with_the_same_seed_reproduces_images_and_rollouts(cube_env):
    actions = [np.array([0.5, 0.1, 0.2, 0.3, 0.0], np.float32)] * 3 + [np.array([0.4, -0.1, 0.1, 0.0, 1.0], np.float32)] * 3

    def rollout(seed):
        obs, _ = cube_env.reset(seed=seed)
        frames = [obs["pixels"]["top"].copy()]
        states = [obs["agent_pos"].copy()]
        for a in actions:
            obs, *_ = cube_env.step(a)
            frames.append(obs["pixels"]["top"].copy())
            states.append(obs["agent_pos"].copy())
        return np.stack(frames), np.stack(states)

    f1, s1 = rollout(7)
    f2, s2 = rollout(7)
    f3, _ = rollout(8)
    np.testing.assert_array_equal(f1, f2)
    np.testing.assert_array_equal(s1, s2)
    assert not np.array_equal(f1[0], f3[0]), "different seeds should place the object differently"


def test_without_the_live_camera_an_episode_is_the_same_minus_its_live_frames(cube_env):
    """``live_camera=False`` (how experiments evaluate EAM) changes what is observed, not what happens."""
    actions = [np.array([0.45, 0.05, 0.1, 0.2, 0.0], np.float32)] * 3 + [np.array([0.45, 0.05, 0.1, 0.2, 1.0], np.float32)] * 2
    blind = PandaGraspEnv(PandaGraspConfig(object="cube", live_camera=False))
    try:
        assert set(blind.observation_space["pixels"].spaces) == {"top_home"}
        obs_b, _ = blind.reset(seed=3)
        obs_l, _ = cube_env.reset(seed=3)
        np.testing.assert_array_equal(obs_b["pixels"]["top_home"], obs_l["pixels"]["top_home"])
        for a in actions:
            obs_b, *_ = blind.step(a)
            obs_l, *_ = cube_env.step(a)
            assert set(obs_b["pixels"]) == {"top_home"}
            np.testing.assert_array_equal(obs_b["agent_pos"], obs_l["agent_pos"])
        assert blind.observation_space.contains(obs_b)
    finally:
        blind.close()


def _close_on(env: PandaGraspEnv, target_pose, aim) -> dict:
    """Reset with the target at ``target_pose`` [x, y, yaw], play the shared schedule towards the
    grasp ``aim`` [x, y, z, yaw] up to the first step that closes the gripper; that step's info."""
    from lerobot_eam.envs.schedule import GraspSchedule, schedule_action

    env.reset(seed=0, options={"target_pose": target_pose})
    sched = GraspSchedule()
    for t in range(sched.approach_steps + sched.descend_steps + 1):
        _, _, _, _, info = env.step(schedule_action(sched, t, np.asarray(aim, dtype=np.float64)))
    return info


@pytest.fixture(scope="module")
def rect_env():
    env = PandaGraspEnv(PandaGraspConfig(object="rect", live_camera=False))
    yield env
    env.close()


@pytest.mark.parametrize("offset_m,yaw_rad,aimed", [(0.0, math.pi / 2, True), (0.03, math.pi / 2, False), (0.0, 0.0, False)])
def test_is_aimed_judges_the_commanded_grasp_point_and_yaw_not_where_the_arm_ends_up(rect_env, offset_m, yaw_rad, aimed):
    """A 90-degree rectangle: aiming at its centre with its yaw is aimed; 3 cm across its short
    axis is not, and neither is a fixed-yaw (0) grasp at its centre, although the point is right:
    that grasp would close on the long side."""
    x, y = 0.5, 0.05
    info = _close_on(rect_env, [x, y, math.pi / 2], [x + offset_m, y, 0.02, yaw_rad])  # short axis along base x
    assert info["is_aimed"] is aimed
    if yaw_rad == 0.0:
        assert info["cmd_yaw_error_deg"] == pytest.approx(90.0)
        assert info["is_reached"] is False  # the open fingers (8 cm) cannot straddle its 9 cm side


@pytest.mark.parametrize("yaw_deg", [0.0, 35.0, -120.0])
def test_offsets_from_an_object_are_in_its_own_frame_and_bounded_by_its_grasp_region(yaw_deg):
    """A base-frame point d along a rotated object's x axis is (d, 0) in its frame, one along its y
    axis (0, d); a rectangle's region is narrower along its long axis by the finger half-width."""
    x, y, yaw, d = 0.5, -0.1, math.radians(yaw_deg), 0.02
    c, s = math.cos(yaw), math.sin(yaw)
    assert object_frame_offset_m(x + d * c, y + d * s, x, y, yaw) == pytest.approx((d, 0.0))
    assert object_frame_offset_m(x - d * s, y + d * c, x, y, yaw) == pytest.approx((0.0, d))
    assert grasp_region_half_for("rect", (0.045, 0.015, 0.02)) == pytest.approx((0.035, 0.010))
    assert grasp_region_half_for("cube", (0.02, 0.02, 0.02)) == pytest.approx((0.015, 0.015))


@pytest.mark.parametrize("object_yaw_deg", [30.0, -70.0])
def test_reach_and_aim_need_the_yaw_within_the_tolerance(rect_env, object_yaw_deg):
    """The TCP right on a rotated rectangle's centre is reached and aimed only when the grasp yaw
    is within ``yaw_tolerance_deg`` of the object's (modulo a half turn); the errors say by how much."""
    tol = rect_env.config.yaw_tolerance_deg
    x, y, yaw = 0.45, -0.05, math.radians(object_yaw_deg)
    for offset_deg, expected in [(0.5 * tol, True), (-0.5 * tol, True), (tol + 8.0, False), (-(tol + 8.0), False)]:
        # Commanding the equivalent yaw half a turn away (wrapped into the action range) changes nothing.
        cmd_yaw = (yaw + math.radians(offset_deg) + math.pi / 2) % math.pi - math.pi / 2
        info = _close_on(rect_env, [x, y, yaw], [x, y, 0.02, cmd_yaw])
        assert info["cmd_yaw_error_deg"] == pytest.approx(abs(offset_deg), abs=1e-3)
        assert info["yaw_error_deg"] == pytest.approx(abs(offset_deg), abs=1.5)  # the TCP follows the command
        assert info["is_aimed"] is expected and info["is_reached"] is expected, (offset_deg, info)


def test_a_cube_grasp_a_quarter_turn_off_is_the_same_grasp(cube_env):
    x, y, yaw = 0.55, 0.1, math.radians(10.0)
    info = _close_on(cube_env, [x, y, yaw], [x, y, 0.02, yaw - math.pi / 2])
    assert info["cmd_yaw_error_deg"] == pytest.approx(0.0, abs=1e-3)
    assert info["is_aimed"] is True and info["is_reached"] is True


def test_yaw_errors_are_unset_until_the_gripper_closes_and_logged_per_episode(tmp_path):
    log = tmp_path / "episodes.jsonl"
    env = PandaGraspEnv(PandaGraspConfig(object="rect", live_camera=False, episode_log=str(log)))
    try:
        _, info = env.reset(seed=0, options={"target_pose": [0.5, 0.0, 0.4]})
        assert info["yaw_error_deg"] == NOT_CLOSED and info["cmd_yaw_error_deg"] == NOT_CLOSED
        info = _close_on(env, [0.5, 0.0, 0.4], [0.5, 0.0, 0.02, 0.4 + math.radians(12.0)])
        env.reset(seed=1)
        env.step(np.array([0.5, 0.0, 0.2, 0.0, 0.0], np.float32))  # an episode that never closes
        env.close()
        first, second = (json.loads(line) for line in log.read_text().splitlines())
    finally:
        env.close()
    assert first["cmd_yaw_error_deg"] == pytest.approx(12.0, abs=1e-2)
    assert first["yaw_error_deg"] == pytest.approx(info["yaw_error_deg"], abs=1e-2)
    assert second["yaw_error_deg"] is None and second["cmd_yaw_error_deg"] is None


def test_yaw_tolerance_is_validated_against_the_grasp_period():
    assert PandaGraspConfig(object="rect").grasp_yaw_period_rad == pytest.approx(math.pi)
    assert PandaGraspConfig(object="cube").grasp_yaw_period_rad == pytest.approx(math.pi / 2)
    with pytest.raises(ValueError, match="yaw_tolerance_deg must be in \\[0, 45\\]"):
        PandaGraspConfig(object="cube", yaw_tolerance_deg=50.0)
    with pytest.raises(ValueError, match="yaw_tolerance_deg"):
        PandaGraspConfig(object="rect", yaw_tolerance_deg=-1.0)


def test_passes_gymnasium_env_checker():
    from gymnasium.utils.env_checker import check_env

    env = gym.make("lerobot_eam/PandaGrasp-v0", object="rect", distractors=2, disable_env_checker=True)
    try:
        check_env(env.unwrapped, skip_render_check=False)
    finally:
        env.close()


def test_observation_and_info_contract(cube_env):
    obs, info = cube_env.reset(seed=1)
    assert obs["pixels"]["top"].dtype == np.uint8 and obs["pixels"]["top"].shape == (64, 64, 3)
    np.testing.assert_array_equal(obs["pixels"]["top_home"], obs["pixels"]["top"])
    assert obs["agent_pos"].dtype == np.float32 and obs["agent_pos"].shape == (5,)
    assert set(info) >= {"is_success", "is_reached", "is_aimed", "yaw_error_deg", "cmd_yaw_error_deg"} and info["is_success"] is False
    # The home image stays the reset-time view while the arm moves into the workspace.
    x, y, _ = info["target_pose"]
    for _ in range(25):  # 0.42 m down at the 0.25 m/s vertical speed limit: 17 steps
        obs, _, _, _, info = cube_env.step(np.array([x, y, 0.05, 0.0, 0.0], np.float32))
    np.testing.assert_array_equal(obs["pixels"]["top_home"], cube_env._home_image)
    assert red_mask(obs["pixels"]["top"]).sum() < red_mask(obs["pixels"]["top_home"]).sum(), "the hand should hide the cube"
    np.testing.assert_allclose(obs["agent_pos"][:3], [x, y, 0.05], atol=0.01)
    assert cube_env.render().shape == (256, 256, 3)


def test_actions_are_clipped_to_safe_bounds(cube_env):
    cube_env.reset(seed=0)
    for _ in range(30):
        obs, *_ = cube_env.step(np.array([2.0, 0.0, -1.0, 0.0, 0.0], np.float32))
    assert obs["agent_pos"][0] <= cube_env.action_space.high[0] + 0.01
    assert obs["agent_pos"][2] >= cube_env.action_space.low[2] - 0.005


def test_bad_actions_raise_clear_errors(cube_env):
    cube_env.reset(seed=0)
    with pytest.raises(ValueError, match="5 values"):
        cube_env.step(np.zeros(3, np.float32))
    with pytest.raises(ValueError, match="NaN"):
        cube_env.step(np.array([0.5, 0.0, np.nan, 0.0, 0.0], np.float32))


@pytest.mark.parametrize(
    "kwargs,match",
    [
        ({"object": "sphere"}, "object must be one of"),
        ({"rotation": "45"}, "rotation must be one of"),
        ({"region": "top"}, "region must be one of"),
        ({"region": "box:0.1,0.2,0,0.1"}, "not inside the workspace"),
        ({"region": "box:0.3,0.4"}, "custom box"),
        ({"distractors": -1}, "distractors must be"),
        ({"live_camera": False, "home_camera": False}, "observe no image"),
    ],
)
def test_bad_config_raises_clear_errors(kwargs, match):
    with pytest.raises(ValueError, match=match):
        PandaGraspConfig(**kwargs)


def test_out_of_workspace_target_pose_is_rejected(cube_env):
    with pytest.raises(ValueError, match="outside the workspace"):
        cube_env.reset(seed=0, options={"target_pose": [0.9, 0.0, 0.0]})


@pytest.mark.parametrize("region,check", [
    ("lower20", lambda x, y: x <= 0.35 + 1e-9),
    ("left", lambda x, y: y >= 0.0),
    ("right", lambda x, y: y <= 0.0),
    ("box:0.5,0.6,0.0,0.1", lambda x, y: 0.5 <= x <= 0.6 and 0.0 <= y <= 0.1),
])
def test_spawn_regions(region, check):
    cfg = PandaGraspConfig(object="rect", rotation="random", region=region)
    env = PandaGraspEnv(cfg)
    try:
        for seed in range(8):
            _, info = env.reset(seed=seed)
            x, y, yaw = info["target_pose"]
            assert check(x, y), (region, x, y)
            assert -math.pi / 2 <= yaw <= math.pi / 2
    finally:
        env.close()


def test_distractors_do_not_overlap_the_target_and_are_not_red():
    env = PandaGraspEnv(PandaGraspConfig(object="rect", rotation="random", distractors=4))
    try:
        for seed in range(5):
            obs, info = env.reset(seed=seed)
            x, y, _ = info["target_pose"]
            for dx, dy, _, _ in env._distractor_poses:
                assert math.hypot(dx - x, dy - y) > 0.05
            # only the target is red: the red blob is centred on the target
            row, col = _centroid(red_mask(obs["pixels"]["top"]))
            er, ec = env.workspace.world_to_pixel(x, y)
            assert abs(row - er) <= 1.0 and abs(col - ec) <= 1.0
    finally:
        env.close()


def test_rotation_modes():
    for rotation, expected in [("none", 0.0), ("90", math.pi / 2)]:
        env = PandaGraspEnv(PandaGraspConfig(object="rect", rotation=rotation))
        try:
            _, info = env.reset(seed=3)
            assert info["target_pose"][2] == pytest.approx(expected)
            # a vertical rectangle is taller than wide in the image, a 90-degree one wider than tall
            rows, cols = np.nonzero(red_mask(env._home_image))
            tall = np.ptp(rows) > np.ptp(cols)
            assert tall == (rotation == "none")
        finally:
            env.close()


def test_optional_wrist_camera_sees_the_object_from_the_hand():
    env = PandaGraspEnv(PandaGraspConfig(object="cube", wrist_camera=True))
    try:
        obs, info = env.reset(seed=0, options={"target_pose": [0.5, 0.0, 0.0]})
        assert obs["pixels"]["wrist"].shape == (64, 64, 3) and obs["pixels"]["wrist"].dtype == np.uint8
        assert env.observation_space["pixels"].contains(obs["pixels"])
        for _ in range(20):  # hover 12 cm above the cube: it fills the middle of the wrist image
            obs, *_ = env.step(np.array([0.5, 0.0, 0.12, 0.0, 0.0], np.float32))
        mask = red_mask(obs["pixels"]["wrist"])
        assert mask.sum() > 20
        rows, cols = np.nonzero(mask)
        assert 16 <= rows.mean() <= 48 and 16 <= cols.mean() <= 48
    finally:
        env.close()
