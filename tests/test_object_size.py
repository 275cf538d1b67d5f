"""Objects of varied height and size, the depth image and the height error, on the env's side."""

import json
import math

import numpy as np
import pytest

from lerobot_eam.envs.configuration import PandaGraspConfig
from lerobot_eam.envs.features import GRASP_TARGET_KEY, HOME_DEPTH_KEY, image_key
from lerobot_eam.envs.grasp_geometry import (
    GRIPPER_OPENING_M,
    MAX_SIZE_JITTER,
    MIN_FINGER_CLEARANCE_M,
    MIN_GRASP_HEIGHT_M,
    OBJECT_HALF_SIZES_M,
    OBJECT_HEIGHT_RANGE_M,
)
from lerobot_eam.envs.metrics import NOT_CLOSED
from lerobot_eam.envs.panda_grasp import PandaGraspEnv
from lerobot_eam.envs.scene import FINGER_MAX_OPENING_M
from lerobot_eam.expert import ScriptedGraspExpert, run_expert_episode


@pytest.fixture(scope="module")
def random_env():
    env = PandaGraspEnv(object="rect", object_height="random", size_jitter=MAX_SIZE_JITTER, depth_camera=True,
                        rotation="random", live_camera=False)
    yield env
    env.close()


def test_default_objects_are_todays_and_observe_no_depth(cube_env):
    obs, _ = cube_env.reset(seed=0)
    assert "depth" not in obs and "depth" not in cube_env.observation_space.spaces
    assert tuple(cube_env.target_half_size_m) == OBJECT_HALF_SIZES_M["cube"]
    assert cube_env.grasp_height_now() == cube_env.config.grasp_height_m == 0.02


@pytest.mark.parametrize("height_m", [0.02, 0.06, 0.10])
def test_depth_at_the_object_centre_is_its_true_top(height_m):
    env = PandaGraspEnv(object="cube", object_height=height_m, depth_camera=True)
    try:
        x, y = 0.55, -0.08
        obs, _ = env.reset(seed=0, options={"target_pose": [x, y, 0.0]})
        top_m = env.target_pose_now()[2] + env.target_half_size_m[2]
        row, col = env.workspace.pixel_index(x, y)
        for key in ("top_depth", "top_home_depth"):
            depth = obs["depth"][key]
            assert depth.shape == (64, 64, 1) and depth.dtype == np.float32
            assert abs(float(depth[row, col, 0]) - top_m) <= 0.002, (key, float(depth[row, col, 0]), top_m)
        assert abs(float(depth[2, 2, 0])) <= 0.002  # a corner sees the table top: height 0
    finally:
        env.close()


def test_random_heights_and_sizes_are_drawn_per_seed_within_bounds(random_env):
    def sizes(env, seeds):
        drawn = []
        for seed in seeds:
            env.reset(seed=seed)
            drawn.append(env.target_half_size_m)
        return drawn

    first = sizes(random_env, range(12))
    other = PandaGraspEnv(object="rect", object_height="random", size_jitter=MAX_SIZE_JITTER, live_camera=False)
    try:
        assert all(np.array_equal(a, b) for a, b in zip(first, sizes(other, range(12)), strict=True))
    finally:
        other.close()
    hx0, hy0, _ = OBJECT_HALF_SIZES_M["rect"]
    lo, hi = 1 - MAX_SIZE_JITTER, 1 + MAX_SIZE_JITTER
    for hx, hy, hz in first:
        assert OBJECT_HEIGHT_RANGE_M[0] <= 2 * hz <= OBJECT_HEIGHT_RANGE_M[1]
        assert hx0 * lo <= hx <= hx0 * hi and hy0 * lo <= hy <= hy0 * hi
    assert len({round(float(s[2]), 6) for s in first}) == len(first)  # a new height every seed


def test_a_jittered_cube_stays_square():
    env = PandaGraspEnv(object="cube", size_jitter=0.3, live_camera=False)
    try:
        for seed in range(4):
            env.reset(seed=seed)
            hx, hy, hz = env.target_half_size_m
            assert hx == hy != 0.02 and hz == 0.02
    finally:
        env.close()


