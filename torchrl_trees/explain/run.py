"""A finished run directory, loaded for explaining: its tree, summary, environment, oracle, test episodes.

A run directory may come from anywhere (a shared sweep, a downloaded archive), so its files are
untrusted input: ``summary.json`` is read bounded (:meth:`~torchrl_trees.rundir.RunDir.read_summary`)
and every field the explainer uses is checked against an explicit range (:data:`LIMITS`) before
anything is allocated. The oracle is one of

* the ``oracle`` the caller passes (a checkpoint path, an SB3 ``.zip`` or a loaded actor);
* else, when ``summary.json`` names none (``config.oracle.path: null``), the env's shipped oracle;
* else the file ``config.oracle.path`` names, only if it is a regular file inside the run
  directory (or among the shipped oracles) of at most :data:`ORACLE_MAX_BYTES`.

A path to anywhere else is refused, with a message saying how to pass the oracle: a summary could
otherwise make the explainer open any file on this machine (a multi-GB file, a FIFO that blocks,
someone else's checkpoint silently standing in for the run's oracle).
"""

from __future__ import annotations

import math
import os
import re
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from tensordict.nn import TensorDictModuleBase

from torchrl_trees._io import MiB, UntrustedInputError, check_file_size
from torchrl_trees.distillation import derive_seed
from torchrl_trees.envs import ENVS, EnvSpec, get_spec, resolve_env
from torchrl_trees.modules import ObliqueTree, TreePolicy
from torchrl_trees.rundir import RunDir, find_runs
from torchrl_trees.rundir import shown as _show

__all__ = ["LIMITS", "ORACLE_MAX_BYTES", "ExplainRun", "find_runs", "load_oracle_of", "load_run"]

ORACLE_MAX_BYTES = 64 * MiB
"""The largest oracle file a summary may name (the shipped ones are under 4 MB)."""
LIMITS = {"seed": (-(2**63), 2**63 - 1), "test_episodes": (1, 10_000)}
"""The inclusive range of each integer field of ``summary.json`` the explainer reads."""
_NAME = r"[A-Za-z0-9_-]{1,40}"  # sampler, tree
_ALGORITHM = r"[A-Za-z0-9_.+-]{1,40}"  # config.oracle.algorithm
_ACTIVATION = r"[A-Za-z0-9_.]{1,60}"  # config.oracle.activation (sb3)
_PATH_CHARS = 4096


