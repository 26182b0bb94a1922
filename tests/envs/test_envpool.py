"""The envpool backend: EnvPool's LunarLander against gymnasium's, and ``evaluate`` against plain loops.

EnvPool draws its random numbers (terrain, initial push, engine dispersion) with its own generator
and simulates with its own Box2D build, so one seed gives different episodes on the two: they are
compared in distribution (Welch t-test and Kolmogorov-Smirnov test on returns and lengths, fixed
seeds, so the outcome is deterministic) for fixed controllers. ``evaluate(backend="envpool")`` is
compared exactly with plain loops over raw EnvPool envs built independently of the wrapper.
"""

import functools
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


# ---- gymnasium ids outside the registry: LunarLanderContinuous-v3, BipedalWalker-v3, MuJoCo

from torchrl_trees import ObliqueTree, TreePolicy  # noqa: E402
from torchrl_trees.envs import resolve_env  # noqa: E402
from torchrl_trees.rollout import check_backend, select_runner  # noqa: E402
from torchrl_trees.rollout.envpool_env import envpool_task  # noqa: E402


def _module(fn):
    return TensorDictModule(fn, in_keys=["observation"], out_keys=["action"])


def _continuous_heuristic(obs):
    """gymnasium's LunarLander heuristic (continuous actions), on a batch of observations."""
    s = obs.double()
    angle_targ = (0.5 * s[..., 0] + s[..., 2]).clamp(-0.4, 0.4)
    hover_targ = 0.55 * s[..., 0].abs()
    angle_todo = 0.5 * (angle_targ - s[..., 4]) - s[..., 5]
    hover_todo = 0.5 * (hover_targ - s[..., 1]) - 0.5 * s[..., 3]
    legs = (s[..., 6] != 0) | (s[..., 7] != 0)
    angle_todo = torch.where(legs, 0.0, angle_todo)
    hover_todo = torch.where(legs, -0.5 * s[..., 3], hover_todo)
    return torch.stack((20 * hover_todo - 1, -20 * angle_todo), -1).clamp(-1, 1).float()


def test_the_gymnasium_heuristic_transcription_is_gymnasiums():
    env = gym.make("LunarLanderContinuous-v3")
    obs, _ = env.reset(seed=0)
    for _ in range(60):
        expected = gym_heuristic(env.unwrapped, obs)
        np.testing.assert_allclose(_continuous_heuristic(torch.as_tensor(obs)).numpy(), expected, atol=1e-5)
        obs, *_ = env.step(expected)


def _hover_tree():
    """A depth-1 regression tree: main engine full on while falling faster than 0.2, else off."""
    weight = torch.zeros(1, 8)
    weight[0, 3] = -1.0  # right iff -vy > 0.2
    leaves = torch.tensor([[-1.0, 0.0], [1.0, 0.0]])
    return TreePolicy(ObliqueTree(weight, torch.tensor([0.2]), leaves, kind="regression"),
                      resolve_env("LunarLanderContinuous-v3"))


CONTINUOUS = {
    "heuristic": lambda: _module(_continuous_heuristic),
    "noop": lambda: _module(lambda obs: torch.zeros(*obs.shape[:-1], 2)),
    "tree": _hover_tree,
}


@pytest.mark.parametrize("controller", sorted(CONTINUOUS))
def test_envpool_lunarlander_continuous_matches_gymnasium_in_distribution(controller):
    """The registry's lunarlander_continuous on EnvPool against gymnasium (``backend="auto"``), 100 episodes each."""
    policy = CONTINUOUS[controller]()
    runs = {backend: evaluate(policy, "LunarLanderContinuous-v3", episodes=100, seed=seed, backend=backend,
                              record_observations=False, progress=False)
            for backend, seed in (("auto", 1), ("envpool", 2))}
    for what in ("returns", "lengths"):
        g, p = (getattr(runs[b], what)[0].double().numpy() for b in ("auto", "envpool"))
        assert np.ptp(g) > 0 and np.ptp(p) > 0
        assert stats.ttest_ind(g, p, equal_var=False).pvalue > ALPHA, what
        assert stats.ks_2samp(g, p).pvalue > ALPHA, what
    assert runs["envpool"].lengths.max() <= 1000


