"""Small C libraries (the OPCT node optimiser, the fused tree rollout) compiled on first use with the
system compiler, once per (source, flags, compiler, architecture), into a cache shared by every
process, container and cluster node that shares the directory, and loaded with ``ctypes``. Why not
an extension built at install time or numba: see ``torchrl_trees/fitting/_kernel.py``. Without a
compiler the callers fall back to their pure-torch paths.

Environment:
    ``TORCHRL_TREES_CC``: the compiler (default ``$CC``, else ``cc``).
    ``TORCHRL_TREES_CACHE``: where built libraries go (default ``$XDG_CACHE_HOME/torchrl_trees``,
    else ``~/.cache/torchrl_trees``).

What is loaded (``dlopen`` runs the library's code in this process, so the cache is trusted code):

* Who may write the cache: a library is loaded only when nobody but you and root can replace it.
  The library must be a regular file (not a link) owned by you or root and not writable by group
  or others; the cache directory and every directory above it must be owned by you or root and
  not writable by group or others, except that a directory with the sticky bit (like ``/tmp``)
  may be writable by all, since there only a file's owner can rename or delete it. Group write
  is fine where the group is the owner's private group (same name, no other member, no ACL).
  A cache that fails this check is not used (a warning names the directory and the fix: ``chmod
  go-w DIR``, or another ``TORCHRL_TREES_CACHE``): the libraries are built in a private per-user
  cache, ``torchrl_trees-<uid>`` (mode 0700) in ``$TMPDIR`` or ``/tmp``, and without a compiler
  the pure-torch paths run. A single library that fails it is rebuilt (or refused without one).
* What is verified: every built library ends with a record of the SHA-256 and length of the bytes
  before it (:func:`seal`; the dynamic loader ignores bytes past the file's last segment). One
  file, not a sidecar: a single atomic rename publishes library and checksum together.
  A library whose record is missing or does not match (truncated by a partial copy, overwritten,
  or built by an older version without a record) is not loaded: with a compiler it is rebuilt in
  place, without one the callers warn that it is damaged and run their pure-torch paths. A library
  that passes the check but still fails to load (another architecture) is rebuilt once. The
  checksum only catches accidents (whoever can write the file can write a matching record): the
  ownership and permission check is what keeps other users' code out.
* Builds are atomic: the compiler writes a temporary file in the cache, which is sealed, synced
  and renamed onto the library's name, so concurrent processes (on one or many hosts) see either
  no library or a whole one, and two of them building at once do not disturb each other.
"""

from __future__ import annotations

import contextlib
import ctypes
import dataclasses
import glob
import hashlib
import os
import platform
import secrets
import shutil
import stat
import struct
import subprocess
import tempfile
import warnings
from collections.abc import Callable
from pathlib import Path

try:
    import grp
    import pwd
except ImportError:  # not POSIX
    grp = pwd = None

#: compiler flags: optimised, IEEE-exact (no fast-math, no FMA contraction, no CPU-specific ISA)
FLAGS = ("-O3", "-std=c11", "-fPIC", "-shared", "-fno-fast-math", "-ffp-contract=off", "-fno-trapping-math")
LIBS = ("-lm",)

FIX = (
    "install a C compiler (e.g. `apt-get install gcc`) or set TORCHRL_TREES_CC=/path/to/cc; or "
    "build it ahead of time with `python -m torchrl_trees.native` (on a cluster: on a login node, "
    "into a TORCHRL_TREES_CACHE directory the compute nodes share)"
)

#: the record :func:`seal` appends to a built library: a marker, the SHA-256 and the length of the
#: library's bytes before the record
SEAL_MAGIC = b"\0torchrl_trees sealed library v1\0"
_SEAL = struct.Struct(f"<{len(SEAL_MAGIC)}s32sQ")
_warned: set[str] = set()  # the unsafe caches warned about in this process


class KernelUnavailable(RuntimeError):
    """A compiled library can neither be found in the cache nor built."""


