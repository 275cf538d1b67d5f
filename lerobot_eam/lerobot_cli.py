"""The one module that runs LeRobot's CLIs: ``lerobot-train`` and ``lerobot-eval`` as subprocesses.

It builds their command lines (draccus flags), runs them with their output in a log file and a
progress bar fed by LeRobot's own tqdm counters, reads the env's episode log that ``lerobot-eval``
writes (``--env.episode_log``), computes an evaluation's metrics from it and redraws the policy's
overlays with the true object centre. What to run, seeds and caching are
:mod:`lerobot_eam.experiments`' business; the README's main job (:mod:`lerobot_eam.pipeline`) is
a preset of those experiments.

Metrics (counts over an evaluation's seeded episodes, and the same as percent of episodes):
``is_reached`` (thesis metric: TCP inside the grasp region when the gripper closes, with its yaw
within the env's ``yaw_tolerance_deg``), ``is_aimed`` (the commanded grasp point inside it and the
commanded yaw within the tolerance: the policy's accuracy without the arm's physics) and
``is_success`` (lifted and held); and the yaw errors at the close, per episode and their medians
(degrees, modulo the object's grasp period; see
:class:`lerobot_eam.envs.panda_grasp.PandaGraspEnv`). The thesis' velocity-baseline metrics
(chapter 6): ``is_thesis_success`` (TCP inside the grasp region when the policy stopped, i.e.
first closed the gripper, or at the episode's last step if it never did), ``is_stopped`` and the
stopping accuracy of Eq. 6.1 (:func:`stopping_accuracy`). Since the yaw condition exists a fixed-yaw
policy on rotated rectangles is reached / aimed only where the rotation is within the tolerance.
"""

from __future__ import annotations

import json
import logging
import os
import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from lerobot_eam.envs.configuration import PandaGraspConfig
from lerobot_eam.viz import save_map_overlay
from lerobot_eam.workspace import Workspace

logger = logging.getLogger(__name__)

REPO_ROOT = Path(__file__).resolve().parents[1]
EVAL_SEED = 1000  # lerobot-eval's default seed: episode i uses seed EVAL_SEED + i
EPISODE_LOG = "episodes.jsonl"  # the env's episode log inside an evaluation's output dir
# Passed on every lerobot-eval command line, default or not, so a command says what it evaluates.
ALWAYS_PASSED_ENV_FIELDS = ("object", "rotation", "region", "distractors")
# LeRobot's outer bars only ("Training", "Stepping through eval batches"), not the per-rollout ones.
_PROGRESS = re.compile(rb"(?:Training|Stepping through eval batches): +\d+%\|[^|]*\| *(\d+)/(\d+)")


def log_package_to(stream) -> logging.Handler:
    """Show this package's INFO messages on ``stream`` (a CLI's terminal, a worker's log file)
    instead of where an earlier call sent them; returns the handler."""
    package = logging.getLogger("lerobot_eam")
    for old in [h for h in package.handlers if h.get_name() == __name__]:
        package.removeHandler(old)
    handler = logging.StreamHandler(stream)
    handler.set_name(__name__)
    handler.setFormatter(logging.Formatter("[%(name)s] %(message)s"))
    package.addHandler(handler)
    package.setLevel(logging.INFO)
    package.propagate = False  # a root handler (some libraries install one) would print every line twice
    return handler


def lerobot_bin(name: str) -> str:
    """Path of a console script (``lerobot-train``...) of the running interpreter's venv."""
    candidate = Path(sys.executable).parent / name
    return str(candidate) if candidate.exists() else name


def cli_value(v) -> str:
    """A JSON value as LeRobot's draccus CLI reads it (``null``, ``true``, numbers, strings)."""
    if v is None:
        return "null"
    if isinstance(v, bool):
        return "true" if v else "false"
    return str(v)


# ---------------------------------------------------------------------------------------------
# command lines
# ---------------------------------------------------------------------------------------------
def env_fields(env: PandaGraspConfig) -> dict:
    """``env`` as ``--env.*`` values: :data:`ALWAYS_PASSED_ENV_FIELDS`, then every other field
    that differs from :class:`PandaGraspConfig`'s default (in field order)."""
    full, defaults = env.to_dict(), PandaGraspConfig().to_dict()
    out = {k: full[k] for k in ALWAYS_PASSED_ENV_FIELDS}
    out.update({k: v for k, v in full.items() if k not in ALWAYS_PASSED_ENV_FIELDS and v != defaults[k]})
    return out


def env_cli_args(env: PandaGraspConfig) -> list[str]:
    """The ``--env.*`` flags of ``env`` (see :func:`env_fields`)."""
    return [f"--env.{k}={cli_value(v)}" for k, v in env_fields(env).items()]


