"""The paper's ITER loop as its own code runs it, with spyct's OPCT: the reference of ``iteration.py``.

What the paper's code does (its ITER utilities: ``make_opct_class`` / ``make_opct_reg``,
``get_best_class_opct``, ``eval_opct_class`` / ``eval_opct_reg``, ``new_samples_discrete``), step
for step:

- base data: the oracle's own episodes in gymnasium, one oracle call per step, until ``n_base``
  samples;
- each iteration, ``n_trees`` times: fit one OPCT with ``spyct.Model(max_depth=depth,
  num_trees=1)`` (every other hyperparameter at spyct's default) on all samples so far, the actions
  one-hot encoded for classification (columns: the classes present, as ``OneHotEncoder`` does) or
  a column for regression; then run ``episodes`` gymnasium episodes with it, one
  ``model.predict(obs.reshape(1, -1))`` per step (``argmax`` for a discrete action), keeping every
  visited observation;
- then ``n_samp`` observations drawn from the episodes of the best tree so far (Algorithm 1) are
  labelled by the oracle in one call and added to the data.

What differs from the paper's code, on purpose: the oracle is this repository's
(``torchrl_trees.oracles.load_oracle``, the same actor our ``distill`` uses; the paper called SB3's
``predict``); the episodes run on gymnasium (the paper: gym), the same seeded initial states for
every candidate of an iteration (the paper: unseeded ``env.reset()``); spyct gets a
``random_state`` per tree (the paper left it unseeded); the observations are kept in a list of
arrays rather than a pandas frame. None of these changes the work per step.

spyct itself comes from ``build_spyct.py``'s build (``_build/lib``) or the environment
(:func:`load_spyct`).
"""

from __future__ import annotations

import importlib
import json
import statistics
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from types import ModuleType

import gymnasium as gym
import numpy as np
import torch
from tensordict import TensorDict

import torchrl_trees.envs  # noqa: F401  (registers CartPoleSwingUp-v1 with gymnasium)
from torchrl_trees.envs import ENVS

#: where build_spyct.py puts the importable package
DEFAULT_LIB = Path(__file__).resolve().parent / "_build" / "lib"


def load_spyct(lib: Path | None = DEFAULT_LIB) -> tuple[ModuleType | None, str]:
    """spyct from ``lib`` (``build_spyct.py``'s build) or else the environment.

    Returns ``(module, description)``, or ``(None, why)`` when spyct cannot be imported.
    """
    if lib is not None and (Path(lib) / "spyct").is_dir() and str(lib) not in sys.path:
        sys.path.insert(0, str(lib))
    try:
        spyct = importlib.import_module("spyct")
        spyct.Model  # noqa: B018  (the class the loop needs)
    except Exception as err:  # not built, built for another Python, a broken build: no reference
        return None, (f"spyct cannot be imported ({type(err).__name__}: {err}); build it with "
                      "`python benchmarks/reference/build_spyct.py`")
    info_file = Path(spyct.__file__).with_name("BUILD_INFO.json")
    if info_file.exists():
        info = json.loads(info_file.read_text())
        return spyct, f"spyct 1.0 @ {info['commit'][:7]} (Cython {info['cython']}) from {Path(spyct.__file__).parent}"
    return spyct, f"spyct {getattr(spyct, '__version__', '?')} from {Path(spyct.__file__).parent}"


@dataclass
class Round:
    """One iteration of the reference loop: seconds of its three steps, env steps, returns."""

    fit_time: float
    eval_time: float
    label_time: float
    env_steps: int
    mean_return: float  # over the candidates
    best_return: float  # the best candidate's


@dataclass
class PaperRun:
    """The reference loop's timings: the base data's collection and one :class:`Round` per iteration."""

    sampling_time: float
    sampling_steps: int
    rounds: list[Round] = field(default_factory=list)
    best_return: float = float("-inf")  # the best tree's selection return (as Algorithm 1 keeps it)

    @property
    def fit(self) -> float:
        return statistics.median(r.fit_time for r in self.rounds)

    @property
    def eval(self) -> float:
        return statistics.median(r.eval_time for r in self.rounds)

    @property
    def label(self) -> float:
        return statistics.median([r.label_time for r in self.rounds if r.label_time > 0] or [0.0])

    @property
    def per_iteration(self) -> float:
        """Median fit + median evaluation + median labelling, as ``iteration.py`` sums ours."""
        return self.fit + self.eval + self.label

    @property
    def total(self) -> float:
        """The whole run without a final test: base data and every iteration."""
        return self.sampling_time + sum(r.fit_time + r.eval_time + r.label_time for r in self.rounds)

    @property
    def steps_per_round(self) -> float:
        return statistics.fmean(r.env_steps for r in self.rounds)


def oracle_one(oracle, discrete: bool) -> Callable[[np.ndarray], object]:
    """The oracle on one gymnasium observation, as the paper's code called SB3's ``predict``."""

    def act(obs: np.ndarray):
        with torch.no_grad():
            td = TensorDict({"observation": torch.as_tensor(obs, dtype=torch.float32)[None]}, batch_size=[1])
            a = oracle(td)["action"][0]
        return int(a) if discrete else a.numpy()

    return act


