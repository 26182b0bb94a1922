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

Envs outside the registry (``--custom``, on by default; ``--no-custom`` skips them), 10 depth-5
trees each, in one run:
(d) a custom gymnasium id (``LunarLanderContinuous-v3``): ``evaluate``'s default (the gymnasium pool,
    one process) against the plain gymnasium loop with the numpy node walk (b'), and
    ``backend="envpool"`` on the same id against both;
(e) a TorchRL env, ``TransformedEnv(GymEnv("Pendulum-v1"), StepCounter())``: the TorchRL runner's
    batch (``TorchRLRunner()``, the default) against its copies stepped one by one
    (``TorchRLRunner(batched=False)``, the path before the batch) on the same episodes
    (``--torchrl-episodes`` per tree; the results are checked equal), then the batch on
    ``--episodes``;
(f) where gymnasium's MuJoCo is installed, ``Hopper-v5`` on EnvPool against gymnasium's pool.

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
    """(b)/(b'): one gymnasium env, one tree call per step. Returns (seconds, env steps, mean return).

    ``name``: a registry name, or a resolved env (its own gymnasium env, ``make_one``)."""
    spec, env = (ENVS[name], gym.make(ENVS[name].gym_id)) if isinstance(name, str) else (name.spec, name.make_one())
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
    parser.add_argument("--custom", action=argparse.BooleanOptionalAction, default=True,
                        help="also time envs outside the registry: rows (d)-(f)")
    parser.add_argument("--torchrl-episodes", type=int, default=10,
                        help="episodes per tree of (e)'s one-by-one TorchRL path and of the batch beside it")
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
    if args.custom:
        custom_rows(args)


def random_trees(spec, n_trees: int = 10, depth: int = 5, seed: int = 0) -> ObliqueTree:
    """Random depth-``depth`` regression trees for a continuous env outside the registry."""
    g = torch.Generator().manual_seed(seed)
    n_nodes, n_leaves = 2**depth - 1, 2**depth
    weight = torch.randn(n_trees, n_nodes, spec.observation_dim, generator=g)
    threshold = 0.1 * torch.randn(n_trees, n_nodes, generator=g)
    low, high = torch.tensor(spec.action_low), torch.tensor(spec.action_high)
    leaf = low + (high - low) * torch.rand(n_trees, n_leaves, spec.action_dim, generator=g)
    return ObliqueTree(weight, threshold, leaf, kind="regression")


def _timed(fn):
    start = time.perf_counter()
    result = fn()
    return time.perf_counter() - start, result


def custom_rows(args):
    """(d)-(f): a custom gymnasium id on the gymnasium pool and on EnvPool, a TorchRL env batched and
    copy by copy, EnvPool's MuJoCo; steps/s and the ratios of this run."""
    from torchrl.envs import GymEnv, StepCounter, TransformedEnv

    from torchrl_trees.envs import resolve_env
    from torchrl_trees.rollout import TorchRLRunner

    print(f"\nenvs outside the registry, {args.trees} depth-5 trees x {args.episodes} episodes unless said")
    gym_id = "LunarLanderContinuous-v3"
    env = resolve_env(gym_id)
    trees = random_trees(env.spec, args.trees)
    policy = TreePolicy(trees, env)
    evaluate(policy, env, episodes=2, seed=123, progress=False)  # warm-up
    t_pool, pooled = _timed(lambda: evaluate(policy, env, episodes=args.episodes, seed=0, progress=False))
    steps_pool = int(pooled.lengths.sum())
    t_n, steps_n, _ = plain_gym_loop(env, single_trees(trees), args.b_episodes, numpy_tree_call)
    print(f"(d) {gym_id}: gymnasium pool {t_pool:.2f}s, {steps_pool} steps ({steps_pool / t_pool:,.0f}/s), "
          f"mean R {float(pooled.mean_return.mean()):.1f}; (b') numpy-walk loop {steps_n / t_n:,.0f}/s: "
          f"pool/(b') {(steps_pool / t_pool) / (steps_n / t_n):.1f}x", flush=True)
    if _has_envpool(gym_id):
        evaluate(policy, env, episodes=2, seed=123, backend="envpool", progress=False)
        t_ep, ep = _timed(lambda: evaluate(policy, env, episodes=args.episodes, seed=0, backend="envpool",
                                           progress=False))
        steps_ep = int(ep.lengths.sum())
        print(f"    {gym_id} on EnvPool: {t_ep:.2f}s, {steps_ep} steps ({steps_ep / t_ep:,.0f}/s), mean R "
              f"{float(ep.mean_return.mean()):.1f}; per step {(t_pool / steps_pool) / (t_ep / steps_ep):.1f}x "
              f"the gymnasium pool, {(t_n / steps_n) / (t_ep / steps_ep):.1f}x (b')", flush=True)

    def make():
        return TransformedEnv(GymEnv("Pendulum-v1"), StepCounter())

    tenv = resolve_env(make)
    trees = make_trees("pendulum", args.trees)
    policy = TreePolicy(trees, tenv)
    k = args.torchrl_episodes
    TorchRLRunner().run(policy, tenv, episodes=2, seed=123, progress=False)  # warm-up
    t_old, old = _timed(lambda: TorchRLRunner(batched=False).run(policy, tenv, episodes=k, seed=0))
    t_new, new = _timed(lambda: TorchRLRunner().run(policy, tenv, episodes=k, seed=0))
    same = torch.equal(old.returns, new.returns) and torch.equal(old.observations, new.observations)
    steps = int(old.lengths.sum())
    print(f"(e) TransformedEnv(GymEnv('Pendulum-v1'), StepCounter()), {args.trees} trees x {k} episodes: "
          f"one by one {t_old:.2f}s ({steps / t_old:,.0f}/s), batched {t_new:.2f}s ({steps / t_new:,.0f}/s): "
          f"{t_old / t_new:.1f}x; same returns and observations: {same}", flush=True)
    t_full, full = _timed(lambda: evaluate(policy, tenv, episodes=args.episodes, seed=0, progress=False))
    steps_full = int(full.lengths.sum())
    print(f"    batched, {args.trees} trees x {args.episodes} episodes: {t_full:.2f}s ({steps_full / t_full:,.0f}/s), "
          f"{(steps_full / t_full) / (steps / t_old):.1f}x the one-by-one rate above", flush=True)
    if _has_envpool("Hopper-v5"):
        try:
            hopper = resolve_env("Hopper-v5")
        except Exception as err:  # gymnasium's MuJoCo not installed
            print(f"(f) Hopper-v5: skipped, gymnasium cannot make it ({type(err).__name__}); "
                  "pip install 'gymnasium[mujoco]'", flush=True)
            return
        policy = TreePolicy(random_trees(hopper.spec, args.trees), hopper)
        t_g, g = _timed(lambda: evaluate(policy, hopper, episodes=args.episodes, seed=0, progress=False))
        t_e, e = _timed(lambda: evaluate(policy, hopper, episodes=args.episodes, seed=0, backend="envpool",
                                         progress=False))
        sg, se = int(g.lengths.sum()), int(e.lengths.sum())
        print(f"(f) Hopper-v5: gymnasium pool {sg / t_g:,.0f}/s, EnvPool {se / t_e:,.0f}/s: "
              f"{(t_g / sg) / (t_e / se):.1f}x per step", flush=True)


def _has_envpool(gym_id: str) -> bool:
    try:
        import envpool
    except ImportError:
        return False
    return gym_id in envpool.list_all_envs()


if __name__ == "__main__":  # guard: the async run spawns worker processes
    main()
