"""The run directory (:class:`RunDir`): the files a distillation run writes, and their one reader.

It holds ``config.yaml`` (the resolved config, when a Hydra config ran it), ``tree.pt``, ``tree.txt``
(the rules) and, written last, ``summary.json``: it is *complete* when that exists. Distillation,
resumed sweeps, the report and the explainer all go through :class:`RunDir` and :func:`find_runs`.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import shutil
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from torchrl_trees._io import MiB, UntrustedInputError, atomic_write, loads_json, read_bounded

try:  # POSIX: an advisory lock that the kernel drops when the process dies
    import fcntl
except ImportError:  # pragma: no cover - Windows: no lock, the other rules still hold
    fcntl = None

__all__ = ["CONFIG", "RULES", "RUN_ARTIFACTS", "SUMMARY", "SUMMARY_MAX_BYTES", "TREE", "RunDir",
           "RunDirectoryError", "find_runs", "shown"]

logger = logging.getLogger(__name__)

SUMMARY, TREE, RULES, CONFIG = "summary.json", "tree.pt", "tree.txt", "config.yaml"
"""A run directory's files: the summary (written last), the tree, its rules as text, the config."""
RUN_ARTIFACTS = (TREE, RULES, CONFIG, SUMMARY, "tensorboard", "csv")
"""What a run writes into its directory besides Hydra's ``.hydra/`` and the job log; the only
entries removed when an incomplete run is started again (never anything else of the directory)."""
SUMMARY_MAX_BYTES = 4 * MiB
"""A ``summary.json`` larger than this is refused unread (a real one is a few kB)."""


class RunDirectoryError(RuntimeError):
    """A run directory that holds another run's results, or that another live run is writing."""


def shown(value: Any, limit: int = 60) -> str:
    """``repr(value)``, cut to ``limit`` characters: a message never repeats an 8 MB string.

    >>> shown("x" * 100, limit=3), shown([1, 2])
    ("'xxx'... (100 characters)", 'a JSON array of 2 entries')
    """
    if isinstance(value, str) and len(value) > limit:
        return f"{value[:limit]!r}... ({len(value):,} characters)"
    if isinstance(value, dict | list):
        return f"a JSON {'object' if isinstance(value, dict) else 'array'} of {len(value):,} entries"
    text = repr(value)
    return text if len(text) <= limit else f"{text[:limit]}... ({len(text):,} characters)"


class RunDir:
    """One run directory, ``path`` (path-like: ``Path(run)``, ``open`` and ``explain_run`` take it).

    Example:
        >>> import tempfile
        >>> run = RunDir(tempfile.mkdtemp())
        >>> run.complete
        False
        >>> _ = run.write_summary({"env": "cartpole", "depth": 1})  # last: it marks the run complete
        >>> run.complete, run.read_summary()["depth"]
        (True, 1)
    """

    def __init__(self, path: str | os.PathLike) -> None:
        self.path = Path(path)
        self.summary_path, self.tree_path = self.path / SUMMARY, self.path / TREE

    def __fspath__(self) -> str:
        return os.fspath(self.path)

    def __repr__(self) -> str:
        return f"RunDir({str(self.path)!r})"

    @property
    def complete(self) -> bool:
        """Whether the run finished: its ``summary.json`` (written last) is a file."""
        return self.summary_path.is_file()

    def read_summary(self) -> dict[str, Any]:
        """The decoded ``summary.json``, read as untrusted input (it may come from anywhere).

        Refused, naming the file: absent (``FileNotFoundError``), not JSON (``JSONDecodeError``), not
        a regular file (a FIFO would block), over :data:`SUMMARY_MAX_BYTES`, nested deeper than 32
        levels, not UTF-8 or not a JSON object (:class:`~torchrl_trees._io.UntrustedInputError`).
        """
        name = str(self.summary_path)  # not the Path: the messages would name only its last part
        data = read_bounded(name, limit=SUMMARY_MAX_BYTES, what=SUMMARY)
        try:
            summary = loads_json(data, source=name, what=SUMMARY)
        except json.JSONDecodeError as err:
            raise json.JSONDecodeError(f"{name!r} is not JSON: {err.msg}", err.doc, err.pos) from None
        if not isinstance(summary, dict):
            raise UntrustedInputError(f"{name!r}: field '<root>' must be a JSON object, got "
                                      f"{shown(summary)}; is it a run summary?")
        return summary

    def tree(self):
        """The run's tree (``tree.pt``, read by :meth:`~torchrl_trees.modules.ObliqueTree.load`)."""
        from torchrl_trees.modules import ObliqueTree  # not at import: the report needs no torch

        return ObliqueTree.load(self.tree_path)

    def write_tree(self, tree) -> dict[str, Path]:
        """Write ``tree.pt`` and ``tree.txt`` (its rules), each atomically: ``{"tree": ..., "rules": ...}``."""
        self.path.mkdir(parents=True, exist_ok=True)
        paths = {"tree": self.tree_path, "rules": self.path / RULES}
        tree.save(paths["tree"])
        atomic_write(paths["rules"], lambda f: f.write(tree.to_text() + "\n"), binary=False)
        return paths

    def write_config(self, text: str) -> Path:
        """Write ``config.yaml`` (the resolved config), atomically."""
        return atomic_write(self.path / CONFIG, lambda f: f.write(text), binary=False)

    def write_summary(self, summary: dict[str, Any]) -> Path:
        """Write ``summary.json``, atomically; write it last, as it marks the run complete.

        Strict JSON: a NaN or infinity raises ``ValueError``, a value JSON lacks ``TypeError``, and
        either leaves the summary as it was (none, or the earlier one whole).
        """

        def write(f) -> None:
            json.dump(summary, f, indent=2, allow_nan=False)
            f.write("\n")

        return atomic_write(self.summary_path, write, binary=False)

    @contextlib.contextmanager
    def claim(self, config_hash: str) -> Iterator[dict[str, Any] | None]:
        """Hold the directory for one run of the config ``config_hash`` for the ``with`` block.

        Yields the summary of this config's complete run (skip the run: a relaunch, a resumed sweep)
        or ``None``: the directory was cleaned of an earlier attempt's :data:`RUN_ARTIFACTS` and this
        process's log files in it emptied, so that everything in it will belong to this run. Raises
        :class:`RunDirectoryError` for another config's complete run, a summary that cannot be read
        (both kept), or while another process holds the directory (an exclusive ``flock``).

        >>> import tempfile
        >>> with RunDir(tempfile.mkdtemp()).claim("0123abcd") as done:
        ...     done is None
        True
        """
        self.path.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.path, os.O_RDONLY)
        try:
            if fcntl is not None:
                try:
                    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                except BlockingIOError as err:
                    raise RunDirectoryError(f"{self.path} is being written by another run right now; wait "
                                            "for it to finish or choose another hydra.run.dir") from err
            summary = self._summary_of(config_hash) if self.complete else None
            if summary is None:
                _start_clean(self.path)
            yield summary
        finally:
            os.close(fd)  # closing the descriptor releases the lock

    def _summary_of(self, config_hash: str) -> dict[str, Any]:
        try:
            summary = self.read_summary()
        except ValueError as err:  # JSONDecodeError, UntrustedInputError (too large, too deep, not UTF-8)
            raise RunDirectoryError(f"{self.summary_path} is not a readable summary ({err}); remove it to "
                                    "redo the run") from err
        found = summary.get("config_hash")
        if found != config_hash:
            found = found if isinstance(found, str) else repr(found)
            found = found if len(found) <= 64 else f"{found[:64]}..."  # a summary's value, cut
            raise RunDirectoryError(
                f"{self.path} already holds a complete run of another config (config hash {found}, "
                f"this one is {config_hash}); refusing to overwrite it: choose another hydra.run.dir / "
                "hydra.sweep.dir, or remove that directory"
            )
        try:  # complete means its results are whole: a damaged tree.pt is not skipped silently
            self.tree()
        except (OSError, ValueError) as err:
            raise RunDirectoryError(f"{self.path} holds a complete summary but its {TREE} cannot be loaded "
                                    f"({err}); remove the directory to redo the run") from err
        return summary


