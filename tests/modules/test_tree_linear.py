"""Linear leaves (``leaf_weight``) and the output clip (``action_low``/``action_high``) of ObliqueTree:
forward against a slow per-row Python walk, the exports against forward, ensembles, the parameter
count by hand, the file format (new and old files)."""

import ast
import math
import re
from pathlib import Path

import pytest
import torch
from tree_reference import ref_leaf

from torchrl_trees.modules import ObliqueTree, TreePolicy, export
from torchrl_trees.refine import TreeCodec, free_parameters

OLD_FILE = Path(__file__).parent / "data" / "constant_tree_v1.pt"  # written by the version-1 save (74669d9)


def linear_tree(depth=3, d=4, k=2, seed=0, ens=(), bounds=True, names=False, passthrough=True):
    """A random linear-leaf tree: sparse split weights, one pass-through node, sparse leaf weights,
    one constant leaf; bounds with an infinite side on the last output."""
    g = torch.Generator().manual_seed(seed)
    n, leaves = 2**depth - 1, 2**depth
    w = torch.randn(*ens, n, d, generator=g) * (torch.rand(*ens, n, d, generator=g) > 0.3)
    t = torch.randn(*ens, n, generator=g)
    if depth > 1 and passthrough:
        w[..., 1, :], t[..., 1] = 0, 0  # a pass-through node: leaves under its right child are unreachable
    slope = torch.randn(*ens, leaves, k, d, generator=g) * (torch.rand(*ens, leaves, k, d, generator=g) > 0.5)
    slope[..., 0, :, :] = 0  # a constant leaf
    extra = {}
    if bounds:
        extra = {"action_low": [-1.0] * (k - 1) + [-math.inf], "action_high": [1.0] * (k - 1) + [0.5]}
    if names:
        extra |= {"feature_names": [f"f{j}" for j in range(d)], "action_names": [f"u{i}" for i in range(k)]}
    return ObliqueTree(w, t, torch.randn(*ens, leaves, k, generator=g), kind="regression", leaf_weight=slope,
                       **extra)


def ref_forward(tree, x):
    """One tree, one row: walk to the leaf, then ``b + Σ w x`` with math.fsum, clipped; and the margin."""
    leaf, margin = ref_leaf(tree.weight, tree.threshold, x)
    out = []
    for i in range(tree.n_outputs):
        v = math.fsum([float(tree.leaf_value[leaf, i])] + [float(w) * float(xi) for w, xi in
                                                            zip(tree.leaf_weight[leaf, i], x, strict=True)])
        if tree.action_low is not None:
            v = min(max(v, tree.action_low[i]), tree.action_high[i])
        out.append(v)
    return out, margin


@pytest.mark.parametrize(("depth", "rows"), [(1, 1), (3, 3), (3, 12), (4, 300), (6, 2000)])
def test_forward_equals_a_slow_walk_on_every_routing_path(depth, rows):
    # 1-4 rows: the Python walk; <= 16: the path matrix; 300 x 15: dense; 2000 x 63: dense + gather
    tree = linear_tree(depth=depth, seed=depth)
    x = 2 * torch.randn(rows, 4, generator=torch.Generator().manual_seed(1))
    out = tree(x)
    checked = 0
    for i in range(rows):
        expected, margin = ref_forward(tree, x[i].tolist())
        if margin < 1e-4:
            continue
        torch.testing.assert_close(out[i].double(), torch.tensor(expected, dtype=torch.float64), rtol=1e-5, atol=1e-5)
        checked += 1
    assert checked >= 0.9 * rows
    assert torch.equal(tree.predict_action(x), out)


