"""``python -m torchrl_trees.fitting``: build the OPCT kernel ahead of time and check its fits against
the pure-torch path (``python -m torchrl_trees.native`` builds and checks both compiled kernels)."""

import sys

from torchrl_trees.native.__main__ import main as build_and_check


def main(argv: list[str] | None = None) -> int:
    return build_and_check(argv, "python -m torchrl_trees.fitting", ("opct",))


if __name__ == "__main__":
    sys.exit(main())
