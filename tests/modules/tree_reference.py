"""Independent, slow reference for tree routing: walk one observation down one tree in Python floats."""

from __future__ import annotations

import math


def ref_leaf(weight, threshold, x) -> tuple[int, float]:
    """Leaf index of ``x`` in one tree (right iff w·x > t, breadth-first), and the smallest
    |w·x - t| met on the way at a real (non-zero-weight) split. Exact sums (math.fsum, float64)."""
    weight, threshold, x = (v.tolist() if hasattr(v, "tolist") else v for v in (weight, threshold, x))
    weight = [[float(w) for w in row] for row in weight]
    threshold = [float(t) for t in threshold]
    x = [float(v) for v in x]
    n = len(threshold)

    def go(node: int, margin: float) -> tuple[int, float]:
        if node >= n:
            return node - n, margin
        s = math.fsum(w * xi for w, xi in zip(weight[node], x, strict=True))
        if any(weight[node]):
            margin = min(margin, abs(s - threshold[node]))
        return go(2 * node + (2 if s > threshold[node] else 1), margin)

    return go(0, math.inf)
