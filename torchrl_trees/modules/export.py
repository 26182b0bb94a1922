"""Exporting a tree, as free functions in the style of scikit-learn's ``tree/_export.py``: its visible
structure (real splits, reachable leaves), each rule worded once, the tree as if/else text, Graphviz
DOT and a dependency-free Python function, and its file (:func:`save`, :func:`read_tree_file`).
``ObliqueTree``'s exports, ``save`` and ``load`` delegate here; this module reads a tree only through
its attributes and never imports :mod:`torchrl_trees.modules.tree`, which imports it.

Pass-through nodes (``w = 0``) never appear: the child they send everything to takes their place.
Names are escaped in every format, whatever the tree was built from: in the rules (text, and the
DOT labels and explanations built from them) a name that is not plain printable text is shown as
its Python ``repr`` (``'a\\nb'``), so no name can start a line; DOT labels are quoted with ``\\`` and
``"`` escaped; the Python code takes its identifiers from nothing but ``x[j]`` (and ``a0``, ``a1``, ...,
a linear leaf's outputs) and shows the names only in its docstring, escaped as in a string literal. The exports refuse trees with NaN or
infinite values and trees with more than :data:`MAX_EXPORT_NODES` visible nodes.

A tree file is untrusted input (it may come from anyone's run directory): :func:`read_tree_file`
bounds it before anything large is allocated (the limits are listed in :meth:`ObliqueTree.load`);
every refusal is a ``ValueError`` naming the file, the field and the limit.
"""

from __future__ import annotations

import keyword
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import torch

from torchrl_trees._io import MiB, atomic_write, safe_torch_load

if TYPE_CHECKING:
    from torchrl_trees.modules.tree import ObliqueTree

__all__ = [
    "FORMAT", "MAX_EXPORT_NODES", "MAX_LOAD_DEPTH", "MAX_LOAD_ELEMENTS", "MAX_LOAD_TREES", "MAX_TREE_FILE_BYTES",
    "VERSION", "VisibleNode", "leaf_label", "leaf_lines", "read_tree_file", "save", "split_rule", "to_dot", "to_python",
    "to_text", "visible_nodes",
]

MAX_EXPORT_NODES = 2**13 - 1
"""Most visible nodes (real splits plus reachable leaves) ``to_text``, ``to_python`` and ``to_dot``
export: those of a full depth-12 tree, the deepest distillation fits (a full depth-16 listing would
be 200,000 lines, and take seconds to minutes to write)."""

FORMAT = "torchrl_trees.ObliqueTree"
VERSION = 2
"""The newest file format version :func:`read_tree_file` reads. Version 1: ``weight``, ``threshold``,
``leaf_value`` and the names; version 2 adds the optional ``leaf_weight`` (linear leaves) and
``action_low`` / ``action_high`` (the output's clip). :func:`save` writes version 1 for a tree
without them, so that older releases still read every constant-leaf tree."""

MAX_LOAD_DEPTH = 12
"""Deepest tree :func:`read_tree_file` accepts by default: the deepest tree distillation fits
(:data:`torchrl_trees.distillation.MAX_DEPTH`); the exports and explanations touch each of the
``2**d - 1`` nodes. ``ObliqueTree.load(path, max_depth=...)`` raises it for a file one trusts."""

MAX_LOAD_ELEMENTS = 1 << 24
"""Most tensor elements (weight, threshold, leaf values and leaf weights together) a tree file may hold: 64 MiB of
float32, e.g. a depth-12 tree of 4,000 features or 500 depth-12 trees of 8 features."""

MAX_LOAD_TREES = 1 << 16
"""Most ensemble members a tree file may hold."""

MAX_TREE_FILE_BYTES = 64 * MiB
"""Largest tree file read (checked before reading, and against the archive's declared sizes)."""

_DOT_KEYWORDS = frozenset({"node", "edge", "graph", "digraph", "subgraph", "strict"})


def _tree(tree: ObliqueTree, what: str) -> None:
    """Refuse anything but a tree (duck-typed: its three tensors)."""
    if not all(isinstance(getattr(tree, key, None), torch.Tensor) for key in ("weight", "threshold", "leaf_value")):
        raise TypeError(f"{what} expects an ObliqueTree, got {type(tree).__name__}")


