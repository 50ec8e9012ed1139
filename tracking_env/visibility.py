"""Line of sight between a camera and ground points among building prisms, and its tables.

A building is a prism: its footprint polygon (north, east metres; any simple polygon, convex
or not, with or without holes) extruded from the ground to ``height_m``. The line of sight
from a camera to a target point is the closed 3D segment between them.

Touching rule: the segment is blocked iff it passes through the *interior* of a prism, i.e.
some part of it of positive length lies strictly inside a footprint and strictly below that
footprint's roof. A segment that only touches a wall, runs along a wall, passes through a
corner or grazes a roof edge is clear. Points within :data:`BOUNDARY_TOL_M` of a footprint
edge count as on the wall. An endpoint strictly inside a footprint below its roof is blocked
(a target inside a building is never seen).

Method (exact up to floating point): along the segment the height z(t) is linear in the
parameter t in [0, 1], so for each building the parameters with z(t) < height form one
interval. On it, the horizontal projection crosses the footprint boundary only at the
intersections with footprint edges; between consecutive crossings it is wholly inside or
wholly outside the footprint, which one midpoint test decides. Buildings whose bounding box
misses the part of the segment below their roof are skipped. The kernels run in numba over
flat arrays built once per city (:class:`Occluders`).

:class:`VisibilityTable` precomputes, for one camera height, whether each target cell centre
in a square window around each sensor cell centre is in sight. Tables are built once per map,
kept in a bounded memory cache, and stored on disk (verified ``.npz`` files under
``$TRACKING_ENV_CACHE_DIR``, default ``~/.cache/tracking_env``, bounded in size) unless disk
caching is switched off; see :func:`load_clear_table` and :mod:`tracking_env.table_cache`.
"""

from __future__ import annotations

import functools
import json
import math
import os
import stat
import warnings
from collections import OrderedDict
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tracking_env._jit import jit
from tracking_env.city import Building, City
from tracking_env.grid import Grid
from tracking_env.table_cache import (
    ForeignEntryError,
    MemoryCache,
    entry_name,
    evict,
    read_entry,
    write_entry,
)

#: Distance (m) from a footprint edge within which a point counts as on the wall.
BOUNDARY_TOL_M = 1e-9
#: Below this sine of the angle between a segment and an edge they are treated as parallel.
_PARALLEL_SINE = 1e-12
#: Environment variable naming the directory of the on-disk table cache.
CACHE_DIR_ENV = "TRACKING_ENV_CACHE_DIR"
#: Version of the on-disk table format; part of every cache key.
_TABLE_FORMAT = 2
#: Most maps whose :class:`Occluders` are kept in memory (least recently used dropped first).
_MAX_OCCLUDERS = 64


@dataclass(frozen=True, eq=False)
class Occluders:
    """Building prisms as flat arrays for the numba kernels.

    Attributes:
        edges: (E, 4) float64 footprint edges ``(north0, east0, north1, east1)`` in metres,
            every ring (exterior and holes) of every building, grouped by building.
        edge_offsets: (B + 1,) int64; the edges of building b are rows
            ``edge_offsets[b]:edge_offsets[b + 1]`` (the edge-to-building index).
        heights: (B,) float64 roof heights (m).
        bboxes: (B, 4) float64 footprint bounds ``(north_min, east_min, north_max, east_max)`` (m).
    """

    edges: np.ndarray
    edge_offsets: np.ndarray
    heights: np.ndarray
    bboxes: np.ndarray

    @classmethod
    def from_buildings(cls, buildings: Sequence[Building]) -> Occluders:
        """Flatten the footprints and heights of ``buildings``; zero-length edges are dropped."""
        edge_blocks = [_footprint_edges(b) for b in buildings]
        counts = [len(block) for block in edge_blocks]
        edges = np.concatenate(edge_blocks) if edge_blocks else np.zeros((0, 4))
        offsets = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
        heights = np.array([b.height_m for b in buildings], dtype=np.float64)
        bboxes = np.array([b.footprint.bounds for b in buildings], dtype=np.float64).reshape(-1, 4)
        return cls(np.ascontiguousarray(edges, dtype=np.float64), offsets, heights, bboxes)

    @classmethod
    def from_city(cls, city: City) -> Occluders:
        """The occluders of ``city``, built once per map fingerprint."""
        occ = _OCCLUDERS.pop(city.fingerprint, None) or cls.from_buildings(city.buildings)
        _OCCLUDERS[city.fingerprint] = occ
        while len(_OCCLUDERS) > _MAX_OCCLUDERS:
            _OCCLUDERS.popitem(last=False)
        return occ

    @functools.cached_property
    def max_edges(self) -> int:
        """Most edges of any one building."""
        return int(np.diff(self.edge_offsets).max(initial=0))


