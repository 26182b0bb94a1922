"""Linear leaves: each leaf's fit against numpy / scikit-learn least squares on the rows it receives,
the greedy support against a brute-force reference, the fallbacks, and the tree kind's plumbing."""

import itertools
import math

import numpy as np
import pytest
import torch
from sklearn.linear_model import LinearRegression

from torchrl_trees.fitting import LINEAR_DEFAULTS, fit_linear, fit_linear_leaves, fit_opct
from torchrl_trees.modules import ObliqueTree


def data(n=3000, d=5, k=2, seed=0):
    g = torch.Generator().manual_seed(seed)
    x = torch.randn(n, d, generator=g) * torch.tensor([1.0, 10.0, 0.1, 3.0, 1.0][:d]) + 2.0
    y = torch.sin(x @ torch.randn(d, k, generator=g) * 0.3) + 0.05 * torch.randn(n, k, generator=g)
    return x, y


def leaf_rows(tree, x):
    return tree.leaf_index(x.expand(*tree.ensemble_shape, *x.shape))


def lstsq(x, y):
    """``(weights [K, D], bias [K])`` of least squares with an intercept, numpy float64."""
    a = np.c_[x, np.ones(len(x))]
    sol = np.linalg.lstsq(a, y, rcond=None)[0]
    return sol[:-1].T, sol[-1]


def greedy_support(x, y, k):
    """Brute-force forward stepwise selection: add the feature whose least-squares refit has the least error."""
    chosen = []
    for _ in range(k):
        def error(j, chosen=chosen):
            w, b = lstsq(x[:, [*chosen, j]], y)
            return float(((x[:, [*chosen, j]] @ w.T + b - y) ** 2).sum())
        chosen.append(min((j for j in range(x.shape[1]) if j not in chosen), key=error))
    return sorted(chosen)


def test_full_support_without_ridge_equals_least_squares_on_each_leafs_rows():
    x, y = data()
    splits = fit_opct(x, y, depth=2, n_trees=2, task="regression", seed=0)
    tree = fit_linear_leaves(splits, x, y, leaf_nonzeros=5, ridge=0.0)
    assert torch.equal(tree.weight, splits.weight) and torch.equal(tree.threshold, splits.threshold)
    leaf = leaf_rows(splits, x)
    checked = 0
    for e, j in itertools.product(range(2), range(4)):
        rows = leaf[e] == j
        if int(rows.sum()) < 50:  # below a pass-through node
            continue
        checked += 1
        xs, ys = x[rows].double().numpy(), y[rows].double().numpy()
        w, b = lstsq(xs, ys)
        reg = LinearRegression().fit(xs, ys)
        for ref_w, ref_b in ((w, b), (reg.coef_, reg.intercept_)):
            np.testing.assert_allclose(tree.leaf_weight[e, j].double().numpy(), ref_w, rtol=1e-5, atol=1e-6)
            np.testing.assert_allclose(tree.leaf_value[e, j].double().numpy(), ref_b, rtol=1e-5, atol=1e-5)
    assert checked >= 5


def test_many_small_leaves_equal_least_squares_too():
    """64 leaves of ~30 rows: the statistics are summed by sparse products instead of one matmul a leaf."""
    from sklearn.tree import DecisionTreeRegressor

    x, y = data(n=1000, d=3, k=1, seed=1)
    cart = DecisionTreeRegressor(max_depth=6, min_samples_leaf=12, random_state=0).fit(x.numpy(), y[:, 0].numpy())
    splits = ObliqueTree.from_sklearn(cart, depth=6)
    tree = fit_linear_leaves(splits, x, y, leaf_nonzeros=3, ridge=0.0, min_leaf_rows=6)
    leaf = splits.leaf_index(x)
    counts = torch.bincount(leaf, minlength=64)
    assert int((counts > 0).sum()) * 32 > 1000  # the sparse path
    checked = 0
    for j in (counts >= 6).nonzero().flatten().tolist():
        w, b = lstsq(x[leaf == j].double().numpy(), y[leaf == j].double().numpy())
        np.testing.assert_allclose(tree.leaf_weight[j].double().numpy(), w, rtol=1e-4, atol=1e-5)
        np.testing.assert_allclose(tree.leaf_value[j].double().numpy(), b, rtol=1e-4, atol=1e-4)
        checked += 1
    assert checked > 20


