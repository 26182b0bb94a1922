"""The fused tree rollout (``rollout.c``) of :class:`~torchrl_trees.rollout.FusedRunner`: observe,
route, step in one C loop per episode, the episodes split between threads. A step costs tens of
nanoseconds instead of the microseconds of a batched tensor step's op dispatch.

The initial states are ``backend="torch"``'s, the dynamics its envs' expression by expression: they
differ only where libm's ``sin``/``cos`` and torch's differ in the last bit, or where a projection
``w·x`` lies within float32 rounding of its threshold (computed here in float64); in the chaotic
envs (Acrobot, CartPole-SwingUp) such an ulp can change how an episode ends. The tests bound how
often, and check the returns' distributions against the torch backend.

Each torch env the kernel runs declares its id (``BatchedEnv.native_id``); loading checks the
kernel's env of that id against the torch env (name, dims, action type) and raises
:class:`~torchrl_trees.native.build.KernelMismatch` where they differ.
"""

from __future__ import annotations

import ctypes
import functools
import itertools
import warnings
from pathlib import Path

import torch

from torchrl_trees.envs.factory import TORCH_ENVS
from torchrl_trees.envs.registry import get_spec
from torchrl_trees.native import build as _native
from torchrl_trees.native.threads import available_cpus, thread_pool

__all__ = ["CONTINUOUS", "ENV_IDS", "SOURCE", "fused_policy", "load", "run", "step", "why_not"]

ABI_VERSION = 3  # rollout_abi_version() of the source this module drives
#: registry name -> the kernel's env id, as the torch envs declare them (``BatchedEnv.native_id``)
ENV_IDS = {name: cls.native_id for name, cls in TORCH_ENVS.items() if cls.native_id is not None}
CONTINUOUS = tuple(name for name in ENV_IDS if not get_spec(name).discrete)
#: episodes per thread below which splitting the work does not pay
MIN_EPISODES_PER_THREAD = 16
#: observations are recorded into an [n, max_steps, D] buffer up to this size, beyond it by a first
#: run for the episode lengths and a second that writes each episode's rows in place
PADDED_BYTES = 256 << 20


def _declare(lib: ctypes.CDLL) -> None:
    p, i64, c_int = ctypes.c_void_p, ctypes.c_int64, ctypes.c_int
    lib.tree_rollout.argtypes = [c_int, i64, i64, i64, p, i64, i64, p, p, p, p, p, p, p, p]
    lib.tree_rollout.restype = c_int
    lib.compact_rows.argtypes = [p, p, i64, i64, i64, p]
    lib.compact_rows.restype = None
    lib.env_step.argtypes = [c_int, i64, p, p, p, p, p, p, p]
    lib.env_step.restype = c_int
    lib.rollout_env.argtypes = [c_int] + [ctypes.POINTER(c_int)] * 3
    lib.rollout_env.restype = ctypes.c_char_p


def _dims(env_name: str) -> tuple[int, int]:
    """``(state_dim, observation_dim)`` as the torch env declares them (checked against the kernel)."""
    return TORCH_ENVS[env_name].state_dim, get_spec(env_name).observation_dim


def _check(lib: ctypes.CDLL) -> None:
    """Raise :class:`~torchrl_trees.native.build.KernelMismatch` unless the kernel's env of each id
    in :data:`ENV_IDS` is the torch env that declares it: same name, dims and action type."""
    out = [ctypes.c_int() for _ in range(3)]
    fields, kernel = ("name", "state_dim", "observation_dim", "continuous"), {}  # env id -> those, from C
    while (name := lib.rollout_env(len(kernel), *map(ctypes.byref, out))) is not None:
        kernel[len(kernel)] = (name.decode(), out[0].value, out[1].value, bool(out[2].value))
    problems = [f"no torch env declares the kernel's env {i} ({kernel[i][0]})"
                for i in sorted(kernel.keys() - ENV_IDS.values())]
    for name, i in ENV_IDS.items():
        if i not in kernel:
            problems.append(f"{name} (native_id {i}): the kernel has no env {i} (it has 0 to {len(kernel) - 1})")
            continue
        problems += [f"{name} (native_id {i}): {field} is {ours!r} in Python, {theirs!r} in the kernel"
                     for field, ours, theirs in zip(fields, (name, *_dims(name), name in CONTINUOUS), kernel[i],
                                                    strict=True) if ours != theirs]
    if problems:
        raise _native.KernelMismatch(
            f"the rollout kernel ({SOURCE.path.name}) does not match the torch envs: {'; '.join(problems)} "
            "(Python declares name, native_id and state_dim on the env's class, observation_dim and discrete "
            "in ENVS)")


