"""The city: the paper's layout by hand, the generator, GeoJSON loading and its errors."""

import json
import os
import threading
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from tracking_env import city as city_module
from tracking_env.city import EXAMPLE_GEOJSON, MapError, build_city
from tracking_env.config import make_config


def test_paper_map_matches_the_spec_layout() -> None:
    city = build_city(make_config("fig6"))
    assert len(city.buildings) == 36
    assert all(b.height_m == 40.0 for b in city.buildings)
    # Every block is 25 m square: 5 x 5 cell centres inside it, so 2401 - 36 * 25 free cells.
    assert city.n_free == 2401 - 36 * 25
    # Street centre-lines at 0, ±37.5, ±75, ±112.5 m: rows/cols of those cells are all free.
    for coord in (0.0, 37.5, 75.0, -112.5):
        r, _ = city.grid.cell_of(coord, 0.0)
        assert city.free[r].all()
    # The block centred at (18.75, 18.75) covers cells with centres 10..30 m north and east.
    r, c = city.grid.cell_of(20.0, 20.0)
    assert city.heights_m[r, c] == 40.0 and not city.free[r, c]
    assert city.streets.n_nodes == 49 and city.streets.is_connected()
    assert sorted(len(n) for n in city.streets.neighbours)[:4] == [2, 2, 2, 2]


def test_waypoint_square_lies_on_streets() -> None:
    city = build_city(make_config("fig6"))
    corners = np.array([(75.0, 75.0), (75.0, -75.0), (-75.0, -75.0), (-75.0, 75.0)])
    assert city.points_free(corners, clearance_m=6.0).all()
    assert np.allclose(city.streets.distance_to(corners), 0.0)


def test_free_space_and_segments_respect_clearance() -> None:
    city = build_city(make_config("fig6"))
    # The block spans 6.25..31.25 m: a point 0.5 m outside it is free, but not with 1 m clearance.
    assert city.points_free(np.array([[5.75, 18.0]]))[0]
    assert not city.points_free(np.array([[5.75, 18.0]]), clearance_m=1.0)[0]
    assert city.segment_free((0.0, 0.0), (0.0, 30.0), clearance_m=1.0)
    assert not city.segment_free((0.0, 18.0), (8.0, 18.0), clearance_m=1.0)


def test_density_keeps_a_seeded_subset() -> None:
    half = build_city(make_config("fig14", city={"density": 0.5, "seed": 3}))
    same = build_city(make_config("fig14", city={"density": 0.5, "seed": 3}))
    other = build_city(make_config("fig14", city={"density": 0.5, "seed": 4}))
    assert len(half.buildings) == 18
    assert half.fingerprint == same.fingerprint != other.fingerprint
    assert half.n_free == 2401 - 18 * 25


def test_generated_heights_lie_in_their_range() -> None:
    city = build_city(make_config(None, city={"height_min_m": 10.0, "height_max_m": 90.0, "seed": 7}))
    heights = np.array([b.height_m for b in city.buildings])
    assert heights.min() >= 10.0 and heights.max() <= 90.0 and heights.std() > 5.0


def test_zero_height_buildings_are_open_ground() -> None:
    city = build_city(make_config("fig13", city={"height_min_m": 0.0, "height_max_m": 0.0}))
    assert city.buildings == () and city.n_free == 2401


def test_example_geojson_loads_with_holes_and_streets() -> None:
    city = build_city(make_config(None, city={"layout": "geojson", "geojson_path": str(EXAMPLE_GEOJSON)}))
    assert len(city.buildings) == 5
    # The courtyard's hole (east/north -45..-25) is free; its ring is not.
    r, c = city.grid.cell_of(-35.0, -35.0)
    assert city.free[r, c]
    r, c = city.grid.cell_of(-55.0, -55.0)
    assert city.heights_m[r, c] == 25.0
    # GeoJSON x is east: the L tower's arm spans east 10..60 at north 10..30.
    r, c = city.grid.cell_of(20.0, 50.0)
    assert city.heights_m[r, c] == 80.0
    r, c = city.grid.cell_of(50.0, 20.0)
    assert city.heights_m[r, c] == 80.0
    r, c = city.grid.cell_of(50.0, 50.0)
    assert city.free[r, c]
    assert city.streets.is_connected() and city.streets.n_nodes == 13


