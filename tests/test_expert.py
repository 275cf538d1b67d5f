"""The scripted expert: physically successful grasps, same motion as the shared schedule."""

import numpy as np
import pytest

from lerobot_eam.envs.configuration import PandaGraspConfig
from lerobot_eam.envs.panda_grasp import PandaGraspEnv
from lerobot_eam.envs.schedule import GraspSchedule, schedule_action
from lerobot_eam.expert import ScriptedGraspExpert, run_expert_episode

SAMPLE = 4  # episodes per configuration; every generated dataset runs the expert too (failed attempts counted)


@pytest.mark.slow
@pytest.mark.parametrize(
    "cfg",
    [
        PandaGraspConfig(object="cube", rotation="random", terminate_on_success=False),
        PandaGraspConfig(object="rect", rotation="random", distractors=3, terminate_on_success=False),
    ],
    ids=["cube-random", "rect-random-distractors"],
)
def test_expert_lifts_the_object_on_a_small_sample(cfg):
    env = PandaGraspEnv(cfg)
    try:
        results = [
            run_expert_episode(env, ScriptedGraspExpert(np.random.default_rng(s)), seed=100 + s)[:2] for s in range(SAMPLE)
        ]
    finally:
        env.close()
    successes = sum(s for s, _ in results)
    reached = sum(r for _, r in results)
    assert successes == SAMPLE, f"expert lifted {successes}/{SAMPLE}"
    assert reached == SAMPLE


def test_expert_grasp_points_lie_in_the_grasp_region_and_align_with_the_object():
    env = PandaGraspEnv(PandaGraspConfig(object="rect", rotation="random"))
    try:
        expert = ScriptedGraspExpert(np.random.default_rng(0))
        for seed in range(10):
            env.reset(seed=seed)
            x, y, _, yaw = env.target_pose_now()
            gx, gy, gz, gyaw = expert.plan(env)
            assert gz == pytest.approx(env.config.grasp_height_m)  # the height the EAM policy defaults to
            c, s = np.cos(yaw), np.sin(yaw)
            u, v = c * (gx - x) + s * (gy - y), -s * (gx - x) + c * (gy - y)
            hx, hy = env.grasp_region_half_m()
            assert abs(u) <= hx and abs(v) <= hy
            # the gripper yaw equals the object yaw modulo a half turn
            assert np.isclose(np.cos(2 * (gyaw - yaw)), 1.0, atol=1e-6)
    finally:
        env.close()


def test_expert_plays_the_shared_schedule():
    sched = GraspSchedule()
    grasp = np.array([0.5, 0.1, 0.02, 0.3], np.float32)
    expert = ScriptedGraspExpert(np.random.default_rng(0), schedule=sched, grasp=grasp)
    for t in range(sched.total_steps):
        np.testing.assert_array_equal(expert.action(t), schedule_action(sched, t, grasp))
    first_close = sched.approach_steps + sched.descend_steps
    assert expert.action(first_close - 1)[4] == 0.0 and expert.action(first_close)[4] == 1.0
    assert expert.action(0)[2] == pytest.approx(sched.hover_height_m)
    assert expert.action(sched.total_steps - 1)[2] == pytest.approx(sched.lift_height_m)


def test_schedule_scales_with_the_control_rate():
    s20 = GraspSchedule().scaled_to_fps(20)
    assert s20.total_steps == 2 * GraspSchedule().total_steps


def test_expert_needs_a_plan_first():
    with pytest.raises(RuntimeError, match="plan"):
        ScriptedGraspExpert(np.random.default_rng(0)).action(0)


@pytest.mark.slow
def test_schedule_and_expert_work_at_another_control_rate():
    cfg = PandaGraspConfig(object="cube", fps=20, episode_length=90, terminate_on_success=False)
    env = PandaGraspEnv(cfg)
    try:
        expert = ScriptedGraspExpert(np.random.default_rng(0), schedule=GraspSchedule().scaled_to_fps(20))
        success, reached, _, steps = run_expert_episode(env, expert, seed=3)
    finally:
        env.close()
    assert success and reached
    assert steps == 2 * GraspSchedule().total_steps


# (object, object yaw at reset, expected label yaw), rad.
LABEL_CASES = {
    "rect": [(2.0, 2.0 - np.pi), (-1.2, -1.2)],  # a half turn away is the same parallel-jaw grasp
    "cube": [(1.2, 1.2 - np.pi / 2), (-0.9, -0.9 + np.pi / 2)],  # a cube also repeats every quarter turn
}


@pytest.mark.parametrize("obj", sorted(LABEL_CASES))
def test_expert_labels_reduce_the_object_yaw_modulo_its_grasp_period(obj):
    """The label yaw is the object's yaw reduced into [-period/2, period/2) (the turn nearest the
    home yaw 0), and every action frame carries the grasp's x, y and yaw."""
    env = PandaGraspEnv(PandaGraspConfig(object=obj, live_camera=False))
    period = env.config.grasp_yaw_period_rad
    try:
        for object_yaw, label_yaw in LABEL_CASES[obj]:
            env.reset(seed=0, options={"target_pose": [0.5, 0.0, object_yaw]})
            expert = ScriptedGraspExpert(np.random.default_rng(0))
            grasp = expert.plan(env)
            assert -period / 2 <= grasp[3] < period / 2
            assert grasp[3] == pytest.approx(label_yaw, abs=2e-3)  # the object settles at reset
            actions = np.stack([expert.action(t) for t in range(expert.schedule.total_steps)])
            np.testing.assert_array_equal(actions[:, [0, 1, 3]], np.broadcast_to(grasp[[0, 1, 3]], (len(actions), 3)))
    finally:
        env.close()
