"""The experiment plumbing (python -m lerobot_eam.experiments): configs, resumable runs, aggregation."""

import copy
import json
import shutil
from pathlib import Path

import pytest
import torch

from lerobot_eam.experiments import ConfigError, load_config, parse_config
from lerobot_eam.experiments.__main__ import main
from lerobot_eam.experiments.analysis import equivariance_scores, outside_colour
from lerobot_eam.experiments.archive import restore_records
from lerobot_eam.experiments.curves import cut_log_at_step, read_loss_curve, trained_s_before
from lerobot_eam.experiments.errors import error_samples, pooled_errors
from lerobot_eam.experiments.plan import ExperimentPaths, plan_units
from lerobot_eam.experiments.report import current_invocations, run_compute_s, runs_compute_s, write_report
from lerobot_eam.experiments.runner import _write_invocation
from lerobot_eam.experiments.store import merge_invocations, read_json, write_json
from lerobot_eam.experiments.tables import (
    METRIC_LABELS,
    grasp_error_mm,
    load_runs,
    summarize,
)
from lerobot_eam.lerobot_cli import HEIGHT_ERROR_KEYS

REPO_ROOT = Path(__file__).resolve().parents[1]
CONFIGS = sorted((REPO_ROOT / "configs" / "experiments").glob("*.json"))
RECT = {"object": "rect", "rotation": "none", "region": "full", "distractors": 0}


def tiny_config(name: str = "tiny") -> dict:
    """The smallest real experiment: 2 locations, 3 training steps, 1 test episode, 2 replicates."""
    return {
        "name": name,
        "title": "Tiny",
        "thesis_section": "test",
        "description": "plumbing test",
        "replicates": 2,
        "eval_episodes": 1,
        "eval_batch_size": 1,
        "datasets": [{"name": "rect2", "num_locations": 2, "env": dict(RECT)}],
        "models": [{"name": "unet", "policy": "eam", "args": {"backbone": "unet"}, "steps": 3, "batch_size": 4}],
        "tests": [{"name": "vertical", "env": {"rotation": "none"}}],
        "thesis": [{"dataset": "rect2", "model": "unet", "test": "vertical", "value": 97.0, "source": "thesis Table 8.1"}],
    }


# ---------------------------------------------------------------------------------------------
# config parsing
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("path", CONFIGS, ids=[p.stem for p in CONFIGS])
def test_shipped_configs_parse_and_follow_the_thesis_protocol(path):
    cfg = load_config(path)
    assert cfg.name == path.stem  # results/<name>/ matches the file name
    assert cfg.eval_episodes == 50
    # Fewer replicates than the thesis' 4 only where the config's notes or reduced protocol give the reason (the cost).
    assert cfg.replicates == 4 or any(f"{cfg.replicates} replicate" in n for n in cfg.notes + cfg.reduced_protocol)
    quick = cfg.for_quick()
    assert quick.results_name == f"{cfg.name}_quick" and quick.replicates == 1
    assert all(d.num_locations <= 3 for d in quick.datasets) and all(m.steps <= 10 for m in quick.models)


def test_the_five_experiments_are_shipped():
    assert {p.stem for p in CONFIGS} >= {"sample_sizes", "translation", "rotation", "distractors", "vs_act"}


def test_translation_config_carries_the_thesis_table_8_1():
    cfg = load_config(REPO_ROOT / "configs" / "experiments" / "translation.json")
    got = {(r.dataset, r.model): r.value for r in cfg.thesis}
    assert got == {("cube_lower20", "unet"): 97.0, ("rect_lower20", "unet"): 92.0,
                   ("cube_lower20", "D4"): 96.5, ("rect_lower20", "D4"): 90.0}
    assert all(cfg.dataset(d).env.region == "lower20" for d, _ in got)


def test_act_config_is_offline_and_reduced():
    act = load_config(REPO_ROOT / "configs" / "experiments" / "vs_act.json").model("act")
    assert act.policy == "act" and act.args["pretrained_backbone_weights"] is None
    assert act.args["chunk_size"] == act.args["n_action_steps"] == 20


@pytest.mark.parametrize(
    "mutate, where",
    [
        (lambda c: c.update(replicatez=4), "top level"),
        (lambda c: c["models"][0].update(stepz=3), "models[0]"),
        (lambda c: c["datasets"][0]["env"].update(colour="red"), "datasets[0]"),
        (lambda c: c["tests"][0]["env"].update(episode_log="x.jsonl"), "tests[0]"),
    ],
)
def test_unknown_keys_are_errors_that_name_the_key_and_its_place(mutate, where):
    data = tiny_config()
    mutate(data)
    with pytest.raises(ConfigError) as e:
        parse_config(data, "tiny.json")
    msg = str(e.value)
    assert msg.startswith("tiny.json: ") and where in msg
    assert any(k in msg for k in ("replicatez", "stepz", "colour", "episode_log"))


@pytest.mark.parametrize(
    "mutate, words",
    [
        (lambda c: c["tests"][0]["env"].update(rotation="45"), ["rotation", "'45'"]),
        (lambda c: c.update(replicates=0), ["replicates", ">= 1"]),
        (lambda c: c["models"][0].update(steps="400"), ["models[0].steps", "integer"]),
        (lambda c: c["models"][0]["args"].update(backbone="C7x"), ["backbone"]),
        (lambda c: c["thesis"][0].update(model="D4"), ["thesis[0].model", "'D4'"]),
        (lambda c: c["models"].append({"name": "act", "policy": "act", "steps": 3}), ["pretrained_backbone_weights"]),
        (lambda c: c["datasets"][0].update(num_locations=0), ["datasets[0]", "num_locations"]),
    ],
)
def test_bad_values_are_errors_that_say_what_is_wrong(mutate, words):
    data = tiny_config()
    mutate(data)
    with pytest.raises(ConfigError) as e:
        parse_config(data, "tiny.json")
    for w in words:
        assert w in str(e.value), (w, str(e.value))


