"""Published numbers an experiment's tables show beside its own: the thesis' (per cell) and other
papers' (per pick-and-place dataset). Rates are percent."""

from __future__ import annotations

from dataclasses import dataclass

from lerobot_eam.experiments.specs import METRICS, ConfigError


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


@dataclass
class PaperRef:
    """A success rate another paper published for a task like dataset ``dataset``'s, percent: shown
    beside that dataset's rows of a pick-and-place table as ``value (label)``, with ``source`` (the
    paper, its task and gripper) under the table. Its simulator and robot are not ours."""

    dataset: str
    value: float
    label: str
    source: str

    def __post_init__(self) -> None:
        if not 0.0 <= self.value <= 100.0:
            raise ConfigError(f"value is a percentage in [0, 100], got {self.value}")
        if not self.label or not self.source:
            raise ConfigError("label (a short name, e.g. 'ETN') and source (paper, task, gripper) must not be empty")


__all__ = ["PaperRef", "ThesisRef"]
