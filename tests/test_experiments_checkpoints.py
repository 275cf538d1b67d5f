"""Learning curves from one training: models that evaluate an earlier checkpoint (``eval_step``) of a
training that saves every ``save_every`` steps share that training and evaluate the checkpoint
``lerobot-train`` wrote at that step; the final checkpoint stays the default."""

import json
from pathlib import Path

import pytest

from lerobot_eam.experiments import ConfigError, load_config, parse_config
from lerobot_eam.experiments.__main__ import main
from lerobot_eam.experiments.checkpoints import checkpoint_curves, checkpoint_groups
from lerobot_eam.experiments.plan import ExperimentPaths, Unit, unit_inputs
from lerobot_eam.experiments.report import write_report

REPO_ROOT = Path(__file__).resolve().parents[1]
RECT = {"object": "rect", "rotation": "none", "region": "full", "distractors": 0}


def curve_config(steps: int = 4) -> dict:
    """One tiny unet training of ``steps`` steps saved every 2, evaluated at step 2 and at the end."""
    model = {"policy": "eam", "args": {"backbone": "unet"}, "steps": steps, "batch_size": 4, "save_every": 2}
    return {
        "name": "curve", "title": "Curve", "thesis_section": "", "description": "plumbing test",
        "replicates": 1, "eval_episodes": 1, "eval_batch_size": 1,
        "datasets": [{"name": "rect2", "num_locations": 2, "env": dict(RECT)}],
        "models": [{"name": "at2", **model, "eval_step": 2}, {"name": "final", **model}],
        "tests": [{"name": "vertical", "env": {"rotation": "none"}}],
    }


@pytest.mark.parametrize("change, words", [
    ({"eval_step": 3}, ["eval_step 3 is not a saved checkpoint", "save_every"]),
    ({"eval_step": 5}, ["eval_step must be in [1, steps=4]"]),
    ({"save_every": 0}, ["save_every must be >= 1"]),
    ({"steps": None, "epochs": 2}, ["eval_step needs a steps budget"]),
])
def test_a_checkpoint_that_would_not_be_saved_is_a_config_error(change, words):
    data = curve_config()
    data["models"][0].update(change)
    if data["models"][0].get("steps") is None:
        del data["models"][0]["steps"]
    with pytest.raises(ConfigError) as e:
        parse_config(data)
    for w in words:
        assert w in str(e.value), str(e.value)


def test_the_curve_models_share_one_training_and_name_its_checkpoints(tmp_path):
    cfg = load_config(REPO_ROOT / "configs" / "experiments" / "act_convergence.json")
    paths = ExperimentPaths.of(cfg, tmp_path)
    plans = {m.name: unit_inputs(cfg, Unit("rect150", m.name, 0), paths) for m in cfg.models}
    assert len({p[1].name for p in plans.values()}) == 1  # one training
    assert len({p[2] for p in plans.values()}) == len(plans)  # one record key each
    train = plans["act_20k"][1]
    assert "--steps=20000" in train.cmd and "--save_freq=1000" in train.cmd
    assert train.checkpoint == train.train_dir / "checkpoints" / "last" / "pretrained_model"
    assert plans["act_at2k"][1].checkpoint == train.train_dir / "checkpoints" / "002000" / "pretrained_model"
    assert plans["act_at10k"][1].checkpoint.parent.name == "010000"
    assert "checkpoint at step 5000" in cfg.model("act_at5k").describe()


@pytest.mark.slow
def test_a_curve_run_trains_once_and_evaluates_each_checkpoint(tmp_path):
    cfg_path = tmp_path / "curve.json"
    cfg_path.write_text(json.dumps(curve_config()))
    out = tmp_path / "results"
    assert main(["run", str(cfg_path), "--out", str(out), "--no-progress"]) == 0
    runs = {p.stem: json.loads(p.read_text()) for p in (out / "curve" / "runs").glob("*.json")}
    at2, final = runs["rect2__at2__r0"]["model"], runs["rect2__final__r0"]["model"]
    assert at2["train_dir"] == final["train_dir"] and len(list((out / "_shared" / "train").glob("*.log"))) == 1
    assert at2["checkpoint"].endswith("checkpoints/000002/pretrained_model") and at2["eval_step"] == 2
    assert final["checkpoint"].endswith("checkpoints/last/pretrained_model") and final["eval_step"] is None
    assert Path(at2["checkpoint"]).resolve() != Path(final["checkpoint"]).resolve()
    for r in runs.values():
        assert r["tests"]["vertical"]["n"] == 1


def _run(model: str, replicate: int, success_pct: float) -> dict:
    return {"run_id": f"rect2__{model}__r{replicate}", "replicate": replicate, "wall_s": 1.0,
            "machine": {"cpu": "Test CPU", "cores": 2, "machine": "x86_64"},
            "dataset": {"name": "rect2"}, "model": {"name": model, "train_s": 1.0},
            "tests": {"vertical": {"n": 50, "is_reached_pct": success_pct, "is_success_pct": success_pct}}, "analysis": {}}


def test_the_report_plots_each_rate_against_the_evaluated_checkpoints_step(tmp_path):
    data = curve_config(steps=6)
    data["replicates"] = 2
    data["models"].insert(0, {**data["models"][0], "name": "at4", "eval_step": 4})
    data["models"].append({"name": "other", "policy": "eam", "args": {"backbone": "unet"}, "steps": 6, "batch_size": 8})
    cfg = parse_config(data)
    (group,) = checkpoint_groups(cfg)  # "other" trains on its own: no curve
    assert [m.name for m in group] == ["at2", "at4", "final"]
    exp = tmp_path / "curve"
    (exp / "runs").mkdir(parents=True)
    for model, rates in (("at2", (20.0, 40.0)), ("final", (90.0, 100.0)), ("other", (50.0, 50.0))):  # at4 not run yet
        for r, pct in enumerate(rates):
            (exp / "runs" / f"rect2__{model}__r{r}.json").write_text(json.dumps(_run(model, r, pct)))
    out = write_report(cfg, exp)
    (curve,) = checkpoint_curves(cfg, out["rows"], "is_success")
    assert [(step, s["mean"]) for step, s in curve["points"]] == [(2, 30.0), (6, 95.0)]
    assert curve["label"] == cfg.model("final").display
    assert exp / "checkpoints.png" in out["plots"] and (exp / "checkpoints.png").read_bytes()[:4] == b"\x89PNG"


def test_an_experiment_without_a_shared_training_has_no_checkpoint_plot(tmp_path):
    data = curve_config()
    data["models"][0]["save_every"] = None
    del data["models"][0]["eval_step"]
    cfg = parse_config(data)
    assert checkpoint_groups(cfg) == []