def test_the_training_cache_key_names_the_network_the_default_antialias_setting_builds(tmp_path):
    from lerobot_eam.experiments.plan import Unit, unit_inputs

    data = tiny_config()
    base = {"policy": "eam", "steps": 3, "batch_size": 4}
    data["models"] = [{**base, "name": n, "args": a} for n, a in [
        ("c8", {"backbone": "C8"}), ("c8_aa", {"backbone": "C8", "antialias": True}),
        ("c8_max", {"backbone": "C8", "antialias": False}),
        ("d4", {"backbone": "D4"}), ("d4_max", {"backbone": "D4", "antialias": False})]]
    data["thesis"] = []
    cfg = parse_config(data, "tiny.json")
    paths = ExperimentPaths.of(cfg, tmp_path)
    name = {m.name: unit_inputs(cfg, Unit("rect2", m.name, 0), paths)[1].name.rsplit("_", 1)[1] for m in cfg.models}
    # C8 is anti-aliased by default; pinning antialias=false names the max-pool network of older caches.
    assert name["c8"] == name["c8_aa"] != name["c8_max"]
    assert name["d4"] == name["d4_max"]  # D4 never defaulted to anti-aliasing


def test_cli_reports_a_bad_config_with_exit_status_2(tmp_path, capsys):
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({**tiny_config(), "stepz": 1}))
    assert main(["run", str(bad), "--out", str(tmp_path / "results")]) == 2
    assert "stepz" in capsys.readouterr().err
    assert not (tmp_path / "results").exists()  # nothing ran


# ---------------------------------------------------------------------------------------------
# a real tiny experiment, as a user runs it: the first replicate, then all of it, then again
# ---------------------------------------------------------------------------------------------
STALE_KEYS = ("yaw_error_deg", "cmd_yaw_error_deg")  # absent from evaluation logs made before the yaw errors


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    """One experiment story shared by the tests below (each training and evaluation is a CLI run):
    the first replicate alone, published as incomplete; its evaluation log then made stale (from
    before the yaw errors) and its run JSON removed; then the whole experiment on 2 jobs."""
    base = tmp_path_factory.mktemp("exp")
    cfg_path = base / "tiny.json"
    cfg_path.write_text(json.dumps(tiny_config()))
    out = base / "results"
    runs = out / "tiny" / "runs"
    partial_rc = main(["run", str(cfg_path), "--replicates", "1", "--datasets", "rect2", "--out", str(out), "--no-progress"])
    partial_runs = sorted(p.name for p in runs.glob("*.json"))
    partial_md = base / "partial" / "RESULTS.md"
    partial_md.parent.mkdir()
    partial_publish_rc = main(["publish", str(cfg_path), "--out", str(out), "--results-md", str(partial_md),
                               "--docs", str(base / "partial" / "docs")])

    r0 = runs / "rect2__unet__r0.json"
    assert partial_rc == 0 and r0.exists(), "the first replicate's run failed: the story below needs it"
    log = Path(json.loads(r0.read_text())["tests"]["vertical"]["eval_dir"]) / "episodes.jsonl"
    records = [json.loads(line) for line in log.read_text().splitlines()]
    log.write_text("".join(json.dumps({k: v for k, v in r.items() if k not in STALE_KEYS}) + "\n" for r in records))
    r0.unlink()  # the run must be re-made; its checkpoint is reused, its stale evaluation is not

    rc = main(["run", str(cfg_path), "--jobs", "2", "--out", str(out), "--no-progress"])
    partial = {"rc": partial_rc, "runs": partial_runs, "publish_rc": partial_publish_rc, "results_md": partial_md.read_text(),
               "stale_log": log, "stale_records": len(records)}
    return cfg_path, out, rc, partial


@pytest.mark.slow
def test_a_run_writes_one_json_per_replicate_with_metrics_wall_times_and_paths(tiny_run):
    _, out, rc, _ = tiny_run
    assert rc == 0
    runs = {p.stem: json.loads(p.read_text()) for p in (out / "tiny" / "runs").glob("*.json")}
    assert set(runs) == {"rect2__unet__r0", "rect2__unet__r1"}
    for r in runs.values():
        ev = r["tests"]["vertical"]
        assert ev["n"] == 1 and 0 <= ev["is_reached_pct"] <= 100 and 0 <= ev["is_success_pct"] <= 100
        assert 0 <= ev["is_aimed_pct"] <= 100
        assert r["wall_s"] > 0 and r["model"]["train_s"] > 0 and ev["eval_s"] > 0
        # the final checkpoint, never a selected one
        assert r["model"]["checkpoint"].endswith("checkpoints/last/pretrained_model")
        assert Path(r["model"]["checkpoint"], "model.safetensors").exists()
        assert Path(r["dataset"]["root"]).is_dir() and r["dataset"]["episodes"] == 2
        assert r["threads"] == "1"  # 2 jobs on 2 cores: one thread each (and OMP_NUM_THREADS=1 caps it anyway)


@pytest.mark.slow
def test_replicates_have_their_own_dataset_training_and_eval_seeds(tiny_run):
    _, out, _, _ = tiny_run
    r0, r1 = (json.loads((out / "tiny" / "runs" / f"rect2__unet__r{k}.json").read_text()) for k in (0, 1))
    assert r0["dataset"]["seed"] != r1["dataset"]["seed"] and r0["dataset"]["root"] != r1["dataset"]["root"]
    assert r0["model"]["seed"] != r1["model"]["seed"]
    assert r0["tests"]["vertical"]["seeds"] != r1["tests"]["vertical"]["seeds"]
    # EAM reads only the home image, so its evaluation env renders no live frames.
    assert r0["tests"]["vertical"]["env"] == {**RECT, "rotation": "none", "live_camera": False}


@pytest.mark.slow
def test_a_rerun_skips_every_finished_run(tiny_run, capsys):
    cfg_path, out, _, _ = tiny_run
    runs = sorted((out / "tiny" / "runs").glob("*.json"))
    mtimes = [p.stat().st_mtime_ns for p in runs]
    evals = sorted(out.glob("_shared*/eval/*/eval_info.json"))
    assert len(evals) == 2 * 1  # 2 runs x 1 test, each evaluated once
    eval_mtimes = [p.stat().st_mtime_ns for p in evals]
    capsys.readouterr()
    assert main(["run", str(cfg_path), "--out", str(out), "--no-progress"]) == 0
    text = capsys.readouterr().out
    assert "2 runs, 0 to run, 2 finished (skipped)" in text and "ran 0, skipped 2, failed 0" in text
    assert [p.stat().st_mtime_ns for p in runs] == mtimes
    assert [p.stat().st_mtime_ns for p in evals] == eval_mtimes
    manifest = json.loads((out / "tiny" / "manifest.json").read_text())
    # One entry per invocation, kept up to date: the first replicate, the rest with it re-made, this rerun.
    assert [len(i["ran"]) for i in manifest["invocations"]] == [1, 2, 0]
    assert manifest["invocations"][0]["wall_s"] > 0


