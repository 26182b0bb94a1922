"""Explaining a distilled tree (the paper's §4.3-4.4 and beyond) for any finished run.

``explain_run(run_dir)`` writes ``<run dir>/explain/``: decision surfaces of oracle and tree
(:mod:`~torchrl_trees.explain.surface`), the tree drawn with visit counts
(:mod:`~torchrl_trees.explain.drawing`), distances to the hyperplanes along an episode
(:mod:`~torchrl_trees.explain.distance`), the return's sensitivity to every weight and threshold
(:mod:`~torchrl_trees.explain.sensitivity`), compactness, and where tree and oracle disagree plus
each node's feature importance (:mod:`~torchrl_trees.explain.importance`), all in ``explain.md``.
"""

from torchrl_trees.explain.distance import plot_distances, split_nodes
from torchrl_trees.explain.drawing import plot_tree
from torchrl_trees.explain.importance import (
    disagreement,
    feature_importance,
    node_disagreement,
    plot_importance,
)
from torchrl_trees.explain.report import ExplainResult, explain_run
from torchrl_trees.explain.routing import hyperplane_distance, node_paths, visit_counts
from torchrl_trees.explain.run import ExplainRun, env_of, find_runs, load_oracle_of, load_run
from torchrl_trees.explain.sensitivity import (
    SensitivityResult,
    perturbed_trees,
    plot_sensitivity,
    sensitivity,
)
from torchrl_trees.explain.surface import (
    DecisionGrid,
    SliceAxis,
    choose_slice,
    decision_grid,
    plot_decision_surfaces,
    plot_disagreement_map,
    policy_actions,
)

__all__ = [
    "DecisionGrid",
    "ExplainResult",
    "ExplainRun",
    "SensitivityResult",
    "SliceAxis",
    "choose_slice",
    "decision_grid",
    "disagreement",
    "env_of",
    "explain_run",
    "feature_importance",
    "find_runs",
    "hyperplane_distance",
    "load_oracle_of",
    "load_run",
    "node_disagreement",
    "node_paths",
    "perturbed_trees",
    "plot_decision_surfaces",
    "plot_disagreement_map",
    "plot_distances",
    "plot_importance",
    "plot_sensitivity",
    "plot_tree",
    "policy_actions",
    "sensitivity",
    "split_nodes",
    "visit_counts",
]
