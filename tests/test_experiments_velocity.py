"""The experiment runner's velocity-baseline plumbing: velocity datasets, cnn_lstm models with epoch
budgets, per-dataset tests, the thesis' chapter 6 metrics in tables, loss curves; and the cache
names of the configs from before them."""

import copy
import json
from pathlib import Path

import pytest

from lerobot_eam.experiments import ConfigError, load_config, parse_config
from lerobot_eam.experiments.curves import curve_summary, read_loss_curve
from lerobot_eam.experiments.plan import ExperimentPaths, Unit, generation_config, train_plan, unit_inputs
from lerobot_eam.experiments.report import write_report
from lerobot_eam.experiments.specs import VELOCITY_EVAL_ENV
from lerobot_eam.experiments.stages import eval_env

REPO_ROOT = Path(__file__).resolve().parents[1]
CONFIGS = REPO_ROOT / "configs" / "experiments"
CUBE = {"object": "cube", "rotation": "none", "region": "full", "distractors": 0}


def velocity_config(name: str = "vel") -> dict:
    """Two velocity datasets (full, left half), a cnn_lstm with an epoch budget and an EAM model; the
    right-half test evaluates only the left-half models."""
    return {
        "name": name, "title": "Vel", "thesis_section": "6", "description": "plumbing test",
        "replicates": 1, "eval_episodes": 50,
        "datasets": [
            {"name": "full", "num_locations": 2, "grasps_per_location": 3, "expert": "velocity", "env": dict(CUBE)},
            {"name": "left", "num_locations": 2, "grasps_per_location": 3, "expert": "velocity", "env": {**CUBE, "region": "left"}},
        ],
        "models": [
            {"name": "C8", "policy": "cnn_lstm", "args": {"encoder": "C8"}, "epochs": 20, "batch_size": 32},
            {"name": "eam", "policy": "eam", "args": {"backbone": "unet"}, "steps": 3, "batch_size": 4},
        ],
        "tests": [
            {"name": "same", "env": {}, "datasets": ["full"]},
            {"name": "right", "env": {"region": "right"}, "datasets": ["left"]},
        ],
        "thesis": [
            {"dataset": "left", "model": "C8", "test": "right", "metric": "is_thesis_success", "value": 2.5, "source": "thesis Table 6.3"},
            {"dataset": "full", "model": "C8", "test": "same", "metric": "stopping_accuracy", "value": 83.0, "source": "thesis Table 6.1"},
        ],
    }


# Cache names (dataset dir, training dir) and run keys of cells of the configs shipped before the
# velocity fields, computed before those fields existed: finished runs and caches stay valid.
PINNED = [
    ("sample_sizes", Unit("rect75", "C8", 0),
     ("rect_n75_s0_0890f36a50", "eam-C8_rect_n75_s0_0890f36a50_t1000_ddc15d200f", "c15be99293")),
    ("vs_act", Unit("rect150", "act", 1),
     ("rect_n150_s1_15758af3a4", "act_rect_n150_s1_15758af3a4_t1001_6f7341596f", "ba13a689bb")),
    ("translation", Unit("cube_lower20", "D4", 0),
     ("cube_n75_s0_43b786755e", "eam-D4_cube_n75_s0_43b786755e_t1000_4758bd56bb", "be77da919a")),
]


@pytest.mark.parametrize("name, unit, expected", PINNED, ids=[p[0] for p in PINNED])
def test_the_cache_names_of_earlier_configs_did_not_change(tmp_path, name, unit, expected):
    cfg = load_config(CONFIGS / f"{name}.json")
    gen, plan, key = unit_inputs(cfg, unit, ExperimentPaths.of(cfg, tmp_path))
    assert (Path(gen.root).name, plan.name, key) == expected


def test_a_velocity_dataset_is_generated_by_the_velocity_expert_in_its_env(tmp_path):
    cfg = parse_config(velocity_config())
    paths = ExperimentPaths.of(cfg, tmp_path)
    gen = generation_config(cfg.dataset("full"), 0, paths)
    assert gen.expert == "velocity" and gen.num_episodes == 6
    assert gen.env.start_pose == "random" and gen.env.wrist_camera and not gen.env.live_camera
    assert Path(gen.root).name.startswith("velocity-cube_n2x3_s0_")
    # The same placements by the grasp expert are another dataset; the default expert keeps the old name.
    data = velocity_config()
    data["datasets"][0]["expert"] = "grasp"
    grasp = generation_config(parse_config(data).dataset("full"), 0, paths)
    del data["datasets"][0]["expert"]
    assert Path(grasp.root).name == Path(generation_config(parse_config(data).dataset("full"), 0, paths).root).name
    assert Path(grasp.root).name != Path(gen.root).name and Path(grasp.root).name.startswith("cube_n2x3_s0_")
    # EAM's label is the grasp expert's action frames: on a velocity row it trains on those of the same placements.
    eam = unit_inputs(cfg, Unit("full", "eam", 0), paths)[0]
    assert eam.expert == "grasp" and (eam.seed, eam.num_locations, eam.grasps_per_location) == (0, 2, 3)
    assert eam.root == grasp.root and unit_inputs(cfg, Unit("full", "C8", 0), paths)[0].root == gen.root


