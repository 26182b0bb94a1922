"""``EnvPoolRunner`` (``backend="envpool"``, opt-in). EnvPool's ``step(actions, env_ids)`` steps only
the given envs, also in its synchronous mode, so a finished env is simply never sent again (EnvPool
would auto-reset it and start an episode nobody uses).

It runs a registry env EnvPool has (by its gymnasium id) and any gymnasium env outside the registry
that is gymnasium's own implementation of a task EnvPool has (:func:`envpool_task`): built by
``gymnasium.make`` from a registered id with that id's arguments, wrapped in nothing but
gymnasium's ``TimeLimit`` / ``OrderEnforcing`` / ``PassiveEnvChecker`` (``LunarLanderContinuous-v3``,
``BipedalWalker-v3``, the MuJoCo ``Hopper-v5``, ``HalfCheetah-v5``, ...). Its step limit is the resolved
spec's ``max_episode_steps`` (or a tighter ``TimeLimit`` inside the env; EnvPool's own
``max_episode_steps``, reported as truncation as gymnasium's ``TimeLimit`` does), its seeds EnvPool's ``env_seed = episode_seeds(seed, E)[e] >> 1``.

Differences from gymnasium (checked in ``tests/envs/test_envpool.py``): the C++ physics and random
draws differ, so one seed gives different episodes on the two (same distribution of returns and
lengths, tested statistically on LunarLander-v3, LunarLanderContinuous-v3, CartPole and, where
gymnasium's MuJoCo is installed, MuJoCo tasks); observations are handed to the policy as
``float32`` (LunarLander's leg contacts 0.0 or 1.0); continuous actions are passed in the dtype of
EnvPool's action space (``float64`` for MuJoCo).
"""

from __future__ import annotations

import inspect
import weakref
from collections.abc import Sequence

import numpy as np

from torchrl_trees.native.threads import available_cpus
from torchrl_trees.rollout.loop import NumpyPool, SteppedRunner
from torchrl_trees.rollout.runner import episode_seeds


def import_envpool():
    """The ``envpool`` module; a clear ``ImportError`` naming the install command if it is missing."""
    try:
        import envpool
    except ImportError as err:
        raise ImportError('the envpool backend needs the envpool package: pip install "envpool>=1.2.5,<1.3"  '
                          '(or pip install "torchrl-trees[envpool]")') from err
    return envpool


#: gymnasium's wrappers that ``gymnasium.make`` adds; EnvPool does what they do (its step limit is
#: set from the resolved spec), so an env wrapped in these alone runs on EnvPool
_MAKE_WRAPPERS = ("TimeLimit", "OrderEnforcing", "PassiveEnvChecker")
_EXAMPLES = "LunarLanderContinuous-v3, BipedalWalker-v3, Hopper-v5, HalfCheetah-v5"
_TASKS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()  # ResolvedEnv -> (task, why not)


def envpool_task(env) -> tuple[str | None, str | None]:
    """``(task id, None)``: the EnvPool task that runs the :class:`~torchrl_trees.envs.ResolvedEnv`
    ``env``; ``(None, why)``: EnvPool cannot run it, the reason naming what to use instead.

    A registry env runs under its gymnasium id. A gymnasium env (``kind="gym"``) is looked at once
    (one env from its ``make_one``, the answer is kept for this ``ResolvedEnv``): it must come from
    ``gymnasium.make`` of an id gymnasium registers with its own implementation
    (``gymnasium.envs.*``), wrapped in nothing but gymnasium's make-time wrappers, with the arguments
    of an id EnvPool has: the id itself, or another id of the same constructor
    (``gymnasium.make("LunarLander-v3", continuous=True)`` is ``"LunarLanderContinuous-v3"``);
    arguments equal to the constructor's defaults count as not given. EnvPool's observation and
    action spaces must agree with the spec (sizes, the action bounds). TorchRL envs are refused.

    Example:
        >>> from torchrl_trees.envs import resolve_env
        >>> envpool_task(resolve_env("LunarLanderContinuous-v3"))  # doctest: +SKIP
        ('LunarLanderContinuous-v3', None)
    """
    return _lookup(env)[:2]


