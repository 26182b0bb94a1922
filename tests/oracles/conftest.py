"""Puts examples/ on ``sys.path`` before this folder's test modules import the training script's
sibling modules (``train_oracle_utils``, ``train_oracle_shaping``): see ``train_oracle_script``."""

import train_oracle_script  # noqa: F401