@pytest.mark.parametrize("k", [1, 2, 3])
def test_forward_selection_picks_the_brute_force_support_and_refits_it(k):
    x, y = data(n=1500, d=5, k=2, seed=k)
    single = ObliqueTree(torch.zeros(1, 5), torch.zeros(1), torch.zeros(2, 2), kind="regression")  # one leaf
    tree = fit_linear_leaves(single, x, y, leaf_nonzeros=k, ridge=0.0)
    xs, ys = x.double().numpy(), y.double().numpy()
    for out in range(2):
        support = (tree.leaf_weight[0, out] != 0).nonzero().flatten().tolist()
        assert len(support) == k
        assert support == greedy_support(xs, ys[:, out], k)
        w, b = lstsq(xs[:, support], ys[:, out])
        np.testing.assert_allclose(tree.leaf_weight[0, out, support].double().numpy(), w, rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(float(tree.leaf_value[0, out]), b, rtol=1e-5, atol=1e-5)
    # the unreachable leaf (the pass-through root sends everything left) carries leaf 0's model
    assert torch.equal(tree.leaf_weight[1], tree.leaf_weight[0]) and torch.equal(tree.leaf_value[1], tree.leaf_value[0])


def test_largest_selection_keeps_the_largest_standardised_coefficients():
    x, y = data(n=1500, d=5, k=1, seed=4)
    single = ObliqueTree(torch.zeros(1, 5), torch.zeros(1), torch.zeros(2, 1), kind="regression")
    tree = fit_linear_leaves(single, x, y, leaf_nonzeros=2, ridge=0.0, selection="largest")
    xs, ys = x.double().numpy(), y[:, 0].double().numpy()
    full, _ = lstsq(xs, ys)
    expected = sorted(np.argsort(-np.abs(full) * xs.std(0))[:2].tolist())
    support = (tree.leaf_weight[0, 0] != 0).nonzero().flatten().tolist()
    assert support == expected
    w, b = lstsq(xs[:, support], ys)
    np.testing.assert_allclose(tree.leaf_weight[0, 0, support].double().numpy(), w, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(float(tree.leaf_value[0, 0]), b, rtol=1e-5, atol=1e-5)


def test_ridge_shrinks_the_standardised_coefficients():
    """With ``ridge = λ``: min |y - b - Z β|² + λ |β|², Z the observations standardised over all rows."""
    x, y = data(n=400, d=4, k=1, seed=5)
    single = ObliqueTree(torch.zeros(1, 4), torch.zeros(1), torch.zeros(2, 1), kind="regression")
    xs, ys = x.double().numpy(), y[:, 0].double().numpy()
    z = (xs - xs.mean(0)) / xs.std(0)
    for lam in (0.5, 50.0):
        tree = fit_linear_leaves(single, x, y, leaf_nonzeros=4, ridge=lam)
        zc, yc = z - z.mean(0), ys - ys.mean()
        beta = np.linalg.solve(zc.T @ zc + lam * np.eye(4), zc.T @ yc)
        np.testing.assert_allclose(tree.leaf_weight[0, 0].double().numpy(), beta / xs.std(0), rtol=1e-5, atol=1e-7)
        pred = tree(x)[:, 0].double().numpy()
        np.testing.assert_allclose(pred, ys.mean() + (z - z.mean(0)) @ beta, rtol=1e-4, atol=1e-5)


def test_small_empty_and_uninformative_leaves_fall_back_to_constants():
    g = torch.Generator().manual_seed(6)
    x = torch.randn(600, 3, generator=g)
    y = torch.stack([2 * x[:, 1] + 1, torch.full((600,), 0.25)], 1)  # the second action is constant
    x[:10, 0] = 10.0  # 10 rows beyond the root's threshold
    # root x0 > 5; node 2 (right) splits x0 > 20, which no row passes: leaf 3 is empty
    tree = ObliqueTree(torch.tensor([[1.0, 0, 0], [0, 0, 0], [1.0, 0, 0]]), torch.tensor([5.0, 0.0, 20.0]),
                       torch.tensor([[0.0, 0.0], [0.0, 0.0], [7.0, 7.0], [9.0, 9.0]]), kind="regression")
    fitted = fit_linear_leaves(tree, x, y, leaf_nonzeros=2, ridge=0.0, min_leaf_rows=20)
    np.testing.assert_allclose(fitted.leaf_weight[0, 0].numpy(), [0.0, 2.0, 0.0], atol=1e-5)  # the law, found
    assert fitted.leaf_weight[0, 1].abs().max() == 0 and float(fitted.leaf_value[0, 1]) == pytest.approx(0.25)
    assert torch.equal(fitted.leaf_weight[1], fitted.leaf_weight[0])  # unreachable: leaf 0's model
    assert fitted.leaf_weight[2].abs().max() == 0  # 10 rows < min_leaf_rows: the mean of its rows
    torch.testing.assert_close(fitted.leaf_value[2], y[:10].mean(0))
    assert fitted.leaf_weight[3].abs().max() == 0 and fitted.leaf_value[3].tolist() == [9.0, 9.0]  # no rows


def test_constant_and_duplicated_features_are_never_a_problem():
    g = torch.Generator().manual_seed(7)
    x = torch.randn(500, 2, generator=g)
    x = torch.cat([x, x[:, :1], torch.full((500, 1), 3.0)], 1)  # feature 2 = feature 0, feature 3 constant
    y = (x[:, :1] - 0.5 * x[:, 1:2])
    single = ObliqueTree(torch.zeros(1, 4), torch.zeros(1), torch.zeros(2, 1), kind="regression")
    for selection, k in itertools.product(("forward", "largest"), (2, 4)):
        tree = fit_linear_leaves(single, x, y, leaf_nonzeros=k, ridge=0.0, selection=selection)
        assert bool(torch.isfinite(tree.leaf_weight).all()) and float(tree.leaf_weight[0, 0, 3]) == 0.0
        if (selection, k) != ("largest", 2):  # which spends its 2 weights on the twins 0 and 2
            torch.testing.assert_close(tree(x), y, rtol=1e-4, atol=1e-4)


def test_fit_linear_is_opct_splits_with_linear_leaves_clipped_to_the_bounds():
    x, y = data(n=2000, d=3, k=2, seed=8)
    tree = fit_linear(x, y, depth=2, n_trees=3, seed=1, feature_names=["a", "b", "c"], action_names=["u", "v"],
                      action_low=[-0.5, -1.0], action_high=[0.5, 1.0], max_iter=40)
    splits = fit_opct(x, y, depth=2, n_trees=3, task="regression", seed=1, max_iter=40)
    assert torch.equal(tree.weight, splits.weight) and torch.equal(tree.threshold, splits.threshold)
    assert tree.leaf_weight.shape == (3, 4, 2, 3) and tree.feature_names == ("a", "b", "c")
    assert int((tree.leaf_weight != 0).sum(-1).max()) <= LINEAR_DEFAULTS["leaf_nonzeros"]
    out = tree(x.expand(3, -1, -1))
    assert float(out[..., 0].abs().max()) <= 0.5 and float(out[..., 1].abs().max()) <= 1.0
    again = fit_linear(x, y, depth=2, n_trees=3, seed=1, feature_names=["a", "b", "c"], action_names=["u", "v"],
                       action_low=[-0.5, -1.0], action_high=[0.5, 1.0], max_iter=40)
    assert torch.equal(again.leaf_weight, tree.leaf_weight) and torch.equal(again.leaf_value, tree.leaf_value)


def test_linear_leaves_beat_constant_leaves_on_a_piecewise_linear_law():
    x, y = data(n=4000, d=3, k=1, seed=9)
    y = torch.where(x[:, :1] > 2.0, 0.5 * x[:, 1:2], -x[:, 2:3] * 3)
    x_test, _ = data(n=2000, d=3, k=1, seed=10)
    y_test = torch.where(x_test[:, :1] > 2.0, 0.5 * x_test[:, 1:2], -x_test[:, 2:3] * 3)
    constant = fit_opct(x, y, depth=3, task="regression", seed=0)
    linear = fit_linear_leaves(constant, x, y, leaf_nonzeros=1)

    def r2(tree):
        return 1 - float(((tree(x_test) - y_test) ** 2).sum() / ((y_test - y_test.mean()) ** 2).sum())
    assert r2(linear[0]) > 0.9 > r2(constant[0]) + 0.1


@pytest.mark.parametrize(("arguments", "match"), [
    ({"task": "classification"}, "needs task='regression'"),
    ({"n_classes": 2}, "no classes"),
    ({"leaf_nonzeros": -1}, "leaf_nonzeros must be an integer >= 0"),
    ({"leaf_nonzeros": 1.5}, "leaf_nonzeros must be an integer"),
    ({"ridge": -1.0}, "ridge must be a finite number >= 0"),
    ({"ridge": math.inf}, "ridge must be"),
    ({"selection": "omp"}, "selection must be one of"),
    ({"min_leaf_rows": 1}, "min_leaf_rows must be an integer >= 2"),
])
def test_bad_options_are_refused_before_any_fit(arguments, match):
    x, y = data(n=50)
    with pytest.raises(ValueError, match=match):
        fit_linear(x, y, depth=1, seed=0, **arguments)


def test_fit_linear_leaves_refuses_a_classification_tree_and_other_shapes():
    x, y = data(n=50, d=2, k=1)
    cls = ObliqueTree(torch.ones(1, 2), torch.zeros(1), torch.eye(2))
    with pytest.raises(ValueError, match="classification tree"):
        fit_linear_leaves(cls, x, y)
    reg = ObliqueTree(torch.ones(1, 3), torch.zeros(1), torch.zeros(2, 1), kind="regression")
    with pytest.raises(ValueError, match="reads 3 features"):
        fit_linear_leaves(reg, x, y)


def test_the_tree_kind_is_refused_on_a_discrete_env_before_any_work():
    from hydra import compose, initialize_config_dir

    from torchrl_trees.distillation import TREE_KINDS, DistillArguments, distill
    from torchrl_trees.experiment import CONF_DIR, distill_kwargs

    assert TREE_KINDS["linear"] is fit_linear
    with pytest.raises(ValueError, match=r"tree='linear' .* cartpole's actions are discrete"):
        DistillArguments("cartpole", tree="linear")
    with pytest.raises(ValueError, match="discrete"):
        distill(lambda td: td, "cartpole", tree="linear")  # refused before the oracle is ever called
    assert DistillArguments("pendulum", tree="linear").tree == "linear"
    with initialize_config_dir(str(CONF_DIR), version_base=None):
        kwargs = distill_kwargs(compose("config", overrides=["env=pendulum", "tree=linear"]))
        assert kwargs["tree"] == "linear" and kwargs["tree_kwargs"] == {
            "leaf_nonzeros": LINEAR_DEFAULTS["leaf_nonzeros"], "ridge": LINEAR_DEFAULTS["ridge"],
            "selection": LINEAR_DEFAULTS["selection"], "min_leaf_rows": None}
        with pytest.raises(ValueError, match="discrete"):
            distill_kwargs(compose("config", overrides=["env=mountaincar", "tree=linear"]))
