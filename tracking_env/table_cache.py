"""Bounded caches of boolean tables: an LRU in memory and a folder of verified ``.npz`` files.

The line-of-sight tables of :mod:`tracking_env.visibility` are kept here. Both caches are
optimisations: whatever is wrong with them, the caller rebuilds the table.

Disk entries are files ``visibility_<24 hex digits>.npz`` (NumPy's zip of ``.npy`` members,
no pickle) holding three arrays:

- ``clear``: the table's cells in C order, packed 8 to a byte (:func:`numpy.packbits`), uint8;
- ``key``: 0-d str, what the table is for (format version, map fingerprint, parameters, shape);
- ``sha256``: 0-d str, the hex SHA-256 of the packed bytes (:func:`table_digest`).

Packing makes the files smaller and the loads faster (there is 8 times less to inflate, and
to hash) than storing one byte per cell.

:func:`read_entry` accepts a file only when all three check out. It reads at most a bounded
number of bytes: the entry must be a regular file no larger than the expected table allows,
each member's declared size and ``.npy`` header are checked before anything is allocated,
and it never blocks on a FIFO. :func:`write_entry` writes a temporary file in the same folder
and renames it over the entry, so concurrent writers and readers only ever see whole files.
:func:`evict` removes the least recently used entries beyond a size bound; it only ever
deletes regular files of ours (entry names, owned by the current user).
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import math
import os
import re
import stat
import tempfile
import threading
import zipfile
from collections import OrderedDict
from collections.abc import Hashable
from pathlib import Path

import numpy as np

#: Name of a disk entry, from :func:`entry_name`.
_ENTRY_NAME = re.compile(r"visibility_[0-9a-f]{24}\.npz")
#: Bytes allowed for the small members (``key``, ``sha256``) and for zip and npy overheads.
_SMALL_MEMBER_BYTES = 1 << 16


class ForeignEntryError(Exception):
    """Something that is not a regular file (a folder, a FIFO, a link) sits at an entry's path."""


def entry_name(key: str) -> str:
    """The file name of the entry for ``key``: ``visibility_`` and 24 hex digits of its SHA-256."""
    return f"visibility_{hashlib.sha256(key.encode()).hexdigest()[:24]}.npz"


def pack_table(table: np.ndarray) -> np.ndarray:
    """(ceil(N / 8),) uint8: the N cells of the bool ``table`` in C order, 8 to a byte."""
    return np.packbits(table, axis=None)


def table_digest(table: np.ndarray) -> str:
    """Hex SHA-256 of the packed bool ``table`` (:func:`pack_table`)."""
    return hashlib.sha256(pack_table(table).data).hexdigest()


def max_entry_bytes(packed_bytes: int) -> int:
    """Largest plausible file (bytes) for ``packed_bytes`` of packed table: stored uncompressed
    (deflate's worst case adds about 0.03 %) plus the small members and headers."""
    return packed_bytes + packed_bytes // 256 + 4 * _SMALL_MEMBER_BYTES


def _read_member(archive: zipfile.ZipFile, name: str, max_bytes: int) -> np.ndarray:
    """The array in member ``name`` of ``archive``, read-only, after checking that its declared
    size and its ``.npy`` header describe at most ``max_bytes`` bytes of a non-object dtype."""
    info = archive.getinfo(name)
    if info.file_size > max_bytes + _SMALL_MEMBER_BYTES:
        raise ValueError(f"member {name} declares {info.file_size} bytes")
    with archive.open(info) as member:
        raw = member.read(max_bytes + _SMALL_MEMBER_BYTES + 1)
    buffer = io.BytesIO(raw)
    version = np.lib.format.read_magic(buffer)
    if version == (1, 0):
        shape, fortran_order, dtype = np.lib.format.read_array_header_1_0(buffer)
    elif version == (2, 0):
        shape, fortran_order, dtype = np.lib.format.read_array_header_2_0(buffer)
    else:
        raise ValueError(f"member {name} has .npy version {version}")
    if dtype.hasobject or fortran_order:
        raise ValueError(f"member {name} holds {dtype}, fortran_order={fortran_order}")
    n_bytes = math.prod(shape) * dtype.itemsize
    if n_bytes > max_bytes or n_bytes != len(raw) - buffer.tell():
        raise ValueError(f"member {name} declares shape {shape} over {len(raw) - buffer.tell()} bytes")
    return np.frombuffer(raw, dtype=dtype, offset=buffer.tell()).reshape(shape)


