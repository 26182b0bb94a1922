"""From a Hydra config (``conf/config.yaml``) to a finished, saved distillation run.

The example scripts (``examples/iter.py``, ``eps.py``, ``bb.py``) are thin ``@hydra.main`` wrappers
over :func:`run`; use it directly to drive runs from your own Hydra application.
"""

from __future__ import annotations

import logging
import os
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf

from torchrl_trees.distill import TREE_KINDS, DistillResult, check_positive, distill
from torchrl_trees.envs import get_spec

__all__ = ["distill_kwargs", "load_oracle_from_config", "make_logger", "one_line", "run"]

logger = logging.getLogger(__name__)

_SAMPLER_KEYS = {
    "iter": {"n_base": "n_base", "n_samp": "n_samp", "iterations": "iterations",
             "only_disagreements": "only_disagreements"},
    "eps": {"n_samples": "n_samples"},
    "bb": {"n_samples": "n_samples", "iqr_factor": "bb_iqr_factor"},
}


def distill_kwargs(cfg: DictConfig) -> dict[str, Any]:
    """The keyword arguments of :func:`torchrl_trees.distill.distill` that ``cfg`` asks for.

    Validates names and values (unknown env / sampler / tree, depth < 1, ...) before any work starts.
    """
    spec = get_spec(cfg.env.name)
    sampler = cfg.sampler.name
    if sampler not in _SAMPLER_KEYS:
        raise ValueError(f"unknown sampler {sampler!r}; valid samplers are: {', '.join(_SAMPLER_KEYS)}")
    if cfg.tree.name not in TREE_KINDS:
        raise ValueError(f"unknown tree {cfg.tree.name!r}; valid trees are: {', '.join(TREE_KINDS)}")
    kwargs: dict[str, Any] = {
        "env": spec.name,
        "sampler": sampler,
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
    }
    for key, arg in _SAMPLER_KEYS[sampler].items():
        if key in cfg.sampler:
            kwargs[arg] = cfg.sampler[key]
    check_positive(**{name: kwargs[name] for name in ("depth", "n_trees", "eval_episodes", "test_episodes")})
    return kwargs


def load_oracle_from_config(cfg: DictConfig):
    """The oracle ``cfg.oracle`` names for ``cfg.env.name``.

    ``oracle.path: null`` loads the checkpoint shipped for the env; a ``path`` loads the user's own
    checkpoint (``.pt``, trained by ``examples/train_oracle.py``); ``oracle=sb3 oracle.path=model.zip``
    imports a Stable-Baselines3 model. An oracle trained for another env is refused.
    """
    env = get_spec(cfg.env.name).name
    algorithm = cfg.oracle.get("algorithm")
    path = cfg.oracle.get("path")
    if algorithm == "sb3":
        from torchrl_trees.oracles import from_sb3

        if path is None:
            raise ValueError("oracle=sb3 needs oracle.path=<your SB3 .zip>")
        options = {k: v for k, v in cfg.oracle.items() if k not in ("algorithm", "path")}
        return from_sb3(os.path.expanduser(path), env=env, **options)
    from torchrl_trees.oracles import load_oracle

    return load_oracle(os.path.expanduser(path) if path else env, env=env)


def make_logger(cfg: DictConfig, output_dir: Path):
    """The ``torchrl.record.loggers`` logger ``cfg.logger.backend`` names (``None`` for none)."""
    backend = cfg.logger.backend
    if backend is None:
        return None
    from torchrl.record.loggers import get_logger

    if backend not in ("tensorboard", "csv"):
        raise ValueError(f"unknown logger {backend!r}; valid loggers are: tensorboard, csv, none")
    return get_logger(backend, logger_name=str(output_dir), experiment_name=backend)


def one_line(result: DistillResult) -> str:
    """A one-line account of a finished run."""
    s = result.summary()
    oracle = "" if s["oracle_return"] is None else f", oracle {s['oracle_return']:.1f}"
    return (
        f"{s['env']} {s['sampler'].upper()}+{s['tree'].upper()} depth {s['depth']} seed {s['seed']}: "
        f"test return {s['test_return_mean']:.1f} ± {s['test_return_std']:.1f} over {s['test_episodes']} "
        f"episodes ({'solved' if s['solved'] else 'not solved'}, threshold {s['reward_threshold']:g}; "
        f"selection {s['selection_return']:.1f}{oracle}), {s['n_parameters']} parameters, "
        f"{s['wall_time']['total']:.1f} s"
    )


def run(cfg: DictConfig, output_dir: str | os.PathLike) -> DistillResult:
    """Validate ``cfg``, load the oracle, distil, and write the results into ``output_dir``.

    Writes ``tree.pt``, ``tree.txt``, ``summary.json`` and ``config.yaml`` (atomically) and, with a
    logger, TensorBoard events / CSV files under ``output_dir``.
    """
    output_dir = Path(output_dir)
    kwargs = distill_kwargs(cfg)
    oracle = load_oracle_from_config(cfg)
    logger_ = make_logger(cfg, output_dir)
    try:
        result = distill(oracle, logger_=logger_, **kwargs)
    finally:
        if logger_ is not None and hasattr(getattr(logger_, "experiment", None), "close"):
            logger_.experiment.close()
    result.config["oracle"] = OmegaConf.to_container(cfg.oracle, resolve=True)
    paths = result.save(output_dir)
    logger.info("wrote %s", ", ".join(str(p) for p in paths.values()))
    return result
