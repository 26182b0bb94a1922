"""fit_opct against independent references: sklearn CART, a slow numpy transcription of spyct's
one-node splitter, brute-force leaf statistics, and the batched-vs-one-at-a-time contract."""

import functools
import math

import numpy as np
import pytest
import torch
from sklearn.tree import DecisionTreeClassifier

from torchrl_trees.fitting import OPCT_DEFAULTS, _kernel, fit_opct, tree_seeds
from torchrl_trees.fitting.opct import SCORE_PATIENCE
from torchrl_trees.fitting.seeds import standard_normal
from torchrl_trees.modules import ObliqueTree

BACKENDS = [
    "torch",
    pytest.param("c", marks=pytest.mark.skipif(_kernel.load() is None, reason="no C compiler")),
]


@pytest.fixture(params=BACKENDS)
def fit(request):
    """fit_opct with each backend: the pure-torch path and the compiled node optimiser."""
    return functools.partial(fit_opct, backend=request.param)


def accuracy(tree: ObliqueTree, x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    t = tree.ensemble_shape[0]
    return (tree(x.expand(t, *x.shape)).argmax(-1) == y).double().mean(-1)


def oblique_data(n=1500, d=6, seed=0, margin=0.1):
    """Labels from a random hyperplane; samples within ``margin`` of it are dropped (separable)."""
    g = torch.Generator().manual_seed(seed)
    x = torch.randn(3 * n, d, generator=g)
    w = torch.randn(d, generator=g)
    w = w / w.norm()
    x = x[(x @ w - 0.2).abs() > margin][:n]
    return x, (x @ w > 0.2).long()


def xor_blobs(seed=0):
    """Four Gaussian blobs in XOR layout (unequal sizes): one hyperplane cannot, two levels can."""
    g = torch.Generator().manual_seed(seed)
    centres = torch.tensor([[1.0, 1.0], [-1.0, -1.0], [1.0, -1.0], [-1.0, 1.0]])
    sizes, labels = [300, 300, 300, 200], [0, 0, 1, 1]
    x = torch.cat([c + 0.25 * torch.randn(n, 2, generator=g) for c, n in zip(centres, sizes, strict=True)])
    y = torch.cat([torch.full((n,), lab) for n, lab in zip(sizes, labels, strict=True)])
    return x, y


# ---------------------------------------------------------------------------------- quality
def test_depth1_opct_separates_an_oblique_hyperplane_where_cart_cannot(fit):
    x, y = oblique_data()
    tree = fit(x, y, depth=1, n_trees=3, seed=0)
    acc = accuracy(tree, x, y)
    assert (acc >= 0.99).all(), acc
    cart = DecisionTreeClassifier(max_depth=1, random_state=0).fit(x.numpy(), y.numpy())
    assert cart.score(x.numpy(), y.numpy()) < 0.85
    assert cart.score(x.numpy(), y.numpy()) < acc.min() - 0.1


def test_xor_like_data_needs_depth_two(fit):
    x, y = xor_blobs()
    acc1 = accuracy(fit(x, y, depth=1, n_trees=3, seed=0), x, y)
    acc2 = accuracy(fit(x, y, depth=2, n_trees=3, seed=0), x, y)
    assert (acc1 < 0.85).all(), acc1  # the best single hyperplane leaves a blob misclassified
    assert acc2.max() >= 0.98, acc2


def test_regression_leaves_fit_a_step_and_r2_is_high(fit):
    g = torch.Generator().manual_seed(3)
    x = torch.randn(1200, 3, generator=g)
    y = torch.where(x[:, 0] - 2 * x[:, 2] > 0.5, 1.5, -0.5)[:, None] + 0.05 * torch.randn(1200, 1, generator=g)
    tree = fit(x, y, depth=1, task="regression", seed=0)
    pred = tree(x[None])[0]
    r2 = 1 - ((pred - y) ** 2).sum() / ((y - y.mean()) ** 2).sum()
    assert tree.kind == "regression" and tree.leaf_value.shape == (1, 2, 1)
    assert r2 > 0.95


# ---------------------------------------------------------------------------------- contracts
def test_leaves_hold_the_mean_target_of_the_samples_the_tree_routes_there(fit):
    x, y = oblique_data(n=800, d=4, seed=1)
    y = (y + (x[:, 0] > 1).long()) % 3  # three classes
    tree = fit(x, y, depth=3, n_trees=2, seed=5)
    leaves = tree.leaf_index(x.expand(2, *x.shape)).numpy()
    for t in range(2):
        for leaf in np.unique(leaves[t]):
            freq = np.bincount(y.numpy()[leaves[t] == leaf], minlength=3) / (leaves[t] == leaf).sum()
            np.testing.assert_allclose(tree.leaf_value[t, leaf].numpy(), freq, rtol=1e-5, atol=1e-6)


def test_pass_through_nodes_have_pass_through_subtrees_with_one_leaf_value(fit):
    x, y = oblique_data(n=600, d=3, seed=2)
    tree = fit(x, y, depth=6, n_trees=2, seed=0)
    w, t, v = tree.weight, tree.threshold, tree.leaf_value
    n_nodes = w.shape[1]
    for e in range(2):
        passes = [(w[e, i] == 0).all() and t[e, i] == 0 for i in range(n_nodes)]
        assert not all(passes)
        assert any(passes)  # pure nodes stop long before depth 6
        for i in range(n_nodes):
            if passes[i]:
                # every node below is a pass-through node; every leaf below has the same value
                stack, leaves = [i], []
                while stack:
                    j = stack.pop()
                    if j >= n_nodes:
                        leaves.append(j - n_nodes)
                        continue
                    assert passes[j]
                    stack += [2 * j + 1, 2 * j + 2]
                assert all(torch.equal(v[e, leaves[0]], v[e, leaf]) for leaf in leaves)


def test_same_seed_same_tensors_other_seed_other_tree(fit):
    x, y = oblique_data(n=500, d=4)
    a = fit(x, y, depth=3, n_trees=2, seed=11)
    b = fit(x, y, depth=3, n_trees=2, seed=11)
    c = fit(x, y, depth=3, n_trees=2, seed=12)
    for name in ("weight", "threshold", "leaf_value"):
        assert torch.equal(getattr(a, name), getattr(b, name))
    assert not torch.equal(a.weight, c.weight)
    assert not torch.equal(a.weight[0], a.weight[1])  # the trees differ by their initialisation


def test_batched_trees_equal_trees_fitted_one_at_a_time(fit):
    """All nodes of all trees share one batch; early stops must not leak between them."""
    g = torch.Generator().manual_seed(0)
    x = torch.randn(1500, 4, generator=g)
    y = ((x[:, 0] + 0.5 * x[:, 1] ** 2 - x[:, 2] * x[:, 3]) > 0.2).long()
    seeds = tree_seeds(7, 4)
    batched = fit(x, y, depth=4, n_trees=4, seed=7)
    for k in range(4):
        single = fit(x, y, depth=4, seed=[seeds[k]])
        assert single.ensemble_shape == (1,)
        for name in ("weight", "threshold", "leaf_value"):
            assert torch.equal(getattr(single, name)[0], getattr(batched, name)[k]), (k, name)


def test_score_tol_stops_a_node_whose_score_stalls(fit):
    """A score gain no node can reach stops every node after its first SCORE_PATIENCE steps: the
    tree of max_iter=SCORE_PATIENCE; score_tol=0 (the default) is spyct's rule alone."""
    x, y = oblique_data(n=600, d=3)
    stalled = fit(x, y, depth=3, n_trees=2, seed=0, score_tol=1e9)
    capped = fit(x, y, depth=3, n_trees=2, seed=0, max_iter=SCORE_PATIENCE)
    for name in ("weight", "threshold", "leaf_value"):
        assert torch.equal(getattr(stalled, name), getattr(capped, name)), name
    default, off = fit(x, y, depth=3, seed=0), fit(x, y, depth=3, seed=0, score_tol=0.0)
    assert torch.equal(default.weight, off.weight)
    with pytest.raises(ValueError, match="score_tol must be >= 0"):
        fit(x, y, depth=1, seed=0, score_tol=-1.0)


@pytest.mark.parametrize("task", ["classification", "regression"])
def test_split_subsample_learns_a_large_nodes_split_on_a_subset_of_its_rows(task, fit):
    """The root learns the split a tree fitted on just the drawn rows learns (the subsample drawn by
    the node's own stream, PCG64([tree seed, level, node])); a limit of at least N rows, or 0 (the
    default), is the full fit; deeper nodes and leaves still see every row."""
    g = torch.Generator().manual_seed(5)
    x = torch.randn(2000, 3, generator=g)
    z = x[:, 0] + x[:, 1] * x[:, 2]
    y = (z > 0).long() + (x[:, 2] > 1).long() if task == "classification" else torch.stack([z, x[:, 1]], 1)
    seed = tree_seeds(0, 1)[0]
    sub = fit(x, y, depth=1, task=task, seed=[seed], split_subsample=300)
    rows = np.sort(np.random.Generator(np.random.PCG64([seed, 0, 0])).choice(2000, 300, replace=False))
    alone = fit(x[rows], y[rows], depth=1, task=task, seed=[seed])
    assert torch.equal(sub.weight, alone.weight) and torch.equal(sub.threshold, alone.threshold)
    # the right leaf holds the mean target (class frequencies) of all the rows routed there
    right = x @ sub.weight[0, 0] > sub.threshold[0, 0]
    target = torch.eye(3)[y] if task == "classification" else y
    torch.testing.assert_close(sub.leaf_value[0, 1], target[right].mean(0))
    full = fit(x, y, depth=3, n_trees=2, task=task, seed=0)
    for limit in (0, 2000):
        same = fit(x, y, depth=3, n_trees=2, task=task, seed=0, split_subsample=limit)
        for name in ("weight", "threshold", "leaf_value"):
            assert torch.equal(getattr(same, name), getattr(full, name)), (limit, name)
    with pytest.raises(ValueError, match="split_subsample must be an integer >= 0"):
        fit(x, y, depth=1, task=task, seed=0, split_subsample=-5)


def test_max_iter_one_early_stop_and_hyperparameters_change_the_result(fit):
    x, y = oblique_data(n=400, d=3)
    base = fit(x, y, depth=2, seed=0)
    assert not torch.equal(base.weight, fit(x, y, depth=2, seed=0, max_iter=1).weight)
    assert not torch.equal(base.weight, fit(x, y, depth=2, seed=0, C=0.01).weight)
    # no decrease demanded: the depth-2 tree splits every impure node
    loose = fit(x, y, depth=2, seed=0, min_impurity_decrease=0.0)
    assert (loose.weight != 0).any(-1).sum() >= (base.weight != 0).any(-1).sum()


# ---------------------------------------------------------------------------------- spyct reference
def spyct_learn_split(x: np.ndarray, y: np.ndarray, init: np.ndarray, hp: dict, warm=None):
    """Slow float32 numpy transcription of spyct's ``GradSplitter.learn_split`` (one node).

    Returns the raw-space (weights [D], threshold) of spyct's split ``x·w > t`` and the Adam steps
    made. ``hp["score_tol"] > 0`` adds our stall rule (not spyct's): stop before a step once the
    score ``Σ_children n_c |mean_c|²`` has not exceeded ``(1 + score_tol)`` times its best for
    ``SCORE_PATIENCE`` iterations in a row. ``hp["direction_tol"] > 0`` adds our settled-direction
    rule: stop after a step once ``SCORE_PATIENCE`` steps in a row each turned ``[w, b]`` by less than
    it (``1 - cos``). ``warm = (w, t)``, a raw hyperplane ``x·w > t``, starts the node from it (in
    standardised units, L2-normalised) instead of spyct's median-centred draws.
    """
    f = np.float32
    eps, lr, b1, b2, reg, tol = (f(hp[k]) for k in ("eps", "lr", "adam_beta1", "adam_beta2", "C", "tol"))
    reg = f(1) / reg
    n, d = x.shape
    xa = np.hstack([x, np.ones((n, 1), f)]).astype(f)
    mean = xa.mean(0)
    std = xa.std(0)
    std[std < eps] = 1
    mean[-1] = 0
    xs = ((xa - mean) / std).astype(f)
    ym, ysd = y.mean(0), y.std(0)
    ysd[ysd < eps] = 1
    ys = ((y - ym) / ysd).astype(f)
    if warm is None:
        wb = init.astype(f).copy()
        wb[-1] = 0
        wb[-1] = -np.median(xs @ wb)
    else:
        w0, t0 = np.asarray(warm[0], np.float64), float(warm[1])
        wb = np.append(w0 * std[:-1].astype(np.float64), w0 @ mean[:-1].astype(np.float64) - t0).astype(f)
    wb /= np.sqrt((wb * wb).sum())
    m1 = np.zeros(d + 1, f)
    m2 = np.zeros(d + 1, f)
    b1t = b2t = f(1)
    score_tol, best, stalled, steps = hp.get("score_tol", 0.0), -1.0, 0, 0
    dir_tol, settled = hp.get("direction_tol", 0.0), 0
    for it in range(hp["max_iter"]):
        before = wb.astype(np.float64).copy()
        r = (1 / (1 + np.exp(-(xs @ wb).astype(np.float64)))).astype(f)
        nl, nr = (1 - r).sum() + eps, r.sum() + eps
        pr, pl = (r @ ys) / nr, ((1 - r) @ ys) / nl
        if score_tol > 0:
            score = float(nr * (pr.astype(np.float64) ** 2).sum() + nl * (pl.astype(np.float64) ** 2).sum())
            if it == 0 or score > best * (1 + score_tol):
                best, stalled = max(best, score), 0
            else:
                stalled += 1
                if stalled >= SCORE_PATIENCE:
                    break
        steps += 1
        der = 2 * ys @ (pr - pl) - ((pr * pr).sum() - (pl * pl).sum())
        grad = xs.T @ (der * r * (1 - r))
        norm = np.sqrt(np.abs(wb)).sum() ** 2 / (d + 1)
        for i in range(d):
            if wb[i] != 0:
                grad[i] -= reg * np.sqrt(norm / abs(wb[i])) * np.sign(wb[i])
        b1t, b2t = b1t * b1, b2t * b2
        total = 0.0
        for c in range(d + 1):
            m1[c] = b1 * m1[c] + (1 - b1) * grad[c]
            m2[c] = b2 * m2[c] + (1 - b2) * grad[c] ** 2
            delta = lr * (m1[c] / (1 - b1t)) / (np.sqrt(m2[c] / (1 - b2t)) + eps)
            if wb[c] > 0 and wb[c] + delta < 0:
                delta = -wb[c] - eps
            elif wb[c] < 0 and wb[c] + delta > 0:
                delta = -wb[c] + eps
            total += abs(delta)
            wb[c] += delta
        if dir_tol > 0:
            after = wb.astype(np.float64)
            moved = 1 - before @ after / np.sqrt((before @ before) * (after @ after))
            settled = settled + 1 if moved < dir_tol else 0
        if total / ((d + 1) * lr) < tol or (dir_tol > 0 and settled >= SCORE_PATIENCE):
            break
    norm = np.abs(wb[:-1]).sum() + eps
    wb = np.where(np.abs(wb) < 2 * eps, 0, wb / norm)
    w = wb[:-1] / std[:-1]
    return w, float(w @ mean[:-1] - wb[-1]), steps


@pytest.mark.parametrize(
    ("task", "max_iter", "score_tol"),
    [("classification", 15, 0.0), ("regression", 15, 0.0), ("regression-1", 15, 0.0), ("classification", 100, 0.0),
     ("classification", 100, 0.01), ("regression", 100, 0.01), ("regression-1", 100, 0.01)],
)
def test_root_split_matches_a_slow_transcription_of_spyct(task, max_iter, score_tol, fit):
    g = torch.Generator().manual_seed(4)
    x = torch.randn(300, 3, generator=g) * torch.tensor([1.0, 5.0, 0.2]) + 3.0
    lin = x[:, 0] - 0.1 * x[:, 1] + 4 * x[:, 2]
    if task == "classification":
        y = (lin > lin.median()).long()
        yv = np.eye(2, dtype=np.float32)[y.numpy()]
    elif task == "regression":
        y = torch.stack([lin, torch.tanh(lin - lin.mean())], 1)
        yv = y.numpy()
    else:  # one target: the kernel's fused single-target path
        y, task = torch.tanh(lin - lin.mean())[:, None], "regression"
        yv = y.numpy()
    seed = tree_seeds(0, 1)[0]
    init = torch.from_numpy(OPCT_DEFAULTS["eps"] * standard_normal([np.random.Generator(np.random.PCG64(seed))], 4))
    init = init.float()  # the draws fit_opct starts this tree's root from
    hp = {**OPCT_DEFAULTS, "max_iter": max_iter, "score_tol": score_tol}
    w_ref, t_ref, steps = spyct_learn_split(x.numpy(), yv, init[0].numpy(), hp)
    if score_tol:  # the stall rule stopped the node early, so the case tests it
        assert steps < max_iter
    tree = fit(x, y, depth=1, task=task, seed=[seed], max_iter=max_iter, score_tol=score_tol)
    np.testing.assert_allclose(tree.weight[0, 0].numpy(), w_ref, rtol=2e-3, atol=1e-5)
    np.testing.assert_allclose(float(tree.threshold[0, 0]), t_ref, rtol=2e-3, atol=1e-4)


def _oblique_root_case(task: str):
    g = torch.Generator().manual_seed(4)
    x = torch.randn(300, 3, generator=g) * torch.tensor([1.0, 5.0, 0.2]) + 3.0
    lin = x[:, 0] - 0.1 * x[:, 1] + 4 * x[:, 2]
    if task == "classification":
        y = (lin > lin.median()).long()
        return x, y, np.eye(2, dtype=np.float32)[y.numpy()]
    y = torch.stack([lin, torch.tanh(lin - lin.mean())], 1)
    return x, y, y.numpy()


@pytest.mark.parametrize("task", ["classification", "regression"])
@pytest.mark.parametrize("warm", [False, True])
def test_direction_tol_and_warm_starts_match_the_slow_transcription(task, warm, fit):
    """Our two options for a faster fit, against the numpy transcription: ``direction_tol`` stops
    a node whose hyperplane has settled (the case stops it early), ``warm_start`` starts the root
    from a given tree's root hyperplane."""
    x, y, yv = _oblique_root_case(task)
    seed = tree_seeds(0, 1)[0]
    init = OPCT_DEFAULTS["eps"] * standard_normal([np.random.Generator(np.random.PCG64(seed))], 4)
    start = None
    kwargs = {}
    if warm:  # another tree's root: a hyperplane the node did not find itself
        other = fit(x, y, depth=1, task=task, seed=[seed + 1], max_iter=10)
        start = (other.weight[0, 0].double().numpy(), float(other.threshold[0, 0]))
        kwargs["warm_start"] = other
    hp = {**OPCT_DEFAULTS, "direction_tol": 1e-4}
    w_ref, t_ref, steps = spyct_learn_split(x.numpy(), yv, init[0].astype(np.float32), hp, warm=start)
    assert steps < hp["max_iter"]  # the rule stopped the node early
    tree = fit(x, y, depth=1, task=task, seed=[seed], direction_tol=1e-4, **kwargs)
    np.testing.assert_allclose(tree.weight[0, 0].numpy(), w_ref, rtol=2e-3, atol=1e-5)
    np.testing.assert_allclose(float(tree.threshold[0, 0]), t_ref, rtol=2e-3, atol=1e-4)


def test_a_huge_direction_tol_stops_every_node_after_its_first_patience_steps(fit):
    x, y = oblique_data(n=600, d=3)
    settled = fit(x, y, depth=3, n_trees=2, seed=0, direction_tol=1e9)
    capped = fit(x, y, depth=3, n_trees=2, seed=0, max_iter=SCORE_PATIENCE)
    for name in ("weight", "threshold", "leaf_value"):
        assert torch.equal(getattr(settled, name), getattr(capped, name)), name
    assert torch.equal(fit(x, y, depth=3, seed=0).weight, fit(x, y, depth=3, seed=0, direction_tol=0.0).weight)
    with pytest.raises(ValueError, match="direction_tol must be >= 0"):
        fit(x, y, depth=1, seed=0, direction_tol=-1.0)


def test_warm_start_starts_only_the_nodes_the_given_trees_split():
    """A node the warm tree does not split starts from spyct's draws: a warm tree without splits
    changes nothing; a wrong shape is refused with the expected one."""
    x, y = oblique_data(n=500, d=3)
    base = fit_opct(x, y, depth=2, n_trees=2, seed=3)
    empty = fit_opct(x, y, depth=2, n_trees=2, seed=3, warm_start=ObliqueTree(
        torch.zeros(2, 3, 3), torch.zeros(2, 3), torch.zeros(2, 4, 4), kind="classification"))
    for name in ("weight", "threshold", "leaf_value"):
        assert torch.equal(getattr(base, name), getattr(empty, name)), name
    warm = fit_opct(x, y, depth=2, n_trees=2, seed=3, warm_start=base[0])  # one tree for both
    assert not torch.equal(warm.weight, base.weight)
    with pytest.raises(ValueError, match="warm_start must be 1 or 2 trees of depth 2"):
        fit_opct(x, y, depth=2, n_trees=2, seed=3, warm_start=fit_opct(x, y, depth=1, seed=0))
    with pytest.raises(TypeError, match="warm_start must be an ObliqueTree"):
        fit_opct(x, y, depth=2, seed=3, warm_start="tree.pt")


# ---------------------------------------------------------------------------------- inputs
def test_class_indices_with_n_classes_and_one_hot_targets_agree():
    x, y = oblique_data(n=400, d=3)
    a = fit_opct(x, y, depth=2, seed=0, n_classes=4)
    assert a.leaf_value.shape == (1, 4, 4) and (a.leaf_value[..., 2:] == 0).all()
    b = fit_opct(x, torch.nn.functional.one_hot(y, 4).float(), depth=2, seed=0)
    assert torch.equal(a.weight, b.weight) and torch.equal(a.leaf_value, b.leaf_value)
    c = fit_opct(x.numpy().astype(np.float64), y.numpy(), depth=2, seed=0, n_classes=4)
    assert torch.equal(a.weight, c.weight)


def test_a_single_class_gives_a_single_leaf_tree():
    x = torch.randn(50, 3)
    tree = fit_opct(x, torch.ones(50, dtype=torch.long), depth=3, seed=0, n_classes=2)
    assert (tree.weight == 0).all() and (tree.threshold == 0).all()
    assert torch.equal(tree.leaf_value, torch.tensor([0.0, 1.0]).expand(1, 8, 2))


@pytest.mark.parametrize(
    ("obs", "targets", "kwargs", "match"),
    [
        (torch.tensor([[0.0, float("nan")], [1.0, 1.0]]), torch.tensor([0, 1]), {}, "NaN or inf"),
        (torch.tensor([[0.0, float("inf")], [1.0, 1.0]]), torch.tensor([0, 1]), {}, "NaN or inf"),
        (torch.ones(4, 2), torch.tensor([0.0, 1.0, float("nan"), 2.0]), {"task": "regression"}, "NaN or inf"),
        (torch.ones(1, 2), torch.tensor([0]), {}, "at least 2 samples"),
        (torch.ones(4, 2), torch.tensor([0, 1, 0]), {}, "N = 4"),
        (torch.ones(4), torch.tensor([0, 1, 0, 1]), {}, "2-D"),
        (torch.ones(4, 2), torch.tensor([0, 1, 0, 1]), {"depth": 0}, "depth"),
        (torch.ones(4, 2), torch.tensor([0, 1, 0, 1]), {"n_classes": 1}, "n_classes"),
        (torch.ones(4, 2), torch.tensor([0, -1, 0, 1]), {}, ">= 0"),
        (torch.ones(4, 2), torch.tensor([0.5, 1, 0, 1]), {}, "integer class indices"),
        (torch.ones(4, 2), torch.tensor([0, 1, 0, 1]), {"task": "ranking"}, "task"),
        (torch.ones(4, 2), torch.tensor([0, 1, 0, 1]), {"seed": [1, 2], "n_trees": 3}, "one seed per tree"),
    ],
)
def test_bad_input_fails_early_with_a_clear_message(obs, targets, kwargs, match):
    kwargs = {"depth": 2, "seed": 0, **kwargs}
    with pytest.raises(ValueError, match=match):
        fit_opct(obs, targets, **kwargs)


def test_unknown_hyperparameter_is_rejected():
    with pytest.raises(TypeError, match="unknown OPCT hyperparameter"):
        fit_opct(torch.randn(10, 2), torch.arange(10) % 2, depth=1, seed=0, learning_rate=0.1)


def path_margin(tree: ObliqueTree, x: torch.Tensor) -> torch.Tensor:
    """Per (tree, sample): the smallest relative distance ``|w·x - t| / (|w|·|x| + |t|)`` to a
    hyperplane on the sample's path (slow reference routing in float64)."""
    t, n_nodes = tree.weight.shape[:2]
    node = torch.zeros(t, x.shape[0], dtype=torch.long)
    best = torch.full((t, x.shape[0]), float("inf"), dtype=torch.float64)
    rows = torch.arange(t)[:, None]
    for _ in range(n_nodes.bit_length()):
        w, th = tree.weight[rows, node].double(), tree.threshold[rows, node].double()
        proj = (w * x.double()).sum(-1)
        rel = (proj - th).abs() / ((w.abs() * x.double().abs()).sum(-1) + th.abs() + 1e-300)
        best = torch.where((w != 0).any(-1), torch.minimum(best, rel), best)
        node = (2 * node + 1 + (proj > th).long()).clamp(max=n_nodes - 1)
    return best


def backends_agree(a: ObliqueTree, b: ObliqueTree, x: torch.Tensor, k: int) -> bool:
    """Tree ``k`` of the two fits within the documented tolerance: the same split nodes, the same
    leaf for every training sample except within 1e-4 (relative) of a hyperplane, the same leaf
    values, and per node standardised weights within 1e-4 (relative L1) for 95 % of the nodes and
    0.1 for all (a node whose early stop falls on another Adam iteration differs by about a step)."""
    split = (a.weight[k] != 0).any(-1)
    if not torch.equal(split, (b.weight[k] != 0).any(-1)):
        return False
    xs = x.expand(a.ensemble_shape[0], *x.shape)
    moved = a.leaf_index(xs)[k] != b.leaf_index(xs)[k]
    near = torch.minimum(path_margin(a, x)[k], path_margin(b, x)[k])[moved] < 1e-4
    sd = x.std(0)
    rel = ((a.weight[k] - b.weight[k]) * sd).abs().sum(-1)[split] / (a.weight[k] * sd).abs().sum(-1)[split]
    return (bool(near.all()) and torch.allclose(a.leaf_value[k], b.leaf_value[k], rtol=1e-5, atol=1e-6)
            and float(rel.quantile(0.95)) < 1e-4 and float(rel.max()) < 0.1)


@pytest.mark.cpu_sensitive
@pytest.mark.skipif(_kernel.load() is None, reason="no C compiler")
@pytest.mark.parametrize("kind", ["two classes", "three classes", "one target", "two targets"])
def test_c_and_torch_backends_grow_the_same_tree_up_to_summation_order(kind):
    """The documented tolerance between the backends (their float32 sums run in different orders,
    so bit-equality is impossible) holds for most trees: at 6 seeds x 3 trees x these 4 kinds, 65
    of 72 trees; in the others Adam amplified the rounding difference at an ill-conditioned node
    into another hyperplane, and the subtree below it differs. So: at least 2 of 3 trees here."""
    g = torch.Generator().manual_seed(0)
    x = torch.randn(3000, 5, generator=g) * torch.tensor([1.0, 10.0, 0.1, 1.0, 3.0])
    y3 = (x[:, 0] + 0.1 * x[:, 1] * x[:, 2] > 0).long() + (x[:, 3] > 0.5).long()
    yr = torch.stack([torch.tanh(x[:, 0] - x[:, 4]), torch.sin(x[:, 3])], 1)
    y, task = {"two classes": ((y3 > 0).long(), "classification"), "three classes": (y3, "classification"),
               "one target": (yr[:, :1], "regression"), "two targets": (yr, "regression")}[kind]
    a, b = (fit_opct(x, y, depth=6, n_trees=3, seed=0, task=task, backend=be) for be in ("torch", "c"))
    assert sum(backends_agree(a, b, x, k) for k in range(3)) >= 2


def scaled_fits_agree(fit, x, y, task, x_scale=1.0, y_scale=1.0):
    """Fit on (x, y) and on (x * x_scale, y * y_scale); the second must route the (scaled)
    training data like the first and predict y_scale times its leaves."""
    ref = fit(x, y, depth=4, n_trees=2, task=task, seed=0)
    got = fit(x * x_scale, y * y_scale, depth=4, n_trees=2, task=task, seed=0)
    assert (ref.weight != 0).any()
    xs = x.expand(2, *x.shape)
    same = (ref.leaf_index(xs) == got.leaf_index(xs * x_scale)).double().mean()
    assert same > 0.999, same
    torch.testing.assert_close(got.leaf_value, ref.leaf_value * y_scale, rtol=1e-4, atol=1e-6 * y_scale)


def test_tiny_feature_scales_give_the_same_tree(fit):
    x, y = oblique_data(n=1500, d=4, seed=5)
    scaled_fits_agree(fit, x, y, "classification", x_scale=1e-10)
    # one feature of tiny but nonzero spread is still used
    x_mixed = x * torch.tensor([1e-10, 1.0, 1.0, 1.0])
    tree = fit(x_mixed, y, depth=1, seed=0)
    assert accuracy(tree, x_mixed, y) > 0.97 and tree.weight[0, 0, 0] != 0


def test_tiny_regression_targets_and_features_give_the_same_tree(fit):
    g = torch.Generator().manual_seed(3)
    x = torch.randn(1500, 3, generator=g)
    y = torch.stack([torch.tanh(x[:, 0] - 2 * x[:, 2]), x[:, 1] > 0.3], 1).float()
    scaled_fits_agree(fit, x, y, "regression", y_scale=1e-9)
    scaled_fits_agree(fit, x, y[:, 0], "regression", x_scale=1e-10, y_scale=1e-9)


def test_an_exactly_constant_feature_is_ignored_and_a_constant_target_never_splits(fit):
    x, y = oblique_data(n=800, d=3, seed=6)
    x = torch.cat([x, torch.full((800, 1), 0.1)], 1)
    tree = fit(x, y, depth=3, n_trees=2, seed=0)
    assert (tree.weight[..., 3] == 0).all() and accuracy(tree, x, y).min() > 0.95
    flat = fit(x, torch.full((800,), 1e-12), depth=3, task="regression", seed=0)
    assert (flat.weight == 0).all() and torch.allclose(flat.leaf_value, torch.tensor(1e-12))


def test_backend_is_checked():
    with pytest.raises(ValueError, match="backend"):
        fit_opct(torch.randn(10, 2), torch.arange(10) % 2, depth=1, seed=0, backend="cuda")


@pytest.mark.skipif(_kernel.load() is None, reason="no C compiler")
@pytest.mark.parametrize("n", [1, 2, 3, 10, 11, 1000, 1001])
@pytest.mark.parametrize("ties", [False, True])
def test_c_init_centres_on_numpys_median(n, ties):
    """The kernel's quickselect median (odd / even / tied projections) against np.median."""
    x = np.random.default_rng(n).normal(size=(n, 2)).astype(np.float32)
    if ties:
        x = np.round(x)
    w0 = torch.tensor([[0.3e-8, -0.7e-8, 0.0]])
    hp = {**OPCT_DEFAULTS, "max_iter": 0}  # initialisation only
    k = torch.tensor([[0.0]])
    wb, *_ = _kernel.optimise(torch.from_numpy(x), torch.tensor([n]), w0, hp, mean=k, std=k + 1, ys=torch.zeros(n, 1))
    sd = x.astype(np.float64).std(0)
    xs = (x - x.mean(0)) / np.where(sd > 0, sd, 1)  # the node standardises first
    ref = np.array([0.3e-8, -0.7e-8, -np.median(xs @ w0[0, :2].numpy())], np.float32)
    np.testing.assert_allclose(wb[0].numpy(), ref / np.linalg.norm(ref), rtol=1e-5, atol=1e-7)


def test_stable_partition_equals_a_stable_sort_by_child():
    from torchrl_trees.fitting.opct import _stable_partition

    g = torch.Generator().manual_seed(0)
    counts = torch.tensor([3, 0, 5, 1, 0, 4])
    order = torch.randperm(13, generator=g)
    right = torch.rand(13, generator=g) > 0.5
    seg = torch.repeat_interleave(torch.arange(6), counts)
    child = 2 * seg + right.long()
    expected = order[torch.argsort(child, stable=True)]
    got = _stable_partition(order, counts, right, torch.bincount(child, minlength=12))
    assert torch.equal(got, expected)


@pytest.mark.skipif(_kernel.load() is None, reason="no C compiler")
def test_the_c_partition_equals_a_stable_sort_by_child_and_keeps_the_sample_ids():
    g = torch.Generator().manual_seed(0)
    counts = torch.tensor([3, 0, 5, 1, 0, 4])
    order = torch.randperm(13, generator=g) + 40
    right = torch.rand(13, generator=g) > 0.5
    seg = torch.repeat_interleave(torch.arange(6), counts)
    child = 2 * seg + right.long()
    expected = order[torch.argsort(child, stable=True)]
    got, mod = _kernel.partition(order, counts, right, torch.bincount(child, minlength=12), 7)
    assert torch.equal(got, expected) and torch.equal(mod, expected % 7)


@pytest.mark.cpu_sensitive
@pytest.mark.skipif(_kernel.load() is None, reason="no C compiler")
def test_the_c_routing_and_child_statistics_equal_plain_float_arithmetic():
    g = torch.Generator().manual_seed(1)
    counts = torch.tensor([40, 0, 25, 1, 33])
    m = int(counts.sum())
    x = torch.randn(m, 4, generator=g)
    w, t = torch.randn(5, 4, generator=g), torch.randn(5, generator=g)
    seg = torch.repeat_interleave(torch.arange(5), counts)
    right = _kernel.route(x, counts, w, t)
    xs, ws = x.numpy(), w.numpy()
    for i in range(m):  # float32 products added left to right, as the grower's _ordered_dot
        p = np.float32(xs[i, 0] * ws[seg[i], 0])
        for j in range(1, 4):
            p = np.float32(p + np.float32(xs[i, j] * ws[seg[i], j]))
        assert bool(right[i]) == bool(p > t[seg[i]].numpy())
    # regression targets: count, mean and population std of each child's rows
    y = torch.randn(60, 2, generator=g, dtype=torch.float64)
    smp = torch.randint(0, 60, (m,), generator=g)
    count, mean, std = _kernel.child_stats(counts, right, k=2, y=y, smp=smp)
    child = 2 * seg + right.long()
    for c in range(10):
        rows = y[smp[child == c]].numpy()
        assert int(count[c]) == len(rows)
        if len(rows):
            np.testing.assert_allclose(mean[c].numpy(), rows.mean(0), rtol=1e-13)
            np.testing.assert_allclose(std[c].numpy(), rows.std(0), rtol=1e-12, atol=1e-15)
        else:
            assert bool((mean[c] == 0).all() and (std[c] == 0).all())
    # classes: frequencies f and sqrt(f (1 - f))
    labels = torch.randint(0, 3, (m,), generator=g)
    count, freq, spread = _kernel.child_stats(counts, right, k=3, labels=labels)
    for c in range(10):
        n_c = int((child == c).sum())
        expected = torch.bincount(labels[child == c], minlength=3).double() / max(n_c, 1)
        assert int(count[c]) == n_c and torch.equal(freq[c], expected)
        # math.sqrt is IEEE's correctly rounded square root on every CPU; torch's vectorised
        # sqrt (AVX2 / AVX-512 paths) may differ from it in the last bit
        spread_ref = torch.tensor([math.sqrt(f * (1 - f)) for f in expected.tolist()], dtype=torch.float64)
        assert torch.equal(spread[c], spread_ref)


@pytest.mark.cpu_sensitive
@pytest.mark.skipif(_kernel.load() is None, reason="no C compiler")
@pytest.mark.parametrize("task", ["classification", "regression"])
def test_the_c_bookkeeping_grows_the_same_trees_as_the_torch_bookkeeping(monkeypatch, task):
    from torchrl_trees.fitting import opct

    g = torch.Generator().manual_seed(2)
    x = torch.randn(3000, 3, generator=g)
    # a pure region (nodes that stop early), a small one (min_examples_to_split), an oblique one
    y = torch.where(x[:, 0] > 1.0, 0, (x[:, 1] - 0.5 * x[:, 2] > 0).long() + (x[:, 2] > 2.2).long())
    if task == "regression":
        y = torch.stack([y.float(), torch.tanh(x[:, 2]) * (x[:, 0] <= 1.0)], 1)  # constant where pure
    kwargs = dict(depth=4, n_trees=3, task=task, seed=5, min_examples_to_split=40)
    for extra in ({}, {"split_subsample": 500}):
        fast = fit_opct(x, y, **kwargs, **extra)
        monkeypatch.setattr(opct, "_C_BOOKKEEPING", False)
        slow = fit_opct(x, y, **kwargs, **extra)
        monkeypatch.setattr(opct, "_C_BOOKKEEPING", True)
        for key in ("weight", "threshold", "leaf_value"):
            assert torch.equal(getattr(fast, key), getattr(slow, key)), (extra, key)
        assert bool((fast.weight == 0).all(-1).any())  # some node did not split


def test_num_threads_is_restored_and_checked():
    before = torch.get_num_threads()
    x, y = oblique_data(n=200, d=3)
    fit_opct(x, y, depth=1, seed=0, num_threads=1)
    assert torch.get_num_threads() == before
    with pytest.raises(ValueError, match="num_threads"):
        fit_opct(x, y, depth=1, seed=0, num_threads=0)
    assert torch.get_num_threads() == before
