"""Rectification (--policy.calibration): a perspective camera's images warped onto the workspace grid."""

import dataclasses
import json
from types import SimpleNamespace

import mujoco
import numpy as np
import pytest
import torch
import torch.nn.functional as F
from lerobot.configs import FeatureType, PolicyFeature
from PIL import Image
from scipy.ndimage import maximum_filter, minimum_filter, shift

import lerobot_eam  # noqa: F401  (registers `eam`)
from lerobot_eam.camera_model import CalibrationError, save_calibration
from lerobot_eam.envs.configuration import GENERATION_FILE, PandaGraspConfig
from lerobot_eam.envs.panda_grasp import PandaGraspEnv
from lerobot_eam.errors import InvalidConfigError
from lerobot_eam.policies.eam.configuration_eam import EAMConfig
from lerobot_eam.policies.eam.modeling_eam import EAMPolicy
from lerobot_eam.rectify import Rectifier

IMG = "observation.images.top_home"


def make_config(size=64, **kw):
    return EAMConfig(
        device="cpu",
        input_features={IMG: PolicyFeature(FeatureType.VISUAL, (3, size, size)),
                        "observation.state": PolicyFeature(FeatureType.STATE, (5,))},
        output_features={"action": PolicyFeature(FeatureType.ACTION, (5,))},
        **kw,
    )


def perspective_views(size, seed=0, clear=False, **camera):
    """(perspective top image, orthographic top render, the exact camera model) of one reset; ``clear``
    lays the calibration board and takes the objects off the table (a flat, textured scene)."""
    cfg = PandaGraspConfig(camera="perspective", image_size=size, markers=clear, object="rect", rotation="random",
                           **camera)
    env = PandaGraspEnv(cfg)
    try:
        env.reset(seed=seed)
        if clear:
            m, d = env.model, env.data
            free = [j for j in range(m.njnt) if m.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE]
            for i, j in enumerate(free):
                d.qpos[m.jnt_qposadr[j]: m.jnt_qposadr[j] + 3] = (5.0 + i, 5.0, 0.5)
            mujoco.mj_forward(m, d)
        return (env.cameras.image("top", hide_robot=True), env.cameras.image("top_orthographic", hide_robot=True),
                env.cameras.top_camera_model(), cfg)
    finally:
        env.close()


def box64(image):
    return np.asarray(Image.fromarray(image).resize((64, 64), Image.BOX)).astype(np.float64)


@pytest.mark.slow
@pytest.mark.parametrize("camera", [{"camera_tilt_deg": 36.0}, {"camera_tilt_deg": 30.0, "camera_k1": -0.1, "camera_k2": 0.02}])
def test_rectified_perspective_render_matches_the_orthographic_render(camera):
    # The flat board scene (everything on the plane z = 0.5 mm, so there is no parallax): the camera
    # rendered at 256 px and rectified onto a 256 px grid, both views box-averaged to the 64 px grid.
    persp, ortho, cam, cfg = perspective_views(256, clear=True, **camera)
    rect = box64(Rectifier(cam, cfg.make_workspace(256), 0.0005).image_np(persp))
    ref = box64(ortho)
    # Each camera carries its own headlight, so the same surface is lit differently: remove that with
    # one gain and offset per channel (least squares), which no geometric error can mimic.
    for c in range(3):
        gain, offset = np.linalg.lstsq(np.stack([rect[..., c].ravel(), np.ones(rect[..., c].size)], 1),
                                       ref[..., c].ravel(), rcond=None)[0]
        rect[..., c] = gain * rect[..., c] + offset
    # Geometry: of the shifts on a 1/4 px lattice within 1 px, none fits the reference better than none.
    inner = (slice(4, -4), slice(4, -4))
    errors = {(dy, dx): np.abs(shift(rect, (dy, dx, 0), order=1, mode="nearest") - ref)[inner].mean()
              for dy in np.arange(-1, 1.01, 0.25) for dx in np.arange(-1, 1.01, 0.25)}
    assert min(errors, key=errors.get) == (0.0, 0.0)
    # Per pixel: within the range of the reference's 3x3 neighbourhood (a position error of at most
    # 1 px) plus 40 levels (of 255): the perspective camera's pixels cover up to ~2 grid cells at the
    # workspace's far edge, so it blurs the board's 1-px marker details (measured: at most 33-35).
    lo, hi = minimum_filter(ref, size=(3, 3, 1)), maximum_filter(ref, size=(3, 3, 1))
    outside = np.maximum(lo - rect, 0) + np.maximum(rect - hi, 0)
    assert outside.max() <= 40 and np.percentile(outside, 99) <= 28


