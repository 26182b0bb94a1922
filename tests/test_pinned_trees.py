"""Fixed seeds keep giving the same trees (``tests/pinned_cases.py``, ``scripts/pin_trees.py``)."""

from pathlib import Path

import pytest
import torch
from pinned_cases import CASES

PINNED = torch.load(Path(__file__).with_name("data") / "pinned_trees.pt", weights_only=True)


def test_every_case_is_pinned():
    assert set(PINNED) == set(CASES)


@pytest.mark.parametrize("name", sorted(CASES))
def test_same_seed_gives_the_pinned_tree(name):
    tree = CASES[name]()
    for key, expected in PINNED[name].items():
        got = getattr(tree, key)
        assert got.shape == expected.shape, key
        # identical code gives identical floats; the tolerance only absorbs library-level rounding
        torch.testing.assert_close(got, expected, rtol=1e-5, atol=1e-6, msg=f"{name}.{key}")
