"""Overlays: the decoded grasp drawn as an oriented gripper where it was decoded, maps with angle
channels, and redraws from overlay arrays with and without a decoded yaw."""

import math

import numpy as np
import pytest

from lerobot_eam.envs.grasp_geometry import GRIPPER_OPENING_M
from lerobot_eam.viz import (
    box_outline_px,
    draw_map_overlay,
    draw_pick_place_overlay,
    gripper_segments_px,
    world_to_pixel_affine,
)
from lerobot_eam.workspace import Workspace


def _display_angle_deg(segment: np.ndarray) -> float:
    """Direction of a pixel segment [[row, col], [row, col]], degrees counter-clockwise from image right."""
    (r0, c0), (r1, c1) = segment
    return math.degrees(math.atan2(-(r1 - r0), c1 - c0))


def _same_line(a_deg: float, b_deg: float) -> bool:
    d = (a_deg - b_deg) % 180.0
    return min(d, 180.0 - d) < 1e-6


def test_the_affine_mapping_is_the_workspace_mapping_inside_and_extends_past_its_edge():
    ws = Workspace(camera_yaw_rad=math.radians(30.0))
    pts = np.array([[0.3, -0.2], [0.61, 0.07], [0.74, 0.24]])
    np.testing.assert_allclose(world_to_pixel_affine(ws, pts), np.stack(ws.world_to_pixel(pts[:, 0], pts[:, 1]), axis=1),
                               atol=1e-9)
    assert world_to_pixel_affine(ws, [[0.80, 0.0]]).shape == (1, 2)  # outside: drawn, not refused


@pytest.mark.parametrize("camera_yaw_deg", [0.0, 30.0])
@pytest.mark.parametrize("yaw_deg", [0.0, 35.0, 90.0, -60.0])
def test_the_gripper_is_drawn_at_the_decoded_point_turned_by_its_yaw(camera_yaw_deg, yaw_deg):
    """Centred on the decoded point's pixel; the finger bars at psi + 90 deg - camera yaw
    (counter-clockwise from image right), the closing line across them, the fingers the open
    span apart."""
    ws = Workspace(camera_yaw_rad=math.radians(camera_yaw_deg))
    xy, yaw = (0.55, -0.08), math.radians(yaw_deg)
    seg = gripper_segments_px(ws, xy, yaw)
    centre = np.array(ws.world_to_pixel(*xy))
    np.testing.assert_allclose(seg["closing"].mean(axis=0), centre, atol=1e-9)
    np.testing.assert_allclose(np.mean([f.mean(axis=0) for f in seg["fingers"]], axis=0), centre, atol=1e-9)
    for bar in seg["fingers"]:
        assert _same_line(_display_angle_deg(bar), yaw_deg + 90.0 - camera_yaw_deg)
    assert _same_line(_display_angle_deg(seg["closing"]), yaw_deg - camera_yaw_deg)
    # Check the convention against the mapping itself: the TCP x axis, base (cos, sin), between two mapped points.
    tip = (xy[0] + 0.05 * math.cos(yaw), xy[1] + 0.05 * math.sin(yaw))
    assert _same_line(_display_angle_deg(np.array([centre, ws.world_to_pixel(*tip)])), _display_angle_deg(seg["fingers"][0]))
    span_px = np.linalg.norm(seg["closing"][1] - seg["closing"][0])
    assert span_px == pytest.approx(GRIPPER_OPENING_M / ws.metres_per_px[0])


def test_the_open_span_drawn_is_the_env_fingers_span():
    from lerobot_eam.envs.scene import FINGER_MAX_OPENING_M

    ws = Workspace()
    seg = gripper_segments_px(ws, (0.5, 0.0), 0.0)
    span_px = np.linalg.norm(seg["closing"][1] - seg["closing"][0])
    assert span_px == pytest.approx(2 * FINGER_MAX_OPENING_M / ws.metres_per_px[0])


def test_a_rotated_box_outline_has_its_long_side_along_its_yaw():
    ws = Workspace()
    box = box_outline_px(ws, (0.5, 0.0), math.radians(90.0), (0.045, 0.015))  # long axis along base y: image horizontal
    rows, cols = box[:, 0], box[:, 1]
    assert np.ptp(cols) == pytest.approx(0.09 / ws.metres_per_px[1]) and np.ptp(rows) == pytest.approx(0.03 / ws.metres_per_px[0])


