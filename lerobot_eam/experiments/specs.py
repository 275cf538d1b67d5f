"""The parts of an experiment config: datasets, models, tests, analyses, quick mode (the published
numbers beside them: :mod:`.references`).

Each part validates itself on construction and raises :class:`ConfigError` saying what is wrong;
:mod:`.config` assembles them into an :class:`~.config.ExperimentConfig` and :mod:`.parsing`
builds them from JSON. Rates are percent; ``steps`` are optimizer updates of ``batch_size`` frames.
"""

from __future__ import annotations

import dataclasses
import re
from dataclasses import dataclass, field, fields

from datasets_gen.generate import EXPERTS, VELOCITY_ENV
from lerobot_eam.envs.configuration import PandaGraspConfig

POLICIES = ("eam", "act", "cnn_lstm")
# Policies that learn from the velocity expert's labels; the others read their labels from the grasp
# expert's actions (EAM's grasp point is every action frame's x, y), see DatasetSpec.expert_for.
VELOCITY_POLICIES = ("cnn_lstm",)
# Thesis metrics a ThesisRef may carry: ch. 8's reach (and lift), ch. 6's success and stopping accuracy (Eq. 6.1).
METRICS = ("is_reached", "is_success", "is_thesis_success", "stopping_accuracy")
# Thesis ch. 6: a velocity policy is judged at 150 steps when it never stopped.
THESIS_VELOCITY_EPISODE_STEPS = 150
# The env a cnn_lstm policy is evaluated in, on top of the test's: the velocity demonstrations'
# env (random start pose, wrist camera, no live top image) and the thesis' 150 steps.
VELOCITY_EVAL_ENV = {**VELOCITY_ENV, "episode_length": THESIS_VELOCITY_EPISODE_STEPS}
EVAL_SEED_STRIDE = 1000  # replicate r is evaluated on seeds EVAL_SEED + 1000 r + [0, eval_episodes)
NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")
# Set by the runner for every run; a config must not fight over them.
RESERVED_ENV_KEYS = ("episode_log", "terminate_on_success")
RESERVED_POLICY_ARGS = ("type", "device", "push_to_hub", "path", "overlay_dir", "max_overlays", "repo_id")


class ConfigError(ValueError):
    """An experiment config is malformed: unknown key, missing key, wrong type or bad value."""


def check_name(kind: str, name: str) -> None:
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


def env_config(env: dict, what: str, base: PandaGraspConfig | None = None) -> PandaGraspConfig:
    """A validated :class:`PandaGraspConfig`: ``base`` (default: the defaults) with the fields in
    ``env`` replaced (ConfigError on unknown fields or bad values)."""
    _check_env_keys(env, what)
    try:
        return dataclasses.replace(base, **env) if base is not None else PandaGraspConfig.from_dict(dict(env))
    except (ValueError, TypeError) as e:
        raise ConfigError(f"{what}: {e}") from None


@dataclass
class DatasetSpec:
    """A training dataset of ``num_locations`` object placements (one grasp each by default).

    ``expert``: ``"grasp"`` (EAM's demonstrations) or ``"velocity"`` (``--expert velocity``, the
    velocity baseline's, thesis 5.1). The default leaves the dataset's identity, and so its cache
    name, as before. A velocity dataset's row trains its ``cnn_lstm`` models on the velocity
    demonstrations and its EAM / ACT models on the grasp expert's demonstrations of the same
    placements (:meth:`expert_for`): EAM reads its grasp label from every action frame, which a
    velocity demonstration's straight approach does not hold.

    Replicate ``r`` is generated with seed ``seed + r``: independently sampled placements. The
    placements of a seed depend only on (seed, location index), so for one seed the 20-location
    dataset is a prefix of the 75-location one (nested sample sizes, independent replicates).
    """

    name: str
    num_locations: int
    env: PandaGraspConfig  # JSON: an object of PandaGraspConfig fields (the others keep their defaults)
    label: str | None = None
    grasps_per_location: int = 1
    seed: int = 0
    expert: str = "grasp"
    grasp_fraction: float = 0.5

    def __post_init__(self) -> None:
        check_name("dataset", self.name)
        if not 0.0 <= self.grasp_fraction <= 1.0:
            raise ConfigError(f"grasp_fraction must be in [0, 1] (0: the object's centre), got {self.grasp_fraction!r}")
        if self.expert not in EXPERTS:
            raise ConfigError(f"expert must be one of {EXPERTS}, got {self.expert!r}")
        if self.num_locations < 1:
            raise ConfigError(f"num_locations must be >= 1, got {self.num_locations}")
        if self.grasps_per_location < 1:
            raise ConfigError(f"grasps_per_location must be >= 1, got {self.grasps_per_location}")
        if not isinstance(self.env, PandaGraspConfig):
            raise ConfigError(f"env must be a PandaGraspConfig, got a {type(self.env).__name__}")

    @property
    def display(self) -> str:
        return self.label or self.name

    def expert_for(self, policy: str | None) -> str:
        """The expert whose demonstrations train ``policy`` on this dataset (None: ``expert``)."""
        return self.expert if policy is None or policy in VELOCITY_POLICIES else "grasp"


