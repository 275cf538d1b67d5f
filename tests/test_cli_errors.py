"""Bad --policy.* / --env.* values and path mistakes: LeRobot's commands end with this package's own message."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

from lerobot_eam.cli_guard import check_dataset_root, check_policy_path
from lerobot_eam.envs.lerobot_env import EamPandaEnvConfig
from lerobot_eam.errors import DatasetRootError, InvalidConfigError
from lerobot_eam.policies.eam.configuration_eam import LOSSES

BIN = Path(sys.executable).parent


def _fail(cmd: str, *args: str) -> list[str]:
    """Run a LeRobot command that must fail; its output lines (stdout then stderr)."""
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "MUJOCO_GL": "egl"}
    proc = subprocess.run([str(BIN / cmd), *args], capture_output=True, text=True, timeout=120, env=env)
    assert proc.returncode != 0
    return (proc.stdout + proc.stderr).strip().splitlines()


@pytest.mark.slow
def test_a_bad_policy_value_in_lerobot_train_ends_with_its_message_and_no_codec_noise():
    lines = _fail("lerobot-train", "--policy.type=eam", "--policy.loss=foo", "--dataset.repo_id=x/y")
    assert f"policy.loss must be one of {LOSSES}, got 'foo'" in lines[-1]
    assert "Couldn't instantiate" not in "\n".join(lines)
    # LeRobot's torchcodec fallback (FFmpeg load tracebacks) is at most one line, and no traceback.
    assert sum("torchcodec" in line for line in lines) <= 1
    assert not any("Traceback" in line or "libtorchcodec" in line for line in lines)


@pytest.mark.slow
def test_a_bad_env_value_in_lerobot_eval_ends_with_its_message():
    # The env is parsed before the policy is loaded, so the (missing) checkpoint is never read.
    lines = _fail("lerobot-eval", "--policy.path=/nonexistent", "--env.type=eam_panda", "--env.object=sphere")
    assert lines[-1] == "error: env: object must be one of ('cube', 'rect'), got 'sphere'"


@pytest.mark.parametrize(
    "kwargs,match",
    [({"object": "sphere"}, "env: object must be one of"), ({"distractors": -1}, r"env: distractors must be an integer in \[0, 8\]")],
)
def test_the_lerobot_env_config_raises_the_error_type_the_cli_reports(kwargs, match):
    with pytest.raises(InvalidConfigError, match=match):
        EamPandaEnvConfig(**kwargs)


@pytest.mark.slow
def test_a_height_decoding_without_depth_ends_lerobot_train_with_its_fix():
    lines = _fail("lerobot-train", "--policy.type=eam", "--policy.height_source=learned", "--dataset.repo_id=x/y")
    assert "policy.height_source='learned' decodes the grasp height from an RGB-D input: set --policy.use_depth=true" in lines[-1]


@pytest.mark.slow
def test_lerobot_train_with_a_dataset_root_that_holds_no_dataset_ends_with_that_root_and_the_flags(tmp_path):
    missing = tmp_path / "no_dataset_here"
    lines = _fail("lerobot-train", "--policy.type=eam", "--dataset.repo_id=me/grasps", f"--dataset.root={missing}",
                  "--policy.device=cpu", "--policy.push_to_hub=false", "--wandb.enable=false",
                  f"--output_dir={tmp_path / 'train'}")
    assert f"--dataset.root={missing} does not exist" in lines[-1]
    assert "meta/info.json" in lines[-1] and "--dataset.repo_id" in lines[-1] and "'me/grasps'" in lines[-1]
    assert not any("OfflineModeIsEnabled" in line for line in lines)  # no fall-back to the Hub


@pytest.mark.slow
def test_lerobot_eval_with_a_training_output_dir_names_its_checkpoint(tmp_path):
    checkpoint = tmp_path / "checkpoints" / "last" / "pretrained_model"
    checkpoint.mkdir(parents=True)
    lines = _fail("lerobot-eval", f"--policy.path={tmp_path}", "--env.type=eam_panda")
    assert lines[-1] == f"error: --policy.path={tmp_path} holds no config.json: it looks like a training output: pass --policy.path={checkpoint}"


def test_a_hub_dir_passed_as_dataset_root_is_pointed_at_the_dataset_inside(tmp_path):
    dataset = tmp_path / "me" / "grasps"
    (dataset / "meta").mkdir(parents=True)
    (dataset / "meta" / "info.json").write_text("{}")
    with pytest.raises(DatasetRootError, match=f"a dataset is at {dataset}: pass --dataset.root={dataset}"):
        check_dataset_root(tmp_path, "me/grasps")
    check_dataset_root(dataset, "me/grasps")  # a root LeRobot loads is left alone
    check_dataset_root(None, "me/grasps")  # as is a Hub id without a root


def test_a_policy_path_lerobot_loads_is_left_alone(tmp_path):
    (tmp_path / "config.json").write_text("{}")
    check_policy_path(tmp_path)
    check_policy_path("user/model-on-the-hub")  # not a local directory: LeRobot asks the Hub
    with pytest.raises(FileNotFoundError):  # what LeRobot raises there, for callers that catch it
        check_policy_path(tmp_path.parent)