def train_command(policy: str, policy_args: dict, repo_id: str, root: str | Path, output_dir: Path, *, steps: int,
                  batch_size: int, seed: int, num_workers: int, job_name: str, save_freq: int | None = None) -> list[str]:
    """``lerobot-train --policy.type=<policy> --policy.<k>=<v> ...`` on a local dataset, CPU, no hub, no wandb;
    a checkpoint every ``save_freq`` steps, by default only the final one (``checkpoints/last``). Depth, if the dataset has any,
    is read in metres (LeRobot's default is millimetres), the unit the env gives evaluations."""
    cmd = [lerobot_bin("lerobot-train"), f"--policy.type={policy}"]
    cmd += [f"--policy.{k}={cli_value(v)}" for k, v in policy_args.items()]
    cmd += [
        f"--dataset.repo_id={repo_id}", f"--dataset.root={root}", "--dataset.depth_output_unit=m",
        f"--output_dir={output_dir}",
        f"--steps={steps}", f"--batch_size={batch_size}", f"--save_freq={save_freq or steps}",
        f"--log_freq={max(1, min(100, steps // 4))}", f"--num_workers={num_workers}", f"--seed={seed}",
        "--policy.device=cpu", "--policy.push_to_hub=false", "--wandb.enable=false", f"--job_name={job_name}",
    ]
    return cmd


def eval_key_args(checkpoint: Path, env: PandaGraspConfig, n_episodes: int, seed: int,
                  max_overlays: int | None) -> list[str]:
    """The ``lerobot-eval`` arguments that determine its result (output paths and vectorisation do not)."""
    args = [f"--policy.path={checkpoint}", "--env.type=eam_panda", *env_cli_args(env),
            f"--eval.n_episodes={n_episodes}", f"--seed={seed}"]
    if max_overlays is not None:
        args.append(f"--policy.max_overlays={max_overlays}")
    return args


def eval_command(key_args: list[str], output_dir: Path, batch_size: int, async_envs: bool, overlays: bool) -> list[str]:
    """``lerobot-eval`` with ``key_args``, the env's episode log in ``output_dir/episodes.jsonl`` and,
    with ``overlays`` (EAM policies), the policy's overlays in ``output_dir/overlays``."""
    cmd = [lerobot_bin("lerobot-eval"), *key_args, f"--eval.batch_size={batch_size}",
           f"--eval.use_async_envs={cli_value(async_envs)}", f"--output_dir={output_dir}",
           f"--env.episode_log={output_dir / EPISODE_LOG}"]
    if overlays:
        cmd.append(f"--policy.overlay_dir={output_dir / 'overlays'}")
    return cmd


# ---------------------------------------------------------------------------------------------
# running
# ---------------------------------------------------------------------------------------------
def run_logged(cmd: list[str], log_path: Path, desc: str, append: bool = False) -> float:
    """Run a LeRobot command, its output to ``log_path`` (after what it holds with ``append``);
    returns wall seconds. Raises with the log tail."""
    log_path.parent.mkdir(parents=True, exist_ok=True)
    logger.info("%s: %s (log: %s)", desc, " ".join(cmd), log_path)
    t0 = time.time()
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    with open(log_path, "a" if append else "w") as log:
        proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=env, cwd=REPO_ROOT)
        _follow_progress(proc, log_path, desc)
    if proc.returncode != 0:
        tail = log_path.read_text()[-3000:]
        raise RuntimeError(f"{desc} failed (exit {proc.returncode}); last lines of {log_path}:\n{tail}")
    return time.time() - t0


def _follow_progress(proc: subprocess.Popen, log_path: Path, desc: str) -> None:
    """Wait for ``proc``, showing a progress bar fed by the tqdm counters LeRobot writes to the log."""
    from tqdm import tqdm

    bar = None
    while proc.poll() is None:
        time.sleep(1.0)
        hits = _PROGRESS.findall(log_path.read_bytes()[-65536:])
        if hits:
            done, total = (int(v) for v in hits[-1])
            if bar is None or bar.total != total:
                if bar is not None:
                    bar.close()
                bar = tqdm(total=total, desc=f"  {desc}", leave=False)
            bar.n = done
            bar.refresh()
    if bar is not None:
        bar.close()


