"""EAMPolicy: LeRobot contract, clear errors, action head, identical actions after reload."""

import numpy as np
import pytest
import torch
from lerobot.configs import FeatureType, PolicyFeature

import lerobot_eam  # noqa: F401  (registers `eam`)
from lerobot_eam.envs.configuration import GraspSchedule
from lerobot_eam.envs.schedule import schedule_action
from lerobot_eam.errors import InvalidConfigError
from lerobot_eam.policies.eam.configuration_eam import EAMConfig
from lerobot_eam.policies.eam.maps import eam_loss, make_orientation_targets, make_target_maps
from lerobot_eam.policies.eam.modeling_eam import EAMPolicy, prior_logit
from lerobot_eam.policies.eam.processor_eam import make_eam_pre_post_processors

IMG = "observation.images.top_home"


def make_config(size=64, **kw):
    return EAMConfig(
        device="cpu",
        input_features={
            IMG: PolicyFeature(FeatureType.VISUAL, (3, size, size)),
            "observation.images.top": PolicyFeature(FeatureType.VISUAL, (3, size, size)),
            "observation.state": PolicyFeature(FeatureType.STATE, (5,)),
        },
        output_features={"action": PolicyFeature(FeatureType.ACTION, (5,))},
        **kw,
    )


def scene_batch(b=2, size=64, seed=0):
    """Grey images with a red 3x8-px bar; its centre is the label, held by the first-phase action."""
    g = torch.Generator().manual_seed(seed)
    imgs = torch.full((b, 3, size, size), 0.55)
    labels = []
    from lerobot_eam.workspace import Workspace

    ws = Workspace(height_px=size, width_px=size)
    for i in range(b):
        r = int(torch.randint(8, size - 8, (1,), generator=g))
        c = int(torch.randint(4, size - 4, (1,), generator=g))
        imgs[i, :, r - 4 : r + 4, c - 1 : c + 2] = torch.tensor([0.9, 0.1, 0.1])[:, None, None]
        x, y = ws.pixel_to_world(r - 0.5, float(c))
        labels.append(schedule_action(GraspSchedule(), 0, np.array([x, y, 0.02, 0.0])))
    return {IMG: imgs, "observation.images.top": imgs.clone(), "observation.state": torch.zeros(b, 5),
            "action": torch.tensor(np.stack(labels), dtype=torch.float32)}


@pytest.mark.parametrize("backbone", ["unet", "C8", "D4"])
def test_forward_gives_a_finite_loss_and_gradients(backbone):
    policy = EAMPolicy(make_config(backbone=backbone))
    loss, info = policy.forward(scene_batch())
    assert torch.isfinite(loss) and loss.ndim == 0
    loss.backward()
    assert all(p.grad is not None for p in policy.parameters() if p.requires_grad)
    assert set(info) >= {"decode_error_mm", "within_1cm"}


@pytest.mark.parametrize("backbone", ["unet", "C8", "D4"])
@pytest.mark.slow
def test_prior_head_init_starts_every_seed_at_the_best_flat_map(backbone):
    # The spread of the initial loss over seeds is what left some G-CNN trainings without a peak
    # after 400 steps (RESULTS.md): with head_init="prior" every seed starts at the loss of the
    # best flat map, logit(mean target) everywhere.
    batch = scene_batch(b=4)
    losses = {}
    for init in ("prior", "default"):
        for seed in range(4):
            torch.manual_seed(1000 + seed)
            policy = EAMPolicy(make_config(backbone=backbone, head_init=init, loss="l1_mse", map_type="gradient"))
            with torch.no_grad():
                losses[init, seed] = float(policy.forward(batch)[0])
    target, _ = make_orientation_targets(policy.workspace, batch["action"][:, :2], batch["action"][:, 3], 8)
    flat = float(eam_loss(torch.full_like(target, prior_logit(policy.workspace, "gradient", "l1_mse", 8)), target))
    for seed in range(4):
        assert losses["prior", seed] == pytest.approx(flat, rel=0.02)
    assert max(losses["default", s] for s in range(4)) > 1.5 * flat