def _single(tree: ObliqueTree, what: str) -> None:
    _tree(tree, what)
    if len(tree.ensemble_shape):
        raise ValueError(f"{what} needs a single tree; this is an ensemble of shape "
                         f"{tuple(tree.ensemble_shape)}: select one member with tree[e]")


def _non_finite(what: str, field: str, where: str, value: float) -> ValueError:
    return ValueError(f"{what}: the tree's {field} at {where} is {value}; a tree with NaN or infinite "
                      "weights, thresholds or leaf values has no rules to export (refit it, or fix its "
                      "tensors)")


def _exportable(tree: ObliqueTree, what: str) -> None:
    """A single tree with finite values and at most :data:`MAX_EXPORT_NODES` visible nodes."""
    _single(tree, what)
    tensors = [("weight", tree.weight, "node"), ("threshold", tree.threshold, "node"),
               ("leaf_value", tree.leaf_value, "leaf")]
    if _leaf_weight(tree) is not None:
        tensors.append(("leaf_weight", tree.leaf_weight, "leaf"))
    for field, tensor, unit in tensors:
        bad = ~torch.isfinite(tensor.detach())
        if bool(bad.any()):
            row = int(bad.reshape(tensor.shape[0], -1).any(-1).to(torch.uint8).argmax())
            value = next(v for v in torch.as_tensor(tensor[row]).reshape(-1).tolist() if not math.isfinite(v))
            raise _non_finite(what, field, f"{unit} {row}", value)
    real, _, leaves = tree._reachable()
    visible = int(real.sum()) + int(leaves.sum())
    if visible > MAX_EXPORT_NODES:
        raise ValueError(f"{what}: this depth-{tree.depth} tree has {visible:,} visible nodes (real splits and "
                         f"reachable leaves), more than the {MAX_EXPORT_NODES:,} (a full depth-12 tree) an "
                         "export may hold, as no one could read it: export a shallower tree, or use its "
                         "tensors (tree.weight, tree.threshold, tree.leaf_value) directly")


def _leaf_weight(tree: ObliqueTree) -> torch.Tensor | None:
    """The tree's linear-leaf weights ``[*E, L, K, D]``, or ``None`` (constant leaves)."""
    return getattr(tree, "leaf_weight", None)


def _bounds(tree: ObliqueTree) -> tuple[tuple[float, ...], tuple[float, ...]] | None:
    """The tree's output clip ``(low, high)``, or ``None``."""
    low, high = getattr(tree, "action_low", None), getattr(tree, "action_high", None)
    return None if low is None or high is None else (tuple(low), tuple(high))


def _clipped(value: torch.Tensor, bounds) -> torch.Tensor:
    """``value [..., K]`` clipped to ``bounds`` in its own dtype, as the tree's forward pass clips it."""
    if bounds is None:
        return value
    low, high = (torch.tensor(b, dtype=value.dtype) for b in bounds)
    return torch.clamp(value, low, high)


def _shown(name: str) -> str:
    """A name as the rules show it: itself if plain printable text, else its ``repr`` (one line, visible escapes)."""
    return name if name and name.isprintable() else repr(name)


def _escape_chars(text: str, specials: dict[str, str], other: str) -> str:
    """``text`` with each special character replaced and every other non-printable one as ``other + escape``."""
    out = []
    for c in text:
        if c in specials:
            out.append(specials[c])
        elif not c.isprintable():
            out.append(other + c.encode("unicode_escape").decode("ascii")[1:])
        else:
            out.append(c)
    return "".join(out)


@dataclass(frozen=True)
class VisibleNode:
    """One real split or reachable leaf of a tree, as it appears in the rules.

    Attributes:
        index: ``k`` for split node ``k`` (``0 .. 2**d - 2``), ``2**d - 1 + j`` for leaf ``j`` (the
            node numbering of a complete tree in which the leaves follow the split nodes).
        is_leaf: whether this is a leaf.
        parent: index of the visible split above it (``None`` for the top).
        branch: ``"left"`` (the parent's rule holds, ``w·x <= t``) or ``"right"``; ``None`` at the top.
        level: depth among visible nodes (0 for the top).
    """

    index: int
    is_leaf: bool
    parent: int | None
    branch: str | None
    level: int

    def leaf(self, n_nodes: int) -> int:
        """The leaf number ``j`` of a leaf (``index - n_nodes``)."""
        return self.index - n_nodes


