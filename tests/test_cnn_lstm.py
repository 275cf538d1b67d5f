"""The velocity baseline ``cnn_lstm``: loss Eq. 5.2, LSTM state and reset, G-CNN fields, actions, stop, dataset errors.

(LeRobot's protocol and save / reload with identical actions: tests/test_lerobot_protocol.py.)
"""

import math

import numpy as np
import pytest
import torch
from lerobot.configs import FeatureType, PolicyFeature
from lerobot.datasets import LeRobotDataset, LeRobotDatasetMetadata
from velocity_dataset import make_velocity_dataset

import lerobot_eam  # noqa: F401  (registers `cnn_lstm`)
from datasets_gen.generate import dataset_features
from lerobot_eam.backbones import from_name
from lerobot_eam.envs.configuration import WRIST_CAMERA, PandaGraspConfig, image_key
from lerobot_eam.envs.schedule import GRIPPER_CLOSED, schedule_action
from lerobot_eam.errors import InvalidConfigError
from lerobot_eam.policies.cnn_lstm import steps_for_epochs
from lerobot_eam.policies.cnn_lstm.configuration_cnn_lstm import CNNLSTMConfig
from lerobot_eam.policies.cnn_lstm.modeling_cnn_lstm import (
    CNNLSTMPolicy,
    make_encoder,
    read_label_table,
    velocity_loss,
)
from lerobot_eam.velocity_labels import VELOCITY_LABEL_FEATURES

IMG = image_key(WRIST_CAMERA)
STOP_INDEX = 6  # the stop logit's position among the head's outputs


def make_policy(**kw) -> CNNLSTMPolicy:
    cfg = CNNLSTMConfig(
        device="cpu",
        input_features={IMG: PolicyFeature(FeatureType.VISUAL, (3, 64, 64)), "observation.state": PolicyFeature(FeatureType.STATE, (5,))},
        output_features={"action": PolicyFeature(FeatureType.ACTION, (5,))},
        **kw,
    )
    torch.manual_seed(0)
    return CNNLSTMPolicy(cfg).eval()


def constant_head(policy: CNNLSTMPolicy, velocity, stop_logit: float) -> None:
    """Make the head output ``velocity`` and ``stop_logit`` whatever the image."""
    with torch.no_grad():
        policy.head.weight.zero_()
        policy.head.bias.zero_()
        policy.head.bias[:6] = torch.tensor(velocity)
        policy.head.bias[STOP_INDEX] = stop_logit


def observation(b=1, seed=0, state=None):
    g = torch.Generator().manual_seed(seed)
    s = torch.tensor([[0.45, 0.05, 0.2, 0.1, 0.0]]).repeat(b, 1) if state is None else state
    return {IMG: torch.rand(b, 3, 64, 64, generator=g), "observation.state": s}


def test_loss_is_mse_of_velocity_and_positions_plus_0_4_bce_of_stop():
    # Two frames; the second is masked out (padding) and must not count despite its huge error.
    outputs = {"velocity": torch.tensor([[0.1, 0.0, -0.2, 0.0, 0.0, 0.3], [9.0] * 6]),
               "stop": torch.tensor([[0.0], [9.0]]),
               "object_position": torch.tensor([[0.5, 0.0, 0.02], [9.0] * 3]),
               "ee_position": torch.tensor([[0.4, 0.1, 0.2], [9.0] * 3])}
    labels = {"velocity": torch.zeros(2, 6), "stop": torch.tensor([[1.0], [0.0]]),
              "object_position": torch.tensor([[0.5, 0.0, 0.0], [0.0] * 3]), "ee_position": torch.zeros(2, 3)}
    mask = torch.tensor([True, False])
    loss, info = velocity_loss(outputs, labels, mask, stop_weight=0.4)
    sq = [0.1**2, 0.2**2, 0.3**2, 0.02**2, 0.4**2, 0.1**2, 0.2**2]  # the nonzero errors of the 12 values
    mse, bce = sum(sq) / 12, math.log(2)  # BCE of logit 0 (p = 0.5) against label 1
    assert loss.item() == pytest.approx(mse + 0.4 * bce, rel=1e-6)
    assert info["mse"] == pytest.approx(mse, rel=1e-6) and info["bce"] == pytest.approx(bce, rel=1e-6)


