"""The tree's fidelity to its oracle, env steps per phase and ITER's added samples, each against an
independent recomputation (numpy on the recorded states, separate evaluate calls, the episodes'
fixed lengths)."""

import itertools
import json
import logging

import numpy as np
import pytest
import torch
from tensordict import TensorDict

import torchrl_trees.distillation as distillation
from torchrl_trees.collectors import BBOptions, EpsOptions, IterOptions, fidelity
from torchrl_trees.distillation import RefineOptions, derive_seed, distill
from torchrl_trees.envs import ENVS
from torchrl_trees.experiment import one_line
from torchrl_trees.modules import ObliqueTree, TreePolicy
from torchrl_trees.oracles import load_oracle
from torchrl_trees.rollout import evaluate

SEED = 2
TINY = dict(depth=2, n_trees=2, sampler=IterOptions(n_base=500, n_samp=100, iterations=2), eval_episodes=3,
            test_episodes=4, final_episodes=3, seed=SEED, progress=False)


@pytest.fixture(scope="module")
def oracles():
    return {name: load_oracle(name) for name in ("mountaincar", "pendulum")}


def spied(oracles, env, **kwargs):
    """``distill`` with every evaluate call recorded as ``(seed, result)``."""
    calls = []

    def spy(policy, env_, **kw):
        result = evaluate(policy, env_, **kw)
        calls.append((kw["seed"], result))
        return result

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(distillation, "evaluate", spy)
        result = distill(oracles[env], env, **{**TINY, **kwargs})
    return result, calls


@pytest.fixture(scope="module")
def runs(oracles):
    return {env: spied(oracles, env) for env in ("mountaincar", "pendulum")}


def test_evaluations_record_states_without_changing_a_return():
    tree = ObliqueTree(torch.tensor([[0.0, 0.0, 1.0, 0.3]]), torch.zeros(1), torch.eye(2))
    for backend in ("fused", "torch", "gym"):
        kwargs = dict(episodes=5, seed=4, backend=backend, progress=False)
        plain = evaluate(TreePolicy(tree, "cartpole"), "cartpole", record_observations=False, **kwargs)
        recorded = evaluate(TreePolicy(tree, "cartpole"), "cartpole", record_observations=True, **kwargs)
        assert torch.equal(plain.returns, recorded.returns) and torch.equal(plain.lengths, recorded.lengths)
        assert recorded.observations.shape[0] == int(recorded.lengths.sum())


def test_test_episodes_are_unchanged_by_recording_them(runs):
    for env, (result, _) in runs.items():
        again = evaluate(TreePolicy(result.tree, env), env, episodes=TINY["test_episodes"],
                         seed=derive_seed(SEED, "test"), record_observations=False, progress=False)
        assert torch.equal(result.test_returns, again.returns.reshape(-1)), env


def visited(tree, env):
    """The tree's test states and their number, from a separate evaluate call."""
    test = evaluate(TreePolicy(tree, env), env, episodes=TINY["test_episodes"], seed=derive_seed(SEED, "test"),
                    record_observations=True, progress=False)
    return test.observations, int(test.lengths.sum())


def test_discrete_fidelity_is_the_share_of_equal_actions(runs, oracles):
    result, _ = runs["mountaincar"]
    obs, n = visited(result.tree, "mountaincar")
    tree_actions = result.tree.predict_action(obs).numpy()
    with torch.no_grad():
        oracle_actions = oracles["mountaincar"](TensorDict(observation=obs, batch_size=obs.shape[:1]))["action"].numpy()
    assert result.fidelity == {"accuracy": pytest.approx(np.mean(tree_actions == oracle_actions)), "states": n}
    assert result.summary()["fidelity"] == result.fidelity


def test_continuous_fidelity_is_r2_and_mean_abs_error_in_action_units(runs, oracles):
    result, _ = runs["pendulum"]
    obs, n = visited(result.tree, "pendulum")
    low, high = ENVS["pendulum"].action_low[0], ENVS["pendulum"].action_high[0]
    mine = np.clip(result.tree.predict_action(obs).detach().numpy().astype(np.float64), low, high)
    with torch.no_grad():
        theirs = oracles["pendulum"](TensorDict(observation=obs, batch_size=obs.shape[:1]))["action"].numpy()
    theirs = np.clip(theirs.astype(np.float64), low, high)
    r2 = 1 - ((mine - theirs) ** 2).sum() / ((theirs - theirs.mean(0)) ** 2).sum()
    assert result.fidelity["states"] == n == mine.shape[0]
    assert result.fidelity["r2"] == pytest.approx(r2, rel=1e-6)
    assert result.fidelity["mean_abs_action_error"] == pytest.approx(np.abs(mine - theirs).mean(), rel=1e-6)


