"""Sensitivity analysis (the paper's Figures 8-9): mean return as one parameter of the rules is changed.

Each weight ``w_i`` (of one node, or of the same feature in all nodes together) is scaled to
``(1 + c) · w_i`` for changes ``c`` from -100 % (the feature removed) to +200 % (three times as
strong). A threshold near 0 cannot be scaled meaningfully, so by default it is shifted as the paper
does, ``t + c · w̄`` with ``w̄`` the node's mean ``|w_i|`` (``threshold="scale"`` scales it instead).
All variants of all parameters form one ensemble tree, evaluated in one batched rollout on the same
episodes as the unperturbed tree: at ``c = 0`` the curve is the tree's own return.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from matplotlib.figure import Figure

from torchrl_trees.envs import EnvSpec, resolve_env
from torchrl_trees.explain._style import figure
from torchrl_trees.modules import ObliqueTree, TreePolicy
from torchrl_trees.rollout import evaluate

__all__ = ["SensitivityResult", "perturbed_trees", "plot_sensitivity", "sensitivity"]

THRESHOLD_MODES = ("shift", "scale")


@dataclass
class SensitivityResult:
    """Mean returns of the perturbed trees.

    Attributes:
        changes: the relative changes ``c`` ``[C]`` (``0.0`` is exactly one of them).
        labels: the ``P`` parameters (feature names, then ``"threshold"``).
        returns: mean return per parameter and change, ``float64 [P, C]``.
        nodes: the split nodes whose parameters were changed together.
        threshold_mode: ``"shift"`` or ``"scale"``.
    """

    changes: torch.Tensor
    labels: list[str]
    returns: torch.Tensor
    nodes: list[int]
    threshold_mode: str

    @property
    def base_return(self) -> float:
        """The unperturbed tree's mean return (the curves at ``c = 0``)."""
        return float(self.returns[0, int((self.changes == 0).nonzero()[0])])


def _changes(step_percent: int) -> torch.Tensor:
    if not isinstance(step_percent, int) or step_percent < 1 or 100 % step_percent:
        raise ValueError(f"step_percent must be a positive int dividing 100 (5, 10, 20, ...), got {step_percent!r}")
    return torch.arange(-100, 201, step_percent, dtype=torch.float64) / 100


def perturbed_trees(tree: ObliqueTree, changes: torch.Tensor, nodes: list[int],
                    threshold_mode: str = "shift") -> tuple[ObliqueTree, list[str]]:
    """The ensemble of all variants: ``P × C`` trees (parameter-major) and the ``P`` parameter labels.

    The parameters are the features with a non-zero weight in some node of ``nodes`` (a zero weight
    stays zero when scaled) and the threshold.

    Example:
        >>> tree = ObliqueTree(torch.tensor([[2.0, 0.0]]), torch.tensor([1.0]), torch.zeros(2, 1),
        ...                    feature_names=["a", "b"])
        >>> variants, labels = perturbed_trees(tree, torch.tensor([-1.0, 0.0, 1.0]), [0])
        >>> labels, variants.weight[:3, 0, 0].tolist(), variants.threshold[3:].squeeze(-1).tolist()
        (['a', 'threshold'], [0.0, 2.0, 4.0], [0.0, 1.0, 2.0])
    """
    if threshold_mode not in THRESHOLD_MODES:
        raise ValueError(f"threshold_mode must be one of {THRESHOLD_MODES}, got {threshold_mode!r}")
    if not nodes:
        raise ValueError("no split nodes to perturb (the tree is constant)")
    names = tree.feature_names or tuple(f"x[{j}]" for j in range(tree.n_features))
    w, t = tree.weight.detach(), tree.threshold.detach()
    idx = torch.tensor(nodes)
    features = [j for j in range(tree.n_features) if bool((w[idx, j] != 0).any())]
    labels = [names[j] for j in features] + ["threshold"]
    c = changes.to(w.dtype)
    n_c, n_p = c.shape[0], len(labels)
    weight = w.expand(n_p, n_c, *w.shape).clone()
    threshold = t.expand(n_p, n_c, *t.shape).clone()
    for p, j in enumerate(features):
        weight[p][:, idx, j] = w[idx, j] * (1 + c[:, None])
    if threshold_mode == "shift":
        threshold[-1][:, idx] = t[idx] + c[:, None] * w[idx].abs().mean(-1)
    else:
        threshold[-1][:, idx] = t[idx] * (1 + c[:, None])
    leaf = tree.leaf_value.detach().expand(n_p * n_c, *tree.leaf_value.shape)
    slope = None if tree.leaf_weight is None else tree.leaf_weight.detach().expand(n_p * n_c, *tree.leaf_weight.shape)
    variants = ObliqueTree(weight.reshape(n_p * n_c, *w.shape), threshold.reshape(n_p * n_c, *t.shape),
                           leaf.clone(), kind=tree.kind, feature_names=tree.feature_names,
                           action_names=tree.action_names, leaf_weight=None if slope is None else slope.clone(),
                           action_low=tree.action_low, action_high=tree.action_high)
    return variants, labels


