"""Observation normalisation of models trained inside SB3's ``VecNormalize`` (RL Zoo ``normalize: true``).

The statistics come as a mapping, an ``.npz`` file or SB3's own pickle (``VecNormalize.save``:
``vec_normalize.pkl``, RL Zoo's ``vecnormalize.pkl``). All may be hostile: the ``.npz`` (a zip of
``.npy`` arrays) has its size, its members' sizes and its arrays' declared shapes bounded before
anything is allocated; the pickle is bounded in size and read by an unpickler that admits only the
names such a file holds, as inert records, so no code of the file's choosing ever runs.
"""

from __future__ import annotations

import io
import logging
import math
import pickle
import zipfile
import zlib
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from torchrl_trees._io import (
    MiB,
    UntrustedInputError,
    check_file_size,
    read_bounded,
    read_zip_member,
)
from torchrl_trees.oracles.sb3._archive import MAX_SPACE_ELEMENTS, _short, check_zip_directory

__all__ = ["MAX_NORMALIZATION_BYTES", "VECNORMALIZE_FILES", "VecNormalizeObs", "find_vecnormalize", "normalization",
           "read_vecnormalize"]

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
    """``None``, a mapping, an ``.npz`` or SB3's ``.pkl`` with ``mean``, ``var`` (+ ``clip_obs``, ``epsilon``)."""
    if spec is None:
        return None
    source = "obs_normalization"
    if isinstance(spec, (str, Path)):
        path = Path(spec)
        if not path.is_file():
            raise FileNotFoundError(f"observation normalisation file {str(path)!r} does not exist")
        source = f"obs_normalization {str(path)!r}"
        spec = read_vecnormalize(path) if path.suffix == ".pkl" else read_npz(path)
        if spec is None:  # VecNormalize(norm_obs=False): the policy saw raw observations
            return None
    if not hasattr(spec, "keys") or not {"mean", "var"} <= set(spec.keys()):
        raise ValueError(
            "obs_normalization must be None, SB3's VecNormalize .pkl, or a mapping / .npz file with 'mean' and 'var' "
            "(optionally 'clip_obs', 'epsilon'): SB3 VecNormalize's obs_rms.mean, obs_rms.var"
            f" (got {source})"
        )
    keys = set(spec.keys())
    unknown = keys - set(_ENTRIES)
    if unknown:
        raise ValueError(f"{source}: unknown entries {_short(sorted(map(str, unknown)))}")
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
            members = {n.removesuffix(".npy"): n for n in archive.namelist()}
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
        read_header = {(1, 0): np.lib.format.read_array_header_1_0,
                       (2, 0): np.lib.format.read_array_header_2_0}.get(version)
        if read_header is None:
            raise ValueError(f"unsupported .npy format version {version}")
        shape, fortran, dtype = read_header(f)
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


# ---- SB3's VecNormalize pickle, read without running it
# ``VecNormalize.save`` pickles the whole wrapper but its venv. Only the observation statistics are
# used; the rest (the spaces and their RNGs, the reward statistics, the last observations) is read
# as inert records and dropped. Only the names below resolve: SB3's and gymnasium's classes to
# ``_Record`` (nothing of theirs runs), numpy's array and scalar rebuilders to checked versions
# that allocate nothing beyond the file's own bytes; any other name refuses the file.

VECNORMALIZE_FILES = ("vec_normalize.pkl", "vecnormalize.pkl")
"""Where SB3 (``VecNormalize.save``, its docs' name) and RL Zoo put the statistics, beside the zip or
in a folder named after it."""

_PKL_WHAT = "VecNormalize statistics file (.pkl, MAX_NORMALIZATION_BYTES)"


class _Record:
    """What an admitted class or constructor becomes: its arguments and pickled state, nothing run."""

    def __init__(self, *args, **kwargs):
        self.args, self.state = args, None

    def __setstate__(self, state):
        self.state = state


_NDARRAY = object()  # numpy.ndarray as the pickle names it: only _reconstruct may take it


def _reconstruct(subtype, shape, dtype):
    # numpy pickles every array as ``_reconstruct(ndarray, (0,), b"b")`` and then ``__setstate__``
    # with its shape and bytes, whose length numpy checks against the shape: nothing is allocated
    # beyond the file's bytes. Anything else could ask for an array of any size.
    if subtype is not _NDARRAY or tuple(shape) != (0,):
        raise pickle.UnpicklingError("an array that numpy's own pickling does not write")
    return np.ndarray((0,), np.dtype(dtype))


def _dtype(spec, align=False, copy=False):
    dtype = np.dtype(spec, align, copy)
    if dtype.hasobject:
        raise pickle.UnpicklingError("an object array, which could hold anything")
    return dtype


