"""What an experiment runs: its units, their paths, seeds and the cache keys of their inputs.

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
models instead of training them again.

Seeds: dataset ``seed + r``, training ``--seed=model.seed + r``, evaluation
``--seed=EVAL_SEED + EVAL_SEED_STRIDE * r`` (episode ``i`` uses that seed ``+ i``), so replicates
differ and every model of one replicate sees the same test episodes.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

from datasets_gen.generate import GenerationConfig, read_generation_record
from lerobot_eam.experiments.config import ExperimentConfig
from lerobot_eam.experiments.specs import EVAL_SEED_STRIDE, VELOCITY_EVAL_ENV, DatasetSpec, ModelSpec
from lerobot_eam.experiments.store import digest, read_json
from lerobot_eam.lerobot_cli import EVAL_SEED, env_fields, train_command

SCENE_SEED = 50_000  # map analyses render scenes from seeds SCENE_SEED + i (disjoint from eval seeds)
# Bumped when a run record gains a metric, so records without it are re-made (their training and
# evaluations come from the caches where still valid).
RUN_METRICS = ("is_reached", "is_success", "is_aimed", "yaw_error_deg")


@dataclass(frozen=True)
class ExperimentPaths:
    """Where an experiment writes: ``exp_dir`` (its runs, logs, report) and ``shared`` (the cache)."""

    out: Path
    exp_dir: Path
    shared: Path

    @classmethod
    def of(cls, cfg: ExperimentConfig, out: str | Path) -> ExperimentPaths:
        """The standard layout under ``out`` (see the module docstring)."""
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
    """Every (dataset, model, replicate) of the experiment's cells, replicate-major so that early results cover all cells."""
    return [Unit(d.name, m.name, r) for r in range(cfg.replicates) for d in cfg.datasets for m in cfg.models
            if cfg.runs_cell(d.name, m.name)]


def eval_seed(replicate: int) -> int:
    """The ``--seed`` of replicate ``replicate``'s evaluations (a block of EVAL_SEED_STRIDE seeds each)."""
    return EVAL_SEED + EVAL_SEED_STRIDE * replicate


def generation_config(spec: DatasetSpec, replicate: int, paths: ExperimentPaths, policy: str | None = None) -> GenerationConfig:
    """The :class:`GenerationConfig` of replicate ``replicate`` of ``spec``, rooted in the shared cache;
    with ``policy``, the demonstrations that policy trains on (:meth:`DatasetSpec.expert_for`)."""
    seed = spec.seed + replicate
    probe = GenerationConfig(repo_id="eam_exp/probe", root="", num_locations=spec.num_locations,
                             grasps_per_location=spec.grasps_per_location, seed=seed, env=spec.env,
                             expert=spec.expert_for(policy), grasp_fraction=spec.grasp_fraction)
    identity = probe.identity()  # holds the expert only when it is not the default one
    identity.pop("repo_id")
    identity["num_locations"] = spec.num_locations
    per_location = f"x{spec.grasps_per_location}" if spec.grasps_per_location > 1 else ""
    expert = "" if probe.expert == "grasp" else f"{probe.expert}-"
    name = f"{expert}{spec.env.object}_n{spec.num_locations}{per_location}_s{seed}_{digest(identity)}"
    return dataclasses.replace(probe, repo_id=f"eam_exp/{name}", root=str(paths.shared / "datasets" / name))


def unit_generation(cfg: ExperimentConfig, unit: Unit, paths: ExperimentPaths) -> GenerationConfig:
    """The dataset ``unit``'s model trains on (its policy's expert, :meth:`DatasetSpec.expert_for`)."""
    return generation_config(cfg.dataset(unit.dataset), unit.replicate, paths, cfg.model(unit.model).policy)


def dataset_complete(gen: GenerationConfig) -> bool:
    """Whether ``gen``'s dataset exists with every episode (a cache entry ready to read)."""
    root = Path(gen.root)
    record = read_generation_record(root) if root.exists() else None
    return record is not None and len(record["episodes"]) >= gen.num_episodes


