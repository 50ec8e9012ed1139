"""Paths as the records we write keep them: relative, never naming a folder of the machine.

Run records (``run.json``, ``policy.json``, ``dataset.json``) and results manifests keep the
command that made them and the folders it read, so that a run can be repeated. A path typed as
an absolute path would tie those files to the machine they were made on (its user's home, its
scratch disk) and leak its layout when the files are shared. So every path these records hold
is written relative to the directory the command ran in (the repository root, when run as the
docs show); a path typed relative is already relative to it and is kept as typed.

>>> portable_path("/work/repo/runs/bc1", start="/work/repo")
'runs/bc1'
>>> portable_command(["--data", "/work/data/rec1", "--act-with", "learned:/work/repo/runs/bc1"], start="/work/repo")
['--data', '../data/rec1', '--act-with', 'learned:runs/bc1']
"""

from __future__ import annotations

import os
import re
from collections.abc import Sequence

__all__ = ["portable_command", "portable_path", "portable_value"]

# A value whose path follows a prefix: a policy spec (``learned:PATH``, ``learned+trust:PATH``)
# or a long option with its value attached (``--out=PATH``).
_PREFIXED = re.compile(r"^(?P<prefix>[A-Za-z][\w+.-]*:|--[\w-]+=)(?P<path>.*)$")


def portable_path(path: str | os.PathLike[str], start: str | os.PathLike[str] | None = None) -> str:
    """``path`` as a record keeps it: an absolute path relative to ``start`` (default: the current
    working directory), a relative path as given.

    A path that cannot be expressed relative to ``start`` (another drive, on Windows) is kept as
    it is.
    """
    text = os.fspath(path)
    if not os.path.isabs(text):
        return text
    try:
        return os.path.relpath(text, os.getcwd() if start is None else os.fspath(start))
    except ValueError:
        return text


def portable_value(value: str, start: str | os.PathLike[str] | None = None) -> str:
    """One command-line word with any absolute path in it made relative (see :func:`portable_path`):
    a path, a ``PREFIX:PATH`` policy spec or a ``--option=PATH``; any other word as it is."""
    if os.path.isabs(value):
        return portable_path(value, start)
    match = _PREFIXED.match(value)
    if match and os.path.isabs(match["path"]) and not match["path"].startswith("//"):
        return match["prefix"] + portable_path(match["path"], start)
    return value


def portable_command(argv: Sequence[str], start: str | os.PathLike[str] | None = None) -> list[str]:
    """A command line (the words after the program, or all of them) with every word made portable
    by :func:`portable_value`."""
    return [portable_value(str(word), start) for word in argv]
