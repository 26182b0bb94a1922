"""Shared figure conventions: Agg figures without pyplot, action colours, axis labels with units, PNG writing."""

from __future__ import annotations

import io
import math
import os
from pathlib import Path

import numpy as np
import torch
from matplotlib.colors import ListedColormap
from matplotlib.figure import Figure

from torchrl_trees._io import atomic_write
from torchrl_trees.envs import EnvSpec

# Colour-blind friendly (Okabe-Ito) colours for discrete actions.
ACTION_COLORS = ("#0072B2", "#F0E442", "#D55E00", "#009E73", "#CC79A7", "#56B4E9", "#E69F00", "#000000")
CONTINUOUS_CMAP = "coolwarm"

# Units of the observations, from the gymnasium documentation of each environment.
_UNITS = {
    "cartpole": {"x": "m", "x_dot": "m/s", "theta": "rad", "theta_dot": "rad/s"},
    "cartpole_swingup": {"x": "m", "x_dot": "m/s", "theta": "rad", "theta_dot": "rad/s"},
    "pendulum": {"theta": "rad", "theta_dot": "rad/s"},
    "acrobot": {"theta1": "rad", "theta2": "rad", "theta1_dot": "rad/s", "theta2_dot": "rad/s"},
    "mountaincar": {"position": "m"},
    "mountaincar_continuous": {"position": "m"},
    "lunarlander": {"angle": "rad"},
}


def figure(width: float, height: float) -> Figure:
    """A matplotlib ``Figure`` (Agg canvas, no pyplot state), ``width × height`` inches."""
    return Figure(figsize=(width, height), layout="constrained")


def axis_label(spec: EnvSpec, name: str) -> str:
    """``name`` with its unit where known: ``"theta_dot [rad/s]"``."""
    unit = _UNITS.get(spec.name, {}).get(name)
    return f"{name} [{unit}]" if unit else name


def action_cmap(n_actions: int) -> ListedColormap:
    """One colour per discrete action: the Okabe-Ito colours for up to 8, else ``tab20`` for up to 20,
    else evenly spaced ``turbo`` colours (an env outside the registry may have any number).

    >>> action_cmap(3).N, action_cmap(12).N, action_cmap(50).N
    (3, 12, 50)
    """
    if not isinstance(n_actions, int) or n_actions < 1:
        raise ValueError(f"n_actions must be a positive int, got {n_actions!r}")
    if n_actions <= len(ACTION_COLORS):
        return ListedColormap(ACTION_COLORS[:n_actions])
    from matplotlib import colormaps

    if n_actions <= 20:
        return ListedColormap(colormaps["tab20"].colors[:n_actions])
    return ListedColormap(colormaps["turbo"](np.linspace(0.0, 1.0, n_actions)))


def action_range(spec: EnvSpec, *observed: torch.Tensor) -> tuple[float, float]:
    """The colour range of a continuous action's first dimension: its bounds, where a bound is
    infinite (an unbounded action space) the range of the ``observed`` values of that dimension.

    >>> from torchrl_trees.envs import get_spec
    >>> action_range(get_spec("pendulum"), torch.tensor([5.0]))
    (-2.0, 2.0)
    """
    low, high = spec.action_low[0], spec.action_high[0]
    if math.isfinite(low) and math.isfinite(high):
        return float(low), float(high)
    values = torch.cat([v.detach().reshape(-1).double() for v in observed]) if observed else torch.zeros(0)
    values = values[torch.isfinite(values)]
    seen_low, seen_high = (float(values.min()), float(values.max())) if values.numel() else (0.0, 0.0)
    low = low if math.isfinite(low) else min(seen_low, high if math.isfinite(high) else seen_low)
    high = high if math.isfinite(high) else max(seen_high, low)
    return float(low), float(high if high > low else low + 1.0)


def save_png(fig: Figure, path: str | os.PathLike, dpi: int) -> Path:
    """Write ``fig`` as a small PNG atomically (a 256-colour palette: 2-4x smaller than RGBA).

    Every text holding a ``$`` is shown as it is, never as mathtext: feature and action names come
    from the tree file, and a name such as ``$x^$`` would otherwise be parsed as TeX and fail the
    whole figure. The explanations use no mathtext of their own.
    """
    from matplotlib.text import Text
    from PIL import Image

    for artist in fig.findobj(Text):
        if "$" in artist.get_text():
            artist.set_parse_math(False)
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=dpi)
    buffer.seek(0)
    image = Image.open(buffer).convert("RGB").quantize(colors=256, method=Image.Quantize.MEDIANCUT)
    return atomic_write(path, lambda f: image.save(f, format="PNG", optimize=True))