def test_an_epoch_budget_becomes_steps_once_the_dataset_exists(tmp_path, monkeypatch):
    cfg = parse_config(velocity_config())
    paths = ExperimentPaths.of(cfg, tmp_path)
    model, gen = cfg.model("C8"), generation_config(cfg.dataset("full"), 0, paths)
    before = train_plan(model, gen, 0, paths)
    assert before.cmd == ()  # nothing to run before the frames are counted
    (Path(gen.root) / "meta").mkdir(parents=True)
    (Path(gen.root) / "meta" / "info.json").write_text(json.dumps({"total_frames": 3200}))
    monkeypatch.setattr("lerobot_eam.experiments.plan.dataset_complete", lambda g: True)
    after = train_plan(model, gen, 0, paths)
    assert after.name == before.name  # the cache key holds the epochs, not the derived steps
    assert "--steps=2000" in after.cmd and "--batch_size=32" in after.cmd  # ceil(3200 * 20 / 32)
    assert "--policy.type=cnn_lstm" in after.cmd and "--policy.encoder=C8" in after.cmd


@pytest.mark.parametrize(
    "mutate, words",
    [
        (lambda c: c["models"][0].update(steps=100), ["exactly one of steps and epochs"]),
        (lambda c: c["models"][0].pop("epochs"), ["exactly one of steps and epochs"]),
        (lambda c: c["models"][0]["args"].update(encoder="C7x"), ["args.encoder", "C7x"]),
        (lambda c: c["datasets"][0].update(expert="teleop"), ["expert", "'teleop'"]),
        (lambda c: c["tests"][1].update(datasets=["middle"]), ["'right'", "middle"]),
        (lambda c: c["tests"][0].update(datasets=["left"]), ["['full']", "no test"]),
        (lambda c: c["thesis"][0].update(metric="accuracy"), ["metric", "is_thesis_success"]),
        (lambda c: c.update(timing={"episodes": 2}), ["timing", "latency"]),
    ],
)
def test_bad_velocity_fields_are_errors_that_say_what_is_wrong(mutate, words):
    data = velocity_config()
    mutate(data)
    with pytest.raises(ConfigError) as e:
        parse_config(data, "vel.json")
    for w in words:
        assert w in str(e.value), (w, str(e.value))


def test_a_cnn_lstm_is_evaluated_from_a_random_start_with_its_wrist_camera_eam_from_home(tmp_path):
    cfg = parse_config(velocity_config())
    env = cfg.test_env("left", "right")
    vel = eval_env(cfg.model("C8"), env, tmp_path)
    assert (vel.start_pose, vel.wrist_camera, vel.episode_length) == ("random", True, 150) and vel.region == "right"
    assert all(getattr(vel, k) == v for k, v in VELOCITY_EVAL_ENV.items())
    home = eval_env(cfg.model("eam"), env, tmp_path)  # no checkpoint config: the home-image default
    assert (home.start_pose, home.episode_length, home.live_camera) == ("home", 45, False) and home.region == "right"


def test_a_test_restricted_to_some_datasets_evaluates_only_their_models(tmp_path):
    cfg = parse_config(velocity_config())
    assert [t.name for t in cfg.tests_for("left")] == ["right"]
    paths = ExperimentPaths.of(cfg, tmp_path)
    key = unit_inputs(cfg, Unit("left", "C8", 0), paths)[2]
    widened = copy.deepcopy(velocity_config())
    widened["tests"][0]["datasets"] = ["full", "left"]
    assert unit_inputs(parse_config(widened), Unit("left", "C8", 0), paths)[2] != key  # another test set, another run


def _velocity_run(dataset: str, model: str, test: str, thesis_pct: float, stop_acc: float | None, lifted: float) -> dict:
    return {
        "run_id": f"{dataset}__{model}__r0", "replicate": 0, "wall_s": 10.0,
        "machine": {"node": "testnode", "cores": 2, "machine": "x86_64"},
        "dataset": {"name": dataset}, "model": {"name": model, "train_s": 50.0},
        "tests": {test: {"n": 50, "is_reached_pct": 0.0, "is_success_pct": lifted, "eval_s": 5.0,
                         "is_thesis_success_pct": thesis_pct, "stopping_accuracy": stop_acc}},
        "analysis": {"latency": {"median_call_ms": 4.25}},
    }


