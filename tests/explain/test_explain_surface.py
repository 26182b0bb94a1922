"""Decision surfaces: every grid cell is the action of a slow per-point walk; slices keep angles whole."""

import math

import torch
from explain_reference import action_of, mountaincar_tree

from torchrl_trees.envs import get_spec, make_env
from torchrl_trees.explain import choose_slice, decision_grid, policy_actions
from torchrl_trees.modules import ObliqueTree, TreePolicy
from torchrl_trees.oracles import load_oracle


def test_mountaincar_grid_is_the_trees_action_at_every_point():
    spec = get_spec("mountaincar")
    g = torch.Generator().manual_seed(0)
    tree = ObliqueTree(torch.randn(3, 2, generator=g) * torch.tensor([1.0, 20.0]),
                       0.1 * torch.randn(3, generator=g), torch.randn(4, 3, generator=g))
    s = choose_slice(tree, spec, torch.zeros(5, 2))
    assert [a.name for a in s.axes] == ["position", "velocity"] and not s.held
    grid = decision_grid(TreePolicy(tree, make_env("mountaincar").action_spec), s, resolution=23)
    assert (grid.xs[0], grid.xs[-1]) == (torch.tensor(-1.2), torch.tensor(0.6))   # the observation box
    assert math.isclose(float(grid.ys[-1]), 0.07, rel_tol=1e-6)
    for i in range(23):
        for j in range(23):
            x = torch.stack([grid.xs[j], grid.ys[i]])
            assert torch.equal(grid.points[i, j], x)
            assert int(grid.actions[i, j]) == action_of(tree, x)
    assert len(set(grid.actions.reshape(-1).tolist())) > 1  # the test sees more than one action


def test_pendulum_slice_is_over_the_angle_and_the_grid_is_the_clipped_leaf_value():
    spec = get_spec("pendulum")
    g = torch.Generator().manual_seed(1)
    tree = ObliqueTree(torch.randn(7, 3, generator=g), 0.2 * torch.randn(7, generator=g),
                       3 * torch.randn(8, 1, generator=g), kind="regression")
    visited = torch.stack([torch.ones(50), torch.zeros(50), torch.linspace(-3, 3, 50)], -1)
    s = choose_slice(tree, spec, visited)
    assert [a.name for a in s.axes] == ["theta", "theta_dot"]
    grid = decision_grid(TreePolicy(tree, make_env("pendulum").action_spec), s, resolution=15)
    theta, omega = grid.points[..., 1].atan2(grid.points[..., 0]), grid.points[..., 2]
    assert torch.allclose(grid.points[..., 0] ** 2 + grid.points[..., 1] ** 2, torch.ones(15, 15))
    assert torch.allclose(theta[:, 1:-1], grid.xs[1:-1].expand(15, 13), atol=1e-5)
    assert torch.equal(omega, grid.ys.unsqueeze(1).expand(15, 15))
    for i in range(15):
        for j in range(15):
            assert grid.actions[i, j].tolist() == action_of(tree, grid.points[i, j], [-2.0], [2.0])


def test_a_wide_env_slices_on_the_largest_root_weights_and_holds_the_rest_at_the_median():
    spec = get_spec("cartpole")
    tree = ObliqueTree(torch.tensor([[0.1, -5.0, 0.2, 3.0]]), torch.zeros(1), torch.eye(2))
    visited = torch.randn(101, 4, generator=torch.Generator().manual_seed(2))
    s = choose_slice(tree, spec, visited)
    assert [a.name for a in s.axes] == ["x_dot", "theta_dot"]
    median = visited.median(0).values
    assert s.held == {"x": float(median[0]), "theta": float(median[2])}
    grid = decision_grid(TreePolicy(tree, make_env("cartpole").action_spec), s, resolution=5)
    assert torch.equal(grid.points[..., 0], torch.full((5, 5), float(median[0])))
    assert float(grid.xs[0]) < float(visited[:, 1].min())  # unbounded axis: the visited range, padded
    acrobot = choose_slice(ObliqueTree(torch.tensor([[0.0, 0.0, 0.0, 9.0, 1.0, 0.0]]), torch.zeros(1),
                                       torch.eye(3)[:2]), get_spec("acrobot"), torch.randn(20, 6))
    assert [a.name for a in acrobot.axes] == ["theta2", "theta1_dot"]  # sin_theta2 selects the angle
    assert set(acrobot.held) == {"theta1", "theta2_dot"}


def test_the_oracle_grid_is_the_oracles_action():
    oracle = load_oracle("mountaincar")
    s = choose_slice(mountaincar_tree(), get_spec("mountaincar"), torch.zeros(3, 2))
    grid = decision_grid(oracle, s, resolution=7)
    from tensordict import TensorDict
    one_by_one = [int(oracle(TensorDict(observation=p.reshape(1, 2), batch_size=[1]))["action"])
                  for p in grid.points.reshape(-1, 2)]
    assert grid.actions.reshape(-1).tolist() == one_by_one
    assert policy_actions(oracle, grid.points).shape == (7, 7)
