"""``tree_kwargs={"warm_start": True}``: each ITER refit starts from the last iteration's candidates (#27)."""

import itertools

import pytest

from torchrl_trees import distillation
from torchrl_trees.collectors import IterOptions
from torchrl_trees.oracles import load_oracle


def test_each_refit_starts_from_the_last_iterations_candidates(monkeypatch):
    calls = []
    real = distillation.TREE_KINDS["opct"]

    def spy(*args, warm_start=None, **kwargs):
        tree = real(*args, warm_start=warm_start, **kwargs)
        calls.append((warm_start, tree))
        return tree

    monkeypatch.setitem(distillation.TREE_KINDS, "opct", spy)
    result = distillation.distill(
        load_oracle("cartpole"), "cartpole", sampler=IterOptions(n_base=600, n_samp=100, iterations=2), depth=2,
        n_trees=3, eval_episodes=2, test_episodes=2, final_episodes=0, seed=0, progress=False,
        tree_kwargs={"warm_start": True, "direction_tol": 1e-4})
    assert len(calls) == 3 and calls[0][0] is None
    for (_, previous), (start, _) in itertools.pairwise(calls):
        assert start is previous  # the very candidates of the iteration before
    assert result.config["tree_kwargs"] == {"warm_start": True, "direction_tol": 1e-4}


def test_without_warm_start_no_fit_gets_one(monkeypatch):
    seen = []
    real = distillation.TREE_KINDS["opct"]
    monkeypatch.setitem(distillation.TREE_KINDS, "opct",
                        lambda *a, **k: seen.append(k.get("warm_start")) or real(*a, **k))
    distillation.distill(load_oracle("cartpole"), "cartpole", sampler=IterOptions(n_base=400, n_samp=50, iterations=1),
                         depth=1, n_trees=2, eval_episodes=1, test_episodes=1, final_episodes=0, progress=False)
    assert seen == [None, None]


@pytest.mark.parametrize(("kwargs", "match"), [
    ({"tree": "cart", "tree_kwargs": {"warm_start": True}}, "needs sampler 'iter' and tree 'opct'"),
    ({"sampler": "eps", "tree_kwargs": {"warm_start": True}}, "needs sampler 'iter'"),
    ({"tree_kwargs": {"warm_start": 1}}, "warm_start"),
])
def test_warm_start_is_refused_where_it_cannot_apply(kwargs, match):
    with pytest.raises(ValueError, match=match):
        distillation.DistillArguments("cartpole", **kwargs)


