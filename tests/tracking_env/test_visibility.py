"""Line of sight among prisms: hand-worked geometry, an exact shapely oracle, and the tables."""

from pathlib import Path

import numpy as np
import pytest
import shapely
from hypothesis import given, settings
from hypothesis import strategies as st
from shapely.geometry import LineString, Polygon, box

from tracking_env import visibility
from tracking_env.city import Building, City, StreetNetwork, build_city, make_city
from tracking_env.config import make_config
from tracking_env.grid import Grid
from tracking_env.visibility import (
    CACHE_DIR_ENV,
    Occluders,
    VisibilityTable,
    build_clear_table,
    clear_memory_cache,
    default_cache_dir,
    line_of_sight,
    load_clear_table,
    table_cache_path,
    window_radius_cells,
)

GRID = Grid(49, 49, 5.0)
# A U open to the east (its notch spans north 10..20, east 10..30) and a square ring with a
# courtyard (north and east -50..-10 outside, -40..-20 inside).
U_SHAPE = Polygon([(0, 0), (30, 0), (30, 30), (20, 30), (20, 10), (10, 10), (10, 30), (0, 30)])
RING = Polygon(
    [(-50, -50), (-10, -50), (-10, -10), (-50, -10)],
    holes=[[(-40, -40), (-40, -20), (-20, -20), (-20, -40)]],
)
# A right triangle whose hypotenuse lies on north + east = 120.
TRIANGLE = Polygon([(60, 20), (100, 20), (60, 60)])
ODD_BUILDINGS = [
    Building(U_SHAPE, 20.0),
    Building(RING, 30.0),
    Building(box(50, -60, 70, -45), 60.0),
    Building(TRIANGLE, 25.0),
]


@pytest.fixture(scope="module")
def paper_city() -> City:
    return build_city(make_config("fig6"))


@pytest.fixture(scope="module")
def odd_city() -> City:
    streets = StreetNetwork(np.array([[-100.0, -100.0], [-100.0, 100.0]]), ((1,), (0,)))
    return make_city(GRID, ODD_BUILDINGS, streets)


def _los(city: City | Occluders, a: tuple[float, float, float], b: tuple[float, float, float]) -> bool:
    return bool(line_of_sight(city, np.array(a), np.array([b]))[0])


def _shapely_blocked(buildings: list[Building], a: np.ndarray, b: np.ndarray) -> bool:
    """Independent oracle: the part of a -> b below each roof meets the (slightly eroded) footprint.

    The erosion by 1e-7 m makes walls, corners and runs along walls count as touching.
    """
    for building in buildings:
        dz = b[2] - a[2]
        if dz == 0.0:
            ta, tb = (0.0, 1.0) if a[2] < building.height_m else (1.0, 0.0)
        elif dz > 0.0:
            ta, tb = 0.0, min(1.0, (building.height_m - a[2]) / dz)
        else:
            ta, tb = max(0.0, (building.height_m - a[2]) / dz), 1.0
        if tb <= ta:
            continue
        p, q = a[:2] + ta * (b[:2] - a[:2]), a[:2] + tb * (b[:2] - a[:2])
        part = LineString([p, q]) if np.any(p != q) else shapely.points(p)
        if part.intersects(building.footprint.buffer(-1e-7)):
            return True
    return False


def test_ugv_sees_along_its_street_but_not_across_a_block(paper_city: City) -> None:
    camera = (0.0, 0.0, 1.0)
    assert _los(paper_city, camera, (0.0, 30.0, 0.5))  # down the east-west street
    assert _los(paper_city, camera, (30.0, 0.0, 0.5))  # up the north-south street
    assert _los(paper_city, camera, (-115.0, 0.0, 0.5))
    # The diagonal to the next intersection crosses the block north 6.25..31.25, east 6.25..31.25.
    assert not _los(paper_city, camera, (37.5, 37.5, 0.5))
    assert not _los(paper_city, camera, (35.0, 35.0, 0.5))
    # From (0, 15): the line to (15, 5) is inside that block for t in (5/12, 7/8); the line to
    # (-10, 0) would need t >= 5/8 (north <= -6.25) and t <= 7/12 (east >= 6.25): clear.
    assert not _los(paper_city, (0.0, 15.0, 1.0), (15.0, 5.0, 0.5))
    assert _los(paper_city, (0.0, 15.0, 1.0), (-10.0, 0.0, 0.5))