def test_evaluate_envpool_on_a_custom_id_equals_plain_envpool_loop_with_the_specs_step_limit():
    env = resolve_env(lambda: gym.make("LunarLander-v3", continuous=True),  # a user's env: free fall lands
                      max_episode_steps=70)                                # in 50-90 steps
    def act(obs):  # the main engine off, the boosters steering: a crash or the time limit
        return torch.stack((-torch.ones(obs.shape[:-1]), (-4 * obs[..., 4]).clamp(-1, 1)), -1)

    result = evaluate(_module(act), env, episodes=8, seed=4, backend="envpool", num_workers=2, progress=False)
    seeds_ = np.random.SeedSequence(4).generate_state(8) >> 1  # documented rule
    raw = envpool.make("LunarLanderContinuous-v3", env_type="gymnasium", num_envs=8, batch_size=8, seed=0,
                       env_seed=seeds_.tolist(), num_threads=1, max_episode_steps=70)
    obs, _ = raw.reset()
    returns, lengths, active = np.zeros(8), np.zeros(8, dtype=np.int64), np.ones(8, dtype=bool)
    while active.any():
        for i in np.flatnonzero(active):
            a = act(torch.as_tensor(obs[i])).numpy()[None]
            o, r, term, trunc, _ = raw.step(a, np.array([i], np.int32))
            obs[i], returns[i], lengths[i] = o[0], returns[i] + float(r[0]), lengths[i] + 1
            active[i] = not (term[0] or trunc[0])
    assert result.lengths[0].tolist() == lengths.tolist()
    np.testing.assert_allclose(result.returns[0].numpy(), returns, rtol=0, atol=1e-9)
    assert lengths.max() == 70 and lengths.min() < 70  # truncated at the spec's limit, some crashed


def test_a_tighter_step_limit_truncates_envpool_as_gymnasiums_time_limit():
    hover = _module(lambda obs: torch.stack((torch.where(obs[..., 3] < -0.1, 1.0, -1.0),
                                             torch.zeros(obs.shape[:-1])), -1))
    env = resolve_env(lambda: gym.make("LunarLander-v3", continuous=True), max_episode_steps=40)
    for backend in ("auto", "envpool"):
        result = evaluate(hover, env, episodes=8, seed=0, backend=backend, progress=False)
        assert (result.lengths == 40).all(), backend


@pytest.mark.parametrize(("make", "task"), [
    pytest.param(lambda: "BipedalWalkerHardcore-v3", "BipedalWalkerHardcore-v3", id="id"),
    pytest.param(lambda: "LunarLanderContinuous-v3", "LunarLanderContinuous-v3", id="registry-id"),
    pytest.param(lambda: lambda: gym.make("LunarLander-v3", continuous=True), "LunarLanderContinuous-v3",
                 id="another-id-of-the-same-arguments"),
    pytest.param(lambda: lambda: gym.make("LunarLanderContinuous-v3", continuous=True, gravity=-10.0),
                 "LunarLanderContinuous-v3", id="defaults-given"),
    pytest.param(lambda: gym.make("BipedalWalker-v3"), "BipedalWalker-v3", id="instance"),
    pytest.param(lambda: lambda: gym.make("BipedalWalker-v3", hardcore=True), "BipedalWalkerHardcore-v3",
                 id="hardcore"),
    pytest.param(lambda: "CartPole-v0", "CartPole-v0", id="discrete"),
    pytest.param(lambda: "lunarlander", "LunarLander-v3", id="registry"),
])
def test_envpool_task_of_gymnasium_envs(make, task):
    env = resolve_env(make())
    assert envpool_task(env) == (task, None)
    assert select_runner("envpool", None, env).name == "envpool"