@pytest.mark.slow
def test_a_run_reports_table_plots_and_a_results_section(tiny_run):
    _, out, _, _ = tiny_run
    exp = out / "tiny"
    table = (exp / "table.md").read_text()
    row = next(line for line in table.splitlines() if line.startswith("| rect2 | unet | vertical |"))
    assert "| 97 |" in row  # the thesis number beside ours
    assert (exp / "reached.png").read_bytes()[:4] == b"\x89PNG"
    section = (exp / "results_section.md").read_text()
    assert "python -m lerobot_eam.experiments run" in section and "2-core " in section
    assert "![reached](" in section and "Wall time:" in section


@pytest.mark.slow
def test_report_reaggregates_without_running_anything(tiny_run, capsys):
    cfg_path, out, _, _ = tiny_run
    before = sorted(p.stat().st_mtime_ns for p in (out / "tiny" / "runs").glob("*.json"))
    assert main(["report", str(cfg_path), "--out", str(out)]) == 0
    assert "2 run JSON(s)" in capsys.readouterr().out
    assert sorted(p.stat().st_mtime_ns for p in (out / "tiny" / "runs").glob("*.json")) == before


@pytest.mark.slow
def test_an_evaluation_logged_before_a_metric_existed_is_redone(tiny_run):
    _, out, _, partial = tiny_run
    # The fixture stripped the yaw errors from the first replicate's log (its is_reached / is_aimed
    # predate the yaw condition too) and removed its run JSON before the whole experiment ran.
    assert partial["stale_records"] >= 1
    records = [json.loads(line) for line in partial["stale_log"].read_text().splitlines()]
    assert all(set(STALE_KEYS) <= set(r) for r in records)
    run = json.loads((out / "tiny" / "runs" / "rect2__unet__r0.json").read_text())
    assert run["model"]["reused"] is True  # the checkpoint is kept ...
    evaluation = run["tests"]["vertical"]
    assert evaluation["reused"] is False  # ... the stale evaluation is redone
    assert evaluation["is_aimed_pct"] is not None and evaluation["median_yaw_error_deg"] is not None


@pytest.mark.slow
def test_publish_puts_the_section_and_its_plots_into_results_md_once(tiny_run, tmp_path, capsys):
    cfg_path, out, _, _ = tiny_run
    md, docs = tmp_path / "RESULTS.md", tmp_path / "docs" / "results"
    md.write_text("# Results\n\nkept text\n")
    args = ["publish", str(cfg_path), "--out", str(out), "--results-md", str(md), "--docs", str(docs)]
    assert main(args) == 0 and main(args) == 0  # a second publish replaces the first
    text = md.read_text()
    assert text.startswith("# Results\n\nkept text\n")
    assert text.count("<!-- experiment:tiny -->") == 1 and text.count("### Tiny (thesis test)") == 1
    assert "![reached](docs/results/tiny/reached.png)" in text  # linked to the committed copy, not results/
    assert (docs / "tiny" / "reached.png").read_bytes()[:4] == b"\x89PNG"
    assert "Incomplete" not in text  # both planned runs finished


@pytest.mark.slow
def test_published_records_let_a_fresh_clone_skip_the_published_runs_and_report_them_alike(tiny_run, tmp_path):
    cfg_path, out, _, _ = tiny_run
    md, docs = tmp_path / "RESULTS.md", tmp_path / "docs" / "results"
    assert main(["publish", str(cfg_path), "--out", str(out), "--results-md", str(md), "--docs", str(docs)]) == 0
    published = docs / "tiny" / "records"
    assert sorted(p.name for p in (published / "runs").glob("*.json")) == ["rect2__unet__r0.json", "rect2__unet__r1.json"]
    assert (published / "manifest.json").exists()
    # Committed files name the results root relatively, not this machine's path.
    assert all(str(out) not in f.read_text() for f in [*published.glob("runs/*.json"), published / "manifest.json"])

    fresh = tmp_path / "fresh_clone_results"  # a new machine: no datasets, checkpoints or records
    assert main(["run", str(cfg_path), "--out", str(fresh), "--docs", str(docs), "--no-progress"]) == 0
    assert not (fresh / "_shared" / "train").exists()  # nothing trained again
    # The grasp error comes from the record, not from the evaluation logs of the old cache.
    assert (fresh / "tiny" / "table.md").read_text() == (out / "tiny" / "table.md").read_text()
    md2 = tmp_path / "RESULTS2.md"
    assert main(["publish", str(cfg_path), "--out", str(fresh), "--results-md", str(md2), "--docs", str(docs)]) == 0
    rows = [[line for line in f.read_text().splitlines() if line.startswith("|")] for f in (md, md2)]
    assert "Incomplete" not in md2.read_text() and rows[0] == rows[1] and len(rows[0]) >= 3


def test_publishing_while_an_invocation_runs_counts_that_invocation_once(tmp_path):
    """A publish in the middle of an invocation archives a snapshot of it (relative --out, shorter wall
    time); the next restore and the invocation's own later updates must keep one entry, the latest,
    or the section's wall time counts the invocation twice."""
    cfg = parse_config(tiny_config("live"))
    node = {"cpu": "Test CPU", "cores": 2}
    older = {"started_at": "2026-12-16 10:00:00", "wall_s": 50.0, "jobs": 2, "machine": node,
             "command": "python -m lerobot_eam.experiments run live --out results", "ran": ["a"]}
    snapshot = {"started_at": "2026-12-16 12:00:00", "wall_s": 100.0, "jobs": 2, "machine": node,
                "command": "python -m lerobot_eam.experiments run live --out results", "ran": ["b"]}
    live = {**snapshot, "wall_s": 300.0, "command": f"python -m lerobot_eam.experiments run live --out {tmp_path}",
            "ran": ["b", "c"]}
    docs, exp = tmp_path / "docs", tmp_path / "live"
    write_json(docs / "live" / "records" / "manifest.json", {"experiment": "live", "invocations": [older, snapshot]})
    write_json(exp / "manifest.json", {"experiment": "live", "invocations": [snapshot, live]})  # restored earlier
    restore_records(cfg, exp, docs)
    assert read_json(exp / "manifest.json")["invocations"] == [older, live]
    _write_invocation(exp / "manifest.json", "live", {**live, "wall_s": 400.0, "ran": ["b", "c", "d"]})
    invs = read_json(exp / "manifest.json")["invocations"]
    assert [i["wall_s"] for i in invs] == [50.0, 400.0] and invs[1]["ran"] == ["b", "c", "d"]
    # Two invocations started in the same second on other machines stay apart.
    assert len(merge_invocations([live], [{**live, "machine": {"cpu": "Other CPU", "cores": 2}}])) == 2


