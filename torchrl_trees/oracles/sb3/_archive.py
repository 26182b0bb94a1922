"""Reading a Stable-Baselines3 ``.zip`` without unpickling: its spaces from the JSON ``data`` file,
its policy family from the tensor names of ``policy.pth`` (``torch.load(weights_only=True)``)."""

from __future__ import annotations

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

from torchrl_trees._io import safe_torch_load

__all__ = ["ACTOR_CRITIC", "DQN", "SAC", "TD3", "SB3Checkpoint", "SB3FormatError", "read_sb3"]

logger = logging.getLogger(__name__)

# Policy families, recognised from the tensor names of ``policy.pth``.
ACTOR_CRITIC, DQN, TD3, SAC = "actor_critic", "dqn", "td3", "sac"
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
        >>> ckpt = read_sb3("cp_ppo.zip")  # doctest: +SKIP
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
        >>> read_sb3("mc_dqn.zip").family  # doctest: +SKIP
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
            state_dict = safe_torch_load(io.BytesIO(archive.read("policy.pth")),
                                         what="set of plain tensors ('policy.pth' of an SB3 zip)")
        except ValueError as err:
            raise SB3FormatError(f"{str(path)!r}: {err}") from None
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
