"""Running an experiment: datasets -> ``lerobot-train`` -> ``lerobot-eval`` -> run JSONs, resumable.

A *run* (unit of work) is one replicate of one cell: (dataset, model, replicate). It trains on its
own dataset and is evaluated on every test condition; its record is ``runs/<run_id>.json`` and a
finished run (JSON present, same inputs) is skipped on a re-run.

Layout under ``--out`` (default ``results/``)::

    <name>[_quick]/runs/<dataset>__<model>__r<k>.json   per-run record (config, metrics, wall times, paths)
    <name>[_quick]/logs/                                 lerobot-eval logs (and per-run logs with --jobs > 1)
    <name>[_quick]/analysis/                             map grids, latency timing (experiment specific)
    <name>[_quick]/table.md, *.png, results_section.md, manifest.json
    _shared[_quick]/datasets/<object>_n<N>_s<seed>_<hash>/   LeRobotDatasets, content addressed
    _shared[_quick]/train/<policy>_<dataset>_t<seed>_<hash>/ lerobot-train output (+ .log, .json)
    _shared[_quick]/eval/<run_id>__<test>_<hash>/              lerobot-eval output, env episode log, overlays

Datasets and checkpoints live in a cache shared by all experiments and named by a hash of
everything that determines them, so experiments with the same cell (e.g. ``rotation`` and
``sample_sizes`` on 75 vertical rectangles, or ``vs_act``'s EAM rows) reuse one another's data and
models instead of training them again. A cache entry is complete when its dataset has every
episode / its ``checkpoints/last/pretrained_model/model.safetensors`` exists; entries are locked
(``fcntl``) while being built, so concurrent invocations never build one twice.

Seeds: dataset ``seed + r``, training ``--seed=model.seed + r``, evaluation
``--seed=EVAL_SEED + EVAL_SEED_STRIDE * r`` (episode ``i`` uses that seed ``+ i``), so replicates
differ and every model of one replicate sees the same test episodes.
"""

from __future__ import annotations

import contextlib
import dataclasses
import fcntl
import hashlib
import json
import multiprocessing
import os
import platform
import shutil
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path

from datasets_gen.generate import GenerationConfig, generate, read_generation_record
from lerobot_eam.envs.configuration import PandaGraspConfig
from lerobot_eam.experiments.config import (
    EVAL_SEED_STRIDE,
    DatasetSpec,
    ExperimentConfig,
    ModelSpec,
    TestSpec,
    env_config,
)
from lerobot_eam.pipeline import EVAL_SEED, REPO_ROOT, compose_overlays, lerobot_bin, run_logged, seeded_episodes

SCENE_SEED = 50_000  # map analyses render scenes from seeds SCENE_SEED + i (disjoint from eval seeds)
OVERLAYS_PER_EVAL = 2
ASYNC_ENVS_MIN_EPISODES = 10
THREAD_VARS = ("OMP_NUM_THREADS", "MKL_NUM_THREADS")
# Bumped when a run record gains a metric, so records without it are re-made (their training and
# evaluations come from the caches where still valid).
RUN_METRICS = ("is_reached", "is_success", "is_aimed")
ALWAYS_PASSED_ENV_FIELDS = ("object", "rotation", "region", "distractors")


# ---------------------------------------------------------------------------------------------
# small helpers
# ---------------------------------------------------------------------------------------------
def digest(obj) -> str:
    """A short stable hash of a JSON-able object (cache keys)."""
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()[:10]


def cli_value(v) -> str:
    """A JSON value as LeRobot's draccus CLI reads it (``null``, ``true``, numbers, strings)."""
    if v is None:
        return "null"
    if isinstance(v, bool):
        return "true" if v else "false"
    return str(v)


