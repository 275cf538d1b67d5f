"""lerobot-train --resume=true: a run stopped at step 20 of 30 resumes from its checkpoint and ends
with the weights of an uninterrupted run (same seed)."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from safetensors.torch import load_file

from datasets_gen.generate import GenerationConfig, generate
from lerobot_eam.envs.configuration import PandaGraspConfig

BIN = Path(sys.executable).parent
REPO = "test/eam_resume"


def _train(*args: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "MUJOCO_GL": "egl"}
    proc = subprocess.run([str(BIN / "lerobot-train"), *args], capture_output=True, text=True, timeout=600, env=env)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return proc


@pytest.fixture(scope="module")
def dataset_root(tmp_path_factory):
    root = tmp_path_factory.mktemp("resume") / "ds"
    generate(GenerationConfig(repo_id=REPO, root=str(root), num_locations=2, env=PandaGraspConfig(object="rect")), progress=False)
    return root


def test_a_resumed_training_ends_with_the_weights_of_an_uninterrupted_one(dataset_root, tmp_path):
    # unet: its CPU training is deterministic (C8's multi-threaded backward is not, issue 11 item 4).
    common = [
        "--policy.type=eam", "--policy.backbone=unet", f"--dataset.repo_id={REPO}", f"--dataset.root={dataset_root}",
        "--policy.push_to_hub=false", "--policy.device=cpu", "--batch_size=2", "--num_workers=0", "--save_freq=10",
        "--log_freq=10", "--wandb.enable=false", "--seed=7",
    ]
    _train(*common, "--steps=30", f"--output_dir={tmp_path / 'whole'}")
    # Stopped after the checkpoint of step 20, as a kill after that checkpoint leaves it ...
    _train(*common, "--steps=20", f"--output_dir={tmp_path / 'parts'}")
    stopped = tmp_path / "parts" / "checkpoints" / "last" / "pretrained_model" / "train_config.json"
    assert json.loads(stopped.read_text())["steps"] == 20
    # ... and resumed from it by LeRobot's own mechanism (the saved config, processors and training state).
    resumed = _train("--resume=true", f"--config_path={stopped}", "--steps=30")
    assert "Resuming data order" in resumed.stdout + resumed.stderr

    final = {}
    for run in ("whole", "parts"):
        ckpt = tmp_path / run / "checkpoints" / "000030"
        assert json.loads((ckpt / "training_state" / "training_step.json").read_text())["step"] == 30
        final[run] = load_file(ckpt / "pretrained_model" / "model.safetensors")
    assert final["whole"].keys() == final["parts"].keys()
    for name, tensor in final["whole"].items():
        assert tensor.equal(final["parts"][name]), f"{name} differs after resume"
