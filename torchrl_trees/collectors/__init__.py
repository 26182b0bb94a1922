"""Samplers as TorchRL collectors: EPS (oracle episodes), BB (bounding box), ITER (best tree's visits)."""

from torchrl_trees.collectors.base import SamplerBase, label, make_dataset_buffer
from torchrl_trees.collectors.box import BoundingBox, BoundingBoxSampler
from torchrl_trees.collectors.episodes import EpisodeSampler
from torchrl_trees.collectors.iterative import IterativeSampler
from torchrl_trees.collectors.options import (
    SAMPLER_OPTIONS,
    BBOptions,
    EpsOptions,
    IterOptions,
    SamplerOptions,
    sampler_options,
)

SAMPLERS = tuple(SAMPLER_OPTIONS)

__all__ = [
    "SAMPLERS",
    "SAMPLER_OPTIONS",
    "BBOptions",
    "BoundingBox",
    "BoundingBoxSampler",
    "EpisodeSampler",
    "EpsOptions",
    "IterOptions",
    "IterativeSampler",
    "SamplerBase",
    "SamplerOptions",
    "label",
    "make_dataset_buffer",
    "sampler_options",
]
