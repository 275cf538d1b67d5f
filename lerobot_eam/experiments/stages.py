"""The cached stages of a run: dataset generation, ``lerobot-train``, ``lerobot-eval``.

Each stage builds its cache entry in the shared cache unless it is complete: a dataset with every
episode, a training with ``checkpoints/last/pretrained_model/model.safetensors``, an evaluation
with ``eval_info.json`` made by the same arguments. Entries are locked (``fcntl``) while being
built, so concurrent invocations never build one twice. The LeRobot commands and the metrics come
from :mod:`lerobot_eam.lerobot_cli`.
"""

from __future__ import annotations

import dataclasses
import logging
import os
import shutil
import time
from pathlib import Path

from datasets_gen.generate import GenerationConfig, generate, read_generation_record
from lerobot_eam.envs.configuration import HOME_IMAGE_KEY, PandaGraspConfig
from lerobot_eam.experiments.config import ExperimentConfig
from lerobot_eam.experiments.curves import cut_log_at_step, log_freq_of, read_last_metrics, read_loss_curve
from lerobot_eam.experiments.plan import ExperimentPaths, TrainPlan, Unit, eval_seed
from lerobot_eam.experiments.specs import VELOCITY_EVAL_ENV, ModelSpec, TestSpec
from lerobot_eam.experiments.store import digest, locked, machine_info, read_json, write_json
from lerobot_eam.experiments.tables import grasp_error_mm
from lerobot_eam.lerobot_cli import (
    EPISODE_LOG,
    YAW_ERROR_KEYS,
    compose_overlays,
    env_fields,
    eval_command,
    eval_key_args,
    eval_metrics,
    evaluated_episodes,
    run_logged,
    seeded_episodes,
)
from lerobot_eam.policies.eam.pick_place import YAW_ERROR_LOG_KEYS

logger = logging.getLogger(__name__)

OVERLAYS_PER_EVAL = 2


def ensure_dataset(gen: GenerationConfig, paths: ExperimentPaths, progress: bool = True) -> dict:
    """Generate the dataset unless it is complete; returns its root, episode counts and generation time."""
    root = Path(gen.root)
    sidecar = root.with_name(root.name + ".json")
    with locked(paths.locks, root.name):
        record = read_generation_record(root) if root.exists() else None
        reused = record is not None and len(record["episodes"]) >= gen.num_episodes
        if not reused:
            logger.info("generating %d demonstrations -> %s", gen.num_episodes, root)
        t0 = time.time()
        # Always through generate(): it returns a complete dataset as is, completes a partial one
        # and refuses one made with other parameters (a count check alone would reuse stale data).
        record = generate(gen, resume=root.exists(), progress=progress and not reused)
        if reused:
            meta = read_json(sidecar) or {}
        else:
            meta = {"generation_s": round(time.time() - t0, 1), "machine": machine_info()}
            write_json(sidecar, meta)
    return {
        "repo_id": gen.repo_id,
        "root": str(root),
        "seed": gen.seed,
        "episodes": len(record["episodes"]),
        "failed_attempts": record["failed_attempts"],
        "generation_s": meta.get("generation_s"),
        "reused": reused,
    }


def ensure_checkpoint(plan: TrainPlan, paths: ExperimentPaths, desc: str) -> dict:
    """Train unless the final checkpoint exists; returns the checkpoint path, training wall time,
    steps and the loss curve of the training log (``[[step, loss], ...]``, :mod:`.curves`)."""
    sidecar = plan.train_dir.with_name(plan.name + ".json")
    log = plan.train_dir.with_name(plan.name + ".log")
    with locked(paths.locks, plan.name):
        if plan.complete:
            meta = read_json(sidecar) or {}
            reused = True
        else:
            if not plan.cmd:
                raise RuntimeError(f"{desc}: no training command (an epoch budget needs its dataset generated first)")
            cmd, resumed_from, before_s = list(plan.cmd), plan.resumable_step, 0.0
            if resumed_from:
                # An interrupted run with a saved checkpoint: lerobot-train goes on from it (same
                # data order and optimizer state) instead of repeating the steps already made.
                logger.info("%s: resuming from the checkpoint at step %d", desc, resumed_from)
                before_s = cut_log_at_step(log, resumed_from, log_freq_of(cmd) or 1)
                cmd = [cmd[0], "--resume=true", f"--config_path={plan.final_checkpoint / 'train_config.json'}"]
            elif plan.train_dir.exists():
                shutil.rmtree(plan.train_dir)  # an unfinished run without a checkpoint: lerobot-train refuses the dir
            # train_s: the whole training, the segments before the resume (to their checkpoint) included.
            train_s = before_s + run_logged(cmd, log, desc, append=bool(resumed_from))
            meta = {"train_s": round(train_s, 1), "cmd": list(plan.cmd), "machine": machine_info(),
                    "threads": os.environ.get("OMP_NUM_THREADS"), "finished_at": time.strftime("%Y-%m-%d %H:%M:%S"),
                    **({"resumed_from_step": resumed_from} if resumed_from else {})}
            write_json(sidecar, meta)
            reused = False
    cmd = meta.get("cmd") or list(plan.cmd)
    log_freq = log_freq_of(cmd)
    return {
        "train_dir": str(plan.train_dir),
        "checkpoint": str(plan.checkpoint),
        "checkpoint_resolved": str(plan.checkpoint.resolve()),
        "train_s": meta.get("train_s"),
        "train_threads": meta.get("threads"),
        "train_machine": meta.get("machine"),
        "seed": plan.seed,
        "steps": next((int(a.split("=", 1)[1]) for a in cmd if a.startswith("--steps=")), None),
        "eval_step": plan.eval_step,
        "loss_curve": read_loss_curve(log, log_freq) if log_freq else [],
        # EAM pick-and-place: how far the angle maps fitted (a plateau above 5 deg is its main failure).
        "final_yaw_errors_deg": read_last_metrics(log, YAW_ERROR_LOG_KEYS),
        "reused": reused,
        "resumed_from_step": meta.get("resumed_from_step"),
        "log": str(log),
    }


