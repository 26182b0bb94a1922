"""Soft routing: equals a recursive sigmoid-mixture reference, has finite gradients on all three
tensors, and equals the hard output at a tiny temperature away from ties."""

import math

import pytest
import torch
from tree_reference import ref_leaf

from torchrl_trees.modules import ObliqueTree


def soft_reference(w, t, v, x, temperature):
    """Recursive equation: value(node) = (1 - p) value(left) + p value(right), p = σ((w·x - t)/τ)."""
    n = len(t)

    def value(node):
        if node >= n:
            return [float(a) for a in v[node - n]]
        z = (math.fsum(float(a) * float(b) for a, b in zip(w[node], x, strict=True)) - float(t[node])) / temperature
        p = 1.0 / (1.0 + math.exp(-z)) if z > -700 else 0.0
        left, right = value(2 * node + 1), value(2 * node + 2)
        return [(1 - p) * a + p * b for a, b in zip(left, right, strict=True)]

    return value(0)


@pytest.mark.parametrize("ens", [(), (3,)])
@pytest.mark.parametrize("depth", [1, 3, 6])
def test_soft_matches_recursive_reference(ens, depth):
    g = torch.Generator().manual_seed(depth)
    tree = ObliqueTree(torch.randn(*ens, 2**depth - 1, 4, generator=g), torch.randn(*ens, 2**depth - 1, generator=g),
                       torch.randn(*ens, 2**depth, 2, generator=g), kind="regression")
    x = torch.randn(*ens, 6, 4, generator=g)
    out = tree(x, temperature=0.7)
    flat_out, flat_x = out.reshape(-1, 6, 2), x.reshape(-1, 6, 4)
    for e in range(flat_x.shape[0]):
        we = tree.weight.reshape(-1, 2**depth - 1, 4)[e]
        te = tree.threshold.reshape(-1, 2**depth - 1)[e]
        ve = tree.leaf_value.reshape(-1, 2**depth, 2)[e]
        for i in range(6):
            ref = soft_reference(we, te, ve, flat_x[e, i], 0.7)
            torch.testing.assert_close(flat_out[e, i], torch.tensor(ref), rtol=1e-4, atol=1e-5)


def test_soft_gradients_reach_all_three_tensors():
    g = torch.Generator().manual_seed(0)
    tree = ObliqueTree(torch.randn(2, 15, 3, generator=g), torch.randn(2, 15, generator=g),
                       torch.randn(2, 16, 2, generator=g)).requires_grad_(True)
    loss = tree(torch.randn(2, 32, 3, generator=g), temperature=0.5).square().sum()
    loss.backward()
    for p in (tree.weight, tree.threshold, tree.leaf_value):
        assert p.grad is not None and torch.isfinite(p.grad).all() and p.grad.abs().sum() > 0


def test_soft_at_tiny_temperature_equals_hard_away_from_ties():
    g = torch.Generator().manual_seed(1)
    tree = ObliqueTree(torch.randn(4, 63, 5, generator=g), torch.randn(4, 63, generator=g),
                       torch.randn(4, 64, 3, generator=g), kind="regression")
    x = torch.randn(4, 200, 5, generator=g)
    soft, hard = tree(x, temperature=1e-4), tree(x)
    checked = 0
    for e in range(4):
        for i in range(200):
            # every node matters in the soft mode, not only the path: require all margins > 1e-2
            margins = (tree.weight[e] @ x[e, i].double().float() - tree.threshold[e]).abs()
            if margins.min() < 1e-2:
                continue
            checked += 1
            leaf, _ = ref_leaf(tree.weight[e], tree.threshold[e], x[e, i])
            torch.testing.assert_close(soft[e, i], tree.leaf_value[e, leaf], rtol=1e-6, atol=1e-6)
            torch.testing.assert_close(soft[e, i], hard[e, i], rtol=1e-6, atol=1e-6)
    assert checked > 50


def test_hard_is_default_and_bad_temperature_fails():
    tree = ObliqueTree(torch.ones(1, 1), torch.zeros(1), torch.tensor([[0.0], [1.0]]), kind="regression")
    x = torch.tensor([[0.0], [0.1]])
    assert tree(x).tolist() == [[0.0], [1.0]]
    assert tree(x, temperature=1.0)[0].item() == pytest.approx(0.5)
    for bad in (0.0, -1.0, "hot"):
        with pytest.raises(ValueError, match="temperature must be a positive number"):
            tree(x, temperature=bad)
