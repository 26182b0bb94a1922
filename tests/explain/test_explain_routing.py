"""Active paths and hyperplane distances against an independent per-observation walk."""

import math

import pytest
import torch
from explain_reference import walk

from torchrl_trees.explain import hyperplane_distance, node_paths, visit_counts
from torchrl_trees.modules import ObliqueTree


def random_tree(depth, dim, seed, pass_through=()):
    g = torch.Generator().manual_seed(seed)
    n = 2**depth - 1
    w, t = torch.randn(n, dim, generator=g), 0.3 * torch.randn(n, generator=g)
    for k in pass_through:
        w[k], t[k] = 0.0, 0.0
    return ObliqueTree(w, t, torch.randn(2**depth, 3, generator=g))


@pytest.mark.parametrize("depth,pass_through", [(1, ()), (3, ()), (4, (2, 5))])
def test_active_path_agrees_with_the_recursive_walk_and_the_routing(depth, pass_through):
    tree = random_tree(depth, 3, seed=depth, pass_through=pass_through)
    x = torch.randn(300, 3, generator=torch.Generator().manual_seed(1))
    paths = node_paths(tree, x)
    assert paths.shape == (300, tree.n_nodes + tree.n_leaves)
    for row, xi in zip(paths, x, strict=True):
        assert row.nonzero().reshape(-1).tolist() == sorted(walk(tree.weight, tree.threshold, xi))
    leaf_from_path = paths[:, tree.n_nodes:].int().argmax(-1)
    assert torch.equal(leaf_from_path, tree.leaf_index(x))
    counts = visit_counts(tree, x)
    assert int(counts[0]) == 300 and int(counts[tree.n_nodes:].sum()) == 300
    for k in range(tree.n_nodes):  # a node's visits split between its children
        assert int(counts[k]) == int(counts[2 * k + 1]) + int(counts[2 * k + 2])


def test_distance_is_zero_exactly_on_the_hyperplane_and_signed_by_the_routing():
    tree = ObliqueTree(torch.tensor([[1.0, 2.0], [3.0, -4.0], [0.0, 0.0]]), torch.tensor([4.0, 0.0, 0.0]),
                       torch.zeros(4, 1))
    on_root = torch.tensor([[2.0, 1.0], [4.0, 0.0], [0.0, 2.0]])    # 1*x + 2*y = 4
    on_left = torch.tensor([[4.0, 3.0], [-8.0, -6.0]])               # 3x - 4y = 0
    assert torch.equal(hyperplane_distance(tree, on_root)[:, 0], torch.zeros(3))
    assert torch.equal(hyperplane_distance(tree, on_left)[:, 1], torch.zeros(2))
    # off the plane: |w·x - t| / ||w||, positive exactly where the node sends x right
    x = torch.randn(200, 2, generator=torch.Generator().manual_seed(0)) * 3
    d = hyperplane_distance(tree, x)
    for xi, di in zip(x, d, strict=True):
        s = float(xi[0]) + 2 * float(xi[1]) - 4
        assert math.isclose(float(di[0]), s / math.sqrt(5), rel_tol=1e-5, abs_tol=1e-6)
        assert (float(di[0]) > 0) == (walk(tree.weight, tree.threshold, xi)[1] == 2)
    assert torch.isnan(d[:, 2]).all()  # a pass-through node has no hyperplane
