import gymnasium as gym
import numpy as np
import pytest

from torchrl_trees.envs._gym_pool import GymEnvPool


@pytest.mark.parametrize("num_workers", [0, 2])
def test_pool_steps_only_active_envs_like_separate_gymnasium_envs(num_workers):
    seeds = [3, 4, 5]
    pool = GymEnvPool("CartPole-v1", seeds, num_workers=num_workers)
    try:
        refs = [gym.make("CartPole-v1") for _ in seeds]
        obs = pool.reset()
        ref_obs = np.stack([env.reset(seed=s)[0] for env, s in zip(refs, seeds, strict=True)])
        np.testing.assert_array_equal(obs, ref_obs)
        rng = np.random.default_rng(0)
        for t in range(30):
            active = np.array([True, t % 2 == 0, t < 5])
            actions = rng.integers(2, size=3).tolist()
            obs, reward, done = pool.step(actions, active)
            for i, env in enumerate(refs):
                if active[i]:
                    ref_obs[i], r, term, trunc, _ = env.step(actions[i])
                    assert reward[i] == r and done[i] == (term or trunc)
                else:
                    assert reward[i] == 0 and not done[i]
            np.testing.assert_array_equal(obs, ref_obs)
            if done.any():
                break
    finally:
        pool.close()


def test_pool_rejects_bad_input():
    with pytest.raises(ValueError, match="num_workers"):
        GymEnvPool("CartPole-v1", [0], num_workers=-1)
    pool = GymEnvPool("CartPole-v1", [0, 1])
    with pytest.raises(RuntimeError, match="reset"):
        pool.step([0, 0], np.array([True, True]))
    pool.close()