def visible_nodes(tree: ObliqueTree) -> list[VisibleNode]:
    """The real splits and reachable leaves of a single tree, in if/else (pre-order) order.

    A constant node (``w = 0``) sends everything to one child (right iff ``0 > t``); it is not
    listed, and that child takes its place.

    Example:
        >>> from torchrl_trees.modules import ObliqueTree
        >>> tree = ObliqueTree(torch.tensor([[1.0], [0.0], [2.0]]), torch.zeros(3), torch.randn(4, 1))
        >>> [(v.index, v.is_leaf, v.parent, v.branch) for v in visible_nodes(tree)]
        [(0, False, None, None), (3, True, 0, 'left'), (2, False, 0, 'right'), (5, True, 2, 'left'), (6, True, 2, 'right')]
    """
    _single(tree, "visible_nodes")
    weight = tree.weight.detach().cpu().tolist()
    threshold = tree.threshold.detach().cpu().tolist()
    n = tree.n_nodes
    out: list[VisibleNode] = []

    def visit(node: int, parent: int | None, branch: str | None, level: int) -> None:
        if node >= n:
            out.append(VisibleNode(node, True, parent, branch, level))
            return
        if not any(weight[node]):
            visit(2 * node + (2 if 0 > threshold[node] else 1), parent, branch, level)
            return
        out.append(VisibleNode(node, False, parent, branch, level))
        visit(2 * node + 1, node, "left", level + 1)
        visit(2 * node + 2, node, "right", level + 1)

    visit(0, None, None, 0)
    return out


def _fmt(precision: int):
    if not isinstance(precision, int) or isinstance(precision, bool) or precision < 1:
        raise ValueError(f"precision must be a positive int (significant digits), got {precision!r}")
    return f"{{:.{precision}g}}".format


def split_rule(tree: ObliqueTree, node: int, precision: int = 4) -> str:
    """The rule of split ``node`` as :func:`to_text` words it (``w·x <= t``, largest ``|w_i|`` = 1).

    Example:
        >>> from torchrl_trees.modules import ObliqueTree
        >>> tree = ObliqueTree(torch.tensor([[0.5, -2.0]]), torch.tensor([0.1]), torch.eye(2),
        ...                    feature_names=["position", "velocity"])
        >>> split_rule(tree, 0)
        '0.25*position - velocity <= 0.05'
    """
    _single(tree, "split_rule")
    names = tuple(map(_shown, tree.feature_names or ())) or tuple(f"x[{j}]" for j in range(tree.n_features))
    weight = tree.weight[node].detach().cpu().tolist()
    threshold = float(tree.threshold[node])
    for field, value in (*(("weight", w) for w in weight), ("threshold", threshold)):
        if not math.isfinite(value):
            raise _non_finite("split_rule", field, f"node {node}", value)
    scale = max(abs(w) for w in weight)
    if scale == 0:
        raise ValueError(f"node {node} is a pass-through node (w = 0); it has no rule")
    fmt = _fmt(precision)
    w_node = [w / scale for w in weight]
    t_node = threshold / scale
    used = [j for j, w in enumerate(w_node) if w != 0]
    if len(used) == 1 and w_node[used[0]] < 0:  # -x <= t  <=>  x >= -t
        return f"{names[used[0]]} >= {fmt(-t_node + 0.0)}"
    parts = []
    for j in used:
        mag = fmt(abs(w_node[j]))
        term = names[j] if mag == "1" else f"{mag}*{names[j]}"
        sign = "-" if w_node[j] < 0 else "+"
        parts.append((f"-{term}" if sign == "-" else term) if not parts else f"{sign} {term}")
    return f"{' '.join(parts)} <= {fmt(t_node + 0.0)}"


