"""Batched evaluation: ``T`` policies (an ensemble of trees, or one actor) × ``E`` episodes in one rollout.

:func:`evaluate` runs every ensemble member on the same ``E`` initial states (common random numbers:
episode ``e`` of every member starts from the same state for a given seed, which makes picking the
best of ``T`` trees fair), all ``T × E`` environments stepped together. Every environment runs exactly
one complete episode; a finished one stops contributing (its steps are masked) and the rollout ends
when the last one finishes, so there is no "first ``E`` episodes to finish" bias towards short
episodes.

Environments with a pure-torch implementation (:data:`torchrl_trees.envs.factory.TORCH_ENVS`) are
stepped as one batched env (``step_tensors`` with an active mask: once at most half of the envs
run, only their dynamics are computed); the others (LunarLander) as ``T × E`` gymnasium envs of
which only the unfinished ones are stepped, in this process or in worker processes.
A :class:`~torchrl_trees.modules.TreePolicy` on one of those envs runs fused by default
(``backend="fused"``, :mod:`torchrl_trees._fused`): each episode start to finish in one compiled C
loop (observe, route, step), split between threads, from the torch backend's initial states and
with its dynamics copied expression by expression, 9-38x faster than the batched torch step
(``benchmarks/evaluation.py``), whose cost is op dispatch. ``backend="envpool"`` (opt-in, ``pip install "torchrl-trees[envpool]"``) steps registry envs EnvPool
implements in EnvPool's C++ threads, several times faster than gymnasium for LunarLander's Box2D,
again only the unfinished ones. A gymnasium vector env does not fit: with autoreset disabled it
refuses to step a finished sub-env, with autoreset it keeps simulating episodes nobody uses. ``backend="gym"`` runs
any env on gymnasium itself: the yardstick for oracles (true env reward, gymnasium's own physics).
Any other env (:func:`~torchrl_trees.envs.resolve_env`) runs as ``T × E`` independent copies of which
only the unfinished ones are stepped: gymnasium envs in the same pool, a user's TorchRL env as a list
of copies stepped one by one (generic, and as slow as that env).

Both backends refuse invalid actions of running envs before stepping
(:func:`~torchrl_trees.envs.check_action`): an index outside ``0..n-1``, a float index, a one-hot
row without exactly one 1, a NaN.
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass

import numpy as np
import torch
from tensordict import TensorDict
from tqdm.auto import tqdm

from torchrl_trees import _fused, _native
from torchrl_trees.envs import make_env, resolve_env
from torchrl_trees.envs._envpool import EnvPoolPool, envpool_has, import_envpool
from torchrl_trees.envs._gym_pool import GymEnvPool
from torchrl_trees.envs.actions import check_action
from torchrl_trees.envs.factory import TORCH_ENVS

__all__ = ["EvaluationResult", "check_backend", "evaluate", "policy_ensemble_size"]

logger = logging.getLogger(__name__)

VECTORIZATIONS = ("sync", "async")
BACKENDS = ("auto", "torch", "fused", "gym", "envpool")


@dataclass
class EvaluationResult:
    """What :func:`evaluate` measured, for ``T`` ensemble members × ``E`` episodes.

    Attributes:
        returns: undiscounted episode returns, ``float64 [T, E]``.
        lengths: episode lengths (steps), ``int64 [T, E]``.
        observations: the observations at which the policy acted, ``float32 [N, D]``
            (``N = lengths.sum()``), flat and ordered by member, then episode, then step; the reset
            observation is included, the observation after the last step is not. ``None`` when
            ``record_observations=False``.
        member: ensemble member of each observation, ``int64 [N]`` (or ``None``).
        episode: episode index ``e`` (in ``0..E-1``) of each observation, ``int64 [N]`` (or ``None``).

    Example:
        >>> from torchrl_trees import ObliqueTree, TreePolicy, make_env
        >>> push = lambda t: ObliqueTree(torch.tensor([[0.0, 0.0, 1.0, t]]), torch.zeros(1), torch.eye(2))
        >>> trees = ObliqueTree.stack([push(0.0), push(0.5), push(1.0)])     # an ensemble of 3 trees
        >>> result = evaluate(TreePolicy(trees, make_env("cartpole")), "cartpole", episodes=10, seed=0)
        >>> result.returns.shape, result.mean_return.shape
        (torch.Size([3, 10]), torch.Size([3]))
        >>> result.member_observations(2).shape[0] == int(result.lengths[2].sum())
        True
    """

    returns: torch.Tensor
    lengths: torch.Tensor
    observations: torch.Tensor | None = None
    member: torch.Tensor | None = None
    episode: torch.Tensor | None = None

    @property
    def ensemble_size(self) -> int:
        """``T``, the number of ensemble members (1 for a plain actor)."""
        return self.returns.shape[0]

    @property
    def episodes(self) -> int:
        """``E``, the number of episodes per member."""
        return self.returns.shape[1]

    @property
    def mean_return(self) -> torch.Tensor:
        """Mean return per member, ``float64 [T]``."""
        return self.returns.mean(-1)

    @property
    def std_return(self) -> torch.Tensor:
        """Standard deviation of the return per member, ``float64 [T]``."""
        return self.returns.std(-1)

    def member_observations(self, t: int) -> torch.Tensor:
        """The observations member ``t`` visited, ``[N_t, D]`` (``N_t = lengths[t].sum()``)."""
        if self.observations is None:
            raise ValueError("no observations were recorded; evaluate(..., record_observations=True)")
        if not -self.ensemble_size <= t < self.ensemble_size:
            raise IndexError(f"member {t} out of range for an ensemble of {self.ensemble_size}")
        t = t % self.ensemble_size
        offsets = torch.cat((self.lengths.new_zeros(1), self.lengths.sum(-1).cumsum(0)))
        return self.observations[offsets[t] : offsets[t + 1]]


def policy_ensemble_size(policy) -> int | None:
    """The ensemble size ``T`` a policy expects, or ``None`` if it takes a plain batch ``[*B, D]``.

    Looked up as ``policy.ensemble_shape`` or ``policy.ensemble_size``, else the ``ensemble_shape`` of
    the first submodule that has one (an :class:`~torchrl_trees.modules.ObliqueTree`, duck-typed so
    that this layer does not depend on the tree's module). A tree ensemble of shape
    ``(T,)`` expects observations ``[T, N, D]`` (tree ``t`` acts on row ``t``); any other actor
    (oracle, MLP, single tree) gets ``None``.
    """
    shape = getattr(policy, "ensemble_shape", None)
    if shape is None and isinstance(getattr(policy, "ensemble_size", None), int):
        shape = (policy.ensemble_size,) if policy.ensemble_size > 0 else ()
    if shape is None and hasattr(policy, "modules"):
        for module in policy.modules():
            module_shape = getattr(module, "ensemble_shape", None)
            if isinstance(module_shape, torch.Size):
                shape = module_shape
                break
    if shape is None or len(shape) == 0:
        return None
    if len(shape) > 1:
        raise ValueError(
            f"evaluate supports a 1-D ensemble of trees, got ensemble shape {tuple(shape)}; "
            "flatten the ensemble first"
        )
    return int(shape[0])


def check_backend(backend: str, env) -> None:
    """Refuse a ``backend`` that cannot run ``env`` (anything :func:`~torchrl_trees.envs.resolve_env`
    takes), before any work: ``ValueError`` (``ImportError`` for EnvPool when it is not installed)
    saying what to use instead.

    >>> check_backend("fused", "lunarlander")
    Traceback (most recent call last):
    ...
    ValueError: backend='fused' runs the registry's ...; lunarlander has no fused kernel, use backend='auto'
    """
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
    resolved = resolve_env(env)
    spec = resolved.spec
    if resolved.kind != "registry" and backend != "auto":
        raise ValueError(f"{spec.name} is not a registry env: it runs on its own implementation, "
                         f"backend must be 'auto', got {backend!r}")
    if backend == "envpool":
        import_envpool()  # a clear ImportError with the install command
        if not envpool_has(spec.gym_id):
            raise ValueError(f"EnvPool has no {spec.gym_id!r} ({spec.name}); use backend='auto' "
                             "or 'gym' for this env")
    if backend == "fused" and spec.name not in _fused.ENV_IDS:
        raise ValueError(f"backend='fused' runs the registry's {', '.join(sorted(_fused.ENV_IDS))}; "
                         f"{spec.name} has no fused kernel, use backend='auto'")


def evaluate(
    policy,
    env_name: str,
    *,
    episodes: int,
    seed: int,
    record_observations: bool = True,
    backend: str = "auto",
    vectorization: str = "sync",
    num_workers: int | None = None,
    device: str | torch.device = "cpu",
    progress: bool = True,
) -> EvaluationResult:
    """Run ``episodes`` complete episodes per ensemble member of ``policy`` in one batched rollout.

    Args:
        policy: a ``TensorDictModule`` reading ``"observation"`` and writing ``"action"`` (a
            ``TreePolicy``, an oracle, any TorchRL actor), used deterministically as given. If it
            holds an ensemble of ``T`` trees (see :func:`policy_ensemble_size`), it is called on
            observations ``[T, E, D]`` and must return actions ``[T, E]`` (discrete) or
            ``[T, E, A]``; otherwise on ``[E, D]``.
        env_name: a key of :data:`torchrl_trees.envs.ENVS`, or any env
            :func:`~torchrl_trees.envs.resolve_env` accepts (gymnasium id or ``Env``, TorchRL
            ``EnvBase``, a constructor; a :class:`~torchrl_trees.envs.ResolvedEnv` for one with
            an explicit step limit or threshold).
        episodes: ``E``, episodes per member (every member gets the same ``E`` initial states).
        seed: the one seeding rule: ``seed`` alone fixes the ``E`` initial states, and episode
            ``e`` of every member starts from the ``e``-th of them (the same ``seed`` and
            ``episodes`` give the same episodes and, for a deterministic policy, the same result).
            Torch and fused backends: the states are
            ``make_env(env_name, backend="torch", seed=seed).sample_initial_state(E)`` (the env's
            ``torch.Generator`` seeded with ``seed``). Gym backend: episode ``e`` starts from
            ``reset(seed=s[e])`` with ``s = numpy.random.SeedSequence(seed).generate_state(E)``
            (so ``s[e]`` depends on ``seed`` and ``e`` only). EnvPool backend: episode ``e`` is
            EnvPool's env with ``env_seed = s[e] >> 1`` (the same ``s``, halved to fit EnvPool's
            ``int32``). The backends draw their states (and any in-episode randomness) with
            different generators: for one seed they run different episodes from the same
            distribution. Other envs follow the gym rule: episode ``e`` starts from
            ``reset(seed=s[e])`` (TorchRL envs: ``set_seed(s[e])``, then ``reset()``). Use seeds a
            training run never used.
        record_observations: also return the visited observations (see :class:`EvaluationResult`).
        backend: ``"auto"`` (``"fused"`` for a float32 ``TreePolicy`` on a torch env when the C
            compiler is there, else torch where it exists, else gym), ``"torch"``, ``"fused"``
            (the torch backend's episodes, each run in C; it may end an episode differently where
            libm's and torch's ``sin``/``cos`` differ in the last bit of a chaotic trajectory, or
            where a projection lies within float32 rounding of its threshold: the kernel projects
            in float64),
            ``"gym"`` (``gym.make`` envs
            with their ``TimeLimit``: gymnasium's own physics and reward, the yardstick for
            oracles) or ``"envpool"`` (EnvPool's C++ implementation of the env's gymnasium id,
            for registry envs EnvPool has; needs ``pip install "envpool>=1.2.5,<1.3"``).
            Envs outside the registry take ``"auto"`` (their own implementation).
        vectorization: for the gym backend, ``"sync"`` (in this process) or ``"async"``
            (``num_workers`` worker processes, default one per CPU core, each stepping a chunk of
            the envs; needs a ``__main__`` guard in scripts). Either way only unfinished envs step.
        num_workers: worker processes for ``vectorization="async"``; for ``backend="envpool"``,
            EnvPool's threads, for ``"fused"`` the kernel's (default: the cores this process may
            run on).
        device: device of the torch env and of the observations handed to the policy.
        progress: show a tqdm bar (it appears only if the evaluation takes more than 2 s).

    Returns:
        An :class:`EvaluationResult` with ``returns`` and ``lengths`` ``[T, E]`` (``T = 1`` for a
        plain actor).

    Raises:
        ValueError: for bad arguments, or when the policy gives a running env an invalid action
            (see :func:`~torchrl_trees.envs.check_action`).

    Example:
        >>> import torch
        >>> from tensordict.nn import TensorDictModule
        >>> push_right = TensorDictModule(
        ...     lambda obs: torch.ones(obs.shape[:-1], dtype=torch.int64),
        ...     in_keys=["observation"], out_keys=["action"])
        >>> result = evaluate(push_right, "cartpole", episodes=5, seed=0)
        >>> result.returns.shape, bool((result.returns < 20).all())
        (torch.Size([1, 5]), True)
        >>> evaluate(push_right, "cartpole", episodes=5, seed=0, backend="gym").returns.shape
        torch.Size([1, 5])
    """
    resolved = resolve_env(env_name)
    spec = resolved.spec
    if not isinstance(episodes, int) or isinstance(episodes, bool) or episodes < 1:
        raise ValueError(f"episodes must be a positive int, got {episodes!r}")
    if vectorization not in VECTORIZATIONS:
        raise ValueError(f"vectorization must be one of {VECTORIZATIONS}, got {vectorization!r}")
    check_backend(backend, resolved)
    fused = None
    on_cpu = torch.device(device).type == "cpu"
    if backend in ("auto", "fused") and resolved.kind == "registry" and on_cpu:
        fused = _fused.fused_policy(policy, spec.name)
    if backend == "fused":  # check_backend refused it for envs outside the registry
        if fused is None:
            why = (_fused.why_not(policy, spec.name) if on_cpu
                   else f"device={device!r}; the kernel runs on the CPU")
            raise ValueError(
                f"backend='fused' runs a TreePolicy of a float32 tree (or 1-D ensemble) on the CPU, "
                f"on one of {sorted(_fused.ENV_IDS)}; here {why}. Use backend='auto' or 'torch'")
        if _fused.load() is None:
            raise RuntimeError(f"backend='fused': the compiled rollout kernel is unavailable "
                               f"({_fused.unavailable_reason()}); {_native.FIX}, or use "
                               "backend='auto' or 'torch'")
    if backend == "auto":
        if fused is not None and _fused.load() is not None:
            backend = "fused"
        else:
            if fused is not None:
                _fused.warn_unavailable()
            backend = "torch" if spec.name in TORCH_ENVS and resolved.kind == "registry" else "gym"
    if backend == "fused":
        return _evaluate_fused(spec, fused, episodes, seed, record_observations, num_workers)
    ens = policy_ensemble_size(policy)
    t_size = ens or 1
    n = t_size * episodes

    rows, cols = (t_size, episodes) if ens is not None else (1, n)

    def call(obs: torch.Tensor) -> torch.Tensor:
        """Policy on ``obs [rows, c, D]`` -> actions ``[rows, c, *A]``."""
        c, d = obs.shape[1], obs.shape[-1]
        shape = (rows, c) if ens is not None else (c,)
        td = TensorDict(observation=obs.reshape(*shape, d), batch_size=shape)
        action = policy(td)["action"]
        if tuple(action.shape[: len(shape)]) != shape:
            raise ValueError(
                f"the policy returned actions of shape {tuple(action.shape)} for observations of "
                f"shape {tuple(td['observation'].shape)}; expected a leading {shape}"
            )
        return action.reshape(rows, c, *action.shape[len(shape) :])

    def act(obs: torch.Tensor, active: torch.Tensor) -> torch.Tensor:
        """Actions ``[N]`` / ``[N, A]`` for ``obs [N, D]``; only active rows matter.

        Once at most half of some member's envs are still running, the policy sees only the
        running envs of each member (padded to the same count per member).
        """
        obs = obs.reshape(rows, cols, -1)
        running = active.reshape(rows, cols)
        width = int(running.sum(1).max())
        if width == 0 or 2 * width > cols:
            action = call(obs)
            return action.reshape(n, *action.shape[2:])
        idx = torch.argsort((~running).to(torch.int8), dim=1, stable=True)[:, :width]
        sub = call(obs.gather(1, idx.unsqueeze(-1).expand(-1, -1, obs.shape[-1])))
        full = sub.new_zeros(rows, cols, *sub.shape[2:])
        index = idx.reshape(rows, width, *([1] * (sub.ndim - 2))).expand_as(sub)
        return full.scatter_(1, index, sub).reshape(n, *sub.shape[2:])

    if resolved.kind == "torchrl":
        stepper = _TorchRLStepper(resolved, n, episodes, seed)
    elif resolved.kind == "gym":
        stepper = _GymFactoryStepper(resolved, n, episodes, seed, vectorization, num_workers)
    elif backend == "torch":
        stepper = _TorchStepper(spec.name, n, episodes, seed, device)
    elif backend == "envpool":
        stepper = _EnvPoolStepper(spec, n, episodes, seed, num_workers)
    else:  # (importing torchrl_trees.envs registered CartPoleSwingUp-v1 with gymnasium)
        stepper = _GymStepper(spec, n, episodes, seed, vectorization, num_workers)
    try:
        returns, lengths, visited = _rollout(
            stepper, act, n, spec, record_observations, progress, f"evaluate {spec.name}"
        )
    finally:
        stepper.close()
    result = EvaluationResult(
        returns=returns.reshape(t_size, episodes), lengths=lengths.reshape(t_size, episodes)
    )
    if record_observations:
        obs_all, active_all = visited  # [L, N, D], [L, N]
        keep = active_all.transpose(0, 1)  # [N, L]: env-major = member, then episode
        result.observations = obs_all.transpose(0, 1)[keep]
        env_id = torch.arange(n).repeat_interleave(result.lengths.reshape(-1))
        result.member = env_id // episodes
        result.episode = env_id % episodes
    logger.info(
        "evaluated %s: %d members x %d episodes, mean returns %s",
        spec.name, t_size, episodes, [round(float(r), 2) for r in result.mean_return],
    )
    return result


def _evaluate_fused(spec, arrays, episodes, seed, record, n_threads):
    """``backend="fused"``: the torch backend's episodes, each run start to finish in C."""
    t_size = arrays[0].shape[0]
    n = t_size * episodes
    env = make_env(spec.name, backend="torch", seed=seed)
    init = env.sample_initial_state(episodes).repeat(t_size, 1)  # the torch backend's states
    returns, lengths, observations = _fused.run(spec.name, init, episodes, arrays, spec.max_episode_steps,
                                                record_observations=record, n_threads=n_threads)
    result = EvaluationResult(returns=returns.reshape(t_size, episodes),
                              lengths=lengths.reshape(t_size, episodes))
    if record:
        env_id = torch.arange(n).repeat_interleave(lengths)
        result.observations, result.member, result.episode = observations, env_id // episodes, env_id % episodes
    logger.info(
        "evaluated %s (fused): %d members x %d episodes, mean returns %s",
        spec.name, t_size, episodes, [round(float(r), 2) for r in result.mean_return],
    )
    return result


