"""The pure-torch envs against gymnasium: same trajectories from the same states, same reset law.

Tolerance: none. Observations (float32) must be bit-identical, rewards equal to gymnasium's float64
reward rounded to float32, flags equal. The torch envs compute in the same precision and order of
operations as gymnasium; the only possible difference is a last-bit (float64) difference between
torch's vectorised and numpy's/libm's ``sin``/``cos``, which does not reach float32 resolution
except in the chaotic systems: Acrobot (first 100 steps of random torques
compared: chaos amplifies any last bit) and CartPole-SwingUp with a spinning pole (first 300 steps; in a sweep of 64 random-action
episodes of 1000 steps, one differed by one float32 ulp at step 855 and diverged after). Those two
get ``atol = 1e-5`` so that another CPU's last bits cannot fail them; the others stay exact (a
sweep of 64 full random episodes each was bit-identical).
"""

import math

import gymnasium as gym
import numpy as np
import pytest
import torch
from scipy import stats
from tensordict import TensorDict
from torchrl.envs.utils import check_env_specs

from torchrl_trees.envs import ENVS, PAPER_ENVS, make_env
from torchrl_trees.envs.factory import TORCH_ENVS

OBS_ATOL = 0.0


def gym_reference(name, seeds, policy, max_steps):
    """Plain gymnasium: one ``gym.make`` env (``TimeLimit`` included) per seed, stepped by ``policy``.

    Returns the reset states ``[B, S]`` and per env the lists of observations (reset first), rewards,
    terminated and truncated flags of one complete episode (or ``max_steps`` steps).
    """
    states, episodes = [], []
    for i, seed in enumerate(seeds):
        env = gym.make(ENVS[name].gym_id)
        obs, _ = env.reset(seed=int(seed))
        states.append(np.asarray(env.unwrapped.state, dtype=np.float64))
        ep = {"obs": [obs], "reward": [], "terminated": [], "truncated": []}
        for t in range(max_steps):
            obs, r, term, trunc, _ = env.step(policy(obs, t, i))
            for k, v in zip(ep, (obs, r, term, trunc), strict=True):
                ep[k].append(v)
            if term or trunc:
                break
        episodes.append(ep)
    return np.stack(states), episodes


def compare(name, seeds, policy, max_steps, obs_atol=OBS_ATOL):
    """Step the batched torch env from gymnasium's reset states with the same policy; compare."""
    states, episodes = gym_reference(name, seeds, policy, max_steps)
    b = len(seeds)
    env = make_env(name, batch_size=b, backend="torch", seed=0)
    td = env.reset(TensorDict(state=torch.as_tensor(states), batch_size=[b]), set_state=True)
    obs = td["observation"].numpy()
    for i, ep in enumerate(episodes):
        np.testing.assert_allclose(obs[i], ep["obs"][0], rtol=0, atol=obs_atol)
    longest = max(len(ep["reward"]) for ep in episodes)
    for t in range(longest):
        actions = [policy(obs[i], t, i) for i in range(b)]
        action = torch.as_tensor(np.stack(actions))
        out = env.step(td.set("action", action))["next"]
        obs = out["observation"].numpy()
        for i, ep in enumerate(episodes):
            if t >= len(ep["reward"]):
                continue  # this gymnasium episode is over
            where = f"{name} env {i} step {t + 1}"
            np.testing.assert_allclose(obs[i], ep["obs"][t + 1], rtol=0, atol=obs_atol, err_msg=where)
            reward = np.float32(ep["reward"][t])
            assert out["reward"][i, 0].item() == pytest.approx(reward, rel=0, abs=obs_atol), where
            assert out["terminated"][i, 0].item() == ep["terminated"][t], where
            assert out["truncated"][i, 0].item() == ep["truncated"][t], where
            assert out["done"][i, 0].item() == (ep["terminated"][t] or ep["truncated"][t]), where
        td = out.clone()
    return episodes