def test_the_jitter_bound_keeps_the_grasped_side_inside_the_gripper_opening():
    assert GRIPPER_OPENING_M == pytest.approx(2 * FINGER_MAX_OPENING_M)
    for obj, (hx, hy, _) in OBJECT_HALF_SIZES_M.items():
        widest_m = 2 * hy * (1 + MAX_SIZE_JITTER)
        assert widest_m + 2 * MIN_FINGER_CLEARANCE_M <= GRIPPER_OPENING_M + 1e-12, obj
        if obj == "rect":  # still longer than wide: its long axis and grasp yaw stay defined
            assert 2 * hx * (1 - MAX_SIZE_JITTER) > widest_m


def test_a_target_resized_at_reset_has_the_model_of_one_compiled_at_that_size():
    compiled = PandaGraspEnv(object="rect", object_height=0.08, live_camera=False)
    resized = PandaGraspEnv(object="rect", live_camera=False)
    try:
        resized.config = PandaGraspConfig(object="rect", object_height=0.08, live_camera=False)
        resized.reset(seed=0)
        a, b = compiled.model, resized.model
        g, body = compiled._target_geom, compiled._target_body
        for name, index in [("geom_size", g), ("geom_rbound", g), ("geom_aabb", g), ("body_mass", body),
                            ("body_inertia", body), ("body_invweight0", body), ("dof_invweight0", slice(None))]:
            np.testing.assert_allclose(getattr(b, name)[index], getattr(a, name)[index], rtol=1e-9, err_msg=name)
    finally:
        compiled.close()
        resized.close()


@pytest.mark.parametrize(
    "fields, words",
    [
        ({"object_height": "tall"}, ["object_height", "random", "0.02", "0.1", "'tall'"]),
        ({"object_height": 0.5}, ["object_height", "0.5"]),
        ({"object_height": 0.01}, ["object_height", "0.01"]),
        ({"object_height": math.nan}, ["object_height", "nan"]),
        ({"size_jitter": 0.5}, ["size_jitter", "0.4", "8 cm", "0.5"]),
        ({"size_jitter": -0.1}, ["size_jitter", "-0.1"]),
        ({"depth_camera": True, "live_camera": False, "home_camera": False, "wrist_camera": True},
         ["depth_camera", "live_camera", "home_camera"]),
    ],
)
def test_bad_size_and_depth_settings_are_refused_naming_the_field(fields, words):
    with pytest.raises(ValueError) as e:
        PandaGraspConfig(**fields)
    assert all(w in str(e.value) for w in words), str(e.value)


def test_a_fixed_height_sets_the_fixed_grasp_height_and_random_the_middle_one():
    assert PandaGraspConfig(object_height="0.06").grasp_height_m == pytest.approx(0.03)
    assert PandaGraspConfig(object_height=0.02).grasp_height_m == MIN_GRASP_HEIGHT_M  # the table clearance
    assert PandaGraspConfig(object_height="random").grasp_height_m == pytest.approx(sum(OBJECT_HEIGHT_RANGE_M) / 4)
    assert PandaGraspConfig(object_height=0.06) == PandaGraspConfig(object_height="0.06")  # one spelling in records


def test_the_episode_log_carries_the_height_error_at_the_close(random_env, tmp_path):
    log = tmp_path / "episodes.jsonl"
    random_env.config.episode_log = str(log)
    try:
        _, info = random_env.reset(seed=5)
        assert info["height_error_mm"] == info["cmd_height_error_mm"] == NOT_CLOSED
        expert = ScriptedGraspExpert(np.random.default_rng(0))
        expert.plan(random_env)
        off_m = 0.01  # a grasp 1 cm above the object's grasp height
        expert.grasp[2] += off_m
        ideal_m = random_env.grasp_height_now()
        for t in range(expert.schedule.total_steps):
            _, _, _, _, info = random_env.step(expert.action(t))
        random_env.reset(seed=6)  # logs the finished episode
    finally:
        random_env.config.episode_log = None
    (rec,) = [json.loads(line) for line in log.read_text().splitlines()]
    assert rec["grasp_height_m"] == pytest.approx(ideal_m, abs=1e-5)
    assert rec["cmd_height_error_mm"] == pytest.approx(off_m * 1000, abs=0.01)
    assert rec["height_error_mm"] == pytest.approx(info["height_error_mm"], abs=0.01)
    assert abs(rec["tcp_z_at_close"] - rec["grasp_height_m"]) * 1000 == pytest.approx(rec["height_error_mm"], abs=0.02)
    assert rec["height_error_mm"] == pytest.approx(off_m * 1000, abs=3.0)  # the TCP got to the commanded height
    assert len(rec["target_half_size_m"]) == 3


