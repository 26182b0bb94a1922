"""Tree files and names as untrusted input: bounded loads, finite values, escaped exports.

A ``tree.pt`` may come from anyone's run directory, and feature/action names from anyone's env:
loading refuses (with a ValueError naming the file, the field and the limit) whatever would
allocate gigabytes or make the exports run for minutes, and no name can forge a line of
``tree.txt``, code in ``to_python`` or structure in ``to_dot``.
"""

import ast
import json
import math
import re
import subprocess
import sys
import textwrap

import pytest
import torch
from tree_reference import ref_leaf

from torchrl_trees.modules import ObliqueTree, export
from torchrl_trees.modules.export import (
    MAX_EXPORT_NODES,
    split_rule,
    to_dot,
    to_python,
    visible_nodes,
)

HOSTILE_NAMES = ["a\nroot: x <= 0", '"); import os; os.system("x") #', "<b>", "a|b"]


def payload(weight, threshold, leaf_value, depth, **extra):
    """A dict in the format ``export.save`` writes."""
    return {"format": "torchrl_trees.ObliqueTree", "version": 1, "kind": "regression", "depth": depth,
            "feature_names": None, "action_names": None, "weight": weight, "threshold": threshold,
            "leaf_value": leaf_value, **extra}


def dense(depth, dim=2, k=1, ens=(), seed=0):
    g = torch.Generator().manual_seed(seed)
    n = 2**depth - 1
    return (torch.randn(*ens, n, dim, generator=g), torch.randn(*ens, n, generator=g),
            torch.randn(*ens, n + 1, k, generator=g))


def write(path, *tensors, depth, **extra):
    torch.save(payload(*tensors, depth, **extra), path)
    return path


# --- 1. bounded loading ---------------------------------------------------------------------------

