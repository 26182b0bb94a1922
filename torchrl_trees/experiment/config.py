"""From a Hydra config (``conf/config.yaml``) to what a run needs: arguments, oracle, logger, hash."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import os
import re
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, ListConfig, OmegaConf

from torchrl_trees.collectors import SAMPLER_OPTIONS, sampler_options
from torchrl_trees.direct import SearchArguments
from torchrl_trees.distillation import DistillArguments
from torchrl_trees.envs import resolve_env
from torchrl_trees.refine import refine_options
from torchrl_trees.rollout import BACKENDS, SEARCH_BACKENDS

__all__ = [
    "CONF_DIR",
    "NOT_RESULT_KEYS",
    "check_added_keys",
    "close_logger",
    "config_hash",
    "distill_kwargs",
    "env_from_config",
    "load_oracle_from_config",
    "make_logger",
    "oracle_free",
    "result_config",
    "search_kwargs",
]

logger = logging.getLogger(__name__)

CONF_DIR = Path(__file__).resolve().parents[1] / "conf"
"""The Hydra config directory shipped in the package (``torchrl_trees/conf/``): ``config.yaml``,
``eps.yaml``, ``bb.yaml`` (distillation), ``explain.yaml``, ``train_oracle.yaml`` and their groups.
Pass it to ``hydra.main(config_path=str(CONF_DIR), ...)`` or ``hydra.initialize_config_dir``."""

NOT_RESULT_KEYS = ("hydra", "logger", "progress", "num_threads", "grid", "refine_max_env_steps",
                   "refine_max_seconds", "refine_population")
"""Top-level config keys that cannot change a run's result (where it logs, what it shows, how many
threads it uses, ``grid``, the lists a sweep was expanded from, and ``experiment=shallowest``'s
per-env budget tables, whose entry for the run's env is in the resolved ``refine`` node); every
other key, resolved, is part of :func:`config_hash`."""
NOT_RESULT_WITHOUT_ORACLE = ("sampler", "eval_episodes", "evaluate_oracle")
"""Top-level keys a search without an oracle (``oracle=none``) does not read: left out of its hash,
with ``tree.n_trees`` and ``tree.params``."""
NOT_RESULT_TREE_PARAMS = ("kernel_threads",)
"""Fitter options under ``tree.params`` that cannot change the tree (the OPCT kernel's thread count:
threaded fits are bit-identical to one-thread fits)."""


def result_config(cfg: DictConfig) -> dict[str, Any]:
    """The resolved part of ``cfg`` that decides the result: all but :data:`NOT_RESULT_KEYS`.

    Works on a job's config and on Hydra's root config alike (its ``hydra`` node is left out
    without being resolved, so this can run while Hydra resolves ``hydra.run.dir`` itself). A
    top-level option left at ``null`` (an optional step switched off, e.g. ``refine: null``) is left
    out too, so adding such an option keeps the hash, and the resume, of every earlier run.
    """
    out = {}
    for key in cfg:
        if key in NOT_RESULT_KEYS or (value := cfg[key]) is None:
            continue
        out[key] = OmegaConf.to_container(value, resolve=True) if isinstance(value, DictConfig | ListConfig) else value
    if isinstance(out.get("oracle"), dict) and out["oracle"].get("algorithm") == "none":
        for name in NOT_RESULT_WITHOUT_ORACLE:
            out.pop(name, None)
        if isinstance(out.get("tree"), dict):
            out["tree"] = {k: v for k, v in out["tree"].items() if k not in ("n_trees", "params")}
    params = out.get("tree", {}).get("params") if isinstance(out.get("tree"), dict) else None
    if isinstance(params, dict):
        for name in NOT_RESULT_TREE_PARAMS:
            params.pop(name, None)
    if isinstance(out.get("env"), dict):  # env=custom's names left at null: every earlier run's hash
        for name in ("feature_names", "action_names"):
            if out["env"].get(name) is None:
                out["env"].pop(name, None)
    return out


def config_hash(cfg: DictConfig) -> str:
    """8 hex digits identifying ``cfg``'s result-relevant config (:func:`result_config`).

    Two configs with the same hash give the same result; the run directory carries it in its name
    and ``summary.json`` records it, so a directory and its summary are matched to one config.
    """
    text = json.dumps(result_config(cfg), sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.blake2b(text.encode(), digest_size=4).hexdigest()


def safe_name(text: str) -> str:
    """``text`` as a directory name: every character but letters, digits, ``.``, ``_``, ``-`` -> ``_``.

    >>> safe_name("ALE/Pong-v5")
    'ALE_Pong-v5'
    """
    return re.sub(r"[^A-Za-z0-9._-]", "_", str(text)) or "custom"


FREE_FORM_KEYS = ("tree.params", "refine", "grid")
"""Config nodes whose keys are open (fitter hyperparameters, refinement options, grid lists):
``+tree.params.kernel_threads=1`` may add a key there, checked by their consumers."""


def check_added_keys(overrides: list[str], groups: set[str] | frozenset[str] = frozenset()) -> None:
    """Refuse command-line overrides that add a key (``+foo=1``, ``++foo=1``) the config tree lacks.

    Hydra's struct mode refuses ``foo=1`` for an unknown ``foo``, but ``+`` adds any key, so a typo
    such as ``+eval_episode=10`` would be silently ignored. Adding is allowed only to a config group
    (``+experiment=quick``; ``groups``) and under :data:`FREE_FORM_KEYS`.

    >>> check_added_keys(["depth=2", "+tree.params.kernel_threads=1"])
    >>> check_added_keys(["+foo=1"])
    Traceback (most recent call last):
    ...
    ValueError: unknown option 'foo' (added by '+foo=1'): ...
    """
    from hydra.core.override_parser.overrides_parser import OverridesParser

    for override in OverridesParser.create().parse_overrides(list(overrides)):
        if not (override.is_add() or override.is_force_add()):
            continue
        key = override.key_or_group
        if key.split(".")[0] in groups or key.split("@")[0] in groups:
            continue
        if any(key == k or key.startswith(k + ".") for k in FREE_FORM_KEYS):
            continue
        raise ValueError(f"unknown option {key!r} (added by {override.input_line!r}): the config has no such "
                         "key, so it would be ignored. Drop the '+' to have a typo refused, or see "
                         "`--cfg job` for the options and `--help` for the config groups")


def env_from_config(cfg: DictConfig):
    """The env ``cfg.env`` names, resolved (:func:`~torchrl_trees.envs.resolve_env`).

    A registry group (``env=cartpole``) names it by ``env.name``; ``env=custom`` by ``env.id`` (a
    gymnasium id, any not in the registry included) with optional ``env.reward_threshold``,
    ``env.max_episode_steps``, ``env.feature_names`` and ``env.action_names``.
    """
    env = cfg.env
    if env.get("id") is None:
        return resolve_env(env.name)
    names = {key: OmegaConf.to_container(value) if isinstance(value, ListConfig) else value
             for key in ("feature_names", "action_names") if (value := env.get(key)) is not None}
    return resolve_env(str(env.id), reward_threshold=env.get("reward_threshold"),
                       max_episode_steps=env.get("max_episode_steps"), **names)


def distill_kwargs(cfg: DictConfig) -> dict[str, Any]:
    """The keyword arguments of :func:`torchrl_trees.distillation.distill` that ``cfg`` asks for.

    ``cfg.sampler`` becomes the sampler's options object (``IterOptions``, ``EpsOptions``,
    ``BBOptions``); keys of the group that are other samplers' options (``experiment=quick`` sets
    ``n_base`` and ``n_samples`` for whichever sampler runs) are left out, any other is refused.
    ``cfg.refine`` (``experiment=shallowest``) becomes :class:`~torchrl_trees.refine.RefineOptions`
    (``null``: no refinement). Every value is checked
    here, by :class:`torchrl_trees.distillation.DistillArguments`, before any work starts.
    """
    sampler = OmegaConf.to_container(cfg.sampler, resolve=True)
    name = sampler.get("name")
    if name in SAMPLER_OPTIONS:
        own = {f.name for f in dataclasses.fields(SAMPLER_OPTIONS[name])}
        others = {f.name for cls in SAMPLER_OPTIONS.values() for f in dataclasses.fields(cls)} - own
        sampler = {k: v for k, v in sampler.items() if k not in others}  # a typo is still refused
    resolved = env_from_config(cfg)
    kwargs: dict[str, Any] = {
        "env": resolved,
        "sampler": sampler_options(sampler),
        "tree": cfg.tree.name,
        "depth": cfg.depth,
        "n_trees": cfg.tree.n_trees,
        "eval_episodes": cfg.eval_episodes,
        "test_episodes": cfg.test_episodes,
        "final_episodes": cfg.final_episodes,
        "evaluate_oracle": cfg.evaluate_oracle,
        "seed": cfg.seed,
        "tree_kwargs": OmegaConf.to_container(cfg.tree.params, resolve=True) or {},
        "progress": cfg.progress,
        "num_threads": cfg.get("num_threads", 1),
        "refine": _refine(cfg),
        "backend": cfg.get("env_backend") or "auto",
        "search_backend": cfg.get("search_backend") or "auto",
    }
    if kwargs["backend"] not in BACKENDS:  # named as the config key the user wrote
        raise ValueError(f"env_backend={kwargs['backend']!r}: backend must be one of {BACKENDS}; "
                         "env_backend=null is 'auto' (gymnasium for LunarLander), env_backend=envpool "
                         "needs the envpool extra")
    _check_search_backend(kwargs["search_backend"])
    DistillArguments(**kwargs)
    if cfg.env.get("id") is None:  # a registry group (env=cartpole) is passed by its name; env=custom
        kwargs["env"] = resolved.spec.name  # resolved, with the threshold and step limit it asks for
    return kwargs


def oracle_free(cfg: DictConfig) -> bool:
    """Whether ``cfg`` asks for a tree without an oracle (``oracle=none``: :func:`search_kwargs`)."""
    return cfg.get("oracle") is not None and cfg.oracle.get("algorithm") == "none"


SEARCH_NODE_KEYS = ("algorithm",)
"""Keys of ``conf/oracle/none.yaml`` that are not :func:`torchrl_trees.direct.search` arguments."""


def search_kwargs(cfg: DictConfig) -> dict[str, Any]:
    """The keyword arguments of :func:`torchrl_trees.direct.search` that an ``oracle=none`` config asks for.

    The search's own settings are ``cfg.oracle``'s (``conf/oracle/none.yaml``; an unknown key is refused
    with the valid ones); ``env``, ``depth``, ``tree.name``, ``seed``, ``final_episodes``,
    ``test_episodes``, ``env_backend``, ``progress`` and ``num_threads`` come from the top level.
    ``refine`` must be null: the search is the refinement. Every value is checked here, by
    :class:`torchrl_trees.direct.SearchArguments`, before any work starts.
    """
    if cfg.get("refine") is not None:
        raise ValueError("refine refines a distilled tree; with oracle=none the search is the refinement: "
                         "drop refine (and experiment=shallowest) and set its options under oracle.*, e.g. "
                         "oracle.max_env_steps=10000000 oracle.population=40")
    node = OmegaConf.to_container(cfg.oracle, resolve=True)
    resolved = env_from_config(cfg)
    kwargs: dict[str, Any] = {
        "env": resolved, "tree": cfg.tree.name, "depth": cfg.depth, "seed": cfg.seed,
        "final_episodes": cfg.final_episodes, "test_episodes": cfg.test_episodes, "progress": cfg.progress,
        "num_threads": cfg.get("num_threads", 1), "backend": cfg.get("env_backend") or "auto",
        "search_backend": cfg.get("search_backend") or "auto",
        **{k: v for k, v in node.items() if k not in SEARCH_NODE_KEYS},
    }
    if kwargs["backend"] not in BACKENDS:  # named as the config key the user wrote
        raise ValueError(f"env_backend={kwargs['backend']!r}: backend must be one of {BACKENDS}")
    _check_search_backend(kwargs["search_backend"])
    SearchArguments.from_kwargs(**kwargs)
    if cfg.env.get("id") is None:  # a registry group is passed by its name, env=custom resolved
        kwargs["env"] = resolved.spec.name
    return kwargs


def _check_search_backend(value: str) -> None:
    if value not in SEARCH_BACKENDS:  # named as the config key the user wrote
        raise ValueError(f"search_backend={value!r}: must be null (auto: envpool where the test steps gymnasium "
                         f"and EnvPool has the env), test (env_backend's) or one of {BACKENDS}")


def _refine(cfg: DictConfig):
    """``cfg.refine`` (``null`` or absent: no refinement) as :class:`~torchrl_trees.refine.RefineOptions`."""
    node = cfg.get("refine")
    if node is None:
        return None
    if not isinstance(node, DictConfig):
        raise ValueError(f"refine must be null or a mapping of RefineOptions fields, got {node!r}")
    return refine_options(OmegaConf.to_container(node, resolve=True))


def load_oracle_from_config(cfg: DictConfig):
    """The oracle ``cfg.oracle`` names for the env ``cfg.env`` names.

    ``oracle.path: null`` loads the checkpoint shipped for the env; a ``path`` loads the user's own
    checkpoint (``.pt``, trained by ``examples/train_oracle.py``); ``oracle=sb3 oracle.path=model.zip``
    imports a Stable-Baselines3 model. An oracle trained for another env, or by another algorithm
    than ``oracle.algorithm`` says (``env=cartpole oracle=td3`` would get the shipped PPO), is refused.
    With ``env=custom`` (whose default oracle group is ``sb3``), ``oracle.path`` is the SB3 ``.zip``
    or a ``.pt`` checkpoint whose env has the same spaces.
    """
    from torchrl_trees.oracles import from_sb3, load_oracle

    resolved = env_from_config(cfg)
    env = resolved.spec.name if resolved.kind == "registry" else resolved
    algorithm = cfg.oracle.get("algorithm")
    path = cfg.oracle.get("path")
    if algorithm == "sb3" and path is not None and str(path).endswith(".pt"):
        return load_oracle(os.path.expanduser(path), env=env)
    if algorithm == "sb3":
        if path is None:
            raise ValueError("oracle=sb3 needs oracle.path=<your SB3 .zip>")
        options = {k: v for k, v in cfg.oracle.items() if k not in ("algorithm", "path")}
        return from_sb3(os.path.expanduser(path), env=env, **options)
    if not path and resolved.kind != "registry":
        raise ValueError(f"no shipped oracle for {resolved.spec.name!r}: pass oracle.path=<your "
                         "checkpoint> (an SB3 .zip with oracle=sb3, or a .pt)")
    actor = load_oracle(os.path.expanduser(path) if path else env, env=env)
    found = actor.oracle_info["algorithm"]
    if found != algorithm:
        if path is None:
            raise ValueError(
                f"the shipped {env} oracle is {found.upper()}, not {str(algorithm).upper()}: drop "
                f"oracle={algorithm} (env={env} selects oracle={found}), or pass "
                f"oracle.path=<your {algorithm} checkpoint> to distil your own"
            )
        raise ValueError(f"{path} holds a {found.upper()} oracle, not {str(algorithm).upper()}: "
                         f"add oracle={found}")
    return actor


def make_logger(cfg: DictConfig, output_dir: os.PathLike | str):
    """The ``torchrl.record.loggers`` logger ``cfg.logger.backend`` names (``None`` for none).

    Files go under ``output_dir/<backend>`` (``tensorboard/`` events, ``csv/`` scalars and texts).
    """
    backend = cfg.logger.backend
    if backend is None:
        return None
    if backend not in ("tensorboard", "csv"):
        raise ValueError(f"unknown logger {backend!r}; valid loggers are: tensorboard, csv, none")
    from torchrl.record.loggers import get_logger

    return get_logger(backend, logger_name=str(output_dir), experiment_name=backend)


def close_logger(logger_) -> None:
    """Flush and close ``logger_``'s files; a failure is logged, never raised (results come first)."""
    if logger_ is None:
        return
    try:
        experiment = logger_.experiment
        if hasattr(experiment, "close"):  # TensorBoard's SummaryWriter
            experiment.close()
        for file in getattr(experiment, "files", {}).values():  # torchrl's CSVExperiment
            file.close()
    except Exception as err:  # the run's results are saved whatever the logger does
        logger.warning("closing the %s logger failed (%s: %s); the run's results are unaffected",
                       type(logger_).__name__, type(err).__name__, err)
