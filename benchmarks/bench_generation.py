"""Demonstration-generation throughput with 1 and more worker processes (``--workers``), in one run.

    python benchmarks/bench_generation.py [--episodes 10] [--workers 1 2] [--rounds 1]

Each measurement generates the same dataset (rect, random yaw, 3 distractors, 64x64 PNG) from
scratch into a temporary directory and times the whole call: worker start-up (spawned processes
import the stack again), the episodes, and, with several workers, the merge by LeRobot's
``aggregate_datasets``. Worker counts are timed alternately (the machine has slow phases); the
table gives the median wall time per count and the throughput relative to one worker.
"""

from __future__ import annotations

import argparse
import logging
import os
import platform
import shutil
import tempfile
import time

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402

from datasets_gen.generate import GenerationConfig, generate  # noqa: E402
from lerobot_eam.envs.configuration import PandaGraspConfig  # noqa: E402


def time_generation(num_episodes: int, workers: int) -> float:
    """Wall seconds to generate ``num_episodes`` episodes with ``workers`` processes."""
    tmp = tempfile.mkdtemp(prefix="bench_gen_")
    try:
        cfg = GenerationConfig(
            repo_id="bench/gen", root=os.path.join(tmp, "ds"), num_locations=num_episodes, seed=0,
            env=PandaGraspConfig(object="rect", rotation="random", distractors=3),
        )
        t0 = time.perf_counter()
        generate(cfg, workers=workers, progress=False)
        return time.perf_counter() - t0
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--episodes", type=int, default=10, help="episodes per measurement")
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2], help="worker counts to compare (first = baseline)")
    ap.add_argument("--rounds", type=int, default=1, help="alternating rounds (medians reported)")
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING, format="%(name)s: %(message)s")
    logging.getLogger("datasets_gen.parallel").setLevel(logging.INFO)  # start-up / episodes / merge split

    times: dict[int, list[float]] = {w: [] for w in args.workers}
    for _ in range(args.rounds):
        for w in args.workers:
            times[w].append(time_generation(args.episodes, w))
    wall = {w: float(np.median(v)) for w, v in times.items()}
    base = args.episodes / wall[args.workers[0]]

    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"machine: {platform.node()} {platform.machine()}, {os.cpu_count()} cores, load average {load:.1f} at the end; "
          f"{args.episodes} episodes x {args.rounds} rounds; rect, random yaw, 3 distractors, 64x64 PNG")
    print("| workers | wall s | episodes/s | ratio |")
    print("|---|---|---|---|")
    for w in args.workers:
        eps = args.episodes / wall[w]
        print(f"| {w} | {wall[w]:.1f} | {eps:.2f} | {eps / base:.2f} |")


if __name__ == "__main__":
    main()