def write_json(path: Path, obj) -> None:
    """Write atomically: a reader (or a killed writer) never sees half a file."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(obj, indent=1, default=str))
    os.replace(tmp, path)


def read_json(path: Path) -> dict | None:
    try:
        return json.loads(path.read_text())
    except (FileNotFoundError, json.JSONDecodeError):
        return None


@contextlib.contextmanager
def locked(lock_dir: Path, name: str):
    """An exclusive inter-process lock on a cache entry (released when the process dies)."""
    lock_dir.mkdir(parents=True, exist_ok=True)
    with open(lock_dir / f"{name}.lock", "w") as f:
        fcntl.flock(f, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


def machine_info() -> dict:
    return {
        "node": platform.node(),
        "machine": platform.machine(),
        "cores": os.cpu_count(),
        "python": platform.python_version(),
        "platform": platform.platform(),
    }


def threads_per_job(jobs: int) -> int:
    """Cores / jobs torch threads per process, capped by an ``OMP_NUM_THREADS`` the caller set."""
    threads = max(1, (os.cpu_count() or 1) // max(1, jobs))
    user = os.environ.get("OMP_NUM_THREADS")
    if user and user.isdigit() and 0 < int(user) < threads:
        threads = int(user)
    return threads


# ---------------------------------------------------------------------------------------------
# paths and units
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ExperimentPaths:
    out: Path
    exp_dir: Path
    shared: Path

    @classmethod
    def of(cls, cfg: ExperimentConfig, out: str | Path) -> ExperimentPaths:
        out = Path(out).resolve()
        return cls(out=out, exp_dir=out / cfg.results_name, shared=out / ("_shared_quick" if cfg.quick_mode else "_shared"))

    @property
    def runs(self) -> Path:
        return self.exp_dir / "runs"

    @property
    def locks(self) -> Path:
        return self.shared / "locks"


@dataclass(frozen=True)
class Unit:
    """One replicate of one cell: trained once, evaluated on every test condition."""

    dataset: str
    model: str
    replicate: int

    @property
    def run_id(self) -> str:
        return f"{self.dataset}__{self.model}__r{self.replicate}"


def plan_units(cfg: ExperimentConfig) -> list[Unit]:
    """Every (dataset, model, replicate) of the experiment, replicate-major so that early results cover all cells."""
    return [Unit(d.name, m.name, r) for r in range(cfg.replicates) for d in cfg.datasets for m in cfg.models]


def eval_seed(replicate: int) -> int:
    return EVAL_SEED + EVAL_SEED_STRIDE * replicate


# ---------------------------------------------------------------------------------------------
# datasets
# ---------------------------------------------------------------------------------------------
def generation_config(spec: DatasetSpec, replicate: int, paths: ExperimentPaths) -> GenerationConfig:
    """The :class:`GenerationConfig` of replicate ``replicate`` of ``spec``, rooted in the shared cache."""
    env = env_config(spec.env, f"dataset {spec.name!r}")
    seed = spec.seed + replicate
    probe = GenerationConfig(repo_id="eam_exp/probe", root="", num_locations=spec.num_locations,
                             grasps_per_location=spec.grasps_per_location, seed=seed, env=env)
    identity = probe.identity()
    identity.pop("repo_id")
    identity["num_locations"] = spec.num_locations
    per_location = f"x{spec.grasps_per_location}" if spec.grasps_per_location > 1 else ""
    name = f"{env.object}_n{spec.num_locations}{per_location}_s{seed}_{digest(identity)}"
    return dataclasses.replace(probe, repo_id=f"eam_exp/{name}", root=str(paths.shared / "datasets" / name))


def ensure_dataset(gen: GenerationConfig, paths: ExperimentPaths, progress: bool = True) -> dict:
    """Generate the dataset unless it is complete; returns its root, episode counts and generation time."""
    root = Path(gen.root)
    sidecar = root.with_name(root.name + ".json")
    with locked(paths.locks, root.name):
        record = read_generation_record(root) if root.exists() else None
        reused = record is not None and len(record["episodes"]) >= gen.num_episodes
        if not reused:
            print(f"[experiments] generating {gen.num_episodes} demonstrations -> {root}", flush=True)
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


# ---------------------------------------------------------------------------------------------
# training
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class TrainPlan:
    name: str
    train_dir: Path
    cmd: tuple[str, ...]
    seed: int

    @property
    def checkpoint(self) -> Path:
        """The final checkpoint: never a selected one (thesis protocol)."""
        return self.train_dir / "checkpoints" / "last" / "pretrained_model"

    @property
    def complete(self) -> bool:
        return (self.checkpoint / "model.safetensors").exists()


def train_plan(model: ModelSpec, gen: GenerationConfig, replicate: int, paths: ExperimentPaths) -> TrainPlan:
    """The ``lerobot-train`` command of ``model`` on ``gen``'s dataset (same code path as the CLI)."""
    seed = model.seed + replicate
    ds_name = Path(gen.root).name
    spec = {"dataset": ds_name, "policy": model.policy, "args": model.args, "steps": model.steps,
            "batch_size": model.batch_size, "seed": seed, "num_workers": model.num_workers}
    tag = model.policy + (f"-{model.args['backbone']}" if "backbone" in model.args else "")
    name = f"{tag}_{ds_name}_t{seed}_{digest(spec)}"
    train_dir = paths.shared / "train" / name
    cmd = [lerobot_bin("lerobot-train"), f"--policy.type={model.policy}"]
    cmd += [f"--policy.{k}={cli_value(v)}" for k, v in model.args.items()]
    cmd += [
        f"--dataset.repo_id={gen.repo_id}", f"--dataset.root={gen.root}", f"--output_dir={train_dir}",
        f"--steps={model.steps}", f"--batch_size={model.batch_size}", f"--save_freq={model.steps}",
        f"--log_freq={max(1, min(100, model.steps // 4))}", f"--num_workers={model.num_workers}", f"--seed={seed}",
        "--policy.device=cpu", "--policy.push_to_hub=false", "--wandb.enable=false", f"--job_name={name}",
    ]
    return TrainPlan(name=name, train_dir=train_dir, cmd=tuple(cmd), seed=seed)


