"""The envpool backend: EnvPool's LunarLander against gymnasium's, and ``evaluate`` against plain loops.

EnvPool draws its random numbers (terrain, initial push, engine dispersion) with its own generator
and simulates with its own Box2D build, so one seed gives different episodes on the two: they are
compared in distribution (Welch t-test and Kolmogorov-Smirnov test on returns and lengths, fixed
seeds, so the outcome is deterministic) for fixed controllers. ``evaluate(backend="envpool")`` is
compared exactly with plain loops over raw EnvPool envs built independently of the wrapper.
"""

import sys

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.envs.box2d.lunar_lander import heuristic as gym_heuristic
from scipy import stats
from tensordict.nn import TensorDictModule

envpool = pytest.importorskip("envpool", reason="the envpool backend needs pip install envpool")

from torchrl_trees.envs import ENVS, make_env  # noqa: E402
from torchrl_trees.rollout import evaluate  # noqa: E402
from torchrl_trees.rollout.envpool_env import EnvPoolPool  # noqa: E402

ALPHA = 0.001  # per test; 4 controllers x 2 quantities x 2 tests
_DISCRETE = type("Env", (), {"unwrapped": type("U", (), {"continuous": False})})()
_TABLE = np.random.default_rng(12345).integers(0, 4, size=(200, 1001))


def heuristic(obs, e, k):
    """gymnasium's own LunarLander controller (lands most episodes)."""
    return int(gym_heuristic(_DISCRETE, obs))


def noop(obs, e, k):
    return 0


def seeded_random(obs, e, k):
    """Random but fixed: the action of episode ``e`` at step ``k`` is the same on both backends."""
    return int(_TABLE[e, k])


def hover(obs, e, k):
    """A linear rule that hovers 0.8 above the pad and never lands: every episode is truncated."""
    angle_target = np.clip(0.5 * obs[0] + obs[2], -0.4, 0.4)
    angle_todo = 0.5 * (angle_target - obs[4]) - obs[5]
    hover_todo = 0.5 * (0.8 - obs[1]) - 0.5 * obs[3]
    if hover_todo > abs(angle_todo) and hover_todo > 0.05:
        return 2
    if angle_todo < -0.05:
        return 3
    return 1 if angle_todo > 0.05 else 0


def gym_episodes(controller, seeds):
    """Plain gymnasium loop: returns, lengths, first observations, last (terminated, truncated)."""
    env = gym.make("LunarLander-v3")
    returns, lengths, first, ends = [], [], [], []
    for e, seed in enumerate(seeds):
        obs, _ = env.reset(seed=int(seed))
        first.append(obs)
        ret, k = 0.0, 0
        while True:
            obs, r, term, trunc, _ = env.step(controller(obs, e, k))
            ret, k = ret + float(r), k + 1
            if term or trunc:
                break
        returns.append(ret)
        lengths.append(k)
        ends.append((term, trunc))
    return np.array(returns), np.array(lengths), np.stack(first), np.array(ends)


def envpool_episodes(controller, seeds, task="LunarLander-v3"):
    """Plain loop over raw EnvPool envs (one per seed), each stepped until its episode ends."""
    n = len(seeds)
    env = envpool.make(task, env_type="gymnasium", num_envs=n, batch_size=n, seed=0,
                       env_seed=[int(s) for s in seeds], num_threads=1)
    obs, _ = env.reset()
    first = obs.copy()
    returns, lengths = np.zeros(n), np.zeros(n, dtype=np.int64)
    ends = np.zeros((n, 2), dtype=bool)
    active = np.ones(n, dtype=bool)
    while active.any():
        for i in np.flatnonzero(active):  # one env per call: no assumption on result order
            o, r, term, trunc, info = env.step(
                np.array([controller(obs[i], i, lengths[i])], np.int32), np.array([i], np.int32))
            assert int(info["env_id"][0]) == i
            obs[i], returns[i], lengths[i] = o[0], returns[i] + float(r[0]), lengths[i] + 1
            if term[0] or trunc[0]:
                active[i] = False
                ends[i] = term[0], trunc[0]
    return returns, lengths, first, ends


