"""OracleNet heads against their equations and torchrl's TanhNormal; oracle actors' encoding."""

import pytest
import torch
from tensordict import TensorDict
from torchrl.modules import TanhNormal

from torchrl_trees.oracles import OracleNet, oracle_actor


def test_tanh_head_matches_the_squashing_equation():
    torch.manual_seed(0)
    low, high = torch.tensor([-2.0, 0.0]), torch.tensor([2.0, 3.0])
    net = OracleNet(3, 2, hidden=(8,), head="tanh", action_low=low, action_high=high,
                    obs_loc=[1.0, 2.0, 3.0], obs_scale=[2.0, 4.0, 0.5])
    obs = torch.randn(6, 3) * 5
    x = (obs - torch.tensor([1.0, 2.0, 3.0])) / torch.tensor([2.0, 4.0, 0.5])
    y = net.mlp[2](torch.relu(net.mlp[0](x)))  # by hand: Linear, ReLU, Linear
    expected = low + (torch.tanh(y) + 1) / 2 * (high - low)
    torch.testing.assert_close(net(obs), expected)


def test_tanh_mean_head_is_torchrl_tanh_normal_deterministic_action():
    torch.manual_seed(1)
    low, high = torch.tensor([-2.0]), torch.tensor([2.0])
    net = OracleNet(3, 2, hidden=(16, 16), head="tanh_mean", action_low=low, action_high=high)
    obs = torch.randn(10, 3)
    loc = net.raw(obs)[..., :1]
    dist = TanhNormal(loc, torch.ones_like(loc), low=low, high=high)
    torch.testing.assert_close(net(obs), dist.deterministic_sample)


def test_identity_head_returns_scores_and_architecture_rebuilds():
    torch.manual_seed(2)
    net = OracleNet(4, 3, hidden=(5, 7), activation="tanh")
    clone = OracleNet(**net.architecture)
    clone.load_state_dict(net.state_dict())
    obs = torch.randn(2, 4)
    torch.testing.assert_close(clone(obs), net(obs))
    assert net(obs).shape == (2, 3)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"head": "softmax"}, "unknown head"),
        ({"activation": "gelu"}, "unknown activation"),
        ({"head": "tanh"}, "needs action_low and action_high"),
        ({"head": "tanh", "action_low": [-1.0], "action_high": [1.0]}, "needs 2 action bounds"),
        ({"obs_scale": [1.0, 0.0, 1.0]}, "strictly positive"),
    ],
)
def test_bad_arguments_fail_early(kwargs, match):
    with pytest.raises(ValueError, match=match):
        OracleNet(3, 2, hidden=(4,), **kwargs)


def test_actor_encoding_discrete_and_continuous_any_batch_shape():
    torch.manual_seed(3)
    disc = oracle_actor(OracleNet(4, 2, hidden=(8,)), "cartpole")
    obs = torch.randn(2, 3, 4)
    act = disc(TensorDict(observation=obs, batch_size=[2, 3]))["action"]
    assert act.dtype == torch.int64 and act.shape == (2, 3)
    torch.testing.assert_close(act, disc.module[0](obs).argmax(-1))
    cont = oracle_actor(OracleNet(3, 1, hidden=(8,)), "pendulum")  # unbounded net, clipped by actor
    with torch.no_grad():
        cont.module[0].mlp[-1].bias.fill_(100.0)
    a = cont(TensorDict(observation=torch.randn(5, 3), batch_size=[5]))["action"]
    assert a.dtype == torch.float32 and a.shape == (5, 1)
    assert torch.equal(a, torch.full((5, 1), 2.0))