def test_a_tree_identical_to_its_oracle_has_fidelity_one():
    discrete = ObliqueTree(torch.tensor([[0.0, 0.0, 1.0, 0.3]]), torch.zeros(1), torch.eye(2))
    continuous = ObliqueTree(torch.tensor([[0.0, 1.0, 0.2]]), torch.zeros(1), torch.tensor([[-1.5], [3.0]]),
                             kind="regression")  # a leaf beyond the bounds: clipped alike
    for tree, env, key in ((discrete, "cartpole", "accuracy"), (continuous, "pendulum", "r2")):
        obs = evaluate(TreePolicy(tree, env), env, episodes=3, seed=0, progress=False).observations
        assert fidelity(TreePolicy(tree, env), TreePolicy(tree, env), obs, ENVS[env])[key] == 1.0
    other = ObliqueTree(torch.tensor([[0.0, 1.0, 0.2]]), torch.zeros(1), torch.tensor([[-1.0], [1.0]]),
                        kind="regression")
    assert fidelity(TreePolicy(other, "pendulum"), TreePolicy(continuous, "pendulum"), obs,
                    ENVS["pendulum"])["r2"] < 1.0
    # an oracle whose (clipped) actions never vary: R^2 is 1 for a perfect copy, undefined otherwise
    constant = ObliqueTree(torch.zeros(1, 3), torch.zeros(1), torch.tensor([[5.0], [5.0]]), kind="regression")
    same = fidelity(TreePolicy(constant, "pendulum"), TreePolicy(constant, "pendulum"), obs, ENVS["pendulum"])
    assert same == {"r2": 1.0, "mean_abs_action_error": 0.0, "states": obs.shape[0]}
    off = fidelity(TreePolicy(other, "pendulum"), TreePolicy(constant, "pendulum"), obs, ENVS["pendulum"])
    assert off["r2"] is None and off["mean_abs_action_error"] > 0


def test_env_steps_are_the_episodes_lengths_of_each_phase(runs, oracles):
    for env, (result, calls) in runs.items():
        steps = result.env_steps
        by_seed = {}
        for seed, r in calls:
            by_seed[seed] = by_seed.get(seed, 0) + int(r.lengths.sum())
        iterations = TINY["sampler"].iterations
        assert steps["evaluation"] == sum(by_seed[derive_seed(SEED, "select", i)] for i in range(iterations + 1))
        assert steps["reselection"] == by_seed[derive_seed(SEED, "final")]
        # the test: the tree's and the oracle's episodes, from separate evaluate calls
        test = [evaluate(p, env, episodes=TINY["test_episodes"], seed=derive_seed(SEED, "test"), progress=False)
                for p in (TreePolicy(result.tree, env), oracles[env])]
        assert steps["test"] == sum(int(t.lengths.sum()) for t in test)
        # sampling: n_base=500 oracle steps in 3 envs of 167 steps each (the collector's batch: 501)
        assert steps["sampling"] == 501 and steps["refinement"] == 0
        assert steps["total"] == sum(v for k, v in steps.items() if k != "total")
        rates = result.steps_per_second
        assert rates["total"] == pytest.approx(steps["total"] / result.times["total"])
        assert rates["refinement"] is None and all(rates[k] > 0 for k in ("sampling", "evaluation", "test"))
    # pendulum's episodes never end early: every count is episodes x 200
    steps = runs["pendulum"][0].env_steps
    assert steps["evaluation"] == 3 * 2 * 3 * 200 and steps["reselection"] == 3 * 3 * 200
    assert steps["test"] == 2 * 4 * 200


