"""``make_env``: one entry point for every environment and backend."""

from __future__ import annotations

import logging
from collections.abc import Sequence

import torch

from torchrl_trees.envs.batched import BatchedEnv
from torchrl_trees.envs.classic_control import (
    AcrobotTorchEnv,
    CartPoleTorchEnv,
    MountainCarContinuousTorchEnv,
    MountainCarTorchEnv,
    PendulumTorchEnv,
)
from torchrl_trees.envs.registry import get_spec
from torchrl_trees.envs.swingup import CartPoleSwingUpTorchEnv

__all__ = ["BACKENDS", "TORCH_ENVS", "make_env"]

logger = logging.getLogger(__name__)

BACKENDS = ("auto", "gym", "torch")

# registry name -> pure-torch batched env class (constructor: batch_size=, device=, seed=).
TORCH_ENVS: dict[str, type[BatchedEnv]] = {
    cls.name: cls
    for cls in (
        AcrobotTorchEnv,
        CartPoleTorchEnv,
        CartPoleSwingUpTorchEnv,
        MountainCarContinuousTorchEnv,
        MountainCarTorchEnv,
        PendulumTorchEnv,
    )
}


def _as_batch_size(batch_size: int | Sequence[int] | torch.Size) -> torch.Size:
    if isinstance(batch_size, int):
        batch_size = (batch_size,)
    batch_size = torch.Size(batch_size)
    if len(batch_size) > 1:
        raise ValueError(f"batch_size must be () or (B,), got {tuple(batch_size)}")
    if any(b < 1 for b in batch_size):
        raise ValueError(f"batch_size entries must be >= 1, got {tuple(batch_size)}")
    return batch_size


def make_env(
    name: str,
    *,
    batch_size: int | Sequence[int] | torch.Size = (),
    backend: str = "auto",
    device: str | torch.device = "cpu",
    seed: int | None = None,
    **kwargs,
):
    """Build the TorchRL environment ``name`` (a key of :data:`torchrl_trees.envs.ENVS`).

    Args:
        name: short environment name, e.g. ``"pendulum"``.
        batch_size: ``()`` for a single env, ``(B,)`` (or ``B``) for ``B`` envs stepped together.
        backend: ``"torch"`` (batched pure-torch implementation), ``"gym"`` (gymnasium, through
            TorchRL's wrappers; batched envs use ``gymnasium.make_vec`` with autoreset disabled), or
            ``"auto"`` (torch where it exists, gym otherwise).
        device: device of the TorchRL env's tensors.
        seed: if given, the env is seeded with it.
        **kwargs: passed to the backend (for ``"gym"`` with a batch: ``vectorization_mode``).

    Discrete actions are categorical (an integer index per env, spec
    :class:`~torchrl.data.Categorical`); continuous actions are float vectors with bounds.

    The torch backend (every env but LunarLander) is a :class:`~torchrl_trees.envs.BatchedEnv`:
    trajectories equal gymnasium's (see ``tests/envs/test_torch_envs.py``), ``"_step"``/``"_reset"``
    masks step/reset subsets, ``reset(TensorDict(state=...), set_state=True)`` starts from given
    physical states and ``step_tensors(action, active)`` steps without tensordicts.

    Example:
        >>> from torchrl_trees.envs import make_env
        >>> env = make_env("pendulum", backend="gym", seed=0)
        >>> env.rollout(3)["next", "reward"].shape
        torch.Size([3, 1])
    """
    spec = get_spec(name)
    if backend not in BACKENDS:
        raise ValueError(f"unknown backend {backend!r}; valid backends are: {', '.join(BACKENDS)}")
    batch_size = _as_batch_size(batch_size)
    if backend == "auto":
        backend = "torch" if spec.name in TORCH_ENVS else "gym"
    if backend == "torch":
        if spec.name not in TORCH_ENVS:
            raise ValueError(
                f"{spec.name!r} has no pure-torch implementation; use backend='gym' (or 'auto'). "
                f"Torch envs exist for: {', '.join(sorted(TORCH_ENVS)) or 'none'}"
            )
        env = TORCH_ENVS[spec.name](batch_size=batch_size, device=device, **kwargs)
    else:
        env = _make_gym_env(spec.gym_id, batch_size, device, **kwargs)
    if seed is not None:
        env.set_seed(seed)
    return env


def _make_gym_env(gym_id: str, batch_size: torch.Size, device, vectorization_mode: str = "sync"):
    import gymnasium as gym
    from torchrl.envs import GymEnv, GymWrapper

    if len(batch_size) == 0:
        return GymEnv(gym_id, device=device, categorical_action_encoding=True)
    from gymnasium.vector import AutoresetMode

    # GymEnv(num_envs=...) records wrong data at episode ends; wrap a vector env with autoreset
    # disabled instead (TorchRL resets the finished sub-envs itself).
    vec = gym.make_vec(
        gym_id,
        num_envs=batch_size[0],
        vectorization_mode=vectorization_mode,
        vector_kwargs={"autoreset_mode": AutoresetMode.DISABLED},
    )
    return GymWrapper(vec, device=device, categorical_action_encoding=True)
