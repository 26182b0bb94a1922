"""Reading a tree: its visible structure (real splits, reachable leaves), each rule worded once, and
the tree as if/else text, Graphviz DOT and a dependency-free Python function.

Pass-through nodes (``w = 0``) never appear: the child they send everything to takes their place.

Names are escaped in every format, whatever the tree was built from: in the rules (text, and the
DOT labels and explanations built from them) a name that is not plain printable text is shown as
its Python ``repr`` (``'a\\nb'``), so no name can start a line; DOT labels are quoted with ``\\`` and
``"`` escaped; the Python code takes its identifiers from nothing but ``x[j]`` and shows the names
only in its docstring, escaped as in a string literal. The exports refuse trees with NaN or
infinite values and trees with more than :data:`MAX_EXPORT_NODES` visible nodes.
"""

from __future__ import annotations

import keyword
import math
from dataclasses import dataclass

import torch

from torchrl_trees.modules.tree import ObliqueTree

__all__ = [
    "MAX_EXPORT_NODES", "VisibleNode", "leaf_label", "split_rule", "tree_to_dot", "tree_to_python",
    "tree_to_text", "visible_nodes",
]

MAX_EXPORT_NODES = 2**13 - 1
"""Most visible nodes (real splits plus reachable leaves) ``to_text``, ``to_python`` and ``to_dot``
export: those of a full depth-12 tree, the deepest distillation fits. A full depth-16 listing would
be 200,000 lines (and take seconds to minutes to write); for such a tree use a shallower one or its
tensors."""

_DOT_KEYWORDS = frozenset({"node", "edge", "graph", "digraph", "subgraph", "strict"})


def _single(tree: ObliqueTree, what: str) -> None:
    if not isinstance(tree, ObliqueTree):
        raise TypeError(f"{what} expects an ObliqueTree, got {type(tree).__name__}")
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
    for field, tensor, unit in (("weight", tree.weight, "node"), ("threshold", tree.threshold, "node"),
                                ("leaf_value", tree.leaf_value, "leaf")):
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
        >>> import torch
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
    """The rule of split ``node`` as :meth:`ObliqueTree.to_text` words it (``w·x <= t``, largest ``|w_i|`` = 1).

    Example:
        >>> import torch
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


def leaf_label(tree: ObliqueTree, leaf: int, precision: int = 4) -> str:
    """The action of leaf ``leaf`` as ``to_text`` words it (``action = 2 (accelerate right)``).

    Example:
        >>> import torch
        >>> tree = ObliqueTree(torch.ones(1, 1), torch.zeros(1), torch.tensor([[0.25], [1.5]]),
        ...                    kind="regression", action_names=["torque"])
        >>> leaf_label(tree, 1)
        'action = [1.5]  # torque'
    """
    _single(tree, "leaf_label")
    value = tree.leaf_value[leaf].detach().cpu()
    bad = next((v for v in value.tolist() if not math.isfinite(v)), None)
    if bad is not None:
        raise _non_finite("leaf_label", "leaf_value", f"leaf {leaf}", bad)
    fmt = _fmt(precision)
    if tree.kind == "classification":
        a = int(value.argmax())
        return f"action = {a}" + (f" ({_shown(tree.action_names[a])})" if tree.action_names else "")
    names = f"  # {', '.join(map(_shown, tree.action_names))}" if tree.action_names else ""
    return f"action = [{', '.join(fmt(v) for v in value.tolist())}]{names}"


def _quote(text: str) -> str:
    """A DOT quoted string showing ``text``: ``\\`` and ``"`` escaped, a newline as DOT's ``\\n`` line
    break, any other non-printable character as visible text (``\\x0d``)."""
    return '"' + _escape_chars(text, {"\\": "\\\\", '"': '\\"', "\n": "\\n"}, "\\\\") + '"'


def tree_to_dot(tree: ObliqueTree, precision: int = 4, name: str = "tree") -> str:
    """Graphviz DOT text of a single tree: one line per real split and per reachable leaf, one per edge.

    Splits are boxes labelled with their rule (as in :meth:`ObliqueTree.to_text`), leaves are
    rounded, filled boxes labelled with their action; the edge to the left child is labelled
    ``yes`` (the rule holds), the one to the right child ``no``. Render with Graphviz
    (``dot -Tpng tree.dot -o tree.png``) or any DOT viewer; nothing here needs Graphviz installed.

    Example:
        >>> import torch
        >>> tree = ObliqueTree(torch.tensor([[0.5, -2.0]]), torch.tensor([0.1]), torch.eye(2),
        ...                    feature_names=["position", "velocity"], action_names=["left", "right"])
        >>> print(tree.to_dot(), end="")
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
            label = f"leaf {v.leaf(tree.n_nodes)}\n{leaf_label(tree, v.leaf(tree.n_nodes), precision)}"
            lines.append(f'  n{v.index} [label={_quote(label)}, style="rounded,filled", fillcolor="#dde8f5"];')
        else:
            lines.append(f"  n{v.index} [label={_quote(f'#{v.index}' + chr(10) + split_rule(tree, v.index, precision))}];")
    for v in nodes:
        if v.parent is not None:
            lines.append(f'  n{v.parent} -> n{v.index} [label="{"yes" if v.branch == "left" else "no"}"];')
    lines.append("}")
    return "\n".join(lines) + "\n"


