"""Decision surfaces (the paper's Figure 3): the action each agent takes over a 2-D slice of observations.

A slice has two axes. An axis is one observation feature, or one angle whose ``(cos, sin)`` pair
it replaces: a slice through ``cos θ`` alone would place points off the unit circle that the
environment never produces, so the axis is ``θ ∈ [-π, π]`` and both features follow it. The other
features are held fixed (at the median of the visited states; angles at their circular mean).
For a 2-D environment (MountainCar) the slice is the whole observation box.
"""

from __future__ import annotations

import math
import textwrap
from dataclasses import dataclass

import torch
from matplotlib.figure import Figure
from matplotlib.patches import Patch
from tensordict import TensorDict

from torchrl_trees.envs import EnvSpec
from torchrl_trees.explain._style import (
    CONTINUOUS_CMAP,
    action_cmap,
    action_range,
    axis_label,
    figure,
)
from torchrl_trees.modules import ObliqueTree

__all__ = [
    "DecisionGrid",
    "SliceAxis",
    "choose_slice",
    "decision_grid",
    "plot_decision_surfaces",
    "plot_disagreement_map",
    "policy_actions",
]


@dataclass(frozen=True)
class SliceAxis:
    """One axis of a slice: a feature ``(i,)`` or an angle ``(cos_index, sin_index)``, over ``[low, high]``."""

    name: str
    features: tuple[int, ...]
    low: float
    high: float

    @property
    def is_angle(self) -> bool:
        return len(self.features) == 2

    def coordinate(self, x: torch.Tensor) -> torch.Tensor:
        """This axis' value of observations ``x [..., D]`` (the angle ``atan2(sin, cos)`` for a pair)."""
        if self.is_angle:
            c, s = self.features
            return torch.atan2(x[..., s], x[..., c])
        return x[..., self.features[0]]

    def assign(self, x: torch.Tensor, value: torch.Tensor) -> None:
        """Set this axis of ``x [..., D]`` to ``value [...]`` in place."""
        if self.is_angle:
            c, s = self.features
            x[..., c], x[..., s] = torch.cos(value), torch.sin(value)
        else:
            x[..., self.features[0]] = value


@dataclass
class DecisionSlice:
    """Two axes and the observation the other features are taken from (``fixed [D]``)."""

    axes: tuple[SliceAxis, SliceAxis]
    fixed: torch.Tensor
    held: dict[str, float]

    @property
    def caption(self) -> str:
        if not self.held:
            return ""
        values = ", ".join(f"{k} = {v:.3g}" for k, v in self.held.items())
        return f"slice: {values} (median of the visited states; angles: circular mean)"


@dataclass
class DecisionGrid:
    """An agent's actions on a ``R × R`` grid of a slice.

    Attributes:
        xs, ys: the grid coordinates ``[R]`` of the slice's first and second axis.
        points: the observations ``[R, R, D]``; ``points[i, j]`` lies at ``(xs[j], ys[i])``.
        actions: int64 ``[R, R]`` (discrete) or ``[R, R, A]`` (continuous), as the agent acts.
    """

    xs: torch.Tensor
    ys: torch.Tensor
    points: torch.Tensor
    actions: torch.Tensor


def _units(spec: EnvSpec) -> list[tuple[str, tuple[int, ...]]]:
    """The possible axes of ``spec``: every angle pair, and every feature outside a pair."""
    paired = {i for pair in spec.angle_pairs for i in pair}
    units: list[tuple[str, tuple[int, ...]]] = []
    for c, s in spec.angle_pairs:
        cname = spec.observation_names[c]
        name = cname[4:] if cname.startswith("cos_") else f"angle({cname}, {spec.observation_names[s]})"
        units.append((name, (c, s)))
    units += [(spec.observation_names[i], (i,)) for i in range(spec.observation_dim) if i not in paired]
    return sorted(units, key=lambda u: min(u[1]))


