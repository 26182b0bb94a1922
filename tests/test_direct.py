"""DIRECT: trees searched for return without an oracle (torchrl_trees.direct), on small budgets."""

import json

import pytest
import torch
from hydra import compose, initialize_config_dir

import torchrl_trees.direct as direct_module
import torchrl_trees.refine as refine_module
from torchrl_trees.distillation import derive_seed, distill
from torchrl_trees.envs import ENVS, resolve_env
from torchrl_trees.experiment import CONF_DIR, config_hash, run
from torchrl_trees.modules import TreePolicy
from torchrl_trees.report.build import oracle_facts, write_report
from torchrl_trees.report.summaries import load_sweep
from torchrl_trees.rollout import evaluate

SMALL = dict(starts=1, population=8, episodes=4, final_episodes=10, test_episodes=10, progress=False)
ORACLE_FIELDS = ("oracle_return", "oracle_return_std", "versus_oracle", "fidelity", "oracle_queries", "dataset_size",
                 "oracle_training_frames")


@pytest.fixture
def counted(monkeypatch):
    """Every rollout's env steps, summed from the episode lengths it returned (both modules' calls)."""
    steps = []

    def counting(*args, **kwargs):
        result = evaluate(*args, **kwargs)
        steps.append(int(result.lengths.sum()))
        return result

    monkeypatch.setattr(direct_module, "evaluate", counting)
    monkeypatch.setattr(refine_module, "evaluate", counting)
    return steps


def test_the_env_step_budget_is_a_hard_cap_counted_exactly(counted):
    budget = 40_000
    result = direct_module.search("pendulum", depth=1, starts=2, max_env_steps=budget, population=6, episodes=2,
                                  final_episodes=3, init_episodes=3, test_episodes=5, progress=False)
    steps = result.env_steps
    assert sum(counted) == steps["total"]  # nothing ran uncounted, nothing counted that did not run
    assert steps["total"] - steps["test"] <= budget and steps["test"] == 5 * 200
    assert steps["sampling"] == (3 + 2) * 200  # the random policy's episodes, the best tree's before start 1
    assert steps["reselection"] == 2 * 3 * 200
    assert steps["search"] == sum(r.env_steps for r in result.starts)
    # the last start stopped only when another generation (<= 6 + 3 candidates x 2 episodes) and its final
    # re-selection (<= 7 candidates x 3 episodes) could have run past its share: the budget is nearly spent
    last = result.starts[-1]
    assert last.history and budget - (steps["total"] - steps["test"]) < (9 * 2 + 7 * 3) * 200


def test_direct_solves_cartpole_at_depth_1_on_a_small_budget():
    result = direct_module.search("cartpole", depth=1, max_env_steps=300_000, seed=0,
                                  **dict(SMALL, test_episodes=100))
    assert result.env_steps["total"] - result.env_steps["test"] <= 300_000
    # the test is a distilled run's: the same 100 held-out episodes, measured here independently
    again = evaluate(TreePolicy(result.tree, "cartpole"), "cartpole", episodes=100, seed=derive_seed(0, "test"),
                     record_observations=False, progress=False)
    assert float(again.returns.double().mean()) == pytest.approx(result.test_return)
    assert result.test_return >= ENVS["cartpole"].reward_threshold


def test_same_seed_same_tree_and_the_summary_has_no_oracle():
    a = direct_module.search("cartpole", depth=1, max_env_steps=100_000, seed=3, **SMALL)
    b = direct_module.search("cartpole", depth=1, max_env_steps=100_000, seed=3, **SMALL)
    for name in ("weight", "threshold", "leaf_value"):
        assert torch.equal(getattr(a.tree, name), getattr(b.tree, name))
    summary = a.summary()
    assert summary["sampler"] == "direct" and summary["history"] == []
    assert all(summary[k] is None for k in ORACLE_FIELDS)
    assert summary["config"]["search"]["max_env_steps"] == 100_000
    json.dumps(summary, allow_nan=False)  # strict JSON