def _linear_expression(weights: list[float], bias: float, names, fmt) -> str:
    """``0.31*x - 1.2*theta_dot + 0.05``: the non-zero terms in feature order, then the bias."""
    parts = []
    for j, w in enumerate(weights):
        if w == 0:
            continue
        mag = fmt(abs(w))
        term = names[j] if mag == "1" else f"{mag}*{names[j]}"
        parts.append((f"-{term}" if w < 0 else term) if not parts else f"{'-' if w < 0 else '+'} {term}")
    if not parts:
        return fmt(bias + 0.0)
    if bias != 0:
        parts.append(f"{'-' if bias < 0 else '+'} {fmt(abs(bias))}")
    return " ".join(parts)


def _clip_expression(expression: str, low: float, high: float, fmt) -> str:
    """``clip(e, low, high)``, ``max(e, low)`` or ``min(e, high)`` as the finite bounds ask."""
    if math.isfinite(low) and math.isfinite(high):
        return f"clip({expression}, {fmt(low + 0.0)}, {fmt(high + 0.0)})"
    if math.isfinite(low):
        return f"max({expression}, {fmt(low + 0.0)})"
    if math.isfinite(high):
        return f"min({expression}, {fmt(high + 0.0)})"
    return expression


def leaf_lines(tree: ObliqueTree, leaf: int, precision: int = 4) -> list[str]:
    """The action of leaf ``leaf`` as the lines :func:`to_text` shows: one line, or for linear
    leaves one rule per action dimension, ``name = clip(w·x + b, low, high)`` with only the
    non-zero terms (no ``clip`` without bounds; a dimension without terms shows its clipped value).

    Example:
        >>> from torchrl_trees.modules import ObliqueTree
        >>> tree = ObliqueTree(torch.ones(1, 2), torch.zeros(1), torch.tensor([[0.05], [1.0]]),
        ...                    kind="regression", leaf_weight=torch.tensor([[[0.31, -1.2]], [[0.0, 0.0]]]),
        ...                    feature_names=["x", "theta_dot"], action_names=["force"],
        ...                    action_low=[-3.0], action_high=[3.0])
        >>> leaf_lines(tree, 0), leaf_lines(tree, 1)
        (['force = clip(0.31*x - 1.2*theta_dot + 0.05, -3, 3)'], ['force = 1'])
    """
    _single(tree, "leaf_label")
    value = tree.leaf_value[leaf].detach().cpu()
    bad = next((v for v in value.tolist() if not math.isfinite(v)), None)
    if bad is not None:
        raise _non_finite("leaf_label", "leaf_value", f"leaf {leaf}", bad)
    fmt = _fmt(precision)
    if tree.kind == "classification":
        a = int(value.argmax())
        return [f"action = {a}" + (f" ({_shown(tree.action_names[a])})" if tree.action_names else "")]
    bounds = _bounds(tree)
    slope = _leaf_weight(tree)
    if slope is None:
        names = f"  # {', '.join(map(_shown, tree.action_names))}" if tree.action_names else ""
        return [f"action = [{', '.join(fmt(v) for v in _clipped(value, bounds).tolist())}]{names}"]
    weights = slope[leaf].detach().cpu()
    bad = next((v for v in weights.reshape(-1).tolist() if not math.isfinite(v)), None)
    if bad is not None:
        raise _non_finite("leaf_label", "leaf_weight", f"leaf {leaf}", bad)
    features = tuple(map(_shown, tree.feature_names or ())) or tuple(f"x[{j}]" for j in range(tree.n_features))
    k = tree.n_outputs
    outputs = (tuple(map(_shown, tree.action_names)) if tree.action_names
               else ("action",) if k == 1 else tuple(f"action[{i}]" for i in range(k)))
    constant = _clipped(value, bounds).tolist()
    lines = []
    for i in range(k):
        row = weights[i].tolist()
        if not any(row):
            lines.append(f"{outputs[i]} = {fmt(constant[i] + 0.0)}")
            continue
        expression = _linear_expression(row, float(value[i]), features, fmt)
        if bounds is not None:
            expression = _clip_expression(expression, bounds[0][i], bounds[1][i], fmt)
        lines.append(f"{outputs[i]} = {expression}")
    return lines


def leaf_label(tree: ObliqueTree, leaf: int, precision: int = 4) -> str:
    """The action of leaf ``leaf`` as :func:`to_text` words it (``action = 2 (accelerate right)``),
    on one line: a linear leaf's rules (:func:`leaf_lines`) are joined by ``"; "``.

    Example:
        >>> from torchrl_trees.modules import ObliqueTree
        >>> tree = ObliqueTree(torch.ones(1, 1), torch.zeros(1), torch.tensor([[0.25], [1.5]]),
        ...                    kind="regression", action_names=["torque"])
        >>> leaf_label(tree, 1)
        'action = [1.5]  # torque'
    """
    return "; ".join(leaf_lines(tree, leaf, precision))


