"""The oracle convention: a deterministic TorchRL actor, ``"observation"`` -> ``"action"``.

Every oracle, whether trained here (``load_oracle``) or imported (``from_sb3``), is built by
:func:`oracle_actor` from a plain ``nn.Module`` (observation normalisation included) so that all of
them encode actions the same way as the environments of :func:`torchrl_trees.envs.make_env`:

- discrete envs: the network outputs one score per action (logits or Q-values) and the actor writes
  the greedy action as an ``int64`` index of shape ``[*B]``;
- continuous envs: the network outputs the action itself, shape ``[*B, A]``, which the actor clips to
  the env's action bounds.
"""

from __future__ import annotations

import torch
from tensordict.nn import TensorDictModule
from torch import nn

from torchrl_trees.envs.registry import EnvSpec, get_spec

__all__ = ["ClipAction", "GreedyAction", "oracle_actor"]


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


def oracle_actor(net: nn.Module, env: str | EnvSpec) -> TensorDictModule:
    """Wrap ``net`` (observation ``[*B, D]`` -> scores ``[*B, K]`` or action ``[*B, A]``) as an oracle.

    Args:
        net: the network, tensor in / tensor out; any observation normalisation belongs inside it.
        env: the environment name or :class:`EnvSpec` whose action encoding the actor follows.

    Returns:
        A ``TensorDictModule`` reading ``"observation"`` and writing ``"action"``, in eval mode.

    Example:
        >>> from tensordict import TensorDict
        >>> actor = oracle_actor(nn.Linear(4, 2), "cartpole")
        >>> actor(TensorDict(observation=torch.zeros(5, 4), batch_size=[5]))["action"].shape
        torch.Size([5])
    """
    spec = get_spec(env)
    head = GreedyAction() if spec.discrete else ClipAction(spec.action_low, spec.action_high)
    actor = TensorDictModule(nn.Sequential(net, head), in_keys=["observation"], out_keys=["action"])
    return actor.eval()
