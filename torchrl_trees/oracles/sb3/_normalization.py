"""Observation normalisation of models trained inside SB3's ``VecNormalize`` (RL Zoo ``normalize: true``).

The statistics live in a pickle (``vecnormalize.pkl``) that is never opened here: the user passes
them as a mapping or an ``.npz`` file. The ``.npz`` (a zip of ``.npy`` arrays) may be hostile: its
size, its members' sizes and its arrays' declared shapes are bounded before anything is allocated.
"""

from __future__ import annotations

import io
import logging
import math
import zipfile
import zlib
from pathlib import Path

import numpy as np
import torch
from torch import nn

from torchrl_trees._io import MiB, UntrustedInputError, check_file_size, read_zip_member
from torchrl_trees.oracles.sb3._archive import MAX_SPACE_ELEMENTS, _short, check_zip_directory

__all__ = ["MAX_NORMALIZATION_BYTES", "VecNormalizeObs", "normalization", "warn_if_vecnormalize"]

logger = logging.getLogger(__name__)

# The .npz file, and the sum of its members' uncompressed sizes: mean and var of MAX_SPACE_ELEMENTS
# float64 values take 16 MB. Each array holds at most MAX_SPACE_ELEMENTS values.
MAX_NORMALIZATION_BYTES = 32 * MiB
_NPZ_DIRECTORY_BYTES = 64 * 1024  # np.savez writes one small directory entry per array
_ENTRIES = ("mean", "var", "clip_obs", "epsilon")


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
        if mean.shape != var.shape or (var < 0).any() or not (clip_obs > 0 and 0 <= epsilon < math.inf):
            raise ValueError(
                "observation normalisation needs mean and var of the same shape, var >= 0, "
                f"clip_obs > 0 and epsilon >= 0 (got shapes {tuple(mean.shape)}, "
                f"{tuple(var.shape)}, clip_obs={clip_obs}, epsilon={epsilon})"
            )
        for name, values in (("mean", mean), ("var", var)):
            bad = int((~torch.isfinite(values)).sum())
            if bad:
                raise ValueError(f"{name} holds {bad:,} non-finite value(s) "
                                 f"(NaN or inf) among its {values.numel():,}; the statistics are corrupt")
        self.register_buffer("mean", mean)
        self.register_buffer("std", torch.sqrt(var + epsilon))
        self.clip_obs = float(clip_obs)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        z = (x.to(torch.float64) - self.mean) / self.std
        return z.clamp(-self.clip_obs, self.clip_obs).to(torch.float32)


def normalization(spec, dim: int) -> VecNormalizeObs | None:
    """``None``, a mapping or an ``.npz`` path with ``mean``, ``var`` (+ ``clip_obs``, ``epsilon``)."""
    if spec is None:
        return None
    source = "obs_normalization"
    if isinstance(spec, (str, Path)):
        path = Path(spec)
        if not path.is_file():
            raise FileNotFoundError(f"observation normalisation file {str(path)!r} does not exist")
        source = f"obs_normalization {str(path)!r}"
        spec = read_npz(path)
    if not hasattr(spec, "keys") or not {"mean", "var"} <= set(spec.keys()):
        raise ValueError(
            "obs_normalization must be None, or a mapping / .npz file with 'mean' and 'var' "
            "(optionally 'clip_obs', 'epsilon'): SB3 VecNormalize's obs_rms.mean, obs_rms.var"
            f" (got {source})"
        )
    unknown = set(spec.keys()) - set(_ENTRIES)
    if unknown:
        raise ValueError(f"{source}: unknown entries {_short(sorted(map(str, unknown)))}")
    keys = set(spec.keys())
    try:
        norm = VecNormalizeObs(
            spec["mean"], spec["var"],
            clip_obs=_scalar(spec["clip_obs"] if "clip_obs" in keys else 10.0, "clip_obs"),
            epsilon=_scalar(spec["epsilon"] if "epsilon" in keys else 1e-8, "epsilon"),
        )
    except (TypeError, ValueError) as err:
        raise ValueError(f"{source}: {err}") from None
    if norm.mean.numel() != dim:
        raise ValueError(
            f"{source} has {norm.mean.numel()} entries, the checkpoint observes {dim}"
        )
    return norm


def _scalar(value, name: str) -> float:
    """One number (``clip_obs``, ``epsilon``), given as a number or a one-element array."""
    array = np.asarray(value, dtype=np.float64)
    if array.size != 1:
        raise ValueError(f"{name} must be one number, got an array of shape {array.shape}")
    return float(array.reshape(()))


