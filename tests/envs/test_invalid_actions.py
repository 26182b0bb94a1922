"""Every pure-torch env refuses the actions gymnasium's action space refuses, and only those.

The reference is gymnasium: ``gym.make(id).action_space.contains(a)`` for discrete actions (what
``step`` asserts in CartPole and MountainCar; Acrobot's ``step`` indexes a list without asserting, so
``-1`` would silently be torque ``+1`` there), and gymnasium's ``step`` itself for continuous ones
(out-of-range values are clipped; NaN poisons the state, which the torch envs refuse instead).
Checked through ``env.step``, ``env.rollout``, ``step_tensors`` and ``evaluate`` on both backends.
"""

import gymnasium as gym
import numpy as np
import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule

from torchrl_trees.envs import ENVS, TORCH_ENVS, make_env
from torchrl_trees.rollout import evaluate

DISCRETE = sorted(n for n in TORCH_ENVS if ENVS[n].discrete)
CONTINUOUS = sorted(n for n in TORCH_ENVS if not ENVS[n].discrete)


def _invalid_discrete(n):
    """Invalid actions as (Python value for gymnasium, tensor value, expected message)."""
    return [
        (n, torch.tensor(n), rf"action {n} \(env 1 of 3\) is outside Discrete\({n}\) \(valid: 0..{n - 1}\)"),
        (100, torch.tensor(100), rf"action 100 .* outside Discrete\({n}\)"),
        (-1, torch.tensor(-1), rf"action -1 .* outside Discrete\({n}\)"),
        (0.5, torch.tensor(0.5), "must be integer indices, got a torch.float32"),
        (1.0, torch.tensor(1.0), "must be integer indices, got a torch.float32"),
    ]


def _constant_policy(value):
    """A policy giving every env the action ``value`` (a tensor of the per-env action shape)."""
    return TensorDictModule(
        lambda obs: value.expand(*obs.shape[:-1], *value.shape).clone(),
        in_keys=["observation"], out_keys=["action"],
    )


def _gym_states(name, seeds):
    envs = [gym.make(ENVS[name].gym_id, disable_env_checker=True) for _ in seeds]
    for env, s in zip(envs, seeds, strict=True):
        env.reset(seed=s)
    states = np.stack([np.asarray(env.unwrapped.state, dtype=np.float64) for env in envs])
    return envs, torch.as_tensor(states)


@pytest.mark.parametrize("name", DISCRETE)
def test_discrete_invalid_actions_are_refused_where_gymnasium_refuses_them(name):
    n = ENVS[name].n_actions
    space = gym.make(ENVS[name].gym_id).action_space
    env = make_env(name, batch_size=3, backend="torch", seed=0)
    td = env.reset()
    for gym_value, value, message in _invalid_discrete(n):
        assert not space.contains(gym_value), gym_value  # the reference refuses it
        action = torch.stack([torch.zeros((), dtype=value.dtype), value, torch.zeros((), dtype=value.dtype)])
        before = env.state
        with pytest.raises(ValueError, match=message):
            env.step(td.clone().set("action", action))
        with pytest.raises(ValueError, match=message):
            env.step_tensors(action)
        assert torch.equal(env.state, before)  # refused before anything moved
        with pytest.raises(ValueError, match=message.replace(r"\(env 1 of 3\)", r"\(env \d+ of 3\)")):
            env.rollout(3, policy=_constant_policy(value))
    for value in range(n):  # every valid index, the edges 0 and n - 1 included
        assert space.contains(value)
        env.step_tensors(torch.full((3,), value))


@pytest.mark.parametrize("name", DISCRETE)
@pytest.mark.parametrize("backend", ["torch", "gym"])
def test_evaluate_refuses_invalid_discrete_actions(name, backend):
    n = ENVS[name].n_actions
    for _, value, message in _invalid_discrete(n):
        with pytest.raises(ValueError, match=message.replace(r"\(env 1 of 3\)", r"\(env 0 of 2\)")):
            evaluate(_constant_policy(value), name, episodes=2, seed=0, backend=backend, progress=False)
    result = evaluate(_constant_policy(torch.tensor(n - 1)), name, episodes=2, seed=0,
                      backend=backend, progress=False)
    assert result.returns.shape == (1, 2)


@pytest.mark.parametrize("name", DISCRETE)
def test_edge_actions_as_indices_and_one_hot_step_like_gymnasium(name):
    n = ENVS[name].n_actions
    seeds = [3, 4]
    envs, states = _gym_states(name, seeds)
    expected = np.stack([env.step(a)[0] for env, a in zip(envs, [0, n - 1], strict=True)])
    for action in (torch.tensor([0, n - 1]),
                   torch.eye(n, dtype=torch.int64)[[0, n - 1]],
                   torch.eye(n, dtype=torch.bool)[[0, n - 1]],
                   torch.eye(n)[[0, n - 1]]):  # index, and one-hot of dtype int64, bool, float32
        env = make_env(name, batch_size=2, backend="torch", seed=0)
        env.reset(TensorDict(state=states, batch_size=[2]), set_state=True)
        obs, _, _ = env.step_tensors(action)
        np.testing.assert_array_equal(obs.numpy(), expected)