def _write(tmp_path: Path, data: object) -> str:
    path = tmp_path / "map.geojson"
    path.write_text(json.dumps(data) if not isinstance(data, str) else data)
    return str(path)


def _rect(e0: float, n0: float, e1: float, n1: float, height: object) -> dict:
    ring = [[e0, n0], [e1, n0], [e1, n1], [e0, n1], [e0, n0]]
    return {
        "type": "Feature",
        "properties": {"height": height},
        "geometry": {"type": "Polygon", "coordinates": [ring]},
    }


@pytest.mark.parametrize(
    ("data", "message"),
    [
        ("{not json", "not readable JSON"),
        ({"type": "Feature"}, "must be a FeatureCollection"),
        ({"type": "FeatureCollection", "features": []}, "has no features"),
        (
            {"type": "FeatureCollection", "features": [_rect(0, 0, 10, 10, "tall")]},
            "'height'='tall' must be a number",
        ),
        ({"type": "FeatureCollection", "features": [_rect(0, 0, 10, 10, -5)]}, "must be a number >= 0"),
        (
            {"type": "FeatureCollection", "features": [_rect(100, 0, 150, 50, 10)]},
            "lies outside the grid area",
        ),
        (
            {"type": "FeatureCollection", "features": [_rect(-130, -130, 130, 130, 10)]},
            "outside the grid area",
        ),
        (
            {"type": "FeatureCollection", "features": [{"type": "Feature", "geometry": {"type": "Polygon"}}]},
            "malformed geometry",
        ),
        (
            {
                "type": "FeatureCollection",
                # A wall across the whole map cuts the free cells into two halves.
                "features": [_rect(-122.5, -5, 122.5, 5, 10)],
            },
            "disconnected",
        ),
    ],
)
def test_malformed_maps_fail_clearly(tmp_path: Path, data: object, message: str) -> None:
    cfg = make_config(None, city={"layout": "geojson", "geojson_path": _write(tmp_path, data)})
    with pytest.raises(MapError, match=message):
        build_city(cfg)


def test_a_map_covering_every_cell_is_refused(tmp_path: Path) -> None:
    data = {"type": "FeatureCollection", "features": [_rect(-122.5, -122.5, 122.5, 122.5, 10)]}
    cfg = make_config(None, city={"layout": "geojson", "geojson_path": _write(tmp_path, data)})
    with pytest.raises(MapError, match="no free cell"):
        build_city(cfg)


def test_missing_file_is_reported(tmp_path: Path) -> None:
    cfg = make_config(None, city={"layout": "geojson", "geojson_path": str(tmp_path / "none.geojson")})
    with pytest.raises(MapError, match="does not exist"):
        build_city(cfg)


def test_moves_admissible_is_the_free_cell_graph() -> None:
    city = build_city(make_config("fig6"))
    moves = city.moves_admissible()
    # Brute force over every cell and direction.
    from tracking_env.grid import DIRECTIONS

    rows, cols = city.grid.shape
    expected = np.zeros_like(moves)
    for d, (dr, dc) in enumerate(DIRECTIONS):
        for r in range(rows):
            for c in range(cols):
                rr, cc = r + dr, c + dc
                expected[d, r, c] = (
                    city.free[r, c] and 0 <= rr < rows and 0 <= cc < cols and city.free[rr, cc]
                )
    assert np.array_equal(moves, expected)


def _collection(*features: dict) -> dict:
    return {"type": "FeatureCollection", "features": list(features)}


