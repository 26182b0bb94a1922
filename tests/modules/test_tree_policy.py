"""TreePolicy in TorchRL: rollouts, collectors, spec encodings, ensembles (reference: slow walk, gymnasium)."""

import gymnasium as gym
import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torchrl.collectors import Collector
from torchrl.data import Bounded, Categorical, OneHot, Unbounded
from tree_reference import ref_leaf

from torchrl_trees.envs import make_env, resolve_env
from torchrl_trees.modules import ObliqueTree, TreePolicy


def ref_action(tree, x):
    leaf, _ = ref_leaf(tree.weight, tree.threshold, x)
    return tree.leaf_value[leaf]


def balancing_tree():
    """Depth-2 CartPole controller: push towards the fall (angle + angular velocity)."""
    w = torch.tensor([[0.0, 0.0, 1.0, 1.0], [0.0, 1.0, 0.0, 0.0], [0.0, -1.0, 0.0, 0.0]])
    t = torch.tensor([0.0, 1.0, 1.0])
    leaves = torch.tensor([[1.0, 0.0], [0.6, 0.4], [0.0, 1.0], [0.7, 0.3]])
    return ObliqueTree(w, t, leaves, feature_names=["x", "x_dot", "theta", "theta_dot"])


def test_rollout_cartpole_actions_follow_the_tree_and_drive_gymnasium():
    env = make_env("cartpole", backend="gym", seed=3)
    tree = balancing_tree()
    td = env.rollout(60, policy=TreePolicy(tree, env.action_spec))
    obs, actions = td["observation"], td["action"]
    assert actions.dtype == torch.int64 and actions.shape == (td.shape[0],)
    assert td.shape[0] > 20  # the controller balances for a while
    for o, a in zip(obs, actions, strict=True):
        assert int(a) == int(ref_action(tree, o.tolist()).argmax())
    # Replay the actions in raw gymnasium from the same state: index 1 must mean "push right".
    raw = gym.make("CartPole-v1").unwrapped
    raw.reset(seed=0)
    raw.state = obs[0].double().numpy()
    for i in range(min(20, len(actions) - 1)):
        nxt, *_ = raw.step(int(actions[i]))
        np.testing.assert_allclose(nxt, td["next", "observation"][i].numpy(), atol=1e-4)


def test_rollout_pendulum_clips_to_the_bounds():
    env = make_env("pendulum", backend="gym", seed=0)
    w = torch.tensor([[0.0, 0.0, 1.0]])
    tree = ObliqueTree(w, torch.zeros(1), torch.tensor([[-5.0], [0.5]]), kind="regression")
    td = env.rollout(30, policy=TreePolicy(tree, env.action_spec))
    assert td["action"].shape == (30, 1) and td["action"].dtype == torch.float32
    for o, a in zip(td["observation"], td["action"], strict=True):
        expected = min(max(float(ref_action(tree, o.tolist())[0]), -2.0), 2.0)
        assert float(a[0]) == pytest.approx(expected)
    assert env.action_spec.is_in(td["action"][0])


def test_collector_runs_the_tree_policy():
    env = make_env("cartpole", backend="gym", seed=1)
    tree = balancing_tree()
    collector = Collector(env, TreePolicy(tree, env.action_spec), frames_per_batch=32, total_frames=64,
                          auto_register_policy_transforms=False)
    batches = list(collector)
    collector.shutdown()
    assert len(batches) == 2
    for batch in batches:
        for o, a in zip(batch["observation"], batch["action"], strict=True):
            assert int(a) == int(ref_action(tree, o.tolist()).argmax())


def test_one_hot_spec_with_a_one_hot_gym_env():
    from torchrl.envs import GymEnv

    env = GymEnv("CartPole-v1")  # default encoding: one-hot actions
    env.set_seed(0)
    assert isinstance(env.action_spec, OneHot)
    tree = balancing_tree()
    td = env.rollout(15, policy=TreePolicy(tree, env.action_spec))
    for o, a in zip(td["observation"], td["action"], strict=True):
        expected = int(ref_action(tree, o.tolist()).argmax())
        assert a.tolist() == [i == expected for i in range(2)]


def test_ensemble_tree_t_acts_on_row_t():
    g = torch.Generator().manual_seed(0)
    ens = ObliqueTree(torch.randn(3, 7, 4, generator=g), torch.randn(3, 7, generator=g),
                      torch.randn(3, 8, 2, generator=g))
    obs = torch.randn(3, 5, 4, generator=g)
    policy = TreePolicy(ens, Categorical(2))
    assert policy.ensemble_shape == (3,) and policy.tree is not None
    out = policy(TensorDict(observation=obs, batch_size=[3, 5]))
    for t in range(3):
        for i in range(5):
            leaf, _ = ref_leaf(ens.weight[t], ens.threshold[t], obs[t, i].tolist())
            assert int(out["action"][t, i]) == int(ens.leaf_value[t, leaf].argmax())