def _quote(text: str) -> str:
    """A DOT quoted string showing ``text``: ``\\`` and ``"`` escaped, a newline as DOT's ``\\n`` line
    break, any other non-printable character as visible text (``\\x0d``)."""
    return '"' + _escape_chars(text, {"\\": "\\\\", '"': '\\"', "\n": "\\n"}, "\\\\") + '"'


def to_dot(tree: ObliqueTree, precision: int = 4, name: str = "tree") -> str:
    """Graphviz DOT text of a single tree: one line per real split and per reachable leaf, one per edge.

    Splits are boxes labelled with their rule (as in :func:`to_text`), leaves are rounded, filled
    boxes labelled with their action; the edge to the left child is labelled ``yes`` (the rule
    holds), the one to the right child ``no``. ``name`` is the graph id. Render with Graphviz
    (``dot -Tpng tree.dot -o tree.png``) or any DOT viewer; nothing here needs Graphviz installed.

    Example:
        >>> from torchrl_trees.modules import ObliqueTree
        >>> tree = ObliqueTree(torch.tensor([[0.5, -2.0]]), torch.tensor([0.1]), torch.eye(2),
        ...                    feature_names=["position", "velocity"], action_names=["left", "right"])
        >>> print(to_dot(tree), end="")
        digraph tree {
          node [shape=box, fontname="Helvetica", fontsize=10];
          n0 [label="#0\\n0.25*position - velocity <= 0.05"];
          n1 [label="leaf 0\\naction = 0 (left)", style="rounded,filled", fillcolor="#dde8f5"];
          n2 [label="leaf 1\\naction = 1 (right)", style="rounded,filled", fillcolor="#dde8f5"];
          n0 -> n1 [label="yes"];
          n0 -> n2 [label="no"];
        }
    """
    _exportable(tree, "to_dot")
    if not isinstance(name, str) or not name.isascii() or not name.isidentifier() or name.lower() in _DOT_KEYWORDS:
        raise ValueError(f"name must be an ASCII identifier other than a DOT keyword (a DOT graph id), got {name!r}")
    nodes = visible_nodes(tree)
    lines = [f"digraph {name} {{", '  node [shape=box, fontname="Helvetica", fontsize=10];']
    for v in nodes:
        if v.is_leaf:
            label = f"leaf {v.leaf(tree.n_nodes)}\n" + "\n".join(leaf_lines(tree, v.leaf(tree.n_nodes), precision))
            lines.append(f'  n{v.index} [label={_quote(label)}, style="rounded,filled", fillcolor="#dde8f5"];')
        else:
            lines.append(f"  n{v.index} [label={_quote(f'#{v.index}' + chr(10) + split_rule(tree, v.index, precision))}];")
    for v in nodes:
        if v.parent is not None:
            lines.append(f'  n{v.parent} -> n{v.index} [label="{"yes" if v.branch == "left" else "no"}"];')
    lines.append("}")
    return "\n".join(lines) + "\n"


def _if_else(tree: ObliqueTree, indent: int, leaf, condition) -> list[str]:
    """The visible nodes as if/else lines, ``indent`` levels in: the lines ``leaf(j)`` for leaf ``j``,
    ``if condition(k):`` for split ``k`` (its left branch), then ``else:`` (its right branch)."""
    lines = []
    for v in visible_nodes(tree):
        if v.branch == "right":
            lines.append("    " * (indent + v.level - 1) + "else:")
        pad = "    " * (indent + v.level)
        if v.is_leaf:
            lines += [pad + line for line in leaf(v.leaf(tree.n_nodes))]
        else:
            lines.append(f"{pad}if {condition(v.index)}:")
    return lines


def to_text(tree: ObliqueTree, precision: int = 4) -> str:
    """Indented if/else rules of a single tree: see :meth:`ObliqueTree.to_text`."""
    _exportable(tree, "to_text")
    _fmt(precision)
    return "\n".join(_if_else(tree, 0, lambda j: leaf_lines(tree, j, precision),
                              lambda k: split_rule(tree, k, precision)))


