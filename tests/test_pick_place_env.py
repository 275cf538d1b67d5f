"""The pick-and-place tasks of the env (``--env.task=stack|place|pyramid``) and their expert."""

from __future__ import annotations

import json

import numpy as np
import pytest

import lerobot_eam  # noqa: F401  (registers the gym ids)
from lerobot_eam.envs.configuration import PandaGraspConfig
from lerobot_eam.envs.lerobot_env import EamPandaEnvConfig
from lerobot_eam.envs.pick_place import PickPlaceEnv
from lerobot_eam.envs.schedule import PickPlaceSchedule
from lerobot_eam.envs.tasks import PLACE_TOLERANCE_M, PLACE_YAW_TOLERANCE_DEG, TASKS
from lerobot_eam.pick_place_expert import PickPlaceExpert, run_pick_place_episode


def test_task_names_and_the_saved_gym_id_select_the_task():
    assert TASKS == ("grasp", "stack", "place", "pyramid")
    assert PandaGraspConfig(task="PandaGrasp-v0").task == "grasp"
    assert "task" not in PandaGraspConfig().identity_dict()  # grasp datasets keep their identity
    cfg = EamPandaEnvConfig(task="stack")
    assert cfg.gym_id == "lerobot_eam/PandaStack-v0"
    assert cfg.gym_kwargs["max_episode_steps"] == 3 * cfg.episode_length  # long enough for the primitive
    assert EamPandaEnvConfig().gym_id == "lerobot_eam/PandaGrasp-v0"
    assert PandaGraspConfig(task="place").object == "rect"  # the task fixes its object
    assert PandaGraspConfig(task="pyramid").episode_steps == 9 * PandaGraspConfig().episode_length


@pytest.mark.parametrize(("fields", "starts"), [({"task": "tower"}, "task must be one of"),
                                                 ({"task": "stack", "distractors": 2}, "distractors must stay"),
                                                 ({"task": "stack", "object": "rect"}, "object must be 'cube'")])
def test_settings_a_task_cannot_run_with_are_refused_naming_the_field(fields, starts):
    with pytest.raises(ValueError, match=f"^{starts}"):
        PandaGraspConfig(**fields)


@pytest.fixture(scope="module")
def stack_run(tmp_path_factory):
    """One stack episode of the expert, with the gripper held closed at the place for 10 steps first."""
    log = tmp_path_factory.mktemp("log") / "episodes.jsonl"
    env = PickPlaceEnv(task="stack", rotation="random", live_camera=False, terminate_on_success=False,
                       episode_log=str(log))
    expert = PickPlaceExpert()
    obs, info = env.reset(seed=0)
    home0 = obs["pixels"]["top_home"].copy()
    expert.plan(env)
    s: PickPlaceSchedule = expert.schedule
    held = []
    open_at = s.primitive_steps - s.retreat_steps - s.open_steps
    for t in range(expert.total_steps):
        if t == open_at:
            for _ in range(10):  # placed but still held
                obs, _, _, _, info = env.step(expert.action(t - 1))
                held.append(info)
        obs, _, _, _, info = env.step(expert.action(t))
    final_home = obs["pixels"]["top_home"].copy()
    hidden_now = env.cameras.image("top", hide_robot=True)
    env.close()  # writes the log line
    return {"held": held, "info": info, "home0": home0, "home": final_home, "hidden_now": hidden_now,
            "log": [json.loads(line) for line in log.read_text().splitlines()], "env": env}


def test_a_placed_but_held_object_is_not_a_success(stack_run):
    assert not any(i["is_success"] for i in stack_run["held"])
    assert stack_run["info"]["is_success"]  # released, gripper away, stable


def test_step_counts_and_the_episode_log_report_picks_and_places(stack_run):
    info = stack_run["info"]
    assert (info["primitive"], info["picks_lifted"], info["places_ok"], info["num_primitives"]) == (1, 1, 1, 1)
    (line,) = stack_run["log"]
    assert line["task"] == "stack" and line["is_success"]
    first = line["primitives"][0]
    assert (first["lifted"], first["places_ok"]) == (True, 1)
    assert "place_error_mm" not in line["primitives"][1]  # the unstarted primitive placed nothing


