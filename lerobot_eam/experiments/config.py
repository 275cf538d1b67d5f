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
                    "env": {PandaGraspConfig fields: object, rotation, region, distractors, ...}}],
      "models": [{"name", "label"?, "policy": "eam" | "act",
                  "args"?: {--policy.<key>: value, e.g. "backbone": "C8"},
                  "steps", "batch_size"?: 16, "seed"?: 1000, "num_workers"?: 0}],
      "tests": [{"name", "label"?, "env"?: {PandaGraspConfig overrides applied on top of the
                 training dataset's env, e.g. {"rotation": "90"}}}],
      "thesis"?: [{"dataset", "model", "test", "value" (percent), "metric"?: "is_reached", "source"?}],
      "notes"?: ["shown under the table"],
      "equivariance"?: {"scenes"?: 8, "angles_deg"?: [90, 45], "disk_margin_px"?: 2.0},
      "map_grid"?: {"scenes"?: 4},
      "timing"?: {"episodes"?: 10},
      "quick"?: {"num_locations"?: 3, "replicates"?: 1, "steps"?: 10, "batch_size"?: 4,
                 "eval_episodes"?: 2, "scenes"?: 2, "timing_episodes"?: 2,
                 "datasets"?: [names] | null, "models"?: [names] | null, "tests"?: [names] | null}
    }

Units: ``value`` and all reported rates are percent; ``steps`` are optimizer updates of
``batch_size`` frames (``lerobot-train`` samples every frame of every episode).
"""

from __future__ import annotations

import dataclasses
import json
import re
import types
from dataclasses import dataclass, field, fields, is_dataclass
from pathlib import Path
from typing import Any, Union, get_args, get_origin, get_type_hints

from lerobot_eam.envs.configuration import PandaGraspConfig

POLICIES = ("eam", "act")
METRICS = ("is_reached", "is_success")
EVAL_SEED_STRIDE = 1000  # replicate r is evaluated on seeds EVAL_SEED + 1000 r + [0, eval_episodes)
NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")
# Set by the runner for every run; a config must not fight over them.
RESERVED_ENV_KEYS = ("episode_log", "terminate_on_success")
RESERVED_POLICY_ARGS = ("type", "device", "push_to_hub", "path", "overlay_dir", "max_overlays", "repo_id")


class ConfigError(ValueError):
    """An experiment config is malformed: unknown key, missing key, wrong type or bad value."""


def _check_name(kind: str, name: str) -> None:
    if not NAME_RE.match(name) or "__" in name:
        raise ConfigError(f"{kind} name {name!r} must be letters, digits, '_', '-', '.' (no '__': it separates run-id parts)")


def _check_env_keys(env: dict, what: str) -> None:
    known = {f.name for f in fields(PandaGraspConfig)}
    unknown = sorted(set(env) - known)
    if unknown:
        raise ConfigError(f"{what}: unknown env field(s) {unknown}; PandaGraspConfig fields are {sorted(known)}")
    reserved = sorted(set(env) & set(RESERVED_ENV_KEYS))
    if reserved:
        raise ConfigError(f"{what}: {reserved} are set by the experiment runner, remove them")


def env_config(env: dict, what: str) -> PandaGraspConfig:
    """A validated :class:`PandaGraspConfig` from a dict of its fields (ConfigError on bad values)."""
    _check_env_keys(env, what)
    try:
        return PandaGraspConfig.from_dict(dict(env))
    except (ValueError, TypeError) as e:
        raise ConfigError(f"{what}: {e}") from None


@dataclass
class DatasetSpec:
    """A training dataset of ``num_locations`` object placements (one grasp each by default).

    Replicate ``r`` is generated with seed ``seed + r``: independently sampled placements. The
    placements of a seed depend only on (seed, location index), so for one seed the 20-location
    dataset is a prefix of the 75-location one (nested sample sizes, independent replicates).
    """

    name: str
    num_locations: int
    env: dict
    label: str | None = None
    grasps_per_location: int = 1
    seed: int = 0

    def __post_init__(self) -> None:
        _check_name("dataset", self.name)
        if self.num_locations < 1:
            raise ConfigError(f"num_locations must be >= 1, got {self.num_locations}")
        if self.grasps_per_location < 1:
            raise ConfigError(f"grasps_per_location must be >= 1, got {self.grasps_per_location}")
        env_config(self.env, "env")

    @property
    def display(self) -> str:
        return self.label or self.name


@dataclass
class ModelSpec:
    """A policy trained with ``lerobot-train --policy.type=<policy> --policy.<k>=<v> ...``.

    ``steps`` optimizer updates of ``batch_size`` frames; the final checkpoint
    (``checkpoints/last``) is the one evaluated, never a selected one. Replicate ``r`` trains
    with ``--seed=seed + r``.
    """

    name: str
    policy: str
    steps: int
    args: dict = field(default_factory=dict)
    label: str | None = None
    batch_size: int = 16
    seed: int = 1000
    num_workers: int = 0

    def __post_init__(self) -> None:
        _check_name("model", self.name)
        if self.policy not in POLICIES:
            raise ConfigError(f"policy must be one of {POLICIES}, got {self.policy!r}")
        if self.steps < 1:
            raise ConfigError(f"steps must be >= 1, got {self.steps}")
        if self.batch_size < 1:
            raise ConfigError(f"batch_size must be >= 1, got {self.batch_size}")
        if self.num_workers < 0:
            raise ConfigError(f"num_workers must be >= 0, got {self.num_workers}")
        reserved = sorted(set(self.args) & set(RESERVED_POLICY_ARGS))
        if reserved:
            raise ConfigError(f"args {reserved} are set by the experiment runner, remove them")
        for k, v in self.args.items():
            if not isinstance(v, str | int | float | bool | type(None)):
                raise ConfigError(f"args.{k}: values are passed as --policy.{k}=<value>, got a {type(v).__name__}")
        if self.policy == "eam":
            backbone = self.args.get("backbone")
            if not isinstance(backbone, str):
                raise ConfigError("an 'eam' model needs args.backbone ('unet', 'C4', 'C8', 'D4', ...)")
            if backbone != "unet":
                from lerobot_eam.backbones import from_name

                try:
                    from_name(backbone)
                except ValueError as e:
                    raise ConfigError(f"args.backbone: {e}") from None
        if self.policy == "act" and self.args.get("pretrained_backbone_weights", "missing") is not None:
            raise ConfigError(
                "an 'act' model needs args.pretrained_backbone_weights = null: the default ImageNet "
                "weights are a download, and these machines are offline"
            )

    @property
    def display(self) -> str:
        return self.label or self.name

    def describe(self) -> str:
        """The training configuration in one line, as stated under the results table."""
        args = ", ".join(f"{k}={'null' if v is None else v}" for k, v in self.args.items())
        return f"`{self.policy}` ({args}); {self.steps} steps x batch {self.batch_size}, final checkpoint"


@dataclass
class TestSpec:
    """A test condition: env overrides applied on top of the training dataset's env."""

    name: str
    env: dict = field(default_factory=dict)
    label: str | None = None

    def __post_init__(self) -> None:
        _check_name("test", self.name)
        _check_env_keys(self.env, "env")

    @property
    def display(self) -> str:
        return self.label or self.name


@dataclass
class ThesisRef:
    """A number published in the thesis for one (dataset, model, test) cell, percent."""

    dataset: str
    model: str
    test: str
    value: float
    metric: str = "is_reached"
    source: str = ""

    def __post_init__(self) -> None:
        if self.metric not in METRICS:
            raise ConfigError(f"metric must be one of {METRICS}, got {self.metric!r}")
        if not 0.0 <= self.value <= 100.0:
            raise ConfigError(f"value is a percentage in [0, 100], got {self.value}")


OUTSIDE_FILLS = ("table", "black")


@dataclass
class EquivarianceSpec:
    """Map-equivariance score (rotation experiment): ``scenes`` home images per test condition.

    For each image ``x`` and rotation ``g`` by ``angles_deg``: compare ``map(g x)`` with
    ``g map(x)``. Multiples of 90 degrees use ``torch.rot90`` (exact on the grid); other angles a
    bilinear rotation of disk-masked images, compared inside the disk shrunk by ``disk_margin_px``.
    ``outside_fill``: what replaces the image outside the disk, ``"table"`` (the median colour of
    the image's outer ring, so the scene still looks like a table) or ``"black"``. Black puts an
    edge no training image has into every scene, and some trained maps peak on it.
    """

    scenes: int = 8
    angles_deg: list[float] = field(default_factory=lambda: [90.0, 45.0])
    disk_margin_px: float = 2.0
    outside_fill: str = "table"

    def __post_init__(self) -> None:
        if self.scenes < 1:
            raise ConfigError(f"scenes must be >= 1, got {self.scenes}")
        if not self.angles_deg or any(a % 360 == 0 for a in self.angles_deg):
            raise ConfigError(f"angles_deg must be non-empty and exclude multiples of 360, got {self.angles_deg}")
        if self.disk_margin_px < 0:
            raise ConfigError(f"disk_margin_px must be >= 0, got {self.disk_margin_px}")
        if self.outside_fill not in OUTSIDE_FILLS:
            raise ConfigError(f"outside_fill must be one of {OUTSIDE_FILLS}, got {self.outside_fill!r}")


@dataclass
class MapGridSpec:
    """Grids of predicted maps (thesis Fig. 8.5 / 8.6 / 8.9 / 8.12): one figure per test condition."""

    scenes: int = 4

    def __post_init__(self) -> None:
        if not 1 <= self.scenes <= 12:
            raise ConfigError(f"scenes must be in [1, 12], got {self.scenes}")


@dataclass
class TimingSpec:
    """In-process ``select_action`` latency of each cell's replicate-0 checkpoint, round-robin."""

    episodes: int = 10

    def __post_init__(self) -> None:
        if self.episodes < 1:
            raise ConfigError(f"episodes must be >= 1, got {self.episodes}")


@dataclass
class QuickSpec:
    """``--quick``: a smoke run of the same plumbing with tiny sizes (results in ``<name>_quick/``)."""

    num_locations: int = 3
    replicates: int = 1
    steps: int = 10
    batch_size: int = 4
    eval_episodes: int = 2
    scenes: int = 2
    timing_episodes: int = 2
    datasets: list[str] | None = None
    models: list[str] | None = None
    tests: list[str] | None = None

    def __post_init__(self) -> None:
        for k in ("num_locations", "replicates", "steps", "batch_size", "eval_episodes", "scenes", "timing_episodes"):
            if getattr(self, k) < 1:
                raise ConfigError(f"{k} must be >= 1, got {getattr(self, k)}")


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
    replicates: int = 4
    eval_episodes: int = 50
    eval_batch_size: int = 2
    evaluate: bool = True
    thesis: list[ThesisRef] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    equivariance: EquivarianceSpec | None = None
    map_grid: MapGridSpec | None = None
    timing: TimingSpec | None = None
    quick: QuickSpec = field(default_factory=QuickSpec)
    quick_mode: bool = field(default=False, metadata={"internal": True})

    def __post_init__(self) -> None:
        _check_name("experiment", self.name)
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
        for d in self.datasets:
            for t in self.tests:
                env_config({**d.env, **t.env}, f"test {t.name!r} on dataset {d.name!r}")
        names = {"dataset": self.dataset_names, "model": self.model_names, "test": self.test_names}
        for i, ref in enumerate(self.thesis):
            for kind, known in names.items():
                if getattr(ref, kind) not in known:
                    raise ConfigError(f"thesis[{i}].{kind}: {getattr(ref, kind)!r} is not one of {sorted(known)}")
        for kind in ("datasets", "models", "tests"):
            subset = getattr(self.quick, kind)
            known = names[kind[:-1]]
            if subset is not None and (not subset or set(subset) - known):
                raise ConfigError(f"quick.{kind}: {subset} must be a non-empty subset of {sorted(known)}")
        if (self.equivariance or self.map_grid) and not any(m.policy == "eam" for m in self.models):
            raise ConfigError("equivariance / map_grid analyse EAM maps: add an 'eam' model")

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

    def thesis_value(self, dataset: str, model: str, test: str, metric: str) -> ThesisRef | None:
        for ref in self.thesis:
            if (ref.dataset, ref.model, ref.test, ref.metric) == (dataset, model, test, metric):
                return ref
        return None

    def for_quick(self) -> ExperimentConfig:
        """The smoke-mode variant: tiny sizes, optional subsets, results in ``<name>_quick``."""
        q = self.quick
        keep = lambda items, subset: [i for i in items if subset is None or i.name in subset]  # noqa: E731
        datasets = [
            dataclasses.replace(d, num_locations=min(d.num_locations, q.num_locations), grasps_per_location=1)
            for d in keep(self.datasets, q.datasets)
        ]
        models = [dataclasses.replace(m, steps=min(m.steps, q.steps), batch_size=min(m.batch_size, q.batch_size)) for m in keep(self.models, q.models)]
        tests = keep(self.tests, q.tests)
        names = ({d.name for d in datasets}, {m.name for m in models}, {t.name for t in tests})
        thesis = [r for r in self.thesis if r.dataset in names[0] and r.model in names[1] and r.test in names[2]]
        return dataclasses.replace(
            self,
            datasets=datasets,
            models=models,
            tests=tests,
            thesis=thesis,
            replicates=min(self.replicates, q.replicates),
            eval_episodes=min(self.eval_episodes, q.eval_episodes),
            equivariance=self.equivariance and dataclasses.replace(self.equivariance, scenes=min(self.equivariance.scenes, q.scenes)),
            map_grid=self.map_grid and dataclasses.replace(self.map_grid, scenes=min(self.map_grid.scenes, q.scenes)),
            timing=self.timing and dataclasses.replace(self.timing, episodes=min(self.timing.episodes, q.timing_episodes)),
            quick=dataclasses.replace(q, datasets=None, models=None, tests=None),
            quick_mode=True,
        )

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d.pop("quick_mode")
        return d


# ---------------------------------------------------------------------------------------------
# strict JSON -> dataclass conversion
# ---------------------------------------------------------------------------------------------
def _type_name(value: Any) -> str:
    return "null" if value is None else type(value).__name__


def _convert(tp: Any, value: Any, where: str) -> Any:
    origin = get_origin(tp)
    if tp is Any:
        return value
    if origin in (Union, types.UnionType):
        args = [a for a in get_args(tp) if a is not type(None)]
        if value is None:
            if type(None) in get_args(tp):
                return None
            raise ConfigError(f"{where}: must not be null")
        return _convert(args[0], value, where)
    if origin is list:
        if not isinstance(value, list):
            raise ConfigError(f"{where}: expected a list, got {_type_name(value)}")
        (item,) = get_args(tp)
        return [_convert(item, v, f"{where}[{i}]") for i, v in enumerate(value)]
    if tp is dict or origin is dict:
        if not isinstance(value, dict):
            raise ConfigError(f"{where}: expected an object, got {_type_name(value)}")
        return dict(value)
    if is_dataclass(tp):
        return _build(tp, value, where)
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: expected true or false, got {value!r}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where}: expected an integer, got {value!r}")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{where}: expected a number, got {value!r}")
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where}: expected a string, got {value!r}")
        return value
    raise TypeError(f"unsupported config type {tp!r} at {where}")


