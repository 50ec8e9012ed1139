"""Ctrl-C and SIGTERM in the command-line tools: one way to stop, one line said, the signal's exit code.

- :func:`sigterm_as_interrupt`: inside, SIGTERM raises :class:`Terminated` (a
  ``KeyboardInterrupt``), so ``kill PID`` stops a run as Ctrl-C does and the same clean-up runs.
- :func:`deferred_signals`: inside, SIGINT and SIGTERM are held back and raised on leaving, so a
  few renames that must happen together (a results directory's commit) are never cut half way.
- :func:`exit_quietly_on_signals`: once a run's work is done and reported, a late SIGINT or
  SIGTERM (while the interpreter shuts down, say) ends the process at once with the signal's exit
  code and one line, instead of a ``KeyboardInterrupt`` traceback after an exit code of 0.

:func:`exit_code` gives the conventional code of an interrupt: 130 for SIGINT, 143 for SIGTERM.
Every function does nothing outside the main thread, where Python cannot set signal handlers.
"""

from __future__ import annotations

import contextlib
import os
import signal
import sys
import threading
from collections.abc import Iterator
from typing import Any

#: The signals the command-line tools treat as a request to stop.
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


class Terminated(KeyboardInterrupt):
    """SIGTERM arrived (raised by the handler :func:`sigterm_as_interrupt` installs)."""


def _in_main_thread() -> bool:
    return threading.current_thread() is threading.main_thread()


def _raise_terminated(signum: int, frame: Any) -> None:
    raise Terminated(f"signal {signum}")


def exit_code(interrupt: BaseException) -> int:
    """The exit code of a process stopped by ``interrupt``: 143 for SIGTERM, 130 for SIGINT."""
    return 128 + (signal.SIGTERM if isinstance(interrupt, Terminated) else signal.SIGINT)


def signal_name(interrupt: BaseException) -> str:
    """What stopped a run, for a message: ``SIGTERM`` or ``an interrupt`` (Ctrl-C, SIGINT)."""
    return "SIGTERM" if isinstance(interrupt, Terminated) else "an interrupt"


@contextlib.contextmanager
def sigterm_as_interrupt() -> Iterator[None]:
    """Inside, SIGTERM raises :class:`Terminated` in the main thread; the previous handler is
    restored on leaving."""
    if not _in_main_thread():
        yield
        return
    previous = signal.signal(signal.SIGTERM, _raise_terminated)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous if previous is not None else signal.SIG_DFL)


@contextlib.contextmanager
def deferred_signals() -> Iterator[None]:
    """Hold SIGINT and SIGTERM back inside; on leaving, restore the handlers and deliver the
    first signal that arrived (Ctrl-C as ``KeyboardInterrupt``, SIGTERM to its handler)."""
    if not _in_main_thread():
        yield
        return
    arrived: list[int] = []
    previous = {signum: signal.signal(signum, lambda s, _: arrived.append(s)) for signum in STOP_SIGNALS}
    try:
        yield
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler if handler is not None else signal.SIG_DFL)
        if arrived:
            signal.raise_signal(arrived[0])


def exit_quietly_on_signals(note: str) -> None:
    """From now on, SIGINT or SIGTERM ends the process at once: ``note`` and the signal's name
    on stderr, exit code 128 + signal. For the end of a run whose results are already safe."""
    if not _in_main_thread():
        return

    def leave(signum: int, frame: Any) -> None:
        with contextlib.suppress(Exception):
            sys.stdout.flush()
            sys.stderr.write(f"stopped by {signal.Signals(signum).name} while exiting: {note}\n")
            sys.stderr.flush()
        os._exit(128 + signum)

    for signum in STOP_SIGNALS:
        signal.signal(signum, leave)
