"""Demonstrations as LeRobotDataset v3: round trip, labels, reproducibility, crash safety, locking, CLI."""

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import red_mask

from datasets_gen.__main__ import main as cli_main
from datasets_gen.generate import GENERATION_FILE, GenerationConfig, generate
from lerobot_eam.envs.configuration import PandaGraspConfig
from lerobot_eam.workspace import Workspace

REPO = "test/eam_demo"
ENV = PandaGraspConfig(object="rect", rotation="random", distractors=2)


def _load(root):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    return LeRobotDataset(REPO, root=root)


def _episode_arrays(ds):
    """(actions, top images) per episode, as numpy arrays."""
    hf = ds.hf_dataset.with_format("numpy")
    ep = np.asarray(hf["episode_index"])
    actions = np.asarray(hf["action"])
    out = []
    for e in range(ds.num_episodes):
        idx = np.nonzero(ep == e)[0]
        imgs = np.stack([np.asarray(ds[int(i)]["observation.images.top"]) for i in idx[:3]])
        out.append((actions[idx], imgs))
    return out


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    root = tmp_path_factory.mktemp("ref") / "ds"
    cfg = GenerationConfig(repo_id=REPO, root=str(root), num_locations=3, grasps_per_location=2, seed=5, env=ENV)
    generate(cfg, progress=False)
    return root


@pytest.mark.slow
def test_round_trip_keys_dtypes_shapes(reference):
    ds = _load(reference)
    assert ds.num_episodes == 6
    item = ds[0]
    assert item["observation.images.top"].shape == (3, 64, 64)
    assert item["observation.images.top_home"].shape == (3, 64, 64)
    assert item["observation.state"].shape == (5,) and item["action"].shape == (5,)
    assert item["grasp_target"].shape == (4,)
    assert str(item["action"].dtype) == "torch.float32"
    assert item["task"] == "grasp the red rectangle"
    card = (Path(reference) / "README.md").read_text()
    for needle in ['"num_locations": 3', '"grasps_per_location": 2', '"seed": 5', '"object": "rect"', '"distractors": 2']:
        assert needle in card


@pytest.mark.slow
def test_grasp_target_maps_onto_the_object_in_frame_0(reference):
    ds = _load(reference)
    ws = Workspace()
    hf = ds.hf_dataset.with_format("numpy")
    frame_idx = np.asarray(hf["frame_index"])
    for i in np.nonzero(frame_idx == 0)[0]:
        item = ds[int(i)]
        img = (item["observation.images.top"].permute(1, 2, 0).numpy() * 255).astype(np.uint8)
        x, y = float(item["grasp_target"][0]), float(item["grasp_target"][1])
        r, c = ws.pixel_index(x, y)
        mask = red_mask(img)
        # the labelled pixel shows the object (allow the 1-px anti-aliased border)
        assert mask[max(r - 1, 0) : r + 2, max(c - 1, 0) : c + 2].any(), (i, r, c)


@pytest.mark.slow
def test_grasps_of_one_location_share_the_scene_but_not_the_grasp_point(reference):
    record = json.loads((Path(reference) / GENERATION_FILE).read_text())
    eps = record["episodes"]
    assert [(e["location"], e["grasp"]) for e in eps] == [(0, 0), (0, 1), (1, 0), (1, 1), (2, 0), (2, 1)]
    assert eps[0]["target_pose"] == eps[1]["target_pose"]
    assert eps[0]["grasp_target"] != eps[1]["grasp_target"]


@pytest.mark.slow
def test_grasp_fraction_0_labels_every_grasp_at_the_object_centre_of_the_same_scenes(reference, tmp_path):
    """--grasp-fraction 0: the same placements as the default (same seed), each grasped at its centre."""
    root = tmp_path / "centred"
    cfg = GenerationConfig(repo_id=REPO, root=str(root), num_locations=2, grasps_per_location=2, seed=5, env=ENV,
                           grasp_fraction=0.0)
    generate(cfg, progress=False)
    centred = json.loads((root / GENERATION_FILE).read_text())["episodes"]
    spread = json.loads((Path(reference) / GENERATION_FILE).read_text())["episodes"][:4]
    assert [e["target_pose"] for e in centred] == [e["target_pose"] for e in spread]
    for e in centred:
        np.testing.assert_allclose(e["grasp_target"][:2], e["target_pose"][:2], atol=2e-6)
    assert max(np.hypot(*np.subtract(e["grasp_target"][:2], e["target_pose"][:2])) for e in spread) > 2e-3
    assert "grasp_fraction" in cfg.identity() and "grasp_fraction" not in GenerationConfig(repo_id=REPO, root="x").identity()


