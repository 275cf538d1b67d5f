"""Calibration: the camera model's geometry, the solve on synthetic points (exact without noise,
within the noise with it), calibration.json and its refusals, and ``python -m lerobot_eam.calibrate``
on rendered images and photos."""

import json

import numpy as np
import pytest

from lerobot_eam.calibrate import main
from lerobot_eam.calibration import MIN_CORNERS, detect_board, solve_camera, solve_pose, table_errors_m
from lerobot_eam.camera_model import CalibrationError, CameraModel, load_calibration, save_calibration
from lerobot_eam.envs.configuration import PandaGraspConfig
from lerobot_eam.envs.perspective import PerspectiveCamera
from lerobot_eam.marker_board import MarkerBoard
from lerobot_eam.workspace import Workspace

WORKSPACE = Workspace()
BOARD = MarkerBoard(surface_z_m=0.0005)


def _truth(size_px=1024, k1=-0.12, k2=0.02) -> CameraModel:
    return PerspectiveCamera((1.0, 0.3, 0.85), 34.0, -148.0, 45.0, k1=k1, k2=k2).camera_model(size_px)


def _assert_same_camera(a: CameraModel, b: CameraModel, atol: float, distortion_atol: float | None = None) -> None:
    np.testing.assert_allclose(a.camera_matrix, b.camera_matrix, atol=atol * 1e3)
    np.testing.assert_allclose(a.distortion, b.distortion, atol=atol if distortion_atol is None else distortion_atol)
    np.testing.assert_allclose(a.rotation, b.rotation, atol=atol)
    np.testing.assert_allclose(a.translation_m, b.translation_m, atol=atol)


# -- the camera model ---------------------------------------------------------------------------
def test_deprojection_onto_the_table_inverts_projection_with_distortion():
    camera = _truth()
    points = np.array([[x, y, z] for x in (0.3, 0.5, 0.7) for y in (-0.2, 0.0, 0.2) for z in (0.0,)])
    np.testing.assert_allclose(camera.pixels_to_plane(camera.project(points), 0.0), points, atol=1e-9)


@pytest.mark.parametrize("distortion", [(-0.3, 0.1, 0, 0, 0), (0.3, 0, 0, 0, 0), (-0.15, 0.03, 0.001, -0.002, 0.01)],
                         ids=["barrel", "pincushion", "tangential"])
def test_undistortion_inverts_distortion_over_the_whole_image(distortion):
    camera = CameraModel(640, 480, np.array([[500.0, 0, 319.5], [0, 500.0, 239.5], [0, 0, 1]]), np.array(distortion))
    v, u = np.mgrid[0:480:4, 0:640:4].astype(float)
    pixels = np.stack([u, v], axis=-1)
    np.testing.assert_allclose(camera.distort_pixels(camera.undistort_pixels(pixels)), pixels, atol=1e-9)


def test_homography_and_rectification_map_agree_with_projection():
    camera = _truth(size_px=256)
    points = np.array([[0.3, -0.2, 0.0], [0.7, 0.1, 0.0], [0.5, 0.0, 0.0]])
    ideal = np.c_[points[:, :2], np.ones(3)] @ camera.plane_homography(0.0).T
    np.testing.assert_allclose(camera.distort_pixels(ideal[:, :2] / ideal[:, 2:]), camera.project(points), atol=1e-9)
    map_u, map_v = camera.workspace_remap(WORKSPACE)
    x, y = WORKSPACE.pixel_to_world(10.0, 50.0)
    np.testing.assert_allclose([map_u[10, 50], map_v[10, 50]], camera.project([x, y, 0.0]), atol=1e-3)


def test_a_resized_camera_images_points_at_the_scaled_pixels():
    big, small = _truth(1024), _truth(1024).resized(64, 64)
    points = np.array([[0.3, -0.2, 0.0], [0.7, 0.2, 0.05]])
    np.testing.assert_allclose((small.project(points) + 0.5) * 16 - 0.5, big.project(points), atol=1e-9)
    np.testing.assert_allclose(small.camera_matrix, _truth(64).camera_matrix, atol=1e-9)


# -- the solve on synthetic points --------------------------------------------------------------
def test_pose_round_trip_on_synthetic_points_is_exact():
    truth = _truth()
    points = BOARD.corners_m()
    calib = solve_pose(points, truth.project(points), truth)
    _assert_same_camera(calib.camera, truth, atol=1e-9)
    assert calib.rms_error_px < 1e-8


def test_estimated_intrinsics_round_trip_on_synthetic_points_is_exact():
    truth = _truth()
    points = BOARD.corners_m()
    calib = solve_camera(points, truth.project(points), truth.width_px, truth.height_px)
    # k2 acts only at the image's edge: OpenCV's solver stops within 1e-4 of it.
    _assert_same_camera(calib.camera, truth, atol=1e-6, distortion_atol=1e-4)
    assert calib.rms_error_px < 1e-5


@pytest.mark.parametrize("estimate", [False, True], ids=["fixed", "estimated"])
def test_round_trip_with_pixel_noise_stays_within_the_noise(estimate):
    # 0.1 px of corner noise at 1024 px: the residual is the noise, the table stays within a millimetre.
    truth, sigma = _truth(), 0.1
    points = BOARD.corners_m()
    pixels = truth.project(points) + np.random.default_rng(0).normal(0.0, sigma, (len(points), 2))
    calib = solve_camera(points, pixels, 1024, 1024) if estimate else solve_pose(points, pixels, truth)
    assert 0.5 * sigma < calib.rms_error_px < 2 * sigma
    assert table_errors_m(truth, calib.camera, WORKSPACE).max() < 0.001


