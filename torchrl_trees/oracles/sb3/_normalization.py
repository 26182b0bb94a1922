"""Observation normalisation of models trained inside SB3's ``VecNormalize`` (RL Zoo ``normalize: true``).

The statistics live in a pickle (``vecnormalize.pkl``) that is never opened here: the user passes
them as a mapping or an ``.npz`` file.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import torch
from torch import nn

__all__ = ["VecNormalizeObs", "normalization", "warn_if_vecnormalize"]

logger = logging.getLogger(__name__)


class VecNormalizeObs(nn.Module):
    """SB3 ``VecNormalize``'s observation transform, ``[*B, D] -> [*B, D]``.

    ``clip((x - mean) / sqrt(var + epsilon), -clip_obs, clip_obs)``, computed in float64 as SB3
    does (its running statistics are float64), returned as float32.

    Example:
        >>> norm = VecNormalizeObs(mean=[1.0, 0.0], var=[4.0, 1.0])
        >>> norm(torch.tensor([[3.0, 100.0]]))
        tensor([[ 1., 10.]])
    """

    def __init__(self, mean, var, clip_obs: float = 10.0, epsilon: float = 1e-8):
        super().__init__()
        mean = torch.as_tensor(np.asarray(mean, dtype=np.float64).ravel())
        var = torch.as_tensor(np.asarray(var, dtype=np.float64).ravel())
        if mean.shape != var.shape or (var < 0).any() or not (clip_obs > 0 and epsilon >= 0):
            raise ValueError(
                "observation normalisation needs mean and var of the same shape, var >= 0, "
                f"clip_obs > 0 and epsilon >= 0 (got shapes {tuple(mean.shape)}, "
                f"{tuple(var.shape)}, clip_obs={clip_obs}, epsilon={epsilon})"
            )
        self.register_buffer("mean", mean)
        self.register_buffer("std", torch.sqrt(var + epsilon))
        self.clip_obs = float(clip_obs)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        z = (x.to(torch.float64) - self.mean) / self.std
        return z.clamp(-self.clip_obs, self.clip_obs).to(torch.float32)


def normalization(spec, dim: int) -> VecNormalizeObs | None:
    """``None``, a mapping or an ``.npz`` path with ``mean``, ``var`` (+ ``clip_obs``, ``epsilon``)."""
    if spec is None:
        return None
    if isinstance(spec, (str, Path)):
        path = Path(spec)
        if not path.is_file():
            raise FileNotFoundError(f"observation normalisation file {str(path)!r} does not exist")
        with np.load(path, allow_pickle=False) as npz:
            spec = {k: npz[k] for k in npz.files}
    if not hasattr(spec, "keys") or not {"mean", "var"} <= set(spec.keys()):
        raise ValueError(
            "obs_normalization must be None, or a mapping / .npz file with 'mean' and 'var' "
            "(optionally 'clip_obs', 'epsilon'): SB3 VecNormalize's obs_rms.mean, obs_rms.var"
        )
    unknown = set(spec.keys()) - {"mean", "var", "clip_obs", "epsilon"}
    if unknown:
        raise ValueError(f"obs_normalization: unknown entries {sorted(unknown)}")
    norm = VecNormalizeObs(
        spec["mean"], spec["var"],
        clip_obs=float(spec.get("clip_obs", 10.0)), epsilon=float(spec.get("epsilon", 1e-8)),
    )
    if norm.mean.numel() != dim:
        raise ValueError(
            f"obs_normalization has {norm.mean.numel()} entries, the checkpoint observes {dim}"
        )
    return norm


def warn_if_vecnormalize(path: Path) -> None:
    """RL Zoo keeps ``vecnormalize.pkl`` beside the zip or in a folder named after it."""
    for candidate in (path.parent / "vecnormalize.pkl", path.with_suffix("") / "vecnormalize.pkl"):
        if candidate.is_file():
            logger.warning(
                "%s: found %s: this model was trained on normalised observations; without "
                "obs_normalization=... its actions are wrong (see from_sb3's docstring)",
                path, candidate,
            )
