"""An oracle's episodes through ``evaluate`` (both backends) against plain gymnasium loops.

(The training-reward shaping is tested with the training script, in tests/oracles/test_training.py.)"""

import gymnasium as gym
import numpy as np
import pytest
import torch
from tensordict.nn import TensorDictModule
from torch import nn

from torchrl_trees.envs import make_env
from torchrl_trees.oracles import oracle_actor
from torchrl_trees.rollout import evaluate


class _Const(nn.Module):
    def __init__(self, value, dtype):
        super().__init__()
        self.value, self.dtype = value, dtype

    def forward(self, obs):
        shape = obs.shape[:-1] if self.dtype == torch.int64 else (*obs.shape[:-1], 1)
        return torch.full(shape, self.value, dtype=self.dtype)


def _gym_seeds(seed, episodes):
    """``evaluate``'s documented gym-backend rule: episode ``e`` is reset with ``s[e]``."""
    return np.random.SeedSequence(seed).generate_state(episodes).tolist()


def _reference(gym_id, policy, *, seed=None, state=None):
    """One plain gymnasium episode (``TimeLimit`` included): its true-reward return and length."""
    env = gym.make(gym_id)
    obs, _ = env.reset(seed=0 if seed is None else int(seed))
    if state is not None:  # the torch backend's documented initial state
        env.unwrapped.state = np.asarray(state, dtype=np.float64)
        obs = env.unwrapped._get_obs() if gym_id == "Pendulum-v1" else np.asarray(state, np.float32)
    total, length, done = 0.0, 0, False
    while not done:
        obs, r, term, trunc, _ = env.step(policy(obs))
        total += float(r)
        length += 1
        done = term or trunc
    return total, length


@pytest.mark.parametrize(
    "env, gym_id, value, dtype, gym_action",
    [
        ("cartpole", "CartPole-v1", 1, torch.int64, 1),
        ("pendulum", "Pendulum-v1", 0.7, torch.float32, np.array([0.7], dtype=np.float32)),
    ],
)
def test_gym_backend_returns_equal_a_plain_gymnasium_loop(env, gym_id, value, dtype, gym_action):
    actor = TensorDictModule(_Const(value, dtype), in_keys=["observation"], out_keys=["action"])
    got = evaluate(actor, env, episodes=3, seed=42, backend="gym", progress=False)
    expected = [_reference(gym_id, lambda _: gym_action, seed=s) for s in _gym_seeds(42, 3)]
    assert got.returns.shape == (1, 3)
    torch.testing.assert_close(got.returns[0], torch.tensor([r for r, _ in expected], dtype=torch.float64))
    assert got.lengths[0].tolist() == [n for _, n in expected]


class _Sign(nn.Module):
    """An observation-dependent CartPole policy: episodes of different lengths."""

    def forward(self, obs):
        return (obs[..., 2] > 0).long()


def test_gym_backend_episodes_end_at_their_own_time():
    actor = TensorDictModule(_Sign(), in_keys=["observation"], out_keys=["action"])
    got = evaluate(actor, "cartpole", episodes=4, seed=7, backend="gym", progress=False)
    policy = lambda obs: int(obs[2] > 0)  # noqa: E731
    expected = [_reference("CartPole-v1", policy, seed=s) for s in _gym_seeds(7, 4)]
    assert got.returns[0].tolist() == [r for r, _ in expected]
    assert got.lengths[0].tolist() == [n for _, n in expected]
    assert len(set(got.lengths[0].tolist())) > 1


def test_torch_backend_runs_the_same_episodes_as_gymnasium_from_its_initial_states():
    # an oracle-style actor (oracle_actor around a network) on the default (torch) backend
    net = nn.Linear(4, 2)
    with torch.no_grad():
        net.weight.copy_(torch.tensor([[0.0, 0.0, -1.0, 0.0], [0.0, 0.0, 1.0, 0.0]]))
        net.bias.zero_()
    actor = oracle_actor(net, "cartpole")
    got = evaluate(actor, "cartpole", episodes=4, seed=3, progress=False)
    states = make_env("cartpole", backend="torch", seed=3).sample_initial_state(4).numpy()  # documented
    policy = lambda obs: int(obs[2] > 0)  # noqa: E731  (the argmax of net, by hand)
    expected = [_reference("CartPole-v1", policy, state=s) for s in states]
    assert got.returns[0].tolist() == [r for r, _ in expected]
    assert got.lengths[0].tolist() == [n for _, n in expected]
    assert len(set(got.lengths[0].tolist())) > 1


def test_bad_episode_count():
    actor = TensorDictModule(_Const(0, torch.int64), in_keys=["observation"], out_keys=["action"])
    for backend in ("torch", "gym"):
        with pytest.raises(ValueError, match="episodes must be a positive int"):
            evaluate(actor, "cartpole", episodes=0, seed=0, backend=backend)