def test_uav_sees_over_a_block_only_far_enough_behind_its_wall(paper_city: City) -> None:
    # UAV at 120 m over (20, 20); the block's far wall is north 31.25, a = 11.25 m away.
    # A target b m north is hidden iff 0.5 + 119.5 (b - a) / b < 40, i.e. b < 119.5 a / 80.
    uav = (20.0, 20.0, 120.0)
    assert not _los(paper_city, uav, (35.0, 20.0, 0.5))  # b = 15: 30.375 m at the wall
    assert _los(paper_city, uav, (40.0, 20.0, 0.5))  # b = 20: 52.78 m at the wall
    b_edge = 119.5 * 11.25 / 80.0
    assert not _los(paper_city, uav, (20.0 + b_edge - 0.01, 20.0, 0.5))
    assert _los(paper_city, uav, (20.0 + b_edge + 0.01, 20.0, 0.5))


def test_touching_walls_and_corners_is_clear(paper_city: City) -> None:
    # The block spans north and east 6.25..31.25.
    assert _los(paper_city, (6.25, 0.0, 1.0), (6.25, 40.0, 1.0))  # along the south wall
    assert _los(paper_city, (0.0, 12.5, 1.0), (12.5, 0.0, 1.0))  # through the corner (6.25, 6.25)
    assert _los(paper_city, (0.0, 18.0, 1.0), (6.25, 18.0, 1.0))  # ends on the wall
    assert not _los(paper_city, (0.0, 18.0, 1.0), (6.5, 18.0, 1.0))  # ends 0.25 m inside
    assert not _los(paper_city, (10.0, 10.0, 1.0), (0.0, 0.0, 1.0))  # starts inside
    # Vertical segments over the block: blocked only below the roof.
    assert _los(paper_city, (20.0, 20.0, 120.0), (20.0, 20.0, 41.0))
    assert _los(paper_city, (20.0, 20.0, 120.0), (20.0, 20.0, 40.0))
    assert not _los(paper_city, (20.0, 20.0, 120.0), (20.0, 20.0, 0.5))
    assert _los(paper_city, (20.0, 0.0, 120.0), (20.0, 0.0, 0.5))  # over the street


def test_non_convex_footprints_and_holes(odd_city: City) -> None:
    # U: the notch is open ground although it lies inside the bounding box.
    assert _los(odd_city, (15.0, 12.0, 1.0), (15.0, 40.0, 1.0))
    assert not _los(odd_city, (15.0, 12.0, 1.0), (15.0, -5.0, 1.0))  # through the base
    assert not _los(odd_city, (15.0, 15.0, 1.0), (-5.0, 15.0, 1.0))  # through the south arm
    assert _los(odd_city, (15.0, 15.0, 25.0), (-5.0, 15.0, 25.0))  # over its 20 m roof
    # Ring: the courtyard is open; its 30 m walls are 10 m thick.
    assert _los(odd_city, (-30.0, -30.0, 100.0), (-30.0, -30.0, 0.5))
    assert _los(odd_city, (-30.0, -30.0, 100.0), (-22.0, -38.0, 0.5))
    assert _los(odd_city, (-35.0, -35.0, 1.0), (-25.0, -25.0, 1.0))
    assert not _los(odd_city, (-30.0, -60.0, 1.0), (-30.0, 0.0, 1.0))
    assert not _los(odd_city, (-30.0, -30.0, 1.0), (-30.0, 0.0, 1.0))
    # From 100 m over the courtyard centre to 25 m east of it: 20.4 m at the outer wall, 10 m
    # east of the courtyard edge, below the 30 m roof; 5 m from the centre stays inside it.
    assert not _los(odd_city, (-30.0, -30.0, 100.0), (-30.0, -5.0, 0.5))
    assert _los(odd_city, (-30.0, -30.0, 100.0), (-30.0, -25.0, 0.5))


