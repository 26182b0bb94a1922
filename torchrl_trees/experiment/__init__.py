"""From a Hydra config (``conf/config.yaml``) to a finished, saved distillation run.

The configs ship in the package (:data:`CONF_DIR`, ``torchrl_trees/conf/``). The ``torchrl-trees``
command (:mod:`torchrl_trees.cli`) and the example scripts (``examples/iter.py``, ``eps.py``,
``bb.py``) are thin ``@hydra.main`` wrappers over :func:`run`; use it directly to drive runs from
your own Hydra application. Importing this package registers the ``${config_hash:}`` resolver that
names the run directories.
"""

from torchrl_trees.experiment.config import (
    CONF_DIR,
    NOT_RESULT_KEYS,
    close_logger,
    config_hash,
    distill_kwargs,
    load_oracle_from_config,
    make_logger,
    result_config,
)
from torchrl_trees.experiment.run_dir import (
    RUN_ARTIFACTS,
    RunDirectoryError,
    claim_run_dir,
    read_summary,
)
from torchrl_trees.experiment.runner import RunOutcome, one_line, run

__all__ = [
    "CONF_DIR",
    "NOT_RESULT_KEYS",
    "RUN_ARTIFACTS",
    "RunDirectoryError",
    "RunOutcome",
    "claim_run_dir",
    "close_logger",
    "config_hash",
    "distill_kwargs",
    "load_oracle_from_config",
    "make_logger",
    "one_line",
    "read_summary",
    "result_config",
    "run",
]
