"""Running an experiment: datasets -> ``lerobot-train`` -> ``lerobot-eval`` -> run JSONs, resumable.

:func:`run_experiment` plans the units (:mod:`.plan`), generates every missing dataset first, then
trains and evaluates each unfinished unit (:mod:`.stages`), in this process or a pool of
``jobs`` spawned processes, runs the analyses over several checkpoints (:mod:`.analysis`) and
writes the report (:mod:`.report`).
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import multiprocessing
import os
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path

from tqdm import tqdm

from lerobot_eam.experiments.analysis import checkpoint_equivariance, run_post_analyses, time_policies
from lerobot_eam.experiments.archive import DOCS_RESULTS, restore_records
from lerobot_eam.experiments.config import ExperimentConfig
from lerobot_eam.experiments.plan import (
    SCENE_SEED,
    ExperimentPaths,
    Unit,
    dataset_complete,
    is_finished,
    plan_units,
    unit_generation,
    unit_inputs,
)
from lerobot_eam.experiments.report import write_report
from lerobot_eam.experiments.stages import ensure_checkpoint, ensure_dataset, ensure_eval, eval_env
from lerobot_eam.experiments.store import (
    machine_info,
    merge_invocations,
    read_json,
    threads_per_job,
    write_json,
)
from lerobot_eam.lerobot_cli import log_package_to

logger = logging.getLogger(__name__)

ASYNC_ENVS_MIN_EPISODES = 10
THREAD_VARS = ("OMP_NUM_THREADS", "MKL_NUM_THREADS")


def run_unit(cfg: ExperimentConfig, unit: Unit, paths: ExperimentPaths, async_envs: bool = True) -> dict:
    """Train (or reuse) the unit's model, evaluate it on every test, write ``runs/<run_id>.json``."""
    t0 = time.time()
    gen, _, key = unit_inputs(cfg, unit, paths)
    dataset_spec, model = cfg.dataset(unit.dataset), cfg.model(unit.model)
    dataset = ensure_dataset(gen, paths, progress=False)
    plan = unit_inputs(cfg, unit, paths)[1]  # an epoch budget's steps need the dataset's frame count
    train = ensure_checkpoint(plan, paths, f"train {unit.run_id}")
    checkpoint = Path(train["checkpoint"])
    tests = {}
    if cfg.evaluate:
        for test in cfg.tests_for(unit.dataset):
            tests[test.name] = ensure_eval(cfg, unit, test, checkpoint, paths, async_envs)
    analysis = {}
    if (cfg.equivariance is not None and model.policy == "eam") or cfg.latency is not None:
        import torch

        # torch may have been imported before OMP_NUM_THREADS was set for this job.
        torch.set_num_threads(int(os.environ.get("OMP_NUM_THREADS") or 1))
    if cfg.equivariance is not None and model.policy == "eam":
        envs = [cfg.test_env(unit.dataset, t.name) for t in cfg.tests_for(unit.dataset)]
        analysis["equivariance"] = checkpoint_equivariance(checkpoint, envs, cfg.equivariance, SCENE_SEED)
    if cfg.latency is not None:
        env = eval_env(model, cfg.test_env(unit.dataset, cfg.tests_for(unit.dataset)[0].name), checkpoint)
        timed = time_policies({model.name: checkpoint}, env, cfg.latency.episodes, SCENE_SEED)[model.name]
        analysis["latency"] = {**timed, "threads": os.environ.get("OMP_NUM_THREADS"), "machine": machine_info()}
    record = {
        "experiment": cfg.name,
        "quick": cfg.quick_mode,
        "run_id": unit.run_id,
        "unit_key": key,
        "replicate": unit.replicate,
        "config": {
            "tests": [dataclasses.asdict(t) for t in cfg.tests],
            "evaluate": cfg.evaluate,
            "eval_episodes": cfg.eval_episodes,
            "eval_batch_size": cfg.eval_batch_size,
            "equivariance": dataclasses.asdict(cfg.equivariance) if cfg.equivariance else None,
        },
        "dataset": {"name": dataset_spec.name, "spec": dataclasses.asdict(dataset_spec), **dataset},
        "model": {"name": model.name, "spec": dataclasses.asdict(model), **train},
        "tests": tests,
        "analysis": analysis,
        "wall_s": round(time.time() - t0, 1),
        "threads": os.environ.get("OMP_NUM_THREADS"),
        "machine": machine_info(),
        "finished_at": time.strftime("%Y-%m-%d %H:%M:%S"),
    }
    write_json(paths.runs / f"{unit.run_id}.json", record)
    return record


