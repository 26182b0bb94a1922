"""Return-driven refinement with CMA-ES, on tiny hand-made trees and a few generations."""

import re

import numpy as np
import pytest
import torch

import torchrl_trees.refine as refine_module
from torchrl_trees.distillation import derive_seed
from torchrl_trees.envs import make_env
from torchrl_trees.modules import ObliqueTree, TreePolicy
from torchrl_trees.refine import TreeCodec, refine
from torchrl_trees.rollout import evaluate

TINY = dict(generations=3, population=6, episodes=3, final_episodes=4, progress=False)


def pendulum_tree():
    """Depth 2, node 2 a pass-through (its two leaves carry one value)."""
    weight = torch.tensor([[0.0, 1.0, 0.2], [-1.0, 0.0, -0.1], [0.0, 0.0, 0.0]])
    threshold = torch.tensor([0.0, -0.3, 0.0])
    leaves = torch.tensor([[-1.0], [1.0], [1.5], [1.5]])
    return ObliqueTree(weight, threshold, leaves, kind="regression",
                       feature_names=["cos_theta", "sin_theta", "theta_dot"], action_names=["torque"])


def mountaincar_tree(threshold=0.0):
    """Depth 1, axis-parallel: accelerate right iff velocity > threshold."""
    return ObliqueTree(torch.tensor([[0.0, 1.0]]), torch.tensor([threshold]),
                       torch.tensor([[0.9, 0.1, 0.0], [0.0, 0.2, 0.8]]),
                       feature_names=["position", "velocity"],
                       action_names=["accelerate left", "do nothing", "accelerate right"])


def mean_return(tree, env, episodes, seed):
    result = evaluate(TreePolicy(tree, make_env(env).action_spec), env, episodes=episodes, seed=seed,
                      record_observations=False, progress=False)
    return float(result.returns.double().mean())


@pytest.fixture(scope="module")
def pendulum_result():
    return refine(pendulum_tree(), "pendulum", seed=0, **TINY)


def test_refined_tree_is_at_least_as_good_as_the_start_on_the_refinement_episodes(pendulum_result):
    seed = derive_seed(0, "refine", "final")
    start = mean_return(pendulum_tree(), "pendulum", TINY["final_episodes"], seed)
    refined = mean_return(pendulum_result.tree, "pendulum", TINY["final_episodes"], seed)
    assert pendulum_result.start_return == pytest.approx(start)
    assert pendulum_result.refined_return == pytest.approx(refined)
    assert refined >= start


def test_refinement_fixes_a_badly_placed_hyperplane():
    # CartPole: "push right iff angle > 0.15" falls within ~10 steps; pushing towards the side the
    # pole leans to (tilting the rule towards angular velocity) balances it.
    bad = ObliqueTree(torch.tensor([[0.0, 0.0, 1.0, 0.0]]), torch.tensor([0.15]), torch.eye(2))
    result = refine(bad, "cartpole", generations=6, population=8, episodes=4, final_episodes=8,
                    keep_sparsity=False, seed=1, progress=False)
    assert result.start_return < 15
    assert result.refined_return > 3 * result.start_return


def test_test_episode_seeds_never_take_part_in_refinement(monkeypatch):
    calls = []

    def spy(policy, env_name, **kwargs):
        calls.append((kwargs["seed"], kwargs["episodes"], policy.tree.ensemble_shape))
        return evaluate(policy, env_name, **kwargs)

    monkeypatch.setattr(refine_module, "evaluate", spy)
    refine(pendulum_tree(), "pendulum", seed=5, **TINY)
    seeds = [c[0] for c in calls]
    for forbidden in (derive_seed(5, "test"), *(derive_seed(5, "select", i) for i in range(20)),
                      derive_seed(5, "final")):
        assert forbidden not in seeds
    # one rollout for the units, one per generation (the whole population in it), one final
    assert len(calls) == 1 + TINY["generations"] + 1
    generation_calls = calls[1:-1]
    assert len(set(seeds)) == len(seeds)  # a fresh episode set per generation
    for _, episodes, shape in generation_calls:
        assert episodes == TINY["episodes"] and shape[0] >= TINY["population"] + 2
    assert calls[-1][1] == TINY["final_episodes"]


def rules_as_function(text, names):
    """Execute the printed rules themselves as Python (leaf annotations stripped)."""
    body = re.sub(r"action = (\d+) \(.*\)$", r"action = \1", text, flags=re.M)
    body = re.sub(r"  # .*$", "", body, flags=re.M)
    src = f"def f({', '.join(names)}):\n" + "\n".join("    " + ln for ln in body.splitlines())
    scope = {}
    exec(src + "\n    return action", scope)
    return scope["f"]