def test_an_ensemble_member_acts_as_the_single_tree():
    ens = linear_tree(ens=(2, 3))
    x = torch.randn(2, 3, 50, 4)
    out = ens(x)
    for i in range(2):
        for j in range(3):
            member = ens[i, j]
            assert member.has_linear_leaves and member.action_low == ens.action_low
            assert torch.equal(member.leaf_weight, ens.leaf_weight[i, j])
            torch.testing.assert_close(out[i, j], member(x[i, j]))
    assert torch.equal(ens.select(1)[2].leaf_weight, ens.leaf_weight[1, 2])
    stacked = ObliqueTree.stack([ens[0, 0], ens[1, 2]])
    assert torch.equal(stacked.leaf_weight, ens.leaf_weight[[0, 1], [0, 2]])
    torch.testing.assert_close(stacked(x[:2, 0]), torch.stack([ens[0, 0](x[0, 0]), ens[1, 2](x[1, 0])]))


def test_stack_refuses_mixed_leaves_and_bounds():
    linear = linear_tree(bounds=False)
    constant = ObliqueTree(linear.weight, linear.threshold, linear.leaf_value, kind="regression")
    with pytest.raises(ValueError, match="linear leaves, trees\\[0\\] constant"):
        ObliqueTree.stack([constant, linear])
    clipped = ObliqueTree(linear.weight, linear.threshold, linear.leaf_value, kind="regression",
                          leaf_weight=linear.leaf_weight, action_low=[-1, -1], action_high=[1, 1])
    with pytest.raises(ValueError, match="action bounds"):
        ObliqueTree.stack([linear, clipped])


def test_with_depth_keeps_the_function_and_the_parameter_count():
    tree = linear_tree(depth=2)
    deeper = tree.with_depth(4)
    x = 3 * torch.randn(500, 4)
    torch.testing.assert_close(deeper(x), tree(x), rtol=0, atol=0)
    assert deeper.leaf_weight.shape == (16, 2, 4) and deeper.n_parameters() == tree.n_parameters()


def test_soft_forward_tends_to_the_hard_one_and_trains_the_leaf_weights():
    tree = linear_tree(depth=3, seed=4, passthrough=False)  # soft routing splits a pass-through 50/50
    x = 2 * torch.randn(400, 4, generator=torch.Generator().manual_seed(2))
    margins = torch.tensor([ref_leaf(tree.weight, tree.threshold, row)[1] for row in x.tolist()])
    far = margins > 1e-2
    torch.testing.assert_close(tree(x, temperature=1e-5)[far], tree(x)[far], rtol=1e-5, atol=1e-5)
    tree.requires_grad_(True)
    tree(x, temperature=0.5).sum().backward()
    assert tree.leaf_weight.grad is not None and bool((tree.leaf_weight.grad != 0).any())


def test_n_parameters_counts_real_splits_reachable_leaves_and_nonzero_leaf_weights():
    tree = linear_tree(depth=3, d=4, k=2, seed=5)
    real, _, reach = tree._reachable()
    # by hand: node 1 (w = 0) is a pass-through sending everything left, so leaves 2, 3 (under its
    # right child, node 4) are unreachable and node 4 is not a real split
    assert reach.tolist() == [True, True, False, False, True, True, True, True]
    assert real.tolist() == [bool((tree.weight[i] != 0).any()) and i not in (1, 4) for i in range(7)]
    expected = int(real.sum()) * (4 + 1) + 6 * 2 + sum(int((tree.leaf_weight[j] != 0).sum()) for j in (0, 1, 4, 5, 6, 7))
    assert tree.n_parameters() == expected
    assert tree.leaf_weight[2:4].count_nonzero() > 0  # unreachable leaves' weights are not counted
    ens = linear_tree(ens=(3,))
    assert ens.n_parameters().tolist() == [ens[e].n_parameters() for e in range(3)]


