"""``explain_run``: every explanation of one finished run, written to ``<run dir>/explain/``.

The PNGs, ``explain.md`` (which embeds them, one line of reading each), ``tree.dot`` and
``timings.json`` go to ``<run dir>/explain/``; the same figures go to TensorBoard
(``<run dir>/tensorboard``, tags ``explain/...``).
"""

from __future__ import annotations

import json
import logging
import os
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import torch
from tensordict.nn import TensorDictModuleBase

from torchrl_trees import _markdown as md
from torchrl_trees._io import atomic_write
from torchrl_trees.explain._style import save_png
from torchrl_trees.explain.distance import plot_distances, split_nodes
from torchrl_trees.explain.drawing import plot_tree
from torchrl_trees.explain.importance import (
    disagreement,
    feature_importance,
    node_disagreement,
    plot_importance,
)
from torchrl_trees.explain.routing import visit_counts
from torchrl_trees.explain.run import ExplainRun, load_run
from torchrl_trees.explain.sensitivity import plot_sensitivity, sensitivity
from torchrl_trees.explain.surface import (
    choose_slice,
    decision_grid,
    plot_decision_surfaces,
    plot_disagreement_map,
    policy_actions,
)
from torchrl_trees.modules.export import leaf_label, split_rule, visible_nodes
from torchrl_trees.native.threads import torch_threads
from torchrl_trees.rollout import episodes_backend, evaluate

__all__ = ["ExplainResult", "explain_run"]

logger = logging.getLogger(__name__)

_RULE_CHARS = 2000  # a rule or leaf label in explain.md is cut beyond this many characters
_FIGURES = frozenset({"decision_surface", "tree", "distance", "sensitivity", "disagreement", "importance"})


@dataclass
class ExplainResult:
    """What :func:`explain_run` wrote.

    Attributes:
        run_dir: the run directory.
        out_dir: ``run_dir / "explain"``.
        figures: ``{name: PNG path}``.
        markdown: the path of ``explain.md``.
        timings: seconds spent per step (``evaluation`` and one entry per figure).
    """

    run_dir: Path
    out_dir: Path
    figures: dict[str, Path] = field(default_factory=dict)
    markdown: Path | None = None
    timings: dict[str, float] = field(default_factory=dict)


def _check(name: str, value, low: int) -> None:
    if not isinstance(value, int) or isinstance(value, bool) or value < low:
        raise ValueError(f"{name} must be an integer >= {low}, got {value!r}")


def explain_run(
    run_dir: str | os.PathLike,
    *,
    episodes: int | None = None,
    resolution: int = 200,
    features: list[str] | None = None,
    episode: int | None = None,
    max_distance_nodes: int = 7,
    sensitivity_step: int = 10,
    threshold_mode: str = "shift",
    tensorboard: bool = True,
    dpi: int = 100,
    progress: bool = True,
    num_threads: int | None = 1,
    oracle: str | os.PathLike | TensorDictModuleBase | bool | None = None,
    env=None,
) -> ExplainResult:
    """Explain the tree of a finished run: decision surfaces, the tree drawn, hyperplane distances,
    sensitivity, compactness, disagreement with the oracle and feature importance.

    Args:
        run_dir: a run directory (``tree.pt`` + ``summary.json``).
        episodes: test episodes to run tree and oracle on (default: the run's ``test_episodes``,
            with the run's test seed, so the returns match ``summary.json``).
        resolution: grid points per axis of the decision surfaces.
        features: the two axes of the decision-surface slice (see
            :func:`~torchrl_trees.explain.surface.choose_slice`; default: chosen from the root).
        episode: the test episode of the distance plot (default: the one with the median return).
        max_distance_nodes: at most this many split nodes (breadth-first) get a distance panel.
        sensitivity_step: step of the sensitivity grid in percent (``-100 .. +200``).
        threshold_mode: ``"shift"`` (the paper's ``t + c·w̄``) or ``"scale"``.
        tensorboard: also log the figures to ``<run_dir>/tensorboard``.
        dpi: PNG resolution.
        progress: progress bars on the rollouts.
        num_threads: torch intra-op threads while explaining (restored afterwards; ``None``: leave
            as is). The rollouts are many small tensor ops, for which one thread is fastest.
        oracle: the oracle to compare the tree with: a loaded actor, a checkpoint (``.pt``) or an
            SB3 ``.zip``. Default: the env's shipped oracle when ``summary.json`` names none, or
            the file it names if that lies inside ``run_dir``; a summary naming a file elsewhere
            is refused (see :func:`~torchrl_trees.explain.run.load_oracle_of`), so pass it here.
            A run on an env outside the registry has no shipped oracle: pass the one it was
            distilled from (``oracle=sb3 oracle.path=...`` of the run: its ``.zip``), or
            ``False`` to explain the tree alone (no oracle surface, no disagreement; the report
            says so).
        env: the run's env (anything :func:`~torchrl_trees.envs.resolve_env` accepts). Default:
            the registry's, or for a run on another env the gymnasium id its summary records
            (``config.env_spec``; see :func:`~torchrl_trees.explain.run.env_of`).

    Returns:
        An :class:`ExplainResult`.

    Example:
        >>> result = explain_run("outputs/mountaincar/iter-opct-d1-s0/2025-01-01_00-00-00")  # doctest: +SKIP
        >>> sorted(result.figures)                                                            # doctest: +SKIP
        ['decision_surface', 'disagreement', 'distance', 'importance', 'sensitivity', 'tree']

    Without the oracle (``oracle=False``) there is no ``disagreement`` figure, the decision
    surface has the tree's panel alone, and ``explain.md`` says what was left out.
    """
    with torch_threads(num_threads):
        return _explain(run_dir, episodes=episodes, resolution=resolution, features=features,
                        episode=episode, max_distance_nodes=max_distance_nodes,
                        sensitivity_step=sensitivity_step, threshold_mode=threshold_mode,
                        tensorboard=tensorboard, dpi=dpi, progress=progress, oracle=oracle, env=env)


