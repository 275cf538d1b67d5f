"""The velocity baseline's side of the env and the data: random start pose, ``--expert velocity``
demonstrations and their labels, the thesis' success and stopping metrics (thesis chapters 5-6)."""

import json
import math
from pathlib import Path

import numpy as np
import pytest
from conftest import red_mask

from datasets_gen.__main__ import main as cli_main
from datasets_gen.generate import GENERATION_FILE, GenerationConfig, generate
from lerobot_eam.envs.configuration import PandaGraspConfig
from lerobot_eam.envs.panda_grasp import PandaGraspEnv
from lerobot_eam.lerobot_cli import stopping_accuracy
from lerobot_eam.velocity_labels import DEFAULT_STOP_DISTANCE_M, VELOCITY_LABEL_FEATURES

REPO = "test/eam_velocity"
ENV = PandaGraspConfig(object="cube", rotation="random")
FPS = ENV.fps
# float32 storage of positions (~0.5 m) and velocities: their rounding, summed over an episode.
INTEGRATION_TOLERANCE_M = 1e-5


def _columns(root) -> dict[str, np.ndarray]:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset(REPO, root=root, video_backend="pyav")
    hf = ds.hf_dataset.with_format("numpy")
    keys = ["episode_index", "action", "observation.state", "grasp_target", *VELOCITY_LABEL_FEATURES]
    cols = {k: np.asarray(hf[k]).reshape(len(hf), -1) for k in keys}
    cols["wrist"] = np.stack([np.asarray(ds[i]["observation.images.wrist"]) for i in range(len(hf))])
    cols["features"] = set(ds.features)
    return cols


def _episodes(cols):
    ep = cols["episode_index"][:, 0]
    return [{k: v[ep == e] for k, v in cols.items() if k != "features"} for e in np.unique(ep)]


@pytest.fixture(scope="module")
def velocity_dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("vel") / "ds"
    cfg = GenerationConfig(repo_id=REPO, root=str(root), num_locations=2, grasps_per_location=1, seed=3, env=ENV,
                           expert="velocity")
    generate(cfg, progress=False)
    return root, _columns(root)


@pytest.mark.slow
def test_a_velocity_dataset_has_the_wrist_images_the_labels_and_the_absolute_tcp_action(velocity_dataset):
    root, cols = velocity_dataset
    assert cols["features"] >= {"observation.images.wrist", "observation.images.top_home", "observation.state",
                                "action", *VELOCITY_LABEL_FEATURES}
    assert "observation.images.top" not in cols["features"]
    assert cols["velocity"].shape[1] == 6 and cols["stop"].shape[1] == 1
    record = json.loads((root / GENERATION_FILE).read_text())
    assert record["identity"]["expert"] == "velocity" and record["identity"]["env"]["start_pose"] == "random"
    for ep in _episodes(cols):
        # The gripper stays perpendicular to the table: no roll or pitch rate.
        np.testing.assert_array_equal(ep["velocity"][:, 3:5], 0.0)
        # The approach (gripper open) is a straight line of equal steps ending on the grasp point,
        # with the yaw aligned to the object's.
        approach = ep["action"][ep["action"][:, 4] == 0.0]
        steps = np.diff(approach[:, :3], axis=0)
        np.testing.assert_allclose(steps, np.broadcast_to(steps.mean(0), steps.shape), atol=1e-6)
        np.testing.assert_allclose(approach[-1, :4], ep["grasp_target"][0], atol=1e-6)
        np.testing.assert_allclose(ep["object_position"][0, :2], ep["grasp_target"][0, :2], atol=0.01)


@pytest.mark.slow
def test_velocity_labels_integrate_back_to_the_recorded_tcp_path(velocity_dataset):
    for ep in _episodes(velocity_dataset[1]):
        ee = ep["ee_position"].astype(np.float64)
        np.testing.assert_array_equal(ep["ee_position"], ep["observation.state"][:, :3])
        path = ee[0] + np.concatenate([np.zeros((1, 3)), np.cumsum(ep["velocity"][:-1, :3], axis=0) / FPS])
        np.testing.assert_allclose(path, ee, rtol=0, atol=INTEGRATION_TOLERANCE_M)
        yaw = ep["observation.state"][:, 3].astype(np.float64)
        yaw_path = yaw[0] + np.concatenate([[0.0], np.cumsum(ep["velocity"][:-1, 5]) / FPS])
        np.testing.assert_allclose(yaw_path, yaw, rtol=0, atol=1e-5)


@pytest.mark.slow
def test_stop_switches_on_where_the_tcp_comes_within_grasping_distance_and_stays_on(velocity_dataset):
    for ep in _episodes(velocity_dataset[1]):
        distance_m = np.linalg.norm(ep["ee_position"] - ep["grasp_target"][:, :3], axis=1)
        first = int(np.argmax(distance_m <= DEFAULT_STOP_DISTANCE_M))
        assert distance_m[first] <= DEFAULT_STOP_DISTANCE_M and np.all(distance_m[:first] > DEFAULT_STOP_DISTANCE_M)
        expected = (np.arange(len(distance_m)) >= first).astype(np.float32)
        np.testing.assert_array_equal(ep["stop"][:, 0], expected)
        assert 0 < first < len(distance_m) - 5  # approach frames before it, the close and lift after it


