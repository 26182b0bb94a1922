"""``versus_oracle``: the paired comparison of the tree with its oracle on the same test episodes (#26)."""

import math

import numpy as np
import pytest
import torch
from scipy import stats

from torchrl_trees.collectors import IterOptions
from torchrl_trees.distillation import distill, versus_oracle
from torchrl_trees.oracles import load_oracle


@pytest.mark.parametrize("shift", [-3.0, 0.4, 5.0])
def test_the_paired_test_is_scipys(shift):
    rng = np.random.default_rng(7)
    oracle = rng.normal(200.0, 30.0, size=100)
    tree = oracle + shift + rng.normal(0.0, 10.0, size=100)  # paired: the same episodes
    out = versus_oracle(torch.as_tensor(tree), torch.as_tensor(oracle))
    ref = stats.ttest_rel(tree, oracle, alternative="greater")
    assert math.isclose(out["difference"], float(np.mean(tree - oracle)), rel_tol=1e-12)
    assert math.isclose(out["standard_error"], float(stats.sem(tree - oracle)), rel_tol=1e-12)
    assert math.isclose(out["p_value"], float(ref.pvalue), rel_tol=1e-9)
    assert out["better"] == (ref.pvalue < 0.05) and out["episodes"] == 100


def test_a_tie_on_every_episode_has_nothing_to_test_and_no_oracle_gives_none():
    out = versus_oracle(torch.full((10,), 500.0), torch.full((10,), 500.0))
    assert out["difference"] == 0.0 and out["standard_error"] == 0.0 and out["p_value"] is None
    assert out["better"] is False
    assert versus_oracle(torch.ones(5), None) is None
    assert versus_oracle(torch.ones(1), torch.ones(1)) is None


def test_a_distilled_runs_summary_compares_it_with_its_oracle_on_the_test_episodes():
    result = distill(load_oracle("pendulum"), "pendulum", sampler=IterOptions(n_base=500, n_samp=50, iterations=1),
                     depth=2, n_trees=2, eval_episodes=3, test_episodes=8, final_episodes=0, seed=1, progress=False)
    summary = result.summary()["versus_oracle"]
    diff = (result.test_returns.double() - result.oracle_returns.double()).numpy()
    assert math.isclose(summary["difference"], float(diff.mean()), rel_tol=1e-9, abs_tol=1e-9)
    assert summary["episodes"] == 8
