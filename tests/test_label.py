"""`python -m datasets_gen label`: grasp labels derived from a recorded trajectory (bring your own dataset).

The source is what a teleoperated robot records, made in the sim: a perspective top camera,
joint positions and joint actions (`--record joints`), no grasp labels. The same seeds recorded
with `--record tcp` give the sim's TCP at every frame and the generator's own grasp labels.
"""

import hashlib
import os
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from datasets_gen.__main__ import main as cli_main
from datasets_gen.generate import GENERATION_FILE, GenerationConfig, generate
from lerobot_eam.camera_model import save_calibration
from lerobot_eam.envs.configuration import PandaGraspConfig
from lerobot_eam.envs.perspective import PerspectiveCamera
from lerobot_eam.envs.schedule import GraspSchedule

# A teleoperated robot records its live camera (observation.images.top); the sim adds the reset view top_home.
ENV = PandaGraspConfig(object="rect", rotation="random", camera="perspective", image_size=64)
PANDA_XML = """<mujoco model="panda">
  <include file="franka_assets/assets.xml"/>
  <compiler angle="radian" autolimits="true"/>
  <worldbody><body name="robot_base"><include file="franka_assets/chain.xml"/></body></worldbody>
</mujoco>
"""
# gymnasium-robotics' Panda has a site `end_effector` on link 7; the TCP between the finger pads is
# 0.0429 m beyond it along its +z (lerobot_eam.envs.scene.TCP_OFFSET_IN_LINK7_M).
USER_MJCF_FLAGS = ["--tcp-site", "end_effector", "--tcp-offset-m", "0,0,0.0429"]


def _calibration(path: Path, size: int) -> Path:
    """The sim camera's exact calibration at ``size`` px (what `python -m lerobot_eam.calibrate --render` estimates)."""
    save_calibration(path, PerspectiveCamera.from_config(ENV).camera_model(size), reprojection_error_px=0.0)
    return path


def _files(root: Path) -> dict:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(root.rglob("*")) if p.is_file()}


def _run(argv, capsys) -> tuple[int, str, str]:
    rc = cli_main(["label", "--no-progress", *argv])
    out = capsys.readouterr()
    return rc, out.out, out.err


def _info(root: Path) -> dict:
    import json

    return json.loads((root / "meta/info.json").read_text())


def _record(root: Path) -> dict:
    import json

    return json.loads((root / GENERATION_FILE).read_text())


def _image_bytes(root: Path) -> list[bytes]:
    t = pa.concat_tables([pq.read_table(f, columns=["observation.images.top_home"]) for f in sorted((root / "data").glob("*/*.parquet"))])
    return [v["bytes"] for v in t["observation.images.top_home"].to_pylist()]


def _frames(root: Path, key: str) -> np.ndarray:
    tables = [pq.read_table(f, columns=[key, "episode_index"]) for f in sorted((root / "data").glob("*/*.parquet"))]
    t = pa.concat_tables(tables)
    return np.array(t[key].to_pylist(), dtype=np.float64), np.array(t["episode_index"].to_pylist())


@pytest.fixture(scope="module")
def sim(tmp_path_factory):
    """Three episodes recorded in joint space, the same seeds in TCP space, calibrations and a user's MJCF."""
    from lerobot_eam.envs.scene import franka_assets_dir

    base = tmp_path_factory.mktemp("label")
    for record in ("joints", "tcp"):
        generate(GenerationConfig(repo_id=f"me/{record}", root=str(base / record), num_locations=3, env=ENV, record=record),
                 progress=False)
    (base / "mjcf").mkdir()
    os.symlink(franka_assets_dir(), base / "mjcf" / "franka_assets")
    (base / "mjcf" / "panda.xml").write_text(PANDA_XML)
    return {"base": base, "joints": base / "joints", "tcp": base / "tcp", "cal": _calibration(base / "cal64.json", 64),
            "cal32": _calibration(base / "cal32.json", 32), "mjcf": base / "mjcf" / "panda.xml"}


