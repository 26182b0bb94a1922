"""Hard routing against the slow recursive reference (hypothesis): random trees of depth 1..10, D in
1..12, ensembles, and inputs on hyperplanes, through all routing paths (Python walk, path matrix, dense walk,
per-level gather)."""

import contextlib
from unittest import mock

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from tree_reference import ref_leaf

import torchrl_trees.modules.tree as tree_module
from torchrl_trees.modules import ObliqueTree

ENSEMBLES = [(), (1,), (3,), (2, 2)]


@contextlib.contextmanager
def force_path(path):
    """Make ObliqueTree use one routing implementation whatever the batch size."""
    big = 1 << 62
    settings_ = {
        "python": {"_PYTHON_WALK_MAX_ROWS": big},
        "path_matrix": {"_PYTHON_WALK_MAX_ROWS": 0, "_PATH_MATRIX_MAX_ROWS": big, "_PATH_MATRIX_MAX_DEPTH": 99},
        "dense": {"_PYTHON_WALK_MAX_ROWS": 0, "_PATH_MATRIX_MAX_ROWS": 0, "_DENSE_MAX_ELEMENTS": big},
        "gather": {"_PYTHON_WALK_MAX_ROWS": 0, "_PATH_MATRIX_MAX_ROWS": 0, "_DENSE_MAX_ELEMENTS": 0},
    }[path]
    with contextlib.ExitStack() as stack:
        for name, value in settings_.items():
            stack.enter_context(mock.patch.object(tree_module, name, value))
        yield


def random_tree(g, ens, depth, dim, k, integer, kind="classification"):
    n = 2**depth - 1
    if integer:  # small integers: every dot product is exact in float32, ties are common
        w = torch.randint(-2, 3, (*ens, n, dim), generator=g).float()
        t = torch.randint(-2, 3, (*ens, n), generator=g).float()
    else:
        w = torch.randn(*ens, n, dim, generator=g)
        t = torch.randn(*ens, n, generator=g)
    # some pass-through nodes (w = 0, t = 0) and some constant nodes (w = 0, t < 0: always right)
    flags = torch.rand(*ens, n, generator=g)
    w[flags < 0.15] = 0.0
    t[flags < 0.1] = 0.0
    t[(flags >= 0.1) & (flags < 0.15)] = -1.0
    return ObliqueTree(w, t, torch.randn(*ens, 2**depth, k, generator=g), kind=kind)


def check_against_reference(tree, x, integer):
    ens = tuple(tree.ensemble_shape)
    leaves = tree.leaf_index(x)
    values = tree(x)
    actions = tree.predict_action(x)
    batch = x.shape[len(ens) : -1]
    assert leaves.shape == (*ens, *batch) and values.shape == (*ens, *batch, tree.n_outputs)
    flat_w = tree.weight.reshape(-1, tree.n_nodes, tree.n_features)
    flat_t = tree.threshold.reshape(-1, tree.n_nodes)
    flat_v = tree.leaf_value.reshape(-1, tree.n_leaves, tree.n_outputs)
    xs = x.reshape(flat_w.shape[0], -1, tree.n_features)
    lf = leaves.reshape(flat_w.shape[0], -1)
    vf = values.reshape(flat_w.shape[0], -1, tree.n_outputs)
    af = actions.reshape(flat_w.shape[0], -1)
    checked = 0
    for e in range(flat_w.shape[0]):
        for i in range(xs.shape[1]):
            leaf, margin = ref_leaf(flat_w[e], flat_t[e], xs[e, i])
            if not integer and margin < 1e-4:  # float32 vs exact sums may differ this close
                continue
            checked += 1
            assert int(lf[e, i]) == leaf
            assert torch.equal(vf[e, i], flat_v[e, leaf])
            assert int(af[e, i]) == int(flat_v[e, leaf].argmax())
    return checked


@settings(max_examples=60, deadline=None)
@given(
    depth=st.integers(1, 10),
    dim=st.integers(1, 12),
    ens=st.sampled_from(ENSEMBLES),
    batch=st.sampled_from([(), (1,), (7,), (3, 4)]),
    integer=st.booleans(),
    path=st.sampled_from(["python", "path_matrix", "dense", "gather"]),
    seed=st.integers(0, 2**31 - 1),
)
def test_hard_routing_matches_slow_walk(depth, dim, ens, batch, integer, path, seed):
    g = torch.Generator().manual_seed(seed)
    tree = random_tree(g, ens, depth, dim, 3, integer)
    if integer:
        x = torch.randint(-2, 3, (*ens, *batch, dim), generator=g).float()
    else:
        x = torch.randn(*ens, *batch, dim, generator=g)
    with force_path(path):
        checked = check_against_reference(tree, x, integer)
    assert checked > 0 or not integer


def test_points_exactly_on_hyperplanes_go_left():
    # float (non-integer) weights, x built so that w·x == t exactly for the root: it must go left
    w = torch.tensor([[0.5, 0.25], [1.0, 0.0], [0.0, 1.0]])
    t = torch.tensor([0.375, 0.5, 0.5])
    tree = ObliqueTree(w, t, torch.eye(4))
    x = torch.tensor([[0.5, 0.5], [0.5, 0.5 + 2**-20], [0.25, 1.0], [0.75, 0.0]])
    # [0.5, 0.5]: 0.375 == t -> left, then x0 = 0.5 == 0.5 -> left: leaf 0
    # [0.5, 0.5+eps]: root right, then x1 > 0.5: leaf 3;  [0.25, 1.0]: 0.375 -> left, leaf 0
    # [0.75, 0]: 0.375 -> left, 0.75 > 0.5 -> leaf 1
    assert tree.leaf_index(x).tolist() == [0, 3, 0, 1]


def test_large_batches_use_both_paths_consistently():
    g = torch.Generator().manual_seed(0)
    tree = random_tree(g, (2,), 10, 8, 2, integer=True)
    x = torch.randint(-2, 3, (2, 5000, 8), generator=g).float()
    with force_path("dense"):
        dense = tree.leaf_index(x)
    with force_path("gather"):
        gathered = tree.leaf_index(x)
    with force_path("path_matrix"):
        path = tree.leaf_index(x[:, :300])
    with force_path("python"):
        walked = tree.leaf_index(x[:, :300])
    assert torch.equal(dense, gathered) and torch.equal(path, dense[:, :300]) and torch.equal(walked, path)
    for e in range(2):
        for i in range(0, 5000, 250):
            assert int(dense[e, i]) == ref_leaf(tree.weight[e], tree.threshold[e], x[e, i])[0]


def test_bad_observation_shapes_fail_early():
    tree = random_tree(torch.Generator().manual_seed(0), (3,), 2, 4, 2, integer=False)

    with pytest.raises(ValueError, match=r"\[\*E=\(3,\), \*B, D=4\]"):
        tree(torch.randn(5, 4))
    with pytest.raises(ValueError, match="D=4"):
        tree(torch.randn(3, 5, 2))
