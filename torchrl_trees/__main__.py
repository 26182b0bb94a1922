"""``python -m torchrl_trees SUBCOMMAND ...``: the ``torchrl-trees`` command (:mod:`torchrl_trees.cli`)."""

import sys

from torchrl_trees.cli import main

if __name__ == "__main__":
    sys.exit(main())
