"""``check_action``: refuse an invalid action batch before it reaches an environment's dynamics.

The pure-torch envs compute their dynamics with arithmetic on the action (``force = (a - 1) * 10``),
so an out-of-range index would silently extrapolate (``a = 100`` on Acrobot is a huge torque that
"solves" the task). Gymnasium refuses such actions (``assert action_space.contains(action)``), and so
must they. What is valid, per registry entry:

- discrete (``Discrete(n)``): integer indices ``[*B]`` in ``0..n-1`` (any integer or bool dtype; a
  float index, even ``1.0``, is refused, as ``Discrete.contains`` does), or one-hot vectors
  ``[*B, n]`` (TorchRL's ``OneHot`` encoding, any dtype) with exactly one ``1`` and ``0`` elsewhere
  in every row;
- continuous (``Box``): floats ``[*B, A]``; values outside the bounds are clipped by the dynamics, as
  gymnasium's Pendulum and MountainCarContinuous do (``±inf`` included). ``NaN`` is refused:
  gymnasium would carry it into the state and every later observation and reward.

Only the rows of an ``active`` mask are checked: the others are not stepped, and may hold anything.
The check is a few tensor operations and one reduction per call (no per-env Python), so it costs
little on the fast path of :func:`torchrl_trees.rollout.evaluate`.
"""

from __future__ import annotations

import torch

from torchrl_trees.envs.registry import EnvSpec

__all__ = ["check_action"]


def check_action(
    spec: EnvSpec,
    action: torch.Tensor,
    batch_size: torch.Size | tuple[int, ...] = (),
    active: torch.Tensor | None = None,
) -> torch.Tensor:
    """Validate an action batch for the env ``spec``; return it as the dynamics take it.

    Args:
        spec: the env's registry entry (:func:`torchrl_trees.envs.get_spec`).
        action: discrete: indices ``[*B]`` or one-hot vectors ``[*B, n]``; continuous: ``[*B, A]``.
        batch_size: ``B``, ``()`` for a single env.
        active: optional ``bool [*B]``; only these rows are checked (the others are not stepped).

    Returns:
        ``int64 [*B]`` indices (discrete) or ``float32 [*B, A]`` (continuous). Rows outside
        ``active`` are converted but not checked.

    Raises:
        ValueError: saying which env got which action, what is valid and how to fix the policy.

    Example:
        >>> import torch
        >>> from torchrl_trees.envs import get_spec
        >>> check_action(get_spec("cartpole"), torch.tensor([[0, 1], [1, 0]]), (2,))
        tensor([1, 0])
        >>> check_action(get_spec("cartpole"), torch.tensor([1, 7]), (2,))
        Traceback (most recent call last):
        ...
        ValueError: cartpole: action 7 (env 1 of 2) is outside Discrete(2) (valid: 0..1); ...
    """
    batch_size = torch.Size(batch_size)
    if spec.discrete:
        return _check_discrete(spec, action, batch_size, active)
    return _check_continuous(spec, action, batch_size, active)


def _first_bad(bad: torch.Tensor, active: torch.Tensor | None) -> int | None:
    """Flat index of the first ``True`` of ``bad & active``, or ``None`` (one reduction if none)."""
    if active is not None:
        bad = bad & active.reshape(bad.shape)
    if not bool(bad.any()):
        return None
    return int(bad.reshape(-1).nonzero()[0])


def _where(i: int, batch_size: torch.Size) -> str:
    return f"env {i} of {batch_size.numel()}" if len(batch_size) else "single env"


def _check_discrete(spec, action, batch_size, active):
    n, name = spec.n_actions, spec.name
    fix = (
        f"a discrete policy must output one integer index in 0..{n - 1} per env (e.g. the argmax "
        f"of its logits) or one one-hot vector of length {n} per env"
    )
    if action.shape == (*batch_size, n):  # one-hot (TorchRL's OneHot encoding)
        ones = action == 1
        bad = (ones.sum(-1) != 1) | ~(ones | (action == 0)).all(-1)
        i = _first_bad(bad, active)
        if i is not None:
            row = action.reshape(-1, n)[i].tolist()
            raise ValueError(
                f"{name}: one-hot action {row} ({_where(i, batch_size)}) does not have exactly one "
                f"1 (and 0 elsewhere); {fix}"
            )
        return ones.to(torch.int8).argmax(-1)
    if action.shape != batch_size:
        raise ValueError(
            f"{name}: expected discrete actions of shape {tuple(batch_size)} (indices) or "
            f"{(*batch_size, n)} (one-hot), got shape {tuple(action.shape)}; {fix}"
        )
    if action.is_floating_point() or action.is_complex():
        raise ValueError(
            f"{name}: discrete actions must be integer indices, got a {action.dtype} tensor "
            f"(Discrete({n}) refuses floats, even 1.0); {fix}"
        )
    action = action.to(torch.int64)
    lo, hi = torch.stack(torch.aminmax(action)).tolist()
    if lo >= 0 and hi < n:  # the common case: one reduction, nothing else
        return action
    i = _first_bad((action < 0) | (action >= n), active)
    if i is not None:
        raise ValueError(
            f"{name}: action {int(action.reshape(-1)[i])} ({_where(i, batch_size)}) is outside "
            f"Discrete({n}) (valid: 0..{n - 1}); {fix}"
        )
    return action


def _check_continuous(spec, action, batch_size, active):
    a, name = spec.action_dim, spec.name
    shape = (*batch_size, a)
    if action.shape != shape:
        raise ValueError(
            f"{name}: expected float actions of shape {shape} (batch, action_dim), got shape "
            f"{tuple(action.shape)}"
        )
    if action.is_complex():
        raise ValueError(f"{name}: actions must be real numbers, got a {action.dtype} tensor")
    action = action.to(torch.float32)
    nan = action.isnan()
    if not bool(nan.any()):  # the common case: one reduction, nothing else
        return action
    i = _first_bad(nan.any(-1), active)
    if i is not None:
        raise ValueError(
            f"{name}: action {action.reshape(-1, a)[i].tolist()} ({_where(i, batch_size)}) is NaN; "
            f"valid actions are numbers (out-of-range ones are clipped to {list(spec.action_low)}.."
            f"{list(spec.action_high)}, as gymnasium does); check the policy for NaN weights or inputs"
        )
    return action