@pytest.mark.parametrize("backbone", ["unet", "D4"])
def test_head_init_std_scales_the_prior_heads_weights_and_keeps_its_flat_start(backbone):
    # The knob RESULTS.md, "Grasp orientation, findings", measures on flat-map plateaus: the weights
    # take the asked spread of the same draw, the bias stays the prior.
    batch = scene_batch(b=2)
    stds, biases = {}, {}
    for std in (1e-3, 1e-2):
        torch.manual_seed(1000)
        policy = EAMPolicy(make_config(backbone=backbone, head_init_std=std))
        head = policy.backbone.head_conv
        stds[std], biases[std] = float(head.weight.std()), float(head.bias.flatten()[0])
        with torch.no_grad():
            assert torch.isfinite(policy.forward(batch)[0])
    assert stds[1e-3] == pytest.approx(1e-3, rel=0.35) and stds[1e-2] == pytest.approx(1e-2, rel=0.35)
    assert stds[1e-2] / stds[1e-3] == pytest.approx(10, rel=1e-4)  # same draw, scaled: same seed, same init up to std
    assert biases[1e-2] == biases[1e-3]


def test_prior_logit_is_the_mean_target_value():
    ws = make_config().workspace()
    p = float(make_target_maps(ws, [ws.center_m]).mean())
    assert torch.sigmoid(torch.tensor(prior_logit(ws, "gradient", "l1_mse"))) == pytest.approx(p, rel=1e-6)
    assert prior_logit(ws, "one_hot", "l1_mse") < -8  # one hot pixel of 64 x 64
    assert prior_logit(ws, "gradient", "softmax_ce") == 0.0  # softmax ignores a flat offset


@pytest.mark.slow
def test_training_brings_the_decoded_point_to_the_label():
    torch.manual_seed(0)
    policy = EAMPolicy(make_config(size=32, depth=2, backbone="unet", loss="softmax_ce", map_type="one_hot"))
    opt = torch.optim.Adam(policy.parameters(), 3e-3)
    batch = scene_batch(b=8, size=32, seed=1)
    for _ in range(150):
        loss, info = policy.forward(batch)
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert info["decode_error_mm"] < 16.0  # within one 15.6 mm pixel of a 32 px map on the training set


def test_action_head_plays_the_expert_schedule_to_the_decoded_point():
    policy = EAMPolicy(make_config()).eval()
    batch = scene_batch()
    policy.reset()
    decoded = policy.decode(batch)  # (B, 3) [x, y, yaw]
    sched = GraspSchedule()
    actions = [policy.select_action(batch) for _ in range(sched.total_steps)]
    for t, a in enumerate(actions):
        assert a.shape == (2, 5)
        for b in range(2):
            x, y, yaw = decoded[b].tolist()
            grasp = np.array([x, y, policy.config.grasp_height_m, yaw], np.float32)
            np.testing.assert_allclose(a[b].numpy(), schedule_action(sched, t, grasp), atol=1e-6)


def test_replan_once_keeps_the_first_decode_and_every_step_follows_the_image():
    once = EAMPolicy(make_config()).eval()
    every = EAMPolicy(make_config(replan="every_step")).eval()
    every.load_state_dict(once.state_dict())
    # Noise images: an untrained map's argmax then moves with the image (on the flat grey scenes
    # it can sit on the same border pixel for both).
    first, other = scene_batch(seed=0), scene_batch(seed=5)
    for batch, seed in ((first, 0), (other, 5)):
        batch[IMG] = torch.rand(batch[IMG].shape, generator=torch.Generator().manual_seed(seed))
    for p in (once, every):
        p.reset()
        p.select_action(first)
    a_once = once.select_action(other)
    a_every = every.select_action(other)
    once.reset()
    expected_once = once.select_action(first)
    every.reset()
    expected_every = every.select_action(other)
    torch.testing.assert_close(a_once[:, :2], expected_once[:, :2])
    torch.testing.assert_close(a_every[:, :2], expected_every[:, :2])
    assert not torch.allclose(a_once[:, :2], a_every[:, :2])


@pytest.mark.parametrize("backbone", ["unet", "C8"])
def test_save_and_reload_give_identical_actions(tmp_path, backbone):
    policy = EAMPolicy(make_config(backbone=backbone))
    opt = torch.optim.Adam(policy.parameters(), 1e-3)
    for _ in range(3):  # move BN statistics and weights away from their init
        loss, _ = policy.forward(scene_batch(b=4, seed=2))
        opt.zero_grad()
        loss.backward()
        opt.step()
    policy.eval()
    policy.save_pretrained(tmp_path)
    reloaded = EAMPolicy.from_pretrained(tmp_path).eval()
    batch = scene_batch(seed=9)
    torch.testing.assert_close(policy.predict_map(batch[IMG]), reloaded.predict_map(batch[IMG]), rtol=0, atol=1e-6)
    policy.reset()
    reloaded.reset()
    for _ in range(5):
        torch.testing.assert_close(policy.select_action(batch), reloaded.select_action(batch), rtol=0, atol=0)