def _quietly(log_path: Path, fn, *args):
    """Run ``fn`` with this process's stdout / stderr and logs in ``log_path`` (parallel workers would
    garble the terminal)."""
    log_path.parent.mkdir(parents=True, exist_ok=True)
    with open(log_path, "a", buffering=1) as f, contextlib.redirect_stdout(f), contextlib.redirect_stderr(f):
        handler = log_package_to(f)
        try:
            return fn(*args)
        finally:
            logging.getLogger("lerobot_eam").removeHandler(handler)


def _worker_unit(cfg, unit, paths, async_envs):
    return _quietly(paths.exp_dir / "logs" / f"{unit.run_id}.run.log", run_unit, cfg, unit, paths, async_envs)


def _worker_dataset(gen, paths):
    return _quietly(paths.exp_dir / "logs" / f"dataset_{Path(gen.root).name}.log", ensure_dataset, gen, paths, False)


@dataclass
class RunSummary:
    """What one invocation did: run ids ran, skipped (finished before) and failed (with the error)."""

    exp_dir: Path
    ran: list[str]
    skipped: list[str]
    failed: dict[str, str]
    wall_s: float


def _pool(jobs: int) -> ProcessPoolExecutor:
    # spawn: torch / MuJoCo state must not be forked into workers.
    return ProcessPoolExecutor(max_workers=jobs, mp_context=multiprocessing.get_context("spawn"))


def run_experiment(cfg: ExperimentConfig, out: str | Path | ExperimentPaths = "results", jobs: int = 1,
                   command: str | None = None, progress: bool = True,
                   docs_root: str | Path | None = DOCS_RESULTS) -> RunSummary:
    """Run every unfinished unit of ``cfg`` (``jobs`` processes), the post-run analyses, then the report.

    ``out``: the results root (standard layout, :meth:`ExperimentPaths.of`) or explicit paths.
    ``docs_root``: where ``publish`` keeps run records (:mod:`.archive`); the records ``out``
    lacks are restored from there first, so published runs are not run again (None: none).
    Each process and its subprocesses get ``OMP_NUM_THREADS = cores // jobs`` (capped by an
    ``OMP_NUM_THREADS`` already set), so ``jobs`` parallel runs do not oversubscribe the cores.
    """
    t_start = time.time()
    paths = out if isinstance(out, ExperimentPaths) else ExperimentPaths.of(cfg, out)
    paths.runs.mkdir(parents=True, exist_ok=True)
    if docs_root is not None:
        restore_records(cfg, paths.exp_dir, docs_root)
    threads = threads_per_job(jobs)
    saved = {var: os.environ.get(var) for var in THREAD_VARS}
    os.environ.update({var: str(threads) for var in THREAD_VARS})  # inherited by workers and every lerobot subprocess
    try:
        return _run_experiment(cfg, paths, jobs, threads, command, progress, t_start)
    finally:
        for var, value in saved.items():
            if value is None:
                os.environ.pop(var, None)
            else:
                os.environ[var] = value