def _logs_every_metric(log: Path) -> bool:
    """Whether an episode log has every metric the runner reports. Logs from before ``is_aimed`` or
    the yaw errors existed do not, and their ``is_reached`` / ``is_aimed`` predate the yaw
    condition, so such evaluations are redone."""
    records = seeded_episodes(log)
    return bool(records) and all(k in r for r in records for k in ("is_aimed", *YAW_ERROR_KEYS))


def eval_env(model: ModelSpec, env: PandaGraspConfig, checkpoint: Path) -> PandaGraspConfig:
    """The env ``model`` is evaluated in: ``env``, with the live top camera off for an EAM policy
    that reads only the home image (it plans once from it; rendering dominates a CPU env step);
    for a ``cnn_lstm`` policy ``env`` with :data:`~.specs.VELOCITY_EVAL_ENV` (random start pose,
    wrist camera, the thesis' 150 steps). The seeds place the objects alike either way."""
    if model.policy == "cnn_lstm":
        return dataclasses.replace(env, **VELOCITY_EVAL_ENV)
    if model.policy != "eam":
        return env
    cfg = read_json(checkpoint / "config.json") or {}
    if cfg.get("image_key", HOME_IMAGE_KEY) == HOME_IMAGE_KEY:
        return dataclasses.replace(env, live_camera=False)
    return env


def ensure_eval(cfg: ExperimentConfig, unit: Unit, test: TestSpec, checkpoint: Path, paths: ExperimentPaths,
                async_envs: bool) -> dict:
    """One ``lerobot-eval`` of ``checkpoint`` on ``test`` (skipped if done with the same arguments).

    Evaluations live in the shared cache under a hash of their arguments, so experiments that
    evaluate one checkpoint on one test with the same seeds (``vs_act``'s EAM rows and
    ``sample_sizes``) share one evaluation. Metrics: :func:`lerobot_eam.lerobot_cli.eval_metrics`.
    """
    model = cfg.model(unit.model)
    env = eval_env(model, cfg.test_env(unit.dataset, test.name), checkpoint)
    seed, n, eam = eval_seed(unit.replicate), cfg.eval_episodes, model.policy == "eam"
    key_args = eval_key_args(checkpoint, env, n, seed, OVERLAYS_PER_EVAL if eam else None)
    eval_name = f"{unit.run_id}__{test.name}_{digest(key_args)}"
    eval_dir = paths.shared / "eval" / eval_name
    request = eval_dir / "request.json"
    with locked(paths.locks, eval_name):
        previous = read_json(request)
        if (eval_dir / "eval_info.json").exists() and previous is not None and previous.get("key_args") == key_args \
                and _logs_every_metric(eval_dir / EPISODE_LOG):
            wall_s, reused = previous.get("wall_s"), True
        else:
            if eval_dir.exists():
                shutil.rmtree(eval_dir)
            cmd = eval_command(key_args, eval_dir, min(cfg.eval_batch_size, n), async_envs, overlays=eam)
            wall_s = run_logged(cmd, paths.exp_dir / "logs" / f"{unit.run_id}__{test.name}.eval.log",
                                f"eval {unit.run_id} on {test.name}")
            write_json(request, {"key_args": key_args, "cmd": cmd, "wall_s": round(wall_s, 1)})
            reused = False
        # Still under the lock: another experiment sharing this evaluation must not read or
        # rewrite its overlays while they are being composed.
        episodes = evaluated_episodes(eval_dir, seed, n)
        metrics = eval_metrics(eval_dir, episodes)
        # Kept in the record: a published record must report it after the cache is gone.
        metrics["median_grasp_error_mm"] = grasp_error_mm({"eval_dir": str(eval_dir), **metrics})
        overlays = compose_overlays(eval_dir, episodes, env.workspace, OVERLAYS_PER_EVAL, start_seed=seed,
                                    object_half_size_m=env.object_half_size_m) if eam else []
    return {
        "env": env_fields(env),
        **metrics,
        "eval_s": wall_s,
        "reused": reused,
        "eval_dir": str(eval_dir),
        "overlays": [str(p) for p in overlays],
    }


__all__ = ["ensure_checkpoint", "ensure_dataset", "ensure_eval", "eval_env"]