def test_too_few_points_are_refused():
    truth = _truth()
    points = BOARD.corners_m()[: MIN_CORNERS - 1]
    with pytest.raises(CalibrationError, match=f"at least {MIN_CORNERS}"):
        solve_pose(points, truth.project(points), truth)


# -- calibration.json ---------------------------------------------------------------------------
def test_calibration_json_round_trip_is_exact(tmp_path):
    camera = _truth(64)
    save_calibration(tmp_path / "calibration.json", camera, reprojection_error_px=0.01)
    loaded = load_calibration(tmp_path / "calibration.json", image_size=(64, 64))
    _assert_same_camera(loaded, camera, atol=0.0)


def test_a_missing_calibration_names_the_command_that_makes_one(tmp_path):
    with pytest.raises(CalibrationError, match="no calibration file at .*python -m lerobot_eam.calibrate --render"):
        load_calibration(tmp_path / "calibration.json")


def test_a_calibration_of_another_image_size_is_refused(tmp_path):
    save_calibration(tmp_path / "calibration.json", _truth(64))
    with pytest.raises(CalibrationError, match="is 128x96 px but the calibration is for 64x64 px"):
        load_calibration(tmp_path / "calibration.json", image_size=(128, 96))


def test_a_file_that_is_no_calibration_is_refused(tmp_path):
    (tmp_path / "calibration.json").write_text(json.dumps({"camera_matrix": [[1, 0, 0], [0, 1, 0], [0, 0, 1]]}))
    with pytest.raises(CalibrationError, match="is not a lerobot_eam.calibration/1 file"):
        load_calibration(tmp_path / "calibration.json")


# -- the command --------------------------------------------------------------------------------
def _last_line(capsys) -> str:
    return capsys.readouterr().err.strip().splitlines()[-1]


def test_render_calibration_meets_the_acceptance_figures(tmp_path, capsys):
    # One rendered marker image: <= 0.5 px reprojection error, <= 2 mm on the table.
    out = tmp_path / "calibration.json"
    assert main(["--render", "--env.camera=perspective", "--out", str(out), "--no-progress"]) == 0
    record = json.loads(out.read_text())
    assert record["measured"]["reprojection_error_px"] <= 0.5
    assert record["sim_table_error_mm"]["max"] <= 2.0
    camera = load_calibration(out, image_size=(64, 64))  # written for the env's own 64 px images
    truth = PerspectiveCamera.from_config(PandaGraspConfig(camera="perspective")).camera_model(64)
    assert np.linalg.norm(camera.position_m - truth.position_m) < 0.002


def test_a_calibration_over_the_threshold_is_refused_and_writes_nothing(tmp_path, capsys):
    out = tmp_path / "calibration.json"
    out.write_text("keep me")
    argv = ["--render", "--env.camera=perspective", "--render-size", "512", "--out", str(out), "--max-error-px", "0.001",
            "--no-progress"]
    assert main(argv) == 2
    last = _last_line(capsys)
    assert last.startswith("error:") and "over --max-error-px 0.001: nothing written" in last
    assert out.read_text() == "keep me"


def test_rendering_the_orthographic_camera_is_refused_with_the_flag_to_add(tmp_path, capsys):
    assert main(["--render", "--out", str(tmp_path / "c.json"), "--no-progress"]) == 2
    assert "--env.camera=perspective" in _last_line(capsys)


def test_a_photo_calibrates_a_real_camera_the_same_way(tmp_path, capsys):
    # A rendered image saved as a photo, read back through --image with estimated intrinsics.
    from PIL import Image

    from lerobot_eam.calibrate import env_config_from_flags, render_marker_image

    config = env_config_from_flags(["--env.camera=perspective", "--env.camera_k1=-0.1"])
    image, truth = render_marker_image(config, 768, seed=0)
    Image.fromarray(image).save(tmp_path / "photo.png")
    out = tmp_path / "calibration.json"
    argv = ["--image", str(tmp_path / "photo.png"), "--board-z-m", str(BOARD.surface_z_m), "--out", str(out), "--no-progress"]
    assert main(argv) == 0
    camera = load_calibration(out, image_size=(768, 768))
    assert json.loads(out.read_text())["intrinsics"] == "estimated"
    assert table_errors_m(truth, camera, WORKSPACE).max() < 0.002


def test_a_photo_without_the_board_is_refused_naming_the_board(tmp_path, capsys):
    from PIL import Image

    Image.fromarray(np.full((240, 320, 3), 128, np.uint8)).save(tmp_path / "blank.png")
    assert main(["--image", str(tmp_path / "blank.png"), "--out", str(tmp_path / "c.json"), "--no-progress"]) == 2
    last = _last_line(capsys)
    assert "found 0 of the board's 49 corners" in last and "8x8 squares of 60 mm" in last
    assert not (tmp_path / "c.json").exists()


def test_the_printable_board_is_found_whole_and_carries_its_print_scale(tmp_path, capsys):
    from PIL import Image

    path = tmp_path / "board.png"
    assert main(["--write-board", str(path), "--dpi", "100"]) == 0
    with Image.open(path) as img:
        assert tuple(round(d) for d in img.info["dpi"]) == (100, 100)
        pixels = np.asarray(img)
    assert len(detect_board(pixels, MarkerBoard()).ids) == MarkerBoard().num_corners
