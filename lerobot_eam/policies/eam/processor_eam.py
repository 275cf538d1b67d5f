"""Pre/post-processing pipelines of the EAM policy (LeRobot's default steps, identity normalization).

The pipelines are LeRobot's own, with its default batch converter, so ``lerobot-train
--resume=true`` reloads exactly what training used. The grasp label travels in ``action``, which
that converter keeps (see ``EAMConfig.label_key``).
"""

from __future__ import annotations

from typing import Any

import torch
from lerobot.processor import PolicyAction, PolicyProcessorPipeline, make_default_policy_processor_steps
from lerobot.processor.factory import make_policy_processor_pipelines

from .configuration_eam import EAMConfig


def make_eam_pre_post_processors(
    config: EAMConfig,
    dataset_stats: dict[str, dict[str, torch.Tensor]] | None = None,
) -> tuple[
    PolicyProcessorPipeline[dict[str, Any], dict[str, Any]],
    PolicyProcessorPipeline[PolicyAction, PolicyAction],
]:
    """Rename -> Batch -> Device -> Normalize (identity) and Unnormalize (identity) -> CPU."""
    s = make_default_policy_processor_steps(config, dataset_stats, normalizer_device=config.device)
    return make_policy_processor_pipelines(
        input_steps=[s.rename_observations, s.add_batch_dim, s.to_device, s.normalize],
        output_steps=[s.unnormalize, s.to_cpu],
    )
