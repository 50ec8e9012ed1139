"""Numba's internal caching classes, adapted: a locator that uses the folder
:mod:`tracking_env._jit` chose, and index and data files where an unreadable entry counts as
absent (see :mod:`tracking_env._jit` for the policy).

This is the only module that touches numba's internals (``numba.core.caching``); if a numba
release changes them, importing it fails and :mod:`tracking_env._jit` runs without a cache.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

from numba.core.caching import (
    CompileResultCacheImpl,
    FunctionCache,
    IndexDataCacheFile,
    _CacheLocator,
    _SourceFileBackedLocatorMixin,
)
from numba.core.dispatcher import Dispatcher
from numba.misc.appdirs import AppDirs

#: The folder policy and the warning function, set by :func:`configure`.
_cache_dir_for: Callable[[Path], Path | None] = lambda source_dir: None  # noqa: E731
_warn: Callable[[str], None] = lambda message: None  # noqa: E731


def configure(cache_dir_for: Callable[[Path], Path | None], warn: Callable[[str], None]) -> None:
    """Set the folder policy (source folder -> cache folder or None) and the warning function."""
    global _cache_dir_for, _warn
    _cache_dir_for, _warn = cache_dir_for, warn


def cache_subpath(source_dir: Path) -> str:
    """Numba's per-source-folder subfolder name for kernels defined in ``source_dir``."""
    return _CacheLocator.get_suitable_cache_subpath(str(source_dir / "__init__.py"))


def user_cache_root() -> Path | None:
    """Numba's user-wide cache folder (``~/.cache/numba`` or under ``$XDG_CACHE_HOME``), always an
    absolute path; None when there is no home to put it in.

    An empty or relative ``$XDG_CACHE_HOME`` is ignored, as the XDG base directory specification
    asks (numba would take it as a folder relative to wherever the process starts).
    """
    folder = Path(AppDirs(appname="numba", appauthor=False).user_cache_dir)
    if folder.is_absolute():
        return folder
    try:
        return Path.home() / ".cache" / "numba"
    except (KeyError, RuntimeError):  # no $HOME and no entry in the password database
        return None


def enable(dispatcher: Any, py_func: Callable[..., Any]) -> None:
    """Cache ``dispatcher``'s compilations with our cache class (what ``enable_caching()`` does)."""
    if isinstance(dispatcher, Dispatcher):
        dispatcher._cache = _KernelCache(py_func)


class _KernelCacheLocator(_SourceFileBackedLocatorMixin, _CacheLocator):
    """Numba cache locator answering :func:`cache_dir_for` the function's source folder."""

    def __init__(self, py_func: Callable[..., Any], py_file: str, cache_dir: Path) -> None:
        self._py_file = py_file
        self._lineno = py_func.__code__.co_firstlineno
        self._cache_path = str(cache_dir)

    def get_cache_path(self) -> str:
        return self._cache_path

    @classmethod
    def from_function(cls, py_func: Callable[..., Any], py_file: str) -> _KernelCacheLocator | None:
        if not os.path.isfile(py_file):
            return None
        cache_dir = _cache_dir_for(Path(py_file).resolve().parent)
        return None if cache_dir is None else cls(py_func, py_file, cache_dir)


class _KernelCacheImpl(CompileResultCacheImpl):
    _locator_classes = [_KernelCacheLocator]  # noqa: RUF012 (numba's class attribute)


class _TolerantCacheFile(IndexDataCacheFile):
    """Numba's index and data files, where an unreadable file counts as absent."""

    def _load_index(self) -> dict:
        try:
            return super()._load_index()
        except Exception as exc:
            _warn(
                f"numba cache index {self._index_path} is unreadable ({exc!r}); recompiling and replacing it"
            )
            return {}

    def load(self, key: object) -> object:
        try:
            return super().load(key)
        except Exception as exc:
            _warn(f"a numba cache file in {self._cache_path} is unreadable ({exc!r}); recompiling")
            return None


class _KernelCache(FunctionCache):
    """Numba's per-function cache in the folder :func:`cache_dir_for` chose, tolerant of bad entries."""

    _impl_class = _KernelCacheImpl

    def __init__(self, py_func: Callable[..., Any]) -> None:
        super().__init__(py_func)
        self._cache_file = _TolerantCacheFile(
            cache_path=self._cache_path,
            filename_base=self._impl.filename_base,
            source_stamp=self._impl.locator.get_source_stamp(),
        )

    def load_overload(self, sig: object, target_context: object) -> object:
        try:
            return super().load_overload(sig, target_context)
        except Exception as exc:
            _warn(f"cached {self._name} could not be rebuilt ({exc!r}); recompiling")
            return None

    def save_overload(self, sig: object, data: object) -> None:
        try:
            super().save_overload(sig, data)
        except Exception as exc:
            _warn(f"cannot cache {self._name} in {self._cache_path} ({exc!r}); not caching it")
            self.disable()