class KernelMismatch(RuntimeError):
    """A library does not implement what the Python side declares: a bug, raised, never a fallback."""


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
    ``abi_version`` (a library built from an older source is refused); ``check(lib)`` then raises
    :class:`KernelMismatch` where what the library says it implements is not what Python declares.
    """

    path: Path
    stem: str
    abi_symbol: str
    abi_version: int
    declare: Callable[[ctypes.CDLL], None]
    extra_flags: Callable[[], tuple[str, ...]] = tuple
    """Flags added to :data:`FLAGS` when this source is built (read at build time: e.g. the OPCT
    kernel's forced instruction set, ``TORCHRL_TREES_KERNEL_ISA``); part of the cache key."""
    check: Callable[[ctypes.CDLL], None] = lambda lib: None

    def flags(self) -> tuple[str, ...]:
        return FLAGS + tuple(self.extra_flags())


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
    return "\n".join(subprocess.run([cc, arg], capture_output=True, text=True, timeout=60).stdout.strip()
                     for arg in ("--version", "-dumpmachine"))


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


# ---------------------------------------------------------------------------------- trust
def _private_group(gid: int, uid: int) -> bool:
    """Whether group ``gid`` is user ``uid``'s private group (same name, no other member)."""
    if grp is None:
        return False
    try:
        group, user = grp.getgrgid(gid), pwd.getpwuid(uid)
    except KeyError:
        return False
    return group.gr_name == user.pw_name and user.pw_gid == gid and set(group.gr_mem) <= {user.pw_name}


def _has_acl(target: Path | int) -> bool:
    """Whether the file (a path or an open descriptor) has a POSIX access ACL (Linux)."""
    try:
        return "system.posix_acl_access" in os.listxattr(target)
    except (OSError, AttributeError):
        return False


def _who_else_can_write(st: os.stat_result, target: Path | int) -> str | None:
    """Why someone other than you or root can write this file or directory; None when nobody can
    (group write by the owner's private group is fine unless an ACL makes the group bits a mask)."""
    me, why = os.geteuid(), []
    if st.st_uid not in (me, 0):
        why.append(f"is owned by uid {st.st_uid}, not by you (uid {me}) or root")
    if st.st_mode & stat.S_IWOTH or (st.st_mode & stat.S_IWGRP and (
            not _private_group(st.st_gid, st.st_uid) or _has_acl(target))):
        why.append(f"is writable by {'others' if st.st_mode & stat.S_IWOTH else 'its group'} "
                   f"(mode {stat.S_IMODE(st.st_mode):o})")
    return " and ".join(why) or None


def unsafe_directory(path: Path) -> tuple[Path, str] | None:
    """``(directory, why)`` when someone other than you or root could replace a file in ``path``: it
    and every directory above it, by name and with links resolved (those not there yet are skipped:
    :func:`compile_to` creates them, mode 0755 or less). A sticky directory writable by all passes:
    only a file's owner can replace the file there (:func:`library_problem` checks the owner).
    """
    if not hasattr(os, "geteuid"):  # no POSIX owners to check
        return None
    chain = []
    for p in (Path(os.path.abspath(path)), Path(os.path.realpath(path))):
        chain += [*reversed(p.parents), p]
    for d in dict.fromkeys(chain):
        try:
            st = os.stat(d)
        except FileNotFoundError:
            continue
        except OSError as err:
            return d, f"cannot be inspected ({err})"
        if not stat.S_ISDIR(st.st_mode):
            return d, "is not a directory"
        why = _who_else_can_write(st, d)
        if why and not (st.st_mode & stat.S_ISVTX and st.st_uid in (os.geteuid(), 0)):
            return d, why
    return None


def _fix(directory: Path, why: str) -> str:
    """How to make ``directory`` (which ``why``) safe."""
    steps = ["make it owned by you or root"] if "owned by" in why else []
    if "writable" in why:
        steps.append(f"`chmod go-w {directory}`")
    return " and ".join(steps) or "make it a directory only you (or root) can write"


def usable_cache() -> Path:
    """:func:`cache_dir`, or when others could write there the private cache (warned once per
    directory); :class:`KernelUnavailable` when that is not safe either."""
    shared = cache_dir()
    problem = unsafe_directory(shared)
    if problem is None:
        return shared
    d, why = problem
    uid = os.geteuid() if hasattr(os, "geteuid") else 0
    private = Path(tempfile.gettempdir()) / f"torchrl_trees-{uid}"
    with contextlib.suppress(OSError):  # there already (it must pass the check), or cannot be made (it says so)
        _make_dirs(private.parent)
        os.mkdir(private, 0o700)
    private_problem = unsafe_directory(private)
    if private_problem is not None:
        raise KernelUnavailable(
            f"the library cache {shared} is unsafe ({d} {why}; to use it, {_fix(d, why)}), and so is "
            f"the private fallback {private} ({private_problem[0]} {private_problem[1]}); set "
            "TORCHRL_TREES_CACHE to a directory only you can write")
    if str(shared) not in _warned:
        _warned.add(str(shared))
        warnings.warn(
            f"torchrl_trees does not load compiled libraries from the cache {shared}: {d} {why}, so "
            f"someone else could replace them with their code. It uses the private cache {private} "
            f"instead. To use {shared}, {_fix(d, why)}, or set TORCHRL_TREES_CACHE to a directory "
            "only you can write.", RuntimeWarning, stacklevel=2)
    return private


# ---------------------------------------------------------------------------------- integrity
def seal(path: Path) -> None:
    """Append the record of the SHA-256 and length of ``path``'s bytes to it and sync it to disk."""
    fd = os.open(path, os.O_RDWR | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_CLOEXEC", 0))
    with os.fdopen(fd, "r+b") as f:
        data = f.read()
        f.write(_SEAL.pack(SEAL_MAGIC, hashlib.sha256(data).digest(), len(data)))
        f.flush()
        os.fsync(f.fileno())


def _integrity_problem(data: bytes) -> str | None:
    n = len(data) - _SEAL.size
    if n <= 0 or data[n:n + len(SEAL_MAGIC)] != SEAL_MAGIC:
        return ("is damaged: it has no checksum record at its end (truncated or overwritten, e.g. by "
                "a partial copy, or built by an older torchrl_trees)")
    _, digest, size = _SEAL.unpack_from(data, n)
    if size != n:
        return f"is damaged: {n} bytes where its checksum record says {size}"
    if hashlib.sha256(memoryview(data)[:n]).digest() != digest:
        return "is damaged: its bytes do not match their SHA-256 checksum"
    return None


def library_problem(path: Path) -> str | None:
    """Why the library at ``path`` must not be loaded (missing, replaceable by others, damaged: the
    trust check first, then :func:`seal`'s checksum, see the module docstring); None if fine."""
    problem = unsafe_directory(path.parent)
    if problem is not None:
        d, why = problem
        return f"lies in {d}, which {why} (so someone else could replace it; to fix it, {_fix(d, why)})"
    flags = os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_CLOEXEC", 0)
    try:
        fd = os.open(path, flags)
    except FileNotFoundError:
        return "is missing"
    except OSError as err:  # e.g. a symbolic link (O_NOFOLLOW)
        return f"cannot be opened as a regular file ({err})"
    with os.fdopen(fd, "rb") as f:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            return "is not a regular file"
        why = _who_else_can_write(st, fd) if hasattr(os, "geteuid") else None
        if why:
            return f"{why}, so someone else could replace its code"
        data = f.read()
    return _integrity_problem(data)


# ---------------------------------------------------------------------------------- build and load
def _make_dirs(path: Path) -> None:
    """``mkdir -p`` with mode 0755 (less with the umask) for every directory it creates."""
    missing = []
    while not path.exists():
        missing.append(path)
        if path.parent == path:
            break
        path = path.parent
    for d in reversed(missing):
        with contextlib.suppress(FileExistsError):
            os.mkdir(d, 0o755)


def _sync_directory(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    with contextlib.suppress(OSError):
        os.fsync(fd)
    os.close(fd)


def compile_to(source: Source, cc: str, out: Path, flags: tuple[str, ...] = FLAGS) -> None:
    """Compile ``source`` to ``out`` atomically (see the module docstring), mode 0755."""
    _make_dirs(out.parent)
    tmp = out.with_name(f".{out.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp")
    try:
        subprocess.run([cc, *flags, str(source.path), "-o", str(tmp), *LIBS], check=True,
                       capture_output=True, text=True, timeout=300)
        os.chmod(tmp, 0o755)  # whatever the umask: not writable by group or others
        seal(tmp)
        os.replace(tmp, out)  # atomic: readers see no library or a whole one
        _sync_directory(out.parent)
    except subprocess.CalledProcessError as err:
        raise KernelUnavailable(f"{cc} failed to compile {source.path.name}: "
                                f"{err.stderr.strip()[-800:]}") from err
    except (OSError, subprocess.SubprocessError) as err:
        raise KernelUnavailable(f"building {out} with {cc} failed: {err}") from err
    finally:
        tmp.unlink(missing_ok=True)


def open_library(source: Source, path: Path) -> ctypes.CDLL:
    """Load a built library that :func:`library_problem` passes, declare and check its functions;
    KernelUnavailable if it does not fit (KernelMismatch if it disagrees with the Python side)."""
    problem = library_problem(path)
    if problem is not None:
        raise KernelUnavailable(f"not loading {path}: it {problem}")
    try:
        lib = ctypes.CDLL(str(path))
        version = getattr(lib, source.abi_symbol)()
    except (OSError, AttributeError) as err:
        raise KernelUnavailable(f"cannot load {path}: {err}") from err
    if version != source.abi_version:
        raise KernelUnavailable(f"{path} has interface version {version}, expected {source.abi_version}")
    source.declare(lib)
    source.check(lib)
    return lib


def prebuilt_candidates(source: Source, flags: tuple[str, ...] = FLAGS,
                        cache: Path | None = None) -> list[tuple[Path, str | None]]:
    """The cached libraries of this source and flags by any compiler, newest first, each with
    :func:`library_problem`'s verdict (None: it may be loaded)."""
    found = glob.glob(str((cache or cache_dir()) / f"{source.stem}-{source_key(source, flags)}-*.so"))
    def mtime(p: str) -> float:
        try:
            return os.stat(p, follow_symlinks=False).st_mtime
        except OSError:  # removed meanwhile (library_problem says so)
            return 0.0

    found.sort(key=mtime, reverse=True)
    return [(Path(p), library_problem(Path(p))) for p in found]


def _compiled(source: Source, cc: str, cache: Path, force: bool) -> Kernel:
    ident = identity(cc)
    flags = source.flags()
    path = library_path(source, ident, flags, cache=cache)
    built = force or library_problem(path) is not None  # missing, damaged or replaceable: (re)build
    if built:
        compile_to(source, cc, path, flags)
    try:
        lib = open_library(source, path)
    except KernelUnavailable:
        if built:
            raise
        compile_to(source, cc, path, flags)  # it passed the checks but does not load (another machine's): once
        built, lib = True, open_library(source, path)
    return Kernel(lib, path, cc, ident.splitlines()[0] if ident else "", built)


def build(source: Source, force: bool = False) -> Kernel:
    """Find the library in :func:`usable_cache` or compile it; :class:`KernelUnavailable` with the reason.

    With a compiler the library is keyed by the compiler's identity (rebuilt with ``force``); without
    one, or when compiling fails, one of the same source built by any compiler (e.g. on a login node)
    that passes :func:`library_problem`'s checks.
    """
    cache = usable_cache()
    cc = compiler()
    reason = "no C compiler found (looked for $TORCHRL_TREES_CC, $CC, cc)"
    if cc is not None:
        try:
            return _compiled(source, cc, cache, force)
        except (KernelUnavailable, OSError, subprocess.SubprocessError) as err:
            reason = str(err)
    try:
        candidates = prebuilt_candidates(source, source.flags(), cache=cache)
    except OSError as err:  # the source itself is unreadable
        raise KernelUnavailable(f"{reason}; cannot read {source.path}: {err}") from err
    refused = [f"{path} {problem}" for path, problem in candidates if problem is not None]
    for path in (p for p, problem in candidates if problem is None):
        try:
            return Kernel(open_library(source, path), path, None, None, False)
        except KernelUnavailable as err:
            refused.append(str(err))
    if not refused:
        raise KernelUnavailable(f"{reason}; no prebuilt {source.stem} in {cache}")
    raise KernelUnavailable(
        f"{reason}; the cached library cannot be used and is not rebuilt here: {'; '.join(refused)}. "
        "Rebuild it with `python -m torchrl_trees.native --force` on a machine with a compiler")
