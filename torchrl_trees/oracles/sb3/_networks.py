"""Rebuilding an SB3 policy's deterministic network from the tensor names and shapes of its state dict."""

from __future__ import annotations

import copy
import logging
import re

import numpy as np
import torch
from torch import nn

from torchrl_trees.oracles.sb3._archive import (
    ACTOR_CRITIC,
    DQN,
    SAC,
    TD3,
    SB3Checkpoint,
    SB3FormatError,
    _short,
)
from torchrl_trees.oracles.sb3._normalization import normalization

__all__ = ["DEFAULT_ACTIVATION", "SB3PolicyNet", "build_net"]

logger = logging.getLogger(__name__)

# SB3's default ``activation_fn`` per family (ActorCriticPolicy: Tanh; DQN, TD3, SAC: ReLU).
DEFAULT_ACTIVATION = {ACTOR_CRITIC: "Tanh", DQN: "ReLU", TD3: "ReLU", SAC: "ReLU"}


def _activation(spec: str | type[nn.Module] | nn.Module) -> nn.Module:
    """An activation module from a name (``"relu"``, ``"Tanh"``, SB3's ``"<class '...ReLU'>"``)."""
    if isinstance(spec, nn.Module):
        return spec
    if isinstance(spec, type) and issubclass(spec, nn.Module):
        return spec()
    name = str(spec)
    match = re.search(r"'([\w.]+)'", name)
    if match:
        name = match.group(1)
    module, _, short = name.rpartition(".")
    lookup = {n.lower(): n for n in dir(nn.modules.activation) if not n.startswith("_")}
    lookup["identity"] = "Identity"
    if module and not module.startswith("torch.nn"):
        raise ValueError(
            f"activation {name!r} is not a torch.nn activation; pass activation=<a torch.nn "
            "activation class or name> to from_sb3"
        )
    key = lookup.get(short.lower())
    cls = getattr(nn, key, None) if key else None
    if cls is None or not (isinstance(cls, type) and issubclass(cls, nn.Module)):
        raise ValueError(
            f"unknown activation {spec!r}; use a torch.nn activation name such as 'ReLU', 'Tanh', "
            "'ELU', 'LeakyReLU', 'SiLU', 'GELU', or pass the class"
        )
    return cls()


def _linear_indices(sd: dict[str, torch.Tensor], prefix: str) -> list[int]:
    """Indices ``i`` of ``{prefix}{i}.weight`` (Linear layers of an ``nn.Sequential``)."""
    idx = []
    for key in sd:
        if key.startswith(prefix):
            rest = key[len(prefix):]
            head, _, tail = rest.partition(".")
            if not head.isdigit() or tail not in ("weight", "bias"):
                raise SB3FormatError(f"unsupported layer {key!r}: from_sb3 imports plain MLPs")
            if tail == "weight":
                idx.append(int(head))
    return sorted(idx)


def _mlp(
    sd: dict[str, torch.Tensor],
    prefix: str,
    in_dim: int,
    activation: nn.Module,
    *,
    final_activation: bool,
) -> tuple[list[nn.Module], int]:
    """Rebuild SB3's ``create_mlp`` Sequential ``[Linear, act, Linear, act, ...]`` at ``prefix``.

    Returns the layers and the output width. ``final_activation=False`` leaves the last Linear bare.
    """
    idx = _linear_indices(sd, prefix)
    if idx and idx != list(range(0, 2 * len(idx), 2)):
        raise SB3FormatError(
            f"layers {prefix}{idx} do not follow SB3's [Linear, activation, ...] pattern "
            "(extra layers such as LayerNorm/Dropout are not supported)"
        )
    layers: list[nn.Module] = []
    width = in_dim
    for n, i in enumerate(idx):
        layers.append(_linear(sd, f"{prefix}{i}", width))
        width = layers[-1].out_features
        if final_activation or n < len(idx) - 1:
            layers.append(copy.deepcopy(activation))
    return layers, width


