"""``python -m datasets_gen label``: bring your own dataset. Derives each episode's grasp label from the
recorded trajectory and writes a new dataset that the EAM policy trains on as it does on a generator dataset.

From a LeRobotDataset v3 (``--root``: any robot's recording: a perspective top camera, a Cartesian
or a joint-space state, a gripper signal, no labels; never modified) it writes ``--out``:

- ``grasp_target`` [x, y, z, yaw] (base frame, m, rad; yaw in [-pi/2, pi/2)): the TCP pose at the
  episode's close frame (:mod:`datasets_gen.label_source`), from the Cartesian state or by forward
  kinematics through ``--mjcf`` (:mod:`datasets_gen.kinematics`), in every frame;
- ``action`` [x, y, z, yaw, gripper]: the label's x, y, z, yaw in every frame, as the generator's
  actions hold the grasp's x, y, yaw (what EAM trains on), with the gripper command 0 before the
  close frame and 1 from it; the recorded motion is not kept (the source still has it);
- ``observation.state`` [x, y, z, yaw, gripper]: the TCP of every frame (the same source) and the
  gripper, 0 open .. 1 closed;
- ``observation.images.top_home``: the episode's first frame of ``--image-key`` (the scene before
  the arm reaches in), rectified onto the workspace grid with ``--calibration``
  (:class:`lerobot_eam.rectify.Rectifier`, the policy's own warp, from the plane
  ``--rectify-height-m``), in every frame.

Its generation record (``meta/eam_generation.json``, expert ``label``) holds the env of the grid
(the source's recorded env, or the defaults, with the orthographic camera: the images *are* the
grid now, so ``lerobot-train`` takes no ``--policy.calibration``) and under ``label`` the source,
the calibration (its file, SHA-256 and contents), the plane, the gripper signal, the kinematics and
the episodes it skipped with the reason. The dataset is written beside ``--out`` and renamed into
place when complete: an error or a kill leaves nothing at ``--out``.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import shutil
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

from datasets_gen import store
from datasets_gen.config import dataset_features
from datasets_gen.kinematics import (
    BUILTIN_PANDA,
    CartesianState,
    KinematicsError,
    builtin_panda_model,
    cartesian_dims,
    joint_kinematics,
    load_mjcf,
)
from datasets_gen.label_source import (
    MIN_CLOSE_FRACTION,
    LabelError,
    check_signal_range,
    image_size,
    label_episode,
    read_info,
    resolve_gripper,
    resolve_image_key,
    vector_names,
)
from datasets_gen.options import cli
from datasets_gen.record import write_record
from datasets_gen.root import LockedRoot, swap_paths
from lerobot_eam.camera_model import CALIBRATE_COMMAND, CalibrationError, load_calibration
from lerobot_eam.envs.configuration import GENERATION_FILE, OBJECTS, PandaGraspConfig
from lerobot_eam.envs.features import GRASP_TARGET_KEY, HOME_IMAGE_KEY
from lerobot_eam.envs.perspective import PERSPECTIVE, PERSPECTIVE_FIELDS, PerspectiveCamera
from lerobot_eam.envs.schedule import GRIPPER_CLOSED, GRIPPER_OPEN

logger = logging.getLogger(__name__)
LABEL_EXPERT = "label"
CALIBRATION_FIX = (f"make one with `{CALIBRATE_COMMAND} --render <the recording's --env.* camera flags> --out calibration.json` "
                   f"(sim) or `{CALIBRATE_COMMAND} --image photo.png --out calibration.json` (a real camera; docs/camera.md)")


@dataclass
class LabelOptions:
    """The flags of ``python -m datasets_gen label`` (each default is the field's)."""

    root: str = field(metadata=cli("the source LeRobotDataset v3 (read only)"))
    out: str = field(metadata=cli("the labelled dataset to write (must not exist)"))
    calibration: str = field(metadata=cli("calibration.json of the camera of --image-key (python -m lerobot_eam.calibrate)"))
    repo_id: str | None = field(default=None, metadata=cli("the new dataset's id (default: <source owner>/<--out's name>)"))
    image_key: str | None = field(default=None, metadata=cli(
        "the top camera (default observation.images.top_home, else observation.images.top); each episode's first frame "
        "is rectified"))
    gripper: str | None = field(default=None, metadata=cli(
        "the gripper signal FEATURE:DIM (DIM an index or a name), e.g. action:7 (default: the first action, else "
        "observation.state, dimension named like 'gripper')"))
    gripper_closed: str = field(default="auto", metadata=cli(
        "which way the signal closes: auto (away from the episode's first frame), high or low",
        choices=("auto", "high", "low")))
    mjcf: str | None = field(default=None, metadata=cli(
        "the robot's MJCF model for a joint-space state (world frame = robot base frame; default for a --record "
        "joints dataset of the generator: the repository's Panda)"))
    joints: str | None = field(default=None, metadata=cli(
        "comma-separated MJCF joints of the state's first dimensions (default: the state dimensions named after joints)"))
    joint_units: str = field(default="rad", metadata=cli("the state's hinge-joint unit", choices=("rad", "deg")))
    tcp_site: str = field(default="tcp", metadata=cli("the MJCF site at the TCP (its +z the approach axis)"))
    tcp_offset_m: str = field(default="0,0,0", metadata=cli(
        "the TCP in --tcp-site's frame, 'dx,dy,dz', m (a negative first value: --tcp-offset-m=-0.01,0,0)"))
    grid_size: int | None = field(default=None, metadata=cli(
        "side of the rectified image = action map, px, a multiple of 16 (default: the source image's side)"))
    rectify_height_m: float | None = field(default=None, metadata=cli(
        "height above the table the grid is rectified from, m (default: the object's top, 2 x its grasp height, as "
        "--policy.rectify_height_m; evaluate with the same value)"))
    object: str | None = field(default=None, metadata=cli(
        "the object, for its grasp yaw period and height (default: the source's recorded one, else rect)", choices=OBJECTS))
    workspace_x_min_m: float | None = field(default=None, metadata=cli("workspace rectangle, base frame, m (default: the source's, else 0.25)"))
    workspace_x_max_m: float | None = field(default=None, metadata=cli("(default: the source's, else 0.75)"))
    workspace_y_min_m: float | None = field(default=None, metadata=cli("(default: the source's, else -0.25)"))
    workspace_y_max_m: float | None = field(default=None, metadata=cli("(default: the source's, else 0.25)"))
    no_progress: bool = field(default=False, metadata=cli("no progress bar", action="store_true"))


def _check_paths(src: Path, dst: Path) -> None:
    if dst.exists() or dst.is_symlink():
        raise LabelError(f"--out {dst} already exists: label never overwrites; choose a new --out (or delete it)")
    s, d = src.resolve(), dst.resolve()
    if d == s or s in d.parents:
        raise LabelError(f"--out {dst} is inside --root {src}, which label never writes to: choose --out outside it")


def _read_calibration(path: str, info: dict, key: str):
    try:
        camera = load_calibration(path)
    except CalibrationError as e:
        if not Path(path).is_file():
            raise LabelError(f"--calibration {path}: no such file; {CALIBRATION_FIX}") from None
        raise LabelError(f"--calibration {path}: {e}") from None
    w, h = image_size(info, key)
    if (camera.width_px, camera.height_px) != (w, h):
        raise LabelError(
            f"--calibration {path} is for {camera.width_px}x{camera.height_px} px images but the dataset's {key} is "
            f"{w}x{h} px: calibrate the camera at {w}x{h} (`{CALIBRATE_COMMAND} --render --env.image_size={w} ... --out "
            f"calibration.json`, or `--image <a {w}x{h} photo>`), or pass the --image-key it is for")
    return camera


def _source_record(src: Path) -> dict | None:
    path = src / GENERATION_FILE
    return json.loads(path.read_text()) if path.is_file() else None


def _check_camera(src: Path, src_record: dict | None, camera, opts: LabelOptions) -> None:
    """A generator dataset says which camera recorded it: refuse the orthographic one (its images are the grid
    already, no calibration describes them) and warn when the calibration is of another pose than the recorded one."""
    env = src_record["identity"]["env"] if src_record else None
    if env is None:
        return
    recorded = PandaGraspConfig.from_dict({k: v for k, v in env.items() if k in PandaGraspConfig().to_dict()})
    if recorded.camera != PERSPECTIVE:
        raise LabelError(f"--root {src} was recorded by the orthographic top camera (its {GENERATION_FILE}): its images "
                         "are the workspace grid already and no --calibration describes them; label perspective recordings")
    if recorded.camera_jitter_m == 0 and recorded.camera_jitter_deg == 0:
        true_position = PerspectiveCamera.from_config(recorded).camera_model(camera.width_px).position_m
        off_m = float(np.linalg.norm(true_position - camera.position_m))
        if off_m > 0.02:  # a calibration of another camera, or an inaccurate one: the labels' images will be off
            logger.warning("--calibration %s puts the camera %.0f mm from where %s recorded it", opts.calibration,
                           1000 * off_m, GENERATION_FILE)


def _labelled_env(src_record: dict | None, info: dict, key: str, opts: LabelOptions) -> PandaGraspConfig:
    """The env whose orthographic camera renders what the rectified grid shows: the source's recorded env (else
    the defaults) with the orthographic top camera, only the home view, the grid's size and the source's fps."""
    default = PandaGraspConfig()
    env = src_record["identity"]["env"] if src_record else {}
    known = {k: v for k, v in env.items() if k in default.to_dict()}
    w, h = image_size(info, key)
    grid = opts.grid_size or (w if w == h else None)
    if grid is None or grid % 16 or not 16 <= grid <= 1024:
        raise LabelError(f"--grid-size {grid or '(default: the image side)'}: the rectified image needs a square side, a "
                         f"multiple of 16 px (EAM's network halves it 4 times), the source's {key} is {w}x{h}: pass "
                         "--grid-size 64 (or 32, 96, 128 ...)")
    fields = {**known, "camera": default.camera, **{k: getattr(default, k) for k in PERSPECTIVE_FIELDS},
              "markers": False, "live_camera": False, "home_camera": True, "wrist_camera": False, "depth_camera": False,
              "image_size": grid, "fps": int(info["fps"]), "episode_log": None}
    fields["object"] = opts.object or known.get("object", "rect")
    for name in ("workspace_x_min_m", "workspace_x_max_m", "workspace_y_min_m", "workspace_y_max_m"):
        if getattr(opts, name) is not None:
            fields[name] = getattr(opts, name)
    try:
        return PandaGraspConfig(**fields)
    except ValueError as e:
        raise LabelError(f"the labelled dataset's env is invalid ({e}): check --object and --workspace-*") from None


def _pose_source(info: dict, src_record: dict | None, opts: LabelOptions):
    names = vector_names(info, "observation.state")
    if not names:
        raise LabelError("the dataset has no observation.state vector: label reads the TCP pose (or the joints) from it")
    dims = cartesian_dims(names)
    if dims is not None:
        if opts.mjcf is not None:
            logger.warning("--mjcf %s is not used: observation.state is a Cartesian TCP pose (x, y, z, yaw)", opts.mjcf)
        return CartesianState(dims)
    sim_joints = bool(src_record) and src_record["identity"].get("record") == "joints"
    if opts.mjcf is None and not sim_joints:
        raise LabelError(
            f"observation.state holds joint positions ({', '.join(names)}), not a TCP pose (x, y, z, yaw): pass --mjcf "
            "robot.xml, the robot's MJCF model (its world frame the robot base frame), with --tcp-site (and --joints "
            "where the state's names are not the model's joints)")
    try:
        model, source = (load_mjcf(opts.mjcf), str(opts.mjcf)) if opts.mjcf else (builtin_panda_model(), BUILTIN_PANDA)
        return joint_kinematics(model, source, names, opts.joints, opts.tcp_site, opts.tcp_offset_m, opts.joint_units)
    except KinematicsError as e:
        raise LabelError(str(e)) from None


def label(opts: LabelOptions, progress: bool = True) -> dict:
    """Write ``opts.out``, the labelled copy of ``opts.root``; returns its generation record. Raises
    :class:`LabelError` (naming the flag that fixes it) before anything is written."""
    src, dst = Path(opts.root), Path(opts.out)
    _check_paths(src, dst)
    info = read_info(src)
    key = resolve_image_key(info, opts.image_key)
    camera = _read_calibration(opts.calibration, info, key)
    gripper = resolve_gripper(info, opts.gripper, opts.gripper_closed)
    src_record = _source_record(src)
    _check_camera(src, src_record, camera, opts)
    env = _labelled_env(src_record, info, key, opts)
    poses = _pose_source(info, src_record, opts)
    plane_m = 2 * env.grasp_height_m if opts.rectify_height_m is None else opts.rectify_height_m
    if not 0.0 <= plane_m <= 0.2:
        raise LabelError(f"--rectify-height-m must be a height above the table in [0, 0.2] m, got {plane_m}")
    owner = (src_record["identity"]["repo_id"].split("/")[0] if src_record else "local")
    repo_id = opts.repo_id or f"{owner}/{dst.name}"
    with LockedRoot(dst, name_errors=False):
        _check_paths(src, dst)  # again, under the lock
        new = swap_paths(dst)[0]
        shutil.rmtree(new, ignore_errors=True)
        try:
            record = _write(src, new, info, key, camera, gripper, poses, env, plane_m, repo_id, opts, src_record, progress)
            os.replace(new, dst)
        except OSError as e:
            shutil.rmtree(new, ignore_errors=True)
            raise LabelError(f"cannot write --out {dst}: {e}") from e
        except BaseException:
            shutil.rmtree(new, ignore_errors=True)
            raise
    return record


def _write(src, new, info, key, camera, gripper, poses, env, plane_m, repo_id, opts, src_record, progress) -> dict:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from lerobot_eam.rectify import Rectifier

    source_id = src_record["identity"]["repo_id"] if src_record else f"local/{src.name}"
    try:
        ds = LeRobotDataset(source_id, root=src, video_backend="pyav")
        columns = sorted({"observation.state", gripper.feature})
        vectors = ds.hf_dataset.select_columns(columns).with_format("numpy")[:]
    except Exception as e:  # noqa: BLE001  (LeRobot's loaders raise many kinds; the user needs the one line)
        raise LabelError(f"--root {src} does not load as a LeRobotDataset ({type(e).__name__}: {e}); `python -m "
                         "datasets_gen repair --root` checks a generator dataset's files") from e
    signal_all = np.asarray(vectors[gripper.feature], dtype=np.float64)[:, gripper.dim]
    min_change = MIN_CLOSE_FRACTION * check_signal_range(signal_all, gripper)
    state_names = vector_names(info, "observation.state")
    state_gripper = state_names.index("gripper") if isinstance(poses, CartesianState) and "gripper" in state_names else None
    rectifier = Rectifier(camera, env.workspace, plane_m)
    episodes = ds.meta.episodes
    out = LeRobotDataset.create(repo_id, fps=int(info["fps"]), features=dataset_features(env, video=False), root=new,
                                use_videos=False, robot_type=info.get("robot_type"))
    labelled, skipped = [], []
    bar = tqdm(range(len(episodes)), desc=f"label -> {repo_id}", unit="ep", disable=not progress)
    try:
        for i in bar:
            a, b = int(episodes["dataset_from_index"][i]), int(episodes["dataset_to_index"][i])
            states = np.asarray(vectors["observation.state"][a:b], dtype=np.float64)
            grip = None if state_gripper is None else states[:, state_gripper]
            result = label_episode(int(episodes["episode_index"][i]), states, signal_all[a:b], grip, poses,
                                   gripper.closed, min_change, env.workspace)
            if isinstance(result, str):
                skipped.append({"source_episode": int(episodes["episode_index"][i]), "reason": result})
                logger.warning("episode %d not labelled: %s", episodes["episode_index"][i], result)
                bar.set_postfix(skipped=len(skipped))
                continue
            image = (ds[a][key].permute(1, 2, 0).numpy() * 255.0).round().clip(0, 255).astype(np.uint8)
            _add_episode(out, result, rectifier.image_np(image), episodes["tasks"][i][0])
            labelled.append(result)
    finally:
        bar.close()
        out.finalize()
    if not labelled:
        reasons = "; ".join(f"episode {s['source_episode']}: {s['reason']}" for s in skipped[:5])
        raise LabelError(f"no episode of --root {src} could be labelled ({reasons}{' ...' if len(skipped) > 5 else ''})")
    record = _record(src, repo_id, env, labelled, skipped, opts, key, gripper, poses, plane_m, src_record, len(episodes))
    write_record(new, record)
    _write_card(new, record)
    images = new / "images"
    if images.is_dir() and not any(p.is_file() for p in images.rglob("*")):
        shutil.rmtree(images)  # the writer's temporary PNG folders, empty once the episodes are embedded
    return record


def _add_episode(out, lab, top_home: np.ndarray, task: str) -> None:
    grasp = lab.grasp.astype(np.float32)
    for t in range(len(lab.tcp)):
        closed = GRIPPER_CLOSED if t >= lab.close else GRIPPER_OPEN
        out.add_frame({
            HOME_IMAGE_KEY: top_home,
            "observation.state": np.array([*lab.tcp[t], lab.gripper[t]], dtype=np.float32),
            "action": np.array([*grasp, closed], dtype=np.float32),
            GRASP_TARGET_KEY: grasp,
            "task": task,
        })
    import datasets

    datasets.disable_progress_bars()  # LeRobot's "Map" bar per saved episode would drown ours
    out.save_episode()


def _record(src, repo_id, env, labelled, skipped, opts, key, gripper, poses, plane_m, src_record, total) -> dict:
    calibration = Path(opts.calibration)
    data = json.loads(calibration.read_text())
    return {
        "identity": {"repo_id": repo_id, "expert": LABEL_EXPERT, "env": env.identity_dict()},
        "num_episodes": len(labelled), "first_episode": 0, "failed_attempts": 0,
        "episodes": [{"source_episode": e.source_episode, "close_frame": e.close, "frames": len(e.tcp),
                      GRASP_TARGET_KEY: [round(float(v), 6) for v in e.grasp]} for e in labelled],
        "label": {
            "source": str(src.resolve()), "source_episodes": total,
            "source_env": src_record["identity"]["env"] if src_record else None,
            "calibration": {"file": str(calibration.resolve()), "sha256": hashlib.sha256(calibration.read_bytes()).hexdigest(),
                            "data": data},
            "image_key": key, "image_frame": 0, "rectify_height_m": plane_m, "gripper": gripper.describe(),
            "kinematics": poses.describe(), "skipped": skipped,
            "options": {k: v for k, v in asdict(opts).items() if k not in ("no_progress",)},
        },
    }


def _write_card(root: Path, record: dict) -> None:
    lab = record["label"]
    skipped = "".join(f"\n  - source episode {s['source_episode']}: {s['reason']}" for s in lab["skipped"])
    lines = [
        f"# {record['identity']['repo_id']}", "",
        f"Grasp labels derived with `python -m datasets_gen label` (lerobot-eam) from `{lab['source']}`.", "",
        f"- episodes: {record['num_episodes']} of the source's {lab['source_episodes']} labelled "
        f"({len(lab['skipped'])} skipped){skipped}",
        f"- `{GRASP_TARGET_KEY}`: [x, y, z, yaw] of the TCP at the frame the gripper closes ({lab['gripper']['feature']}"
        f"[{lab['gripper']['dim']}]), base frame, m, rad; also `action` [:4] in every frame",
        f"- TCP from: {json.dumps(lab['kinematics'])}",
        f"- `{HOME_IMAGE_KEY}`: the first frame of the source's `{lab['image_key']}`, rectified onto the workspace grid "
        f"from {lab['rectify_height_m']:g} m above the table with `{lab['calibration']['file']}` "
        f"(sha256 {lab['calibration']['sha256'][:12]})",
        "- train without --policy.calibration (the images are the grid); evaluate a perspective env with it", "",
    ]
    store.write_atomic(root / "README.md", "\n".join(lines))


__all__ = ["LABEL_EXPERT", "LabelError", "LabelOptions", "label"]