@pytest.mark.parametrize("name", DISCRETE)
def test_one_hot_rows_need_exactly_one_one(name):
    n = ENVS[name].n_actions
    env = make_env(name, batch_size=2, backend="torch", seed=0)
    td = env.reset()
    good = torch.eye(n, dtype=torch.int64)[0]
    for row in (torch.zeros(n, dtype=torch.int64),               # no 1
                torch.ones(n, dtype=torch.int64),                # all 1
                torch.full((n,), 0.5),                           # probabilities, not one-hot
                torch.eye(n, dtype=torch.int64)[0] * 2):         # a 2
        action = torch.stack([good.to(row.dtype), row])
        with pytest.raises(ValueError, match=r"one-hot action .* \(env 1 of 2\) does not have exactly one 1"):
            env.step(td.clone().set("action", action))
    with pytest.raises(ValueError, match="one-hot"):
        evaluate(_constant_policy(torch.zeros(n, dtype=torch.int64)), name, episodes=2, seed=0,
                 progress=False)


@pytest.mark.parametrize("name", sorted(TORCH_ENVS))
def test_only_active_envs_actions_are_checked(name):
    spec = ENVS[name]
    env = make_env(name, batch_size=4, backend="torch", seed=0)
    env.reset()
    before = env.state
    active = torch.tensor([True, False, True, False])
    if spec.discrete:
        garbage = torch.tensor([0, 100, spec.n_actions - 1, -5])
    else:
        garbage = torch.tensor([[0.0], [float("nan")], [1.0], [float("nan")]])
    _, reward, _ = env.step_tensors(garbage, active)
    assert torch.equal(env.state[~active], before[~active]) and (reward[~active] == 0).all()
    assert not torch.equal(env.state[active], before[active])
    with pytest.raises(ValueError, match=r"\(env 1 of 4\)"):
        env.step_tensors(garbage, torch.tensor([False, True, False, False]))
    td = env.reset()  # TorchRL's "_step" mask: the same rule
    td.set("action", garbage).set("_step", active)
    env.step(td)  # would raise if the mask were ignored (env 1 holds an invalid action)


@pytest.mark.parametrize("name", CONTINUOUS)
def test_continuous_out_of_range_actions_are_clipped_like_gymnasium(name):
    seeds = [5, 6, 7, 8]
    values = [100.0, -100.0, np.inf, -np.inf]
    envs, states = _gym_states(name, seeds)
    expected_obs, expected_reward = [], []
    for env, v in zip(envs, values, strict=True):
        obs, r, *_ = env.step(np.array([v], dtype=np.float32))
        expected_obs.append(obs)
        expected_reward.append(r)
    env = make_env(name, batch_size=4, backend="torch", seed=0)
    env.reset(TensorDict(state=states, batch_size=[4]), set_state=True)
    obs, reward, _ = env.step_tensors(torch.tensor(values, dtype=torch.float32).unsqueeze(-1))
    np.testing.assert_array_equal(obs.numpy(), np.stack(expected_obs))
    np.testing.assert_allclose(reward.numpy(), np.array(expected_reward), rtol=1e-6)


@pytest.mark.parametrize("name", CONTINUOUS)
def test_continuous_nan_actions_are_refused(name):
    # gymnasium accepts a NaN action and carries it into the state: every later step is NaN
    envs, _ = _gym_states(name, [0])
    obs, *_ = envs[0].step(np.array([np.nan], dtype=np.float32))
    assert np.isnan(obs).any()
    env = make_env(name, batch_size=3, backend="torch", seed=0)
    td = env.reset()
    action = torch.tensor([[0.0], [float("nan")], [0.5]])
    with pytest.raises(ValueError, match=r"action \[nan\] \(env 1 of 3\) is NaN"):
        env.step(td.set("action", action))
    nan = torch.tensor([float("nan")])
    with pytest.raises(ValueError, match="is NaN"):
        env.rollout(3, policy=_constant_policy(nan))
    for backend in ("torch", "gym"):
        with pytest.raises(ValueError, match=r"action \[nan\] \(env 0 of 2\) is NaN"):
            evaluate(_constant_policy(nan), name, episodes=2, seed=0, backend=backend, progress=False)


def test_wrong_shapes_say_what_was_expected():
    env = make_env("cartpole", batch_size=2, backend="torch", seed=0)
    with pytest.raises(ValueError, match=r"expected discrete actions of shape \(2,\) \(indices\) or \(2, 2\)"):
        env.step_tensors(torch.zeros(2, 3, dtype=torch.int64))
    env = make_env("pendulum", batch_size=2, backend="torch", seed=0)
    with pytest.raises(ValueError, match=r"expected float actions of shape \(2, 1\)"):
        env.step_tensors(torch.zeros(2))
