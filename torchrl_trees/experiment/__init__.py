"""From a Hydra config (``conf/config.yaml``) to a finished, saved distillation run: the Hydra glue.

The configs ship in the package (:data:`CONF_DIR`, ``torchrl_trees/conf/``). The ``torchrl-trees``
command (:mod:`torchrl_trees.cli`) and the example scripts (``examples/iter.py``, ``eps.py``,
``bb.py``) are thin ``@hydra.main`` wrappers over :func:`run`; use it directly to drive runs from
your own Hydra application. Sweeps: :mod:`torchrl_trees.experiment.sweeps`. Importing this package
registers the OmegaConf resolvers the configs use, here and nowhere else: ``${config_hash:}`` and
``${safe_name:}`` (the run directories' names) and ``${sweep:}`` (a grid's lists).
"""

from omegaconf import OmegaConf

from torchrl_trees.experiment.config import (
    CONF_DIR,
    NOT_RESULT_KEYS,
    close_logger,
    config_hash,
    distill_kwargs,
    load_oracle_from_config,
    make_logger,
    oracle_free,
    result_config,
    safe_name,
    search_kwargs,
)
from torchrl_trees.experiment.runner import RunOutcome, one_line, run
from torchrl_trees.experiment.sweeps import sweep_values
from torchrl_trees.rundir import RUN_ARTIFACTS, RunDir, RunDirectoryError

OmegaConf.register_new_resolver("config_hash", lambda *, _root_: config_hash(_root_), replace=True)
OmegaConf.register_new_resolver("safe_name", safe_name, replace=True)
# the run directory's method: the sampler's name, or "direct" for a search without an oracle (oracle=none)
OmegaConf.register_new_resolver(
    "run_method", lambda *, _root_: "direct" if _root_.oracle.algorithm == "none" else _root_.sampler.name,
    replace=True)
if not OmegaConf.has_resolver("sweep"):
    OmegaConf.register_new_resolver("sweep", sweep_values)

__all__ = ["CONF_DIR", "NOT_RESULT_KEYS", "RUN_ARTIFACTS", "RunDir", "RunDirectoryError", "RunOutcome",
           "close_logger", "config_hash", "distill_kwargs", "load_oracle_from_config", "make_logger",
           "one_line", "oracle_free", "result_config", "run", "search_kwargs"]
