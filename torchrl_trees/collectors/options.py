"""Each sampler's options as one validated object: ``IterOptions``, ``EpsOptions``, ``BBOptions``.

:func:`torchrl_trees.distillation.distill` takes one of them (or a sampler name for its defaults), and the
Hydra sampler group (``conf/sampler/*.yaml``) builds one with :func:`sampler_options`. The values
are checked once, in ``__post_init__``, with the checkers below, which the rest of the package
reuses for its own numeric options.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

__all__ = [
    "SAMPLER_OPTIONS",
    "BBOptions",
    "EpsOptions",
    "IterOptions",
    "SamplerOptions",
    "check_bool",
    "check_int",
    "check_number",
    "check_positive",
    "sampler_options",
]


def check_int(name: str, value: Any, *, minimum: int | None = None, maximum: int | None = None,
              why: str = "") -> int:
    """``value`` if it is an integer in ``[minimum, maximum]``, else ``ValueError`` naming ``name``.

    Booleans, floats (``1.5``, also ``1.0``) and strings are refused: a seed of ``1.5`` must not
    silently become ``1``. ``why`` is appended to the message of an out-of-range value.

    >>> check_int("depth", 3, minimum=1)
    3
    >>> check_int("seed", 1.5)
    Traceback (most recent call last):
    ...
    ValueError: seed must be an integer, got 1.5
    """
    if isinstance(value, bool) or not isinstance(value, int):
        bound = f" >= {minimum}" if minimum is not None else ""
        raise ValueError(f"{name} must be an integer{bound}, got {value!r}")
    if minimum is not None and value < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")
    if maximum is not None and value > maximum:
        raise ValueError(f"{name} must be an integer <= {maximum}, got {value!r}{why}")
    return value


def check_number(name: str, value: Any, *, minimum: float | None = None) -> float:
    """``value`` as a float if it is a finite real number ``>= minimum``, else ``ValueError``.

    >>> check_number("iqr_factor", 1.5, minimum=0)
    1.5
    >>> check_number("iqr_factor", float("nan"))
    Traceback (most recent call last):
    ...
    ValueError: iqr_factor must be a finite number, got nan
    """
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise ValueError(f"{name} must be a finite number, got {value!r}")
    if minimum is not None and value < minimum:
        raise ValueError(f"{name} must be >= {minimum:g}, got {value!r}")
    return float(value)


def check_bool(name: str, value: Any) -> bool:
    """``value`` if it is ``True`` or ``False`` (not ``0``/``1``/``"yes"``), else ``ValueError``."""
    if not isinstance(value, bool):
        raise ValueError(f"{name} must be true or false, got {value!r}")
    return value


def check_positive(**values: Any) -> None:
    """Raise ``ValueError`` naming the first value that is not an integer >= 1."""
    for name, value in values.items():
        check_int(name, value, minimum=1)


@dataclass(frozen=True)
class IterOptions:
    """ITER (Algorithm 1): oracle episodes first, then the best tree's visits, relabelled.

    Args:
        n_base: ``n_b``, initial samples from the oracle's own episodes.
        n_samp: samples added per iteration, drawn from the best tree's evaluation episodes.
        iterations: ``I_max``; the loop runs iterations ``0 .. I_max``.
        only_disagreements: the paper's variant that adds only samples where tree and oracle disagree.

    >>> IterOptions(n_base=2000, iterations=2)
    IterOptions(n_base=2000, n_samp=1000, iterations=2, only_disagreements=False)
    >>> IterOptions().capacity
    30000
    """

    name: ClassVar[str] = "iter"
    n_base: int = 20_000
    n_samp: int = 1_000
    iterations: int = 10
    only_disagreements: bool = False

    def __post_init__(self):
        check_positive(n_base=self.n_base, n_samp=self.n_samp)
        check_int("iterations", self.iterations, minimum=0)
        check_bool("only_disagreements", self.only_disagreements)

    @property
    def capacity(self) -> int:
        """The largest dataset the run can reach: ``n_base + iterations * n_samp``."""
        return self.n_base + self.iterations * self.n_samp


@dataclass(frozen=True)
class EpsOptions:
    """EPS: ``n_samples`` (``n_s``) observations of the oracle's own episodes; one iteration.

    >>> EpsOptions(n_samples=0)
    Traceback (most recent call last):
    ...
    ValueError: n_samples must be an integer >= 1, got 0
    """

    name: ClassVar[str] = "eps"
    n_samples: int = 30_000
    iterations: ClassVar[int] = 0

    def __post_init__(self):
        check_positive(n_samples=self.n_samples)

    @property
    def capacity(self) -> int:
        return self.n_samples


@dataclass(frozen=True)
class BBOptions:
    """BB: ``n_samples`` uniform points in the oracle's visited box widened by ``iqr_factor`` IQRs.

    >>> BBOptions(iqr_factor=float("nan"))
    Traceback (most recent call last):
    ...
    ValueError: iqr_factor must be a finite number, got nan
    """

    name: ClassVar[str] = "bb"
    n_samples: int = 30_000
    iqr_factor: float = 1.5
    iterations: ClassVar[int] = 0

    def __post_init__(self):
        check_positive(n_samples=self.n_samples)
        check_number("iqr_factor", self.iqr_factor, minimum=0)

    @property
    def capacity(self) -> int:
        return self.n_samples


SamplerOptions = IterOptions | EpsOptions | BBOptions
SAMPLER_OPTIONS: dict[str, type[SamplerOptions]] = {"eps": EpsOptions, "bb": BBOptions, "iter": IterOptions}


def sampler_options(sampler: str | SamplerOptions | Mapping[str, Any]) -> SamplerOptions:
    """The options object for ``sampler``: a name (its defaults), an options object, or a mapping.

    A mapping is a Hydra sampler group (``conf/sampler/*.yaml``): ``name`` picks the class, the
    other keys are its fields; an unknown key is refused with the valid ones.

    >>> sampler_options("eps")
    EpsOptions(n_samples=30000)
    >>> sampler_options({"name": "bb", "n_samples": 500, "iqr_factor": 1.0})
    BBOptions(n_samples=500, iqr_factor=1.0)
    """
    if isinstance(sampler, IterOptions | EpsOptions | BBOptions):
        return sampler
    if isinstance(sampler, str):
        name, values = sampler, {}
    elif isinstance(sampler, Mapping):
        values = dict(sampler)
        name = values.pop("name", None)
    else:
        raise TypeError(f"sampler must be a name, an options object or a mapping, got {sampler!r}")
    if name not in SAMPLER_OPTIONS:
        raise ValueError(f"unknown sampler {name!r}; valid samplers are: {', '.join(SAMPLER_OPTIONS)}")
    cls = SAMPLER_OPTIONS[name]
    fields = [f.name for f in dataclasses.fields(cls)]
    unknown = sorted(set(values) - set(fields))
    if unknown:
        raise ValueError(f"unknown option(s) {', '.join(unknown)} for sampler {name!r}; "
                         f"its options are: {', '.join(fields)}")
    return cls(**values)
