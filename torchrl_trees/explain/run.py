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
someone else's checkpoint silently standing in for the run's oracle). ``oracle=False`` explains the
tree without any oracle.

The environment is the registry's (``env``), or, for a run on another env, rebuilt from the
gymnasium id the summary records (``config.env_spec``: ``gym_id``, ``max_episode_steps``,
``reward_threshold``), each field checked first: the id must match :data:`GYM_ID_PATTERN` (no
``module:`` prefix, which gymnasium would import) and be registered in this process; the caller's
``env`` replaces both. The feature and action names are the tree's own (those of the env it was
fitted on), where they are valid names for the env.
"""

from __future__ import annotations

import logging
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
from torchrl_trees.envs import ENVS, EnvSpec, ResolvedEnv, resolve_env
from torchrl_trees.modules import ObliqueTree, TreePolicy
from torchrl_trees.rollout import BACKENDS
from torchrl_trees.rundir import RunDir, find_runs
from torchrl_trees.rundir import shown as _show

__all__ = ["GYM_ID_PATTERN", "LIMITS", "ORACLE_MAX_BYTES", "ExplainRun", "env_of", "find_runs", "load_oracle_of",
           "load_run"]

logger = logging.getLogger(__name__)

ORACLE_MAX_BYTES = 64 * MiB
"""The largest oracle file a summary may name (the shipped ones are under 4 MB)."""
LIMITS = {"seed": (-(2**63), 2**63 - 1), "test_episodes": (1, 10_000),
          "config.env_spec.max_episode_steps": (1, 10_000_000)}
"""The inclusive range of each integer field of ``summary.json`` the explainer reads."""
MAX_ABS_THRESHOLD = 1e12
"""A recorded ``reward_threshold`` beyond this magnitude is refused (as the report refuses returns)."""
GYM_ID_PATTERN = r"(?:[A-Za-z0-9_.-]{1,60}/)?[A-Za-z0-9_.-]{1,100}"
"""What ``config.env_spec.gym_id`` must match: ``[namespace/]name-vN``, no ``module:`` prefix
(``gymnasium.make`` imports that module) and nothing else that could reach a shell or a path."""
_ENV_NAME = r"[A-Za-z0-9_.:/-]{1,160}"  # env of a run outside the registry: its gymnasium id or class name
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
        spec: the environment's :class:`~torchrl_trees.envs.EnvSpec` (``env.spec``).
        oracle: the oracle actor the tree was distilled from; ``None`` when explained without one
            (``oracle=False``).
        action_spec: the environment's action spec (for :class:`~torchrl_trees.modules.TreePolicy`).
        test_seed: seed of the run's test episodes (``derive_seed(seed, "test")``).
        test_episodes: number of test episodes of the run.
        env: the environment, resolved (:class:`~torchrl_trees.envs.ResolvedEnv`): what the
            explanations run episodes on.
        backend: the env backend the run evaluated on (``config.backend``, e.g. ``"envpool"``),
            which the explanations use too.
    """

    run_dir: Path
    tree: ObliqueTree
    summary: dict[str, Any]
    spec: EnvSpec
    oracle: TensorDictModuleBase | None
    action_spec: Any
    test_seed: int
    test_episodes: int
    env: ResolvedEnv | None = None
    backend: str = "auto"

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
        """A registry name; for a run that records ``config.env_spec``, any env name of :data:`_ENV_NAME`."""
        if self.get("config.env_spec") is None:
            return self.checked("env", lambda v: isinstance(v, str) and v in ENVS,
                                f"one of {', '.join(sorted(ENVS))} (a run on another env records "
                                "config.env_spec)")
        return self.checked("env", lambda v: isinstance(v, str) and bool(re.fullmatch(_ENV_NAME, v)),
                            f"an env name matching {_ENV_NAME}")

    def integer(self, field: str, *, optional: bool = False) -> int | None:
        low, high = LIMITS[field]
        return self.checked(field, lambda v: (optional and v is None) or (
            isinstance(v, int) and not isinstance(v, bool) and low <= v <= high),
            f"{'null or ' if optional else ''}an integer in {low}..{high}")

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

    def number(self, field: str, bound: float = math.inf) -> float | None:
        value = self.checked(field, lambda v: v is None or (isinstance(v, int | float) and not isinstance(v, bool)
                                                            and math.isfinite(v) and abs(v) <= bound),
                             "null or a finite number" + (f" of magnitude at most {bound:g}"
                                                          if math.isfinite(bound) else ""))
        return None if value is None else float(value)