def read_entry(path: Path, key: str, shape: tuple[int, ...]) -> np.ndarray | None:
    """The bool table of ``shape`` stored at ``path`` for ``key``, read-only.

    Returns:
        The table, or None when the file is absent, unreadable, implausibly large, for another
        key, of another shape or dtype, or fails its checksum.

    Raises:
        ForeignEntryError: ``path`` exists and is not a regular file (a folder, a FIFO, a
            symbolic link...), which is left alone.
    """
    try:
        info = os.lstat(path)
    except OSError:
        return None
    if not stat.S_ISREG(info.st_mode):
        raise ForeignEntryError(path)
    n_cells = math.prod(shape)
    packed_bytes = (n_cells + 7) // 8
    if info.st_size > max_entry_bytes(packed_bytes):
        return None
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_NOFOLLOW", 0))
    except OSError:
        return None
    with os.fdopen(fd, "rb") as handle:
        if not stat.S_ISREG(os.fstat(handle.fileno()).st_mode):
            raise ForeignEntryError(path)
        try:
            with zipfile.ZipFile(handle) as archive:
                stored_key = _read_member(archive, "key.npy", _SMALL_MEMBER_BYTES)
                digest = _read_member(archive, "sha256.npy", _SMALL_MEMBER_BYTES)
                if stored_key.shape != () or stored_key.dtype.kind != "U" or str(stored_key) != key:
                    return None
                packed = _read_member(archive, "clear.npy", packed_bytes)
        except Exception:  # whatever the damage (zip, zlib, npy header), the entry is unreadable
            return None
    if packed.dtype != np.uint8 or packed.shape != (packed_bytes,) or digest.dtype.kind != "U":
        return None
    if str(digest) != hashlib.sha256(packed.data).hexdigest():
        return None
    table = np.unpackbits(packed, count=n_cells).view(np.bool_).reshape(shape)
    with contextlib.suppress(OSError):
        os.utime(path)  # recently used: evicted last
    return table


def write_entry(path: Path, table: np.ndarray, key: str) -> None:
    """Store ``table`` for ``key`` at ``path``, creating its folder (mode 0o700); atomic (temp
    file, rename).

    Raises:
        OSError: the folder cannot be created or written.
    """
    path.parent.mkdir(mode=0o700, parents=True, exist_ok=True)  # a new folder only we can write
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=".visibility_", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as handle:
            packed = pack_table(table)
            digest = hashlib.sha256(packed.data).hexdigest()
            np.savez_compressed(handle, clear=packed, key=np.array(key), sha256=np.array(digest))
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def evict(cache_dir: Path, max_bytes: int, keep: Path) -> list[Path]:
    """Delete the least recently used entries of ``cache_dir`` until they total at most
    ``max_bytes`` (``keep`` stays). Only regular files named like entries and owned by the
    current user are counted or deleted.

    Returns:
        The deleted paths, oldest first.
    """
    uid = os.geteuid() if hasattr(os, "geteuid") else None
    entries = []
    with os.scandir(cache_dir) as scan:
        for item in scan:
            if not _ENTRY_NAME.fullmatch(item.name):
                continue
            try:
                info = item.stat(follow_symlinks=False)
            except OSError:
                continue
            if stat.S_ISREG(info.st_mode) and uid in (None, info.st_uid):
                entries.append((info.st_mtime_ns, item.name, info.st_size))
    total = sum(size for _, _, size in entries)
    deleted = []
    for _, name, size in sorted(entries):
        if total <= max_bytes:
            break
        if name == keep.name:
            continue
        try:
            os.unlink(cache_dir / name)
        except FileNotFoundError:
            pass  # another process evicted it
        except OSError:
            continue
        else:
            deleted.append(cache_dir / name)
        total -= size
    return deleted


class MemoryCache:
    """Arrays by key, least recently used dropped first beyond ``max_bytes`` in total; thread-safe."""

    def __init__(self, max_bytes: int) -> None:
        self.max_bytes = max_bytes
        self._items: OrderedDict[Hashable, np.ndarray] = OrderedDict()
        self._bytes = 0
        self._lock = threading.Lock()

    @property
    def nbytes(self) -> int:
        """Bytes of the arrays held."""
        return self._bytes

    def get(self, key: Hashable) -> np.ndarray | None:
        """The array for ``key`` (now the most recently used), or None."""
        with self._lock:
            if key not in self._items:
                return None
            self._items.move_to_end(key)
            return self._items[key]

    def put(self, key: Hashable, value: np.ndarray) -> None:
        """Keep ``value`` for ``key``, then drop the oldest until the bound holds (an array
        larger than the bound is not kept)."""
        with self._lock:
            if key in self._items:
                self._bytes -= self._items.pop(key).nbytes
            self._items[key] = value
            self._bytes += value.nbytes
            self._shrink()

    def set_max_bytes(self, max_bytes: int) -> None:
        """Change the bound, dropping the least recently used arrays beyond it."""
        with self._lock:
            self.max_bytes = max_bytes
            self._shrink()

    def _shrink(self) -> None:
        while self._bytes > self.max_bytes:
            _, dropped = self._items.popitem(last=False)
            self._bytes -= dropped.nbytes

    def clear(self) -> None:
        """Forget every array."""
        with self._lock:
            self._items.clear()
            self._bytes = 0