@pytest.mark.slow
def test_the_logs_grasp_fields_judge_the_targets_first_close_not_a_later_primitives(tmp_path):
    # The pyramid's expert closes on red, blue, yellow; the grasp fields compare a close with the red
    # target, so the blue and yellow closes must not overwrite them.
    log = tmp_path / "episodes.jsonl"
    env = PickPlaceEnv(task="pyramid", rotation="random", live_camera=False, terminate_on_success=False,
                       episode_log=str(log))
    expert = PickPlaceExpert()
    success, _, _ = run_pick_place_episode(env, expert, seed=1)
    env.close()
    (line,) = [json.loads(row) for row in log.read_text().splitlines()]
    assert success and line["picks_lifted"] == 3
    red_pick = expert.picks[0]
    assert np.hypot(*(np.array(line["cmd_xy_at_close"]) - red_pick[:2])) < 1e-4  # the red cube's pick
    assert np.hypot(*(np.array(line["tcp_xy_at_close"]) - line["target_pose"][:2])) < 0.005
    assert line["is_aimed"] and line["cmd_yaw_error_deg"] < 1.0


def test_the_log_gives_each_release_the_placed_objects_rest_error_to_its_slot(stack_run):
    env, first = stack_run["env"], stack_run["log"][0]["primitives"][0]
    (slot,) = env.slots()
    red = env.object_pose_now(0)  # the cube the expert moved, at rest after the release
    error_mm = 1000 * np.hypot(*(red[:2] - slot.xyz[:2]))
    yaw_deg = np.degrees(abs((red[3] - slot.yaw + slot.period_rad / 2) % slot.period_rad - slot.period_rad / 2))
    assert first["place_error_mm"] == pytest.approx(error_mm, abs=0.01)
    assert first["place_yaw_error_deg"] == pytest.approx(yaw_deg, abs=0.01)
    assert first["place_error_mm"] <= 1000 * PLACE_TOLERANCE_M and first["place_yaw_error_deg"] <= PLACE_YAW_TOLERANCE_DEG
    # The expert closes along the cube's faces, and the cube stays so in the fingers to the release.
    assert abs(first["held_yaw_at_lift_deg"]) < 3.0 and abs(first["held_yaw_at_release_deg"]) < 3.0


def test_the_home_view_is_re_rendered_after_the_release_without_the_arm(stack_run):
    assert not np.array_equal(stack_run["home"], stack_run["home0"])  # the red cube moved
    assert np.abs(stack_run["home"].astype(int) - stack_run["hidden_now"]).max() <= 8  # the scene as it stands, arm hidden
    red = (stack_run["home"][..., 0] > 150) & (stack_run["home"][..., 1] < 80)
    blue0 = (stack_run["home0"][..., 2] > 150) & (stack_run["home0"][..., 0] < 80)
    # Seen from above, the red cube now covers most of where the blue one was (within the 10 deg yaw tolerance).
    assert red.sum() > 0 and (red & blue0).sum() >= 0.6 * blue0.sum()


# 20 seeded scenes per task, as the generator draws them (rotation random): the acceptance.
EXPERT_SCENES = 20


@pytest.mark.slow
@pytest.mark.parametrize("task", ["stack", "place", "pyramid"])
def test_each_tasks_expert_succeeds_on_95_percent_of_seeded_scenes(task):
    env = PickPlaceEnv(task=task, rotation="random", live_camera=False, terminate_on_success=False)
    wins = sum(run_pick_place_episode(env, PickPlaceExpert(), seed)[0] for seed in range(EXPERT_SCENES))
    assert wins >= 0.95 * EXPERT_SCENES, f"{task}: {wins} / {EXPERT_SCENES}"


@pytest.mark.parametrize("task", ["place", "pyramid"])
def test_the_goal_patch_is_drawn_at_the_yaw_it_is_judged_at(task):
    # The image is all the policy sees of the goal: an outline drawn unturned while success is judged
    # at a random yaw leaves the place yaw unlearnable (a held-out place lands at a random yaw).
    env = PickPlaceEnv(task=task, rotation="random", live_camera=False, terminate_on_success=False)
    patch = env.model.geom("goal_patch").id
    drawn, goal = [], []
    for seed in range(6):
        env.reset(seed=seed)
        xmat = env.data.geom_xmat[patch].reshape(3, 3)  # the pose the renderer draws
        drawn.append(np.arctan2(xmat[1, 0], xmat[0, 0]))
        goal.append(env._goal_pose[2])
        np.testing.assert_allclose(env.data.geom_xpos[patch][:2], env._goal_pose[:2], atol=1e-9)
    diff = np.remainder(np.array(drawn) - np.array(goal) + np.pi / 2, np.pi) - np.pi / 2  # the patch is pi-symmetric
    np.testing.assert_allclose(diff, 0.0, atol=1e-6)
    assert np.ptp(goal) > 0.5, "the goals of these seeds should differ in yaw"
    env.close()


def _cube(x_m: float, z_m: float, yaw_rad: float = 0.0):
    from lerobot_eam.envs.task_outcome import ObjectState

    return ObjectState(xyz=np.array([x_m, 0.0, z_m]), yaw=yaw_rad, up_cos=1.0, speed_m_s=0.0, touched=False)