def choose_slice(tree: ObliqueTree, spec: EnvSpec, visited: torch.Tensor,
                 features: tuple[str, str] | list[str] | None = None) -> DecisionSlice:
    """The slice to draw the decision surfaces on.

    Args:
        tree: the tree (its top real split picks the default axes).
        spec: the environment.
        visited: observations visited in the test episodes ``[N, D]`` (the other features are held
            at their median; they also bound axes whose observation bounds are infinite or much
            wider than what is visited).
        features: two axis names (feature names, or an angle's name such as ``"theta"``; a pair's
            ``cos_``/``sin_`` name selects the angle). Default: for a 2-D environment its two
            features; otherwise the two axes whose features have the largest ``|w|`` at the root.

    Example:
        >>> from torchrl_trees.envs import get_spec
        >>> spec = get_spec("pendulum")
        >>> tree = ObliqueTree(torch.tensor([[0.1, -1.0, 0.2]]), torch.zeros(1), torch.zeros(2, 1), kind="regression")
        >>> s = choose_slice(tree, spec, torch.randn(50, 3))
        >>> [a.name for a in s.axes], s.held
        (['theta', 'theta_dot'], {})
    """
    units = _units(spec)
    by_feature = {i: u for u in units for i in u[1]}
    by_name = {u[0]: u for u in units} | {spec.observation_names[i]: u for i, u in by_feature.items()}
    if features is not None:
        features = list(features)
        unknown = [f for f in features if f not in by_name]
        if len(features) != 2 or unknown:
            raise ValueError(f"features must name two axes among {sorted(by_name)}, got {features}")
        chosen = [by_name[f] for f in features]
        if chosen[0] == chosen[1]:
            raise ValueError(f"features {features} name the same axis twice")
    elif len(units) == 2:
        chosen = units
    else:
        real = [k for k in range(tree.n_nodes) if bool((tree.weight[k] != 0).any())]
        order = list(range(spec.observation_dim))
        if real:
            w = tree.weight[real[0]].detach().abs()
            order = sorted(order, key=lambda i: -float(w[i]))
        chosen = sorted(list(dict.fromkeys(by_feature[i] for i in order))[:2], key=lambda u: min(u[1]))
    visited = visited.to(torch.float32)
    fixed = visited.median(0).values.clone()
    held: dict[str, float] = {}
    on_axes = {i for u in chosen for i in u[1]}
    for name, idx in units:
        if set(idx) & on_axes:
            continue
        if len(idx) == 2:
            angle = math.atan2(float(visited[:, idx[1]].mean()), float(visited[:, idx[0]].mean()))
            fixed[idx[0]], fixed[idx[1]] = math.cos(angle), math.sin(angle)
            held[name] = angle
        else:
            held[name] = float(fixed[idx[0]])
    axes = []
    for name, idx in chosen:
        if len(idx) == 2:
            axes.append(SliceAxis(name, idx, -math.pi, math.pi))
            continue
        i = idx[0]
        lo, hi = spec.observation_low[i], spec.observation_high[i]
        if spec.observation_dim != 2 or not (math.isfinite(lo) and math.isfinite(hi)):
            vlo, vhi = float(visited[:, i].min()), float(visited[:, i].max())
            pad = 0.1 * (vhi - vlo) if vhi > vlo else 0.5
            lo, hi = max(lo, vlo - pad), min(hi, vhi + pad)
        axes.append(SliceAxis(name, idx, float(lo), float(hi)))
    return DecisionSlice(axes=(axes[0], axes[1]), fixed=fixed, held=held)


def policy_actions(policy, observations: torch.Tensor) -> torch.Tensor:
    """The actions of a TorchRL actor at ``observations [*B, D]``: int64 ``[*B]`` or float ``[*B, A]``.

    A one-hot action is turned into its index.
    """
    batch = observations.shape[:-1]
    flat = observations.reshape(-1, observations.shape[-1])
    with torch.no_grad():
        action = policy(TensorDict(observation=flat, batch_size=[flat.shape[0]]))["action"]
    if action.dtype == torch.bool or (not action.is_floating_point() and action.ndim == 2):
        action = action.long().argmax(-1)  # one-hot
    if not action.is_floating_point():
        return action.long().reshape(batch)
    return action.reshape(*batch, -1)


def decision_grid(policy, slice_: DecisionSlice, resolution: int = 200) -> DecisionGrid:
    """The actions of ``policy`` on a ``resolution × resolution`` grid over ``slice_``.

    Example:
        >>> from torchrl_trees.envs import resolve_env
        >>> from torchrl_trees.modules import TreePolicy
        >>> env = resolve_env("mountaincar")
        >>> tree = ObliqueTree(torch.tensor([[0.0, 1.0]]), torch.zeros(1), torch.eye(3)[[0, 2]])
        >>> s = choose_slice(tree, env.spec, torch.zeros(10, 2))
        >>> grid = decision_grid(TreePolicy(tree, env.action_spec), s, resolution=4)
        >>> grid.actions                      # velocity > 0: accelerate right (2)
        tensor([[0, 0, 0, 0],
                [0, 0, 0, 0],
                [2, 2, 2, 2],
                [2, 2, 2, 2]])
    """
    if not isinstance(resolution, int) or resolution < 2:
        raise ValueError(f"resolution must be an int >= 2, got {resolution!r}")
    ax, ay = slice_.axes
    xs = torch.linspace(ax.low, ax.high, resolution)
    ys = torch.linspace(ay.low, ay.high, resolution)
    points = slice_.fixed.to(torch.float32).expand(resolution, resolution, -1).clone()
    ax.assign(points, xs.expand(resolution, resolution))
    ay.assign(points, ys.unsqueeze(1).expand(resolution, resolution))
    return DecisionGrid(xs=xs, ys=ys, points=points, actions=policy_actions(policy, points))


