"""OPCT fit time and training score: torch batched grower vs scikit-learn CART, same data, same run.

Data: 30,000 labelled observations of (a) CartPole-v1 (4 features, 2 classes) and (b) Pendulum-v1
(3 features, 1 continuous action): the shipped oracle (``torchrl_trees.oracles.load_oracle``) is
rolled out in gymnasium with 20 % random actions (so that the data covers more than the perfect
trajectory) and labels every visited state. ``--synthetic`` (or no shipped oracle) uses a fixed
hand-written controller instead (CartPole: a linear LQR-like rule; Pendulum: energy-shaping
swing-up + PD balance).

Run: ``.venv/bin/python benchmarks/opct_fit.py [--repeats 3] [--depths 1 3 5 10]
[--kernel-threads 1 auto] [--variants tol=0.05 ...]``.
Prints one row per (env, depth, n_trees, fitter): median wall-clock and CPU fit time, training
accuracy / R² (best and mean over the T trees), and the ratio of the spyct time (spyct 1.0's OPCT, the
paper's fitter, built by ``benchmarks/reference/build_spyct.py``: T trees one after another, one
``spyct.Model(max_depth=d, num_trees=1)`` each, as the paper's code fits them, measured in the same run
on the same data) to our wall-clock time; where spyct cannot be imported those columns say "not
measured". A
``torch`` row times the pure-torch backend (one run) against the default compiled kernel, and
``cart`` rows time scikit-learn's CART on the same data. ``--kernel-threads`` times the compiled
kernel on each listed thread count (``auto``: fit_opct's default, the available CPUs) in the same
run and checks that the trees are identical; ``--variants`` adds rows with other OPCT
hyperparameters (e.g. ``tol=0.05``, ``max_iter=30``), whose trees may differ: compare their scores.
"""

from __future__ import annotations

import argparse
import importlib
import os
import statistics
import sys
import time
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from reference.paper_loop import fit_spyct, load_spyct

from torchrl_trees.fitting import _kernel, fit_cart, fit_opct
from torchrl_trees.native import build as native

NOT_MEASURED = "not measured"


def spyct_fit(spyct, x: np.ndarray, y: np.ndarray, depth: int, n_trees: int, task: str) -> None:
    """``n_trees`` spyct OPCTs one after another, as the paper's loop fits them (``paper_loop.fit_spyct``)."""
    for seed in range(n_trees):
        fit_spyct(spyct, x, y, depth=depth, discrete=task == "classification", seed=seed)


def cartpole_controller(obs: np.ndarray) -> np.ndarray:
    """LQR-like linear rule: push right iff k·[x, v, θ, ω] > 0."""
    k = np.array([0.5, 1.0, 18.0, 3.0])
    return (obs @ k > 0).astype(np.int64)


def pendulum_controller(obs: np.ndarray) -> np.ndarray:
    """Energy-shaping swing-up far from upright, PD balance near it; torque in [-2, 2]."""
    cos, sin, omega = obs[..., 0], obs[..., 1], obs[..., 2]
    theta = np.arctan2(sin, cos)
    energy = 0.5 * omega**2 + 10.0 * (cos - 1.0)  # 0 at the upright rest point (g = 10, m = l = 1)
    swing = -1.5 * energy * np.sign(omega * cos + 1e-9)
    balance = -10.0 * theta - 2.0 * omega
    u = np.where(cos > 0.85, balance, swing)
    return np.clip(u, -2.0, 2.0)[..., None].astype(np.float32)


def collect(env_id: str, controller, n: int, seed: int, explore: float = 0.2):
    """Roll ``controller`` out in gymnasium (with ``explore`` random actions); label every state."""
    env = gym.make(env_id)
    rng = np.random.default_rng(seed)
    env.action_space.seed(seed)
    obs, _ = env.reset(seed=seed)
    xs = []
    while len(xs) < n:
        xs.append(obs)
        act = controller(obs[None])[0]
        if rng.random() < explore:
            act = env.action_space.sample()
        obs, _, term, trunc, _ = env.step(act)
        if term or trunc:
            obs, _ = env.reset()
    x = np.asarray(xs, dtype=np.float32)
    return x, controller(x)