def test_an_overlay_with_angle_channels_shows_their_max_and_draws_the_gripper_and_outline():
    ws = Workspace(height_px=32, width_px=32)
    maps = np.zeros((4, 32, 32))
    maps[2, 5, 7] = 3.0  # only angle channel 2 has the peak
    image = np.zeros((3, 32, 32), np.float32)
    fig = draw_map_overlay(image, maps, ws, decoded_xy=(0.6, 0.1), true_xy=(0.5, 0.0), decoded_yaw_rad=0.4,
                           true_yaw_rad=1.0, true_half_size_m=(0.045, 0.015))
    try:
        shown = fig.axes[1].images[0].get_array()
        assert shown.shape == (32, 32) and np.unravel_index(int(np.argmax(shown)), shown.shape) == (5, 7)
        lines = {gid: [ln for ln in fig.axes[2].lines if ln.get_gid() == gid] for gid in ("finger", "closing", "true_object")}
        seg = gripper_segments_px(ws, (0.6, 0.1), 0.4)
        assert len(lines["finger"]) == 2 and len(lines["closing"]) == 1 and len(lines["true_object"]) == 1
        for line, bar in zip(lines["finger"], seg["fingers"], strict=True):
            np.testing.assert_allclose(np.stack([line.get_ydata(), line.get_xdata()], axis=1), bar)
    finally:
        import matplotlib.pyplot as plt

        plt.close(fig)
    with pytest.raises(ValueError, match="map_logits must be"):
        draw_map_overlay(image, np.zeros((1, 2, 32, 32)), ws)


@pytest.mark.parametrize("with_yaw", [True, False])
def test_compose_overlays_redraws_from_arrays_with_or_without_a_decoded_yaw(tmp_path, with_yaw):
    from lerobot_eam.lerobot_cli import compose_overlays

    ws = Workspace(height_px=16, width_px=16)
    (tmp_path / "overlays").mkdir()
    arrays = {"image": np.zeros((3, 16, 16), np.float16), "map": np.random.default_rng(0).random((16, 16)).astype(np.float32),
              "decoded_xy": np.array([0.5, 0.0])}
    if with_yaw:
        arrays["decoded_yaw_rad"] = np.float64(0.3)
    np.savez_compressed(tmp_path / "overlays" / "overlay_0000.npz", **arrays)
    rec = {"seed": 7, "target_pose": [0.5, 0.0, 0.3], "is_success": False, "is_reached": True, "yaw_error_deg": 2.0}
    (path,) = compose_overlays(tmp_path, [rec], ws, count=2, start_seed=7, object_half_size_m=(0.045, 0.015, 0.02))
    assert path.read_bytes()[:4] == b"\x89PNG"


def test_a_pick_place_overlay_draws_the_pick_on_the_pick_map_and_the_place_on_the_place_map():
    import matplotlib.pyplot as plt

    ws = Workspace(height_px=32, width_px=32)
    pick, place = (0.45, -0.1, 0.02, 0.3), (0.6, 0.12, 0.065, -0.5)
    fig = draw_pick_place_overlay(np.zeros((3, 32, 32), np.float32), np.random.rand(8, 32, 32), np.random.rand(8, 32, 32),
                                  ws, pick, place)
    try:
        def fingers(ax, name):
            return [np.stack([ln.get_ydata(), ln.get_xdata()], axis=1) for ln in ax.lines if ln.get_gid() == f"{name}_finger"]

        for ax, drawn in zip(fig.axes, (("pick", "place"), ("pick",), ("place",)), strict=True):
            for name, pose in (("pick", pick), ("place", place)):
                bars = fingers(ax, name)
                if name not in drawn:
                    assert not bars
                    continue
                expected = gripper_segments_px(ws, pose[:2], pose[3])["fingers"]
                for bar, want in zip(bars, expected, strict=True):
                    np.testing.assert_allclose(bar, want)
    finally:
        plt.close(fig)
