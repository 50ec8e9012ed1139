"""The line-of-sight table caches: damaged or foreign entries, unwritable folders, bounds."""

from __future__ import annotations

import hashlib
import io
import os
import signal
import stat
import struct
import threading
import warnings
import zipfile
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest

import tracking_env
from tracking_env import table_cache, visibility
from tracking_env.city import City, build_city
from tracking_env.config import make_config
from tracking_env.visibility import (
    CACHE_DIR_ENV,
    DEFAULT_DISK_CACHE_BYTES,
    DEFAULT_MEMORY_CACHE_BYTES,
    build_clear_table,
    clear_memory_cache,
    load_clear_table,
    memory_cache_bytes,
    set_cache_limits,
    table_cache_path,
)

# A small table: camera 1 m up, target 0.5 m, window half side 2 cells: (49, 49, 5, 5) bool.
ARGS = (1.0, 0.5, 2)
SHAPE = (49, 49, 5, 5)


@pytest.fixture(scope="module")
def city() -> City:
    return build_city(make_config("fig6"))


@pytest.fixture(scope="module")
def reference(city: City) -> np.ndarray:
    return build_clear_table(city, *ARGS)


@pytest.fixture(autouse=True)
def fresh_caches(monkeypatch: pytest.MonkeyPatch) -> Iterator[None]:
    """Each test starts with empty memory, default bounds and no folder known as unwritable or
    untrusted."""
    clear_memory_cache()
    monkeypatch.setattr(visibility, "_UNWRITABLE_DIRS", set())
    monkeypatch.setattr(visibility, "_UNTRUSTED_DIRS", set())
    yield
    set_cache_limits(memory_bytes=DEFAULT_MEMORY_CACHE_BYTES, disk_bytes=DEFAULT_DISK_CACHE_BYTES)
    clear_memory_cache()


@pytest.fixture
def deadline() -> Iterator[None]:
    """Fail instead of hanging (a FIFO opened for reading blocks until a writer comes)."""

    def expire(signum: int, frame: object) -> None:
        raise TimeoutError("the cache read blocked")

    previous = signal.signal(signal.SIGALRM, expire)
    signal.alarm(20)
    yield
    signal.alarm(0)
    signal.signal(signal.SIGALRM, previous)


def _load(city: City, cache_dir: Path, args: tuple[float, float, int] = ARGS) -> np.ndarray:
    clear_memory_cache()
    return load_clear_table(city, *args, cache_dir=cache_dir)


def _load_without_building(
    city: City, cache_dir: Path, monkeypatch: pytest.MonkeyPatch, args: tuple[float, float, int] = ARGS
) -> np.ndarray:
    """Load, failing if the table is not taken from the disk cache."""

    def no_build(*_: object) -> np.ndarray:
        raise AssertionError("the table should come from the disk cache")

    with monkeypatch.context() as patch:
        patch.setattr(visibility, "build_clear_table", no_build)
        return _load(city, cache_dir, args)


def _members(path: Path) -> dict[str, bytes]:
    with zipfile.ZipFile(path) as archive:
        return {name: archive.read(name) for name in archive.namelist()}


def _rewrite(path: Path, **replace: bytes) -> None:
    """Rewrite the zip at ``path`` with some members' bytes replaced (``clear`` for clear.npy)."""
    members = _members(path) | {f"{name}.npy": data for name, data in replace.items()}
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as archive:
        for name, data in members.items():
            archive.writestr(name, data)


def _npy(array: np.ndarray) -> bytes:
    buffer = io.BytesIO()
    np.save(buffer, array)
    return buffer.getvalue()


def _empty(path: Path) -> None:
    path.write_bytes(b"")