def oracle_labels(oracle, obs: np.ndarray, discrete: bool) -> np.ndarray:
    """One batched oracle call (the paper's ``new_samples_*``; ``distill`` labels the same way)."""
    with torch.no_grad():
        td = TensorDict({"observation": torch.as_tensor(obs, dtype=torch.float32)}, batch_size=[len(obs)])
        a = oracle(td)["action"]
    return a.reshape(len(obs)).numpy().astype(np.int64) if discrete else a.reshape(len(obs), -1).numpy()


def fit_spyct(spyct: ModuleType, x: np.ndarray, y: np.ndarray, *, depth: int, discrete: bool,
              seed: int) -> Callable[[np.ndarray], object]:
    """One spyct OPCT with the paper's settings; returns its per-observation policy (one ``predict``)."""
    model = spyct.Model(max_depth=depth, num_trees=1, random_state=int(seed))  # a Python int, or unseeded
    if discrete:
        classes = np.unique(y)
        model.fit(x, (y[:, None] == classes[None, :]).astype(int))  # OneHotEncoder's columns

        def act(obs: np.ndarray) -> int:
            return int(classes[np.argmax(model.predict(obs.reshape(1, -1)), axis=1)[0]])
    else:
        model.fit(x, y.reshape(len(x), -1))

        def act(obs: np.ndarray) -> np.ndarray:
            return model.predict(obs.reshape(1, -1))[0]

    return act


def episodes(env: gym.Env, act: Callable, seeds: list[int]) -> tuple[list[np.ndarray], float, int]:
    """The paper's evaluation loop: one policy call per step. Visited observations, mean return, steps."""
    observations, total = [], 0.0
    for s in seeds:
        obs, _ = env.reset(seed=s)
        while True:
            observations.append(obs)
            obs, reward, terminated, truncated, _ = env.step(act(obs))
            total += float(reward)
            if terminated or truncated:
                break
    return observations, total / len(seeds), len(observations)


def paper_iter(spyct: ModuleType, oracle, name: str, *, depth: int, n_base: int = 20_000, n_samp: int = 1_000,
               iterations: int = 10, n_trees: int = 10, n_episodes: int = 100, seed: int = 0) -> PaperRun:
    """Run ITER the paper's way (see the module docstring) and time each step.

    ``name``: a registry env (``torchrl_trees.envs.ENVS``); ``oracle``: its actor (``load_oracle``).
    The loop runs iterations ``0 .. iterations``, labelling after all but the last, as ``distill``.
    """
    spec = ENVS[name]
    discrete = spec.discrete
    env = gym.make(spec.gym_id)
    rng = np.random.default_rng(seed)
    # ---- base data: the oracle's episodes, one oracle call per step
    t0 = time.perf_counter()
    act = oracle_one(oracle, discrete)
    xs, ys, k = [], [], 0
    while len(xs) < n_base:
        obs, _ = env.reset(seed=seed * 1_000_003 + k)
        k += 1
        while len(xs) < n_base:
            a = act(obs)
            xs.append(obs)
            ys.append(a)
            obs, _, terminated, truncated, _ = env.step(a)
            if terminated or truncated:
                break
    x = np.asarray(xs, dtype=np.float32)
    y = np.asarray(ys, dtype=np.int64) if discrete else np.asarray(ys, dtype=np.float32).reshape(len(xs), -1)
    run = PaperRun(sampling_time=time.perf_counter() - t0, sampling_steps=len(xs))
    best_visited = None
    for i in range(iterations + 1):
        seeds = [seed * 1_000_003 + 500_000 + 1_000 * i + e for e in range(n_episodes)]
        fit_time = eval_time = 0.0
        steps, returns, visits = 0, [], []
        for _ in range(n_trees):
            t0 = time.perf_counter()
            policy = fit_spyct(spyct, x, y, depth=depth, discrete=discrete,
                               seed=int(rng.integers(2**31 - 1)))
            t1 = time.perf_counter()
            visited, mean_return, n = episodes(env, policy, seeds)
            eval_time += time.perf_counter() - t1
            fit_time += t1 - t0
            steps += n
            returns.append(mean_return)
            visits.append(visited)
        j = int(np.argmax(returns))
        if returns[j] > run.best_return:
            run.best_return, best_visited = returns[j], visits[j]
        label_time = 0.0
        if i < iterations:
            t0 = time.perf_counter()
            pool = np.asarray(best_visited, dtype=np.float32)
            new = pool[rng.choice(len(pool), size=min(n_samp, len(pool)), replace=False)]
            labels = oracle_labels(oracle, new, discrete)
            x = np.concatenate([x, new])
            y = np.concatenate([y, labels])
            label_time = time.perf_counter() - t0
        run.rounds.append(Round(fit_time=fit_time, eval_time=eval_time, label_time=label_time, env_steps=steps,
                                mean_return=float(np.mean(returns)), best_return=float(returns[j])))
    env.close()
    return run