def red_detector(images, depth_m=None):
    """A stand-in network: the blurred bright red of the image (the target's lit top face, what the
    orthographic camera sees of it), one map (B, 1, H, W)."""
    x = images.float() / 255 if images.dtype == torch.uint8 else images.float()
    red = ((x[:, 0] - 0.6).clamp(min=0) * (0.45 - torch.maximum(x[:, 1], x[:, 2])).clamp(min=0))[:, None]
    k = torch.exp(-0.5 * (torch.arange(-6, 7.0) / 2.5) ** 2)
    kernel = (k[:, None] * k[None, :]) / k.sum() ** 2
    return 40 * F.conv2d(red, kernel[None, None], padding=6), None


def test_policy_with_a_calibration_decodes_the_perspective_grasp_where_the_orthographic_one_is(tmp_path):
    pixel_m = 0.5 / 64
    for seed in (0, 3):
        persp, ortho, cam, _ = perspective_views(64, seed=seed)
        save_calibration(tmp_path / "cal.json", cam)
        grasps = []
        for image, calibration in ((persp, str(tmp_path / "cal.json")), (ortho, None)):
            policy = EAMPolicy(make_config(predict_yaw=False, calibration=calibration)).eval()
            policy.predict_outputs = red_detector
            batch = {IMG: torch.from_numpy(image).permute(2, 0, 1)[None], "observation.state": torch.zeros(1, 5)}
            action = policy.select_action(batch)
            grasps.append(policy.decode_pose(batch)[0].numpy())
            assert action.shape == (1, 5)  # base-frame TCP target, as without a calibration
        # Measured 0.8 px (seed 0) and 1.9 px (seed 3): at 64 px the perspective camera sees the 9 x 3 cm
        # top face in a few pixels, blended with the darker side faces beside it; the geometry itself
        # is exact to 0.12 px (the top face's centroid at 256 px, lerobot_eam/rectify.py).
        assert np.linalg.norm(grasps[0][:2] - grasps[1][:2]) < 2 * pixel_m, (seed, grasps)


def test_the_calibration_is_stored_in_the_config_and_survives_save_and_reload(tmp_path):
    _, _, cam, _ = perspective_views(64)
    save_calibration(tmp_path / "cal.json", cam, reprojection_error_px=0.0)
    policy = EAMPolicy(make_config(calibration=str(tmp_path / "cal.json")))
    assert policy.config.calibration is None and policy.config.calibration_data["file"] == str(tmp_path / "cal.json")
    policy.save_pretrained(tmp_path / "saved")
    (tmp_path / "cal.json").unlink()  # evaluation needs no file
    loaded = EAMPolicy.from_pretrained(tmp_path / "saved")
    assert loaded.config.calibration_data == policy.config.calibration_data
    assert np.allclose(loaded._rectifier._grid, policy._rectifier._grid)
    # Another camera's calibration at evaluation replaces the stored one (as --policy.calibration=...).
    moved = dataclasses.replace(cam, translation_m=cam.translation_m + np.array([0.03, 0.0, 0.0]))
    save_calibration(tmp_path / "moved.json", moved)
    from lerobot.configs.policies import PreTrainedConfig

    cfg = PreTrainedConfig.from_pretrained(tmp_path / "saved", cli_overrides=[f"--calibration={tmp_path / 'moved.json'}"])
    assert np.allclose(cfg.calibration_data["translation_base_to_camera_m"], moved.translation_m)
    assert not np.allclose(EAMPolicy.from_pretrained(tmp_path / "saved", config=cfg)._rectifier._grid, policy._rectifier._grid)


def test_clear_errors_for_a_missing_calibration_another_size_and_a_perspective_dataset_without_one(tmp_path):
    with pytest.raises(InvalidConfigError, match=r"no such file.*python -m lerobot_eam.calibrate --render"):
        make_config(calibration=str(tmp_path / "missing.json"))
    _, _, cam, _ = perspective_views(32)
    save_calibration(tmp_path / "cal32.json", cam)
    with pytest.raises(CalibrationError, match=r"for 32x32 px images but .* is 64x64 px.*--env.image_size=64"):
        EAMPolicy(make_config(calibration=str(tmp_path / "cal32.json")))
    env = PandaGraspConfig(camera="perspective", image_size=64)
    (tmp_path / "ds" / "meta").mkdir(parents=True)
    (tmp_path / "ds" / GENERATION_FILE).write_text(json.dumps({"identity": {"env": env.to_dict()}}))
    meta = SimpleNamespace(root=tmp_path / "ds", repo_id="me/persp", fps=env.fps, features={}, stats={})
    with pytest.raises(CalibrationError, match=r"perspective top camera.*--policy.calibration=calibration.json"):
        make_config().validate_dataset(meta)
