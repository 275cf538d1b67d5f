"""Env and demonstration-generation throughput on this machine.

    python benchmarks/bench_env.py [--episodes 20]

Prints a table: env steps/s with and without rendering the top image, expert episodes/s for a
bare rollout and when recorded into a LeRobotDataset, and the recording overhead ratio. All
figures come from the same run; the machine has slow phases, so configs are timed alternately.
"""

from __future__ import annotations

import argparse
import os
import platform
import shutil
import tempfile
import time

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402

from datasets_gen.generate import GenerationConfig, generate  # noqa: E402
from lerobot_eam.envs.configuration import PandaGraspConfig  # noqa: E402
from lerobot_eam.envs.panda_grasp import PandaGraspEnv  # noqa: E402
from lerobot_eam.expert import ScriptedGraspExpert, run_expert_episode  # noqa: E402


class _NoRenderEnv(PandaGraspEnv):
    """The same env with the per-step top render replaced by the reset image (physics + IK only)."""

    def _render_camera(self, camera: str) -> np.ndarray:
        if self._home_image is not None:
            return self._home_image
        return super()._render_camera(camera)


def time_steps(env: PandaGraspEnv, n_steps: int, seed: int) -> float:
    expert = ScriptedGraspExpert(np.random.default_rng(seed))
    env.reset(seed=seed)
    expert.plan(env)
    t0 = time.perf_counter()
    done = 0
    while done < n_steps:
        env.reset(seed=seed + done)
        expert.plan(env)
        for t in range(expert.schedule.total_steps):
            env.step(expert.action(t))
            done += 1
    return done / (time.perf_counter() - t0)


def time_bare_episodes(env: PandaGraspEnv, n: int, seed: int) -> float:
    t0 = time.perf_counter()
    for i in range(n):
        run_expert_episode(env, ScriptedGraspExpert(np.random.default_rng(i)), seed=seed + i)
    return n / (time.perf_counter() - t0)


def time_generation(env_cfg: PandaGraspConfig, n: int, seed: int) -> float:
    tmp = tempfile.mkdtemp(prefix="bench_gen_")
    try:
        cfg = GenerationConfig(repo_id="bench/gen", root=os.path.join(tmp, "ds"), num_locations=n, seed=seed, env=env_cfg)
        t0 = time.perf_counter()
        generate(cfg, progress=False)
        return n / (time.perf_counter() - t0)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--episodes", type=int, default=20, help="episodes per measurement")
    ap.add_argument("--rounds", type=int, default=2, help="alternating rounds (medians reported)")
    args = ap.parse_args()

    cfg = PandaGraspConfig(object="rect", rotation="random", distractors=3, terminate_on_success=False)
    env = PandaGraspEnv(cfg)
    bare_env = _NoRenderEnv(cfg)
    n_steps = args.episodes * ScriptedGraspExpert(np.random.default_rng(0)).schedule.total_steps
    rows: dict[str, list[float]] = {k: [] for k in ("step_render", "step_norender", "episode_bare", "episode_recorded")}
    for r in range(args.rounds):
        rows["step_render"].append(time_steps(env, n_steps, seed=1000 * r))
        rows["step_norender"].append(time_steps(bare_env, n_steps, seed=1000 * r))
        rows["episode_bare"].append(time_bare_episodes(env, args.episodes, seed=1000 * r))
        rows["episode_recorded"].append(time_generation(cfg, args.episodes, seed=r))
    med = {k: float(np.median(v)) for k, v in rows.items()}

    print(f"machine: {platform.node()} {platform.machine()}, {os.cpu_count()} cores; "
          f"{args.episodes} episodes x {args.rounds} rounds; rect, random yaw, 3 distractors, 64x64")
    print("| measure | value | ratio |")
    print("|---|---|---|")
    print(f"| env steps/s, with top render (64x64) | {med['step_render']:.0f} | 1.00 |")
    print(f"| env steps/s, physics + IK only | {med['step_norender']:.0f} | {med['step_norender'] / med['step_render']:.2f} |")
    print(f"| expert episodes/s, bare rollout | {med['episode_bare']:.2f} | 1.00 |")
    print(f"| expert episodes/s, recorded to LeRobotDataset | {med['episode_recorded']:.2f} | "
          f"{med['episode_recorded'] / med['episode_bare']:.2f} |")
    print(f"recording overhead: {100 * (med['episode_bare'] / med['episode_recorded'] - 1):.0f}% time per episode")


if __name__ == "__main__":
    main()
