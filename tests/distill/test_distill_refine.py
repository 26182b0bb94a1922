"""distill(..., refine=RefineOptions(...)): the selected tree refined for return before the test, and
experiment=shallowest, the protocol that runs it."""

import json
import logging
import os
import subprocess
import sys
from dataclasses import asdict
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir

import torchrl_trees.distillation as distillation
import torchrl_trees.refine as refine_module
from torchrl_trees.collectors import IterOptions
from torchrl_trees.distillation import RefineOptions, derive_seed, distill
from torchrl_trees.envs import make_env
from torchrl_trees.experiment import CONF_DIR, distill_kwargs
from torchrl_trees.modules import ObliqueTree, TreePolicy
from torchrl_trees.oracles import load_oracle
from torchrl_trees.report.grid import Grid
from torchrl_trees.report.summaries import load_sweep
from torchrl_trees.report.tables import table2
from torchrl_trees.rollout import evaluate

ROOT = Path(__file__).resolve().parents[2]
CONF = CONF_DIR
SEED = 3
QUICK = dict(depth=1, n_trees=2, sampler=IterOptions(n_base=1000, n_samp=200, iterations=1), eval_episodes=3,
             test_episodes=5, final_episodes=3, evaluate_oracle=False, seed=SEED, progress=False)
REFINE = RefineOptions(generations=3, population=6, episodes=3, final_episodes=4)


@pytest.fixture(scope="module")
def oracle():
    return load_oracle("mountaincar")


@pytest.fixture(scope="module")
def runs(oracle):
    """The same tiny MountainCar run with and without refinement, every evaluate call recorded."""
    calls = []

    def spy(module):
        def evaluate_spy(policy, env, **kwargs):
            calls.append((module, kwargs["seed"], kwargs["episodes"], policy))
            return evaluate(policy, env, **kwargs)
        return evaluate_spy

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(distillation, "evaluate", spy("distill"))
        mp.setattr(refine_module, "evaluate", spy("refine"))
        refined = distill(oracle, "mountaincar", refine=REFINE, **QUICK)
    plain = distill(oracle, "mountaincar", **QUICK)
    return refined, plain, calls


def mean_return(tree, env, episodes, seed):
    result = evaluate(TreePolicy(tree, make_env(env).action_spec), env, episodes=episodes, seed=seed,
                      record_observations=False, progress=False)
    return float(result.returns.double().mean())


def test_refinement_never_sees_the_test_or_selection_episodes(runs):
    _, _, calls = runs
    refine_seeds = {seed for module, seed, _, _ in calls if module == "refine"}
    # one rollout for the units, one per generation, one final re-selection
    assert len([c for c in calls if c[0] == "refine"]) == 1 + REFINE.generations + 1
    forbidden = {derive_seed(SEED, "test"), derive_seed(SEED, "final"),
                 *(derive_seed(SEED, "select", i) for i in range(QUICK["sampler"].iterations + 1))}
    assert refine_seeds and not refine_seeds & forbidden
    # and the test episodes measure two trees, the refined and the selected one, nothing else
    test_calls = [c for c in calls if c[1] == derive_seed(SEED, "test")]
    assert [c[0] for c in test_calls] == ["distill", "distill"]
    assert all(c[2] == QUICK["test_episodes"] for c in test_calls)


def test_refinement_leaves_distillation_itself_unchanged(runs):
    refined, plain, _ = runs
    # selection and refinement are separate seed streams: the run without refinement selects the same
    # tree, and its test return is the refined run's unrefined one, on the same test episodes
    assert [h.candidate_returns for h in refined.history] == [h.candidate_returns for h in plain.history]
    assert torch.equal(refined.unrefined_test_returns, plain.test_returns)
    assert refined.unrefined_selection_return == plain.selection_return
    assert refined.summary()["unrefined_test_return"] == pytest.approx(plain.test_return)


