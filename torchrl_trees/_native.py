"""Small C libraries compiled on first use with the system compiler and loaded with ``ctypes``.

The package ships C sources (the OPCT node optimiser, the fused tree rollout) and compiles each
once per (source, flags, compiler, architecture) into a cache shared by every process, container
and cluster node that shares the directory. Why not an extension built at install time or numba:
see ``torchrl_trees/fitting/_kernel.py``. Without a compiler the callers fall back to their
pure-torch paths.

Environment:
    ``TORCHRL_TREES_CC``: the compiler (default ``$CC``, else ``cc``).
    ``TORCHRL_TREES_CACHE``: where built libraries go (default ``$XDG_CACHE_HOME/torchrl_trees``,
    else ``~/.cache/torchrl_trees``).
"""

from __future__ import annotations

import ctypes
import dataclasses
import glob
import hashlib
import os
import platform
import secrets
import shutil
import subprocess
from collections.abc import Callable
from pathlib import Path

#: compiler flags: optimised, IEEE-exact (no fast-math, no FMA contraction, no CPU-specific ISA)
FLAGS = ("-O3", "-std=c11", "-fPIC", "-shared", "-fno-fast-math", "-ffp-contract=off", "-fno-trapping-math")
LIBS = ("-lm",)

FIX = (
    "install a C compiler (e.g. `apt-get install gcc`) or set TORCHRL_TREES_CC=/path/to/cc; or "
    "build it ahead of time with `python -m torchrl_trees.fitting` (on a cluster: on a login node, "
    "into a TORCHRL_TREES_CACHE directory the compute nodes share)"
)


class KernelUnavailable(RuntimeError):
    """A compiled library can neither be found in the cache nor built."""


@dataclasses.dataclass(frozen=True)
class Kernel:
    """A loaded library and how it was made."""

    lib: ctypes.CDLL
    path: Path
    compiler: str | None  # the compiler's path, None when a prebuilt library was found without one
    compiler_version: str | None  # first line of ``cc --version``
    built: bool  # compiled by this process (else reused from the cache)


@dataclasses.dataclass(frozen=True)
class Source:
    """One C source: where it is, its cache name, and how to check and declare a loaded library.

    ``declare(lib)`` sets the functions' ``argtypes``/``restype``; ``abi_symbol()`` must return
    ``abi_version`` (a library built from an older source is refused).
    """

    path: Path
    stem: str
    abi_symbol: str
    abi_version: int
    declare: Callable[[ctypes.CDLL], None]


def cache_dir() -> Path:
    if os.environ.get("TORCHRL_TREES_CACHE"):
        return Path(os.environ["TORCHRL_TREES_CACHE"]).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "torchrl_trees"


def compiler() -> str | None:
    """The compiler's path: ``$TORCHRL_TREES_CC``, ``$CC`` or ``cc``; None when not found."""
    cc = os.environ.get("TORCHRL_TREES_CC") or os.environ.get("CC") or "cc"
    return shutil.which(cc)


def identity(cc: str) -> str:
    """What the compiler says it is: version and target triple (part of the cache key)."""
    out = []
    for arg in ("--version", "-dumpmachine"):
        res = subprocess.run([cc, arg], capture_output=True, text=True, timeout=60)
        out.append(res.stdout.strip())
    return "\n".join(out)


def source_key(source: Source, flags: tuple[str, ...] = FLAGS) -> str:
    """Hash of what the library's results depend on except the compiler: source, flags, machine."""
    parts = [source.path.read_bytes(), " ".join(flags + LIBS).encode(), platform.system().encode(),
             platform.machine().encode()]
    return hashlib.sha256(b"\0".join(parts)).hexdigest()[:16]


def library_path(source: Source, cc_identity: str, flags: tuple[str, ...] = FLAGS,
                 cache: Path | None = None) -> Path:
    """Where the library built by the compiler with this identity lives (no host name in it)."""
    cc_tag = hashlib.sha256(cc_identity.encode()).hexdigest()[:12]
    return (cache or cache_dir()) / f"{source.stem}-{source_key(source, flags)}-{cc_tag}.so"


def compile_to(source: Source, cc: str, out: Path, flags: tuple[str, ...] = FLAGS) -> None:
    """Compile ``source`` to ``out`` atomically (concurrent builds of the same file are safe)."""
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp")
    try:
        subprocess.run([cc, *flags, str(source.path), "-o", str(tmp), *LIBS], check=True,
                       capture_output=True, text=True, timeout=300)
        os.replace(tmp, out)  # atomic: readers see no library or a whole one
    except subprocess.CalledProcessError as err:
        raise KernelUnavailable(f"{cc} failed to compile {source.path.name}: "
                                f"{err.stderr.strip()[-800:]}") from err
    except (OSError, subprocess.SubprocessError) as err:
        raise KernelUnavailable(f"running {cc} failed: {err}") from err
    finally:
        tmp.unlink(missing_ok=True)


def open_library(source: Source, path: Path) -> ctypes.CDLL:
    """Load a built library and declare its functions; KernelUnavailable if it does not fit."""
    try:
        lib = ctypes.CDLL(str(path))
        version = getattr(lib, source.abi_symbol)()
    except (OSError, AttributeError) as err:
        raise KernelUnavailable(f"cannot load {path}: {err}") from err
    if version != source.abi_version:
        raise KernelUnavailable(f"{path} has interface version {version}, expected {source.abi_version}")
    source.declare(lib)
    return lib


def prebuilt(source: Source, flags: tuple[str, ...] = FLAGS) -> Path | None:
    """The newest cached library of this source and flags, by any compiler."""
    found = glob.glob(str(cache_dir() / f"{source.stem}-{source_key(source, flags)}-*.so"))
    return Path(max(found, key=os.path.getmtime)) if found else None


def build(source: Source, force: bool = False) -> Kernel:
    """Find the library in the cache or compile it; raises :class:`KernelUnavailable` with the reason.

    With a compiler the library is keyed by the compiler's identity (rebuilt with ``force``);
    without one, or when compiling fails, a library of the same source built by any compiler
    (e.g. on a login node) is used.
    """
    cc = compiler()
    reason = "no C compiler found (looked for $TORCHRL_TREES_CC, $CC, cc)"
    if cc is not None:
        try:
            ident = identity(cc)
            path = library_path(source, ident)
            built = force or not path.exists()
            if built:
                compile_to(source, cc, path)
            return Kernel(open_library(source, path), path, cc, ident.splitlines()[0] if ident else "",
                          built)
        except (KernelUnavailable, OSError, subprocess.SubprocessError) as err:
            reason = str(err)
    try:
        path = prebuilt(source)
    except OSError as err:  # the source itself is unreadable
        raise KernelUnavailable(f"{reason}; cannot read {source.path}: {err}") from err
    if path is None:
        raise KernelUnavailable(f"{reason}; no prebuilt {source.stem} in {cache_dir()}")
    return Kernel(open_library(source, path), path, None, None, False)
