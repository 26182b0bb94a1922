"""fit_cart: the returned ObliqueTree predicts exactly what scikit-learn's tree predicts."""

import numpy as np
import pytest
import torch
from sklearn.tree import DecisionTreeClassifier, DecisionTreeRegressor

from torchrl_trees.fitting import fit_cart


def data(n=500, seed=0):
    g = torch.Generator().manual_seed(seed)
    x = torch.randn(n, 3, generator=g)
    return x, (x[:, 0] + x[:, 1] ** 2 > 0.5).long() + (x[:, 2] > 1).long()


def test_classification_matches_sklearn_predictions_and_probabilities():
    x, y = data()
    tree = fit_cart(x, y, depth=4, n_trees=2, seed=0, n_classes=4)
    ref = DecisionTreeClassifier(max_depth=4, random_state=0).fit(x.numpy(), y.numpy())
    assert tree.weight.shape == (2, 15, 3) and tree.leaf_value.shape == (2, 16, 4)
    out = tree(x.expand(2, *x.shape))
    for t in range(2):
        np.testing.assert_array_equal(out[t].argmax(-1).numpy(), ref.predict(x.numpy()))
        np.testing.assert_allclose(out[t, :, :3].numpy(), ref.predict_proba(x.numpy()), atol=1e-6)
    assert (out[..., 3] == 0).all()  # the absent class still has a column


def test_regression_matches_sklearn_and_one_hot_targets_use_the_argmax():
    x, y = data(seed=1)
    target = torch.stack([x[:, 0] * 2, x[:, 1] - x[:, 2]], 1)
    tree = fit_cart(x, target, depth=3, task="regression", seed=0)
    ref = DecisionTreeRegressor(max_depth=3, random_state=0).fit(x.numpy(), target.numpy())
    np.testing.assert_allclose(tree(x[None])[0].numpy(), ref.predict(x.numpy()), rtol=1e-5, atol=1e-5)
    a = fit_cart(x, y, depth=2, seed=0)
    b = fit_cart(x, torch.nn.functional.one_hot(y).float(), depth=2, seed=0)
    assert torch.equal(a.weight, b.weight) and torch.equal(a.leaf_value, b.leaf_value)


def test_bad_input_is_rejected_like_fit_opct():
    x, y = data()
    with pytest.raises(ValueError, match="NaN or inf"):
        fit_cart(torch.where(x > 2, float("nan"), x), y, depth=2, seed=0)
    with pytest.raises(ValueError, match="depth"):
        fit_cart(x, y, depth=0, seed=0)
    with pytest.raises(TypeError, match="depth="):
        fit_cart(x, y, depth=2, seed=0, max_depth=3)
