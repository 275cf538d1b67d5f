"""How far off the object's yaw a grasp may be and still lift: the basis of ``yaw_tolerance_deg``.

    python benchmarks/bench_yaw_tolerance.py [--episodes 20] [--deltas 0 5 10 15 20 25 30 35 40]

Runs the scripted expert on randomly rotated rectangles and cubes (no distractors) with a
deliberate offset ``delta`` added to its grasp yaw (sign alternating per episode, the same seeds
for every delta, so rows differ only by the offset) and prints per object and delta: the lift
rate (``is_success``), the TCP's measured yaw error at the close (median, degrees, reduced
modulo the object's grasp period: checks that the offset reached the gripper), and the
geometric bound: the object's extent across the fingers at that offset against the open
fingers' span. Extent across the fingers of a box with half sizes (hx, hy) gripped across its
y side at offset d: ``2 (hy cos d + hx sin d)``.
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import time

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402
from tqdm import tqdm  # noqa: E402

from lerobot_eam.envs.configuration import PandaGraspConfig  # noqa: E402
from lerobot_eam.envs.grasp_geometry import GRIPPER_OPENING_M  # noqa: E402
from lerobot_eam.envs.metrics import NOT_CLOSED, wrap_half_turn  # noqa: E402
from lerobot_eam.envs.panda_grasp import PandaGraspEnv  # noqa: E402
from lerobot_eam.expert import ScriptedGraspExpert  # noqa: E402

OPEN_SPAN_M = GRIPPER_OPENING_M  # both fingers at their joint limit


def extent_across_fingers_m(half_x_m: float, half_y_m: float, offset_rad: float) -> float:
    """Width of a box's footprint along the fingers' closing axis when the grasp yaw is
    ``offset_rad`` off the box's yaw (fingers meant to close across its y side), metres."""
    d = abs(offset_rad)
    return 2 * (half_y_m * math.cos(d) + half_x_m * math.sin(d))


def run_offset(env: PandaGraspEnv, offset_deg: float, episodes: int, seed0: int) -> tuple[int, list[float]]:
    """Lifts and TCP yaw errors at the close (degrees) of ``episodes`` expert grasps off by ``offset_deg``."""
    lifted, errors = 0, []
    for i in range(episodes):
        env.reset(seed=seed0 + i)
        expert = ScriptedGraspExpert(np.random.default_rng(seed0 + i), schedule=env.config.schedule)
        grasp = expert.plan(env)
        sign = 1.0 if i % 2 == 0 else -1.0
        # A half turn is the same grasp, so wrapping keeps the offset inside the action's yaw range.
        grasp[3] = wrap_half_turn(float(grasp[3]) + sign * math.radians(offset_deg))
        success = False
        for t in range(expert.schedule.total_steps):
            _, _, terminated, truncated, info = env.step(expert.action(t))
            success = success or info["is_success"]
            if terminated or truncated:
                break
        lifted += success
        if info["yaw_error_deg"] != NOT_CLOSED:
            errors.append(info["yaw_error_deg"])
    return lifted, errors


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--episodes", type=int, default=20, help="episodes per object and offset")
    ap.add_argument("--deltas", type=float, nargs="+", default=[0, 5, 10, 15, 20, 25, 30, 35, 40], help="yaw offsets, deg")
    ap.add_argument("--objects", nargs="+", default=["rect", "cube"])
    ap.add_argument("--seed", type=int, default=60_000, help="first env seed")
    args = ap.parse_args()
    print(f"machine: {platform.node()} {platform.machine()}, {os.cpu_count()} cores; {args.episodes} episodes "
          f"per row, seeds {args.seed}..{args.seed + args.episodes - 1}; open finger span {100 * OPEN_SPAN_M:.1f} cm")
    print("| object | yaw offset deg | lifted | TCP yaw error at close deg (median) | extent across fingers cm | fits open fingers |")
    print("|---|---|---|---|---|---|")
    t0 = time.time()
    for obj in args.objects:
        env = PandaGraspEnv(PandaGraspConfig(object=obj, rotation="random", live_camera=False, home_camera=True))
        hx, hy, _ = env.config.object_half_size_m
        for delta in tqdm(args.deltas, desc=obj, leave=False):
            lifted, errors = run_offset(env, delta, args.episodes, args.seed)
            extent = extent_across_fingers_m(hx, hy, math.radians(delta))
            n = args.episodes
            tqdm.write(f"| {obj} | {delta:g} | {lifted}/{n} ({100 * lifted / n:.0f} %) | {np.median(errors) if errors else float("nan"):.1f} | "
                       f"{100 * extent:.1f} | {'yes' if extent < OPEN_SPAN_M else 'no'} |")
        env.close()
    print(f"wall time {time.time() - t0:.0f} s")


if __name__ == "__main__":
    main()
