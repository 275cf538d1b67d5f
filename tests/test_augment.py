"""Rigid augmentation of EAM training samples (``--policy.augment_rotation_deg`` / ``augment_shift_m``):
the moved image is the image of the moved scene, and the moved labels are that scene's labels."""

import math

import numpy as np
import pytest
import torch
from conftest import red_mask

import lerobot_eam  # noqa: F401
from lerobot_eam.envs.configuration import PandaGraspConfig
from lerobot_eam.envs.panda_grasp import PandaGraspEnv
from lerobot_eam.policies.eam.augment import augment, free_centres, move_discs, move_images, move_labels, pixel_affine
from lerobot_eam.workspace import Workspace


def _image(env: PandaGraspEnv, x: float, y: float, yaw: float) -> np.ndarray:
    obs, _ = env.reset(seed=0, options={"target_pose": [x, y, yaw]})
    return obs["pixels"]["top_home"]


def _moments(mask: np.ndarray) -> tuple[float, float, float]:
    """Centroid (row, col) and long-axis angle (rad, mod pi, counter-clockwise as displayed) of a mask."""
    rows, cols = np.nonzero(mask)
    r, c = rows - rows.mean(), cols - cols.mean()
    cov = np.cov(np.stack([-r, c]))  # displayed axes: up, right
    w, v = np.linalg.eigh(cov)
    up, right = v[:, -1]
    return rows.mean(), cols.mean(), math.atan2(up, right) % math.pi


@pytest.mark.parametrize("camera_yaw_deg", [0.0, 90.0])
def test_the_moved_image_shows_the_scene_moved_like_its_labels(camera_yaw_deg):
    env = PandaGraspEnv(PandaGraspConfig(object="rect", image_size=128, camera_yaw_deg=camera_yaw_deg))
    try:
        ws = env.workspace
        pose = torch.tensor([[0.42, 0.08, 0.02, 0.3]], dtype=torch.float64)
        theta, shift = torch.tensor([math.radians(35.0)]), torch.tensor([[0.03, -0.05]])
        moved = move_labels(pose, ws, theta, shift)[0]
        assert moved[2] == pose[0, 2] and moved[3] == pytest.approx(0.3 + math.radians(35.0))
        before = _image(env, *pose[0, [0, 1, 3]].tolist())
        truth = _image(env, *moved[[0, 1, 3]].tolist())
    finally:
        env.close()
    image = torch.as_tensor(before).permute(2, 0, 1)[None].float()
    got = move_images(image, ws, theta, shift)[0].permute(1, 2, 0).round().clamp(0, 255).byte().numpy()
    r0, c0, a0 = _moments(red_mask(got))
    r1, c1, a1 = _moments(red_mask(truth))
    assert abs(r0 - r1) <= 0.5 and abs(c0 - c1) <= 0.5, (r0, c0, r1, c1)  # pixels of 3.9 mm
    assert abs((a0 - a1 + math.pi / 2) % math.pi - math.pi / 2) <= math.radians(3.0)
    er, ec = ws.world_to_pixel(float(moved[0]), float(moved[1]))
    assert abs(r1 - er) <= 1.0 and abs(c1 - ec) <= 1.0  # the moved label is where the moved object is


def test_the_pixel_affine_is_the_workspace_mapping():
    ws = Workspace(height_px=96, width_px=96, camera_yaw_rad=0.4)
    a, b = pixel_affine(ws)
    for x, y in [(0.3, -0.2), (0.61, 0.17), (0.5, 0.0)]:
        np.testing.assert_allclose(a @ [x, y] + b, ws.world_to_pixel(x, y), atol=1e-9)


def test_no_move_is_the_identity_and_a_move_out_of_the_workspace_is_not_made():
    ws = Workspace()
    images = torch.rand(3, 3, 64, 64)
    same = move_images(images, ws, torch.zeros(3), torch.zeros(3, 2))
    torch.testing.assert_close(same, images, atol=1e-5, rtol=0)
    near_edge = torch.tensor([[0.26, 0.24, 0.02, 0.0]] * 3)  # 1 cm inside a corner
    torch.manual_seed(0)
    _, _, (labels,) = augment(ws, images, None, [near_edge], max_rotation_deg=180.0, max_shift_m=0.1, margin_m=0.02)
    torch.testing.assert_close(labels, near_edge)  # every move would leave the 2 cm margin: kept


def test_the_same_seed_draws_the_same_moves():
    ws = Workspace()
    images, labels = torch.rand(4, 3, 64, 64), torch.tensor([[0.5, 0.0, 0.02, 0.1]] * 4)
    runs = []
    for _ in range(2):
        torch.manual_seed(7)
        runs.append(augment(ws, images, None, [labels], 180.0, 0.05, 0.02))
    torch.testing.assert_close(runs[0][0], runs[1][0])
    torch.testing.assert_close(runs[0][2][0], runs[1][2][0])
    assert not torch.allclose(runs[0][2][0], labels)  # they moved


