"""``TreePolicy``: an :class:`ObliqueTree` as a drop-in TorchRL policy (``"observation"`` -> ``"action"``)."""

from __future__ import annotations

import torch
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.data import (
    Bounded,
    Categorical,
    Composite,
    MultiCategorical,
    MultiOneHot,
    OneHot,
    TensorSpec,
    Unbounded,
)
from torchrl.envs import EnvBase

from torchrl_trees.modules.tree import ObliqueTree

__all__ = ["TreeAction", "TreePolicy"]


def _per_env_bound(bound: torch.Tensor, dim: int, which: str) -> torch.Tensor:
    """Reduce a spec bound of shape ``[*batch, A]`` to ``[A]`` (all env copies must agree)."""
    flat = bound.reshape(-1, dim)
    if not bool((flat == flat[0]).all()):
        raise ValueError(f"the action spec's {which} bound differs between batched envs; "
                         "TreePolicy needs one bound per action dimension")
    return flat[0].clone()


class TreeAction(nn.Module):
    """Tensor-level policy: observations ``[*E, *B, D]`` -> actions in the encoding of ``action_spec``.

    - ``Categorical`` spec: int64 index ``[*E, *B]`` (argmax of a classification tree's scores);
    - ``OneHot`` spec: one-hot ``[*E, *B, n]`` of that index, in the spec's dtype;
    - ``Bounded`` continuous spec: a regression tree's value ``[*E, *B, A]`` clipped to the bounds;
    - ``Unbounded`` continuous spec: the value as it is.

    Example:
        >>> from torchrl.data import Categorical
        >>> tree = ObliqueTree(torch.ones(1, 1), torch.zeros(1), torch.tensor([[1.0, 0.0], [0.0, 1.0]]))
        >>> TreeAction(tree, Categorical(2))(torch.tensor([[-1.0], [1.0]]))
        tensor([0, 1])
    """

    def __init__(self, tree: ObliqueTree, action_spec):
        super().__init__()
        if not isinstance(tree, ObliqueTree):
            raise TypeError(f"tree must be an ObliqueTree, got {type(tree).__name__}")
        if isinstance(action_spec, Composite):
            if "action" not in action_spec.keys():
                raise ValueError("the Composite spec has no 'action' entry; pass env.action_spec")
            action_spec = action_spec["action"]
        self.tree = tree
        self.dtype = action_spec.dtype
        k = tree.n_outputs
        if isinstance(action_spec, MultiOneHot | MultiCategorical):
            raise ValueError(f"{type(action_spec).__name__} action specs are not supported "
                             "(a tree chooses one discrete action)")
        if isinstance(action_spec, Categorical | OneHot):
            n = action_spec.space.n
            if tree.kind != "classification":
                raise ValueError(f"a discrete action spec ({type(action_spec).__name__}) needs a "
                                 "classification tree; this tree is a regression tree")
            if k != n:
                raise ValueError(f"the tree scores {k} actions but the action spec has {n}")
            self.encoding = "onehot" if isinstance(action_spec, OneHot) else "index"
            self.n_actions = n
        elif isinstance(action_spec, Bounded | Unbounded) and action_spec.domain == "continuous":
            if tree.kind != "regression":
                raise ValueError("a continuous action spec needs a regression tree; this tree is a "
                                 "classification tree")
            dim = action_spec.shape[-1] if len(action_spec.shape) else 1
            if k != dim:
                raise ValueError(f"the tree outputs {k} values but the action spec has {dim} dimensions "
                                 f"(spec shape {tuple(action_spec.shape)})")
            if isinstance(action_spec, Bounded):
                self.encoding = "clip"
                self.register_buffer("low", _per_env_bound(action_spec.space.low, dim, "low"))
                self.register_buffer("high", _per_env_bound(action_spec.space.high, dim, "high"))
            else:
                self.encoding = "value"
        else:
            raise ValueError(f"unsupported action spec {type(action_spec).__name__} "
                             f"(domain {getattr(action_spec, 'domain', '?')}); use Categorical, OneHot, "
                             "Bounded or Unbounded")

    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        if self.encoding == "index":
            return self.tree.predict_action(observation).to(self.dtype)
        if self.encoding == "onehot":
            return nn.functional.one_hot(self.tree.predict_action(observation), self.n_actions).to(self.dtype)
        value = self.tree(observation)
        if self.encoding == "clip":
            value = torch.clamp(value, self.low, self.high)
        return value.to(self.dtype)


