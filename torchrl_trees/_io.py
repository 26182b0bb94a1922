"""Atomic file writes: a killed run leaves the old file or the new one, never half of one."""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any

__all__ = ["UntrustedInputError", "atomic_write", "check_dense_tensors", "check_file_size", "check_finite",
           "loads_json", "read_bounded", "read_zip_member", "safe_torch_load"]


def atomic_write(path: str | os.PathLike, write: Callable[[IO], None], *, binary: bool = True) -> Path:
    """Write ``path`` by calling ``write(file)`` on a temporary file beside it, then renaming it.

    The temporary file is flushed and fsynced before ``os.replace``, gets the usual permissions
    (``0o666`` less the umask; ``mkstemp`` alone makes ``0o600``), and is removed if ``write`` fails.

    >>> import tempfile, pathlib
    >>> p = pathlib.Path(tempfile.mkdtemp()) / "x.txt"
    >>> atomic_write(p, lambda f: f.write("hi"), binary=False).read_text()
    'hi'
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb" if binary else "w") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def safe_torch_load(path: str | os.PathLike | IO[bytes], *, what: str, map_location: Any = "cpu",
                    max_bytes: int = 256 * (1 << 20)) -> Any:
    """``torch.load(path, weights_only=True)``, bounded, with one clear ``ValueError`` for any unreadable file.

    ``what`` names the expected content in the message (``"ObliqueTree file"``). Never suggests
    unsafe loading: a file holding objects other than tensors and plain containers is refused.
    The file, the sum of its archive members' sizes and every loaded tensor's elements are
    bounded by ``max_bytes`` before they are allocated, and a tensor that is a broadcast
    (stride-0) view larger than its storage is refused (:class:`UntrustedInputError`).

    >>> import tempfile, pathlib
    >>> p = pathlib.Path(tempfile.mkdtemp()) / "notes.pt"
    >>> _ = p.write_text("not a torch file")
    >>> safe_torch_load(p, what="tree file")
    Traceback (most recent call last):
    ...
    ValueError: ...notes.pt is not a readable tree file: it is not a torch.save file ...
    """
    import pickle
    import zipfile

    import torch

    _check_torch_file_size(path, what=what, limit=max_bytes)
    try:
        result = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as err:  # torch raises many types for foreign files (KeyError, RuntimeError, ...)
        if hasattr(path, "seek"):
            path.seek(0)
        if not zipfile.is_zipfile(path):
            reason = ("it is a damaged or truncated torch.save file (a zip archive without its directory)"
                      if _starts_with_zip_magic(path) else
                      "it is not a torch.save file (those are zip archives); is it the right file?")
        elif isinstance(err, pickle.UnpicklingError) and "eights only" in str(err):
            reason = ("it holds Python objects other than tensors and plain containers, which are never "
                      "unpickled (that could run arbitrary code)")
        else:  # first line only: torch's longer messages can advise unsafe loading
            reason = f"{type(err).__name__}: {(str(err).strip().splitlines() or [''])[0]}"
        raise ValueError(f"{_describe(path)} is not a readable {what}: {reason}") from err
    check_dense_tensors(result, source=path, what=what, max_numel=max_bytes)
    return result


def _starts_with_zip_magic(source: Any) -> bool:
    try:
        if hasattr(source, "read"):
            source.seek(0)
            return source.read(4) == b"PK\x03\x04"
        with open(source, "rb") as f:
            return f.read(4) == b"PK\x03\x04"
    except OSError:
        return False


def _describe(source: Any) -> str:
    return str(source) if isinstance(source, str | os.PathLike) else _name(source)


def _check_torch_file_size(source: Any, *, what: str, limit: int) -> None:
    """Bound a torch file (a zip archive) by its size and by its members' declared sizes."""
    import zipfile

    if isinstance(source, str | os.PathLike):
        check_file_size(source, limit=limit, what=what)
    elif hasattr(source, "getbuffer") and source.getbuffer().nbytes > limit:
        raise UntrustedInputError(f"{_name(source)} is {source.getbuffer().nbytes:,} bytes, more than "
                                  f"the {limit:,} bytes {_a(what)} may have")
    try:
        with zipfile.ZipFile(source) as archive:
            declared = sum(info.file_size for info in archive.infolist())
    except (zipfile.BadZipFile, OSError, ValueError):
        return  # not a zip: torch.load refuses it with the usual message
    finally:
        if hasattr(source, "seek"):
            source.seek(0)
    if declared > limit:
        raise UntrustedInputError(f"{_describe(source)}: its archive members declare {declared:,} bytes "
                                  f"uncompressed, more than the {limit:,} bytes {_a(what)} may have")


# --- bounded reads of untrusted files -----------------------------------------------------------
# Everything read from a file (checkpoints, zips, run directories, summaries) may be hostile: a
# 3 MB zip can decompress to gigabytes, a 2 KB torch file can declare a 10 GB tensor through a
# stride-0 view, deeply nested JSON exhausts the stack. These helpers bound each read *before*
# the bytes are allocated and refuse with a message naming the file, the field and the limit.

MiB = 1 << 20
JSON_MAX_DEPTH = 32


class UntrustedInputError(ValueError):
    """A file is larger, deeper or denser than this library accepts; the message says which limit."""


def _a(what: str) -> str:
    """``what`` with its indefinite article ("an ObliqueTree file", "a summary")."""
    return f"{'an' if what[:1].lower() in 'aeiou' else 'a'} {what}"


def _name(source: Any) -> str:
    """A human name for a path or an open file (never ``<_io.BytesIO object at 0x…>``)."""
    name = source if isinstance(source, str | os.PathLike) else getattr(source, "name", source)
    return repr(str(name)) if isinstance(name, str | os.PathLike) else f"<{type(source).__name__}>"


