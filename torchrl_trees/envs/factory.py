"""``make_env`` builds the registry's envs on every backend; ``resolve_env`` turns any env a user
hands the library (registry name, gymnasium id or ``Env``, TorchRL ``EnvBase``, a constructor) into a
spec and a factory, or refuses it with a clear message."""

from __future__ import annotations

import copy
import dataclasses
import functools
import math
import unicodedata
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import torch

from torchrl_trees.envs.batched import BatchedEnv, as_batch_size
from torchrl_trees.envs.classic_control import (
    AcrobotTorchEnv,
    CartPoleTorchEnv,
    MountainCarContinuousTorchEnv,
    MountainCarTorchEnv,
    PendulumTorchEnv,
)
from torchrl_trees.envs.registry import CONTROL_ENVS, ENVS, EnvSpec, get_spec
from torchrl_trees.envs.swingup import CartPoleSwingUpTorchEnv

__all__ = ["BACKENDS", "DEFAULT_NAMES", "TORCH_ENVS", "ResolvedEnv", "make_env", "resolve_env"]

BACKENDS = ("auto", "gym", "torch")

# registry name -> pure-torch batched env class (constructor: batch_size=, device=, seed=).
TORCH_ENVS: dict[str, type[BatchedEnv]] = {
    cls.name: cls
    for cls in (
        AcrobotTorchEnv,
        CartPoleTorchEnv,
        CartPoleSwingUpTorchEnv,
        MountainCarContinuousTorchEnv,
        MountainCarTorchEnv,
        PendulumTorchEnv,
    )
}


def make_env(
    name: str,
    *,
    batch_size: int | Sequence[int] | torch.Size = (),
    backend: str = "auto",
    device: str | torch.device = "cpu",
    seed: int | None = None,
    **kwargs,
):
    """Build the TorchRL environment ``name`` (a key of :data:`torchrl_trees.envs.ENVS`).

    Args:
        name: short environment name, e.g. ``"pendulum"``.
        batch_size: ``()`` for a single env, ``(B,)`` (or ``B``) for ``B`` envs stepped together.
        backend: ``"torch"`` (batched pure-torch implementation), ``"gym"`` (gymnasium, through
            TorchRL's wrappers; batched envs use ``gymnasium.make_vec`` with autoreset disabled), or
            ``"auto"`` (torch where it exists, gym otherwise).
        device: device of the TorchRL env's tensors.
        seed: if given, the env is seeded with it.
        **kwargs: passed to the backend (for ``"gym"`` with a batch: ``vectorization_mode``).

    Discrete actions are categorical (an integer index per env, spec
    :class:`~torchrl.data.Categorical`); continuous actions are float vectors with bounds.

    The torch backend (every env but LunarLander) is a :class:`~torchrl_trees.envs.BatchedEnv`
    (gymnasium's trajectories, partial steps and resets, given initial states: see there).

    Example:
        >>> from torchrl_trees.envs import make_env
        >>> env = make_env("pendulum", backend="gym", seed=0)
        >>> env.rollout(3)["next", "reward"].shape
        torch.Size([3, 1])
    """
    spec = get_spec(name)
    if backend not in BACKENDS:
        raise ValueError(f"unknown backend {backend!r}; valid backends are: {', '.join(BACKENDS)}")
    batch_size = as_batch_size(batch_size)
    if backend == "auto":
        backend = "torch" if spec.name in TORCH_ENVS else "gym"
    if backend == "torch":
        if spec.name not in TORCH_ENVS:
            raise ValueError(
                f"{spec.name!r} has no pure-torch implementation; use backend='gym' (or 'auto'). "
                f"Torch envs exist for: {', '.join(sorted(TORCH_ENVS)) or 'none'}"
            )
        env = TORCH_ENVS[spec.name](batch_size=batch_size, device=device, **kwargs)
    else:
        env = _make_gym_env(spec.gym_id, batch_size, device, **kwargs)
    if seed is not None:
        env.set_seed(seed)
    return env