LOAD_UNDER_RLIMIT = textwrap.dedent("""
    import json, re, resource, sys
    import torch, torchrl_trees
    from torchrl_trees.modules import ObliqueTree
    ObliqueTree.load(sys.argv[1])  # a normal load first: every code path imported and warmed up
    size = int(re.search(r"VmSize:\\s+(\\d+) kB", open("/proc/self/status").read()).group(1)) * 1024
    limit = size + (1 << 30)  # what a normal load needs plus 1 GiB
    resource.setrlimit(resource.RLIMIT_AS, (limit, limit))
    results = {}
    for path in sys.argv[2:]:
        try:
            ObliqueTree.load(path)
            results[path] = "loaded"
        except ValueError as err:  # the clear refusal
            results[path] = "ValueError: " + str(err)
        except (MemoryError, RuntimeError) as err:  # what an unbounded load dies of
            results[path] = type(err).__name__ + ": " + str(err)[:200]
    print(json.dumps(results))
""")


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="RLIMIT_AS and /proc/self/status are Linux's")
def test_hostile_files_are_refused_within_bounded_memory(tmp_path):
    """2 KB files declaring gigabytes (stride-0 views) or deep trees: refused, under 1 GiB of headroom."""
    normal = tmp_path / "normal.pt"
    ObliqueTree(*dense(3)).save(normal)
    n20 = 2**20 - 1
    zeros = torch.zeros(1)
    files = {
        # depth 20, 1000 features: 4 GB of weights from a 4-byte storage
        "expanded20": write(tmp_path / "expanded20.pt", zeros.expand(n20, 1000), zeros.expand(n20),
                            zeros.expand(n20 + 1, 1), depth=20),
        # an ensemble of shape (1e5, 1e3) of depth-1 trees
        "ensemble": write(tmp_path / "ensemble.pt", zeros.expand(100_000, 1000, 1, 1),
                          zeros.expand(100_000, 1000, 1), zeros.expand(100_000, 1000, 2, 1), depth=1),
        # a small stride-0 view (within the element bound), still refused
        "small_view": write(tmp_path / "small_view.pt", zeros.expand(5000, 100, 1, 1), zeros.expand(5000, 100, 1),
                            zeros.expand(5000, 100, 2, 1), depth=1),
        # dense tensors of a depth-16 tree (to_text: 200,000 lines; the explainer never finishes)
        "dense16": write(tmp_path / "dense16.pt", *dense(16), depth=16),
        # a huge declared depth with tiny dense tensors
        "declared40": write(tmp_path / "declared40.pt", *dense(1), depth=40),
    }
    assert all(p.stat().st_size < 3000 for k, p in files.items() if k != "dense16")
    proc = subprocess.run([sys.executable, "-c", LOAD_UNDER_RLIMIT, str(normal), *map(str, files.values())],
                          capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, proc.stderr[-3000:]
    results = {k: json.loads(proc.stdout.splitlines()[-1])[str(p)] for k, p in files.items()}
    for key, message in results.items():
        assert message.startswith("ValueError: "), (key, message)
        assert files[key].name in message, (key, message)  # names the file
    # each names the field and the limit
    elements = f"{export.MAX_TREE_FILE_BYTES:,}"
    assert "tensor weight" in results["expanded20"] and elements in results["expanded20"]
    assert "tensor weight" in results["ensemble"] and elements in results["ensemble"]
    assert "broadcast view (stride 0)" in results["small_view"]
    assert "field 'depth' is 16" in results["dense16"] and "12 levels" in results["dense16"]
    assert "field 'depth' is 40" in results["declared40"] and "12 levels" in results["declared40"]


def test_the_load_depth_limit_is_the_clis_limit():
    from torchrl_trees.distillation import MAX_DEPTH

    assert export.MAX_LOAD_DEPTH == MAX_DEPTH == 12
    assert export.MAX_TREE_FILE_BYTES == 64 << 20


def test_deep_trees_are_refused_unless_allowed(tmp_path):
    path = write(tmp_path / "deep.pt", *dense(13), depth=13)
    with pytest.raises(ValueError, match=r"deep\.pt: field 'depth' is 13, deeper than the 12 levels") as err:
        ObliqueTree.load(path)
    assert "max_depth=" in str(err.value)
    assert ObliqueTree.load(path, max_depth=13).depth == 13  # a file one trusts
    # a stored depth that hides the tensors' depth is caught by the shapes, before any tree is built
    lying = write(tmp_path / "lying.pt", *dense(13), depth=3)
    with pytest.raises(ValueError, match=r"lying\.pt: tensor 'weight' of shape \(8191, 2\).*'depth' limit of 12"):
        ObliqueTree.load(lying)
    ok = tmp_path / "ok.pt"
    ObliqueTree(*dense(12)).save(ok)
    assert ObliqueTree.load(ok).depth == 12
    with pytest.raises(ValueError, match="max_depth must be a positive int"):
        ObliqueTree.load(ok, max_depth=0)


@pytest.mark.parametrize("field", ["depth", "kind"])
def test_fields_of_the_wrong_type_are_refused(tmp_path, field):
    path = write(tmp_path / "t.pt", *dense(2), depth=2)
    data = torch.load(path, weights_only=True)
    data[field] = torch.ones(2) if field == "kind" else "2"
    torch.save(data, path)
    with pytest.raises(ValueError, match=rf"t\.pt: field '{field}' is a"):
        ObliqueTree.load(path)


def test_element_ensemble_and_file_size_limits(tmp_path, monkeypatch):
    path = write(tmp_path / "ens.pt", *dense(2, ens=(70_000,)), depth=2)
    with pytest.raises(ValueError, match=r"ens\.pt: tensor 'weight' of shape \(70000, 3, 2\) holds an ensemble "
                                         r"of 70,000 trees, more than the 65,536"):
        ObliqueTree.load(path)
    path = write(tmp_path / "big.pt", *dense(3, dim=10), depth=3)
    monkeypatch.setattr(export, "MAX_LOAD_ELEMENTS", 50)
    with pytest.raises(ValueError, match=r"big\.pt: tensors 'weight', 'threshold' and 'leaf_value' hold 85 "
                                         "elements, more than the 50"):
        ObliqueTree.load(path)
    monkeypatch.setattr(export, "MAX_TREE_FILE_BYTES", 1000)
    with pytest.raises(ValueError, match=r"big\.pt' is [\d,]+ bytes, more than the 1,000 bytes"):
        ObliqueTree.load(path)


# --- 1b. the exports refuse trees nobody can read -------------------------------------------------

def test_exports_refuse_trees_with_too_many_visible_nodes():
    deep = ObliqueTree(*dense(13))
    for to_format in (deep.to_text, deep.to_python, deep.to_dot):
        with pytest.raises(ValueError, match=r"16,383 visible nodes .* more than the 8,191 .* shallower tree"):
            to_format()
    # what counts is what is shown: a deep tree with few real splits exports
    sparse = ObliqueTree(*dense(2)).with_depth(13)
    assert len(sparse.to_text().splitlines()) == 3 + 3 + 4  # splits, else lines, leaves
    full12 = ObliqueTree(*dense(12))
    assert len(visible_nodes(full12)) == MAX_EXPORT_NODES
    assert full12.to_python().count("return ") == 4096


def test_the_visible_node_count_matches_the_listing():
    g = torch.Generator().manual_seed(1)
    for seed in range(5):
        w, t, v = dense(6, dim=3, seed=seed)
        w[torch.rand(w.shape[0], generator=g) < 0.4] = 0
        tree = ObliqueTree(w, t, v)
        real, _, leaves = tree._reachable()
        assert len(visible_nodes(tree)) == int(real.sum() + leaves.sum())


# --- 2. NaN and infinity --------------------------------------------------------------------------

@pytest.mark.parametrize(("field", "value"), [("weight", math.nan), ("threshold", math.inf),
                                              ("leaf_value", -math.inf)])
def test_non_finite_files_are_refused_naming_the_tensor(tmp_path, field, value):
    tensors = dict(zip(("weight", "threshold", "leaf_value"), dense(2), strict=True))
    tensors[field].reshape(-1)[1] = value
    path = write(tmp_path / "nan.pt", tensors["weight"], tensors["threshold"], tensors["leaf_value"], depth=2)
    with pytest.raises(ValueError, match=rf"nan\.pt: tensor '{field}' holds 1 non-finite values \({value}"):
        ObliqueTree.load(path)
    tree = ObliqueTree(**tensors)
    with pytest.raises(ValueError, match=r"cannot save this tree to .*non-finite"):
        tree.save(tmp_path / "out.pt")
    for to_format in (tree.to_text, tree.to_python, tree.to_dot):
        with pytest.raises(ValueError, match=rf"the tree's {field} at (node|leaf) [0-9]+ is {value}; .* no rules"):
            to_format()


def compile_policy(source, name="policy"):
    namespace = {"__builtins__": {}}  # dependency-free: no builtins needed
    exec(compile(source, "<tree>", "exec"), namespace)
    return namespace[name]


@pytest.mark.parametrize("kind", ["classification", "regression"])
def test_generated_python_agrees_with_the_forward_pass(kind):
    """An independent check: the generated code, run on random inputs, against the module's forward pass."""
    g = torch.Generator().manual_seed(7)
    w, t, v = dense(5, dim=4, k=3, seed=7)
    w[torch.rand(w.shape, generator=g) < 0.3] = 0
    w[torch.rand(w.shape[0], generator=g) < 0.2] = 0  # pass-through nodes
    tree = ObliqueTree(w.double(), t.double(), v.double(), kind=kind, feature_names=[*HOSTILE_NAMES[1:], "d"])
    act = compile_policy(tree.to_python())
    x = torch.randn(500, 4, generator=g, dtype=torch.float64) * 2
    expected = tree.predict_action(x)
    checked = 0
    for i in range(500):
        if ref_leaf(tree.weight, tree.threshold, x[i])[1] < 1e-9:  # on a hyperplane: summation order decides
            continue
        got = act(x[i].tolist())
        assert got == (int(expected[i]) if kind == "classification" else expected[i].tolist())
        checked += 1
    assert checked > 450


# --- 3. names -------------------------------------------------------------------------------------

@pytest.mark.parametrize("bad", ["a\nroot: x <= 0", "tab\there", "nul\x00", "cr\r", "line\u2028sep",
                                 "rtl\u202eoverride", "lone\ud800surrogate"])
def test_names_with_control_characters_are_refused(bad):
    w, t, v = dense(1, dim=2, k=2)
    with pytest.raises(ValueError, match=r"feature_names\[1\] = .* holds the control character"):
        ObliqueTree(w, t, v, feature_names=["ok", bad])
    with pytest.raises(ValueError, match=r"action_names\[0\] = .* holds the control character"):
        ObliqueTree(w, t, v, action_names=[bad, "ok"])


def test_names_are_bounded_and_a_string_is_not_a_list_of_names(tmp_path):
    w, t, v = dense(1, dim=3, k=1)
    with pytest.raises(ValueError, match=r"feature_names\[0\] is 257 characters long, more than the 256"):
        ObliqueTree(w, t, v, feature_names=["x" * 257, "b", "c"])
    with pytest.raises(TypeError, match="sequence of names, not a single str"):
        ObliqueTree(w, t, v, feature_names="abc")
    path = write(tmp_path / "names.pt", w, t, v, depth=1, feature_names=["a", "b\nc", "d"])
    with pytest.raises(ValueError, match=r"names\.pt: inconsistent ObliqueTree file: feature_names\[1\]"):
        ObliqueTree.load(path)


def hostile_tree(kind="classification"):
    """A depth-2 tree whose names (set after construction, past its checks) try every trick."""
    w = torch.tensor([[1.0, -2.0, 0.0, 0.5], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, -1.0, 0.0]])
    tree = ObliqueTree(w, torch.tensor([0.5, -1.0, 2.0]), torch.arange(8.0).reshape(4, 2), kind=kind)
    tree.feature_names = tuple(HOSTILE_NAMES)
    tree.action_names = ("left\nelse:\n    action = 9", 'r"]); import os #')
    return tree