def sensitivity(tree: ObliqueTree, env, *, episodes: int, seed: int, nodes: list[int] | None = None,
                step_percent: int = 10, threshold_mode: str = "shift", progress: bool = True,
                num_threads: int | None = 1, backend: str = "auto") -> SensitivityResult:
    """Mean return of ``tree`` on ``episodes`` episodes (``seed``) as each parameter changes.

    Args:
        tree: a single tree.
        env: the environment: a registry name or anything :func:`~torchrl_trees.envs.resolve_env` accepts.
        episodes, seed: the evaluation episodes (use the run's test episodes to compare with it).
        nodes: the split nodes whose parameters change together (default: every real split, as in
            the paper's Figure 9; ``[0]``: the root alone).
        step_percent: the grid of changes, ``-100 % .. +200 %`` in these steps.
        threshold_mode: ``"shift"`` (``t + c·w̄``, the paper's) or ``"scale"`` (``(1 + c)·t``).
        progress: show a progress bar over the rollout.
        num_threads, backend: as in :func:`~torchrl_trees.rollout.evaluate` (``backend="envpool"``:
            the P × C variants' episodes on EnvPool, several times faster on Box2D and MuJoCo).

    Example:
        >>> tree = ObliqueTree(torch.tensor([[0.0, 0.0, 1.0, 0.0]]), torch.zeros(1), torch.eye(2))
        >>> result = sensitivity(tree, "cartpole", episodes=3, seed=0, step_percent=50, progress=False)
        >>> result.labels, result.returns.shape
        (['x[2]', 'threshold'], torch.Size([2, 7]))
    """
    if len(tree.ensemble_shape):
        raise ValueError("sensitivity needs a single tree; select one member with tree[e]")
    changes = _changes(step_percent)
    if nodes is None:
        nodes = [k for k in range(tree.n_nodes) if bool((tree.weight[k] != 0).any())]
    variants, labels = perturbed_trees(tree, changes, list(nodes), threshold_mode)
    env = resolve_env(env)
    result = evaluate(TreePolicy(variants, env.action_spec), env, episodes=episodes, seed=seed,
                      record_observations=False, progress=progress, num_threads=num_threads, backend=backend)
    returns = result.returns.double().mean(-1).reshape(len(labels), changes.shape[0])
    return SensitivityResult(changes=changes, labels=labels, returns=returns, nodes=list(nodes),
                             threshold_mode=threshold_mode)


def plot_sensitivity(spec: EnvSpec, panels: list[tuple[str, SensitivityResult]], title: str) -> Figure:
    """One panel per ``(subtitle, result)``: mean return against the change, one curve per parameter."""
    fig = figure(5.0 * len(panels) + 0.5, 3.8)
    axes = fig.subplots(1, len(panels), squeeze=False, sharey=True)[0]
    for axis, (subtitle, result) in zip(axes, panels, strict=True):
        x = (100 * result.changes).numpy()
        for label, curve in zip(result.labels, result.returns, strict=True):
            name = label
            if label == "threshold":
                name = "threshold t + c·w̄" if result.threshold_mode == "shift" else "threshold"
            axis.plot(x, curve.numpy(), marker="o", ms=2.5, lw=1.2, label=name,
                      ls="--" if label == "threshold" else "-")
        if spec.reward_threshold is not None:  # an env outside the registry may have none
            axis.axhline(spec.reward_threshold, color="tab:green", lw=0.9, ls="-.", label="solved threshold")
        axis.axvline(0.0, color="0.6", lw=0.8)
        axis.set_xlabel("change c of the parameter [%]")
        axis.set_title(f"{subtitle}\nunperturbed return {result.base_return:.1f}", fontsize=9)
        axis.legend(fontsize=7)
    axes[0].set_ylabel("mean return")
    fig.suptitle(title, fontsize=10)
    return fig