def _make_gym_env(gym_id: str, batch_size: torch.Size, device, vectorization_mode: str = "sync"):
    import gymnasium as gym
    from torchrl.envs import GymEnv, GymWrapper

    if len(batch_size) == 0:
        env = GymEnv(gym_id, device=device, categorical_action_encoding=True)
    else:
        from gymnasium.vector import AutoresetMode

        # GymEnv(num_envs=...) records wrong data at episode ends; wrap a vector env with autoreset
        # disabled instead (TorchRL resets the finished sub-envs itself).
        vec = gym.make_vec(
            gym_id,
            num_envs=batch_size[0],
            vectorization_mode=vectorization_mode,
            vector_kwargs={"autoreset_mode": AutoresetMode.DISABLED},
        )
        env = GymWrapper(vec, device=device, categorical_action_encoding=True)
    if env.observation_spec["observation"].dtype == torch.float64:  # MuJoCo: float32, as every policy takes
        from torchrl.envs import DoubleToFloat, TransformedEnv

        env = TransformedEnv(env, DoubleToFloat(in_keys=["observation"]))
    return env


# ---------------------------------------------------------------------------------------------------
# resolve_env: any environment a user hands the library, as (EnvSpec, factory)


@dataclass(frozen=True)
class ResolvedEnv:
    """An environment the library can run: its :class:`EnvSpec` and how to build it.

    Attributes:
        spec: the static facts (a registry entry, or one built from the env's spaces).
        kind: ``"registry"`` (one of :data:`~torchrl_trees.envs.ENVS`: the batched torch envs),
            ``"gym"`` (a gymnasium env) or ``"torchrl"`` (a user's TorchRL ``EnvBase``).
        make_one: zero-argument constructor of one fresh, unbatched env with its step limit:
            a ``gymnasium.Env`` (``kind="gym"``) or a TorchRL ``EnvBase`` (``kind="torchrl"``);
            ``None`` for the registry (use :meth:`make`).

    ``spec, factory = resolve_env(...)`` unpacks to the spec and :meth:`make`. Resolved once, it is
    passed on: :func:`resolve_env` returns it as is, and :attr:`action_spec` is built once.

    Example:
        >>> env = resolve_env("cartpole")
        >>> resolve_env(env) is env, env.kind, env.action_spec is env.action_spec
        (True, 'registry', True)
    """

    spec: EnvSpec
    kind: str
    make_one: Callable[[], Any] | None = None

    def make(self, batch_size: int | Sequence[int] | torch.Size = (), seed: int | None = None):
        """A TorchRL env of ``batch_size`` (``()`` or ``(B,)``) copies, seeded with ``seed``.

        Registry: :func:`make_env` (torch backend where it exists). Gymnasium: ``GymWrapper`` of the
        env (a ``SyncVectorEnv`` with autoreset disabled for a batch; TorchRL resets finished
        sub-envs itself), categorical actions. TorchRL: the user's env (a ``SerialEnv`` of copies
        for a batch), its own action encoding.
        """
        if self.kind == "registry":
            return make_env(self.spec.name, batch_size=batch_size, seed=seed)
        batch_size = as_batch_size(batch_size)
        if self.kind == "gym":
            from gymnasium.vector import AutoresetMode, SyncVectorEnv
            from torchrl.envs import GymWrapper

            if len(batch_size) == 0:
                env = self.make_one()
            else:
                env = SyncVectorEnv([self.make_one] * batch_size[0], autoreset_mode=AutoresetMode.DISABLED)
            env = GymWrapper(env, categorical_action_encoding=True)
        else:
            from torchrl.envs import SerialEnv

            env = self.make_one() if len(batch_size) == 0 else SerialEnv(batch_size[0], self.make_one)
        if seed is not None:
            env.set_seed(seed)
        return env

    @functools.cached_property
    def action_spec(self):
        """The TorchRL action spec of one unbatched env (what a policy for it must write), built once
        and shared (do not modify it): from the spec for the registry, else from one :meth:`make`."""
        if self.kind == "registry":
            from torchrl_trees.oracles.actor import default_action_spec  # what make_env's envs take

            return default_action_spec(self.spec)
        env = self.make()
        try:
            return env.action_spec.clone()
        finally:
            env.close()

    def with_names(self, feature_names: Sequence[str] | None = None,
                   action_names: Sequence[str] | None = None) -> ResolvedEnv:
        """This env with other feature and/or action names (checked as :func:`resolve_env` checks
        them); itself when they are the names it has.

        Example:
            >>> resolve_env("pendulum").with_names(action_names=["motor torque"]).spec.action_names
            ('motor torque',)
        """
        return _named(self, _name_list(feature_names, "feature_names"), _name_list(action_names, "action_names"))

    def __iter__(self):
        yield self.spec
        yield self.make