def tree_to_text(tree: ObliqueTree, precision: int = 4) -> str:
    """The implementation of :meth:`ObliqueTree.to_text`."""
    _exportable(tree, "to_text")
    _fmt(precision)
    lines = []
    for v in visible_nodes(tree):
        if v.branch == "right":
            lines.append("    " * (v.level - 1) + "else:")
        pad = "    " * v.level
        if v.is_leaf:
            lines.append(pad + leaf_label(tree, v.leaf(tree.n_nodes), precision))
        else:
            lines.append(f"{pad}if {split_rule(tree, v.index, precision)}:")
    return "\n".join(lines)


def tree_to_python(tree: ObliqueTree, name: str = "policy") -> str:
    """The implementation of :meth:`ObliqueTree.to_python`."""
    _exportable(tree, "to_python")
    if not isinstance(name, str) or not name.isidentifier() or keyword.iskeyword(name):
        raise ValueError(f"name must be a Python identifier (not a keyword), got {name!r}")
    weight = tree.weight.detach().cpu().double().tolist()
    threshold = tree.threshold.detach().cpu().double().tolist()
    leaves = tree.leaf_value.detach().cpu()
    names = tree.feature_names or tuple(f"x[{j}]" for j in range(tree.n_features))

    def projection(node: int) -> str:
        terms = [f"x[{j}]" if w == 1.0 else f"{w!r} * x[{j}]" for j, w in enumerate(weight[node]) if w != 0]
        return " + ".join(terms)

    def leaf(index: int) -> str:
        if tree.kind == "classification":
            return f"return {int(leaves[index].argmax())}"
        return f"return {[float(v) for v in leaves[index].double().tolist()]!r}"

    # names only appear in the docstring, escaped as in a string literal: none can close it or
    # break its line, and the docstring reads them as the rules show them
    shown = [_escape_chars(_shown(n), {"\\": "\\\\", '"': '\\"'}, "\\") for n in names]
    out = "an action index" if tree.kind == "classification" else f"a list of {tree.n_outputs} floats"
    lines = [
        f"def {name}(x):",
        f'    """Depth-{tree.depth} oblique decision tree (generated by torchrl_trees).',
        "",
        f"    x: a sequence of {tree.n_features} numbers ({', '.join(shown)}); returns {out}.",
        '    """',
    ]
    # Python's `if` goes right iff w·x > t, like the tensor forward pass (NaN goes left in both).
    for v in visible_nodes(tree):
        if v.branch == "right":
            lines.append("    " * v.level + "else:")
        pad = "    " * (v.level + 1)
        if v.is_leaf:
            lines.append(f"{pad}{leaf(v.leaf(tree.n_nodes))}")
        else:
            lines.append(f"{pad}if not ({projection(v.index)} > {threshold[v.index]!r}):")
    return "\n".join(lines) + "\n"
