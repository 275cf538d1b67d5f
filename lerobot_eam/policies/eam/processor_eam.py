"""Pre/post-processing pipelines of the EAM policy (LeRobot's default steps, identity normalization).

LeRobot's batch -> transition converter keeps only ``observation.*``, ``action`` and a fixed set
of metadata keys, which would drop the grasp label (``grasp_target``: a dataset feature that is
deliberately *not* an observation, so no policy can read it at evaluation time). The training
pre-processor therefore converts batches with :func:`batch_to_transition_keeping`, which carries
the label through as complementary data; at evaluation it is simply absent.
"""

from __future__ import annotations

from functools import partial
from typing import Any

import torch
from lerobot.processor import PolicyAction, PolicyProcessorPipeline, TransitionKey, make_default_policy_processor_steps
from lerobot.processor.converters import batch_to_transition
from lerobot.processor.factory import make_policy_processor_pipelines

from .configuration_eam import EAMConfig


def batch_to_transition_keeping(batch: dict[str, Any], keys: tuple[str, ...]) -> dict:
    transition = batch_to_transition(batch)
    extra = {k: batch[k] for k in keys if k in batch}
    if extra:
        comp = dict(transition.get(TransitionKey.COMPLEMENTARY_DATA) or {})
        comp.update(extra)
        transition[TransitionKey.COMPLEMENTARY_DATA] = comp
    return transition


def make_eam_pre_post_processors(
    config: EAMConfig,
    dataset_stats: dict[str, dict[str, torch.Tensor]] | None = None,
) -> tuple[
    PolicyProcessorPipeline[dict[str, Any], dict[str, Any]],
    PolicyProcessorPipeline[PolicyAction, PolicyAction],
]:
    """Rename -> Batch -> Device -> Normalize (identity) and Unnormalize (identity) -> CPU."""
    s = make_default_policy_processor_steps(config, dataset_stats, normalizer_device=config.device)
    pre, post = make_policy_processor_pipelines(
        input_steps=[s.rename_observations, s.add_batch_dim, s.to_device, s.normalize],
        output_steps=[s.unnormalize, s.to_cpu],
    )
    pre.to_transition = partial(batch_to_transition_keeping, keys=(config.label_key,))
    return pre, post
