"""Markdown from strings that came out of files: every interpolated name goes through here.

Env names, algorithm names, feature and action names, paths and error messages reach the
reports (``report.md``, ``explain.md``) from summaries, checkpoints and trees that may have been
written by anyone. Interpolated raw they could add HTML (``<script>``), headings, remote images
(``![](http://...)``) or break a table (``|``, a newline). :func:`text` makes a string inert
inline text (also safe in a table cell), :func:`code` an inline code span, :func:`code_block` a
fenced block, :func:`table` a table of such cells. Shared by :mod:`torchrl_trees.report` and :mod:`torchrl_trees.explain`.
"""

from __future__ import annotations

import re
from collections.abc import Sequence

__all__ = ["code", "code_block", "table", "text"]

MAX_CHARS = 300
"""Interpolated strings longer than this are cut (with ``…``): a name is never a page long."""

# C0/C1 controls, DEL and the Unicode line/paragraph separators; whitespace among them becomes a space
_CONTROL = re.compile(r"[\x00-\x1f\x7f-\x9f\u2028\u2029]")
_WHITESPACE = frozenset("\t\n\r\x0b\x0c\x85\u2028\u2029")
# ASCII punctuation that can start markup (CommonMark lets a backslash escape any ASCII punctuation);
# < > & become entities instead, which every renderer decodes (Python-Markdown keeps "\<" as is)
_SPECIAL = re.compile(r"[\\`*\[\]|!#~$]")
_ENTITIES = {"&": "&amp;", "<": "&lt;", ">": "&gt;"}
# an underscore opens or closes emphasis unless it stands between two letters or digits
_UNDERSCORE = re.compile(r"(?<![^\W_])_|_(?![^\W_])")


def _clean(value: object, limit: int | None) -> str:
    """``str(value)`` on one line, without control characters, at most ``limit`` characters."""
    s = str(value)
    if limit is not None and len(s) > limit:
        s = s[: max(limit - 1, 0)] + "…"
    return _CONTROL.sub(lambda m: " " if m.group() in _WHITESPACE else "\ufffd", s)


def text(value: object, *, limit: int | None = MAX_CHARS) -> str:
    """``value`` as inline Markdown text that renders as itself (in a paragraph, heading or table cell).

    Markup characters are backslash-escaped (``|``, ``\\``, backticks, ``[``, ``]``, ``!``,
    ``*``, ``#``, ``~``, ``$`` and an ``_`` that could open emphasis; an ``_`` inside a word
    such as ``mountaincar_continuous`` stays), ``<``, ``>`` and ``&`` become ``&lt;``, ``&gt;``
    and ``&amp;``, newlines and other control characters become spaces (or ``�``), and a string
    over ``limit`` characters is cut.

    >>> print(text("<script>|# x ![](http://x)"))
    &lt;script&gt;\\|\\# x \\!\\[\\](http://x)
    >>> text("mountaincar_continuous"), text("_x_")
    ('mountaincar_continuous', '\\\\_x\\\\_')
    >>> text("a\\nb")
    'a b'
    """
    s = _clean(value, limit)
    s = "".join(_ENTITIES.get(c, c) for c in s)
    s = _SPECIAL.sub(lambda m: "\\" + m.group(), s)
    return _UNDERSCORE.sub(r"\\_", s)


def code(value: object, *, table: bool = False, limit: int | None = MAX_CHARS) -> str:
    """``value`` as an inline code span: a fence of one more backtick than its longest run of them.

    ``table=True`` escapes ``|`` too (GitHub's tables split cells at a ``|`` even in a code span,
    and show ``\\|`` there as ``|``). Newlines and control characters become spaces (or ``�``).

    >>> code("w·x <= t"), code("a`b"), code("`x`")
    ('`w·x <= t`', '``a`b``', '`` `x` ``')
    >>> code("a|b", table=True)
    '`a\\\\|b`'
    """
    s = _clean(value, limit)
    if table:
        s = s.replace("|", "\\|")
    if not s:
        return "` `"
    fence = "`" * (max((len(run) for run in re.findall(r"`+", s)), default=0) + 1)
    pad = " " if s[0] in "` " or s[-1] in "` " else ""  # a space each side is stripped again
    return f"{fence}{pad}{s}{pad}{fence}"


def code_block(value: object, language: str = "") -> str:
    """``value`` (any number of lines) as a fenced code block that nothing in it can close.

    The fence is one backtick longer than the longest run of backticks in ``value`` (at least
    three); ``language`` must be a plain word (``python``).

    >>> print(code_block("x = 1\\n```", "python"))
    ````python
    x = 1
    ```
    ````
    """
    if not re.fullmatch(r"[A-Za-z0-9_+-]*", language):
        raise ValueError(f"language must be a plain word such as 'python', got {language!r}")
    body = str(value).replace("\r\n", "\n").replace("\r", "\n").rstrip("\n")
    fence = "`" * max(3, max((len(run) for run in re.findall(r"`+", body)), default=0) + 1)
    return f"{fence}{language}\n{body}\n{fence}"


def table(header: Sequence[object], rows: Sequence[Sequence[object]]) -> str:
    """A GitHub-flavoured Markdown table.

    Cells are Markdown already: escape names that came from files with :func:`text` first. As a
    safeguard of the table's shape, a ``|`` that is not escaped is escaped and line breaks become
    spaces, so a cell stays one cell.

    >>> print(table(["a", "b"], [[1, "x|y"]]))
    | a | b |
    |---|---|
    | 1 | x\\|y |
    """
    lines = ["| " + " | ".join(map(_cell, header)) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(map(_cell, row)) + " |" for row in rows]
    return "\n".join(lines)


def _cell(value: object) -> str:
    """``str(value)`` on one line, every ``|`` escaped (one already escaped stays as it is)."""
    s = re.sub(r"[\x00-\x1f\x7f\u2028\u2029]", " ", str(value))
    return re.sub(r"(?<!\\)((?:\\\\)*)\|", r"\1\\|", s)