def test_hydra_oracle_none_writes_a_run_directory_the_report_reads(tmp_path):
    overrides = ["oracle=none", "env=cartpole", "depth=1", "logger=none", "progress=false", "final_episodes=10",
                 "test_episodes=10", "oracle.starts=2", "oracle.max_env_steps=300000", "oracle.population=8",
                 "oracle.episodes=4"]
    with initialize_config_dir(str(CONF_DIR), version_base=None):
        cfg = compose("config", overrides=overrides)
        other_sampler = compose("config", overrides=[*overrides, "sampler=eps", "eval_episodes=3"])
        more_steps = compose("config", overrides=[*overrides, "oracle.max_env_steps=400000"])
    assert config_hash(cfg) == config_hash(other_sampler) != config_hash(more_steps)  # what the search reads
    outcome = run(cfg, tmp_path / "run")
    assert {"summary.json", "tree.pt", "tree.txt", "config.yaml"} <= {p.name for p in (tmp_path / "run").iterdir()}
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary == json.loads(json.dumps(outcome.summary))
    assert all(summary[k] is None for k in ORACLE_FIELDS)
    assert summary["config"]["oracle"]["algorithm"] == "none" and summary["config"].get("refine") is None
    steps = summary["env_steps"]
    assert steps["total"] == sum(v for k, v in steps.items() if k != "total")
    assert steps["total"] - steps["test"] <= 300_000
    (found,) = load_sweep(tmp_path).runs
    assert found.method == "DIRECT+OPCT" and found.oracle_return is None and found.fidelity is None
    assert oracle_facts([found]) == ({"cartpole": None}, {"cartpole": None})  # no oracle to count
    text = write_report(tmp_path, tmp_path / "report").read_text()
    assert "DIRECT+OPCT" in text


@pytest.mark.parametrize("bad, match", [
    (dict(depth=0), "depth must be an integer >= 1"),
    (dict(tree="forest"), "unknown tree kind 'forest'; valid kinds are: opct, cart"),
    (dict(max_env_steps=-5), "max_env_steps must be an integer >= 1"),
    (dict(max_env_steps=10_000), r"max_env_steps=10,000 is too small .* raise max_env_steps"),
    (dict(init="zeros"), "unknown init 'zeros'; valid inits are: median, random"),
    (dict(starts=0), "starts must be an integer >= 1"),
    (dict(max_env_steps=None, generations=None), "budget"),
])
def test_bad_input_is_refused_before_any_work(bad, match, counted):
    with pytest.raises(ValueError, match=match):
        direct_module.search("cartpole", **{**SMALL, **bad})
    with pytest.raises(ValueError, match=match):  # the arguments a Hydra config builds, the same way
        direct_module.SearchArguments.from_kwargs(env="cartpole", **{**SMALL, **bad})
    with pytest.raises(ValueError, match=r"unknown search option\(s\) populaton; its options are: env"):
        direct_module.SearchArguments.from_kwargs(env="cartpole", populaton=8)
    assert counted == []  # not one episode ran


def test_hydra_refuses_refine_and_unknown_keys_with_oracle_none(tmp_path):
    with initialize_config_dir(str(CONF_DIR), version_base=None):
        refined = compose("config", overrides=["oracle=none", "env=cartpole", "experiment=shallowest"])
        typo = compose("config", overrides=["oracle=none", "env=cartpole", "+oracle.sigmaa=1"])
    with pytest.raises(ValueError, match="the search is the refinement"):
        run(refined, tmp_path / "a")
    with pytest.raises(ValueError, match=r"unknown search option\(s\) sigmaa"):
        run(typo, tmp_path / "b")
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()


def test_distill_without_an_oracle_points_to_the_search():
    with pytest.raises(ValueError, match=r"torchrl_trees.direct.search"):
        distill(None, "cartpole", depth=1, progress=False)