def check_file_size(path: str | os.PathLike, *, limit: int, what: str) -> int:
    """Refuse a file over ``limit`` bytes before reading any of it; return its size."""
    import stat

    st = os.stat(path)
    if not stat.S_ISREG(st.st_mode):  # a FIFO or device would block or never end
        raise UntrustedInputError(f"{_name(path)} is not a regular file; {_a(what)} is one")
    size = st.st_size
    if size > limit:
        raise UntrustedInputError(f"{_name(path)} is {size:,} bytes, more than the {limit:,} bytes "
                                  f"{_a(what)} may have; is it the right file?")
    return size


def read_bounded(path: str | os.PathLike, *, limit: int, what: str) -> bytes:
    """The bytes of ``path``, refused when it holds more than ``limit`` (checked before and while reading)."""
    check_file_size(path, limit=limit, what=what)
    with open(path, "rb") as f:
        data = f.read(limit + 1)
    if len(data) > limit:  # the file grew between stat and read
        raise UntrustedInputError(f"{_name(path)} holds more than the {limit:,} bytes {_a(what)} may have")
    return data


def read_zip_member(archive, member: str, *, limit: int, what: str) -> bytes:
    """One member of an open :class:`zipfile.ZipFile`, decompressing at most ``limit`` bytes.

    The declared size is checked first, and the decompression stops at ``limit + 1`` bytes
    whatever the header says, so a zip bomb costs at most ``limit`` bytes of memory.
    """
    source = _name(getattr(archive, "filename", None) or archive)
    info = archive.getinfo(member)
    if info.file_size > limit:
        raise UntrustedInputError(f"{source}: member {member!r} declares {info.file_size:,} bytes "
                                  f"uncompressed, more than the {limit:,} bytes {_a(what)} may have")
    with archive.open(info) as f:
        data = f.read(limit + 1)
    if len(data) > limit:
        raise UntrustedInputError(f"{source}: member {member!r} decompresses to more than the "
                                  f"{limit:,} bytes {_a(what)} may have (its header says {info.file_size:,})")
    return data


def loads_json(text: str | bytes, *, source: Any, what: str, max_depth: int = JSON_MAX_DEPTH) -> Any:
    """``json.loads`` that refuses nesting deeper than ``max_depth`` with a clear error.

    ``source`` names the file in the message. Malformed JSON raises ``json.JSONDecodeError`` as usual.
    """
    import json

    if isinstance(text, bytes):
        try:
            text = text.decode("utf-8")
        except UnicodeDecodeError as err:
            raise UntrustedInputError(f"{_name(source)}: the {what} is not UTF-8 text ({err})") from None
    if _json_depth_exceeds(text, max_depth):
        raise UntrustedInputError(f"{_name(source)}: the {what} nests deeper than {max_depth} levels; "
                                  "refused before parsing it")
    return json.loads(text)


def _json_depth_exceeds(text: str, max_depth: int) -> bool:
    """Whether brackets outside strings nest deeper than ``max_depth`` (linear scan, no recursion)."""
    import re

    depth = 0
    # strings (with escapes) are skipped whole; only the brackets outside them count
    for token in re.finditer(r'"(?:[^"\\]|\\.)*"|[\[\]{}]', text):
        c = token.group()
        if c in "[{":
            depth += 1
            if depth > max_depth:
                return True
        elif c in "]}":
            depth -= 1
    return False


def check_finite(tensors: dict, name: Callable[[str], str], why: str, error: type[Exception] = ValueError) -> None:
    """Refuse NaN or inf in the floating tensors of ``tensors`` (weights, statistics): ``error`` saying
    ``"{name(key)} holds {n} non-finite value(s) (NaN or inf) among its {numel}; {why}"``."""
    for key, tensor in tensors.items():
        if (tensor.is_floating_point() or tensor.is_complex()) and (bad := int((~tensor.isfinite()).sum())):
            raise error(f"{name(key)} holds {bad:,} non-finite value(s) (NaN or inf) among its {tensor.numel():,}; "
                        f"{why}")


def check_dense_tensors(obj: Any, *, source: Any, what: str, max_numel: int, _key: str = "") -> None:
    """Refuse tensors in ``obj`` (nested dicts/lists) that are views larger than their storage.

    A stride-0 (expanded) tensor of a few bytes can declare billions of elements; the first
    ``.contiguous()`` or ``clone()`` then allocates them all. Each tensor must hold at most
    ``max_numel`` elements and its elements must all be backed by its storage.
    """
    import torch

    if isinstance(obj, torch.Tensor):
        numel = obj.numel()
        if numel > max_numel:
            raise UntrustedInputError(f"{_name(source)}: tensor {_key or '<root>'} of shape {tuple(obj.shape)} "
                                      f"has {numel:,} elements, more than the {max_numel:,} {_a(what)} may have")
        if numel and obj.untyped_storage().nbytes() < numel * obj.element_size():
            raise UntrustedInputError(f"{_name(source)}: tensor {_key or '<root>'} of shape {tuple(obj.shape)} "
                                      "is a broadcast view (stride 0) of a smaller storage; "
                                      f"{_a(what)} stores every element")
    elif isinstance(obj, dict):
        for k, v in obj.items():
            check_dense_tensors(v, source=source, what=what, max_numel=max_numel, _key=f"{_key}.{k}" if _key else str(k))
    elif isinstance(obj, list | tuple):
        for i, v in enumerate(obj):
            check_dense_tensors(v, source=source, what=what, max_numel=max_numel, _key=f"{_key}[{i}]")