def far_from_hyperplanes(tree, x):
    margin = (x.double() @ tree.weight.double().T - tree.threshold.double()).abs()
    real = (tree.weight != 0).any(-1)
    return (margin[:, real] > 1e-4).all(-1)


@pytest.mark.parametrize("env", ["pendulum", "mountaincar"])
def test_refined_tree_is_a_hard_tree_whose_printed_rules_give_its_actions(env, pendulum_result):
    start = pendulum_tree() if env == "pendulum" else mountaincar_tree()
    result = pendulum_result if env == "pendulum" else refine(
        start, env, seed=0, keep_sparsity=False, **dict(TINY, generations=4, population=8))
    tree = result.tree
    assert isinstance(tree, ObliqueTree) and tree.ensemble_shape == () and tree.depth == start.depth
    assert tree.kind == start.kind and tree.feature_names == start.feature_names
    assert result.improved, "too few generations to test the refined tree"
    g = torch.Generator().manual_seed(0)
    scale = torch.tensor([1.0, 1.0, 8.0]) if env == "pendulum" else torch.tensor([0.6, 0.07])
    x = torch.randn(2000, tree.n_features, generator=g) * scale
    x = x[far_from_hyperplanes(tree, x)]
    f = rules_as_function(tree.to_text(precision=12), tree.feature_names)
    got = [f(*row) for row in x.tolist()]
    expected = tree.predict_action(x)
    if tree.kind == "classification":
        assert got == expected.tolist()
    else:
        torch.testing.assert_close(torch.tensor(got, dtype=torch.float64).reshape(-1),
                                   expected.double().reshape(-1), rtol=1e-9, atol=1e-9)
        low, high = make_env(env).action_spec.space.low, make_env(env).action_spec.space.high
        assert bool((tree.leaf_value >= low).all() and (tree.leaf_value <= high).all())


def test_pass_through_nodes_stay_pass_through(pendulum_result):
    start, tree = pendulum_tree(), pendulum_result.tree
    assert pendulum_result.improved, "too few generations to test the refined tree"
    assert torch.equal(tree.weight[2], torch.zeros(3)) and float(tree.threshold[2]) == 0.0
    assert bool((tree.weight[:2] != 0).any(-1).all())  # the real splits are still real
    assert torch.equal(tree.leaf_value[2], tree.leaf_value[3])  # one value under the pass-through
    assert tree.n_parameters() == start.n_parameters()


def test_axis_parallel_trees_stay_axis_parallel():
    result = refine(mountaincar_tree(0.01), "mountaincar", seed=0, **dict(TINY, generations=4, population=8))
    assert result.improved, "too few generations to test the refined tree"
    assert torch.equal(result.tree.weight != 0, mountaincar_tree().weight != 0)


def test_same_seed_same_tree_and_history(pendulum_result):
    again = refine(pendulum_tree(), "pendulum", seed=0, **TINY)
    for name in ("weight", "threshold", "leaf_value"):
        assert torch.equal(getattr(again.tree, name), getattr(pendulum_result.tree, name))
    def trace(result):
        return [(h.best_return, h.mean_return, h.incumbent_return, h.sigma) for h in result.history]

    assert trace(again) == trace(pendulum_result)


def test_codec_units_do_not_depend_on_the_features_scales():
    # Rescaling feature j by c_j (with w_j / c_j, and visited-state statistics scaled alike) is the
    # same problem: the normalised parameter vector must be the same.
    tree = pendulum_tree()
    c = torch.tensor([2.0, 0.5, 10.0])
    mean, std = torch.tensor([0.1, -0.2, 0.3]), torch.tensor([0.7, 0.6, 3.0])
    low, high = torch.tensor([-2.0]), torch.tensor([2.0])
    scaled = ObliqueTree(tree.weight / c, tree.threshold, tree.leaf_value, kind="regression")
    a = TreeCodec(tree, mean, std, low, high)
    b = TreeCodec(scaled, mean * c, std * c, low, high)
    np.testing.assert_allclose(a.x0, b.x0, rtol=1e-6, atol=1e-7)
    # one unit of a threshold parameter shifts the hyperplane by one std along its unit normal
    x = a.x0.copy()
    x[a.n_weights] += 1.0  # the root's threshold
    moved = a.decode_one(x)
    norm = float((tree.weight[0].double() * std.double()).norm())
    assert float(moved.threshold[0] - tree.threshold[0]) == pytest.approx(norm, rel=1e-6)
    assert torch.equal(moved.leaf_value, tree.leaf_value)


