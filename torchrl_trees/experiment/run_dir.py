"""One run directory per config: claim it, skip it when complete, start it clean when not.

A run directory is complete when its ``summary.json`` exists (written last) and records the run's
config hash. :func:`claim_run_dir` decides, for a directory and a config hash, between

* complete with the same hash: nothing to do (a relaunch or a resumed sweep skips it);
* complete with another hash, or held by a live run: refused, never overwritten;
* anything else (fresh, or a run killed midway): its leftovers are removed and the run starts clean.
"""

from __future__ import annotations

import contextlib
import logging
import os
import shutil
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from torchrl_trees._io import MiB, loads_json, read_bounded

try:  # POSIX: an advisory lock that the kernel drops when the process dies
    import fcntl
except ImportError:  # pragma: no cover - Windows: no lock, the other rules still hold
    fcntl = None

__all__ = ["RUN_ARTIFACTS", "SUMMARY_MAX_BYTES", "RunDirectoryError", "claim_run_dir", "discard_unused_run_dir",
           "read_summary"]

logger = logging.getLogger(__name__)

RUN_ARTIFACTS = ("tree.pt", "tree.txt", "config.yaml", "summary.json", "tensorboard", "csv")
"""What a run writes into its directory besides Hydra's ``.hydra/`` and the job log; the only
entries removed when an incomplete run is started again (never anything else of the directory)."""


SUMMARY_MAX_BYTES = 4 * MiB
"""A ``summary.json`` larger than this (a real one is a few kB) is not a summary of this library's."""


class RunDirectoryError(RuntimeError):
    """A run directory that holds another run's results, or that another live run is writing."""


def read_summary(directory: str | os.PathLike, config_hash: str | None = None) -> dict[str, Any] | None:
    """The summary of the complete run in ``directory``, or ``None`` when it is not complete.

    With ``config_hash``, a summary recording another hash raises :class:`RunDirectoryError`: the
    directory's files belong to another config. Read results only through this check. A summary
    that is not a JSON object, is over :data:`SUMMARY_MAX_BYTES` or nests deeper than 32 levels
    raises :class:`RunDirectoryError` too (never overwritten: remove it to redo the run).
    """
    path = Path(directory) / "summary.json"
    if not path.is_file():
        return None
    try:
        summary = loads_json(read_bounded(str(path), limit=SUMMARY_MAX_BYTES, what="summary.json"),
                             source=str(path), what="summary.json")
    except ValueError as err:  # JSONDecodeError, UntrustedInputError (too large, too deep, not UTF-8)
        raise RunDirectoryError(f"{path} is not a readable summary ({err}); remove it to redo the run") from err
    if not isinstance(summary, dict):
        raise RunDirectoryError(f"{path} holds a JSON {type(summary).__name__}, not a run summary (an "
                                "object); remove it to redo the run")
    found = summary.get("config_hash")
    if config_hash is not None and found != config_hash:
        shown = found if isinstance(found, str) else repr(found)
        shown = shown if len(shown) <= 64 else f"{shown[:64]}..."  # a summary's value, cut
        raise RunDirectoryError(
            f"{directory} already holds a complete run of another config (config hash {shown}, "
            f"this one is {config_hash}); refusing to overwrite it: choose another hydra.run.dir / "
            "hydra.sweep.dir, or remove that directory"
        )
    return summary


@dataclass
class Claim:
    """The outcome of :func:`claim_run_dir`: ``summary`` is the complete run's, or ``None``."""

    directory: Path
    summary: dict[str, Any] | None

    @property
    def complete(self) -> bool:
        return self.summary is not None


@contextlib.contextmanager
def claim_run_dir(directory: str | os.PathLike, config_hash: str) -> Iterator[Claim]:
    """Hold ``directory`` for one run of the config ``config_hash`` for the ``with`` block.

    Yields a :class:`Claim`: complete (the same config's summary is there: skip the run) or not (the
    directory was cleaned of an earlier attempt's :data:`RUN_ARTIFACTS`, and this process's log
    files in it were emptied, so that everything in it will belong to this run). Raises
    :class:`RunDirectoryError` for another config's complete run, or while another process holds
    the directory (an exclusive ``flock`` on it, released when that process ends, even by a kill).

    >>> import tempfile
    >>> with claim_run_dir(tempfile.mkdtemp(), "0123abcd") as claim:
    ...     claim.complete
    False
    """
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    fd = os.open(directory, os.O_RDONLY)
    try:
        if fcntl is not None:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError as err:
                raise RunDirectoryError(
                    f"{directory} is being written by another run right now; wait for it to finish "
                    "or choose another hydra.run.dir"
                ) from err
        summary = read_summary(directory, config_hash)
        if summary is None:
            _start_clean(directory)
        yield Claim(directory, summary)
    finally:
        os.close(fd)  # closing the descriptor releases the lock


def discard_unused_run_dir(directory: str | os.PathLike) -> None:
    """Remove ``directory`` if it holds only what Hydra writes before a job starts.

    For a config refused before any work: Hydra has already created its run directory with
    ``.hydra/`` and an empty job log. A directory with anything else in it is left alone.
    """
    directory = Path(directory)
    if not directory.is_dir():
        return
    entries = list(directory.iterdir())
    hydra_only = all(
        (p.name == ".hydra" and p.is_dir() and not p.is_symlink())
        or (p.suffix == ".log" and p.is_file() and p.stat().st_size == 0)
        for p in entries
    )
    if not hydra_only:
        return
    for p in entries:
        shutil.rmtree(p) if p.is_dir() else p.unlink()
    with contextlib.suppress(OSError):
        directory.rmdir()


def _start_clean(directory: Path) -> None:
    """Remove an earlier, unfinished attempt's artefacts and empty this process's logs in it."""
    removed = []
    for name in RUN_ARTIFACTS:
        path = directory / name
        if path.is_dir() and not path.is_symlink():
            shutil.rmtree(path)
            removed.append(name)
        elif path.exists() or path.is_symlink():
            path.unlink()
            removed.append(name)
        for tmp in directory.glob(f".{name}.*.tmp"):  # atomic writes cut short by a kill
            tmp.unlink()
            removed.append(tmp.name)
    for handler in _file_handlers():
        log = Path(handler.baseFilename)
        if log.parent.resolve() != directory.resolve() or not log.exists():
            continue
        handler.acquire()
        try:
            if handler.stream is not None:
                handler.stream.flush()
            if log.stat().st_size:  # an earlier attempt's lines
                if handler.stream is not None:
                    handler.stream.seek(0)
                    handler.stream.truncate()
                else:
                    log.write_text("")
                removed.append(f"{log.name} (emptied)")
        finally:
            handler.release()
    if removed:
        logger.info("%s held an unfinished run; removed %s, starting clean", directory, ", ".join(removed))


def _file_handlers() -> list[logging.FileHandler]:
    loggers = [logging.getLogger()] + [
        lg for lg in logging.Logger.manager.loggerDict.values() if isinstance(lg, logging.Logger)
    ]
    return [h for lg in loggers for h in lg.handlers if isinstance(h, logging.FileHandler)]
