"""One file format for :class:`ObliqueTree`: tensors plus metadata, written atomically, loaded safely."""

from __future__ import annotations

import os
from pathlib import Path

import torch

from torchrl_trees._io import atomic_write, safe_torch_load
from torchrl_trees.modules.tree import ObliqueTree

__all__ = ["FORMAT", "VERSION", "load_tree", "save_tree"]

FORMAT = "torchrl_trees.ObliqueTree"
VERSION = 1


def save_tree(tree: ObliqueTree, path: str | os.PathLike) -> None:
    """The implementation of :meth:`ObliqueTree.save`."""
    if not isinstance(tree, ObliqueTree):
        raise TypeError(f"save_tree expects an ObliqueTree, got {type(tree).__name__}")
    path = Path(path)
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


def load_tree(path: str | os.PathLike, map_location: str | torch.device = "cpu") -> ObliqueTree:
    """The implementation of :meth:`ObliqueTree.load`."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no tree file at {path}")
    payload = safe_torch_load(path, what="ObliqueTree file",
                              map_location=map_location)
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
