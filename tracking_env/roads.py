"""The UGV's road graph (paper Section III, Eq. 9): road cells and the moves between them.

The paper's UGV "can only move along the roads": the roads are decomposed into the cells of
the grid, and each stage of its look-ahead tree goes to the centre of a neighbouring road
cell ("the connectivity of the graph determines the extension of the tree", Fig. 5). A
:class:`RoadGraph` holds which cells are roads and, for every road cell and every move of
:data:`ROAD_OFFSETS`, whether that move ends on a road cell along a clear segment.

Which cells are roads (``config.ugv.road_cells``):

- ``"streets"`` on the blocks layout: the cells whose centre lies on a street (closer than half
  the street width to a street centre-line) of the *full* layout, every lot built. Heights and
  the density subset never enter, so the height sweep (Fig. 13, where a 0 m building is open
  ground) and the density sweep (Fig. 14, where lots are left empty) change occlusion only:
  the vehicles' roads are the same at every sweep value. On a GeoJSON map: its free cells. On
  an OpenStreetMap city: the cells on its UGV highways (``City.road_cells``), of which the
  largest part connected by legal moves is kept (a vehicle elsewhere could never reach it).
- ``"free"``: every free cell of the map as built, a lot left empty or a 0 m building included.

Either way a road cell's centre keeps ``ugv.clearance_m`` from every footprint (of the full
layout for ``"streets"``) and lies outside the courtyards buildings enclose, and a move is
legal only when the straight segment between the two centres keeps that clearance too.
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import shapely

from tracking_env.city import City, MapError, blocks_city
from tracking_env.config import CityConfig, Config
from tracking_env.grid import Grid

#: The moves between cells as (d_row, d_col), indexed like the UGV's actions: stay, N, E, S, W,
#: NE, SE, SW, NW (rows grow northward, columns eastward).
ROAD_OFFSETS: np.ndarray = np.array(
    [(0, 0), (1, 0), (0, 1), (-1, 0), (0, -1), (1, 1), (-1, 1), (-1, -1), (1, -1)], dtype=np.int64
)
ROAD_OFFSETS.flags.writeable = False


@dataclass(frozen=True, eq=False)
class RoadGraph:
    """Road cells of a grid and the legal moves between them.

    Attributes:
        grid: the cell geometry.
        cells: (rows, cols) bool, True on road cells.
        moves: (rows, cols, 9) bool: move ``ROAD_OFFSETS[a]`` from cell (r, c) is legal: (r, c)
            and the cell it ends on are road cells and the segment between their centres keeps
            the clearance. ``moves[..., 0]`` (stay) equals ``cells``. Symmetric: a move is legal
            exactly when the opposite move back is.
    """

    grid: Grid
    cells: np.ndarray
    moves: np.ndarray

    @property
    def n_cells(self) -> int:
        """Number of road cells."""
        return int(self.cells.sum())

    @property
    def lengths_m(self) -> np.ndarray:
        """(9,) length (m) of each move of :data:`ROAD_OFFSETS` (0 for stay)."""
        return self.grid.cell_size_m * np.hypot(ROAD_OFFSETS[:, 0], ROAD_OFFSETS[:, 1])

    def neighbours(self, row: int, col: int, connectivity: int = 8) -> list[tuple[int, int]]:
        """The road cells one legal move from road cell (row, col), in action order (N, E, S, W,
        then with ``connectivity`` 8 NE, SE, SW, NW)."""
        n_moves = 1 + connectivity
        return [
            (row + int(dr), col + int(dc))
            for (dr, dc), legal in zip(ROAD_OFFSETS[1:n_moves], self.moves[row, col, 1:n_moves], strict=True)
            if legal
        ]

    def snap(self, north: float, east: float) -> tuple[int, int]:
        """(row, col) of the road cell whose centre is nearest to (north, east) m, among the cell
        holding the point and its eight neighbours.

        A tie (a point on a cell boundary) goes to the cell holding the point (boundaries belong
        to the cell north and east of them, as :meth:`Grid.cell_of`), then to the lowest
        (row, col).

        Raises:
            ValueError: no road cell within one cell of the point.
        """
        grid = self.grid
        r0, c0 = (int(v) for v in grid.cell_of(north, east))
        # Cell centres as Grid.centre_of computes them, as float64 scalars (so the distances
        # and their rounding below are numpy's, as before), without building arrays.
        half_rows, half_cols, cell = (grid.rows - 1) / 2.0, (grid.cols - 1) / 2.0, grid.cell_size_m
        best: tuple[float, int, int, int] | None = None
        for dr in (-1, 0, 1):
            for dc in (-1, 0, 1):
                r, c = r0 + dr, c0 + dc
                if not (0 <= r < grid.rows and 0 <= c < grid.cols and self.cells[r, c]):
                    continue
                cn, ce = np.float64((r - half_rows) * cell), np.float64((c - half_cols) * cell)
                # Squared distances rounded to 1e-9 m² so that a boundary point's ties hold.
                key = (round((north - cn) ** 2 + (east - ce) ** 2, 9), int((dr, dc) != (0, 0)), r, c)
                best = key if best is None or key < best else best
        if best is None:
            raise ValueError(
                f"no road cell within one cell ({self.grid.cell_size_m} m) of (north {north}, east {east}): "
                "a road-bound UGV (ugv.motion='road') must start on or beside a road"
            )
        return best[2], best[3]


#: Road graphs and street layouts kept in memory (each cache, least recently used dropped first):
#: a run over a scenario distribution meets a few hundred maps, each reset building the same ones.
CACHE_ENTRIES = 256
_ROAD_GRAPHS: OrderedDict[tuple, RoadGraph] = OrderedDict()
_STREET_LAYOUTS: OrderedDict[tuple, City] = OrderedDict()


def _cached(cache: OrderedDict[tuple, Any], key: tuple, build: Callable[[], Any]) -> Any:
    """``cache[key]``, built by ``build()`` on a miss; at most :data:`CACHE_ENTRIES` entries."""
    if key in cache:
        cache.move_to_end(key)
        return cache[key]
    value = build()
    cache[key] = value
    if len(cache) > CACHE_ENTRIES:
        cache.popitem(last=False)
    return value


def _full_layout(config: Config) -> CityConfig:
    """The blocks layout of ``config`` with every lot built, 1 m high: the seed then picks nothing
    (every lot kept, every height 1 m), so it is set to 0 and equal layouts share one key."""
    return config.city.replace(density=1.0, height_min_m=1.0, height_max_m=1.0, seed=0)


def street_layout_city(config: Config, city: City) -> City:
    """The map of where the target can go on ``city`` (the map as built from ``config``).

    On the blocks layout: the full layout, every lot holding a building (of 1 m: heights do
    not bound the streets), since the target keeps to the layout's streets whatever the swept
    heights or density. Otherwise ``city`` itself.
    """
    if config.city.layout == "blocks":
        full = _full_layout(config)
        return _cached(_STREET_LAYOUTS, (city.grid, full), lambda: blocks_city(city.grid, full))
    return city


def layout_city(config: Config, city: City) -> City:
    """The map whose footprints bound the roads of ``config`` on ``city`` (the map as built).

    With ``ugv.road_cells="streets"``: :func:`street_layout_city`, so that no swept height or
    density opens a road. Otherwise ``city`` itself.
    """
    if config.ugv.road_cells == "streets":
        return street_layout_city(config, city)
    return city


def road_graph(config: Config, city: City) -> RoadGraph:
    """The road graph of ``config`` on ``city``, the map as built from it (``build_city(config)``;
    on the blocks layout with ``ugv.road_cells="streets"`` the roads come from the config's
    layout alone, so every height and density of one layout shares them), built once per map and
    settings and shared.

    Raises:
        MapError: the map has no road cell.
    """
    if config.city.layout == "blocks" and config.ugv.road_cells == "streets":
        key: tuple = ("layout", city.grid, _full_layout(config), config.ugv.clearance_m)
    else:
        key = (city.fingerprint, config.city, config.ugv.road_cells, config.ugv.clearance_m)
        if city.road_cells is not None:
            key += (config.ugv.connectivity,)
    return _cached(_ROAD_GRAPHS, key, lambda: _build(config, city))


def _build(config: Config, city: City) -> RoadGraph:
    grid = city.grid
    clearance = config.ugv.clearance_m
    bounds = layout_city(config, city)
    centres = grid.centres().reshape(-1, 2)
    cells = bounds.points_free(centres, clearance) & ~bounds.in_courtyard(centres)
    if bounds is not city:
        cells &= bounds.streets.distance_to(centres) < config.city.street_width_m / 2.0
    cells = cells.reshape(grid.shape)
    own_roads = city.road_cells is not None and config.ugv.road_cells == "streets"
    if own_roads:
        cells &= city.road_cells
    if not cells.any():
        raise MapError(
            f"the map has no road cell: no cell centre keeps ugv.clearance_m={clearance} m from every "
            f"building (ugv.road_cells={config.ugv.road_cells!r})"
        )
    moves = np.zeros((*grid.shape, len(ROAD_OFFSETS)), dtype=bool)
    moves[..., 0] = cells
    rows, cols = np.nonzero(cells)
    union = bounds.footprint_union()
    for a in range(1, len(ROAD_OFFSETS)):
        dr, dc = ROAD_OFFSETS[a]
        r, c = rows + dr, cols + dc
        inside = grid.inside(r, c)
        ok = np.zeros(len(rows), dtype=bool)
        ok[inside] = cells[r[inside], c[inside]]
        if union is not None and ok.any():
            start = grid.centre_of(rows[ok], cols[ok])
            end = grid.centre_of(r[ok], c[ok])
            segments = shapely.linestrings(np.stack([start, end], axis=1))
            ok[ok] = ~(shapely.intersects(union, segments) | shapely.dwithin(union, segments, clearance))
        moves[rows, cols, a] = ok
    if own_roads and cells.any():
        cells, moves = _largest_part(cells, moves, config.ugv.connectivity)
    cells.flags.writeable = False
    moves.flags.writeable = False
    return RoadGraph(grid, cells, moves)


def _largest_part(cells: np.ndarray, moves: np.ndarray, connectivity: int) -> tuple[np.ndarray, np.ndarray]:
    """The road cells and moves of the largest part of ``cells`` connected by the legal moves of
    ``connectivity`` (4 or 8); a tie goes to the part holding the lowest (row, col)."""
    rows, cols = cells.shape
    label = -np.ones(cells.shape, dtype=np.int64)
    sizes: list[int] = []
    offsets = ROAD_OFFSETS[1 : 1 + connectivity]
    for r0, c0 in zip(*np.nonzero(cells), strict=True):
        if label[r0, c0] >= 0:
            continue
        label[r0, c0] = len(sizes)
        stack, size = [(int(r0), int(c0))], 0
        while stack:
            r, c = stack.pop()
            size += 1
            for a, (dr, dc) in enumerate(offsets, start=1):
                rr, cc = r + int(dr), c + int(dc)
                if moves[r, c, a] and label[rr, cc] < 0:
                    label[rr, cc] = len(sizes)
                    stack.append((rr, cc))
        sizes.append(size)
    keep = label == int(np.argmax(sizes))
    moves = moves & keep[..., None]
    # A move may end only on a kept cell: a legal move joins two cells of one part, so keeping the
    # sources keeps exactly the moves within the part (under ``connectivity``; a diagonal move of
    # a 4-connected vehicle to another part is never taken, and is dropped here too).
    for a in range(1, len(ROAD_OFFSETS)):
        dr, dc = ROAD_OFFSETS[a]
        r, c = np.nonzero(moves[..., a])
        inside = (r + dr >= 0) & (r + dr < rows) & (c + dc >= 0) & (c + dc < cols)
        ends_kept = np.zeros(len(r), dtype=bool)
        ends_kept[inside] = keep[r[inside] + dr, c[inside] + dc]
        moves[r[~ends_kept], c[~ends_kept], a] = False
    return keep, moves
