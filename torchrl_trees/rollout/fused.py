"""``FusedRunner`` (``backend="fused"``): a tree and its env in one compiled C loop per episode."""

from __future__ import annotations

import torch

from torchrl_trees.envs.factory import TORCH_ENVS
from torchrl_trees.native import build as _native
from torchrl_trees.native import rollout as _fused
from torchrl_trees.rollout.runner import EvaluationResult, Runner


class FusedRunner(Runner):
    """A float32 :class:`~torchrl_trees.modules.TreePolicy` (or 1-D ensemble) on the CPU, each episode
    in the C kernel of :mod:`torchrl_trees.native.rollout` on ``num_workers`` threads: 9-38x faster
    than the batched torch step (``benchmarks/evaluation.py``). The episodes are
    :class:`~torchrl_trees.rollout.TorchRunner`'s but for the rare last-bit differences that
    :mod:`torchrl_trees.native.rollout` describes. Other policies run on the :attr:`twin`.

    Example:
        >>> from torchrl_trees import ObliqueTree, TreePolicy, make_env
        >>> from torchrl_trees.envs import resolve_env
        >>> tree = ObliqueTree(torch.tensor([[0.0, 0.0, 1.0, 0.5]]), torch.zeros(1), torch.eye(2))
        >>> FusedRunner().supports(TreePolicy(tree, make_env("cartpole")), resolve_env("cartpole")) is None
        True
    """

    name = "fused"
    twin = "torch"

    def supports_env(self, env):
        if env.kind != "registry" or env.spec.name not in _fused.ENV_IDS:
            return (f"backend='fused' runs the registry's {', '.join(sorted(_fused.ENV_IDS))}; "
                    f"{env.spec.name} has no fused kernel, use backend='auto'")
        return None

    def supports(self, policy, env, device="cpu"):
        if (why := self.supports_env(env)) is not None:
            return why
        why = (_fused.why_not(policy, env.spec.name) if torch.device(device).type == "cpu"
               else f"device={device!r}; the kernel runs on the CPU")
        if why is None:
            return None
        return (f"backend='fused' runs a TreePolicy of a float32 tree (or 1-D ensemble) on the CPU, on one "
                f"of {sorted(_fused.ENV_IDS)}; here {why}. Use backend='auto' or 'torch'")

    def unavailable(self, warn=False):
        if _fused.load() is not None:
            return None
        if warn:
            _fused.warn_unavailable()
        return (f"the compiled rollout kernel is unavailable ({_fused.unavailable_reason()}); "
                f"{_native.FIX}, or use backend='auto' or 'torch'")

    def run(self, policy, env, *, episodes, seed, record=True, num_workers=None, **_):
        spec, arrays = env.spec, _fused.fused_policy(policy, env.spec.name)
        init = TORCH_ENVS[spec.name].initial_states(episodes, seed).repeat(arrays[0].shape[0], 1)  # torch's, per member
        returns, lengths, observations = _fused.run(spec.name, init, episodes, arrays, spec.max_episode_steps,
                                                    record_observations=record, n_threads=num_workers)
        return EvaluationResult.from_flat(returns, lengths, observations, episodes)
