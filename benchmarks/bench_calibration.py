"""Calibration accuracy from one rendered marker image, against the simulation's true camera.

    python benchmarks/bench_calibration.py [--render-size 1024] [--jitter-seeds 5]

For each camera (the default perspective camera, one with radial distortion, and the default one
jittered by up to 3 cm and 3 deg per episode, over several reset seeds) the marker board is
rendered as ``python -m lerobot_eam.calibrate --render`` renders it, its corners detected and the
camera solved with the env's intrinsics fixed (the CLI's default) and with them estimated from the
image (the ``--image`` path for a real camera). Printed per row: corners found, the RMS and largest
reprojection error on the rendered image (px), and the table position error over an 11 x 11 grid of
workspace points on the table (true camera's pixel de-projected by the calibration; max and mean,
mm), plus the camera centre's error (mm).
"""

from __future__ import annotations

import argparse
import os
import platform

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402

from lerobot_eam.calibrate import render_marker_image  # noqa: E402
from lerobot_eam.calibration import detect_board, solve_camera, solve_pose, table_errors_m  # noqa: E402
from lerobot_eam.envs.configuration import PandaGraspConfig  # noqa: E402
from lerobot_eam.envs.perspective import PerspectiveCamera  # noqa: E402
from lerobot_eam.envs.scene import env_marker_board  # noqa: E402


def cameras(jitter_seeds: int) -> list[tuple[str, PandaGraspConfig, int]]:
    """(label, env config, reset seed) of each camera measured."""
    rows = [("default", PandaGraspConfig(camera="perspective"), 0),
            ("k1=-0.15, k2=0.03", PandaGraspConfig(camera="perspective", camera_k1=-0.15, camera_k2=0.03), 0)]
    jittered = PandaGraspConfig(camera="perspective", camera_jitter_m=0.03, camera_jitter_deg=3.0)
    rows += [(f"jitter 3 cm/3 deg, seed {s}", jittered, s) for s in range(jitter_seeds)]
    return rows


def measure(config: PandaGraspConfig, seed: int, size_px: int) -> list[dict]:
    """The two solves (fixed, estimated intrinsics) of one rendered marker image."""
    image, truth = render_marker_image(config, size_px, seed)
    board = env_marker_board(config.workspace)
    found = detect_board(image, board)
    points = board.corners_m(found.ids)
    fixed = solve_pose(points, found.pixels, PerspectiveCamera.from_config(config).camera_model(size_px))
    estimated = solve_camera(points, found.pixels, size_px, size_px)
    rows = []
    for name, calib in (("fixed", fixed), ("estimated", estimated)):
        errors_mm = table_errors_m(truth, calib.camera, config.workspace) * 1000
        rows.append({"intrinsics": name, "corners": f"{len(found.ids)}/{board.num_corners}", "rms_px": calib.rms_error_px,
                     "max_px": calib.max_error_px, "table_max_mm": errors_mm.max(), "table_mean_mm": errors_mm.mean(),
                     "centre_mm": 1000 * float(np.linalg.norm(calib.camera.position_m - truth.position_m))})
    return rows


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--render-size", type=int, default=1024, help="side of the rendered marker image, px")
    p.add_argument("--jitter-seeds", type=int, default=5, help="reset seeds of the jittered camera")
    a = p.parse_args()
    print(f"# calibration from one {a.render_size} px rendered marker image; {os.cpu_count()}-core {platform.processor() or platform.machine()}")
    header = ("camera", "intrinsics", "corners", "rms px", "max px", "table max mm", "table mean mm", "centre mm")
    print("| " + " | ".join(header) + " |\n|" + "---|" * len(header))
    worst = {"fixed": [0.0, 0.0], "estimated": [0.0, 0.0]}
    for label, config, seed in cameras(a.jitter_seeds):
        for r in measure(config, seed, a.render_size):
            worst[r["intrinsics"]] = [max(worst[r["intrinsics"]][0], r["rms_px"]), max(worst[r["intrinsics"]][1], r["table_max_mm"])]
            print(f"| {label} | {r['intrinsics']} | {r['corners']} | {r['rms_px']:.3f} | {r['max_px']:.3f} | "
                  f"{r['table_max_mm']:.3f} | {r['table_mean_mm']:.3f} | {r['centre_mm']:.2f} |", flush=True)
    for name, (rms, table) in worst.items():
        print(f"worst over the cameras, {name} intrinsics: RMS reprojection {rms:.3f} px, table position {table:.3f} mm "
              "(acceptance: <= 0.5 px, <= 2 mm)")


if __name__ == "__main__":
    main()