def _numpy_scalar(dtype, data=None):
    if not isinstance(dtype, np.dtype) or not isinstance(data, bytes) or len(data) != dtype.itemsize:
        raise pickle.UnpicklingError("a numpy scalar that numpy's own pickling does not write")
    return np.frombuffer(data, dtype=dtype)[0]


_RECORDS = {
    ("stable_baselines3.common.vec_env.vec_normalize", "VecNormalize"),
    ("stable_baselines3.common.running_mean_std", "RunningMeanStd"),
    *((f"{gym}.spaces.{module}", cls) for gym in ("gymnasium", "gym") for module, cls in (
        ("box", "Box"), ("discrete", "Discrete"), ("dict", "Dict"), ("multi_discrete", "MultiDiscrete"),
        ("multi_binary", "MultiBinary"), ("tuple", "Tuple"))),
    *(("numpy.random._pickle", f) for f in ("__generator_ctor", "__bit_generator_ctor", "__randomstate_ctor")),
    ("numpy.random._pcg64", "PCG64"), ("numpy.random._pcg64", "PCG64DXSM"), ("numpy.random._mt19937", "MT19937"),
    ("numpy.random.bit_generator", "__pyx_unpickle_SeedSequence"), ("numpy.random.bit_generator", "SeedSequence"),
    ("collections", "OrderedDict"),
}
_NUMPY = {("numpy", "ndarray"): _NDARRAY, ("numpy", "dtype"): _dtype}
for _module in ("numpy.core.multiarray", "numpy._core.multiarray"):
    _NUMPY[_module, "_reconstruct"], _NUMPY[_module, "scalar"] = _reconstruct, _numpy_scalar


class _StatisticsUnpickler(pickle.Unpickler):
    def find_class(self, module: str, name: str):
        if (module, name) in _RECORDS:
            return _Record
        if (module, name) in _NUMPY:
            return _NUMPY[module, name]
        raise pickle.UnpicklingError(f"it names {_short(module)}.{_short(name)}, which a VecNormalize file does not hold")


def read_vecnormalize(path: str | Path) -> dict[str, Any] | None:
    """``mean``, ``var``, ``clip_obs`` and ``epsilon`` from SB3's ``VecNormalize.save`` pickle.

    ``None`` when the wrapper did not normalise observations (``norm_obs=False``). The pickle is
    bounded in size (``MAX_NORMALIZATION_BYTES``) and read by an unpickler that admits only the
    names such a file holds, each as an inert record: no code of the file's choosing runs. A file it
    cannot read is refused with the command that converts it, with SB3, where you trust it.
    """
    path = Path(path)
    blob = read_bounded(path, limit=MAX_NORMALIZATION_BYTES, what=_PKL_WHAT)
    try:
        top = _StatisticsUnpickler(io.BytesIO(blob)).load()
    except (pickle.UnpicklingError, EOFError, ValueError, TypeError, IndexError, KeyError, AttributeError,
            MemoryError, RecursionError) as err:
        raise ValueError(f"{str(path)!r} is not a VecNormalize file that can be read safely "
                         f"({type(err).__name__}: {_short(str(err))}). {_convert_hint(path)}") from None
    state = top.state if isinstance(top, _Record) else None
    rms = state.get("obs_rms") if isinstance(state, dict) else None
    if not isinstance(rms, _Record) or not isinstance(rms.state, dict):
        raise ValueError(f"{str(path)!r} holds no VecNormalize observation statistics (obs_rms). "
                         f"{_convert_hint(path)}")
    if not state.get("norm_obs", True):
        return None
    if state.get("norm_obs_keys") or isinstance(rms.state.get("mean"), dict):
        raise ValueError(f"{str(path)!r} normalises dict observations; from_sb3 imports flat Box observations")
    return {"mean": rms.state.get("mean"), "var": rms.state.get("var"),
            "clip_obs": state.get("clip_obs", 10.0), "epsilon": state.get("epsilon", 1e-8)}


def _convert_hint(path: Path) -> str:
    return ("Where you trust the file, convert it with SB3 installed: python -c \"import pickle, numpy as np; "
            f"v = pickle.load(open({str(path)!r}, 'rb')); np.savez('obs_norm.npz', mean=v.obs_rms.mean, "
            "var=v.obs_rms.var, clip_obs=v.clip_obs, epsilon=v.epsilon)\" and pass obs_normalization='obs_norm.npz'")


def find_vecnormalize(path: Path) -> Path | None:
    """The statistics file SB3 or RL Zoo keeps beside the zip ``path`` or in a folder named after it."""
    for folder in (path.parent, path.with_suffix("")):
        for name in VECNORMALIZE_FILES:
            if (folder / name).is_file():
                return folder / name
    return None
