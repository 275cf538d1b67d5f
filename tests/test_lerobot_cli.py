"""The LeRobot user path: lerobot-train --policy.type=eam and lerobot-eval --env.type=eam_panda."""

import json
import os
import subprocess
import sys
from pathlib import Path

import draccus
import pytest
import torch

from datasets_gen.generate import GenerationConfig, generate
from lerobot_eam.envs.configuration import PandaGraspConfig

REPO_ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent


def _run(cmd, timeout=600):
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "MUJOCO_GL": "egl"}
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=env, cwd=REPO_ROOT)
    assert proc.returncode == 0, (proc.stdout[-3000:], proc.stderr[-3000:])
    return proc


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    base = tmp_path_factory.mktemp("cli")
    root = base / "hub" / "test" / "eam_cli"
    generate(GenerationConfig(repo_id="test/eam_cli", root=str(root), num_locations=4, env=PandaGraspConfig(object="rect")), progress=False)
    out = base / "train"
    _run([
        str(BIN / "lerobot-train"), "--policy.type=eam", "--policy.backbone=C8", "--dataset.repo_id=test/eam_cli",
        f"--dataset.root={root}", "--policy.push_to_hub=false", "--policy.device=cpu", "--steps=6", "--batch_size=8",
        "--num_workers=0", "--save_freq=6", "--log_freq=3", f"--output_dir={out}", "--wandb.enable=false",
    ])
    return base, out / "checkpoints" / "last" / "pretrained_model"


def test_lerobot_train_writes_a_loadable_eam_checkpoint(trained):
    _, ckpt = trained
    for name in ("config.json", "model.safetensors", "train_config.json", "policy_preprocessor.json", "policy_postprocessor.json"):
        assert (ckpt / name).exists(), name
    cfg = json.loads((ckpt / "config.json").read_text())
    assert cfg["type"] == "eam" and cfg["backbone"] == "C8"

    from lerobot.configs.policies import PreTrainedConfig
    from lerobot.policies.factory import get_policy_class

    import lerobot_eam  # noqa: F401

    policy_cls = get_policy_class("eam")
    a = policy_cls.from_pretrained(ckpt).eval()
    b = policy_cls.from_pretrained(ckpt).eval()
    assert isinstance(PreTrainedConfig.from_pretrained(ckpt), type(a.config))
    obs = {"observation.images.top_home": torch.rand(2, 3, 64, 64), "observation.state": torch.zeros(2, 5)}
    for _ in range(3):
        torch.testing.assert_close(a.select_action(obs), b.select_action(obs), rtol=0, atol=0)


def test_lerobot_eval_runs_the_env_and_logs_reach_and_overlays(trained):
    base, ckpt = trained
    out = base / "eval"
    _run([
        str(BIN / "lerobot-eval"), f"--policy.path={ckpt}", "--env.type=eam_panda", "--env.object=rect",
        "--eval.n_episodes=2", "--eval.batch_size=1", f"--output_dir={out}",
        f"--env.episode_log={out / 'episodes.jsonl'}", f"--policy.overlay_dir={out / 'overlays'}",
    ])
    info = json.loads((out / "eval_info.json").read_text())
    assert info["overall"]["n_episodes"] == 2
    recs = [json.loads(line) for line in (out / "episodes.jsonl").read_text().splitlines()]
    seeded = [r for r in recs if r["seed"] is not None]
    assert len(seeded) == 2 and all("is_reached" in r and "target_pose" in r for r in seeded)
    assert sorted((out / "overlays").glob("overlay_*.png")), "no overlay written"
    assert list((out / "videos").rglob("*.mp4")), "LeRobot's own videos are missing"


@pytest.mark.parametrize("backbone", ["unet", "c8", "d4"])
def test_shipped_train_configs_parse(backbone):
    from lerobot.configs.train import TrainPipelineConfig

    import lerobot_eam  # noqa: F401

    path = REPO_ROOT / "configs" / f"train_eam_{backbone}.json"
    cfg = draccus.parse(TrainPipelineConfig, config_path=str(path), args=[])
    assert cfg.policy.type == "eam"
    assert cfg.policy.backbone.lower() == backbone
    assert cfg.policy.push_to_hub is False and cfg.batch_size == 16