def ensure_checkpoint(plan: TrainPlan, paths: ExperimentPaths, desc: str) -> dict:
    """Train unless the final checkpoint exists; returns the checkpoint path and training wall time."""
    sidecar = plan.train_dir.with_name(plan.name + ".json")
    with locked(paths.locks, plan.name):
        if plan.complete:
            meta = read_json(sidecar) or {}
            reused = True
        else:
            if plan.train_dir.exists():
                shutil.rmtree(plan.train_dir)  # an unfinished run: lerobot-train refuses an existing dir
            train_s = run_logged(list(plan.cmd), plan.train_dir.with_name(plan.name + ".log"), desc)
            meta = {"train_s": round(train_s, 1), "cmd": list(plan.cmd), "machine": machine_info(),
                    "threads": os.environ.get("OMP_NUM_THREADS"), "finished_at": time.strftime("%Y-%m-%d %H:%M:%S")}
            write_json(sidecar, meta)
            reused = False
    return {
        "train_dir": str(plan.train_dir),
        "checkpoint": str(plan.checkpoint),
        "checkpoint_resolved": str(plan.checkpoint.resolve()),
        "train_s": meta.get("train_s"),
        "train_threads": meta.get("threads"),
        "train_machine": meta.get("machine"),
        "seed": plan.seed,
        "reused": reused,
        "log": str(plan.train_dir.with_name(plan.name + ".log")),
    }


# ---------------------------------------------------------------------------------------------
# evaluation
# ---------------------------------------------------------------------------------------------
def test_env(dataset: DatasetSpec, test: TestSpec) -> dict:
    """The test condition's env: the training dataset's env with the test's overrides."""
    return {**dataset.env, **test.env}