def to_python(tree: ObliqueTree, name: str = "policy") -> str:
    """Source of a dependency-free function ``name(x) -> action``: see :meth:`ObliqueTree.to_python`."""
    _exportable(tree, "to_python")
    if not isinstance(name, str) or not name.isidentifier() or keyword.iskeyword(name):
        raise ValueError(f"name must be a Python identifier (not a keyword), got {name!r}")
    weight = tree.weight.detach().cpu().double().tolist()
    threshold = tree.threshold.detach().cpu().double().tolist()
    leaves = tree.leaf_value.detach().cpu()
    names = tree.feature_names or tuple(f"x[{j}]" for j in range(tree.n_features))
    bounds = _bounds(tree)
    clipped = _clipped(leaves, bounds).double().tolist()  # constant outputs, as the forward pass has them
    slope = None if _leaf_weight(tree) is None else tree.leaf_weight.detach().cpu().double().tolist()

    def projection(node: int) -> str:
        terms = [f"x[{j}]" if w == 1.0 else f"{w!r} * x[{j}]" for j, w in enumerate(weight[node]) if w != 0]
        return " + ".join(terms)

    def linear(index: int) -> list[str]:
        """``a<i> = b + w·x``, clipped by conditional expressions (no builtins), per output."""
        lines = []
        for i, row in enumerate(slope[index]):
            if not any(row):
                lines.append(f"a{i} = {clipped[index][i]!r}")
                continue
            terms = [f"x[{j}]" if w == 1.0 else f"{w!r} * x[{j}]" for j, w in enumerate(row) if w != 0]
            lines.append(f"a{i} = {' + '.join([repr(float(leaves[index][i])), *terms])}")
            if bounds is not None:  # as torch.clamp, at the bounds in the tree's dtype; NaN stays NaN
                low, high = (float(torch.tensor(b[i], dtype=leaves.dtype)) for b in bounds)
                if math.isfinite(low) and math.isfinite(high):
                    lines.append(f"a{i} = {low!r} if a{i} < {low!r} else {high!r} if a{i} > {high!r} else a{i}")
                elif math.isfinite(low):
                    lines.append(f"a{i} = {low!r} if a{i} < {low!r} else a{i}")
                elif math.isfinite(high):
                    lines.append(f"a{i} = {high!r} if a{i} > {high!r} else a{i}")
        return [*lines, f"return [{', '.join(f'a{i}' for i in range(tree.n_outputs))}]"]

    def leaf(index: int) -> list[str]:
        if tree.kind == "classification":
            return [f"return {int(leaves[index].argmax())}"]
        if slope is not None:
            return linear(index)
        return [f"return {[float(v) for v in clipped[index]]!r}"]

    # names only appear in the docstring, escaped as in a string literal: none can close it or
    # break its line, and the docstring reads them as the rules show them
    shown = [_escape_chars(_shown(n), {"\\": "\\\\", '"': '\\"'}, "\\") for n in names]
    floats = "1 float" if tree.n_outputs == 1 else f"{tree.n_outputs} floats"
    out = "an action index" if tree.kind == "classification" else f"a list of {floats}"
    leaves_kind = " with linear leaves" if slope is not None else ""
    lines = [
        f"def {name}(x):",
        f'    """Depth-{tree.depth} oblique decision tree{leaves_kind} (generated by torchrl_trees).',
        "",
        f"    x: a sequence of {tree.n_features} numbers ({', '.join(shown)}); returns {out}.",
        '    """',
    ]
    # Python's `if` goes right iff w·x > t, like the tensor forward pass (NaN goes left in both).
    lines += _if_else(tree, 1, leaf, lambda k: f"not ({projection(k)} > {threshold[k]!r})")
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------------------------------- files
def _check_finite(tensors: dict, what: str) -> None:
    """Refuse NaN or infinite weights, thresholds or leaf values, naming the tensor and one position."""
    for key in ("weight", "threshold", "leaf_value", "leaf_weight"):
        if tensors.get(key) is None:
            continue
        t = tensors[key].detach()
        bad = ~torch.isfinite(t)
        if bool(bad.any()):
            first = int(bad.reshape(-1).to(torch.uint8).argmax())  # no index list of every bad element
            pos = tuple(int(i) for i in torch.unravel_index(torch.tensor(first), t.shape))
            raise ValueError(f"{what}: tensor {key!r} holds {int(bad.sum()):,} non-finite values "
                             f"({float(t[pos])} at index {pos}); a tree's weights, thresholds and "
                             "leaf values must all be finite")


