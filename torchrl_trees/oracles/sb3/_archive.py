"""Reading a Stable-Baselines3 ``.zip`` without unpickling: its spaces from the JSON ``data`` file,
its policy family from the tensor names of ``policy.pth`` (``torch.load(weights_only=True)``).

The zip may be hostile: every size is bounded before it is allocated (the ``MAX_*`` constants
below) and a refusal is an :class:`SB3FormatError` naming the file, the member or field, and the
limit.
"""

from __future__ import annotations

import io
import logging
import math
import re
import zipfile
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from torchrl_trees._io import (
    MiB,
    UntrustedInputError,
    check_file_size,
    check_finite,
    loads_json,
    read_zip_member,
    safe_torch_load,
)

__all__ = ["ACTOR_CRITIC", "DQN", "MAX_DATA_BYTES", "MAX_DISCRETE_ACTIONS", "MAX_POLICY_BYTES",
           "MAX_SPACE_DIMS", "MAX_SPACE_ELEMENTS", "MAX_ZIP_BYTES", "MAX_ZIP_DIRECTORY_BYTES", "SAC",
           "TD3", "SB3Checkpoint", "SB3FormatError", "read_sb3"]

logger = logging.getLogger(__name__)

# Policy families, recognised from the tensor names of ``policy.pth``.
ACTOR_CRITIC, DQN, TD3, SAC = "actor_critic", "dqn", "td3", "sac"
# Values at or beyond float32's largest finite number stand for "unbounded" in gym spaces.
_FLOAT32_MAX = float(np.finfo(np.float32).max)

