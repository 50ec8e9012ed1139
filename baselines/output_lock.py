"""One writer at a time for an output directory: an exclusive ``flock`` on a file beside it.

:func:`acquire` opens (creating it) the lock file ``.NAME.tracking-env-lock`` beside the output
directory ``NAME`` and takes an exclusive, non-blocking ``flock`` on it, then writes who holds it
(pid, host, command, start time). The kernel releases the lock when the holder's process ends,
however it ends, so a killed run never leaves a lock that blocks the next one (only its file,
which the next holder removes when it releases the lock). A second process asking for the lock
meanwhile is refused with a :class:`LockError` naming the holder. :func:`release` removes the
file while it still holds the lock (a waiter that opened the old file notices and retries), then
lets go.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import json
import os
import socket
import stat
import time
from datetime import datetime, timezone
from pathlib import Path

from tracking_env.safe_files import FileRefusedError, parse_json, read_regular_file

#: The suffix of a lock file's name.
LOCK_SUFFIX = "tracking-env-lock"
#: Most bytes read from a lock file (a holder's record is a few hundred bytes).
_MAX_LOCK_BYTES = 1 << 20


class LockError(ValueError):
    """The lock cannot be taken: another process holds it, or its file cannot be made."""


def _read(path: Path) -> bytes | None:
    try:
        return read_regular_file(path, _MAX_LOCK_BYTES, "lock file")
    except (OSError, FileRefusedError):
        return None


def lock_path(target: Path) -> Path:
    """The lock file of the output directory ``target``: ``.NAME.tracking-env-lock`` beside it."""
    return target.with_name(f".{target.name}.{LOCK_SUFFIX}")


def _describe_holder(raw: bytes | None) -> str:
    """Who holds a lock, from its file: pid, host, command and start time (what is known)."""
    try:
        holder = parse_json(raw, "lock", max_depth=3) if raw else {}
    except ValueError:
        holder = {}
    if not isinstance(holder, dict) or "pid" not in holder:
        return "another process"
    command = holder.get("command")
    shown = " ".join(str(a) for a in command) if isinstance(command, list) else "?"
    return (
        f"process {holder.get('pid')} on {holder.get('host', '?')} (`{shown[:300]}`, "
        f"started {holder.get('started_utc', '?')})"
    )


def _holder_record(path: Path, patience_s: float = 2.0) -> bytes | None:
    """The lock file's record of its holder, waiting up to ``patience_s`` for a holder that has
    just taken the lock to write it."""
    deadline = time.monotonic() + patience_s
    while not (raw := _read(path)) and time.monotonic() < deadline:
        time.sleep(0.02)
    return raw


def acquire(target: Path, command: list[str]) -> int:
    """An open descriptor holding the exclusive lock of ``target`` (see the module).

    Raises:
        LockError: another process holds it (named), or the lock file cannot be made.
    """
    path = lock_path(target)
    while True:
        try:
            fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW | os.O_CLOEXEC | os.O_NONBLOCK, 0o644)
        except OSError as err:
            raise LockError(f"--out {target}: cannot make its lock file {path}: {err.strerror}") from err
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as err:
            os.close(fd)
            if err.errno not in (errno.EAGAIN, errno.EACCES):
                raise LockError(f"--out {target}: cannot lock {path}: {err.strerror}") from err
            raise LockError(
                f"--out {target} is being written by {_describe_holder(_holder_record(path))}: wait for "
                "it to finish, or name another directory"
            ) from None
        try:
            same = os.path.samestat(os.fstat(fd), os.stat(path, follow_symlinks=False))
        except FileNotFoundError:
            same = False
        if not same:  # the previous holder removed the file as we opened it: lock the new one
            os.close(fd)
            continue
        if not stat.S_ISREG(os.fstat(fd).st_mode):
            os.close(fd)
            raise LockError(f"--out {target}: its lock file {path} is not a regular file")
        holder = {
            "pid": os.getpid(),
            "host": socket.gethostname(),
            "command": command,
            "started_utc": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        }
        try:
            os.ftruncate(fd, 0)
            os.write(fd, json.dumps(holder).encode())
        except OSError:
            pass  # a full disk: the lock holds without its description
        return fd


def release(target: Path, fd: int) -> None:
    """Remove the lock file (when it is still ours) and release the lock."""
    path = lock_path(target)
    with contextlib.suppress(OSError):
        if os.path.samestat(os.fstat(fd), os.stat(path, follow_symlinks=False)):
            path.unlink()
    os.close(fd)
