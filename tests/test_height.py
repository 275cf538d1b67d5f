"""Grasp height from depth (issue H): RGB-D input, height decoding, clear errors, depth through lerobot-eval."""

import json
from types import SimpleNamespace

import numpy as np
import pytest
import torch
from lerobot.configs import FeatureType, PolicyFeature
from lerobot.envs.utils import preprocess_observation

import lerobot_eam  # noqa: F401  (registers `eam` and `eam_panda`)
from lerobot_eam.backbones import from_name, make_backbone
from lerobot_eam.backbones.orientation import transform_angle_map
from lerobot_eam.envs.configuration import (
    GENERATION_FILE,
    HOME_DEPTH_KEY,
    MIN_GRASP_HEIGHT_M,
    GraspSchedule,
    PandaGraspConfig,
    grasp_height_for,
)
from lerobot_eam.envs.lerobot_env import DepthImagesStep, EamPandaEnvConfig
from lerobot_eam.envs.schedule import schedule_action
from lerobot_eam.errors import InvalidConfigError
from lerobot_eam.policies.eam.configuration_eam import EAMConfig
from lerobot_eam.policies.eam.decode import LEARNED_HEIGHT_UNIT_M, decode_height, grasp_height_from_top, peak_cells
from lerobot_eam.policies.eam.maps import height_loss, make_orientation_targets, target_pixels
from lerobot_eam.policies.eam.modeling_eam import EAMPolicy
from lerobot_eam.workspace import Workspace

IMG = "observation.images.top_home"


def depth_config(size=32, depth_shape=None, **kw):
    kw.setdefault("use_depth", True)
    return EAMConfig(
        device="cpu", depth=2,
        input_features={IMG: PolicyFeature(FeatureType.VISUAL, (3, size, size)),
                        HOME_DEPTH_KEY: PolicyFeature(FeatureType.VISUAL, depth_shape or (1, size, size))},
        output_features={"action": PolicyFeature(FeatureType.ACTION, (5,))},
        **kw,
    )


def box_scene(size=32, b=4, seed=0):
    """Grey images with a red 4x4-px box of random height (2-10 cm) in the depth image; the label
    is its centre at the expert's grasp height, held by the schedule's descend phase."""
    g = torch.Generator().manual_seed(seed)
    ws = Workspace(height_px=size, width_px=size)
    imgs, depth = torch.full((b, 3, size, size), 0.55), torch.zeros(b, 1, size, size)
    labels = []
    for i in range(b):
        r, c = (int(v) for v in torch.randint(6, size - 6, (2,), generator=g))
        top_m = 0.02 + 0.08 * float(torch.rand(1, generator=g))
        imgs[i, :, r - 2 : r + 2, c - 2 : c + 2] = torch.tensor([0.9, 0.1, 0.1])[:, None, None]
        depth[i, 0, r - 2 : r + 2, c - 2 : c + 2] = top_m
        x, y = ws.pixel_to_world(r - 0.5, c - 0.5)
        step = GraspSchedule().approach_steps  # first descend step: z is the grasp height
        labels.append(schedule_action(GraspSchedule(), step, np.array([x, y, grasp_height_for(top_m / 2), 0.0])))
    return {IMG: imgs, HOME_DEPTH_KEY: depth, "observation.state": torch.zeros(b, 5),
            "action": torch.tensor(np.stack(labels), dtype=torch.float32)}


# -- equivariance ------------------------------------------------------------------------------
@pytest.mark.parametrize(("name", "antialias"), [("C4", False), ("D4", False), ("C8", False), ("C8", True)])
def test_the_depth_channel_and_the_height_output_keep_the_gcnn_exactly_rot90_equivariant(name, antialias):
    torch.manual_seed(0)
    net = make_backbone(name, in_channels=4, num_angles=8, height_channel=True, antialias=antialias).double().eval()
    x = torch.rand(2, 4, 16, 16, dtype=torch.float64)  # RGB + a depth channel, each a scalar field
    g = from_name(name)
    with torch.no_grad():
        out = net(x)
        assert out.shape == (2, 9, 16, 16)
        plain = net.export()  # what evaluation runs: the same function, and faster
        assert (plain(x) - out).abs().max() <= 1e-10
        for el in [el for el in g.elements if g.is_exact(el) and el != (0, 0)]:  # every grid rotation and mirror
            turned = plain(g.transform_image(x, el))
            # the angle maps turn and shift their angle axis; the height channel only turns
            assert (turned[:, :8] - transform_angle_map(out[:, :8], g, el)).abs().max() <= 1e-10
            assert (turned[:, 8:] - g.transform_image(out[:, 8:], el)).abs().max() <= 1e-10
        assert (plain(torch.rot90(x, 1, dims=(-2, -1)))[:, 8:] - out[:, 8:]).abs().max() > 1e-3  # the turn is no no-op