def test_the_test_measures_the_refined_tree(runs):
    refined, _, _ = runs
    test = mean_return(refined.tree, "mountaincar", QUICK["test_episodes"], derive_seed(SEED, "test"))
    assert refined.test_return == pytest.approx(test)
    # the returned tree is refine's pick, selected on refine's final episodes
    final = mean_return(refined.tree, "mountaincar", REFINE.final_episodes, derive_seed(SEED, "refine", "final"))
    assert refined.selection_return == pytest.approx(final) == pytest.approx(refined.refinement.refined_return)
    assert refined.refinement.refined_return >= refined.refinement.start_return
    assert refined.tree.depth == 1 and refined.tree.ensemble_shape == ()


def test_summary_records_the_refinement_as_strict_json(runs, tmp_path):
    refined, plain, _ = runs
    path = refined.save(tmp_path)["summary"]
    summary = json.loads(path.read_text())  # written with allow_nan=False
    assert summary["refine"]["generations"] == REFINE.generations
    assert summary["refine"]["config"]["episodes"] == REFINE.episodes
    assert summary["refine"]["refined_return"] == summary["selection_return"]
    assert summary["unrefined_test_return"] == pytest.approx(plain.test_return)
    assert summary["config"]["refine"]["generations"] == REFINE.generations
    wall = summary["wall_time"]
    assert wall["refinement"] > 0 and wall["total"] >= wall["refinement"] + wall["fitting"]
    # a run without refinement keeps the paper's summary: no refine fields, config refine null
    plain_summary = plain.summary()
    assert plain_summary["config"]["refine"] is None
    assert not {"refine", "unrefined_test_return"} & set(plain_summary)
    assert "refinement" not in plain_summary["wall_time"]


def test_a_refined_run_is_a_method_of_its_own_in_the_report(runs, tmp_path):
    refined, plain, _ = runs
    refined.save_summary(tmp_path / "refined")
    plain.save_summary(tmp_path / "plain")
    sweep = load_sweep(tmp_path)
    assert not sweep.problems  # the same (env, depth, seed) twice, but two methods: no duplicate
    assert sorted(r.method for r in sweep.runs) == ["ITER+OPCT", "ITER+OPCT+R"]
    grid = Grid(sweep.runs)
    assert grid.methods == [("iter", "opct"), ("iter", "opct+r")]
    cell = grid.cell("mountaincar", ("iter", "opct+r"), 1)
    assert cell.values == (pytest.approx(refined.test_return),)
    # Table 2 puts the paper's number beside the paper's methods only (it has no refinement)
    header = table2(grid, "solved").splitlines()[0]
    assert "ITER+OPCT (paper)" in header and "ITER+OPCT+R" in header and "ITER+OPCT+R (paper)" not in header


def test_a_tree_too_small_to_refine_is_tested_as_selected(caplog):
    constant = ObliqueTree(torch.zeros(1, 3), torch.zeros(1), torch.ones(2, 1), kind="regression")
    times = {}
    with caplog.at_level(logging.WARNING, logger="torchrl_trees.distillation"):
        args = distillation.DistillArguments("pendulum", refine=REFINE, progress=False)
        out = distillation._refine_selected(constant, args, times=times)
    assert out is None and times == {"refinement": 0.0}
    assert "too few to refine" in caplog.text


@pytest.mark.parametrize(("refine", "match"), [
    ({"generation": 3}, r"unknown refine option.*generations"),
    ({"sigma": -1.0}, "sigma must be a positive number"),
    ({"generations": None}, "budget"),
    ("cma", "refine must be RefineOptions"),
])
def test_bad_refine_options_are_refused_before_work(oracle, refine, match, monkeypatch):
    def no_work(*args, **kwargs):
        raise AssertionError("work started before the options were checked")

    monkeypatch.setattr(distillation, "evaluate", no_work)
    monkeypatch.setattr(distillation, "make_dataset_buffer", no_work)
    with pytest.raises((ValueError, TypeError), match=match):
        distill(oracle, "mountaincar", refine=refine, **QUICK)


