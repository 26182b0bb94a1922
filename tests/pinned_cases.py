"""Fixed-seed fits and distillations whose trees must not change unless a change means them to.

``scripts/pin_trees.py`` stores their parameters in ``tests/data/pinned_trees.pt``;
``tests/test_pinned_trees.py`` checks that the code still produces them. The cheapest proof that a
restructuring kept behaviour identical.
"""

from __future__ import annotations

import torch

from torchrl_trees.distillation import BBOptions, EpsOptions, IterOptions, distill
from torchrl_trees.fitting import fit_cart, fit_opct
from torchrl_trees.oracles import load_oracle

QUICK = dict(n_trees=2, eval_episodes=4, test_episodes=4, final_episodes=4, evaluate_oracle=False,
             progress=False)
ITER_QUICK = IterOptions(n_base=2000, n_samp=200, iterations=2)


def _data(kind: str):
    g = torch.Generator().manual_seed(1234)
    x = torch.randn(3000, 4, generator=g)
    w = torch.tensor([[1.0, -2.0, 0.5, 0.0], [0.3, 0.2, -1.0, 1.5]])
    if kind == "classification":
        return x, ((x @ w[0] > 0).long() + (x @ w[1] > 0.3).long())
    return x, torch.tanh(x @ w.T) + 0.05 * torch.randn(3000, 2, generator=g)


def _fit(fitter, kind: str, **kwargs):
    x, y = _data(kind)
    n_classes = 3 if kind == "classification" else None
    return fitter(x, y, depth=3, task=kind, n_classes=n_classes, seed=7, **kwargs)


CASES = {
    "opct_torch_classification": lambda: _fit(fit_opct, "classification", n_trees=3, backend="torch"),
    "opct_torch_regression": lambda: _fit(fit_opct, "regression", n_trees=2, backend="torch"),
    "opct_auto_classification": lambda: _fit(fit_opct, "classification", n_trees=3),
    "opct_auto_regression": lambda: _fit(fit_opct, "regression", n_trees=2),
    "cart_regression": lambda: _fit(fit_cart, "regression", n_trees=1),
    "distill_cartpole_iter_opct_d2": lambda: distill(
        load_oracle("cartpole"), "cartpole", sampler=ITER_QUICK, tree="opct", depth=2, seed=3,
        **QUICK).tree,
    "distill_pendulum_iter_cart_d3": lambda: distill(
        load_oracle("pendulum"), "pendulum", sampler=ITER_QUICK, tree="cart", depth=3, seed=1,
        **QUICK).tree,
    "distill_mountaincar_continuous_bb_opct_d1": lambda: distill(
        load_oracle("mountaincar_continuous"), "mountaincar_continuous", sampler=BBOptions(n_samples=2000),
        tree="opct", depth=1, seed=0, **QUICK).tree,
    "distill_acrobot_eps_opct_d2": lambda: distill(
        load_oracle("acrobot"), "acrobot", sampler=EpsOptions(n_samples=2000),
        tree="opct", depth=2, seed=2, **QUICK).tree,
}
