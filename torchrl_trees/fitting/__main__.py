"""``python -m torchrl_trees.fitting``: build the package's compiled kernels ahead of time and check them.

Finds the OPCT kernel in the cache or compiles it, reports where it is and how it was built, then
fits small trees with the kernel and with the pure-torch path and compares them. Then the same for
the fused rollout kernel of :func:`~torchrl_trees.evaluation.evaluate` (``torchrl_trees/_fused.py``),
whose CartPole step is compared with gymnasium's from 200 random states. The exit status is 0 when
both load and agree with their references, 1 otherwise.

On a cluster whose compute nodes have no C compiler, run it once on a login node with
``TORCHRL_TREES_CACHE`` set to a directory the compute nodes share, and set the same variable in
the jobs: they load the prebuilt library (it is keyed by source, flags and architecture, not by
host name).
"""

from __future__ import annotations

import argparse
import sys

import torch

from torchrl_trees.fitting import _kernel
from torchrl_trees.fitting.opct import fit_opct


def _say(text: str) -> None:
    sys.stdout.write(text + "\n")


def _cases() -> dict[str, tuple[torch.Tensor, torch.Tensor, str]]:
    g = torch.Generator().manual_seed(0)
    x = torch.randn(2000, 4, generator=g) * torch.tensor([1.0, 10.0, 0.1, 1.0])
    a = x[:, 0] - 0.2 * x[:, 1] + 5.0 * x[:, 2]
    b = x[:, 3] + 0.5 * x[:, 0]
    return {
        "two classes": (x, (a > 0.3).long(), "classification"),
        "three classes": (x, (a > 0).long() + (b > 0.5).long(), "classification"),
        "one target": (x, torch.tanh(a), "regression"),
        "two targets": (x, torch.stack([torch.tanh(a), (b > 0).float()], 1), "regression"),
    }


def self_check() -> list[str]:
    """Fit each case with both backends (depth 3, 2 trees); the problems found (empty: all agree)."""
    problems = []
    for name, (x, y, task) in _cases().items():
        trees = [fit_opct(x, y, depth=3, n_trees=2, task=task, seed=0, backend=b) for b in ("c", "torch")]
        splits = [(t.weight != 0).any(-1) for t in trees]
        routed = [t.leaf_index(x.expand(2, *x.shape)) for t in trees]
        agree = float((routed[0] == routed[1]).double().mean())
        dw = float((trees[0].weight - trees[1].weight).abs().max() / trees[1].weight.abs().max())
        ok = torch.equal(*splits) and agree >= 0.99 and dw <= 1e-2
        _say(f"  {name:14} same splits: {torch.equal(*splits)}, same leaf for {100 * agree:.2f} % of "
             f"the samples, max weight difference {dw:.1e} (relative): {'ok' if ok else 'FAILED'}")
        if not ok:
            problems.append(name)
    return problems


def rollout_self_check() -> bool:
    """The fused kernel's CartPole step against gymnasium's from 200 random states (both actions)."""
    import gymnasium as gym
    import numpy as np

    from torchrl_trees import _fused

    g = torch.Generator().manual_seed(0)
    states = torch.rand(200, 4, generator=g, dtype=torch.float64) * 0.4 - 0.2
    actions = torch.arange(200) % 2
    mine, _, terminated, _ = _fused.step("cartpole", states, actions)
    env = gym.make("CartPole-v1").unwrapped
    env.reset(seed=0)
    same = 0
    for i in range(200):
        env.state = states[i].numpy().copy()
        _, _, term, _, _ = env.step(int(actions[i]))
        same += bool(np.array_equal(np.asarray(env.state, np.float64), mine[i].numpy())
                     and term == bool(terminated[i]))
    _say(f"  CartPole step: {same} of 200 next states equal gymnasium's: {'ok' if same == 200 else 'FAILED'}")
    return same == 200


def _rollout_kernel(force: bool, check: bool) -> bool:
    from torchrl_trees import _fused

    try:
        kernel = _fused.build(force=force)
    except _kernel.KernelUnavailable as err:
        _say(f"FAILED: the fused rollout kernel: {err}\nTo fix it, {_kernel.FIX}.")
        return False
    how = "built now" if kernel.built else "found in the cache"
    _say(f"rollout:  {kernel.path} ({how}; {kernel.compiler_version or 'prebuilt'})")
    if not check:
        return True
    _say("self-check, fused rollout kernel against gymnasium:")
    return rollout_self_check()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m torchrl_trees.fitting",
        description="Build the compiled OPCT kernel into its cache and check it against the torch path.",
    )
    parser.add_argument("--force", action="store_true", help="rebuild even if the cache holds it")
    parser.add_argument("--no-check", action="store_true", help="only build, skip the comparison")
    args = parser.parse_args(argv)
    _say(f"cache:    {_kernel.cache_dir()} (set TORCHRL_TREES_CACHE to change it)")
    _say(f"compiler: {_kernel.compiler() or 'none found'} (set TORCHRL_TREES_CC to change it)")
    _say(f"flags:    {' '.join(_kernel.FLAGS + _kernel.LIBS)}")
    try:
        kernel = _kernel.build(force=args.force)
    except _kernel.KernelUnavailable as err:
        _say(f"FAILED: {err}\nTo fix it, {_kernel.FIX}.")
        return 1
    how = "built now" if kernel.built else "found in the cache"
    made_by = kernel.compiler_version or "an unknown compiler (prebuilt, no compiler here)"
    _say(f"kernel:   {kernel.path} ({how}; {made_by})")
    if not args.no_check:
        _say("self-check, compiled kernel against the pure-torch path:")
        problems = self_check()
        if problems:
            _say(f"FAILED for: {', '.join(problems)}")
            return 1
        _say("ok: fit_opct uses the compiled kernel")
    if not _rollout_kernel(args.force, not args.no_check):
        return 1
    if not args.no_check:
        _say("ok: evaluate runs trees on the fused rollout kernel")
    return 0


if __name__ == "__main__":
    sys.exit(main())
