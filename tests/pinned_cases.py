"""Fixed-seed fits and distillations whose trees must not change unless a change means them to.

``scripts/pin_trees.py`` stores their parameters in ``tests/data/pinned_trees.pt``;
``tests/test_pinned_trees.py`` checks that the code still produces them. The cheapest proof that a
restructuring kept behaviour identical.

Three kinds of case, by what the result depends on:

- :data:`EXACT`: fits with the compiled kernel and CART on data made with IEEE-exact arithmetic
  only (PCG64 uniforms, ``+ - *``, comparisons, clipping). Bit-identical on every CPU, whatever
  instruction set torch dispatches to: one pin for all machines, compared with ``torch.equal``.
- :data:`TOLERANT`: fits with the pure-torch backend, whose reductions follow torch's vectorised
  kernels; one pin, compared with a tolerance of float32 rounding.
- :data:`PER_PLATFORM`: whole ``distill`` runs. They go through torch's env dynamics
  (vectorised ``sin``/``cos``), the oracle's MLP (MKL / oneDNN kernels chosen by the CPU) and the
  samplers, so their last bits — and through them which candidate an iteration selects — depend on
  the CPU and on ``ATEN_CPU_CAPABILITY``. They are pinned per :func:`platform_key` and compared
  bit for bit on a platform that has a pin; elsewhere only their determinism is checked.
"""

from __future__ import annotations

import platform
from pathlib import Path

import numpy as np
import torch

from torchrl_trees.distillation import BBOptions, EpsOptions, IterOptions, distill
from torchrl_trees.fitting import fit_cart, fit_opct
from torchrl_trees.oracles import load_oracle

QUICK = dict(n_trees=2, eval_episodes=4, test_episodes=4, final_episodes=4, evaluate_oracle=False,
             progress=False)
ITER_QUICK = IterOptions(n_base=2000, n_samp=200, iterations=2)


def platform_key() -> str:
    """What a whole ``distill``'s floats depend on: architecture, the CPU's widest vector ISA (which
    MKL and glibc dispatch on) and the capability torch's own kernels run (``ATEN_CPU_CAPABILITY``)."""
    machine = platform.machine()
    isa = ""
    if machine in ("x86_64", "AMD64"):
        cpuinfo = Path("/proc/cpuinfo")
        flags = set(cpuinfo.read_text().split()) if cpuinfo.exists() else set()
        isa = "avx512" if "avx512f" in flags else "avx2" if "avx2" in flags else "sse2"
    return f"{machine}-{isa}-{torch.backends.cpu.get_cpu_capability()}"


def _data(kind: str):
    """3,000 rows of 4 features and their targets, from IEEE-exact operations only: the same bits on
    every CPU (``torch.randn``, ``tanh`` and ``@`` would follow the CPU's vector kernels)."""
    u = np.random.Generator(np.random.PCG64(1234)).random((3000, 6))
    x = u[:, :4] * 4.0 - 2.0
    # w·x written out term by term (numpy's elementwise + and * are IEEE; a matmul is BLAS's order)
    a = x[:, 0] * 1.0 - x[:, 1] * 2.0 + x[:, 2] * 0.5
    b = x[:, 0] * 0.3 + x[:, 1] * 0.2 - x[:, 2] * 1.0 + x[:, 3] * 1.5
    xt = torch.from_numpy(x.astype(np.float32))
    if kind == "classification":
        return xt, torch.from_numpy((a > 0).astype(np.int64) + (b > 0.3).astype(np.int64))
    y = np.stack([np.clip(a, -1, 1), np.clip(b, -1, 1)], 1) + (u[:, 4:] - 0.5) * 0.1
    return xt, torch.from_numpy(y.astype(np.float32))


def _fit(fitter, kind: str, **kwargs):
    x, y = _data(kind)
    n_classes = 3 if kind == "classification" else None
    return fitter(x, y, depth=3, task=kind, n_classes=n_classes, seed=7, **kwargs)


EXACT = {
    "opct_c_classification": lambda: _fit(fit_opct, "classification", n_trees=3, backend="c"),
    "opct_c_regression": lambda: _fit(fit_opct, "regression", n_trees=2, backend="c"),
    "cart_regression": lambda: _fit(fit_cart, "regression", n_trees=1),
}
TOLERANT = {
    "opct_torch_classification": lambda: _fit(fit_opct, "classification", n_trees=3, backend="torch"),
    "opct_torch_regression": lambda: _fit(fit_opct, "regression", n_trees=2, backend="torch"),
}
PER_PLATFORM = {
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
CASES = {**EXACT, **TOLERANT, **PER_PLATFORM}
KEYS = ("weight", "threshold", "leaf_value")