def save(tree: ObliqueTree, path: str | os.PathLike) -> None:
    """Write ``tree`` to ``path`` atomically: see :meth:`ObliqueTree.save`.

    A tree holding NaN or infinite values is refused (:func:`read_tree_file` would refuse the file).
    """
    _tree(tree, "save")
    path = Path(path)
    slope, bounds = _leaf_weight(tree), _bounds(tree)
    payload = {
        "format": FORMAT,
        "version": 1 if slope is None and bounds is None else VERSION,  # see VERSION
        "kind": tree.kind,
        "depth": tree.depth,
        "feature_names": list(tree.feature_names) if tree.feature_names is not None else None,
        "action_names": list(tree.action_names) if tree.action_names is not None else None,
        "weight": tree.weight.detach().cpu().clone(),
        "threshold": tree.threshold.detach().cpu().clone(),
        "leaf_value": tree.leaf_value.detach().cpu().clone(),
    }
    if slope is not None:
        payload["leaf_weight"] = slope.detach().cpu().clone()
    if bounds is not None:
        payload["action_low"], payload["action_high"] = list(bounds[0]), list(bounds[1])
    _check_finite(payload, f"cannot save this tree to {path}")
    atomic_write(path, lambda f: torch.save(payload, f))


def _names(value, what: str, path) -> list[str] | None:
    if value is None:
        return None
    if not isinstance(value, list | tuple) or not all(isinstance(v, str) for v in value):
        raise ValueError(f"{path}: inconsistent ObliqueTree file: '{what}' must be a list of strings or None, "
                         f"got {type(value).__name__}")
    return list(value)


def _action_bound(value, what: str, path) -> list[float] | None:
    if value is None:
        return None
    if (not isinstance(value, list | tuple) or len(value) > MAX_LOAD_ELEMENTS
            or not all(isinstance(v, int | float) and not isinstance(v, bool) for v in value)):
        raise ValueError(f"{path}: inconsistent ObliqueTree file: '{what}' must be a list of numbers or None, "
                         f"got {type(value).__name__}")
    return [float(v) for v in value]


def _check_bounds(payload: dict, path: Path, max_depth: int) -> None:
    """The stored depth and the tensors' shapes, within the limits, before any tree is built."""
    depth = payload["depth"]
    if not isinstance(depth, int) or isinstance(depth, bool):
        raise ValueError(f"{path}: field 'depth' is a {type(depth).__name__}, not an int; the file is damaged")
    if depth > max_depth:
        raise ValueError(f"{path}: field 'depth' is {depth}, deeper than the {max_depth} levels a loaded tree "
                         f"may have (a depth-d tree has 2**d - 1 nodes); use a shallower tree, or pass "
                         "max_depth=... to ObliqueTree.load if you trust this file")
    weight, threshold, leaf_value = payload["weight"], payload["threshold"], payload["leaf_value"]
    if weight.ndim < 2 or leaf_value.ndim < 2:
        return  # ObliqueTree's own shape checks word this
    n_nodes, n_leaves = weight.shape[-2], leaf_value.shape[-2]
    if max(n_nodes, n_leaves - 1).bit_length() > max_depth:
        raise ValueError(f"{path}: tensor 'weight' of shape {tuple(weight.shape)} and 'leaf_value' of shape "
                         f"{tuple(leaf_value.shape)} hold {n_nodes:,} nodes and {n_leaves:,} leaves, a tree "
                         f"deeper than the field 'depth' limit of {max_depth} levels ({2**max_depth - 1:,} "
                         "nodes); pass max_depth=... to ObliqueTree.load if you trust this file")
    members = math.prod(weight.shape[:-2])
    if members > MAX_LOAD_TREES:
        raise ValueError(f"{path}: tensor 'weight' of shape {tuple(weight.shape)} holds an ensemble of "
                         f"{members:,} trees, more than the {MAX_LOAD_TREES:,} a tree file may hold")
    slope = payload.get("leaf_weight")
    total = weight.numel() + threshold.numel() + leaf_value.numel() + (0 if slope is None else slope.numel())
    if total > MAX_LOAD_ELEMENTS:
        names = "'weight', 'threshold' and 'leaf_value'" if slope is None else \
            "'weight', 'threshold', 'leaf_value' and 'leaf_weight'"
        raise ValueError(f"{path}: tensors {names} hold {total:,} elements, more than the "
                         f"{MAX_LOAD_ELEMENTS:,} a tree file may hold")