SOURCE = _native.Source(Path(__file__).with_name("rollout.c"), "fused_kernel",
                        "rollout_abi_version", ABI_VERSION, _declare, check=_check)


@functools.cache
def _loaded() -> tuple[ctypes.CDLL | None, str | None]:
    try:
        return _native.build(SOURCE).lib, None
    except _native.KernelUnavailable as err:
        return None, str(err)


@functools.cache
def warn_unavailable() -> None:
    """Warn once per process that tree evaluations run on the (slower) batched torch envs."""
    warnings.warn(f"evaluate runs trees on the batched torch envs (10-40x slower than fused): the "
                  f"compiled rollout kernel is unavailable ({unavailable_reason()}). To fix it, "
                  f"{_native.FIX}.", RuntimeWarning, stacklevel=3)


def load() -> ctypes.CDLL | None:
    """The compiled library, building it if needed; ``None`` if impossible (see :func:`unavailable_reason`)."""
    return _loaded()[0]


def _required() -> ctypes.CDLL:
    """The loaded library; :class:`~.build.KernelUnavailable` (with the reason) without one."""
    lib = load()
    if lib is None:
        raise _native.KernelUnavailable(unavailable_reason())
    return lib


def unavailable_reason() -> str | None:
    """Why :func:`load` returned None (None when it is loaded)."""
    return _loaded()[1]


def why_not(policy, env_name: str) -> str | None:
    """Why the kernel cannot run ``policy`` on ``env_name`` (``None``: it can; see :func:`fused_policy`)."""
    from torchrl_trees.modules import ObliqueTree, TreePolicy

    if env_name not in ENV_IDS:
        return f"{env_name} has no fused kernel (the kernel runs {', '.join(sorted(ENV_IDS))})"
    if type(policy) is not TreePolicy:
        return f"the policy is a {type(policy).__name__}; the kernel runs a TreePolicy"
    if list(policy.in_keys) != ["observation"] or list(policy.out_keys) != ["action"]:
        return (f"the TreePolicy reads {list(policy.in_keys)} and writes {list(policy.out_keys)}; the "
                "kernel runs 'observation' -> 'action'")
    action, tree = policy.module, policy.tree
    if not isinstance(tree, ObliqueTree) or len(tree.ensemble_shape) > 1:
        return "the tree is not an ObliqueTree or 1-D ensemble of them"
    if tree.leaf_weight is not None:  # the kernel's leaves are constants; the torch runner computes b + W x
        return "the tree has linear leaves (leaf_weight); the kernel runs constant-leaf trees"
    if tree.weight.dtype != torch.float32 or tree.weight.device.type != "cpu":
        return (f"the tree is {tree.weight.dtype} on {tree.weight.device}; the kernel runs float32 "
                "trees on the CPU")
    spec = get_spec(env_name)
    if tree.n_features != spec.observation_dim:
        return f"the tree reads {tree.n_features} features; {env_name} observes {spec.observation_dim}"
    if tree.n_outputs != (spec.n_actions if spec.discrete else spec.action_dim):
        # a tree of another env: the torch path refuses its actions with a clear error
        return f"the tree has {tree.n_outputs} outputs, which do not fit {env_name}'s actions"
    if not bool(torch.isfinite(tree.leaf_value).all()):
        return "the tree has non-finite leaf values"  # the torch path refuses NaN actions itself
    if spec.discrete:
        # TreeAction casts an index to the spec's dtype (int64 is what the env accepts); a
        # one-hot action of any dtype encodes its index
        if action.encoding not in ("index", "onehot") or (
                action.encoding == "index" and action.dtype != torch.int64):
            return (f"the TreePolicy's action spec gives {action.encoding} actions of dtype "
                    f"{action.dtype}; the kernel runs int64 indices or one-hot actions")
    elif action.encoding not in ("clip", "value") or not action.dtype.is_floating_point:
        return (f"the TreePolicy's action spec gives {action.encoding} actions of dtype {action.dtype}; "
                "the kernel runs floating-point actions")
    return None


