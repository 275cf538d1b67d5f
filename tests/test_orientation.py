"""Grasp orientation from the action map: equivariant angle axis, targets, decoding, the yaw head."""

import dataclasses
import json
import math
from types import SimpleNamespace

import numpy as np
import pytest
import torch
from lerobot.configs import FeatureType, PolicyFeature

import lerobot_eam  # noqa: F401  (registers `eam`)
from lerobot_eam.backbones import from_name, make_backbone
from lerobot_eam.backbones.orientation import bin_action, transform_angle_map
from lerobot_eam.envs.configuration import GENERATION_FILE, GraspSchedule, PandaGraspConfig
from lerobot_eam.envs.schedule import schedule_action
from lerobot_eam.errors import InvalidConfigError
from lerobot_eam.policies.eam.configuration_eam import EAMConfig
from lerobot_eam.policies.eam.decode import decode_grasp
from lerobot_eam.policies.eam.maps import angle_weights, make_orientation_targets
from lerobot_eam.policies.eam.modeling_eam import EAMPolicy
from lerobot_eam.workspace import Workspace

IMG = "observation.images.top_home"


def make_config(size=64, action_dim=5, **kw):
    return EAMConfig(
        device="cpu",
        input_features={IMG: PolicyFeature(FeatureType.VISUAL, (3, size, size))},
        output_features={"action": PolicyFeature(FeatureType.ACTION, (action_dim,))},
        **kw,
    )