@pytest.mark.slow
def test_same_seed_reproduces_identical_actions_and_images(reference, tmp_path):
    root = tmp_path / "again"
    cfg = GenerationConfig(repo_id=REPO, root=str(root), num_locations=2, grasps_per_location=2, seed=5, env=ENV)
    generate(cfg, progress=False)
    a, b = _episode_arrays(_load(reference))[:4], _episode_arrays(_load(root))
    for (act_a, img_a), (act_b, img_b) in zip(a, b, strict=True):
        np.testing.assert_array_equal(act_a, act_b)
        np.testing.assert_array_equal(img_a, img_b)



@pytest.mark.slow
def test_an_eam_dataset_without_the_live_camera_holds_the_same_demonstrations(reference, tmp_path):
    """--no-live-camera records only the reset-time top_home view EAM reads: same actions and the
    same home images as with the live camera, and no observation.images.top feature."""
    import dataclasses

    root = tmp_path / "home_only"
    cfg = GenerationConfig(repo_id=REPO, root=str(root), num_locations=1, grasps_per_location=2, seed=5,
                           env=dataclasses.replace(ENV, live_camera=False))
    generate(cfg, progress=False)
    ds, ref = _load(root), _load(reference)
    assert "observation.images.top" not in ds.meta.features and "observation.images.top_home" in ds.meta.features
    hf, hf_ref = ds.hf_dataset.with_format("numpy"), ref.hf_dataset.with_format("numpy")
    n = len(hf)
    np.testing.assert_array_equal(np.asarray(hf["action"]), np.asarray(hf_ref["action"])[:n])
    for i in (0, n - 1):
        np.testing.assert_array_equal(ds[i]["observation.images.top_home"].numpy(), ref[i]["observation.images.top_home"].numpy())
    from lerobot_eam.viz import dataset_preview  # the main job's report previews such a dataset

    assert dataset_preview(root, REPO, tmp_path / "preview.png").read_bytes()[:4] == b"\x89PNG"

def _cli(root, n, extra=()):
    return [
        sys.executable, "-m", "datasets_gen", "--repo-id", REPO, "--root", str(root), "--num-locations", str(n),
        "--grasps-per-location", "2", "--seed", "5", "--object", "rect", "--rotation", "random", "--distractors", "2",
        *extra,
    ]


def _counted(root) -> int:
    """Episodes the generation record counts (the progress bar counts an episode after this commit)."""
    try:
        return len(json.loads((Path(root) / GENERATION_FILE).read_text())["episodes"])
    except (json.JSONDecodeError, FileNotFoundError):
        return 0


def _wait_for_episodes(root, at_least, proc, timeout_s=240):
    deadline = time.time() + timeout_s
    while time.time() < deadline:
        if _counted(root) >= at_least:
            return
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.02)
    raise TimeoutError


ENV_VARS = {**os.environ, "PYTHONUNBUFFERED": "1"}
# Runs the generator CLI with a SIGKILL at one point of the episode write: "write" right after
# LeRobot's save_episode (before finalize() writes the parquet footers), "commit" right after the
# generation record counted the episode (before the rollback snapshot is dropped).
KILL_AT = """
import os, signal, sys
from lerobot.datasets.lerobot_dataset import LeRobotDataset
from datasets_gen import store
die = lambda *a, **k: os.kill(os.getpid(), signal.SIGKILL)
if sys.argv[1] == "write":
    LeRobotDataset.finalize = die
else:
    store.end_episode = die
from datasets_gen.__main__ import main
sys.exit(main(sys.argv[2:]))
"""


def _bar_count(stderr: bytes) -> int:
    """The last count the progress bar showed ('k/6')."""
    counts = re.findall(rb"(\d+)/6 \[", stderr)
    return int(counts[-1]) if counts else 0


