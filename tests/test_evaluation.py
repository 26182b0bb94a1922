"""``evaluate`` against plain gymnasium loops: one env, one episode, one policy call per step."""

import gymnasium as gym
import numpy as np
import pytest
import torch
from tensordict.nn import TensorDictModule
from torch import nn

from torchrl_trees.envs import ENVS, make_env
from torchrl_trees.rollout import EvaluationResult, evaluate, policy_ensemble_size


class LinearEnsemble(nn.Module):
    """Stand-in for an ensemble TreePolicy's network: member t maps obs [T, N, D] rows t by W[t]."""

    def __init__(self, weight, discrete, scale=1.0):
        super().__init__()
        self.weight, self.discrete, self.scale = weight, discrete, scale  # [T, D, K]

    @property
    def ensemble_shape(self):
        return torch.Size(self.weight.shape[:1])

    def forward(self, obs):
        scores = torch.einsum("tnd,tdk->tnk", obs.double(), self.weight)
        if self.discrete:
            return scores.argmax(-1)
        return (self.scale * torch.tanh(scores)).float()


def member_action(weight, t, obs, discrete, scale=1.0):
    """The reference: member t alone on one observation, in numpy."""
    scores = np.asarray(obs, dtype=np.float64) @ weight[t].numpy()
    if discrete:
        return np.int64(scores.argmax())
    return (scale * np.tanh(scores)).astype(np.float32)


def ensemble_policy(weight, discrete, scale=1.0):
    net = LinearEnsemble(weight, discrete, scale)
    module = TensorDictModule(net, in_keys=["observation"], out_keys=["action"])
    module.ensemble_shape = net.ensemble_shape
    return module


def reference_episode(name, t, weight, discrete, scale, *, state=None, seed=None):
    """One gymnasium episode of member t from ``state`` (torch envs) or ``seed`` (gym envs)."""
    env = gym.make(ENVS[name].gym_id)
    obs, _ = env.reset(seed=0 if seed is None else seed)
    if state is not None:
        env.unwrapped.state = state
        obs = env.unwrapped._get_obs() if name == "pendulum" else np.asarray(state, np.float32)
    observations, ret = [obs], 0.0
    while True:
        obs, r, term, trunc, _ = env.step(member_action(weight, t, obs, discrete, scale))
        ret += r
        if term or trunc:
            return ret, len(observations), np.stack(observations)
        observations.append(obs)


@pytest.mark.parametrize("name", ["cartpole", "pendulum"])
def test_matches_plain_gymnasium_loop_with_common_random_numbers(name):
    t_size, episodes, seed = 3, 4, 7
    spec = ENVS[name]
    k = spec.n_actions if spec.discrete else spec.action_dim
    weight = torch.randn(t_size, spec.observation_dim, k, generator=torch.Generator().manual_seed(1),
                         dtype=torch.float64)
    scale = 1.0 if spec.discrete else 2.0
    result = evaluate(ensemble_policy(weight, spec.discrete, scale), name, episodes=episodes, seed=seed)
    assert result.returns.shape == result.lengths.shape == (t_size, episodes)
    # the documented initial states: E draws from the env's generator, the same for every member
    states = make_env(name, batch_size=t_size * episodes, backend="torch", seed=seed)
    states = states.sample_initial_state(episodes).numpy()
    for t in range(t_size):
        visited = result.member_observations(t)
        offset = 0
        for e in range(episodes):
            ret, length, obs = reference_episode(name, t, weight, spec.discrete, scale, state=states[e])
            assert result.lengths[t, e].item() == length
            assert result.returns[t, e].item() == pytest.approx(ret, rel=1e-9, abs=1e-9)
            np.testing.assert_allclose(visited[offset : offset + length].numpy(), obs, rtol=0, atol=1e-6)
            assert (result.episode[result.member == t][offset : offset + length] == e).all()
            offset += length
        assert offset == visited.shape[0]
    assert result.mean_return.shape == (t_size,)
    torch.testing.assert_close(result.mean_return, result.returns.mean(-1))