def random_actions(name, b, steps, seed, low=None, high=None):
    rng = np.random.default_rng(seed)
    spec = ENVS[name]
    if spec.discrete:
        table = rng.integers(spec.n_actions, size=(b, steps))
    else:
        low = spec.action_low[0] if low is None else low
        high = spec.action_high[0] if high is None else high
        table = rng.uniform(low, high, size=(b, steps, spec.action_dim)).astype(np.float32)
    return lambda obs, t, i: table[i, t]


def outcome(episodes):
    return {
        "terminated": sum(ep["terminated"][-1] for ep in episodes),
        "truncated": sum(ep["truncated"][-1] for ep in episodes),
    }


def test_every_paper_env_but_lunarlander_has_a_torch_version():
    assert set(TORCH_ENVS) == set(PAPER_ENVS) - {"lunarlander"}


def test_cartpole_random_actions():
    episodes = compare("cartpole", range(16), random_actions("cartpole", 16, 500, 0), 500)
    assert outcome(episodes)["terminated"] == 16  # random actions drop the pole


def test_cartpole_balancing_policy_reaches_the_time_limit():
    def balance(obs, t, i):
        x, x_dot, theta, theta_dot = obs
        return np.int64(theta + 0.5 * theta_dot + 0.05 * x + 0.1 * x_dot > 0)

    episodes = compare("cartpole", range(4), balance, 500)
    assert outcome(episodes)["truncated"] >= 1
    assert all(len(ep["reward"]) == 500 for ep in episodes if ep["truncated"][-1])


def test_pendulum_random_torques_including_out_of_bound_ones():
    # torques in [-3, 3]: the env clips them to [-2, 2] as gymnasium does
    episodes = compare("pendulum", range(8), random_actions("pendulum", 8, 200, 1, -3.0, 3.0), 200)
    assert outcome(episodes) == {"terminated": 0, "truncated": 8}


def test_mountaincar_random_and_energy_pumping():
    compare("mountaincar", range(4), random_actions("mountaincar", 4, 200, 2), 200)

    def pump(obs, t, i):
        return np.int64(2 if obs[1] > 0 else 0)

    episodes = compare("mountaincar", range(8), pump, 200)
    assert outcome(episodes)["terminated"] == 8


def test_mountaincar_continuous_clipped_unclipped_and_goal():
    rand = random_actions("mountaincar_continuous", 4, 999, 3, -1.5, 1.5)
    episodes = compare("mountaincar_continuous", range(4), rand, 999)
    assert outcome(episodes)["truncated"] >= 1

    def pump(obs, t, i):  # unclipped float32 forces below 1 in magnitude
        return np.array([0.9 if obs[1] >= 0 else -0.9], dtype=np.float32)

    episodes = compare("mountaincar_continuous", range(8), pump, 999)
    assert outcome(episodes)["terminated"] == 8


def test_acrobot_first_100_steps_of_random_torques():
    compare("acrobot", range(8), random_actions("acrobot", 8, 100, 4), 100, obs_atol=1e-5)


def test_acrobot_zero_torque_truncates_at_500():
    episodes = compare("acrobot", range(2), lambda obs, t, i: np.int64(1), 500, obs_atol=1e-5)
    assert outcome(episodes) == {"terminated": 0, "truncated": 2}


def test_swingup_random_and_off_the_track():
    rand = random_actions("cartpole_swingup", 4, 300, 5)
    compare("cartpole_swingup", range(4), rand, 300, obs_atol=1e-5)
    episodes = compare("cartpole_swingup", range(2), lambda obs, t, i: np.int64(2), 1000, obs_atol=1e-5)
    assert outcome(episodes)["terminated"] == 2


# ------------------------------------------------------------------------------ reset law
N_RESETS = 10_000