def resolve_env(
    env,
    *,
    reward_threshold: float | None = None,
    max_episode_steps: int | None = None,
    feature_names: Sequence[str] | None = None,
    action_names: Sequence[str] | None = None,
) -> ResolvedEnv:
    """Turn any supported environment into a :class:`ResolvedEnv` (spec + factory), or refuse it.

    Args:
        env: a registry name (``"cartpole"``); a gymnasium id (``"CartPole-v1"`` is the registry's
            cartpole, ``"Acrobot-v1"`` its acrobot; other ids such as ``"LunarLanderContinuous-v3"``
            get a spec built from the env); a gymnasium ``Env`` instance; a TorchRL ``EnvBase``
            instance (``TransformedEnv`` stacks included) with ``batch_size=()``; a zero-argument
            constructor of either; an :class:`EnvSpec`; a :class:`ResolvedEnv` (returned as is, at
            no cost: the library's entry points resolve once and pass it on; with names, as
            :meth:`ResolvedEnv.with_names` renames it).
        reward_threshold: the mean return that counts as solved; default: the registry's, or the
            gymnasium spec's ``reward_threshold``; ``None`` if neither has one.
        max_episode_steps: the step limit; default: the registry's, gymnasium's ``TimeLimit``
            (``spec.max_episode_steps``), or the ``max_steps`` of a TorchRL ``StepCounter``. An env
            with no limit needs this (it then gets a ``TimeLimit`` / ``StepCounter``).
        feature_names: one name per observation dimension (``D`` of them), for the rules of every
            tree fitted on this env (``tree.txt``, ``to_text``, ``to_python``, ``to_dot``) and its
            explanations; default: the registry's, the documented ones of a few gymnasium ids
            (:data:`DEFAULT_NAMES`), else ``obs_0 .. obs_{D-1}``.
        action_names: one name per discrete action (``n``) or per continuous action dimension
            (``A``); default as for ``feature_names`` (``action_0 ..``).

    Names must be distinct, non-empty strings of at most
    :data:`~torchrl_trees.modules.tree.MAX_NAME_LENGTH` characters without line breaks or other
    control characters; a wrong count or a bad name is a ``ValueError`` saying which and how to fix
    it. They reach the trees through the resolved env, so the library's entry points take them from
    it: ``env = resolve_env("Hopper-v5", feature_names=[...], action_names=[...])``, then
    ``distill(oracle, env, ...)``, ``refine(tree, env)``, ``evaluate(policy, env)``,
    ``TreePolicy(tree, env)``. The exports escape every name, whatever it holds.

    A spec built from an env has no angle pairs and, unless named, feature names
    ``obs_0 .. obs_{D-1}`` (``LunarLanderContinuous-v3``: LunarLander's). Supported
    spaces: a flat ``Box`` (TorchRL: a 1-D ``"observation"`` entry) of observations; ``Discrete(n)``
    (TorchRL: ``Categorical``/``OneHot``) or a flat ``Box`` of actions. Anything else
    (``MultiDiscrete``, ``Dict``, images, ...) is refused with a ``ValueError`` here, before any work.

    Example:
        >>> spec, factory = resolve_env("Acrobot-v1")
        >>> spec.name, spec.reward_threshold
        ('acrobot', -100.0)
        >>> resolve_env("LunarLanderContinuous-v3").spec.name   # a registry env's id: the registry's
        'lunarlander_continuous'
        >>> spec, factory = resolve_env("BipedalWalkerHardcore-v3")   # any other id: a spec from the env
        >>> spec.name, spec.action_dim, spec.max_episode_steps, spec.observation_names[:2]
        ('BipedalWalkerHardcore-v3', 4, 2000, ('obs_0', 'obs_1'))
        >>> factory(batch_size=3, seed=0).rollout(2)["observation"].shape
        torch.Size([3, 2, 24])
        >>> resolve_env("CartPole-v0", feature_names=["x", "v", "angle", "spin"]).spec.observation_names
        ('x', 'v', 'angle', 'spin')
    """
    if isinstance(env, ResolvedEnv):
        if reward_threshold is None and max_episode_steps is None:
            return env.with_names(feature_names, action_names)
        raise ValueError(f"{env.spec.name} is already resolved: give its resolve_env call the overrides")
    feature_names = _name_list(feature_names, "feature_names")
    action_names = _name_list(action_names, "action_names")
    return _named(_resolve(env, reward_threshold, max_episode_steps), feature_names, action_names)


