"""The distillation loop end to end, with tiny settings (seconds per env)."""

import pytest
import torch

from torchrl_trees.collectors import BBOptions, EpsOptions, IterOptions, label
from torchrl_trees.distillation import MAX_DEPTH, _fit, derive_seed, distill
from torchrl_trees.envs import CONTROL_ENVS, ENVS, PAPER_ENVS, make_env
from torchrl_trees.fitting import fit_opct
from torchrl_trees.modules import ObliqueTree, TreePolicy
from torchrl_trees.oracles import load_oracle
from torchrl_trees.rollout import evaluate

TINY = dict(depth=2, n_trees=2, sampler=IterOptions(n_base=600, n_samp=100, iterations=2),
            eval_episodes=3, test_episodes=3, final_episodes=0, progress=False)


@pytest.fixture(scope="module")
def pendulum_oracle():
    return load_oracle("pendulum")


def test_iter_dataset_grows_by_n_samp_with_oracle_labels(pendulum_oracle):
    result = distill(pendulum_oracle, "pendulum", **TINY)
    data = result.dataset
    assert data.numel() == 600 + 2 * 100
    counts = torch.bincount(data["iteration"], minlength=3)
    assert counts.tolist() == [600, 100, 100]
    torch.testing.assert_close(data["action"], label(pendulum_oracle, data["observation"]))
    assert [h.dataset_size for h in result.history] == [600, 700, 800]
    # the returned tree is the best candidate over all iterations, and its selection return says so
    best = max(max(h.candidate_returns) for h in result.history)
    assert result.selection_return == pytest.approx(best)
    assert [h.best_so_far_return for h in result.history] == sorted(h.best_so_far_return for h in result.history)
    assert isinstance(result.tree, ObliqueTree) and result.tree.ensemble_shape == ()
    assert result.test_returns.shape == (3,) and result.oracle_returns.shape == (3,)
    assert result.oracle_queries >= 600 + 2 * 100  # every logged step and every relabelled sample
    assert set(result.times) == {"fitting", "evaluation", "labelling", "total"}


def test_the_evaluations_run_on_distills_num_threads(pendulum_oracle, monkeypatch):
    import torchrl_trees.distillation as d

    seen = []

    def spy(*args, **kwargs):  # evaluate's own default (1 thread) must not override distill's choice
        seen.append((kwargs.get("num_threads", 1), torch.get_num_threads()))
        return evaluate(*args, **kwargs)

    monkeypatch.setattr(d, "evaluate", spy)
    before = torch.get_num_threads()
    try:
        distill(pendulum_oracle, "pendulum", **dict(TINY, num_threads=2))
        assert torch.get_num_threads() == before
    finally:
        torch.set_num_threads(before)
    assert len(seen) == 5 and set(seen) == {(None, 2)}  # 3 iterations, the test, the oracle on it


def test_final_reselection_picks_the_best_iteration_winner_on_fresh_episodes(pendulum_oracle):

    plain = distill(pendulum_oracle, "pendulum", seed=2, **TINY)
    result = distill(pendulum_oracle, "pendulum", seed=2, **dict(TINY, final_episodes=5))
    # same iterations (the re-selection comes after them), possibly another returned tree
    assert [h.candidate_returns for h in plain.history] == [h.candidate_returns for h in result.history]
    # the returned tree is the best, on 5 fresh episodes, of the trees that won an iteration:
    # rebuild those winners by refitting each iteration's dataset with its seed
    spec = make_env("pendulum").action_spec
    returns = {}
    for i in range(3):
        data = result.dataset[result.dataset["iteration"] <= i]
        trees = _fit(fit_opct, data, ENVS["pendulum"], depth=2, n_trees=2, seed=derive_seed(2, "fit", i))
        j = max(range(2), key=lambda t: result.history[i].candidate_returns[t])
        r = evaluate(TreePolicy(trees[j], spec), "pendulum", episodes=5, seed=derive_seed(2, "final"),
                     record_observations=False, progress=False)
        returns[i] = (float(r.returns.double().mean()), trees[j])
    i_best = max(returns, key=lambda i: returns[i][0])
    assert result.selection_return == pytest.approx(returns[i_best][0])
    assert torch.equal(result.tree.weight, returns[i_best][1].weight)