@pytest.mark.slow
def test_an_interrupted_training_resumes_from_its_last_checkpoint_to_the_same_weights(tmp_path, monkeypatch):
    # A session that ends mid-training leaves `last` pointing at an intermediate checkpoint: the
    # next `run` must go on from it (not take it for the final one, nor start again) and end with
    # the weights, and the loss curve, of a training that was never stopped.
    from safetensors.torch import load_file

    data = tiny_config("resume")
    data["replicates"] = 1
    data["models"][0].update(steps=4, save_every=2)
    cfg_path, out = tmp_path / "resume.json", tmp_path / "results"
    cfg_path.write_text(json.dumps(data))
    record = out / "resume" / "runs" / "rect2__unet__r0.json"
    assert main(["run", str(cfg_path), "--out", str(out), "--no-progress"]) == 0
    train_dir = Path(json.loads(record.read_text())["model"]["train_dir"])
    ckpts = train_dir / "checkpoints"
    whole = load_file(ckpts / "000004" / "pretrained_model" / "model.safetensors")

    shutil.rmtree(ckpts / "000004")
    (ckpts / "last").unlink()
    (ckpts / "last").symlink_to("000002")
    train_dir.with_name(train_dir.name + ".json").unlink()  # the sidecar is written only at the end
    record.unlink()
    import lerobot_eam.experiments.stages as stages

    cut = stages.cut_log_at_step
    # The tiny segment before the resume takes under a second; say it took 1000 s.
    monkeypatch.setattr(stages, "cut_log_at_step", lambda *a: cut(*a) + 1000.0)
    assert main(["run", str(cfg_path), "--out", str(out), "--no-progress"]) == 0
    model = json.loads(record.read_text())["model"]
    assert model["resumed_from_step"] == 2 and not model["reused"]
    assert 1000.0 <= model["train_s"] < 1300.0  # the whole training's time, the segment before the resume included
    assert "[resumed from step 2 after" in Path(model["log"]).read_text()
    assert [step for step, _ in model["loss_curve"]] == [1.0, 2.0, 3.0, 4.0]  # log_freq 1: each step once
    resumed = load_file(ckpts / "000004" / "pretrained_model" / "model.safetensors")
    assert resumed.keys() == whole.keys() and all(torch.equal(resumed[k], whole[k]) for k in whole)


def _progress(step: int, total: int, clock: str) -> str:
    return f"Training:  50%|#####     | {step}/{total} [{clock}<01:00,  1.00s/step]"


def _loss_line(step: int) -> str:
    return f"INFO ot_train.py:641 step:{step} smpl:1K ep:1 epch:0.50 loss:0.500 grdn:1.0\n"


def test_a_resumed_trainings_time_counts_each_segment_up_to_its_checkpoint(tmp_path):
    # train_s of a training that ran across sessions is its whole cost: every segment's time to the
    # checkpoint it was resumed from, plus the last segment (the steps an interruption lost after a
    # checkpoint are repeated, and counted once).
    log = tmp_path / "train.log"
    log.write_text(_progress(100, 400, "01:40") + _loss_line(100) + _progress(200, 400, "03:20") + _loss_line(200)
                   + _progress(250, 400, "04:10"))  # killed at step 250
    assert cut_log_at_step(log, 200, 100) == 200.0
    assert log.read_text().endswith(_loss_line(200) + "[resumed from step 200 after 200.0 s of training]\n")
    # The resumed run's progress counts its own steps from 0; killed again after its checkpoint at 300.
    with log.open("a") as f:
        f.write(_progress(100, 200, "00:50") + _loss_line(300) + _progress(150, 200, "01:15"))
    assert cut_log_at_step(log, 300, 100) == 250.0
    assert trained_s_before(log.read_text()) == (300, 250.0)
    assert [step for step, _ in read_loss_curve(log, 100)] == [100.0, 200.0, 300.0]


@pytest.mark.slow
def test_a_partial_run_does_the_first_replicates_and_is_published_as_incomplete(tiny_run, tmp_path, capsys):
    cfg_path = tmp_path / "tiny.json"
    cfg_path.write_text(json.dumps(tiny_config()))
    out = tmp_path / "results"
    assert main(["run", str(cfg_path), "--replicates", "3", "--out", str(out)]) == 2
    assert "--replicates must be in [1, 2]" in capsys.readouterr().err
    assert main(["run", str(cfg_path), "--datasets", "rect9", "--out", str(out)]) == 2
    assert "has datasets rect2" in capsys.readouterr().err
    assert main(["run", str(cfg_path), "--models", "C9", "--out", str(out)]) == 2
    assert "has models unet" in capsys.readouterr().err
    # `run --replicates 1 --datasets rect2`, then `publish`, in the fixture (before the whole experiment).
    partial = tiny_run[3]
    assert partial["rc"] == 0 and partial["runs"] == ["rect2__unet__r0.json"]
    assert partial["publish_rc"] == 0 and "Incomplete: 1 of 2 runs finished" in partial["results_md"]


def test_publish_refuses_an_experiment_without_finished_runs(tmp_path, capsys):
    cfg_path = tmp_path / "tiny.json"
    cfg_path.write_text(json.dumps(tiny_config()))
    md = tmp_path / "RESULTS.md"
    assert main(["publish", str(cfg_path), "--out", str(tmp_path / "r"), "--results-md", str(md)]) == 2
    assert "no finished run" in capsys.readouterr().err and not md.exists()


# ---------------------------------------------------------------------------------------------
# aggregation over synthetic replicates
# ---------------------------------------------------------------------------------------------
def _synthetic_run(replicate: int, reached: float, lifted: float, train_s: float) -> dict:
    return {
        "run_id": f"rect2__unet__r{replicate}", "replicate": replicate, "wall_s": 10.0,
        "machine": {"cpu": "Test CPU @ 1 GHz", "cores": 2, "machine": "x86_64"},
        "dataset": {"name": "rect2"}, "model": {"name": "unet", "train_s": train_s},
        "tests": {"vertical": {"n": 50, "is_reached_pct": reached, "is_success_pct": lifted, "eval_s": 5.0}},
        "analysis": {},
    }


