"""The city: building prisms, free space, the street network and the free-cell graph.

A :class:`City` is built once per map from a :class:`~tracking_env.config.Config` and never
changes. Buildings are shapely polygons (North-East metres; GeoJSON ``x`` is east and ``y``
is north) extruded to a height. A cell is a building cell when its centre lies inside a
footprint; every other cell is free. Footprints of height 0 are open ground and dropped.

Sources:

- :func:`blocks_city`: a square of square blocks (the paper's 6 x 6 map with the defaults),
  with a seeded density subset and seeded heights: the procedural generator.
- :func:`geojson_city`: polygon footprints with a numeric height property; optional
  ``LineString`` features give the street centre-lines, otherwise the street network is the
  4-connected graph of free cells.
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import shapely
import shapely.errors
from shapely.geometry import LineString, MultiPolygon, Polygon, box

from tracking_env.config import CityConfig, Config, short_repr
from tracking_env.grid import DIRECTIONS, Grid


class MapError(ValueError):
    """A map is malformed or unusable (bad file, building outside the grid, no free cell…)."""


@dataclass(frozen=True)
class Building:
    """One prism: a footprint polygon (north, east metres) and its height (m)."""

    footprint: Polygon
    height_m: float


@dataclass(frozen=True)
class StreetNetwork:
    """Street centre-lines as a graph.

    ``nodes`` is (K, 2) (north, east) metres: intersections, dead ends and bends.
    ``neighbours[k]`` lists the nodes joined to node k by a straight street segment.
    """

    nodes: np.ndarray
    neighbours: tuple[tuple[int, ...], ...]

    @property
    def n_nodes(self) -> int:
        return len(self.nodes)

    def is_connected(self) -> bool:
        """True when every node can be reached from node 0."""
        if self.n_nodes == 0:
            return False
        seen = {0}
        stack = [0]
        while stack:
            for nxt in self.neighbours[stack.pop()]:
                if nxt not in seen:
                    seen.add(nxt)
                    stack.append(nxt)
        return len(seen) == self.n_nodes

    def distance_to(self, points: np.ndarray) -> np.ndarray:
        """(M,) distance (m) from each of (M, 2) points to the nearest street segment."""
        lines = shapely.multilinestrings(
            [[self.nodes[a], self.nodes[b]] for a, nbrs in enumerate(self.neighbours) for b in nbrs if a < b]
        )
        return shapely.distance(shapely.points(np.asarray(points, dtype=float)), lines)


@dataclass(frozen=True, eq=False)
class City:
    """A map on a grid: buildings, rasters of what they cover, streets, and free-space tests.

    Attributes:
        grid: the cell geometry.
        buildings: the prisms.
        heights_m: (rows, cols) building height over each cell centre (0 on free cells).
        free: (rows, cols) bool, True where a cell centre is outside every footprint.
        streets: the street network the street-following target drives on.
    """

    grid: Grid
    buildings: tuple[Building, ...]
    heights_m: np.ndarray
    free: np.ndarray
    streets: StreetNetwork
    fingerprint: str
    _obstacles: object = field(repr=False)

    @property
    def n_free(self) -> int:
        return int(self.free.sum())

    def moves_admissible(self) -> np.ndarray:
        """(8, rows, cols) bool: the compass move d from cell (r, c) stays on free cells.

        Direction order is :data:`~tracking_env.grid.DIRECTIONS`. The source cell must be free
        and the destination must be a free cell of the grid. This is the free-cell graph of the
        UGV and of the target's motion model.
        """
        rows, cols = self.grid.shape
        padded = np.zeros((rows + 2, cols + 2), dtype=bool)
        padded[1:-1, 1:-1] = self.free
        dest = np.stack([padded[1 + dr : 1 + dr + rows, 1 + dc : 1 + dc + cols] for dr, dc in DIRECTIONS])
        return dest & self.free[None]

    def points_free(self, points: np.ndarray, clearance_m: float = 0.0) -> np.ndarray:
        """(M,) bool: each of (M, 2) (north, east) points lies farther than ``clearance_m`` (m)
        from every footprint (exact distance; with 0, outside every footprint and off its walls)."""
        pts = shapely.points(np.asarray(points, dtype=float).reshape(-1, 2))
        union = self.footprint_union()
        if union is None:
            return np.ones(len(pts), dtype=bool)
        # dwithin(..., 0) can miss a touch at a vertex: intersects settles the distance-0 case.
        return ~(shapely.intersects(union, pts) | shapely.dwithin(union, pts, clearance_m))

    def segment_free(self, start: Sequence[float], end: Sequence[float], clearance_m: float = 0.0) -> bool:
        """True when every point of the segment from ``start`` to ``end`` lies farther than
        ``clearance_m`` (m) from every footprint (exact distance)."""
        union = self.footprint_union()
        segment = LineString([tuple(start), tuple(end)])
        return union is None or not (
            union.intersects(segment) or shapely.dwithin(union, segment, clearance_m)
        )

    def in_courtyard(self, points: np.ndarray) -> np.ndarray:
        """(M,) bool: each of (M, 2) (north, east) points lies in free space that buildings
        enclose (a hole of the footprints' union), which no street reaches."""
        pts = shapely.points(np.asarray(points, dtype=float).reshape(-1, 2))
        union = self.footprint_union()
        if union is None:
            return np.zeros(len(pts), dtype=bool)
        cache: dict[str, shapely.Geometry] = self._obstacles  # type: ignore[assignment]
        if "filled" not in cache:
            parts = shapely.get_parts(union)
            filled = shapely.union_all(shapely.polygons(shapely.get_exterior_ring(parts)))
            shapely.prepare(filled)
            cache["filled"] = filled
        return shapely.intersects(cache["filled"], pts) & ~shapely.intersects(union, pts)

    def footprint_union(self) -> shapely.Geometry | None:
        """The union of the footprints, prepared for fast distance tests and built once; None
        when the map has no building."""
        if not self.buildings:
            return None
        cache: dict[str, shapely.Geometry] = self._obstacles  # type: ignore[assignment]
        if "union" not in cache:
            union = shapely.union_all([b.footprint for b in self.buildings])
            shapely.prepare(union)
            cache["union"] = union
        return cache["union"]

    def in_area(self, points: np.ndarray) -> np.ndarray:
        """(M,) bool: each of (M, 2) points lies inside the half-open area the grid covers,
        north in [-h_n, h_n) and east in [-h_e, h_e): exactly the points that have a cell (a
        point on the far edge would fall in row ``rows`` or column ``cols``)."""
        pts = np.asarray(points, dtype=float).reshape(-1, 2)
        hn, he = self.grid.half_extent_m
        return (-hn <= pts[:, 0]) & (pts[:, 0] < hn) & (-he <= pts[:, 1]) & (pts[:, 1] < he)


EXAMPLE_GEOJSON: Path = Path(__file__).parent / "maps" / "example_district.geojson"
"""A small shipped district: five buildings (one L-shaped, one with a courtyard) and its streets."""


def build_city(config: Config) -> City:
    """The city a config describes (its grid and city sections)."""
    grid = Grid.from_config(config.grid)
    if config.city.layout == "geojson":
        return geojson_city(grid, config.city)
    return blocks_city(grid, config.city)


def blocks_city(grid: Grid, cfg: CityConfig) -> City:
    """A square of ``blocks_per_side``² square blocks: the procedural generator.

    Block centres are at ``(i - (n-1)/2) * pitch``; street centre-lines run between them at
    ``(k - n/2) * pitch`` for k = 0..n, and their crossings are the street network's nodes.
    ``round(density * n²)`` blocks chosen by ``seed`` hold a building, each with a height
    drawn uniformly in [height_min_m, height_max_m] from the same seed.
    """
    n = cfg.blocks_per_side
    rng = np.random.default_rng(cfg.seed)
    n_kept = round(cfg.density * n * n)
    kept = np.sort(rng.permutation(n * n)[:n_kept])
    heights = rng.uniform(cfg.height_min_m, cfg.height_max_m, size=n_kept)
    half = (cfg.block_pitch_m - cfg.street_width_m) / 2.0
    buildings = []
    for index, height in zip(kept, heights, strict=True):
        i, j = divmod(int(index), n)
        cn = (i - (n - 1) / 2.0) * cfg.block_pitch_m
        ce = (j - (n - 1) / 2.0) * cfg.block_pitch_m
        buildings.append(Building(box(cn - half, ce - half, cn + half, ce + half), float(height)))
    lines = (np.arange(n + 1) - n / 2.0) * cfg.block_pitch_m
    nodes = np.array([(a, b) for a in lines for b in lines], dtype=float)
    neighbours = []
    for k in range(len(nodes)):
        i, j = divmod(k, n + 1)
        nbrs = [
            (i + di) * (n + 1) + (j + dj)
            for di, dj in ((1, 0), (-1, 0), (0, 1), (0, -1))
            if 0 <= i + di <= n and 0 <= j + dj <= n
        ]
        neighbours.append(tuple(nbrs))
    return make_city(grid, buildings, StreetNetwork(nodes, tuple(neighbours)))


def geojson_city(grid: Grid, cfg: CityConfig) -> City:
    """Footprints (and optional street centre-lines) from the GeoJSON file ``cfg.geojson_path``.

    Polygon and MultiPolygon features are buildings, with a height (m) in the property
    ``cfg.height_property``: a finite number in [0, 1000]. LineString features are street
    centre-lines. Each footprint is simplified to ``cfg.simplify_cells`` cells (shapely's
    topology-preserving simplification: a detail finer than the grid changes nothing the
    simulation sees but costs line-of-sight time per vertex); a map that still has more than
    ``cfg.max_vertices`` vertices is refused, and so is a file of more than
    ``cfg.max_file_vertices`` (validating and simplifying cost time per vertex too).

    Raises:
        MapError: naming the file, the feature index and the problem.
    """
    path = Path(str(cfg.geojson_path))
    features = _read_features(path)
    tolerance_m = cfg.simplify_cells * grid.cell_size_m
    lo, hi, _ = _HEIGHT_RANGE
    buildings: list[Building] = []
    street_lines: list[LineString] = []
    n_vertices = n_file_vertices = 0
    for index, feature in enumerate(features):
        where = f"GeoJSON map {path}, feature {index}"
        geometry = _feature_geometry(feature, where)
        n_file_vertices += shapely.get_num_coordinates(geometry)
        if n_file_vertices > cfg.max_file_vertices:
            raise MapError(
                f"{where}: the file holds more than city.max_file_vertices={cfg.max_file_vertices} "
                f"vertices ({n_file_vertices} so far): simplify the map or raise city.max_file_vertices"
            )
        if isinstance(geometry, LineString):
            street_lines.append(geometry)
        else:
            if not geometry.is_valid or geometry.is_empty:
                raise MapError(f"{where}: the polygon is invalid ({shapely.is_valid_reason(geometry)})")
            properties = feature.get("properties")
            if properties is not None and not isinstance(properties, dict):
                raise MapError(f"{where}: properties must be an object, got {type(properties).__name__}")
            height = (properties or {}).get(cfg.height_property)
            if not _is_coordinate(height) or not lo <= height <= hi:
                raise MapError(
                    f"{where}: property {cfg.height_property!r}={short_repr(height)} must be a number >= 0 "
                    f"and <= {hi} (m)"
                )
            if tolerance_m > 0:
                geometry = geometry.simplify(tolerance_m, preserve_topology=True)
            parts = geometry.geoms if isinstance(geometry, MultiPolygon) else [geometry]
            buildings.extend(Building(part, float(height)) for part in parts)
        n_vertices += shapely.get_num_coordinates(geometry)
        if n_vertices > cfg.max_vertices:
            raise MapError(
                f"{where}: the map has more than city.max_vertices={cfg.max_vertices} vertices after "
                f"simplifying footprints to city.simplify_cells={cfg.simplify_cells} cells "
                f"({n_vertices} so far); line of sight costs time per vertex: simplify the map or "
                "raise city.max_vertices"
            )
    streets = _streets_from_lines(street_lines) if street_lines else None
    return make_city(grid, buildings, streets)


#: (lowest, highest, open) heights a map's building may have (m): those of the config's heights.
_HEIGHT_RANGE = next(f for f in dataclasses.fields(CityConfig) if f.name == "height_max_m").metadata["range"]
#: Largest |coordinate| (m) a map may hold: far beyond any grid, so a number past it is garbage.
_MAX_COORDINATE_M = 1e9
_GEOMETRY_TYPES = ("Polygon", "MultiPolygon", "LineString")


def _read_features(path: Path) -> list:
    """The ``features`` list of the GeoJSON FeatureCollection at ``path``."""
    try:
        raw = path.read_bytes()
    except FileNotFoundError as err:
        raise MapError(f"GeoJSON map {path} does not exist") from err
    except OSError as err:
        raise MapError(f"GeoJSON map {path} cannot be read: {err}") from err
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as err:
        raise MapError(
            f"GeoJSON map {path} is not readable JSON: not UTF-8 text (byte 0x{raw[err.start]:02x} at "
            f"offset {err.start}); is it a binary file?"
        ) from None
    try:
        data = json.loads(text)
    except ValueError as err:  # not JSON, or a number of more digits than Python converts
        raise MapError(f"GeoJSON map {path} is not readable JSON: {err}") from err
    except RecursionError:
        raise MapError(
            f"GeoJSON map {path} is not readable JSON: it nests arrays or objects deeper than the parser "
            f"follows ({sys.getrecursionlimit()} levels)"
        ) from None
    if not isinstance(data, dict) or data.get("type") != "FeatureCollection":
        raise MapError(f"GeoJSON map {path} must be a FeatureCollection")
    features = data.get("features")
    if not isinstance(features, list) or not features:
        raise MapError(f"GeoJSON map {path} has no features")
    return features


def _is_coordinate(value: object) -> bool:
    """A JSON number (not a bool) that is finite and of a sane size."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return False
    return abs(value) <= _MAX_COORDINATE_M  # False for NaN; an int too big for a float is refused too


def _positions(positions: object, minimum: int, what: str) -> np.ndarray:
    """(K, 2) (north, east) array of a GeoJSON list of at least ``minimum`` [x, y] (or [x, y, z])
    positions of finite numbers; raises ValueError saying which position is wrong."""
    if not isinstance(positions, list) or len(positions) < minimum:
        raise ValueError(f"{what} must be a list of at least {minimum} positions")
    # Fast path: every position a list of plain numbers, then one array holds them all.
    if all(type(p) is list for p in positions):
        types = {type(v) for p in positions for v in p}
        if types <= {int, float}:
            try:
                xy = np.array(positions, dtype=float)
            except (ValueError, OverflowError):
                xy = None
            ok = xy is not None and xy.ndim == 2 and xy.shape[1] in (2, 3)
            if ok and (np.abs(xy) <= _MAX_COORDINATE_M).all():
                return np.ascontiguousarray(xy[:, 1::-1])
    for k, position in enumerate(positions):
        if not isinstance(position, list) or len(position) not in (2, 3):
            raise ValueError(f"{what}, position {k}: expected [x, y], got {short_repr(position)}")
        if not all(_is_coordinate(value) for value in position):
            raise ValueError(
                f"{what}, position {k}: coordinates must be finite numbers, got {short_repr(position)}"
            )
    raise ValueError(f"{what}: positions of mixed lengths")


def _polygon(rings: object, what: str) -> shapely.Geometry:
    if not isinstance(rings, list) or not rings:
        raise ValueError(f"{what} must be a non-empty list of rings")
    shell, *holes = (
        shapely.linearrings(_positions(ring, 4, f"{what}, ring {r}")) for r, ring in enumerate(rings)
    )
    return shapely.polygons(shell, holes=holes or None)


def _geometry(geometry: object) -> shapely.Geometry:
    """The shapely geometry, in (north, east) metres, of a GeoJSON geometry object (x east, y
    north); raises ValueError saying what is wrong with it."""
    if not isinstance(geometry, dict) or geometry.get("type") not in _GEOMETRY_TYPES:
        kind = geometry.get("type") if isinstance(geometry, dict) else type(geometry).__name__
        raise ValueError(f"geometry type {short_repr(kind)} is not one of {list(_GEOMETRY_TYPES)}")
    coordinates = geometry.get("coordinates")
    if geometry["type"] == "LineString":
        return shapely.linestrings(_positions(coordinates, 2, "the line"))
    if geometry["type"] == "Polygon":
        return _polygon(coordinates, "the polygon")
    if not isinstance(coordinates, list) or not coordinates:
        raise ValueError("a MultiPolygon's coordinates must be a non-empty list of polygons")
    return shapely.multipolygons([_polygon(rings, f"polygon {p}") for p, rings in enumerate(coordinates)])


def _feature_geometry(feature: object, where: str) -> shapely.Geometry:
    if not isinstance(feature, dict) or feature.get("type") != "Feature" or "geometry" not in feature:
        raise MapError(f"{where}: not a GeoJSON Feature with a geometry")
    try:
        return _geometry(feature["geometry"])
    except (ValueError, shapely.errors.GEOSException) as err:
        raise MapError(f"{where}: malformed geometry ({err})") from err


def _streets_from_lines(lines: list[LineString]) -> StreetNetwork:
    index: dict[tuple[float, float], int] = {}
    edges: set[tuple[int, int]] = set()
    for line in lines:
        ids = []
        for x, y in line.coords:
            key = (round(x, 6), round(y, 6))
            ids.append(index.setdefault(key, len(index)))
        edges.update((min(a, b), max(a, b)) for a, b in itertools.pairwise(ids) if a != b)
    neighbours: list[list[int]] = [[] for _ in index]
    for a, b in sorted(edges):
        neighbours[a].append(b)
        neighbours[b].append(a)
    nodes = np.array(list(index), dtype=float)
    return StreetNetwork(nodes, tuple(tuple(n) for n in neighbours))


def _free_cell_streets(grid: Grid, free: np.ndarray) -> StreetNetwork:
    """The 4-connected graph of free cell centres, for maps with no street centre-lines."""
    ids = -np.ones(grid.shape, dtype=np.int64)
    rows, cols = np.nonzero(free)
    ids[rows, cols] = np.arange(len(rows))
    neighbours = []
    for r, c in zip(rows, cols, strict=True):
        nbrs = []
        for dr, dc in ((1, 0), (0, 1), (-1, 0), (0, -1)):
            rr, cc = r + dr, c + dc
            if 0 <= rr < grid.rows and 0 <= cc < grid.cols and ids[rr, cc] >= 0:
                nbrs.append(int(ids[rr, cc]))
        neighbours.append(tuple(nbrs))
    return StreetNetwork(grid.centre_of(rows, cols).reshape(-1, 2), tuple(neighbours))


def make_city(grid: Grid, buildings: list[Building], streets: StreetNetwork | None) -> City:
    """Validate buildings and streets on a grid and rasterize them into a :class:`City`.

    Footprints of height 0 are open ground and dropped.

    Raises:
        MapError: a building outside the grid area, no free cell, a street outside the area
            or through a building, or a disconnected street network.
    """
    buildings = [b for b in buildings if b.height_m > 0]
    hn, he = grid.half_extent_m
    area = box(-hn, -he, hn, he)
    for k, b in enumerate(buildings):
        if not area.contains(b.footprint):
            n0, e0, n1, e1 = b.footprint.bounds
            raise MapError(
                f"building {k} (north {n0:.1f}..{n1:.1f} m, east {e0:.1f}..{e1:.1f} m) lies outside "
                f"the grid area (north and east within ±{hn:.1f} m, ±{he:.1f} m)"
            )
    centres = grid.centres().reshape(-1, 2)
    heights = np.zeros(grid.n_cells)
    if buildings:
        points = shapely.points(centres)
        tree = shapely.STRtree([b.footprint for b in buildings])
        point_idx, building_idx = tree.query(points, predicate="within")
        building_heights = np.array([b.height_m for b in buildings])
        np.maximum.at(heights, point_idx, building_heights[building_idx])
        inside = np.zeros(grid.n_cells, dtype=bool)
        inside[point_idx] = True
    else:
        inside = np.zeros(grid.n_cells, dtype=bool)
    free = ~inside.reshape(grid.shape)
    if not free.any():
        raise MapError("the map has no free cell: buildings cover every cell centre")
    if streets is None:
        streets = _free_cell_streets(grid, free)
    _check_streets(streets, buildings, grid)
    digest = hashlib.sha256()
    digest.update(repr((grid.rows, grid.cols, grid.cell_size_m)).encode())
    for b in buildings:
        digest.update(np.round(shapely.get_coordinates(b.footprint), 6).tobytes() + repr(b.height_m).encode())
    digest.update(streets.nodes.tobytes() + repr(streets.neighbours).encode())
    return City(
        grid=grid,
        buildings=tuple(buildings),
        heights_m=heights.reshape(grid.shape),
        free=free,
        streets=streets,
        fingerprint=digest.hexdigest()[:16],
        _obstacles={},
    )


def _check_streets(streets: StreetNetwork, buildings: list[Building], grid: Grid) -> None:
    if streets.n_nodes == 0:
        raise MapError("the street network is empty")
    hn, he = grid.half_extent_m
    north, east = streets.nodes[:, 0], streets.nodes[:, 1]
    outside = np.flatnonzero(~((-hn <= north) & (north < hn) & (-he <= east) & (east < he)))
    if outside.size:
        k = int(outside[0])
        raise MapError(
            f"street node {k} (north {north[k]:.2f} m, east {east[k]:.2f} m) lies outside the grid area "
            f"(north in [{-hn}, {hn}), east in [{-he}, {he}) m): a target there would have no cell"
        )
    if not streets.is_connected():
        raise MapError("the street network is disconnected: every street must be reachable")
    if buildings:
        union = shapely.union_all([b.footprint for b in buildings])
        for a, nbrs in enumerate(streets.neighbours):
            for b in nbrs:
                if a < b and LineString([streets.nodes[a], streets.nodes[b]]).crosses(union):
                    raise MapError(f"street segment {a}-{b} passes through a building")
