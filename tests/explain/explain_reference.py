"""Slow, independent references for the explain tests: one observation, one tree, plain Python floats."""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import torch

from torchrl_trees.modules import ObliqueTree


def walk(weight, threshold, x) -> list[int]:
    """The nodes (split indices, then ``n + leaf``) one observation visits, right iff w·x > t."""
    weight = [[float(w) for w in row] for row in weight.tolist()]
    threshold = [float(t) for t in threshold.tolist()]
    x = [float(v) for v in x.tolist()]
    n = len(threshold)

    def go(node: int) -> list[int]:
        if node >= n:
            return [node]
        s = math.fsum(w * xi for w, xi in zip(weight[node], x, strict=True))
        return [node, *go(2 * node + (2 if s > threshold[node] else 1))]

    return go(0)


def action_of(tree: ObliqueTree, x, low=None, high=None):
    """The action the tree takes at ``x``: argmax index, or the leaf value clipped to ``[low, high]``."""
    leaf = walk(tree.weight, tree.threshold, x)[-1] - tree.n_nodes
    value = tree.leaf_value[leaf]
    if tree.kind == "classification":
        return int(value.argmax())
    return [min(max(float(v), lo), hi) for v, lo, hi in zip(value, low, high, strict=True)]


def write_run(directory: Path, env: str, tree: ObliqueTree, *, seed: int = 0, test_episodes: int = 4) -> Path:
    """A run directory as examples/iter.py leaves it (tree.pt, summary.json; the shipped oracle)."""
    directory.mkdir(parents=True, exist_ok=True)
    tree.save(directory / "tree.pt")
    summary = {"env": env, "sampler": "iter", "tree": "opct", "depth": tree.depth, "seed": seed,
               "test_episodes": test_episodes, "config": {"oracle": {"algorithm": "ppo", "path": None}}}
    (directory / "summary.json").write_text(json.dumps(summary))
    return directory


def mountaincar_tree() -> ObliqueTree:
    """A depth-1 tree that solves MountainCar: push in the direction of the velocity."""
    return ObliqueTree(torch.tensor([[0.0, 1.0]]), torch.tensor([0.0]), torch.eye(3)[[0, 2]],
                       feature_names=("position", "velocity"),
                       action_names=("accelerate left", "no acceleration", "accelerate right"))


def assert_inert_markdown(text: str, our_headings: re.Pattern) -> None:
    """Fail unless ``text`` (an ``explain.md``) holds nothing but its own markup: every heading one
    of ``our_headings``, its one code block closed only by its own fence, no raw ``<``, backtick or
    link outside code spans, and every table's rows split into the same number of cells."""
    lines, fence = text.splitlines(), None
    table: list[str] = []
    for line in [*lines, ""]:
        if fence is not None:  # inside the fenced code block: only its own fence closes it
            if line == fence:
                fence = None
            else:
                assert not re.fullmatch(r"`{3,}\s*", line), "the code block was closed from inside"
            continue
        if m := re.fullmatch(r"(`{3,})python", line):
            fence = m[1]
            continue
        if line.startswith("#"):
            assert our_headings.match(line), line
        outside = re.sub(r"(?<!`)(`+)(?!`).*?(?<!`)\1(?!`)", "", line)
        assert "<" not in outside and not re.search(r"(?<!\\)`", outside), line
        assert not re.search(r"(?<!\\)\[[^\]]*(?<!\\)\]\((?!\w+\.(png|dot)\))", outside), line
        if line.startswith("|"):
            table.append(line)
        elif table:  # GitHub splits cells at every unescaped |, also inside code spans
            assert len({len(re.findall(r"(?<!\\)(?:\\\\)*\|", row)) for row in table}) == 1, table
            table = []
    assert fence is None
