"""The step loop of every stepping runner: the policy on the running envs, each env one episode."""

from __future__ import annotations

import sys

import torch
from tensordict import TensorDict
from tqdm.auto import tqdm

from torchrl_trees.envs.actions import check_action
from torchrl_trees.rollout.runner import EvaluationResult, Runner


def policy_ensemble_size(policy) -> int | None:
    """The ensemble size ``T`` a policy expects, or ``None`` if it takes a plain batch ``[*B, D]``.

    Looked up as ``policy.ensemble_shape`` or ``policy.ensemble_size``, else the ``ensemble_shape`` of
    the first submodule that has one (an :class:`~torchrl_trees.modules.ObliqueTree`, duck-typed so
    that this layer does not depend on the tree's module). A tree ensemble of shape ``(T,)`` expects
    observations ``[T, N, D]`` (tree ``t`` acts on row ``t``); any other actor gets ``None``.
    """
    shape = getattr(policy, "ensemble_shape", None)
    if shape is None and isinstance(getattr(policy, "ensemble_size", None), int):
        shape = (policy.ensemble_size,) if policy.ensemble_size > 0 else ()
    if shape is None and hasattr(policy, "modules"):
        shapes = (getattr(module, "ensemble_shape", None) for module in policy.modules())
        shape = next((s for s in shapes if isinstance(s, torch.Size)), None)
    if shape is None or len(shape) == 0:
        return None
    if len(shape) > 1:
        raise ValueError(f"evaluate supports a 1-D ensemble of trees, got ensemble shape {tuple(shape)}; "
                         "flatten the ensemble first")
    return int(shape[0])


class SteppedRunner(Runner):
    """A runner that opens ``n = T × E`` envs (:meth:`start`) and steps them in the shared loop.

    The policy sees observations ``[T, E, D]`` (an ensemble, see :func:`policy_ensemble_size`) or
    ``[T·E, D]``; once at most half of some member's envs run, only the running ones (padded to the
    same count per member). The env's observation size and NaN or inf observations and rewards are
    refused (a tree would route NaN left at every node).

    Example:
        >>> from torchrl_trees.rollout import AUTO
        >>> [r.name for r in AUTO if isinstance(r, SteppedRunner)]
        ['torch', 'gym', 'torchrl']
    """

    def start(self, env, n: int, episodes: int, seed: int, *, device, num_workers, vectorization):
        """Open the envs: an object with ``reset() -> obs [n, D]``, ``step(action [n, *A], active bool
        [n]) -> (obs [n, D], reward float64 [n], done bool [n])`` (only ``active`` envs step), ``close()``."""
        raise NotImplementedError

    def run(self, policy, env, *, episodes, seed, record=True, device="cpu", num_workers=None,
            vectorization="sync", progress=False):
        ens = policy_ensemble_size(policy)
        n = (ens or 1) * episodes
        stepper = self.start(env, n, episodes, seed, device=device, num_workers=num_workers,
                             vectorization=vectorization)
        try:
            returns, lengths, visited = _loop(stepper, _actor(policy, ens, n, episodes), n, env.spec,
                                              record, progress)
        finally:
            stepper.close()
        return EvaluationResult.from_flat(returns, lengths, visited, episodes)


class NumpyPool:
    """A numpy pool (``GymEnvPool``, ``EnvPoolPool``) as a stepper: actions checked
    (:func:`~torchrl_trees.envs.check_action`), as numpy or (``as_list``) Python ints."""

    def __init__(self, pool, spec, n: int, as_list: bool = False):
        self.pool, self.spec, self.n, self.as_list = pool, spec, n, as_list
        self.close = pool.close

    def reset(self) -> torch.Tensor:
        return torch.from_numpy(self.pool.reset())

    def step(self, action: torch.Tensor, active: torch.Tensor):
        action = check_action(self.spec, action.detach().cpu(), (self.n,), active)
        obs, reward, done = self.pool.step(action.tolist() if self.as_list else action.numpy(), active.numpy())
        return torch.from_numpy(obs), torch.from_numpy(reward), torch.from_numpy(done)


def _actor(policy, ens: int | None, n: int, episodes: int):
    """``act(obs [n, D], active [n]) -> actions [n, *A]``: ``policy`` on the running envs."""
    rows, cols = (ens, episodes) if ens is not None else (1, n)

    def call(obs: torch.Tensor) -> torch.Tensor:
        """Policy on ``obs [rows, c, D]`` -> actions ``[rows, c, *A]``."""
        c, d = obs.shape[1], obs.shape[-1]
        shape = (rows, c) if ens is not None else (c,)
        td = TensorDict(observation=obs.reshape(*shape, d), batch_size=shape)
        action = policy(td)["action"]
        if tuple(action.shape[: len(shape)]) != shape:
            raise ValueError(f"the policy returned actions of shape {tuple(action.shape)} for observations of "
                             f"shape {tuple(td['observation'].shape)}; expected a leading {shape}")
        return action.reshape(rows, c, *action.shape[len(shape) :])

    def act(obs: torch.Tensor, active: torch.Tensor) -> torch.Tensor:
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

    return act


def _check_env_output(spec, obs: torch.Tensor, reward: torch.Tensor | None, active: torch.Tensor,
                      step: int) -> None:
    """Refuse observations of the wrong size and non-finite observations or rewards, naming the env."""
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


def progress_bar(enabled: bool, iterable=None, **kwargs) -> tqdm:
    """A tqdm bar where a person watches: ``enabled`` and stderr a terminal (or a notebook's).

    Redirected into a log file (``nohup ... > run.log 2>&1``) a bar is a line of carriage returns
    per update: there it is disabled, and the INFO log lines say the progress instead.
    """
    watched = enabled and (sys.stderr.isatty() or "ipykernel" in sys.modules)
    return tqdm(iterable, disable=not watched, **kwargs)


def _loop(stepper, act, n, spec, record, progress):
    """Step until every env is done: ``returns float64 [n]``, ``lengths int64 [n]`` and, with
    ``record``, the visited observations ``[lengths.sum(), D]`` ordered by env, then step."""
    obs = stepper.reset()
    active = torch.ones(n, dtype=torch.bool)
    _check_env_output(spec, obs, None, active, 0)
    returns = torch.zeros(n, dtype=torch.float64)
    lengths = torch.zeros(n, dtype=torch.int64)
    obs_list, active_list = [], []
    bar = progress_bar(progress, total=spec.max_episode_steps, desc=f"evaluate {spec.name}", delay=2.0,
                       leave=False)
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
    if record:  # [L, n, D] and [L, n] -> env-major: member, episode, step
        return returns, lengths, torch.stack(obs_list).transpose(0, 1)[torch.stack(active_list).transpose(0, 1)]
    return returns, lengths, None