def test_eval_uses_the_exported_network_with_the_same_output_outside_the_module_tree():
    policy = EAMPolicy(make_config(backbone="C8"))
    keys, n_params = set(policy.state_dict()), len(list(policy.parameters()))
    x = scene_batch()[IMG]
    policy.eval()
    exported = policy.predict_map(x)
    assert policy.exported_backbone() is policy.exported_backbone()  # built once per set of weights
    reference = policy.backbone.eval()(x)
    torch.testing.assert_close(exported, reference, rtol=1e-5, atol=1e-5)
    # LeRobot saves state_dict() and optimises parameters(): the copy is in neither.
    assert set(policy.state_dict()) == keys and len(list(policy.parameters())) == n_params


def test_the_exported_copy_follows_weight_changes_made_in_eval_mode():
    policy = EAMPolicy(make_config(backbone="C8")).eval()
    x = scene_batch()[IMG]
    before = policy.predict_map(x)
    other = EAMPolicy(make_config(backbone="C8", head_init="default"))
    policy.load_state_dict(other.state_dict())
    torch.testing.assert_close(policy.predict_map(x), other.eval().predict_map(x), rtol=0, atol=0)
    with torch.no_grad():
        next(policy.backbone.parameters()).mul_(2.0)  # an in-place edit, as an optimizer step makes
    torch.testing.assert_close(policy.predict_map(x), policy.backbone(x), rtol=1e-5, atol=1e-5)
    assert not torch.equal(before, policy.predict_map(x))
    policy.to(torch.float64)  # .to() gives new tensors: the copy follows
    assert policy.predict_map(x).dtype == torch.float64
    torch.testing.assert_close(policy.predict_map(x), policy.backbone(x.double()), rtol=1e-9, atol=1e-9)


def test_bad_images_raise_clear_errors():
    policy = EAMPolicy(make_config()).eval()
    with pytest.raises(ValueError, match="trained on 64x64"):
        policy.predict_map(torch.zeros(1, 3, 32, 32))
    with pytest.raises(ValueError, match=r"\(B, 3, H, W\)"):
        policy.predict_map(torch.zeros(1, 4, 64, 64))
    bad = torch.zeros(1, 3, 64, 64)
    bad[0, 0, 3, 3] = float("nan")
    with pytest.raises(ValueError, match="NaN"):
        policy.predict_map(bad)
    with pytest.raises(KeyError, match="'action'.*--policy.label_key=action"):
        b = scene_batch()
        del b["action"]
        policy.forward(b)


def test_uint8_images_are_read_as_value_over_255_and_other_scales_are_rejected():
    policy = EAMPolicy(make_config()).eval()
    batch = scene_batch()
    as_uint8 = (batch[IMG] * 255).round().to(torch.uint8)
    torch.testing.assert_close(policy.predict_map(as_uint8), policy.predict_map(as_uint8.float() / 255), rtol=0, atol=0)
    with pytest.raises(ValueError, match=r"must be float in \[0, 1\].*values in \[26, 230\].*divide a 0..255 image by 255"):
        policy.select_action({**batch, IMG: as_uint8.float()})
    with pytest.raises(ValueError, match=r"float in \[0, 1\] or uint8.*torch.int64"):
        policy.select_action({**batch, IMG: as_uint8.long()})
    with pytest.raises(ValueError, match=r"values in \[-0.4, 0.4\]"):
        policy.select_action({**batch, IMG: batch[IMG] - 0.5})


def test_a_missing_image_key_names_the_expected_and_the_present_keys():
    policy = EAMPolicy(make_config()).eval()
    batch = scene_batch()
    del batch[IMG]
    with pytest.raises(KeyError, match=r"'observation.images.top_home'.*\['action', 'observation.images.top', 'observation.state'\]"):
        policy.select_action(batch)


def test_replan_once_refuses_another_batch_size_without_reset():
    policy = EAMPolicy(make_config()).eval()
    policy.select_action(scene_batch(b=1))
    with pytest.raises(ValueError, match="batch of 3 observations.*decoded for 1.*reset"):
        policy.select_action(scene_batch(b=3))
    policy.reset()
    assert policy.select_action(scene_batch(b=3)).shape == (3, 5)


