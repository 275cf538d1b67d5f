"""The one workspace <-> pixel mapping (thesis Eq. 7.1 / Alg. 1, camera-yaw compensation)."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from lerobot_eam.workspace import OutsideWorkspaceError, Workspace

WS = Workspace()


@settings(max_examples=300, deadline=None)
@given(
    x=st.floats(0.25, 0.75),
    y=st.floats(-0.25, 0.25),
    size=st.sampled_from([32, 64, 96, 128]),
    yaw_deg=st.sampled_from([0.0, 90.0, -90.0, 180.0, 30.0]),
)
def test_world_pixel_world_round_trip_is_exact(x, y, size, yaw_deg):
    ws = Workspace(height_px=size, width_px=size, camera_yaw_rad=math.radians(yaw_deg))
    if yaw_deg not in (0.0, 90.0, -90.0, 180.0):
        # A yawed square camera does not see the corners of the axis-aligned square: stay in the disk.
        if math.hypot(x - 0.5, y) > 0.25:
            return
    row, col = ws.world_to_pixel(x, y)
    x2, y2 = ws.pixel_to_world(row, col)
    assert abs(x2 - x) < 1e-9 and abs(y2 - y) < 1e-9


@settings(max_examples=300, deadline=None)
@given(row=st.floats(-0.5, 63.5), col=st.floats(-0.5, 63.5))
def test_pixel_world_pixel_round_trip_within_half_pixel(row, col):
    x, y = WS.pixel_to_world(row, col)
    r2, c2 = WS.world_to_pixel(x, y)
    assert abs(r2 - row) < 0.5 and abs(c2 - col) < 0.5
    # and the integer cell is the one containing the point
    r_idx, c_idx = WS.pixel_index(x, y)
    assert abs(r_idx - row) <= 0.5 + 1e-9 and abs(c_idx - col) <= 0.5 + 1e-9


def test_image_axes_match_the_top_camera():
    # image up = base +x (far from the robot), image left = base +y
    assert WS.world_to_pixel(0.75, 0.25) == (-0.5, -0.5)  # top-left corner of the image
    assert WS.world_to_pixel(0.25, -0.25) == (63.5, 63.5)  # bottom-right corner
    assert WS.pixel_to_world(31.5, 31.5) == (0.5, 0.0)


def test_matches_thesis_eq_7_1_normalised_coordinates():
    # Eq. 7.1: the normalised position within the workspace times the grid size is the pixel edge
    # coordinate (pixel centres are at +0.5).
    rng = np.random.default_rng(0)
    for x, y in rng.uniform([0.25, -0.25], [0.75, 0.25], size=(50, 2)):
        row, col = WS.world_to_pixel(x, y)
        h = (0.75 - x) / 0.5
        w = (0.25 - y) / 0.5
        assert row + 0.5 == pytest.approx(h * 64)
        assert col + 0.5 == pytest.approx(w * 64)


def test_camera_yaw_compensation_rotates_the_map_back():
    # Camera yawed by +90 deg: the scene appears rotated by -90 deg in the image; a point at the
    # image's top edge is then base +y (left of the robot) instead of base +x.
    ws = Workspace(camera_yaw_rad=math.pi / 2)
    x, y = ws.pixel_to_world(-0.5, 31.5)
    assert (x, y) == pytest.approx((0.5, 0.25))
    # The yawed camera sees the yaw-0 image turned clockwise (np.rot90(k=-1) moves (r, c) to
    # (c, H-1-r)); decoding that pixel with the yaw compensation gives the same world point.
    r, c = WS.world_to_pixel(0.6, 0.1)
    r_rot, c_rot = c, 63 - r
    assert ws.pixel_to_world(r_rot, c_rot) == pytest.approx((0.6, 0.1))


def test_arrays_are_supported():
    xs = np.array([0.3, 0.5, 0.7])
    ys = np.array([-0.2, 0.0, 0.2])
    rows, cols = WS.world_to_pixel(xs, ys)
    assert rows.shape == (3,)
    x2, y2 = WS.pixel_to_world(rows, cols)
    np.testing.assert_allclose(x2, xs)
    np.testing.assert_allclose(y2, ys)


@pytest.mark.parametrize("x,y", [(0.2, 0.0), (0.8, 0.0), (0.5, 0.3), (0.5, -0.26), (float("nan"), 0.0)])
def test_outside_world_points_raise_clear_error(x, y):
    with pytest.raises(OutsideWorkspaceError, match="outside the workspace|not finite"):
        WS.world_to_pixel(x, y)


@pytest.mark.parametrize("row,col", [(-1.0, 0.0), (64.0, 3.0), (3.0, 70.0)])
def test_outside_pixels_raise_clear_error(row, col):
    with pytest.raises(OutsideWorkspaceError, match="outside the 64x64 grid"):
        WS.pixel_to_world(row, col)


def test_degenerate_workspace_is_rejected():
    with pytest.raises(ValueError, match="x_max > x_min"):
        Workspace(x_min_m=0.5, x_max_m=0.5)
