"""episode_returns against a plain gymnasium loop, and the training-reward shaping against its equation."""

import math

import gymnasium as gym
import numpy as np
import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torch import nn

from torchrl_trees.oracles.common import SHAPINGS, shape_reward
from torchrl_trees.oracles.episodes import episode_returns


class _Const(nn.Module):
    def __init__(self, value, dtype):
        super().__init__()
        self.value, self.dtype = value, dtype

    def forward(self, obs):
        shape = obs.shape[:-1] if self.dtype == torch.int64 else (*obs.shape[:-1], 1)
        return torch.full(shape, self.value, dtype=self.dtype)


def _reference(gym_id, action, seed):
    env = gym.make(gym_id)
    env.reset(seed=seed)
    total, done = 0.0, False
    while not done:
        _, r, term, trunc, _ = env.step(action)
        total += float(r)
        done = term or trunc
    return total


@pytest.mark.parametrize(
    "env, gym_id, value, dtype, gym_action",
    [
        ("cartpole", "CartPole-v1", 1, torch.int64, 1),
        ("pendulum", "Pendulum-v1", 0.7, torch.float32, np.array([0.7], dtype=np.float32)),
    ],
)
def test_returns_equal_a_plain_gymnasium_loop(env, gym_id, value, dtype, gym_action):
    actor = TensorDictModule(_Const(value, dtype), in_keys=["observation"], out_keys=["action"])
    got = episode_returns(actor, env, episodes=3, seed=42)
    expected = [_reference(gym_id, gym_action, 42 + i) for i in range(3)]
    assert got.shape == (3,)
    torch.testing.assert_close(got, torch.tensor(expected, dtype=torch.float64))


def test_episodes_end_at_their_own_time():
    # an obs-dependent policy: episodes of different lengths must each stop at their own end
    class Sign(nn.Module):
        def forward(self, obs):
            return (obs[..., 2] > 0).long()

    actor = TensorDictModule(Sign(), in_keys=["observation"], out_keys=["action"])
    got = episode_returns(actor, "cartpole", episodes=4, seed=7)
    for i in range(4):
        env = gym.make("CartPole-v1")
        obs, _ = env.reset(seed=7 + i)
        total, done = 0.0, False
        while not done:
            obs, r, term, trunc, _ = env.step(int(obs[2] > 0))
            total += r
            done = term or trunc
        assert got[i].item() == total


def test_bad_episode_count():
    actor = TensorDictModule(_Const(0, torch.int64), in_keys=["observation"], out_keys=["action"])
    with pytest.raises(ValueError, match="episodes must be >= 1"):
        episode_returns(actor, "cartpole", episodes=0)


def test_energy_shaping_matches_the_potential_equation():
    obs = torch.tensor([[-0.5, 0.0], [0.3, 0.02]])
    nxt = torch.tensor([[-0.49, 0.01], [0.5, 0.03]])
    td = TensorDict(
        {"observation": obs,
         "next": {"observation": nxt, "reward": torch.tensor([[-1.0], [-1.0]]),
                  "terminated": torch.tensor([[False], [True]])}},
        batch_size=[2],
    )
    shape_reward(td, "mountaincar_energy", gamma=0.9, scale=10.0)

    def phi(x, v):  # mechanical energy / its valley-to-goal range, written out by hand
        return (0.5 * v * v + 0.0025 / 3 * math.sin(3 * x)) / 0.00167

    e0 = -1 + 10 * (0.9 * phi(-0.49, 0.01) - phi(-0.5, 0.0))
    e1 = -1 + 10 * (0.9 * 0.0 - phi(0.3, 0.02))  # terminal next state: potential 0
    torch.testing.assert_close(td["next", "reward"].squeeze(-1), torch.tensor([e0, e1]))
    assert set(SHAPINGS) == {"mountaincar_energy", "swingup_energy", "acrobot_height"}
    with pytest.raises(ValueError, match="unknown shaping"):
        shape_reward(td, "nope", gamma=0.9)


def test_swingup_shaping_potential_peaks_upright_at_rest():
    # obs (x, x_dot, cos, sin, theta_dot): energy / (m g l) = cos + (2/3)(l/g) theta_dot^2, l=0.6
    phi = SHAPINGS["swingup_energy"]
    obs = torch.tensor([[0, 0, 1.0, 0, 0.0], [0, 0, -1.0, 0, 0.0], [0, 0, 1.0, 0, 3.0]])
    expected = torch.tensor([0.0, -2.0, -(2 / 3) * (0.6 / 9.82) * 9.0])
    torch.testing.assert_close(phi(obs), expected)


def test_acrobot_potential_is_the_tip_height():
    phi = SHAPINGS["acrobot_height"]
    t1, t2 = torch.tensor([0.0, math.pi, 0.3]), torch.tensor([0.0, 0.0, -1.1])
    obs = torch.stack([t1.cos(), t1.sin(), t2.cos(), t2.sin(), t1 * 0, t1 * 0], -1)
    torch.testing.assert_close(phi(obs), -t1.cos() - (t1 + t2).cos())