# the law of each random coordinate of each env's reset state (from gymnasium's reset());
# the other coordinates are fixed (zero velocities)
U, N = stats.uniform, stats.norm
RESET_LAW = {
    "cartpole": {d: U(-0.05, 0.1) for d in range(4)},
    "pendulum": {0: U(-math.pi, 2 * math.pi), 1: U(-1.0, 2.0)},
    "mountaincar": {0: U(-0.6, 0.2)},
    "mountaincar_continuous": {0: U(-0.6, 0.2)},
    "acrobot": {d: U(-0.1, 0.2) for d in range(4)},
    "cartpole_swingup": {0: N(0, 0.2), 1: N(0, 0.2), 2: N(math.pi, 0.2), 3: N(0, 0.2)},
}


@pytest.mark.parametrize("name", sorted(RESET_LAW))
def test_reset_distribution_matches_gymnasium(name):
    env = make_env(name, batch_size=N_RESETS, backend="torch", seed=0)
    env.reset()
    torch_states = env.state.numpy()
    genv = gym.make(ENVS[name].gym_id).unwrapped
    genv.reset(seed=0)
    gym_states = []
    for _ in range(N_RESETS):
        genv.reset()
        gym_states.append(np.asarray(genv.state, dtype=np.float64))
    gym_states = np.stack(gym_states)
    laws = RESET_LAW[name]
    for d, law in laws.items():
        se_mean = law.std() / math.sqrt(N_RESETS)
        for states in (torch_states, gym_states):  # both agree with the documented law ...
            assert abs(states[:, d].mean() - law.mean()) < 5 * se_mean
            assert abs(states[:, d].std() / law.std() - 1) < 0.05
            assert stats.kstest(states[:, d], law.cdf).pvalue > 1e-3
        # ... and with each other (two-sample Kolmogorov-Smirnov)
        assert stats.ks_2samp(torch_states[:, d], gym_states[:, d]).pvalue > 1e-3
    fixed = [d for d in range(env.state_dim) if d not in laws]
    np.testing.assert_array_equal(torch_states[:, fixed], 0.0)
    np.testing.assert_array_equal(gym_states[:, fixed], 0.0)
    if name == "acrobot":  # gymnasium rounds the reset state to float32
        np.testing.assert_array_equal(torch_states, torch_states.astype(np.float32))


@pytest.mark.parametrize("name", sorted(TORCH_ENVS))
def test_initial_states_are_the_built_envs_without_building_one(name):
    built = make_env(name, backend="torch", seed=7).sample_initial_state(5)
    assert torch.equal(TORCH_ENVS[name].initial_states(5, 7), built)


# ------------------------------------------------------------------------------ TorchRL API
@pytest.mark.parametrize("name", sorted(TORCH_ENVS))
@pytest.mark.parametrize("batch_size", [(), (3,)])
def test_check_env_specs_torch_backend(name, batch_size):
    env = make_env(name, batch_size=batch_size, backend="torch", seed=0)
    check_env_specs(env, seed=0)
    assert env.observation_spec["observation"].shape == (*batch_size, ENVS[name].observation_dim)
    if ENVS[name].discrete:
        assert env.action_spec.dtype == torch.int64 and env.action_spec.shape == batch_size


def test_auto_backend_picks_torch_where_it_exists():
    assert type(make_env("pendulum")).__name__ == "PendulumTorchEnv"
    assert type(make_env("lunarlander")).__name__ == "GymEnv"


def test_same_seed_same_rollout_other_seed_other():
    def roll(seed):
        env = make_env("cartpole", batch_size=5, backend="torch", seed=seed)
        torch.manual_seed(0)  # random actions come from torch's global RNG
        return env.rollout(20, break_when_any_done=False)["next", "observation"]

    assert torch.equal(roll(1), roll(1))
    assert not torch.equal(roll(1), roll(2))


