"""What every sampler shares: the dataset buffer, oracle labelling, the TorchRL collector contract."""

from __future__ import annotations

import logging
from collections import OrderedDict
from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.collectors import BaseCollector
from torchrl.data import LazyTensorStorage, ReplayBuffer

from torchrl_trees.envs.actions import check_action
from torchrl_trees.envs.registry import EnvSpec

__all__ = ["SamplerBase", "fidelity", "fidelity_text", "label", "make_dataset_buffer"]


def _not_storage_init_info(record: logging.LogRecord) -> bool:
    """A logging filter dropping torchrl's INFO record "Initialized LazyTensorStorage with ... shape"."""
    return not (record.levelno < logging.WARNING
                and str(record.msg).startswith("Initialized LazyTensorStorage"))


class _DatasetStorage(LazyTensorStorage):
    """``LazyTensorStorage`` that allocates without torchrl's INFO line on the console.

    torchrl's logger writes to its own stdout handler at INFO; every distillation run allocating its
    dataset would print that line. Only that record is dropped, only while allocating: torchrl's
    warnings and a user's own torchrl logging are untouched.
    """

    def _init(self, *args, **kwargs):
        torchrl_logger = logging.getLogger("torchrl")
        torchrl_logger.addFilter(_not_storage_init_info)
        try:
            return super()._init(*args, **kwargs)
        finally:
            torchrl_logger.removeFilter(_not_storage_init_info)


def make_dataset_buffer(capacity: int) -> ReplayBuffer:
    """A replay buffer holding a distillation dataset of up to ``capacity`` samples.

    Entries are TensorDicts with ``"observation"`` ``[D]``, ``"action"`` (the oracle's label: an int64
    index for discrete envs, ``[A]`` floats for continuous ones) and ``"iteration"`` (int64, the ITER
    iteration that added the sample; 0 for the initial data).

    >>> buffer = make_dataset_buffer(10)
    >>> buffer.extend(TensorDict(observation=torch.zeros(3, 2), action=torch.zeros(3, dtype=torch.long),
    ...                          iteration=torch.zeros(3, dtype=torch.long), batch_size=[3]))
    tensor([0, 1, 2])
    >>> len(buffer)
    3
    """
    if capacity < 1:
        raise ValueError(f"capacity must be >= 1, got {capacity}")
    return ReplayBuffer(storage=_DatasetStorage(capacity))


@torch.no_grad()
def label(oracle: TensorDictModuleBase, observations: torch.Tensor, spec: EnvSpec | None = None,
          chunk: int = 65536) -> torch.Tensor:
    """The oracle's action for each observation: ``[N, D] -> [N]`` (discrete) or ``[N, A]``.

    With the env's ``spec``, the actions are checked and discrete ones given as indices whatever the
    oracle's encoding (:func:`~torchrl_trees.envs.check_action`: a one-hot oracle gives ``[N]`` too).
    Observations are fed in chunks of ``chunk`` so that labelling a large dataset needs bounded memory.
    """
    if observations.ndim != 2:
        raise ValueError(f"expected observations [N, D], got shape {tuple(observations.shape)}")
    out = []
    for start in range(0, observations.shape[0], chunk):
        obs = observations[start : start + chunk]
        td = TensorDict(observation=obs, batch_size=obs.shape[:1], device=obs.device)
        action = oracle(td)["action"]
        out.append(action if spec is None else check_action(spec, action, obs.shape[:1]))
    return torch.cat(out) if out else torch.empty(0)


@torch.no_grad()
def fidelity(policy: TensorDictModuleBase, oracle: TensorDictModuleBase, observations: torch.Tensor,
             spec: EnvSpec) -> dict[str, float | int | None]:
    """How closely ``policy`` (a tree) acts like ``oracle`` on ``observations [N, D]``, both labelled
    by :func:`label` (discrete: action indices; continuous: actions clipped to the env's bounds).

    Discrete: ``{"accuracy": share of equal actions, "states": N}``. Continuous: ``{"r2": 1 - SSE / SST,
    "mean_abs_action_error": mean |a_policy - a_oracle|, "states": N}``, the sums over all states
    and action dimensions, SST around the oracle's mean action per dimension; where the oracle's
    actions do not vary (SST = 0) ``r2`` is 1 for a policy that matches them exactly, else ``None``
    (undefined). Every value is ``None`` for ``N = 0``.

    >>> from torchrl_trees import ObliqueTree, TreePolicy
    >>> from torchrl_trees.envs import get_spec
    >>> push = lambda t: TreePolicy(ObliqueTree(torch.tensor([[0.0, 0.0, 1.0, t]]), torch.zeros(1),
    ...                                         torch.eye(2)), "cartpole")
    >>> fidelity(push(0.0), push(0.0), torch.randn(50, 4), get_spec("cartpole"))
    {'accuracy': 1.0, 'states': 50}
    """
    n, mine, theirs = observations.shape[0], label(policy, observations, spec), label(oracle, observations, spec)
    if spec.discrete:
        return {"accuracy": float((mine == theirs).double().mean()) if n else None, "states": n}
    low, high = (torch.tensor(b, dtype=torch.float64) for b in (spec.action_low, spec.action_high))
    mine, theirs = mine.double().clamp(low, high), theirs.double().clamp(low, high)
    sse, sst = float(((mine - theirs) ** 2).sum()), float(((theirs - theirs.mean(0)) ** 2).sum())
    r2 = 1 - sse / sst if sst > 0 else 1.0 if sse == 0 else None
    return {"r2": r2 if n else None, "mean_abs_action_error": float((mine - theirs).abs().mean()) if n else None,
            "states": n}