def test_lunarlander_sync_matches_plain_gymnasium_loop():
    t_size, episodes, seed = 2, 3, 5
    weight = torch.randn(t_size, 8, 4, generator=torch.Generator().manual_seed(2), dtype=torch.float64)
    result = evaluate(ensemble_policy(weight, True), "lunarlander", episodes=episodes, seed=seed)
    seeds = np.random.SeedSequence(seed).generate_state(episodes).tolist()  # documented
    for t in range(t_size):
        offset = 0
        for e in range(episodes):
            ret, length, obs = reference_episode("lunarlander", t, weight, True, 1.0, seed=seeds[e])
            assert result.lengths[t, e].item() == length
            assert result.returns[t, e].item() == pytest.approx(ret, abs=1e-9)
            np.testing.assert_array_equal(result.member_observations(t)[offset : offset + length], obs)
            offset += length
    assert len(set(result.lengths.flatten().tolist())) > 1  # episodes of different lengths


def test_lunarlander_async_agrees_with_sync():
    weight = torch.randn(2, 8, 4, generator=torch.Generator().manual_seed(3), dtype=torch.float64)
    policy = ensemble_policy(weight, True)
    sync = evaluate(policy, "lunarlander", episodes=2, seed=1)
    asyn = evaluate(policy, "lunarlander", episodes=2, seed=1, vectorization="async", num_workers=2)
    torch.testing.assert_close(asyn.returns, sync.returns)
    torch.testing.assert_close(asyn.observations, sync.observations)


def test_gym_and_torch_backends_agree_in_distribution():
    # different initial-state generators, same law: mean returns of a fixed policy agree
    def policy():
        net = lambda obs: (obs[..., 2] + 0.3 * obs[..., 3] > 0).long()  # noqa: E731
        return TensorDictModule(net, in_keys=["observation"], out_keys=["action"])

    torch_r = evaluate(policy(), "cartpole", episodes=300, seed=0, record_observations=False)
    gym_r = evaluate(policy(), "cartpole", episodes=100, seed=0, backend="gym",
                     record_observations=False)
    se = (torch_r.returns.var() / 300 + gym_r.returns.var() / 100).sqrt()
    assert abs(torch_r.mean_return.item() - gym_r.mean_return.item()) < 5 * se + 1e-9