def _check_observation_size(tree: ObliqueTree, spec, key) -> None:
    if isinstance(spec, Composite):
        if key not in spec.keys(True):
            raise ValueError(f"the observation spec has no {key!r} entry (it has {list(spec.keys(True))}); "
                             "pass observation_key=... to TreePolicy")
        spec = spec[key]
    size = spec.shape[-1] if len(spec.shape) else 1
    if size != tree.n_features:
        raise ValueError(f"the tree reads {tree.n_features} features but the env's {key!r} has "
                         f"{size} (spec shape {tuple(spec.shape)}); was the tree fitted for another env?")


class TreePolicy(TensorDictModule):
    """An :class:`ObliqueTree` as a TorchRL policy: reads ``"observation"``, writes ``"action"``.

    Actions follow the env's action spec (see :class:`TreeAction`): an int64 index for
    ``Categorical``, one-hot for ``OneHot``, clipped floats for ``Bounded``. Works with
    ``env.rollout(policy=...)`` and TorchRL collectors. With an ensemble tree of shape ``(T,)`` and
    observations ``[T, N, D]`` (e.g. a ``T×N`` batched env reshaped to ``[T, N]``), tree ``t`` acts
    on row ``t``.

    Args:
        tree: the tree (or ensemble).
        action_spec: a TorchRL spec (e.g. ``make_env("cartpole").action_spec``), a TorchRL env (then
            ``observation_spec`` is taken from it too), or any env :func:`~torchrl_trees.envs.resolve_env`
            accepts (a registry name such as ``"cartpole"``, a gymnasium id or ``Env``, a
            :class:`~torchrl_trees.envs.ResolvedEnv`; then the tree's number of features is checked
            against the env's observation size).
        observation_spec: optional; the env's observation spec (a ``Composite`` holding
            ``observation_key``, or the entry itself). When given, a tree whose number of features
            differs from the observation size is refused here, not at the first step.
        observation_key / action_key: the tensordict keys (default ``"observation"``/``"action"``).

    Example:
        >>> from tensordict import TensorDict
        >>> from torchrl.data import Bounded
        >>> tree = ObliqueTree(torch.ones(1, 3), torch.zeros(1), torch.tensor([[-5.0], [5.0]]),
        ...                    kind="regression")
        >>> policy = TreePolicy(tree, Bounded(low=-2.0, high=2.0, shape=(1,)))
        >>> policy(TensorDict(observation=torch.ones(4, 3), batch_size=[4]))["action"][:, 0]
        tensor([2., 2., 2., 2.])
    """

    def __init__(self, tree: ObliqueTree, action_spec, *, observation_spec=None,
                 observation_key="observation", action_key="action"):
        n_observations = None
        if isinstance(action_spec, EnvBase):
            env = action_spec
            action_spec, observation_spec = env.action_spec, observation_spec or env.observation_spec
        elif not isinstance(action_spec, TensorSpec):
            # An env id, gymnasium env, ResolvedEnv, ...: envs is a peer of modules, not below it, so
            # it is imported here, lazily, and only when given something that is not a spec.
            from torchrl_trees.envs import resolve_env

            resolved = resolve_env(action_spec)
            action_spec, n_observations = resolved.action_spec, resolved.spec.observation_dim
        module = TreeAction(tree, action_spec)
        if observation_spec is not None:
            _check_observation_size(tree, observation_spec, observation_key)
        elif n_observations is not None and n_observations != tree.n_features:
            raise ValueError(f"the tree reads {tree.n_features} features but {resolved.spec.name}'s "
                             f"observations have {n_observations}; was the tree fitted for another env?")
        super().__init__(module, in_keys=[observation_key], out_keys=[action_key])

    @property
    def tree(self) -> ObliqueTree:
        """The wrapped :class:`ObliqueTree`."""
        return self.module.tree

    @property
    def ensemble_shape(self) -> torch.Size:
        """The tree's ensemble shape ``*E`` (observations must be ``[*E, *B, D]``)."""
        return self.module.tree.ensemble_shape