def _image(axis, spec: EnvSpec, slice_: DecisionSlice, grid: DecisionGrid, values: torch.Tensor, **kwargs):
    """``values [R, R]`` over the grid's extent, the slice's axes labelled."""
    extent = (float(grid.xs[0]), float(grid.xs[-1]), float(grid.ys[0]), float(grid.ys[-1]))
    image = axis.imshow(values.numpy(), origin="lower", extent=extent, aspect="auto",
                        interpolation="nearest", **kwargs)
    axis.set_xlabel(axis_label(spec, slice_.axes[0].name))
    axis.set_ylabel(axis_label(spec, slice_.axes[1].name))
    return image


def _draw(axis, spec: EnvSpec, grid: DecisionGrid, slice_: DecisionSlice, limits: tuple[float, float]):
    if spec.discrete:
        return _image(axis, spec, slice_, grid, grid.actions, cmap=action_cmap(spec.n_actions),
                      vmin=-0.5, vmax=spec.n_actions - 0.5)
    return _image(axis, spec, slice_, grid, grid.actions[..., 0], cmap=CONTINUOUS_CMAP,
                  vmin=limits[0], vmax=limits[1])


def _trajectories(axis, slice_: DecisionSlice, visited: torch.Tensor, **kwargs) -> None:
    ax, ay = slice_.axes
    axis.scatter(ax.coordinate(visited).numpy(), ay.coordinate(visited).numpy(), s=0.4, linewidths=0,
                 rasterized=True, **{"c": "k", "alpha": 0.35, **kwargs})


def plot_decision_surfaces(spec: EnvSpec, slice_: DecisionSlice, panels: list[tuple[str, DecisionGrid,
                           torch.Tensor | None]]) -> Figure:
    """Side-by-side decision surfaces, one panel per ``(title, grid, visited observations)``.

    The visited observations (``[N, D]`` or ``None``) are drawn on top as black dots (on a slice:
    projected onto it, whatever their other features).
    """
    width = 4.6 * len(panels) + 1.2
    fig = figure(width, 4.0)
    axes = fig.subplots(1, len(panels), squeeze=False)[0]
    image = None
    limits = (0.0, 1.0) if spec.discrete else action_range(spec, *(grid.actions[..., 0] for _, grid, _ in panels))
    for axis, (title, grid, visited) in zip(axes, panels, strict=True):
        image = _draw(axis, spec, grid, slice_, limits)
        if visited is not None:
            _trajectories(axis, slice_, visited)
        axis.set_title(title, fontsize=10)
    if spec.discrete:
        handles = [Patch(color=image.cmap(a), label=f"{a}: {name}") for a, name in enumerate(spec.action_names)]
        fig.legend(handles=handles, loc="outside right center", fontsize=8, title="action")
    else:
        fig.colorbar(image, ax=list(axes), label=spec.action_names[0])
    suptitle = f"{spec.name}: action over {'the observation box' if not slice_.held else 'a slice'}"
    if any(v is not None for _, _, v in panels):
        suptitle += " (dots: visited test-episode states" + (", projected)" if slice_.held else ")")
    text = suptitle + ("\n" + slice_.caption if slice_.caption else "")
    # one panel alone (a tree explained without its oracle) is narrow: wrap rather than cut the caption
    fig.suptitle("\n".join(textwrap.fill(line, int(width * 14)) for line in text.split("\n")), fontsize=9)
    return fig


def plot_disagreement_map(spec: EnvSpec, slice_: DecisionSlice, oracle: DecisionGrid, tree: DecisionGrid,
                          visited: torch.Tensor, disagree: torch.Tensor, title: str) -> Figure:
    """Where tree and oracle act differently on the slice (shaded), and at the visited states (red dots).

    ``disagree`` is a bool ``[N]`` per visited observation.
    """
    fig = figure(6.0, 4.2)
    axis = fig.subplots()
    if spec.discrete:
        image = _image(axis, spec, slice_, tree, (oracle.actions != tree.actions).float(), cmap="Greys",
                       vmin=0, vmax=2.5)
    else:
        low, high = action_range(spec, oracle.actions[..., 0], tree.actions[..., 0])
        image = _image(axis, spec, slice_, tree, (oracle.actions - tree.actions).abs().amax(-1), cmap="Greys",
                       vmin=0, vmax=high - low)
    _trajectories(axis, slice_, visited[~disagree], c="tab:green", alpha=0.3)
    _trajectories(axis, slice_, visited[disagree], c="tab:red", alpha=0.6)
    handles = [Patch(color="tab:red", label="visited, disagree"), Patch(color="tab:green", label="visited, agree")]
    if spec.discrete:
        handles.insert(0, Patch(color=image.cmap(0.4), label="grid: actions differ"))
    else:
        fig.colorbar(image, ax=axis, label=f"|oracle − tree| ({spec.action_names[0]})")
    axis.legend(handles=handles, fontsize=7, loc="upper left", framealpha=0.8)
    axis.set_title(title + ("\n" + slice_.caption if slice_.caption else ""), fontsize=9)
    return fig
