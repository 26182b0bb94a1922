"""The hard forward pass survives torch.export and TorchScript (trace) with the same outputs."""

import pytest
import torch
from tree_reference import ref_leaf

from torchrl_trees.modules import ObliqueTree


def make(ens, depth=4, dim=3):
    g = torch.Generator().manual_seed(0)
    n = 2**depth - 1
    return ObliqueTree(torch.randn(*ens, n, dim, generator=g), torch.randn(*ens, n, generator=g),
                       torch.randn(*ens, 2**depth, 2, generator=g))


class Action(torch.nn.Module):
    def __init__(self, tree):
        super().__init__()
        self.tree = tree

    def forward(self, x):
        return self.tree.predict_action(x)


def check(fn, tree, x):
    out = fn(x)
    assert torch.equal(out, tree(x))
    flat = out.reshape(-1, tree.n_outputs)
    xs = x.reshape(-1, tree.n_features)
    per_member = xs.shape[0] // max(1, tree.ensemble_shape.numel())
    w = tree.weight.reshape(-1, tree.n_nodes, tree.n_features)
    t = tree.threshold.reshape(-1, tree.n_nodes)
    v = tree.leaf_value.reshape(-1, tree.n_leaves, tree.n_outputs)
    for i in range(0, xs.shape[0], max(7, xs.shape[0] // 300)):
        e = i // per_member
        assert torch.equal(flat[i], v[e, ref_leaf(w[e], t[e], xs[i])[0]])


@pytest.mark.parametrize("depth", [4, 8])
@pytest.mark.parametrize("ens", [(), (3,)])
def test_torch_export(ens, depth):
    tree = make(ens, depth)
    x = torch.randn(*ens, 50, 3)
    exported = torch.export.export(tree, (x,))
    check(exported.module(), tree, torch.randn(*ens, 50, 3))
    actions = torch.export.export(Action(tree), (x,)).module()
    y = torch.randn(*ens, 50, 3)
    assert torch.equal(actions(y), tree.predict_action(y))


@pytest.mark.parametrize("depth", [4, 8])
def test_torch_export_with_a_dynamic_batch(depth):
    tree = make((), depth)
    batch = torch.export.Dim("batch", min=2, max=1 << 20)
    exported = torch.export.export(tree, (torch.randn(64, 3),), dynamic_shapes=({0: batch},)).module()
    for n in (2, 64, 100_000):
        check(exported, tree, torch.randn(n, 3))


@pytest.mark.filterwarnings("ignore::DeprecationWarning", "ignore::torch.jit.TracerWarning")
@pytest.mark.parametrize("ens", [(), (2,)])
def test_torchscript_trace(ens):
    tree = make(ens)
    traced = torch.jit.trace(tree, torch.randn(*ens, 40, 3))
    check(traced, tree, torch.randn(*ens, 40, 3))