@dataclass(frozen=True)
class TrainPlan:
    """A ``lerobot-train`` run in the shared cache: its name, output dir, command and seed."""

    name: str
    train_dir: Path
    cmd: tuple[str, ...]
    seed: int
    steps: int | None = None
    eval_step: int | None = None

    @property
    def final_checkpoint(self) -> Path:
        return self.train_dir / "checkpoints" / "last" / "pretrained_model"

    @property
    def checkpoint(self) -> Path:
        """The evaluated checkpoint: the final one (thesis protocol), or the model's ``eval_step`` one,
        named as ``lerobot-train`` names it; never a selected one."""
        if self.eval_step is None or self.eval_step == self.steps:
            return self.final_checkpoint
        from lerobot.common.train_utils import get_step_identifier

        return self.train_dir / "checkpoints" / get_step_identifier(self.eval_step, self.steps) / "pretrained_model"

    @property
    def complete(self) -> bool:
        """Whether the training reached its last step (``last`` also points at every intermediate
        checkpoint while it runs, so an interrupted run with ``save_every`` is not complete)."""
        if self.steps is None:
            return False  # an epoch budget before its dataset exists: nothing can have trained
        from lerobot.common.train_utils import get_step_identifier

        final = self.train_dir / "checkpoints" / get_step_identifier(self.steps, self.steps) / "pretrained_model"
        return (final / "model.safetensors").exists()

    @property
    def resumable_step(self) -> int:
        """The step of the last saved checkpoint (``checkpoints/last``) that ``lerobot-train --resume=true``
        can go on from (its config and training state are written before ``last`` points at it); 0 for none."""
        state = read_json(self.final_checkpoint.parent / "training_state" / "training_step.json")
        if state is None or not (self.final_checkpoint / "train_config.json").exists():
            return 0
        return int(state.get("step", 0))


def train_steps(model: ModelSpec, gen: GenerationConfig) -> int | None:
    """``model``'s optimizer updates on ``gen``'s dataset: its ``steps``, or its ``epochs`` over the
    dataset's ``total_frames`` (None while the dataset does not exist yet)."""
    if model.steps is not None:
        return model.steps
    info = read_json(Path(gen.root) / "meta" / "info.json") if dataset_complete(gen) else None
    if info is None:
        return None
    from lerobot_eam.policies.cnn_lstm import steps_for_epochs

    return steps_for_epochs(int(info["total_frames"]), model.batch_size, model.epochs)


def _key_args(model: ModelSpec) -> dict:
    """``model.args`` as the training cache key holds them: with ``antialias`` resolved and written
    only where it is on, ``map_type`` / ``subpixel`` resolved and written unless ``"gradient"`` / off.

    ``--policy.antialias`` defaulted to off until it became the default of the groups with
    off-grid rotations (C8, C16...): an unpinned C8 must not reuse a max-pool checkpoint of an
    older cache, and ``antialias: false`` pinned on a published config names the checkpoint it
    trained before the pin.
    """
    args = dict(model.args)
    if model.policy != "eam":
        return args
    antialias = args.pop("antialias", None)
    if antialias is None:
        from lerobot_eam.policies.eam.configuration_eam import default_antialias

        antialias = default_antialias(args.get("backbone", "unet"))
    if antialias:
        args["antialias"] = True
    # Keys made before these were options (or while they defaulted to the sigmoid-era values) lack
    # them: the gradient target and integer decoding stay unwritten, anything else is written, so
    # an unpinned model (today's gaussian target, sub-pixel decoding) never reuses an older checkpoint.
    from lerobot_eam.policies.eam.configuration_eam import EAMConfig

    for name, unwritten in (("map_type", "gradient"), ("subpixel", False)):
        value = args.pop(name, getattr(EAMConfig, name))
        if value != unwritten:
            args[name] = value
    return args