@pytest.fixture(scope="module")
def labelled(sim):
    """The joint-space dataset labelled by forward kinematics through a user's MJCF file, from the live camera's
    first frames (a real robot has no reset view); SRC hashed around it."""
    before = _files(sim["joints"])
    out = sim["base"] / "labelled"
    rc = cli_main(["label", "--root", str(sim["joints"]), "--out", str(out), "--calibration", str(sim["cal"]),
                   "--mjcf", str(sim["mjcf"]), *USER_MJCF_FLAGS, "--image-key", "observation.images.top", "--no-progress"])
    assert rc == 0
    return {"out": out, "before": before, "after": _files(sim["joints"])}


@pytest.mark.slow
def test_the_joint_space_recording_has_joints_and_no_labels(sim):
    feats = _info(sim["joints"])["features"]
    assert "grasp_target" not in feats
    assert feats["observation.state"]["names"][:7] == [f"robot:panda0_joint{i}" for i in range(1, 8)]
    assert feats["action"]["shape"] == [8] and feats["action"]["names"][-1] == "gripper"
    # The same episodes as --record tcp: one scene, one motion, recorded differently.
    assert _record(sim["joints"])["episodes"] == _record(sim["tcp"])["episodes"]


@pytest.mark.slow
def test_fk_labels_are_the_sims_tcp_at_the_close_frame_and_the_generators_grasp(sim, labelled):
    rec = _record(labelled["out"])
    tcp, ep = _frames(sim["tcp"], "observation.state")
    truth = _record(sim["tcp"])["episodes"]
    schedule = GraspSchedule()
    assert [e["source_episode"] for e in rec["episodes"]] == [0, 1, 2]
    for e, gen in zip(rec["episodes"], truth, strict=True):
        # The close is the frame the gripper is told to close: after the approach and the descent.
        assert e["close_frame"] == schedule.approach_steps + schedule.descend_steps
        label = np.array(e["grasp_target"])
        sim_tcp = tcp[ep == e["source_episode"]][e["close_frame"]]
        # The sim's TCP (float32 state, rounded to 1e-6 m in the record): measured <= 0.004 mm, 0.0001 deg.
        np.testing.assert_allclose(label[:3], sim_tcp[:3], atol=5e-5)
        assert abs(np.rad2deg(label[3] - sim_tcp[3])) < 0.01
        # The generator's label is the commanded grasp; the arm tracks it to <= 0.06 mm, 0.0003 deg (measured).
        np.testing.assert_allclose(label[:3], gen["grasp_target"][:3], atol=5e-4)
        assert abs(np.rad2deg(label[3] - gen["grasp_target"][3])) < 0.1


@pytest.mark.slow
def test_the_repositorys_panda_is_the_default_model_and_a_cartesian_state_needs_none(sim, labelled, capsys):
    fk = np.array([e["grasp_target"] for e in _record(labelled["out"])["episodes"]])
    for src, name in ((sim["joints"], "builtin"), (sim["tcp"], "cartesian")):
        rc, _, _ = _run(["--root", str(src), "--out", str(sim["base"] / name), "--calibration", str(sim["cal"])], capsys)
        assert rc == 0
        rec = _record(sim["base"] / name)
        assert rec["label"]["kinematics"]["state"] == ("joints" if name == "builtin" else "cartesian")
        assert rec["label"]["image_key"] == "observation.images.top_home"  # the default where there is one
        np.testing.assert_allclose([e["grasp_target"] for e in rec["episodes"]], fk, atol=5e-5)
    # The live camera's first frame is the reset view (the arm parked outside it): the same rectified image.
    assert _image_bytes(sim["base"] / "builtin") == _image_bytes(labelled["out"])


@pytest.mark.slow
def test_the_labelled_dataset_has_the_generators_features_and_records_its_source(sim, labelled):
    out = labelled["out"]
    strip = lambda feats: {k: (v["dtype"], list(v["shape"]), v["names"]) for k, v in feats.items()}  # noqa: E731
    # A generator dataset of the same scenes with --no-live-camera: the reset view EAM reads, not the live one.
    generator = {k: v for k, v in strip(_info(sim["tcp"])["features"]).items() if k != "observation.images.top"}
    assert strip(_info(out)["features"]) == generator
    action, _ = _frames(out, "action")
    grasp, _ = _frames(out, "grasp_target")
    np.testing.assert_array_equal(action[:, :4], grasp)  # every frame holds the label, as EAM reads it
    rec = _record(out)
    assert rec["identity"]["expert"] == "label"
    assert rec["identity"]["env"].get("camera", "orthographic") == "orthographic"  # the images are the grid
    cal = rec["label"]["calibration"]
    assert cal["file"] == str(sim["cal"].resolve())
    assert cal["sha256"] == hashlib.sha256(sim["cal"].read_bytes()).hexdigest()
    assert rec["label"]["source"] == str(sim["joints"].resolve())