def fused_policy(policy, env_name: str) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor] | None:
    """The tree arrays the kernel runs for ``policy`` on ``env_name``, or None if it cannot run it
    (:func:`why_not` says why). Returns ``(weight [T, nodes, D], threshold [T, nodes], leaf_action
    [T, leaves])``, ``leaf_action`` what :class:`~torchrl_trees.modules.TreeAction` makes of each leaf
    as the env receives it: the argmax index (int64) if discrete, the clipped value (float32) if not.
    """
    if why_not(policy, env_name) is not None:
        return None
    action, tree = policy.module, policy.tree
    # the tree's own clip (action_low / action_high, if it has one), then TreeAction's
    leaves = tree._clip(tree.leaf_value.detach()).reshape(-1, tree.n_leaves, tree.n_outputs)
    if env_name in CONTINUOUS:
        values = torch.clamp(leaves, action.low, action.high) if action.encoding == "clip" else leaves
        leaf_action = values.to(action.dtype).to(torch.float32)[..., 0]  # the env takes float32
    else:
        leaf_action = leaves.argmax(-1)
    weight = tree.weight.detach().reshape(-1, tree.n_nodes, tree.n_features)
    threshold = tree.threshold.detach().reshape(-1, tree.n_nodes)
    return weight.contiguous(), threshold.contiguous(), leaf_action.contiguous()