def _check_summary(data: dict[str, Any], path: Path) -> dict[str, Any]:
    """``data``, the ``summary.json`` at ``path``, with every field the explainer uses checked
    (:class:`~torchrl_trees._io.UntrustedInputError` naming the file, the field and the limit)."""
    fields = _Fields(data, path)
    for field in ("config", "config.oracle", "config.env_spec"):
        fields.checked(field, lambda v: v is None or isinstance(v, dict), "null or an object")
    fields.env()
    fields.integer("seed")
    fields.integer("test_episodes")
    fields.name("sampler", _NAME)
    fields.name("tree", _NAME)
    fields.name("config.env_spec.gym_id", GYM_ID_PATTERN)
    fields.integer("config.env_spec.max_episode_steps", optional=True)
    fields.number("config.env_spec.reward_threshold", MAX_ABS_THRESHOLD)
    fields.name("config.oracle.algorithm", _ALGORITHM)
    fields.path("config.oracle.path")
    fields.name("config.oracle.activation", _ACTIVATION)
    fields.flag("config.oracle.squash_output")
    fields.number("config.oracle.clip_mean")
    if fields.get("config.oracle.obs_normalization") is not False:  # false: none (from_sb3's)
        fields.path("config.oracle.obs_normalization")
    fields.checked("config.backend", lambda v: v is None or v in BACKENDS, f"null or one of {', '.join(BACKENDS)}")
    return data


def _pass_oracle(run_dir: Path | None, value: str | None = None) -> str:
    """How to pass the oracle yourself: in Python, on the command line, or not at all."""
    oracle = "PATH" if value is None else value
    where = "RUN_DIR" if run_dir is None else str(run_dir)
    return (f"pass it yourself: explain_run(run_dir, oracle={oracle}) in Python, or `torchrl-trees explain "
            f"run_dir={where} oracle_path={oracle}` (examples/explain.py takes the same) on the command line; "
            "oracle=False (oracle_path=false) explains the tree alone, without the oracle's surface and "
            "the disagreement")


def _summary_file(value: str, *, field: str, run_dir: Path | None, source: str) -> Path:
    """A file named by ``summary.json``: allowed only inside ``run_dir`` or the shipped oracles."""
    from torchrl_trees.oracles import ZOO_DIR

    path = Path(os.path.expanduser(value))
    resolved = path.resolve()
    roots = [ZOO_DIR.resolve()] + ([run_dir.resolve()] if run_dir is not None else [])
    if not any(resolved.is_relative_to(root) for root in roots):
        raise UntrustedInputError(
            f"{source!r}: field {field!r} names {_show(value)}, outside the run directory; the "
            "explainer opens no file a summary points to elsewhere. If you trust that file, "
            + _pass_oracle(run_dir, repr(value) if len(value) <= 300 else None))
    if not resolved.is_file():
        raise FileNotFoundError(f"{source!r}: field {field!r} names {_show(value)}, which is not a "
                                "regular file; " + _pass_oracle(run_dir))
    check_file_size(str(resolved), limit=ORACLE_MAX_BYTES, what=f"file named by {field}")
    return resolved