def env_cli_args(env: dict) -> list[str]:
    """``--env.*`` flags: object / rotation / region / distractors always, other fields when not default."""
    full = env_config(env, "test env").to_dict()
    defaults = PandaGraspConfig().to_dict()
    args = [f"--env.{k}={cli_value(full[k])}" for k in ALWAYS_PASSED_ENV_FIELDS]
    args += [f"--env.{k}={cli_value(v)}" for k, v in full.items() if k not in ALWAYS_PASSED_ENV_FIELDS and v != defaults[k]]
    return args


def _logs_every_metric(log: Path) -> bool:
    """Whether an episode log has every metric the runner reports (logs from before ``is_aimed`` existed do not)."""
    records = seeded_episodes(log) if log.exists() else []
    return bool(records) and all("is_aimed" in r for r in records)


def eval_env(model: ModelSpec, env: dict, checkpoint: Path) -> dict:
    """The env ``model`` is evaluated in: ``env``, with the live top camera off for an EAM policy
    that reads only the home image (it plans once from it; rendering dominates a CPU env step)."""
    if model.policy != "eam":
        return env
    cfg = read_json(checkpoint / "config.json") or {}
    if cfg.get("image_key", "observation.images.top_home") == "observation.images.top_home":
        return {**env, "live_camera": False}
    return env


def ensure_eval(cfg: ExperimentConfig, unit: Unit, test: TestSpec, checkpoint: Path, paths: ExperimentPaths,
                async_envs: bool) -> dict:
    """One ``lerobot-eval`` of ``checkpoint`` on ``test`` (skipped if done with the same arguments).

    Evaluations live in the shared cache under a hash of their arguments, so experiments that
    evaluate one checkpoint on one test with the same seeds (``vs_act``'s EAM rows and
    ``sample_sizes``) share one evaluation.
    Metrics come from the env's episode log: ``is_reached`` (thesis metric: TCP inside the grasp
    region when the gripper closes), ``is_aimed`` (the commanded grasp point inside it: the map's
    accuracy without the arm's physics) and ``is_success`` (lifted and held), percent of episodes.
    """
    dataset, model = cfg.dataset(unit.dataset), cfg.model(unit.model)
    env = eval_env(model, test_env(dataset, test), checkpoint)
    seed, n = eval_seed(unit.replicate), cfg.eval_episodes
    # What determines the result; output paths and env vectorisation do not.
    key_args = [f"--policy.path={checkpoint}", "--env.type=eam_panda", *env_cli_args(env),
                f"--eval.n_episodes={n}", f"--seed={seed}"]
    if model.policy == "eam":
        key_args.append(f"--policy.max_overlays={OVERLAYS_PER_EVAL}")
    eval_name = f"{unit.run_id}__{test.name}_{digest(key_args)}"
    eval_dir = paths.shared / "eval" / eval_name
    log = eval_dir / "episodes.jsonl"
    request = eval_dir / "request.json"
    with locked(paths.locks, eval_name):
        previous = read_json(request)
        if (eval_dir / "eval_info.json").exists() and previous is not None and previous.get("key_args") == key_args \
                and _logs_every_metric(log):
            wall_s, reused = previous.get("wall_s"), True
        else:
            if eval_dir.exists():
                shutil.rmtree(eval_dir)
            cmd = [lerobot_bin("lerobot-eval"), *key_args, f"--eval.batch_size={min(cfg.eval_batch_size, n)}",
                   f"--eval.use_async_envs={cli_value(async_envs)}", f"--output_dir={eval_dir}", f"--env.episode_log={log}"]
            if model.policy == "eam":
                cmd.append(f"--policy.overlay_dir={eval_dir / 'overlays'}")
            wall_s = run_logged(cmd, paths.exp_dir / "logs" / f"{unit.run_id}__{test.name}.eval.log",
                                f"eval {unit.run_id} on {test.name}")
            write_json(request, {"key_args": key_args, "cmd": cmd, "wall_s": round(wall_s, 1)})
            reused = False
        # Still under the lock: another experiment sharing this evaluation must not read or
        # rewrite its overlays while they are being composed.
        info = json.loads((eval_dir / "eval_info.json").read_text())["overall"]
        # lerobot-eval runs whole vector-env batches: drop episodes past n and auto-reset leftovers.
        episodes = [r for r in seeded_episodes(log) if seed <= r["seed"] < seed + n]
        if len(episodes) != n:
            raise RuntimeError(f"{log}: {len(episodes)} logged episodes with seeds {seed}..{seed + n - 1}, expected {n}")
        reached = sum(bool(r["is_reached"]) for r in episodes)
        lifted = sum(bool(r["is_success"]) for r in episodes)
        aimed = sum(bool(r["is_aimed"]) for r in episodes) if all("is_aimed" in r for r in episodes) else None
        overlays = []
        if model.policy == "eam":
            overlays = [
                str(p)
                for p in compose_overlays(eval_dir, episodes, env_config(env, "test env").workspace, OVERLAYS_PER_EVAL, start_seed=seed)
            ]
    return {
        "env": env,
        "seeds": [seed, seed + n - 1],
        "n": n,
        "reached": reached,
        "lifted": lifted,
        "is_reached_pct": 100.0 * reached / n,
        "is_success_pct": 100.0 * lifted / n,
        "aimed": aimed,
        "is_aimed_pct": None if aimed is None else 100.0 * aimed / n,
        "pc_success_lerobot": info.get("pc_success"),
        "lerobot_eval_s": info.get("eval_s"),
        "eval_s": wall_s,
        "reused": reused,
        "eval_dir": str(eval_dir),
        "overlays": overlays,
    }


