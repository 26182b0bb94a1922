"""One file format for :class:`ObliqueTree`: tensors plus metadata, written atomically, loaded safely.

A tree file is untrusted input (it may come from anyone's run directory). :func:`load_tree` bounds
it before anything large is allocated: the file size (:data:`MAX_TREE_FILE_BYTES`), broadcast
(stride-0) tensors (refused by :func:`~torchrl_trees._io.safe_torch_load`), the depth both as the
stored ``depth`` field and as the tensors' shapes (:data:`MAX_LOAD_DEPTH`), the tensors' elements
(:data:`MAX_LOAD_ELEMENTS`) and ensemble members (:data:`MAX_LOAD_TREES`); it refuses NaN and
infinite values and names that hold control characters. Every refusal is a ``ValueError`` naming the
file, the field and the limit.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import torch

from torchrl_trees._io import MiB, atomic_write, safe_torch_load
from torchrl_trees.modules.tree import ObliqueTree

__all__ = ["FORMAT", "MAX_LOAD_DEPTH", "MAX_LOAD_ELEMENTS", "MAX_LOAD_TREES", "MAX_TREE_FILE_BYTES", "VERSION",
           "load_tree", "save_tree"]

FORMAT = "torchrl_trees.ObliqueTree"
VERSION = 1

MAX_LOAD_DEPTH = 12
"""Deepest tree :func:`load_tree` accepts by default: the deepest tree distillation fits
(:data:`torchrl_trees.distillation.MAX_DEPTH`, the CLI's limit). A complete depth-``d`` tree has
``2**d - 1`` nodes, and its exports and explanations touch each one: a depth-16 tree's listing is
200,000 lines and the explainer does not finish. ``ObliqueTree.load(path, max_depth=...)`` raises
the limit for a file one trusts."""

MAX_LOAD_ELEMENTS = 1 << 24
"""Most tensor elements (weight, threshold and leaf values together) a tree file may hold: 64 MiB of
float32, e.g. a depth-12 tree of 4,000 features or 500 depth-12 trees of 8 features."""

MAX_LOAD_TREES = 1 << 16
"""Most ensemble members a tree file may hold."""

MAX_TREE_FILE_BYTES = 64 * MiB
"""Largest tree file read (checked before reading, and against the archive's declared sizes)."""

_WHAT = "ObliqueTree file"


def _check_finite(tensors: dict, what: str) -> None:
    """Refuse NaN or infinite weights, thresholds or leaf values, naming the tensor and one position."""
    for key in ("weight", "threshold", "leaf_value"):
        t = tensors[key].detach()
        bad = ~torch.isfinite(t)
        if bool(bad.any()):
            first = int(bad.reshape(-1).to(torch.uint8).argmax())  # no index list of every bad element
            pos = tuple(int(i) for i in torch.unravel_index(torch.tensor(first), t.shape))
            raise ValueError(f"{what}: tensor {key!r} holds {int(bad.sum()):,} non-finite values "
                             f"({float(t[pos])} at index {pos}); a tree's weights, thresholds and "
                             "leaf values must all be finite")


def save_tree(tree: ObliqueTree, path: str | os.PathLike) -> None:
    """The implementation of :meth:`ObliqueTree.save`.

    A tree holding NaN or infinite values is refused (:func:`load_tree` would refuse the file).
    """
    if not isinstance(tree, ObliqueTree):
        raise TypeError(f"save_tree expects an ObliqueTree, got {type(tree).__name__}")
    path = Path(path)
    _check_finite({"weight": tree.weight, "threshold": tree.threshold, "leaf_value": tree.leaf_value},
                  f"cannot save this tree to {path}")
    payload = {
        "format": FORMAT,
        "version": VERSION,
        "kind": tree.kind,
        "depth": tree.depth,
        "feature_names": list(tree.feature_names) if tree.feature_names is not None else None,
        "action_names": list(tree.action_names) if tree.action_names is not None else None,
        "weight": tree.weight.detach().cpu().clone(),
        "threshold": tree.threshold.detach().cpu().clone(),
        "leaf_value": tree.leaf_value.detach().cpu().clone(),
    }
    atomic_write(path, lambda f: torch.save(payload, f))


def _names(value, what: str, path) -> list[str] | None:
    if value is None:
        return None
    if not isinstance(value, list | tuple) or not all(isinstance(v, str) for v in value):
        raise ValueError(f"{path}: '{what}' must be a list of strings or None, got {type(value).__name__}")
    return list(value)


def _check_bounds(payload: dict, path: Path, max_depth: int) -> None:
    """The stored depth and the tensors' shapes, within the limits, before any tree is built."""
    depth = payload["depth"]
    if not isinstance(depth, int) or isinstance(depth, bool):
        raise ValueError(f"{path}: field 'depth' is a {type(depth).__name__}, not an int; the file is damaged")
    if depth > max_depth:
        raise ValueError(f"{path}: field 'depth' is {depth}, deeper than the {max_depth} levels a loaded tree "
                         f"may have (a depth-d tree has 2**d - 1 nodes); use a shallower tree, or pass "
                         "max_depth=... to ObliqueTree.load if you trust this file")
    weight, threshold, leaf_value = payload["weight"], payload["threshold"], payload["leaf_value"]
    if weight.ndim < 2 or leaf_value.ndim < 2:
        return  # ObliqueTree's own shape checks word this
    n_nodes, n_leaves = weight.shape[-2], leaf_value.shape[-2]
    if max(n_nodes, n_leaves - 1).bit_length() > max_depth:
        raise ValueError(f"{path}: tensor 'weight' of shape {tuple(weight.shape)} and 'leaf_value' of shape "
                         f"{tuple(leaf_value.shape)} hold {n_nodes:,} nodes and {n_leaves:,} leaves, a tree "
                         f"deeper than the field 'depth' limit of {max_depth} levels ({2**max_depth - 1:,} "
                         "nodes); pass max_depth=... to ObliqueTree.load if you trust this file")
    members = math.prod(weight.shape[:-2])
    if members > MAX_LOAD_TREES:
        raise ValueError(f"{path}: tensor 'weight' of shape {tuple(weight.shape)} holds an ensemble of "
                         f"{members:,} trees, more than the {MAX_LOAD_TREES:,} a tree file may hold")
    total = weight.numel() + threshold.numel() + leaf_value.numel()
    if total > MAX_LOAD_ELEMENTS:
        raise ValueError(f"{path}: tensors 'weight', 'threshold' and 'leaf_value' hold {total:,} elements, "
                         f"more than the {MAX_LOAD_ELEMENTS:,} a tree file may hold")


def load_tree(path: str | os.PathLike, map_location: str | torch.device = "cpu", *,
              max_depth: int | None = None) -> ObliqueTree:
    """The implementation of :meth:`ObliqueTree.load`; ``max_depth`` defaults to :data:`MAX_LOAD_DEPTH`."""
    path = Path(path)
    if max_depth is None:
        max_depth = MAX_LOAD_DEPTH
    if not isinstance(max_depth, int) or isinstance(max_depth, bool) or max_depth < 1:
        raise ValueError(f"max_depth must be a positive int, got {max_depth!r}")
    if not path.is_file():
        raise FileNotFoundError(f"no tree file at {path}")
    payload = safe_torch_load(path, what=_WHAT, map_location=map_location, max_bytes=MAX_TREE_FILE_BYTES)
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise ValueError(f"{path} is a torch file but not an ObliqueTree file (no format={FORMAT!r} "
                         "marker); was it written by ObliqueTree.save?")
    version = payload.get("version")
    if not isinstance(version, int) or version > VERSION:
        raise ValueError(f"{path} has ObliqueTree format version {version!r}; this library reads "
                         f"versions <= {VERSION}. Upgrade torchrl-trees.")
    missing = [k for k in ("kind", "depth", "weight", "threshold", "leaf_value") if k not in payload]
    if missing:
        raise ValueError(f"{path}: ObliqueTree file lacks {missing}; the file is damaged")
    for key in ("weight", "threshold", "leaf_value"):
        if not isinstance(payload[key], torch.Tensor):
            raise ValueError(f"{path}: '{key}' is a {type(payload[key]).__name__}, not a tensor")
    if not isinstance(payload["kind"], str):
        raise ValueError(f"{path}: field 'kind' is a {type(payload['kind']).__name__}, not a string")
    _check_bounds(payload, path, max_depth)
    _check_finite(payload, str(path))
    try:
        tree = ObliqueTree(
            payload["weight"],
            payload["threshold"],
            payload["leaf_value"],
            kind=payload["kind"],
            feature_names=_names(payload.get("feature_names"), "feature_names", path),
            action_names=_names(payload.get("action_names"), "action_names", path),
        )
    except (TypeError, ValueError) as err:
        raise ValueError(f"{path}: inconsistent ObliqueTree file: {err}") from err
    if tree.depth != payload["depth"]:
        raise ValueError(f"{path}: stored depth {payload['depth']} disagrees with the tensors' depth {tree.depth}")
    return tree