def fidelity_text(values: Any) -> str:
    """A :func:`fidelity` record (or a summary's copy of one) in words; ``"fidelity n/a"`` without one.

    >>> fidelity_text({"r2": 0.8123, "mean_abs_action_error": 0.05, "states": 100})
    'fidelity R² 0.812, mean action error 0.05 on 100 states'
    """
    def number(key: str, spec: str) -> str:
        value = values.get(key)
        return f"{value:{spec}}" if isinstance(value, int | float) and not isinstance(value, bool) else "n/a"

    if not isinstance(values, dict):
        return "fidelity n/a"
    states = f" on {number('states', ',')} states"
    if "accuracy" in values:
        return f"fidelity accuracy {number('accuracy', '.3f')}{states}"
    return f"fidelity R² {number('r2', '.3f')}, mean action error {number('mean_abs_action_error', '.3g')}{states}"


def as_samples(observations: torch.Tensor, actions: torch.Tensor, iteration: int) -> TensorDict:
    """Pack labelled observations as dataset entries (``observation``, ``action``, ``iteration``)."""
    n = observations.shape[0]
    return TensorDict(
        observation=observations,
        action=actions,
        iteration=torch.full((n,), iteration, dtype=torch.long),
        batch_size=[n],
    )


class SamplerBase(BaseCollector):
    """A TorchRL collector of labelled samples (``"observation"``, ``"action"``: the oracle's label,
    ``"iteration"``), each batch also written to ``replay_buffer`` when one is set.

    Its collector contract: iterating runs one pass, ``len()`` counts its batches (none for an
    endless sampler, ``total_frames=-1``), :meth:`set_seed` seeds the next pass, :meth:`state_dict`
    holds what the next pass depends on, :meth:`update_policy_weights_` loads oracle weights in
    place, :meth:`shutdown` has nothing to release (a pass closes its env and TorchRL ``Collector``
    when it ends or its iterator is closed). Subclasses implement :meth:`iterator`, reading
    ``self.seed`` when a pass starts.

    Example:
        >>> from torchrl_trees.collectors import EpisodeSampler
        >>> from torchrl_trees.oracles import load_oracle
        >>> sampler = EpisodeSampler(load_oracle("cartpole"), "cartpole", n_samples=300, num_envs=3)
        >>> len(sampler), sampler.collect().shape, sampler.state_dict()["frames_collected"]
        (1, torch.Size([300]), 300)
    """

    def __init__(self, oracle: TensorDictModuleBase, *, seed: int = 0, total_frames: int = -1,
                 frames_per_batch: int = 1, replay_buffer: ReplayBuffer | None = None):
        super().__init__()
        self.oracle = oracle
        self.replay_buffer = replay_buffer
        self.set_seed(seed)
        self.total_frames = int(total_frames)
        self.requested_frames_per_batch = self.frames_per_batch = int(frames_per_batch)
        self.frames_collected = 0
        self.oracle_queries = 0  # observations the oracle was asked about (acting or labelling)
        self.env_steps = 0  # environment steps taken (the oracle acting in its own episodes)

    def _emit(self, samples: TensorDict) -> TensorDict:
        if self.replay_buffer is not None:
            self.replay_buffer.extend(samples)
        self.frames_collected += samples.numel()
        return samples

    def collect(self) -> TensorDict:
        """One whole pass as one TensorDict (``total_frames`` samples)."""
        if self.total_frames < 0:
            raise TypeError(f"{type(self).__name__} is endless: draw batches with next(iter(sampler))")
        return torch.cat(list(self), 0)

    def set_seed(self, seed: int, static_seed: bool = False) -> int:
        """Seed the next pass with ``seed``; returns it."""
        self.seed = int(seed)
        return self.seed

    def state_dict(self) -> OrderedDict:
        return OrderedDict(seed=self.seed, frames_collected=self.frames_collected,
                           oracle_queries=self.oracle_queries)

    def load_state_dict(self, state_dict: OrderedDict) -> None:
        self.set_seed(state_dict["seed"])
        self.frames_collected = int(state_dict["frames_collected"])
        self.oracle_queries = int(state_dict["oracle_queries"])

    def update_policy_weights_(self, policy_or_weights=None) -> None:
        """Load a module's (or a TensorDict of) weights into the oracle; ``None``: nothing to do."""
        if policy_or_weights is not None:
            weights = policy_or_weights if isinstance(policy_or_weights, TensorDictBase) else (
                TensorDict.from_module(policy_or_weights))
            weights.to_module(self.oracle)

    def shutdown(self, timeout=None, close_env: bool = True, raise_on_error: bool = True) -> None:
        """Nothing to release between passes."""

    def __repr__(self) -> str:
        return f"{type(self).__name__}(frames_collected={self.frames_collected})"
