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
``MultiBinary`` actions, and other sb3-contrib policies (QR-DQN, TQC, ...). Observation
normalisation statistics (RL Zoo's ``vecnormalize.pkl``) are a pickle and are not read: pass them
as ``obs_normalization`` (see :func:`from_sb3`).
"""

from __future__ import annotations

import copy
import io
import json
import logging
import math
import re
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tensordict.nn import TensorDictModule
from torch import nn

from torchrl_trees.envs.registry import EnvSpec, get_spec
from torchrl_trees.oracles.actor import ClipAction, GreedyAction, oracle_actor

__all__ = [
    "SB3Checkpoint",
    "SB3FormatError",
    "SB3PolicyNet",
    "VecNormalizeObs",
    "build_net",
    "check_spaces",
    "from_sb3",
    "read_sb3",
]

logger = logging.getLogger(__name__)

# Policy families, recognised from the tensor names of ``policy.pth``.
ACTOR_CRITIC, DQN, TD3, SAC = "actor_critic", "dqn", "td3", "sac"
# SB3's default ``activation_fn`` per family (ActorCriticPolicy: Tanh; DQN, TD3, SAC: ReLU).
DEFAULT_ACTIVATION = {ACTOR_CRITIC: "Tanh", DQN: "ReLU", TD3: "ReLU", SAC: "ReLU"}
# Values at or beyond float32's largest finite number stand for "unbounded" in gym spaces.
_FLOAT32_MAX = float(np.finfo(np.float32).max)


class SB3FormatError(ValueError):
    """The file is not a Stable-Baselines3 checkpoint this module can read."""


@dataclass(frozen=True)
class SB3Checkpoint:
    """What :func:`read_sb3` reads from an SB3 ``.zip`` (nothing unpickled).

    Attributes:
        path: the checkpoint file.
        sb3_version: content of ``_stable_baselines3_version`` (``"unknown"`` when absent).
        policy_class: the policy class name as SB3 recorded it (``"ActorCriticPolicy"``, ...).
        family: ``"actor_critic"`` (PPO, A2C), ``"dqn"``, ``"td3"`` (TD3, DDPG) or ``"sac"``.
        algorithm: the training algorithm as far as the readable hyper-parameters tell
            (``"ppo"``, ``"a2c"``, ``"dqn"``, ``"td3"``, ``"ddpg"``, ``"sac"``), else ``family``.
        observation_shape: the observation space's shape, e.g. ``(4,)``.
        observation_low / observation_high: float64 arrays of that shape (``±inf`` where
            unbounded or unreadable).
        n_actions: number of discrete actions, ``None`` for a Box action space.
        action_low / action_high: float64 arrays ``[A]`` for a Box action space, else ``None``.
        policy_kwargs: the readable entries of the checkpoint's ``policy_kwargs``; a value SB3
            could not store as JSON (e.g. ``activation_fn``) is its ``str()``.
        use_sde: whether the model was trained with gSDE.
        state_dict: the policy's tensors, as ``torch.load(weights_only=True)`` returns them.

    Example:
        >>> ckpt = read_sb3("../shared/data/sb3/cp_ppo.zip")  # doctest: +SKIP
        >>> ckpt.family, ckpt.observation_shape, ckpt.n_actions  # doctest: +SKIP
        ('actor_critic', (4,), 2)
    """

    path: Path
    sb3_version: str
    policy_class: str
    family: str
    algorithm: str
    observation_shape: tuple[int, ...]
    observation_low: np.ndarray
    observation_high: np.ndarray
    n_actions: int | None
    action_low: np.ndarray | None
    action_high: np.ndarray | None
    policy_kwargs: dict[str, Any]
    use_sde: bool
    state_dict: dict[str, torch.Tensor] = field(repr=False)

    @property
    def discrete(self) -> bool:
        """``True`` for a ``Discrete`` action space."""
        return self.n_actions is not None

    @property
    def observation_dim(self) -> int:
        """Number of observation features after SB3's flattening."""
        return math.prod(self.observation_shape)


# --------------------------------------------------------------------------------------------
# Reading the zip
# --------------------------------------------------------------------------------------------


def read_sb3(path: str | Path) -> SB3Checkpoint:
    """Read an SB3 checkpoint's spaces, policy kind and tensors without unpickling anything.

    Args:
        path: an SB3 ``.zip`` (``model.save(...)`` of SB3 1.x or 2.x, e.g. from RL Baselines3 Zoo).

    Returns:
        An :class:`SB3Checkpoint`.

    Raises:
        FileNotFoundError: ``path`` does not exist.
        SB3FormatError: the file is not an SB3 checkpoint, or holds a policy or space this module
            does not support (the message says which and what is supported).

    Example:
        >>> read_sb3("../shared/data/sb3/mc_dqn.zip").family  # doctest: +SKIP
        'dqn'
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no SB3 checkpoint at {str(path)!r}: the file does not exist")
    if not zipfile.is_zipfile(path):
        raise SB3FormatError(
            f"{str(path)!r} is not a Stable-Baselines3 checkpoint: SB3 saves a .zip archive "
            "(model.save('name') writes name.zip); this file is not a zip archive"
        )
    with zipfile.ZipFile(path) as archive:
        names = set(archive.namelist())
        missing = [m for m in ("data", "policy.pth") if m not in names]
        if missing:
            raise SB3FormatError(
                f"{str(path)!r} is not a Stable-Baselines3 checkpoint: the archive lacks "
                f"{' and '.join(missing)} (found: {', '.join(sorted(names)) or 'nothing'})"
            )
        try:
            data = json.loads(archive.read("data").decode("utf-8"))
        except (UnicodeDecodeError, json.JSONDecodeError) as err:
            raise SB3FormatError(
                f"{str(path)!r}: the archive's 'data' member is not JSON ({err}); "
                "it does not look like a Stable-Baselines3 checkpoint"
            ) from None
        try:
            state_dict = torch.load(
                io.BytesIO(archive.read("policy.pth")), map_location="cpu", weights_only=True
            )
        except Exception as err:
            raise SB3FormatError(
                f"{str(path)!r}: 'policy.pth' cannot be loaded as plain tensors "
                f"(torch.load weights_only=True failed: {err})"
            ) from None
        version = (
            archive.read("_stable_baselines3_version").decode().strip()
            if "_stable_baselines3_version" in names
            else "unknown"
        )
    if not isinstance(data, dict) or not isinstance(state_dict, dict):
        raise SB3FormatError(f"{str(path)!r}: unexpected content; not a Stable-Baselines3 checkpoint")
    state_dict = {k: v for k, v in state_dict.items() if isinstance(v, torch.Tensor)}

    policy_class = _policy_class_name(data.get("policy_class"))
    obs_space = _space(data, "observation_space", path)
    act_space = _space(data, "action_space", path)
    family = _family(state_dict, policy_class, obs_space, path)

    if obs_space["type"] != "Box":
        raise SB3FormatError(
            f"{str(path)!r}: observation space {obs_space['type']} is not supported; only Box "
            "(flat vector) observations are (dict/tuple observations need MultiInputPolicy, "
            "which from_sb3 does not import)"
        )
    obs_shape = _shape(obs_space, path, "observation_space")
    obs_low, obs_high = _bounds(obs_space, obs_shape, path, "observation_space", strict=False)

    n_actions = action_low = action_high = None
    if act_space["type"] == "Discrete":
        try:
            n_actions = int(act_space["n"])
            start = int(act_space.get("start", 0))
        except (KeyError, TypeError, ValueError):
            raise SB3FormatError(
                f"{str(path)!r}: cannot read the Discrete action space's n / start "
                f"(found {act_space.get('n')!r}, {act_space.get('start')!r})"
            ) from None
        if start != 0:
            raise SB3FormatError(
                f"{str(path)!r}: Discrete action space with start={start} is not supported "
                "(SB3 itself only predicts actions 0..n-1)"
            )
    elif act_space["type"] == "Box":
        act_shape = _shape(act_space, path, "action_space")
        if len(act_shape) != 1:
            raise SB3FormatError(
                f"{str(path)!r}: Box action space of shape {act_shape} is not supported; "
                "only flat action vectors [A] are"
            )
        action_low, action_high = _bounds(act_space, act_shape, path, "action_space", strict=True)
    else:
        raise SB3FormatError(
            f"{str(path)!r}: action space {act_space['type']} is not supported; "
            "from_sb3 imports Discrete and Box action spaces"
        )
    if family in (DQN,) and n_actions is None:
        raise SB3FormatError(f"{str(path)!r}: a DQN policy needs a Discrete action space")
    if family in (TD3, SAC) and n_actions is not None:
        raise SB3FormatError(f"{str(path)!r}: a {family.upper()} policy needs a Box action space")

    policy_kwargs = data.get("policy_kwargs") or {}
    if not isinstance(policy_kwargs, dict):
        policy_kwargs = {}
    policy_kwargs = {k: v for k, v in policy_kwargs.items() if not k.startswith(":")}
    extractor = policy_kwargs.get("features_extractor_class")
    if extractor is not None and "FlattenExtractor" not in str(extractor):
        raise SB3FormatError(
            f"{str(path)!r}: custom features extractor {extractor} is not supported; "
            "from_sb3 imports MLP policies on flat observations (FlattenExtractor)"
        )
    return SB3Checkpoint(
        path=path,
        sb3_version=version,
        policy_class=policy_class,
        family=family,
        algorithm=_algorithm(data, family),
        observation_shape=obs_shape,
        observation_low=obs_low,
        observation_high=obs_high,
        n_actions=n_actions,
        action_low=action_low,
        action_high=action_high,
        policy_kwargs=policy_kwargs,
        use_sde=bool(data.get("use_sde", False)),
        state_dict=state_dict,
    )


def _algorithm(data: dict, family: str) -> str:
    """Best guess of the algorithm from hyper-parameters only it stores (informational)."""
    if family == ACTOR_CRITIC:
        return "ppo" if "clip_range" in data else "a2c" if "n_steps" in data else family
    if family == TD3:
        return "ddpg" if data.get("policy_delay") == 1 and data.get("target_noise_clip") == 0 else "td3"
    return family


def _policy_class_name(entry: Any) -> str:
    """The policy class name from the readable part of ``data["policy_class"]``."""
    if not isinstance(entry, dict):
        return "unknown"
    for key in ("__init__", "_build", "forward", "_predict"):
        match = re.match(r"<function (\w+)\.", str(entry.get(key, "")))
        if match:
            return match.group(1)
    return "unknown"


def _space(data: dict, key: str, path: Path) -> dict[str, Any]:
    """The readable fields of a space entry, with ``type`` set to the class name."""
    entry = data.get(key)
    if not isinstance(entry, dict) or ":type:" not in entry:
        raise SB3FormatError(
            f"{str(path)!r}: the 'data' file has no readable {key!r}; not a Stable-Baselines3 "
            "model checkpoint"
        )
    match = re.search(r"'([\w.]+)'", entry[":type:"])
    space = {k.lstrip("_"): v for k, v in entry.items() if not k.startswith(":")}
    space["type"] = match.group(1).rsplit(".", 1)[-1] if match else entry[":type:"]
    return space


def _shape(space: dict, path: Path, key: str) -> tuple[int, ...]:
    try:
        return tuple(int(n) for n in space["shape"])
    except (KeyError, TypeError, ValueError):
        raise SB3FormatError(
            f"{str(path)!r}: cannot read the shape of {key} (found {space.get('shape')!r})"
        ) from None


def _parse_array(text: Any) -> np.ndarray | None:
    """``str(np.ndarray)`` (or a number / list) -> float64 array; ``None`` if summarised."""
    if isinstance(text, (int, float)):
        return np.asarray([float(text)])
    if isinstance(text, list):
        return np.asarray(text, dtype=np.float64).ravel()
    if not isinstance(text, str) or "..." in text:
        return None
    tokens = text.replace("[", " ").replace("]", " ").replace(",", " ").split()
    try:
        return np.asarray([float(t) for t in tokens], dtype=np.float64)
    except ValueError:
        return None


def _bounds(space: dict, shape: tuple[int, ...], path: Path, key: str, *, strict: bool):
    """Read ``low`` / ``high`` of a Box of ``shape`` (``low_repr`` as fall-back)."""
    out = []
    for name in ("low", "high"):
        arr = _parse_array(space.get(name))
        if arr is None:
            arr = _parse_array(space.get(f"{name}_repr"))
        size = math.prod(shape)
        if arr is not None and arr.size == 1:
            arr = np.full(size, arr.item())
        if arr is None or arr.size != size:
            if strict:
                raise SB3FormatError(
                    f"{str(path)!r}: cannot read {key}.{name} (found {space.get(name)!r}); "
                    f"the bounds of a Box action space are needed to rescale actions"
                )
            logger.warning("%s: %s.%s unreadable; treating it as unbounded", path, key, name)
            arr = np.full(size, -math.inf if name == "low" else math.inf)
        arr = np.where(arr >= _FLOAT32_MAX, math.inf, np.where(arr <= -_FLOAT32_MAX, -math.inf, arr))
        out.append(arr.reshape(shape))
    return out[0], out[1]


def _family(sd: dict[str, torch.Tensor], policy_class: str, obs_space: dict, path: Path) -> str:
    """Recognise the policy family from tensor names; fail clearly on unsupported ones."""
    keys = list(sd)
    where = f"{str(path)!r} (policy {policy_class})"
    if obs_space["type"] in ("Dict", "Tuple") or "MultiInput" in policy_class:
        raise SB3FormatError(
            f"{where}: dict/tuple observations (MultiInputPolicy) are not supported; "
            "from_sb3 imports MLP policies on Box observations"
        )
    if "Cnn" in policy_class or any(".cnn." in k or k.startswith("cnn.") for k in keys):
        raise SB3FormatError(
            f"{where}: image (CNN) policies are not supported; from_sb3 imports MLP policies "
            "on flat Box observations"
        )
    if "Recurrent" in policy_class or "Lstm" in policy_class or any("lstm" in k for k in keys):
        raise SB3FormatError(
            f"{where}: recurrent (LSTM) policies are not supported; from_sb3 imports "
            "feed-forward MLP policies"
        )
    extractor = [k for k in keys if "features_extractor." in k]
    if extractor:
        raise SB3FormatError(
            f"{where}: a features extractor with parameters ({extractor[0]}, ...) is not "
            "supported; from_sb3 imports MLP policies with SB3's default FlattenExtractor"
        )
    if any(k.startswith("q_net.q_net.") for k in keys):
        return DQN
    if any(k.startswith("actor.latent_pi.") for k in keys):
        return SAC
    if any(k.startswith("actor.mu.") for k in keys):
        return TD3
    if any(k.startswith("action_net.") for k in keys):
        return ACTOR_CRITIC
    hint = ""
    if any(k.startswith(("quantile_net", "actor.qf", "critic.quantile")) for k in keys):
        hint = " (this looks like an sb3-contrib policy, e.g. QR-DQN or TQC)"
    raise SB3FormatError(
        f"{where}: unrecognised policy{hint}; supported are PPO/A2C MlpPolicy, DQN, TD3/DDPG "
        f"and SAC. Tensors found: {', '.join(keys[:8])}{', ...' if len(keys) > 8 else ''}"
    )


# --------------------------------------------------------------------------------------------
# Rebuilding the network
# --------------------------------------------------------------------------------------------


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
        weight = sd[f"{prefix}{i}.weight"]
        bias = sd.get(f"{prefix}{i}.bias")
        if weight.ndim != 2 or weight.shape[1] != width:
            raise SB3FormatError(
                f"{prefix}{i}.weight has shape {tuple(weight.shape)}, expected [*, {width}]"
            )
        layers.append(_linear(weight, bias))
        width = weight.shape[0]
        if final_activation or n < len(idx) - 1:
            layers.append(copy.deepcopy(activation))
    return layers, width


def _linear(weight: torch.Tensor, bias: torch.Tensor | None) -> nn.Linear:
    layer = nn.Linear(weight.shape[1], weight.shape[0], bias=bias is not None)
    with torch.no_grad():
        layer.weight.copy_(weight)
        if bias is not None:
            layer.bias.copy_(bias)
    return layer


class VecNormalizeObs(nn.Module):
    """SB3 ``VecNormalize``'s observation transform, ``[*B, D] -> [*B, D]``.

    ``clip((x - mean) / sqrt(var + epsilon), -clip_obs, clip_obs)``, computed in float64 as SB3
    does (its running statistics are float64), returned as float32.

    Example:
        >>> norm = VecNormalizeObs(mean=[1.0, 0.0], var=[4.0, 1.0])
        >>> norm(torch.tensor([[3.0, 100.0]]))
        tensor([[ 1., 10.]])
    """

    def __init__(self, mean, var, clip_obs: float = 10.0, epsilon: float = 1e-8):
        super().__init__()
        mean = torch.as_tensor(np.asarray(mean, dtype=np.float64).ravel())
        var = torch.as_tensor(np.asarray(var, dtype=np.float64).ravel())
        if mean.shape != var.shape or (var < 0).any() or not (clip_obs > 0 and epsilon >= 0):
            raise ValueError(
                "observation normalisation needs mean and var of the same shape, var >= 0, "
                f"clip_obs > 0 and epsilon >= 0 (got shapes {tuple(mean.shape)}, "
                f"{tuple(var.shape)}, clip_obs={clip_obs}, epsilon={epsilon})"
            )
        self.register_buffer("mean", mean)
        self.register_buffer("std", torch.sqrt(var + epsilon))
        self.clip_obs = float(clip_obs)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        z = (x.to(torch.float64) - self.mean) / self.std
        return z.clamp(-self.clip_obs, self.clip_obs).to(torch.float32)


def _normalization(spec, dim: int) -> VecNormalizeObs | None:
    """``None``, a mapping or an ``.npz`` path with ``mean``, ``var`` (+ ``clip_obs``, ``epsilon``)."""
    if spec is None:
        return None
    if isinstance(spec, (str, Path)):
        path = Path(spec)
        if not path.is_file():
            raise FileNotFoundError(f"observation normalisation file {str(path)!r} does not exist")
        with np.load(path, allow_pickle=False) as npz:
            spec = {k: npz[k] for k in npz.files}
    if not hasattr(spec, "keys") or not {"mean", "var"} <= set(spec.keys()):
        raise ValueError(
            "obs_normalization must be None, or a mapping / .npz file with 'mean' and 'var' "
            "(optionally 'clip_obs', 'epsilon'): SB3 VecNormalize's obs_rms.mean, obs_rms.var"
        )
    unknown = set(spec.keys()) - {"mean", "var", "clip_obs", "epsilon"}
    if unknown:
        raise ValueError(f"obs_normalization: unknown entries {sorted(unknown)}")
    norm = VecNormalizeObs(
        spec["mean"], spec["var"],
        clip_obs=float(spec.get("clip_obs", 10.0)), epsilon=float(spec.get("epsilon", 1e-8)),
    )
    if norm.mean.numel() != dim:
        raise ValueError(
            f"obs_normalization has {norm.mean.numel()} entries, the checkpoint observes {dim}"
        )
    return norm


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

    Example:
        >>> net = build_net(read_sb3("tests/data/td3_pendulum.zip"))  # doctest: +SKIP
        >>> net(torch.zeros(7, 3)).shape  # doctest: +SKIP
        torch.Size([7, 1])
    """
    sd, kw, family = ckpt.state_dict, ckpt.policy_kwargs, ckpt.family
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
        prefix = "actor.mu.0." if gsde_clip else "actor.mu."
        if f"{prefix}weight" not in sd or sd[f"{prefix}weight"].shape[1] != width:
            raise SB3FormatError(f"{ckpt.path}: SAC actor.mu missing or not {width} inputs wide")
        mu = _linear(sd[f"{prefix}weight"], sd.get(f"{prefix}bias"))
        layers.append(mu)
        if gsde_clip:
            bound = float(clip_mean if clip_mean is not None else kw.get("clip_mean", 2.0))
            layers.append(nn.Hardtanh(-bound, bound))
        out = mu.out_features
        squash = True  # SAC's squashed Gaussian: mode = tanh(mean), then unscaled
    else:  # ACTOR_CRITIC
        layers, width = _mlp(sd, "mlp_extractor.shared_net.", d, act, final_activation=True)
        pi, width = _mlp(sd, "mlp_extractor.policy_net.", width, act, final_activation=True)
        layers += pi
        if "action_net.weight" not in sd or sd["action_net.weight"].shape[1] != width:
            raise SB3FormatError(f"{ckpt.path}: action_net missing or not {width} inputs wide")
        layers.append(_linear(sd["action_net.weight"], sd.get("action_net.bias")))
        out = sd["action_net.weight"].shape[0]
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
    body = nn.Sequential(*layers) if layers else nn.Identity()
    net = SB3PolicyNet(
        body, ckpt.observation_shape, squash=squash, low=ckpt.action_low, high=ckpt.action_high,
        normalization=_normalization(obs_normalization, d),
    )
    return net.eval()


# --------------------------------------------------------------------------------------------
# Checking against the env and building the actor
# --------------------------------------------------------------------------------------------


def check_spaces(ckpt: SB3Checkpoint, env: str | EnvSpec) -> None:
    """Fail if ``ckpt``'s spaces do not match the environment ``env``'s.

    Observation and action shapes, discrete vs. continuous, the number of actions and the Box
    action bounds must agree (the bounds rescale and clip the actions). Observation bounds only
    log a warning when they differ (they do not enter SB3's forward pass, and they differ between
    gym versions of the same task, e.g. LunarLander-v2 / v3).

    Example:
        >>> check_spaces(read_sb3("tests/data/td3_pendulum.zip"), "acrobot")  # doctest: +SKIP
        Traceback (most recent call last):
        ValueError: ...: observation shape (3,) != (6,); is this checkpoint for another environment?
    """
    spec = get_spec(env)
    what = f"{ckpt.path}: checkpoint vs env {spec.name!r} ({spec.gym_id})"
    if ckpt.observation_shape != (spec.observation_dim,):
        raise ValueError(
            f"{what}: observation shape {ckpt.observation_shape} != ({spec.observation_dim},); "
            "is this checkpoint for another environment?"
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
        low, high = np.asarray(spec.action_low), np.asarray(spec.action_high)
        if ckpt.action_low.shape != low.shape or not (
            np.allclose(ckpt.action_low, low, rtol=1e-6, atol=1e-6)
            and np.allclose(ckpt.action_high, high, rtol=1e-6, atol=1e-6)
        ):
            raise ValueError(
                f"{what}: action bounds [{ckpt.action_low.tolist()}, {ckpt.action_high.tolist()}]"
                f" != [{low.tolist()}, {high.tolist()}]"
            )
    env_low, env_high = np.asarray(spec.observation_low), np.asarray(spec.observation_high)
    finite = np.isfinite(ckpt.observation_low) & np.isfinite(env_low)
    finite_h = np.isfinite(ckpt.observation_high) & np.isfinite(env_high)
    if not (
        np.allclose(ckpt.observation_low[finite], env_low[finite], rtol=1e-5, atol=1e-6)
        and np.allclose(ckpt.observation_high[finite_h], env_high[finite_h], rtol=1e-5, atol=1e-6)
    ):
        logger.warning(
            "%s: observation bounds differ (checkpoint [%s, %s], env [%s, %s]); using it anyway",
            what, ckpt.observation_low.tolist(), ckpt.observation_high.tolist(),
            env_low.tolist(), env_high.tolist(),
        )


def _warn_if_vecnormalize(path: Path) -> None:
    """RL Zoo keeps ``vecnormalize.pkl`` beside the zip or in a folder named after it."""
    for candidate in (path.parent / "vecnormalize.pkl", path.with_suffix("") / "vecnormalize.pkl"):
        if candidate.is_file():
            logger.warning(
                "%s: found %s: this model was trained on normalised observations; without "
                "obs_normalization=... its actions are wrong (see from_sb3's docstring)",
                path, candidate,
            )


def from_sb3(
    path: str | Path,
    *,
    env: str | EnvSpec | None = None,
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
        env: short name of the environment (a key of :data:`torchrl_trees.envs.ENVS`) or its
            :class:`EnvSpec`. The checkpoint's spaces are checked against it and the actor
            follows its action encoding (:func:`oracle_actor`). ``None``: no env check; the
            actor uses the checkpoint's own spaces.
        activation: override for the hidden-layer activation (a ``torch.nn`` activation name such
            as ``"ReLU"``, a class, or a module). By default the checkpoint's readable
            ``policy_kwargs["activation_fn"]``, else SB3's default (Tanh for PPO/A2C, ReLU for
            DQN/TD3/SAC). Needed only for a checkpoint saved with a custom activation.
        squash_output: override for PPO/A2C gSDE policies trained with ``squash_output=True``
            (read from ``policy_kwargs`` when present).
        clip_mean: override for SAC gSDE's ``clip_mean`` (read from ``policy_kwargs``, else 2.0).
        obs_normalization: for a model trained inside SB3's ``VecNormalize`` (RL Zoo's
            ``normalize: true``): a mapping or an ``.npz`` file with ``mean`` and ``var`` (and
            optionally ``clip_obs``, default 10, and ``epsilon``, default 1e-8), applied as
            :class:`VecNormalizeObs`. The statistics live in a pickle (``vecnormalize.pkl``) that
            this module does not open; export them where you trust the file, e.g. with SB3::

                v = VecNormalize.load("vecnormalize.pkl", venv)
                np.savez("obs_norm.npz", mean=v.obs_rms.mean, var=v.obs_rms.var,
                         clip_obs=v.clip_obs, epsilon=v.epsilon)

            A ``vecnormalize.pkl`` found beside the zip while this is ``None`` logs a warning.
        device: where the actor's parameters live.

    Returns:
        A ``TensorDictModule`` in eval mode reading ``"observation"`` ``[*B, D]`` and writing
        ``"action"``: an ``int64`` index ``[*B]`` for discrete actions (argmax of logits or
        Q-values) or a float32 action ``[*B, A]`` rescaled and clipped to the bounds, i.e. what
        SB3's ``policy.predict(obs, deterministic=True)`` returns. The parameters are frozen
        (``requires_grad=False``); ``actor.oracle_info`` holds ``env``, ``algorithm``
        (``"sb3-ppo"``, ...), ``architecture`` and ``metadata`` like :func:`load_oracle`'s.

    Raises:
        FileNotFoundError, SB3FormatError (a ``ValueError``): not an SB3 checkpoint, or an
        unsupported policy (CNN, recurrent, dict observations, ...).
        ValueError: the checkpoint's spaces do not match ``env``'s.

    Example:
        >>> from tensordict import TensorDict
        >>> actor = from_sb3("../shared/data/sb3/cp_ppo.zip", env="cartpole")  # doctest: +SKIP
        >>> td = TensorDict(observation=torch.zeros(5, 4), batch_size=[5])  # doctest: +SKIP
        >>> actor(td)["action"]  # doctest: +SKIP
        tensor([1, 1, 1, 1, 1])
    """
    ckpt = read_sb3(path)
    if env is not None:
        check_spaces(ckpt, env)
    if obs_normalization is None:
        _warn_if_vecnormalize(ckpt.path)
    net = build_net(
        ckpt, activation=activation, squash_output=squash_output, clip_mean=clip_mean,
        obs_normalization=obs_normalization,
    )
    net.requires_grad_(False)
    if env is not None:
        actor = oracle_actor(net, env)
    else:
        head = GreedyAction() if ckpt.discrete else ClipAction(ckpt.action_low, ckpt.action_high)
        actor = TensorDictModule(
            nn.Sequential(net, head), in_keys=["observation"], out_keys=["action"]
        ).eval()
    actor = actor.to(device)
    actor.oracle_info = {
        "env": None if env is None else get_spec(env).name,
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