_OCCLUDERS: OrderedDict[str, Occluders] = OrderedDict()


def _footprint_edges(building: Building) -> np.ndarray:
    """(k, 4) edges of every ring of one footprint, without zero-length edges."""
    rings = [building.footprint.exterior, *building.footprint.interiors]
    blocks = []
    for ring in rings:
        xy = np.asarray(ring.coords, dtype=np.float64)[:, :2]
        block = np.hstack([xy[:-1], xy[1:]])
        blocks.append(block[np.any(block[:, :2] != block[:, 2:], axis=1)])
    return np.concatenate(blocks)


def line_of_sight(city: City | Occluders, sensor: np.ndarray, targets: np.ndarray) -> np.ndarray:
    """Whether each target is in sight of the sensor.

    Args:
        city: the map (or its :class:`Occluders`).
        sensor: (3,) camera position ``(north m, east m, height m)``.
        targets: (M, 3) target points ``(north m, east m, height m)``.

    Returns:
        (M,) bool, True where the segment sensor -> target is clear (see the touching rule in
        the module docstring).
    """
    occ = city if isinstance(city, Occluders) else Occluders.from_city(city)
    sensor = np.ascontiguousarray(sensor, dtype=np.float64).reshape(3)
    targets = np.ascontiguousarray(targets, dtype=np.float64).reshape(-1, 3)
    return _clear_many(sensor, targets, occ.edges, occ.edge_offsets, occ.heights, occ.bboxes, occ.max_edges)


@jit
def _strictly_inside(pn: float, pe: float, edges: np.ndarray, lo: int, hi: int) -> bool:
    """Point strictly inside the polygon with edges ``lo:hi`` (even-odd rule; on an edge: False)."""
    inside = False
    for k in range(lo, hi):
        an, ae, bn, be = edges[k, 0], edges[k, 1], edges[k, 2], edges[k, 3]
        en = bn - an
        ee = be - ae
        length2 = en * en + ee * ee
        cross = en * (pe - ae) - ee * (pn - an)
        if cross * cross <= BOUNDARY_TOL_M * BOUNDARY_TOL_M * length2:
            along = (pn - an) * en + (pe - ae) * ee
            slack = BOUNDARY_TOL_M * math.sqrt(length2)
            if -slack <= along <= length2 + slack:
                return False
        if (an > pn) != (bn > pn) and pe < ae + (pn - an) * ee / en:
            inside = not inside
    return inside


@jit
def _sort_prefix(values: np.ndarray, count: int) -> None:
    """Sort ``values[:count]`` in place (insertion sort; the counts are small)."""
    for i in range(1, count):
        v = values[i]
        j = i - 1
        while j >= 0 and values[j] > v:
            values[j + 1] = values[j]
            j -= 1
        values[j + 1] = v


