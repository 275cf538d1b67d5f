"""Specifications of target maps, losses and decoding (lerobot_eam.policies.eam.maps and .decode)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from lerobot_eam.policies.eam.decode import decode_map, decode_pixel
from lerobot_eam.policies.eam.maps import (
    FAR_SCALE,
    NEIGHBOUR_VALUE,
    eam_loss,
    gradient_map,
    make_target_maps,
    maps_from_pixels,
    one_hot_map,
)
from lerobot_eam.workspace import OutsideWorkspaceError, Workspace

WS = Workspace()  # 0.5 x 0.5 m, 64 x 64
WS_RECT = Workspace(x_min_m=0.3, x_max_m=0.7, y_min_m=-0.3, y_max_m=0.3, height_px=32, width_px=48)


def all_pixels(ws: Workspace) -> tuple[np.ndarray, np.ndarray]:
    r, c = np.meshgrid(np.arange(ws.height_px), np.arange(ws.width_px), indexing="ij")
    return r.ravel(), c.ravel()


# ---------------------------------------------------------------------------------------------
# round trips
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("ws", [WS, WS_RECT], ids=["64x64", "32x48"])
@pytest.mark.parametrize("kind", ["one_hot", "gradient"])
def test_every_pixel_round_trips(ws, kind):
    rows, cols = all_pixels(ws)
    x, y = ws.pixel_to_world(rows.astype(float), cols.astype(float))
    xy = torch.tensor(np.stack([x, y], 1))
    for chunk in torch.arange(len(xy)).split(512):
        maps = make_target_maps(ws, xy[chunk], kind=kind)
        assert maps.shape == (len(chunk), 1, ws.height_px, ws.width_px) and maps.dtype == torch.float32
        r, c = decode_pixel(maps)
        assert torch.equal(r, torch.as_tensor(rows[chunk.numpy()])) and torch.equal(
            c, torch.as_tensor(cols[chunk.numpy()])
        )
        back = decode_map(ws, maps, dtype=torch.float64)
        assert torch.allclose(back, xy[chunk], atol=1e-9)


@pytest.mark.parametrize("kind", ["one_hot", "gradient"])
def test_single_map_functions_match_batched(kind):
    fn = one_hot_map if kind == "one_hot" else gradient_map
    for ws, x, y in [
        (WS, 0.5, 0.0),
        (WS, 0.26, 0.24),
        (WS, 0.74, -0.249),
        (WS_RECT, 0.6123, 0.0311),
        (WS_RECT, 0.3, 0.3),
    ]:
        single = fn(ws, x, y)
        batched = make_target_maps(ws, torch.tensor([[x, y]]), kind=kind)[0, 0].numpy()
        assert isinstance(single, np.ndarray) and single.shape == (ws.height_px, ws.width_px)
        np.testing.assert_array_equal(single, batched)
        assert np.unravel_index(single.argmax(), single.shape) == ws.pixel_index(x, y)


@settings(max_examples=200, deadline=None)
@given(
    u=st.floats(0.0, 1.0),
    v=st.floats(0.0, 1.0),
    ws=st.sampled_from([WS, WS_RECT]),
    kind=st.sampled_from(["one_hot", "gradient"]),
    subpixel=st.booleans(),
)
def test_world_point_decodes_within_half_a_pixel(u, v, ws, kind, subpixel):
    x = ws.x_min_m + u * (ws.x_max_m - ws.x_min_m)
    y = ws.y_min_m + v * (ws.y_max_m - ws.y_min_m)
    maps = make_target_maps(ws, torch.tensor([[x, y]], dtype=torch.float64), kind=kind)
    r, c = decode_pixel(maps)
    assert (r.item(), c.item()) == ws.pixel_index(x, y)
    xd, yd = decode_map(ws, maps, subpixel=subpixel, dtype=torch.float64)[0].tolist()
    mx, my = ws.metres_per_px
    assert abs(xd - x) <= 0.5 * mx + 1e-9 and abs(yd - y) <= 0.5 * my + 1e-9


def test_unbatched_map_decodes_to_a_point():
    m = one_hot_map(WS, 0.6, 0.1)
    out = decode_map(WS, m)
    assert out.shape == (2,)
    r, c = decode_pixel(m)
    assert r.ndim == 0 and (r.item(), c.item()) == WS.pixel_index(0.6, 0.1)


def test_float32_edge_points_are_accepted_and_input_untouched():
    corners = torch.tensor([[0.3, 0.3], [0.7, -0.3]], dtype=torch.float32)  # float32 rounds 0.3 up
    maps = make_target_maps(WS_RECT, corners)
    r, c = decode_pixel(maps)
    assert r.tolist() == [31, 0] and c.tolist() == [0, 47]
    xy = torch.tensor([[0.25 - 1e-7, 0.0]], dtype=torch.float64)
    make_target_maps(WS, xy)
    assert xy[0, 0].item() == 0.25 - 1e-7
    with pytest.raises(OutsideWorkspaceError):
        make_target_maps(WS, torch.tensor([[0.25 - 1e-3, 0.0]]))


def test_outside_workspace_target_raises():
    with pytest.raises(OutsideWorkspaceError):
        make_target_maps(WS, torch.tensor([[0.9, 0.0]]))
    with pytest.raises(ValueError, match=r"\(B, 2\)"):
        make_target_maps(WS, torch.zeros(3))


# ---------------------------------------------------------------------------------------------
# map values
# ---------------------------------------------------------------------------------------------
def test_one_hot_values():
    m = one_hot_map(WS, 0.4, -0.1)
    assert m.sum() == 1.0 and m.max() == 1.0 and m[WS.pixel_index(0.4, -0.1)] == 1.0


def test_gradient_map_explicit_values():
    m = maps_from_pixels([10], [20], 64, 64, "gradient")[0, 0].numpy()
    l1max = max(10, 53) + max(20, 43)  # 96: to the bottom-right corner
    assert m[10, 20] == 1.0
    for dr in (-1, 0, 1):
        for dc in (-1, 0, 1):
            if dr or dc:
                assert m[10 + dr, 20 + dc] == NEIGHBOUR_VALUE
    assert m[10, 22] == pytest.approx(0.4 * (1 - 2 / l1max))
    assert m[10, 25] == pytest.approx(0.4 * (1 - 5 / l1max))
    assert m[0, 0] == pytest.approx(0.4 * (1 - 30 / l1max))
    assert m[63, 63] == pytest.approx(0.0, abs=1e-7)
    outside = np.ones_like(m, dtype=bool)
    outside[9:12, 19:22] = False
    assert m[outside].max() <= 0.4 and m[outside].min() >= 0.0


def test_gradient_map_four_neighbourhood():
    m = maps_from_pixels([10], [20], 64, 64, "gradient", neighbourhood=4)[0, 0].numpy()
    assert m[9, 20] == m[11, 20] == m[10, 19] == m[10, 21] == NEIGHBOUR_VALUE
    assert m[11, 21] == pytest.approx(0.4 * (1 - 2 / 96))  # diagonal: L1 = 2, not adjacent


@settings(max_examples=60, deadline=None)
@given(
    h=st.integers(1, 40),
    w=st.integers(1, 40),
    fr=st.floats(0, 1, exclude_max=True),
    fc=st.floats(0, 1, exclude_max=True),
    nb=st.sampled_from([4, 8]),
)
def test_gradient_map_matches_eq_7_4_everywhere(h, w, fr, fc, nb):
    r, c = int(fr * h), int(fc * w)
    m = maps_from_pixels([r], [c], h, w, "gradient", neighbourhood=nb)[0, 0].double().numpy()
    rr, cc = np.meshgrid(np.arange(h), np.arange(w), indexing="ij")
    l1 = np.abs(rr - r) + np.abs(cc - c)
    cheb = np.maximum(np.abs(rr - r), np.abs(cc - c))
    l1max = max(r, h - 1 - r) + max(c, w - 1 - c)
    near = (cheb == 1) if nb == 8 else (l1 == 1)
    expected = np.where(l1 == 0, 1.0, np.where(near, NEIGHBOUR_VALUE, FAR_SCALE * (1 - l1 / max(l1max, 1))))
    np.testing.assert_allclose(m, expected, atol=1e-7)
    assert m.argmax() == r * w + c


# ---------------------------------------------------------------------------------------------
# camera yaw
# ---------------------------------------------------------------------------------------------
def test_yawed_camera_map_is_clockwise_rotated_and_decodes_to_same_point():
    ws_yaw = Workspace(camera_yaw_rad=math.pi / 2)
    rows, cols = all_pixels(WS)
    maps0 = maps_from_pixels(rows, cols, 64, 64, "one_hot")
    world0 = decode_map(WS, maps0, dtype=torch.float64)
    # Numerically established convention: yaw +90 deg shows the yaw-0 map rotated clockwise (rot90 k=-1).
    rotated = torch.rot90(maps0, -1, dims=(-2, -1))
    assert torch.allclose(decode_map(ws_yaw, rotated, dtype=torch.float64), world0, atol=1e-9)
    # the other direction would decode elsewhere
    wrong = decode_map(ws_yaw, torch.rot90(maps0, 1, dims=(-2, -1)), dtype=torch.float64)
    assert (wrong - world0).abs().max() > 0.1
    # and targets built for the yawed camera are exactly the rotated yaw-0 targets
    for kind in ["one_hot", "gradient"]:
        t0 = make_target_maps(WS, world0[::37], kind=kind)
        ty = make_target_maps(ws_yaw, world0[::37], kind=kind)
        assert torch.equal(ty, torch.rot90(t0, -1, dims=(-2, -1)))


# ---------------------------------------------------------------------------------------------
# sub-pixel decoding
# ---------------------------------------------------------------------------------------------
def _blob(h: int, w: int, r0: float, c0: float, sigma: float = 1.5) -> torch.Tensor:
    rr, cc = torch.meshgrid(torch.arange(h, dtype=torch.float64), torch.arange(w, dtype=torch.float64), indexing="ij")
    return -((rr - r0) ** 2 + (cc - c0) ** 2) / (2 * sigma**2)


@settings(max_examples=100, deadline=None)
@given(r0=st.floats(2.0, 29.0), c0=st.floats(2.0, 45.0))
def test_subpixel_decoding_recovers_fractional_peaks(r0, c0):
    logits = _blob(32, 48, r0, c0)
    # Gaussian-valued blob: well within half a pixel
    r, c = decode_pixel(torch.exp(logits), subpixel=True)
    assert math.hypot(r.item() - r0, c.item() - c0) < 0.2
    # Gaussian logits: the parabola is exact
    r, c = decode_pixel(logits, subpixel=True)
    assert abs(r.item() - r0) < 1e-6 and abs(c.item() - c0) < 1e-6
    # and the world point follows
    x, y = decode_map(WS_RECT, logits[None, None], subpixel=True, dtype=torch.float64)[0].tolist()
    xe, ye = WS_RECT.pixel_to_world(r0, c0)
    assert abs(x - xe) < 1e-6 and abs(y - ye) < 1e-6


def test_subpixel_is_clamped_to_the_grid_and_the_peak_cell():
    m = torch.zeros(1, 1, 8, 8)
    m[0, 0, 0, 7] = 1.0  # corner peak: no neighbour outside
    r, c = decode_pixel(m, subpixel=True)
    assert (r.item(), c.item()) == (0.0, 7.0)
    m = torch.zeros(1, 1, 8, 8)
    m[0, 0, 4, 4], m[0, 0, 4, 5] = 1.0, 1.0  # plateau: offset at most half a pixel
    r, c = decode_pixel(m, subpixel=True)
    assert r.item() == 4.0 and 4.0 <= c.item() <= 4.5


# ---------------------------------------------------------------------------------------------
# losses
# ---------------------------------------------------------------------------------------------
def test_softmax_ce_is_minimised_at_the_target():
    target = maps_from_pixels([5, 20], [7, 3], 24, 24, "one_hot")
    at_target = 20.0 * target
    elsewhere = 20.0 * maps_from_pixels([6, 0], [7, 23], 24, 24, "one_hot")
    l_t = eam_loss(at_target, target, "softmax_ce")
    assert l_t < 1e-5 < eam_loss(elsewhere, target, "softmax_ce")
    assert l_t < eam_loss(torch.zeros_like(target), target, "softmax_ce")
    # raising the logit at the target lowers the loss
    pred = torch.zeros_like(target, requires_grad=True)
    eam_loss(pred, target, "softmax_ce").backward()
    assert (pred.grad[target.bool()] < 0).all() and (pred.grad[~target.bool()] > 0).all()
    # uniform prediction: loss = log(H * W)
    assert eam_loss(torch.zeros_like(target), target, "softmax_ce").item() == pytest.approx(math.log(24 * 24), rel=1e-6)


def test_softmax_ce_with_gradient_target_prefers_the_peak():
    target = make_target_maps(WS, torch.tensor([[0.5, 0.0]]), "gradient")
    peak = WS.pixel_index(0.5, 0.0)
    good = torch.zeros_like(target)
    good[0, 0, peak[0], peak[1]] = 5.0
    bad = torch.zeros_like(target)
    bad[0, 0, 0, 0] = 5.0
    assert eam_loss(good, target, "softmax_ce") < eam_loss(bad, target, "softmax_ce")


def test_l1_mse_loss():
    target = make_target_maps(WS, torch.tensor([[0.5, 0.0], [0.3, 0.2]]), "gradient")
    assert eam_loss(target.clone(), target, "l1_mse", activation="identity").item() == 0.0
    logits = torch.logit(target.clamp(1e-6, 1 - 1e-6))
    assert eam_loss(logits, target, "l1_mse").item() < 1e-5
    diff = torch.full_like(target, 0.1)
    expected = 0.1 + 0.01
    assert eam_loss(target + diff, target, "l1_mse", activation="identity").item() == pytest.approx(expected, rel=1e-5)
    per = eam_loss(torch.zeros_like(target), target, "l1_mse", reduction="none")
    assert per.shape == (2,) and (per > 0).all()


def test_peak_l1_mse_weighs_the_peak_block_as_much_as_the_ramp():
    target = make_target_maps(WS, torch.tensor([[0.5, 0.0]]), "gradient")
    peak = target > FAR_SCALE
    assert 1 <= int(peak.sum()) <= 9  # the target pixel and its neighbours
    # A map that is right everywhere but the peak block (flat there at the ramp's top) ...
    flat_top = torch.where(peak, torch.full_like(target, FAR_SCALE), target)
    # ... and one that is right on the peak block but off by the same per-pixel error on the ramp.
    ramp_off = torch.where(peak, target, target + (target - flat_top).abs().max())
    l1_flat = eam_loss(flat_top, target, "l1_mse", activation="identity").item()
    l1_ramp = eam_loss(ramp_off, target, "l1_mse", activation="identity").item()
    peak_flat = eam_loss(flat_top, target, "peak_l1_mse", activation="identity").item()
    # l1_mse barely sees a missing peak (9 of 4096 pixels); peak_l1_mse weighs it like the whole ramp.
    assert l1_flat < 0.01 * l1_ramp
    err = (target - flat_top)[peak]
    assert peak_flat == pytest.approx((err.abs() + err.pow(2)).mean().item(), rel=1e-5)
    assert eam_loss(target.clone(), target, "peak_l1_mse", activation="identity").item() == 0.0


def test_peak_l1_mse_leaves_l1_mse_unchanged():
    target = make_target_maps(WS, torch.tensor([[0.5, 0.0], [0.3, 0.2]]), "gradient")
    logits = torch.randn(target.shape, generator=torch.Generator().manual_seed(0))
    diff = (torch.sigmoid(logits) - target).flatten(1)
    expected = (diff.abs().mean(1) + diff.pow(2).mean(1)).mean()
    assert torch.equal(eam_loss(logits, target, "l1_mse"), expected)


def test_loss_input_errors():
    t = torch.zeros(2, 1, 8, 8)
    with pytest.raises(ValueError, match="same|!="):
        eam_loss(torch.zeros(2, 1, 8, 9), t)
    with pytest.raises(ValueError, match=r"\(B, 1 or K, H, W\)"):
        eam_loss(torch.zeros(2, 8, 8), torch.zeros(2, 8, 8))
    with pytest.raises(ValueError, match="positive total mass"):
        eam_loss(torch.zeros_like(t), t, "softmax_ce")
    with pytest.raises(ValueError, match="loss kind"):
        eam_loss(torch.zeros_like(t), t, "bce")


# ---------------------------------------------------------------------------------------------
# decoding errors
# ---------------------------------------------------------------------------------------------
def test_nan_map_raises():
    m = torch.zeros(2, 1, 64, 64)
    m[1, 0, 3, 3] = float("nan")
    with pytest.raises(ValueError, match="NaN"):
        decode_map(WS, m)
    with pytest.raises(ValueError, match="NaN"):
        decode_pixel(m)


def test_bad_maps_raise():
    with pytest.raises(ValueError, match="does not match the workspace grid"):
        decode_map(WS, torch.zeros(1, 1, 32, 32))
    with pytest.raises(ValueError, match=r"\(H, W\) or \(B, 1, H, W\)"):
        decode_map(WS, torch.zeros(1, 2, 64, 64))
    with pytest.raises(ValueError, match=r"\(H, W\) or \(B, 1, H, W\)"):
        decode_pixel(torch.zeros(64))
    with pytest.raises(ValueError, match="not finite"):
        decode_map(WS, torch.full((64, 64), -math.inf))


# ---------------------------------------------------------------------------------------------
# decode smoothing: the grasp at the middle of the region the demonstrations spread over
# ---------------------------------------------------------------------------------------------
def _log_gaussian(h: int, w: int, r0: float, c0: float, sigma: float = 1.0) -> torch.Tensor:
    rr, cc = torch.meshgrid(torch.arange(h, dtype=torch.float64), torch.arange(w, dtype=torch.float64), indexing="ij")
    return (-((rr - r0) ** 2 + (cc - c0) ** 2) / (2 * sigma**2)).float()[None, None]


def test_smoothing_keeps_a_gaussian_peak_where_it_is_to_a_twentieth_of_a_pixel():
    from lerobot_eam.policies.eam.decode import smooth_logits

    for r0, c0 in [(20.3, 31.7), (40.5, 12.25), (31.9, 32.1)]:
        logits = _log_gaussian(64, 64, r0, c0)
        rows, cols = decode_pixel(smooth_logits(logits, 2.0, "softmax_ce"), subpixel=True)
        assert abs(float(rows) - r0) < 0.05 and abs(float(cols) - c0) < 0.05
        assert torch.equal(smooth_logits(logits, 0.0, "softmax_ce"), logits)  # 0: the raw map


def test_smoothing_moves_the_decoded_grasp_to_the_middle_of_a_plateau():
    from lerobot_eam.policies.eam.decode import smooth_logits

    # A trained map over a rectangle's grasp region: flat along 7 px of its long axis, with noise
    # whose largest value sits near one end; the raw argmax lands there.
    gen = torch.Generator().manual_seed(0)
    logits = torch.full((1, 1, 64, 64), -20.0)
    logits[0, 0, 30, 20:27] = 0.0
    logits[0, 0, 29, 20:27] = logits[0, 0, 31, 20:27] = -1.0
    logits[0, 0, 28:33, 20:27] += 0.05 * torch.rand(5, 7, generator=gen)
    logits[0, 0, 30, 20] = 0.2
    _, raw = decode_pixel(logits, subpixel=True)
    _, smoothed = decode_pixel(smooth_logits(logits, 2.0, "softmax_ce"), subpixel=True)
    assert abs(float(raw) - 23) > 2.5 and abs(float(smoothed) - 23) < 0.5


@pytest.mark.parametrize("loss", ["softmax_ce", "peak_l1_mse"])
def test_smoothing_commutes_with_quarter_turns_and_flips(loss):
    from lerobot_eam.policies.eam.decode import smooth_logits

    logits = torch.randn(2, 8, 32, 32, generator=torch.Generator().manual_seed(1))
    for op in (lambda t: torch.rot90(t, 1, (-2, -1)), lambda t: torch.flip(t, (-1,))):
        torch.testing.assert_close(smooth_logits(op(logits), 1.5, loss), op(smooth_logits(logits, 1.5, loss)), atol=1e-5, rtol=1e-5)