@pytest.mark.slow
def test_the_object_is_in_the_wrist_image_on_every_approach_frame(velocity_dataset):
    for ep in _episodes(velocity_dataset[1]):
        approach = ep["stop"][:, 0] == 0
        images = (ep["wrist"][approach].transpose(0, 2, 3, 1) * 255).astype(np.uint8)
        assert all(red_mask(img).sum() >= 10 for img in images)


@pytest.mark.slow
def test_the_same_seed_reproduces_a_velocity_dataset_frame_for_frame(velocity_dataset, tmp_path):
    root = tmp_path / "again"
    # Each episode is seeded from (seed, location, grasp) alone: the first episode is the first again.
    generate(GenerationConfig(repo_id=REPO, root=str(root), num_locations=1, grasps_per_location=1, seed=3, env=ENV,
                              expert="velocity"), progress=False)
    a, b = velocity_dataset[1], _columns(root)
    n = len(b["action"])
    for key in ["action", "wrist", *VELOCITY_LABEL_FEATURES]:
        np.testing.assert_array_equal(a[key][:n], b[key], err_msg=key)


@pytest.mark.slow
def test_resuming_a_velocity_dataset_with_the_grasp_expert_is_refused(velocity_dataset, capsys):
    root = velocity_dataset[0]
    before = (root / GENERATION_FILE).read_text()
    code = cli_main(["--repo-id", REPO, "--root", str(root), "--num-locations", "3", "--grasps-per-location", "2",
                     "--seed", "3", "--rotation", "random", "--expert", "grasp", "--resume", "--no-progress"])
    assert code == 2
    err = capsys.readouterr().err
    assert "holds --expert velocity demonstrations" in err and "--expert grasp" in err and "pass --expert velocity" in err
    assert (root / GENERATION_FILE).read_text() == before


def test_grasp_datasets_keep_the_identity_they_had_before_the_expert_and_start_pose_existed():
    ident = GenerationConfig(repo_id=REPO, root="", env=ENV).identity()
    assert "expert" not in ident and "start_pose" not in ident["env"]
    velocity = GenerationConfig(repo_id=REPO, root="", env=ENV, expert="velocity")
    assert velocity.identity()["expert"] == "velocity"
    assert (velocity.env.wrist_camera, velocity.env.start_pose, velocity.env.live_camera) == (True, "random", False)


# ---------------------------------------------------------------------------------------------
# the env: random start pose, thesis metrics
# ---------------------------------------------------------------------------------------------
@pytest.mark.slow
def test_a_random_start_keeps_the_object_in_the_wrist_view_and_is_drawn_from_the_reset_seed():
    cfg = dict(object="rect", rotation="random", distractors=2, wrist_camera=True, live_camera=False)
    env, home = PandaGraspEnv(PandaGraspConfig(**cfg, start_pose="random")), PandaGraspEnv(PandaGraspConfig(**cfg))
    try:
        starts = []
        for seed in range(15):
            obs, info = env.reset(seed=seed)
            tcp = obs["agent_pos"]
            mask = red_mask(obs["pixels"]["wrist"])
            assert mask.sum() >= 20, seed
            # The projection the start pose is checked with agrees with the rendered image.
            x, y, z, _ = env.target_pose_now()
            row, col = env.wrist_pixel(np.array([x, y, z + env.config.object_half_size_m[2]]), tcp[:3], float(tcp[3]))
            rows, cols = np.nonzero(mask)
            assert abs(rows.mean() + 0.5 - row) < 1.5 and abs(cols.mean() + 0.5 - col) < 1.5, seed
            # Gripper pointing straight down at yaw 0, above the workspace, within reach of IK.
            approach_axis = env.data.site_xmat[env._tcp_site].reshape(3, 3)[:, 2]
            np.testing.assert_allclose(approach_axis, [0.0, 0.0, -1.0], atol=0.01)
            assert abs(tcp[3]) < 0.01 and 0.19 <= tcp[2] <= 0.31 and env.workspace.contains(tcp[0], tcp[1])
            # Same scene and the same unoccluded home view as a parked start.
            home_obs, home_info = home.reset(seed=seed)
            np.testing.assert_array_equal(info["target_pose"], home_info["target_pose"])
            np.testing.assert_array_equal(obs["pixels"]["top_home"], home_obs["pixels"]["top_home"])
            starts.append(tcp[:3].copy())
        again, _ = env.reset(seed=7)
        np.testing.assert_array_equal(again["agent_pos"][:3], starts[7])
        assert len({tuple(s) for s in np.round(starts, 4)}) == len(starts)
    finally:
        env.close()
        home.close()