@jit
def _enters_interior(
    an: float,
    ae: float,
    dn: float,
    de: float,
    ta: float,
    tb: float,
    edges: np.ndarray,
    lo: int,
    hi: int,
    breaks: np.ndarray,
) -> bool:
    """Whether ``a + t d`` for some t in (ta, tb) lies strictly inside the polygon ``lo:hi``.

    ``breaks`` is scratch space of at least ``2 * (hi - lo) + 2`` floats.
    """
    dd = dn * dn + de * de
    if dd == 0.0:
        return _strictly_inside(an, ae, edges, lo, hi)
    count = 0
    breaks[count] = ta
    count += 1
    for k in range(lo, hi):
        qn, qe = edges[k, 0], edges[k, 1]
        en = edges[k, 2] - qn
        ee = edges[k, 3] - qe
        wn = qn - an
        we = qe - ae
        den = dn * ee - de * en
        if abs(den) > _PARALLEL_SINE * math.sqrt(dd * (en * en + ee * ee)):
            t = (wn * ee - we * en) / den
            s = (wn * de - we * dn) / den
            if ta < t < tb and -BOUNDARY_TOL_M <= s <= 1.0 + BOUNDARY_TOL_M:
                breaks[count] = t
                count += 1
        else:
            for pn, pe in ((qn, qe), (qn + en, qe + ee)):
                t = ((pn - an) * dn + (pe - ae) * de) / dd
                if ta < t < tb:
                    breaks[count] = t
                    count += 1
    breaks[count] = tb
    count += 1
    _sort_prefix(breaks, count)
    for i in range(count - 1):
        if breaks[i + 1] > breaks[i]:
            tm = 0.5 * (breaks[i] + breaks[i + 1])
            if _strictly_inside(an + tm * dn, ae + tm * de, edges, lo, hi):
                return True
    return False


@jit
def _blocked(
    n0: float,
    e0: float,
    z0: float,
    n1: float,
    e1: float,
    z1: float,
    edges: np.ndarray,
    offsets: np.ndarray,
    heights: np.ndarray,
    bboxes: np.ndarray,
    breaks: np.ndarray,
) -> bool:
    """Whether the segment (n0, e0, z0) -> (n1, e1, z1) passes through a prism's interior."""
    dn = n1 - n0
    de = e1 - e0
    dz = z1 - z0
    for b in range(heights.shape[0]):
        h = heights[b]
        if dz == 0.0:
            if z0 >= h:
                continue
            ta, tb = 0.0, 1.0
        elif dz > 0.0:
            ta, tb = 0.0, min(1.0, (h - z0) / dz)
        else:
            ta, tb = max(0.0, (h - z0) / dz), 1.0
        if tb <= ta:
            continue
        na, nb = n0 + ta * dn, n0 + tb * dn
        ea, eb = e0 + ta * de, e0 + tb * de
        if max(na, nb) <= bboxes[b, 0] or min(na, nb) >= bboxes[b, 2]:
            continue
        if max(ea, eb) <= bboxes[b, 1] or min(ea, eb) >= bboxes[b, 3]:
            continue
        if _enters_interior(n0, e0, dn, de, ta, tb, edges, offsets[b], offsets[b + 1], breaks):
            return True
    return False


@jit
def _clear_many(
    sensor: np.ndarray,
    targets: np.ndarray,
    edges: np.ndarray,
    offsets: np.ndarray,
    heights: np.ndarray,
    bboxes: np.ndarray,
    max_edges: int,
) -> np.ndarray:
    """(M,) bool line of sight from ``sensor`` (3,) to each of ``targets`` (M, 3)."""
    breaks = np.empty(2 * max_edges + 2)
    out = np.empty(targets.shape[0], dtype=np.bool_)
    for m in range(targets.shape[0]):
        out[m] = not _blocked(
            sensor[0],
            sensor[1],
            sensor[2],
            targets[m, 0],
            targets[m, 1],
            targets[m, 2],
            edges,
            offsets,
            heights,
            bboxes,
            breaks,
        )
    return out