@pytest.mark.parametrize(("arguments", "error", "match"), [
    ({"kind": "classification"}, ValueError, "needs kind='regression'"),
    ({"leaf_weight": torch.zeros(4, 2, 3)}, ValueError, "expected \\[\\*E, 2\\*\\*d, K, D\\]"),
    ({"leaf_weight": torch.zeros(4, 2, 4, dtype=torch.float64)}, TypeError, "share a dtype"),
    ({"leaf_weight": torch.zeros(4, 2, 4, dtype=torch.long)}, TypeError, "floating-point"),
    ({"action_low": [0.0, 0.0]}, ValueError, "both action_low and action_high"),
    ({"action_low": [0.0], "action_high": [1.0]}, ValueError, "1 values for 2 outputs"),
    ({"action_low": [0.0, math.nan], "action_high": [1.0, 1.0]}, ValueError, "NaN"),
    ({"action_low": [2.0, 0.0], "action_high": [1.0, 1.0]}, ValueError, "exceeds"),
    ({"action_low": "ab", "action_high": [1.0, 1.0]}, TypeError, "sequence of 2 numbers"),
])
def test_bad_linear_leaves_and_bounds_are_refused(arguments, error, match):
    base = {"kind": "regression", "leaf_weight": torch.zeros(4, 2, 4)}
    with pytest.raises(error, match=match):
        ObliqueTree(torch.randn(3, 4), torch.zeros(3), torch.zeros(4, 2), **(base | arguments))


def test_bounds_clip_constant_leaves_too_and_show_in_the_repr():
    tree = ObliqueTree(torch.ones(1, 1), torch.zeros(1), torch.tensor([[-5.0], [0.5]]), kind="regression",
                       action_low=[-2.0], action_high=[2.0])
    assert tree(torch.tensor([[-1.0], [1.0]])).tolist() == [[-2.0], [0.5]]
    assert "clip=[[-2.0], [2.0]]" in repr(tree) and "linear" not in repr(tree)
    assert "leaves=linear (at most 3 non-zero weights per output)" in repr(linear_tree())
    assert tree.to_text() == "if x[0] <= 0:\n    action = [-2]\nelse:\n    action = [0.5]"


# ------------------------------------------------------------------------------------------- exports
def test_a_linear_leaf_prints_its_nonzero_terms():
    tree = ObliqueTree(torch.tensor([[0.0, 0.0, 1.0]]), torch.zeros(1), torch.tensor([[0.05], [2.5]]),
                       kind="regression", leaf_weight=torch.tensor([[[0.31, 0.0, -1.2]], [[0.0, 0.0, 0.0]]]),
                       feature_names=["x", "theta", "theta_dot"], action_names=["force"],
                       action_low=[-3.0], action_high=[3.0])
    assert tree.to_text() == ("if theta_dot <= 0:\n    force = clip(0.31*x - 1.2*theta_dot + 0.05, -3, 3)\n"
                              "else:\n    force = 2.5")
    assert export.leaf_label(tree, 0) == "force = clip(0.31*x - 1.2*theta_dot + 0.05, -3, 3)"
    assert '"leaf 0\\nforce = clip(0.31*x - 1.2*theta_dot + 0.05, -3, 3)"' in tree.to_dot()
    # no names: action[i] and x[j]; one-sided bounds; a constant output shows its clipped value
    two = ObliqueTree(torch.tensor([[1.0, 0.0]]), torch.zeros(1), torch.tensor([[5.0, 0.0], [0.0, -1.0]]),
                      kind="regression", leaf_weight=torch.tensor([[[0.0, 0.0], [1.0, -2.0]], [[0.5, 0.0], [0.0, 0.0]]]),
                      action_low=[-1.0, -math.inf], action_high=[1.0, 0.5])
    assert two.to_text() == ("if x[0] <= 0:\n    action[0] = 1\n    action[1] = min(x[0] - 2*x[1], 0.5)\n"
                             "else:\n    action[0] = clip(0.5*x[0], -1, 1)\n    action[1] = -1")
    lower = ObliqueTree(two.weight, two.threshold, two.leaf_value, kind="regression", leaf_weight=two.leaf_weight,
                        action_low=[-1.0, -0.25], action_high=[math.inf, math.inf])
    assert "action[0] = max(0.5*x[0], -1)" in lower.to_text() and "action[1] = -0.25" in lower.to_text()