def test_the_expert_grasps_each_object_at_its_mid_height(random_env):
    for seed in (1, 2):
        success, _, grasp, _ = run_expert_episode(random_env, ScriptedGraspExpert(np.random.default_rng(seed)), seed)
        hz = random_env.target_half_size_m[2]
        assert grasp[2] == pytest.approx(max(hz, MIN_GRASP_HEIGHT_M), abs=1e-6)
        assert success


@pytest.mark.slow
def test_labels_and_depth_features_of_a_random_height_dataset(tmp_path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from datasets_gen.generate import GenerationConfig, generate

    env = PandaGraspConfig(object="cube", object_height="random", size_jitter=0.2, depth_camera=True, live_camera=False)
    record = generate(GenerationConfig(repo_id="t/heights", root=str(tmp_path / "ds"), num_locations=2, env=env),
                      progress=False)
    ds = LeRobotDataset("t/heights", root=tmp_path / "ds", depth_output_unit="m")
    feature = ds.meta.features[HOME_DEPTH_KEY]
    assert feature["shape"] == (64, 64, 1) and feature["info"]["is_depth_map"] and feature["info"]["depth_unit"] == "m"
    assert image_key("top_depth") not in ds.meta.features  # no live camera, no live depth
    schedule = env.schedule
    close = schedule.approach_steps + schedule.descend_steps  # the first closed frame
    for ep, entry in enumerate(record["episodes"]):
        frames = ds.meta.episodes[ep]["dataset_from_index"]
        hz = entry["target_half_size_m"][2]
        first, closing = ds[frames], ds[frames + close]
        assert float(first[GRASP_TARGET_KEY][2]) == pytest.approx(max(hz, MIN_GRASP_HEIGHT_M), abs=1e-5)
        assert float(closing["action"][2]) == pytest.approx(float(first[GRASP_TARGET_KEY][2]), abs=1e-6)
        assert float(closing["action"][4]) == 1.0
        depth = first[HOME_DEPTH_KEY]
        assert depth.shape == (1, 64, 64) and float(depth.max()) == pytest.approx(2 * hz, abs=0.002)


def test_eval_metrics_report_the_height_errors_and_accept_logs_without_them(tmp_path):
    from lerobot_eam.lerobot_cli import eval_metrics

    (tmp_path / "eval_info.json").write_text(json.dumps({"overall": {"pc_success": 100.0, "eval_s": 1.0}}))
    flags = {"is_reached": True, "is_success": True, "is_aimed": True}
    episodes = [
        {"seed": 1000, **flags, "height_error_mm": 1.0, "cmd_height_error_mm": 0.5},
        {"seed": 1001, **flags, "height_error_mm": 9.0, "cmd_height_error_mm": 7.0},
        {"seed": 1002, **flags, "height_error_mm": 3.0, "cmd_height_error_mm": 2.0},
        {"seed": 1003, **flags, "height_error_mm": None, "cmd_height_error_mm": None},  # never closed
    ]
    m = eval_metrics(tmp_path, episodes)
    assert m["height_error_mm"] == [1.0, 9.0, 3.0, None]
    assert (m["median_height_error_mm"], m["median_cmd_height_error_mm"]) == (3.0, 2.0)
    old = eval_metrics(tmp_path, [{k: v for k, v in e.items() if "height" not in k} for e in episodes])
    assert old["height_error_mm"] is None and old["median_height_error_mm"] is None


def test_default_size_and_depth_fields_stay_out_of_a_dataset_identity():
    from datasets_gen.generate import GenerationConfig

    # Datasets recorded before these fields existed keep their identity (--resume, experiment caches).
    default = GenerationConfig(repo_id="t/a", root="unused", env=PandaGraspConfig(object="rect")).identity()["env"]
    assert not {"object_height", "size_jitter", "depth_camera"} & set(default)
    varied = PandaGraspConfig(object="rect", object_height="random", size_jitter=0.1, depth_camera=True)
    recorded = GenerationConfig(repo_id="t/a", root="unused", env=varied).identity()["env"]
    assert PandaGraspConfig.from_dict(recorded) == varied
    assert PandaGraspConfig.from_dict(default) == PandaGraspConfig(object="rect")
