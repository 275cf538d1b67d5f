"""The scripted expert: physically successful grasps, same motion as the shared schedule."""

import numpy as np
import pytest

from lerobot_eam.envs.configuration import GraspSchedule, PandaGraspConfig
from lerobot_eam.envs.panda_grasp import PandaGraspEnv
from lerobot_eam.envs.schedule import schedule_action
from lerobot_eam.expert import ScriptedGraspExpert, run_expert_episode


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
            run_expert_episode(env, ScriptedGraspExpert(np.random.default_rng(s)), seed=100 + s)[:2] for s in range(6)
        ]
    finally:
        env.close()
    successes = sum(s for s, _ in results)
    reached = sum(r for _, r in results)
    assert successes == 6, f"expert lifted {successes}/6"
    assert reached == 6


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
