"""ObliqueTree.to_dot: one line per real split and reachable leaf, a digraph that is the tree."""

import re

import networkx as nx
import pytest
import torch

from torchrl_trees.modules import ObliqueTree

NODE = re.compile(r'^\s*(n\d+)\s*\[(.*)\];$')
EDGE = re.compile(r'^\s*(n\d+)\s*->\s*(n\d+)\s*\[label="(yes|no)"\];$')
ATTR = re.compile(r'(\w+)=("(?:[^"\\]|\\.)*"|[\w.#]+)')


def parse_dot(text: str) -> nx.DiGraph:
    """A strict little DOT reader for what to_dot writes: every statement must be a node, an edge
    or the default-node attributes, inside ``digraph name { ... }``."""
    lines = text.strip().splitlines()
    assert re.fullmatch(r"digraph \w+ \{", lines[0]) and lines[-1] == "}", text
    graph = nx.DiGraph()
    for line in lines[1:-1]:
        if line.strip().startswith("node ["):
            continue
        if m := EDGE.match(line):
            assert m[1] in graph and m[2] in graph, f"edge before its nodes: {line}"
            graph.add_edge(m[1], m[2], label=m[3])
        elif m := NODE.match(line):
            attrs = {k: v.strip('"') for k, v in ATTR.findall(m[2])}
            assert m[1] not in graph, f"node {m[1]} declared twice"
            graph.add_node(m[1], **attrs)
        else:
            pytest.fail(f"not a DOT node or edge statement: {line!r}")
    return graph


def reachable(tree: ObliqueTree) -> tuple[set[int], set[int]]:
    """Real splits and reachable leaves by an independent recursive walk (pass-through: 0 > t goes right)."""
    splits, leaves = set(), set()

    def go(node):
        if node >= tree.n_nodes:
            leaves.add(node - tree.n_nodes)
        elif not bool((tree.weight[node] != 0).any()):
            go(2 * node + (2 if 0 > float(tree.threshold[node]) else 1))
        else:
            splits.add(node)
            go(2 * node + 1)
            go(2 * node + 2)

    go(0)
    return splits, leaves


def trees():
    g = torch.Generator().manual_seed(0)
    full = ObliqueTree(torch.randn(7, 3, generator=g), torch.randn(7, generator=g), torch.randn(8, 2, generator=g),
                       feature_names=("a", "b", "c"), action_names=("left", "right"))
    holed_w = torch.randn(7, 2, generator=g)
    holed_w[[1, 5]] = 0  # node 1 is pass-through (left), node 5 too
    holed_t = torch.randn(7, generator=g)
    holed_t[[1, 5]] = 0
    holed = ObliqueTree(holed_w, holed_t, torch.randn(8, 1, generator=g), kind="regression")
    shallow = ObliqueTree(torch.tensor([[1.0, -2.0]]), torch.tensor([0.5]), torch.eye(2)).with_depth(3)
    return [full, holed, shallow]


@pytest.mark.parametrize("tree", trees())
def test_one_line_per_real_node_and_leaf_and_it_parses_as_the_tree(tree):
    dot = tree.to_dot()
    graph = parse_dot(dot)
    splits, leaves = reachable(tree)
    n = tree.n_nodes
    assert set(graph.nodes) == {f"n{k}" for k in splits} | {f"n{n + j}" for j in leaves}
    node_lines = [line for line in dot.splitlines() if NODE.match(line)]
    assert len(node_lines) == len(splits) + len(leaves)
    assert nx.is_arborescence(graph)
    assert [v for v in graph if graph.in_degree(v) == 0] == ["n0"]
    # every split has a yes (its rule holds: left subtree) and a no edge; leaves have none
    rules = [line.strip().removeprefix("if ").removesuffix(":") for line in tree.to_text().splitlines()
             if line.strip().startswith("if ")]
    for k in splits:
        assert sorted(d["label"] for _, _, d in graph.out_edges(f"n{k}", data=True)) == ["no", "yes"]
        assert graph.nodes[f"n{k}"]["label"].split("\\n")[1] in rules  # worded as to_text words it
    for j in leaves:
        assert graph.out_degree(f"n{n + j}") == 0
        assert "action = " in graph.nodes[f"n{n + j}"]["label"]


def test_yes_leads_to_the_left_subtree():
    tree = ObliqueTree(torch.tensor([[1.0]]), torch.tensor([0.0]), torch.eye(2), action_names=("L", "R"))
    graph = parse_dot(tree.to_dot())
    labels = {graph.nodes[b]["label"]: d["label"] for _, b, d in graph.out_edges("n0", data=True)}
    assert labels == {"leaf 0\\naction = 0 (L)": "yes", "leaf 1\\naction = 1 (R)": "no"}


def test_an_ensemble_is_refused():
    with pytest.raises(ValueError, match="single tree"):
        ObliqueTree(torch.randn(2, 1, 2), torch.randn(2, 1), torch.randn(2, 2, 1)).to_dot()