@pytest.mark.parametrize("sampler", [EpsOptions(n_samples=500), BBOptions(n_samples=500)])
def test_eps_and_bb_step_the_env_for_the_oracles_episodes(oracles, sampler):
    # BB draws its points uniformly, but its box comes from the oracle's own episodes
    result = distill(oracles["pendulum"], "pendulum", **{**TINY, "sampler": sampler, "final_episodes": 0,
                                                           "evaluate_oracle": False})
    assert result.env_steps["sampling"] == 501 and result.env_steps["reselection"] == 0
    assert result.env_steps["evaluation"] == 2 * 3 * 200 and result.env_steps["test"] == 4 * 200
    assert result.steps_per_second["reselection"] is None


def test_summary_log_line_and_logger_carry_fidelity_and_env_steps(oracles, tmp_path, caplog):
    class Recorder:
        def __init__(self):
            self.scalars = {}

        def log_scalar(self, name, value, step=None):
            self.scalars[name] = value

    rec = Recorder()
    with caplog.at_level(logging.INFO, logger="torchrl_trees.distillation"):
        result = distill(oracles["mountaincar"], "mountaincar", logger_=rec, **TINY)
    summary = json.loads(result.save_summary(tmp_path).read_text())
    assert summary["fidelity"] == result.fidelity and summary["env_steps"] == result.env_steps
    assert summary["steps_per_second"]["total"] == pytest.approx(result.steps_per_second["total"])
    assert set(summary["wall_time"]) == {"fitting", "evaluation", "labelling", "total"}  # unchanged
    assert rec.scalars["fidelity/accuracy"] == result.fidelity["accuracy"]
    assert rec.scalars["env_steps/total"] == result.env_steps["total"]
    assert rec.scalars["steps_per_second/total"] == pytest.approx(result.steps_per_second["total"])
    assert f"fidelity accuracy {result.fidelity['accuracy']:.3f}" in caplog.text
    assert f"{result.env_steps['total']} env steps" in caplog.text
    line = one_line(summary)
    assert f"fidelity accuracy {result.fidelity['accuracy']:.3f} on {result.fidelity['states']:,} states" in line
    assert f"{result.env_steps['total']:,} env steps" in line and "steps/s)" in line


def test_a_refined_run_records_both_trees_fidelity_and_each_generations(oracles):
    refine = RefineOptions(generations=2, population=4, episodes=2, final_episodes=2)
    result, calls = spied(oracles, "mountaincar", refine=refine, depth=1)
    assert result.refinement is not None
    _, n = visited(result.tree, "mountaincar")
    assert result.fidelity["states"] == n
    # the selected tree's fidelity is on its own test episodes: the second test-seed rollout
    test_calls = [r for seed, r in calls if seed == derive_seed(SEED, "test")]
    assert len(test_calls) == 3  # refined tree, selected tree, oracle
    assert result.unrefined_fidelity["states"] == int(test_calls[1].lengths.sum())
    summary = result.summary()
    assert summary["unrefined_fidelity"] == result.unrefined_fidelity
    assert summary["env_steps"]["refinement"] == result.refinement.env_steps > 0
    assert all(0 <= h["fidelity"]["accuracy"] <= 1 for h in summary["refine"]["history"])


def test_iter_warns_once_and_records_fewer_added_samples_when_episodes_are_short(oracles, caplog):
    # MountainCar: a good tree reaches the goal in fewer than 175 steps, so 2 evaluation episodes
    # visit fewer than n_samp = 350 states (the config check allows up to 2 x 200)
    sampler = IterOptions(n_base=1000, n_samp=350, iterations=3)
    with caplog.at_level(logging.WARNING, logger="torchrl_trees.collectors.iterative"):
        result = distill(oracles["mountaincar"], "mountaincar", **{**TINY, "sampler": sampler, "eval_episodes": 2})
    added = [h.samples_added for h in result.history]
    sizes = [h.dataset_size for h in result.history]
    assert added[:-1] == [b - a for a, b in itertools.pairwise(sizes)] and added[-1] == 0
    assert result.dataset.numel() == 1000 + sum(added)
    short = [a for a in added[:-1] if a < 350]
    if not short:  # the trees follow this CPU's float kernels; tests/collectors checks the cap on any CPU
        pytest.skip("this CPU's trees took long episodes: no cap to see in a whole run")
    warnings = [r for r in caplog.records if "fewer than n_samp=350" in r.getMessage()]
    assert len(warnings) == 1 and "eval_episodes" in warnings[0].getMessage()
    assert f"adds {short[0]} samples, not 350" in warnings[0].getMessage()
