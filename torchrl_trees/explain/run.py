"""A finished run directory, loaded for explaining: its tree, summary, environment, oracle, test episodes."""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from tensordict.nn import TensorDictModuleBase

from torchrl_trees.distillation import derive_seed
from torchrl_trees.envs import EnvSpec, get_spec, make_env
from torchrl_trees.modules import ObliqueTree, TreePolicy

__all__ = ["ExplainRun", "find_runs", "load_oracle_of", "load_run"]


@dataclass
class ExplainRun:
    """What the explanations of one run need.

    Attributes:
        run_dir: the run directory (holds ``tree.pt`` and ``summary.json``).
        tree: the distilled tree (single tree).
        summary: the parsed ``summary.json``.
        spec: the environment's :class:`~torchrl_trees.envs.EnvSpec`.
        oracle: the oracle actor the tree was distilled from.
        action_spec: the environment's action spec (for :class:`~torchrl_trees.modules.TreePolicy`).
        test_seed: seed of the run's test episodes (``derive_seed(seed, "test")``).
        test_episodes: number of test episodes of the run.
    """

    run_dir: Path
    tree: ObliqueTree
    summary: dict[str, Any]
    spec: EnvSpec
    oracle: TensorDictModuleBase
    action_spec: Any
    test_seed: int
    test_episodes: int

    def tree_policy(self, tree: ObliqueTree | None = None) -> TreePolicy:
        """``TreePolicy`` of ``tree`` (default: the run's tree) for this environment."""
        return TreePolicy(self.tree if tree is None else tree, self.action_spec)


def load_oracle_of(summary: dict[str, Any]) -> TensorDictModuleBase:
    """The oracle a run's ``summary.json`` names (``config["oracle"]``; ``path: null`` = the shipped one).

    ``algorithm: sb3`` imports the Stable-Baselines3 ``.zip`` at ``path`` (its other entries are
    passed to :func:`~torchrl_trees.oracles.from_sb3`); otherwise ``path`` is a checkpoint of
    ``examples/train_oracle.py`` or, when null, the env's shipped oracle.
    """
    env = get_spec(summary["env"]).name
    oracle_cfg = dict((summary.get("config") or {}).get("oracle") or {})
    path = oracle_cfg.get("path")
    if oracle_cfg.get("algorithm") == "sb3":
        from torchrl_trees.oracles import from_sb3

        if not path:
            raise ValueError("the run's oracle is an SB3 model but summary.json names no oracle path")
        options = {k: v for k, v in oracle_cfg.items() if k not in ("algorithm", "path")}
        return from_sb3(os.path.expanduser(path), env=env, **options)
    from torchrl_trees.oracles import load_oracle

    return load_oracle(os.path.expanduser(path) if path else env, env=env)


def load_run(run_dir: str | os.PathLike) -> ExplainRun:
    """Load a finished run directory (written by ``examples/iter.py``, ``eps.py``, ``bb.py``).

    Example:
        >>> run = load_run("outputs/mountaincar/iter-opct-d1-s0/2025-01-01_00-00-00")  # doctest: +SKIP
        >>> run.tree.depth, run.spec.name                                               # doctest: +SKIP
        (1, 'mountaincar')
    """
    run_dir = Path(run_dir)
    missing = [name for name in ("summary.json", "tree.pt") if not (run_dir / name).is_file()]
    if missing:
        raise FileNotFoundError(
            f"{str(run_dir)!r} is not a finished run directory (missing {', '.join(missing)}); "
            "pass the directory a distillation run (examples/iter.py) wrote"
        )
    summary = json.loads((run_dir / "summary.json").read_text())
    for key in ("env", "seed", "test_episodes"):
        if key not in summary:
            raise ValueError(f"{str(run_dir / 'summary.json')!r} lacks {key!r}; is it a run summary?")
    spec = get_spec(summary["env"])
    tree = ObliqueTree.load(run_dir / "tree.pt")
    if len(tree.ensemble_shape):
        raise ValueError(f"{str(run_dir / 'tree.pt')!r} holds an ensemble; a run's tree is a single tree")
    if tree.n_features != spec.observation_dim:
        raise ValueError(f"the tree reads {tree.n_features} features but {spec.name} has "
                         f"{spec.observation_dim} observations")
    return ExplainRun(
        run_dir=run_dir, tree=tree, summary=summary, spec=spec, oracle=load_oracle_of(summary),
        action_spec=make_env(spec.name).action_spec, test_seed=derive_seed(summary["seed"], "test"),
        test_episodes=int(summary["test_episodes"]),
    )


def find_runs(path: str | os.PathLike) -> list[Path]:
    """``path`` itself if it is a run directory, else every run directory (with a ``summary.json``) below it.

    Example:
        >>> import tempfile
        >>> find_runs(tempfile.mkdtemp())
        []
    """
    path = Path(path)
    if not path.is_dir():
        raise FileNotFoundError(f"{str(path)!r} is not a directory; pass a run or sweep directory")
    if (path / "summary.json").is_file():
        return [path]
    return sorted(p.parent for p in path.rglob("summary.json")
                  if "explain" not in p.parent.relative_to(path).parts)
