"""The :class:`~torchrl_trees.modules.ObliqueTree` arguments of a fitted scikit-learn decision tree
(identical predictions), for ``ObliqueTree.from_sklearn``; no import of the tree module."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch

__all__ = ["read_sklearn_tree"]


def _round_down_to_float32(t: np.ndarray) -> np.ndarray:
    """The largest float32 ``<= t``: for every float32 ``x``, ``x > t`` iff ``x > result``."""
    t32 = t.astype(np.float32)
    above = t32.astype(np.float64) > t
    t32[above] = np.nextafter(t32[above], np.float32(-np.inf))
    return t32


def read_sklearn_tree(
    estimator,
    *,
    depth: int | None = None,
    n_classes: int | None = None,
    feature_names: Sequence[str] | None = None,
    action_names: Sequence[str] | None = None,
) -> dict:
    """The constructor arguments :meth:`ObliqueTree.from_sklearn` builds its tree from."""
    from sklearn.tree import DecisionTreeClassifier, DecisionTreeRegressor

    if not isinstance(estimator, DecisionTreeClassifier | DecisionTreeRegressor):
        raise TypeError(
            "from_sklearn expects a sklearn.tree.DecisionTreeClassifier or DecisionTreeRegressor, "
            f"got {type(estimator).__name__}"
        )
    if not hasattr(estimator, "tree_"):
        raise ValueError(f"the {type(estimator).__name__} is not fitted yet; call .fit(X, y) first")
    sk = estimator.tree_
    classification = isinstance(estimator, DecisionTreeClassifier)
    n_features = int(estimator.n_features_in_)
    sk_depth = max(1, int(sk.max_depth))
    if depth is None:
        depth = sk_depth
    elif not isinstance(depth, int) or depth < sk_depth:
        raise ValueError(f"depth must be an int >= the sklearn tree's depth {sk_depth}, got {depth!r}")
    if feature_names is None and hasattr(estimator, "feature_names_in_"):
        feature_names = [str(n) for n in estimator.feature_names_in_]

    values = np.asarray(sk.value, dtype=np.float64)  # [nodes, n_outputs, n_classes or 1]
    if classification:
        if estimator.n_outputs_ != 1:
            raise ValueError(f"multi-output classifiers are not supported (n_outputs_={estimator.n_outputs_})")
        classes = np.asarray(estimator.classes_)
        proba = values[:, 0, :]
        proba = proba / np.maximum(proba.sum(-1, keepdims=True), np.finfo(np.float64).tiny)
        if np.issubdtype(classes.dtype, np.integer) and classes.min() >= 0:
            columns = classes.astype(np.int64)
            width = int(columns.max()) + 1 if n_classes is None else n_classes
            if width <= columns.max():
                raise ValueError(f"n_classes={n_classes} but the classifier knows class {columns.max()}")
        else:
            columns = np.arange(len(classes))
            width = len(classes) if n_classes is None else n_classes
            if width != len(classes):
                raise ValueError(f"n_classes={n_classes} but the classifier has {len(classes)} non-integer "
                                 "classes; leave n_classes unset")
            if action_names is None:
                action_names = [str(c) for c in classes]
        node_values = np.zeros((sk.node_count, width))
        node_values[:, columns] = proba
    else:
        node_values = values[:, :, 0]
    n_out = node_values.shape[1]

    n_nodes = 2**depth - 1
    weight = np.zeros((n_nodes, n_features), dtype=np.float32)
    threshold = np.zeros(n_nodes, dtype=np.float32)
    leaf_value = np.zeros((2**depth, n_out), dtype=np.float32)
    thresholds32 = _round_down_to_float32(np.asarray(sk.threshold, dtype=np.float64))
    stack = [(0, 0, 0)]  # (sklearn node, our breadth-first index, level)
    while stack:
        sk_node, ours, level = stack.pop()
        left, right = sk.children_left[sk_node], sk.children_right[sk_node]
        if left != -1:  # internal node
            weight[ours, sk.feature[sk_node]] = 1.0
            threshold[ours] = thresholds32[sk_node]
            stack.append((left, 2 * ours + 1, level + 1))
            stack.append((right, 2 * ours + 2, level + 1))
        else:  # leaf, possibly above the full depth: its subtree is pass-through (zeros)
            position = ours - (2**level - 1)
            span = 2 ** (depth - level)
            leaf_value[position * span : (position + 1) * span] = node_values[sk_node]
    return {"weight": torch.from_numpy(weight), "threshold": torch.from_numpy(threshold),
            "leaf_value": torch.from_numpy(leaf_value), "kind": "classification" if classification else "regression",
            "feature_names": feature_names, "action_names": action_names}
