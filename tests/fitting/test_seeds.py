"""The initial draws: a slow transcription of Marsaglia's polar method with libm's log, scipy's
normal distribution, and their exact bits (which every machine must reproduce)."""

import math

import numpy as np
import pytest
import scipy.stats

from torchrl_trees.fitting.seeds import _log, standard_normal, tree_seeds


def pcg(seed):
    return np.random.Generator(np.random.PCG64(seed))


def polar_reference(seed: int, n: int) -> list[float]:
    """Marsaglia's polar method, one pair at a time, with ``math.log``."""
    rng, out = pcg(seed), []
    while len(out) < n:
        u, v = 2.0 * rng.random(2) - 1.0
        s = u * u + v * v
        if 0.0 < s < 1.0:
            f = math.sqrt(-2.0 * math.log(s) / s)
            out += [u * f, v * f]
    return out[:n]


@pytest.mark.cpu_sensitive
def test_draws_are_the_polar_method_and_these_exact_bits():
    z = standard_normal([pcg(0)], 1001)[0]
    np.testing.assert_allclose(z, polar_reference(0, 1001), rtol=1e-14, atol=0)
    # the same bits on every CPU, operating system and math library
    assert [v.hex() for v in z[:4]] == ["0x1.9d9c4c422271fp-1", "-0x1.5b9c49c01f9e3p+0",
                                        "0x1.6413c0bf143ddp-1", "0x1.7f2a966cdaa91p+0"]


def test_draws_are_standard_normal():
    z = standard_normal([pcg(1), pcg(2)], 100_000)
    for row in z:
        assert scipy.stats.kstest(row, "norm").pvalue > 1e-3
    assert abs(np.corrcoef(z[0], z[1])[0, 1]) < 0.02


def test_each_row_depends_only_on_its_own_generator():
    alone = standard_normal([pcg(5)], 37)[0]
    together = standard_normal([pcg(9), pcg(5), pcg(2)], 37)
    assert (together[1] == alone).all()
    a, b = pcg(5), pcg(5)  # the streams advance alike too: the next draws agree
    standard_normal([a], 37)
    standard_normal([pcg(1), b], 37)
    assert (standard_normal([a], 5) == standard_normal([b], 5)).all()
    assert standard_normal([pcg(0)], 0).shape == (1, 0)


@pytest.mark.cpu_sensitive
@pytest.mark.parametrize("scale", [1e-300, 1e-5, 0.5, 0.70710678, 0.9999, 1.0])
def test_own_log_is_within_a_few_ulps_of_libm(scale):
    s = scale * (1.0 - 0.5 * pcg(3).random(10_000))
    s = s[s > 0]
    ref = np.log(s)
    err = np.abs(_log(s) - ref) / np.spacing(np.maximum(np.abs(ref), 1e-300))
    assert err.max() <= 4, err.max()


def test_tree_seeds_are_63_bit_and_prefix_stable():
    seeds = tree_seeds(3, 6)
    assert seeds[:2] == tree_seeds(3, 2) and len(set(seeds)) == 6
    assert all(0 <= s < 2**63 for s in seeds)
