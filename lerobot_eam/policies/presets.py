"""What this package's policy configs share of LeRobot's config contract."""

from __future__ import annotations

from lerobot.configs import NormalizationMode
from lerobot.optim import AdamConfig

from lerobot_eam.errors import reported_by_cli


def identity_normalization() -> dict[str, NormalizationMode]:
    """A ``normalization_mapping`` that leaves images, state and action as they are."""
    return {"VISUAL": NormalizationMode.IDENTITY, "STATE": NormalizationMode.IDENTITY, "ACTION": NormalizationMode.IDENTITY}


class PolicyConfigMixin:
    """Mixin of a ``PreTrainedConfig`` (listed before it): values checked up front, Adam, no scheduler.

    ``__post_init__`` runs the class' ``_check_values()`` so that its ``ValueError`` s reach
    LeRobot's command line as they are (:func:`~lerobot_eam.errors.reported_by_cli`); the optimizer
    is Adam from the ``optimizer_lr`` / ``optimizer_weight_decay`` fields without an LR scheduler,
    and no reward windows are requested (the thesis trains every model so).
    """

    optimizer_lr: float
    optimizer_weight_decay: float

    def __post_init__(self) -> None:
        super().__post_init__()
        with reported_by_cli():  # the message, not draccus' "Couldn't instantiate", ends the CLI output
            self._check_values()

    def _check_values(self) -> None:
        raise NotImplementedError

    @property
    def reward_delta_indices(self) -> None:
        return None

    def get_optimizer_preset(self) -> AdamConfig:
        return AdamConfig(lr=self.optimizer_lr, weight_decay=self.optimizer_weight_decay)

    def get_scheduler_preset(self) -> None:
        return None