def test_aggregation_gives_mean_sample_std_and_range_over_replicates_beside_the_thesis(tmp_path):
    data = tiny_config("agg")
    data["replicates"] = 3
    cfg = parse_config(data)
    exp = tmp_path / "agg"
    for k, (reached, lifted) in enumerate([(90.0, 80.0), (94.0, 84.0), (98.0, 88.0)]):
        path = exp / "runs" / f"rect2__unet__r{k}.json"
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(_synthetic_run(k, reached, lifted, 100.0 + k)))
    out = write_report(cfg, exp)
    (row,) = out["rows"]
    assert row["is_reached"] == {"n": 3, "mean": 94.0, "std": 4.0, "min": 90.0, "max": 98.0}
    assert row["is_success"]["mean"] == pytest.approx(84.0)
    line = next(x for x in out["table"].read_text().splitlines() if x.startswith("| rect2 | unet | vertical |"))
    assert "94.0 ± 4.0 [90.0, 98.0]" in line and "| 97 |" in line and "84.0 ± 4.0 [80.0, 88.0]" in line and "3/3 x 50" in line
    assert (exp / "reached.png").stat().st_size > 0 and (exp / "success.png").stat().st_size > 0
    section = out["section"].read_text()
    # the machine named by its kind (cores, CPU), never by a host name
    assert "Machine: 2-core Test CPU @ 1 GHz, CPU only." in section and "94.0 ± 4.0" in section


def test_missing_replicates_show_as_missing_not_as_zero(tmp_path):
    cfg = parse_config(tiny_config("partial"))  # 2 replicates expected
    exp = tmp_path / "partial"
    (exp / "runs").mkdir(parents=True)
    (exp / "runs" / "rect2__unet__r0.json").write_text(json.dumps(_synthetic_run(0, 90.0, 80.0, 100.0)))
    (row,) = write_report(cfg, exp)["rows"]
    assert row["is_reached"]["n"] == 1 and row["is_reached"]["std"] == 0.0
    assert "1/2 x 50" in (exp / "table.md").read_text()


def test_grasp_error_is_the_median_tcp_to_centre_distance_of_the_evaluated_seeds(tmp_path):
    eval_dir = tmp_path / "eval"
    eval_dir.mkdir()
    records = [
        {"seed": 10, "target_pose": [0.5, 0.0, 0.0], "tcp_xy_at_close": [0.503, 0.004]},  # 5 mm
        {"seed": 11, "target_pose": [0.4, 0.1, 0.0], "tcp_xy_at_close": [0.4, 0.13]},  # 30 mm
        {"seed": 12, "target_pose": [0.4, 0.1, 0.0], "tcp_xy_at_close": [0.4, 0.101]},  # 1 mm
        {"seed": 13, "target_pose": [0.4, 0.1, 0.0], "tcp_xy_at_close": None},  # never closed: no error
        {"seed": 99, "target_pose": [0.4, 0.1, 0.0], "tcp_xy_at_close": [0.9, 0.9]},  # past n: not this eval's
        {"seed": None, "target_pose": [0.4, 0.1, 0.0], "tcp_xy_at_close": [0.9, 0.9]},  # auto-reset leftover
    ]
    (eval_dir / "episodes.jsonl").write_text("\n".join(json.dumps(r) for r in records) + "\n")
    evaluation = {"eval_dir": str(eval_dir), "seeds": [10, 13]}
    assert grasp_error_mm(evaluation) == pytest.approx(5.0)
    assert grasp_error_mm({"eval_dir": str(tmp_path / "gone"), "seeds": [10, 13]}) is None

    cfg = parse_config(tiny_config("err"))
    exp = tmp_path / "err"
    (exp / "runs").mkdir(parents=True)
    run = _synthetic_run(0, 90.0, 80.0, 100.0)
    run["tests"]["vertical"].update(evaluation)
    (exp / "runs" / "rect2__unet__r0.json").write_text(json.dumps(run))
    (row,) = write_report(cfg, exp)["rows"]
    assert row["grasp_err_mm"]["mean"] == pytest.approx(5.0)
    table = (exp / "table.md").read_text()
    assert METRIC_LABELS["grasp_err_mm"] in table and "| 5.0 | 1/2 x 50 |" in table


def test_runs_with_and_without_yaw_errors_aggregate_and_only_the_measured_ones_are_plotted(tmp_path):
    """An old run JSON (no yaw errors) beside a new one: rates over both, the yaw medians over the new
    one only, a yaw column and a distribution plot of the new one's episodes."""
    cfg = parse_config(tiny_config("yaw"))
    exp = tmp_path / "yaw"
    (exp / "runs").mkdir(parents=True)
    old = _synthetic_run(0, 90.0, 80.0, 100.0)
    new = _synthetic_run(1, 94.0, 84.0, 100.0)
    new["tests"]["vertical"].update({"yaw_error_deg": [2.0, 4.0, None], "cmd_yaw_error_deg": [1.0, 3.0, None],
                                     "median_yaw_error_deg": 3.0, "median_cmd_yaw_error_deg": 2.0})
    for run in (old, new):
        (exp / "runs" / f"{run['run_id']}.json").write_text(json.dumps(run))
    out = write_report(cfg, exp)
    (row,) = out["rows"]
    assert row["is_reached"]["n"] == 2 and row["yaw_err_deg"] == {"n": 1, "mean": 3.0, "std": 0.0, "min": 3.0, "max": 3.0}
    assert row["cmd_yaw_err_deg"]["mean"] == 2.0
    assert error_samples(cfg, load_runs(exp)) == {("rect2", "unet", "vertical"): {"yaw_error_deg": [2.0, 4.0],
                                                                                     "cmd_yaw_error_deg": [1.0, 3.0]}}
    table = (exp / "table.md").read_text()
    assert METRIC_LABELS["yaw_err_deg"] in table and "| 3.0 | 2.0 |" in table
    # The pooled median is over every episode of every replicate, not a mean of per-replicate medians.
    far = json.loads(json.dumps(old))
    far["tests"]["vertical"].update({"yaw_error_deg": [30.0, 40.0, 50.0], "median_yaw_error_deg": 40.0})
    (exp / "runs" / f"{far['run_id']}.json").write_text(json.dumps(far))
    (pooled,) = pooled_errors(cfg, load_runs(exp))
    assert pooled["yaw_err_deg"]["n"] == 5 and pooled["yaw_err_deg"]["median"] == 30.0 and pooled["height_err_mm"] is None
    write_report(cfg, exp)
    assert "| 30.0 (46.0) | 5 |" in (exp / "table.md").read_text()  # the replicate medians' mean would be 21.5
    (exp / "runs" / f"{old['run_id']}.json").write_text(json.dumps(old))
    assert exp / "yaw_errors.png" in out["plots"] and (exp / "yaw_errors.png").read_bytes()[:4] == b"\x89PNG"

    (exp / "runs" / f"{new['run_id']}.json").unlink()  # only the old run: as published before yaw errors
    (exp / "yaw_errors.png").unlink()
    out = write_report(cfg, exp)
    assert out["rows"][0]["yaw_err_deg"]["n"] == 0 and METRIC_LABELS["yaw_err_deg"] not in (exp / "table.md").read_text()
    assert not (exp / "yaw_errors.png").exists()