def test_identical_members_get_identical_episodes_and_seed_changes_them():
    weight = torch.randn(1, 4, 2, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    policy = ensemble_policy(weight.expand(3, 4, 2).clone(), True)
    result = evaluate(policy, "cartpole", episodes=6, seed=0)
    assert (result.returns == result.returns[0]).all() and (result.lengths == result.lengths[0]).all()
    torch.testing.assert_close(result.member_observations(2), result.member_observations(0))
    again = evaluate(policy, "cartpole", episodes=6, seed=0)
    torch.testing.assert_close(again.observations, result.observations)
    other = evaluate(policy, "cartpole", episodes=6, seed=1)
    assert not torch.equal(other.member_observations(0)[:1], result.member_observations(0)[:1])


def test_oblique_tree_ensemble_is_detected_and_each_tree_acts_on_its_row():
    from torchrl_trees.modules.tree import ObliqueTree

    t_size, depth, d, k = 4, 2, 4, 2
    g = torch.Generator().manual_seed(0)
    w = torch.randn(t_size, 2**depth - 1, d, generator=g)
    thr = 0.1 * torch.randn(t_size, 2**depth - 1, generator=g)
    leaves = torch.randn(t_size, 2**depth, k, generator=g)
    ens = ObliqueTree(w, thr, leaves)

    class Greedy(nn.Module):
        def forward(self, scores):
            return scores.argmax(-1)

    policy = TensorDictModule(nn.Sequential(ens, Greedy()), in_keys=["observation"], out_keys=["action"])
    assert policy_ensemble_size(policy) == t_size
    result = evaluate(policy, "cartpole", episodes=3, seed=0)
    assert result.returns.shape == (t_size, 3)
    for t in range(t_size):  # member t alone (a single tree) gives member t's row
        single = ObliqueTree(w[t], thr[t], leaves[t])
        alone = TensorDictModule(nn.Sequential(single, Greedy()), in_keys=["observation"],
                                 out_keys=["action"])
        assert policy_ensemble_size(alone) is None
        r = evaluate(alone, "cartpole", episodes=3, seed=0)
        torch.testing.assert_close(r.returns[0], result.returns[t])
        torch.testing.assert_close(r.member_observations(0), result.member_observations(t))


def test_plain_actor_is_one_member():
    actor = TensorDictModule(lambda o: torch.zeros(o.shape[:-1], dtype=torch.int64),
                             in_keys=["observation"], out_keys=["action"])
    result = evaluate(actor, "mountaincar", episodes=5, seed=0, record_observations=False)
    assert isinstance(result, EvaluationResult)
    assert result.returns.shape == (1, 5) and (result.returns == -200).all()
    assert (result.lengths == 200).all() and result.observations is None
    with pytest.raises(ValueError, match="record_observations=True"):
        result.member_observations(0)


@pytest.mark.parametrize("backend", ["torch", "gym"])
def test_the_rollout_runs_on_num_threads_torch_threads_and_restores_the_callers(backend):
    seen = []

    def push_left(o):
        seen.append(torch.get_num_threads())
        return torch.zeros(o.shape[:-1], dtype=torch.int64)

    actor = TensorDictModule(push_left, in_keys=["observation"], out_keys=["action"])
    before = torch.get_num_threads()
    try:
        torch.set_num_threads(2)
        default = evaluate(actor, "cartpole", episodes=3, seed=0, backend=backend, progress=False)
        assert seen and set(seen) == {1} and torch.get_num_threads() == 2  # the caller's count is back
        seen.clear()
        left_alone = evaluate(actor, "cartpole", episodes=3, seed=0, backend=backend, progress=False,
                              num_threads=None)
        assert seen and set(seen) == {2} and torch.get_num_threads() == 2
        assert torch.equal(default.returns, left_alone.returns)  # the count never changes the results
        with pytest.raises(ValueError, match="num_threads must be an int >= 1 or None"):
            evaluate(actor, "cartpole", episodes=3, seed=0, backend=backend, num_threads=0)
        assert torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(before)


def test_bad_input_fails_early():
    actor = TensorDictModule(lambda o: torch.zeros(o.shape[:-1], dtype=torch.int64),
                             in_keys=["observation"], out_keys=["action"])
    with pytest.raises(ValueError, match="positive int"):
        evaluate(actor, "cartpole", episodes=0, seed=0)
    with pytest.raises(ValueError, match="vectorization"):
        evaluate(actor, "cartpole", episodes=1, seed=0, vectorization="threads")
    with pytest.raises(KeyError, match="valid names"):
        evaluate(actor, "cartpol", episodes=1, seed=0)
    one_hot = TensorDictModule(lambda o: torch.zeros(*o.shape[:-1], 2, dtype=torch.int64),
                               in_keys=["observation"], out_keys=["action"])
    with pytest.raises(ValueError, match="does not have exactly one 1"):
        evaluate(one_hot, "cartpole", episodes=5, seed=0)

    class TwoD(nn.Module):
        ensemble_shape = torch.Size([2, 3])

    with pytest.raises(ValueError, match="1-D ensemble"):
        policy_ensemble_size(TwoD())


def test_tree_policy_ensemble_equals_its_members_one_by_one():
    policy_module = pytest.importorskip("torchrl_trees.modules.policy")
    from torchrl_trees.modules.tree import ObliqueTree

    g = torch.Generator().manual_seed(4)
    t_size, depth = 3, 3
    for name in ("cartpole", "pendulum"):
        spec = ENVS[name]
        k = spec.n_actions if spec.discrete else spec.action_dim
        kind = "classification" if spec.discrete else "regression"
        w = torch.randn(t_size, 2**depth - 1, spec.observation_dim, generator=g)
        thr = 0.1 * torch.randn(t_size, 2**depth - 1, generator=g)
        leaves = 3 * torch.randn(t_size, 2**depth, k, generator=g)
        action_spec = make_env(name, backend="torch").action_spec
        ensemble = policy_module.TreePolicy(ObliqueTree(w, thr, leaves, kind=kind), action_spec)
        assert policy_ensemble_size(ensemble) == t_size
        result = evaluate(ensemble, name, episodes=4, seed=3)
        for t in range(t_size):
            single = policy_module.TreePolicy(ObliqueTree(w[t], thr[t], leaves[t], kind=kind),
                                              action_spec)
            alone = evaluate(single, name, episodes=4, seed=3)
            torch.testing.assert_close(alone.returns[0], result.returns[t])
            torch.testing.assert_close(alone.member_observations(0), result.member_observations(t))


# ---- envs outside the registry (resolve_env): gymnasium ids and TorchRL envs


def _constant(action, discrete=True):
    def act(obs):
        shape = obs.shape[:-1]
        return torch.full(shape, action, dtype=torch.int64) if discrete else torch.full((*shape, 1), action)

    return TensorDictModule(act, in_keys=["observation"], out_keys=["action"])


def test_evaluate_a_gym_id_outside_the_registry_matches_gymnasium():
    """CartPole-v0 by id: episode e starts from reset(seed=s[e]); gymnasium's own loop is the reference."""
    result = evaluate(_constant(1), "CartPole-v0", episodes=4, seed=3)
    seeds = np.random.SeedSequence(3).generate_state(4).tolist()
    expected = []
    for s in seeds:
        env = gym.make("CartPole-v0")
        env.reset(seed=int(s))
        total, done = 0.0, False
        while not done:
            _, r, term, trunc, _ = env.step(1)
            total, done = total + r, term or trunc
        expected.append(total)
    assert result.returns.reshape(-1).tolist() == expected
    assert result.observations.shape == (int(result.lengths.sum()), 4)


def test_evaluate_a_torchrl_env_matches_its_own_rollout():
    """A TransformedEnv stack: evaluate's copies equal TorchRL's own rollout after set_seed(s[e])."""
    from torchrl.envs import GymEnv, StepCounter, TransformedEnv

    def make():
        return TransformedEnv(GymEnv("Pendulum-v1"), StepCounter(max_steps=40))

    result = evaluate(_constant(0.5, discrete=False), make, episodes=3, seed=1)
    seeds = np.random.SeedSequence(1).generate_state(3).tolist()
    for e, s in enumerate(seeds):
        env = make()
        env.set_seed(int(s))
        td = env.rollout(100, lambda td: td.set("action", torch.tensor([0.5])))
        assert result.lengths[0, e] == td.shape[0] == 40
        assert result.returns[0, e].item() == pytest.approx(td["next", "reward"].sum().item(), rel=1e-5)


def test_evaluate_a_one_hot_torchrl_env_with_index_and_one_hot_policies():
    from torchrl.envs import GymEnv

    from torchrl_trees.oracles import load_oracle

    env = GymEnv("CartPole-v1")  # one-hot actions
    index = evaluate(load_oracle("cartpole"), env, episodes=2, seed=0, record_observations=False)
    one_hot = evaluate(load_oracle("cartpole", env=env), env, episodes=2, seed=0,
                       record_observations=False)
    assert index.returns.tolist() == one_hot.returns.tolist() == [[500.0, 500.0]]
    with pytest.raises(ValueError, match="backend must be 'auto'"):
        evaluate(load_oracle("cartpole"), env, episodes=1, seed=0, backend="torch")