def test_running_along_walls_inside_the_bounding_box_is_clear(odd_city: City) -> None:
    # Both walls of the U's notch, the courtyard's walls and the triangle's hypotenuse.
    assert _los(odd_city, (10.0, 15.0, 1.0), (10.0, 40.0, 1.0))
    assert _los(odd_city, (20.0, 15.0, 1.0), (20.0, 40.0, 1.0))
    assert _los(odd_city, (-40.0, -35.0, 1.0), (-40.0, -25.0, 1.0))
    assert _los(odd_city, (-20.0, -35.0, 1.0), (-20.0, -25.0, 1.0))
    assert _los(odd_city, (-35.0, -40.0, 1.0), (-25.0, -40.0, 1.0))
    assert _los(odd_city, (-35.0, -20.0, 1.0), (-25.0, -20.0, 1.0))
    assert _los(odd_city, (110.0, 10.0, 1.0), (50.0, 70.0, 1.0))
    # Half a metre inside those walls is blocked, half a metre outside is clear.
    assert not _los(odd_city, (9.5, 15.0, 1.0), (9.5, 40.0, 1.0))
    assert _los(odd_city, (10.5, 15.0, 1.0), (10.5, 40.0, 1.0))
    assert not _los(odd_city, (109.5, 9.5, 1.0), (49.5, 69.5, 1.0))
    assert _los(odd_city, (110.5, 10.5, 1.0), (50.5, 70.5, 1.0))


quarter_metres = st.integers(-520, 520).map(lambda k: k / 4.0)
heights = st.integers(0, 480).map(lambda k: k / 4.0)
points = st.tuples(quarter_metres, quarter_metres, heights).map(np.array)


@settings(max_examples=300, deadline=None)
@given(a=points, b=points)
def test_matches_the_shapely_oracle_on_odd_footprints(a: np.ndarray, b: np.ndarray) -> None:
    occ = Occluders.from_buildings(ODD_BUILDINGS)
    assert bool(line_of_sight(occ, a, b[None])[0]) == (not _shapely_blocked(ODD_BUILDINGS, a, b))


@settings(max_examples=300, deadline=None)
@given(a=points, b=points)
def test_line_of_sight_is_symmetric(paper_city: City, a: np.ndarray, b: np.ndarray) -> None:
    assert _los(paper_city, tuple(a), tuple(b)) == _los(paper_city, tuple(b), tuple(a))


def test_paper_map_agrees_with_the_shapely_oracle_on_random_segments(paper_city: City) -> None:
    rng = np.random.default_rng(5)
    a = np.column_stack([rng.uniform(-120, 120, (400, 2)), rng.uniform(0, 130, 400)])
    b = np.column_stack([a[:, :2] + rng.uniform(-50, 50, (400, 2)), rng.uniform(0, 5, 400)])
    got = [_los(paper_city, tuple(p), tuple(q)) for p, q in zip(a, b, strict=True)]
    want = [not _shapely_blocked(list(paper_city.buildings), p, q) for p, q in zip(a, b, strict=True)]
    assert got == want
    assert 50 < sum(got) < 350  # both outcomes are well represented


def test_without_buildings_everything_is_in_sight() -> None:
    empty = make_city(GRID, [], None)
    rng = np.random.default_rng(0)
    targets = np.column_stack([rng.uniform(-200, 200, (500, 2)), rng.uniform(0, 50, 500)])
    assert line_of_sight(empty, np.array([3.0, -7.0, 1.0]), targets).all()
    table = build_clear_table(empty, 1.0, 0.5, 3)
    rows = np.arange(49)[:, None, None, None] + np.arange(-3, 4)[None, None, :, None]
    cols = np.arange(49)[None, :, None, None] + np.arange(-3, 4)[None, None, None, :]
    on_grid = (rows >= 0) & (rows < 49) & (cols >= 0) & (cols < 49)
    assert np.array_equal(table, np.broadcast_to(on_grid, table.shape))


def _direct_table(city: City, sensor_z: float, target_z: float, radius: int) -> np.ndarray:
    grid = city.grid
    size = 2 * radius + 1
    out = np.zeros((grid.rows, grid.cols, size, size), dtype=bool)
    di, dj = np.meshgrid(np.arange(size), np.arange(size), indexing="ij")
    for r in range(grid.rows):
        for c in range(grid.cols):
            tr, tc = r - radius + di, c - radius + dj
            ok = grid.inside(tr, tc)
            sensor = np.array([*grid.centre_of(r, c), sensor_z])
            targets = np.column_stack([grid.centre_of(tr[ok], tc[ok]), np.full(ok.sum(), target_z)])
            out[r, c, di[ok], dj[ok]] = line_of_sight(city, sensor, targets)
    return out