# ---------------------------------------------------------------------------------------------
# one run
# ---------------------------------------------------------------------------------------------
def unit_inputs(cfg: ExperimentConfig, unit: Unit, paths: ExperimentPaths) -> tuple[GenerationConfig, TrainPlan, str]:
    """The unit's dataset config, training plan and a key over everything its record depends on."""
    gen = generation_config(cfg.dataset(unit.dataset), unit.replicate, paths)
    plan = train_plan(cfg.model(unit.model), gen, unit.replicate, paths)
    key = digest({
        "train": plan.name,
        "tests": [test_env(cfg.dataset(unit.dataset), t) for t in cfg.tests] if cfg.evaluate else None,
        "test_names": [t.name for t in cfg.tests],
        "episodes": cfg.eval_episodes if cfg.evaluate else None,
        "equivariance": dataclasses.asdict(cfg.equivariance) if cfg.equivariance else None,
        "metrics": RUN_METRICS,
    })
    return gen, plan, key


def is_finished(cfg: ExperimentConfig, unit: Unit, paths: ExperimentPaths) -> bool:
    record = read_json(paths.runs / f"{unit.run_id}.json")
    return record is not None and record.get("unit_key") == unit_inputs(cfg, unit, paths)[2]


def run_unit(cfg: ExperimentConfig, unit: Unit, paths: ExperimentPaths, async_envs: bool = True) -> dict:
    """Train (or reuse) the unit's model, evaluate it on every test, write ``runs/<run_id>.json``."""
    t0 = time.time()
    gen, plan, key = unit_inputs(cfg, unit, paths)
    dataset_spec, model = cfg.dataset(unit.dataset), cfg.model(unit.model)
    dataset = ensure_dataset(gen, paths, progress=False)
    train = ensure_checkpoint(plan, paths, f"train {unit.run_id}")
    tests = {}
    if cfg.evaluate:
        for test in cfg.tests:
            tests[test.name] = ensure_eval(cfg, unit, test, Path(train["checkpoint"]), paths, async_envs)
    analysis = {}
    if cfg.equivariance is not None and model.policy == "eam":
        import torch

        from lerobot_eam.experiments.analysis import checkpoint_equivariance

        # torch may have been imported before OMP_NUM_THREADS was set for this job.
        torch.set_num_threads(int(os.environ.get("OMP_NUM_THREADS") or 1))
        analysis["equivariance"] = checkpoint_equivariance(
            Path(train["checkpoint"]), [test_env(dataset_spec, t) for t in cfg.tests], cfg.equivariance, SCENE_SEED
        )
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
    """Run ``fn`` with this process's stdout / stderr in ``log_path`` (parallel workers would garble the terminal)."""
    log_path.parent.mkdir(parents=True, exist_ok=True)
    with open(log_path, "a", buffering=1) as f, contextlib.redirect_stdout(f), contextlib.redirect_stderr(f):
        return fn(*args)