def test_only_a_release_of_a_lifted_object_gets_a_place_error():
    from lerobot_eam.envs.task_outcome import PickPlaceOutcome, Slot

    slots, out = [Slot(np.array([0.5, 0.0, 0.06]), 0.0, np.pi / 2)], PickPlaceOutcome(num_slots=1)

    def step(cube, tcp_z_m, closed, gripper_open):
        return out.update([cube], slots, [0], np.array([cube.xyz[0], 0.0, tcp_z_m]), 0.0, closed, gripper_open, 0.05, 10)

    on_table = _cube(0.3, 0.02)
    step(on_table, 0.02, True, False)  # a close that lifts nothing, then a release
    assert step(on_table, 0.02, False, True) and "place_error_mm" not in out.primitives[0]
    step(on_table, 0.02, True, False)  # a pick that lifts, carried to the slot 4 mm off and turned 3 deg
    step(_cube(0.3, 0.10), 0.10, True, False)
    placed = _cube(0.504, 0.06, np.radians(93.0))  # a quarter turn is the cube's symmetry
    assert step(placed, 0.06, False, True)
    assert out.primitives[1]["lifted"] and out.primitives[1]["places_ok"] == 1
    assert out.primitives[1]["place_error_mm"] == pytest.approx(4.0) and out.primitives[1]["place_yaw_error_deg"] == pytest.approx(3.0)


def test_the_log_says_how_each_lifted_object_sat_in_the_fingers_at_the_lift_and_at_the_release():
    from lerobot_eam.envs.task_outcome import PickPlaceOutcome, Slot

    slots, out = [Slot(np.array([0.5, 0.0, 0.06]), 0.0, np.pi / 2)], PickPlaceOutcome(num_slots=1)
    tcp_yaw = np.radians(20.0)

    def step(cube, tcp_z_m, closed, gripper_open, tcp_dx_m=0.0):
        tcp = np.array([cube.xyz[0] + tcp_dx_m, 0.0, tcp_z_m])
        return out.update([cube], slots, [0], tcp, tcp_yaw, closed, gripper_open, 0.05, 10)

    step(_cube(0.3, 0.02, np.radians(32.0)), 0.02, True, False)  # closed 12 deg off the cube's faces
    assert "held_yaw_at_lift_deg" not in out.primitives[0]  # not lifted yet
    step(_cube(0.3, 0.10, np.radians(32.0)), 0.10, True, False)
    assert out.primitives[0]["held_yaw_at_lift_deg"] == pytest.approx(12.0)
    # Released 80 deg on: -68 deg is the same seat modulo the cube's quarter turn as +22.
    tcp_yaw = np.radians(100.0)
    assert step(_cube(0.5, 0.06, np.radians(32.0)), 0.06, False, True, tcp_dx_m=-0.005)  # the TCP 5 mm behind the centre
    assert out.primitives[0]["held_yaw_at_release_deg"] == pytest.approx(22.0)
    # 5 mm along the base x is (5 cos 100, -5 sin 100) mm in the frame of a TCP turned 100 deg.
    np.testing.assert_allclose(out.primitives[0]["held_offset_at_release_mm"], [-0.87, -4.92], atol=0.01)


def test_the_log_separates_a_picks_own_offset_at_the_close_from_what_the_object_slid_in_the_fingers_after():
    from lerobot_eam.envs.task_outcome import PickPlaceOutcome, Slot

    slots, out = [Slot(np.array([0.5, 0.0, 0.06]), 0.0, np.pi / 2)], PickPlaceOutcome(num_slots=1)

    def step(cube, tcp_x_m, tcp_z_m, closed, gripper_open):
        return out.update([cube], slots, [0], np.array([tcp_x_m, 0.0, tcp_z_m]), 0.0, closed, gripper_open, 0.05, 10)

    step(_cube(0.300, 0.02), 0.303, 0.02, False, False)  # descending: no close, nothing recorded
    assert "pick_offset_at_close_mm" not in out.primitives[0]
    step(_cube(0.300, 0.02), 0.303, 0.02, True, False)  # the close, 3 mm past the centre along the TCP's x
    np.testing.assert_allclose(out.primitives[0]["pick_offset_at_close_mm"], [-3.0, 0.0], atol=0.01)
    step(_cube(0.306, 0.10), 0.303, 0.10, True, False)  # lifted, and slid 6 mm along the fingers on the way
    assert step(_cube(0.508, 0.06), 0.503, 0.06, False, True)
    held, picked = out.primitives[0]["held_offset_at_release_mm"], out.primitives[0]["pick_offset_at_close_mm"]
    assert held[0] - picked[0] == pytest.approx(8.0, abs=0.01)  # 5 mm ahead at the release, 3 mm behind at the close