def _lookup(env) -> tuple[str | None, str | None, int]:
    """:func:`envpool_task` and the step limit to give EnvPool (the spec's, or a tighter ``TimeLimit``
    inside the env)."""
    limit = env.spec.max_episode_steps
    if env.kind == "registry":
        if env.spec.gym_id not in import_envpool().list_all_envs():
            return None, (f"EnvPool has no {env.spec.gym_id!r} ({env.spec.name}); use backend='auto' or 'gym' "
                          "for this env"), limit
        return env.spec.gym_id, None, limit
    if env.kind != "gym":
        return None, (f"{env.spec.name} is a TorchRL env; EnvPool runs gymnasium ids (pass the id itself, "
                      f"e.g. {env.spec.gym_id or 'LunarLanderContinuous-v3'!r}), use backend='auto' for this env"), limit
    try:
        return _TASKS[env]
    except (KeyError, TypeError):
        pass
    found = _gym_task(env)
    try:
        _TASKS[env] = found
    except TypeError:  # not hashable or weakly referenceable: ask again next time
        pass
    return found


def _gym_task(env) -> tuple[str | None, str | None, int]:
    import gymnasium as gym

    envpool = import_envpool()
    name, use, limit = env.spec.name, "use backend='auto' (gymnasium) for this env", env.spec.max_episode_steps
    probe = env.make_one()
    try:
        wrappers, inner = [], probe
        while isinstance(inner, gym.Wrapper):
            wrappers.append(type(inner))
            if isinstance(inner, gym.wrappers.TimeLimit):
                limit = min(limit, int(inner._max_episode_steps))
            inner = inner.env
        made = _made_as(inner.unwrapped)
    finally:
        probe.close()
    if made is None:
        return None, (f"{name} is not made by gymnasium.make from a registered id, so EnvPool cannot tell "
                      f"which task it is (EnvPool runs gymnasium ids such as {_EXAMPLES}); {use}"), limit
    foreign = [w.__name__ for w in wrappers if not _make_time_wrapper(w)]
    if foreign:
        return None, (f"{name} is wrapped in {', '.join(foreign)}, which EnvPool cannot apply (it runs "
                      f"the env as gymnasium.make makes it); {use}"), limit
    task, why = _task_of(*made, limit, set(envpool.list_all_envs()))
    if task is None:
        return None, f"{why}; {use}", limit
    mismatch = _space_mismatch(env.spec, envpool.make_spec(task))
    if mismatch is not None:
        return None, f"EnvPool's {task!r} {mismatch}; {use}", limit
    return task, None, limit


def _made_as(unwrapped) -> tuple[str | None, str, dict] | None:
    """``(gymnasium id or None, entry point, constructor arguments)`` of a gymnasium env, or ``None``.

    From the spec ``gymnasium.make`` gives the env; a copy of an env that pickles through
    ``EzPickle`` (Box2D, MuJoCo: ``copy.deepcopy`` rebuilds it) has lost it, and its class and
    recorded constructor arguments say the same.
    """
    import gymnasium as gym

    spec = unwrapped.spec
    if spec is not None and spec.id in gym.registry and isinstance(spec.entry_point, str):
        return spec.id, spec.entry_point, dict(spec.kwargs)
    args, kwargs = getattr(unwrapped, "_ezpickle_args", None), getattr(unwrapped, "_ezpickle_kwargs", None)
    if args is None or kwargs is None:
        return None
    cls = type(unwrapped)
    try:
        bound = inspect.signature(cls.__init__).bind(unwrapped, *args, **kwargs)
    except (TypeError, ValueError):
        return None
    arguments = {k: v for k, v in list(bound.arguments.items())[1:]}  # without self
    return None, f"{cls.__module__}:{cls.__name__}", arguments