def env_of(summary: dict[str, Any], *, env: Any = None, source: str = "summary.json") -> ResolvedEnv:
    """The environment of a run, resolved (:func:`~torchrl_trees.envs.resolve_env`).

    Args:
        summary: the run's summary.
        env: the caller's env (anything ``resolve_env`` accepts; trusted): it replaces what the
            summary says, e.g. for a run on a TorchRL env, which no id can rebuild.
        source: the summary's file, for the messages.

    Without ``env``: the registry's ``summary["env"]``, or for a run on another env the gymnasium
    id of ``config.env_spec.gym_id`` (matching :data:`GYM_ID_PATTERN` and registered in this
    process: nothing is imported for it) with its recorded ``max_episode_steps`` and
    ``reward_threshold``. Anything else is refused with a message saying what to pass.
    """
    if env is not None:
        return resolve_env(env)
    fields = _Fields(summary, source)
    name = fields.env()
    fields.checked("config.env_spec", lambda v: v is None or isinstance(v, dict), "null or an object")
    if fields.get("config.env_spec") is None:
        return resolve_env(name)
    gym_id = fields.name("config.env_spec.gym_id", GYM_ID_PATTERN)
    steps = fields.integer("config.env_spec.max_episode_steps", optional=True)
    threshold = fields.number("config.env_spec.reward_threshold", MAX_ABS_THRESHOLD)
    yourself = "pass the env yourself: explain_run(run_dir, env=...) takes anything resolve_env accepts"
    if gym_id is None:
        raise ValueError(f"{source!r}: the run's env {_show(name)} has no gymnasium id (config.env_spec.gym_id "
                         "is null: it was an env object without one), so its summary cannot rebuild it; "
                         + yourself)
    import gymnasium as gym

    if gym_id not in gym.registry:
        raise ValueError(f"{source!r}: the run's env is the gymnasium id {_show(gym_id)}, which is not "
                         "registered in this process; import the package that registers it, then call "
                         f"explain_run(run_dir) in the same process, or {yourself}")
    try:
        return resolve_env(gym_id, max_episode_steps=steps, reward_threshold=threshold)
    except (KeyError, ImportError) as err:  # registered, but it cannot be made here (a missing dependency)
        raise ValueError(f"{source!r}: cannot build the run's env {gym_id!r} here: "
                         f"{err.args[0] if err.args else err}; install what it needs, or {yourself}") from None


def load_oracle_of(summary: dict[str, Any], *,
                   oracle: str | os.PathLike | TensorDictModuleBase | bool | None = None,
                   run_dir: str | os.PathLike | None = None, env: Any = None) -> TensorDictModuleBase | None:
    """The oracle of a run: ``oracle`` if given, else the one its ``summary.json`` names, within bounds.

    Args:
        summary: the run's summary (:attr:`ExplainRun.summary`).
        oracle: the caller's oracle: a loaded actor, a registry env's name (its shipped oracle), a
            checkpoint of ``examples/train_oracle.py`` (``.pt``) or a Stable-Baselines3 ``.zip`` (imported with the summary's checked
            ``config.oracle`` options). Trusted: loaded wherever it lies. ``False``: no oracle
            (returns ``None``).
        run_dir: the run directory; a path in ``summary.json`` (``config.oracle.path``, an SB3
            ``obs_normalization`` file; a relative one is taken from the current directory, as
            the run took it) is opened only if it lies inside it (or among the shipped oracles),
            symbolic links resolved, and is a regular file of at most :data:`ORACLE_MAX_BYTES`;
            ``None``: no such path is opened.
        env: the run's env, resolved or not (default: :func:`env_of` the summary); the oracle must
            fit its spaces.

    Without ``oracle``, ``config.oracle.path: null`` loads the env's shipped oracle; a run on an env
    outside the registry has none, and is refused with a message saying what to pass.
    """
    if isinstance(oracle, TensorDictModuleBase):
        return oracle
    if oracle is False:
        return None
    if isinstance(oracle, bool):
        raise ValueError("oracle=True means nothing: pass an oracle (a path or an actor), None for the run's "
                         "own, or False for none")
    source = str(RunDir(run_dir).summary_path) if run_dir is not None else "summary.json"
    fields = _Fields(summary, source)
    resolved = env_of(summary, env=env, source=source)
    target = resolved.spec.name if resolved.kind == "registry" else resolved
    algorithm = fields.name("config.oracle.algorithm", _ALGORITHM)
    run_dir = Path(run_dir) if run_dir is not None else None

    def named(field: str) -> Path | None:
        value = fields.path(field)
        return None if value is None else _summary_file(value, field=field, run_dir=run_dir, source=source)

    from torchrl_trees.oracles import from_sb3, load_oracle

    if isinstance(oracle, str) and oracle in ENVS:
        return load_oracle(oracle, env=target)  # a shipped oracle, by its env's name
    if oracle is not None:
        path = Path(os.path.expanduser(oracle))
    elif fields.path("config.oracle.path") is not None:
        path = named("config.oracle.path")
    else:
        path = None
    if algorithm == "sb3" or (path is not None and path.suffix == ".zip"):
        if path is None:
            raise ValueError(f"{source!r}: the run's oracle is an SB3 model but the summary names no "
                             "oracle path (config.oracle.path); " + _pass_oracle(run_dir))
        if path.suffix != ".pt":
            return from_sb3(path, env=target, activation=fields.name("config.oracle.activation", _ACTIVATION),
                            squash_output=fields.flag("config.oracle.squash_output"),
                            clip_mean=fields.number("config.oracle.clip_mean"),
                            obs_normalization=False if fields.get("config.oracle.obs_normalization") is False
                            else None if (norm := named("config.oracle.obs_normalization")) is None else str(norm))
    if path is None and resolved.kind != "registry":
        raise ValueError(f"{source!r}: the run's env {resolved.spec.name!r} is not in the registry, so it has no "
                         "shipped oracle, and the summary names no oracle file (config.oracle.path); "
                         + _pass_oracle(run_dir))
    return load_oracle(resolved.spec.name if path is None else path, env=target)