def test_height_errors_of_objects_of_varied_height_get_columns_and_a_plot(tmp_path):
    """Issue H: where a test env varies the object's height, the table shows the median height errors
    and the report plots every episode's; a fixed-size test shows neither."""
    data = tiny_config("height")
    data["datasets"][0]["env"] = {**RECT, "object_height": "random", "size_jitter": 0.3, "depth_camera": True}
    cfg = parse_config(data)
    exp = tmp_path / "height"
    (exp / "runs").mkdir(parents=True)
    run = _synthetic_run(0, 90.0, 80.0, 100.0)
    run["tests"]["vertical"].update({"height_error_mm": [0.1, 0.3, None], "cmd_height_error_mm": [0.05, 0.07, None],
                                     "median_height_error_mm": 0.2, "median_cmd_height_error_mm": 0.06})
    (exp / "runs" / f"{run['run_id']}.json").write_text(json.dumps(run))
    out = write_report(cfg, exp)
    assert out["rows"][0]["height_err_mm"]["mean"] == 0.2
    table = (exp / "table.md").read_text()
    assert METRIC_LABELS["height_err_mm"] in table and "| 0.2 | 0.1 |" in table  # 0.06 at one digit
    assert "| 0.2 (0.3) | 2 |" in table  # pooled height errors: median 0.2, p90 0.28
    assert exp / "height_errors.png" in out["plots"] and (exp / "height_errors.png").read_bytes()[:4] == b"\x89PNG"
    assert error_samples(cfg, load_runs(exp), HEIGHT_ERROR_KEYS) == {
        ("rect2", "unet", "vertical"): {"height_error_mm": [0.1, 0.3], "cmd_height_error_mm": [0.05, 0.07]}}

    fixed = parse_config(tiny_config("fixed"))
    (tmp_path / "fixed" / "runs").mkdir(parents=True)
    (tmp_path / "fixed" / "runs" / f"{run['run_id']}.json").write_text(json.dumps(run))
    out = write_report(fixed, tmp_path / "fixed")
    assert METRIC_LABELS["height_err_mm"] not in (tmp_path / "fixed" / "table.md").read_text()
    assert not (tmp_path / "fixed" / "height_errors.png").exists()


def test_place_errors_of_a_pick_place_experiment_get_their_own_pooled_table(tmp_path):
    data = tiny_config("stack")
    data["datasets"][0]["env"] = {"task": "stack", "rotation": "random"}
    data["thesis"] = []
    cfg = parse_config(data)
    exp = tmp_path / "stack"
    (exp / "runs").mkdir(parents=True)
    for k, (mm, deg) in enumerate([([2.0, 4.0], [1.0, 3.0]), ([30.0], [12.0])]):
        run = _synthetic_run(k, 90.0, 80.0, 100.0)
        run["tests"]["vertical"].update({"place_error_mm": mm, "place_yaw_error_deg": deg})
        (exp / "runs" / f"{run['run_id']}.json").write_text(json.dumps(run))
    (pooled,) = pooled_errors(cfg, load_runs(exp))
    assert pooled["place_err_mm"]["n"] == 3 and pooled["place_err_mm"]["median"] == 4.0
    assert pooled["place_yaw_err_deg"]["median"] == 3.0 and pooled["yaw_err_deg"] is None
    write_report(cfg, exp)
    table = (exp / "table.md").read_text()
    assert "Place errors per released object" in table and "Errors at the close" not in table
    assert "| 4.0 (24.8) | 3 | 3.0 (10.2) | 3 |" in table  # p90 of [2, 4, 30] and of [1, 3, 12]


def test_a_pick_place_report_shows_which_trainings_left_an_angle_map_unfitted(tmp_path):
    from lerobot_eam.experiments.curves import read_last_metrics

    log = tmp_path / "train.log"
    log.write_text("".join(
        f"Training:  {i}%|x| [00:01<00:01]\rINFO ot_train.py:641 step:{s} smpl:{s * 16} ep:1 epch:0.1 loss:1.0 "
        f"pick_loss:0.5 pick_yaw_error_deg:{pick} place_loss:0.5 place_yaw_error_deg:{place}\n"
        for i, (s, pick, place) in enumerate([(100, 20.0, 30.0), (200, 9.75, 1.5)])))
    # The last logged interval counts; a name the log never shows is left out.
    assert read_last_metrics(log, ("pick_yaw_error_deg", "place_yaw_error_deg", "absent")) == {
        "pick_yaw_error_deg": 9.75, "place_yaw_error_deg": 1.5}
    assert read_last_metrics(tmp_path / "missing.log", ("pick_yaw_error_deg",)) == {}

    data = tiny_config("stack")
    data["datasets"][0]["env"] = {"task": "stack", "rotation": "random"}
    data["thesis"], data["replicates"] = [], 3
    cfg = parse_config(data)
    exp = tmp_path / "stack"
    (exp / "runs").mkdir(parents=True)
    for k, fit in enumerate([{"pick_yaw_error_deg": 1.2, "place_yaw_error_deg": 2.0},
                             {"pick_yaw_error_deg": 9.75, "place_yaw_error_deg": 1.5}, None]):
        run = _synthetic_run(k, 90.0, 80.0, 100.0)
        if fit is not None:  # replicate 2: a record from before the field existed
            run["model"]["final_yaw_errors_deg"] = fit
        (exp / "runs" / f"{run['run_id']}.json").write_text(json.dumps(run))
    write_report(cfg, exp)
    fit_rows = [line for line in (exp / "table.md").read_text().splitlines() if line.startswith("| rect2 | unet | ")
                and line.count("|") == 7]
    assert fit_rows == ["| rect2 | unet | 0 | 1.2 | 2.0 | yes |", "| rect2 | unet | 1 | 9.8 | 1.5 | **no** |"]