def _run_experiment(cfg: ExperimentConfig, paths: ExperimentPaths, jobs: int, threads: int, command: str | None,
                    progress: bool, t_start: float) -> RunSummary:
    units = plan_units(cfg)
    todo = [u for u in units if not is_finished(cfg, u, paths)]
    skipped = [u.run_id for u in units if u not in todo]
    logger.info("%s: %d runs, %d to run, %d finished (skipped); jobs=%d, OMP_NUM_THREADS=%d -> %s",
                cfg.results_name, len(units), len(todo), len(skipped), jobs, threads, paths.exp_dir)
    failed: dict[str, str] = {}
    ran: list[str] = []
    invocation = {
        "command": command or f"python -m lerobot_eam.experiments run {cfg.name}",
        "started_at": time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(t_start)),
        "wall_s": 0.0,
        "jobs": jobs,
        "threads_per_job": threads,
        "ran": ran,
        "skipped": skipped,
        "failed": failed,
        "machine": machine_info(),
    }

    def finished(run_id: str | None) -> None:
        # The manifest is brought up to date after every run: an invocation killed part-way (a
        # session's end) still accounts for the wall time of the runs it finished.
        if run_id is not None:
            ran.append(run_id)
        invocation["wall_s"] = round(time.time() - t_start, 1)
        _write_invocation(paths.exp_dir / "manifest.json", cfg.name, invocation)

    with contextlib.ExitStack() as stack:
        # One pool for both phases: spawning workers (and their imports) costs seconds each time.
        pool = stack.enter_context(_pool(jobs)) if jobs > 1 and todo else None
        bad_datasets = _generate_datasets(cfg, todo, paths, pool, progress)
        for u in todo:
            root = unit_generation(cfg, u, paths).root
            if root in bad_datasets:
                failed[u.run_id] = f"dataset {root} failed: {bad_datasets[root]}"
        runnable = [u for u in todo if u.run_id not in failed]

        bar = tqdm(total=len(runnable), desc=f"{cfg.results_name} runs", unit="run", disable=not progress or not runnable)
        if pool is None:
            # Async vector envs step episodes in parallel on the free core, but their worker start-up
            # (~10-20 s) outweighs that for a handful of episodes.
            async_envs = cfg.eval_episodes >= ASYNC_ENVS_MIN_EPISODES
            for u in runnable:
                try:
                    run_unit(cfg, u, paths, async_envs=async_envs)
                    finished(u.run_id)
                except (RuntimeError, OSError, ValueError) as e:
                    failed[u.run_id] = str(e)
                    logger.error("run %s failed: %s", u.run_id, e)
                bar.update(1)
        else:
            # Sync vector envs: the jobs already fill the cores.
            futures = {pool.submit(_worker_unit, cfg, u, paths, False): u for u in runnable}
            for fut in as_completed(futures):
                u = futures[fut]
                try:
                    fut.result()
                    finished(u.run_id)
                except Exception as e:  # noqa: BLE001  (a failed run must not stop the others)
                    failed[u.run_id] = f"{type(e).__name__}: {e}"
                    logger.error("run %s failed (log: %s): %s", u.run_id, paths.exp_dir / "logs" / f"{u.run_id}.run.log", e)
                bar.update(1)
        bar.close()

    # Analyses over several checkpoints: serial, in this process (timings must not share the cores).
    if not failed:
        run_post_analyses(cfg, paths, threads)

    finished(None)
    write_report(cfg, paths.exp_dir)
    return RunSummary(exp_dir=paths.exp_dir, ran=ran, skipped=skipped, failed=failed, wall_s=time.time() - t_start)


def _write_invocation(manifest_path: Path, name: str, invocation: dict) -> None:
    """Add ``invocation`` to the manifest, or replace its earlier state, also a published copy of it
    (same :func:`.store.invocation_key`)."""
    manifest = read_json(manifest_path) or {"experiment": name, "invocations": []}
    manifest["invocations"] = merge_invocations(manifest["invocations"], [invocation])  # ties go to the newer
    write_json(manifest_path, manifest)


def _generate_datasets(cfg: ExperimentConfig, todo: list[Unit], paths: ExperimentPaths, pool, progress: bool) -> dict[str, str]:
    """Phase 1: every dataset the remaining runs need, before any training (runs then only read
    them). Returns ``{root: error}`` for datasets that could not be generated."""
    gens = {}
    for u in todo:
        g = unit_generation(cfg, u, paths)
        gens[g.root] = g
    missing = [g for g in gens.values() if not dataset_complete(g)]
    bad: dict[str, str] = {}
    if not missing:
        return bad
    bar = tqdm(total=len(missing), desc=f"{cfg.results_name} datasets", unit="dataset", disable=not progress)
    if pool is None or len(missing) == 1:
        # One dataset is generated serially: splitting its episodes over worker processes is slower
        # end to end, LeRobot's aggregate_datasets merge re-reads the growing data per episode.
        for g in missing:
            try:
                ensure_dataset(g, paths, progress=progress)
            except (RuntimeError, OSError, ValueError) as e:
                bad[g.root] = str(e)
            bar.update(1)
    else:
        futures = {pool.submit(_worker_dataset, g, paths): g for g in missing}
        for fut in as_completed(futures):
            try:
                fut.result()
            except Exception as e:  # noqa: BLE001  (other datasets and their runs go on)
                bad[futures[fut].root] = f"{type(e).__name__}: {e}"
            bar.update(1)
    bar.close()
    for root, err in bad.items():
        logger.error("dataset %s failed: %s", root, err)
    return bad


__all__ = ["RunSummary", "run_experiment", "run_unit"]
