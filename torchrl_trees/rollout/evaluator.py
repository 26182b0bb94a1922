"""``evaluate``: check the arguments, pick the runner (:func:`select_runner`), run it."""

from __future__ import annotations

import logging

import torch

from torchrl_trees.envs import resolve_env
from torchrl_trees.native.threads import torch_threads
from torchrl_trees.rollout.envpool_env import EnvPoolRunner
from torchrl_trees.rollout.fused import FusedRunner
from torchrl_trees.rollout.gym_env import GymRunner
from torchrl_trees.rollout.runner import EvaluationResult, Runner
from torchrl_trees.rollout.torch_env import TorchRunner
from torchrl_trees.rollout.torchrl_env import TorchRLRunner

logger = logging.getLogger(__name__)

VECTORIZATIONS = ("sync", "async")
#: the runners ``backend=`` names
RUNNERS: dict[str, Runner] = {r.name: r for r in (TorchRunner(), FusedRunner(), GymRunner(), EnvPoolRunner())}
BACKENDS = ("auto", *RUNNERS)
#: ``backend="auto"``: the first of these that runs the policy on the env (and on this machine)
AUTO: tuple[Runner, ...] = (RUNNERS["fused"], RUNNERS["torch"], RUNNERS["gym"], TorchRLRunner())


def check_backend(backend: str, env) -> None:
    """Refuse a ``backend`` that cannot run ``env`` (anything :func:`~torchrl_trees.envs.resolve_env`
    takes) before any policy exists: ``ValueError`` (``ImportError`` for EnvPool when it is not
    installed) saying what to use instead.

    >>> check_backend("fused", "lunarlander")
    Traceback (most recent call last):
    ...
    ValueError: backend='fused' runs the registry's ...; lunarlander has no fused kernel, use backend='auto'
    """
    _named(backend, resolve_env(env))


def _named(backend: str, env) -> Runner | None:
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
    if backend == "auto":
        return None
    if env.kind != "registry" and not RUNNERS[backend].custom_envs:
        envpool = "; backend='envpool' runs the gymnasium ids EnvPool has" if env.kind == "gym" else ""
        raise ValueError(f"{env.spec.name} is not a registry env: it runs on its own implementation, "
                         f"backend must be 'auto', got {backend!r}{envpool}")
    if (why := RUNNERS[backend].supports_env(env)) is not None:
        raise ValueError(why)
    return RUNNERS[backend]


def select_runner(backend: str, policy, env, device: str | torch.device = "cpu") -> Runner:
    """The runner that evaluates ``policy`` on ``env`` (anything :func:`~torchrl_trees.envs.resolve_env`
    takes) and ``device`` for ``backend``.

    ``"auto"``: the first of :data:`AUTO` that supports them (the fused kernel not compiled: a
    warning once per process, then the next). A named backend: its runner, or a ``ValueError``
    with the runner's reason and the fix (``RuntimeError``: not on this machine).

    >>> select_runner("auto", None, "lunarlander")
    GymRunner()
    >>> select_runner("fused", None, "cartpole")
    Traceback (most recent call last):
    ...
    ValueError: backend='fused' runs a TreePolicy ...; here the policy is a NoneType; ... Use backend='auto' or 'torch'
    """
    env = resolve_env(env)
    runner = _named(backend, env)
    if runner is None:
        return next(r for r in AUTO if r.supports(policy, env, device) is None and r.unavailable(warn=True) is None)
    if (why := runner.supports(policy, env, device)) is not None:
        raise ValueError(why)
    if (why := runner.unavailable()) is not None:
        raise RuntimeError(f"backend={backend!r}: {why}")
    return runner


def episodes_backend(backend: str, policy, env, device: str | torch.device = "cpu") -> str:
    """The backend that runs ``policy`` on ``backend``'s episodes: ``backend``, or its runner's
    :attr:`~torchrl_trees.rollout.Runner.twin` if that cannot run ``policy`` (how ``distill`` tests its
    oracle on the trees' test episodes).

    >>> episodes_backend("fused", None, "cartpole"), episodes_backend("gym", None, "cartpole")
    ('torch', 'gym')
    """
    runner = RUNNERS.get(backend)
    if runner is None or runner.twin is None or runner.supports(policy, resolve_env(env), device) is None:
        return backend
    return runner.twin


SEARCH_BACKENDS = (*BACKENDS, "test")
"""What ``search_backend=`` takes: a backend of :data:`BACKENDS`, or ``"test"`` (the test's own)."""


def search_backend(search: str, backend: str, env) -> str:
    """The backend of a search's episodes (ITER's selection, the re-selection, refinement) when its
    test runs on ``backend``.

    ``search="auto"``: EnvPool where the test's ``backend`` is ``"auto"``, the env has no torch
    implementation (``"auto"`` would step it in gymnasium: LunarLander, the MuJoCo and Box2D control
    tasks) and EnvPool is installed and has it: several times faster, with gymnasium still the test
    (EnvPool's physics is its own build, its returns agree with gymnasium's in distribution, not
    step for step). Otherwise ``backend``. ``"test"``: ``backend``, always (every episode in one
    simulator). A named backend: that backend.

    >>> search_backend("auto", "auto", "cartpole"), search_backend("test", "gym", "lunarlander")
    ('auto', 'gym')
    """
    if search not in SEARCH_BACKENDS:
        raise ValueError(f"search_backend must be one of {SEARCH_BACKENDS}, got {search!r}")
    if search == "test":
        return backend
    if search != "auto":
        return search
    env = resolve_env(env)
    if backend != "auto" or (env.kind == "registry" and RUNNERS["torch"].supports_env(env) is None):
        return backend
    try:
        return "envpool" if RUNNERS["envpool"].supports_env(env) is None else backend
    except ImportError:  # the envpool extra is not installed
        return backend