def read_npz(path: Path) -> dict[str, np.ndarray]:
    """The arrays of an ``.npz`` of normalisation statistics, each bounded before it is allocated.

    Like ``np.load(path, allow_pickle=False)``, but the file (``MAX_NORMALIZATION_BYTES``), its
    directory, its members' sizes and every array's declared shape (``MAX_SPACE_ELEMENTS``) are
    checked first, and only numeric arrays are read.
    """
    what = "normalisation statistics file (.npz, MAX_NORMALIZATION_BYTES)"
    check_file_size(str(path), limit=MAX_NORMALIZATION_BYTES, what=what)
    if not zipfile.is_zipfile(path):
        raise ValueError(f"obs_normalization {str(path)!r} is not an .npz file (np.savez writes a "
                         "zip archive of .npy arrays)")
    check_zip_directory(path, limit=_NPZ_DIRECTORY_BYTES, what=what)
    try:
        with zipfile.ZipFile(path) as archive:
            members = {(n[:-4] if n.endswith(".npy") else n): n for n in archive.namelist()}
            unknown = set(members) - set(_ENTRIES)
            if unknown:
                raise ValueError(f"obs_normalization {str(path)!r}: unknown entries "
                                 f"{_short(sorted(unknown))}")
            declared = sum(archive.getinfo(n).file_size for n in members.values())
            if declared > MAX_NORMALIZATION_BYTES:
                raise UntrustedInputError(
                    f"{str(path)!r}: its members {_short(sorted(members.values()))} declare "
                    f"{declared:,} bytes uncompressed, more than the {MAX_NORMALIZATION_BYTES:,} "
                    f"bytes a {what} may have"
                )
            return {key: _read_npy(archive, path, member, what) for key, member in members.items()}
    except (zipfile.BadZipFile, zlib.error, EOFError, OSError, RuntimeError, NotImplementedError) as err:
        raise ValueError(f"obs_normalization {str(path)!r}: unreadable .npz archive "
                         f"({type(err).__name__}: {_short(str(err))})") from None


def _read_npy(archive: zipfile.ZipFile, path: Path, member: str, what: str) -> np.ndarray:
    """One ``.npy`` member: header parsed and checked, then the values copied out of its bytes."""
    blob = read_zip_member(archive, member, limit=MAX_NORMALIZATION_BYTES, what=what)
    where = f"obs_normalization {str(path)!r}, member {member!r}"
    f = io.BytesIO(blob)
    try:
        version = np.lib.format.read_magic(f)
        if version == (1, 0):
            shape, fortran, dtype = np.lib.format.read_array_header_1_0(f)
        elif version == (2, 0):
            shape, fortran, dtype = np.lib.format.read_array_header_2_0(f)
        else:
            raise ValueError(f"unsupported .npy format version {version}")
    except (ValueError, SyntaxError, TypeError) as err:
        raise ValueError(f"{where} is not a .npy array ({_short(str(err))})") from None
    if dtype.kind not in "biuf" or dtype.hasobject:
        raise ValueError(f"{where} holds {dtype} values; normalisation statistics are numbers "
                         "(objects are never unpickled)")
    if any(n < 0 or n > MAX_SPACE_ELEMENTS for n in shape) or math.prod(shape) > MAX_SPACE_ELEMENTS:
        raise UntrustedInputError(
            f"{where} declares an array of shape {_short(shape) if all(n < 10**9 for n in shape) else '(...)'}, "
            f"more than the {MAX_SPACE_ELEMENTS:,} elements (MAX_SPACE_ELEMENTS) or with negative "
            "dimensions; an observation has at most that many"
        )
    count = math.prod(shape)
    if len(blob) - f.tell() != count * dtype.itemsize:
        raise ValueError(f"{where} declares shape {shape} ({count * dtype.itemsize:,} bytes) but "
                         f"holds {len(blob) - f.tell():,} bytes of data; the file is truncated or corrupt")
    values = np.frombuffer(blob, dtype=dtype, count=count, offset=f.tell())
    return values.reshape(shape, order="F" if fortran else "C").copy()


def warn_if_vecnormalize(path: Path) -> None:
    """RL Zoo keeps ``vecnormalize.pkl`` beside the zip or in a folder named after it."""
    for candidate in (path.parent / "vecnormalize.pkl", path.with_suffix("") / "vecnormalize.pkl"):
        if candidate.is_file():
            logger.warning(
                "%s: found %s: this model was trained on normalised observations; without "
                "obs_normalization=... its actions are wrong (see from_sb3's docstring)",
                path, candidate,
            )