# ---------------------------------------------------------------------------------------------
# episode logs, metrics, overlays
# ---------------------------------------------------------------------------------------------
def seeded_episodes(log_path: Path) -> list[dict]:
    """Episode records of lerobot-eval's episodes, by seed (auto-reset leftovers have no seed)."""
    if not log_path.exists():
        return []
    recs = [json.loads(line) for line in log_path.read_text().splitlines() if line.strip()]
    return sorted((r for r in recs if r["seed"] is not None), key=lambda r: r["seed"])


def evaluated_episodes(eval_dir: Path, seed: int, n_episodes: int) -> list[dict]:
    """The ``n_episodes`` episodes of seeds ``seed..seed + n - 1`` (lerobot-eval runs whole vector-env
    batches: episodes past n are dropped); RuntimeError when some are missing."""
    log = eval_dir / EPISODE_LOG
    episodes = [r for r in seeded_episodes(log) if seed <= r["seed"] < seed + n_episodes]
    if len(episodes) != n_episodes:
        raise RuntimeError(f"{log}: {len(episodes)} logged episodes with seeds {seed}..{seed + n_episodes - 1}, "
                           f"expected {n_episodes}")
    return episodes


# Per-episode yaw errors of the env's episode log, degrees: TCP vs object, command vs object at reset.
YAW_ERROR_KEYS = ("yaw_error_deg", "cmd_yaw_error_deg")
# Per-episode height errors, millimetres: |TCP z - the object's grasp height| and the same for the
# commanded z, at the close. Not required of a cached evaluation (logs from before them stay valid).
HEIGHT_ERROR_KEYS = ("height_error_mm", "cmd_height_error_mm")
# Per released primitive of a pick-and-place episode: the placed object at rest against its nearest
# goal slot, centre distance in mm and yaw error in degrees (the episode log's ``primitives``).
PLACE_ERROR_KEYS = ("place_error_mm", "place_yaw_error_deg")


def _median_or_none(values: list | None) -> float | None:
    kept = [v for v in values or [] if v is not None]
    return float(np.median(kept)) if kept else None


def stopping_accuracy(episodes: list[dict]) -> float | None:
    """Thesis Eq. 6.1, A_s = C_ts / C_t: of the episodes that succeeded by the thesis' metric
    (``is_thesis_success``), the fraction, in [0, 1], that succeeded by stopping (``is_stopped``)
    rather than by ending inside the grasp region; None when none succeeded.

    ``episodes``: rows of the env's episode log (``--env.episode_log``), e.g. from
    :func:`evaluated_episodes`.

    Example:
        >>> stopping_accuracy([{"is_thesis_success": True, "is_stopped": True},
        ...                    {"is_thesis_success": True, "is_stopped": False},
        ...                    {"is_thesis_success": False, "is_stopped": True}])
        0.5
    """
    successful = [r for r in episodes if r["is_thesis_success"]]
    if not successful:
        return None
    return sum(bool(r["is_stopped"]) for r in successful) / len(successful)


def eval_metrics(eval_dir: Path, episodes: list[dict]) -> dict:
    """Counts and percentages of reached / lifted / aimed ``episodes`` (aimed: None for logs from before
    the metric existed), with lerobot-eval's own ``pc_success`` and ``eval_s`` from ``eval_info.json``.

    Yaw errors (degrees): ``yaw_error_deg`` / ``cmd_yaw_error_deg`` list one value per episode
    (None where the gripper never closed) and ``median_yaw_error_deg`` /
    ``median_cmd_yaw_error_deg`` their medians over the episodes that closed; all None for logs
    from before the yaw errors were logged. The same for the height errors (millimetres,
    :data:`HEIGHT_ERROR_KEYS`): ``height_error_mm`` ... ``median_cmd_height_error_mm``.
    ``thesis_success`` / ``stopped`` (counts), ``is_thesis_success_pct`` and ``stopping_accuracy``
    (:func:`stopping_accuracy`): None for logs from before those metrics existed.
    """
    n = len(episodes)
    info = json.loads((eval_dir / "eval_info.json").read_text())["overall"]
    reached = sum(bool(r["is_reached"]) for r in episodes)
    lifted = sum(bool(r["is_success"]) for r in episodes)
    aimed = sum(bool(r["is_aimed"]) for r in episodes) if all("is_aimed" in r for r in episodes) else None
    yaw = {k: [r[k] for r in episodes] if all(k in r for r in episodes) else None
           for k in (*YAW_ERROR_KEYS, *HEIGHT_ERROR_KEYS)}
    thesis = all("is_thesis_success" in r and "is_stopped" in r for r in episodes)
    thesis_success = sum(bool(r["is_thesis_success"]) for r in episodes) if thesis else None
    return {
        "seeds": [episodes[0]["seed"], episodes[-1]["seed"]],
        "n": n,
        "reached": reached,
        "lifted": lifted,
        "is_reached_pct": 100.0 * reached / n,
        "is_success_pct": 100.0 * lifted / n,
        "aimed": aimed,
        "is_aimed_pct": None if aimed is None else 100.0 * aimed / n,
        **yaw,
        **{f"median_{k}": _median_or_none(v) for k, v in yaw.items()},
        "thesis_success": thesis_success,
        "is_thesis_success_pct": None if thesis_success is None else 100.0 * thesis_success / n,
        "stopped": sum(bool(r["is_stopped"]) for r in episodes) if thesis else None,
        "stopping_accuracy": stopping_accuracy(episodes) if thesis else None,
        "pc_success_lerobot": info.get("pc_success"),
        "lerobot_eval_s": info.get("eval_s"),
        **pick_place_metrics(episodes),
    }