def training_fields(model: ModelSpec) -> dict:
    """What a training of ``model`` depends on besides its dataset and seed: the fields of its cache
    key. ``eval_step`` is not one, so models that differ only in it share one training."""
    budget = {"steps": model.steps} if model.steps is not None else {"epochs": model.epochs}
    spec = {"policy": model.policy, "args": _key_args(model), **budget, "batch_size": model.batch_size,
            "num_workers": model.num_workers}
    if model.save_every is not None:  # only where set: the keys from before the field stay as they were
        spec["save_every"] = model.save_every
    return spec


def train_plan(model: ModelSpec, gen: GenerationConfig, replicate: int, paths: ExperimentPaths) -> TrainPlan:
    """The ``lerobot-train`` command of ``model`` on ``gen``'s dataset (same code path as the CLI).

    The name (cache key) holds ``steps``, or ``epochs`` for an epoch budget (the dataset's name
    fixes its frame count); the command of an epoch budget is empty until the dataset exists.
    """
    seed = model.seed + replicate
    ds_name = Path(gen.root).name
    spec = {"dataset": ds_name, "seed": seed, **training_fields(model)}
    arch = model.args.get("backbone", model.args.get("encoder"))
    tag = model.policy + (f"-{arch}" if arch is not None else "")
    name = f"{tag}_{ds_name}_t{seed}_{digest(spec)}"
    train_dir = paths.shared / "train" / name
    steps = train_steps(model, gen)
    cmd = () if steps is None else tuple(train_command(
        model.policy, model.args, gen.repo_id, gen.root, train_dir, steps=steps, batch_size=model.batch_size,
        seed=seed, num_workers=model.num_workers, job_name=name, save_freq=model.save_every))
    return TrainPlan(name=name, train_dir=train_dir, cmd=cmd, seed=seed, steps=steps, eval_step=model.eval_step)


def unit_inputs(cfg: ExperimentConfig, unit: Unit, paths: ExperimentPaths) -> tuple[GenerationConfig, TrainPlan, str]:
    """The unit's dataset config, training plan and a key over everything its record depends on."""
    gen = unit_generation(cfg, unit, paths)
    plan = train_plan(cfg.model(unit.model), gen, unit.replicate, paths)
    tests = cfg.tests_for(unit.dataset)
    inputs = {
        "train": plan.name,
        "tests": [env_fields(cfg.test_env(unit.dataset, t.name)) for t in tests] if cfg.evaluate else None,
        "test_names": [t.name for t in tests],
        "episodes": cfg.eval_episodes if cfg.evaluate else None,
        "equivariance": dataclasses.asdict(cfg.equivariance) if cfg.equivariance else None,
        "metrics": RUN_METRICS,
    }
    # Added only where they apply: the keys of the configs from before them stay as they were.
    if cfg.latency is not None:
        inputs["latency"] = dataclasses.asdict(cfg.latency)
    if cfg.model(unit.model).eval_step is not None:
        inputs["eval_step"] = cfg.model(unit.model).eval_step
    if cfg.model(unit.model).policy == "cnn_lstm":
        inputs["eval_env"] = VELOCITY_EVAL_ENV
    key = digest(inputs)
    return gen, plan, key


def is_finished(cfg: ExperimentConfig, unit: Unit, paths: ExperimentPaths) -> bool:
    """Whether the unit's record exists and was made from the same inputs."""
    record = read_json(paths.runs / f"{unit.run_id}.json")
    return record is not None and record.get("unit_key") == unit_inputs(cfg, unit, paths)[2]


__all__ = [
    "SCENE_SEED",
    "ExperimentPaths",
    "TrainPlan",
    "Unit",
    "dataset_complete",
    "eval_seed",
    "generation_config",
    "is_finished",
    "plan_units",
    "train_plan",
    "train_steps",
    "unit_generation",
    "unit_inputs",
]