def _make_time_wrapper(wrapper: type) -> bool:
    if wrapper.__module__.startswith("gymnasium.wrappers") and wrapper.__name__ in _MAKE_WRAPPERS:
        return True
    # resolve_env's shape check of every observation (envs.factory._checked): no change to the env
    return wrapper.__module__ == "torchrl_trees.envs.factory" and wrapper.__name__ == "CheckedObservation"


def _task_of(gym_id: str | None, entry_point: str, kwargs: dict, limit: int,
             envpool_ids: set[str]) -> tuple[str | None, str | None]:
    """The EnvPool task of a gymnasium env made by ``entry_point(**kwargs)`` (from ``gym_id``, if known)."""
    import gymnasium as gym

    shown = repr(gym_id) if gym_id is not None else entry_point
    if not entry_point.startswith("gymnasium.envs."):
        return None, (f"{shown} is not one of gymnasium's own envs ({entry_point}); EnvPool reimplements "
                      f"gymnasium's, such as {_EXAMPLES}")
    given = _effective_kwargs(entry_point, kwargs)
    same = [task for task, spec in gym.registry.items()
            if task in envpool_ids and spec.entry_point == entry_point
            and _effective_kwargs(spec.entry_point, spec.kwargs) == given]
    if gym_id in same:
        return gym_id, None
    if same:  # another id of the same constructor and arguments: the same version, else the same limit
        version = (gym_id or "").split("-")[-1]
        return min(same, key=lambda task: (task.split("-")[-1] != version,
                                           gym.registry[task].max_episode_steps != limit, task)), None
    if gym_id is None or gym_id not in envpool_ids:
        return None, f"EnvPool has no {shown} (it has gymnasium ids such as {_EXAMPLES})"
    default = _effective_kwargs(entry_point, gym.registry[gym_id].kwargs)
    extra = {k: v for k, v in given.items() if k not in default or not _equal(default[k], v)}
    return None, f"{shown} is made with the arguments {extra}, and EnvPool's {shown} takes the registered ones"


def _effective_kwargs(entry_point: str, kwargs: dict) -> dict:
    """``kwargs`` without ``render_mode`` and without the arguments equal to the constructor's defaults."""
    from gymnasium.envs.registration import load_env_creator

    kwargs = {k: v for k, v in kwargs.items() if k != "render_mode"}
    try:
        params = inspect.signature(load_env_creator(entry_point)).parameters
    except Exception:  # e.g. gymnasium's MuJoCo not installed: compare the arguments as given
        return kwargs
    defaults = {k: p.default for k, p in params.items() if p.default is not inspect.Parameter.empty}
    return {k: v for k, v in kwargs.items() if k not in defaults or not _equal(defaults[k], v)}


def _equal(a, b) -> bool:
    try:
        return bool(a == b)
    except (TypeError, ValueError):  # arrays: elementwise
        return False


def _space_mismatch(spec, envpool_spec) -> str | None:
    """Why EnvPool's spaces disagree with the resolved ``spec``, or ``None``."""
    obs, act = envpool_spec.gymnasium_observation_space, envpool_spec.gymnasium_action_space
    if tuple(obs.shape) != (spec.observation_dim,):
        return f"observes {tuple(obs.shape)} where the env observes ({spec.observation_dim},)"
    if spec.discrete:
        if getattr(act, "n", None) != spec.n_actions:
            return f"has the actions {act} where the env has Discrete({spec.n_actions})"
        return None
    if hasattr(act, "n") or tuple(act.shape) != (spec.action_dim,):
        return f"has the actions {act} where the env has a Box of shape ({spec.action_dim},)"
    if not (np.allclose(act.low, spec.action_low, rtol=1e-6, atol=0)
            and np.allclose(act.high, spec.action_high, rtol=1e-6, atol=0)):
        return (f"has the action bounds {act.low.tolist()}..{act.high.tolist()} where the env has "
                f"{list(spec.action_low)}..{list(spec.action_high)}")
    return None