@dataclass
class ExplainRun:
    """What the explanations of one run need.

    Attributes:
        run_dir: the run directory (holds ``tree.pt`` and ``summary.json``).
        tree: the distilled tree (single tree).
        summary: the parsed ``summary.json`` (its fields checked by :func:`load_run`).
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


class _Fields:
    """Checked reads of one decoded ``summary.json``; each refusal names the file, field and limit."""

    def __init__(self, data: Any, source: Any) -> None:
        self.source = str(source)
        if not isinstance(data, dict):
            raise self.error("<root>", f"must be a JSON object, got {_show(data)}")
        self.data = data

    def error(self, field: str, what: str) -> UntrustedInputError:
        return UntrustedInputError(f"{self.source!r}: field {field!r} {what}; is it a run summary?")

    def get(self, field: str) -> Any:
        """The value at the dotted ``field`` (``None`` where it or an object above it is absent or null)."""
        node: Any = self.data
        for part in field.split("."):
            if node is None:
                return None
            if not isinstance(node, dict):
                raise self.error(field, f"lies in {_show(node)}, not in an object")
            node = node.get(part)
        return node

    def checked(self, field: str, ok: Callable[[Any], bool], what: str) -> Any:
        """The value at ``field`` if ``ok(value)``; else refused: the field ``must be {what}``."""
        value = self.get(field)
        if not ok(value):
            raise self.error(field, f"must be {what}, got {_show(value)}")
        return value

    def env(self) -> str:
        return self.checked("env", lambda v: isinstance(v, str) and v in ENVS,
                            f"one of {', '.join(sorted(ENVS))}")

    def integer(self, field: str) -> int:
        low, high = LIMITS[field]
        return self.checked(field, lambda v: isinstance(v, int) and not isinstance(v, bool) and low <= v <= high,
                            f"an integer in {low}..{high}")

    def name(self, field: str, pattern: str) -> str | None:
        return self.checked(field, lambda v: v is None or (isinstance(v, str) and bool(re.fullmatch(pattern, v))),
                            f"null or a name matching {pattern}")

    def path(self, field: str) -> str | None:
        value = self.checked(field, lambda v: v is None or (isinstance(v, str) and len(v) <= _PATH_CHARS
                                                            and "\x00" not in v),
                             f"null or a path of at most {_PATH_CHARS} characters")
        return value or None  # "": no path

    def flag(self, field: str) -> bool | None:
        return self.checked(field, lambda v: v is None or isinstance(v, bool), "null, true or false")

    def number(self, field: str) -> float | None:
        value = self.checked(field, lambda v: v is None or (isinstance(v, int | float) and not isinstance(v, bool)
                                                            and math.isfinite(v)), "null or a finite number")
        return None if value is None else float(value)


def _check_summary(data: dict[str, Any], path: Path) -> dict[str, Any]:
    """``data``, the ``summary.json`` at ``path``, with every field the explainer uses checked
    (:class:`~torchrl_trees._io.UntrustedInputError` naming the file, the field and the limit)."""
    fields = _Fields(data, path)
    fields.env()
    fields.integer("seed")
    fields.integer("test_episodes")
    fields.name("sampler", _NAME)
    fields.name("tree", _NAME)
    for field in ("config", "config.oracle"):
        fields.checked(field, lambda v: v is None or isinstance(v, dict), "null or an object")
    fields.name("config.oracle.algorithm", _ALGORITHM)
    fields.path("config.oracle.path")
    fields.name("config.oracle.activation", _ACTIVATION)
    fields.flag("config.oracle.squash_output")
    fields.number("config.oracle.clip_mean")
    fields.path("config.oracle.obs_normalization")
    return data


def _summary_file(value: str, *, field: str, run_dir: Path | None, source: str) -> Path:
    """A file named by ``summary.json``: allowed only inside ``run_dir`` or the shipped oracles."""
    from torchrl_trees.oracles import ZOO_DIR

    path = Path(os.path.expanduser(value))
    resolved = path.resolve()
    roots = [ZOO_DIR.resolve()] + ([run_dir.resolve()] if run_dir is not None else [])
    if not any(resolved.is_relative_to(root) for root in roots):
        raise UntrustedInputError(
            f"{source!r}: field {field!r} names {_show(value)}, outside the run directory; the "
            "explainer opens no file a summary points to elsewhere: pass the oracle yourself, "
            "explain_run(run_dir, oracle=PATH_OR_ACTOR)")
    if not resolved.is_file():
        raise FileNotFoundError(f"{source!r}: field {field!r} names {_show(value)}, which is not a "
                                "regular file")
    check_file_size(str(resolved), limit=ORACLE_MAX_BYTES, what=f"file named by {field}")
    return resolved


def load_oracle_of(summary: dict[str, Any], *, oracle: str | os.PathLike | TensorDictModuleBase | None = None,
                   run_dir: str | os.PathLike | None = None) -> TensorDictModuleBase:
    """The oracle of a run: ``oracle`` if given, else the one its ``summary.json`` names, within bounds.

    Args:
        summary: the run's summary (:attr:`ExplainRun.summary`).
        oracle: the caller's oracle: a loaded actor, a registry env's name (its shipped oracle), a
            checkpoint of ``examples/train_oracle.py`` (``.pt``) or a Stable-Baselines3 ``.zip`` (imported with the summary's checked
            ``config.oracle`` options). Trusted: loaded wherever it lies.
        run_dir: the run directory; a path in ``summary.json`` (``config.oracle.path``, an SB3
            ``obs_normalization`` file; a relative one is taken from the current directory, as
            the run took it) is opened only if it lies inside it (or among the shipped oracles),
            symbolic links resolved, and is a regular file of at most :data:`ORACLE_MAX_BYTES`;
            ``None``: no such path is opened.

    Without ``oracle``, ``config.oracle.path: null`` loads the env's shipped oracle.
    """
    if isinstance(oracle, TensorDictModuleBase):
        return oracle
    source = str(RunDir(run_dir).summary_path) if run_dir is not None else "summary.json"
    fields = _Fields(summary, source)
    env = fields.env()
    algorithm = fields.name("config.oracle.algorithm", _ALGORITHM)
    run_dir = Path(run_dir) if run_dir is not None else None

    def named(field: str) -> Path | None:
        value = fields.path(field)
        return None if value is None else _summary_file(value, field=field, run_dir=run_dir, source=source)

    from torchrl_trees.oracles import from_sb3, load_oracle

    if isinstance(oracle, str) and oracle in ENVS:
        return load_oracle(oracle, env=env)  # a shipped oracle, by its env's name
    if oracle is not None:
        path = Path(os.path.expanduser(oracle))
    elif fields.path("config.oracle.path") is not None:
        path = named("config.oracle.path")
    else:
        path = None
    if algorithm == "sb3" or (path is not None and path.suffix == ".zip"):
        if path is None:
            raise ValueError(f"{source!r}: the run's oracle is an SB3 model but the summary names no "
                             "oracle path; pass it: explain_run(run_dir, oracle=PATH)")
        if path.suffix != ".pt":
            return from_sb3(path, env=env, activation=fields.name("config.oracle.activation", _ACTIVATION),
                            squash_output=fields.flag("config.oracle.squash_output"),
                            clip_mean=fields.number("config.oracle.clip_mean"),
                            obs_normalization=None if (norm := named("config.oracle.obs_normalization")) is None
                            else str(norm))
    return load_oracle(env if path is None else path, env=env)


def load_run(run_dir: str | os.PathLike, *,
             oracle: str | os.PathLike | TensorDictModuleBase | None = None) -> ExplainRun:
    """Load a finished run directory (written by ``examples/iter.py``, ``eps.py``, ``bb.py``).

    Args:
        run_dir: the run directory (``summary.json`` and ``tree.pt``).
        oracle: the oracle to compare with (see :func:`load_oracle_of`); default: the one the
            summary names, if it is the shipped one or a file inside ``run_dir``.

    Example:
        >>> run = load_run("outputs/mountaincar/iter-opct-d1-s0/2025-01-01_00-00-00")  # doctest: +SKIP
        >>> run.tree.depth, run.spec.name                                               # doctest: +SKIP
        (1, 'mountaincar')
    """
    run = RunDir(run_dir)
    missing = [path.name for path in (run.summary_path, run.tree_path) if not path.is_file()]
    if missing:
        raise FileNotFoundError(
            f"{str(run.path)!r} is not a finished run directory (missing {', '.join(missing)}); "
            "pass the directory a distillation run (examples/iter.py) wrote"
        )
    summary = _check_summary(run.read_summary(), run.summary_path)
    spec = get_spec(summary["env"])
    tree = run.tree()
    if len(tree.ensemble_shape):
        raise ValueError(f"{str(run.tree_path)!r} holds an ensemble; a run's tree is a single tree")
    if tree.n_features != spec.observation_dim:
        raise ValueError(f"the tree reads {tree.n_features} features but {spec.name} has "
                         f"{spec.observation_dim} observations")
    return ExplainRun(
        run_dir=run.path, tree=tree, summary=summary, spec=spec,
        oracle=load_oracle_of(summary, oracle=oracle, run_dir=run.path),
        action_spec=resolve_env(spec.name).action_spec, test_seed=derive_seed(summary["seed"], "test"),
        test_episodes=summary["test_episodes"],
    )
