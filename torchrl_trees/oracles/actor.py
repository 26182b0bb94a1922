"""The oracle convention: a deterministic TorchRL actor, ``"observation"`` -> ``"action"``, that knows
its action spec and writes actions in that spec's encoding.

Every oracle, whether trained here (``load_oracle``) or imported (``from_sb3``), is built by
:func:`oracle_actor` from a plain ``nn.Module`` (observation normalisation included). The network
outputs one score per action (logits or Q-values) for discrete envs, the action itself ``[*B, A]``
for continuous ones; the actor's head turns that into the action the env's spec asks for:

- ``Categorical`` (the encoding of :func:`torchrl_trees.envs.make_env`, and the default): the greedy
  action as an index ``[*B]`` (``int64``, or the spec's dtype);
- ``OneHot`` (TorchRL's ``GymEnv`` default for ``Discrete`` spaces): the one-hot vector ``[*B, n]``;
- ``Bounded`` / ``Unbounded`` continuous: the action clipped to the bounds, in the spec's dtype.

Build it for the env it will run in (``load_oracle("cartpole", env=GymEnv("CartPole-v1"))``): an
actor built for index actions writes indices, which a one-hot env would misread.
:func:`follow_action_spec` re-encodes (and checks) the actions of any policy for a given env.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase, TensorDictSequential
from torch import nn
from torchrl.data import Bounded, Categorical, Composite, OneHot, Unbounded
from torchrl.modules import Actor

from torchrl_trees.envs.actions import check_action
from torchrl_trees.envs.registry import EnvSpec

__all__ = ["ClipAction", "EncodeAction", "GreedyAction", "default_action_spec", "env_action_spec",
           "follow_action_spec", "oracle_actor"]


class GreedyAction(nn.Module):
    """Greedy discrete action: ``scores [*B, K] -> argmax index [*B]`` (int64)."""

    def forward(self, scores: torch.Tensor) -> torch.Tensor:
        return scores.argmax(dim=-1)


class ClipAction(nn.Module):
    """Clip a continuous action ``[*B, A]`` to ``[low, high]``."""

    def __init__(self, low, high):
        super().__init__()
        self.register_buffer("low", torch.as_tensor(low, dtype=torch.float32))
        self.register_buffer("high", torch.as_tensor(high, dtype=torch.float32))

    def forward(self, action: torch.Tensor) -> torch.Tensor:
        return torch.clamp(action, self.low, self.high)


class EncodeAction(nn.Module):
    """An index ``[*B]`` (discrete) or an action ``[*B, A]`` in the encoding of ``action_spec``.

    ``OneHot``: ``one_hot(index, n)``; every spec: cast to the spec's dtype.

    >>> EncodeAction(OneHot(3, dtype=torch.int64))(torch.tensor([2, 0]))
    tensor([[0, 0, 1],
            [1, 0, 0]])
    """

    def __init__(self, action_spec):
        super().__init__()
        self.n = int(action_spec.space.n) if isinstance(action_spec, OneHot) else None
        self.dtype = action_spec.dtype

    def forward(self, action: torch.Tensor) -> torch.Tensor:
        if self.n is not None:
            action = nn.functional.one_hot(action, self.n)
        return action.to(self.dtype)


def default_action_spec(spec: EnvSpec):
    """The action spec of :func:`~torchrl_trees.envs.make_env`'s envs for ``spec``, unbatched.

    >>> from torchrl_trees.envs import get_spec
    >>> default_action_spec(get_spec("cartpole"))
    Categorical(...)
    """
    if spec.discrete:
        return Categorical(spec.n_actions, dtype=torch.int64)
    low = torch.tensor(spec.action_low, dtype=torch.float32)
    high = torch.tensor(spec.action_high, dtype=torch.float32)
    if not bool(torch.isfinite(low).all() and torch.isfinite(high).all()):
        return Unbounded(shape=(spec.action_dim,), dtype=torch.float32)
    return Bounded(low=low, high=high, shape=(spec.action_dim,), dtype=torch.float32)


def env_action_spec(env):
    """``(EnvSpec, action spec)`` for anything :func:`~torchrl_trees.envs.resolve_env` accepts.

    A registry name, an :class:`EnvSpec` or a gymnasium env gives :func:`default_action_spec`
    (index actions, as the library's envs take them); a TorchRL env (or its constructor) its own
    ``action_spec``.
    """
    from torchrl_trees.envs.factory import resolve_env

    if isinstance(env, EnvSpec):  # also one resolve_env refuses: built from a checkpoint's spaces
        return env, default_action_spec(env)
    resolved = resolve_env(env)
    if resolved.kind == "torchrl":
        return resolved.spec, resolved.action_spec
    return resolved.spec, default_action_spec(resolved.spec)


def oracle_actor(net: nn.Module, env, *, action_spec=None) -> Actor:
    """Wrap ``net`` (observation ``[*B, D]`` -> scores ``[*B, K]`` or action ``[*B, A]``) as an oracle.

    Args:
        net: the network, tensor in / tensor out; any observation normalisation belongs inside it.
        env: the environment the actor acts in: a registry name or :class:`EnvSpec` (index actions,
            as :func:`~torchrl_trees.envs.make_env` takes them), or a TorchRL env / gymnasium id /
            anything :func:`~torchrl_trees.envs.resolve_env` accepts (a TorchRL env's own action
            spec: one-hot for TorchRL's default ``GymEnv``).
        action_spec: the encoding to write, overriding ``env``'s (a TorchRL action spec).

    Returns:
        A :class:`torchrl.modules.Actor` reading ``"observation"`` and writing ``"action"`` in the
        encoding of ``actor.spec["action"]``, in eval mode.

    Example:
        >>> from tensordict import TensorDict
        >>> actor = oracle_actor(nn.Linear(4, 2), "cartpole")
        >>> actor(TensorDict(observation=torch.zeros(5, 4), batch_size=[5]))["action"].shape
        torch.Size([5])
        >>> actor = oracle_actor(nn.Linear(4, 2), "cartpole", action_spec=OneHot(2))
        >>> actor(TensorDict(observation=torch.zeros(5, 4), batch_size=[5]))["action"].shape
        torch.Size([5, 2])
    """
    spec, action_spec = _target_spec(env, action_spec)
    head = GreedyAction() if spec.discrete else ClipAction(spec.action_low, spec.action_high)
    module = nn.Sequential(net, head, EncodeAction(action_spec))
    return Actor(module, in_keys=["observation"], out_keys=["action"], spec=action_spec.clone()).eval()


def _target_spec(env, action_spec):
    """``env``'s :class:`EnvSpec` and the action encoding to write (``action_spec`` or the env's), checked."""
    spec, env_spec = env_action_spec(env)
    action_spec = env_spec if action_spec is None else action_spec
    if isinstance(action_spec, Composite):
        action_spec = action_spec["action"]
    if spec.discrete:
        ok = type(action_spec) in (Categorical, OneHot) and int(action_spec.space.n) == spec.n_actions
    else:
        ok = isinstance(action_spec, Bounded | Unbounded) and action_spec.domain == "continuous" and (
            tuple(action_spec.shape[-1:]) == (spec.action_dim,))
    if not ok:
        kind = f"Discrete({spec.n_actions})" if spec.discrete else f"a Box of {spec.action_dim} actions"
        raise ValueError(f"{spec.name}: the action spec {type(action_spec).__name__} of shape "
                         f"{tuple(action_spec.shape)} does not fit the env's {kind}")
    return spec, action_spec


class _FollowActionSpec(TensorDictModuleBase):
    """Checks a policy's ``"action"`` (index or one-hot; floats) and writes it in ``action_spec``'s encoding."""

    def __init__(self, spec: EnvSpec, action_spec):
        super().__init__()
        self.in_keys, self.out_keys = ["action"], ["action"]
        self.spec = spec
        self.encode = EncodeAction(action_spec)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = check_action(self.spec, tensordict["action"], tensordict.batch_size)
        return tensordict.set("action", self.encode(action))


def follow_action_spec(policy: TensorDictModuleBase, env, action_spec=None) -> TensorDictSequential:
    """``policy`` followed by a check and re-encoding of its actions for ``env``.

    Any policy writing discrete actions as indices or one-hot vectors (or continuous ones) then
    acts correctly in ``env``, whatever the env's encoding; an invalid action (an index out of
    range, a NaN) raises ``ValueError`` (:func:`~torchrl_trees.envs.check_action`).

    Args:
        policy: reads ``"observation"``, writes ``"action"``.
        env: what :func:`env_action_spec` accepts (a TorchRL env: its action spec).
        action_spec: the encoding to write, overriding ``env``'s.

    Example:
        >>> from torchrl.envs import GymEnv
        >>> oracle = oracle_actor(nn.Linear(4, 2), "cartpole")        # writes indices
        >>> env = GymEnv("CartPole-v1")                                # one-hot actions
        >>> env.rollout(3, follow_action_spec(oracle, env))["action"].shape
        torch.Size([3, 2])
    """
    spec, action_spec = _target_spec(env, action_spec)
    return TensorDictSequential(policy, _FollowActionSpec(spec, action_spec))
