"""Samplers as TorchRL collectors: EPS (oracle episodes), BB (bounding box), ITER (best tree's visits).
Each is one module (its :class:`SamplerOptions` and collectors), a ``conf/sampler/`` group and an
entry in :data:`SAMPLER_OPTIONS`."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any

from torchrl_trees.collectors.base import (
    SamplerBase,
    fidelity,
    fidelity_text,
    label,
    make_dataset_buffer,
)
from torchrl_trees.collectors.box import BBOptions, BoundingBox, BoundingBoxSampler
from torchrl_trees.collectors.episodes import EpisodeSampler, EpsOptions
from torchrl_trees.collectors.iterative import IterativeSampler, IterOptions
from torchrl_trees.collectors.options import SamplerOptions

SAMPLER_OPTIONS: dict[str, type[SamplerOptions]] = {cls.name: cls for cls in (EpsOptions, BBOptions, IterOptions)}
"""The samplers by name: what ``distill(sampler="eps")`` and ``sampler=eps`` in Hydra pick."""
SAMPLERS = tuple(SAMPLER_OPTIONS)


def sampler_options(sampler: str | SamplerOptions | Mapping[str, Any]) -> SamplerOptions:
    """The options object for ``sampler``: a name (its defaults), an options object, or a mapping.

    A mapping is a Hydra sampler group (``conf/sampler/*.yaml``): ``name`` picks the class, the
    other keys are its fields; an unknown key is refused with the valid ones.

    >>> sampler_options("eps")
    EpsOptions(n_samples=30000)
    >>> sampler_options({"name": "bb", "n_samples": 500, "iqr_factor": 1.0})
    BBOptions(n_samples=500, iqr_factor=1.0)
    """
    if isinstance(sampler, SamplerOptions):
        return sampler
    if isinstance(sampler, str):
        name, values = sampler, {}
    elif isinstance(sampler, Mapping):
        values = dict(sampler)
        name = values.pop("name", None)
    else:
        raise TypeError(f"sampler must be a name, an options object or a mapping, got {sampler!r}")
    if name not in SAMPLER_OPTIONS:
        raise ValueError(f"unknown sampler {name!r}; valid samplers are: {', '.join(SAMPLER_OPTIONS)}")
    cls = SAMPLER_OPTIONS[name]
    fields = [f.name for f in dataclasses.fields(cls)]
    unknown = sorted(set(values) - set(fields))
    if unknown:
        raise ValueError(f"unknown option(s) {', '.join(unknown)} for sampler {name!r}; "
                         f"its options are: {', '.join(fields)}")
    return cls(**values)


__all__ = ["SAMPLERS", "SAMPLER_OPTIONS", "BBOptions", "BoundingBox", "BoundingBoxSampler", "EpisodeSampler",
           "EpsOptions", "IterOptions", "IterativeSampler", "SamplerBase", "SamplerOptions", "fidelity",
           "fidelity_text", "label", "make_dataset_buffer", "sampler_options"]