# -- through the policy ------------------------------------------------------------------------
def _recording(monkeypatch, module):
    """Record every (images, labels) the policy's training step gets back from augment_batch."""
    from lerobot_eam.policies.eam import augment as aug

    seen = []

    def wrapper(*args):
        out = aug.augment_batch(*args)
        seen.append((out[0].detach().clone(), [lb.clone() for lb in out[2]], [lb.clone() for lb in args[4]]))
        return out

    monkeypatch.setattr(module, "augment_batch", wrapper)
    return seen


def test_a_training_step_sees_the_moved_scene_with_its_moved_label_and_evaluation_sees_the_data(monkeypatch):
    from test_policy import IMG, make_config, scene_batch

    from lerobot_eam.policies.eam import modeling_eam
    from lerobot_eam.policies.eam.modeling_eam import EAMPolicy

    defaults = make_config()
    assert defaults.augment_rotation_deg == 0 == defaults.augment_shift_m  # off unless asked for
    seen = _recording(monkeypatch, modeling_eam)
    torch.manual_seed(0)
    policy = EAMPolicy(make_config(augment_rotation_deg=180.0, augment_shift_m=0.05))
    batch = scene_batch(b=4)
    policy.train()
    policy.forward(batch)
    (images, (labels,), (original,)), ws = seen[0], policy.workspace
    assert not torch.allclose(labels[:, :2], original[:, :2])  # moved ...
    for img, lb in zip(images, labels, strict=True):  # ... with the bar: its red pixels sit at the moved label
        red = (img[0] > 0.6) & (img[1] < 0.3)
        rows, cols = torch.nonzero(red, as_tuple=True)
        er, ec = ws.world_to_pixel(float(lb[0]), float(lb[1]))
        assert abs(rows.float().mean() - er) <= 1.0 and abs(cols.float().mean() - ec) <= 1.0
    policy.eval()
    with torch.no_grad():
        moved_off = policy.forward(batch)[0]
        policy.config.augment_rotation_deg, policy.config.augment_shift_m = 0.0, 0.0
        assert torch.equal(policy.forward(batch)[0], moved_off)  # evaluation never augments
    assert len(seen) == 1 and torch.equal(batch[IMG], scene_batch(b=4)[IMG])  # the batch itself is untouched


def test_a_pick_and_place_step_moves_the_pick_and_the_place_together(monkeypatch):
    from test_pick_place_policy import pick_place_policy

    from lerobot_eam.envs.features import GRASP_TARGET_KEY, PLACE_TARGET_KEY
    from lerobot_eam.policies.eam import pick_place as pp

    seen = _recording(monkeypatch, pp)
    policy = pick_place_policy(backbone="C4", augment_rotation_deg=90.0)
    picks = torch.tensor([[0.40, 0.10, 0.02, 0.3], [0.60, -0.12, 0.02, -0.4]])
    places = torch.tensor([[0.55, -0.05, 0.06, 0.1], [0.35, 0.15, 0.06, 0.2]])
    images = torch.rand(2, 3, policy.workspace.height_px, policy.workspace.width_px)
    policy.train()
    policy.forward({"observation.images.top_home": images, GRASP_TARGET_KEY: picks, PLACE_TARGET_KEY: places})
    (_, (pick, place), _), = seen
    torch.testing.assert_close((place - pick)[:, :2].norm(dim=1), (places - picks)[:, :2].norm(dim=1))  # one rigid move
    torch.testing.assert_close((place - pick)[:, 3], (places - picks)[:, 3])
    assert not torch.allclose(pick, picks)


def test_a_turned_disc_is_the_disc_turned_about_the_pick_and_nothing_else_moves():
    torch.manual_seed(0)
    img = torch.rand(2, 3, 16, 16)
    rows, cols = torch.tensor([6.0, 9.0]), torch.tensor([7.0, 5.0])
    quarter = move_discs(img, rows, cols, torch.tensor([math.pi / 2, -math.pi / 2]), radius_px=3.0)
    rr, cc = torch.meshgrid(torch.arange(16.0), torch.arange(16.0), indexing="ij")
    for i, turn in enumerate((1, -1)):
        inside = (rr - rows[i]) ** 2 + (cc - cols[i]) ** 2 <= 9.0
        assert torch.equal(quarter[i][:, ~inside], img[i][:, ~inside])  # outside the disc: untouched
        window = (slice(None), slice(int(rows[i]) - 3, int(rows[i]) + 4), slice(int(cols[i]) - 3, int(cols[i]) + 4))
        disc = inside[window[1:]]
        # a quarter turn about a pixel centre moves whole pixels: the disc's pixels, rotated on the grid
        torch.testing.assert_close(quarter[i][window][:, disc], torch.rot90(img[i][window], turn, dims=(1, 2))[:, disc])
    assert torch.allclose(move_discs(img, rows, cols, torch.zeros(2), 3.0), img, atol=1e-6)


