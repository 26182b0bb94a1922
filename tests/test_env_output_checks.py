"""A user's env that returns observations of the wrong shape, or NaN observations or rewards, is
named in a clear error instead of numpy's broadcasting message or a silent ``nan`` return."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch
from tensordict.nn import TensorDictModule

from torchrl_trees.collectors import EpisodeSampler
from torchrl_trees.envs import resolve_env
from torchrl_trees.rollout import evaluate


class Faulty(gym.Env):
    """A 4-D observation space; ``fault`` picks what goes wrong (at reset or at step 3)."""

    observation_space = gym.spaces.Box(-1.0, 1.0, (4,), np.float32)
    action_space = gym.spaces.Discrete(2)

    def __init__(self, fault: str):
        self.fault, self.t = fault, 0

    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return np.zeros(3 if self.fault == "reset_shape" else 4, np.float32), {}

    def step(self, action):
        self.t += 1
        obs = np.zeros(5 if self.fault == "step_shape" and self.t == 3 else 4, np.float32)
        if self.fault == "nan_obs" and self.t == 3:
            obs[1] = np.nan
        reward = float("nan") if self.fault == "nan_reward" and self.t == 3 else 1.0
        return obs, reward, self.t >= 8, False, {}


PUSH_LEFT = TensorDictModule(lambda obs: torch.zeros(obs.shape[:-1], dtype=torch.int64),
                             in_keys=["observation"], out_keys=["action"])


def _env(fault: str):
    return resolve_env(lambda: Faulty(fault), max_episode_steps=20)


def test_a_sound_env_runs():  # the faults below are the only reason for the errors
    assert evaluate(PUSH_LEFT, _env("none"), episodes=3, seed=0, progress=False).returns.tolist() == [[8.0] * 3]


@pytest.mark.parametrize(("fault", "message"), [
    ("reset_shape", r"returned an observation of shape \(3,\) from reset\(\); its observation_space says \(4,\)"),
    ("step_shape", r"returned an observation of shape \(5,\) from step\(\); its observation_space says \(4,\)"),
    ("nan_obs", r"returned a non-finite observation at step 3 of 3 episode\(s\)"),
    ("nan_reward", r"returned a non-finite reward \(nan\) at step 3 of 3 episode\(s\)"),
])
def test_evaluate_names_the_env_and_what_it_returned(fault, message):
    with pytest.raises(ValueError, match=message) as err:
        evaluate(PUSH_LEFT, _env(fault), episodes=3, seed=0, progress=False)
    assert "Faulty" in str(err.value)


def test_oracle_sampling_names_the_env_that_returned_nan():
    with pytest.raises(ValueError, match=r"env 'Faulty' returned non-finite observations in \d+ of \d+ oracle steps"):
        EpisodeSampler(PUSH_LEFT, _env("nan_obs"), n_samples=40).collect()


@pytest.mark.parametrize("sampler", ["eps", "iter", "bb"])
def test_distill_names_an_env_whose_observations_do_not_fit_its_space(sampler):
    """Every sampler steps the user's env through a vector env or a pool: the same clear error."""
    from torchrl_trees.distillation import distill

    class Wider(gym.ObservationWrapper):  # one more value than CartPole's space declares
        def observation(self, obs):
            return np.concatenate([obs, [0.0]]).astype(np.float32)

    with pytest.raises(ValueError, match=r"returned an observation of shape \(5,\) from reset\(\); its "
                                         r"observation_space says \(4,\)"):
        distill(PUSH_LEFT, lambda: Wider(gym.make("CartPole-v1")), sampler=sampler, depth=1, seed=0,
                n_trees=1, eval_episodes=2, test_episodes=2, final_episodes=2, evaluate_oracle=False,
                progress=False)