def test_partial_reset_and_partial_step_leave_other_envs_alone():
    env = make_env("pendulum", batch_size=4, backend="torch", seed=0)
    td = env.reset()
    before = env.state
    td["action"] = torch.ones(4, 1)
    td["_step"] = torch.tensor([True, False, True, False])
    out = env.step(td)["next"]
    after = env.state
    assert torch.equal(after[1], before[1]) and torch.equal(after[3], before[3])
    assert not torch.equal(after[0], before[0])
    assert out["reward"][1].item() == 0.0
    reset = TensorDict(_reset=torch.tensor([[False], [True], [False], [False]]), batch_size=[4])
    env.reset(reset)
    again = env.state
    assert torch.equal(again[[0, 2, 3]], after[[0, 2, 3]]) and not torch.equal(again[1], after[1])


@pytest.mark.parametrize("name", ["acrobot", "mountaincar_continuous"])
def test_step_with_few_active_envs_equals_full_step_on_those(name):
    # fewer than half active: the env computes the dynamics on the active subset only; the rows
    # of b (all stepped) are independent, so its active rows are the reference
    a, b = (make_env(name, batch_size=6, backend="torch", seed=0) for _ in range(2))
    a.reset()
    b.reset(TensorDict(state=a.state, batch_size=[6]), set_state=True)
    active = torch.tensor([False, True, False, False, True, False])
    torch.manual_seed(0)
    for _ in range(30):
        action = a.action_spec.rand()
        before = a.state
        obs_a, reward_a, done_a = a.step_tensors(action, active)
        obs_b, reward_b, done_b = b.step_tensors(action)
        assert torch.equal(a.state[active], b.state[active])
        assert torch.equal(a.state[~active], before[~active])
        assert torch.equal(obs_a[active], obs_b[active])
        assert torch.equal(reward_a[active], reward_b[active]) and (reward_a[~active] == 0).all()
        assert torch.equal(done_a[active], done_b[active])


@pytest.mark.parametrize("name", ["pendulum", "cartpole"])
def test_auto_reset_rollout_keeps_the_flags_of_the_step_that_ended_an_episode(name):
    # all envs truncate together (pendulum) or not (cartpole): either way the recorded
    # done/terminated/truncated must match gymnasium's episode ends, and the env restarts
    env = make_env(name, batch_size=3, backend="torch", seed=0)
    torch.manual_seed(0)
    td = env.rollout(450, break_when_any_done=False)
    nxt = td["next"]
    done, term, trunc = (nxt[k].squeeze(-1) for k in ("done", "terminated", "truncated"))
    assert torch.equal(done, term | trunc) and done.any()
    for i in range(3):
        ends = done[i].nonzero().flatten().tolist()
        starts = [0] + [e + 1 for e in ends]
        for s_, e in zip(starts, ends, strict=False):
            assert e - s_ + 1 <= ENVS[name].max_episode_steps
            assert bool(trunc[i, e]) == (e - s_ + 1 == ENVS[name].max_episode_steps)
    if name == "pendulum":
        assert (trunc[:, 199] & trunc[:, 399]).all() and trunc.sum() == 6


def test_rollout_break_when_all_done_uses_partial_steps():
    env = make_env("cartpole", batch_size=6, backend="torch", seed=3)
    td = env.rollout(500, break_when_any_done=False, break_when_all_done=True)
    done = td["next", "done"].squeeze(-1)
    lengths = done.float().argmax(-1) + 1  # first done step of each env
    assert done.any(-1).all()
    assert td.shape[1] == lengths.max()  # stopped when the last env finished


def test_bad_actions_fail_early_with_a_clear_message():
    env = make_env("cartpole", batch_size=2, backend="torch", seed=0)
    td = env.reset()
    with pytest.raises(ValueError, match="one-hot"):
        env.step(td.set("action", torch.zeros(2, 2, dtype=torch.int64)))
    env = make_env("pendulum", batch_size=2, backend="torch", seed=0)
    td = env.reset()
    with pytest.raises(ValueError, match="shape"):
        env.step(td.set("action", torch.zeros(2)))
    with pytest.raises(ValueError, match="state must have shape"):
        env.reset(TensorDict(state=torch.zeros(2, 3), batch_size=[2]), set_state=True)