DEFAULT_NAMES: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {
    spec.gym_id: (spec.observation_names, spec.action_names) for spec in CONTROL_ENVS.values()
}
"""Documented ``(feature names, action names)`` of the gymnasium ids of :data:`CONTROL_ENVS`: a spec
built from an env of one of these ids (a ``gymnasium.Env`` or constructor, not the id itself, which is
the registry's) gets them when its sizes match (another constructor argument, such as
Hopper's ``exclude_current_positions_from_observation=False``, changes them: then ``obs_i``)."""


def _name_list(names, what: str) -> tuple[str, ...] | None:
    """``names`` as a tuple of distinct, non-empty, bounded strings that cannot forge a line of the
    exported rules (their count is checked against the env by :func:`_named`)."""
    if names is None:
        return None
    from torchrl_trees.modules.tree import _BIDI_CONTROLS, _FORBIDDEN_CATEGORIES, MAX_NAME_LENGTH

    fix = f"pass {what}=[...] as a list of distinct names, one string each"
    if isinstance(names, str | bytes) or not isinstance(names, Sequence):
        raise ValueError(f"{what} must be a list of strings, got {type(names).__name__} "
                         f"{_short(names)}; {fix}")
    names = tuple(names)
    for i, name in enumerate(names):
        if not isinstance(name, str):
            raise ValueError(f"{what}[{i}] is {type(name).__name__} {_short(name)}, not a string; {fix}")
        if not name.strip():
            raise ValueError(f"{what}[{i}] is {name!r}, an empty name; {fix}")
        if len(name) > MAX_NAME_LENGTH:
            raise ValueError(f"{what}[{i}] is {len(name):,} characters long, more than the {MAX_NAME_LENGTH} a "
                             f"name may have ({name[:40]!r}...); shorten it")
        bad = next((c for c in name if unicodedata.category(c) in _FORBIDDEN_CATEGORIES or c in _BIDI_CONTROLS),
                   None)
        if bad is not None:
            raise ValueError(f"{what}[{i}] = {_short(name)} holds the control character {bad!r} "
                             f"(U+{ord(bad):04X}); names may not hold line breaks, tabs or other control "
                             "characters: drop it")
    seen: dict[str, int] = {}
    for i, name in enumerate(names):
        if name in seen:
            raise ValueError(f"{what}[{seen[name]}] and {what}[{i}] are both {name!r}; names must be distinct, "
                             "or no rule could say which one it reads")
        seen[name] = i
    return names


def _short(value) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _named(env: ResolvedEnv, feature_names: tuple[str, ...] | None,
           action_names: tuple[str, ...] | None) -> ResolvedEnv:
    """``env`` with its spec's names replaced (each count checked against the env)."""
    spec, changes = env.spec, {}
    if feature_names is not None:
        if len(feature_names) != spec.observation_dim:
            raise ValueError(f"{spec.name}: {len(feature_names)} feature_names for {spec.observation_dim} "
                             f"observation dimensions; pass one name per dimension (now: "
                             f"{', '.join(spec.observation_names)})")
        changes["observation_names"] = feature_names
    if action_names is not None:
        expected = spec.n_actions if spec.discrete else spec.action_dim
        what = ("discrete actions" if spec.discrete else
                f"dimension{'s' if expected != 1 else ''} of its continuous action")
        if len(action_names) != expected:
            raise ValueError(f"{spec.name}: {len(action_names)} action_names for {expected} {what}; pass one "
                             f"name per {'action' if spec.discrete else 'dimension'} (now: "
                             f"{', '.join(spec.action_names)})")
        changes["action_names"] = action_names
    changes = {k: v for k, v in changes.items() if getattr(spec, k) != v}
    if not changes:
        return env
    return dataclasses.replace(env, spec=dataclasses.replace(spec, **changes))


