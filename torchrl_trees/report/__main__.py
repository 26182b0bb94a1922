"""``python -m torchrl_trees.report SWEEP_DIR --out DIR [--tensorboard]``: write DIR/report.md."""

from __future__ import annotations

import argparse
import logging
import sys

from torchrl_trees.report.build import write_report


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m torchrl_trees.report",
        description="Figure 2 and Tables 2-4 of the paper from a sweep's summary.json files.",
    )
    parser.add_argument("sweep_dir", help="directory holding the runs (searched recursively)")
    parser.add_argument("--out", required=True, help="directory for report.md and the figures")
    parser.add_argument("--tensorboard", action="store_true",
                        help="also log the figures to TensorBoard in OUT/tb")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    try:
        path = write_report(args.sweep_dir, args.out, tensorboard=args.tensorboard)
    except FileNotFoundError as err:
        parser.error(str(err))
    logging.getLogger("torchrl_trees.report").info("report: %s", path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