@pytest.mark.parametrize("city_name", ["paper_city", "odd_city"])
@pytest.mark.parametrize(("sensor_z", "radius"), [(120.0, 9), (1.0, 3)])
def test_table_equals_direct_computation(
    request: pytest.FixtureRequest, city_name: str, sensor_z: float, radius: int
) -> None:
    city = request.getfixturevalue(city_name)
    table = build_clear_table(city, sensor_z, 0.5, radius)
    assert table.shape == (49, 49, 2 * radius + 1, 2 * radius + 1)
    assert np.array_equal(table, _direct_table(city, sensor_z, 0.5, radius))
    assert 0.05 < table.mean() < 0.9  # both outcomes are well represented


def test_window_radius_follows_the_footprint_reach() -> None:
    cfg = make_config("fig6")
    assert window_radius_cells(cfg.uav.footprint_radius_m, cfg.grid.cell_size_m) == 9
    assert window_radius_cells(cfg.ugv.footprint_side_m / 2, cfg.grid.cell_size_m) == 3


def test_table_lookups_fall_back_to_the_direct_computation(paper_city: City, tmp_path: Path) -> None:
    table = VisibilityTable.for_city(paper_city, 120.0, 0.5, 9, cache_dir=tmp_path)
    grid = paper_city.grid
    rows, cols = np.meshgrid(np.arange(49), np.arange(49), indexing="ij")
    for north, east in [(3.2, -1.9), (-87.0, 40.1), (130.0, 20.0), (-20.0, -140.0)]:
        got = table.clear(north, east, rows, cols)
        sr, sc = grid.cell_of(north, east)
        inside = bool(grid.inside(sr, sc))
        origin = grid.centre_of(sr, sc) if inside else np.array([north, east])
        targets = np.column_stack([grid.centres().reshape(-1, 2), np.full(49 * 49, 0.5)])
        want = line_of_sight(paper_city, np.array([*origin, 120.0]), targets).reshape(49, 49)
        assert np.array_equal(got, want)
        if inside:
            padded = np.pad(got, 9)
            assert np.array_equal(table.window(int(sr), int(sc)), padded[sr : sr + 19, sc : sc + 19])
    assert not table.clear(0.0, 0.0, np.array([-1, 0, 49]), np.array([0, -1, 0])).any()
    assert table.clear(0.0, 0.0, 24, 30).shape == ()


def test_disk_cache_round_trip(paper_city: City, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    fresh = build_clear_table(paper_city, 120.0, 0.5, 9)
    clear_memory_cache()
    first = load_clear_table(paper_city, 120.0, 0.5, 9, cache_dir=tmp_path)
    path = table_cache_path(tmp_path, paper_city.fingerprint, 120.0, 0.5, 9)
    assert path.is_file() and list(tmp_path.iterdir()) == [path]
    assert not first.flags.writeable
    assert load_clear_table(paper_city, 120.0, 0.5, 9, cache_dir=tmp_path) is first  # kept in memory
    clear_memory_cache()

    def no_build(*args: object) -> np.ndarray:
        raise AssertionError("the table should come from the disk cache")

    monkeypatch.setattr(visibility, "build_clear_table", no_build)
    assert np.array_equal(load_clear_table(paper_city, 120.0, 0.5, 9, cache_dir=tmp_path), fresh)
    monkeypatch.undo()
    # A corrupt file is rebuilt and replaced; other heights and radii use other files.
    path.write_bytes(b"not a table")
    clear_memory_cache()
    assert np.array_equal(load_clear_table(paper_city, 120.0, 0.5, 9, cache_dir=tmp_path), fresh)
    assert table_cache_path(tmp_path, paper_city.fingerprint, 100.0, 0.5, 9) != path
    assert table_cache_path(tmp_path, paper_city.fingerprint, 120.0, 0.5, 8) != path


def test_disk_cache_can_be_switched_off_and_moved(
    paper_city: City, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    clear_memory_cache()
    load_clear_table(paper_city, 1.0, 0.5, 3, disk_cache=False, cache_dir=tmp_path)
    assert list(tmp_path.iterdir()) == []
    monkeypatch.setenv(CACHE_DIR_ENV, str(tmp_path / "env"))
    assert default_cache_dir() == tmp_path / "env"
    clear_memory_cache()
    load_clear_table(paper_city, 1.0, 0.5, 3)
    assert len(list((tmp_path / "env").iterdir())) == 1
