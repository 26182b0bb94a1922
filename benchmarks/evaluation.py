"""Time the evaluation of 10 depth-5 oblique trees × 100 episodes, three ways, in one run.

(a) ``torchrl_trees.rollout.evaluate`` with its default backend: for the six torch envs the
    fused C rollout (each episode in one C loop, threads over episodes); LunarLander: 1000
    gymnasium envs stepped in one process, one batched tree call per step;
(b) the reference implementation's way: a plain gymnasium loop, one env and one tree call per step
    (the tree is this library's ``ObliqueTree`` called on a ``[1, D]`` tensor);
(b') the same loop with the tree walked node by node in numpy (``d`` dot products per step): the
    cheapest per-step tree call, a stricter baseline than (b);
(c) TorchRL ``GymEnv`` + ``env.rollout(policy=tree)``, one episode at a time.

Extra rows: for the torch envs, (a) with ``backend="torch"`` (one batched pure-torch rollout of the
1000 envs, a batched tree call per step: the fast path before the fused kernel) and the fused
speed-up over it; for envs EnvPool has (LunarLander; when envpool is installed) (a) with
``backend="envpool"`` (EnvPool's C++ threads, one per core by default), its ratio against (b) and
(b') of the same run.

(b) and (c) are slow, so by default they run a subset of the episodes (``--b-episodes``,
``--c-episodes`` per tree) and their time is extrapolated to the env steps (a) made, from their own
measured time per env step (printed as "scaled"). The trees are random depth-5 oblique trees whose
root split is a sensible controller where one exists (so episode lengths are realistic: CartPole
balances, MountainCar and Acrobot pump energy), the 62 other nodes random: a tree's inference cost is
the same as a fitted tree's. One torch thread throughout (the work is many small ops).

Run: ``.venv/bin/python benchmarks/evaluation.py`` (about 3-5 minutes on 2 loaded cores);
``--envs cartpole pendulum`` for a subset.
"""

from __future__ import annotations

import argparse
import os
import time

import gymnasium as gym
import numpy as np
import torch
from tensordict.nn import TensorDictModule
from torch import nn

from torchrl_trees.envs import ENVS, TORCH_ENVS, make_env
from torchrl_trees.modules.tree import ObliqueTree
from torchrl_trees.rollout import evaluate

try:
    from torchrl_trees.modules.policy import TreePolicy
except ImportError:  # TreePolicy not there yet: an equivalent minimal wrapper
    TreePolicy = None

ENV_NAMES = ("cartpole", "pendulum", "mountaincar", "acrobot", "cartpole_swingup", "lunarlander")
# root split (weight over the observation, leaf action left, leaf action right)
CONTROLLERS = {
    "cartpole": ([0.05, 0.1, 1.0, 0.5], 0, 1),
    "mountaincar": ([0.0, 1.0], 0, 2),
    "acrobot": ([0, 0, 0, 0, 0.0, 1.0], 0, 2),
}