# Bounds on an untrusted SB3 zip, each checked before the bytes or arrays are allocated. Generous
# for MLP policies of MuJoCo / Atari-RAM size: their policy.pth is a few MB, their 'data' JSON well
# under 1 MB, their spaces a few hundred elements (flattened Atari frames: about 1e5).
MAX_ZIP_BYTES = 256 * MiB  # the whole .zip file (policy.pth + optimizer state + data + ...)
MAX_ZIP_DIRECTORY_BYTES = 1 * MiB  # its central directory (SB3 writes 6 entries, about 500 bytes)
MAX_DATA_BYTES = 16 * MiB  # the JSON 'data' member, uncompressed
MAX_POLICY_BYTES = 64 * MiB  # the 'policy.pth' member, uncompressed (and each of its tensors)
MAX_VERSION_BYTES = 4096  # the '_stable_baselines3_version' member
MAX_SPACE_DIMS = 4  # dimensions of an observation / action space's shape
MAX_SPACE_ELEMENTS = 1_000_000  # elements of an observation / action space (product of the shape)
MAX_DISCRETE_ACTIONS = 1_000_000  # n of a Discrete action space
# A Box's low / high written as text: at most this many characters per element (float32's
# "-3.4028235e+38" and numpy's separators take under 30).
_MAX_CHARS_PER_ELEMENT = 64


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
        normalized: whether it was trained inside SB3's ``VecNormalize`` (PPO, A2C), ``None`` where
            the checkpoint cannot tell (TD3, SAC, DQN).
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
    normalized: bool | None = None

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
            does not support (the message says which and what is supported), or exceeds a bound
            (``MAX_ZIP_BYTES``, ``MAX_DATA_BYTES``, ``MAX_POLICY_BYTES``, ``MAX_SPACE_DIMS``,
            ``MAX_SPACE_ELEMENTS``, ...; checked before the memory is allocated), or holds NaN /
            inf weights. The message names the file, the member or field, and the limit.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no SB3 checkpoint at {str(path)!r}: the file does not exist")
    try:
        check_file_size(str(path), limit=MAX_ZIP_BYTES,
                        what="Stable-Baselines3 checkpoint (MAX_ZIP_BYTES)")
    except UntrustedInputError as err:
        raise SB3FormatError(str(err)) from None
    if not zipfile.is_zipfile(path):
        raise SB3FormatError(
            f"{str(path)!r} is not a Stable-Baselines3 checkpoint: SB3 saves a .zip archive "
            "(model.save('name') writes name.zip); this file is not a zip archive"
        )
    check_zip_directory(path, limit=MAX_ZIP_DIRECTORY_BYTES,
                        what="Stable-Baselines3 checkpoint (MAX_ZIP_DIRECTORY_BYTES)",
                        error=SB3FormatError)
    try:
        archive = zipfile.ZipFile(path)
    except (zipfile.BadZipFile, OSError, ValueError, EOFError) as err:
        raise SB3FormatError(f"{str(path)!r}: unreadable zip archive ({err})") from None
    with archive:
        names = set(archive.namelist())
        missing = [m for m in ("data", "policy.pth") if m not in names]
        if missing:
            raise SB3FormatError(
                f"{str(path)!r} is not a Stable-Baselines3 checkpoint: the archive lacks "
                f"{' and '.join(missing)} (found: {_short(', '.join(sorted(names)) or 'nothing')})"
            )
        raw = _member(archive, path, "data", MAX_DATA_BYTES, "Stable-Baselines3 'data' member (MAX_DATA_BYTES)")
        try:
            data = loads_json(raw.decode("utf-8"), source=str(path), what="'data' member (JSON)")
        except UntrustedInputError as err:  # nested deeper than JSON_MAX_DEPTH
            raise SB3FormatError(str(err)) from None
        except (ValueError, RecursionError) as err:  # not UTF-8, JSONDecodeError, over-long integers
            raise SB3FormatError(
                f"{str(path)!r}: the archive's 'data' member is not JSON ({_short(str(err))}); "
                "it does not look like a Stable-Baselines3 checkpoint"
            ) from None
        del raw
        blob = _member(archive, path, "policy.pth", MAX_POLICY_BYTES,
                       "Stable-Baselines3 'policy.pth' (MAX_POLICY_BYTES)")
        buffer = io.BytesIO(blob)
        buffer.name = "policy.pth"  # messages name the member, not "<BytesIO>"
        try:
            state_dict = safe_torch_load(buffer, what="set of plain tensors (an SB3 policy's weights)",
                                         max_bytes=MAX_POLICY_BYTES)
        except ValueError as err:
            raise SB3FormatError(f"{str(path)!r}: {err}") from None
        del blob, buffer
        version = "unknown"
        if "_stable_baselines3_version" in names:
            version = _member(archive, path, "_stable_baselines3_version", MAX_VERSION_BYTES,
                              "Stable-Baselines3 version string").decode("utf-8", "replace").strip()
    if not isinstance(data, dict) or not isinstance(state_dict, dict):
        raise SB3FormatError(f"{str(path)!r}: unexpected content; not a Stable-Baselines3 checkpoint")
    state_dict = {k: v for k, v in state_dict.items() if isinstance(k, str) and isinstance(v, torch.Tensor)}
    check_finite(state_dict, lambda key: f"{str(path)!r}: tensor {key!r} of member 'policy.pth'",
                 "the model diverged or the file is corrupt, and its actions would be meaningless", SB3FormatError)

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
            n_actions = _integer(act_space["n"])
            start = _integer(act_space.get("start", 0))
        except (KeyError, TypeError, ValueError):
            raise SB3FormatError(
                f"{str(path)!r}: cannot read the Discrete action space's n / start "
                f"(found {_short(act_space.get('n'))}, {_short(act_space.get('start'))})"
            ) from None
        if not 1 <= n_actions <= MAX_DISCRETE_ACTIONS:
            raise SB3FormatError(
                f"{str(path)!r}: action_space.n = {_short(n_actions)} is not between 1 and "
                f"{MAX_DISCRETE_ACTIONS:,} (MAX_DISCRETE_ACTIONS)"
            )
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

    policy_kwargs = data.get("policy_kwargs")
    policy_kwargs = {k: v for k, v in (policy_kwargs if isinstance(policy_kwargs, dict) else {}).items()
                     if not k.startswith(":")}  # ":type:", ":serialized:": the pickle's fields
    extractor = policy_kwargs.get("features_extractor_class")
    if extractor is not None and "FlattenExtractor" not in str(extractor):
        raise SB3FormatError(
            f"{str(path)!r}: custom features extractor {_short(extractor)} is not supported; "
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
        normalized=_trained_normalized(data, family),
    )


def _trained_normalized(data: dict, family: str) -> bool | None:
    """Whether the model trained inside ``VecNormalize``, from the readable side of SB3's ``data``.

    PPO and A2C keep ``_last_original_obs`` (the unnormalised last observations) only inside
    ``VecNormalize``, else null. TD3, SAC and DQN always keep it, so for them: ``None``, unknown.
    """
    if family != "actor_critic":
        return None
    return data.get("_last_original_obs") is not None