def _resolve(env, reward_threshold, max_episode_steps) -> ResolvedEnv:
    """:func:`resolve_env` of anything but a :class:`ResolvedEnv`, before any names are applied."""
    if reward_threshold is not None:
        reward_threshold = float(reward_threshold)
        if not math.isfinite(reward_threshold):
            raise ValueError(f"reward_threshold must be a finite number or None, got {reward_threshold!r}")
    if max_episode_steps is not None and (
        isinstance(max_episode_steps, bool) or not isinstance(max_episode_steps, int) or max_episode_steps < 1
    ):
        raise ValueError(f"max_episode_steps must be an int >= 1 or None, got {max_episode_steps!r}")
    if isinstance(env, EnvSpec):
        if env.registered:
            return _registry(env, reward_threshold, max_episode_steps)
        raise ValueError(f"{env.name!r} is not a registry EnvSpec; pass the env itself (its gymnasium "
                         "id, a gymnasium Env, a TorchRL env or a constructor) to resolve_env")
    if isinstance(env, str):
        return _resolve_name(env, reward_threshold, max_episode_steps)
    import gymnasium as gym
    from torchrl.envs import EnvBase

    if isinstance(env, gym.Env | EnvBase):  # before callable(): an EnvBase is callable
        built, make_one = env, functools.partial(copy.deepcopy, env)
    elif callable(env):
        built, make_one = env(), env
        if not isinstance(built, gym.Env | EnvBase):
            raise TypeError(f"the env constructor {env!r} returned a {type(built).__name__}, not a "
                            "gymnasium Env or a TorchRL EnvBase")
    else:
        raise TypeError(
            f"unsupported env {env!r} ({type(env).__name__}); pass a registry name, a gymnasium id, a "
            "gymnasium Env, a TorchRL EnvBase, or a zero-argument constructor of one"
        )
    resolve = _resolve_gym if isinstance(built, gym.Env) else _resolve_torchrl
    return resolve(built, make_one, reward_threshold, max_episode_steps)


def _registry(spec: EnvSpec, reward_threshold, max_episode_steps) -> ResolvedEnv:
    if max_episode_steps is not None and max_episode_steps != spec.max_episode_steps:
        raise ValueError(
            f"{spec.name!r} ({spec.gym_id}) is a registry env with a fixed step limit of "
            f"{spec.max_episode_steps}; drop max_episode_steps=, or wrap the env yourself "
            f"(e.g. gymnasium.make({spec.gym_id!r}, max_episode_steps={max_episode_steps})) and pass that"
        )
    if reward_threshold is not None and reward_threshold != spec.reward_threshold:
        spec = dataclasses.replace(spec, reward_threshold=reward_threshold)
    return ResolvedEnv(spec, "registry")


def _resolve_name(name: str, reward_threshold, max_episode_steps) -> ResolvedEnv:
    spec = ENVS.get(name) or next((spec for spec in ENVS.values() if spec.gym_id == name), None)
    if spec is not None:
        return _registry(spec, reward_threshold, max_episode_steps)
    import gymnasium as gym

    try:
        probe = _make_gym_id(name, max_episode_steps)
    except gym.error.Error as err:
        raise KeyError(
            f"unknown environment {name!r}: neither a registry name (valid names are: "
            f"{', '.join(sorted(ENVS))}) nor a gymnasium id ({type(err).__name__}: {err})"
        ) from None
    try:
        return _resolve_gym(probe, functools.partial(_make_gym_id, name, max_episode_steps),
                            reward_threshold, None, name=name)
    finally:
        probe.close()


def _make_gym_id(gym_id: str, max_episode_steps: int | None):
    """``gymnasium.make(gym_id)`` (with ``max_episode_steps`` if given), no env checker."""
    import gymnasium as gym

    kwargs = {} if max_episode_steps is None else {"max_episode_steps": max_episode_steps}
    return gym.make(gym_id, disable_env_checker=True, **kwargs)


def _checked(make_one, name: str, shape: tuple[int, ...]):
    """``make_one()`` wrapped so that an observation of another shape than the space's is refused,
    naming the env, wherever it is stepped (a vector env would fail with numpy's "Output array
    is the wrong shape")."""
    import gymnasium as gym
    import numpy as np

    def check(obs, where: str):
        if np.shape(obs) != shape:
            raise ValueError(f"env {name!r} returned an observation of shape {np.shape(obs)} from {where}; "
                             f"its observation_space says {shape}. Fix the env's observations or its "
                             "observation_space")
        return obs

    class CheckedObservation(gym.Wrapper):
        def reset(self, **kwargs):
            obs, info = self.env.reset(**kwargs)
            return check(obs, "reset()"), info

        def step(self, action):
            obs, *rest = self.env.step(action)
            return check(obs, "step()"), *rest

    return CheckedObservation(make_one())