def find_runs(root: str | os.PathLike, *, exclude: tuple[str | os.PathLike, ...] = (),
              unfinished: list[RunDir] | None = None) -> list[RunDir]:
    """``root`` if it is a run directory, else the run directories (with a ``summary.json``) below it.

    A run's own subdirectories (``.hydra/``, ``tensorboard/``, ``explain/``), hidden directories and
    ``exclude`` are not searched; the runs come in path order. ``unfinished``, if given, receives the
    runs that never finished: directories with ``.hydra/`` but no summary, empty ones below ``root``.

    Example:
        >>> import tempfile, pathlib
        >>> sweep = pathlib.Path(tempfile.mkdtemp())
        >>> _ = RunDir(sweep / "cartpole" / "s0").write_summary({"seed": 0})
        >>> (sweep / "cartpole" / "s1").mkdir()
        >>> runs = find_runs(sweep, unfinished=(killed := []))
        >>> [r.path.name for r in runs], [r.path.name for r in killed]
        (['s0'], ['s1'])
    """
    root = Path(root)
    if not root.is_dir():
        raise FileNotFoundError(f"{str(root)!r} does not exist or is not a directory; pass a run or "
                                "sweep directory")
    skip = {Path(p).resolve() for p in exclude}
    runs: list[RunDir] = []
    for directory, subdirs, files in os.walk(root):
        here = Path(directory)
        visible = sorted(s for s in subdirs if not s.startswith("."))
        if here.resolve() in skip:
            visible = []
        elif SUMMARY in files:
            runs.append(RunDir(here))
            visible = []
        elif ".hydra" in subdirs or (here != root and not visible):
            if unfinished is not None:
                unfinished.append(RunDir(here))
            visible = []
        subdirs[:] = visible
    return runs


def _start_clean(directory: Path) -> None:
    """Remove an earlier, unfinished attempt's artefacts and empty this process's logs in it."""
    removed = []
    for name in RUN_ARTIFACTS:
        path = directory / name
        if path.exists() or path.is_symlink():
            shutil.rmtree(path) if path.is_dir() and not path.is_symlink() else path.unlink()
            removed.append(name)
        for tmp in directory.glob(f".{name}.*.tmp"):  # atomic writes cut short by a kill
            tmp.unlink()
            removed.append(tmp.name)
    loggers = [logging.getLogger(), *logging.Logger.manager.loggerDict.values()]
    for handler in [h for lg in loggers for h in getattr(lg, "handlers", ()) if isinstance(h, logging.FileHandler)]:
        log = Path(handler.baseFilename)
        if log.parent.resolve() != directory.resolve() or not log.exists():
            continue
        with handler.lock:
            if handler.stream is not None:
                handler.stream.flush()
            if log.stat().st_size:  # an earlier attempt's lines
                if handler.stream is not None:
                    handler.stream.seek(0)
                    handler.stream.truncate()
                else:
                    log.write_text("")
                removed.append(f"{log.name} (emptied)")
    if removed:
        logger.info("%s held an unfinished run; removed %s, starting clean", directory, ", ".join(removed))