class _Unregistered(gym.Env):
    observation_space = gym.spaces.Box(-1.0, 1.0, (2,))
    action_space = gym.spaces.Discrete(2)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return np.zeros(2, np.float32), {}

    def step(self, action):
        return np.zeros(2, np.float32), 0.0, True, False, {}


def _gym_env_of_torchrl():
    from torchrl.envs import GymEnv

    return GymEnv("Pendulum-v1")


@pytest.mark.parametrize(("env", "message"), [
    (lambda: lambda: gym.make("Pendulum-v1", g=9.81), r"made with the arguments \{'g': 9.81\}"),
    (lambda: lambda: gym.wrappers.ClipAction(gym.make("LunarLanderContinuous-v3")), "wrapped in ClipAction"),
    (lambda: resolve_env(_Unregistered, max_episode_steps=10), "not made by gymnasium.make from a registered id"),
    (lambda: _gym_env_of_torchrl, "is a TorchRL env"),
])
def test_envpool_refuses_what_it_cannot_run_and_names_the_backend_to_use(env, message):
    env = resolve_env(env())
    with pytest.raises(ValueError, match=message + ".*use backend='auto'"):
        check_backend("envpool", env)
    with pytest.raises(ValueError, match=message):
        evaluate(_module(lambda obs: torch.zeros(obs.shape[:-1], dtype=torch.int64)), env, episodes=1, seed=0,
                 backend="envpool", progress=False)


def test_other_named_backends_still_refuse_custom_ids_and_point_to_envpool():
    with pytest.raises(ValueError, match="backend must be 'auto', got 'gym'; backend='envpool' runs"):
        check_backend("gym", "BipedalWalkerHardcore-v3")


def test_envpool_mujoco_runs_without_gymnasiums_mujoco():
    """EnvPool ships its own MuJoCo: Hopper-v5 (float64 observations and actions) in the pool."""
    pool = EnvPoolPool("Hopper-v5", seeds(6, 7).tolist(), num_threads=1, max_episode_steps=25)
    obs = pool.reset()
    assert obs.dtype == np.float32 and obs.shape == (6, 11)
    active, lengths = np.ones(6, dtype=bool), np.zeros(6, dtype=np.int64)
    while active.any():
        obs, reward, done = pool.step(np.zeros((6, 3), np.float32), active)
        assert np.isfinite(obs).all() and np.isfinite(reward).all()
        lengths += active
        active &= ~done
    assert lengths.max() == 25  # standing still: truncated at the given limit (falling ends earlier)


@functools.cache
def _mujoco():
    try:
        import mujoco  # noqa: F401

        gym.make("InvertedPendulum-v5").close()
    except Exception as err:
        return f"gymnasium's MuJoCo envs are not installed ({type(err).__name__}): pip install 'gymnasium[mujoco]'"
    return None


def _linear_controller(spec, scale: float, seed: int):
    """``a = clip(W x)`` with a fixed Gaussian ``W`` (``scale`` / sqrt(D)): a deterministic controller
    that makes every task's episodes vary (falls at different times, different distances)."""
    gen = torch.Generator().manual_seed(seed)
    w = torch.randn(spec.observation_dim, spec.action_dim, generator=gen, dtype=torch.float64)
    w *= scale / spec.observation_dim ** 0.5
    low, high = (torch.tensor(b, dtype=torch.float64) for b in (spec.action_low, spec.action_high))
    return _module(lambda obs: torch.minimum(torch.maximum(obs.double() @ w, low), high).float())


# registry name -> (controller, episodes): a weak proportional balance for InvertedPendulum (the pole
# falls after 110-140 steps), zero torques for Hopper (it falls after 100-250 steps), fixed random
# linear controllers for the others
_MUJOCO_CASES = {
    "inverted_pendulum": ("balance", 100), "hopper": ("zero", 60), "inverted_double_pendulum": (0.5, 60),
    "walker2d": (1.0, 40), "swimmer": (3.0, 20), "half_cheetah": (1.0, 16), "bipedal_walker": (1.0, 30),
}