def _linear(sd: dict[str, torch.Tensor], name: str, width: int) -> nn.Linear:
    """The ``nn.Linear`` of ``sd``'s ``{name}.weight`` ``[out, width]`` and optional ``{name}.bias``."""
    weight, bias = sd.get(f"{name}.weight"), sd.get(f"{name}.bias")
    if weight is None or weight.ndim != 2 or weight.shape[1] != width:
        found = "is missing" if weight is None else f"has shape {tuple(weight.shape)}"
        raise SB3FormatError(f"{name}.weight {found}, expected [*, {width}]")
    if bias is not None and tuple(bias.shape) != (weight.shape[0],):
        raise SB3FormatError(
            f"{name}.bias has shape {tuple(bias.shape)}, expected ({weight.shape[0]},) like its weight"
        )
    layer = nn.Linear(weight.shape[1], weight.shape[0], bias=bias is not None)
    with torch.no_grad():
        layer.weight.copy_(weight)
        if bias is not None:
            layer.bias.copy_(bias)
    return layer


def _clip_mean(value, ckpt: SB3Checkpoint) -> float:
    """SAC gSDE's ``clip_mean``: a finite positive number."""
    try:
        bound = float(value)
    except (TypeError, ValueError):
        bound = float("nan")
    if not (np.isfinite(bound) and bound > 0):
        raise SB3FormatError(f"{ckpt.path}: clip_mean must be a finite positive number, got {_short(value)}")
    return bound


class SB3PolicyNet(nn.Module):
    """SB3's deterministic policy as a tensor module: observation ``[*B, *S]`` -> ``[*B, K | A]``.

    ``body`` maps the flattened observation to discrete scores (logits or Q-values; their argmax is
    SB3's action) or to the continuous action before the final step. For squashed policies
    (TD3, DDPG, SAC, gSDE with ``squash_output``) the final step is ``tanh`` and SB3's
    ``unscale_action``: ``low + (tanh(y) + 1) / 2 * (high - low)``. Unsquashed Box actions
    (PPO, A2C) are returned raw; the actor's :class:`ClipAction` clips them as SB3 does.
    ``normalization`` (a :class:`VecNormalizeObs`) is applied to the flattened observation first.

    Built by :func:`from_sb3`; use that rather than this class directly.

    Example:
        >>> net = SB3PolicyNet(nn.Linear(3, 1), (3,), squash=True, low=[-2.0], high=[2.0])
        >>> net(torch.zeros(5, 3)).shape
        torch.Size([5, 1])
    """

    def __init__(
        self,
        body: nn.Module,
        observation_shape: tuple[int, ...],
        *,
        squash: bool = False,
        low=None,
        high=None,
        normalization: nn.Module | None = None,
    ):
        super().__init__()
        self.normalization = normalization
        self.body = body
        self.observation_shape = tuple(observation_shape)
        self.squash = squash
        if squash:
            self.register_buffer("low", torch.as_tensor(low, dtype=torch.float32))
            self.register_buffer("high", torch.as_tensor(high, dtype=torch.float32))

    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        n = len(self.observation_shape)
        if tuple(observation.shape[observation.ndim - n:]) != self.observation_shape:
            raise ValueError(
                f"observation of shape {tuple(observation.shape)} does not end in the "
                f"checkpoint's observation shape {self.observation_shape}"
            )
        x = observation.to(torch.float32)
        x = x.reshape(*x.shape[: x.ndim - n], -1)
        if self.normalization is not None:
            x = self.normalization(x)
        y = self.body(x)
        if self.squash:
            y = self.low + 0.5 * (torch.tanh(y) + 1.0) * (self.high - self.low)
        return y