# -- decoding ----------------------------------------------------------------------------------
def test_the_depth_decoding_is_the_experts_grasp_height_of_the_top_seen_at_the_chosen_pixel():
    depth = torch.zeros(3, 1, 8, 8)
    tops = torch.tensor([0.02, 0.063, 0.10])
    for i, top in enumerate(tops):
        depth[i, 0, 2 + i, 5 - i] = top
    rows, cols = torch.tensor([2, 3, 4]), torch.tensor([5, 4, 3])
    z = decode_height("depth", rows, cols, depth_m=depth)
    torch.testing.assert_close(z, torch.tensor([grasp_height_for(float(t) / 2) for t in tops]))
    assert float(z[0]) == pytest.approx(MIN_GRASP_HEIGHT_M)  # a 2 cm box: the table clearance, not 1 cm
    # the table next to the object decodes to the clearance, never below it
    assert float(decode_height("depth", torch.tensor([0]), torch.tensor([0]), depth_m=depth[:1])[0]) == pytest.approx(MIN_GRASP_HEIGHT_M)
    # the learned channel holds heights in LEARNED_HEIGHT_UNIT_M
    learned = depth / 2 / LEARNED_HEIGHT_UNIT_M
    torch.testing.assert_close(decode_height("learned", rows, cols, height_map=learned), grasp_height_from_top(tops))


def test_labels_to_targets_to_decoding_give_back_the_labels_grasp_point_and_height():
    batch = box_scene()
    ws = Workspace(height_px=32, width_px=32)
    label = batch["action"]
    target, _ = make_orientation_targets(ws, label[:, :2], label[:, 3], 8)
    _, rows, cols = peak_cells(target)
    assert (rows.tolist(), cols.tolist()) == target_pixels(ws, label[:, :2])
    torch.testing.assert_close(decode_height("depth", rows, cols, depth_m=batch[HOME_DEPTH_KEY]), label[:, 2])
    # the learned channel's target: zero loss at the label's height, and it decodes to it
    exact = torch.zeros(4, 1, 32, 32)
    exact[torch.arange(4), 0, rows, cols] = label[:, 2] / LEARNED_HEIGHT_UNIT_M
    valid = torch.ones(4, dtype=torch.bool)
    assert float(height_loss(exact, ws, label[:, :2], label[:, 2], valid)) == pytest.approx(0.0, abs=1e-6)
    assert float(height_loss(exact + 0.1, ws, label[:, :2], label[:, 2], valid)) == pytest.approx(0.1, rel=1e-5)
    torch.testing.assert_close(decode_height("learned", rows, cols, height_map=exact), label[:, 2])


@pytest.mark.parametrize("source", ["depth", "learned"])
def test_the_action_head_grasps_at_the_decoded_height_and_without_depth_at_the_fixed_one(source):
    torch.manual_seed(0)
    batch = box_scene(b=2)
    policy = EAMPolicy(depth_config(backbone="unet", height_source=source)).eval()
    pose = policy.decode_pose(batch)
    _, rows, cols = peak_cells(policy.last_map)
    if source == "depth":
        torch.testing.assert_close(pose[:, 2], grasp_height_from_top(batch[HOME_DEPTH_KEY][torch.arange(2), 0, rows, cols]))
    else:  # the height head starts flat at the fixed height
        torch.testing.assert_close(pose[:, 2], torch.full((2,), policy.config.grasp_height_m), atol=1e-3, rtol=0)
    policy.reset()
    actions = [policy.select_action(batch) for _ in range(GraspSchedule().approach_steps + 1)]
    torch.testing.assert_close(actions[-1][:, 2], pose[:, 2])  # the descend phase goes to the decoded z
    rgb = EAMPolicy(EAMConfig(device="cpu", depth=2, grasp_height_m=0.03,
                              input_features={IMG: PolicyFeature(FeatureType.VISUAL, (3, 32, 32))},
                              output_features={"action": PolicyFeature(FeatureType.ACTION, (5,))})).eval()
    assert torch.all(rgb.decode_pose({IMG: batch[IMG]})[:, 2] == 0.03)


def test_training_reports_the_height_error_and_the_learned_head_gets_gradients():
    policy = EAMPolicy(depth_config(backbone="C4", height_source="learned"))
    loss, info = policy.forward(box_scene())
    loss.backward()
    assert all(p.grad is not None for p in policy.parameters())
    assert float(policy.backbone.height_head[-1].weight.grad.abs().sum()) > 0
    assert info["height_error_mm"] >= 0