def _check_env_output(spec, obs: torch.Tensor, reward: torch.Tensor | None, active: torch.Tensor,
                      step: int) -> None:
    """Refuse observations of the wrong size and non-finite observations or rewards, naming the env.

    A tree routes NaN to the left at every node and a NaN reward makes every return NaN: either
    would silently give meaningless results, so the env that produced them is named instead.
    """
    dim = len(spec.observation_names)
    if obs.shape[-1] != dim:
        raise ValueError(f"env {spec.name!r} returned observations of shape {tuple(obs.shape[1:])} at step "
                         f"{step}; its observation space says ({dim},). Fix the env's observations or "
                         "its observation_space")
    where = "reset" if step == 0 else f"step {step}"
    bad = active & ~torch.isfinite(obs).all(-1)
    if bool(bad.any()):
        i = int(bad.nonzero()[0])
        raise ValueError(f"env {spec.name!r} returned a non-finite observation at {where} of "
                         f"{int(bad.sum())} episode(s) (first: {obs[i].tolist()}); trees and oracles "
                         "cannot act on NaN or inf. Fix the env, or wrap it with a transform that "
                         "imputes those values")
    if reward is not None:
        bad = active & ~torch.isfinite(reward)
        if bool(bad.any()):
            raise ValueError(f"env {spec.name!r} returned a non-finite reward ({float(reward[bad][0])}) at "
                             f"{where} of {int(bad.sum())} episode(s): every return would be NaN. "
                             "Fix the env's reward")