@pytest.mark.parametrize(
    "kwargs,match",
    [
        ({"backbone": "C5x"}, "policy.backbone must be"),
        ({"map_type": "gauss"}, "policy.map_type"),
        ({"loss": "bce"}, "policy.loss"),
        ({"replan": "sometimes"}, "policy.replan"),
        ({"padding_mode": "mirror"}, "policy.padding_mode must be one of"),
        ({"head_init": "zeros"}, "policy.head_init must be one of"),
        ({"head_init_std": -0.01}, "policy.head_init_std must be a finite number >= 0"),
        ({"head_init_std": float("nan")}, "policy.head_init_std must be a finite number >= 0"),
        ({"head_init": "default", "head_init_std": 0.01}, "has no effect: drop it or use --policy.head_init=prior"),
    ],
)
def test_bad_config_values_raise(kwargs, match):
    # InvalidConfigError: the error type LeRobot's CLI prints as the last line (tests/test_cli_errors.py).
    with pytest.raises(InvalidConfigError, match=match):
        make_config(**kwargs)


@pytest.mark.parametrize("backbone,expected", [("unet", False), ("C4", False), ("D4", False), ("C8", True), ("C16", True)])
def test_antialiasing_is_on_by_default_exactly_for_groups_with_off_grid_rotations(backbone, expected):
    # The saved config holds the resolved value, so a checkpoint reloads with the network it trained.
    cfg = make_config(backbone=backbone)
    assert cfg.antialias is expected
    assert make_config(backbone=backbone, antialias=not expected).antialias is (not expected)


def test_configs_saved_with_the_old_label_key_read_the_label_from_action():
    assert make_config(label_key="grasp_target").label_key == "action"


def test_config_validates_dataset_features():
    cfg = make_config()
    cfg.input_features = {"observation.images.wrist": PolicyFeature(FeatureType.VISUAL, (3, 64, 64))}
    with pytest.raises(ValueError, match="needs the top image 'observation.images.top_home'.*wrist"):
        cfg.validate_features()
    cfg = make_config(size=60)
    with pytest.raises(ValueError, match="not divisible by 2\\*\\*depth = 8"):
        cfg.validate_features()
    cfg = make_config()
    cfg.output_features = {"action": PolicyFeature(FeatureType.ACTION, (7,))}
    with pytest.raises(ValueError, match="5-D actions"):
        cfg.validate_features()


def test_preprocessor_carries_the_label_through_also_when_reloaded(tmp_path):
    # lerobot-train --resume=true rebuilds the pre-processor from its saved JSON: the label (in
    # `action`) must survive that pipeline as it survives the one training started with.
    from lerobot.processor import PolicyProcessorPipeline

    cfg = make_config()
    pre, post = make_eam_pre_post_processors(cfg)
    pre.save_pretrained(tmp_path)
    reloaded = PolicyProcessorPipeline.from_pretrained(tmp_path, config_filename=f"{pre.name}.json")
    batch = scene_batch()
    for pipeline in (pre, reloaded):
        out = pipeline(batch)
        torch.testing.assert_close(out["action"], batch["action"])
        torch.testing.assert_close(out[IMG], batch[IMG])  # identity normalization
    act = torch.tensor([[0.5, 0.0, 0.1, 0.0, 1.0]])
    torch.testing.assert_close(post(act), act)


def test_optimizer_preset_is_the_thesis_adam():
    opt = make_config().get_optimizer_preset()
    assert opt.lr == 1e-3 and opt.weight_decay == 1e-7