def check_zip_directory(path: Path, *, limit: int, what: str, error: type[Exception] = UntrustedInputError) -> None:
    """Refuse a zip whose central directory exceeds ``limit`` bytes, before ``zipfile`` parses it.

    ``zipfile.ZipFile`` builds one ``ZipInfo`` (some 400 bytes) per entry of the directory: a
    256 MB file of empty entries costs gigabytes. The size is read from the end-of-directory record.
    """
    end_record = getattr(zipfile, "_EndRecData", None)  # the stdlib's own reader of that record
    if end_record is None:  # pragma: no cover - every CPython 3.x has it
        return
    with open(path, "rb") as f:
        record = end_record(f)
    if record is None:
        return  # not a zip: the caller's is_zipfile / ZipFile refuses it
    size = record[getattr(zipfile, "_ECD_SIZE", 5)]
    entries = record[getattr(zipfile, "_ECD_ENTRIES_TOTAL", 4)]
    if size > limit:
        raise error(f"{str(path)!r}: its zip directory takes {size:,} bytes ({entries:,} entries), more "
                    f"than the {limit:,} bytes a {what} may have; is it the right file?")


def _member(archive: zipfile.ZipFile, path: Path, member: str, limit: int, what: str) -> bytes:
    """``read_zip_member`` with every failure as an :class:`SB3FormatError` naming file and member."""
    try:
        return read_zip_member(archive, member, limit=limit, what=what)
    except UntrustedInputError as err:
        raise SB3FormatError(str(err)) from None
    except (zipfile.BadZipFile, zlib.error, EOFError, OSError, RuntimeError, NotImplementedError,
            ValueError) as err:  # bad CRC (a header lying about the size), corrupt stream, encryption
        raise SB3FormatError(
            f"{str(path)!r}: cannot read member {member!r} of the archive: {type(err).__name__}: "
            f"{_short(str(err))}; the zip is corrupt or was not written by Stable-Baselines3"
        ) from None


def _short(value: Any, limit: int = 120) -> str:
    """``repr(value)`` cut to ``limit`` characters (values read from the file can be huge)."""
    if isinstance(value, int) and not isinstance(value, bool) and abs(value) >= 10**limit:
        return f"<an integer of more than {limit} digits>"
    text = value if isinstance(value, str) and not isinstance(value, bool) else repr(value)
    return text if len(text) <= limit else f"{text[:limit]}... ({len(text):,} characters)"


def _integer(value: Any) -> int:
    """An integer read from the JSON: an ``int``, an integral ``float`` or decimal text (``"2"``)."""
    if isinstance(value, bool):
        raise TypeError("a boolean is not a count")
    if isinstance(value, int):
        return value
    if isinstance(value, float):
        if not value.is_integer():
            raise ValueError(f"{value!r} is not an integer")
        return int(value)
    if isinstance(value, str) and len(value) <= 32:
        return int(value.strip())
    raise TypeError(f"{_short(value)} is not an integer")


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
    kind = str(entry[":type:"])[:1000]
    match = re.search(r"'([\w.]+)'", kind)
    space = {str(k).lstrip("_"): v for k, v in entry.items() if not str(k).startswith(":")}
    space["type"] = match.group(1).rsplit(".", 1)[-1] if match else _short(kind)
    return space