def seeds(n, entropy):
    return np.random.SeedSequence(entropy).generate_state(n) >> 1


@pytest.mark.parametrize(("controller", "n"), [(heuristic, 100), (noop, 100), (seeded_random, 100),
                                               (hover, 12)])
def test_envpool_lunarlander_matches_gymnasium_in_distribution(controller, n):
    g_ret, g_len, _, g_end = gym_episodes(controller, seeds(n, 1))
    p_ret, p_len, _, p_end = envpool_episodes(controller, seeds(n, 2))
    for g, p in ((g_ret, p_ret), (g_len, p_len)):
        if np.ptp(g) == 0 and np.ptp(p) == 0:
            assert g[0] == p[0]
            continue
        assert stats.ttest_ind(g, p, equal_var=False).pvalue > ALPHA
        assert stats.ks_2samp(g, p).pvalue > ALPHA
    if controller is hover:  # truncated at 1000 steps, as gymnasium's TimeLimit
        assert (g_len == 1000).all() and (p_len == 1000).all()
        assert not g_end[:, 0].any() and g_end[:, 1].all()
        assert not p_end[:, 0].any() and p_end[:, 1].all()
    else:  # episodes that end early end terminated, never truncated
        short_g, short_p = g_len < 1000, p_len < 1000
        assert g_end[short_g, 0].all() and not g_end[short_g, 1].any()
        assert p_end[short_p, 0].all() and not p_end[short_p, 1].any()


def test_envpool_initial_observations_match_gymnasium_in_distribution():
    _, _, g_first, _ = gym_episodes(noop, seeds(200, 3)[:200])
    pool = EnvPoolPool("LunarLander-v3", seeds(200, 4).tolist(), num_threads=1)
    p_first = pool.reset()
    assert p_first.dtype == np.float32 and p_first.shape == (200, 8)
    for j in range(6):
        assert stats.ks_2samp(g_first[:, j], p_first[:, j]).pvalue > ALPHA, ENVS["lunarlander"].observation_names[j]
    assert (p_first[:, 6:] == 0).all() and (g_first[:, 6:] == 0).all()  # no leg contact at the start


def test_leg_contacts_are_float32_zeros_and_ones():
    n = 8
    pool = EnvPoolPool("LunarLander-v3", seeds(n, 5).tolist(), num_threads=1)
    obs = pool.reset()
    seen = [obs]
    active = np.ones(n, dtype=bool)
    while active.any():
        action = np.array([heuristic(o, 0, 0) for o in obs])
        obs, _, done = pool.step(action, active)
        seen.append(obs[active])
        active &= ~done
    legs = np.concatenate(seen)[:, 6:]
    assert legs.dtype == np.float32 and set(np.unique(legs).tolist()) == {0.0, 1.0}


class _Linear(torch.nn.Module):
    """A tiny ensemble: member t acts by argmax(obs @ W[t]) on rows [T, N, D]."""

    def __init__(self, weight):
        super().__init__()
        self.weight = weight

    @property
    def ensemble_shape(self):
        return torch.Size(self.weight.shape[:1])

    def forward(self, obs):
        return torch.einsum("tnd,tdk->tnk", obs.double(), self.weight).argmax(-1)


def _ensemble(weight):
    net = _Linear(weight)
    module = TensorDictModule(net, in_keys=["observation"], out_keys=["action"])
    module.ensemble_shape = net.ensemble_shape
    return module


