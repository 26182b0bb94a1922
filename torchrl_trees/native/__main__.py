"""``python -m torchrl_trees.native``: build the compiled kernels ahead of time and check them against
their references (exit status 0 when they load and agree, 1 otherwise; ``python -m
torchrl_trees.fitting`` checks the OPCT kernel alone). On a cluster whose compute nodes have no C
compiler, run it once on a login node with ``TORCHRL_TREES_CACHE`` set to a directory the nodes
share, and set the same variable in the jobs: they load the prebuilt libraries (keyed by source,
flags and architecture, not by host name).
"""

from __future__ import annotations

import argparse
import sys

import torch

from torchrl_trees.native import build


def say(text: str) -> None:
    sys.stdout.write(text + "\n")


def opct_self_check() -> bool:
    """Fit small trees with the OPCT kernel and the pure-torch path (depth 3, 2 trees); True if they agree."""
    from torchrl_trees.fitting import fit_opct

    g = torch.Generator().manual_seed(0)
    x = torch.randn(2000, 4, generator=g) * torch.tensor([1.0, 10.0, 0.1, 1.0])
    a = x[:, 0] - 0.2 * x[:, 1] + 5.0 * x[:, 2]
    b = x[:, 3] + 0.5 * x[:, 0]
    cases = {"two classes": ((a > 0.3).long(), "classification"),
             "three classes": ((a > 0).long() + (b > 0.5).long(), "classification"),
             "one target": (torch.tanh(a), "regression"),
             "two targets": (torch.stack([torch.tanh(a), (b > 0).float()], 1), "regression")}
    problems = []
    for name, (y, task) in cases.items():
        trees = [fit_opct(x, y, depth=3, n_trees=2, task=task, seed=0, backend=k) for k in ("c", "torch")]
        splits = [(t.weight != 0).any(-1) for t in trees]
        routed = [t.leaf_index(x.expand(2, *x.shape)) for t in trees]
        agree = float((routed[0] == routed[1]).double().mean())
        dw = float((trees[0].weight - trees[1].weight).abs().max() / trees[1].weight.abs().max())
        ok = torch.equal(*splits) and agree >= 0.99 and dw <= 1e-2
        say(f"  {name:14} same splits: {torch.equal(*splits)}, same leaf for {100 * agree:.2f} % of "
            f"the samples, max weight difference {dw:.1e} (relative): {'ok' if ok else 'FAILED'}")
        problems += [] if ok else [name]
    if problems:
        say(f"FAILED for: {', '.join(problems)}")
    return not problems


def rollout_self_check() -> bool:
    """The fused kernel's CartPole step against gymnasium's from 200 random states (both actions;
    its envs are checked against the torch envs when it loads)."""
    import gymnasium as gym
    import numpy as np

    from torchrl_trees.native import rollout

    g = torch.Generator().manual_seed(0)
    states = torch.rand(200, 4, generator=g, dtype=torch.float64) * 0.4 - 0.2
    actions = torch.arange(200) % 2
    mine, _, terminated, _ = rollout.step("cartpole", states, actions)
    env = gym.make("CartPole-v1").unwrapped
    env.reset(seed=0)
    same = 0
    for i in range(200):
        env.state = states[i].numpy().copy()
        _, _, term, _, _ = env.step(int(actions[i]))
        same += bool(np.array_equal(np.asarray(env.state, np.float64), mine[i].numpy())
                     and term == bool(terminated[i]))
    say(f"  CartPole step: {same} of 200 next states equal gymnasium's: {'ok' if same == 200 else 'FAILED'}")
    return same == 200


def kernel(name: str, force: bool, check: bool) -> bool:
    """Find or build the kernel ``name``, say where it is and, with ``check``, check it; True if all is well."""
    from torchrl_trees.fitting import _kernel
    from torchrl_trees.native import rollout

    source, self_check, reference, meaning = {
        "opct": (_kernel.SOURCE, opct_self_check, "the pure-torch path", "fit_opct uses the compiled kernel"),
        "rollout": (rollout.SOURCE, rollout_self_check, "gymnasium", "evaluate runs trees on the rollout kernel"),
    }[name]
    try:
        lib = build.build(source, force)
    except build.KernelUnavailable as err:
        say(f"FAILED: the {name} kernel: {err}\nTo fix it, {build.FIX}.")
        return False
    say(f"{name + ':':9} {lib.path} ({'built now' if lib.built else 'found in the cache'}; "
        f"{lib.compiler_version or 'an unknown compiler (prebuilt, no compiler here)'})")
    if check:
        say(f"self-check, the {name} kernel against {reference}:")
        if not self_check():
            return False
        say(f"ok: {meaning}")
    return True


def main(argv: list[str] | None = None, prog: str = "python -m torchrl_trees.native",
         kernels: tuple[str, ...] = ("opct", "rollout")) -> int:
    parser = argparse.ArgumentParser(prog=prog, description=f"Build the compiled kernels ({', '.join(kernels)}) "
                                     "into their cache and check them against their references.")
    parser.add_argument("--force", action="store_true", help="rebuild even if the cache holds it")
    parser.add_argument("--no-check", action="store_true", help="only build, skip the comparison")
    args = parser.parse_args(argv)
    say(f"cache:    {build.cache_dir()} (set TORCHRL_TREES_CACHE to change it)")
    say(f"compiler: {build.compiler() or 'none found'} (set TORCHRL_TREES_CC to change it)")
    say(f"flags:    {' '.join(build.FLAGS + build.LIBS)}")
    return 0 if all([kernel(name, args.force, not args.no_check) for name in kernels]) else 1


if __name__ == "__main__":
    sys.exit(main())