def _explain(run_dir, *, episodes, resolution, features, episode, max_distance_nodes, sensitivity_step,
             threshold_mode, tensorboard, dpi, progress, oracle, env) -> ExplainResult:
    _check("resolution", resolution, 2)
    _check("max_distance_nodes", max_distance_nodes, 1)
    _check("dpi", dpi, 10)
    if episodes is not None:
        _check("episodes", episodes, 1)
    if threshold_mode not in ("shift", "scale"):
        raise ValueError(f"threshold_mode must be 'shift' or 'scale', got {threshold_mode!r}")
    run = load_run(run_dir, oracle=oracle, env=env)
    episodes = episodes or run.test_episodes
    if episode is not None and not (isinstance(episode, int) and 0 <= episode < episodes):
        raise ValueError(f"episode must be an int in 0..{episodes - 1}, got {episode!r}")
    out = run.run_dir / "explain"
    out.mkdir(parents=True, exist_ok=True)
    result = ExplainResult(run_dir=run.run_dir, out_dir=out)
    figures: dict = {}

    @contextmanager
    def timed(name: str):
        t0 = time.perf_counter()
        yield
        result.timings[name] = time.perf_counter() - t0

    def emit(name: str, fig) -> None:
        result.figures[name] = save_png(fig, out / f"{name}.png", dpi)
        figures[name] = fig

    tree, spec, env = run.tree, run.spec, run.env
    has_oracle = run.oracle is not None
    with timed("evaluation"):
        tree_eval, oracle_eval = (None if policy is None else  # on the run's own backend, as its test
                                  evaluate(policy, env, episodes=episodes, seed=run.test_seed,
                                           record_observations=True, progress=progress, num_threads=None,
                                           backend=episodes_backend(run.backend, policy, env))
                                  for policy in (run.tree_policy(), run.oracle))
    visited = tree_eval.observations
    oracle_visited = oracle_eval.observations if has_oracle else visited[:0]
    r_tree = float(tree_eval.mean_return[0])
    r_oracle = float(oracle_eval.mean_return[0]) if has_oracle else None
    algorithm = str(getattr(run.oracle, "oracle_info", {}).get("algorithm", "oracle")).upper()
    tree_name = f"tree (depth {tree.depth})"

    with timed("decision_surface"):
        slice_ = choose_slice(tree, spec, torch.cat([visited, oracle_visited]), features)
        tree_grid = decision_grid(run.tree_policy(), slice_, resolution)
        surfaces = [(f"{tree_name}: mean return {r_tree:.1f}", tree_grid, visited)]
        if has_oracle:
            oracle_grid = decision_grid(run.oracle, slice_, resolution)
            surfaces.insert(0, (f"oracle ({algorithm}): mean return {r_oracle:.1f}", oracle_grid, oracle_visited))
        emit("decision_surface", plot_decision_surfaces(spec, slice_, surfaces))

    with timed("tree"):
        visits = visit_counts(tree, visited)
        emit("tree", plot_tree(tree, spec, visits, f"{spec.name}: {tree_name}, {tree.n_parameters()} "
                               f"parameters, mean return {r_tree:.1f}\nvisits: the tree's states in "
                               f"{episodes} test episodes"))
        dot = tree.to_dot()
        atomic_write(out / "tree.dot", lambda f: f.write(dot), binary=False)

    with timed("distance"):
        order = torch.argsort(tree_eval.returns[0])
        chosen = int(order[episodes // 2]) if episode is None else episode
        steps = visited[tree_eval.episode == chosen]
        actions = policy_actions(run.tree_policy(), steps)
        ret = float(tree_eval.returns[0, chosen])
        label = "median-return" if episode is None else "chosen"
        emit("distance", plot_distances(
            tree, spec, steps, actions, f"{spec.name}: distance to the hyperplanes, {label} test episode "
            f"{chosen} (return {ret:.1f})", max_nodes=max_distance_nodes))
        distance_note = f"test episode {chosen} (return {ret:.1f}, {steps.shape[0]} steps)"

    real = split_nodes(tree)
    panels = []
    if real:
        with timed("sensitivity"):
            chosen_nodes = [("all split nodes together" if len(real) > 1 else "the split node", real)]
            if len(real) > 1:
                chosen_nodes.append((f"root node #{real[0]} alone", [real[0]]))
            panels = [(label, sensitivity(tree, env, episodes=episodes, seed=run.test_seed, nodes=nodes,
                                          step_percent=sensitivity_step, threshold_mode=threshold_mode,
                                          progress=progress, num_threads=None,
                                          backend=episodes_backend(run.backend, run.tree_policy(), env)))
                      for label, nodes in chosen_nodes]
            emit("sensitivity", plot_sensitivity(
                spec, panels, f"{spec.name}: sensitivity of the mean return over {episodes} test "
                f"episodes\n({len(panels[0][1].labels) * panels[0][1].changes.numel()} variants per "
                "panel, one batched rollout each)"))

    share = None
    if has_oracle:
        with timed("disagreement"):
            tree_actions = policy_actions(run.tree_policy(), visited)
            oracle_actions = policy_actions(run.oracle, visited)
            disagree = disagreement(spec, tree_actions, oracle_actions)
            node_visits, node_rate = node_disagreement(tree, visited, disagree)
            share = float(disagree.float().mean())
            emit("disagreement", plot_disagreement_map(
                spec, slice_, oracle_grid, tree_grid, visited, disagree,
                f"{spec.name}: tree and oracle disagree on {share:.1%} of the tree's visited states"))
    else:
        node_visits, node_rate = node_disagreement(tree, visited, torch.zeros(visited.shape[0], dtype=torch.bool))

    with timed("importance"):
        importance = feature_importance(tree, visited)
        if real:
            emit("importance", plot_importance(
                tree, spec, importance, real, f"{spec.name}: feature importance per split node\n"
                "|w_i| · std(x_i) over the visited states reaching the node"))

    if tensorboard:
        with timed("tensorboard"):
            from torch.utils.tensorboard import SummaryWriter

            writer = SummaryWriter(log_dir=str(run.run_dir / "tensorboard"))
            for name, fig in figures.items():
                writer.add_figure(f"explain/{name}", fig, close=False)
            writer.close()

    for name in _FIGURES - set(result.figures):  # a figure of an earlier explanation that this one has not
        (out / f"{name}.png").unlink(missing_ok=True)
    timings = {k: round(v, 3) for k, v in result.timings.items()}
    atomic_write(out / "timings.json", lambda f: f.write(json.dumps(timings, indent=2) + "\n"), binary=False)
    text = _markdown(run, episodes, r_tree, r_oracle, algorithm, slice_, distance_note, panels, share,
                     node_visits, node_rate, importance, real, timings)
    result.markdown = atomic_write(out / "explain.md", lambda f: f.write(text), binary=False)
    logger.info("explained %s in %.1f s: %s", run.run_dir, sum(result.timings.values()), out)
    return result


def _figure(title: str, alt: str, name: str, reading: str) -> list[str]:
    """A section of ``explain.md``: its heading, the figure ``name.png`` and a paragraph of reading."""
    return [f"## {title}", "", f"![{alt}]({name}.png)", "", reading, ""]


def _markdown(run: ExplainRun, episodes, r_tree, r_oracle, algorithm, slice_, distance_note, panels,
              share, node_visits, node_rate, importance, real, timings) -> str:
    tree, spec, s = run.tree, run.spec, run.summary
    method = md.text(f"{s.get('sampler') or '?'}+{s.get('tree') or '?'}".upper())
    algorithm = md.text(algorithm)
    has_oracle = run.oracle is not None
    projected = f" ({md.text(slice_.caption)}; the dots are projected onto the slice)." if slice_.held else "."
    solved = ("no solved threshold" if spec.reward_threshold is None
              else f"solved at {spec.reward_threshold:g}")
    if has_oracle:
        compared = f"oracle ({algorithm}) **{r_oracle:.2f}** on the same episodes"
    else:
        compared = "no oracle"
    lines = [
        f"# {md.text(spec.name)}: {method} tree of depth {tree.depth}, seed {int(s['seed'])}",
        "",
        f"Tree: mean return **{r_tree:.2f}** over {episodes} test episodes; {compared}; {solved}.",
        "",
    ]
    if not has_oracle:
        lines += ["Explained without the oracle (`oracle=False`, on the command line `oracle_path=false`): "
                  "the oracle's decision surface and return, its parameter count and where tree and oracle "
                  "disagree are left out. Pass the run's own oracle for them (`oracle=PATH`, on the command "
                  "line `oracle_path=PATH`).", ""]
    lines += [
        *_figure("Decision surfaces", "decision surfaces", "decision_surface",
                 ("Colour: the action each agent takes at that state" if has_oracle else
                  "Colour: the action the tree takes at that state") + "; black dots: the states it "
                 "visited in the test episodes" + projected),
        *_figure("The tree", "the tree", "tree",
                 "Each split sends a state down the `yes` branch when its rule holds; the counts are the "
                 f"tree's visited states over the {episodes} test episodes (edge width: their share). "
                 "Graphviz text: [tree.dot](tree.dot)."),
        *_figure("Distance to the hyperplanes", "distance to the hyperplanes", "distance",
                 f"Signed distance (w·x − t)/‖w‖ of every step of {distance_note} to each node's "
                 "hyperplane (> 0: goes right); big dots where the node is on the path: distances "
                 "settling at 0 mark an equilibrium node, repeated far crossings a swing-up node."),
    ]
    if panels:
        lines += _figure("Sensitivity", "sensitivity", "sensitivity",
                         "Mean return when one weight is scaled by (1 + c), or the threshold is "
                         + ("shifted by c·w̄ (w̄: the node's mean |w_i|)"
                            if panels[0][1].threshold_mode == "shift" else "scaled by (1 + c)")
                         + "; a flat curve means the rule does not depend on that parameter, a steep "
                         "drop left of 0 that the feature is needed.")
    rows = [[f"tree (depth {tree.depth}, D = {tree.n_features})", f"{tree.n_parameters():,}"]]
    if has_oracle:
        oracle_params = sum(p.numel() for p in run.oracle.parameters())
        rows.insert(0, [f"oracle ({algorithm}, actor network)", f"{oracle_params:,}"])
    lines += [
        "## Compactness",
        "",
        md.table(["model", "parameters"], rows),
        "",
        "The tree as code (`tree.to_python()`):",
        "",
        md.code_block(tree.to_python().rstrip(), "python"),
        "",
    ]
    if has_oracle:
        lines += [
            *_figure("Where tree and oracle disagree", "disagreement", "disagreement",
                     "Shaded: grid states where the actions differ; dots: the tree's visited states (red: "
                     f"the oracle would act differently{'' if spec.discrete else ', by more than 10 % of the action range'}); "
                     f"{share:.1%} of them disagree."),
            # by hand, not md.table: its safeguard would escape a "|" after a backslash in the code spans again
            "| node | rule / action | visits | disagreement |",
            "|---|---|---|---|",
        ]
    else:
        lines += ["## Visits per node", "", f"The tree's visited states over the {episodes} test episodes "
                  "at each rule and leaf.", "", "| node | rule / action | visits |", "|---|---|---|"]
    n = tree.n_nodes
    for v in visible_nodes(tree):
        if int(node_visits[v.index]) == 0:
            continue
        what = leaf_label(tree, v.leaf(n), 3) if v.is_leaf else split_rule(tree, v.index, 3)
        name = f"leaf {v.leaf(n)}" if v.is_leaf else f"#{v.index}"
        rate = f" {float(node_rate[v.index]):.1%} |" if has_oracle else ""
        lines.append(f"| {name} | {md.code(what, table=True, limit=_RULE_CHARS)} | {int(node_visits[v.index])} "
                     f"|{rate}")
    if real:
        lines += [
            "",
            *_figure("Feature importance", "feature importance", "importance",
                     "Share of each feature in moving w·x at a node (|w_i| times the spread of x_i over "
                     "the visited states reaching the node), per split node."),
            md.table(["node", *(md.text(n) for n in spec.observation_names)],
                     [[f"#{k}", *("–" if x != x else f"{float(x):.2f}" for x in importance[k])] for k in real]),
        ]
    lines += ["", "## Cost", "", md.table(["step", "seconds"], [[md.text(k), f"{v:.2f}"] for k, v in timings.items()]),
              ""]
    return "\n".join(lines)
