"""OPCTClassifier / OPCTRegressor: scikit-learn's own estimator checks, and agreement with fit_opct."""

import numpy as np
import torch
from sklearn.base import clone
from sklearn.utils.estimator_checks import parametrize_with_checks

from torchrl_trees.fitting import OPCTClassifier, OPCTRegressor, fit_opct
from torchrl_trees.modules import ObliqueTree


# every check scikit-learn runs; none skipped (the pandas / array-API checks skip themselves
# when those optional packages are absent)
@parametrize_with_checks([OPCTClassifier(max_depth=3), OPCTRegressor(max_depth=3)])
def test_sklearn_estimator_checks(estimator, check):
    check(estimator)


def test_classifier_is_fit_opct_with_encoded_labels_and_exposes_the_tree():
    rng = np.random.default_rng(0)
    X = rng.normal(size=(400, 3)).astype(np.float32)
    labels = np.array(["left", "none", "right"])
    codes = (X[:, 0] > 0).astype(int) + (X[:, 1] - X[:, 2] > 1)
    clf = OPCTClassifier(max_depth=2, random_state=3, C=5.0).fit(X, labels[codes])
    ref = fit_opct(torch.from_numpy(X), torch.from_numpy(codes), depth=2, seed=[3], C=5.0, n_classes=3)
    assert isinstance(clf.tree_, ObliqueTree) and clf.tree_.ensemble_shape == ()
    assert torch.equal(clf.tree_.weight, ref.weight[0]) and torch.equal(clf.tree_.leaf_value, ref.leaf_value[0])
    proba = clf.predict_proba(X)
    np.testing.assert_allclose(proba.sum(1), 1.0, rtol=1e-6)
    np.testing.assert_array_equal(clf.predict(X), labels[proba.argmax(1)])
    assert clf.get_params()["C"] == 5.0 and clone(clf).set_params(C=1.0).C == 1.0


def test_regressor_handles_one_and_several_outputs():
    rng = np.random.default_rng(1)
    X = rng.normal(size=(300, 2))
    y = np.where(X[:, 0] - X[:, 1] > 0, 1.0, -1.0)
    reg = OPCTRegressor(max_depth=2, random_state=0).fit(X, y)
    assert reg.predict(X).shape == (300,) and reg.score(X, y) > 0.9
    y2 = np.stack([y, 3 * y], 1)
    reg2 = OPCTRegressor(max_depth=2, random_state=0).fit(X, y2)
    assert reg2.predict(X).shape == (300, 2)
    np.testing.assert_allclose(reg2.predict(X)[:, 1], 3 * reg2.predict(X)[:, 0], rtol=1e-5)


def test_n_iter_is_the_most_adam_iterations_any_node_ran():
    rng = np.random.default_rng(1)
    x = rng.normal(size=(300, 3)).astype(np.float32)
    y = (x[:, 0] - x[:, 1] > 0).astype(int)
    assert OPCTClassifier(max_depth=2, random_state=0, max_iter=1).fit(x, y).n_iter_ == 1
    n_iter = OPCTClassifier(max_depth=2, random_state=0, max_iter=40, tol=0.0).fit(x, y).n_iter_
    assert n_iter == 40  # tol=0 never stops early