def _geojson_config(path: str, **city: object) -> object:
    return make_config(None, city={"layout": "geojson", "geojson_path": path, **city})


@pytest.mark.parametrize(
    ("feature", "message"),
    [
        (
            _rect(0, 0, 10, 10, float("inf")),
            "feature 0: property 'height'=inf must be a number >= 0 and <= 1000.0",
        ),
        (_rect(0, 0, 10, 10, float("nan")), "feature 0: property 'height'=nan must be a number"),
        (_rect(0, 0, 10, 10, 1e6), "feature 0: property 'height'=1000000.0 must be a number"),
        (_rect(0, 0, 10, 10, True), "feature 0: property 'height'=True must be a number"),
        (
            {
                **_rect(0, 0, 10, 10, 10),
                "geometry": {
                    "type": "Polygon",
                    "coordinates": [[["0", "0"], ["10", "0"], ["10", "10"], ["0", "0"]]],
                },
            },
            "feature 0: malformed geometry (the polygon, ring 0, position 0: coordinates must be finite numbers, got ['0', '0'])",
        ),
        (
            {
                **_rect(0, 0, 10, 10, 10),
                "geometry": {"type": "Polygon", "coordinates": [[[0, 0], [10, False], [10, 10], [0, 0]]]},
            },
            "position 1: coordinates must be finite numbers, got [10, False]",
        ),
        (
            {
                **_rect(0, 0, 10, 10, 10),
                "geometry": {"type": "Polygon", "coordinates": [[[0, 0], [10**400, 0], [10, 10], [0, 0]]]},
            },
            "position 1: coordinates must be finite numbers",
        ),
        (
            {**_rect(0, 0, 10, 10, 10), "geometry": {"type": "Point", "coordinates": [0, 0]}},
            "geometry type 'Point' is not one of ['Polygon', 'MultiPolygon', 'LineString']",
        ),
        (
            {**_rect(0, 0, 10, 10, 10), "properties": [10]},
            "feature 0: properties must be an object, got list",
        ),
    ],
)
def test_bad_features_fail_naming_the_file_the_feature_and_the_problem(
    tmp_path: Path, feature: dict, message: str
) -> None:
    path = _write(tmp_path, _collection(feature))
    with pytest.raises(MapError) as err:
        build_city(_geojson_config(path))
    assert str(err.value).startswith(f"GeoJSON map {path}, ")
    assert message in str(err.value)


def test_a_binary_file_fails_naming_the_path(tmp_path: Path) -> None:
    path = tmp_path / "map.geojson"
    path.write_bytes(bytes(range(256)))
    with pytest.raises(
        MapError,
        match=rf"GeoJSON map {path} is not readable JSON: not UTF-8 text \(byte 0x80 at offset 128\)",
    ):
        build_city(_geojson_config(str(path)))


def test_a_fifo_map_is_refused_at_once_not_waited_on(tmp_path: Path) -> None:
    """A named pipe with no writer would block a plain read forever; the loader opens it without
    blocking and refuses it as not a regular file."""
    path = tmp_path / "map.geojson"
    os.mkfifo(path)
    outcome: list[BaseException] = []
    reader = threading.Thread(
        target=lambda: _catch(outcome, lambda: build_city(_geojson_config(str(path)))), daemon=True
    )
    reader.start()
    reader.join(timeout=20)
    assert not reader.is_alive(), "the loader blocked on a FIFO"
    assert len(outcome) == 1 and isinstance(outcome[0], MapError), outcome
    assert f"GeoJSON map {path} is not a regular file (a FIFO)" in str(outcome[0])


