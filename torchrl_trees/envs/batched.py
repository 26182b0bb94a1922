"""``BatchedEnv``: the base of the pure-torch, batched TorchRL environments.

Each subclass reproduces one gymnasium environment (time limit included) for a whole batch of
environments at once. The physical state lives inside the env as a ``float64`` tensor
``state [*B, S]`` (gymnasium computes in ``float64`` too); where gymnasium rounds to ``float32``
(a ``float32`` reset state, a ``float32`` action entering the dynamics) the subclass rounds at the
same place with :func:`f32`, so that trajectories agree with gymnasium's to the last ``float32`` bit
up to the rare last-bit differences between torch's and numpy's ``sin``/``cos``.

Spec-first, as pytorch/rl's ``torchrl/envs/custom/pendulum.py``: ``_make_spec``, ``_reset``,
``_step`` and ``_set_seed`` (a ``torch.Generator`` that drives every initial state). Unlike that
example the env is *stateful* (the state is not carried in the tensordict), which keeps a rollout's
tensordicts small and its steps cheap.

Keys: ``"observation"`` ``float32 [*B, D]``; ``"action"`` (``int64 [*B]`` index for discrete
actions, a one-hot ``[*B, n]`` accepted too; ``float32 [*B, A]`` for continuous ones, clipped to the
bounds as gymnasium does); ``"reward"`` ``float32 [*B, 1]``; ``"done"``,
``"terminated"``, ``"truncated"`` ``bool [*B, 1]`` (truncated at the registry's
``max_episode_steps``, as gymnasium's ``TimeLimit``).

Partial steps and resets: a ``"_step"`` mask ``bool [*B]`` in the step input (TorchRL's rollout with
``break_when_all_done=True`` writes it) steps only the masked envs; the others keep their state and
step count and report reward 0 and their previous done flags. A ``"_reset"`` mask resets only the
masked envs. An invalid action of a stepped env (outside ``0..n-1``, a float index, NaN: see
:func:`~torchrl_trees.envs.actions.check_action`) raises a ``ValueError`` before anything moves.
``env.reset(TensorDict(state=s, batch_size=env.batch_size), set_state=True)`` starts
from the given states ``s [*B, S]`` instead of random ones (used for common random numbers and for
the equivalence tests against gymnasium).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import ClassVar

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from torchrl_trees.envs.actions import check_action
from torchrl_trees.envs.registry import EnvSpec, get_spec

__all__ = ["BatchedEnv", "as_batch_size", "f32"]


def f32(x: torch.Tensor) -> torch.Tensor:
    """Round a ``float64`` tensor to the nearest ``float32`` value, keeping ``float64`` storage.

    One float32 operation equals the float64 operation followed by :func:`f32` (float64 has more
    than twice float32's precision), which is how the subclasses emulate numpy's float32 arithmetic.

    >>> f32(torch.tensor([0.1], dtype=torch.float64)).item()
    0.10000000149011612
    """
    return x.to(torch.float32).to(torch.float64)


def as_batch_size(batch_size: int | Sequence[int] | torch.Size) -> torch.Size:
    """``batch_size`` (``()``, ``B`` or ``(B,)``) as a ``torch.Size``; any other shape is refused."""
    batch_size = torch.Size([batch_size] if isinstance(batch_size, int) else batch_size)
    if len(batch_size) > 1:
        raise ValueError(f"batch_size must be () or (B,), got {tuple(batch_size)}")
    if any(b < 1 for b in batch_size):
        raise ValueError(f"batch_size entries must be >= 1, got {tuple(batch_size)}")
    return batch_size


class BatchedEnv(EnvBase):
    """Base class: a batch of ``B`` copies of one environment of :data:`torchrl_trees.envs.ENVS`.

    Subclasses set ``name`` (registry key), ``state_dim`` and, where ``native/rollout.c`` runs the
    env, ``native_id`` (its id there; checked against ``state_dim`` and the registry's dims when the
    kernel loads), and implement
    ``_sample_state(shape) -> float64 [*shape, S]``, ``_observe(state) -> float32 [*, D]`` (by
    default the state itself) and
    ``_dynamics(state, action, fresh) -> (next_state, reward float64 [*b], terminated bool [*b])``
    for any batch ``[*b]`` of states (the env may pass a subset of its envs), where ``fresh [*b]`` is
    ``True`` on the first step after a reset (some gymnasium envs keep a ``float64`` reset state but
    ``float32`` states afterwards); actions arrive validated (int64 indices or float32).

    Args:
        batch_size: ``()`` or ``(B,)``.
        device: device of all tensors.
        seed: seed of the env's ``torch.Generator``; ``None`` draws one from torch's global RNG.

    Example:
        >>> from torchrl_trees.envs import make_env
        >>> env = make_env("cartpole", batch_size=4, backend="torch", seed=0)
        >>> td = env.rollout(3, break_when_any_done=False)
        >>> td["next", "observation"].shape, td["action"].dtype
        (torch.Size([4, 3, 4]), torch.int64)
        >>> env.state.shape  # float64 physical state [B, S]
        torch.Size([4, 4])
    """

    name: ClassVar[str]
    state_dim: ClassVar[int]
    native_id: ClassVar[int | None] = None
    batch_locked = True
    _supports_set_state = True

    def __init__(self, *, batch_size=(), device="cpu", seed: int | None = None):
        super().__init__(device=device, batch_size=as_batch_size(batch_size))
        self.env_spec: EnvSpec = get_spec(self.name)
        self.max_episode_steps = self.env_spec.max_episode_steps
        self._make_spec()
        shape = self.batch_size
        self._state = torch.zeros(*shape, self.state_dim, dtype=torch.float64, device=self.device)
        self._elapsed = torch.zeros(shape, dtype=torch.int64, device=self.device)
        self._fresh = torch.ones(shape, dtype=torch.bool, device=self.device)
        self._terminated = torch.zeros(shape, dtype=torch.bool, device=self.device)
        self._truncated = torch.zeros(shape, dtype=torch.bool, device=self.device)
        self.rng: torch.Generator | None = None
        if seed is None:
            seed = int(torch.empty((), dtype=torch.int64).random_().item())
        self.set_seed(seed)

    # ---------------------------------------------------------------- specs
    def _make_spec(self) -> None:
        spec, shape, device = self.env_spec, self.batch_size, self.device

        def box(low: tuple[float, ...], high: tuple[float, ...]) -> Bounded:
            low, high = (torch.tensor(b, dtype=torch.float32).expand(*shape, len(b)) for b in (low, high))
            return Bounded(low=low, high=high, shape=low.shape, dtype=torch.float32, device=device)

        self.observation_spec = Composite(
            observation=box(spec.observation_low, spec.observation_high), shape=shape, device=device
        )
        if spec.discrete:
            self.action_spec = Categorical(spec.n_actions, shape=shape, dtype=torch.int64, device=device)
        else:
            self.action_spec = box(spec.action_low, spec.action_high)
        self.reward_spec = Unbounded(shape=(*shape, 1), dtype=torch.float32, device=device)
        flag = Categorical(2, shape=(*shape, 1), dtype=torch.bool, device=device)
        self.done_spec = Composite(done=flag, terminated=flag.clone(), truncated=flag.clone(), shape=shape,
                                   device=device)

    def _set_seed(self, seed: int | None) -> None:
        rng = torch.Generator(device=self.device)
        rng.manual_seed(int(seed) if seed is not None else torch.seed())
        self.rng = rng

    # ---------------------------------------------------------------- state
    @property
    def state(self) -> torch.Tensor:
        """A copy of the physical state, ``float64 [*B, S]``."""
        return self._state.clone()

    def sample_initial_state(self, shape=()) -> torch.Tensor:
        """Draw initial states ``float64 [*shape, S]`` from the env's generator (gymnasium's law).

        Does not change the env; pass the result to ``reset(..., set_state=True)``.
        """
        shape = torch.Size([shape] if isinstance(shape, int) else shape)
        return self._sample_state(shape)

    @classmethod
    def initial_states(cls, n: int, seed: int) -> torch.Tensor:
        """``cls(seed=seed).sample_initial_state(n)`` on the CPU, without building the env (specs, buffers)."""
        env = object.__new__(cls)  # _sample_state reads the generator, the device and class constants only
        env.__dict__.update(rng=torch.Generator().manual_seed(int(seed)), _device=torch.device("cpu"))
        return env.sample_initial_state(n)

    def _uniform(self, shape, low: float, high: float) -> torch.Tensor:
        u = torch.rand(shape, generator=self.rng, dtype=torch.float64, device=self.device)
        return low + (high - low) * u

    def _mask(self, td: TensorDictBase | None, key: str) -> torch.Tensor | None:
        mask = None if td is None else td.get(key, None)
        return None if mask is None else mask.reshape(self.batch_size).to(self.device)

    def _done_td(self, observation, reward=None) -> TensorDict:
        terminated = self._terminated.unsqueeze(-1)
        truncated = self._truncated.unsqueeze(-1)
        out = {"observation": observation, "done": terminated | truncated, "terminated": terminated,
               "truncated": truncated}
        if reward is not None:
            out["reward"] = reward
        return TensorDict(out, batch_size=self.batch_size, device=self.device)

    # ---------------------------------------------------------------- reset / step
    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        shape = self.batch_size
        if kwargs.get("set_state") and tensordict is not None and "state" in tensordict.keys():
            new = tensordict.get("state").to(device=self.device, dtype=torch.float64)
            if new.shape != (*shape, self.state_dim):
                raise ValueError(
                    f"state must have shape {(*shape, self.state_dim)} (batch, state_dim), "
                    f"got {tuple(new.shape)}"
                )
        else:
            new = self._sample_state(shape)
        mask = self._mask(tensordict, "_reset")
        if mask is None:
            mask = torch.ones(shape, dtype=torch.bool, device=self.device)
        # new tensors, never in-place: earlier outputs (the "next" flags of the step that ended the
        # episode) are views of these and must not change
        self._state = torch.where(mask.unsqueeze(-1), new, self._state)
        self._elapsed = torch.where(mask, 0, self._elapsed)
        self._fresh = self._fresh | mask
        self._terminated = self._terminated & ~mask
        self._truncated = self._truncated & ~mask
        return self._done_td(self._observe(self._state))

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        observation, reward, _ = self.step_tensors(
            tensordict.get("action"), self._mask(tensordict, "_step")
        )
        return self._done_td(observation, reward.to(torch.float32).unsqueeze(-1))

    def step_tensors(
        self, action: torch.Tensor, active: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Step without tensordicts (the fast path of :func:`torchrl_trees.rollout.evaluate`).

        Args:
            action: discrete: indices ``[*B]`` (or one-hot ``[*B, n]``); continuous: ``[*B, A]``,
                clipped to the bounds. Invalid actions of active envs raise a ``ValueError`` (see
                :func:`~torchrl_trees.envs.actions.check_action`).
            active: optional ``bool [*B]`` mask; only these envs step (the ``"_step"`` semantics),
                and only their actions are checked.

        Returns:
            ``observation float32 [*B, D]``, ``reward float64 [*B]`` (0 where not active) and
            ``done bool [*B]`` (terminated or truncated). The env's state advances exactly as with
            :meth:`step`; ``"terminated"``/``"truncated"`` are not returned separately.
        """
        action = check_action(self.env_spec, action, self.batch_size, active)
        n = self._state[..., 0].numel()
        if active is not None and self.batch_size and int(active.sum()) * 2 < n:
            # few envs left: compute the dynamics on those only, the others keep everything
            idx = active.nonzero().squeeze(-1)
            sub_state, sub_reward, sub_term = self._dynamics(
                self._state[idx], action[idx], self._fresh[idx]
            )
            state = self._state.index_copy(0, idx, sub_state)
            reward = sub_reward.new_zeros(n).index_copy(0, idx, sub_reward)
            terminated = self._terminated.index_copy(0, idx, sub_term)
            elapsed = self._elapsed.index_copy(0, idx, self._elapsed[idx] + 1)
            truncated = self._truncated.index_copy(0, idx, elapsed[idx] >= self.max_episode_steps)
            self._fresh = self._fresh & ~active
        else:
            state, reward, terminated = self._dynamics(self._state, action, self._fresh)
            elapsed = self._elapsed + 1
            truncated = elapsed >= self.max_episode_steps
            if active is not None:
                state = torch.where(active.unsqueeze(-1), state, self._state)
                reward = torch.where(active, reward, 0.0)
                elapsed = torch.where(active, elapsed, self._elapsed)
                terminated = torch.where(active, terminated, self._terminated)
                truncated = torch.where(active, truncated, self._truncated)
                self._fresh = self._fresh & ~active
            else:
                self._fresh = torch.zeros_like(self._fresh)
        self._state, self._elapsed = state, elapsed
        self._terminated, self._truncated = terminated, truncated
        return self._observe(state), reward, terminated | truncated

    # ---------------------------------------------------------------- subclass API
    def _sample_state(self, shape: torch.Size) -> torch.Tensor:
        raise NotImplementedError

    def _observe(self, state: torch.Tensor) -> torch.Tensor:
        return state.to(torch.float32)  # the default: the observation is the state

    def _dynamics(self, state: torch.Tensor, action: torch.Tensor, fresh: torch.Tensor):
        raise NotImplementedError