def _refuse(what: str, env_name: str, found: str, supported: str) -> None:
    raise ValueError(f"{env_name}: unsupported {what} {found}; torchrl_trees supports {supported}. "
                     "Wrap the env so that it has one (e.g. a FlattenObservation wrapper for "
                     "observations) or pick another env")


def _floats(values) -> tuple[float, ...]:
    """A bound (numpy array or tensor) as a flat tuple of Python floats (exact: float32 and float64
    values are Python floats)."""
    return tuple(float(v) for v in values.reshape(-1).tolist())


def _resolve_gym(env, make_one, reward_threshold, max_episode_steps, name: str | None = None):
    import gymnasium as gym

    gym_spec = env.spec
    gym_id = gym_spec.id if gym_spec is not None else None
    name = name or gym_id or type(env.unwrapped).__name__
    obs_space, act_space = env.observation_space, env.action_space
    if not (isinstance(obs_space, gym.spaces.Box) and len(obs_space.shape) == 1):
        _refuse("observation space", name, repr(obs_space), "a flat Box of shape (D,)")
    if isinstance(act_space, gym.spaces.Discrete):
        if int(act_space.start) != 0:
            _refuse("action space", name, f"{act_space!r} (start={int(act_space.start)})",
                    "Discrete(n) starting at 0 or a flat Box")
        actions = int(act_space.n)
    elif isinstance(act_space, gym.spaces.Box) and len(act_space.shape) == 1:
        actions = _floats(act_space.low), _floats(act_space.high)
    else:
        _refuse("action space", name, repr(act_space), "Discrete(n) or a flat Box of shape (A,)")
    return _resolve_generic(
        "gym", make_one, name, gym_id, getattr(gym_spec, "max_episode_steps", None),
        getattr(gym_spec, "reward_threshold", None), (_floats(obs_space.low), _floats(obs_space.high)),
        actions, reward_threshold, max_episode_steps,
    )


def _torchrl_limit(env) -> tuple[int | None, str | None, float | None]:
    """``(step limit, gymnasium id, gymnasium reward threshold)`` found in a TorchRL env, if any.

    The limit is the smallest ``StepCounter(max_steps=...)`` of a ``TransformedEnv`` stack and the
    ``TimeLimit`` of a wrapped gymnasium env.
    """
    from torchrl.envs import Compose, StepCounter, TransformedEnv

    limits = []
    while isinstance(env, TransformedEnv):
        transforms = env.transform if isinstance(env.transform, Compose) else [env.transform]
        limits += [t.max_steps for t in transforms if isinstance(t, StepCounter) and t.max_steps]
        env = env.base_env
    gym_spec = getattr(getattr(env, "_env", None), "spec", None)
    gym_id = getattr(gym_spec, "id", None)
    if getattr(gym_spec, "max_episode_steps", None):
        limits.append(gym_spec.max_episode_steps)
    threshold = getattr(gym_spec, "reward_threshold", None)
    return (min(limits) if limits else None), gym_id, threshold