def _shape(space: dict, path: Path, key: str) -> tuple[int, ...]:
    """The space's shape: at most ``MAX_SPACE_DIMS`` positive integers, ``MAX_SPACE_ELEMENTS`` in all."""
    raw = space.get("shape")
    where = f"{str(path)!r}: {key}.shape"
    if not isinstance(raw, list | tuple):
        raise SB3FormatError(f"{where}: cannot read the shape of {key} (found {_short(repr(raw))}); "
                             "expected a list of dimensions")
    if len(raw) > MAX_SPACE_DIMS:
        raise SB3FormatError(f"{where} has {len(raw):,} dimensions, more than the {MAX_SPACE_DIMS} "
                             "(MAX_SPACE_DIMS) an SB3 space may have here")
    dims = []
    for n in raw:
        try:
            if isinstance(n, str):  # SB3 writes the dimensions as JSON numbers
                raise TypeError(n)
            dim = _integer(n)
        except (TypeError, ValueError):
            raise SB3FormatError(f"{where}: dimension {_short(repr(n))} is not an integer "
                                 f"(found {_short(repr(raw))})") from None
        if dim < 1:
            raise SB3FormatError(f"{where}: dimension {dim} of {_short(repr(raw))} is not positive")
        if dim > MAX_SPACE_ELEMENTS:
            raise SB3FormatError(f"{where}: dimension {_short(dim)} is more than the "
                                 f"{MAX_SPACE_ELEMENTS:,} elements (MAX_SPACE_ELEMENTS) an SB3 space "
                                 "may have here")
        dims.append(dim)
    size = math.prod(dims)
    if size > MAX_SPACE_ELEMENTS:
        raise SB3FormatError(f"{where} = {tuple(dims)} has {size:,} elements, more than the "
                             f"{MAX_SPACE_ELEMENTS:,} (MAX_SPACE_ELEMENTS) an SB3 space may have here")
    return tuple(dims)


def _parse_array(text: Any, size: int) -> np.ndarray | None:
    """``str(np.ndarray)`` (or a number / list) -> float64 array; ``None`` if summarised or unreadable.

    ``size`` (the space's element count) bounds the work: longer text or lists are unreadable.
    """
    if isinstance(text, bool):
        return None
    if isinstance(text, int | float):
        return np.asarray([float(text)])
    if isinstance(text, list):
        if len(text) > size:
            return None
        try:
            arr = np.asarray(text, dtype=np.float64).ravel()
        except (TypeError, ValueError, OverflowError):
            return None
        return arr if arr.size <= size else None
    if not isinstance(text, str) or "..." in text or len(text) > _MAX_CHARS_PER_ELEMENT * size + 64:
        return None
    tokens = text.replace("[", " ").replace("]", " ").replace(",", " ").split()
    if len(tokens) > size:
        return None
    try:
        return np.asarray([float(t) for t in tokens], dtype=np.float64)
    except ValueError:
        return None


def _bounds(space: dict, shape: tuple[int, ...], path: Path, key: str, *, strict: bool):
    """Read ``low`` / ``high`` of a Box of ``shape`` (``low_repr`` as fall-back).

    ``strict`` (action spaces): unreadable or NaN bounds, or ``low > high``, raise; otherwise
    (observation spaces) they are treated as unbounded with a warning.
    """
    size = math.prod(shape)
    out = []
    for name in ("low", "high"):
        arr = _parse_array(space.get(name), size)
        if arr is None:
            arr = _parse_array(space.get(f"{name}_repr"), size)
        if arr is not None and arr.size == 1:
            arr = np.full(size, arr.item())
        if arr is None or arr.size != size or np.isnan(arr).any():
            if strict:
                raise SB3FormatError(
                    f"{str(path)!r}: cannot read {key}.{name} (found {_short(space.get(name))}); "
                    f"the bounds of a Box action space are needed to rescale actions"
                )
            logger.warning("%s: %s.%s unreadable; treating it as unbounded", path, key, name)
            arr = np.full(size, -math.inf if name == "low" else math.inf)
        arr = np.where(arr >= _FLOAT32_MAX, math.inf, np.where(arr <= -_FLOAT32_MAX, -math.inf, arr))
        out.append(arr.reshape(shape))
    if strict and (out[0] > out[1]).any():
        raise SB3FormatError(f"{str(path)!r}: {key} has low > high ({_short(out[0].tolist())} > "
                             f"{_short(out[1].tolist())})")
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
    for prefix, family in (("q_net.q_net.", DQN), ("actor.latent_pi.", SAC), ("actor.mu.", TD3),
                           ("action_net.", ACTOR_CRITIC)):  # SAC's actor also has actor.mu.
        if any(k.startswith(prefix) for k in keys):
            return family
    hint = ""
    if any(k.startswith(("quantile_net", "actor.qf", "critic.quantile")) for k in keys):
        hint = " (this looks like an sb3-contrib policy, e.g. QR-DQN or TQC)"
    raise SB3FormatError(
        f"{where}: unrecognised policy{hint}; supported are PPO/A2C MlpPolicy, DQN, TD3/DDPG "
        f"and SAC. Tensors found: {', '.join(keys[:8])}{', ...' if len(keys) > 8 else ''}"
    )