@pytest.mark.parametrize("kind", ["classification", "regression"])
def test_to_text_has_exactly_one_line_per_rule(kind):
    tree = hostile_tree(kind)
    lines = tree.to_text().splitlines()
    assert len(lines) == 3 + 3 + 4  # 3 splits, their 3 else lines, 4 leaves
    rule = re.compile(r"^(    )*(if .* <= -?[0-9.e+-]+:|if .* >= -?[0-9.e+-]+:|else:|action = .*)$")
    assert all(rule.match(line) for line in lines), lines
    assert sum(line.lstrip().startswith("if ") for line in lines) == 3
    assert sum(line.lstrip().startswith("action = ") for line in lines) == 4
    assert not any(line.lstrip().startswith("root:") for line in lines)
    assert repr(HOSTILE_NAMES[0]) in lines[0]  # the newline shows as \n


ALLOWED_NODES = (ast.Module, ast.FunctionDef, ast.arguments, ast.arg, ast.Expr, ast.Constant, ast.If,
                 ast.UnaryOp, ast.Not, ast.USub, ast.Compare, ast.Gt, ast.BinOp, ast.Add, ast.Mult,
                 ast.Subscript, ast.Name, ast.Load, ast.Return, ast.List)


@pytest.mark.parametrize("kind", ["classification", "regression"])
def test_to_python_holds_only_the_expected_statements(kind):
    tree = hostile_tree(kind)
    source = tree.to_python("act")
    module = ast.parse(source)
    assert len(module.body) == 1 and isinstance(module.body[0], ast.FunctionDef)
    func = module.body[0]
    assert func.name == "act" and [a.arg for a in func.args.args] == ["x"]
    for node in ast.walk(module):
        assert isinstance(node, ALLOWED_NODES), ast.dump(node)  # no Call, Import, Attribute, ...
        if isinstance(node, ast.Name):
            assert node.id == "x"
    doc = ast.get_docstring(func)
    for name in HOSTILE_NAMES:
        assert repr(name) in doc or name in doc  # shown as the rules show it
    statements = [n for n in ast.walk(func) if isinstance(n, ast.stmt)]
    assert sum(isinstance(n, ast.If) for n in statements) == 3
    assert sum(isinstance(n, ast.Return) for n in statements) == 4
    assert len(statements) == 1 + 1 + 3 + 4  # the def, its docstring, the ifs, the returns
    act = compile_policy(source, "act")
    x = torch.randn(200, 4, generator=torch.Generator().manual_seed(0))
    expected = tree.predict_action(x)
    for i in range(200):
        got = act(x[i].tolist())
        assert got == (int(expected[i]) if kind == "classification" else expected[i].tolist())