def _resolve_torchrl(env, make_one, reward_threshold, max_episode_steps):
    from torchrl.data import Bounded, Categorical, Composite, OneHot, Unbounded

    def bounds(spec) -> tuple[tuple[float, ...], tuple[float, ...]]:
        if isinstance(spec, Bounded):
            return _floats(spec.space.low), _floats(spec.space.high)
        return (-math.inf,) * spec.shape[0], (math.inf,) * spec.shape[0]

    limit, gym_id, gym_threshold = _torchrl_limit(env)
    base = env.base_env if hasattr(env, "base_env") else env
    name = gym_id or type(base).__name__
    if tuple(env.batch_size) != ():
        raise ValueError(
            f"{name}: the TorchRL env has batch_size={tuple(env.batch_size)}; pass an unbatched env "
            "(batch_size=()) or its constructor: torchrl_trees steps as many copies as it needs"
        )
    obs_spec = env.observation_spec
    if "observation" not in obs_spec.keys():
        _refuse("observation spec", name, f"with keys {list(obs_spec.keys(True))}",
                "an 'observation' entry of shape (D,) (rename the key with RenameTransform)")
    obs = obs_spec["observation"]
    if isinstance(obs, Composite) or len(obs.shape) != 1 or obs.domain != "continuous":
        _refuse("observation spec", name, f"'observation' {type(obs).__name__} of shape "
                f"{tuple(obs.shape)}", "a flat continuous 'observation' of shape (D,)")
    action = env.action_spec
    if isinstance(action, Categorical | OneHot) and type(action) in (Categorical, OneHot):
        actions = int(action.space.n)
        if tuple(action.shape) != (() if isinstance(action, Categorical) else (actions,)):
            _refuse("action spec", name, f"{type(action).__name__} of shape {tuple(action.shape)}",
                    "one discrete action (Categorical of shape () or OneHot of shape (n,))")
    elif isinstance(action, Bounded | Unbounded) and action.domain == "continuous" and len(action.shape) == 1:
        actions = bounds(action)
    else:
        _refuse("action spec", name, f"{type(action).__name__} of shape {tuple(action.shape)}",
                "Categorical, OneHot, or a flat continuous Bounded/Unbounded spec")
    return _resolve_generic("torchrl", make_one, name, gym_id, limit, gym_threshold, bounds(obs), actions,
                            reward_threshold, max_episode_steps)


def _with_time_limit(make_one, max_episode_steps: int):
    """A gymnasium env of ``make_one()`` truncated after ``max_episode_steps`` steps."""
    from gymnasium.wrappers import TimeLimit

    return TimeLimit(make_one(), max_episode_steps=max_episode_steps)


def _with_step_counter(make_one, max_episode_steps: int):
    from torchrl.envs import StepCounter, TransformedEnv

    return TransformedEnv(make_one(), StepCounter(max_steps=max_episode_steps))


_NO_LIMIT = {
    "gym": "env has no step limit (no TimeLimit wrapper, no spec.max_episode_steps)",
    "torchrl": "TorchRL env has no step limit (no StepCounter(max_steps=...), no gymnasium TimeLimit)",
}


def _resolve_generic(kind: str, make_one, name: str, gym_id: str | None, limit: int | None,
                     env_threshold: float | None, observations, actions, reward_threshold,
                     max_episode_steps) -> ResolvedEnv:
    """The :class:`ResolvedEnv` of a checked gymnasium or TorchRL env outside the registry.

    ``limit``, ``env_threshold``: what the env itself says (or ``None``); ``observations``: the
    ``(low, high)`` bounds; ``actions``: ``n`` discrete actions or the ``(low, high)`` bounds of
    continuous ones. A ``max_episode_steps`` tighter than ``limit`` wraps ``make_one``.
    """
    if max_episode_steps is not None and (limit is None or max_episode_steps < limit):
        wrap = _with_time_limit if kind == "gym" else _with_step_counter
        make_one = functools.partial(wrap, make_one, max_episode_steps)
        limit = max_episode_steps
    if limit is None:
        raise ValueError(f"{name}: the {_NO_LIMIT[kind]}; pass max_episode_steps=... so that episodes end")
    if reward_threshold is None and env_threshold is not None:
        reward_threshold = float(env_threshold)
    d = len(observations[0])
    if kind == "gym":
        make_one = functools.partial(_checked, make_one, name, (d,))
    discrete = isinstance(actions, int)
    n_out = actions if discrete else len(actions[0])
    feature_names = tuple(f"obs_{i}" for i in range(d))
    action_names = tuple(f"action_{i}" for i in range(n_out))
    documented = DEFAULT_NAMES.get(gym_id or "")
    if documented is not None and (len(documented[0]), len(documented[1])) == (d, n_out):
        feature_names, action_names = documented
    spec = EnvSpec(
        name=name, gym_id=gym_id, reward_threshold=reward_threshold, max_episode_steps=int(limit),
        observation_names=feature_names, observation_low=observations[0],
        observation_high=observations[1], discrete=discrete, action_names=action_names,
        action_low=() if discrete else actions[0], action_high=() if discrete else actions[1],
    )
    return ResolvedEnv(spec, kind, make_one)