def rules_as_function(text: str, names):
    """Execute the printed rules themselves as Python, ``clip``/``min``/``max`` as the text means them."""
    src = f"def f({', '.join(names)}):\n" + "\n".join("    " + ln for ln in text.splitlines())
    src += "\n    return [" + ", ".join(f"u{i}" for i in range(2)) + "]"
    scope = {"clip": lambda v, lo, hi: min(max(v, lo), hi)}
    exec(src, scope)
    return scope["f"]


def test_printed_rules_compute_the_trees_action():
    tree = linear_tree(depth=3, d=3, k=2, seed=6, names=True)
    f = rules_as_function(tree.to_text(precision=12), ["f0", "f1", "f2"])
    x = 2 * torch.randn(2000, 3, generator=torch.Generator().manual_seed(3))
    got = torch.tensor([f(*row) for row in x.tolist()], dtype=torch.float64)
    torch.testing.assert_close(got, tree(x).double(), rtol=1e-5, atol=1e-5)


ALLOWED_NODES = (ast.Module, ast.FunctionDef, ast.arguments, ast.arg, ast.Expr, ast.Constant, ast.If,
                 ast.UnaryOp, ast.Not, ast.USub, ast.Compare, ast.Gt, ast.Lt, ast.BinOp, ast.Add, ast.Mult,
                 ast.Subscript, ast.Name, ast.Load, ast.Store, ast.Return, ast.List, ast.Assign, ast.IfExp)


@pytest.mark.parametrize("depth", [1, 3, 6])
def test_generated_python_computes_the_same_actions(depth):
    tree = linear_tree(depth=depth, d=5, k=3, seed=depth, names=True)
    source = tree.to_python("act")
    for node in ast.walk(ast.parse(source)):  # no call, import or attribute: plain arithmetic and ifs
        assert isinstance(node, ALLOWED_NODES), ast.dump(node)
        if isinstance(node, ast.Name):
            assert re.fullmatch(r"x|a\d", node.id), node.id
    namespace = {"__builtins__": {}}
    exec(source, namespace)
    act = namespace["act"]
    x = 2 * torch.randn(1000, 5, generator=torch.Generator().manual_seed(depth))
    expected = tree(x)
    slope = tree.leaf_weight
    for i, row in enumerate(x.tolist()):
        leaf, margin = ref_leaf(tree.weight, tree.threshold, row)
        if margin < 1e-4:
            continue
        got = act(row)
        assert isinstance(got, list) and len(got) == 3
        for k in range(3):
            if not bool((slope[leaf, k] != 0).any()) or expected[i, k] in (tree.action_low[k], tree.action_high[k]):
                assert got[k] == float(expected[i, k])  # constant or clipped: exact
            else:
                assert got[k] == pytest.approx(float(expected[i, k]), rel=1e-5, abs=1e-5)


def test_generated_python_keeps_nan_as_the_forward_pass_does():
    """NaN goes left at every split and stays NaN through a linear output and its clip (an output with
    no non-zero weight is a constant in the code, where the tensor forward pass has 0 * NaN = NaN)."""
    tree = ObliqueTree(torch.ones(1, 2), torch.zeros(1), torch.zeros(2, 2), kind="regression",
                       leaf_weight=torch.tensor([[[1.0, 0.0], [0.0, -2.0]], [[0.0, 0.0], [0.0, 0.0]]]),
                       action_low=[-1.0, -1.0], action_high=[1.0, 1.0])
    namespace = {"__builtins__": {}}
    exec(tree.to_python("act"), namespace)
    got, expected = namespace["act"]([math.nan, 0.0]), tree(torch.tensor([[math.nan, 0.0]]))[0].tolist()
    assert math.isnan(got[0]) and math.isnan(expected[0])
    assert got[1] == 0.0 and math.isnan(expected[1])  # the one documented difference


def test_exports_refuse_non_finite_leaf_weights():
    tree = linear_tree()
    with torch.no_grad():
        tree.leaf_weight[4, 1, 2] = math.inf
    for to_format in (tree.to_text, tree.to_python, tree.to_dot):
        with pytest.raises(ValueError, match="leaf_weight at leaf 4 is inf"):
            to_format()