def test_tables_show_the_thesis_success_and_stopping_accuracy_beside_the_thesis(tmp_path):
    cfg = parse_config(velocity_config())
    exp = tmp_path / "vel"
    (exp / "runs").mkdir(parents=True)
    for run in (_velocity_run("left", "C8", "right", 4.0, 0.5, 2.0), _velocity_run("full", "C8", "same", 80.0, 0.9, 60.0),
                _velocity_run("left", "eam", "right", 96.0, 1.0, 94.0)):
        (exp / "runs" / f"{run['run_id']}.json").write_text(json.dumps(run))
    out = write_report(cfg, exp)
    assert {(r["dataset"], r["test"]) for r in out["rows"]} == {("full", "same"), ("left", "right")}  # no unplanned cells
    table = out["table"].read_text()
    header = next(line for line in table.splitlines() if line.startswith("| training data"))
    assert "is_thesis_success %" in header and "stopping accuracy %" in header and "select_action ms" in header
    left_c8 = next(line for line in table.splitlines() if line.startswith("| left | C8 | right |"))
    assert "| 4.0 | 2.5 | 50.0 | – |" in left_c8  # ours beside the thesis' Table 6.3; no thesis stopping figure there
    full_c8 = next(line for line in table.splitlines() if line.startswith("| full | C8 | same |"))
    assert "| 80.0 | – | 90.0 | 83 |" in full_c8 and "4.25" in full_c8
    assert "**1 replicate(s) per cell, not the thesis' 4**" in table
    assert (exp / "is_thesis_success.png").stat().st_size > 0 and (exp / "stopping_accuracy.png").stat().st_size > 0


def test_tables_without_a_velocity_policy_keep_their_columns(tmp_path):
    data = velocity_config("eam_only")
    data["models"] = [data["models"][1]]
    data["thesis"] = []
    data["replicates"] = 4
    cfg = parse_config(data)
    exp = tmp_path / "eam_only"
    (exp / "runs").mkdir(parents=True)
    run = _velocity_run("left", "eam", "right", 96.0, 1.0, 94.0)  # the env logs the thesis metrics for every policy
    (exp / "runs" / "left__eam__r0.json").write_text(json.dumps(run))
    table = write_report(cfg, exp)["table"].read_text()
    assert "is_thesis_success" not in table and "stopping accuracy" not in table and "not the thesis' 4" not in table


TRAIN_LOG = "".join(
    f"Training:  {i}%|x| {i}/40 [00:01<00:01]\rINFO 2026-12-16 ot_train.py:641 step:{s} smpl:{s * 8} ep:1 epch:0.10 "
    f"loss:{loss} grdn:0.5 lr:1.0e-04\n"
    for i, (s, loss) in enumerate([("500", 1.0), ("1K", 0.5), ("2K", 0.25), ("2K", 0.125), ("2K", 0.0625), ("3K", 0.03125)])
)


def test_the_loss_curve_is_read_per_logged_step_and_says_whether_it_still_falls(tmp_path):
    log = tmp_path / "train.log"
    log.write_text(TRAIN_LOG)
    curve = read_loss_curve(log, log_freq=500)
    assert curve == [[500.0, 1.0], [1000.0, 0.5], [1500.0, 0.25], [2000.0, 0.125], [2500.0, 0.0625], [3000.0, 0.03125]]
    falling = curve_summary(curve)
    assert falling["steps"] == 3000 and falling["end"] == 0.03125 and falling["still_falling"]
    assert falling["last_fifth_change_pct"] == pytest.approx(-75.0)  # 0.03125 against 0.125 (step 2000)
    flat = curve_summary([[100.0 * i, 0.2] for i in range(1, 21)])
    assert not flat["still_falling"] and flat["last_fifth_change_pct"] == 0.0
    assert read_loss_curve(tmp_path / "missing.log", 100) == []


def test_a_loss_curve_config_reports_where_each_curve_is_cut_off(tmp_path):
    data = velocity_config("conv")
    data["loss_curve"] = True
    cfg = parse_config(data)
    exp = tmp_path / "conv"
    (exp / "runs").mkdir(parents=True)
    run = _velocity_run("full", "C8", "same", 80.0, 0.9, 60.0)
    run["model"]["loss_curve"] = [[100.0 * i, 1.0 / i] for i in range(1, 21)]
    (exp / "runs" / "full__C8__r0.json").write_text(json.dumps(run))
    out = write_report(cfg, exp)
    assert (exp / "loss_curve.png").stat().st_size > 0
    row = next(line for line in out["table"].read_text().splitlines() if line.startswith("| full / C8 r0 |"))
    assert "| 2000 |" in row and "still falling" in row


def test_a_centred_grasp_dataset_is_its_own_cache_entry_and_the_default_keeps_the_old_name(tmp_path):
    cfg = load_config(CONFIGS / "height.json")
    paths = ExperimentPaths.of(cfg, tmp_path)
    spread, centred = generation_config(cfg.dataset("hrand75"), 0, paths), generation_config(cfg.dataset("hrand75c"), 0, paths)
    assert Path(spread.root).name == "rect_n75_s0_62a0510734"  # the name before the field existed
    assert (spread.grasp_fraction, centred.grasp_fraction) == (0.5, 0.0)
    assert Path(centred.root).name != Path(spread.root).name and (centred.env, centred.seed) == (spread.env, spread.seed)
    data = velocity_config()
    data["datasets"][0]["grasp_fraction"] = -0.1
    with pytest.raises(ConfigError, match=r"grasp_fraction must be in \[0, 1\]"):
        parse_config(data)