def test_evaluate_envpool_equals_plain_envpool_loop():
    weight = torch.randn(3, 8, 4, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    weight[:, 3, 2] += 3.0  # fire the main engine when falling: some long episodes
    episodes, seed = 6, 11
    result = evaluate(_ensemble(weight), "lunarlander", episodes=episodes, seed=seed,
                      backend="envpool", num_workers=2, progress=False)
    episode_seeds = np.random.SeedSequence(seed).generate_state(episodes) >> 1  # documented rule
    for t in range(3):
        def member(obs, e, k, t=t):
            return int((torch.as_tensor(obs, dtype=torch.float64) @ weight[t]).argmax())

        returns, lengths, _, _ = envpool_episodes(member, episode_seeds)
        assert result.lengths[t].tolist() == lengths.tolist()
        np.testing.assert_allclose(result.returns[t].numpy(), returns, rtol=0, atol=1e-9)
    assert result.lengths.min() < result.lengths.max()  # the masking of finished envs was exercised


def test_envpool_common_random_numbers_across_members():
    weight = torch.randn(1, 8, 4, generator=torch.Generator().manual_seed(1), dtype=torch.float64)
    same = weight.expand(3, 8, 4).clone()
    result = evaluate(_ensemble(same), "lunarlander", episodes=5, seed=3, backend="envpool",
                      progress=False)
    # identical members on the same episodes: identical observations, returns and lengths
    assert (result.returns == result.returns[0]).all() and (result.lengths == result.lengths[0]).all()
    obs = [result.member_observations(t) for t in range(3)]
    assert torch.equal(obs[0], obs[1]) and torch.equal(obs[0], obs[2])
    # different members start episode e from the same state
    other = torch.randn(3, 8, 4, generator=torch.Generator().manual_seed(2), dtype=torch.float64)
    result = evaluate(_ensemble(other), "lunarlander", episodes=5, seed=3, backend="envpool",
                      progress=False)
    start = result.observations[torch.cat((torch.zeros(1, dtype=torch.int64),
                                           result.lengths.reshape(-1).cumsum(0)[:-1]))]
    start = start.reshape(3, 5, 8)
    assert torch.equal(start[0], start[1]) and torch.equal(start[0], start[2])
    assert len({tuple(s.tolist()) for s in start[0]}) == 5  # ... and episodes differ


def test_pool_refuses_to_step_a_finished_env():
    pool = EnvPoolPool("LunarLander-v3", [1], num_threads=1)
    pool.reset()
    done = np.zeros(1, dtype=bool)
    while not done[0]:
        _, _, done = pool.step(np.array([0]), np.ones(1, dtype=bool))
    with pytest.raises(RuntimeError, match="after its episode ended"):
        pool.step(np.array([0]), np.ones(1, dtype=bool))


def test_envpool_backend_refuses_envs_envpool_lacks_and_names_install_when_missing(monkeypatch):
    policy = TensorDictModule(lambda obs: torch.zeros(obs.shape[:-1], dtype=torch.int64),
                              in_keys=["observation"], out_keys=["action"])
    with pytest.raises(ValueError, match="EnvPool has no 'CartPoleSwingUp-v1'"):
        evaluate(policy, "cartpole_swingup", episodes=2, seed=0, backend="envpool")
    monkeypatch.setitem(sys.modules, "envpool", None)  # as if it were not installed
    with pytest.raises(ImportError, match="pip install"):
        evaluate(policy, "lunarlander", episodes=2, seed=0, backend="envpool")


def test_envpool_cartpole_agrees_with_gymnasium_in_distribution():
    """Another env EnvPool has: CartPole under a mediocre linear rule, vs gymnasium's."""
    weight = torch.zeros(1, 4, 2, dtype=torch.float64)
    weight[0, 2, 1] = 1.0  # push towards the lean, blind to its rate: it oscillates and falls
    runs = [evaluate(_ensemble(weight), "cartpole", episodes=200, seed=5, backend=b, progress=False)
            for b in ("gym", "envpool")]
    gym_len, pool_len = (r.lengths[0].numpy() for r in runs)
    assert gym_len.std() > 0
    assert stats.ks_2samp(gym_len, pool_len).pvalue > ALPHA
    assert make_env("cartpole").env_spec.max_episode_steps >= pool_len.max()
