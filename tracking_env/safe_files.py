"""Reading a file a user handed us: a regular file only, at most a stated size, JSON of bounded depth.

A path can name anything: a FIFO (opening it waits for a writer, forever), a device such as
``/dev/zero`` (reading it never ends and fills the memory), a folder, or a regular file of any
size. :func:`read_regular_file` opens without blocking, refuses anything but a regular file
(symbolic links are followed to what they name), checks the size before reading, and reads at
most the cap (a file that grows meanwhile is refused too). :func:`parse_json` turns bytes into
JSON and refuses nesting deeper than a cap: Python's parser would otherwise raise
``RecursionError`` at about a thousand levels, and the code that walks the result recursively
would fail further down.

Every refusal is a :class:`FileRefusedError` (a ``ValueError``) whose message names the path
and says why; a missing file is ``FileNotFoundError`` as usual.
"""

from __future__ import annotations

import json
import os
import stat
from pathlib import Path
from typing import Any

#: Deepest nesting of objects and arrays accepted in a JSON file we read (ours nest 5 deep).
MAX_JSON_DEPTH = 32


class FileRefusedError(ValueError):
    """A file is not read: not a regular file, over its size cap, or not JSON of bounded depth."""


def _kind(mode: int) -> str:
    for test, name in (
        (stat.S_ISFIFO, "a FIFO"),
        (stat.S_ISCHR, "a character device"),
        (stat.S_ISBLK, "a block device"),
        (stat.S_ISDIR, "a folder"),
        (stat.S_ISSOCK, "a socket"),
    ):
        if test(mode):
            return name
    return "not a file"


def read_regular_file(path: Path | str, max_bytes: int, what: str = "file") -> bytes:
    """The bytes of the regular file at ``path`` (links followed), at most ``max_bytes`` of them.

    Args:
        path: the file.
        max_bytes: the largest size accepted.
        what: what the file is, for the message (``"settings file"``).

    Raises:
        FileNotFoundError: nothing at ``path``.
        FileRefusedError: ``path`` is not a regular file, or holds more than ``max_bytes``.
        OSError: it cannot be opened or read (permissions, ...).
    """
    path = Path(path)
    fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC)
    try:
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode):
            raise FileRefusedError(
                f"{path} is not a regular file ({_kind(info.st_mode)}): only regular files are read, since "
                "a FIFO may block forever and a device such as /dev/zero never ends"
            )
        if info.st_size > max_bytes:
            raise FileRefusedError(
                f"{path} is {info.st_size:,} bytes, more than the {max_bytes:,} a {what} may have: refused unread"
            )
    except BaseException:
        os.close(fd)
        raise
    with os.fdopen(fd, "rb") as handle:
        data = handle.read(max_bytes + 1)
    if len(data) > max_bytes:
        raise FileRefusedError(
            f"{path} grew beyond the {max_bytes:,} bytes a {what} may have while it was read"
        )
    return data


def json_depth_exceeds(value: Any, max_depth: int) -> bool:
    """Whether ``value`` (parsed JSON) nests objects and arrays deeper than ``max_depth``."""
    pending = [(value, 1)]
    while pending:
        item, depth = pending.pop()
        if isinstance(item, dict | list):
            if depth > max_depth:
                return True
            children = item.values() if isinstance(item, dict) else item
            pending.extend((child, depth + 1) for child in children)
    return False


def parse_json(data: bytes | str, where: Path | str, max_depth: int = MAX_JSON_DEPTH) -> Any:
    """``data`` parsed as JSON.

    Raises:
        FileRefusedError: it nests deeper than ``max_depth`` levels, or a number has more digits
            than Python converts.
        ValueError: it is not JSON (``json.JSONDecodeError``) or not UTF-8 (``UnicodeDecodeError``).
    """
    try:
        value = json.loads(data)
    except RecursionError:
        raise FileRefusedError(f"{where} nests deeper than {max_depth} levels: refused") from None
    except ValueError as err:
        if "integer string conversion" in str(err):
            raise FileRefusedError(f"{where} holds a number of more digits than are read ({err})") from None
        raise
    if json_depth_exceeds(value, max_depth):
        raise FileRefusedError(f"{where} nests deeper than {max_depth} levels: refused")
    return value


def read_json_file(
    path: Path | str, max_bytes: int, what: str = "file", max_depth: int = MAX_JSON_DEPTH
) -> Any:
    """:func:`read_regular_file` then :func:`parse_json` (see both for the errors)."""
    return parse_json(read_regular_file(path, max_bytes, what), path, max_depth)
