"""The published numbers the report sets beside a sweep's own.

Copied from the paper this project implements, "Iterative Oblique Decision Trees Deliver
Explainable RL Models" (Algorithms, 2023): Table 2 (minimum depth to (a) solve an env, (b) surpass the oracle), Table 3
(computation times) and Table 4 (oracle and tree complexity). Entries keep the paper's notation:
``"10+"`` — not reached within depths 1..10; ``"(1)"`` — the paper brackets it as unstable (its
MountainCarContinuous + BB reaches the threshold at depth 1 but not at depths 2-3; its
CartPole + ITER + CART surpasses the oracle at 3 only marginally). Methods are
``(sampler, tree)`` pairs; the paper ran no BB + CART.
"""

from __future__ import annotations

__all__ = [
    "ENV_ORDER",
    "METHOD_ORDER",
    "TABLE_2A",
    "TABLE_2A_SUMS",
    "TABLE_2B",
    "TABLE_2B_SUMS",
    "TABLE_3",
    "TABLE_4",
    "depth_value",
]

# The paper's row order (its Tables 1-4) and column order (Table 2).
ENV_ORDER = ("acrobot", "cartpole", "cartpole_swingup", "lunarlander", "mountaincar",
             "mountaincar_continuous", "pendulum")
METHOD_ORDER = (("eps", "cart"), ("eps", "opct"), ("bb", "cart"), ("bb", "opct"),
                ("iter", "cart"), ("iter", "opct"))

_COLUMNS = (("eps", "cart"), ("eps", "opct"), ("bb", "opct"), ("iter", "cart"), ("iter", "opct"))
PAPER_METHODS = frozenset(_COLUMNS)
"""The methods the paper's Table 2 has a column for (it ran no BB + CART, and no refinement)."""


def _table(rows: dict[str, tuple[str, ...]]) -> dict[str, dict[tuple[str, str], str]]:
    return {env: dict(zip(_COLUMNS, values, strict=True)) for env, values in rows.items()}


# Table 2 (a): minimum depth at which the mean return reaches the solved threshold.
TABLE_2A = _table({
    "acrobot":                ("1", "1", "10+", "1", "1"),
    "cartpole":               ("3", "3", "1", "3", "1"),
    "cartpole_swingup":       ("10+", "10+", "10+", "10+", "7"),
    "lunarlander":            ("10+", "10+", "2", "10+", "2"),
    "mountaincar":            ("3", "3", "5", "3", "1"),
    "mountaincar_continuous": ("1", "1", "(1)", "1", "1"),
    "pendulum":               ("10+", "9", "6", "7", "5"),
})
TABLE_2A_SUMS = dict(zip(_COLUMNS, ("38+", "37+", "35+", "35+", "18"), strict=True))

# Table 2 (b): minimum depth at which the mean return exceeds the oracle's.
TABLE_2B = _table({
    "acrobot":                ("3", "3", "10+", "2", "1"),
    "cartpole":               ("5", "6", "1", "(3)", "1"),
    "cartpole_swingup":       ("10+", "10+", "10+", "10+", "10+"),
    "lunarlander":            ("10+", "10+", "2", "10+", "3"),
    "mountaincar":            ("3", "5", "6", "3", "4"),
    "mountaincar_continuous": ("10+", "1", "4", "2", "1"),
    "pendulum":               ("10+", "9", "8", "10", "6"),
})
TABLE_2B_SUMS = dict(zip(_COLUMNS, ("51+", "44+", "41+", "40+", "26+"), strict=True))

# Table 3: (env, sampler) with OPCT trees -> (t_run mean, std, t_OPCT mean, std) in seconds, 10 runs;
# t_run covers all depths 1..10 of one seed, t_OPCT fitting and evaluating 10 OPCTs; n_s = 30,000.
TABLE_3 = {
    ("acrobot", "eps"): (124.82, 1.96, 11.71, 0.95),
    ("acrobot", "bb"): (477.70, 7.89, 47.56, 2.92),
    ("acrobot", "iter"): (1189.14, 28.70, 10.76, 1.02),
    ("cartpole", "eps"): (187.39, 3.64, 18.06, 2.29),
    ("cartpole", "bb"): (202.65, 1.26, 19.11, 1.13),
    ("cartpole", "iter"): (2040.16, 21.46, 18.50, 1.64),
    ("mountaincar", "eps"): (85.39, 1.50, 7.93, 0.57),
    ("mountaincar", "bb"): (104.92, 2.05, 10.27, 0.54),
    ("mountaincar", "iter"): (849.90, 19.79, 7.68, 0.61),
}

# Table 4: env -> (observation dim D, oracle model, oracle parameters, ITER+OPCT tree parameters,
# the depth of that tree). The paper counts every network of the SB3 model (e.g. DQN's Q and target).
TABLE_4 = {
    "acrobot": (6, "DQN", 136_710, 9, 1),
    "cartpole": (4, "PPO", 9155, 7, 1),
    "cartpole_swingup": (5, "DQN", 534_534, 890, 7),
    "lunarlander": (8, "PPO", 9797, 31, 2),
    "mountaincar": (2, "DQN", 134_656, 5, 1),
    "mountaincar_continuous": (2, "TD3", 732_406, 5, 1),
    "pendulum": (3, "TD3", 734_806, 156, 5),
}


def depth_value(entry: str) -> tuple[int, bool]:
    """A Table 2 entry as ``(depth, not_reached)``: ``"10+"`` -> ``(10, True)``, ``"(1)"`` -> ``(1, False)``.

    >>> depth_value("10+"), depth_value("(3)"), depth_value("7")
    ((10, True), (3, False), (7, False))
    """
    text = entry.strip().strip("()")
    plus = text.endswith("+")
    return int(text.rstrip("+")), plus
