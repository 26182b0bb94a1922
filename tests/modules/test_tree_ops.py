"""Ensembles (select, stack, with_depth), predict_action and n_parameters against references."""

import numpy as np
import pytest
import torch
from sklearn.tree import DecisionTreeRegressor
from tree_reference import ref_leaf

from torchrl_trees.modules import ObliqueTree


def rand_tree(seed, ens=(), depth=3, dim=4, k=2, kind="classification", names=False):
    g = torch.Generator().manual_seed(seed)
    n = 2**depth - 1
    return ObliqueTree(torch.randn(*ens, n, dim, generator=g), torch.randn(*ens, n, generator=g),
                       torch.randn(*ens, 2**depth, k, generator=g), kind=kind,
                       feature_names=[f"f{i}" for i in range(dim)] if names else None)


def test_select_and_stack_round_trip():
    trees = [rand_tree(s, names=True) for s in range(4)]
    ens = ObliqueTree.stack(trees)
    assert ens.ensemble_shape == (4,) and ens.feature_names == trees[0].feature_names
    x = torch.randn(4, 9, 4)
    out = ens(x)
    for e, tree in enumerate(trees):
        assert torch.equal(ens[e].weight, tree.weight) and ens.select(e).ensemble_shape == ()
        assert torch.equal(out[e], tree(x[e]))
    sub = ens[1:3]
    assert sub.ensemble_shape == (2,) and torch.equal(sub(x[1:3]), out[1:3])
    nested = ObliqueTree.stack([ens, ens])
    assert nested.ensemble_shape == (2, 4) and torch.equal(nested[1, 2].threshold, trees[2].threshold)
    assert len(ens) == 4 and bool(ens) and bool(trees[0])  # truth tests never call len()
    with pytest.raises(TypeError, match="no len"):
        len(trees[0])


def test_stack_and_select_errors():
    with pytest.raises(ValueError, match="with_depth"):
        ObliqueTree.stack([rand_tree(0, depth=2), rand_tree(1, depth=3)])
    with pytest.raises(ValueError, match="kind or feature"):
        ObliqueTree.stack([rand_tree(0), rand_tree(1, kind="regression")])
    with pytest.raises(ValueError, match="at least one"):
        ObliqueTree.stack([])
    with pytest.raises(IndexError, match="single tree"):
        rand_tree(0)[0]
    with pytest.raises(IndexError, match="2 indices"):
        rand_tree(0, ens=(3,))[0, 1]


@pytest.mark.parametrize("ens", [(), (2,)])
def test_with_depth_keeps_the_function(ens):
    tree = rand_tree(3, ens=ens, depth=2, k=3)
    deeper = tree.with_depth(5)
    x = torch.randn(*ens, 500, 4)
    assert deeper.depth == 5 and torch.equal(deeper(x), tree(x))
    assert torch.equal(torch.as_tensor(deeper.n_parameters()), torch.as_tensor(tree.n_parameters()))


def test_predict_action_is_argmax_or_value():
    cls, reg = rand_tree(0, ens=(2,), k=3), rand_tree(1, ens=(2,), k=3, kind="regression")
    x = torch.randn(2, 20, 4)
    for e in range(2):
        for i in range(20):
            leaf, _ = ref_leaf(cls.weight[e], cls.threshold[e], x[e, i])
            assert int(cls.predict_action(x)[e, i]) == int(np.argmax(cls.leaf_value[e, leaf].numpy()))
            leaf, _ = ref_leaf(reg.weight[e], reg.threshold[e], x[e, i])
            assert torch.equal(reg.predict_action(x)[e, i], reg.leaf_value[e, leaf])


# the paper's Table 4: (D, depth, discrete, parameters of the ITER tree)
TABLE_4 = {
    "acrobot": (6, 1, True, 9),
    "cartpole": (4, 1, True, 7),
    "cartpole_swingup": (5, 7, True, 890),
    "lunarlander": (8, 2, True, 31),
    "mountaincar": (2, 1, True, 5),
    "mountaincar_continuous": (2, 1, False, 5),
    "pendulum": (3, 5, False, 156),
}


@pytest.mark.parametrize("env", sorted(TABLE_4))
def test_n_parameters_matches_table_4(env):
    dim, depth, discrete, expected = TABLE_4[env]
    k = 3 if discrete else 1
    tree = rand_tree(0, depth=depth, dim=dim, k=k, kind="classification" if discrete else "regression")
    assert tree.n_parameters() == expected == (2**depth - 1) * (dim + 1) + 2**depth


def count_reference(w, t, node, per_leaf):
    n = len(t)
    if node >= n:
        return per_leaf
    if not bool((w[node] != 0).any()):
        return count_reference(w, t, 2 * node + (2 if 0 > float(t[node]) else 1), per_leaf)
    return w.shape[1] + 1 + count_reference(w, t, 2 * node + 1, per_leaf) + count_reference(w, t, 2 * node + 2, per_leaf)


def test_n_parameters_counts_only_real_nodes_per_member():
    tree = rand_tree(5, ens=(6,), depth=5, dim=3, k=2, kind="regression")
    g = torch.Generator().manual_seed(0)
    w, t = tree.weight.clone(), tree.threshold.clone()
    flags = torch.rand(6, 31, generator=g)
    w[flags < 0.3] = 0
    t[flags < 0.15] = 0
    tree = ObliqueTree(w, t, tree.leaf_value, kind="regression")
    counts = tree.n_parameters()
    assert counts.shape == (6,)
    for e in range(6):
        assert int(counts[e]) == count_reference(w[e], t[e], 0, per_leaf=2)


def test_n_parameters_of_an_imported_sklearn_tree():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(500, 3))
    reg = DecisionTreeRegressor(max_depth=6, min_samples_leaf=40).fit(x, np.sin(x[:, 0]) + x[:, 1])
    tree = ObliqueTree.from_sklearn(reg)
    n_internal = reg.tree_.node_count - reg.get_n_leaves()
    assert tree.n_parameters() == n_internal * (3 + 1) + reg.get_n_leaves()
