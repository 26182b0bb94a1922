"""Regenerate tests/data/pinned_trees.pt: a few trees that fixed seeds must keep producing.

    python scripts/pin_trees.py            # add or refresh this platform's distillations
    python scripts/pin_trees.py --repin    # also overwrite the CPU-independent cases

Run it only when a change is *meant* to change fitted trees (and say so in the commit);
``tests/test_pinned_trees.py`` fails on any unintended change. The CPU-independent cases
(``EXACT``, ``TOLERANT``) are one pin for every machine: without ``--repin`` the script refuses to
change them, since a difference then means they are not CPU-independent after all. Whole
distillations are pinned per ``platform_key()`` (architecture, vector ISA, torch's CPU capability);
run the script under each ``ATEN_CPU_CAPABILITY`` the CPU offers to pin them all, e.g.
``for c in default avx2 avx512; do ATEN_CPU_CAPABILITY=$c python scripts/pin_trees.py; done``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from pinned_cases import EXACT, KEYS, PER_PLATFORM, TOLERANT, platform_key

from torchrl_trees._io import atomic_write

OUT = Path(__file__).resolve().parents[1] / "tests" / "data" / "pinned_trees.pt"


def _params(tree) -> dict[str, torch.Tensor]:
    return {k: getattr(tree, k).detach().clone() for k in KEYS}


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repin", action="store_true", help="overwrite the CPU-independent pins too")
    args = parser.parse_args(argv)
    old = torch.load(OUT, weights_only=True) if OUT.exists() else {"cases": {}, "platforms": {}}
    cases = {name: _params(make()) for name, make in {**EXACT, **TOLERANT}.items()}
    changed = [n for n, p in cases.items() if n in old["cases"] and any(
        not torch.equal(p[k], old["cases"][n][k]) for k in KEYS)]
    if not args.repin:  # the torch backend's last bits may differ: keep its pins when within rounding
        for n in (n for n in changed if n in TOLERANT):
            if all(torch.allclose(cases[n][k], old["cases"][n][k], rtol=1e-5, atol=1e-6) for k in KEYS):
                cases[n] = old["cases"][n]
                changed.remove(n)
    if changed and not args.repin:
        sys.exit(f"the CPU-independent cases {changed} differ from their pins on {platform_key()}; "
                 "pass --repin if the change is intended")
    key = platform_key()
    platforms = {**old["platforms"], key: {name: _params(make()) for name, make in PER_PLATFORM.items()}}
    atomic_write(OUT, lambda f: torch.save({"cases": cases, "platforms": platforms}, f))
    print(f"wrote {OUT}: {len(cases)} CPU-independent cases, distillations for {sorted(platforms)}")


if __name__ == "__main__":
    main()