def pick_place_metrics(episodes: list[dict]) -> dict:
    """Per-step rates of pick-and-place episodes (logs with a pick-and-place ``task``), percent of the
    task's primitives: ``picks_lifted_pct`` (picks lifted, at most one a primitive) and
    ``places_ok_pct`` (the most goal slots filled at once); and, listed over every released
    primitive of the episodes in order, :data:`PLACE_ERROR_KEYS` (the released object at rest
    against its nearest slot, mm and degrees; empty for logs from before they were logged).
    ``{}`` for grasp episodes."""
    from lerobot_eam.envs.tasks import PRIMITIVES

    if not episodes or not all(r.get("task") in PRIMITIVES for r in episodes):
        return {}
    per = [PRIMITIVES[r["task"]] for r in episodes]
    released = [p for r in episodes for p in r.get("primitives", []) if "place_error_mm" in p]
    return {
        "picks_lifted_pct": 100.0 * float(np.mean([min(r["picks_lifted"], k) / k for r, k in zip(episodes, per, strict=True)])),
        "places_ok_pct": 100.0 * float(np.mean([r["max_places_ok"] / k for r, k in zip(episodes, per, strict=True)])),
        **{k: [float(p[k]) for p in released] for k in PLACE_ERROR_KEYS},
    }


def compose_overlays(eval_dir: Path, episodes: list[dict], workspace: Workspace, count: int = 4,
                     start_seed: int = EVAL_SEED, object_half_size_m: tuple[float, ...] | None = None) -> list[Path]:
    """Redraw the policy's first overlays with the true object from the env log.

    Overlay ``i`` is the ``i``-th decode of the eval, i.e. the episode with seed ``start_seed + i``
    (the ``--seed`` lerobot-eval ran with). The object is drawn as its outline at its reset yaw
    when ``object_half_size_m`` (the env config's) is given, else as its centre; the decoded grasp
    as an oriented gripper when the overlay's ``.npz`` holds ``decoded_yaw_rad`` (a yaw-predicting
    policy's), else as a point.
    """
    by_seed = {r["seed"]: r for r in episodes}
    out = []
    for i in range(count):
        npz = eval_dir / "overlays" / f"overlay_{i:04d}.npz"
        rec = by_seed.get(start_seed + i)
        if not npz.exists() or rec is None:
            break
        d = np.load(npz)
        tx, ty, tyaw = rec["target_pose"]
        path = eval_dir / f"report_overlay_{i}.png"
        verdict = "lifted" if rec["is_success"] else ("reached" if rec["is_reached"] else "missed")
        if rec.get("yaw_error_deg") is not None:
            verdict += f", yaw error {rec['yaw_error_deg']:.1f} deg"
        decoded_yaw = float(d["decoded_yaw_rad"]) if "decoded_yaw_rad" in d.files else None
        save_map_overlay(
            path, d["image"].astype(np.float32), d["map"], workspace, decoded_xy=tuple(d["decoded_xy"]),
            true_xy=(tx, ty), title=f"episode {i}: {verdict}", decoded_yaw_rad=decoded_yaw, true_yaw_rad=tyaw,
            true_half_size_m=None if object_half_size_m is None else tuple(object_half_size_m[:2]),
        )
        out.append(path)
    return out


__all__ = [
    "EVAL_SEED",
    "HEIGHT_ERROR_KEYS",
    "PLACE_ERROR_KEYS",
    "YAW_ERROR_KEYS",
    "REPO_ROOT",
    "cli_value",
    "compose_overlays",
    "env_cli_args",
    "env_fields",
    "eval_command",
    "eval_key_args",
    "eval_metrics",
    "evaluated_episodes",
    "lerobot_bin",
    "log_package_to",
    "pick_place_metrics",
    "run_logged",
    "seeded_episodes",
    "train_command",
]