@pytest.mark.skipif(_mujoco() is not None, reason=str(_mujoco()))
@pytest.mark.parametrize("name", [pytest.param(n, marks=pytest.mark.slow) if n in ("swimmer", "half_cheetah")
                                  else n for n in _MUJOCO_CASES])
def test_envpool_control_envs_match_gymnasium_in_distribution(name):
    """Each control env's returns (and lengths, where episodes end early) on EnvPool and on gymnasium,
    one fixed controller each (:data:`_MUJOCO_CASES`); LunarLanderContinuous has its own test above."""
    env = resolve_env(name)
    controller, n = _MUJOCO_CASES[name]
    if controller == "zero":
        policy = _module(lambda obs: torch.zeros(*obs.shape[:-1], env.spec.action_dim))
    elif controller == "balance":
        k = torch.tensor((0.0, 2.0, 0.0, 0.0))
        policy = _module(lambda obs: (obs.float() @ k).clamp(-3, 3).unsqueeze(-1))
    else:
        policy = _linear_controller(env.spec, controller, seed=7)
    assert env.kind == "registry" and envpool_task(env) == (env.spec.gym_id, None)
    runs = [evaluate(policy, env, episodes=n, seed=seed, backend=backend, record_observations=False,
                     progress=False) for backend, seed in (("gym", 1), ("envpool", 2))]
    for what in ("returns", "lengths"):
        g, p = (getattr(r, what)[0].double().numpy() for r in runs)
        if what == "lengths" and (g == env.spec.max_episode_steps).all():  # no early end: truncated alike
            assert (p == env.spec.max_episode_steps).all()
            continue
        assert np.ptp(g) > 0 and np.ptp(p) > 0, what
        assert stats.ttest_ind(g, p, equal_var=False).pvalue > ALPHA, what
        assert stats.ks_2samp(g, p).pvalue > ALPHA, what


def test_a_time_limit_inside_the_env_tighter_than_its_spec_limits_envpool_too():
    inner = resolve_env(lambda: gym.wrappers.TimeLimit(gym.make("CartPole-v1", max_episode_steps=40), 300))
    balance = _module(lambda obs: (obs[..., 2] + 0.5 * obs[..., 3] > 0).long())
    for backend in ("auto", "envpool"):
        assert (evaluate(balance, inner, episodes=6, seed=0, backend=backend, progress=False).lengths == 40).all()


@pytest.mark.skipif(_mujoco() is not None, reason=str(_mujoco()))
@pytest.mark.parametrize("name", ["hopper", "walker2d", "swimmer"])
def test_distance_travelled_agrees_with_mujocos_x_position(name):
    """``EvaluationResult.distance`` (observed forward velocity x dt) against gymnasium's
    ``info["x_position"]``, a plain loop with the same controller and seeds (the reference)."""
    env = resolve_env(name)
    policy = _linear_controller(env.spec, 1.0, seed=3)
    result = evaluate(policy, env, episodes=4, seed=9, backend="gym", progress=False)
    reference = []
    for s in np.random.SeedSequence(9).generate_state(4):
        raw = gym.make(env.spec.gym_id)
        obs, _ = raw.reset(seed=int(s))
        start = float(raw.unwrapped.data.qpos[0])
        done = False
        while not done:
            action = policy.module(torch.as_tensor(obs, dtype=torch.float32)).numpy()
            obs, _, term, trunc, info = raw.step(action)
            done = term or trunc
        reference.append(info["x_position"] - start)
    moved = result.distance(env.spec)[0].numpy()
    np.testing.assert_allclose(moved, reference, rtol=0.12, atol=0.02)  # one velocity sample per step
    assert result.distance(resolve_env("pendulum").spec) is None
