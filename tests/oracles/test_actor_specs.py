"""Oracles carry their action spec and write actions in the env's encoding (one-hot or index)."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torchrl.data import Categorical, OneHot
from torchrl.envs import GymEnv

from torchrl_trees.oracles import from_sb3, load_oracle
from torchrl_trees.oracles.actor import follow_action_spec

DATA = Path(__file__).resolve().parents[1] / "data"


@pytest.mark.parametrize("categorical", [False, True])
def test_shipped_cartpole_oracle_balances_in_torchrl_gymenv(categorical):
    """gymnasium's CartPole-v1 caps an episode at 500 steps of reward 1: the shipped oracle's level."""
    env = GymEnv("CartPole-v1", categorical_action_encoding=categorical)
    oracle = load_oracle("cartpole", env=env)
    assert isinstance(oracle.spec["action"], Categorical if categorical else OneHot)
    env.set_seed(0)
    td = env.rollout(500, oracle)
    assert td["next", "reward"].sum().item() == 500.0
    # the same oracle built for index actions, re-encoded for this env by follow_action_spec
    env.set_seed(0)
    td = env.rollout(500, follow_action_spec(load_oracle("cartpole"), env))
    assert td["next", "reward"].sum().item() == 500.0


def test_registry_oracles_write_indices_and_say_so():
    oracle = load_oracle("cartpole")
    assert isinstance(oracle.spec["action"], Categorical)
    out = oracle(TensorDict(observation=torch.zeros(3, 4), batch_size=[3]))["action"]
    assert out.shape == (3,) and out.dtype == torch.int64


def test_sb3_oracle_follows_a_one_hot_env():
    index = from_sb3(DATA / "a2c_cartpole.zip", env="cartpole")
    one_hot = from_sb3(DATA / "a2c_cartpole.zip", env=GymEnv("CartPole-v1"))
    obs = torch.randn(64, 4, generator=torch.Generator().manual_seed(0))
    a = index(TensorDict(observation=obs, batch_size=[64]))["action"]
    b = one_hot(TensorDict(observation=obs, batch_size=[64]))["action"]
    assert b.shape == (64, 2) and torch.equal(b.argmax(-1), a) and bool((b.sum(-1) == 1).all())
    assert one_hot.oracle_info["env"] == "CartPole-v1"


def test_mismatched_envs_are_refused():
    with pytest.raises(ValueError, match="not for 'pendulum'"):
        load_oracle("cartpole", env="pendulum")
    with pytest.raises(ValueError, match="observation dimension 8 != 4"):
        load_oracle("cartpole", env="LunarLanderContinuous-v3")
    with pytest.raises(ValueError, match="observation shape"):
        from_sb3(DATA / "a2c_cartpole.zip", env=GymEnv("Pendulum-v1"))


def test_follow_action_spec_refuses_invalid_actions():
    bad = TensorDictModule(lambda obs: torch.full(obs.shape[:-1], 7), in_keys=["observation"],
                           out_keys=["action"])
    env = GymEnv("CartPole-v1")
    with pytest.raises(ValueError, match="outside Discrete\\(2\\)"):
        env.rollout(3, follow_action_spec(bad, env))