@jit
def _fill_window(
    out: np.ndarray,
    sensor: np.ndarray,
    r0: int,
    c0: int,
    wanted: np.ndarray,
    rows: int,
    cols: int,
    cell_m: float,
    target_z: float,
    edges: np.ndarray,
    offsets: np.ndarray,
    heights: np.ndarray,
    bboxes: np.ndarray,
    breaks: np.ndarray,
) -> None:
    """Write into ``out`` (S, S) the sight from ``sensor`` (3,) to the centres of cells
    ``(r0 + i, c0 + j)`` where ``wanted`` (S, S) is True and the cell is on the grid."""
    half_r = (rows - 1) / 2.0
    half_c = (cols - 1) / 2.0
    for i in range(out.shape[0]):
        tr = r0 + i
        if tr < 0 or tr >= rows:
            continue
        tn = (tr - half_r) * cell_m
        for j in range(out.shape[1]):
            tc = c0 + j
            if not wanted[i, j] or tc < 0 or tc >= cols:
                continue
            te = (tc - half_c) * cell_m
            blocked = _blocked(
                sensor[0], sensor[1], sensor[2], tn, te, target_z, edges, offsets, heights, bboxes, breaks
            )
            out[i, j] = not blocked


@jit
def _clear_window_direct(
    sensor: np.ndarray,
    r0: int,
    c0: int,
    wanted: np.ndarray,
    rows: int,
    cols: int,
    cell_m: float,
    target_z: float,
    edges: np.ndarray,
    offsets: np.ndarray,
    heights: np.ndarray,
    bboxes: np.ndarray,
    max_edges: int,
) -> np.ndarray:
    """(S, S) bool sight from ``sensor`` (3,) to the centres of cells ``(r0 + i, c0 + j)`` where
    ``wanted`` (S, S) is True and the cell is on the grid; False elsewhere."""
    out = np.zeros(wanted.shape, dtype=np.bool_)
    breaks = np.empty(2 * max_edges + 2)
    _fill_window(
        out, sensor, r0, c0, wanted, rows, cols, cell_m, target_z, edges, offsets, heights, bboxes, breaks
    )
    return out


@jit
def _clear_table(
    edges: np.ndarray,
    offsets: np.ndarray,
    heights: np.ndarray,
    bboxes: np.ndarray,
    max_edges: int,
    rows: int,
    cols: int,
    cell_m: float,
    radius: int,
    sensor_z: float,
    target_z: float,
) -> np.ndarray:
    """(rows, cols, 2R+1, 2R+1) bool: sight from each cell centre to each window cell centre."""
    size = 2 * radius + 1
    out = np.zeros((rows, cols, size, size), dtype=np.bool_)
    everywhere = np.ones((size, size), dtype=np.bool_)
    breaks = np.empty(2 * max_edges + 2)
    sensor = np.empty(3)
    sensor[2] = sensor_z
    for r in range(rows):
        sensor[0] = (r - (rows - 1) / 2.0) * cell_m
        for c in range(cols):
            sensor[1] = (c - (cols - 1) / 2.0) * cell_m
            _fill_window(
                out[r, c],
                sensor,
                r - radius,
                c - radius,
                everywhere,
                rows,
                cols,
                cell_m,
                target_z,
                edges,
                offsets,
                heights,
                bboxes,
                breaks,
            )
    return out


def window_radius_cells(reach_m: float, cell_size_m: float) -> int:
    """Half side R (cells) of the square window that holds a footprint reaching ``reach_m`` (m)."""
    return math.ceil(reach_m / cell_size_m)


def build_clear_table(
    city: City, sensor_height_m: float, target_height_m: float, radius_cells: int
) -> np.ndarray:
    """Compute a table afresh (no cache): see :class:`VisibilityTable` for the layout."""
    occ = Occluders.from_city(city)
    grid = city.grid
    return _clear_table(
        occ.edges,
        occ.edge_offsets,
        occ.heights,
        occ.bboxes,
        occ.max_edges,
        grid.rows,
        grid.cols,
        float(grid.cell_size_m),
        int(radius_cells),
        float(sensor_height_m),
        float(target_height_m),
    )


#: Default bound (bytes) of the tables kept in memory: about 30 maps of the paper's size.
DEFAULT_MEMORY_CACHE_BYTES = 32 * 2**20
#: Default bound (bytes) of the table files in a cache folder: about 1,500 maps of the paper's size.
DEFAULT_DISK_CACHE_BYTES = 64 * 2**20

