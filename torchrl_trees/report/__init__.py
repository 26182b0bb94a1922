"""Reports of sweeps: the paper's Figure 2 and Tables 2-4 from a directory of ``summary.json`` files.

    python -m torchrl_trees.report multirun/2025-01-01_12-00-00 --out report [--tensorboard]

:func:`write_report` does the same from Python; :func:`load_sweep` and :class:`Grid` give the
numbers behind it.
"""

from torchrl_trees.report.build import write_report
from torchrl_trees.report.grid import Cell, DepthEntry, Grid
from torchrl_trees.report.summaries import Run, Sweep, load_sweep

__all__ = ["Cell", "DepthEntry", "Grid", "Run", "Sweep", "load_sweep", "write_report"]