def _join(where: str, key: str) -> str:
    return f"{where}.{key}" if where else key


def _build(cls: type, data: Any, where: str) -> Any:
    here = where or "top level"
    if not isinstance(data, dict):
        raise ConfigError(f"{here}: expected an object, got {_type_name(data)}")
    hints = get_type_hints(cls)
    public = [f for f in fields(cls) if not f.metadata.get("internal")]
    allowed = {f.name for f in public}
    unknown = sorted(set(data) - allowed)
    if unknown:
        raise ConfigError(f"{here}: unknown key(s) {unknown}; allowed keys are {sorted(allowed)}")
    missing = [
        f.name for f in public
        if f.name not in data and f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
    ]
    if missing:
        raise ConfigError(f"{here}: missing required key(s) {missing}")
    kwargs = {k: _convert(hints[k], v, _join(where, k)) for k, v in data.items()}
    try:
        return cls(**kwargs)
    except ConfigError as e:
        raise ConfigError(f"{here}: {e}") from None


def parse_config(data: dict, source: str = "<config>") -> ExperimentConfig:
    """An :class:`ExperimentConfig` from a JSON object; :class:`ConfigError` names the bad key path."""
    try:
        return _build(ExperimentConfig, data, "")
    except ConfigError as e:
        raise ConfigError(f"{source}: {e}") from None


def load_config(path: str | Path) -> ExperimentConfig:
    """Parse ``path`` (a JSON file); errors name the file and the key path, e.g. ``x.json: models[1]: steps ...``."""
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such experiment config") from None
    except json.JSONDecodeError as e:
        raise ConfigError(f"{path}: not valid JSON ({e})") from None
    return parse_config(data, str(path))


__all__ = [
    "ConfigError",
    "DatasetSpec",
    "EquivarianceSpec",
    "ExperimentConfig",
    "MapGridSpec",
    "ModelSpec",
    "QuickSpec",
    "TestSpec",
    "ThesisRef",
    "TimingSpec",
    "env_config",
    "load_config",
    "parse_config",
]
