"""Sensitivity: at +0 % the unperturbed return, at -100 % the return without the feature."""

import torch
from explain_reference import mountaincar_tree

from torchrl_trees.envs import make_env
from torchrl_trees.explain import perturbed_trees, sensitivity
from torchrl_trees.modules import ObliqueTree, TreePolicy
from torchrl_trees.rollout import evaluate


def test_the_curves_pass_through_the_unperturbed_and_the_feature_removed_returns():
    tree = ObliqueTree(torch.tensor([[0.5, 40.0]]), torch.tensor([0.01]), torch.eye(3)[[0, 2]])
    result = sensitivity(tree, "mountaincar", episodes=6, seed=3, step_percent=50, progress=False)
    assert result.labels == ["x[0]", "x[1]", "threshold"]
    assert result.changes.tolist() == [-1.0, -0.5, 0.0, 0.5, 1.0, 1.5, 2.0]
    spec = make_env("mountaincar").action_spec

    def mean_return(t):
        return float(evaluate(TreePolicy(t, spec), "mountaincar", episodes=6, seed=3,
                              progress=False).returns.double().mean())

    base = mean_return(tree)
    assert torch.equal(result.returns[:, 2], torch.full((3,), base, dtype=torch.float64))
    assert result.base_return == base
    no_velocity = ObliqueTree(torch.tensor([[0.5, 0.0]]), torch.tensor([0.01]), tree.leaf_value)
    assert float(result.returns[1, 0]) == mean_return(no_velocity)
    shifted = ObliqueTree(tree.weight, tree.threshold + 1.0 * tree.weight.abs().mean(), tree.leaf_value)
    assert float(result.returns[2, 4]) == mean_return(shifted)  # c = +100 %: t + w̄


def test_variants_of_one_node_leave_the_others_alone():
    g = torch.Generator().manual_seed(0)
    tree = ObliqueTree(torch.randn(3, 2, generator=g), torch.randn(3, generator=g), torch.randn(4, 1, generator=g),
                       kind="regression")
    changes = torch.tensor([-1.0, 0.0, 2.0], dtype=torch.float64)
    variants, labels = perturbed_trees(tree, changes, [1], threshold_mode="scale")
    assert labels == ["x[0]", "x[1]", "threshold"] and variants.ensemble_shape == (9,)
    for p in range(3):
        for c, change in enumerate(changes.tolist()):
            v = variants[3 * p + c]
            assert torch.equal(v.weight[[0, 2]], tree.weight[[0, 2]])
            assert torch.equal(v.threshold[[0, 2]], tree.threshold[[0, 2]])
            expect_w, expect_t = tree.weight[1].clone(), tree.threshold[1].clone()
            if p < 2:
                expect_w[p] *= 1 + change
            else:
                expect_t *= 1 + change
            assert torch.allclose(v.weight[1], expect_w) and torch.allclose(v.threshold[1], expect_t)


def test_the_whole_depth_one_analysis_is_one_batched_rollout():
    result = sensitivity(mountaincar_tree(), "mountaincar", episodes=4, seed=0, progress=False)
    assert result.returns.shape == (2, 31)  # velocity and threshold (position has weight 0)
    assert result.base_return > -200
