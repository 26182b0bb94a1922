import pytest
import torch
from torch import nn

from torchrl_trees.oracles import oracle_actor


class PendulumController(nn.Module):
    """A hand-written energy/PD controller standing in for a trained oracle (any deterministic actor)."""

    def forward(self, obs):
        _cos, sin, omega = obs.unbind(-1)
        return (-(2.0 * sin + 0.5 * omega)).clamp(-2, 2).unsqueeze(-1)


class CartPoleController(nn.Module):
    def forward(self, obs):
        x, v, th, om = obs.unbind(-1)
        push_right = 0.1 * x + 0.5 * v + 10 * th + 2 * om
        return torch.stack([-push_right, push_right], -1)


@pytest.fixture
def pendulum_oracle():
    return oracle_actor(PendulumController(), "pendulum")


@pytest.fixture
def cartpole_oracle():
    return oracle_actor(CartPoleController(), "cartpole")