def test_experiment_shallowest_refines_and_paper_does_not():
    with initialize_config_dir(str(CONF), version_base=None):
        shallowest = distill_kwargs(compose("config", overrides=["experiment=shallowest"]))
        paper = distill_kwargs(compose("config", overrides=["experiment=paper"]))
        default = distill_kwargs(compose("config"))
        tuned = distill_kwargs(compose("config", overrides=["experiment=shallowest", "refine.generations=7"]))
        with pytest.raises(ValueError, match="unknown refine option"):
            distill_kwargs(compose("config", overrides=["experiment=shallowest", "+refine.generation=7"]))
    assert isinstance(shallowest["refine"], RefineOptions)
    assert paper["refine"] is None and default["refine"] is None
    assert tuned["refine"].generations == 7
    # shallowest is the default ITER protocol plus refinement
    assert {k: v for k, v in shallowest.items() if k != "refine"} == {k: v for k, v in default.items() if k != "refine"}


def test_experiment_shallowest_runs_through_examples_iter(tmp_path):
    run_dir = tmp_path / "run"
    tiny = ["env=mountaincar", "depth=1", "sampler.n_base=1000", "sampler.n_samp=100", "sampler.iterations=1",
            "tree.n_trees=2", "eval_episodes=2", "test_episodes=3", "final_episodes=2", "evaluate_oracle=false",
            "progress=false", "logger=none", "refine.generations=2", "refine.population=4", "refine.episodes=2",
            "refine.final_episodes=2"]
    env = dict(os.environ, PYTHONWARNINGS="ignore", OMP_NUM_THREADS="1")
    proc = subprocess.run([sys.executable, str(ROOT / "examples" / "iter.py"), "experiment=shallowest", *tiny,
                           f"hydra.run.dir={run_dir}"], cwd=tmp_path, env=env, capture_output=True, text=True,
                          timeout=600)
    assert proc.returncode == 0, proc.stderr
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["refine"]["generations"] == 2 and summary["config"]["refine"]["population"] == 4
    assert summary["unrefined_test_return"] is not None
    tree = ObliqueTree.load(run_dir / "tree.pt")
    assert mean_return(tree, "mountaincar", 3, derive_seed(0, "test")) == pytest.approx(summary["test_return_mean"])


@pytest.mark.parametrize("kind", ["opct", "cart"])
def test_refinement_keeps_the_fitters_family_not_the_trees_look(oracle, monkeypatch, kind):
    # An OPCT depth-1 tree can come out axis-parallel (`velocity <= t`); refine's own guess from the
    # weights would freeze its direction. distill knows the fitter: OPCT splits may tilt, CART stay.
    axis_parallel = ObliqueTree(torch.tensor([[0.0, 1.0]]), torch.tensor([0.0]),
                                torch.tensor([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]))
    monkeypatch.setattr(distillation, "_fit", lambda *a, n_trees, **k: ObliqueTree.stack([axis_parallel] * n_trees))
    seen = {}

    def refine_spy(tree, args, options, oracle=None):
        seen.update(asdict(options))
        return refine_module._refine(tree, args, options, oracle=oracle)

    monkeypatch.setattr(distillation, "_refine", refine_spy)
    result = distill(oracle, "mountaincar", tree=kind, refine=RefineOptions(generations=4, population=8,
                     episodes=5, final_episodes=5, sigma=0.5), **QUICK)
    assert seen["keep_sparsity"] is (kind == "cart")
    # what that means for the search: the split's direction is free for OPCT (2 weights + threshold +
    # 2 x 3 leaf scores), only its threshold for CART (threshold + leaf scores)
    assert refine_module.free_parameters(axis_parallel, keep_sparsity=seen["keep_sparsity"]) == \
        (9 if kind == "opct" else 7)
    if kind == "cart":
        assert int((result.tree.weight != 0).sum()) == 1
