"""``racing``: successive halving among an iteration's candidates, against a plain re-implementation."""

import math
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir

from torchrl_trees import ObliqueTree, TreePolicy, distillation, evaluate, make_env
from torchrl_trees._seeds import derive_seed
from torchrl_trees.collectors import IterOptions
from torchrl_trees.experiment import config_hash, distill_kwargs
from torchrl_trees.oracles import load_oracle

CONF = Path(__file__).resolve().parents[2] / "conf"


def candidates(n: int = 6) -> ObliqueTree:
    """Depth-1 MountainCar trees that pump energy with thresholds from good to poor."""
    trees = [ObliqueTree(torch.tensor([[0.0, 1.0]]), torch.tensor([t]), torch.eye(3)[[0, 2]])
             for t in torch.linspace(-0.004, 0.02, n).tolist()]
    return ObliqueTree.stack(trees)


def reference_race(trees: ObliqueTree, episodes: int, seed: int):
    """Successive halving written out: every candidate alone on each round's episodes."""
    n = trees.ensemble_shape[0]
    sizes = [episodes // 4, episodes // 4]
    sizes.append(episodes - sum(sizes))
    spec = make_env("mountaincar").action_spec
    sums, counts, alive = [0.0] * n, [0] * n, list(range(n))
    for r, size in enumerate(sizes):
        for j in alive:  # alone: the same episodes as in the batch (common random numbers)
            result = evaluate(TreePolicy(trees[j], spec), "mountaincar", episodes=size,
                              seed=derive_seed(seed, "race", r), record_observations=False)
            sums[j] += float(result.returns.sum())
            counts[j] += size
        means = [s / max(c, 1) for s, c in zip(sums, counts, strict=True)]
        order = sorted(alive, key=lambda j: (-means[j], j))
        alive = sorted(order[: math.ceil(len(alive) / 2)]) if r < 2 else order[:1]
    return means, alive[0], counts


def test_race_equals_successive_halving_written_out():
    trees = candidates()
    means, winner, visited = distillation._race(trees, make_env("mountaincar").action_spec,
                                                "mountaincar", 40, 123, True, "auto")
    ref_means, ref_winner, ref_counts = reference_race(trees, 40, 123)
    assert winner == ref_winner
    torch.testing.assert_close(means, torch.tensor(ref_means, dtype=torch.float64), rtol=1e-12, atol=0)
    # 6 candidates run 10 episodes, the better 3 another 10, the better 2 the last 20
    assert sorted(ref_counts) == [10, 10, 10, 20, 40, 40] and ref_counts[winner] == 40
    assert len(set(ref_means)) > 3  # the candidates differ: the race decided something
    # the winner's visited observations: every step of its 40 episodes, round by round
    spec = make_env("mountaincar").action_spec
    steps = sum(int(evaluate(TreePolicy(trees[winner], spec), "mountaincar", episodes=size,
                             seed=derive_seed(123, "race", r)).lengths.sum())
                for r, size in enumerate((10, 10, 20)))
    assert visited.shape == (steps, 2)


def test_distill_with_racing_runs_fewer_candidate_episodes_and_records_it(monkeypatch):
    runs = []
    real = distillation.evaluate

    def spy(policy, *args, **kwargs):
        result = real(policy, *args, **kwargs)
        runs.append(result.returns.numel())
        return result

    monkeypatch.setattr(distillation, "evaluate", spy)
    kwargs = dict(depth=1, n_trees=4, sampler=IterOptions(n_base=500, n_samp=100, iterations=1),
                  eval_episodes=8, test_episodes=3, final_episodes=0, evaluate_oracle=False,
                  progress=False)
    raced = distillation.distill(load_oracle("cartpole"), "cartpole", racing=True, **kwargs)
    # per iteration 4 x 2 + 2 x 2 + 1 x 4 = 16 candidate episodes instead of 4 x 8, then the test
    assert runs == [8, 4, 4, 8, 4, 4, 3]
    assert raced.config["racing"] is True
    assert all(len(r.candidate_returns) == 4 for r in raced.history)
    runs.clear()
    plain = distillation.distill(load_oracle("cartpole"), "cartpole", **kwargs)
    assert runs == [32, 32, 3] and "racing" not in plain.config


def test_racing_is_refused_with_too_few_episodes_and_is_a_config_key():
    with pytest.raises(ValueError, match="racing needs eval_episodes >= 4"):
        distillation.distill(load_oracle("cartpole"), "cartpole", racing=True, eval_episodes=3)
    with pytest.raises(ValueError, match="racing must be true or false"):
        distillation.distill(load_oracle("cartpole"), "cartpole", racing="yes")
    with initialize_config_dir(str(CONF), version_base=None):
        base = compose("config", overrides=["experiment=quick"])
        raced = compose("config", overrides=["experiment=quick", "racing=true"])
        assert distill_kwargs(base)["racing"] is False and distill_kwargs(raced)["racing"] is True
        assert config_hash(raced) != config_hash(base)
        paper = compose("config", overrides=["experiment=paper"])
        assert distill_kwargs(paper)["racing"] is False
