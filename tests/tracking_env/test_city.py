"""The city: the paper's layout by hand, the generator, GeoJSON loading and its errors."""

import json
from pathlib import Path

import numpy as np
import pytest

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
