"""to_text and to_python: readable rules, and generated code that computes the same action."""

import numpy as np
import pytest
import torch
from sklearn.tree import DecisionTreeClassifier
from tree_reference import ref_leaf

from torchrl_trees.modules import ObliqueTree


def compile_policy(tree):
    namespace = {"__builtins__": {}}  # dependency-free: no imports, no builtins needed
    exec(tree.to_python("act"), namespace)
    return namespace["act"]


@pytest.mark.parametrize("kind", ["classification", "regression"])
@pytest.mark.parametrize("depth", [1, 4, 8])
def test_generated_python_computes_the_same_action(kind, depth):
    g = torch.Generator().manual_seed(depth)
    n = 2**depth - 1
    w = torch.randn(n, 5, generator=g)
    w[torch.rand(n, 5, generator=g) < 0.3] = 0  # sparse weights and some pass-through nodes
    t = torch.randn(n, generator=g)
    t[(w == 0).all(-1)] = 0
    tree = ObliqueTree(w, t, torch.randn(2**depth, 3, generator=g), kind=kind)
    act = compile_policy(tree)
    x = torch.randn(400, 5, generator=g)
    expected = tree.predict_action(x)
    for i in range(400):
        _, margin = ref_leaf(w, t, x[i])
        if margin < 1e-4:
            continue
        got = act(x[i].tolist())
        if kind == "classification":
            assert got == int(expected[i])
        else:
            assert got == expected[i].tolist()  # exact: leaf values are written with repr


def test_generated_python_is_exact_for_axis_parallel_trees():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(2000, 3)).astype(np.float32)
    clf = DecisionTreeClassifier(max_depth=5).fit(x, (x[:, 0] + x[:, 1] > 0).astype(int) + (x[:, 2] > 1))
    act = compile_policy(ObliqueTree.from_sklearn(clf))
    thresholds = clf.tree_.threshold[clf.tree_.children_left != -1].astype(np.float32)
    xe = rng.normal(size=(3000, 3)).astype(np.float32)
    xe[:1000, 0] = rng.choice(thresholds, size=1000)  # ties
    assert [act(row.tolist()) for row in xe] == clf.predict(xe).tolist()


def test_to_text_reads_like_rules():
    w = torch.tensor([[0.123456, 0.0, -2.0], [0.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    t = torch.tensor([0.5, 0.0, -1.25])
    tree = ObliqueTree(w, t, torch.tensor([[1.0, 0.0], [0.0, 1.0], [0.0, 1.0], [1.0, 0.0]]),
                       feature_names=["pos", "vel", "angle"], action_names=["left", "right"])
    assert tree.to_text(precision=3) == (
        "if 0.123*pos - 2*angle <= 0.5:\n"
        "    action = 0 (left)\n"  # node 1 is a pass-through: not shown
        "else:\n"
        "    if vel <= -1.25:\n"
        "        action = 1 (right)\n"
        "    else:\n"
        "        action = 0 (left)"
    )
    reg = ObliqueTree(torch.tensor([[-1.0]]), torch.tensor([0.0]), torch.tensor([[0.25], [-2.0]]),
                      kind="regression")
    assert reg.to_text() == "if -x[0] <= 0:\n    action = [0.25]\nelse:\n    action = [-2]"


def test_ensembles_must_be_split_first():
    ens = ObliqueTree(torch.randn(2, 1, 2), torch.randn(2, 1), torch.randn(2, 2, 2))
    with pytest.raises(ValueError, match=r"select one member with tree\[e\]"):
        ens.to_text()
    with pytest.raises(ValueError, match="identifier"):
        ens[0].to_python("not valid")


def test_odd_feature_names_cannot_break_the_generated_code():
    tree = ObliqueTree(torch.ones(1, 2), torch.zeros(1), torch.eye(2), feature_names=['a"""b', "c\\nd\n"])
    assert compile_policy(tree)([1.0, 0.0]) == 1
