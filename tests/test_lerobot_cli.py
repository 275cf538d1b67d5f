"""The LeRobot user path: lerobot-train --policy.type=eam (and --resume=true), lerobot-eval --env.type=eam_panda."""

import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import draccus
import pytest
import torch
from safetensors.torch import load_file

from datasets_gen.generate import GenerationConfig, generate
from lerobot_eam.envs.configuration import PandaGraspConfig

REPO_ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
REPO = "test/eam_cli"
TRAIN_STEPS, SAVE_FREQ = 30, 10


def _run(cmd, timeout=600):
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "MUJOCO_GL": "egl"}
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=env, cwd=REPO_ROOT)
    assert proc.returncode == 0, (proc.stdout[-3000:], proc.stderr[-3000:])
    return proc


def _logged_steps(proc: subprocess.CompletedProcess) -> list[str]:
    """The steps lerobot-train logged (every --log_freq steps)."""
    return re.findall(r"\bstep:(\w+) smpl:", proc.stdout + proc.stderr)


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """One lerobot-train run (unet: its CPU training is deterministic, which the resume test needs;
    C8's multi-threaded backward is not) with checkpoints at steps 10, 20 and 30."""
    base = tmp_path_factory.mktemp("cli")
    root = base / "hub" / "test" / "eam_cli"
    generate(GenerationConfig(repo_id=REPO, root=str(root), num_locations=2, env=PandaGraspConfig(object="rect")), progress=False)
    out = base / "train"
    proc = _run([
        str(BIN / "lerobot-train"), "--policy.type=eam", "--policy.backbone=unet", f"--dataset.repo_id={REPO}",
        f"--dataset.root={root}", "--policy.push_to_hub=false", "--policy.device=cpu", f"--steps={TRAIN_STEPS}",
        "--batch_size=2", "--num_workers=0", f"--save_freq={SAVE_FREQ}", f"--log_freq={SAVE_FREQ}", "--seed=7",
        f"--output_dir={out}", "--wandb.enable=false",
    ])
    return base, out, proc


@pytest.mark.slow
def test_lerobot_train_writes_a_loadable_eam_checkpoint(trained):
    _, train_out, _ = trained
    ckpt = train_out / "checkpoints" / "last" / "pretrained_model"
    for name in ("config.json", "model.safetensors", "train_config.json", "policy_preprocessor.json", "policy_postprocessor.json"):
        assert (ckpt / name).exists(), name
    cfg = json.loads((ckpt / "config.json").read_text())
    assert cfg["type"] == "eam" and cfg["backbone"] == "unet"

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


@pytest.mark.slow
def test_lerobot_eval_runs_the_env_and_logs_reach_and_overlays(trained):
    base, train_out, _ = trained
    ckpt = train_out / "checkpoints" / "last" / "pretrained_model"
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


@pytest.mark.slow
def test_a_resumed_training_ends_with_the_weights_of_an_uninterrupted_one(trained, tmp_path):
    _, whole, uninterrupted = trained
    parts = tmp_path / "parts"
    # What a kill between the checkpoints of steps 20 and 30 leaves of this run in its own dir: the
    # checkpoints up to step 20, `last` pointing at it, the saved config naming that dir.
    shutil.copytree(whole, parts, symlinks=True)
    shutil.rmtree(parts / "checkpoints" / f"{TRAIN_STEPS:06d}")
    (parts / "checkpoints" / "last").unlink()
    (parts / "checkpoints" / "last").symlink_to(f"{TRAIN_STEPS - SAVE_FREQ:06d}")
    stopped = parts / "checkpoints" / "last" / "pretrained_model" / "train_config.json"
    config = json.loads(stopped.read_text())
    assert config["steps"] == TRAIN_STEPS and Path(config["output_dir"]) == whole
    stopped.write_text(json.dumps({**config, "output_dir": str(parts)}, indent=4))
    # Resumed by LeRobot's own mechanism (the saved config, processors and training state) ...
    resumed = _run([str(BIN / "lerobot-train"), "--resume=true", f"--config_path={stopped}"])
    assert "Resuming data order" in resumed.stdout + resumed.stderr
    # ... it trained steps 21 to 30 only (one log line every 10 steps), the uninterrupted run all 30.
    assert _logged_steps(resumed) == ["30"] and _logged_steps(uninterrupted) == ["10", "20", "30"]

    final = {}
    for run in (whole, parts):
        ckpt = run / "checkpoints" / f"{TRAIN_STEPS:06d}"
        assert json.loads((ckpt / "training_state" / "training_step.json").read_text())["step"] == TRAIN_STEPS
        final[run.name] = load_file(ckpt / "pretrained_model" / "model.safetensors")
    assert final["train"].keys() == final["parts"].keys()
    for name, tensor in final["train"].items():
        assert tensor.equal(final["parts"][name]), f"{name} differs after resume"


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


def test_pick_place_rates_count_each_primitive_once_and_grasp_logs_have_none():
    from lerobot_eam.lerobot_cli import pick_place_metrics

    pyramid = [  # 3 primitives: all lifted, 2 of 3 slots filled at best; a re-pick after a drop counts once
        {"task": "pyramid", "picks_lifted": 4, "max_places_ok": 2},
        {"task": "pyramid", "picks_lifted": 1, "max_places_ok": 0},
    ]
    rates = pick_place_metrics(pyramid)
    assert rates["picks_lifted_pct"] == pytest.approx(100 * (1 + 1 / 3) / 2)
    assert rates["places_ok_pct"] == pytest.approx(100 * (2 / 3 + 0) / 2)
    assert rates["place_error_mm"] == [] == rates["place_yaw_error_deg"]  # logs from before place errors
    assert pick_place_metrics([{"task": "grasp", "is_success": True}]) == {}
    assert pick_place_metrics([{"is_success": True}]) == {}  # logs from before tasks existed


def test_place_errors_list_every_released_primitive_in_order_and_skip_the_unreleased():
    from lerobot_eam.lerobot_cli import pick_place_metrics

    released = {"lifted": True, "places_ok": 1, "place_error_mm": 3.5, "place_yaw_error_deg": 2.0}
    stacks = [{"task": "stack", "picks_lifted": 1, "max_places_ok": 1, "primitives": [released, {"lifted": False, "places_ok": 0}]},
              {"task": "stack", "picks_lifted": 0, "max_places_ok": 0, "primitives": [{"lifted": False, "places_ok": 0}]},
              {"task": "stack", "picks_lifted": 1, "max_places_ok": 0,
               "primitives": [{**released, "places_ok": 0, "place_error_mm": 40.0, "place_yaw_error_deg": 12.0}]}]
    m = pick_place_metrics(stacks)
    assert m["place_error_mm"] == [3.5, 40.0] and m["place_yaw_error_deg"] == [2.0, 12.0]