def make_trees(name: str, n_trees: int = 10, depth: int = 5, seed: int = 0) -> ObliqueTree:
    spec = ENVS[name]
    g = torch.Generator().manual_seed(seed)
    n_nodes, n_leaves, d = 2**depth - 1, 2**depth, spec.observation_dim
    weight = torch.randn(n_trees, n_nodes, d, generator=g)
    threshold = 0.1 * torch.randn(n_trees, n_nodes, generator=g)
    if spec.discrete:
        leaf = torch.randn(n_trees, n_leaves, spec.n_actions, generator=g)
        if name in CONTROLLERS:
            w0, left, right = CONTROLLERS[name]
            weight[:, 0] = torch.tensor(w0) + 0.02 * torch.randn(n_trees, d, generator=g)
            threshold[:, 0] = 0.0
            leaf[:, : n_leaves // 2, left] += 10.0
            leaf[:, n_leaves // 2 :, right] += 10.0
        return ObliqueTree(weight, threshold, leaf)
    leaf = 2.0 * torch.randn(n_trees, n_leaves, spec.action_dim, generator=g)
    return ObliqueTree(weight, threshold, leaf, kind="regression")


class _Act(nn.Module):
    def __init__(self, tree, spec):
        super().__init__()
        self.tree, self.spec = tree, spec

    def forward(self, obs):
        out = self.tree(obs)
        if self.spec.discrete:
            return out.argmax(-1)
        return out.clamp(self.spec.action_low[0], self.spec.action_high[0])


def policy_of(tree: ObliqueTree, name: str, action_spec):
    if TreePolicy is not None:
        return TreePolicy(tree, action_spec)
    return TensorDictModule(_Act(tree, ENVS[name]), in_keys=["observation"], out_keys=["action"])


def single_trees(trees: ObliqueTree) -> list[ObliqueTree]:
    return [
        ObliqueTree(trees.weight[t], trees.threshold[t], trees.leaf_value[t], kind=trees.kind)
        for t in range(trees.weight.shape[0])
    ]


def torch_tree_call(tree, spec):
    """(b)'s per-step call: the ObliqueTree on one observation."""

    def act(obs):
        out = tree(torch.as_tensor(obs).unsqueeze(0))[0]
        if spec.discrete:
            return int(out.argmax())
        return out.clamp(spec.action_low[0], spec.action_high[0]).numpy()

    return act


def numpy_tree_call(tree, spec):
    """(b')'s per-step call: walk the tree from the root, one numpy dot product per level."""
    w = tree.weight.detach().numpy().astype(np.float32)
    t = tree.threshold.detach().numpy().astype(np.float32)
    leaf = tree.leaf_value.detach().numpy()
    depth, n_nodes = tree.depth, w.shape[0]
    low, high = (spec.action_low[0], spec.action_high[0]) if not spec.discrete else (0, 0)

    def act(obs):
        i = 0
        for _ in range(depth):
            i = 2 * i + 2 if float(w[i] @ obs) > t[i] else 2 * i + 1
        value = leaf[i - n_nodes]
        if spec.discrete:
            return int(value.argmax())
        return np.clip(value, low, high).astype(np.float32)

    return act


def plain_gym_loop(name, trees, episodes_per_tree, tree_call, seed=0):
    """(b)/(b'): one gymnasium env, one tree call per step. Returns (seconds, env steps, mean return)."""
    spec = ENVS[name]
    env = gym.make(spec.gym_id)
    steps, total = 0, 0.0
    start = time.perf_counter()
    with torch.no_grad():
        for t, tree in enumerate(trees):
            act = tree_call(tree, spec)
            for e in range(episodes_per_tree):
                obs, _ = env.reset(seed=seed + 1000 * t + e)
                while True:
                    obs, r, term, trunc, _ = env.step(act(obs))
                    steps += 1
                    total += float(r)
                    if term or trunc:
                        break
    return time.perf_counter() - start, steps, total / (len(trees) * episodes_per_tree)


def torchrl_gymenv_rollout(name, trees, episodes_per_tree, seed=0):
    """(c): TorchRL GymEnv + rollout, one episode at a time. Returns (seconds, env steps, mean return)."""
    spec = ENVS[name]
    env = make_env(name, backend="gym", seed=seed)
    policies = [policy_of(tree, name, env.action_spec) for tree in trees]
    steps, total = 0, 0.0
    start = time.perf_counter()
    with torch.no_grad():
        for policy in policies:
            for _ in range(episodes_per_tree):
                td = env.rollout(spec.max_episode_steps, policy=policy, break_when_any_done=True)
                steps += td.shape[0]
                total += float(td["next", "reward"].sum())
    return time.perf_counter() - start, steps, total / (len(trees) * episodes_per_tree)


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--envs", nargs="+", default=list(ENV_NAMES), choices=sorted(ENVS))
    parser.add_argument("--trees", type=int, default=10)
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--b-episodes", type=int, default=5, help="episodes per tree timed for (b)")
    parser.add_argument("--c-episodes", type=int, default=1, help="episodes per tree timed for (c)")
    parser.add_argument("--workers", type=int, default=os.cpu_count(),
                        help="worker processes for the extra (a, async) run of gym-backed envs")
    args = parser.parse_args()
    torch.set_num_threads(1)
    print(f"cores: {os.cpu_count()}, torch threads: {torch.get_num_threads()}, "
          f"{args.trees} depth-5 trees x {args.episodes} episodes; "
          f"(b) times {args.b_episodes} and (c) {args.c_episodes} episode(s) per tree, scaled to "
          "(a)'s env steps")
    header = (f"{'env':<12} {'(a) batched':>12} {'steps':>8} {'mean R':>8} | {'(b) scaled':>10} "
              f"{'(b)/(a)':>8} | {'(b`) scaled':>11} {'(b`)/(a)':>8} | {'(c) scaled':>10} "
              f"{'(c)/(a)':>8}")
    print(header)
    print("-" * len(header))
    for name in args.envs:
        trees = make_trees(name, args.trees)
        action_spec = make_env(name, backend="gym").action_spec
        policy = policy_of(trees, name, action_spec)
        evaluate(policy, name, episodes=2, seed=123, progress=False)  # warm-up
        t0 = time.perf_counter()
        result = evaluate(policy, name, episodes=args.episodes, seed=0, record_observations=True,
                          progress=False)
        t_a = time.perf_counter() - t0
        steps_a = int(result.lengths.sum())
        singles = single_trees(trees)
        t_b, steps_b, ret_b = plain_gym_loop(name, singles, args.b_episodes, torch_tree_call)
        t_n, steps_n, ret_n = plain_gym_loop(name, singles, args.b_episodes, numpy_tree_call)
        t_c, steps_c, ret_c = torchrl_gymenv_rollout(name, singles, args.c_episodes)
        scaled_b = t_b / steps_b * steps_a
        scaled_n = t_n / steps_n * steps_a
        scaled_c = t_c / steps_c * steps_a
        print(f"{name:<12} {t_a:>11.3f}s {steps_a:>8d} {float(result.mean_return.mean()):>8.1f} | "
              f"{scaled_b:>9.1f}s {scaled_b / t_a:>7.1f}x | {scaled_n:>10.1f}s {scaled_n / t_a:>7.1f}x | "
              f"{scaled_c:>9.1f}s {scaled_c / t_a:>7.1f}x", flush=True)
        print(f"{'':<12} env-steps/s: (a) {steps_a / t_a:,.0f}  (b) {steps_b / t_b:,.0f}  "
              f"(b') {steps_n / t_n:,.0f}  (c) {steps_c / t_c:,.0f};  timed: (b) {t_b:.1f}s "
              f"(b') {t_n:.1f}s (c) {t_c:.1f}s;  mean return (b) {ret_b:.1f} (b') {ret_n:.1f} "
              f"(c) {ret_c:.1f}", flush=True)
        if name in TORCH_ENVS:
            evaluate(policy, name, episodes=2, seed=123, backend="torch", progress=False)
            t0 = time.perf_counter()
            batched = evaluate(policy, name, episodes=args.episodes, seed=0, backend="torch",
                               progress=False)
            t_torch = time.perf_counter() - t0
            print(f"{'':<12} (a) torch batched: {t_torch:.3f}s ({steps_a / t_torch:,.0f}/s), mean R "
                  f"{float(batched.mean_return.mean()):.1f}; (a fused) is {t_torch / t_a:.1f}x faster, "
                  f"(b')/(a torch) {scaled_n / t_torch:.1f}x", flush=True)
        if name not in TORCH_ENVS and _has_envpool(ENVS[name].gym_id):
            evaluate(policy, name, episodes=2, seed=123, backend="envpool", progress=False)
            t0 = time.perf_counter()
            pooled = evaluate(policy, name, episodes=args.episodes, seed=0, backend="envpool",
                              progress=False)
            t_pool = time.perf_counter() - t0
            steps_pool = int(pooled.lengths.sum())
            scaled_b_pool = t_b / steps_b * steps_pool
            scaled_n_pool = t_n / steps_n * steps_pool
            print(f"{'':<12} (a) envpool: {t_pool:.2f}s, {steps_pool} steps "
                  f"({steps_pool / t_pool:,.0f}/s), mean R {float(pooled.mean_return.mean()):.1f}; "
                  f"(b)/(a envpool) {scaled_b_pool / t_pool:.1f}x, "
                  f"(b')/(a envpool) {scaled_n_pool / t_pool:.1f}x, "
                  f"(a gym)/(a envpool) per step {(t_a / steps_a) / (t_pool / steps_pool):.1f}x",
                  flush=True)
        if name not in TORCH_ENVS and args.workers > 1:
            t0 = time.perf_counter()
            evaluate(policy, name, episodes=args.episodes, seed=0, vectorization="async",
                     num_workers=args.workers, progress=False)
            t_async = time.perf_counter() - t0
            print(f"{'':<12} (a) async with {args.workers} workers: {t_async:.2f}s "
                  f"(startup included), (b)/(a async) {scaled_b / t_async:.1f}x, "
                  f"(b')/(a async) {scaled_n / t_async:.1f}x", flush=True)


def _has_envpool(gym_id: str) -> bool:
    try:
        import envpool
    except ImportError:
        return False
    return gym_id in envpool.list_all_envs()


if __name__ == "__main__":  # guard: the async run spawns worker processes
    main()
