"""Experiment configs (``configs/experiments/*.json``) parsed into dataclasses, strictly.

One JSON file per experiment of thesis chapter 8. An experiment is a grid of *cells*
(training dataset x model); every cell is trained ``replicates`` times, each replicate on its
own independently sampled dataset (dataset seed ``seed + replicate``) with its own training seed,
and the final checkpoint of each replicate is evaluated on every test condition.

Schema (keys not listed are errors; ``?`` marks optional keys with their default)::

    {
      "name": "sample_sizes",               # results go to results/<name>/ (--quick: <name>_quick/)
      "title": "...", "thesis_section": "8.2, Fig. 8.4" (or "" if not a thesis experiment), "description": "...",
      "replicates"?: 4,                     # independent datasets + models per cell (thesis 8.1)
      "eval_episodes"?: 50,                 # lerobot-eval episodes per test condition and replicate
      "eval_batch_size"?: 2,                # lerobot-eval --eval.batch_size
      "evaluate"?: true,                    # false: no lerobot-eval (map analysis only)
      "datasets": [{"name", "label"?, "num_locations", "grasps_per_location"?: 1, "seed"?: 0,
                    "expert"?: "grasp" | "velocity", "grasp_fraction"?: 0.5 (0: grasp labels at the centre),
                    "env": {PandaGraspConfig fields: object, rotation, region, distractors, ...}}],
      "models": [{"name", "label"?, "policy": "eam" | "act" | "cnn_lstm",
                  "args"?: {--policy.<key>: value, e.g. "backbone": "C8" or "encoder": "C8"},
                  "steps" | "epochs", "batch_size"?: 16, "seed"?: 1000, "num_workers"?: 0,
                  "save_every"?: null (--save_freq), "eval_step"?: null (evaluate that step's checkpoint)}],
      "cells"?: null | {"<dataset>": ["<model>", ...]},  # the (dataset, model) cells run; null: all
      "tests": [{"name", "label"?, "env"?: {PandaGraspConfig overrides applied on top of the
                 training dataset's env, e.g. {"rotation": "90"}}, "datasets"?: [names] | null (all)}],
      "thesis"?: [{"dataset", "model", "test", "value" (percent), "source"?,
                   "metric"?: "is_reached" | "is_success" | "is_thesis_success" | "stopping_accuracy"}],
      "papers"?: [{"dataset", "value" (percent), "label", "source"}],  # other papers' rates (pick-and-place tables)
      "reduced_protocol"?: ["what this run reduces against the thesis' protocol, and why"],  # in bold above the table
      "notes"?: ["shown under the table"],
      "equivariance"?: {"scenes"?: 8, "angles_deg"?: [90, 45], "disk_margin_px"?: 2.0},
      "map_grid"?: {"scenes"?: 4},
      "timing"?: {"episodes"?: 10},
      "latency"?: {"episodes"?: 1},          # per-run select_action latency (median ms)
      "loss_curve"?: false,                 # training loss per logged step: loss_curve.png and a table
      "quick"?: {"num_locations"?: 3, "replicates"?: 1, "steps"?: 10, "batch_size"?: 4,
                 "eval_episodes"?: 2, "scenes"?: 2, "timing_episodes"?: 2,
                 "datasets"?: [names] | null, "models"?: [names] | null, "tests"?: [names] | null}
    }

Units: ``value`` and all reported rates are percent; ``steps`` are optimizer updates of
``batch_size`` frames (``lerobot-train`` samples every frame of every episode). A ``cnn_lstm``
model is evaluated in the velocity demonstrations' env (:data:`~.specs.VELOCITY_EVAL_ENV`: random
start pose, wrist camera, 150 steps) on top of each test's env; EAM and ACT on the test's env
alone, on the same seeds (the same object placements).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

from lerobot_eam.envs.configuration import PandaGraspConfig
from lerobot_eam.envs.tasks import is_pick_place
from lerobot_eam.experiments.references import PaperRef, ThesisRef
from lerobot_eam.experiments.specs import (
    EVAL_SEED_STRIDE,
    ConfigError,
    DatasetSpec,
    EquivarianceSpec,
    LatencySpec,
    MapGridSpec,
    ModelSpec,
    QuickSpec,
    TestSpec,
    TimingSpec,
    check_name,
    env_config,
)


@dataclass
class ExperimentConfig:
    """One experiment: datasets x models, ``replicates`` times, each evaluated on every test."""

    name: str
    title: str
    thesis_section: str
    description: str
    datasets: list[DatasetSpec]
    models: list[ModelSpec]
    tests: list[TestSpec]
    cells: dict[str, list[str]] | None = None
    replicates: int = 4
    eval_episodes: int = 50
    eval_batch_size: int = 2
    evaluate: bool = True
    thesis: list[ThesisRef] = field(default_factory=list)
    papers: list[PaperRef] = field(default_factory=list)
    reduced_protocol: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    equivariance: EquivarianceSpec | None = None
    map_grid: MapGridSpec | None = None
    timing: TimingSpec | None = None
    latency: LatencySpec | None = None
    loss_curve: bool = False
    quick: QuickSpec = field(default_factory=QuickSpec)
    quick_mode: bool = field(default=False, metadata={"internal": True})

    def __post_init__(self) -> None:
        check_name("experiment", self.name)
        if self.replicates < 1:
            raise ConfigError(f"replicates must be >= 1, got {self.replicates}")
        if self.eval_episodes < 1 or self.eval_batch_size < 1:
            raise ConfigError(f"eval_episodes and eval_batch_size must be >= 1, got {self.eval_episodes}, {self.eval_batch_size}")
        if self.eval_episodes > EVAL_SEED_STRIDE:
            raise ConfigError(f"eval_episodes must be <= {EVAL_SEED_STRIDE} (replicates use disjoint blocks of eval seeds)")
        for kind, items in (("datasets", self.datasets), ("models", self.models), ("tests", self.tests)):
            names = [i.name for i in items]
            dup = sorted({n for n in names if names.count(n) > 1})
            if dup:
                raise ConfigError(f"{kind}: duplicate names {dup}")
        if not self.datasets or not self.models:
            raise ConfigError("an experiment needs at least one dataset and one model")
        if (self.evaluate or self.map_grid or self.equivariance) and not self.tests:
            raise ConfigError("tests must not be empty (they are the evaluation conditions and the scenes of map analyses)")
        # Built (and so validated) once: every use reads these.
        self._test_envs = {
            (d.name, t.name): env_config(t.env, f"test {t.name!r} on dataset {d.name!r}", base=d.env)
            for d in self.datasets for t in self.tests
        }
        names = {"dataset": self.dataset_names, "model": self.model_names, "test": self.test_names}
        self._check_cells()
        for t in self.tests:
            if t.datasets is not None and set(t.datasets) - self.dataset_names:
                raise ConfigError(f"test {t.name!r}: datasets {t.datasets} must be a subset of {sorted(self.dataset_names)}")
        untested = sorted(d for d in self.dataset_names if not self.tests_for(d)) if self.evaluate else []
        if untested:
            raise ConfigError(f"datasets {untested} have no test (every test's 'datasets' leaves them out)")
        for i, ref in enumerate(self.thesis):
            for kind, known in names.items():
                if getattr(ref, kind) not in known:
                    raise ConfigError(f"thesis[{i}].{kind}: {getattr(ref, kind)!r} is not one of {sorted(known)}")
        for i, ref in enumerate(self.papers):
            if ref.dataset not in self.dataset_names:
                raise ConfigError(f"papers[{i}].dataset: {ref.dataset!r} is not one of {sorted(self.dataset_names)}")
            if not is_pick_place(self.dataset(ref.dataset).env.task):
                raise ConfigError(f"papers[{i}]: other papers' rates are shown in pick-and-place tables; dataset "
                                  f"{ref.dataset!r} is a grasp dataset (use 'thesis' for the thesis' numbers)")
        for kind in ("datasets", "models", "tests"):
            subset = getattr(self.quick, kind)
            known = names[kind[:-1]]
            if subset is not None and (not subset or set(subset) - known):
                raise ConfigError(f"quick.{kind}: {subset} must be a non-empty subset of {sorted(known)}")
        if self.timing and any(m.policy == "cnn_lstm" for m in self.models):
            raise ConfigError("timing runs every checkpoint in one env, a cnn_lstm needs its own: use latency (per run)")
        if (self.equivariance or self.map_grid) and not any(m.policy == "eam" for m in self.models):
            raise ConfigError("equivariance / map_grid analyse EAM maps: add an 'eam' model")

    def _check_cells(self) -> None:
        if self.cells is None:
            return
        for d, models in self.cells.items():
            if d not in self.dataset_names:
                raise ConfigError(f"cells: {d!r} is not one of the datasets {sorted(self.dataset_names)}")
            if not isinstance(models, list) or not models or not all(isinstance(m, str) for m in models):
                raise ConfigError(f"cells.{d}: expected a non-empty list of model names, got {models!r}")
            unknown = sorted(set(models) - self.model_names)
            if unknown or len(set(models)) < len(models):
                raise ConfigError(f"cells.{d}: {models} must name distinct models of {sorted(self.model_names)}")
        unused = sorted(self.dataset_names - set(self.cells)) + sorted(
            self.model_names - {m for ms in self.cells.values() for m in ms})
        if unused:
            raise ConfigError(f"cells: {unused} appear in no cell; add them to one or remove them from the config")

    def runs_cell(self, dataset: str, model: str) -> bool:
        """Whether the experiment trains ``model`` on ``dataset`` (every pair unless ``cells`` lists them)."""
        return self.cells is None or model in self.cells.get(dataset, [])

    def subset(self, datasets: set[str] | None = None, models: set[str] | None = None) -> ExperimentConfig:
        """This experiment with only ``datasets`` x ``models`` (None: all) and what refers to them: their
        cells, thesis references, other papers' figures, tests and quick subset. A dataset or model left
        in no cell is dropped; :class:`ConfigError` when no cell is left."""
        datasets = self.dataset_names if datasets is None else set(datasets)
        models = self.model_names if models is None else set(models)
        cells = None
        if self.cells is not None:
            cells = {d: [m for m in ms if m in models] for d, ms in self.cells.items() if d in datasets}
            cells = {d: ms for d, ms in cells.items() if ms}
            datasets, models = set(cells), {m for ms in cells.values() for m in ms}
        if not datasets or not models:
            raise ConfigError(f"{self.name}: no cell of the experiment is left in that subset"
                              + (f"; its cells are {self.cells}" if self.cells else ""))
        tests = [dataclasses.replace(t, datasets=t.datasets and [n for n in t.datasets if n in datasets])
                 for t in self.tests if t.datasets is None or datasets & set(t.datasets)]
        q = self.quick
        keep = lambda subset, known: subset and ([n for n in subset if n in known] or None)  # noqa: E731
        return dataclasses.replace(
            self, datasets=[d for d in self.datasets if d.name in datasets], models=[m for m in self.models if m.name in models],
            cells=cells, tests=tests,
            thesis=[r for r in self.thesis if r.dataset in datasets and r.model in models
                    and r.test in {t.name for t in tests}],
            papers=[p for p in self.papers if p.dataset in datasets],
            quick=dataclasses.replace(q, datasets=keep(q.datasets, datasets), models=keep(q.models, models),
                                      tests=keep(q.tests, {t.name for t in tests})))

    @property
    def dataset_names(self) -> set[str]:
        return {d.name for d in self.datasets}

    @property
    def model_names(self) -> set[str]:
        return {m.name for m in self.models}

    @property
    def test_names(self) -> set[str]:
        return {t.name for t in self.tests}

    @property
    def results_name(self) -> str:
        """Directory name under ``--out``: quick runs never mix with full results."""
        return f"{self.name}_quick" if self.quick_mode else self.name

    def dataset(self, name: str) -> DatasetSpec:
        return next(d for d in self.datasets if d.name == name)

    def model(self, name: str) -> ModelSpec:
        return next(m for m in self.models if m.name == name)

    def test(self, name: str) -> TestSpec:
        return next(t for t in self.tests if t.name == name)

    def tests_for(self, dataset: str) -> list[TestSpec]:
        """The tests that evaluate the models trained on ``dataset`` (:meth:`TestSpec.applies_to`)."""
        return [t for t in self.tests if t.applies_to(dataset)]

    def test_env(self, dataset: str, test: str) -> PandaGraspConfig:
        """The env of test ``test`` on dataset ``dataset``: the dataset's env with the test's overrides."""
        return self._test_envs[(dataset, test)]

    def thesis_value(self, dataset: str, model: str, test: str, metric: str) -> ThesisRef | None:
        for ref in self.thesis:
            if (ref.dataset, ref.model, ref.test, ref.metric) == (dataset, model, test, metric):
                return ref
        return None

    def for_quick(self) -> ExperimentConfig:
        """The smoke-mode variant: tiny sizes, optional subsets, results in ``<name>_quick``."""
        q = self.quick
        c = self.subset(q.datasets and set(q.datasets), q.models and set(q.models))
        tests = [t for t in c.tests if q.tests is None or t.name in q.tests]
        return dataclasses.replace(
            c,
            datasets=[dataclasses.replace(d, num_locations=min(d.num_locations, q.num_locations), grasps_per_location=1)
                      for d in c.datasets],
            models=[_quick_model(m, q) for m in c.models],
            tests=tests,
            thesis=[r for r in c.thesis if r.test in {t.name for t in tests}],
            replicates=min(self.replicates, q.replicates),
            eval_episodes=min(self.eval_episodes, q.eval_episodes),
            equivariance=self.equivariance and dataclasses.replace(self.equivariance, scenes=min(self.equivariance.scenes, q.scenes)),
            map_grid=self.map_grid and dataclasses.replace(self.map_grid, scenes=min(self.map_grid.scenes, q.scenes)),
            timing=self.timing and dataclasses.replace(self.timing, episodes=min(self.timing.episodes, q.timing_episodes)),
            quick=dataclasses.replace(q, datasets=None, models=None, tests=None),
            quick_mode=True,
        )



def _quick_model(m: ModelSpec, q: QuickSpec) -> ModelSpec:
    """``m`` at the smoke-mode budget; an ``eval_step`` scaled with it (its own checkpoint, saved)."""
    steps = min(m.steps or q.steps, q.steps)
    at = None if m.eval_step is None else max(1, m.eval_step * steps // m.steps)
    return dataclasses.replace(m, steps=steps, epochs=None, batch_size=min(m.batch_size, q.batch_size), eval_step=at,
                               save_every=None if at is None or at == steps else at)

__all__ = ["ExperimentConfig"]