def test_codec_classification_leaves_act_by_argmax_and_keep_unchanged_scores():
    tree = mountaincar_tree()
    codec = TreeCodec(tree, torch.zeros(2), torch.ones(2), margin=0.5)
    assert torch.equal(codec.decode_one(codec.x0).leaf_value, tree.leaf_value)
    x = codec.x0.copy()
    leaves = x[codec.dim - 6:].reshape(2, 3)  # the last 6: 2 leaves x 3 scores
    leaves[1] = [0.0, 0.6, 0.5]  # leaf 1 now prefers "do nothing"
    x[codec.dim - 6:] = leaves.reshape(-1)
    moved = codec.decode_one(x)
    assert torch.equal(moved.leaf_value[0], tree.leaf_value[0])
    assert moved.leaf_value[1].tolist() == [0.0, 1.0, 0.0]
    assert codec.decode(np.stack([codec.x0, x])).predict_action(torch.tensor([[[0.0, 1.0]]] * 2)).tolist() == [[2], [1]]


def test_a_logger_gets_scalars_per_generation():
    class Recorder:
        def __init__(self):
            self.scalars = []

        def log_scalar(self, name, value, step=None):
            self.scalars.append((name, step))

    rec = Recorder()
    refine(pendulum_tree(), "pendulum", seed=0, logger_=rec, **dict(TINY, generations=2))
    names = {n for n, _ in rec.scalars}
    assert {"refine/best_return", "refine/incumbent_return", "refine/sigma", "refine/refined_return"} <= names
    assert sorted(s for n, s in rec.scalars if n == "refine/incumbent_return") == [0, 1]


def test_an_env_step_budget_is_a_hard_cap_final_reselection_included(monkeypatch):
    budget, population, episodes, final_episodes = 20_000, 6, 3, 2
    counted = []

    def counting(*args, **kwargs):  # an independent count: the episode lengths every rollout returned
        result = evaluate(*args, **kwargs)
        counted.append(int(result.lengths.sum()))
        return result

    monkeypatch.setattr(refine_module, "evaluate", counting)
    result = refine(pendulum_tree(), "pendulum", generations=None, max_env_steps=budget,
                    population=population, episodes=episodes, final_episodes=final_episodes, progress=False)
    assert sum(counted) == result.env_steps <= budget
    # Pendulum's episodes all last 200 steps: it stopped only when the next generation (at most
    # pop + 3 candidates) and a final of at most 4 + 3 candidates could have run past the cap
    steps = [h.env_steps for h in result.history]
    assert len(steps) >= 2
    assert steps[-1] + (population + 3) * episodes * 200 + (4 + 3) * final_episodes * 200 > budget
    final = result.env_steps - steps[-1]  # the final re-selection: 2 episodes of 200 steps per finalist
    assert final > 0 and final % 400 == 0


def test_an_env_step_budget_too_small_for_one_generation_is_refused():
    floor = refine_module.RefineOptions(population=6, episodes=3, final_episodes=2).env_step_floor(200, 11)
    assert floor == 200 * (3 + 8 * 3 + 3 * 2)
    with pytest.raises(ValueError, match="cannot pay for one generation"):
        refine(pendulum_tree(), "pendulum", generations=None, max_env_steps=floor - 1, population=6,
               episodes=3, final_episodes=2, progress=False)


@pytest.mark.parametrize("bad, match", [
    (dict(tree=ObliqueTree.stack([pendulum_tree(), pendulum_tree()])), "single tree"),
    (dict(env="cartpole"), "features"),
    (dict(generations=None), "budget"),
    (dict(sigma=0.0), "sigma"),
    (dict(episodes=0), "episodes"),
    (dict(population=1), "population"),
    (dict(tree=ObliqueTree(torch.zeros(1, 3), torch.zeros(1), torch.ones(2, 1), kind="regression")),
     "free parameter"),  # a constant tree: one leaf value is all there is
])
def test_bad_input_is_refused_before_work(bad, match):
    kwargs = {"tree": pendulum_tree(), "env": "pendulum", "progress": False, **bad}
    with pytest.raises(ValueError, match=match):
        refine(kwargs.pop("tree"), kwargs.pop("env"), **kwargs)


@pytest.mark.parametrize("bad, match", [
    (dict(generations=None), "budget"),
    (dict(generations=0), "generations must be an integer >= 1"),
    (dict(generations=2.5), "generations must be an integer"),
    (dict(max_seconds=0), "max_seconds must be a positive number"),
    (dict(sigma=float("nan")), "sigma must be a finite number"),
    (dict(final_episodes=0), "final_episodes"),
    (dict(margin=-1.0), "margin must be a positive number"),
    (dict(keep_sparsity=1), "keep_sparsity must be true or false"),
    (dict(restarts="yes"), "restarts must be true or false"),
])
def test_options_are_checked_where_they_are_made(bad, match):
    with pytest.raises(ValueError, match=match):
        refine_module.RefineOptions(**bad)
    with pytest.raises(ValueError, match=match):  # refine() checks its keywords the same way
        refine(pendulum_tree(), "pendulum", progress=False, **bad)