# ---------------------------------------------------------------------------------------------- files
def test_save_load_round_trip(tmp_path):
    tree = linear_tree(ens=(2,), names=True)
    tree.save(tmp_path / "tree.pt")
    payload = torch.load(tmp_path / "tree.pt", weights_only=True)
    assert payload["version"] == 2 and payload["action_high"] == [1.0, 0.5]
    loaded = ObliqueTree.load(tmp_path / "tree.pt")
    for name in ("weight", "threshold", "leaf_value", "leaf_weight"):
        assert torch.equal(getattr(loaded, name), getattr(tree, name))
    assert loaded._meta() == tree._meta() and loaded.action_low == (-1.0, -math.inf)
    x = torch.randn(2, 30, 4)
    assert torch.equal(loaded(x), tree(x))


def test_constant_trees_still_write_and_read_version_1(tmp_path):
    tree = ObliqueTree(torch.randn(3, 2), torch.randn(3), torch.randn(4, 1), kind="regression")
    tree.save(tmp_path / "tree.pt")
    payload = torch.load(tmp_path / "tree.pt", weights_only=True)
    assert payload["version"] == 1 and "leaf_weight" not in payload and "action_low" not in payload
    assert ObliqueTree.load(tmp_path / "tree.pt").leaf_weight is None


def test_a_file_written_before_linear_leaves_still_loads():
    payload = torch.load(OLD_FILE, weights_only=True)
    assert payload["version"] == 1 and set(payload) == {
        "format", "version", "kind", "depth", "feature_names", "action_names", "weight", "threshold", "leaf_value"}
    tree = ObliqueTree.load(OLD_FILE)
    assert not tree.has_linear_leaves and tree.action_low is None and tree.ensemble_shape == (2,)
    for name in ("weight", "threshold", "leaf_value"):
        assert torch.equal(getattr(tree, name), payload[name])
    assert tree.feature_names == ("cos_theta", "sin_theta", "theta_dot")
    x = torch.randn(20, 3, generator=torch.Generator().manual_seed(0))
    for e in range(2):
        out = tree[e](x)
        for i in range(20):
            leaf, _ = ref_leaf(payload["weight"][e], payload["threshold"][e], x[i])
            assert torch.equal(out[i], payload["leaf_value"][e, leaf])


def corrupt(tmp_path, **changes):
    tree = linear_tree()
    tree.save(tmp_path / "ok.pt")
    payload = torch.load(tmp_path / "ok.pt", weights_only=True) | changes
    path = tmp_path / "bad.pt"
    torch.save(payload, path)
    return path


@pytest.mark.parametrize(("changes", "match"), [
    ({"version": 1}, "version 1 holds \\['leaf_weight', 'action_low', 'action_high'\\]"),
    ({"leaf_weight": [[1.0]]}, "'leaf_weight' is a list, not a tensor"),
    ({"leaf_weight": torch.zeros(8, 2, 3)}, "inconsistent ObliqueTree file: leaf_weight has shape"),
    ({"leaf_weight": torch.full((8, 2, 4), math.nan)}, "'leaf_weight' holds 64 non-finite values"),
    ({"action_low": "low"}, "'action_low' must be a list of numbers"),
    ({"action_low": [-1.0]}, "inconsistent ObliqueTree file: action_low has 1 values for 2 outputs"),
    ({"action_low": [2.0, 2.0]}, "inconsistent ObliqueTree file: action_low .* exceeds"),
])
def test_damaged_linear_files_are_refused(tmp_path, changes, match):
    with pytest.raises(ValueError, match=match):
        ObliqueTree.load(corrupt(tmp_path, **changes))


def test_leaf_weights_count_towards_the_element_limit(tmp_path, monkeypatch):
    path = corrupt(tmp_path)
    monkeypatch.setattr(export, "MAX_LOAD_ELEMENTS", 7 * 4 + 7 + 8 * 2 + 8 * 2 * 4 - 1)
    with pytest.raises(ValueError, match="'leaf_value' and 'leaf_weight' hold 115 elements"):
        ObliqueTree.load(path)