_TABLES = MemoryCache(DEFAULT_MEMORY_CACHE_BYTES)
_DISK_LIMIT = {"disk_bytes": DEFAULT_DISK_CACHE_BYTES}
#: Cache folders found unwritable in this process (warned about once, then not written).
_UNWRITABLE_DIRS: set[Path] = set()
#: Cache folders others could write to, warned about once each (see :func:`_trusted_cache_dir`).
_UNTRUSTED_DIRS: set[Path] = set()


def clear_memory_cache() -> None:
    """Forget the tables kept in memory (the disk cache is untouched)."""
    _TABLES.clear()


def memory_cache_bytes() -> int:
    """Bytes of the tables kept in memory (at most the ``memory_bytes`` limit)."""
    return _TABLES.nbytes


def set_cache_limits(*, memory_bytes: int | None = None, disk_bytes: int | None = None) -> None:
    """Bound the table caches of this process; None leaves a bound as it is.

    Args:
        memory_bytes: most bytes of tables kept in memory, least recently used dropped first
            (default :data:`DEFAULT_MEMORY_CACHE_BYTES`; 0 keeps none).
        disk_bytes: most bytes of ``visibility_*.npz`` files in a cache folder, least recently
            used deleted first after each write (default :data:`DEFAULT_DISK_CACHE_BYTES`).

    Raises:
        ValueError: a bound that is not an int >= 0.
    """
    for name, value in (("memory_bytes", memory_bytes), ("disk_bytes", disk_bytes)):
        if value is not None and (isinstance(value, bool) or not isinstance(value, int) or value < 0):
            raise ValueError(f"{name}={value!r} is out of range: allowed is an int >= 0 (bytes)")
    if memory_bytes is not None:
        _TABLES.set_max_bytes(memory_bytes)
    if disk_bytes is not None:
        _DISK_LIMIT["disk_bytes"] = disk_bytes


def default_cache_dir() -> Path:
    """``$TRACKING_ENV_CACHE_DIR`` if set, else ``~/.cache/tracking_env``."""
    env = os.environ.get(CACHE_DIR_ENV)
    return Path(env) if env else Path.home() / ".cache" / "tracking_env"


def _table_key(
    fingerprint: str,
    sensor_height_m: float,
    target_height_m: float,
    radius_cells: int,
    shape: tuple[int, ...],
) -> str:
    """What a stored table is for, as the JSON text kept in its file."""
    return json.dumps(
        {
            "format": _TABLE_FORMAT,
            "fingerprint": fingerprint,
            "sensor_height_m": float(sensor_height_m),
            "target_height_m": float(target_height_m),
            "radius_cells": int(radius_cells),
            "shape": [int(n) for n in shape],
        },
        sort_keys=True,
    )


def table_cache_path(
    cache_dir: Path, fingerprint: str, sensor_height_m: float, target_height_m: float, radius_cells: int
) -> Path:
    """The ``.npz`` file a table is stored in: a hash of the format, the map, the heights and R."""
    key = repr(
        (_TABLE_FORMAT, fingerprint, float(sensor_height_m), float(target_height_m), int(radius_cells))
    )
    return cache_dir / entry_name(key)


def _warn_unwritable(cache_dir: Path, exc: OSError) -> None:
    """Warn once per process and folder that tables are kept in memory only."""
    if cache_dir not in _UNWRITABLE_DIRS:
        _UNWRITABLE_DIRS.add(cache_dir)
        warnings.warn(
            f"tracking_env: cannot write line-of-sight tables to {cache_dir} ({exc}); keeping them "
            f"in memory only. Set {CACHE_DIR_ENV} to a writable folder to cache them on disk.",
            RuntimeWarning,
            stacklevel=3,
        )