def test_unbounded_spec_passes_values_through():
    tree = ObliqueTree(torch.ones(1, 2), torch.zeros(1), torch.tensor([[-7.0, 1.0], [7.0, 2.0]]),
                       kind="regression")
    out = TreePolicy(tree, Unbounded(shape=(2,)))(TensorDict(observation=torch.ones(1, 2), batch_size=[1]))
    assert out["action"].tolist() == [[7.0, 2.0]]


def test_bad_specs_fail_early():
    cls = ObliqueTree(torch.ones(1, 2), torch.zeros(1), torch.eye(2))
    reg = ObliqueTree(torch.ones(1, 2), torch.zeros(1), torch.ones(2, 1), kind="regression")
    with pytest.raises(ValueError, match="regression tree"):
        TreePolicy(cls, Bounded(low=-1.0, high=1.0, shape=(2,)))
    with pytest.raises(ValueError, match="classification tree"):
        TreePolicy(reg, Categorical(2))
    with pytest.raises(ValueError, match="scores 2 actions but the action spec has 3"):
        TreePolicy(cls, Categorical(3))
    with pytest.raises(ValueError, match="1 values but the action spec has 2"):
        TreePolicy(reg, Bounded(low=-1.0, high=1.0, shape=(2,)))


@pytest.mark.parametrize("name", ["cartpole", "pendulum"])
def test_a_tree_for_another_observation_size_is_refused_when_the_policy_is_built(name):
    env = make_env(name)
    d = env.observation_spec["observation"].shape[-1]
    kind = "classification" if name == "cartpole" else "regression"
    k = 2 if name == "cartpole" else 1
    wrong = ObliqueTree(torch.ones(1, d + 1), torch.zeros(1), torch.ones(2, k), kind=kind)
    with pytest.raises(ValueError, match=f"reads {d + 1} features but the env's 'observation' has {d}"):
        TreePolicy(wrong, env)
    with pytest.raises(ValueError, match="reads"):
        TreePolicy(wrong, env.action_spec, observation_spec=env.observation_spec)
    right = ObliqueTree(torch.ones(1, d), torch.zeros(1), torch.ones(2, k), kind=kind)
    rollout = env.rollout(5, policy=TreePolicy(right, env))  # built from the env: both specs checked
    assert rollout["observation"].shape[-1] == d


def test_an_env_name_gives_the_policy_of_that_envs_action_spec():
    tree = balancing_tree()
    obs = torch.randn(64, 4, generator=torch.Generator().manual_seed(0))
    td = TensorDict(observation=obs, batch_size=[64])
    expected = TreePolicy(tree, make_env("cartpole").action_spec)(td.clone())["action"]
    for env in ("cartpole", "CartPole-v1", resolve_env("cartpole")):
        actions = TreePolicy(tree, env)(td.clone())["action"]
        assert actions.dtype == expected.dtype == torch.int64
        assert torch.equal(actions, expected) and len(set(actions.tolist())) == 2
    env = make_env("cartpole", seed=0)
    rollout = env.rollout(20, policy=TreePolicy(tree, "cartpole"))
    assert rollout.shape[0] > 5 and env.action_spec.is_in(rollout["action"][0])


def test_a_continuous_gymnasium_id_gives_clipped_actions():
    tree = ObliqueTree(torch.tensor([[0.0, 0.0, 1.0]]), torch.zeros(1), torch.tensor([[-5.0], [0.5]]),
                       kind="regression")
    obs = torch.randn(32, 3, generator=torch.Generator().manual_seed(1))
    td = TensorDict(observation=obs, batch_size=[32])
    actions = TreePolicy(tree, "Pendulum-v1")(td.clone())["action"]
    expected = TreePolicy(tree, make_env("pendulum").action_spec)(td.clone())["action"]
    assert actions.dtype == torch.float32 and actions.shape == (32, 1) and torch.equal(actions, expected)
    assert set(actions[:, 0].tolist()) == {-2.0, 0.5}


def test_an_env_name_checks_the_trees_observation_size():
    wrong = ObliqueTree(torch.ones(1, 5), torch.zeros(1), torch.eye(2))
    with pytest.raises(ValueError, match="reads 5 features but cartpole's observations have 4"):
        TreePolicy(wrong, "cartpole")
    with pytest.raises(ValueError, match="regression tree"):
        TreePolicy(ObliqueTree(torch.ones(1, 3), torch.zeros(1), torch.ones(2, 1), kind="regression"),
                   "cartpole")