def run(
    env_name: str,
    init: torch.Tensor,
    episodes: int,
    arrays: tuple[torch.Tensor, torch.Tensor, torch.Tensor],
    max_steps: int,
    *,
    record_observations: bool,
    n_threads: int | None = None,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
    """Run ``n = T × E`` whole episodes, env ``i`` from ``init[i]`` with tree ``i // episodes``.

    Args:
        init: initial states ``float64 [n, S]``.
        arrays: :func:`fused_policy`'s ``(weight, threshold, leaf_action)``.
        n_threads: threads to split the episodes between (default: the CPUs this process may use).

    Returns:
        ``returns float64 [n]``, ``lengths int64 [n]`` and, with ``record_observations``, the
        observations ``float32 [lengths.sum(), D]`` ordered by env, then step (else ``None``).
        They are written to an ``[n, max_steps, D]`` buffer up to :data:`PADDED_BYTES`; beyond,
        the episodes run twice (lengths first), so memory stays what the observations need.
    """
    lib = _required()
    weight, threshold, leaf_action = arrays
    env, (state_dim, dim) = ENV_IDS[env_name], _dims(env_name)
    n, n_trees = init.shape[0], weight.shape[0]
    depth = (weight.shape[1] + 1).bit_length() - 1
    # the kernel trusts these shapes: check them once
    if (init.shape != (n_trees * episodes, state_dim) or weight.shape[2] != dim
            or weight.dtype != torch.float32 or 2**depth - 1 != weight.shape[1]
            or threshold.shape != weight.shape[:2] or threshold.dtype != torch.float32
            or leaf_action.shape != (n_trees, 2**depth)
            or leaf_action.dtype != (torch.float32 if env_name in CONTINUOUS else torch.int64)):
        raise ValueError(
            f"run({env_name!r}): expected init [T*E, {state_dim}] and fused_policy's "
            f"arrays for {dim} features, got init {tuple(init.shape)}, weight {tuple(weight.shape)} "
            f"{weight.dtype}, threshold {tuple(threshold.shape)}, leaf_action "
            f"{tuple(leaf_action.shape)} {leaf_action.dtype} (episodes={episodes})")
    init = init.to(torch.float64).contiguous()
    weight, threshold, leaf_action = weight.contiguous(), threshold.contiguous(), leaf_action.contiguous()
    returns = torch.empty(n, dtype=torch.float64)
    lengths = torch.empty(n, dtype=torch.int64)
    leaves = leaf_action.data_ptr()  # indices (discrete) or values (continuous)
    index, value = (leaves, None) if leaf_action.dtype == torch.int64 else (None, leaves)
    n_threads = available_cpus() if n_threads is None else n_threads
    n_threads = max(1, min(n_threads, n // MIN_EPISODES_PER_THREAD))

    def rollout(obs: torch.Tensor | None, rows: torch.Tensor | None) -> None:
        def chunk(bounds: tuple[int, int]) -> int:
            return lib.tree_rollout(env, bounds[0], bounds[1], episodes, init.data_ptr(), max_steps, depth,
                                    weight.data_ptr(), threshold.data_ptr(), index, value, returns.data_ptr(),
                                    lengths.data_ptr(), None if obs is None else obs.data_ptr(),
                                    None if rows is None else rows.data_ptr())

        if n_threads == 1:
            codes = [chunk((0, n))]
        else:  # contiguous chunks, several per thread: episodes differ in length
            edges = torch.linspace(0, n, 4 * n_threads + 1).round().long().tolist()
            codes = list(thread_pool(n_threads, "tree-rollout").map(chunk, itertools.pairwise(edges)))
        if any(codes):
            raise ValueError(f"the rollout kernel rejected its arguments (code {max(codes)})")

    if not record_observations:
        rollout(None, None)
        return returns, lengths, None
    if n * max_steps * dim * 4 <= PADDED_BYTES:
        padded = torch.empty(n, max_steps, dim, dtype=torch.float32)
        rollout(padded, None)
        observations = torch.empty(int(lengths.sum()), dim, dtype=torch.float32)
        lib.compact_rows(padded.data_ptr(), lengths.data_ptr(), n, max_steps, dim, observations.data_ptr())
    else:  # the episodes are deterministic: a second run writes each one's rows where they belong
        rollout(None, None)
        rows = (lengths.cumsum(0) - lengths).contiguous()
        observations = torch.empty(int(lengths.sum()), dim, dtype=torch.float32)
        rollout(observations, rows)
    return returns, lengths, observations


def step(env_name: str, states: torch.Tensor, actions: torch.Tensor, fresh: torch.Tensor | None = None
         ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """One step of the kernel's dynamics from ``states float64 [n, S]`` (for tests and checks).

    ``actions``: int64 ``[n]`` (discrete) or float32 ``[n]`` / ``[n, 1]`` (continuous); ``fresh``:
    bool ``[n]``, True for a state just reset (default all False).

    Returns ``(next_states float64 [n, S], rewards float64 [n], terminated bool [n], obs float32 [n, D])``.
    """
    lib = _required()
    env, (state_dim, dim) = ENV_IDS[env_name], _dims(env_name)
    states = states.to(torch.float64).clone().contiguous()
    n = states.shape[0]
    if states.ndim != 2 or states.shape[1] != state_dim or actions.numel() != n:
        raise ValueError(f"step({env_name!r}): expected states [n, {state_dim}] and n "
                         f"actions, got {tuple(states.shape)} and {tuple(actions.shape)}")
    if fresh is not None and fresh.numel() != n:
        raise ValueError(f"step({env_name!r}): fresh must have {n} entries, got {tuple(fresh.shape)}")
    fresh = torch.zeros(n, dtype=torch.int64) if fresh is None else fresh.to(torch.int64).contiguous()
    continuous = env_name in CONTINUOUS
    actions = actions.reshape(n).to(torch.float32 if continuous else torch.int64).contiguous()
    rewards = torch.empty(n, dtype=torch.float64)
    terminated = torch.empty(n, dtype=torch.int64)
    obs = torch.empty(n, dim, dtype=torch.float32)
    code = lib.env_step(env, n, states.data_ptr(), None if continuous else actions.data_ptr(),
                        actions.data_ptr() if continuous else None, fresh.data_ptr(), rewards.data_ptr(),
                        terminated.data_ptr(), obs.data_ptr())
    if code:
        raise ValueError(f"the rollout kernel rejected its arguments (code {code})")
    return states, rewards, terminated.bool(), obs
