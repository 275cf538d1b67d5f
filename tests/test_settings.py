"""One source per setting: the policy trains only on datasets made in the env it decodes into.

LeRobot builds the policy for training with ``make_policy(cfg, ds_meta=...)``; these tests go
through that call with a dataset written by ``datasets_gen`` (generation record included).
"""

import logging
import math
from pathlib import Path

import numpy as np
import pytest
import torch
from lerobot.datasets.dataset_tools import merge_datasets
from lerobot.datasets.lerobot_dataset import LeRobotDataset
from lerobot.policies.factory import make_policy
from lerobot.utils.constants import ACTION

from datasets_gen.generate import GenerationConfig, generate
from lerobot_eam.envs.configuration import (
    GENERATION_FILE,
    HOME_IMAGE_KEY,
    PandaGraspConfig,
    recorded_env_config,
)
from lerobot_eam.envs.lerobot_env import EamPandaEnvConfig
from lerobot_eam.policies.eam.configuration_eam import EAMConfig

REPO = "test/eam_settings"


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("settings") / "ds"
    generate(GenerationConfig(repo_id=REPO, root=str(root), num_locations=1, env=PandaGraspConfig(object="rect")),
             progress=False)
    return LeRobotDataset(REPO, root=root)


def _train_step(policy, ds) -> float:
    """One optimiser step on two frames of ``ds``; returns the loss."""
    batch = {k: torch.stack([ds[i][k] for i in (0, 1)]) for k in (HOME_IMAGE_KEY, ACTION)}
    optim = torch.optim.Adam(policy.parameters(), lr=1e-3)
    loss, _ = policy.forward(batch)
    loss.backward()
    optim.step()
    return loss.item()


@pytest.mark.slow
def test_the_record_datasets_gen_writes_is_the_one_the_policy_reads(dataset):
    assert (Path(dataset.root) / GENERATION_FILE).is_file()  # datasets_gen writes the record where the policy reads it
    env = recorded_env_config(dataset.root)
    assert env == PandaGraspConfig(object="rect")


def test_env_and_policy_take_their_shared_defaults_from_the_env_config():
    env, lerobot_env, policy = PandaGraspConfig(), EamPandaEnvConfig(), EAMConfig()
    assert policy.workspace_settings() == env.workspace_settings() == lerobot_env.workspace_settings()
    assert policy.fps == env.fps == lerobot_env.fps  # LeRobot's EnvConfig alone would say 30
    assert policy.grasp_height_m == env.grasp_height_m == PandaGraspConfig(object="rect").grasp_height_m
    assert policy.image_key == HOME_IMAGE_KEY == f"observation.images.{env.camera_names[1]}"
    assert policy.schedule.scaled_to_fps(policy.fps) == env.schedule


@pytest.mark.slow
def test_a_policy_config_matching_the_dataset_trains(dataset, caplog):
    with caplog.at_level(logging.WARNING):
        policy = make_policy(EAMConfig(device="cpu"), ds_meta=dataset.meta)
    assert not [r for r in caplog.records if GENERATION_FILE in r.getMessage()]
    assert math.isfinite(_train_step(policy, dataset))


@pytest.mark.parametrize(
    "override, mine, theirs",
    [
        ({"workspace_x_min_m": 0.3}, "policy.workspace_x_min_m = 0.3", "workspace_x_min_m = 0.25"),
        ({"workspace_y_max_m": 0.2}, "policy.workspace_y_max_m = 0.2", "workspace_y_max_m = 0.25"),
        ({"camera_yaw_deg": 90.0}, "policy.camera_yaw_deg = 90.0", "camera_yaw_deg = 0.0"),
        ({"grasp_height_m": 0.03}, "policy.grasp_height_m = 0.03", "grasp_height_m = 0.02"),
        ({"fps": 20}, "policy.fps = 20", "fps (meta/info.json) = 10"),
    ],
)
@pytest.mark.slow
def test_a_policy_config_disagreeing_with_the_dataset_is_refused_naming_both_values(dataset, override, mine, theirs):
    with pytest.raises(ValueError) as e:
        make_policy(EAMConfig(device="cpu", **override), ds_meta=dataset.meta)
    msg = str(e.value)
    assert mine in msg and theirs in msg and REPO in msg
    name, _ = next(iter(override.items()))
    assert f"--policy.{name}=" in msg  # the fix


@pytest.mark.slow
def test_evaluation_loads_a_checkpoint_without_any_dataset_check(dataset, tmp_path):
    policy = make_policy(EAMConfig(device="cpu"), ds_meta=dataset.meta)
    policy.save_pretrained(tmp_path)
    # lerobot-eval passes no dataset: a policy is loadable wherever its files are.
    reloaded = type(policy).from_pretrained(tmp_path)
    assert reloaded.config.workspace_settings() == policy.config.workspace_settings()


@pytest.mark.slow
def test_a_merged_dataset_without_the_record_trains_with_a_warning(dataset, tmp_path, caplog):
    # LeRobot's merge (what `lerobot-edit-dataset --operation.type merge` runs) keeps only its own metadata.
    merged = merge_datasets([dataset, dataset], output_repo_id="test/eam_merged", output_dir=tmp_path / "merged")
    assert not (merged.root / GENERATION_FILE).exists()
    with caplog.at_level(logging.WARNING):
        policy = make_policy(EAMConfig(device="cpu"), ds_meta=merged.meta)
    warnings = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert any(GENERATION_FILE in m and "test/eam_merged" in m for m in warnings), warnings
    assert np.isfinite(_train_step(policy, merged))
