import torch

from torchrl_trees.modules import ObliqueTree


def route_one(weight, threshold, x):
    """Slow reference: walk one observation down one tree."""
    node, n = 0, weight.shape[0]
    while node < n:
        node = 2 * node + (2 if float(weight[node] @ x) > float(threshold[node]) else 1)
    return node - n


def test_leaf_index_matches_slow_walk_for_an_ensemble():
    g = torch.Generator().manual_seed(0)
    w, t = torch.randn(2, 15, 3, generator=g), torch.randn(2, 15, generator=g)
    tree = ObliqueTree(w, t, torch.randn(2, 16, 2, generator=g))
    x = torch.randn(2, 50, 3, generator=g)
    leaves = tree.leaf_index(x)
    for e in range(2):
        for i in range(50):
            assert leaves[e, i] == route_one(w[e], t[e], x[e, i])
