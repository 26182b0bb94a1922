"""Regenerate tests/data/pinned_trees.pt: a few trees that fixed seeds must keep producing.

    python scripts/pin_trees.py

Run it only when a change is *meant* to change fitted trees (and say so in the commit);
``tests/test_pinned_trees.py`` fails on any unintended change.
"""

from __future__ import annotations

import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from pinned_cases import CASES

from torchrl_trees._io import atomic_write

OUT = Path(__file__).resolve().parents[1] / "tests" / "data" / "pinned_trees.pt"


def main() -> None:
    pinned = {}
    for name, make in CASES.items():
        tree = make()
        pinned[name] = {k: getattr(tree, k).detach().clone() for k in ("weight", "threshold", "leaf_value")}
        print(name, {k: tuple(v.shape) for k, v in pinned[name].items()})
    atomic_write(OUT, lambda f: torch.save(pinned, f))
    print("wrote", OUT)


if __name__ == "__main__":
    main()
