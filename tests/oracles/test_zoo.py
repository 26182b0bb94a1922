"""Every shipped oracle: loads (weights_only), acts in the env's encoding on any batch, deterministically."""

import pytest
import torch
from tensordict import TensorDict

from torchrl_trees.envs import ENVS, make_env
from torchrl_trees.oracles import (
    MIN_RETURNS,
    load_checkpoint,
    load_oracle,
    zoo_path,
)
from torchrl_trees.rollout import evaluate

SHIPPED = [name for name in sorted(ENVS) if zoo_path(name).is_file()]


def test_every_env_has_a_minimum_and_the_zoo_is_not_empty():
    assert set(MIN_RETURNS) == set(ENVS)
    assert SHIPPED, "no oracle shipped in torchrl_trees/oracles/zoo/"


@pytest.mark.parametrize("name", sorted(ENVS))
def test_shipped_oracle_file(name):
    path = zoo_path(name)
    if not path.is_file():
        pytest.skip(f"no shipped oracle for {name} yet")
    assert path.stat().st_size < 1_000_000
    ckpt = load_checkpoint(path)
    meta = ckpt["metadata"]
    assert ckpt["env"] == name
    for key in ("frames", "wall_time_s", "num_parameters", "benchmark_return_mean",
                "benchmark_return_std", "benchmark_episodes", "benchmark_seed"):
        assert key in meta, key
    assert meta["benchmark_episodes"] == 100
    n_params = sum(v.numel() for k, v in ckpt["state_dict"].items() if k.startswith("mlp."))
    assert meta["num_parameters"] == n_params


@pytest.mark.parametrize("name", SHIPPED)
def test_batched_rollout_in_the_env_encoding(name):
    spec = ENVS[name]
    actor = load_oracle(name)
    env = make_env(name, batch_size=3, backend="gym", seed=123)
    td = env.rollout(5, policy=actor, break_when_any_done=False)
    action = td["action"]
    if spec.discrete:
        assert action.dtype == torch.int64 and action.shape == (3, 5)
        assert int(action.min()) >= 0 and int(action.max()) < spec.n_actions
    else:
        assert action.dtype == torch.float32 and action.shape == (3, 5, spec.action_dim)
        assert bool((action >= torch.tensor(spec.action_low)).all())
        assert bool((action <= torch.tensor(spec.action_high)).all())


@pytest.mark.parametrize("name", SHIPPED)
def test_deterministic_and_batch_shape_agnostic(name):
    spec = ENVS[name]
    actor = load_oracle(name)
    torch.manual_seed(0)
    obs = torch.randn(2, 4, spec.observation_dim)
    a1 = actor(TensorDict(observation=obs, batch_size=[2, 4]))["action"]
    a2 = actor(TensorDict(observation=obs.clone(), batch_size=[2, 4]))["action"]
    assert torch.equal(a1, a2)
    single = actor(TensorDict(observation=obs[1, 2], batch_size=[]))["action"]
    torch.testing.assert_close(single, a1[1, 2])
    flat = actor(TensorDict(observation=obs.reshape(8, -1), batch_size=[8]))["action"]
    torch.testing.assert_close(flat.reshape(a1.shape), a1)


@pytest.mark.parametrize("name", SHIPPED)
def test_loading_as_another_env_fails(name):
    other = "cartpole" if name != "cartpole" else "acrobot"
    with pytest.raises(ValueError, match=f"oracle for {name!r}, not for {other!r}"):
        load_oracle(zoo_path(name), env=other)


@pytest.mark.slow
@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_oracle_is_not_below_its_minimum_on_unseen_episodes(name):
    # gymnasium itself (true reward), seeds no training or benchmark uses. An oracle was shipped for
    # reaching its minimum on 100 benchmark episodes; on fresh ones its mean is a noisy estimate
    # (Pendulum's returns spread by ~85, so a 100-episode mean moves by ~8.5 from draw to draw), so
    # a re-check on 100 episodes fails an oracle at its minimum every second time. This test fails
    # only when the oracle is significantly below its minimum: 1000 episodes, and the mean plus two
    # standard errors (a one-sided test at ~2.3 %) under the minimum.
    episodes = 1000
    returns = evaluate(load_oracle(name), name, episodes=episodes, seed=2_000_000, backend="gym",
                       record_observations=False, progress=False).returns[0].double()
    mean, standard_error = float(returns.mean()), float(returns.std()) / episodes**0.5
    assert mean + 2 * standard_error >= MIN_RETURNS[name], (
        f"{name}: {mean:.2f} ± {standard_error:.2f} (standard error) over {episodes} episodes is "
        f"significantly below the minimum {MIN_RETURNS[name]}")
