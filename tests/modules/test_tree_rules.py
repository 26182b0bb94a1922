"""to_text and to_python: readable rules, and generated code that computes the same action."""

import subprocess
import sys

import numpy as np
import pytest
import torch
from sklearn.tree import DecisionTreeClassifier
from tree_reference import ref_leaf

from torchrl_trees.modules import ObliqueTree, export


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
        "if 0.0617*pos - angle <= 0.25:\n"  # scaled so the largest |w| is 1
        "    action = 0 (left)\n"  # node 1 is a pass-through: not shown
        "else:\n"
        "    if vel <= -1.25:\n"
        "        action = 1 (right)\n"
        "    else:\n"
        "        action = 0 (left)"
    )
    reg = ObliqueTree(torch.tensor([[-1.0]]), torch.tensor([0.0]), torch.tensor([[0.25], [-2.0]]),
                      kind="regression")
    assert reg.to_text() == "if x[0] >= 0:\n    action = [0.25]\nelse:\n    action = [-2]"


def rules_as_function(text: str, names):
    """Execute the printed rules themselves (not to_python) as Python: strip the leaf annotations."""
    import re

    body = re.sub(r"action = (\d+) \(.*\)$", r"action = \1", text, flags=re.M)
    body = re.sub(r"  # .*$", "", body, flags=re.M)
    src = f"def f({', '.join(names)}):\n" + "\n".join("    " + ln for ln in body.splitlines())
    src += "\n    return action"
    scope = {}
    exec(src, scope)
    return scope["f"]


@pytest.mark.parametrize("kind", ["classification", "regression"])
def test_printed_rules_compute_the_trees_action(kind):
    g = torch.Generator().manual_seed(3)
    w = torch.randn(15, 3, generator=g) * (torch.rand(15, 3, generator=g) > 0.4)
    tree = ObliqueTree(w, torch.randn(15, generator=g), torch.randn(16, 2 if kind == "classification" else 1,
                       generator=g), kind=kind, feature_names=["a", "b", "c"],
                       action_names=["l", "r"] if kind == "classification" else ["u"])
    f = rules_as_function(tree.to_text(precision=12), ["a", "b", "c"])
    x = torch.randn(3000, 3, generator=g)
    expected = tree.predict_action(x)
    got = [f(*row) for row in x.tolist()]
    if kind == "classification":
        assert got == expected.tolist()
    else:
        torch.testing.assert_close(torch.tensor(got).reshape(-1), expected.reshape(-1), rtol=1e-9, atol=1e-9)


def test_ensembles_must_be_split_first():
    ens = ObliqueTree(torch.randn(2, 1, 2), torch.randn(2, 1), torch.randn(2, 2, 2))
    with pytest.raises(ValueError, match=r"select one member with tree\[e\]"):
        ens.to_text()
    with pytest.raises(ValueError, match="identifier"):
        ens[0].to_python("not valid")


def test_odd_feature_names_cannot_break_the_generated_code():
    tree = ObliqueTree(torch.ones(1, 2), torch.zeros(1), torch.eye(2), feature_names=['a"""b', "c\\nd"])
    assert compile_policy(tree)([1.0, 0.0]) == 1
    tree.feature_names = ('a"""b', "c\\nd\n")  # a newline the constructor refuses, set afterwards
    assert compile_policy(tree)([1.0, 0.0]) == 1


def test_the_export_functions_import_no_tree_module_and_the_methods_delegate_to_them(tmp_path):
    """``tree.py`` imports ``export`` (and the sklearn import), never the other way round: no cycle."""
    code = ("import sys, torchrl_trees.modules.export, torchrl_trees.modules._sklearn_import; "
            "print('torchrl_trees.modules.tree' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.split() == ["False"]
    tree = ObliqueTree(torch.tensor([[0.5, -2.0]]), torch.tensor([0.1]), torch.eye(2), feature_names=["p", "v"])
    assert export.to_text(tree, 2) == tree.to_text(2)
    assert export.to_dot(tree, name="g") == tree.to_dot(name="g")
    assert export.to_python(tree, "act") == tree.to_python("act")
    export.save(tree, tmp_path / "t.pt")
    arguments = export.read_tree_file(tmp_path / "t.pt")
    assert arguments.pop("depth") == 1 and arguments["feature_names"] == ["p", "v"]
    assert ObliqueTree(**arguments).to_text() == ObliqueTree.load(tmp_path / "t.pt").to_text() == tree.to_text()
    with pytest.raises(TypeError, match="save expects an ObliqueTree, got dict"):
        export.save({"weight": 1}, tmp_path / "u.pt")
