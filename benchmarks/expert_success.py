"""Physical success of the scripted expert (the bar for recording demonstrations).

    python benchmarks/expert_success.py [--episodes 200]

Rolls the expert out on fresh seeds for cube / rect objects with random yaw and distractors and
prints is_success (lifted >= 5 cm and held) and is_reached per configuration.
"""

from __future__ import annotations

import argparse
import os
import platform
import time

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402
from tqdm import tqdm  # noqa: E402

from lerobot_eam.envs.configuration import PandaGraspConfig  # noqa: E402
from lerobot_eam.envs.panda_grasp import PandaGraspEnv  # noqa: E402
from lerobot_eam.expert import ScriptedGraspExpert, run_expert_episode  # noqa: E402

CONFIGS = {
    "cube, random yaw, 3 distractors": dict(object="cube", rotation="random", distractors=3),
    "rect, random yaw, 3 distractors": dict(object="rect", rotation="random", distractors=3),
    "rect, vertical, no distractors": dict(object="rect", rotation="none", distractors=0),
    "rect, lower 20%, random yaw": dict(object="rect", rotation="random", region="lower20"),
    "cube, random height and size (jitter 0.4), random yaw": dict(
        object="cube", rotation="random", object_height="random", size_jitter=0.4),
    "rect, random height and size (jitter 0.4), random yaw": dict(
        object="rect", rotation="random", object_height="random", size_jitter=0.4),
}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--episodes", type=int, default=200)
    ap.add_argument("--seed", type=int, default=50_000, help="first env seed (datasets use hashed seeds)")
    args = ap.parse_args()
    rows = []
    for name, kw in CONFIGS.items():
        env = PandaGraspEnv(PandaGraspConfig(terminate_on_success=False, **kw))
        t0 = time.time()
        s = r = 0
        failures = []
        for i in tqdm(range(args.episodes), desc=name, leave=False):
            ok, reached, _, _ = run_expert_episode(env, ScriptedGraspExpert(np.random.default_rng(i)), seed=args.seed + i)
            s += ok
            r += reached
            if not ok:
                failures.append(args.seed + i)
        env.close()
        rows.append((name, s, r, time.time() - t0, failures))
    print(f"machine: {platform.node()} {platform.machine()}, {os.cpu_count()} cores; {args.episodes} episodes each")
    print("| configuration | is_success | is_reached | wall s | failed seeds |")
    print("|---|---|---|---|---|")
    for name, s, r, dt, failures in rows:
        n = args.episodes
        print(f"| {name} | {s}/{n} ({100 * s / n:.1f}%) | {r}/{n} | {dt:.0f} | {failures[:10]} |")


if __name__ == "__main__":
    main()