def _check_fits(tree: ObliqueTree, spec: EnvSpec, source: str) -> None:
    """Refuse a tree that reads another number of features or writes other actions than ``spec``'s."""
    if tree.n_features != spec.observation_dim:
        raise ValueError(f"the tree reads {tree.n_features} features but {spec.name} has "
                         f"{spec.observation_dim} observations")
    kind, outputs = ("classification", spec.n_actions) if spec.discrete else ("regression", spec.action_dim)
    if (tree.kind, tree.n_outputs) != (kind, outputs):
        actions = (f"{outputs} discrete actions" if spec.discrete
                   else f"a continuous action of {outputs} dimension{'s' if outputs != 1 else ''}")
        raise ValueError(f"{source!r}: the tree is a {tree.kind} tree of {tree.n_outputs} outputs, but "
                         f"{spec.name} has {actions} (a {kind} tree of {outputs} outputs)")


def _with_tree_names(env: ResolvedEnv, tree: ObliqueTree, source: str) -> ResolvedEnv:
    """``env`` named as the tree is (the names of the env it was fitted on), where they are valid
    names for it; else, with a warning, as it is."""
    for key, names in (("feature_names", tree.feature_names), ("action_names", tree.action_names)):
        if names is None:
            continue
        try:
            env = env.with_names(**{key: names})
        except ValueError as err:
            logger.warning("%s: the tree's %s do not fit %s (%s); the explanations use the env's own",
                           source, key, env.spec.name, err)
    return env


def load_run(run_dir: str | os.PathLike, *,
             oracle: str | os.PathLike | TensorDictModuleBase | bool | None = None, env: Any = None) -> ExplainRun:
    """Load a finished run directory (written by ``examples/iter.py``, ``eps.py``, ``bb.py``).

    Args:
        run_dir: the run directory (``summary.json`` and ``tree.pt``).
        oracle: the oracle to compare with (see :func:`load_oracle_of`); default: the one the
            summary names, if it is the shipped one or a file inside ``run_dir``; ``False``: none.
        env: the run's env (see :func:`env_of`); default: the registry's, or the gymnasium id the
            summary records.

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
    resolved = env_of(summary, env=env, source=str(run.summary_path))
    tree = run.tree()
    if len(tree.ensemble_shape):
        raise ValueError(f"{str(run.tree_path)!r} holds an ensemble; a run's tree is a single tree")
    _check_fits(tree, resolved.spec, str(run.tree_path))
    resolved = _with_tree_names(resolved, tree, str(run.tree_path))
    return ExplainRun(
        run_dir=run.path, tree=tree, summary=summary, spec=resolved.spec,
        oracle=load_oracle_of(summary, oracle=oracle, run_dir=run.path, env=resolved),
        action_spec=resolved.action_spec, test_seed=derive_seed(summary["seed"], "test"),
        test_episodes=summary["test_episodes"], env=resolved,
        backend=(summary.get("config") or {}).get("backend") or "auto",
    )