def test_corrupt_or_mismatched_checkpoints_raise_clear_errors(tmp_path):
    policy = EAMPolicy(make_config())
    policy.save_pretrained(tmp_path / "ok")
    weights = tmp_path / "ok" / "model.safetensors"
    # truncated file
    bad = tmp_path / "bad"
    import shutil

    shutil.copytree(tmp_path / "ok", bad)
    data = weights.read_bytes()
    (bad / "model.safetensors").write_bytes(data[: len(data) // 2])
    with pytest.raises(RuntimeError, match="cannot load EAM weights .*model.safetensors"):
        EAMPolicy.from_pretrained(bad)
    # weights of another backbone under this config
    other = tmp_path / "other"
    EAMPolicy(make_config(backbone="C8")).save_pretrained(other)
    shutil.copy(weights, other / "model.safetensors")
    with pytest.raises(RuntimeError, match="another backbone"):
        EAMPolicy.from_pretrained(other)
    # the intact one still loads
    EAMPolicy.from_pretrained(tmp_path / "ok")


def _corner_batch():
    """Two labels at opposite workspace corners: whatever a map decodes, the mean error is >= 0.3 m."""
    batch = scene_batch(b=2)
    batch["action"][0, :2] = torch.tensor([0.26, 0.24])
    batch["action"][1, :2] = torch.tensor([0.74, -0.24])
    return batch


@pytest.mark.parametrize(("loss", "map_type", "fix"), [
    ("l1_mse", "gradient", "--policy.loss=softmax_ce --policy.map_type=gaussian"),
    ("peak_l1_mse", "gradient", "--policy.loss=softmax_ce --policy.map_type=gaussian"),
    ("softmax_ce", "gaussian", "Train longer (--steps)"),
])
def test_saving_a_policy_that_learnt_no_peak_warns_with_the_fix(tmp_path, caplog, loss, map_type, fix):
    # The fix named is one the user has not taken yet: the default recipe, else more steps or other data.
    policy = EAMPolicy(make_config(loss=loss, map_type=map_type)).train()
    policy.forward(_corner_batch())
    with caplog.at_level("WARNING", logger="lerobot_eam"):
        policy.save_pretrained(tmp_path / "ckpt")
    (warning,) = [r for r in caplog.records if r.levelname == "WARNING"]
    assert "no usable peak" in warning.getMessage() and fix in warning.getMessage()
    assert (loss != "softmax_ce") == ("--policy.loss=softmax_ce" in warning.getMessage())
    assert EAMPolicy.from_pretrained(tmp_path / "ckpt") is not None  # the warning loses nothing


def test_no_peak_warning_counts_only_training_batches(tmp_path, caplog):
    policy = EAMPolicy(make_config()).eval()
    with torch.no_grad():
        policy.forward(_corner_batch())  # e.g. a validation pass: not a training batch
    with caplog.at_level("WARNING", logger="lerobot_eam"):
        policy.save_pretrained(tmp_path / "ckpt")
    assert policy.warn_if_no_peak() is None
    assert not [r for r in caplog.records if r.levelname == "WARNING"]


def test_an_empty_batch_is_refused_with_a_clear_error():
    policy = EAMPolicy(make_config(size=32, depth=2)).eval()
    batch = scene_batch(b=1, size=32)
    with pytest.raises(ValueError, match=r"holds no image \(shape \(0, 3, 32, 32\)\): pass a batch of at least one observation"):
        policy.select_action({k: v[:0] for k, v in batch.items()})


def test_an_image_of_another_size_names_the_env_flag_that_fixes_it():
    policy = EAMPolicy(make_config(size=32, depth=2)).eval()
    with pytest.raises(ValueError, match=r"trained on 32x32 .*--env.image_size=32"):
        policy.select_action(scene_batch(b=1, size=64))


def test_gaussian_targets_peak_at_the_labels_continuous_pixel_position():
    from lerobot_eam.workspace import Workspace

    ws = Workspace(height_px=32, width_px=32)
    row, col = 10.3, 20.7
    x, y = ws.pixel_to_world(row, col)
    target = make_target_maps(ws, [[x, y]], kind="gaussian", sigma_px=1.0)[0, 0].double()
    rr, cc = torch.meshgrid(torch.arange(32.0), torch.arange(32.0), indexing="ij")
    # The centroid of a Gaussian truncated only far out is its centre: the target holds the sub-pixel position.
    assert float((target * rr).sum() / target.sum()) == pytest.approx(row, abs=1e-3)
    assert float((target * cc).sum() / target.sum()) == pytest.approx(col, abs=1e-3)
    assert float(target.max()) == pytest.approx(float(torch.exp(torch.tensor(-(0.3**2 + 0.3**2) / 2))), abs=1e-5)


@pytest.mark.parametrize("backbone", ["unet", "C8"])
def test_softmax_logits_of_a_gaussian_target_decode_to_the_label_within_a_tenth_of_a_pixel(backbone):
    """The optimum of softmax_ce on a gaussian target is its log; decoding it recovers the label's
    sub-pixel position and yaw (what lets a place land between map pixels)."""
    from lerobot_eam.policies.eam.decode import angle_scores, decode_grasp

    policy = EAMPolicy(make_config(backbone=backbone, loss="softmax_ce", map_type="gaussian", subpixel=True))
    ws = policy.workspace
    xy = torch.tensor([[0.4123, 0.0871], [0.6611, -0.1737]], dtype=torch.float64)
    yaw = torch.tensor([0.3, -1.1], dtype=torch.float64)
    target, _ = make_orientation_targets(ws, xy, yaw, 8, "gaussian", "linear", np.pi, sigma_px=1.0)
    logits = torch.log(target.double().clamp(min=1e-30))
    got_xy, got_yaw = decode_grasp(ws, angle_scores(logits, "softmax_ce"), subpixel=True, dtype=torch.float64,
                                   log_refine=True)
    metres_per_px = 0.5 / 64
    assert torch.linalg.vector_norm(got_xy - xy, dim=1).max() < 0.1 * metres_per_px
    assert torch.allclose(got_yaw, yaw, atol=1e-6)