def _flipped(path: Path) -> None:
    """Flip 64 bytes at the start of the table's compressed data (a broken deflate stream)."""
    with zipfile.ZipFile(path) as archive:
        info = archive.getinfo("clear.npy")
    data = bytearray(path.read_bytes())
    name_len, extra_len = struct.unpack("<HH", data[info.header_offset + 26 : info.header_offset + 30])
    start = info.header_offset + 30 + name_len + extra_len
    data[start : start + 64] = bytes(b ^ 0xFF for b in data[start : start + 64])
    path.write_bytes(bytes(data))


def _plain_npy(path: Path) -> None:
    with path.open("wb") as handle:
        np.save(handle, np.ones(SHAPE, dtype=bool))


def _huge_header(path: Path) -> None:
    """A clear.npy whose header declares 807 GiB (the other members stay valid)."""
    buffer = io.BytesIO()
    header = {"descr": "|b1", "fortran_order": False, "shape": (807 * 2**30,)}
    np.lib.format.write_array_header_1_0(buffer, header)
    _rewrite(path, clear=buffer.getvalue() + b"\x01" * 64)


def _wrong_shape(path: Path) -> None:
    _rewrite(path, clear=_npy(np.packbits(np.ones((49, 49, 3, 3), dtype=bool))))


def _object_array(path: Path) -> None:
    """A clear.npy of dtype object (which only pickle could read)."""
    buffer = io.BytesIO()
    np.lib.format.write_array_header_1_0(buffer, {"descr": "|O", "fortran_order": False, "shape": (3,)})
    _rewrite(path, clear=buffer.getvalue() + b"\x80" * 24)


def _oversized(path: Path) -> None:
    with path.open("wb") as handle:
        handle.truncate(2**30)  # sparse: 1 GiB of zeros


