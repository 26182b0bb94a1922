"""CART baseline: scikit-learn's decision trees returned as an (axis-parallel) ``ObliqueTree``."""

from __future__ import annotations

from collections.abc import Sequence

from torchrl_trees.fitting._inputs import fit_inputs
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
        depth: ``max_depth`` of the sklearn tree and depth of the result.
        **hyperparameters: passed to the sklearn estimator (e.g. ``min_samples_leaf``, ``criterion``).
        The other arguments are those of :func:`~torchrl_trees.fitting.fit_opct`.

    Returns:
        An :class:`ObliqueTree` with ensemble shape ``[T]`` (one-hot weights, float32).

    Example:
        >>> import torch
        >>> x = torch.randn(100, 2)
        >>> tree = fit_cart(x, (x[:, 0] > 0.3).long(), depth=2, seed=0)
        >>> tree.weight.shape
        torch.Size([1, 3, 2])
    """
    from sklearn.tree import DecisionTreeClassifier, DecisionTreeRegressor

    x, y, labels, depth = fit_inputs(observations, targets, depth=depth, task=task, n_classes=n_classes)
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
        trees.append(ObliqueTree.from_sklearn(est, depth=depth, n_classes=k, feature_names=feature_names,
                                              action_names=action_names))
    return ObliqueTree.stack(trees).to(x.device)