def test_same_seed_same_tree_other_seed_other_data(pendulum_oracle):
    a = distill(pendulum_oracle, "pendulum", seed=5, **TINY)
    b = distill(pendulum_oracle, "pendulum", seed=5, **TINY)
    c = distill(pendulum_oracle, "pendulum", seed=6, **TINY)
    for name in ("weight", "threshold", "leaf_value"):
        assert torch.equal(getattr(a.tree, name), getattr(b.tree, name))
    assert torch.equal(a.test_returns, b.test_returns)
    assert not torch.equal(a.dataset["observation"], c.dataset["observation"])


@pytest.mark.parametrize("sampler", [EpsOptions(n_samples=800), BBOptions(n_samples=800)])
def test_eps_and_bb_are_one_iteration(pendulum_oracle, sampler):
    result = distill(pendulum_oracle, "pendulum", **dict(TINY, sampler=sampler))
    assert len(result.history) == 1 and result.dataset.numel() == 800
    assert (result.dataset["iteration"] == 0).all()


@pytest.mark.parametrize("name", sorted(PAPER_ENVS))
@pytest.mark.parametrize("tree", ["opct", "cart"])
def test_loop_runs_for_every_paper_env(name, tree):
    small = dict(TINY, sampler=IterOptions(n_base=300, n_samp=50, iterations=1), eval_episodes=2,
                 test_episodes=2)
    result = distill(load_oracle(name), name, tree=tree, **small)
    spec = ENVS[name]
    assert result.tree.n_features == spec.observation_dim
    assert result.tree.kind == ("classification" if spec.discrete else "regression")
    assert result.dataset.numel() == 350
    summary = result.summary()
    assert summary["env"] == name and summary["tree"] == tree
    assert summary["n_parameters"] == result.tree.n_parameters()


def test_selection_and_test_seeds_are_disjoint():
    seeds = {derive_seed(0, "select", i) for i in range(11)} | {derive_seed(0, "initial")}
    assert derive_seed(0, "test") not in seeds
    assert derive_seed(0, "test") == derive_seed(0, "test") != derive_seed(1, "test")


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"sampler": "dagger"}, "valid samplers are: eps, bb, iter"),
        ({"sampler": {"name": "bb", "iqr": 1.0}}, "unknown option.* iqr for sampler 'bb'"),
        ({"tree": "xgboost"}, "valid kinds are: opct, cart"),
        ({"depth": 0}, "depth must be an integer >= 1"),
        ({"depth": MAX_DEPTH + 1}, rf"depth must be an integer <= {MAX_DEPTH}, got {MAX_DEPTH + 1}: .*2\*\*d - 1 nodes"),
        ({"depth": 2.0}, "depth must be an integer"),
        ({"eval_episodes": 0}, "eval_episodes must be"),
        ({"test_episodes": 0}, "test_episodes must be"),
        ({"final_episodes": -1}, "final_episodes must be an integer >= 0"),
        ({"seed": 1.5}, "seed must be an integer, got 1.5"),
        ({"seed": "abc"}, "seed must be an integer, got 'abc'"),
        ({"seed": True}, "seed must be an integer"),
        ({"evaluate_oracle": "yes"}, "evaluate_oracle must be true or false"),
        ({"num_threads": 0}, "num_threads must be"),
        ({"sampler": IterOptions(n_samp=10**6)}, "n_samp=1000000 exceeds"),
    ],
)
def test_bad_arguments_fail_before_any_work(pendulum_oracle, kwargs, match, monkeypatch):
    import torchrl_trees.distillation as d

    def boom(*a, **k):
        raise AssertionError("work started before the arguments were checked")

    monkeypatch.setattr(d, "make_dataset_buffer", boom)
    monkeypatch.setattr(d, "evaluate", boom)
    with pytest.raises(ValueError, match=match):
        distill(pendulum_oracle, "pendulum", **kwargs)