@pytest.mark.parametrize(
    "damage", [_empty, _flipped, _plain_npy, _huge_header, _wrong_shape, _object_array, _oversized]
)
def test_an_unreadable_entry_is_rebuilt_and_replaced(
    damage: Callable[[Path], None],
    city: City,
    reference: np.ndarray,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    _load(city, tmp_path)
    path = table_cache_path(tmp_path, city.fingerprint, *ARGS)
    damage(path)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # an unreadable entry of ours is replaced without fuss
        assert np.array_equal(_load(city, tmp_path), reference)
    assert np.array_equal(_load_without_building(city, tmp_path, monkeypatch), reference)
    assert sorted(p.name for p in tmp_path.iterdir()) == [path.name]


def test_a_well_formed_but_wrong_table_is_rebuilt(
    city: City, reference: np.ndarray, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    path = table_cache_path(tmp_path, city.fingerprint, *ARGS)
    assert reference.any() and not reference.all()
    zeros = np.zeros(SHAPE, dtype=bool)
    # The previous format: the table alone, of the right shape and dtype, all False.
    np.savez_compressed(path, clear=zeros)
    assert np.array_equal(_load(city, tmp_path), reference)
    # The table changed under its key and checksum.
    _rewrite(path, clear=_npy(np.packbits(zeros)))
    assert np.array_equal(_load(city, tmp_path), reference)
    # A whole valid entry of another table (a camera above the roofs, same shape) at this path.
    other_args = (100.0, 0.5, 2)
    other = _load(city, tmp_path, other_args)
    assert not np.array_equal(other, reference)
    path.write_bytes(table_cache_path(tmp_path, city.fingerprint, *other_args).read_bytes())
    assert np.array_equal(_load(city, tmp_path), reference)
    # The right table under a changed checksum is rebuilt too.
    _rewrite(path, sha256=_npy(np.array("0" * 64)))
    assert np.array_equal(_load(city, tmp_path), reference)
    assert np.array_equal(_load_without_building(city, tmp_path, monkeypatch), reference)
    stored = _members(path)
    assert np.load(io.BytesIO(stored["sha256.npy"])) == table_cache.table_digest(reference)
    packed = np.load(io.BytesIO(stored["clear.npy"]))
    assert packed.dtype == np.uint8 and packed.shape == ((np.prod(SHAPE) + 7) // 8,)
    assert np.array_equal(np.unpackbits(packed)[: np.prod(SHAPE)].reshape(SHAPE), reference)
    assert '"fingerprint": "' + city.fingerprint in str(np.load(io.BytesIO(stored["key.npy"])))


def test_the_table_checksum_is_sha256_of_its_packed_cells() -> None:
    table = np.zeros((2, 3), dtype=bool)
    table[0, 1] = True
    # The stored checksum is the SHA-256 of the table's cells in C order packed 8 to a byte,
    # first cell in the highest bit, zero padding: 0 1 0 0 0 0 (0 0) is the byte 0x40.
    assert table_cache.table_digest(table) == hashlib.sha256(b"\x40").hexdigest()
    assert table_cache.table_digest(table.T.copy()) != table_cache.table_digest(table)


@pytest.mark.parametrize("kind", ["directory", "fifo", "symlink"])
def test_a_foreign_object_at_the_entry_path_is_left_alone(
    kind: str, city: City, reference: np.ndarray, tmp_path: Path, deadline: None
) -> None:
    path = table_cache_path(tmp_path, city.fingerprint, *ARGS)
    if kind == "directory":
        path.mkdir()
        (path / "theirs.txt").write_text("not ours")
    elif kind == "fifo":
        os.mkfifo(path)
    else:
        theirs = tmp_path.parent / f"{tmp_path.name}_theirs.txt"
        theirs.write_text("not ours")
        path.symlink_to(theirs)
    with pytest.warns(RuntimeWarning, match="not a regular file") as caught:
        assert np.array_equal(_load(city, tmp_path), reference)
    assert len(caught) == 1 and str(path) in str(caught[0].message)
    if kind == "directory":
        assert path.is_dir() and (path / "theirs.txt").read_text() == "not ours"
    elif kind == "fifo":
        assert stat.S_ISFIFO(os.stat(path).st_mode)
    else:
        assert path.is_symlink() and path.read_text() == "not ours"
    assert sorted(p.name for p in tmp_path.iterdir()) == [path.name]


def test_a_cache_path_that_is_a_file_keeps_tables_in_memory_with_one_warning(
    city: City, reference: np.ndarray, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    blocker = tmp_path / "cache"
    blocker.write_text("a user's file")
    monkeypatch.setenv(CACHE_DIR_ENV, str(blocker))
    with pytest.warns(RuntimeWarning) as caught:
        env = tracking_env.parallel_env()  # both tables (UAV and UGV) are built
        assert np.array_equal(load_clear_table(city, *ARGS), reference)
        env.reset(seed=0)
    messages = [str(w.message) for w in caught if "line-of-sight" in str(w.message)]
    assert len(messages) == 1
    assert str(blocker) in messages[0] and CACHE_DIR_ENV in messages[0]
    assert blocker.read_text() == "a user's file"
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert np.array_equal(_load(city, blocker), reference)  # no second warning


def test_a_read_only_cache_folder_still_serves_its_tables_and_warns_once(
    city: City, reference: np.ndarray, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    _load(city, tmp_path)  # a table already cached before the folder turned read-only

    def denied(*args: object, **kwargs: object) -> None:
        raise PermissionError(13, "Permission denied", str(tmp_path))

    monkeypatch.setattr(table_cache.tempfile, "mkstemp", denied)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert np.array_equal(_load_without_building(city, tmp_path, monkeypatch), reference)
    with pytest.warns(RuntimeWarning, match="cannot write line-of-sight tables") as caught:
        for sensor_m in (2.0, 3.0, 4.0):
            assert _load(city, tmp_path, (sensor_m, 0.5, 2)).shape == SHAPE
    assert len(caught) == 1
    assert str(tmp_path) in str(caught[0].message) and CACHE_DIR_ENV in str(caught[0].message)
    assert len(list(tmp_path.iterdir())) == 1


def test_concurrent_writers_and_readers_only_see_whole_entries(
    city: City, reference: np.ndarray, tmp_path: Path
) -> None:
    path = table_cache_path(tmp_path, city.fingerprint, *ARGS)
    key = visibility._table_key(city.fingerprint, *ARGS, SHAPE)
    table_cache.write_entry(path, reference, key)
    reads: list[bool] = []
    errors: list[BaseException] = []

    def write() -> None:
        try:
            for _ in range(15):
                table_cache.write_entry(path, reference, key)
        except BaseException as exc:
            errors.append(exc)

    writers = [threading.Thread(target=write) for _ in range(3)]
    for thread in writers:
        thread.start()
    while any(thread.is_alive() for thread in writers):
        got = table_cache.read_entry(path, key, SHAPE)
        reads.append(got is not None and np.array_equal(got, reference))
    for thread in writers:
        thread.join()
    assert not errors and reads and all(reads)
    assert [p.name for p in tmp_path.iterdir()] == [path.name]  # no temporary file left


def test_the_memory_cache_is_a_bounded_lru(city: City, tmp_path: Path) -> None:
    nbytes = int(np.prod(SHAPE))
    set_cache_limits(memory_bytes=int(2.5 * nbytes))
    a = load_clear_table(city, 1.0, 0.5, 2, cache_dir=tmp_path)
    b = load_clear_table(city, 2.0, 0.5, 2, cache_dir=tmp_path)
    assert memory_cache_bytes() == 2 * nbytes
    assert load_clear_table(city, 1.0, 0.5, 2, cache_dir=tmp_path) is a  # a is now the newest
    c = load_clear_table(city, 3.0, 0.5, 2, cache_dir=tmp_path)  # evicts b, the least recent
    assert memory_cache_bytes() == 2 * nbytes
    assert load_clear_table(city, 1.0, 0.5, 2, cache_dir=tmp_path) is a
    assert load_clear_table(city, 3.0, 0.5, 2, cache_dir=tmp_path) is c
    b_again = load_clear_table(city, 2.0, 0.5, 2, cache_dir=tmp_path)
    assert b_again is not b and np.array_equal(b_again, b)
    set_cache_limits(memory_bytes=nbytes - 1)  # smaller than one table: none is kept
    assert memory_cache_bytes() == 0
    assert load_clear_table(city, 1.0, 0.5, 2, cache_dir=tmp_path) is not a
    assert memory_cache_bytes() == 0


def test_occluders_kept_in_memory_are_bounded(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(visibility, "_OCCLUDERS", visibility.OrderedDict())
    monkeypatch.setattr(visibility, "_MAX_OCCLUDERS", 2)
    cities = [
        build_city(make_config("fig6", city={"height_min_m": h, "height_max_m": h})) for h in (10, 20, 30)
    ]
    first = visibility.Occluders.from_city(cities[0])
    assert visibility.Occluders.from_city(cities[0]) is first
    visibility.Occluders.from_city(cities[1])
    visibility.Occluders.from_city(cities[2])
    assert list(visibility._OCCLUDERS) == [cities[1].fingerprint, cities[2].fingerprint]


@pytest.mark.parametrize(
    ("field", "value"), [("memory_bytes", -1), ("disk_bytes", 1.5), ("disk_bytes", True)]
)
def test_cache_limits_are_validated(field: str, value: object) -> None:
    with pytest.raises(ValueError, match=rf"{field}={value!r} is out of range: allowed is an int >= 0"):
        set_cache_limits(**{field: value})


def test_the_cache_folder_is_bounded_oldest_first_and_only_our_files_go(
    city: City, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    heights = (1.0, 2.0, 3.0, 4.0)
    paths = [table_cache_path(tmp_path, city.fingerprint, h, 0.5, 2) for h in heights]
    for h in heights:
        _load(city, tmp_path, (h, 0.5, 2))
    for age, path in enumerate(reversed(paths)):  # paths[0] oldest ... paths[3] newest
        os.utime(path, (1_000_000 - 1000 * age, 1_000_000 - 1000 * age))
    foreign = {
        "notes.txt": b"x" * 100_000,
        "visibility_not_ours.npz": b"y" * 100_000,
        "visibility_0123456789abcdef01234567.npz.tmp": b"z",
    }
    for name, data in foreign.items():
        (tmp_path / name).write_bytes(data)
        os.utime(tmp_path / name, (1, 1))
    lookalike_dir = tmp_path / "visibility_ffffffffffffffffffffffff.npz"
    lookalike_dir.mkdir()
    sizes = [p.stat().st_size for p in paths]
    # Reading paths[0] makes it the most recently used: paths[1] is now the oldest.
    _load_without_building(city, tmp_path, monkeypatch, (1.0, 0.5, 2))
    new = table_cache_path(tmp_path, city.fingerprint, 5.0, 0.5, 2)
    # Room for the new entry, paths[0] and paths[3] (newest), not for paths[1] or paths[2].
    set_cache_limits(disk_bytes=sizes[0] + sizes[3] + max(sizes) + 50)
    _load(city, tmp_path, (5.0, 0.5, 2))
    kept = {p.name for p in tmp_path.iterdir()}
    assert kept == {paths[0].name, paths[3].name, new.name, lookalike_dir.name, *foreign}
    for name, data in foreign.items():
        assert (tmp_path / name).read_bytes() == data
    # A bound below the newest entry's own size keeps that entry alone.
    set_cache_limits(disk_bytes=0)
    _load(city, tmp_path, (6.0, 0.5, 2))
    newest = table_cache_path(tmp_path, city.fingerprint, 6.0, 0.5, 2)
    assert {p.name for p in tmp_path.iterdir()} == {newest.name, lookalike_dir.name, *foreign}


@pytest.mark.parametrize("kind", ["world-writable", "group-writable", "another user's"])
def test_a_cache_folder_others_can_write_is_neither_read_nor_written(
    kind: str, city: City, reference: np.ndarray, tmp_path: Path
) -> None:
    """A correctly keyed and checksummed table that someone else could have put there (all
    False here: every target hidden) is never used, and the folder is left as it is."""
    shared = tmp_path / "shared"
    shared.mkdir()
    path = table_cache_path(shared, city.fingerprint, *ARGS)
    key = visibility._table_key(city.fingerprint, *ARGS, SHAPE)
    table_cache.write_entry(path, np.zeros(SHAPE, dtype=bool), key)
    if kind == "another user's":
        if not hasattr(os, "geteuid") or os.geteuid() != 0:
            pytest.skip("chown needs root")
        os.chown(shared, 65534, 65534)
        os.chown(path, 65534, 65534)
        reason = "it belongs to another user"
    else:
        shared.chmod(0o777 if kind == "world-writable" else 0o770)
        reason = "others can write to it"
    assert table_cache.read_entry(path, key, SHAPE) is not None  # the planted entry is valid
    before = {p.name: p.read_bytes() for p in shared.iterdir()}
    with pytest.warns(
        RuntimeWarning, match=rf"not using {shared} for line-of-sight tables: {reason}"
    ) as caught:
        assert np.array_equal(_load(city, shared), reference)
        assert np.array_equal(_load(city, shared, (100.0, 0.5, 2)), build_clear_table(city, 100.0, 0.5, 2))
    assert len(caught) == 1 and "kept in memory only" in str(caught[0].message)
    assert {p.name: p.read_bytes() for p in shared.iterdir()} == before


def test_a_new_cache_folder_is_made_private(city: City, tmp_path: Path) -> None:
    folder = tmp_path / "new" / "tables"
    _load(city, folder)
    assert stat.S_IMODE(folder.stat().st_mode) == 0o700
    clear_memory_cache()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        _load(city, folder)  # read back without a warning