def _rollout(stepper, act, n, spec, record, progress, desc):
    obs = stepper.reset()
    active = torch.ones(n, dtype=torch.bool)
    _check_env_output(spec, obs, None, active, 0)
    returns = torch.zeros(n, dtype=torch.float64)
    lengths = torch.zeros(n, dtype=torch.int64)
    obs_list, active_list = [], []
    bar = tqdm(total=spec.max_episode_steps, desc=desc, disable=not progress, delay=2.0, leave=False)
    with torch.no_grad(), bar:
        for _ in range(spec.max_episode_steps + 1):  # the env truncates at max_episode_steps
            if record:
                obs_list.append(obs.cpu())
                active_list.append(active.clone())
            action = act(obs, active)
            obs, reward, done = stepper.step(action, active)
            _check_env_output(spec, obs, reward, active, int(lengths.max()) + 1)
            returns += torch.where(active, reward, 0.0)
            lengths += active
            active &= ~done
            bar.update(1)
            if not bool(active.any()):
                break
        else:
            raise RuntimeError(f"{spec.name}: episodes did not end after max_episode_steps + 1 steps")
    visited = (torch.stack(obs_list), torch.stack(active_list)) if record else None
    return returns, lengths, visited


class _TorchStepper:
    """One batched pure-torch env of ``n = T × E`` envs; every member gets the same ``E`` states.

    Finished envs cost little: once at most half of them run, ``step_tensors`` computes the
    dynamics of the running ones only (and ``evaluate`` calls the policy on them only).
    """

    def __init__(self, name, n, episodes, seed, device):
        self.env = make_env(name, batch_size=n, backend="torch", device=device, seed=seed)
        self.n, self.episodes = n, episodes

    def reset(self):
        env = self.env
        states = env.sample_initial_state(self.episodes).repeat(self.n // self.episodes, 1)
        td = env.reset(TensorDict(state=states, batch_size=[self.n]), set_state=True)
        return td["observation"]

    def step(self, action, active):
        device = self.env.device
        obs, reward, done = self.env.step_tensors(action.to(device), active.to(device))
        return obs, reward.to("cpu", torch.float64), done.cpu()

    def close(self):
        pass


class _GymStepper:
    """``n = T × E`` gymnasium envs; env ``t·E + e`` is reset with the ``e``-th episode seed."""

    def __init__(self, spec, n, episodes, seed, vectorization, num_workers):
        self.spec, self.n = spec, n
        episode_seeds = np.random.SeedSequence(seed).generate_state(episodes).tolist()
        workers = 0 if vectorization == "sync" else num_workers or min(os.cpu_count() or 1, n)
        self.pool = GymEnvPool(spec.gym_id, [int(s) for s in episode_seeds] * (n // episodes),
                               num_workers=workers)

    def reset(self):
        return torch.from_numpy(self.pool.reset())

    def step(self, action, active):
        action = check_action(self.spec, action.detach().cpu(), (self.n,), active)
        if self.spec.discrete:
            actions = action.tolist()  # Python ints: cheapest Discrete.contains
        else:
            actions = action.numpy()
        obs, reward, done = self.pool.step(actions, active.numpy())
        return torch.from_numpy(obs), torch.from_numpy(reward), torch.from_numpy(done)

    def close(self):
        self.pool.close()


class _GymFactoryStepper(_GymStepper):
    """``n = T × E`` gymnasium envs built by a :class:`~torchrl_trees.envs.ResolvedEnv`'s ``make_one``."""

    def __init__(self, resolved, n, episodes, seed, vectorization, num_workers):
        self.spec, self.n = resolved.spec, n
        episode_seeds = np.random.SeedSequence(seed).generate_state(episodes).tolist()
        workers = 0 if vectorization == "sync" else num_workers or min(os.cpu_count() or 1, n)
        self.pool = GymEnvPool(resolved.make_one, [int(s) for s in episode_seeds] * (n // episodes),
                               num_workers=workers)


class _EnvPoolStepper:
    """``n = T × E`` EnvPool envs; env ``t·E + e`` runs from the ``e``-th episode seed, halved."""

    def __init__(self, spec, n, episodes, seed, num_threads):
        self.spec, self.n = spec, n
        episode_seeds = np.random.SeedSequence(seed).generate_state(episodes) >> 1  # int32 seeds
        self.pool = EnvPoolPool(spec.gym_id, episode_seeds.tolist() * (n // episodes),
                                num_threads=num_threads)

    def reset(self):
        return torch.from_numpy(self.pool.reset())

    def step(self, action, active):
        action = check_action(self.spec, action.detach().cpu(), (self.n,), active)
        obs, reward, done = self.pool.step(action.numpy(), active.numpy())
        return torch.from_numpy(obs), torch.from_numpy(reward), torch.from_numpy(done)

    def close(self):
        self.pool.close()


class _TorchRLStepper:
    """``n = T × E`` copies of a user's unbatched TorchRL env, each stepped only while unfinished.

    Env ``t·E + e`` is seeded with the ``e``-th episode seed (``set_seed`` then ``reset``). Actions
    are checked, then written in the env's own encoding (index, one-hot, or floats of its dtype).
    """

    def __init__(self, resolved, n, episodes, seed):
        from torchrl.data import OneHot

        self.spec, self.n = resolved.spec, n
        episode_seeds = np.random.SeedSequence(seed).generate_state(episodes).tolist()
        self.seeds = [int(s) for s in episode_seeds] * (n // episodes)
        self.envs = [resolved.make_one() for _ in range(n)]
        action_spec = self.envs[0].action_spec
        self.one_hot = isinstance(action_spec, OneHot)
        self.dtype = action_spec.dtype
        self.tds: list = [None] * n

    def reset(self):
        for i, (env, s) in enumerate(zip(self.envs, self.seeds, strict=True)):
            env.set_seed(s)
            self.tds[i] = env.reset()
        self.obs = torch.stack([td["observation"].to(torch.float32) for td in self.tds])
        return self.obs.clone()

    def step(self, action, active):
        from torchrl.envs.utils import step_mdp

        action = check_action(self.spec, action.detach().cpu(), (self.n,), active)
        if self.one_hot:
            action = torch.nn.functional.one_hot(action, self.spec.n_actions)
        action = action.to(self.dtype)
        reward = torch.zeros(self.n, dtype=torch.float64)
        done = torch.zeros(self.n, dtype=torch.bool)
        for i in active.nonzero().reshape(-1).tolist():
            td = self.envs[i].step(self.tds[i].set("action", action[i]))
            nxt = td["next"]
            self.obs[i] = nxt["observation"].to(torch.float32)
            reward[i] = float(nxt["reward"].sum())
            done[i] = bool(nxt["done"].any())
            self.tds[i] = step_mdp(td)
        return self.obs.clone(), reward, done

    def close(self):
        for env in self.envs:
            env.close()
