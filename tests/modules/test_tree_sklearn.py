"""from_sklearn reproduces sklearn's predict exactly, including ties at thresholds and early stops."""

import numpy as np
import pytest
import torch
from sklearn.tree import DecisionTreeClassifier, DecisionTreeRegressor

from torchrl_trees.modules import ObliqueTree

N_EVAL = 100_000


def eval_points(est, d, rng):
    """Random float32 points, a fifth of whose coordinates sit on or one float32 step beside a
    threshold of the sklearn tree (where the <= vs > tie matters)."""
    x = rng.normal(scale=1.5, size=(N_EVAL, d)).astype(np.float32)
    sk = est.tree_
    internal = np.flatnonzero(sk.children_left != -1)
    if len(internal):
        rows = rng.integers(0, N_EVAL, size=N_EVAL // 5)
        nodes = rng.choice(internal, size=len(rows))
        t32 = sk.threshold[nodes].astype(np.float32)
        step = rng.integers(-1, 2, size=len(rows))
        t32 = np.where(step < 0, np.nextafter(t32, np.float32(-np.inf)), t32)
        t32 = np.where(step > 0, np.nextafter(t32, np.float32(np.inf)), t32)
        x[rows, sk.feature[nodes]] = t32
    return x


def training_data(rng, n, d):
    x = rng.normal(size=(n, d)).astype(np.float32)
    # round a few features so that many samples share values (thresholds land between them)
    x[:, 0] = np.round(x[:, 0] * 4) / 4
    score = np.sin(2 * x[:, 0]) + x[:, 1 % d] * x[:, -1] + 0.3 * rng.normal(size=n)
    return x, score


@pytest.mark.parametrize("depth", range(1, 11))
def test_classifier_matches_predict(depth):
    rng = np.random.default_rng(depth)
    d = 1 + depth % 5
    x, score = training_data(rng, 3000, d)
    y = np.digitize(score, [-0.5, 0.5]) * 2  # classes {0, 2, 4}: actions 1 and 3 never occur
    # min_samples_leaf makes sklearn stop some branches early (unbalanced trees)
    clf = DecisionTreeClassifier(max_depth=depth, min_samples_leaf=1 + 4 * (depth % 3), random_state=0).fit(x, y)
    tree = ObliqueTree.from_sklearn(clf)
    assert tree.depth == max(1, clf.get_depth()) and tree.n_outputs == 5
    if depth >= 5:  # sklearn stopped some branches early: the tree is not complete
        assert clf.get_n_leaves() < 2 ** clf.get_depth()
    xe = eval_points(clf, d, rng)
    np.testing.assert_array_equal(tree.predict_action(torch.from_numpy(xe)).numpy(), clf.predict(xe))


@pytest.mark.parametrize("depth", range(1, 11))
def test_regressor_matches_predict(depth):
    rng = np.random.default_rng(100 + depth)
    d = 1 + (depth * 3) % 7
    x, score = training_data(rng, 3000, d)
    targets = score if depth % 2 else np.stack([score, np.cos(x[:, 0])], axis=1)  # multi-output too
    reg = DecisionTreeRegressor(max_depth=depth, min_impurity_decrease=1e-3 * (depth % 3), random_state=0)
    reg.fit(x, targets)
    tree = ObliqueTree.from_sklearn(reg)
    if depth >= 5:
        assert reg.get_n_leaves() < 2 ** reg.get_depth()
    xe = eval_points(reg, d, rng)
    out = tree(torch.from_numpy(xe)).numpy()
    expected = reg.predict(xe).astype(np.float32).reshape(len(xe), -1)
    np.testing.assert_array_equal(out, expected)


def test_early_stopped_tree_is_completed_with_pass_through_nodes():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(400, 2)).astype(np.float32)
    y = (x[:, 0] > 0).astype(int) + ((x[:, 0] > 0) & (x[:, 1] > 0))  # left half is pure
    clf = DecisionTreeClassifier(max_depth=5).fit(x, y)
    assert clf.get_depth() == 2 and clf.get_n_leaves() == 3
    tree = ObliqueTree.from_sklearn(clf)
    # node 1 (left child of the root) is a pass-through: w = 0, t = 0, both its leaves equal
    assert (tree.weight[1] == 0).all() and tree.threshold[1] == 0
    assert torch.equal(tree.leaf_value[0], tree.leaf_value[1])
    # 2 real splits of D + 1 = 3 parameters and 3 leaves of 1 parameter
    assert tree.n_parameters() == 2 * 3 + 3
    deeper = ObliqueTree.from_sklearn(clf, depth=4)
    xe = eval_points(clf, 2, rng)
    np.testing.assert_array_equal(deeper.predict_action(torch.from_numpy(xe)).numpy(), clf.predict(xe))


def test_single_leaf_tree_becomes_depth_one():
    x = np.zeros((10, 3), dtype=np.float32)
    clf = DecisionTreeClassifier().fit(x, np.ones(10, dtype=int))
    tree = ObliqueTree.from_sklearn(clf)
    assert tree.depth == 1 and tree.n_parameters() == 1
    assert tree.predict_action(torch.randn(7, 3)).tolist() == [1] * 7


def test_string_classes_and_feature_names():
    rng = np.random.default_rng(1)
    x = rng.normal(size=(300, 2)).astype(np.float32)
    y = np.where(x[:, 0] > 0, "right", "left")
    clf = DecisionTreeClassifier(max_depth=2).fit(x, y)
    tree = ObliqueTree.from_sklearn(clf, feature_names=["pos", "vel"])
    assert tree.feature_names == ("pos", "vel") and tree.action_names == ("left", "right")
    xe = rng.normal(size=(1000, 2)).astype(np.float32)
    idx = tree.predict_action(torch.from_numpy(xe)).numpy()
    np.testing.assert_array_equal(clf.classes_[idx], clf.predict(xe))


def test_bad_input():
    with pytest.raises(TypeError, match="DecisionTreeClassifier or DecisionTreeRegressor"):
        ObliqueTree.from_sklearn(object())
    with pytest.raises(ValueError, match="not fitted"):
        ObliqueTree.from_sklearn(DecisionTreeClassifier())
    clf = DecisionTreeClassifier(max_depth=3).fit(np.random.default_rng(0).random((50, 2)), np.arange(50) % 2)
    with pytest.raises(ValueError, match="depth must be"):
        ObliqueTree.from_sklearn(clf, depth=clf.get_depth() - 1)
