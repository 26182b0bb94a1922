"""Bring your own oracle: Stable-Baselines3 / RL Zoo ``.zip`` checkpoints as TorchRL actors.

:func:`from_sb3` turns an SB3 checkpoint into the same deterministic actor as the project's own
oracles (:func:`torchrl_trees.oracles.actor.oracle_actor`), **without Stable-Baselines3 installed and
without unpickling anything**:

- the network is rebuilt from the tensor names and shapes in the zip's ``policy.pth``, read with
  ``torch.load(..., weights_only=True)``;
- the spaces come from the readable fields (``shape``/``_shape``, ``low``, ``high``, ``n``) that SB3
  writes beside each pickled blob in the zip's JSON ``data`` file (SB3 1.x with gym spaces and
  SB3 2.x with gymnasium spaces);
- the activation and the few other constructor arguments that change the deterministic action
  (``squash_output``, ``clip_mean``) come from the readable part of ``policy_kwargs``, SB3's
  defaults otherwise, and can be overridden by arguments.

Supported: PPO / A2C ``MlpPolicy`` (discrete or Box actions, separate or SB3 1.x shared layers, any
``net_arch``, gSDE), DQN, TD3 / DDPG and SAC (gSDE included). The actor computes what SB3's
``policy.predict(obs, deterministic=True)`` returns: the greedy action for discrete spaces; for Box
spaces the tanh-squashed action rescaled from ``[-1, 1]`` to the bounds (TD3, DDPG, SAC, gSDE with
``squash_output``) or the Gaussian mean clipped to the bounds (PPO, A2C).

Not supported (a clear error says so): image (CNN) policies, custom features extractors, recurrent
policies (sb3-contrib ``RecurrentPPO``), dict / tuple observations, ``MultiDiscrete`` /
``MultiBinary`` actions, frame-stacked observations (``VecFrameStack``), and other sb3-contrib
policies (QR-DQN, TQC, ...). Observation normalisation (``VecNormalize``) is supported: its
statistics are read from SB3's ``vec_normalize.pkl`` / RL Zoo's ``vecnormalize.pkl`` beside the zip
without unpickling any object, or from an ``.npz`` or a mapping (see :func:`from_sb3`).

The zip, the ``.npz`` and the ``.pkl`` may come from anywhere: every size is bounded before it is allocated (the
file, each archive member's declared and decompressed size, the JSON nesting, the spaces' shapes;
see the ``MAX_*`` constants of ``torchrl_trees.oracles.sb3._archive``), and NaN / inf weights or
statistics are refused, each with an :class:`SB3FormatError` (a ``ValueError``) naming the file,
the member or field and the limit.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import torch
from tensordict.nn import TensorDictModule
from torch import nn

from torchrl_trees.envs.registry import EnvSpec
from torchrl_trees.oracles.actor import env_action_spec, oracle_actor
from torchrl_trees.oracles.sb3._archive import SB3Checkpoint, SB3FormatError, read_sb3
from torchrl_trees.oracles.sb3._networks import build_net
from torchrl_trees.oracles.sb3._normalization import VECNORMALIZE_FILES, find_vecnormalize

# read_sb3 (what a checkpoint holds), check_spaces and build_net are importable from here too, for
# inspecting a checkpoint; the interface is from_sb3.
__all__ = ["SB3FormatError", "from_sb3"]

logger = logging.getLogger(__name__)


def check_spaces(ckpt: SB3Checkpoint, env) -> None:
    """Fail if ``ckpt``'s spaces do not match the environment ``env``'s.

    Observation and action shapes, discrete vs. continuous, the number of actions and the Box
    action bounds must agree (the bounds rescale and clip the actions). Observation bounds only
    log a warning when they differ (they do not enter SB3's forward pass, and they differ between
    gym versions of the same task, e.g. LunarLander-v2 / v3).
    """
    spec = env_action_spec(env)[0]
    what = f"{ckpt.path}: checkpoint vs env {spec.name!r} ({spec.gym_id or 'no gymnasium id'})"
    if ckpt.observation_shape != (spec.observation_dim,):
        d, n = spec.observation_dim, int(np.prod(ckpt.observation_shape))
        stacked = n % d == 0 and n > d
        raise ValueError(
            f"{what}: observation shape {ckpt.observation_shape} != ({d},); " + (
                f"{n} = {n // d} x {d}: was it trained on {n // d} stacked frames (SB3's VecFrameStack)? "
                "Frame-stacked agents are not supported: a tree reads one observation" if stacked else
                "is this checkpoint for another environment?")
        )
    if ckpt.discrete != spec.discrete:
        kinds = ("continuous (Box)", "discrete")
        raise ValueError(
            f"{what}: the checkpoint has {kinds[ckpt.discrete]} actions, the env "
            f"{kinds[spec.discrete]} ones"
        )
    if ckpt.discrete and ckpt.n_actions != spec.n_actions:
        raise ValueError(f"{what}: {ckpt.n_actions} actions != {spec.n_actions}")
    if not ckpt.discrete:
        ckpt_bounds = np.stack([ckpt.action_low, ckpt.action_high])
        env_bounds = np.asarray([spec.action_low, spec.action_high], dtype=np.float64)
        if ckpt_bounds.shape != env_bounds.shape or not np.allclose(
                ckpt_bounds, env_bounds, rtol=1e-6, atol=1e-6):
            raise ValueError(f"{what}: action bounds {ckpt_bounds.tolist()} != {env_bounds.tolist()}")
    ckpt_bounds = np.stack([ckpt.observation_low, ckpt.observation_high])
    env_bounds = np.asarray([spec.observation_low, spec.observation_high], dtype=np.float64)
    compared = np.isfinite(ckpt_bounds) & np.isfinite(env_bounds)  # unbounded: no bound to compare
    if not np.allclose(ckpt_bounds[compared], env_bounds[compared], rtol=1e-5, atol=1e-6):
        logger.warning("%s: observation bounds differ (checkpoint [%s, %s], env [%s, %s]); using it anyway",
                       what, *ckpt_bounds.tolist(), *env_bounds.tolist())


def from_sb3(
    path: str | Path,
    *,
    env=None,
    activation: str | type[nn.Module] | nn.Module | None = None,
    squash_output: bool | None = None,
    clip_mean: float | None = None,
    obs_normalization=None,
    device: str | torch.device = "cpu",
) -> TensorDictModule:
    """Import a Stable-Baselines3 checkpoint as a deterministic TorchRL oracle actor.

    Nothing is unpickled and SB3 need not be installed (see the module docstring).

    Args:
        path: the SB3 ``.zip`` (PPO, A2C, DQN, TD3, DDPG or SAC with an MLP policy).
        env: the environment the actor will act in: a registry name (a key of
            :data:`torchrl_trees.envs.ENVS`) or its :class:`EnvSpec`, or anything
            :func:`~torchrl_trees.envs.resolve_env` accepts (a gymnasium id such as
            ``"CartPole-v0"``, a TorchRL ``GymEnv``, ...). The checkpoint's spaces are checked
            against it and the actor writes actions in its encoding (:func:`oracle_actor`: index
            actions, or a TorchRL env's own spec, e.g. one-hot). ``None``: no env check; the
            actor uses the checkpoint's own spaces and index actions.
        activation: override for the hidden-layer activation (a ``torch.nn`` activation name such
            as ``"ReLU"``, a class, or a module). By default the checkpoint's readable
            ``policy_kwargs["activation_fn"]``, else SB3's default (Tanh for PPO/A2C, ReLU for
            DQN/TD3/SAC). Needed only for a checkpoint saved with a custom activation.
        squash_output: override for PPO/A2C gSDE policies trained with ``squash_output=True``
            (read from ``policy_kwargs`` when present).
        clip_mean: override for SAC gSDE's ``clip_mean`` (read from ``policy_kwargs``, else 2.0).
        obs_normalization: the observation statistics of a model trained inside SB3's
            ``VecNormalize`` (RL Zoo's ``normalize: true``), applied as ``VecNormalizeObs``:
            SB3's own ``VecNormalize.save`` pickle (``.pkl``, read without running it: see
            ``read_vecnormalize``), an ``.npz`` file or a mapping with ``mean`` and ``var`` (and
            optionally ``clip_obs``, default 10, and ``epsilon``, default 1e-8). ``None`` (the
            default): ``vec_normalize.pkl`` or ``vecnormalize.pkl`` beside the zip or in a folder
            named after it, where SB3 and RL Zoo save them, unless the checkpoint shows it was not
            trained with ``VecNormalize`` (a PPO / A2C zip does; a warning when it was and none
            is found: its actions would be wrong); ``False``: none.
        device: where the actor's parameters live.

    Returns:
        A :class:`torchrl.modules.Actor` in eval mode, its parameters frozen, ``"observation"``
        ``[*B, D]`` -> ``"action"`` in the encoding of ``actor.spec["action"]``: what SB3's
        ``policy.predict(obs, deterministic=True)`` returns (the argmax of logits or Q-values, or
        the action rescaled and clipped to the bounds). ``actor.oracle_info`` is like
        :func:`load_oracle`'s (``algorithm``: ``"sb3-ppo"``, ...).

    Raises:
        FileNotFoundError, SB3FormatError (a ``ValueError``): not an SB3 checkpoint, an
        unsupported policy (CNN, recurrent, dict observations, ...), a file or field over one of
        the size bounds (see the module docstring), or NaN / inf weights.
        ValueError: the checkpoint's spaces do not match ``env``'s.

    Example:
        >>> from tensordict import TensorDict
        >>> actor = from_sb3("cp_ppo.zip", env="cartpole")  # doctest: +SKIP
        >>> td = TensorDict(observation=torch.zeros(5, 4), batch_size=[5])  # doctest: +SKIP
        >>> actor(td)["action"]  # doctest: +SKIP
        tensor([1, 1, 1, 1, 1])
    """
    ckpt = read_sb3(path)
    if env is not None:
        check_spaces(ckpt, env)
    if obs_normalization is None:
        obs_normalization = _beside(ckpt)
    elif obs_normalization is False:
        obs_normalization = None
    net = build_net(
        ckpt, activation=activation, squash_output=squash_output, clip_mean=clip_mean,
        obs_normalization=obs_normalization,
    )
    net.requires_grad_(False)
    actor = oracle_actor(net, env if env is not None else _checkpoint_spec(ckpt)).to(device)
    actor.oracle_info = {
        "env": None if env is None else env_action_spec(env)[0].name,
        "algorithm": f"sb3-{ckpt.algorithm}",
        "architecture": {
            "family": ckpt.family,
            "policy_class": ckpt.policy_class,
            "layers": [str(m) for m in net.body.modules() if m is not net.body],
            "squash": net.squash,
            "obs_normalization": net.normalization is not None,
        },
        "metadata": {
            "path": str(ckpt.path),
            "sb3_version": ckpt.sb3_version,
            "num_parameters": sum(p.numel() for p in net.parameters()),
        },
    }
    return actor


def _beside(ckpt: SB3Checkpoint) -> Path | None:
    """The VecNormalize statistics saved beside a checkpoint trained with them (see :func:`from_sb3`)."""
    found = find_vecnormalize(ckpt.path)
    if ckpt.normalized and found is None:
        logger.warning(
            "%s was trained inside SB3's VecNormalize, and no statistics are beside it (%s): its actions "
            "will be wrong. Pass obs_normalization= the VecNormalize.save file (vec_normalize.pkl)",
            ckpt.path, f"looked for {' and '.join(VECNORMALIZE_FILES)} in {ckpt.path.parent} and {ckpt.path.with_suffix('')}")
    elif found is not None and ckpt.normalized is False:
        logger.warning("%s: found %s, but the checkpoint was not trained inside VecNormalize (SB3 saved no "
                       "unnormalised observations); not applied. Pass obs_normalization=%r to apply it",
                       ckpt.path, found, str(found))
        return None
    elif found is not None:
        logger.info("%s: observation statistics from %s", ckpt.path, found)
    return found


def _checkpoint_spec(ckpt: SB3Checkpoint) -> EnvSpec:
    """An :class:`EnvSpec` of the checkpoint's own spaces (for an actor built without an env)."""
    n_actions = ckpt.n_actions if ckpt.discrete else len(ckpt.action_low)
    bounds = {} if ckpt.discrete else dict(action_low=tuple(ckpt.action_low.tolist()),
                                           action_high=tuple(ckpt.action_high.tolist()))
    return EnvSpec(name=str(ckpt.path), gym_id=None, reward_threshold=None, max_episode_steps=1,
                   observation_names=tuple(f"obs_{i}" for i in range(ckpt.observation_dim)),
                   observation_low=tuple(ckpt.observation_low.reshape(-1).tolist()),
                   observation_high=tuple(ckpt.observation_high.reshape(-1).tolist()),
                   discrete=ckpt.discrete, action_names=tuple(f"action_{i}" for i in range(n_actions)),
                   **bounds)