def build_net(
    ckpt: SB3Checkpoint,
    *,
    activation: str | type[nn.Module] | nn.Module | None = None,
    squash_output: bool | None = None,
    clip_mean: float | None = None,
    obs_normalization=None,
) -> SB3PolicyNet:
    """Rebuild the deterministic policy network of ``ckpt``: observation ``[*B, *S]`` -> ``[*B, K | A]``.

    See :func:`from_sb3` for the arguments; the result is an :class:`SB3PolicyNet` in eval mode.
    """
    kw, family = ckpt.policy_kwargs, ckpt.family
    if activation is not None:
        act, source = _activation(activation), "argument"
    elif "activation_fn" in kw:
        act, source = _activation(kw["activation_fn"]), "checkpoint"
    else:
        act, source = _activation(DEFAULT_ACTIVATION[family]), "SB3 default"
    logger.info(
        "%s: SB3 %s %s (%s), activation %s (%s)",
        ckpt.path, ckpt.sb3_version, ckpt.policy_class, family, type(act).__name__, source,
    )
    try:
        body, squash = _body(ckpt, act, squash_output, clip_mean)
    except SB3FormatError as err:  # name the file in every message
        if str(ckpt.path) in str(err):
            raise
        raise SB3FormatError(f"{str(ckpt.path)!r}: {err}") from None
    net = SB3PolicyNet(
        body, ckpt.observation_shape, squash=squash, low=ckpt.action_low, high=ckpt.action_high,
        normalization=normalization(obs_normalization, ckpt.observation_dim),
    )
    return net.eval()


def _body(ckpt: SB3Checkpoint, act: nn.Module, squash_output: bool | None,
          clip_mean: float | None) -> tuple[nn.Module, bool]:
    """The network from the tensors (see :func:`build_net`) and whether its output is squashed."""
    sd, kw, family = ckpt.state_dict, ckpt.policy_kwargs, ckpt.family
    d = ckpt.observation_dim
    squash = False
    if family == DQN:
        layers, out = _mlp(sd, "q_net.q_net.", d, act, final_activation=False)
    elif family == TD3:
        layers, out = _mlp(sd, "actor.mu.", d, act, final_activation=False)
        squash = True  # SB3's TD3 actor ends in Tanh; predict() unscales to the bounds
    elif family == SAC:
        layers, width = _mlp(sd, "actor.latent_pi.", d, act, final_activation=True)
        gsde_clip = "actor.mu.0.weight" in sd  # gSDE: mu = Sequential(Linear, Hardtanh(±clip))
        mu = _linear(sd, "actor.mu.0" if gsde_clip else "actor.mu", width)
        layers.append(mu)
        if gsde_clip:
            bound = _clip_mean(clip_mean if clip_mean is not None else kw.get("clip_mean", 2.0), ckpt)
            layers.append(nn.Hardtanh(-bound, bound))
        out = mu.out_features
        squash = True  # SAC's squashed Gaussian: mode = tanh(mean), then unscaled
    else:  # ACTOR_CRITIC
        layers, width = _mlp(sd, "mlp_extractor.shared_net.", d, act, final_activation=True)
        pi, width = _mlp(sd, "mlp_extractor.policy_net.", width, act, final_activation=True)
        layers += pi
        layers.append(_linear(sd, "action_net", width))
        out = layers[-1].out_features
        if not ckpt.discrete:
            wanted = kw.get("squash_output", False) if squash_output is None else squash_output
            squash = bool(wanted) and ckpt.use_sde
            if wanted and not ckpt.use_sde:
                raise ValueError("squash_output=True needs a gSDE (use_sde) policy, as in SB3")
    if squash_output is not None and (ckpt.discrete or (family != ACTOR_CRITIC and not squash_output)):
        raise ValueError(
            "squash_output only applies to PPO/A2C gSDE policies with Box actions "
            f"(this is a {family} policy with {'discrete' if ckpt.discrete else 'Box'} actions, "
            "whose squashing is fixed); leave it None"
        )
    expected = ckpt.n_actions if ckpt.discrete else ckpt.action_low.shape[0]
    if out != expected:
        raise SB3FormatError(
            f"{ckpt.path}: the policy outputs {out} values but the action space needs {expected}"
        )
    if squash and not (np.isfinite(ckpt.action_low).all() and np.isfinite(ckpt.action_high).all()):
        raise SB3FormatError(
            f"{ckpt.path}: a squashed ({family}) policy needs finite action bounds to rescale "
            f"its actions, got [{ckpt.action_low.tolist()}, {ckpt.action_high.tolist()}]"
        )
    return (nn.Sequential(*layers) if layers else nn.Identity()), squash
