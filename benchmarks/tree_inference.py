"""Throughput of the ObliqueTree hard forward pass vs sklearn's predict on the same axis-parallel tree.

For depth 2, 5, 10 and D = 8 a DecisionTreeClassifier is fitted to random data (grown to full depth)
and converted with ``ObliqueTree.from_sklearn``; both predict the action for batches of 1, 1,000 and
100,000 float32 observations (the tree's answers are checked to equal sklearn's). Also shown: the
two routing paths the tree chooses between (all nodes by one matmul, "dense"; the first 4 levels
dense and one gathered weight row per observation beyond, "gather"), the walk-free path matrix
("path") and the Python walk over all-node decisions ("python") used for tiny batches, each
forced, on the same inputs (nan: skipped where hopeless). A second table times an ensemble of 10
trees, each on its own observations, in one call against a loop over the single trees.

Run:  .venv/bin/python benchmarks/tree_inference.py [--threads 1] [--min-time 0.2]
Both sides run single-threaded by default (sklearn's tree predict is single-threaded).
"""

from __future__ import annotations

import argparse
import time
from unittest import mock

import numpy as np
import torch
from sklearn.tree import DecisionTreeClassifier

import torchrl_trees.modules.tree as tree_module
from torchrl_trees.modules import ObliqueTree

BIG = 1 << 62
FORCE = {
    "python": {"_PYTHON_WALK_MAX_ROWS": BIG},
    "path": {"_PYTHON_WALK_MAX_ROWS": 0, "_PATH_MATRIX_MAX_ROWS": BIG, "_PATH_MATRIX_MAX_DEPTH": 99},
    "dense": {"_PYTHON_WALK_MAX_ROWS": 0, "_PATH_MATRIX_MAX_ROWS": 0, "_DENSE_MAX_ELEMENTS": BIG},
    "gather": {"_PYTHON_WALK_MAX_ROWS": 0, "_PATH_MATRIX_MAX_ROWS": 0, "_DENSE_MAX_ELEMENTS": 0},
}


def forced(path: str, fn, x, batch: int, min_time: float) -> float:
    patches = [mock.patch.object(tree_module, k, v) for k, v in FORCE[path].items()]
    for p in patches:
        p.start()
    try:
        return throughput(fn, x, batch, min_time)
    finally:
        for p in patches:
            p.stop()


def throughput(fn, x, batch: int, min_time: float) -> float:
    """Best-of-3 observations per second of ``fn(x)``, each trial repeating for ``min_time`` s."""
    fn(x)  # warm-up
    best = 0.0
    for _ in range(3):
        reps, start = 0, time.perf_counter()
        while True:
            fn(x)
            reps += 1
            elapsed = time.perf_counter() - start
            if elapsed >= min_time:
                break
        best = max(best, reps * batch / elapsed)
    return best


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--min-time", type=float, default=0.2)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    rng = np.random.default_rng(0)
    dim = 8
    print(f"torch threads={torch.get_num_threads()}, D={dim}; observations/s (best of 3), ratio = tree / sklearn")
    header = (f"{'depth':>5} {'batch':>7} {'tree (auto)':>12} {'python':>10} {'path':>10} {'dense':>10} {'gather':>10} "
              f"{'sklearn':>10} {'ratio':>7}")
    print(header)
    print("-" * len(header))
    for depth in (2, 5, 10):
        n_train = 4 * 2**depth * 8
        x_train = rng.normal(size=(n_train, dim)).astype(np.float32)
        y_train = rng.integers(0, 3, size=n_train)
        clf = DecisionTreeClassifier(max_depth=depth, random_state=0).fit(x_train, y_train)
        tree = ObliqueTree.from_sklearn(clf)
        for batch in (1, 1_000, 100_000):
            xn = rng.normal(size=(batch, dim)).astype(np.float32)
            xt = torch.from_numpy(xn)
            with torch.inference_mode():
                assert np.array_equal(tree.predict_action(xt).numpy(), clf.predict(xn))
                auto = throughput(tree.predict_action, xt, batch, args.min_time)
                # the path matrix costs batch * 4**depth: skip it where that is hopeless
                path = (forced("path", tree.predict_action, xt, batch, args.min_time)
                        if batch * 4**depth <= 1 << 28 else float("nan"))
                python = (forced("python", tree.predict_action, xt, batch, args.min_time)
                          if batch <= 1_000 else float("nan"))
                dense = forced("dense", tree.predict_action, xt, batch, args.min_time)
                gather = forced("gather", tree.predict_action, xt, batch, args.min_time)
            sk = throughput(clf.predict, xn, batch, args.min_time)
            print(f"{depth:>5} {batch:>7} {auto:>12.3g} {python:>10.3g} {path:>10.3g} {dense:>10.3g} {gather:>10.3g} "
                  f"{sk:>10.3g} {auto / sk:>6.2f}x")

    # An iteration's T candidate trees act on their own N observations in one call ([T, N, D]),
    # against a Python loop over the T single trees.
    print()
    print("ensemble of T trees, each on its own N observations: one call vs a loop over tree[t]")
    header = f"{'depth':>5} {'T':>3} {'N':>6} {'ensemble':>10} {'loop':>10} {'ratio':>7}"
    print(header)
    print("-" * len(header))
    n_trees = 10
    for depth in (2, 5, 10):
        g = torch.Generator().manual_seed(depth)
        n = 2**depth - 1
        ens = ObliqueTree(torch.randn(n_trees, n, dim, generator=g), torch.randn(n_trees, n, generator=g),
                          torch.randn(n_trees, 2**depth, 3, generator=g))
        members = [ens[t] for t in range(n_trees)]
        for n_obs in (10, 1_000):
            x = torch.randn(n_trees, n_obs, dim, generator=g)
            with torch.inference_mode():
                def loop(x, members=members):
                    return torch.stack([m.predict_action(x[t]) for t, m in enumerate(members)])

                assert torch.equal(loop(x), ens.predict_action(x))
                one = throughput(ens.predict_action, x, n_trees * n_obs, args.min_time)
                many = throughput(loop, x, n_trees * n_obs, args.min_time)
            print(f"{depth:>5} {n_trees:>3} {n_obs:>6} {one:>10.3g} {many:>10.3g} {one / many:>6.2f}x")


if __name__ == "__main__":
    main()
