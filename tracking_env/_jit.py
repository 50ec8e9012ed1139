"""Numba compilation settings: the :func:`jit` decorator every kernel uses, and its cache.

Numba's on-disk cache of compiled kernels is an optimisation; importing and running the
package must work without it. Where it is kept is decided once, at import, here:

1. ``$NUMBA_CACHE_DIR`` (numba's ``config.CACHE_DIR``), in numba's per-source-folder subfolder;
2. else the ``__pycache__`` folder beside the sources, as numba does by default;
3. else numba's user-wide cache (``~/.cache/numba/...``, or under ``$XDG_CACHE_HOME`` when it is
   an absolute path: an empty or relative one is ignored, as the XDG specification asks).

A relative candidate (``NUMBA_CACHE_DIR=cache``, say) is never used: it would be a folder inside
whatever folder the process starts in.

(Kernels defined elsewhere with :func:`jit` get the same choice for their own source folder.)

The first candidate that is (or can be created as) a directory owned by the current user,
not writable by group or others, and writable by us is used: :data:`KERNEL_CACHE_DIR`. A
folder we create gets mode ``0o700``. Numba's cache files are pickles, and unpickling runs
code, so a folder someone else could write to is never used. When no candidate qualifies
(a read-only install with no writable home, say), :data:`KERNEL_CACHE_DIR` is None and the
kernels are compiled afresh in each process.

``jit(noalias=True)`` compiles a kernel with every array argument marked as not aliasing any
other (LLVM's ``noalias``), which lets the compiler vectorize loops that read and write several
arrays without checking at run time that they do not overlap. It is a promise: such a kernel must
never be given two arrays whose memory overlaps (views of disjoint parts of one array are fine).
It rests on numba's custom-pipeline hook; a numba without it compiles the kernel plainly (the
same results, slower).

Numba itself recompiles when an index is missing, was written by another numba version or
belongs to an older source, or when a data file is missing; an index or data file that
cannot be unpickled (truncated, overwritten) raises instead and would stop every later run.
Our cache treats any unreadable entry as absent: it warns once per file, compiles afresh and
replaces the entry. A cache that cannot be written (full disk, folder made read-only after
import) is switched off for that kernel with a warning.
"""

from __future__ import annotations

import functools
import inspect
import os
import stat
import tempfile
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, TypeVar

import numba

F = TypeVar("F", bound=Callable[..., Any])

#: The folder of the package's sources (every kernel lives there).
_SOURCE_DIR = Path(__file__).resolve().parent


def candidate_cache_dirs(source_dir: Path = _SOURCE_DIR) -> list[Path]:
    """Numba's cache locations for kernels defined in ``source_dir``, in numba's order (none
    when this numba's cache internals are not the ones :mod:`tracking_env._numba_cache` knows)."""
    if _numba_cache is None:
        return []
    subpath = _numba_cache.cache_subpath(source_dir)
    candidates = []
    if numba.config.CACHE_DIR:
        candidates.append(Path(numba.config.CACHE_DIR) / subpath)
    candidates.append(source_dir / "__pycache__")
    user_root = _numba_cache.user_cache_root()
    if user_root is not None:
        candidates.append(user_root / subpath)
    # A relative folder would be one inside wherever the process happens to start.
    return [path for path in candidates if path.is_absolute()]


def is_private_dir(path: Path) -> bool:
    """Whether ``path`` is a directory owned by us, not writable by group or others, and
    writable by us (a temporary file can be created in it)."""
    try:
        info = os.stat(path)
    except OSError:
        return False
    if not stat.S_ISDIR(info.st_mode):
        return False
    if hasattr(os, "geteuid") and (info.st_uid != os.geteuid() or info.st_mode & 0o022):
        return False
    try:
        tempfile.TemporaryFile(dir=path).close()
    except OSError:
        return False
    return True


def choose_cache_dir(candidates: Sequence[Path]) -> Path | None:
    """The first of ``candidates`` that is, or can be created as, a private directory.

    Missing folders are created with mode ``0o700``; existing ones are never changed.
    """
    for path in candidates:
        try:
            path.mkdir(mode=0o700, parents=True, exist_ok=True)
        except OSError:
            continue
        if is_private_dir(path):
            return path
    return None


@functools.cache
def cache_dir_for(source_dir: Path) -> Path | None:
    """The kernel cache folder for sources in ``source_dir`` (decided once per folder), or None."""
    return choose_cache_dir(candidate_cache_dirs(source_dir))


#: Messages already warned about in this process.
_WARNED: set[str] = set()


def _warn(message: str) -> None:
    """Warn once per process about ``message``."""
    if message not in _WARNED:
        _WARNED.add(message)
        warnings.warn(f"tracking_env: {message}", RuntimeWarning, stacklevel=2)


# The cache classes build on numba's internal caching module; a numba whose internals differ
# still runs every kernel, compiled afresh in each process.
try:
    from tracking_env import _numba_cache
except (ImportError, AttributeError) as err:
    _numba_cache = None  # type: ignore[assignment]
    _warn(
        f"numba {numba.__version__}'s cache internals are not the expected ones ({err!r}); kernels are not cached"
    )
else:
    _numba_cache.configure(cache_dir_for, _warn)

#: Where the package's compiled kernels are cached, or None when caching is off (decided at import).
KERNEL_CACHE_DIR: Path | None = cache_dir_for(_SOURCE_DIR)


def _no_alias_pipeline() -> type | None:
    """A numba compiler class that marks every array argument ``noalias`` (see the module
    docstring), or None when this numba's pipeline classes are not the expected ones."""
    try:
        from numba.core.compiler import CompilerBase, DefaultPassBuilder
    except ImportError:
        return None

    class NoAliasCompiler(CompilerBase):  # type: ignore[misc, valid-type]
        """Numba's default nopython pipeline with the ``noalias`` flag set."""

        def define_pipelines(self) -> list:
            self.state.flags.noalias = True
            return [DefaultPassBuilder.define_nopython_pipeline(self.state)]

    return NoAliasCompiler


_NO_ALIAS = _no_alias_pipeline()


def jit(func: F | None = None, /, noalias: bool = False, **options: Any) -> F | Callable[[F], F]:
    """``numba.njit`` with the package's cache policy; use as ``@jit`` or ``@jit(fastmath=...)``.

    Args:
        func: the Python function to compile (when used without parentheses).
        noalias: promise that no two array arguments ever overlap (see the module docstring).
        **options: numba's compilation options (``fastmath``, ``boundscheck``, ...); caching is
            not among them: it is on iff :func:`cache_dir_for` the source folder is not None
            (:data:`KERNEL_CACHE_DIR` for the package's kernels).

    Returns:
        The numba dispatcher (or a decorator making one).
    """
    if "cache" in options:
        raise TypeError("jit() decides caching itself (see tracking_env._jit); drop the cache option")

    if noalias and _NO_ALIAS is not None:
        options["pipeline_class"] = _NO_ALIAS

    def decorate(py_func: F) -> F:
        dispatcher = numba.njit(**options)(py_func)
        source = inspect.getfile(py_func)
        if (
            _numba_cache is not None
            and os.path.isfile(source)
            and cache_dir_for(Path(source).resolve().parent) is not None
        ):
            _numba_cache.enable(dispatcher, py_func)
        return dispatcher

    return decorate if func is None else decorate(func)
