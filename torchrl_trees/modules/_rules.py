"""Reading a tree: if/else rules as text, and the tree as a dependency-free Python function."""

from __future__ import annotations

from torchrl_trees.modules.tree import ObliqueTree

__all__ = ["tree_to_python", "tree_to_text"]


def _single(tree: ObliqueTree, what: str) -> None:
    if not isinstance(tree, ObliqueTree):
        raise TypeError(f"{what} expects an ObliqueTree, got {type(tree).__name__}")
    if len(tree.ensemble_shape):
        raise ValueError(f"{what} needs a single tree; this is an ensemble of shape "
                         f"{tuple(tree.ensemble_shape)}: select one member with tree[e]")


def _walk(tree: ObliqueTree):
    """Yield ``(kind, level, payload)`` in the order of an if/else listing of the reachable tree.

    kinds: ``"split"`` (payload: node index), ``"else"``, ``"leaf"`` (payload: leaf index).
    Constant nodes (zero weight) are skipped: only the child they send everything to is listed.
    """
    weight = tree.weight.detach().cpu().tolist()
    threshold = tree.threshold.detach().cpu().tolist()
    n = tree.n_nodes

    def visit(node: int, level: int):
        if node >= n:
            yield "leaf", level, node - n
            return
        if not any(weight[node]):
            # pass-through / constant node: right iff 0 > t
            yield from visit(2 * node + (2 if 0 > threshold[node] else 1), level)
            return
        yield "split", level, node
        yield from visit(2 * node + 1, level + 1)
        yield "else", level, node
        yield from visit(2 * node + 2, level + 1)

    yield from visit(0, 0)


def tree_to_text(tree: ObliqueTree, precision: int = 4) -> str:
    """The implementation of :meth:`ObliqueTree.to_text`."""
    _single(tree, "to_text")
    if not isinstance(precision, int) or precision < 1:
        raise ValueError(f"precision must be a positive int, got {precision!r}")
    names = tree.feature_names or tuple(f"x[{j}]" for j in range(tree.n_features))
    weight = tree.weight.detach().cpu().tolist()
    threshold = tree.threshold.detach().cpu().tolist()
    leaves = tree.leaf_value.detach().cpu()
    fmt = f"{{:.{precision}g}}"

    def hyperplane(node: int) -> str:
        # Divide by the largest |w| (a positive factor keeps the inequality): the dominant feature reads
        # with coefficient 1, and a one-feature split reads as a plain comparison of that feature.
        scale = max(abs(w) for w in weight[node])
        w_node = [w / scale for w in weight[node]]
        t_node = threshold[node] / scale
        used = [j for j, w in enumerate(w_node) if w != 0]
        if len(used) == 1 and w_node[used[0]] < 0:  # -x <= t  <=>  x >= -t
            return f"{names[used[0]]} >= {fmt.format(-t_node + 0.0)}"
        parts = []
        for j in used:
            w = w_node[j]
            mag = fmt.format(abs(w))
            term = names[j] if mag == "1" else f"{mag}*{names[j]}"
            if not parts:
                parts.append(f"-{term}" if w < 0 else term)
            else:
                parts.append(f"- {term}" if w < 0 else f"+ {term}")
        return f"{' '.join(parts)} <= {fmt.format(t_node + 0.0)}"

    def leaf(index: int) -> str:
        if tree.kind == "classification":
            a = int(leaves[index].argmax())
            return f"action = {a}" + (f" ({tree.action_names[a]})" if tree.action_names else "")
        values = ", ".join(fmt.format(v) for v in leaves[index].tolist())
        names_ = f"  # {', '.join(tree.action_names)}" if tree.action_names else ""
        return f"action = [{values}]{names_}"

    lines = []
    for kind, level, payload in _walk(tree):
        pad = "    " * level
        if kind == "split":
            lines.append(f"{pad}if {hyperplane(payload)}:")
        elif kind == "else":
            lines.append(f"{pad}else:")
        else:
            lines.append(f"{pad}{leaf(payload)}")
    return "\n".join(lines)


def tree_to_python(tree: ObliqueTree, name: str = "policy") -> str:
    """The implementation of :meth:`ObliqueTree.to_python`."""
    _single(tree, "to_python")
    if not name.isidentifier():
        raise ValueError(f"name must be a Python identifier, got {name!r}")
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

    # names only appear in the docstring: keep them from closing it or breaking lines
    shown = [n.replace("\\", "/").replace('"', "'").replace("\n", " ") for n in names]
    out = "an action index" if tree.kind == "classification" else f"a list of {tree.n_outputs} floats"
    lines = [
        f"def {name}(x):",
        f'    """Depth-{tree.depth} oblique decision tree (generated by torchrl_trees).',
        "",
        f"    x: a sequence of {tree.n_features} numbers ({', '.join(shown)}); returns {out}.",
        '    """',
    ]
    # Python's `if` goes right iff w·x > t, like the tensor forward pass (NaN goes left in both).
    for kind, level, payload in _walk(tree):
        pad = "    " * (level + 1)
        if kind == "split":
            lines.append(f"{pad}if not ({projection(payload)} > {threshold[payload]!r}):")
        elif kind == "else":
            lines.append(f"{pad}else:")
        else:
            lines.append(f"{pad}{leaf(payload)}")
    return "\n".join(lines) + "\n"
