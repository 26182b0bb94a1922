"""Reproducible seeds, one independent stream per purpose of a run (selection, test, refinement)."""

from __future__ import annotations

import hashlib

__all__ = ["derive_seed"]


def derive_seed(seed: int, *purpose: object) -> int:
    """A reproducible 31-bit seed for one purpose of a run (``derive_seed(0, "test")``).

    Distinct purposes give independent streams, so selection and test episodes never share seeds.

    >>> derive_seed(0, "test") == derive_seed(0, "test") != derive_seed(0, "select", 0)
    True
    """
    digest = hashlib.blake2b(repr((int(seed), *purpose)).encode(), digest_size=8).digest()
    return int.from_bytes(digest, "little") % (2**31 - 1)