def test_bad_start_pose_is_refused_naming_the_choices():
    from lerobot_eam.envs.lerobot_env import EamPandaEnvConfig
    from lerobot_eam.errors import InvalidConfigError

    with pytest.raises(ValueError, match=r"start_pose must be one of \('home', 'random'\), got 'up'"):
        PandaGraspConfig(start_pose="up")
    with pytest.raises(InvalidConfigError, match="env: start_pose must be one of"):
        EamPandaEnvConfig(start_pose="up")
    # What lerobot-eval builds from --env.start_pose=random --env.wrist_camera=true --env.episode_length=150.
    lerobot_cfg = EamPandaEnvConfig(start_pose="random", wrist_camera=True, episode_length=150)
    assert lerobot_cfg.gym_kwargs["config"]["start_pose"] == "random"
    assert lerobot_cfg.gym_kwargs["max_episode_steps"] == 150 and "pixels/wrist" in lerobot_cfg.features


def _rollout(env, target_xy, waypoints, close_at_end):
    """Reset with the cube at ``target_xy`` (yaw 0), move the TCP through ``waypoints`` [x, y, z]
    (20 steps each), then close the gripper once if ``close_at_end``, then hold until truncation."""
    env.reset(seed=0, options={"target_pose": [*target_xy, 0.0]})
    steps = 0
    for wp in waypoints:
        for _ in range(20):
            _, _, _, _, info = env.step(np.array([*wp, 0.0, 0.0], np.float32))
            steps += 1
    grip = 1.0 if close_at_end else 0.0
    while steps < env.config.episode_length:
        _, _, _, _, info = env.step(np.array([*waypoints[-1], 0.0, grip], np.float32))
        steps += 1
    return info


@pytest.mark.slow
@pytest.mark.parametrize(
    "offset_m,close,thesis_success",
    [
        (0.0, True, True),  # stopped inside the grasp region
        (0.05, True, False),  # stopped beside the cube
        (0.0, False, True),  # never stopped, inside the region at the last step
        (0.05, False, False),  # never stopped, outside at the last step
    ],
)
def test_thesis_success_needs_the_tcp_in_the_grasp_region_when_it_stops_or_at_the_last_step(
    tmp_path, offset_m, close, thesis_success
):
    log = tmp_path / "episodes.jsonl"
    env = PandaGraspEnv(PandaGraspConfig(object="cube", live_camera=False, episode_length=50, episode_log=str(log)))
    try:
        x, y = 0.5, 0.0
        info = _rollout(env, (x, y), [(x + offset_m, y, 0.12), (x + offset_m, y, 0.02)], close)
        env.close()
    finally:
        env.close()
    assert info["is_stopped"] is close and info["is_thesis_success"] is thesis_success
    (row,) = (json.loads(line) for line in log.read_text().splitlines())
    assert (row["is_stopped"], row["is_thesis_success"]) == (close, thesis_success)


def test_the_stop_is_judged_once_where_the_gripper_first_closes():
    env = PandaGraspEnv(PandaGraspConfig(object="cube", live_camera=False, episode_length=100))
    try:
        x, y = 0.5, 0.0
        env.reset(seed=0, options={"target_pose": [x, y, 0.0]})
        for wp, grip in [((x + 0.05, y, 0.02), 0.0), ((x + 0.05, y, 0.02), 1.0), ((x, y, 0.12), 0.0), ((x, y, 0.02), 0.0)]:
            for _ in range(20):
                _, _, _, _, info = env.step(np.array([*wp, 0.0, grip], np.float32))
        # Stopped beside the cube; re-opening and ending inside the region does not undo that.
        assert info["is_stopped"] is True and info["is_thesis_success"] is False
    finally:
        env.close()


def test_stopping_accuracy_is_the_stopped_share_of_the_thesis_successes():
    rows = [
        {"is_thesis_success": True, "is_stopped": True, "is_success": True},
        {"is_thesis_success": True, "is_stopped": True, "is_success": False},
        {"is_thesis_success": True, "is_stopped": False, "is_success": False},
        {"is_thesis_success": False, "is_stopped": True, "is_success": False},
    ]
    assert stopping_accuracy(rows) == pytest.approx(2 / 3)
    assert stopping_accuracy(rows[3:]) is None
    assert math.isclose(stopping_accuracy(rows[:2]), 1.0)


def test_eval_metrics_carry_the_thesis_metrics(tmp_path):
    from lerobot_eam.lerobot_cli import eval_metrics

    (tmp_path / "eval_info.json").write_text(json.dumps({"overall": {"pc_success": 25.0, "eval_s": 1.0}}))
    flags = {"is_reached": False, "is_aimed": False, "is_success": False}
    rows = [{"seed": 1000 + i, **flags, "is_thesis_success": s, "is_stopped": p}
            for i, (s, p) in enumerate([(True, True), (True, False), (False, True), (False, False)])]
    m = eval_metrics(Path(tmp_path), rows)
    assert (m["thesis_success"], m["is_thesis_success_pct"], m["stopped"], m["stopping_accuracy"]) == (2, 50.0, 2, 0.5)
    old = eval_metrics(Path(tmp_path), [{k: v for k, v in r.items() if k != "is_stopped"} for r in rows])
    assert old["thesis_success"] is None and old["stopping_accuracy"] is None
