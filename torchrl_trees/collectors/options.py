"""What a sampler is to :func:`~torchrl_trees.distillation.distill` (:class:`SamplerOptions`), and the
value checkers of its options and of the package's other numeric options."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any, ClassVar

if TYPE_CHECKING:
    from torchrl.data import ReplayBuffer

    from torchrl_trees.collectors.base import SamplerBase
    from torchrl_trees.envs import EnvSpec, ResolvedEnv

__all__ = ["SamplerOptions", "check_bool", "check_int", "check_number", "check_positive"]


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


class SamplerOptions:
    """A sampler for :func:`~torchrl_trees.distillation.distill`: its options, and the data they make.

    A sampler is a frozen dataclass subclass in its own module of :mod:`torchrl_trees.collectors`
    (with its collectors), named ``name`` in :data:`~torchrl_trees.collectors.SAMPLER_OPTIONS` and
    in Hydra (``conf/sampler/<name>.yaml``, the fields). ``distill`` asks it, never its type, for
    :attr:`capacity`, :meth:`check`, :meth:`initial_data` (line 1 of Algorithm 1) and
    :meth:`iteration_data`: ``None`` without iterations, else a collector that ``distill`` hands
    the best tree so far and the observations it visited after iterations ``0 .. iterations - 1``
    (``update_policy(policy, observations, iteration=i + 1)``) and draws one batch from.

    Example:
        >>> from torchrl_trees.collectors import EpsOptions, sampler_options
        >>> options = sampler_options({"name": "eps", "n_samples": 500})
        >>> options == EpsOptions(500), options.capacity, options.iterations
        (True, 500, 0)
    """

    name: ClassVar[str]
    iterations: ClassVar[int] = 0

    @property
    def capacity(self) -> int:
        """The largest dataset a run can reach (the replay buffer's size); default: ``n_samples``."""
        return self.n_samples

    def check(self, spec: EnvSpec, *, eval_episodes: int) -> None:
        """Raise ``ValueError`` if these options cannot run on the env ``spec`` (default: they can)."""

    def initial_data(self, oracle, env: ResolvedEnv, *, seed: int,
                     replay_buffer: ReplayBuffer) -> SamplerBase:  # pragma: no cover - abstract
        """The collector of the initial data, writing into ``replay_buffer``."""
        raise NotImplementedError

    def iteration_data(self, oracle, env: ResolvedEnv, *, seed: int,
                       replay_buffer: ReplayBuffer) -> SamplerBase | None:
        """The collector of each iteration's data, writing into ``replay_buffer`` (``None``: none)."""
        return None
