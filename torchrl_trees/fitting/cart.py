"""CART baseline: scikit-learn's decision trees returned as an (axis-parallel) ``ObliqueTree``."""

from __future__ import annotations

from collections.abc import Sequence

import torch

from torchrl_trees.fitting._inputs import as_observations, as_targets, check_common
from torchrl_trees.fitting.seeds import tree_seeds
from torchrl_trees.modules import ObliqueTree

__all__ = ["fit_cart"]


def fit_cart(
    observations,
    targets,
    *,
    depth: int,
    n_trees: int | None = None,
    task: str = "classification",
    seed: int | Sequence[int],
    n_classes: int | None = None,
    feature_names: Sequence[str] | None = None,
    action_names: Sequence[str] | None = None,
    **hyperparameters,
) -> ObliqueTree:
    """Fit scikit-learn CART trees (``DecisionTreeClassifier`` / ``DecisionTreeRegressor``).

    Same signature and result layout as :func:`~torchrl_trees.fitting.fit_opct`, so the two are
    interchangeable in the pipeline. Tree ``k`` uses ``random_state = tree_seeds(seed)[k] % 2**32``
    (CART is deterministic up to tie-breaking between equally good features, so the trees usually
    coincide). Classification targets ``[N, K]`` (one-hot or probabilities) are reduced to their
    argmax class. The conversion is :meth:`ObliqueTree.from_sklearn` (identical predictions).

    Args:
        observations: ``[N, D]``.
        targets: class indices ``[N]`` or ``[N, K]`` scores (classification), ``[N]`` or ``[N, K]``
            (regression).
        depth: ``max_depth`` of the sklearn tree and depth of the result.
        n_trees: ``T`` (default 1, or ``len(seed)``).
        task: ``"classification"`` or ``"regression"``.
        seed: int or one seed per tree.
        n_classes: ``K`` for class-index targets (default ``max(targets) + 1``).
        feature_names, action_names: passed on to the :class:`ObliqueTree`.
        **hyperparameters: passed to the sklearn estimator (e.g. ``min_samples_leaf``, ``criterion``).

    Returns:
        An :class:`ObliqueTree` with ensemble shape ``[T]`` (one-hot weights, float32).

    Example:
        >>> x = torch.randn(100, 2)
        >>> tree = fit_cart(x, (x[:, 0] > 0.3).long(), depth=2, seed=0)
        >>> tree.weight.shape
        torch.Size([1, 3, 2])
    """
    from sklearn.tree import DecisionTreeClassifier, DecisionTreeRegressor

    x = as_observations(observations)
    n = x.shape[0]
    depth = check_common(n, depth)
    y, labels = as_targets(targets, n, task=task, n_classes=n_classes)
    seeds = tree_seeds(seed, n_trees)
    for bad in ("max_depth", "random_state"):
        if bad in hyperparameters:
            raise TypeError(f"pass {bad} through depth= / seed=, not as a hyperparameter")
    x_np = x.cpu().numpy()
    if task == "classification":
        k = y.shape[1]
        y_np = (labels if labels is not None else y.argmax(-1)).cpu().numpy()
        make = DecisionTreeClassifier
    else:
        k = None
        y_np = y.cpu().numpy()
        make = DecisionTreeRegressor
    trees = []
    for s in seeds:
        est = make(max_depth=depth, random_state=s % 2**32, **hyperparameters).fit(x_np, y_np)
        trees.append(
            ObliqueTree.from_sklearn(
                est, depth=depth, n_classes=k, feature_names=feature_names, action_names=action_names
            )
        )
    return ObliqueTree(
        torch.stack([t.weight for t in trees]).to(x.device),
        torch.stack([t.threshold for t in trees]).to(x.device),
        torch.stack([t.leaf_value for t in trees]).to(x.device),
        kind=task,
        feature_names=trees[0].feature_names,
        action_names=trees[0].action_names,
    )
