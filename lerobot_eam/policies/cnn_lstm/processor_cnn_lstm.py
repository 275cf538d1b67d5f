"""Pre/post-processing pipelines of the cnn_lstm policy (LeRobot's default steps, identity normalization).

LeRobot's own pipelines, as for ``eam``, so ``lerobot-train --resume=true`` and ``lerobot-eval``
reload exactly what training used: the wrist image stays float in [0, 1], ``observation.state``
stays the TCP in metres and radians (the policy adds its velocity to it) and ``action`` the
absolute TCP target. The velocity labels do not pass through these pipelines (LeRobot's batch
converter drops keys outside ``observation.*`` / ``action``); the policy looks them up by frame
index (:class:`~lerobot_eam.policies.cnn_lstm.modeling_cnn_lstm.CNNLSTMPolicy`).
"""

from __future__ import annotations

from typing import Any

import torch
from lerobot.processor import PolicyAction, PolicyProcessorPipeline, make_default_pre_post_processors

from .configuration_cnn_lstm import CNNLSTMConfig


def make_cnn_lstm_pre_post_processors(
    config: CNNLSTMConfig,
    dataset_stats: dict[str, dict[str, torch.Tensor]] | None = None,
) -> tuple[
    PolicyProcessorPipeline[dict[str, Any], dict[str, Any]],
    PolicyProcessorPipeline[PolicyAction, PolicyAction],
]:
    """Rename -> Batch -> Device -> Normalize (identity) and Unnormalize (identity) -> CPU."""
    return make_default_pre_post_processors(config, dataset_stats, normalizer_device=config.device)
