"""The sweep as a grid: env x method x depth cells over seeds, and the minimum depths of Table 2.

Cells, their expected seeds, *solved* and *surpass* are defined as the report states them
(:data:`~torchrl_trees.report.build.DEFINITIONS`).
"""

from __future__ import annotations

import statistics
from collections import defaultdict
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

from torchrl_trees.report.paper import ENV_ORDER, METHOD_ORDER
from torchrl_trees.report.summaries import Run

__all__ = ["Cell", "DepthEntry", "Grid", "column_sum"]

Method = tuple[str, str]  # Run.method_key: (sampler, tree), the tree part "opct+r" for a refined run
VALUES = {"test": "test_return", "selection": "selection_return", "fidelity": "fidelity"}


@dataclass(frozen=True)
class Cell:
    """The values of one ``(env, method, depth)`` over its seeds.

    >>> c = Cell((1.0, 2.0, 3.0), expected=4)
    >>> c.mean, c.std, c.n, c.complete
    (2.0, 1.0, 3, False)
    """

    values: tuple[float, ...]
    expected: int

    @property
    def n(self) -> int:
        return len(self.values)

    @property
    def mean(self) -> float:
        return statistics.fmean(self.values)

    @property
    def std(self) -> float | None:
        return statistics.stdev(self.values) if self.n >= 2 else None

    @property
    def complete(self) -> bool:
        return self.n >= self.expected


@dataclass(frozen=True)
class DepthEntry:
    """A Table 2 entry: the minimum depth, or the deepest depth tried with ``+`` when never reached.

    ``flagged`` (printed ``*``): a shallower depth (or, for ``+``, some depth) of the grid is missing
    or incomplete, so the entry counts only the complete depths. ``depth is None``: no complete
    depth at all, or no reference value (printed ``—``).

    >>> str(DepthEntry(3, False, False)), str(DepthEntry(2, True, True)), str(DepthEntry(None))
    ('3', '2+*', '—')
    """

    depth: int | None
    not_reached: bool = False
    flagged: bool = False

    def __str__(self) -> str:
        if self.depth is None:
            return "—"
        return f"{self.depth}{'+' if self.not_reached else ''}{'*' if self.flagged else ''}"


def column_sum(entries: Sequence[DepthEntry]) -> str:
    """The sum row of Table 2: ``+`` if any entry was not reached, ``—`` if any is missing.

    >>> column_sum([DepthEntry(1), DepthEntry(10, True)])
    '11+'
    """
    if not entries or any(e.depth is None for e in entries):
        return "—"
    total = sum(e.depth for e in entries)
    plus = "+" if any(e.not_reached for e in entries) else ""
    star = "*" if any(e.flagged for e in entries) else ""
    return f"{total}{plus}{star}"


def _ordered(items: Iterable, order: Sequence) -> list:
    items = set(items)
    return [x for x in order if x in items] + sorted(items - set(order))


class Grid:
    """The runs of a sweep arranged by env, method ``(sampler, tree)``, depth and seed.

    Args:
        runs: finished runs (:func:`~torchrl_trees.report.summaries.load_sweep`), at most one per
            ``(env, sampler, tree, depth, seed)``.

    Attributes:
        envs: the envs run, in the paper's order; methods: the ``(sampler, tree)`` pairs run
            (:attr:`~torchrl_trees.report.summaries.Run.method_key`: a refined run's tree part
            ends in ``"+r"``, so ITER+OPCT+R is a method beside ITER+OPCT).
        depths / seeds: per env, the depths / seeds any of its runs used (the investigated grid).
        threshold: per env, the solved threshold; oracle_return: per env, the mean of the summaries'
            ``oracle_return`` (``None`` where no run measured the oracle).
    """

    def __init__(self, runs: Sequence[Run]) -> None:
        self.runs = list(runs)
        self.envs = _ordered({r.env for r in runs}, ENV_ORDER)
        self.methods: list[Method] = _ordered({r.method_key for r in runs}, METHOD_ORDER)
        self.depths = {e: sorted({r.depth for r in runs if r.env == e}) for e in self.envs}
        self.seeds = {e: sorted({r.seed for r in runs if r.env == e}) for e in self.envs}
        self.threshold = {e: next(r.reward_threshold for r in runs if r.env == e) for e in self.envs}
        self.oracle_return: dict[str, float | None] = {}
        for e in self.envs:
            values = [r.oracle_return for r in runs if r.env == e and r.oracle_return is not None]
            self.oracle_return[e] = statistics.fmean(values) if values else None
        self._cells: dict[tuple, list[Run]] = defaultdict(list)
        for r in runs:
            self._cells[(r.env, *r.method_key, r.depth)].append(r)

    def has(self, env: str, method: Method) -> bool:
        """Whether ``method`` was run for ``env`` at all."""
        return any((env, *method, d) in self._cells for d in self.depths.get(env, ()))

    def runs_of(self, env: str, method: Method, depth: int | None = None) -> list[Run]:
        """The runs of ``env`` and ``method`` (at ``depth``, or at every depth)."""
        depths = self.depths.get(env, ()) if depth is None else (depth,)
        return [r for d in depths for r in self._cells.get((env, *method, d), ())]

    def cell(self, env: str, method: Method, depth: int, value: str = "test") -> Cell | None:
        """The ``value`` (``"test"`` or ``"selection"`` return, or the ``"fidelity"`` of the runs
        that record one) over seeds; ``None`` if no run (has one)."""
        values = tuple(v for r in self._cells.get((env, *method, depth), ())
                       if (v := getattr(r, VALUES[value])) is not None)
        return Cell(values, expected=len(self.seeds[env])) if values else None

    def min_depth(self, env: str, method: Method, criterion: str, value: str = "test") -> DepthEntry:
        """Table 2's entry: the shallowest complete depth at which ``criterion`` holds.

        Args:
            criterion: ``"solved"`` (mean >= threshold) or ``"surpass"`` (mean > oracle return).
            value: ``"test"`` (held-out test return) or ``"selection"`` (the selection return).
        """
        if criterion not in ("solved", "surpass"):
            raise ValueError(f"criterion must be 'solved' or 'surpass', got {criterion!r}")
        reference = self.threshold[env] if criterion == "solved" else self.oracle_return[env]
        if reference is None or not self.has(env, method):
            return DepthEntry(None)
        gap, deepest = False, None
        for depth in self.depths[env]:
            cell = self.cell(env, method, depth, value)
            if cell is None or not cell.complete:
                gap = True
                continue
            deepest = depth
            if (cell.mean >= reference) if criterion == "solved" else (cell.mean > reference):
                return DepthEntry(depth, False, gap)
        if deepest is None:
            return DepthEntry(None)
        return DepthEntry(deepest, True, gap)  # not reached up to the deepest depth this method ran
