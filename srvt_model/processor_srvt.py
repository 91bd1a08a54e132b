"""Processors of the S-RVT policy: rename -> batch -> device -> (identity) normalisation.

Nothing is normalised (``SRVTConfig.normalization_mapping`` is identity for every feature type):
camera matrices and depth are geometry and must reach the policy as they are; the instruction
(``task``) passes through untouched and is encoded inside the policy.
"""

from __future__ import annotations

from typing import Any

import torch
from lerobot.processor import PolicyAction, PolicyProcessorPipeline, make_default_pre_post_processors

from srvt_model.configuration_srvt import SRVTConfig


def make_srvt_pre_post_processors(
    config: SRVTConfig, dataset_stats: dict[str, dict[str, torch.Tensor]] | None = None
) -> tuple[PolicyProcessorPipeline[dict[str, Any], dict[str, Any]], PolicyProcessorPipeline[PolicyAction, PolicyAction]]:
    return make_default_pre_post_processors(config, dataset_stats)