def test_other_papers_rates_stand_beside_their_datasets_rows_with_their_source(tmp_path):
    data = tiny_config("stack")
    data["datasets"] = [{"name": "pyr", "num_locations": 2, "env": {"task": "pyramid", "rotation": "random"}},
                        {"name": "stack", "num_locations": 2, "env": {"task": "stack", "rotation": "random"}}]
    data["thesis"] = []
    data["papers"] = [{"dataset": "pyr", "value": 85.6, "label": "ETN", "source": "Huang et al. 2022, parallel jaw"},
                      {"dataset": "pyr", "value": 63.3, "label": "Transporter", "source": "Zeng et al. 2020"}]
    cfg = parse_config(data)
    exp = tmp_path / "stack"
    (exp / "runs").mkdir(parents=True)
    for name in ("pyr", "stack"):
        run = _synthetic_run(0, 90.0, 80.0, 100.0)
        run["run_id"], run["dataset"]["name"] = f"{name}__unet__r0", name
        (exp / "runs" / f"{run['run_id']}.json").write_text(json.dumps(run))
    write_report(cfg, exp)
    table = (exp / "table.md").read_text()
    rows = {line.split(" | ")[0]: line for line in table.splitlines() if line.startswith(("| pyr |", "| stack |"))}
    assert rows["| pyr"].endswith("| 85.6 (ETN), 63.3 (Transporter) |")
    assert rows["| stack"].endswith("| – |")  # no paper figure for this dataset
    assert "ETN: Huang et al. 2022, parallel jaw" in table and "Transporter: Zeng et al. 2020" in table


def test_running_some_datasets_keeps_only_their_papers_figures(tmp_path, capsys):
    # pick_place names other papers' figures on pyramid and place datasets: `--datasets stack10` must
    # run (not end in "papers[0].dataset ... is not one of ['stack10']") and keep no foreign figure.
    from lerobot_eam.experiments.__main__ import CONFIG_DIR, _only

    cfg = load_config(CONFIG_DIR / "pick_place.json")
    assert {p.dataset for p in cfg.papers} - {"stack10"}, "the shipped config no longer names other datasets' figures"
    only = _only(cfg, "datasets", "stack10,pyramid10")
    assert [d.name for d in only.datasets] == ["stack10", "pyramid10"]
    assert {p.dataset for p in only.papers} <= {"stack10", "pyramid10"} and only.papers
    assert _only(cfg, "models", "C8").papers == cfg.papers


def test_cells_choose_which_models_train_on_which_datasets():
    # The published header's "x of N runs" and `run` without filters must mean the planned protocol,
    # not the datasets x models cross product.
    from lerobot_eam.experiments.__main__ import CONFIG_DIR, _only

    data = tiny_config("cells")
    data["datasets"].append({"name": "rect3", "num_locations": 3, "env": dict(RECT)})
    data["models"].append({"name": "C8", "policy": "eam", "args": {"backbone": "C8"}, "steps": 3, "batch_size": 4})
    data["cells"] = {"rect2": ["unet", "C8"], "rect3": ["C8"]}
    cfg = parse_config(data)
    assert [(u.dataset, u.model) for u in plan_units(cfg) if u.replicate == 0] == [("rect2", "unet"), ("rect2", "C8"), ("rect3", "C8")]
    assert len(plan_units(cfg)) == 3 * cfg.replicates
    only = _only(cfg, "datasets", "rect3")  # unet trains on no kept dataset: it leaves the subset
    assert [m.name for m in only.models] == ["C8"] and only.cells == {"rect3": ["C8"]} and not only.thesis
    assert len(plan_units(load_config(CONFIG_DIR / "pick_place.json"))) == 19 * 4  # its notes' 19 rows


@pytest.mark.parametrize("cells, words", [
    ({"nope": ["unet"]}, ["cells", "'nope'", "datasets"]),
    ({"rect2": ["unet", "C9"]}, ["cells.rect2", "distinct models"]),
    ({"rect2": []}, ["cells.rect2", "non-empty list"]),
    ({"rect2": ["C8"]}, ["['unet'] appear in no cell"]),
])
def test_a_cell_naming_an_unknown_or_leaving_out_a_model_is_a_config_error(cells, words):
    data = tiny_config()
    data["models"].append({"name": "C8", "policy": "eam", "args": {"backbone": "C8"}, "steps": 3, "batch_size": 4})
    data["cells"] = cells
    with pytest.raises(ConfigError) as e:
        parse_config(data)
    assert all(w in str(e.value) for w in words), str(e.value)


@pytest.mark.parametrize("paper, words", [
    ({"dataset": "nope", "value": 50.0, "label": "ETN", "source": "x"}, ["papers[0].dataset", "'nope'"]),
    ({"dataset": "rect2", "value": 50.0, "label": "ETN", "source": "x"}, ["pick-and-place tables", "grasp dataset"]),
    ({"dataset": "rect2", "value": 150.0, "label": "ETN", "source": "x"}, ["percentage"]),
])
def test_a_paper_figure_on_an_unknown_or_grasp_dataset_is_a_config_error(paper, words):
    data = tiny_config()
    data["papers"] = [paper]
    with pytest.raises(ConfigError) as e:
        parse_config(data)
    assert all(w in str(e.value) for w in words), str(e.value)


def test_a_reduced_protocol_is_named_in_bold_above_the_table(tmp_path):
    data = tiny_config("reduced")
    data["reduced_protocol"] = ["4-frame windows (half the step cost)", "10 epochs, not 20 (the loss has flattened)"]
    cfg = parse_config(data)
    exp = tmp_path / "reduced"
    (exp / "runs").mkdir(parents=True)
    (exp / "runs" / "rect2__unet__r0.json").write_text(json.dumps(_synthetic_run(0, 90.0, 80.0, 100.0)))
    write_report(cfg, exp)
    table = (exp / "table.md").read_text()
    line = "**Reduced protocol** (against the thesis'): 4-frame windows (half the step cost); 10 epochs, not 20 (the loss has flattened)."
    assert line in table and table.index(line) < table.index("| training data")
    write_report(parse_config(tiny_config("reduced")), exp)
    assert "Reduced protocol" not in (exp / "table.md").read_text()


