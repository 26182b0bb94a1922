"""Samplers as TorchRL collectors: EPS (oracle episodes), BB (bounding box), ITER (best tree's visits)."""

from torchrl_trees.collectors.base import SamplerBase, label, make_dataset_buffer
from torchrl_trees.collectors.box import BoundingBox, BoundingBoxSampler
from torchrl_trees.collectors.episodes import EpisodeSampler
from torchrl_trees.collectors.iterative import IterativeSampler

SAMPLERS = ("eps", "bb", "iter")

__all__ = [
    "SAMPLERS",
    "BoundingBox",
    "BoundingBoxSampler",
    "EpisodeSampler",
    "IterativeSampler",
    "SamplerBase",
    "label",
    "make_dataset_buffer",
]
