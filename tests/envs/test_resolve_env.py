"""``resolve_env``: specs built from real gymnasium / TorchRL envs, checked against the envs' own facts."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.envs.classic_control import CartPoleEnv
from torchrl.envs import DoubleToFloat, GymEnv, StepCounter, TransformedEnv

from torchrl_trees.envs import ENVS, resolve_env


def test_registry_names_and_their_gym_ids_are_the_registry():
    for name, spec in ENVS.items():
        assert resolve_env(name).spec is spec and resolve_env(name).kind == "registry"
        assert resolve_env(spec.gym_id).spec is spec


@pytest.mark.parametrize("gym_id", ["BipedalWalkerHardcore-v3", "CartPole-v0"])
def test_a_gym_id_outside_the_registry_gets_its_spec_from_gymnasium(gym_id):
    spec, factory = resolve_env(gym_id)
    ref = gym.make(gym_id)
    assert spec.name == gym_id and spec.gym_id == gym_id
    assert spec.max_episode_steps == ref.spec.max_episode_steps
    assert spec.reward_threshold == ref.spec.reward_threshold
    d = ref.observation_space.shape[0]
    # BipedalWalkerHardcore-v3 observes what BipedalWalker-v3 does, but is another id: obs_i
    default = None
    assert spec.observation_names == (default or tuple(f"obs_{i}" for i in range(d)))
    np.testing.assert_allclose(spec.observation_low, ref.observation_space.low, rtol=1e-6)
    if isinstance(ref.action_space, gym.spaces.Discrete):
        assert spec.discrete and spec.n_actions == ref.action_space.n
    else:
        assert not spec.discrete and spec.action_dim == ref.action_space.shape[0]
        np.testing.assert_allclose(spec.action_high, ref.action_space.high)
    env = factory(batch_size=3, seed=0)
    td = env.rollout(2)
    assert td["observation"].shape == (3, 2, d)
    # seeded through TorchRL's set_seed: the same seed, the same episode; another, another
    first = factory(seed=5).reset()["observation"]
    assert torch.equal(first, factory(seed=5).reset()["observation"])
    assert not torch.equal(first, factory(seed=6).reset()["observation"])


def test_explicit_threshold_and_step_limit():
    spec, _ = resolve_env("CartPole-v0", reward_threshold=150, max_episode_steps=50)
    assert (spec.reward_threshold, spec.max_episode_steps) == (150.0, 50)
    assert resolve_env("cartpole", reward_threshold=400).spec.reward_threshold == 400.0
    with pytest.raises(ValueError, match="fixed step limit of 500"):
        resolve_env("CartPole-v1", max_episode_steps=100)


def test_a_gymnasium_env_instance_and_a_constructor():
    resolved = resolve_env(gym.make("MountainCar-v0"))
    assert resolved.kind == "gym" and resolved.spec.max_episode_steps == 200
    assert resolved.spec.reward_threshold == -110.0
    with pytest.raises(ValueError, match=r"no step limit.*max_episode_steps"):
        resolve_env(CartPoleEnv())
    spec, factory = resolve_env(CartPoleEnv, max_episode_steps=30)
    assert spec.max_episode_steps == 30 and spec.reward_threshold is None
    td = factory(seed=0).rollout(100, break_when_any_done=True,
                                 policy=lambda td: td.set("action", torch.tensor(0)))
    assert td.shape[0] <= 30


def test_torchrl_envs_and_transformed_stacks():
    env = TransformedEnv(GymEnv("Pendulum-v1"), StepCounter())
    resolved = resolve_env(env)
    assert resolved.kind == "torchrl"
    spec = resolved.spec
    assert (spec.name, spec.max_episode_steps, spec.reward_threshold) == ("Pendulum-v1", 200, None)
    assert spec.action_low == (-2.0,) and spec.observation_high == (1.0, 1.0, 8.0)
    short = resolve_env(TransformedEnv(GymEnv("Pendulum-v1"), StepCounter(max_steps=30)))
    assert short.spec.max_episode_steps == 30
    stack = resolve_env(lambda: TransformedEnv(GymEnv("CartPole-v1"), DoubleToFloat()))
    assert stack.spec.n_actions == 2 and stack.spec.reward_threshold == 475.0
    batched = stack.make(batch_size=2, seed=0)
    assert batched.batch_size == (2,) and batched.rollout(3)["action"].shape == (2, 3, 2)  # one-hot


def test_torchrl_env_without_limit_or_with_a_batch_is_refused():
    with pytest.raises(ValueError, match="batch_size=\\(2,\\)"):
        resolve_env(GymEnv("Pendulum-v1", num_envs=2))
    from torchrl.envs import PendulumEnv

    with pytest.raises(ValueError, match="'observation' entry"):
        resolve_env(PendulumEnv())


class _Spaces(gym.Env):
    def __init__(self, observation_space, action_space):
        self.observation_space, self.action_space = observation_space, action_space


@pytest.mark.parametrize(("obs", "act", "match"), [
    (gym.spaces.Box(-1, 1, (3,)), gym.spaces.MultiDiscrete([2, 3]), "unsupported action space MultiDiscrete"),
    (gym.spaces.Dict(a=gym.spaces.Box(-1, 1, (3,))), gym.spaces.Discrete(2), "unsupported observation space Dict"),
    (gym.spaces.Box(0, 255, (8, 8, 3), np.uint8), gym.spaces.Discrete(2), "flat Box"),
    (gym.spaces.Box(-1, 1, (3,)), gym.spaces.Box(-1, 1, (2, 2)), "unsupported action space Box"),
    (gym.spaces.Box(-1, 1, (3,)), gym.spaces.Discrete(3, start=1), "start=1"),
])
def test_unsupported_spaces_are_refused(obs, act, match):
    with pytest.raises(ValueError, match=match):
        resolve_env(_Spaces(obs, act), max_episode_steps=10)


def test_unknown_ids_and_types():
    with pytest.raises(KeyError, match=r"neither a registry name.*nor a gymnasium id"):
        resolve_env("NoSuchEnv-v9")
    with pytest.raises(TypeError, match="unsupported env"):
        resolve_env(3)
