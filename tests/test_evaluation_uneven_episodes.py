"""Finished episodes stop costing, and stop counting: uneven episode lengths on every torch env.

Once at most half of a batch runs, ``evaluate`` calls the policy on the running envs only and
``step_tensors`` computes only their dynamics. The tests compare against a slow reference that runs
each (member, episode) alone in a batch of one, from the documented initial states, with policies
whose episode lengths are very uneven.
"""

import pytest
import torch
from tensordict import TensorDict

from torchrl_trees.envs import ENVS, TORCH_ENVS, make_env
from torchrl_trees.rollout import evaluate

T, E, SEED = 4, 8, 7

# members 0 to 2 follow a noisy rule that ends episodes early where the env has one (an energy
# pump), member 3 is random: episodes end at many different times, some run to the time limit
PUMPS = {
    "acrobot": lambda w: w[5].copy_(torch.tensor([-10.0, 0.0, 10.0])),
    "mountaincar": lambda w: w[1].copy_(torch.tensor([-1e3, 0.0, 1e3])),
    "mountaincar_continuous": lambda w: w[1].fill_(1e3),
}


class _Linear(torch.nn.Module):
    """An ensemble of linear rules: member t acts on rows obs[t] of [T, N, D] with weight[t]."""

    def __init__(self, weight, discrete):
        super().__init__()
        self.weight, self.discrete = weight, discrete

    @property
    def ensemble_shape(self):
        return torch.Size(self.weight.shape[:1])

    def forward(self, obs):
        scores = torch.einsum("tnd,tdk->tnk", obs.double(), self.weight)
        return scores.argmax(-1) if self.discrete else torch.tanh(scores).float()


def ensemble_policy(weight, discrete):
    from tensordict.nn import TensorDictModule

    net = _Linear(weight, discrete)
    module = TensorDictModule(net, in_keys=["observation"], out_keys=["action"])
    module.ensemble_shape = net.ensemble_shape
    return module


def uneven_weights(name):
    spec = ENVS[name]
    k = spec.n_actions if spec.discrete else spec.action_dim
    g = torch.Generator().manual_seed(0)
    weight = 3.0 * torch.randn(T, spec.observation_dim, k, generator=g, dtype=torch.float64)
    if name in PUMPS:
        for t, noise in ((0, 0.02), (1, 0.1), (2, 0.2)):
            weight[t] = noise * weight[t]
            PUMPS[name](weight[t])
    return weight


def one_by_one(name, weight):
    """Each (member, episode) alone: a batch of one torch env from the documented initial state."""
    spec = ENVS[name]
    states = make_env(name, backend="torch", seed=SEED).sample_initial_state(E)
    returns = torch.zeros(T, E, dtype=torch.float64)
    lengths = torch.zeros(T, E, dtype=torch.int64)
    observations = []
    for t in range(T):
        for e in range(E):
            env = make_env(name, batch_size=1, backend="torch")
            obs = env.reset(TensorDict(state=states[e : e + 1], batch_size=[1]), set_state=True)["observation"]
            while True:
                observations.append(obs[0])
                scores = obs.double() @ weight[t]
                action = scores.argmax(-1) if spec.discrete else torch.tanh(scores).float()
                obs, reward, done = env.step_tensors(action)
                returns[t, e] += float(reward[0])
                lengths[t, e] += 1
                if bool(done[0]):
                    break
    return returns, lengths, torch.stack(observations)


@pytest.mark.parametrize("name", sorted(TORCH_ENVS))
def test_uneven_episodes_give_what_each_episode_alone_gives(name, monkeypatch):
    weight = uneven_weights(name)
    policy = ensemble_policy(weight, ENVS[name].discrete)
    subsets = []
    dynamics = type(make_env(name, backend="torch"))._dynamics

    def spy(self, state, action, fresh):
        subsets.append(state.shape[0])
        return dynamics(self, state, action, fresh)

    monkeypatch.setattr(type(make_env(name, backend="torch")), "_dynamics", spy)
    result = evaluate(policy, name, episodes=E, seed=SEED, progress=False)
    monkeypatch.undo()
    returns, lengths, observations = one_by_one(name, weight)
    assert torch.equal(result.lengths, lengths)
    torch.testing.assert_close(result.returns, returns, rtol=0, atol=1e-9)
    assert torch.equal(result.observations, observations)
    assert torch.equal(result.member, torch.arange(T).repeat_interleave(lengths.sum(1)))
    if name != "pendulum":  # (pendulum episodes all last 200 steps)
        assert result.lengths.min() * 2 < result.lengths.max()
        assert min(subsets) < T * E  # the tail stepped a subset of the batch