def test_options_from_a_mapping_refuse_unknown_keys():
    options = refine_module.refine_options({"generations": 5, "sigma": 0.5})
    assert options == refine_module.RefineOptions(generations=5, sigma=0.5)
    with pytest.raises(ValueError, match=r"unknown refine option.*sigmaa.*its options are: generations"):
        refine_module.refine_options({"sigmaa": 0.5})


def test_free_parameters_counts_what_the_search_tunes():
    # pendulum_tree: 2 real splits x 3 weights + 2 thresholds + 3 reachable leaves
    assert refine_module.free_parameters(pendulum_tree()) == 2 * 3 + 2 + 3
    # axis-parallel mountaincar: only the threshold moves (one weight would only rescale) + 2 x 3 scores
    assert refine_module.free_parameters(mountaincar_tree()) == 1 + 2 * 3
    assert refine_module.free_parameters(mountaincar_tree(), keep_sparsity=False) == 2 + 1 + 2 * 3


def test_a_time_cap_holds_final_reselection_included_on_a_fake_clock(monkeypatch):
    # Pendulum's episodes all last 200 steps; every env step costs DT seconds of a fake clock (a slow
    # simulator): a generation costs (population + 2 or 3) x 3 episodes x 200 steps, the final
    # re-selection 4 episodes x 200 steps per candidate. The cap used to be checked only before a
    # generation, so the last one and the final re-selection ran past it.
    DT, cap, population, episodes, final_episodes = 1e-3, 30.0, 6, 3, 4
    clock = [0.0]

    def slow(*args, **kwargs):
        result = evaluate(*args, **kwargs)
        clock[0] += DT * int(result.lengths.sum())
        return result

    monkeypatch.setattr(refine_module, "evaluate", slow)
    monkeypatch.setattr(refine_module, "perf_counter", lambda: clock[0])
    result = refine(pendulum_tree(), "pendulum", generations=None, max_seconds=cap, population=population,
                    episodes=episodes, final_episodes=final_episodes, progress=False)
    assert result.wall_time == pytest.approx(DT * result.env_steps)  # the fake clock is what it measured
    assert len(result.history) >= 3 and result.wall_time <= cap
    # and it did not stop much earlier: another generation (at most pop + 3 candidates) and one more
    # final candidate than it ran would not have fitted
    generation, candidate = DT * (population + 3) * episodes * 200, DT * final_episodes * 200
    assert result.wall_time + generation + candidate > cap


def test_an_oracle_adds_each_generations_fidelity_and_changes_nothing_else(pendulum_result, monkeypatch):
    from tensordict import TensorDict

    oracle = TreePolicy(pendulum_tree(), "pendulum")  # any policy: here the start tree itself
    calls = []

    def spy(policy, env_name, **kwargs):
        result = evaluate(policy, env_name, **kwargs)
        calls.append((policy.tree, result))
        return result

    monkeypatch.setattr(refine_module, "evaluate", spy)
    result = refine(pendulum_tree(), "pendulum", seed=0, oracle=oracle, **TINY)
    for name in ("weight", "threshold", "leaf_value"):
        assert torch.equal(getattr(result.tree, name), getattr(pendulum_result.tree, name))
    assert [(h.best_return, h.sigma) for h in result.history] == [(h.best_return, h.sigma)
                                                                   for h in pendulum_result.history]
    assert all(h.fidelity is None for h in pendulum_result.history)
    for record, (trees, run) in zip(result.history, calls[1:-1], strict=True):
        best = int(run.returns.double().mean(-1)[: TINY["population"]].argmax())
        obs = run.member_observations(best)
        mine = trees[best].predict_action(obs).detach().double().clamp(-2, 2).numpy()
        with torch.no_grad():
            theirs = oracle(TensorDict(observation=obs, batch_size=obs.shape[:1]))["action"].double().numpy()
        r2 = 1 - ((mine - theirs) ** 2).sum() / ((theirs - theirs.mean(0)) ** 2).sum()
        assert record.fidelity["states"] == obs.shape[0]
        assert record.fidelity["r2"] == pytest.approx(r2, rel=1e-6)
        assert record.fidelity["mean_abs_action_error"] == pytest.approx(np.abs(mine - theirs).mean(), rel=1e-6)