@pytest.mark.parametrize(
    ("make", "match"),
    [
        (lambda: IterOptions(n_base=0), "n_base must be an integer >= 1, got 0"),
        (lambda: IterOptions(n_samp=1.5), "n_samp must be an integer"),
        (lambda: IterOptions(iterations=-1), "iterations must be an integer >= 0"),
        (lambda: IterOptions(only_disagreements=1), "only_disagreements must be true or false"),
        (lambda: EpsOptions(n_samples=0), "n_samples must be an integer >= 1"),
        (lambda: BBOptions(iqr_factor=float("nan")), "iqr_factor must be a finite number, got nan"),
        (lambda: BBOptions(iqr_factor=float("inf")), "iqr_factor must be a finite number"),
        (lambda: BBOptions(iqr_factor=-0.5), "iqr_factor must be >= 0"),
        (lambda: BBOptions(iqr_factor="wide"), "iqr_factor must be a finite number"),
    ],
)
def test_sampler_options_validate_on_construction(make, match):
    with pytest.raises(ValueError, match=match):
        make()


def test_a_sampler_name_means_its_paper_defaults():
    from torchrl_trees.collectors import sampler_options

    assert sampler_options("iter") == IterOptions(n_base=20_000, n_samp=1_000, iterations=10)
    assert sampler_options("eps") == EpsOptions(n_samples=30_000)
    assert sampler_options("bb") == BBOptions(n_samples=30_000, iqr_factor=1.5)
    # a Hydra sampler group: name + fields
    assert sampler_options({"name": "bb", "n_samples": 9, "iqr_factor": 0.0}) == BBOptions(9, 0.0)


def test_a_single_test_episode_gives_strict_json_with_null_std(pendulum_oracle, tmp_path):
    import json

    result = distill(pendulum_oracle, "pendulum", **dict(TINY, test_episodes=1))
    assert result.test_returns.shape == (1,)
    paths = result.save(tmp_path)
    text = paths["summary"].read_text()
    assert "NaN" not in text and "Infinity" not in text
    summary = json.loads(text, parse_constant=lambda c: pytest.fail(f"non-JSON constant {c}"))
    assert summary["test_return_std"] is None and summary["oracle_return_std"] is None
    assert summary["test_return_mean"] == pytest.approx(float(result.test_returns[0]))


def test_a_failing_logger_costs_its_curves_not_the_run(pendulum_oracle, caplog):
    class Broken:
        """A logger whose every call fails, like a backend without a method the loop uses."""

        def __init__(self):
            self.calls = 0

        def log_scalar(self, *a, **k):
            self.calls += 1
            raise AttributeError("'CSVExperiment' object has no attribute 'flush'")

    broken = Broken()
    plain = distill(pendulum_oracle, "pendulum", seed=4, **TINY)
    with caplog.at_level("WARNING", logger="torchrl_trees.distillation"):
        result = distill(pendulum_oracle, "pendulum", seed=4, logger_=broken, **TINY)
    assert broken.calls == 1  # dropped after the first failure
    assert "logger failed" in caplog.text and "results are unaffected" in caplog.text
    assert torch.equal(result.tree.weight, plain.tree.weight)
    assert torch.equal(result.test_returns, plain.test_returns)


def test_torchrl_csv_logger_receives_the_curves_and_the_rules(pendulum_oracle, tmp_path):
    from torchrl.record.loggers import get_logger

    csv = get_logger("csv", logger_name=str(tmp_path), experiment_name="csv")
    result = distill(pendulum_oracle, "pendulum", logger_=csv, **TINY)
    scalars = tmp_path / "csv" / "scalars"
    rows = [line.split(",") for line in (scalars / "return" / "best_so_far.csv").read_text().split()]
    assert [int(step) for step, _ in rows] == [0, 1, 2]
    assert [float(v) for _, v in rows] == pytest.approx([h.best_so_far_return for h in result.history])
    (test_mean,) = [float(line.split(",")[1]) for line in (scalars / "test" / "return_mean.csv").read_text().split()]
    assert test_mean == pytest.approx(result.test_return)
    rules = (tmp_path / "csv" / "texts" / "tree" / "rules0.txt").read_text()
    assert [line.strip() for line in rules.strip().splitlines()] == [
        line.strip() for line in result.tree.to_text().strip().splitlines()]