class EnvPoolRunner(SteppedRunner):
    """``n = T × E`` envs of the EnvPool task :func:`envpool_task` finds in an :class:`EnvPoolPool`,
    several times faster than gymnasium for Box2D and MuJoCo physics. Without EnvPool installed
    :meth:`supports_env` raises the ``ImportError`` that names the install command.

    Example:
        >>> from torchrl_trees.envs import resolve_env
        >>> EnvPoolRunner().supports_env(resolve_env("cartpole_swingup"))  # doctest: +SKIP
        "EnvPool has no 'CartPoleSwingUp-v1' (cartpole_swingup); use backend='auto' or 'gym' for this env"
    """

    name = "envpool"
    custom_envs = True

    def supports_env(self, env):
        return envpool_task(env)[1]

    def start(self, env, n, episodes, seed, *, num_workers, **_):
        task, why, limit = _lookup(env)
        if task is None:
            raise ValueError(why)
        seeds = (episode_seeds(seed, episodes) >> 1).tolist() * (n // episodes)  # int32 seeds
        pool = EnvPoolPool(task, seeds, num_threads=num_workers, max_episode_steps=limit)
        return NumpyPool(pool, env.spec, n)


class EnvPoolPool:
    """``len(seeds)`` EnvPool envs of one task (``"LunarLander-v3"``, ``"Hopper-v5"``); env ``i`` runs
    one episode from its ``env_seed`` ``seeds[i]`` (ints in ``0 .. 2**31 - 1``), truncated after
    ``max_episode_steps`` (default: EnvPool's for the task), on ``num_threads`` threads (default:
    the cores this process may use). ``reset`` and ``step`` as
    :class:`~torchrl_trees.envs._gym_pool.GymEnvPool`'s (actions ``[N]`` or ``[N, A]``, observations
    ``float32``); stepping an env after its episode ended raises a ``RuntimeError``.
    """

    def __init__(self, task_id: str, seeds: Sequence[int], *, num_threads: int | None = None,
                 max_episode_steps: int | None = None):
        self.n = len(seeds)
        if num_threads is None:
            num_threads = available_cpus()
        if not isinstance(num_threads, int) or isinstance(num_threads, bool) or num_threads < 1:
            raise ValueError(f"num_threads must be a positive int, got {num_threads!r}")
        limit = {} if max_episode_steps is None else {"max_episode_steps": int(max_episode_steps)}
        self.env = import_envpool().make(
            task_id, env_type="gymnasium", num_envs=self.n, batch_size=self.n, seed=0,
            env_seed=[int(s) for s in seeds], num_threads=min(num_threads, self.n), **limit,
        )
        self.discrete = hasattr(self.env.action_space, "n")
        self.action_dtype = np.int32 if self.discrete else self.env.action_space.dtype
        self._obs: np.ndarray | None = None
        self._done = np.zeros(self.n, dtype=bool)

    def reset(self) -> np.ndarray:
        obs, _ = self.env.reset()
        self._obs = np.asarray(obs, dtype=np.float32).copy()
        self._done[:] = False
        return self._obs.copy()

    def step(self, actions, active: np.ndarray):
        if self._obs is None:
            raise RuntimeError("call reset() before step()")
        if (active & self._done).any():
            raise RuntimeError("an env was stepped after its episode ended (EnvPool would auto-reset it)")
        reward = np.zeros(self.n, dtype=np.float64)
        done = np.zeros(self.n, dtype=bool)
        ids = np.flatnonzero(active).astype(np.int32)
        if len(ids):
            actions = np.asarray(actions)[ids].astype(self.action_dtype)
            obs, r, term, trunc, info = self.env.step(actions, ids)
            at = np.asarray(info["env_id"])  # results come back per env id
            self._obs[at] = obs
            reward[at] = r
            done[at] = np.logical_or(term, trunc)
            self._done |= done
        return self._obs.copy(), reward, done

    def close(self) -> None:
        close = getattr(self.env, "close", None)
        if close is not None:
            close()