def test_a_moved_disc_shows_the_object_at_its_new_centre_and_table_where_it_was():
    img = torch.full((1, 3, 20, 20), 0.5)
    img[0, 0, 4:7, 4:7] = 1.0  # a red 3x3 object centred at (5, 5) on a grey table
    out = move_discs(img, torch.tensor([5.0]), torch.tensor([5.0]), torch.zeros(1), 2.5, torch.tensor([14.0]), torch.tensor([12.0]))
    assert torch.equal(out[0, :, 13:16, 11:14], img[0, :, 4:7, 4:7])  # the object, whole pixels moved
    assert torch.equal(out[0, :, 4:7, 4:7], torch.full((3, 3, 3), 0.5))  # the table where it lay
    rows, cols, found = free_centres(20, 20, torch.tensor([10.0]), torch.tensor([10.0]), radius_px=3.0, tries=64)
    assert found.all() and 3.0 <= rows.item() <= 16.0 and 3.0 <= cols.item() <= 16.0
    assert math.hypot(rows.item() - 10.0, cols.item() - 10.0) >= 6.0  # the disc misses the place's object


def test_place_training_moves_only_the_place_input_with_its_pick_and_only_when_asked():
    from test_pick_place_policy import pick_place_policy

    from lerobot_eam.envs.features import GRASP_TARGET_KEY, PLACE_TARGET_KEY
    from lerobot_eam.errors import InvalidConfigError

    picks = torch.tensor([[0.40, 0.10, 0.02, 0.3], [0.60, -0.12, 0.02, -0.4]])
    places = torch.tensor([[0.55, -0.05, 0.06, 0.1], [0.35, 0.15, 0.06, 0.2]])
    seen = {}
    for kw in ({}, {"place_held_radius_m": 0.05}, {"place_held_radius_m": 0.05, "place_held_move": True}):
        policy = pick_place_policy(backbone="C4", place_fields="direct", **kw)
        images = torch.rand(2, 3, policy.workspace.height_px, policy.workspace.width_px)
        inputs = []
        policy._place_logits = lambda x, p, keep=inputs, f=policy._place_logits: keep.append((x, p)) or f(x, p)
        policy.train()
        policy.forward({"observation.images.top_home": images, GRASP_TARGET_KEY: picks, PLACE_TARGET_KEY: places})
        seen[len(kw)] = (inputs[0][0][:, :3], inputs[0][1], images, policy.workspace)
    x, p, images, _ = seen[0]
    assert torch.equal(x, images) and torch.equal(p, picks)  # off by default: the place map trains on the data
    x, p, images, ws = seen[1]
    changed = (x != images).any(dim=1)
    assert changed.any() and torch.equal(p, picks)
    for b in range(2):  # turned only: every changed pixel lies in the 5 cm disc about that sample's pick
        pr, pc = ws.world_to_pixel(float(picks[b, 0]), float(picks[b, 1]))
        rr, cc = torch.nonzero(changed[b], as_tuple=True)
        assert ((rr - pr) ** 2 + (cc - pc) ** 2).max().sqrt() <= 0.05 / min(ws.metres_per_px) + 1e-6
    x, p, images, ws = seen[2]  # moved: the place map is told the pick where the object now lies, away from the place
    assert not torch.allclose(p[:, :2], picks[:, :2]) and torch.equal(p[:, 2:], picks[:, 2:])
    assert ((p[:, :2] - places[:, :2]).norm(dim=1) >= 2 * 0.05 - 0.01).all()
    with pytest.raises(InvalidConfigError, match="policy.place_held_radius_m must be metres"):
        pick_place_policy(place_held_radius_m=-0.01)
    with pytest.raises(InvalidConfigError, match="give its radius"):
        pick_place_policy(place_held_move=True)


@pytest.mark.parametrize("kwargs, words", [({"augment_rotation_deg": -5.0}, "policy.augment_rotation_deg must be degrees in [0, 180]"),
                                            ({"augment_shift_m": 0.3}, "policy.augment_shift_m must be metres in [0, 0.1]")])
def test_augmentation_out_of_range_is_refused_naming_the_flag(kwargs, words):
    from test_policy import make_config

    from lerobot_eam.errors import InvalidConfigError

    with pytest.raises(InvalidConfigError, match=words.replace("[", r"\[").replace("]", r"\]")):
        make_config(**kwargs)
