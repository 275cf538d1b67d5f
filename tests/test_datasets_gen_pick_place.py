"""``python -m datasets_gen --task stack|place|pyramid``: pick-and-place demonstrations as a LeRobotDataset."""

from __future__ import annotations

import json

import numpy as np
import pytest

from datasets_gen.__main__ import main
from datasets_gen.config import GenerationConfig, GenerationError, dataset_features
from lerobot_eam.envs.configuration import GENERATION_FILE, PandaGraspConfig
from lerobot_eam.envs.features import GRASP_TARGET_KEY, HOME_IMAGE_KEY, PLACE_TARGET_KEY, PRIMITIVE_INDEX_KEY


def test_grasp_datasets_keep_their_features():
    feats = dataset_features(PandaGraspConfig(), video=False)
    assert PLACE_TARGET_KEY not in feats and PRIMITIVE_INDEX_KEY not in feats
    task_feats = dataset_features(PandaGraspConfig(task="stack"), video=False)
    assert task_feats[PLACE_TARGET_KEY]["shape"] == (4,) and task_feats[PRIMITIVE_INDEX_KEY]["dtype"] == "int64"


def test_settings_a_task_dataset_cannot_have_are_refused_naming_the_flag(tmp_path):
    with pytest.raises(GenerationError, match="^--grasps-per-location must be 1"):
        GenerationConfig(repo_id="me/x", root=str(tmp_path), grasps_per_location=2, env=PandaGraspConfig(task="stack"))
    with pytest.raises(GenerationError, match="^--expert velocity records grasps only"):
        GenerationConfig(repo_id="me/x", root=str(tmp_path), expert="velocity", env=PandaGraspConfig(task="place"))


@pytest.fixture(scope="module")
def stack_dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("ds") / "stack"
    argv = ["--task", "stack", "--rotation", "random", "--repo-id", "me/stack", "--root", str(root),
            "--num-locations", "2", "--no-live-camera", "--no-progress"]
    assert main(argv) == 0
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    return root, LeRobotDataset("me/stack", root=root, video_backend="pyav"), argv


@pytest.mark.slow
def test_every_frame_holds_its_primitives_pick_place_and_home_view(stack_dataset):
    root, ds, _ = stack_dataset
    assert ds.num_episodes == 2
    frames = [ds[i] for i in range(ds.num_frames)]
    for ep in range(2):
        ep_frames = [f for f in frames if int(f["episode_index"]) == ep]
        actions = np.stack([f["action"].numpy() for f in ep_frames])
        pick, place = ep_frames[0][GRASP_TARGET_KEY].numpy(), ep_frames[0][PLACE_TARGET_KEY].numpy()
        closes = np.flatnonzero(np.diff(actions[:, 4]) > 0.5) + 1
        opens = np.flatnonzero(np.diff(actions[:, 4]) < -0.5) + 1
        # The labels are the commanded TCP poses at the close and at the release.
        np.testing.assert_allclose(actions[closes[0], :4], pick, atol=1e-6)
        np.testing.assert_allclose(actions[opens[0], :4], place, atol=1e-6)
        assert all(int(f[PRIMITIVE_INDEX_KEY]) == 0 for f in ep_frames)  # stack: one primitive
        home0 = ep_frames[0][HOME_IMAGE_KEY]
        assert all(bool((f[HOME_IMAGE_KEY] == home0).all()) for f in ep_frames)  # constant within the primitive
    record = json.loads((root / GENERATION_FILE).read_text())
    assert record["identity"]["env"]["task"] == "stack"
    assert "- task: `stack`" in (root / "README.md").read_text()


@pytest.mark.slow
def test_a_task_dataset_resumes_and_refuses_another_task(stack_dataset, capsys):
    root, _, argv = stack_dataset
    other = [a if a != "stack" else "place" for a in argv]
    assert main([*other, "--resume"]) != 0
    assert "--task: stack != place" in capsys.readouterr().err