def oracle_controller(name: str):
    """The shipped oracle as ``numpy obs [B, D] -> action``, or None when there is none."""
    try:
        load_oracle = importlib.import_module("torchrl_trees.oracles").load_oracle
        actor = load_oracle(name)
    except Exception as err:  # no oracle layer / checkpoint yet: the synthetic controller
        warnings.warn(f"load_oracle({name!r}) failed ({err}); using the synthetic controller", stacklevel=1)
        return None
    from tensordict import TensorDict

    def act(obs: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            o = torch.as_tensor(np.asarray(obs, dtype=np.float32))
            return actor(TensorDict({"observation": o}, batch_size=[len(o)]))["action"].numpy()

    return act


def score(tree, x: torch.Tensor, y: torch.Tensor, task: str) -> list[float]:
    """Training accuracy (classification) or R² (regression) of each tree of the ensemble."""
    t = tree.weight.shape[0]
    out = tree(x.expand(t, *x.shape))
    if task == "classification":
        return (out.argmax(-1) == y).double().mean(-1).tolist()
    yy = y.reshape(len(y), -1).double()
    ss_res = ((out.double() - yy) ** 2).sum((-2, -1))
    ss_tot = ((yy - yy.mean(0)) ** 2).sum()
    return (1 - ss_res / ss_tot).tolist()


def timed(fn, repeats: int):
    """Median wall-clock and median process-CPU seconds of ``repeats`` calls, and the last result.

    On a shared machine the wall clock includes waiting for a core; CPU time does not.
    """
    walls, cpus, result = [], [], None
    for _ in range(repeats):
        c0, t0 = time.process_time(), time.perf_counter()
        result = fn()
        walls.append(time.perf_counter() - t0)
        cpus.append(time.process_time() - c0)
    return (statistics.median(walls), statistics.median(cpus)), result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--n", type=int, default=30_000)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--depths", type=int, nargs="+", default=[1, 3, 5, 10])
    parser.add_argument("--trees", type=int, nargs="+", default=[1, 10])
    parser.add_argument("--envs", nargs="+", default=["cartpole", "pendulum"])
    parser.add_argument("--threads", type=int, default=1, help="torch intra-op threads (default 1)")
    parser.add_argument("--synthetic", action="store_true", help="label with the hand-written controllers")
    parser.add_argument("--backend", default="auto", choices=["auto", "c", "torch"], help="fit_opct backend")
    parser.add_argument("--kernel-threads", nargs="+", default=["1", "auto"],
                        help="kernel thread counts to time side by side ('auto': the default)")
    parser.add_argument("--variants", nargs="*", default=[],
                        help="extra rows with OPCT hyperparameters KEY=VALUE[,KEY=VALUE] (auto threads)")
    parser.add_argument(
        "--no-torch-row", action="store_true",
        help="skip the extra row timing fit_opct(backend='torch') for the largest T (1 repeat)",
    )
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    warnings.filterwarnings("ignore", message="Sparse CSR tensor support is in beta")

    setups = {
        "cartpole": ("CartPole-v1", cartpole_controller, "classification"),
        "pendulum": ("Pendulum-v1", pendulum_controller, "regression"),
    }
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(
        f"torch {torch.__version__}, threads={torch.get_num_threads()}, cores={os.cpu_count()}, "
        f"load average {load:.1f}, N={args.n}, repeats={args.repeats}, backend={args.backend}"
    )
    warm = (torch.randn(50, 3), torch.arange(50) % 2)
    fit_opct(*warm, depth=1, seed=0, backend=args.backend)  # builds the kernel once
    if args.backend != "torch":
        kernel = native.build(_kernel.SOURCE)
        print(f"kernel {kernel.path.name} ({kernel.compiler_version or 'prebuilt'}; {' '.join(native.FLAGS)})")
    fit_cart(*warm, depth=1, seed=0)
    spyct, spyct_about = load_spyct()
    print(f"spyct reference: {spyct_about if spyct is not None else NOT_MEASURED + ' (' + spyct_about + ')'}")
    print(
        f"{'env':9} {'depth':>5} {'T':>3} {'fitter':9} {'wall ms':>8} {'cpu ms':>7} {'score (best/mean)':>18} "
        f"{'spyct T x ms':>13} {'ratio':>6}"
    )
    for env_name in args.envs:
        env_id, controller, task = setups[env_name]
        oracle = None if args.synthetic else oracle_controller(env_name)
        source = "shipped oracle" if oracle is not None else "synthetic controller"
        x_np, y_np = collect(env_id, oracle or controller, args.n, seed=0)
        x = torch.as_tensor(x_np)
        y = torch.as_tensor(y_np)
        print(f"# {env_name}: {env_id}, labels from the {source}, x {tuple(x.shape)}, y {tuple(y.shape)}")
        for depth in args.depths:
            for n_trees in args.trees:
                t_spyct = None
                if spyct is not None:
                    (t_spyct, _), _ = timed(lambda x=x_np, y=y_np, d=depth, t=n_trees, k=task: spyct_fit(spyct, x, y, d, t, k),
                                            args.repeats)
                settings = [(f"opct k{k}", {"kernel_threads": None if k == "auto" else int(k)})
                            for k in args.kernel_threads]
                settings += [(v.replace("split_subsample", "sub").replace("score_tol", "stol")[:9], {key: float(val) if "." in val or "e" in val else int(val)
                                      for key, val in (kv.split("=") for kv in v.split(","))})
                             for v in args.variants]
                reference = None
                for label, extra in settings:
                    t_opct, tree = timed(
                        lambda x=x, y=y, task=task, d=depth, t=n_trees, extra=extra: fit_opct(
                            x, y, depth=d, n_trees=t, task=task, seed=0, backend=args.backend, **extra
                        ),
                        args.repeats,
                    )
                    same = ""
                    if label.startswith("opct"):
                        reference = reference or tree
                        same = "" if all(torch.equal(getattr(tree, k), getattr(reference, k))
                                         for k in ("weight", "threshold", "leaf_value")) else " TREES DIFFER"
                    s = score(tree, x, y, task)
                    ref = (f"{1e3 * t_spyct:13.0f} {t_spyct / t_opct[0]:5.1f}x" if t_spyct is not None
                           else f"{NOT_MEASURED:>13}")
                    print(
                        f"{env_name:9} {depth:5d} {n_trees:3d} {label:9} {1e3 * t_opct[0]:8.1f} {1e3 * t_opct[1]:7.1f} "
                        f"{max(s):8.4f}/{statistics.mean(s):.4f} {ref}{same}"
                    )
            if not args.no_torch_row and args.backend != "torch":
                t_max = max(args.trees)
                t_torch, tree = timed(
                    lambda x=x, y=y, task=task, d=depth, t=t_max: fit_opct(
                        x, y, depth=d, n_trees=t, task=task, seed=0, backend="torch"
                    ),
                    1,
                )
                s = score(tree, x, y, task)
                print(
                    f"{env_name:9} {depth:5d} {t_max:3d} {'torch':9} {1e3 * t_torch[0]:8.1f} {1e3 * t_torch[1]:7.1f} "
                    f"{max(s):8.4f}/{statistics.mean(s):.4f}   (fit_opct backend='torch', 1 run)"
                )
            t_cart, cart = timed(
                lambda x=x, y=y, task=task, d=depth: fit_cart(x, y, depth=d, task=task, seed=0),
                args.repeats,
            )
            s = score(cart, x, y, task)
            print(
                f"{env_name:9} {depth:5d} {1:3d} {'cart':9} {1e3 * t_cart[0]:8.1f} {1e3 * t_cart[1]:7.1f} "
                f"{max(s):8.4f}/{statistics.mean(s):.4f}"
            )


if __name__ == "__main__":
    main()
