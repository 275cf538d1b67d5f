"""``python -m lerobot_eam.calibrate``: the camera-to-workspace calibration from one image of the
marker board (:mod:`lerobot_eam.marker_board`), written to ``calibration.json``
(:func:`lerobot_eam.camera_model.save_calibration`).

    python -m lerobot_eam.calibrate --render --env.camera=perspective [--env.<field>=<value> ...] --out calibration.json
    python -m lerobot_eam.calibrate --image photo.png [--intrinsics camera.json] [board flags] --out calibration.json
    python -m lerobot_eam.calibrate --write-board board.png [--dpi 300] [board flags]

``--render`` builds the env of the ``--env.*`` flags (``lerobot-eval``'s spelling) with the board on
the table (``markers=True``), resets it (``--seed``: with pose jitter, the episode whose camera is
calibrated), takes the objects off the table and renders the top camera at ``--render-size`` px,
large enough for the board's markers. The camera's intrinsics are its config fields, exact, unless
``--estimate-intrinsics``; the calibration is written for the env's own images
(``--env.image_size``), the rendered camera resized (exact for a renderer, which scales the whole
sensor). The simulation's true camera also gives the table position error over the workspace.

``--image`` calibrates a real camera from a photo of the printed board lying flat at the pose the
board flags give (by default centred on the workspace, printed up along base +x); the intrinsics
are estimated from the photo (:mod:`lerobot_eam.calibration` says what one view supports) unless
``--intrinsics`` gives them (a ``calibration.json``, or a JSON file with ``image_width_px``,
``image_height_px``, ``camera_matrix`` and ``distortion``).

The reprojection error is printed; one above ``--max-error-px`` on the image it was measured on
is refused (exit status 2, nothing written, an existing file kept) with the fix as the last line.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import typing
from pathlib import Path

import numpy as np
from tqdm import tqdm

from lerobot_eam.calibration import (
    ESTIMATED,
    BoardDetection,
    Calibration,
    detect_board,
    draw_overlay,
    solve_camera,
    solve_pose,
    table_errors_m,
)
from lerobot_eam.camera_model import CalibrationError, CameraModel, save_calibration
from lerobot_eam.envs.configuration import PandaGraspConfig
from lerobot_eam.envs.perspective import PERSPECTIVE, PerspectiveCamera
from lerobot_eam.marker_board import DEFAULT_SQUARE_M, DEFAULT_SQUARES, MarkerBoard

DEFAULT_RENDER_SIZE_PX = 1024
DEFAULT_MAX_ERROR_PX = 1.0
BOARD_FLAGS = ("squares", "square_mm", "dictionary", "board_x_m", "board_y_m", "board_yaw_deg", "board_z_m")


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m lerobot_eam.calibrate",
        description="Calibrate the top camera against the robot base from one image of the marker board; "
        "env fields for --render are given as --env.<field>=<value>, as to lerobot-eval.",
    )
    what = p.add_mutually_exclusive_group(required=True)
    what.add_argument("--render", action="store_true", help="calibrate the env's perspective camera from a render")
    what.add_argument("--image", help="calibrate a real camera from this photo of the printed board")
    what.add_argument("--write-board", metavar="PNG", help="write the printable board image and exit")
    p.add_argument("--out", help="the calibration.json to write")
    p.add_argument("--max-error-px", type=float, default=DEFAULT_MAX_ERROR_PX,
                   help="refuse a calibration whose RMS reprojection error (on the measured image) is above this")
    p.add_argument("--render-size", type=int, default=DEFAULT_RENDER_SIZE_PX, help="--render: side of the rendered image, px")
    p.add_argument("--seed", type=int, default=0, help="--render: the env reset seed (the episode's camera pose)")
    p.add_argument("--estimate-intrinsics", action="store_true",
                   help="--render: estimate the intrinsics from the image, as for a photo, instead of taking the env's")
    p.add_argument("--intrinsics", help="--image: JSON file with the camera's intrinsics (default: estimated)")
    p.add_argument("--overlay", metavar="PNG", help="also write the image with detected (green) and reprojected (red) corners")
    p.add_argument("--dpi", type=int, default=300, help="--write-board: print resolution")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    board = p.add_argument_group("board (--image, --write-board; the default layout is the env's)")
    board.add_argument("--squares", type=int, help=f"squares a side (default {DEFAULT_SQUARES})")
    board.add_argument("--square-mm", type=float, help=f"side of a printed square, mm (default {DEFAULT_SQUARE_M * 1000:g})")
    board.add_argument("--dictionary", help="ArUco dictionary (default DICT_4X4_50)")
    board.add_argument("--board-x-m", type=float, help="board centre, base frame x, m (default 0.5)")
    board.add_argument("--board-y-m", type=float, help="board centre, base frame y, m (default 0)")
    board.add_argument("--board-yaw-deg", type=float, help="board turn about base z, deg (0: printed up along base +x)")
    board.add_argument("--board-z-m", type=float, help="printed surface above the table top, m (default 0)")
    return p


def _board(a: argparse.Namespace) -> MarkerBoard:
    given = {k: getattr(a, k) for k in BOARD_FLAGS if getattr(a, k) is not None}
    names = {"squares": "squares", "dictionary": "dictionary", "board_x_m": "centre_x_m", "board_y_m": "centre_y_m",
             "board_yaw_deg": "yaw_deg", "board_z_m": "surface_z_m"}
    values = {names[k]: v for k, v in given.items() if k in names}
    if "square_mm" in given:
        values["square_m"] = given["square_mm"] / 1000
    return MarkerBoard(**values)


def env_config_from_flags(tokens: list[str]) -> PandaGraspConfig:
    """A :class:`PandaGraspConfig` from ``--env.<field>=<value>`` / ``--env.<field> <value>`` tokens
    (``--env.type=eam_panda`` is accepted and ignored); a :class:`CalibrationError` names a bad one."""
    hints = typing.get_type_hints(PandaGraspConfig)
    known = {f.name for f in dataclasses.fields(PandaGraspConfig)}
    values: dict = {}
    tokens = list(tokens)
    while tokens:
        token = tokens.pop(0)
        if not token.startswith("--env."):
            raise CalibrationError(f"unrecognised argument {token!r}: env fields are given as --env.<field>=<value>")
        name, eq, raw = token[len("--env."):].partition("=")
        if not eq:
            if not tokens:
                raise CalibrationError(f"--env.{name} needs a value")
            raw = tokens.pop(0)
        if name == "type" and raw == "eam_panda":
            continue
        if name not in known:
            raise CalibrationError(f"--env.{name} is no field of the env (docs/env.md lists them)")
        values[name] = _convert(raw, hints[name], name)
    try:
        return PandaGraspConfig(**values)
    except ValueError as e:
        raise CalibrationError(f"env flags: {e}") from e


def _convert(raw: str, hint, name: str):
    args = [t for t in typing.get_args(hint) if t is not type(None)]
    if raw.lower() in ("none", "null") and type(None) in typing.get_args(hint):
        return None
    base = args[0] if args else hint
    if base is bool:
        if raw.lower() in ("true", "1", "yes", "false", "0", "no"):
            return raw.lower() in ("true", "1", "yes")
        raise CalibrationError(f"--env.{name}={raw!r} is not true or false")
    try:
        return base(raw)
    except ValueError:
        raise CalibrationError(f"--env.{name}={raw!r} is not a {base.__name__}") from None


def render_marker_image(config: PandaGraspConfig, size_px: int, seed: int) -> tuple[np.ndarray, CameraModel]:
    """The top camera's RGB image (size_px square) of ``config``'s env with the board on the table and
    the objects taken off it, after ``reset(seed=seed)``, and the true camera of that render."""
    import mujoco

    from lerobot_eam.envs.panda_grasp import PandaGraspEnv

    if config.camera != PERSPECTIVE:
        raise CalibrationError(
            "the orthographic camera needs no calibration (its image is the workspace grid): "
            f"calibrate the perspective camera, --env.camera={PERSPECTIVE}"
        )
    if not 64 <= size_px <= 1024:
        raise CalibrationError(f"--render-size must be in [64, 1024] px, got {size_px}")
    env = PandaGraspEnv(dataclasses.replace(config, markers=True, image_size=size_px, episode_log=None))
    try:
        env.reset(seed=seed)
        model, data = env.model, env.data
        free = [j for j in range(model.njnt) if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE]
        for i, j in enumerate(free):  # off the table, out of view: a clear board, as a user would lay it out
            data.qpos[model.jnt_qposadr[j] : model.jnt_qposadr[j] + 3] = (5.0 + i, 5.0, 0.5)
        mujoco.mj_forward(model, data)
        return env.cameras.image("top"), env.cameras.top_camera_model()
    finally:
        env.close()


def _load_intrinsics(path: str, width_px: int, height_px: int) -> CameraModel:
    try:
        data = json.loads(Path(path).read_text())
        camera = CameraModel.from_dict({"rotation_base_to_camera": np.eye(3).tolist(), "translation_base_to_camera_m": [0, 0, 0],
                                        **data})
    except FileNotFoundError:
        raise CalibrationError(f"--intrinsics {path}: no such file") from None
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise CalibrationError(
            f"--intrinsics {path} is no intrinsics file ({e!r}): it needs image_width_px, image_height_px, camera_matrix "
            "(3x3) and distortion ({k1, k2, p1, p2, k3})"
        ) from None
    camera.check_image_size(width_px, height_px, "the photo")
    return camera


def _camera_summary(camera: CameraModel) -> str:
    axis = camera.rotation[2]  # the optical axis in the base frame
    tilt = math.degrees(math.acos(max(-1.0, min(1.0, -axis[2]))))
    heading = math.degrees(math.atan2(axis[1], axis[0]))
    x, y, z = camera.position_m
    return f"camera at ({x:.4f}, {y:.4f}, {z:.4f}) m, tilted {tilt:.2f} deg from straight down, heading {heading:.2f} deg"


def _write_board(a: argparse.Namespace) -> None:
    from PIL import Image

    board = _board(a)
    px = max(8, round(board.square_m / 0.0254 * a.dpi))
    Image.fromarray(board.image(px, margin_px=px // 2)).save(a.write_board, dpi=(a.dpi, a.dpi))
    printed_mm = px / a.dpi * 25.4
    print(
        f"[calibrate] wrote {a.write_board}: {board.squares}x{board.squares} squares of {printed_mm:.2f} mm at {a.dpi} dpi "
        f"({board.squares * printed_mm / 10:.1f} cm a side, plus a white margin). Print it at 100 % scale, measure a square "
        "and pass its size as --square-mm; lay it flat, printed up along base +x, centred on the workspace "
        "(or say where with --board-x-m / --board-y-m / --board-yaw-deg)."
    )


def calibrate(a: argparse.Namespace, env_tokens: list[str]) -> dict:
    """Run one calibration (module docstring); returns what was written to ``--out``."""
    if not a.out:
        raise CalibrationError("--out is required: the calibration.json to write")
    bar = tqdm(total=4, desc="calibrate", unit="step", disable=a.no_progress, file=sys.stderr)
    if a.render:
        if any(getattr(a, k) is not None for k in BOARD_FLAGS) or a.intrinsics:
            raise CalibrationError("--render photographs the env's own board with the env's intrinsics: "
                                   "the board flags and --intrinsics are for --image")
        config = env_config_from_flags(env_tokens)
        from lerobot_eam.envs.scene import env_marker_board

        board = env_marker_board(config.workspace)
        image, truth = render_marker_image(config, a.render_size, a.seed)
        intrinsics = None if a.estimate_intrinsics else PerspectiveCamera.from_config(config).camera_model(a.render_size)
        source = {"render": {"env": config.identity_dict(), "seed": a.seed, "render_size_px": a.render_size}}
        what, out_size = "the render", (config.image_size, config.image_size)
    else:
        if env_tokens:
            raise CalibrationError(f"--env.* flags are for --render, got {env_tokens[0]!r}")
        import cv2

        image = cv2.imread(a.image, cv2.IMREAD_COLOR)
        if image is None:
            raise CalibrationError(f"--image {a.image}: not a readable image file")
        image = cv2.cvtColor(image, cv2.COLOR_BGR2RGB)
        board, truth, what = _board(a), None, a.image
        out_size = (image.shape[1], image.shape[0])
        intrinsics = _load_intrinsics(a.intrinsics, *out_size) if a.intrinsics else None
        source = {"image": str(a.image)}
    bar.update()
    detection = detect_board(image, board, what)
    bar.update()
    points = board.corners_m(detection.ids)
    calib = (solve_pose(points, detection.pixels, intrinsics) if intrinsics is not None
             else solve_camera(points, detection.pixels, detection.width_px, detection.height_px))
    bar.update()
    if a.overlay:
        from PIL import Image

        Image.fromarray(draw_overlay(image, detection, calib)).save(a.overlay)
    scale = out_size[0] / detection.width_px
    lines = _report(calib, detection, board, what)
    record = {
        "reprojection_error_px": calib.rms_error_px * scale,
        "max_reprojection_error_px": calib.max_error_px * scale,
        "measured": {"image_width_px": detection.width_px, "image_height_px": detection.height_px,
                     "reprojection_error_px": calib.rms_error_px, "max_reprojection_error_px": calib.max_error_px,
                     "corners": len(detection.ids), "board_corners": board.num_corners},
        "intrinsics": calib.intrinsics if not a.intrinsics else f"fixed: {a.intrinsics}",
        "focal_std_px": calib.focal_std_px,
        "board": board.to_dict(),
        "source": source,
    }
    if truth is not None:
        errors_mm = table_errors_m(truth, calib.camera, config.workspace) * 1000
        record["sim_table_error_mm"] = {"max": float(errors_mm.max()), "mean": float(errors_mm.mean()), "grid": "11x11 workspace"}
        lines.append(f"against the simulation's true camera: table position error max {errors_mm.max():.3f} mm, "
                     f"mean {errors_mm.mean():.3f} mm over an 11x11 grid of workspace points")
    bar.update()
    bar.close()
    for line in lines:
        print(f"[calibrate] {line}")
    if calib.rms_error_px > a.max_error_px:
        raise CalibrationError(
            f"the RMS reprojection error {calib.rms_error_px:.3f} px is over --max-error-px {a.max_error_px:g}: nothing written. "
            "Lay the board flat and fully in view, check that --square-mm is the printed square's size and the board "
            "flags say where it lies" + (f"; {a.overlay} shows the corners" if a.overlay else "; --overlay shows the corners")
        )
    camera = calib.camera.resized(*out_size)
    written = save_calibration(a.out, camera, **record)
    print(f"[calibrate] wrote {a.out} (for {out_size[0]}x{out_size[1]} px images; RMS reprojection error "
          f"{record['reprojection_error_px']:.4f} px at that size)")
    return written


def _report(calib: Calibration, detection: BoardDetection, board: MarkerBoard, what: str) -> list[str]:
    k, d = calib.camera.camera_matrix, calib.camera.distortion
    lines = [f"{len(detection.ids)} of {board.num_corners} board corners found in {what} ({detection.width_px}x{detection.height_px} px)"]
    if calib.intrinsics == ESTIMATED:
        lines.append(f"intrinsics estimated: focal {k[0, 0]:.2f} +- {calib.focal_std_px:.2f} px, k1 {d[0]:.4f}, k2 {d[1]:.4f}")
    else:
        lines.append(f"intrinsics fixed: focal {k[0, 0]:.2f} px, k1 {d[0]:.4f}, k2 {d[1]:.4f}")
    lines.append(f"reprojection error on that image: RMS {calib.rms_error_px:.4f} px, max {calib.max_error_px:.4f} px")
    lines.append(_camera_summary(calib.camera))
    return lines


def main(argv: list[str] | None = None) -> int:
    a, rest = _parser().parse_known_args(sys.argv[1:] if argv is None else argv)
    try:
        if a.write_board:
            if rest:
                raise CalibrationError(f"unrecognised argument {rest[0]!r} for --write-board")
            _write_board(a)
        else:
            calibrate(a, rest)
    except (CalibrationError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