def test_forward_weighs_the_stop_bce_by_stop_loss_weight():
    policy = make_policy().train()
    g = torch.Generator().manual_seed(1)
    batch = {IMG: torch.rand(2, 3, 3, 64, 64, generator=g), **{
        k: torch.rand(2, 3, v["shape"][0], generator=g).round() if k == "stop" else torch.randn(2, 3, v["shape"][0], generator=g)
        for k, v in VELOCITY_LABEL_FEATURES.items()}}
    policy.config.stop_loss_weight = 0.0
    loss0, info = policy.forward(batch)
    policy.config.stop_loss_weight = 0.4
    loss4, _ = policy.forward(batch)
    assert loss0.item() == pytest.approx(info["mse"], rel=1e-5)
    assert (loss4 - loss0).item() == pytest.approx(0.4 * info["bce"], rel=1e-4)


def test_reset_clears_the_lstm_state():
    policy = make_policy()
    constant = observation()
    with torch.no_grad():
        policy.head.bias[STOP_INDEX] = -20.0  # keep the stop off: every action is the velocity step
    first = policy.select_action(constant)
    second = policy.select_action(constant)
    assert not torch.allclose(first, second, atol=1e-7), "the same image twice gave the same action: no LSTM state"
    policy.reset()
    torch.testing.assert_close(policy.select_action(constant), first, rtol=0, atol=0)


@pytest.mark.parametrize("encoder", ["C8", "D4"])
def test_g_cnn_encoder_fields_permute_exactly_under_90_degree_rotations(encoder):
    group = from_name(encoder)
    torch.manual_seed(0)
    net = make_encoder(encoder, [16, 32, 64])
    x = torch.rand(2, 3, 64, 64)
    exact = [g for g in group.elements if group.is_exact(g) and g != (0, 0)]
    assert len(exact) == (3 if encoder == "C8" else 7)  # C8: 90/180/270 deg; D4: those and the 4 mirrors
    with torch.no_grad():
        fields = net(x)
        assert fields.shape == (2, 64, 8, 8)
        for g in exact:
            moved = net(group.transform_image(x, g))
            assert not torch.allclose(moved, fields, atol=1e-3), f"{g}: the fields did not change at all"
            torch.testing.assert_close(moved, group.transform_regular(fields, g), rtol=0, atol=1e-5)


def test_select_action_integrates_velocity_over_fps_from_the_reset_tcp_onto_its_last_target():
    policy = make_policy(fps=10)
    velocity = [0.2, -0.1, -0.25, 0.0, 0.0, 0.5]
    constant_head(policy, velocity, stop_logit=-20.0)
    obs = observation(b=2, state=torch.tensor([[0.45, 0.05, 0.2, 0.1, 0.0], [0.6, -0.1, 0.3, -0.2, 0.0]]))
    step = torch.cat([torch.tensor(velocity[:3]) / 10, torch.tensor([0.05, 0.0])])
    first = policy.select_action(obs)
    s = obs["observation.state"]
    torch.testing.assert_close(first, torch.cat([s[:, :4], torch.zeros(2, 1)], dim=1) + step, rtol=0, atol=1e-6)
    # The measured TCP lags the target; the next target still moves on from the last one.
    lagging = observation(b=2, state=s + 0.5 * torch.cat([step[:4], torch.zeros(1)]))
    torch.testing.assert_close(policy.select_action(lagging), first + step, rtol=0, atol=1e-6)