@pytest.mark.slow
def test_the_source_is_never_modified(labelled):
    assert labelled["after"] == labelled["before"]


@pytest.mark.slow
def test_eam_trains_on_the_labelled_dataset_and_evaluates_the_perspective_camera_with_the_calibration(sim, labelled, tmp_path):
    import torch
    from lerobot.configs.default import DatasetConfig
    from lerobot.configs.policies import PreTrainedConfig
    from lerobot.configs.train import TrainPipelineConfig
    from lerobot.datasets import make_dataset
    from lerobot.policies.factory import make_policy, make_policy_config, make_pre_post_processors

    import lerobot_eam  # noqa: F401  (registers `eam`)
    from lerobot_eam.envs.panda_grasp import PandaGraspEnv
    from lerobot_eam.policies.eam.modeling_eam import EAMPolicy

    cfg = TrainPipelineConfig(dataset=DatasetConfig(repo_id="me/labelled", root=str(labelled["out"])),
                              policy=make_policy_config("eam", push_to_hub=False, device="cpu", backbone="unet"))
    cfg.validate()
    dataset = make_dataset(cfg)
    preprocessor, _ = make_pre_post_processors(cfg.policy, dataset_stats=dataset.meta.stats)
    policy = make_policy(cfg.policy, ds_meta=dataset.meta)  # the dataset checks of lerobot-train's start
    batch = next(iter(torch.utils.data.DataLoader(dataset, batch_size=4, shuffle=True,
                                                  generator=torch.Generator().manual_seed(0))))
    loss, _ = policy.forward(preprocessor(batch))
    assert torch.isfinite(loss)
    # lerobot-eval --policy.calibration=calibration.json on the perspective env: the policy rectifies its input.
    policy.save_pretrained(tmp_path / "policy")
    config = PreTrainedConfig.from_pretrained(tmp_path / "policy", cli_overrides=[f"--calibration={sim['cal']}"])
    evaluated = EAMPolicy.from_pretrained(tmp_path / "policy", config=config).eval()
    env = PandaGraspEnv(ENV)
    try:
        obs, _ = env.reset(seed=0)
    finally:
        env.close()
    image = torch.from_numpy(obs["pixels"]["top_home"]).permute(2, 0, 1)[None]
    action = evaluated.select_action({"observation.images.top_home": image,
                                      "observation.state": torch.from_numpy(obs["agent_pos"])[None]})
    assert action.shape == (1, 5) and torch.isfinite(action).all()


def _zero_gripper(src: Path, dst: Path, episodes: set[int]) -> None:
    """A copy of ``src`` whose gripper command stays open in ``episodes`` (their gripper never closes)."""
    import shutil

    shutil.copytree(src, dst, symlinks=True)
    for f in sorted((dst / "data").glob("*/*.parquet")):
        t = pq.read_table(f)
        action = np.array(t["action"].to_pylist(), dtype=np.float32)
        mask = np.isin(np.array(t["episode_index"].to_pylist()), list(episodes))
        action[mask, -1] = 0.0
        i = t.schema.get_field_index("action")
        t = t.set_column(i, t.schema.field(i), pa.array(action.tolist(), type=t.schema.field(i).type))
        pq.write_table(t, f)


