"""Potential-based reward shaping for oracle training (training only; evaluation uses the true reward).

The training reward becomes ``r + scale * (gamma * phi(s') - phi(s))`` with ``phi(s') = 0`` at a
terminal ``s'``: potential-based shaping, which leaves the optimal policy unchanged (Ng, Harada &
Russell, 1999). ``conf/env/<env>.yaml`` picks a potential by name (``train.shaping``).
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase

__all__ = ["SHAPINGS", "shape_reward"]


def _mountaincar_potential(obs: torch.Tensor) -> torch.Tensor:
    # Mechanical energy of the car, 0.5 v^2 + (0.0025 / 3) sin(3x) (the track's gravity term is
    # -0.0025 cos(3x)), divided by its range between resting in the valley and sitting at the flag
    # (~0.00167), so the potential rises by ~1 from the valley to the goal.
    pos, vel = obs[..., 0], obs[..., 1]
    return (0.5 * vel.square() + (0.0025 / 3) * torch.sin(3 * pos)) / 0.00167


def _swingup_potential(obs: torch.Tensor) -> torch.Tensor:
    # Minus the distance of the pole's energy from the upright-at-rest energy. For the rod of
    # CartPole-SwingUp (half-length l = 0.6, inertia 4/3 m l^2 about the pivot), energy / (m g l) is
    # cos(theta) + (2/3)(l/g) theta_dot^2; upright at rest is 1. Spinning (too much energy) and
    # hanging (too little) both sit below the potential of a controlled swing-up.
    cos, theta_dot = obs[..., 2], obs[..., 4]
    energy = cos + (2.0 / 3.0) * (0.6 / 9.82) * theta_dot.square()
    return -(energy - 1.0).abs()


def _acrobot_potential(obs: torch.Tensor) -> torch.Tensor:
    # Height of the tip above the pivot in link lengths, -cos(t1) - cos(t1 + t2), in [-2, 2]; the
    # episode ends when it exceeds 1.
    c1, s1, c2, s2 = obs[..., 0], obs[..., 1], obs[..., 2], obs[..., 3]
    return -c1 - (c1 * c2 - s1 * s2)


# name -> potential phi(observation [*B, D]) -> [*B]
SHAPINGS = {"mountaincar_energy": _mountaincar_potential, "swingup_energy": _swingup_potential,
            "acrobot_height": _acrobot_potential}


def check_shaping(shaping: str | None) -> None:
    """Raise ``ValueError`` unless ``shaping`` is ``None`` or a key of :data:`SHAPINGS`."""
    if shaping is not None and shaping not in SHAPINGS:
        raise ValueError(f"unknown shaping {shaping!r}; valid: {', '.join(SHAPINGS)} or null")


def shape_reward(data: TensorDictBase, shaping: str | None, gamma: float, scale: float = 1.0) -> None:
    """Add potential-based shaping ``scale * (gamma * phi(s') - phi(s))`` to ``("next", "reward")`` in place.

    ``data`` holds transitions (``"observation"``, ``("next", "observation")``,
    ``("next", "terminated")``, ``("next", "reward")`` of shape ``[*B, 1]``). ``shaping=None`` leaves
    it unchanged.

    Example:
        >>> from tensordict import TensorDict
        >>> td = TensorDict({"observation": torch.zeros(2, 2), "next": {
        ...     "observation": torch.zeros(2, 2), "reward": -torch.ones(2, 1),
        ...     "terminated": torch.tensor([[False], [True]])}}, batch_size=[2])
        >>> shape_reward(td, "mountaincar_energy", gamma=1.0)
        >>> td["next", "reward"].squeeze(-1).tolist()  # phi(0, 0) = 0: no bonus
        [-1.0, -1.0]
    """
    if shaping is None:
        return
    check_shaping(shaping)
    phi = SHAPINGS[shaping]
    done = data["next", "terminated"].squeeze(-1)
    phi_next = torch.where(done, torch.zeros_like(done, dtype=torch.float32), phi(data["next", "observation"]))
    bonus = scale * (gamma * phi_next - phi(data["observation"]))
    data["next", "reward"] = data["next", "reward"] + bonus.unsqueeze(-1).to(data["next", "reward"].dtype)
