"""Atomic file writes: a killed run leaves the old file or the new one, never half of one."""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any

__all__ = ["atomic_write", "safe_torch_load"]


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


def safe_torch_load(path: str | os.PathLike | IO[bytes], *, what: str, map_location: Any = "cpu") -> Any:
    """``torch.load(path, weights_only=True)``, with one clear ``ValueError`` for any unreadable file.

    ``what`` names the expected content in the message (``"ObliqueTree file"``). Never suggests
    unsafe loading: a file holding objects other than tensors and plain containers is refused.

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

    try:
        return torch.load(path, map_location=map_location, weights_only=True)
    except Exception as err:  # torch raises many types for foreign files (KeyError, RuntimeError, ...)
        if not zipfile.is_zipfile(path):
            reason = "it is not a torch.save file (those are zip archives); is it the right file?"
        elif isinstance(err, pickle.UnpicklingError) and "eights only" in str(err):
            reason = ("it holds Python objects other than tensors and plain containers, which are never "
                      "unpickled (that could run arbitrary code)")
        else:  # first line only: torch's longer messages can advise unsafe loading
            reason = f"{type(err).__name__}: {_first_line(err)}"
        raise ValueError(f"{path} is not a readable {what}: {reason}") from err


def _first_line(err: BaseException) -> str:
    return str(err).strip().splitlines()[0] if str(err).strip() else ""