@pytest.mark.slow
def test_episodes_it_cannot_label_are_listed_with_the_reason_and_none_is_an_error(sim, capsys):
    src = sim["base"] / "one_never_closes"
    _zero_gripper(sim["joints"], src, {1})
    rc, out, _ = _run(["--root", str(src), "--out", str(sim["base"] / "two"), "--calibration", str(sim["cal"])], capsys)
    assert rc == 0
    assert "not labelled: source episode 1: the gripper never closes" in out
    rec = _record(sim["base"] / "two")
    assert [e["source_episode"] for e in rec["episodes"]] == [0, 2]
    assert [s["source_episode"] for s in rec["label"]["skipped"]] == [1]
    # A gripper read the wrong way round closes in no episode: an error, nothing written.
    dst = sim["base"] / "none"
    rc, _, err = _run(["--root", str(src), "--out", str(dst), "--calibration", str(sim["cal"]), "--gripper-closed", "low"],
                      capsys)
    assert rc == 2 and not dst.exists()
    assert "no episode of --root" in err.strip().splitlines()[-1] and "--gripper-closed" in err


@pytest.fixture(scope="module")
def no_gripper(tmp_path_factory):
    """A one-episode joint-space dataset whose vectors name no gripper (7 joints, 7 joint targets)."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    base = tmp_path_factory.mktemp("no_gripper")
    names = [f"j{i}" for i in range(1, 8)]
    feats = {"observation.images.top_home": {"dtype": "image", "shape": (64, 64, 3), "names": ["height", "width", "channels"]},
             "observation.state": {"dtype": "float32", "shape": (7,), "names": names},
             "action": {"dtype": "float32", "shape": (7,), "names": names}}
    ds = LeRobotDataset.create("me/arm", fps=10, features=feats, root=base / "arm", use_videos=False)
    for t in range(3):
        ds.add_frame({"observation.images.top_home": np.zeros((64, 64, 3), np.uint8), "task": "pick",
                      "observation.state": np.zeros(7, np.float32), "action": np.full(7, float(t), np.float32)})
    ds.save_episode()
    ds.finalize()
    return {"base": base, "root": base / "arm", "cal": _calibration(base / "cal64.json", 64),
            "cal32": _calibration(base / "cal32.json", 32)}


@pytest.mark.parametrize("case, expected", [
    ("missing_calibration", r"--calibration .*missing\.json: no such file; make one with `python -m lerobot_eam\.calibrate"),
    ("other_size", r"--calibration .* is for 32x32 px images but the dataset's observation\.images\.top_home is 64x64 px: "
                   r"calibrate the camera at 64x64"),
    ("no_gripper", r"no gripper signal: no action or observation\.state dimension is named like 'gripper' .*--gripper FEATURE:DIM"),
    ("joints_without_mjcf", r"observation\.state holds joint positions \(j1, .*\), not a TCP pose .*pass --mjcf robot\.xml"),
    ("mjcf_missing", r"--mjcf .*nowhere\.xml: no such file"),
    ("out_exists", r"--out .* already exists: label never overwrites; choose a new --out"),
    ("not_a_dataset", r"--root .* is not a LeRobotDataset: it holds no meta/info\.json; pass the dataset's directory"),
])
def test_clear_errors_name_the_flag_and_write_nothing(case, expected, no_gripper, capsys):
    import re

    base, root = no_gripper["base"], no_gripper["root"]
    out = base / f"out_{case}"
    args = {"--root": str(root), "--out": str(out), "--calibration": str(no_gripper["cal"])}
    extra = []
    if case == "missing_calibration":
        args["--calibration"] = str(base / "missing.json")
    elif case == "other_size":
        args["--calibration"] = str(no_gripper["cal32"])
    elif case in ("joints_without_mjcf", "mjcf_missing"):
        extra = ["--gripper", "action:0"] + (["--mjcf", str(base / "nowhere.xml")] if case == "mjcf_missing" else [])
    elif case == "out_exists":
        out.mkdir()
    elif case == "not_a_dataset":
        (base / "plain").mkdir(exist_ok=True)
        args["--root"] = str(base / "plain")
    before = _files(root)
    rc, _, err = _run([*(v for kv in args.items() for v in kv), *extra], capsys)
    assert rc == 2
    last = err.strip().splitlines()[-1]
    assert last.startswith("error: ") and re.search(expected, last), last
    assert out.exists() == (case == "out_exists") and not any(p.name.startswith(f".{out.name}") for p in base.iterdir())
    assert _files(root) == before