def test_unknown_env_lists_valid_names(pendulum_oracle):
    with pytest.raises(KeyError, match="valid names are"):
        distill(pendulum_oracle, "pendulm")


def test_distill_and_refine_take_their_defaults_from_one_declaration():
    import dataclasses
    import inspect

    from torchrl_trees.distillation import DistillArguments
    from torchrl_trees.refine import RefineOptions, RunArguments, refine

    def defaults(fn):
        return {n: p.default for n, p in inspect.signature(fn).parameters.items() if p.default is not p.empty}

    def fields(cls):
        return {f.name: f.default for f in dataclasses.fields(cls) if f.default is not dataclasses.MISSING}

    assert defaults(distill) == fields(DistillArguments)
    assert defaults(refine) == fields(RunArguments) | fields(RefineOptions) | {"oracle": None}


def test_a_fourth_sampler_is_one_options_class(pendulum_oracle):
    """distill asks the options for their data and never for their type."""
    import dataclasses
    from typing import ClassVar

    from torchrl_trees.collectors import SamplerBase, SamplerOptions
    from torchrl_trees.collectors.base import as_samples

    class Zeros(SamplerBase):  # the oracle's label of n all-zero observations
        def __init__(self, oracle, n, replay_buffer):
            super().__init__(oracle, total_frames=n, frames_per_batch=n, replay_buffer=replay_buffer)

        def iterator(self):
            obs = torch.zeros(self.total_frames, 3)
            self.oracle_queries += self.total_frames
            yield self._emit(as_samples(obs, label(self.oracle, obs, ENVS["pendulum"]), 0))

    @dataclasses.dataclass(frozen=True)
    class ZerosOptions(SamplerOptions):
        name: ClassVar[str] = "zeros"
        n_samples: int = 50

        @property
        def capacity(self):
            return self.n_samples

        def initial_data(self, oracle, env, *, seed, replay_buffer):
            return Zeros(oracle, self.n_samples, replay_buffer)

    result = distill(pendulum_oracle, "pendulum", **dict(TINY, sampler=ZerosOptions()))
    assert result.dataset.numel() == 50 and not result.dataset["observation"].any()
    assert len(result.history) == 1 and result.oracle_queries == 50
    assert result.summary()["sampler"] == "zeros"


def _untrained_oracle(name: str):
    """A randomly initialised deterministic oracle (no zoo checkpoint exists for most control envs)."""
    from torchrl_trees.oracles import OracleNet, oracle_actor

    spec = ENVS[name]
    torch.manual_seed(0)
    net = OracleNet(spec.observation_dim, spec.action_dim, (16,), head="tanh",
                    action_low=torch.tensor(spec.action_low), action_high=torch.tensor(spec.action_high))
    return oracle_actor(net, name)


@pytest.mark.parametrize("name", [pytest.param(n, marks=pytest.mark.slow) if n in ("swimmer", "half_cheetah")
                                  else n for n in sorted(CONTROL_ENVS)])
def test_loop_runs_for_every_control_env(name):
    """The control envs beyond the paper: gymnasium-backed registry entries with multi-dimensional
    continuous actions (an untrained oracle is enough to check the loop's shapes and summary)."""
    pytest.importorskip("mujoco", reason="the MuJoCo tasks need gymnasium[mujoco]")
    small = dict(TINY, sampler=IterOptions(n_base=300, n_samp=50, iterations=1), eval_episodes=2,
                 test_episodes=2)
    result = distill(_untrained_oracle(name), name, **small)
    spec = ENVS[name]
    assert result.tree.n_features == spec.observation_dim and result.tree.n_outputs == spec.action_dim
    assert result.tree.kind == "regression" and 300 < result.dataset.numel() <= 350  # falls: fewer states
    summary = result.summary()
    assert summary["env"] == name and summary["reward_threshold"] == spec.reward_threshold
    # locomotion tasks report how far the tree and the oracle moved (EvaluationResult.distance)
    assert (summary["test_distance_mean"] is None) == (spec.forward_velocity is None)
    assert (summary["oracle_distance_mean"] is None) == (spec.forward_velocity is None)