@dataclass
class ModelSpec:
    """A policy trained with ``lerobot-train --policy.type=<policy> --policy.<k>=<v> ...``.

    ``steps`` optimizer updates of ``batch_size`` frames, or ``epochs`` passes over the training
    dataset's frames (``steps = ceil(total_frames * epochs / batch_size)``,
    :func:`lerobot_eam.policies.cnn_lstm.steps_for_epochs`, fixed once the dataset exists): exactly
    one of the two. The final checkpoint (``checkpoints/last``) is the one evaluated, never a
    selected one, unless ``eval_step`` names an earlier one: a learning curve from one training.
    ``save_every`` (``--save_freq``) keeps a checkpoint every so many steps; models with the same
    training fields and ``save_every`` share one training (the cache key leaves ``eval_step`` out),
    each evaluating its own checkpoint. Replicate ``r`` trains with ``--seed=seed + r``.
    """

    name: str
    policy: str
    steps: int | None = None
    args: dict = field(default_factory=dict)
    label: str | None = None
    batch_size: int = 16
    seed: int = 1000
    num_workers: int = 0
    epochs: int | None = None
    save_every: int | None = None
    eval_step: int | None = None

    def __post_init__(self) -> None:
        check_name("model", self.name)
        self._check_checkpoints()
        if self.policy not in POLICIES:
            raise ConfigError(f"policy must be one of {POLICIES}, got {self.policy!r}")
        if (self.steps is None) == (self.epochs is None):
            raise ConfigError(f"give exactly one of steps and epochs, got steps={self.steps}, epochs={self.epochs}")
        if (self.steps or self.epochs) < 1:
            raise ConfigError(f"steps / epochs must be >= 1, got {self.steps or self.epochs}")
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
        if self.policy == "eam" and not isinstance(self.args.get("backbone"), str):
            raise ConfigError("an 'eam' model needs args.backbone ('unet', 'C4', 'C8', 'D4', ...)")
        # The network's group: EAM's backbone ('unet' plain), the velocity baseline's encoder ('cnn' plain, the default).
        key, plain = {"eam": ("backbone", "unet"), "cnn_lstm": ("encoder", "cnn")}.get(self.policy, (None, None))
        if key is not None and self.args.get(key, plain) != plain:
            from lerobot_eam.backbones import from_name

            try:
                from_name(self.args[key])
            except (ValueError, TypeError) as e:
                raise ConfigError(f"args.{key}: {e}") from None
        if self.policy == "act" and self.args.get("pretrained_backbone_weights", "missing") is not None:
            raise ConfigError(
                "an 'act' model needs args.pretrained_backbone_weights = null: the default ImageNet "
                "weights are a download, and these machines are offline"
            )

    def _check_checkpoints(self) -> None:
        if self.save_every is not None and self.save_every < 1:
            raise ConfigError(f"save_every must be >= 1 step, got {self.save_every}")
        if self.eval_step is None:
            return
        if self.steps is None:
            raise ConfigError("eval_step needs a steps budget (the checkpoint is named by its step): replace epochs by steps")
        if not 1 <= self.eval_step <= self.steps:
            raise ConfigError(f"eval_step must be in [1, steps={self.steps}], got {self.eval_step}")
        if self.eval_step < self.steps and (self.save_every is None or self.eval_step % self.save_every):
            raise ConfigError(f"eval_step {self.eval_step} is not a saved checkpoint: set save_every to a divisor of "
                              f"it (e.g. {self.eval_step}), got save_every={self.save_every}")

    @property
    def display(self) -> str:
        return self.label or self.name

    def describe(self) -> str:
        """The training configuration in one line, as stated under the results table."""
        args = ", ".join(f"{k}={'null' if v is None else v}" for k, v in self.args.items())
        budget = f"{self.steps} steps" if self.steps is not None else f"{self.epochs} epochs (steps_for_epochs of the dataset)"
        which = "final checkpoint" if self.eval_step in (None, self.steps) else f"checkpoint at step {self.eval_step}"
        return f"`{self.policy}` ({args}); {budget} x batch {self.batch_size}, {which}"


@dataclass
class TestSpec:
    """A test condition: env overrides applied on top of the training dataset's env.

    ``datasets``: the training datasets whose models it tests (None: all), e.g. a right-half test
    of the model trained on the left half only.
    """

    name: str
    env: dict = field(default_factory=dict)
    label: str | None = None
    datasets: list[str] | None = None

    def __post_init__(self) -> None:
        check_name("test", self.name)
        _check_env_keys(self.env, "env")
        if self.datasets is not None and not self.datasets:
            raise ConfigError("datasets must be null (all) or a non-empty list of dataset names")

    def applies_to(self, dataset: str) -> bool:
        return self.datasets is None or dataset in self.datasets

    @property
    def display(self) -> str:
        return self.label or self.name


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
class LatencySpec:
    """Per run, after its evaluations: ``select_action`` latency of its checkpoint in its first
    test's evaluation env, ``episodes`` episodes in the run's own process (``--jobs`` > 1 shares
    the cores: the post-run round-robin ``timing`` gives the reliable ratios)."""

    episodes: int = 1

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


__all__ = [
    "ConfigError",
    "DatasetSpec",
    "EquivarianceSpec",
    "LatencySpec",
    "MapGridSpec",
    "ModelSpec",
    "QuickSpec",
    "TestSpec",
    "TimingSpec",
    "VELOCITY_EVAL_ENV",
    "VELOCITY_POLICIES",
    "check_name",
    "env_config",
]
