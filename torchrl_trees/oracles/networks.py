"""The oracle network: frozen observation normalisation + MLP + an output head, tensor in / tensor out.

One class serves every algorithm so that a checkpoint is just ``architecture`` (plain values) plus a
``state_dict`` (tensors):

- ``head="identity"``: scores ``[*B, K]`` (DQN Q-values, PPO logits) — the oracle takes the argmax;
- ``head="tanh"``: ``low + (tanh(y) + 1) / 2 * (high - low)``, the action ``[*B, A]`` (TD3 actor);
- ``head="tanh_mean"``: the same squashing applied to the first half of the outputs (the location of a
  SAC / PPO tanh-normal policy whose MLP emits ``[loc, scale]``, ``2A`` values), i.e. the policy's
  deterministic (median) action.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

__all__ = ["HEADS", "OracleNet"]

HEADS = ("identity", "tanh", "tanh_mean")
_ACTIVATIONS = {"relu": nn.ReLU, "tanh": nn.Tanh, "elu": nn.ELU}


class OracleNet(nn.Module):
    """Normalise, MLP, head: observation ``[*B, D]`` -> scores ``[*B, K]`` or action ``[*B, A]``.

    Args:
        obs_dim: observation dimension ``D``.
        out_dim: number of MLP outputs (``K`` scores, ``A`` actions, or ``2A`` for ``"tanh_mean"``).
        hidden: hidden layer widths.
        activation: ``"relu"``, ``"tanh"`` or ``"elu"``.
        head: one of :data:`HEADS` (see the module docstring).
        action_low / action_high: action bounds (``A`` values) for the tanh heads.
        obs_loc / obs_scale: the normalisation ``(obs - loc) / scale`` (default: identity); buffers, so
            they travel with the ``state_dict``.

    Example:
        >>> net = OracleNet(3, 1, hidden=(8, 8), head="tanh", action_low=[-2.0], action_high=[2.0])
        >>> net(torch.zeros(5, 3)).shape
        torch.Size([5, 1])
        >>> bool(net(torch.randn(7, 3) * 100).abs().max() <= 2.0)
        True
    """

    def __init__(
        self,
        obs_dim: int,
        out_dim: int,
        hidden: Sequence[int] = (256, 256),
        activation: str = "relu",
        head: str = "identity",
        action_low: Sequence[float] | None = None,
        action_high: Sequence[float] | None = None,
        obs_loc: torch.Tensor | Sequence[float] | None = None,
        obs_scale: torch.Tensor | Sequence[float] | None = None,
    ):
        super().__init__()
        if head not in HEADS:
            raise ValueError(f"unknown head {head!r}; valid heads are: {', '.join(HEADS)}")
        if activation not in _ACTIVATIONS:
            raise ValueError(
                f"unknown activation {activation!r}; valid: {', '.join(_ACTIVATIONS)}"
            )
        if obs_dim < 1 or out_dim < 1:
            raise ValueError(f"obs_dim and out_dim must be >= 1, got {obs_dim} and {out_dim}")
        self.obs_dim, self.out_dim = int(obs_dim), int(out_dim)
        self.hidden = tuple(int(h) for h in hidden)
        self.activation, self.head = activation, head
        loc = torch.zeros(obs_dim) if obs_loc is None else torch.as_tensor(obs_loc, dtype=torch.float32)
        scale = torch.ones(obs_dim) if obs_scale is None else torch.as_tensor(obs_scale, dtype=torch.float32)
        if loc.shape != (obs_dim,) or scale.shape != (obs_dim,):
            raise ValueError(f"obs_loc and obs_scale must have shape ({obs_dim},)")
        if not bool((scale > 0).all()):
            raise ValueError("obs_scale must be strictly positive")
        self.register_buffer("obs_loc", loc.clone())
        self.register_buffer("obs_scale", scale.clone())
        if head != "identity":
            if action_low is None or action_high is None:
                raise ValueError(f"head {head!r} needs action_low and action_high")
            low = torch.as_tensor(action_low, dtype=torch.float32).reshape(-1)
            high = torch.as_tensor(action_high, dtype=torch.float32).reshape(-1)
            n_act = out_dim // 2 if head == "tanh_mean" else out_dim
            if low.shape != (n_act,) or high.shape != (n_act,):
                raise ValueError(
                    f"head {head!r} with out_dim={out_dim} needs {n_act} action bounds, got {low.numel()}"
                )
            if head == "tanh_mean" and out_dim % 2:
                raise ValueError("head 'tanh_mean' needs an even out_dim (loc and scale)")
            self.register_buffer("action_low", low)
            self.register_buffer("action_high", high)
        layers: list[nn.Module] = []
        width = obs_dim
        for h in self.hidden:
            layers += [nn.Linear(width, h), _ACTIVATIONS[activation]()]
            width = h
        layers.append(nn.Linear(width, out_dim))
        self.mlp = nn.Sequential(*layers)

    @property
    def architecture(self) -> dict:
        """Plain-value description that rebuilds this net with ``OracleNet(**architecture)``."""
        arch = {
            "obs_dim": self.obs_dim,
            "out_dim": self.out_dim,
            "hidden": list(self.hidden),
            "activation": self.activation,
            "head": self.head,
        }
        if self.head != "identity":
            arch["action_low"] = self.action_low.tolist()
            arch["action_high"] = self.action_high.tolist()
        return arch

    def set_normalisation(self, loc: torch.Tensor, scale: torch.Tensor) -> None:
        """Set the frozen observation normalisation ``(obs - loc) / scale`` in place."""
        self.obs_loc.copy_(torch.as_tensor(loc, dtype=torch.float32))
        self.obs_scale.copy_(torch.as_tensor(scale, dtype=torch.float32).clamp_min(1e-6))

    def raw(self, obs: torch.Tensor) -> torch.Tensor:
        """The MLP outputs before the head, ``[*B, out_dim]``."""
        return self.mlp((obs - self.obs_loc) / self.obs_scale)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        y = self.raw(obs)
        if self.head == "identity":
            return y
        if self.head == "tanh_mean":
            y = y[..., : self.out_dim // 2]
        return self.action_low + (torch.tanh(y) + 1) * 0.5 * (self.action_high - self.action_low)


def num_parameters(module: nn.Module) -> int:
    """Number of trainable parameters (normalisation buffers excluded)."""
    return sum(p.numel() for p in module.parameters())