# -- clear errors ------------------------------------------------------------------------------
def test_a_depth_policy_without_a_depth_feature_or_of_another_size_is_refused_up_front():
    with pytest.raises(ValueError, match=r"use_depth=true reads the depth image .* --depth-camera"):
        EAMPolicy(EAMConfig(device="cpu", use_depth=True,
                            input_features={IMG: PolicyFeature(FeatureType.VISUAL, (3, 32, 32))},
                            output_features={"action": PolicyFeature(FeatureType.ACTION, (5,))}))
    with pytest.raises(ValueError, match=r"must be a depth map of .*size, \(1, 32, 32\), got shape \(1, 64, 64\)"):
        EAMPolicy(depth_config(depth_shape=(1, 64, 64)))
    with pytest.raises(InvalidConfigError, match="height_source='learned' .* --policy.use_depth=true"):
        EAMConfig(height_source="learned")


def test_a_depth_policy_given_no_depth_depth_of_another_size_or_millimetres_says_so():
    policy = EAMPolicy(depth_config(backbone="unet")).eval()
    batch = box_scene(b=2)
    with pytest.raises(ValueError, match="got no 'observation.images.top_home_depth': evaluate with --env.depth_camera=true"):
        policy.select_action({k: v for k, v in batch.items() if k != HOME_DEPTH_KEY})
    with pytest.raises(ValueError, match=r"image's size \(2, 1, 32, 32\), got \(2, 1, 16, 16\)"):
        policy.decode({**batch, HOME_DEPTH_KEY: batch[HOME_DEPTH_KEY][..., :16, :16]})
    with pytest.raises(ValueError, match="millimetres unless depth_output_unit='m'.*--dataset.depth_output_unit=m"):
        policy.forward({**batch, HOME_DEPTH_KEY: batch[HOME_DEPTH_KEY] * 1000})


def _dataset_meta(tmp_path, env: PandaGraspConfig, depth_max):
    (tmp_path / GENERATION_FILE).parent.mkdir(parents=True)
    (tmp_path / GENERATION_FILE).write_text(json.dumps({"identity": {"env": env.to_dict()}}))
    return SimpleNamespace(root=tmp_path, repo_id="t/h", fps=10, stats={HOME_DEPTH_KEY: {"max": np.array([[[depth_max]]])}})


def test_a_random_height_dataset_trains_a_depth_policy_at_its_default_settings_but_not_in_millimetres(tmp_path):
    env = PandaGraspConfig(object="rect", object_height="random", size_jitter=0.3, depth_camera=True, image_size=32)
    depth_config(backbone="unet").validate_dataset(_dataset_meta(tmp_path / "m", env, 0.1))  # no grasp_height_m needed
    # an RGB policy still needs the record's fixed height (a 6 cm object's)
    with pytest.raises(ValueError, match="--policy.grasp_height_m=0.03"):
        depth_config(backbone="unet", use_depth=False).validate_dataset(_dataset_meta(tmp_path / "rgb", env, 0.1))
    with pytest.raises(ValueError, match="reaches 100 .*--dataset.depth_output_unit=m"):
        depth_config(backbone="unet").validate_dataset(_dataset_meta(tmp_path / "mm", env, 100.0))


# -- depth through lerobot-eval's observation path --------------------------------------------
def test_depth_reaches_the_policy_through_the_eval_path_exactly_in_metres():
    cfg = EamPandaEnvConfig(object="rect", object_height="random", depth_camera=True, live_camera=False, image_size=32)
    vec = cfg.create_envs(n_envs=2)[cfg.type][0]
    try:
        raw, _ = vec.reset(seed=[7, 8])
        heights = vec.call("grasp_height_now")
        env_pre, _ = cfg.get_env_processors()
        obs = env_pre(preprocess_observation(raw))  # what lerobot-eval's rollout does before the policy
    finally:
        vec.close()
    depth = obs[HOME_DEPTH_KEY]
    assert depth.shape == (2, 1, 32, 32) and depth.dtype == torch.float32
    assert torch.equal(depth, torch.from_numpy(raw["top_home_depth"]).permute(0, 3, 1, 2))  # lossless
    # metres: the top each object shows gives the height the expert grasps it at
    for b in range(2):
        assert grasp_height_for(float(depth[b].max()) / 2) == pytest.approx(heights[b], abs=1e-3)
    assert cfg.features_map["top_home_depth"] == HOME_DEPTH_KEY


def test_the_env_processor_names_the_missing_depth():
    with pytest.raises(KeyError, match="observation.top_home_depth"):
        DepthImagesStep(cameras=["top_home_depth"]).observation({"observation.state": torch.zeros(1, 5)})


def test_a_negative_depth_image_is_refused_instead_of_changing_the_grasp():
    policy = EAMPolicy(depth_config(backbone="unet")).eval()
    batch = box_scene(b=2)
    with pytest.raises(ValueError, match="below the table top: depth must be heights above the table in metres"):
        policy.select_action({**batch, HOME_DEPTH_KEY: -batch[HOME_DEPTH_KEY]})
    policy.reset()
    noisy = batch[HOME_DEPTH_KEY] - 0.001  # sensor noise around the table top stays accepted
    assert policy.select_action({**batch, HOME_DEPTH_KEY: noisy}).shape == (2, 5)