def read_tree_file(path: str | os.PathLike, map_location: str | torch.device = "cpu",
                   max_depth: int | None = None) -> dict:
    """The checked contents of a file :func:`save` wrote, for :meth:`ObliqueTree.load`.

    Returns the constructor's arguments (``weight``, ``threshold``, ``leaf_value``, ``kind``,
    ``feature_names``, ``action_names``; from a version-2 file also ``leaf_weight``, ``action_low``
    and ``action_high`` where the tree has them) and the stored ``depth``, which the tree built from them
    must have. ``max_depth`` defaults to :data:`MAX_LOAD_DEPTH`; the other limits are listed in
    :meth:`ObliqueTree.load`.

    Example:
        >>> import tempfile, os
        >>> from torchrl_trees.modules import ObliqueTree
        >>> path = os.path.join(tempfile.mkdtemp(), "tree.pt")
        >>> save(ObliqueTree(torch.randn(3, 2), torch.randn(3), torch.randn(4, 1)), path)
        >>> sorted(read_tree_file(path)), read_tree_file(path)["depth"]
        (['action_names', 'depth', 'feature_names', 'kind', 'leaf_value', 'threshold', 'weight'], 2)
    """
    path = Path(path)
    if max_depth is None:
        max_depth = MAX_LOAD_DEPTH
    if not isinstance(max_depth, int) or isinstance(max_depth, bool) or max_depth < 1:
        raise ValueError(f"max_depth must be a positive int, got {max_depth!r}")
    if not path.is_file():
        raise FileNotFoundError(f"no tree file at {path}")
    payload = safe_torch_load(path, what="ObliqueTree file", map_location=map_location,
                              max_bytes=MAX_TREE_FILE_BYTES)
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise ValueError(f"{path} is a torch file but not an ObliqueTree file (no format={FORMAT!r} "
                         "marker); was it written by ObliqueTree.save?")
    version = payload.get("version")
    if not isinstance(version, int) or version > VERSION:
        raise ValueError(f"{path} has ObliqueTree format version {version!r}; this library reads "
                         f"versions <= {VERSION}. Upgrade torchrl-trees.")
    missing = [k for k in ("kind", "depth", "weight", "threshold", "leaf_value") if k not in payload]
    if missing:
        raise ValueError(f"{path}: ObliqueTree file lacks {missing}; the file is damaged")
    newer = [k for k in ("leaf_weight", "action_low", "action_high") if payload.get(k) is not None]
    if newer and version < 2:
        raise ValueError(f"{path}: an ObliqueTree file of version {version} holds {newer}, which only "
                         "version 2 files have; the file is damaged")
    for key in ("weight", "threshold", "leaf_value", *(["leaf_weight"] if "leaf_weight" in newer else [])):
        if not isinstance(payload[key], torch.Tensor):
            raise ValueError(f"{path}: '{key}' is a {type(payload[key]).__name__}, not a tensor")
    if not isinstance(payload["kind"], str):
        raise ValueError(f"{path}: field 'kind' is a {type(payload['kind']).__name__}, not a string")
    _check_bounds(payload, path, max_depth)
    _check_finite(payload, str(path))
    out = {**{k: payload[k] for k in ("weight", "threshold", "leaf_value", "kind", "depth")},
           **{k: _names(payload.get(k), k, path) for k in ("feature_names", "action_names")}}
    if "leaf_weight" in newer:
        out["leaf_weight"] = payload["leaf_weight"]
    for key in ("action_low", "action_high"):
        if key in newer:
            out[key] = _action_bound(payload[key], key, path)
    return out