def test_median_start_trees_halve_the_states_reaching_each_node():
    spec = ENVS["acrobot"]
    states = torch.randn(4000, spec.observation_dim, generator=torch.Generator().manual_seed(0)) * 3 + 1
    for kind in ("opct", "cart"):
        tree = direct_module.start_tree(spec, 3, states, tree=kind, generator=torch.Generator().manual_seed(1))
        x = states.to(tree.weight.dtype)
        node = torch.zeros(len(x), dtype=torch.long)
        for i in range(tree.n_nodes):  # route by hand: right iff w·x > t
            here = node == i
            right = x[here] @ tree.weight[i] > tree.threshold[i]
            assert abs(float(right.double().mean()) - 0.5) <= 3 / int(here.sum())  # the median: half each way
            node[here] = 2 * i + 1 + right.long()
        assert int((tree.weight != 0).sum(-1).max()) == (1 if kind == "cart" else spec.observation_dim)
        assert tree.kind == "classification" and tree.n_outputs == spec.n_actions


def test_random_start_trees_have_zero_leaves_and_continuous_ones_act_in_bounds():
    spec = ENVS["mountaincar_continuous"]
    states = torch.randn(100, 2, generator=torch.Generator().manual_seed(0))
    zero = direct_module.start_tree(spec, 2, states, init="random", generator=torch.Generator().manual_seed(0))
    assert zero.kind == "regression" and torch.equal(zero.leaf_value, torch.zeros(4, 1))  # the bounds' centre
    median = direct_module.start_tree(spec, 2, states, generator=torch.Generator().manual_seed(0))
    low, high = spec.action_low[0], spec.action_high[0]
    assert bool(((median.leaf_value >= low) & (median.leaf_value <= high)).all())
    assert median.leaf_value.unique().numel() == 4  # random actions, one per leaf


def test_the_random_policy_is_seeded_and_acts_in_the_envs_encoding():
    from tensordict import TensorDict

    env = resolve_env("cartpole")
    a = evaluate(direct_module.random_policy(env, seed=1), env, episodes=5, seed=0, progress=False)
    b = evaluate(direct_module.random_policy(env, seed=1), env, episodes=5, seed=0, progress=False)
    assert torch.equal(a.returns, b.returns) and torch.equal(a.observations, b.observations)
    observations = TensorDict({"observation": torch.zeros(2000, 4)}, batch_size=[2000])
    actions = direct_module.random_policy(env, seed=0)(observations)["action"]
    assert env.action_spec.is_in(actions[0])  # the env's own encoding (index or one-hot)
    share = actions.reshape(2000, -1).argmax(-1) if actions.ndim > 1 else actions
    assert abs(float(share.double().mean()) - 0.5) < 0.05  # both actions, about equally often
    continuous = resolve_env("mountaincar_continuous")
    observations = TensorDict({"observation": torch.zeros(2000, 2)}, batch_size=[2000])
    force = direct_module.random_policy(continuous, seed=0)(observations)["action"]
    assert force.shape == (2000, 1) and float(force.min()) >= -1 and float(force.max()) <= 1
    assert float(force.min()) < -0.99 and float(force.max()) > 0.99  # uniform over the whole range


def test_a_distilled_runs_summary_says_how_many_frames_its_oracle_trained_on():
    from torchrl_trees.collectors import IterOptions
    from torchrl_trees.oracles import load_checkpoint, load_oracle
    from torchrl_trees.oracles.checkpoint import zoo_path

    result = distill(load_oracle("cartpole"), "cartpole", depth=1, n_trees=2, eval_episodes=2, test_episodes=2,
                     final_episodes=0, sampler=IterOptions(n_base=500, n_samp=100, iterations=0), progress=False)
    frames = load_checkpoint(zoo_path("cartpole"))["metadata"]["frames"]
    assert isinstance(frames, int) and frames > 0
    assert result.summary()["oracle_training_frames"] == frames