def test_a_fired_stop_closes_the_gripper_at_the_commanded_tcp_then_lifts():
    policy = make_policy()
    constant_head(policy, [0.3, 0.0, 0.0, 0.0, 0.0, 0.0], stop_logit=20.0)
    sched = policy.schedule
    at_stop = torch.tensor([[0.5, 0.02, 0.03, 0.2, 0.0]])
    actions = [policy.select_action(observation(state=at_stop))]
    # Later states (the TCP moving as the fingers close and the arm lifts) do not move the grasp.
    for i in range(sched.close_steps + sched.lift_steps):
        actions.append(policy.select_action(observation(state=at_stop + 0.01 * (i + 1))))
    grasp = at_stop[0, :4].numpy()
    close = sched.approach_steps + sched.descend_steps
    for i, a in enumerate(actions):
        np.testing.assert_allclose(a[0].numpy(), schedule_action(sched, close + i, grasp), atol=1e-6)
    assert all(a[0, 4] == GRIPPER_CLOSED for a in actions)
    assert actions[0][0, 2] == pytest.approx(0.03) and actions[-1][0, 2] == pytest.approx(sched.lift_height_m)


def test_config_errors_name_the_flag():
    with pytest.raises(InvalidConfigError, match="policy.encoder must be 'cnn' or a group name"):
        CNNLSTMConfig(encoder="resnet")
    with pytest.raises(InvalidConfigError, match=r"policy.conv_channels \[4, 8\] must be multiples of \|D4\| = 8"):
        CNNLSTMConfig(encoder="D4", conv_channels=[4, 8])
    with pytest.raises(InvalidConfigError, match=r"policy.stop_threshold must be in \(0, 1\)"):
        CNNLSTMConfig(stop_threshold=1.5)


def test_thesis_defaults_and_the_steps_of_20_epochs():
    cfg = CNNLSTMConfig()
    opt = cfg.get_optimizer_preset()
    assert (opt.lr, opt.weight_decay, cfg.stop_loss_weight, cfg.stop_threshold) == (4e-4, 1e-7, 0.4, 0.5)
    assert steps_for_epochs(3200) == 2000 and steps_for_epochs(3201) == 2001  # ceil(frames * 20 / 32)


def test_a_dataset_without_velocity_labels_is_refused_naming_the_keys_and_the_generator(tmp_path):
    # The feature set of an EAM grasp dataset (datasets_gen's default expert): no velocity labels.
    env = PandaGraspConfig()
    ds = LeRobotDataset.create("test/grasp", fps=env.fps, features=dataset_features(env, video=False), root=tmp_path / "grasp")
    n = env.image_size
    ds.add_frame({**{image_key(c): np.zeros((n, n, 3), np.uint8) for c in env.camera_names},
                  "observation.state": np.zeros(5, np.float32), "action": np.zeros(5, np.float32),
                  "grasp_target": np.zeros(4, np.float32), "task": "grasp"})
    ds.save_episode()
    ds.finalize()
    from lerobot.policies.factory import make_policy as lerobot_make_policy

    meta = LeRobotDatasetMetadata("test/grasp", root=tmp_path / "grasp")
    with pytest.raises(ValueError, match="lacks the velocity labels") as e:
        lerobot_make_policy(CNNLSTMConfig(device="cpu"), ds_meta=meta)
    assert str(list(VELOCITY_LABEL_FEATURES)) in str(e.value) and "python -m datasets_gen --expert velocity" in str(e.value)


@pytest.mark.slow
def test_the_label_table_holds_each_frames_labels_by_its_index(tmp_path):
    ds = make_velocity_dataset(tmp_path / "vel", num_episodes=2, max_frames=6)
    table = read_label_table(tmp_path / "vel")
    for i in (0, 5, len(ds) - 1):
        item = ds[i]
        for key in VELOCITY_LABEL_FEATURES:
            torch.testing.assert_close(table[key][int(item["index"])], item[key].reshape(-1), rtol=0, atol=0)