DOT_STRING = r'"(?:[^"\\\n]|\\.)*"'


def dot_unquote(s):
    return re.sub(r"\\(.)", lambda m: "\n" if m.group(1) == "n" else m.group(1), s[1:-1])


def test_to_dot_labels_are_quoted_and_the_graph_has_the_expected_shape():
    tree = hostile_tree()
    lines = tree.to_dot().splitlines()
    assert lines[0] == "digraph tree {" and lines[-1] == "}"
    node = re.compile(rf'^  n(\d+) \[label=({DOT_STRING})(, style="rounded,filled", fillcolor="#dde8f5")?\];$')
    edge = re.compile(r'^  n(\d+) -> n(\d+) \[label="(yes|no)"\];$')
    nodes, edges = {}, []
    for line in lines[2:-1]:
        if m := node.match(line):
            nodes[int(m.group(1))] = dot_unquote(m.group(2))
        else:
            m = edge.match(line)
            assert m, line
            edges.append((int(m.group(1)), int(m.group(2))))
    visible = visible_nodes(tree)
    assert sorted(nodes) == sorted(v.index for v in visible)
    assert sorted(edges) == sorted((v.parent, v.index) for v in visible if v.parent is not None)
    for v in visible:
        if not v.is_leaf:  # each label reads as the text rule, one line after the node number
            assert nodes[v.index] == f"#{v.index}\n{split_rule(tree, v.index)}"
            assert nodes[v.index].count("\n") == 1


def test_dot_escapes_every_non_printable_character():
    tree = hostile_tree()
    tree.feature_names = ("a\\b", "c\rd", "e\x00f", 'g"h')
    dot = tree.to_dot()
    assert "\r" not in dot and "\x00" not in dot
    assert re.search(rf"label={DOT_STRING}\];", dot.splitlines()[2])


@pytest.mark.parametrize(("to_format", "name"), [(to_python, "if"), (to_python, "a b"),
                                                 (to_dot, "node"), (to_dot, "Graph"), (to_dot, "grüne")])
def test_export_names_must_be_valid_identifiers(to_format, name):
    with pytest.raises(ValueError, match="identifier"):
        to_format(ObliqueTree(*dense(1)), name=name)


def test_plain_names_are_shown_as_they_are():
    tree = ObliqueTree(torch.tensor([[0.5, -2.0]]), torch.tensor([0.1]), torch.eye(2),
                       feature_names=["cart position", "größe"], action_names=["push <left>", "a|b"])
    assert tree.to_text() == ("if 0.25*cart position - größe <= 0.05:\n    action = 0 (push <left>)\n"
                              "else:\n    action = 1 (a|b)")