def test_summarize_ignores_unmeasured_values():
    assert summarize([None, 3.0])["n"] == 1
    assert summarize([])["mean"] is None


# ---------------------------------------------------------------------------------------------
# map-equivariance score
# ---------------------------------------------------------------------------------------------
def _smooth_images(n: int = 4, size: int = 32) -> torch.Tensor:
    g = torch.Generator().manual_seed(0)
    x = torch.rand(n, 3, size // 4, size // 4, generator=g)
    return torch.nn.functional.interpolate(x, size=(size, size), mode="bilinear", align_corners=False)


def test_a_pointwise_map_scores_as_equivariant_at_90_and_45_degrees():
    def pointwise(x):  # linear per pixel: commutes with rot90 and with bilinear resampling
        return x.mean(dim=1, keepdim=True)

    s = equivariance_scores(pointwise, _smooth_images(), [90, 45])
    assert s["90"]["corr"] == pytest.approx(1.0, abs=1e-9) and s["90"]["rel_l2"] < 1e-6 and s["90"]["peak_px"] == 0.0
    assert s["45"]["corr"] > 0.999 and s["45"]["rel_l2"] < 1e-3


def test_table_fill_leaves_a_table_scene_without_a_disk_edge():
    # Trained maps never saw a black surround: the 45-degree score fills outside the disk with
    # the table colour, so an empty table stays an empty table (no edge to respond to).
    table = torch.tensor([0.55, 0.5, 0.45]).view(1, 3, 1, 1)
    x = table.expand(2, 3, 32, 32).clone()
    x[1, :, 0:3, 10:14] = torch.tensor([0.9, 0.1, 0.1]).view(3, 1, 1)  # an object on the outer ring
    torch.testing.assert_close(outside_colour(x), table.expand(2, 3, 1, 1))
    seen = []

    def spy(im):
        seen.append(im.clone())
        return im.mean(dim=1, keepdim=True)

    equivariance_scores(spy, x[:1], [45], outside_fill="table")
    assert all((im - table).abs().max() < 1e-6 for im in seen)
    seen.clear()
    equivariance_scores(spy, x[:1], [45], outside_fill="black")
    assert all(im[..., 0, 0].abs().max() == 0 for im in seen)  # corners black
    s = equivariance_scores(lambda im: im.mean(dim=1, keepdim=True), _smooth_images(), [45], outside_fill="table")
    assert s["45"]["corr"] > 0.999
    with pytest.raises(ValueError, match="outside_fill"):
        equivariance_scores(spy, x[:1], [45], outside_fill="grey")


def test_a_map_tied_to_the_image_frame_scores_as_not_equivariant():
    ramp = torch.linspace(0, 4, 32).view(1, 1, 1, 32)

    def anchored(x):  # adds a fixed left-to-right ramp: rotating the input does not rotate it
        return x.mean(dim=1, keepdim=True) + ramp

    s = equivariance_scores(anchored, _smooth_images(), [90])
    assert s["90"]["corr"] < 0.5 and s["90"]["rel_l2"] > 0.5


def test_quick_variant_never_writes_into_the_full_results(tmp_path):
    cfg = parse_config(copy.deepcopy(tiny_config()))
    full, quick = ExperimentPaths.of(cfg, tmp_path), ExperimentPaths.of(cfg.for_quick(), tmp_path)
    assert full.exp_dir != quick.exp_dir and full.shared != quick.shared


def test_wall_time_counts_only_invocations_that_wrote_the_current_runs():
    # A retrained experiment keeps its old invocations in the manifest; the table must not add
    # the old recipe's hours to the new one's.
    old = {"started_at": "2026-12-13 01:00:00", "wall_s": 5000.0}
    new = {"started_at": "2026-12-14 05:00:00", "wall_s": 3600.0}
    runs = [{"finished_at": "2026-12-14 05:30:00"}, {"finished_at": "2026-12-14 06:00:00"}]
    assert current_invocations([old, new], runs) == [new]
    assert current_invocations([old, new], runs + [{"finished_at": None}]) == [old, new]  # no stamp: keep all


def test_run_compute_sums_training_and_every_evaluation():
    run = {"model": {"train_s": 180.0, "reused": True}, "tests": {"a": {"eval_s": 20.5}, "b": {"eval_s": None}}}
    assert run_compute_s(run) == 200.5


def test_checkpoints_of_one_training_count_its_time_once():
    # velocity_convergence's three rows evaluate checkpoints of one 6000-step training.
    runs = [{"model": {"train_s": 6000.0, "train_dir": "t/a"}, "tests": {"x": {"eval_s": 100.0}}} for _ in range(3)]
    other = {"model": {"train_s": 50.0, "train_dir": "t/b"}, "tests": {}}
    assert runs_compute_s(runs + [other]) == 6000.0 + 300.0 + 50.0


def test_published_records_hold_no_machine_path_even_through_a_symlinked_cache(tmp_path):
    from lerobot_eam.experiments.archive import archive_records

    cfg = parse_config(tiny_config())
    shared_elsewhere = tmp_path / "elsewhere" / "_shared"
    (shared_elsewhere / "train" / "t1").mkdir(parents=True)
    out = tmp_path / "results"
    (out / "tiny" / "runs").mkdir(parents=True)
    (out / "_shared").symlink_to(shared_elsewhere)  # a cache shared with another results root
    record = {"model": {"checkpoint": str(out / "_shared" / "train" / "t1"),
                        "checkpoint_resolved": str((out / "_shared" / "train" / "t1").resolve())},
              "runs_dir": str((out / "tiny" / "runs").resolve())}
    write_json(out / "tiny" / "runs" / "rect2__unet__r0.json", record)
    dst = archive_records(cfg, out / "tiny", docs_root=tmp_path / "docs")
    text = (dst / "runs" / "rect2__unet__r0.json").read_text()
    assert str(tmp_path) not in text
    published = json.loads(text)
    assert published["model"] == {"checkpoint": "results/_shared/train/t1", "checkpoint_resolved": "results/_shared/train/t1"}
    assert published["runs_dir"] == "results/tiny/runs"