def _trusted_cache_dir(cache_dir: Path) -> bool:
    """Whether tables may be read from and written to ``cache_dir``: a folder that is missing
    (it is made private when first written) or that only we can write (ours, not writable by
    group or others), as the kernel cache (:mod:`tracking_env._jit`). Otherwise someone else
    could have left tables there, keyed and checksummed as ours but wrong, that would change
    the episodes: warn once per folder and keep the tables in memory."""
    try:
        info = os.stat(cache_dir)
    except OSError:
        return True  # missing (made private on the first write), or failing later with its own warning
    if not stat.S_ISDIR(info.st_mode):
        return True  # a file: writing fails with its own warning
    if hasattr(os, "geteuid") and info.st_uid != os.geteuid():
        reason = "it belongs to another user"
    elif info.st_mode & 0o022:
        reason = f"others can write to it (mode {stat.S_IMODE(info.st_mode):o})"
    else:
        return True
    if cache_dir not in _UNTRUSTED_DIRS:
        _UNTRUSTED_DIRS.add(cache_dir)
        warnings.warn(
            f"tracking_env: not using {cache_dir} for line-of-sight tables: {reason}, so a table there "
            "could be someone else's; they are kept in memory only. Use a folder only you can write "
            f"(chmod go-w {cache_dir}) or set {CACHE_DIR_ENV} to one.",
            RuntimeWarning,
            stacklevel=3,
        )
    return False


def load_clear_table(
    city: City,
    sensor_height_m: float,
    target_height_m: float,
    radius_cells: int,
    *,
    disk_cache: bool = True,
    cache_dir: Path | str | None = None,
) -> np.ndarray:
    """A table from memory, else from disk, else built (and then stored); read-only.

    A disk entry is used only if it is a regular file of plausible size whose stored key
    (format, map fingerprint, heights, R, shape) and SHA-256 match; any other file is rebuilt
    and replaced. A cache folder that others can write to, or that belongs to another user, is
    neither read nor written (one warning per folder; the tables stay in memory). Something that is not a regular file at the entry's path is left alone (the
    table stays in memory, with a warning). A folder that cannot be written keeps the tables in
    memory with one warning per process. See :mod:`tracking_env.table_cache`.

    Args:
        city: the map.
        sensor_height_m: camera height above ground (m).
        target_height_m: height of the target point (m).
        radius_cells: window half side R (cells).
        disk_cache: read and write the ``.npz`` cache; False keeps the table in memory only.
        cache_dir: cache directory; None is :func:`default_cache_dir`.

    Returns:
        (rows, cols, 2R+1, 2R+1) bool, see :class:`VisibilityTable`.
    """
    key = (city.fingerprint, float(sensor_height_m), float(target_height_m), int(radius_cells))
    table = _TABLES.get(key)
    if table is not None:
        return table
    size = 2 * int(radius_cells) + 1
    shape = (city.grid.rows, city.grid.cols, size, size)
    directory = Path(cache_dir) if cache_dir else default_cache_dir()
    path = table_cache_path(directory, *key)
    stored_key = _table_key(*key, shape)
    store = disk_cache and _trusted_cache_dir(directory)
    if store:
        try:
            table = read_entry(path, stored_key, shape)
        except ForeignEntryError:
            warnings.warn(
                f"tracking_env: {path} is not a regular file; leaving it alone and keeping this "
                "line-of-sight table in memory only",
                RuntimeWarning,
                stacklevel=2,
            )
            store = False
    if table is None:
        table = build_clear_table(city, sensor_height_m, target_height_m, radius_cells)
        if store and directory not in _UNWRITABLE_DIRS:
            try:
                write_entry(path, table, stored_key)
                evict(directory, _DISK_LIMIT["disk_bytes"], keep=path)
            except OSError as exc:
                _warn_unwritable(directory, exc)
    table.setflags(write=False)
    _TABLES.put(key, table)
    return table


