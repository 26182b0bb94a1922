"""torchrl-trees: distil deep-RL agents into shallow oblique decision trees, TorchRL-native."""

import logging

__version__ = "0.1.0"

logging.getLogger(__name__).addHandler(logging.NullHandler())