def test_the_benchmark_writes_its_table_from_the_run_summaries_and_reuses_them(tmp_path, monkeypatch, capsys):
    import importlib.util
    import sys
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "benchmarks" / "direct.py"
    spec = importlib.util.spec_from_file_location("benchmark_direct", path)
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    out, runs = tmp_path / "direct.md", tmp_path / "runs"
    argv = ["direct.py", "--runs", "cartpole:1:0", "--inits", "median", "--max-env-steps", "1500000",
            "--budget", "--env-starts", "--test-episodes", "10", "--runs-dir", str(runs), "--out", str(out)]
    monkeypatch.setattr(sys, "argv", argv)
    bench.main()
    (summary_path,) = runs.glob("*/*/summary.json")
    summary, written = json.loads(summary_path.read_text()), summary_path.stat().st_mtime_ns
    steps = summary["env_steps"]
    row = (f"| cartpole | 1 | median | 0 | {summary['test_return_mean']:.1f} ± {summary['test_return_std']:.1f} | "
           f"475 | {'yes' if summary['solved'] else 'no'} | {steps['total'] - steps['test']:,} | {steps['test']:,} |")
    text = out.read_text()
    assert row in text and "python benchmarks/direct.py --runs cartpole:1:0" in text
    assert steps["total"] - steps["test"] <= 1_500_000
    bench.main()  # a relaunch: the same config's run is read back, not run again
    assert summary_path.stat().st_mtime_ns == written and out.read_text() == text


def test_linear_start_trees_act_as_their_constant_leaves_at_the_mean_state_with_every_weight_free():
    spec = ENVS["pendulum"]
    states = torch.randn(2000, 3, generator=torch.Generator().manual_seed(0)) * torch.tensor([0.5, 0.5, 3.0])
    g = lambda: torch.Generator().manual_seed(4)  # noqa: E731
    linear = direct_module.start_tree(spec, 2, states, tree="linear", generator=g())
    constant = direct_module.start_tree(spec, 2, states, tree="opct", generator=g())
    assert torch.equal(linear.weight, constant.weight) and torch.equal(linear.threshold, constant.threshold)
    assert linear.leaf_weight.shape == (4, 1, 3) and bool((linear.leaf_weight != 0).all())
    # b + W x at the mean state is the constant tree's leaf value there (the same leaf is reached)
    mean = states.mean(0, keepdim=True)
    torch.testing.assert_close(linear(mean), constant(mean), atol=1e-5, rtol=0)
    # counted as stored: 3 splits x (3 weights + 1 threshold), 4 leaves x (1 bias + 3 weights)
    assert linear.n_parameters() == 3 * 4 + 4 * 4
    with pytest.raises(ValueError, match="linear leaves"):
        direct_module.start_tree(ENVS["cartpole"], 1, torch.randn(10, 4), tree="linear")


def test_direct_with_linear_leaves_searches_their_weights():
    result = direct_module.search("pendulum", depth=1, tree="linear", starts=1, max_env_steps=60_000,
                                  population=6, episodes=3, init_episodes=5, final_episodes=5, test_episodes=5,
                                  seed=0, progress=False)
    tree = result.tree
    assert result.summary()["tree"] == "linear" and tree.leaf_weight is not None
    assert float(tree.leaf_weight.abs().max()) > 10 * direct_module.LINEAR_START  # the weights moved
    # the test's returns are the returned tree's on the test episodes (the torch env's: a linear tree
    # is not fused), replayed
    replay = evaluate(TreePolicy(tree, resolve_env("pendulum").action_spec), "pendulum",
                      episodes=5, seed=derive_seed(0, "test"), backend="torch", progress=False)
    torch.testing.assert_close(result.test_returns.double(), replay.returns.reshape(-1).double(), atol=1e-3, rtol=1e-4)
    with pytest.raises(ValueError, match="linear leaves"):
        direct_module.search("cartpole", depth=1, tree="linear", progress=False)
