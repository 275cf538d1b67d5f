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
    # The policy's schedule always closes the gripper, so both yaw errors are measured, in [0, 90] deg.
    assert all(0.0 <= r[k] <= 90.0 for r in seeded for k in ("yaw_error_deg", "cmd_yaw_error_deg"))
    assert sorted((out / "overlays").glob("overlay_*.png")), "no overlay written"
    from lerobot_eam.lerobot_cli import compose_overlays

    env = PandaGraspConfig(object="rect")
    (redrawn,) = compose_overlays(out, seeded, env.workspace, count=1, object_half_size_m=env.object_half_size_m)
    assert redrawn.read_bytes()[:4] == b"\x89PNG"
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


# ---------------------------------------------------------------------------------------------
# lerobot_eam.lerobot_cli: command lines and metrics (no subprocess)
# ---------------------------------------------------------------------------------------------
def test_eval_flags_name_the_condition_and_every_non_default_env_field():
    from lerobot_eam.lerobot_cli import env_cli_args, env_fields

    env = PandaGraspConfig(object="rect", distractors=2, live_camera=False)
    assert env_fields(env) == {"object": "rect", "rotation": "none", "region": "full", "distractors": 2,
                               "live_camera": False}
    assert env_cli_args(env) == ["--env.object=rect", "--env.rotation=none", "--env.region=full",
                                 "--env.distractors=2", "--env.live_camera=false"]
    # The flags lerobot-eval gets build the same env again.
    from lerobot_eam.envs.lerobot_env import EamPandaEnvConfig

    parsed = draccus.parse(EamPandaEnvConfig, args=[a.replace("--env.", "--") for a in env_cli_args(env)])
    assert {k: getattr(parsed, k) for k in env_fields(env)} == env_fields(env)


def test_eval_metrics_count_the_logged_episodes_of_the_evaluated_seeds(tmp_path):
    from lerobot_eam.lerobot_cli import eval_metrics, evaluated_episodes

    (tmp_path / "eval_info.json").write_text(json.dumps({"overall": {"pc_success": 50.0, "eval_s": 3.0}}))
    records = [
        {"seed": 1000, "is_reached": True, "is_success": True, "is_aimed": True},
        {"seed": 1001, "is_reached": True, "is_success": False, "is_aimed": False},
        {"seed": 1002, "is_reached": False, "is_success": False, "is_aimed": True},  # past n: another batch's
        {"seed": None, "is_reached": True, "is_success": True, "is_aimed": True},  # auto-reset leftover
    ]
    (tmp_path / "episodes.jsonl").write_text("".join(json.dumps(r) + "\n" for r in records))
    m = eval_metrics(tmp_path, evaluated_episodes(tmp_path, seed=1000, n_episodes=2))
    assert (m["n"], m["reached"], m["lifted"], m["aimed"]) == (2, 2, 1, 1)
    assert (m["is_reached_pct"], m["is_success_pct"], m["is_aimed_pct"], m["seeds"]) == (100.0, 50.0, 50.0, [1000, 1001])
    assert m["pc_success_lerobot"] == 50.0
    with pytest.raises(RuntimeError, match="expected 4"):
        evaluated_episodes(tmp_path, seed=1000, n_episodes=4)
    assert m["yaw_error_deg"] is None and m["median_yaw_error_deg"] is None  # a log from before yaw errors


def test_eval_metrics_report_the_yaw_errors_per_episode_and_their_medians(tmp_path):
    from lerobot_eam.lerobot_cli import eval_metrics

    (tmp_path / "eval_info.json").write_text(json.dumps({"overall": {"pc_success": 50.0, "eval_s": 3.0}}))
    flags = {"is_reached": True, "is_success": True, "is_aimed": True}
    episodes = [
        {"seed": 1000, **flags, "yaw_error_deg": 4.0, "cmd_yaw_error_deg": 1.0},
        {"seed": 1001, **flags, "yaw_error_deg": 30.0, "cmd_yaw_error_deg": 2.0},
        {"seed": 1002, **flags, "yaw_error_deg": 6.0, "cmd_yaw_error_deg": 9.0},
        {"seed": 1003, **flags, "yaw_error_deg": None, "cmd_yaw_error_deg": None},  # never closed
    ]
    m = eval_metrics(tmp_path, episodes)
    assert m["yaw_error_deg"] == [4.0, 30.0, 6.0, None] and m["cmd_yaw_error_deg"] == [1.0, 2.0, 9.0, None]
    assert (m["median_yaw_error_deg"], m["median_cmd_yaw_error_deg"]) == (6.0, 2.0)