def _worker_unit(cfg, unit, paths, async_envs):
    return _quietly(paths.exp_dir / "logs" / f"{unit.run_id}.run.log", run_unit, cfg, unit, paths, async_envs)


def _worker_dataset(gen, paths):
    return _quietly(paths.exp_dir / "logs" / f"dataset_{Path(gen.root).name}.log", ensure_dataset, gen, paths, False)


# ---------------------------------------------------------------------------------------------
# the whole experiment
# ---------------------------------------------------------------------------------------------
@dataclass
class RunSummary:
    exp_dir: Path
    ran: list[str]
    skipped: list[str]
    failed: dict[str, str]
    wall_s: float


def _pool(jobs: int) -> ProcessPoolExecutor:
    # spawn: torch / MuJoCo state must not be forked into workers.
    return ProcessPoolExecutor(max_workers=jobs, mp_context=multiprocessing.get_context("spawn"))


def run_experiment(cfg: ExperimentConfig, out: str | Path = "results", jobs: int = 1, command: str | None = None,
                   progress: bool = True) -> RunSummary:
    """Run every unfinished unit of ``cfg`` (``jobs`` processes), the post-run analyses, then the report.

    Each process and its subprocesses get ``OMP_NUM_THREADS = cores // jobs`` (capped by an
    ``OMP_NUM_THREADS`` already set), so ``jobs`` parallel runs do not oversubscribe the cores.
    """
    t_start = time.time()
    paths = ExperimentPaths.of(cfg, out)
    paths.runs.mkdir(parents=True, exist_ok=True)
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
    from tqdm import tqdm

    from lerobot_eam.experiments.report import write_report

    units = plan_units(cfg)
    todo = [u for u in units if not is_finished(cfg, u, paths)]
    skipped = [u.run_id for u in units if u not in todo]
    print(f"[experiments] {cfg.results_name}: {len(units)} runs, {len(todo)} to run, {len(skipped)} finished (skipped); "
          f"jobs={jobs}, OMP_NUM_THREADS={threads} -> {paths.exp_dir}", flush=True)
    failed: dict[str, str] = {}
    ran: list[str] = []

    with contextlib.ExitStack() as stack:
        # One pool for both phases: spawning workers (and their imports) costs seconds each time.
        pool = stack.enter_context(_pool(jobs)) if jobs > 1 and todo else None
        bad_datasets = _generate_datasets(cfg, todo, paths, pool, progress)
        for u in todo:
            root = generation_config(cfg.dataset(u.dataset), u.replicate, paths).root
            if root in bad_datasets:
                failed[u.run_id] = f"dataset {root} failed: {bad_datasets[root]}"
        runnable = [u for u in todo if u.run_id not in failed]

        # 2. train + evaluate
        bar = tqdm(total=len(runnable), desc=f"{cfg.results_name} runs", unit="run", disable=not progress or not runnable)
        if pool is None:
            # Async vector envs step episodes in parallel on the free core, but their worker start-up
            # (~10-20 s) outweighs that for a handful of episodes.
            async_envs = cfg.eval_episodes >= ASYNC_ENVS_MIN_EPISODES
            for u in runnable:
                try:
                    run_unit(cfg, u, paths, async_envs=async_envs)
                    ran.append(u.run_id)
                except (RuntimeError, OSError, ValueError) as e:
                    failed[u.run_id] = str(e)
                    print(f"[experiments] run {u.run_id} failed: {e}", file=sys.stderr, flush=True)
                bar.update(1)
        else:
            # Sync vector envs: the jobs already fill the cores.
            futures = {pool.submit(_worker_unit, cfg, u, paths, False): u for u in runnable}
            for fut in as_completed(futures):
                u = futures[fut]
                try:
                    fut.result()
                    ran.append(u.run_id)
                except Exception as e:  # noqa: BLE001  (a failed run must not stop the others)
                    failed[u.run_id] = f"{type(e).__name__}: {e}"
                    print(f"[experiments] run {u.run_id} failed (log: {paths.exp_dir / 'logs' / (u.run_id + '.run.log')}): {e}",
                          file=sys.stderr, flush=True)
                bar.update(1)
        bar.close()

    # 3. analyses over several checkpoints (serial, in this process: timings must not share the cores)
    if not failed:
        from lerobot_eam.experiments.analysis import run_post_analyses

        run_post_analyses(cfg, paths, threads)

    wall_s = time.time() - t_start
    manifest_path = paths.exp_dir / "manifest.json"
    manifest = read_json(manifest_path) or {"experiment": cfg.name, "invocations": []}
    manifest["invocations"].append({
        "command": command or f"python -m lerobot_eam.experiments run {cfg.name}",
        "started_at": time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(t_start)),
        "wall_s": round(wall_s, 1),
        "jobs": jobs,
        "threads_per_job": threads,
        "ran": ran,
        "skipped": skipped,
        "failed": failed,
        "machine": machine_info(),
    })
    write_json(manifest_path, manifest)
    write_report(cfg, paths.exp_dir)
    print(f"[experiments] {cfg.results_name}: ran {len(ran)}, skipped {len(skipped)}, failed {len(failed)} "
          f"in {wall_s:.0f} s -> {paths.exp_dir / 'table.md'}", flush=True)
    return RunSummary(exp_dir=paths.exp_dir, ran=ran, skipped=skipped, failed=failed, wall_s=wall_s)


