"""What the three samplers share: the dataset buffer, oracle labelling, the collector boilerplate."""

from __future__ import annotations

import logging
from collections import OrderedDict
from collections.abc import Iterator

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.collectors import BaseCollector
from torchrl.data import LazyTensorStorage, ReplayBuffer

from torchrl_trees.envs.actions import check_action
from torchrl_trees.envs.registry import EnvSpec

__all__ = ["SamplerBase", "label", "make_dataset_buffer"]


class _NoStorageInitInfo(logging.Filter):
    """Drops torchrl's INFO record "Initialized LazyTensorStorage with ... shape" (nothing else)."""

    def filter(self, record: logging.LogRecord) -> bool:
        return not (record.levelno < logging.WARNING
                    and str(record.msg).startswith("Initialized LazyTensorStorage"))


class _DatasetStorage(LazyTensorStorage):
    """``LazyTensorStorage`` that allocates without torchrl's INFO line on the console.

    torchrl's logger writes to its own stdout handler at INFO; every distillation run allocating its
    dataset would print that line. Only that record is dropped, only while allocating: torchrl's
    warnings and a user's own torchrl logging are untouched.
    """

    _quiet = _NoStorageInitInfo()

    def _init(self, *args, **kwargs):
        torchrl_logger = logging.getLogger("torchrl")
        torchrl_logger.addFilter(self._quiet)
        try:
            return super()._init(*args, **kwargs)
        finally:
            torchrl_logger.removeFilter(self._quiet)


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
    """A TorchRL collector that yields labelled distillation samples.

    Subclasses implement :meth:`iterator`. Iterating yields TensorDicts of batch ``[n]`` with keys
    ``"observation"``, ``"action"`` and ``"iteration"``; with ``replay_buffer`` set, each batch is also
    written to it (like TorchRL's collectors).
    """

    def __init__(self, oracle: TensorDictModuleBase, *, replay_buffer: ReplayBuffer | None = None):
        super().__init__()
        self.oracle = oracle
        self.replay_buffer = replay_buffer
        self.total_frames = -1
        self.requested_frames_per_batch = self.frames_per_batch = 0
        self.frames_collected = 0
        self.oracle_queries = 0  # observations the oracle was asked about (acting or labelling)

    def _emit(self, samples: TensorDict) -> TensorDict:
        if self.replay_buffer is not None:
            self.replay_buffer.extend(samples)
        self.frames_collected += samples.numel()
        return samples

    def iterator(self) -> Iterator[TensorDictBase]:  # pragma: no cover - abstract
        raise NotImplementedError

    def shutdown(self, timeout=None, close_env: bool = True, raise_on_error: bool = True) -> None:
        """Nothing to release: samplers own no worker processes."""

    def set_seed(self, seed: int, static_seed: bool = False) -> int:
        self.seed = int(seed)
        return self.seed

    def state_dict(self) -> OrderedDict:
        return OrderedDict(frames_collected=self.frames_collected, seed=getattr(self, "seed", None))

    def load_state_dict(self, state_dict: OrderedDict) -> None:
        self.frames_collected = int(state_dict["frames_collected"])
        if state_dict.get("seed") is not None:
            self.seed = int(state_dict["seed"])

    def __len__(self) -> int:
        # The number of batches is not fixed in advance (episodes end when they end).
        raise TypeError(f"{type(self).__name__} has no fixed number of batches")

    def __repr__(self) -> str:
        return f"{type(self).__name__}(frames_collected={self.frames_collected})"
