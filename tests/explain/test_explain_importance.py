"""Feature importance and disagreement against direct computations."""

import numpy as np
import torch

from torchrl_trees.envs import get_spec
from torchrl_trees.explain import disagreement, feature_importance, node_disagreement
from torchrl_trees.modules import ObliqueTree


def test_importance_is_weight_times_spread_over_the_states_reaching_the_node():
    g = torch.Generator().manual_seed(0)
    tree = ObliqueTree(torch.randn(3, 3, generator=g), torch.zeros(3), torch.randn(4, 1, generator=g))
    x = torch.randn(500, 3, generator=g) * torch.tensor([1.0, 5.0, 0.2])
    imp = feature_importance(tree, x)
    xs, w = x.numpy().astype(np.float64), tree.weight.numpy().astype(np.float64)
    goes_right = xs @ w[0] > 0
    for k, rows in ((0, np.ones(500, bool)), (1, ~goes_right), (2, goes_right)):
        raw = np.abs(w[k]) * xs[rows].std(0, ddof=1)
        np.testing.assert_allclose(imp[k].numpy(), raw / raw.sum(), rtol=1e-4)
    assert torch.allclose(imp.sum(-1), torch.ones(3))


def test_disagreement_per_node():
    tree = ObliqueTree(torch.tensor([[1.0]]), torch.tensor([0.0]), torch.eye(2))
    x = torch.tensor([[-1.0], [-2.0], [1.0], [2.0], [3.0]])
    disagree = disagreement(get_spec("cartpole"), torch.tensor([0, 0, 1, 1, 1]), torch.tensor([0, 1, 1, 0, 0]))
    assert disagree.tolist() == [False, True, False, True, True]
    visits, rate = node_disagreement(tree, x, disagree)
    assert visits.tolist() == [5, 2, 3]
    assert torch.allclose(rate, torch.tensor([0.6, 0.5, 2 / 3]))
    visits, rate = node_disagreement(tree, x[:2], disagree[:2])  # nobody goes right
    assert visits.tolist() == [2, 2, 0] and torch.isnan(rate[2]) and rate[:2].tolist() == [0.5, 0.5]
    cont = disagreement(get_spec("pendulum"), torch.tensor([[0.0], [1.0]]), torch.tensor([[0.3], [1.5]]))
    assert cont.tolist() == [False, True]  # tolerance: 10 % of the range 4