@dataclass(frozen=True, eq=False)
class VisibilityTable:
    """Line of sight from every cell centre, at one camera height, to the cells around it.

    ``clear_table[r, c, i, j]`` is True when the segment from the centre of sensor cell
    ``(r, c)`` at ``sensor_height_m`` to the centre of target cell ``(r - R + i, c - R + j)``
    at ``target_height_m`` is clear; window cells outside the grid are False.

    Attributes:
        grid: the cell geometry.
        occluders: the map's prisms, for positions the table does not cover.
        sensor_height_m: camera height (m).
        target_height_m: target point height (m).
        radius_cells: window half side R (cells).
        clear_table: (rows, cols, 2R+1, 2R+1) bool, read-only.
    """

    grid: Grid
    occluders: Occluders
    sensor_height_m: float
    target_height_m: float
    radius_cells: int
    clear_table: np.ndarray

    @classmethod
    def for_city(
        cls,
        city: City,
        sensor_height_m: float,
        target_height_m: float,
        radius_cells: int,
        *,
        disk_cache: bool = True,
        cache_dir: Path | str | None = None,
    ) -> VisibilityTable:
        """The table of ``city`` (cached, see :func:`load_clear_table`)."""
        table = load_clear_table(
            city,
            sensor_height_m,
            target_height_m,
            radius_cells,
            disk_cache=disk_cache,
            cache_dir=cache_dir,
        )
        return cls(
            city.grid,
            Occluders.from_city(city),
            float(sensor_height_m),
            float(target_height_m),
            int(radius_cells),
            table,
        )

    def window(self, sensor_row: int, sensor_col: int) -> np.ndarray:
        """(2R+1, 2R+1) bool view for a sensor cell of the grid (targets rows r-R..r+R)."""
        return self.clear_table[sensor_row, sensor_col]

    def clear_window_direct(
        self, sensor_north: float, sensor_east: float, r0: int, c0: int, wanted: np.ndarray
    ) -> np.ndarray:
        """Direct line of sight from the sensor's true position to a window of target cells.

        Args:
            sensor_north, sensor_east: sensor horizontal position (m), at ``sensor_height_m``.
            r0, c0: grid indices of the window's first target cell.
            wanted: (H, W) bool, the window cells to compute.

        Returns:
            (H, W) bool: True where wanted, on the grid, and the segment to the centre of cell
            ``(r0 + i, c0 + j)`` at ``target_height_m`` is clear.
        """
        occ = self.occluders
        sensor = np.array([sensor_north, sensor_east, self.sensor_height_m], dtype=np.float64)
        return _clear_window_direct(
            sensor,
            int(r0),
            int(c0),
            np.ascontiguousarray(wanted, dtype=np.bool_),
            self.grid.rows,
            self.grid.cols,
            float(self.grid.cell_size_m),
            self.target_height_m,
            occ.edges,
            occ.edge_offsets,
            occ.heights,
            occ.bboxes,
            occ.max_edges,
        )

    def clear(
        self,
        sensor_north: float,
        sensor_east: float,
        target_rows: np.ndarray | int,
        target_cols: np.ndarray | int,
    ) -> np.ndarray:
        """Line of sight from a sensor to target cell centres.

        A sensor inside the grid looks from its cell centre: the table where the target lies
        in its window, the direct computation elsewhere. A sensor outside the grid looks from
        its true position (direct computation). Target cells outside the grid are False.

        Args:
            sensor_north, sensor_east: sensor horizontal position (m); its height is
                ``sensor_height_m``.
            target_rows, target_cols: target cell indices, broadcast together to shape S.

        Returns:
            bool array of shape S.
        """
        rows, cols = np.broadcast_arrays(
            np.asarray(target_rows, dtype=np.int64), np.asarray(target_cols, dtype=np.int64)
        )
        out = np.zeros(rows.shape, dtype=bool)
        on_grid = self.grid.inside(rows, cols)
        sr, sc = (int(v) for v in self.grid.cell_of(sensor_north, sensor_east))
        direct = on_grid
        sensor = np.array([sensor_north, sensor_east, self.sensor_height_m])
        if self.grid.inside(sr, sc):
            sensor[:2] = self.grid.centre_of(sr, sc)
            radius = self.radius_cells
            covered = on_grid & (np.abs(rows - sr) <= radius) & (np.abs(cols - sc) <= radius)
            out[covered] = self.clear_table[sr, sc, rows[covered] - sr + radius, cols[covered] - sc + radius]
            direct = on_grid & ~covered
        if direct.any():
            centres = self.grid.centre_of(rows[direct], cols[direct])
            targets = np.column_stack([centres, np.full(len(centres), self.target_height_m)])
            out[direct] = line_of_sight(self.occluders, sensor, targets)
        return out
