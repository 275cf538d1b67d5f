"""lerobot-train --resume=true: a run killed after its step-20 checkpoint of 30 resumes from that
checkpoint and ends with the weights of the uninterrupted run (same seed)."""

import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from safetensors.torch import load_file

from datasets_gen.generate import GenerationConfig, generate
from lerobot_eam.envs.configuration import PandaGraspConfig

BIN = Path(sys.executable).parent
REPO = "test/eam_resume"

pytestmark = pytest.mark.slow


def _train(*args: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "MUJOCO_GL": "egl"}
    proc = subprocess.run([str(BIN / "lerobot-train"), *args], capture_output=True, text=True, timeout=600, env=env)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return proc


def _logged_steps(proc: subprocess.CompletedProcess) -> list[str]:
    return re.findall(r"\bstep:(\w+) smpl:", proc.stdout + proc.stderr)


@pytest.fixture(scope="module")
def dataset_root(tmp_path_factory):
    root = tmp_path_factory.mktemp("resume") / "ds"
    generate(GenerationConfig(repo_id=REPO, root=str(root), num_locations=2, env=PandaGraspConfig(object="rect")), progress=False)
    return root


def test_a_resumed_training_ends_with_the_weights_of_an_uninterrupted_one(dataset_root, tmp_path):
    # unet: its CPU training is deterministic (C8's multi-threaded backward is not).
    whole, parts = tmp_path / "whole", tmp_path / "parts"
    uninterrupted = _train(
        "--policy.type=eam", "--policy.backbone=unet", f"--dataset.repo_id={REPO}", f"--dataset.root={dataset_root}",
        "--policy.push_to_hub=false", "--policy.device=cpu", "--batch_size=2", "--num_workers=0", "--save_freq=10",
        "--log_freq=10", "--wandb.enable=false", "--seed=7", "--steps=30", f"--output_dir={whole}",
    )
    # What a kill between the checkpoints of steps 20 and 30 leaves of this run in its own dir: the
    # checkpoints up to step 20, `last` pointing at it, the saved config naming that dir.
    shutil.copytree(whole, parts, symlinks=True)
    shutil.rmtree(parts / "checkpoints" / "000030")
    (parts / "checkpoints" / "last").unlink()
    (parts / "checkpoints" / "last").symlink_to("000020")
    stopped = parts / "checkpoints" / "last" / "pretrained_model" / "train_config.json"
    config = json.loads(stopped.read_text())
    assert config["steps"] == 30 and Path(config["output_dir"]) == whole
    stopped.write_text(json.dumps({**config, "output_dir": str(parts)}, indent=4))
    # Resumed by LeRobot's own mechanism (the saved config, processors and training state).
    resumed = _train("--resume=true", f"--config_path={stopped}")
    assert "Resuming data order" in resumed.stdout + resumed.stderr
    # It trained steps 21 to 30 only (one log line every 10 steps), the uninterrupted run all 30.
    assert _logged_steps(resumed) == ["30"] and _logged_steps(uninterrupted) == ["10", "20", "30"]

    final = {}
    for run in (whole, parts):
        ckpt = run / "checkpoints" / "000030"
        assert json.loads((ckpt / "training_state" / "training_step.json").read_text())["step"] == 30
        final[run.name] = load_file(ckpt / "pretrained_model" / "model.safetensors")
    assert final["whole"].keys() == final["parts"].keys()
    for name, tensor in final["whole"].items():
        assert tensor.equal(final["parts"][name]), f"{name} differs after resume"
