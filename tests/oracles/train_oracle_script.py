"""examples/train_oracle.py for the tests (``test_training``, ``test_training_resume``,
``test_train_oracle_config``): its folder on ``sys.path`` (the script imports its sibling modules, as
``python examples/...`` does), the script loaded as a module, and its Hydra config composed."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

from hydra import compose, initialize_config_dir

from torchrl_trees.experiment import CONF_DIR

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"
if str(EXAMPLES) not in sys.path:
    sys.path.insert(0, str(EXAMPLES))


def load_script():
    """examples/train_oracle.py as a fresh module (its ``main`` and helpers)."""
    spec = importlib.util.spec_from_file_location("train_oracle_script", EXAMPLES / "train_oracle.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def compose_config(overrides):
    """``conf/train_oracle.yaml`` composed with ``overrides``."""
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base=None):
        return compose(config_name="train_oracle", overrides=overrides)
