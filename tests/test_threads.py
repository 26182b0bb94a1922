"""``TORCHRL_TREES_THREADS`` caps the threads of the compiled kernels and EnvPool; results do not move."""

import os

import pytest
import torch

from torchrl_trees.native import rollout as _fused
from torchrl_trees.native.threads import THREADS_VARIABLE, available_cpus


def affinity() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:
        return os.cpu_count() or 1


def test_the_variable_caps_the_cpus_and_a_bad_value_says_how_to_fix_it(monkeypatch):
    monkeypatch.delenv(THREADS_VARIABLE, raising=False)
    assert available_cpus() == affinity()
    monkeypatch.setenv(THREADS_VARIABLE, "1")
    assert available_cpus() == 1
    monkeypatch.setenv(THREADS_VARIABLE, str(affinity() + 7))  # never more than the affinity mask
    assert available_cpus() == affinity()
    for bad in ("0", "two", "-1", "1.5"):
        monkeypatch.setenv(THREADS_VARIABLE, bad)
        with pytest.raises(ValueError, match=r"TORCHRL_TREES_THREADS=.*whole number of threads >= 1"):
            available_cpus()


@pytest.mark.skipif(_fused.load() is None, reason="no C compiler for the fused kernel")
def test_one_thread_gives_the_same_evaluation(monkeypatch):
    from torchrl_trees import ObliqueTree, TreePolicy, evaluate, make_env

    g = torch.Generator().manual_seed(0)
    trees = ObliqueTree(torch.randn(4, 7, 5, generator=g), torch.randn(4, 7, generator=g),
                        torch.randn(4, 8, 3, generator=g))
    policy = TreePolicy(trees, make_env("cartpole_swingup"))
    monkeypatch.delenv(THREADS_VARIABLE, raising=False)
    every = evaluate(policy, "cartpole_swingup", episodes=40, seed=1)
    monkeypatch.setenv(THREADS_VARIABLE, "1")
    one = evaluate(policy, "cartpole_swingup", episodes=40, seed=1)
    assert torch.equal(every.returns, one.returns) and torch.equal(every.observations, one.observations)