@pytest.mark.slow
def test_sigint_and_sigkill_keep_exactly_the_counted_episodes_and_resume_completes_them(reference, tmp_path):
    from datasets_gen.generate import open_dataset

    root = tmp_path / "crash"
    # SIGINT: finishes the episode in flight, commits it and stops.
    proc = subprocess.Popen(_cli(root, 3, ["--no-progress"]), env=ENV_VARS, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    _wait_for_episodes(root, 1, proc)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err.decode()[-2000:]
    n = _counted(root)
    assert 1 <= n < 6 and _load(root).num_episodes == n

    # SIGKILL inside LeRobot's writer, after save_episode: the episode was never counted, and
    # reopening rolls it back (LeRobot's footer-less parquet files are removed).
    for point, gained in (("write", 0), ("commit", 1)):
        killed = subprocess.run([sys.executable, "-c", KILL_AT, point, *_cli(root, 3, ["--resume", "--no-progress"])[3:]],
                                env=ENV_VARS, capture_output=True, timeout=240)
        assert killed.returncode == -signal.SIGKILL, killed.stderr.decode()[-2000:]
        assert _counted(root) == n + gained
        n += gained
        ds = open_dataset(root)
        assert ds.num_episodes == n and len(ds) == int(np.asarray(ds.hf_dataset["index"]).size)

    # SIGKILL at an arbitrary moment (here: during the next episode) with the progress bar on.
    proc = subprocess.Popen(_cli(root, 3, ["--resume"]), env=ENV_VARS, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    _wait_for_episodes(root, n + 1, proc)
    time.sleep(0.5)
    proc.kill()
    _, err = proc.communicate()
    counted = _counted(root)
    assert _bar_count(err) <= counted  # every episode the bar showed is committed
    assert open_dataset(root).num_episodes == counted > n

    # --resume completes to the requested count, no duplicates, same data as an uninterrupted run.
    done = subprocess.run(_cli(root, 3, ["--resume", "--no-progress"]), env=ENV_VARS, capture_output=True, timeout=240)
    assert done.returncode == 0, done.stderr.decode()[-2000:]
    ds = _load(root)
    assert ds.num_episodes == 6
    record = json.loads((root / GENERATION_FILE).read_text())
    keys = [(e["location"], e["grasp"]) for e in record["episodes"]]
    assert len(set(keys)) == len(keys) == 6
    assert record["episodes"] == json.loads((Path(reference) / GENERATION_FILE).read_text())["episodes"]
    for (act_a, img_a), (act_b, img_b) in zip(_episode_arrays(_load(reference)), _episode_arrays(ds), strict=True):
        np.testing.assert_array_equal(act_a, act_b)
        np.testing.assert_array_equal(img_a, img_b)
    leftovers = [p.name for p in root.parent.iterdir() if p.name != root.name] + [p.name for p in root.glob(".*")]
    assert not leftovers, f"staging, lock or snapshot left behind: {leftovers}"


@pytest.mark.slow
def test_a_second_generator_on_the_same_root_is_refused(reference, capsys):
    from datasets_gen.store import root_lock

    with root_lock(Path(reference)):
        code = cli_main(["--repo-id", REPO, "--root", str(reference), "--num-locations", "3", "--grasps-per-location", "2",
                         "--seed", "5", "--object", "rect", "--rotation", "random", "--distractors", "2", "--resume"])
    assert code == 2
    err = capsys.readouterr().err
    assert "another generator is writing --root" in err and str(reference) in err and f"pid {os.getpid()}" in err


@pytest.mark.slow
def test_resume_with_fewer_locations_than_recorded_is_refused(reference, capsys):
    code = cli_main(_cli(reference, 2, ["--resume", "--no-progress"])[3:])
    assert code == 2
    err = capsys.readouterr().err
    assert "already holds 6" in err and "--num-locations 3 or more" in err


def test_filesystem_errors_name_the_root(tmp_path, capsys):
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    root = blocker / "ds"
    code = cli_main(["--repo-id", REPO, "--root", str(root), "--num-locations", "1", "--no-progress"])
    assert code == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: cannot write --root {root}: ") and str(blocker) in err


def test_cli_flags_and_defaults_come_from_the_dataclasses():
    from dataclasses import fields

    from datasets_gen.__main__ import ENV_FLAGS, GENERATION_FLAGS, RunOptions, _generate_parser

    parser = _generate_parser()
    flags = {a.dest: a for a in parser._actions if a.dest != "help"}
    # Every flag a user may have typed stays, each default the dataclass field's.
    assert {a.option_strings[0] for a in flags.values()} == {
        "--repo-id", "--hub-dir", "--root", "--num-locations", "--grasps-per-location", "--object", "--rotation",
        "--region", "--distractors", "--image-size", "--fps", "--seed", "--video", "--wrist-camera", "--resume",
        "--checkpoint-every", "--no-progress", "--workers", "--shard", "--expert",
        "--object-height", "--size-jitter", "--depth-camera", "--live-camera", "--task",
        "--camera", "--camera-x-m", "--camera-y-m", "--camera-z-m", "--camera-tilt-deg", "--camera-pan-deg",
        "--camera-fov-deg", "--camera-k1", "--camera-k2", "--camera-jitter-m", "--camera-jitter-deg", "--record",
        "--grasp-fraction",
    }
    for cls, names in ((GenerationConfig, GENERATION_FLAGS), (PandaGraspConfig, ENV_FLAGS), (RunOptions, None)):
        for f in fields(cls):
            if (names is None or f.name in names) and f.name != "repo_id":
                assert flags[f.name].default == f.default, f.name
    assert flags["object"].default == PandaGraspConfig().object == "cube"
    assert flags["object"].choices == ("cube", "rect")
    assert flags["expert"].default == "grasp" and flags["expert"].choices == ("grasp", "velocity")
    assert flags["repo_id"].required


def test_camera_flags_map_to_the_env_fields_and_keep_the_orthographic_identity():
    from datasets_gen.__main__ import ENV_FLAGS, _generate_parser

    def env(argv):
        a = _generate_parser().parse_args(["--repo-id", REPO, *argv])
        return PandaGraspConfig(**{k: getattr(a, k) for k in ENV_FLAGS})

    # No camera flag: the identity a dataset made before the flags existed had.
    assert env([]).identity_dict() == PandaGraspConfig().identity_dict()
    assert not any(k.startswith("camera") and k != "camera_yaw_deg" for k in env([]).identity_dict())
    cfg = env(["--camera", "perspective", "--camera-x-m", "0.95", "--camera-y-m", "0.25", "--camera-z-m", "0.9",
               "--camera-tilt-deg", "36", "--camera-pan-deg", "-150", "--camera-fov-deg", "50", "--camera-k1", "-0.05",
               "--camera-k2", "0.01", "--camera-jitter-m", "0.01", "--camera-jitter-deg", "1"])
    assert (cfg.camera, cfg.camera_x_m, cfg.camera_y_m, cfg.camera_z_m, cfg.camera_tilt_deg, cfg.camera_pan_deg,
            cfg.camera_fov_deg, cfg.camera_k1, cfg.camera_k2, cfg.camera_jitter_m, cfg.camera_jitter_deg) == (
        "perspective", 0.95, 0.25, 0.9, 36.0, -150.0, 50.0, -0.05, 0.01, 0.01, 1.0)
    assert cfg.identity_dict()["camera_tilt_deg"] == 36.0


@pytest.mark.parametrize("args,match", [
    (["--camera-tilt-deg", "40"], "--camera-tilt-deg shape the perspective camera, but --camera is 'orthographic': "
                                  "set --camera perspective"),
    (["--camera", "perspective", "--camera-fov-deg", "10"], "widen --camera-fov-deg, raise --camera-z-m"),
])
def test_camera_flag_errors_name_the_generator_flags(tmp_path, capsys, args, match):
    code = cli_main(["--repo-id", REPO, "--root", str(tmp_path / "ds"), "--num-locations", "1", "--no-progress", *args])
    assert code == 2
    assert match in capsys.readouterr().err
    assert not (tmp_path / "ds").exists()


@pytest.mark.slow
def test_existing_dataset_without_resume_is_refused_and_untouched(reference, capsys):
    before = sorted(p.stat().st_mtime_ns for p in Path(reference).rglob("*") if p.is_file())
    code = cli_main(["--repo-id", REPO, "--root", str(reference), "--num-locations", "3", "--object", "rect", "--no-progress"])
    assert code == 2
    assert "already exists" in capsys.readouterr().err
    after = sorted(p.stat().st_mtime_ns for p in Path(reference).rglob("*") if p.is_file())
    assert before == after


@pytest.mark.slow
def test_resume_with_different_parameters_is_refused(reference, capsys):
    code = cli_main(["--repo-id", REPO, "--root", str(reference), "--num-locations", "3", "--object", "cube", "--resume", "--no-progress"])
    assert code == 2
    assert "different parameters" in capsys.readouterr().err


@pytest.mark.parametrize(
    "args,match",
    [
        (["--num-locations", "0"], "--num-locations must be >= 1"),
        (["--grasps-per-location", "0"], "--grasps-per-location must be >= 1"),
        (["--region", "middle"], "--region must be one of"),
        (["--distractors", "20"], "--distractors must be"),
        (["--image-size", "4"], "--image-size must be"),
        (["--grasp-fraction", "1.5"], "--grasp-fraction must be in [0, 1]"),
        (["--grasp-fraction", "0", "--task", "stack"], "drop --grasp-fraction"),
    ],
)
def test_bad_flags_give_clear_errors(tmp_path, capsys, args, match):
    code = cli_main(["--repo-id", REPO, "--root", str(tmp_path / "x"), "--no-progress", *args])
    assert code == 2
    assert match in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


def test_bad_repo_id_and_unknown_object(tmp_path, capsys):
    assert cli_main(["--repo-id", "noslash", "--root", str(tmp_path / "x")]) == 2
    assert "--repo-id must look like" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        cli_main(["--repo-id", REPO, "--object", "sphere"])
    assert "invalid choice" in capsys.readouterr().err


@pytest.mark.slow
def test_push_publishes_into_a_local_hub_dir(reference, tmp_path):
    from datasets_gen.push import push

    dst = push(str(reference), str(tmp_path / "hub"), "someone/grasps")
    assert dst == tmp_path / "hub" / "someone" / "grasps"
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    assert LeRobotDataset("someone/grasps", root=dst).num_episodes == 6
    with pytest.raises(Exception, match="already exists"):
        push(str(reference), str(tmp_path / "hub"), "someone/grasps")


@pytest.mark.slow
def test_hub_dir_layout(tmp_path):
    code = cli_main(["--repo-id", "me/tiny", "--hub-dir", str(tmp_path), "--num-locations", "1", "--no-progress"])
    assert code == 0
    assert (tmp_path / "me" / "tiny" / "meta" / "info.json").exists()


@pytest.mark.slow
def test_video_storage_round_trips(tmp_path):
    root = tmp_path / "vid"
    cfg = GenerationConfig(repo_id=REPO, root=str(root), num_locations=1, seed=1, video=True, env=PandaGraspConfig(object="cube"))
    generate(cfg, progress=False)
    ds = _load(root)
    assert ds.meta.video_keys == ["observation.images.top", "observation.images.top_home"]
    assert list(root.rglob("*.mp4"))
    item = ds[0]
    img = (item["observation.images.top"].permute(1, 2, 0).numpy() * 255).astype(np.uint8)
    ws = Workspace()
    r, c = ws.pixel_index(float(item["grasp_target"][0]), float(item["grasp_target"][1]))
    assert red_mask(img)[max(r - 1, 0) : r + 2, max(c - 1, 0) : c + 2].any()  # lossy, but the object is where the label says


def test_the_generator_modules_import_no_circle_and_stay_small():
    """Every ``datasets_gen`` module is under 400 lines, and no module imports (anywhere in it, also
    inside functions) one that imports it back, directly or through others."""
    import ast

    package = Path(__file__).resolve().parents[1] / "datasets_gen"
    modules = {p.stem: p for p in package.glob("*.py") if p.stem != "__init__"}
    graph = {}
    for name, path in modules.items():
        assert len(path.read_text().splitlines()) < 400, f"{path.name} is too long"
        targets = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module == "datasets_gen":
                targets.update(a.name for a in node.names)  # from datasets_gen import store
            elif isinstance(node, ast.ImportFrom) and (node.module or "").startswith("datasets_gen."):
                targets.add(node.module.split(".")[1])  # from datasets_gen.root import LockedRoot
            elif isinstance(node, ast.Import):
                targets.update(a.name.split(".")[1] for a in node.names if a.name.startswith("datasets_gen."))
        graph[name] = {t for t in targets if t in modules and t != name}

    def reaches(start, goal, seen=()):
        return any(n == goal or (n not in seen and reaches(n, goal, (*seen, n))) for n in graph[start])

    circles = sorted(name for name in graph if reaches(name, name))
    assert not circles, f"modules in an import circle: {circles}"


@pytest.mark.slow
def test_writer_episode_index_equals_lerobots(reference):
    """The generator's writer sessions read the episode index without LeRobot's Arrow cache of the
    statistics columns: what they read must be exactly what LeRobot's ``load_episodes`` returns."""
    from lerobot.datasets.io_utils import load_episodes

    from datasets_gen.serial import load_episode_index

    ours, lerobots = load_episode_index(reference), load_episodes(reference)
    assert ours.features == lerobots.features
    assert ours.to_list() == lerobots.to_list()
    assert len(ours) == 6