def test_a_map_file_over_the_size_cap_is_refused_unread(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    path = Path(_write(tmp_path, _collection(_rect(12.5, 12.5, 47.5, 47.5, 30.0))))
    size = path.stat().st_size
    monkeypatch.setattr(city_module, "MAX_GEOJSON_BYTES", size - 1)
    with pytest.raises(
        MapError, match=rf"GeoJSON map {path} is {size:,} bytes, more than the {size - 1:,} a GeoJSON map"
    ):
        build_city(_geojson_config(str(path)))
    monkeypatch.setattr(city_module, "MAX_GEOJSON_BYTES", size)
    assert build_city(_geojson_config(str(path))).buildings


def _catch(outcome: list[BaseException], call: Callable[[], object]) -> None:
    try:
        call()
    except BaseException as err:  # handed to the test thread to assert on
        outcome.append(err)


def test_deep_nesting_fails_as_a_map_error(tmp_path: Path) -> None:
    path = _write(
        tmp_path, '{"type": "FeatureCollection", "features": ' + "[" * 200_000 + "]" * 200_000 + "}"
    )
    with pytest.raises(MapError, match=r"is not readable JSON: it nests arrays or objects deeper than"):
        build_city(_geojson_config(path))


def _dense_square(n_per_side: int, jitter_m: float) -> list[list[float]]:
    """The ring of the square east/north 12.5..47.5 m with ``n_per_side`` vertices per side,
    each moved at most ``jitter_m`` off its side."""
    rng = np.random.default_rng(0)
    s = np.linspace(12.5, 47.5, n_per_side, endpoint=False)
    j = rng.uniform(-jitter_m, jitter_m, size=(4, n_per_side))
    ring = (
        [[x, 12.5 + d] for x, d in zip(s, j[0], strict=True)]
        + [[47.5 + d, y] for y, d in zip(s, j[1], strict=True)]
        + [[60.0 - x, 47.5 + d] for x, d in zip(s, j[2], strict=True)]
        + [[12.5 + d, 60.0 - y] for y, d in zip(s, j[3], strict=True)]
    )
    return [[float(a), float(b)] for a, b in ring] + [[float(ring[0][0]), float(ring[0][1])]]


def test_footprints_are_simplified_to_a_fraction_of_a_cell(tmp_path: Path) -> None:
    dense = {
        **_rect(0, 0, 1, 1, 30),
        "geometry": {"type": "Polygon", "coordinates": [_dense_square(1000, 0.01)]},
    }
    city = build_city(_geojson_config(_write(tmp_path, _collection(dense))))
    # 4000 vertices within 1 cm of a square's sides: 0.1 cell = 0.5 m keeps its 4 corners (5 coordinates).
    assert len(city.buildings[0].footprint.exterior.coords) == 5
    plain_path = tmp_path / "plain.geojson"
    plain_path.write_text(json.dumps(_collection(_rect(12.5, 12.5, 47.5, 47.5, 30))))
    plain = build_city(_geojson_config(str(plain_path)))
    assert np.array_equal(city.heights_m, plain.heights_m) and np.array_equal(city.free, plain.free)
    kept = build_city(_geojson_config(_write(tmp_path, _collection(dense)), simplify_cells=0.0))
    assert len(kept.buildings[0].footprint.exterior.coords) == 4001


def test_maps_over_the_vertex_limits_are_refused_naming_the_field(tmp_path: Path) -> None:
    # Two rectangles of 5 coordinates each (the closing one counts): 10 vertices.
    path = _write(tmp_path, _collection(_rect(0, 0, 10, 10, 10), _rect(-50, -50, -40, -40, 10)))
    assert len(build_city(_geojson_config(path, max_vertices=10)).buildings) == 2
    with pytest.raises(MapError, match=r"feature 1: the map has more than city.max_vertices=9 vertices"):
        build_city(_geojson_config(path, max_vertices=9))
    with pytest.raises(
        MapError, match=r"feature 1: the file holds more than city.max_file_vertices=9 vertices"
    ):
        build_city(_geojson_config(path, max_file_vertices=9))


@pytest.mark.slow
def test_a_400k_vertex_footprint_builds_a_world_in_bounded_time(tmp_path: Path) -> None:
    from tracking_env.world import World

    dense = {
        **_rect(0, 0, 1, 1, 30),
        "geometry": {"type": "Polygon", "coordinates": [_dense_square(100_000, 3.5e-5)]},
    }
    path = _write(tmp_path, _collection(dense))
    start = time.perf_counter()
    city = {"layout": "geojson", "geojson_path": path, "max_feature_vertices": 500_000}
    world = World.from_config(make_config(None, city=city))
    assert time.perf_counter() - start < 300.0
    assert len(world.city.buildings[0].footprint.exterior.coords) == 5


def _star(n_vertices: int) -> dict:
    """A footprint of ``n_vertices`` alternating between radii 30 and 33 m round (60, 60)."""
    angles = np.linspace(0, 2 * np.pi, n_vertices, endpoint=False)
    radii = np.where(np.arange(n_vertices) % 2 == 0, 30.0, 33.0)
    ring = np.c_[60 + radii * np.sin(angles), 60 + radii * np.cos(angles)].tolist()
    return {**_rect(0, 0, 1, 1, 30), "geometry": {"type": "Polygon", "coordinates": [[*ring, ring[0]]]}}


def test_a_jagged_footprint_is_counted_and_refused_before_any_polygon_work(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # Validating and simplifying this star take time quadratic in its vertices (about 5 s at
    # 100,000, 100 s at 400,000): its vertices are counted first, against
    # city.max_feature_vertices, and it is refused without either.
    from shapely.geometry.base import BaseGeometry

    def refuse(*_: object) -> None:
        raise AssertionError("the footprint was validated or simplified before its vertices were counted")

    path = _write(tmp_path, _collection(_star(20_000)))
    monkeypatch.setattr(BaseGeometry, "is_valid", property(refuse))
    monkeypatch.setattr(BaseGeometry, "simplify", refuse)
    with pytest.raises(
        MapError,
        match=r"feature 0: the footprint has 20001 vertices, more than city.max_feature_vertices=10000",
    ):
        build_city(_geojson_config(path))
    monkeypatch.undo()
    # Under the limit it is read (and refused only if what simplification keeps is too much).
    square = {
        **_rect(0, 0, 1, 1, 30),
        "geometry": {"type": "Polygon", "coordinates": [_dense_square(100, 0.01)]},
    }
    small = _write(tmp_path, _collection(square))  # 401 vertices
    assert len(build_city(_geojson_config(small, max_feature_vertices=401)).buildings) == 1
    with pytest.raises(MapError, match=r"max_feature_vertices=400"):
        build_city(_geojson_config(small, max_feature_vertices=400))


def test_the_area_is_half_open_so_every_point_in_it_has_a_cell() -> None:
    city = build_city(make_config("fig6"))
    points = np.array([(-122.5, -122.5), (122.4999, 122.4999), (122.5, 0.0), (0.0, 122.5), (-122.5001, 0.0)])
    assert city.in_area(points).tolist() == [True, True, False, False, False]
    rows, cols = city.grid.cell_of(points[:2, 0], points[:2, 1])
    assert city.grid.inside(rows, cols).all()


def test_a_street_on_the_far_edge_of_the_area_is_refused() -> None:
    # 15 x 15 cells of 5 m span ±37.5 m; 2 x 2 blocks put street centre-lines at 0 and ±37.5 m. A
    # street target detected at north 37.5 m would fall in row 15, past the grid.
    with pytest.raises(
        MapError, match=r"street node 2 \(north -37.50 m, east 37.50 m\) lies outside the grid area"
    ):
        build_city(make_config(None, grid={"rows": 15, "cols": 15}, city={"blocks_per_side": 2}))
    city = build_city(make_config(None, grid={"rows": 17, "cols": 17}, city={"blocks_per_side": 2}))
    assert city.streets.n_nodes == 9