def evaluate(
    policy,
    env_name,
    *,
    episodes: int,
    seed: int,
    record_observations: bool = True,
    backend: str = "auto",
    vectorization: str = "sync",
    num_workers: int | None = None,
    device: str | torch.device = "cpu",
    progress: bool = True,
    num_threads: int | None = 1,
) -> EvaluationResult:
    """Run ``episodes`` complete episodes per ensemble member of ``policy`` in one batched rollout.

    Every member runs on the same ``E`` initial states (common random numbers, which makes picking
    the best of ``T`` trees fair), all ``T × E`` envs together, each exactly one episode.

    Args:
        policy: a ``TensorDictModule`` reading ``"observation"`` and writing ``"action"`` (a
            ``TreePolicy``, an oracle, any TorchRL actor), used deterministically as given. If it
            holds an ensemble of ``T`` trees (see :func:`~torchrl_trees.rollout.policy_ensemble_size`),
            it is called on observations ``[T, E, D]`` and must return actions ``[T, E]`` (discrete)
            or ``[T, E, A]``; otherwise on ``[E, D]``.
        env_name: a key of :data:`torchrl_trees.envs.ENVS`, or any env :func:`~torchrl_trees.envs.resolve_env`
            accepts (gymnasium id or ``Env``, TorchRL ``EnvBase``, a constructor, a ``ResolvedEnv``).
        episodes: ``E``, episodes per member (every member gets the same ``E`` initial states).
        seed: fixes the ``E`` initial states alone (same ``seed`` and ``episodes``: same episodes).
            The torch and fused backends draw them with the torch env's generator, the others seed
            each env with :func:`~torchrl_trees.rollout.episode_seeds`: for one seed the two run
            different episodes from the same distribution. Use seeds a training run never used.
        record_observations: also return the visited observations (see :class:`EvaluationResult`).
        backend: ``"auto"`` (see :func:`select_runner`) or a key of :data:`RUNNERS`: ``"torch"``,
            ``"fused"``, ``"gym"`` (the yardstick for oracles), ``"envpool"``; one runner class each
            in :mod:`torchrl_trees.rollout`. Envs outside the registry take ``"auto"``, and
            ``"envpool"`` where EnvPool has the gymnasium id (:func:`~torchrl_trees.rollout.envpool_env.envpool_task`).
        vectorization: for the gym backend, ``"sync"`` (in this process) or ``"async"``
            (``num_workers`` worker processes; needs a ``__main__`` guard in scripts).
        num_workers: worker processes for ``vectorization="async"``, EnvPool's or the fused
            kernel's threads (default: the cores this process may run on).
        device: device of the torch env and of the observations handed to the policy.
        progress: show a tqdm bar (it appears only if the evaluation takes more than 2 s).
        num_threads: torch intra-op threads during the rollout, as in :func:`~torchrl_trees.distillation.distill`
            (restored afterwards; ``None``: leave torch's setting alone): one is fastest for its many
            small tensor ops (:func:`~torchrl_trees.native.threads.torch_threads`); results do not depend on it.

    Returns:
        An :class:`EvaluationResult` with ``returns`` and ``lengths`` ``[T, E]`` (``T = 1`` for a
        plain actor).

    Raises:
        ValueError: for bad arguments, a backend that cannot run the policy or env (with the fix),
            an invalid action (:func:`~torchrl_trees.envs.check_action`) or a wrong-sized or
            non-finite observation or reward.

    Example:
        >>> import torch
        >>> from tensordict.nn import TensorDictModule
        >>> push_right = TensorDictModule(
        ...     lambda obs: torch.ones(obs.shape[:-1], dtype=torch.int64),
        ...     in_keys=["observation"], out_keys=["action"])
        >>> result = evaluate(push_right, "cartpole", episodes=5, seed=0)
        >>> result.returns.shape, bool((result.returns < 20).all())
        (torch.Size([1, 5]), True)
        >>> evaluate(push_right, "cartpole", episodes=5, seed=0, backend="gym").returns.shape
        torch.Size([1, 5])
    """
    env = resolve_env(env_name)
    if not isinstance(episodes, int) or isinstance(episodes, bool) or episodes < 1:
        raise ValueError(f"episodes must be a positive int, got {episodes!r}")
    if vectorization not in VECTORIZATIONS:
        raise ValueError(f"vectorization must be one of {VECTORIZATIONS}, got {vectorization!r}")
    runner = select_runner(backend, policy, env, device)
    with torch_threads(num_threads):  # checks num_threads
        result = runner.run(policy, env, episodes=episodes, seed=seed, record=record_observations, device=device,
                            num_workers=num_workers, vectorization=vectorization, progress=progress)
    logger.info("evaluated %s (%s): %d members x %d episodes, mean returns %s", env.spec.name, runner.name,
                result.ensemble_size, episodes, [round(float(r), 2) for r in result.mean_return])
    return result