# -- the equivariant angle axis ----------------------------------------------------------------
@pytest.mark.parametrize(("name", "num_angles"), [("C4", 4), ("C4", 8), ("C8", 8), ("C8", 4), ("D4", 8), ("C16", 8)])
def test_a_quarter_turn_of_the_scene_turns_the_map_and_shifts_the_angle_axis_by_half(name, num_angles):
    torch.manual_seed(0)
    net = make_backbone(name, num_angles=num_angles).eval()
    x = torch.rand(2, 3, 32, 32)
    with torch.no_grad():
        out, turned = net(x), net(torch.rot90(x, 1, dims=(-2, -1)))
    expected = torch.rot90(torch.roll(out, num_angles // 2, dims=1), 1, dims=(-2, -1))
    assert out.shape == (2, num_angles, 32, 32)
    assert (turned - expected).abs().max() <= 1e-5
    assert (turned - torch.rot90(out, 1, dims=(-2, -1))).abs().max() > 1e-3  # the shift is not a no-op


def test_a_mirror_of_the_scene_mirrors_the_map_and_negates_the_angles_for_d4():
    torch.manual_seed(0)
    net = make_backbone("D4", num_angles=8).eval()
    x = torch.rand(2, 3, 32, 32)
    with torch.no_grad():
        out, mirrored = net(x), net(torch.flip(x, dims=(-1,)))
    negated = out[:, (-torch.arange(8)) % 8]
    assert (mirrored - torch.flip(negated, dims=(-1,))).abs().max() <= 1e-5
    # every grid element of D4, through the module's own transform (on the export: equal, and faster)
    g, plain = from_name("D4"), net.export()
    for el in g.elements:
        with torch.no_grad():
            assert (plain(g.transform_image(x, el)) - transform_angle_map(out, g, el)).abs().max() <= 1e-5


def test_the_exported_orientation_backbone_equals_the_equivariant_one():
    torch.manual_seed(0)
    net = make_backbone("C8", num_angles=8).eval()
    x = torch.rand(1, 3, 32, 32)
    with torch.no_grad():
        assert (net.export()(x) - net(x)).abs().max() <= 1e-5


def test_group_rotations_move_bins_by_their_angle():
    c8 = from_name("C8")
    # 45 deg = 2 bins of 22.5 deg; the mirror s negates angles (mod pi).
    assert bin_action(c8, (1, 0), 8).tolist() == [2, 3, 4, 5, 6, 7, 0, 1]
    assert bin_action(from_name("D4"), (0, 1), 8).tolist() == [0, 7, 6, 5, 4, 3, 2, 1]


@pytest.mark.parametrize(("backbone", "num_angles", "valid"), [("C8", 6, "4"), ("C8", 2, "4"), ("D4", 3, "2"), ("C16", 4, "8")])
def test_unsupported_angle_counts_are_refused_with_the_valid_multiples(backbone, num_angles, valid):
    with pytest.raises(InvalidConfigError, match=rf"num_angles.*multiple of {valid} for {backbone}"):
        make_config(backbone=backbone, num_angles=num_angles)
    with pytest.raises(InvalidConfigError, match="num_angles must be an int in"):
        make_config(num_angles=0)


# -- targets and decoding ----------------------------------------------------------------------
@pytest.mark.parametrize("camera_yaw_deg", [0.0, 90.0])
def test_decoding_a_target_gives_back_every_pixel_centre_and_angle_bin(camera_yaw_deg):
    ws = Workspace(height_px=16, width_px=16, camera_yaw_rad=math.radians(camera_yaw_deg))
    k = 8
    rows, cols, bins = torch.meshgrid(torch.arange(16), torch.arange(16), torch.arange(k), indexing="ij")
    rows, cols, bins = rows.reshape(-1), cols.reshape(-1), bins.reshape(-1)
    x, y = ws.pixel_to_world(rows.double().numpy(), cols.double().numpy())
    xy = torch.tensor(np.stack([x, y], axis=1))
    yaw = torch.tensor(ws.map_angle_to_yaw(bins.double().numpy() * math.pi / k))
    for angle_target in ("linear", "one_hot"):
        target, _ = make_orientation_targets(ws, xy, yaw, k, "gradient", angle_target)
        got_xy, got_yaw = decode_grasp(ws, target, dtype=torch.float64)
        torch.testing.assert_close(got_xy, xy, atol=1e-9, rtol=0)
        torch.testing.assert_close(got_yaw, yaw, atol=1e-9, rtol=0)


def test_a_linear_angle_target_decodes_to_the_yaw_between_bins():
    ws = Workspace(height_px=16, width_px=16)
    yaw = torch.linspace(-math.pi / 2, math.pi / 2 - 1e-3, 37, dtype=torch.float64)
    xy = torch.tensor([ws.center_m] * len(yaw), dtype=torch.float64)
    target, _ = make_orientation_targets(ws, xy, yaw, 8)
    _, got = decode_grasp(ws, target, dtype=torch.float64)
    torch.testing.assert_close(got, yaw, atol=1e-6, rtol=0)


def test_yaw_labels_half_a_turn_apart_and_cube_labels_a_quarter_apart_give_one_target():
    ws = Workspace(height_px=16, width_px=16)
    xy = torch.tensor([[0.5, 0.0], [0.5, 0.0]], dtype=torch.float64)
    yaw = torch.tensor([0.3, 0.3 + math.pi])
    rect, _ = make_orientation_targets(ws, xy, yaw, 8)
    torch.testing.assert_close(rect[0], rect[1])
    cube, _ = make_orientation_targets(ws, xy, torch.tensor([0.3, 0.3 + math.pi / 2]), 8, period_rad=math.pi / 2)
    torch.testing.assert_close(cube[0], cube[1])
    # a cube's target holds both of its grasps, a rectangle's one
    assert int((angle_weights([0.0], 8, period_rad=math.pi / 2) > 0).sum()) == 2
    assert int((angle_weights([0.0], 8) > 0).sum()) == 1


def test_world_yaw_and_map_angle_convert_both_ways_under_camera_yaw():
    for cam in (0.0, math.pi / 2, 0.4):
        ws = Workspace(camera_yaw_rad=cam)
        yaw = np.linspace(-math.pi / 2, math.pi / 2 - 1e-6, 11)
        phi = ws.yaw_to_map_angle(yaw)
        assert np.all((phi >= 0) & (phi < math.pi))
        np.testing.assert_allclose(ws.map_angle_to_yaw(phi), yaw, atol=1e-12)
    # a yaw-0 grasp (fingers close across base y) lies along image up: map angle 0
    assert Workspace().yaw_to_map_angle(0.0) == 0.0


# -- the policy's yaw head ---------------------------------------------------------------------
def bar_batch(size=32, seed=0, b=8):
    """Grey images with a red 2x10-px bar, vertical (base x, yaw 0) or horizontal (yaw pi/2)."""
    g = torch.Generator().manual_seed(seed)
    ws = Workspace(height_px=size, width_px=size)
    imgs = torch.full((b, 3, size, size), 0.55)
    labels = []
    for i in range(b):
        r, c = (int(v) for v in torch.randint(8, size - 8, (2,), generator=g))
        vertical = i % 2 == 0
        rs, cs = (slice(r - 5, r + 5), slice(c - 1, c + 1)) if vertical else (slice(r - 1, r + 1), slice(c - 5, c + 5))
        imgs[i, :, rs, cs] = torch.tensor([0.9, 0.1, 0.1])[:, None, None]
        x, y = ws.pixel_to_world(r - 0.5, c - 0.5)
        labels.append(schedule_action(GraspSchedule(), 0, np.array([x, y, 0.02, 0.0 if vertical else math.pi / 2])))
    return {IMG: imgs, "action": torch.tensor(np.stack(labels), dtype=torch.float32)}


@pytest.mark.slow
def test_training_the_yaw_head_learns_the_bar_orientation_and_every_action_carries_it():
    torch.manual_seed(0)
    policy = EAMPolicy(make_config(size=32, depth=2, backbone="unet", num_angles=4, loss="peak_l1_mse"))
    opt = torch.optim.Adam(policy.parameters(), 3e-3)
    batch = bar_batch()
    for _ in range(80):
        loss, info = policy.forward(batch)
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert info["yaw_error_deg"] < 10 and info["decode_error_mm"] < 25
    policy.eval().reset()
    grasp = policy.decode(batch)
    actions = torch.stack([policy.select_action(batch) for _ in range(GraspSchedule().total_steps)], dim=1)
    assert torch.all(actions[..., 3] == grasp[:, None, 2])  # the decoded yaw in every action of the schedule
    err = torch.remainder(grasp[:, 2] - batch["action"][:, 3], math.pi)
    assert torch.minimum(err, math.pi - err).max() < math.radians(10)


def test_the_fixed_yaw_head_stays_available():
    policy = EAMPolicy(make_config(predict_yaw=False, grasp_yaw_rad=0.25)).eval()
    assert policy.backbone.out_channels == 1
    policy.reset()
    assert torch.all(policy.select_action(bar_batch(size=64, b=2))[:, 3] == 0.25)


def test_decoded_cube_yaws_are_the_symmetric_copy_nearest_zero():
    policy = EAMPolicy(make_config(grasp_yaw_period_deg=90.0)).eval()
    policy.reset()
    yaw = policy.decode(bar_batch(size=64, b=4))[:, 2]
    assert torch.all(yaw.abs() <= math.pi / 4 + 1e-6)


def test_a_yaw_predicting_policy_refuses_actions_without_yaw_labels():
    cfg = make_config(action_dim=3)
    with pytest.raises(ValueError, match=r"no yaw labels.*--policy.predict_yaw=false"):
        cfg.validate_features()


def test_the_grasp_yaw_period_comes_from_the_dataset_object(tmp_path):
    env = dataclasses.asdict(PandaGraspConfig(object="cube"))
    (tmp_path / GENERATION_FILE).parent.mkdir(parents=True)
    (tmp_path / GENERATION_FILE).write_text(json.dumps({"identity": {"env": env}}))
    meta = SimpleNamespace(root=tmp_path, fps=PandaGraspConfig.fps, repo_id="eam/cube")
    cfg = make_config()
    cfg.validate_dataset(meta)
    assert cfg.grasp_yaw_period_deg == 90.0  # saved with the config, so evaluation reduces yaws alike
    with pytest.raises(ValueError, match="--policy.grasp_yaw_period_deg=90"):
        make_config(grasp_yaw_period_deg=180.0).validate_dataset(meta)
