import gymnasium as gym
import numpy as np
import pytest
import torch
from torchrl.envs.utils import check_env_specs

from torchrl_trees.envs import CONTROL_ENVS, ENVS, PAPER_ENVS, get_spec, make_env

# Table 1 of the paper (LunarLander moved from v2 to v3 with gymnasium 1.x).
TABLE_1 = {
    "acrobot": ("Acrobot-v1", -100),
    "cartpole": ("CartPole-v1", 475),
    "cartpole_swingup": ("CartPoleSwingUp-v1", 840),
    "lunarlander": ("LunarLander-v3", 200),
    "mountaincar": ("MountainCar-v0", -110),
    "mountaincar_continuous": ("MountainCarContinuous-v0", 90),
    "pendulum": ("Pendulum-v1", -170),
}


# Issue #25's table: gymnasium's thresholds (Walker2d has none: 3000).
CONTROL = {
    "inverted_pendulum": ("InvertedPendulum-v5", 950), "inverted_double_pendulum": ("InvertedDoublePendulum-v5", 9100),
    "swimmer": ("Swimmer-v5", 360), "hopper": ("Hopper-v5", 3800), "half_cheetah": ("HalfCheetah-v5", 4800),
    "walker2d": ("Walker2d-v5", 3000), "lunarlander_continuous": ("LunarLanderContinuous-v3", 200),
    "bipedal_walker": ("BipedalWalker-v3", 300),
}


def test_registry_matches_table_1_and_the_control_table():
    assert set(PAPER_ENVS) == set(TABLE_1) and set(CONTROL_ENVS) == set(CONTROL)
    assert ENVS == {**PAPER_ENVS, **CONTROL_ENVS}
    for name, (gym_id, threshold) in {**TABLE_1, **CONTROL}.items():
        assert ENVS[name].gym_id == gym_id
        assert ENVS[name].reward_threshold == threshold


def _gym_make(gym_id):
    try:
        return gym.make(gym_id)
    except (gym.error.DependencyNotInstalled, ImportError) as err:
        pytest.skip(f"{gym_id} needs gymnasium[mujoco] / [box2d]: {err}")


@pytest.mark.parametrize("name", sorted(ENVS))
def test_spec_agrees_with_gymnasium(name):
    spec = ENVS[name]
    env = _gym_make(spec.gym_id)
    if name in CONTROL and name != "walker2d":
        assert env.spec.reward_threshold == spec.reward_threshold
    assert env.spec.max_episode_steps == spec.max_episode_steps
    obs_space = env.observation_space
    assert obs_space.shape == (spec.observation_dim,)
    np.testing.assert_allclose(obs_space.low, spec.observation_low, rtol=1e-6)
    np.testing.assert_allclose(obs_space.high, spec.observation_high, rtol=1e-6)
    if spec.discrete:
        assert isinstance(env.action_space, gym.spaces.Discrete)
        assert env.action_space.n == spec.n_actions
    else:
        assert isinstance(env.action_space, gym.spaces.Box)
        np.testing.assert_allclose(env.action_space.low, spec.action_low)
        np.testing.assert_allclose(env.action_space.high, spec.action_high)
    # angle pairs really are (cos, sin) of one angle on visited observations
    obs, _ = env.reset(seed=0)
    for _ in range(5):
        for c, s in spec.angle_pairs:
            assert obs[c] ** 2 + obs[s] ** 2 == pytest.approx(1.0, abs=1e-5)
        obs, *_ = env.step(env.action_space.sample())


def test_unknown_name_lists_valid_names():
    with pytest.raises(KeyError, match="valid names are: acrobot, bipedal_walker, cartpole"):
        get_spec("cartpol")
    with pytest.raises(KeyError, match="valid names"):
        make_env("nope")


def test_bad_backend_and_batch_size():
    with pytest.raises(ValueError, match="valid backends"):
        make_env("pendulum", backend="jax")
    with pytest.raises(ValueError, match="batch_size"):
        make_env("pendulum", batch_size=(2, 3), backend="gym")


@pytest.mark.parametrize("name", sorted(TABLE_1))
def test_check_env_specs_gym_backend(name):
    env = make_env(name, backend="gym", seed=0)
    check_env_specs(env, seed=0)
    td = env.rollout(5)
    assert td["observation"].shape == (5, ENVS[name].observation_dim)
    if ENVS[name].discrete:
        assert td["action"].dtype == torch.int64 and td["action"].shape == (5,)


@pytest.mark.parametrize("name", ["cartpole", "pendulum"])
def test_batched_gym_backend(name):
    env = make_env(name, batch_size=3, backend="gym", seed=0)
    check_env_specs(env, seed=0)
    assert env.rollout(4)["observation"].shape == (3, 4, ENVS[name].observation_dim)