# ------------------------------------------------------------------------------------------- consumers
def test_tree_policy_acts_with_linear_leaves_and_the_fused_runner_declines_them():
    from torchrl_trees.envs import resolve_env
    from torchrl_trees.rollout import evaluate
    from torchrl_trees.rollout.fused import FusedRunner

    g = torch.Generator().manual_seed(0)
    tree = ObliqueTree(torch.tensor([[1.0, 0.0, 0.0]]), torch.zeros(1), torch.zeros(2, 1), kind="regression",
                       leaf_weight=torch.randn(2, 1, 3, generator=g), action_low=[-2.0], action_high=[2.0])
    policy = TreePolicy(tree, "pendulum")
    assert "linear leaves" in FusedRunner().supports(policy, resolve_env("pendulum"))
    torch_run = evaluate(policy, "pendulum", episodes=3, seed=0, backend="torch")
    auto_run = evaluate(policy, "pendulum", episodes=3, seed=0, backend="auto")  # falls back to torch
    assert torch.equal(auto_run.returns, torch_run.returns)


def test_the_codec_encodes_and_decodes_a_linear_tree_exactly():
    tree = linear_tree(depth=3, d=4, k=2, seed=8)
    # the unreachable leaves (2, 3) carry their representative's model, as the fitter makes them
    with torch.no_grad():
        tree.leaf_value[2:4] = tree.leaf_value[0:2]  # node 1 sends all left: leaf 2 -> 0, 3 -> 1
        tree.leaf_weight[2:4] = tree.leaf_weight[0:2]
    mean, std = torch.randn(4, dtype=torch.float64), torch.rand(4, dtype=torch.float64) + 0.5
    codec = TreeCodec(tree, mean, std, torch.tensor([-1.0, -3.0]), torch.tensor([1.0, 0.5]))
    back = codec.decode_one(codec.x0)
    for name in ("weight", "threshold", "leaf_value", "leaf_weight"):
        torch.testing.assert_close(getattr(back, name), getattr(tree, name), rtol=1e-6, atol=1e-6)
    assert back._meta() == tree._meta()
    # by hand: free split weights (all weights of real splits with > 1 of them), thresholds of the
    # real splits, K values per reachable leaf and the reachable leaves' non-zero weights
    real, _, reach = tree._reachable()
    assert bool(((tree.weight[real] != 0).sum(-1) > 1).all())  # so all D = 4 weights of each are free
    expected = 4 * int(real.sum()) + int(real.sum()) + int(reach.sum()) * 2 + int((tree.leaf_weight[reach] != 0).sum())
    assert codec.dim == free_parameters(tree, keep_sparsity=False) == expected
    sparse = int((tree.weight[real] != 0).sum()) + int(real.sum()) + int(reach.sum()) * 2 + int(
        (tree.leaf_weight[reach] != 0).sum())
    assert free_parameters(tree, keep_sparsity=True) == sparse
    # a step on a leaf weight moves only that weight; zeros stay zero
    x = codec.x0.copy()
    x[-1] += 0.5
    moved = codec.decode_one(x)
    assert torch.equal(moved.leaf_weight != 0, tree.leaf_weight != 0)
    assert int((moved.leaf_weight != back.leaf_weight).sum()) == 1


def test_sensitivity_variants_keep_the_linear_leaves_and_the_clip():
    from torchrl_trees.explain import perturbed_trees

    tree = linear_tree(depth=2)
    variants, labels = perturbed_trees(tree, torch.tensor([-0.5, 0.0, 0.5]), [0])
    assert variants.ensemble_shape == (len(labels) * 3,) and variants.action_low == tree.action_low
    assert torch.equal(variants.leaf_weight, tree.leaf_weight.expand(len(labels) * 3, -1, -1, -1))
    x = torch.randn(40, 4)
    torch.testing.assert_close(variants[1](x), tree(x))  # the first parameter changed by 0 %
