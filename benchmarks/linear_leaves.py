"""Constant vs sparse linear leaves on a MuJoCo-sized problem: fit time and R² per depth, same run.

Data: a random MLP "oracle" (17 -> 64 -> 64 -> 6, tanh, the last layer scaled so that about a fifth
of its actions saturate at the bounds [-1, 1], as a MuJoCo policy's do) labels Gaussian states:
``--rows`` (50,000) to fit on and 10,000 fresh ones to score on. Per depth the OPCT splits are fitted
once (``fit_opct``, regression on the actions); the constant-leaf row is that tree, every linear row
is ``fit_linear_leaves`` on the same splits (so the rows differ by their leaves only), its fit time
the OPCT time plus its own. R² is scikit-learn's ``r2_score`` (mean over the 6 action dimensions) of
the clipped action, on the training and on the held-out rows; ``params`` is ``n_parameters()``.

Run: ``.venv/bin/python benchmarks/linear_leaves.py [--depths 1 2 ... 8] [--nonzeros 1 2 3 4]
[--selection forward largest] [--ridge 1.0] [--min-leaf-rows N] [--trees 1] [--rows 50000]``.
"""

from __future__ import annotations

import argparse
import time

import torch
from sklearn.metrics import r2_score

from torchrl_trees.fitting import fit_linear_leaves, fit_opct

D, K, HIDDEN = 17, 6, 64


def oracle(seed: int):
    """A random tanh MLP ``[N, 17] -> [N, 6]`` in [-1, 1]."""
    g = torch.Generator().manual_seed(seed)
    w1 = torch.randn(D, HIDDEN, generator=g) / D**0.5
    w2 = torch.randn(HIDDEN, HIDDEN, generator=g) / HIDDEN**0.5
    w3 = torch.randn(HIDDEN, K, generator=g) / HIDDEN**0.5 * 2.0

    def act(x: torch.Tensor) -> torch.Tensor:
        return torch.tanh(torch.tanh(torch.tanh(x @ w1) @ w2) @ w3 * 1.5).clamp(-0.95, 0.95) / 0.95

    return act


def r2(tree, x: torch.Tensor, y: torch.Tensor) -> list[float]:
    """R² of each member's clipped action."""
    with torch.no_grad():
        pred = tree(x.expand(*tree.ensemble_shape, *x.shape)).clamp(-1, 1)
    return [r2_score(y.numpy(), p.numpy()) for p in pred.reshape(-1, *y.shape)]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--depths", type=int, nargs="+", default=list(range(1, 9)))
    parser.add_argument("--nonzeros", type=int, nargs="+", default=[1, 2, 3, 4])
    parser.add_argument("--selection", nargs="+", default=["forward", "largest"])
    parser.add_argument("--ridge", type=float, nargs="+", default=[1.0])
    parser.add_argument("--min-leaf-rows", type=int, default=None)
    parser.add_argument("--trees", type=int, default=1)
    parser.add_argument("--rows", type=int, default=50_000)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    torch.set_num_threads(1)

    act = oracle(args.seed)
    g = torch.Generator().manual_seed(args.seed + 1)
    x, x_test = torch.randn(args.rows, D, generator=g), torch.randn(10_000, D, generator=g)
    y, y_test = act(x), act(x_test)
    saturated = float((y.abs() > 0.999).float().mean())
    print(f"{args.rows:,} training rows, 10,000 held-out; D = {D}, K = {K}; {saturated:.0%} of the actions at a bound; "
          f"{args.trees} tree(s) per fit, best member shown")
    header = f"{'depth':>5}  {'leaves':<30} {'fit s':>7} {'leaves s':>8} {'R² train':>8} {'R² test':>8} {'params':>7}"
    print(header)
    print("-" * len(header))
    for depth in args.depths:
        t0 = time.perf_counter()
        splits = fit_opct(x, y, depth=depth, n_trees=args.trees, task="regression", seed=args.seed)
        opct_s = time.perf_counter() - t0
        rows = [("constant (OPCT)", splits, 0.0)]
        for selection in args.selection:
            for ridge in args.ridge:
                for k in args.nonzeros:
                    t0 = time.perf_counter()
                    tree = fit_linear_leaves(splits, x, y, leaf_nonzeros=k, ridge=ridge, selection=selection,
                                             min_leaf_rows=args.min_leaf_rows, action_low=[-1.0] * K,
                                             action_high=[1.0] * K)
                    ridge_text = f", ridge {ridge:g}" if len(args.ridge) > 1 else ""
                    rows.append((f"linear k={k} {selection}{ridge_text}", tree, time.perf_counter() - t0))
        for name, tree, leaves_s in rows:
            train, test = r2(tree, x, y), r2(tree, x_test, y_test)
            best = max(range(len(test)), key=test.__getitem__)
            params = tree.n_parameters().reshape(-1)[best]
            print(f"{depth:>5}  {name:<30} {opct_s + leaves_s:>7.2f} {leaves_s:>8.3f} {train[best]:>8.3f} "
                  f"{test[best]:>8.3f} {int(params):>7,}")


if __name__ == "__main__":
    main()