def _generate_datasets(cfg: ExperimentConfig, todo: list[Unit], paths: ExperimentPaths, pool, progress: bool) -> dict[str, str]:
    """Phase 1: every dataset the remaining runs need, before any training (runs then only read
    them). Returns ``{root: error}`` for datasets that could not be generated."""
    from tqdm import tqdm

    gens = {}
    for u in todo:
        g = generation_config(cfg.dataset(u.dataset), u.replicate, paths)
        gens[g.root] = g
    missing = [g for g in gens.values() if not _dataset_complete(g)]
    bad: dict[str, str] = {}
    if not missing:
        return bad
    bar = tqdm(total=len(missing), desc=f"{cfg.results_name} datasets", unit="dataset", disable=not progress)
    if pool is None:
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
        print(f"[experiments] dataset {root} failed: {err}", file=sys.stderr, flush=True)
    return bad


def _dataset_complete(gen: GenerationConfig) -> bool:
    root = Path(gen.root)
    record = read_generation_record(root) if root.exists() else None
    return record is not None and len(record["episodes"]) >= gen.num_episodes


__all__ = [
    "EVAL_SEED_STRIDE",
    "REPO_ROOT",
    "SCENE_SEED",
    "ExperimentPaths",
    "RunSummary",
    "Unit",
    "ensure_checkpoint",
    "ensure_dataset",
    "ensure_eval",
    "eval_seed",
    "generation_config",
    "is_finished",
    "plan_units",
    "run_experiment",
    "run_unit",
    "train_plan",
]
