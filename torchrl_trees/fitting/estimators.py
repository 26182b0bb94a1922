"""scikit-learn estimators around :func:`fit_opct`: ``OPCTClassifier`` and ``OPCTRegressor``."""

from __future__ import annotations

import numbers

import numpy as np
import torch
from sklearn.base import BaseEstimator, ClassifierMixin, RegressorMixin
from sklearn.utils import check_random_state
from sklearn.utils.multiclass import check_classification_targets
from sklearn.utils.validation import check_is_fitted, column_or_1d, validate_data

from torchrl_trees.fitting.opct import OPCT_DEFAULTS, _fit_opct_with_info
from torchrl_trees.modules import ObliqueTree

__all__ = ["OPCTClassifier", "OPCTRegressor"]


class _OPCTBase(BaseEstimator):
    def __init__(
        self,
        max_depth: int = 5,
        *,
        random_state=None,
        max_iter: int = 100,
        lr: float = 0.1,
        C: float = 10.0,
        tol: float = 1e-2,
        eps: float = 1e-8,
        adam_beta1: float = 0.9,
        adam_beta2: float = 0.999,
        min_examples_to_split: int = 2,
        min_impurity_decrease: float = 0.05,
        score_tol: float = 0.0,
        split_subsample: int = 0,
        direction_tol: float = 0.0,
    ):
        self.max_depth = max_depth
        self.random_state = random_state
        self.max_iter = max_iter
        self.lr = lr
        self.C = C
        self.tol = tol
        self.eps = eps
        self.adam_beta1 = adam_beta1
        self.adam_beta2 = adam_beta2
        self.min_examples_to_split = min_examples_to_split
        self.min_impurity_decrease = min_impurity_decrease
        self.score_tol = score_tol
        self.split_subsample = split_subsample
        self.direction_tol = direction_tol

    def _seed(self) -> int:
        if isinstance(self.random_state, numbers.Integral) and not isinstance(self.random_state, bool):
            return int(self.random_state)
        return int(check_random_state(self.random_state).randint(2**31 - 1))

    def _fit_tree(self, x: np.ndarray, y, task: str, n_classes: int | None) -> None:
        if x.shape[0] < 2:
            raise ValueError(f"n_samples = {x.shape[0]}: an OPCT needs at least 2 samples to fit")
        hp = {k: getattr(self, k) for k in OPCT_DEFAULTS}
        tree, info = _fit_opct_with_info(
            torch.from_numpy(np.array(x, dtype=np.float32)), torch.from_numpy(np.array(y)),
            depth=self.max_depth, n_trees=1, task=task, seed=[self._seed()], n_classes=n_classes,
            num_threads=1, hyperparameters=hp,
        )
        self.n_iter_ = max(1, info["n_iter"])  # most Adam iterations any node ran
        # the single tree, without the ensemble dimension
        self.tree_ = ObliqueTree(tree.weight[0], tree.threshold[0], tree.leaf_value[0], kind=task)

    def _raw_predict(self, X) -> np.ndarray:
        check_is_fitted(self, "tree_")
        x = validate_data(self, X, reset=False, dtype=np.float32)
        with torch.no_grad():
            return self.tree_(torch.from_numpy(np.array(x, dtype=np.float32))).numpy()


class OPCTClassifier(ClassifierMixin, _OPCTBase):
    """Oblique predictive clustering tree classifier (spyct's algorithm, torch implementation).

    Args:
        max_depth: depth of the (complete, tensor-stored) tree.
        random_state: int, ``RandomState`` or None: the seed of the hyperplane initialisation.
        max_iter, lr, C, tol, eps, adam_beta1, adam_beta2, min_examples_to_split,
            min_impurity_decrease, score_tol, split_subsample, direction_tol: see
            :data:`~torchrl_trees.fitting.OPCT_DEFAULTS`.

    Attributes:
        tree_: the fitted :class:`ObliqueTree` (leaf values are the class frequencies, one column
            per entry of ``classes_``).
        n_iter_: the most Adam iterations any node ran.
        classes_: the class labels ``[K]``.

    Shapes:
        ``fit(X [N, D], y [N])``; ``predict(X [M, D]) -> [M]``; ``predict_proba(X) -> [M, K]``.

    Example:
        >>> X = np.random.default_rng(0).normal(size=(300, 2))
        >>> y = np.where(X[:, 0] - X[:, 1] > 0, "right", "left")
        >>> clf = OPCTClassifier(max_depth=1, random_state=0).fit(X, y)
        >>> clf.score(X, y) > 0.95, clf.classes_.tolist()
        (True, ['left', 'right'])
    """

    def fit(self, X, y):
        """Fit one tree to ``X [N, D]``, labels ``y [N]`` (any hashable labels)."""
        x, y = validate_data(self, X, y, dtype=np.float32, y_numeric=False)
        y = column_or_1d(y, warn=True)
        check_classification_targets(y)
        self.classes_, codes = np.unique(y, return_inverse=True)
        self._fit_tree(x, codes.astype(np.int64), "classification", len(self.classes_))
        return self

    def predict_proba(self, X) -> np.ndarray:
        """Class frequencies of the reached leaf, ``[M, K]`` (columns follow ``classes_``)."""
        return self._raw_predict(X).astype(np.float64)

    def predict(self, X) -> np.ndarray:
        """The most frequent class of the reached leaf, ``[M]``."""
        proba = self.predict_proba(X)  # first: it checks that the estimator is fitted
        return self.classes_[proba.argmax(-1)]


class OPCTRegressor(RegressorMixin, _OPCTBase):
    """Oblique predictive clustering tree regressor (spyct's algorithm, torch implementation).

    Multi-output ``y [N, K]`` is one multi-target tree (spyct's predictive clustering), as for
    continuous actions.

    Attributes:
        tree_: the fitted :class:`ObliqueTree` (leaf values are the mean target).
        n_iter_: the most Adam iterations any node ran.

    Shapes:
        ``fit(X [N, D], y [N] or [N, K])``; ``predict(X [M, D]) -> [M]`` or ``[M, K]``.

    Example:
        >>> X = np.random.default_rng(0).normal(size=(300, 2))
        >>> y = np.where(X[:, 0] - X[:, 1] > 0, 2.0, -1.0)
        >>> OPCTRegressor(max_depth=2, random_state=0).fit(X, y).score(X, y) > 0.9
        True
    """

    def fit(self, X, y):
        """Fit one tree to ``X [N, D]`` and targets ``y [N]`` or ``[N, K]``."""
        x, y = validate_data(self, X, y, dtype=np.float32, multi_output=True, y_numeric=True)
        y = np.asarray(y, dtype=np.float32)
        self._y_1d = y.ndim == 1
        self._fit_tree(x, y, "regression", None)
        return self

    def predict(self, X) -> np.ndarray:
        """The mean target of the reached leaf, ``[M]`` (or ``[M, K]`` for multi-output)."""
        out = self._raw_predict(X).astype(np.float64)
        return out[:, 0] if self._y_1d else out

    def __sklearn_tags__(self):
        tags = super().__sklearn_tags__()
        tags.target_tags.multi_output = True
        return tags
