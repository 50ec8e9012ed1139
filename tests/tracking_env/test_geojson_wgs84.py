"""GeoJSON in RFC 7946 longitude/latitude (``city.crs="wgs84"``): projected, cut to the area, and
never read as metres in silence."""

import json
import math
from pathlib import Path

import numpy as np
import pytest

from tracking_env.city import MapError, MapWarning, build_city
from tracking_env.config import make_config

CENTRE = (60.17, 24.94)
#: Metres per degree of latitude and of longitude at CENTRE (the meridian's and the parallel's
#: radii of curvature of WGS84): a first-order placement, within 1 cm of the exact projection
#: over 150 m, and every footprint edge below lies 1 m from the nearest cell centres.
_E2 = 6.69437999014e-3
_W = 1 - _E2 * math.sin(math.radians(CENTRE[0])) ** 2
PER_NORTH = 6_378_137.0 * (1 - _E2) / _W**1.5 * math.pi / 180
PER_EAST = 6_378_137.0 / math.sqrt(_W) * math.cos(math.radians(CENTRE[0])) * math.pi / 180


def lon_lat(north: float, east: float) -> list[float]:
    return [CENTRE[1] + east / PER_EAST, CENTRE[0] + north / PER_NORTH]


def building(n0: float, n1: float, e0: float, e1: float, height: float) -> dict:
    ring = [lon_lat(n, e) for n, e in ((n0, e0), (n0, e1), (n1, e1), (n1, e0), (n0, e0))]
    return {
        "type": "Feature",
        "properties": {"height": height},
        "geometry": {"type": "Polygon", "coordinates": [ring]},
    }


def street(*points: tuple[float, float]) -> dict:
    coordinates = [lon_lat(n, e) for n, e in points]
    return {
        "type": "Feature",
        "properties": {},
        "geometry": {"type": "LineString", "coordinates": coordinates},
    }


def write(tmp_path: Path, *features: dict, **extra: object) -> str:
    path = tmp_path / "map.geojson"
    path.write_text(json.dumps({"type": "FeatureCollection", "features": list(features), **extra}))
    return str(path)


def config(path: str, crs: str = "wgs84", **geo: object):
    return make_config(None, city={"layout": "geojson", "geojson_path": path, "crs": crs, "geo": geo})


#: The two buildings of about 28 m x 33 m in central Helsinki, 20 m and 30 m high.
TWO = (building(11, 39, 11, 44, 20.0), building(-44, -11, -39, -11, 30.0))


def test_two_wgs84_buildings_cover_the_cells_worked_out_by_hand(tmp_path: Path) -> None:
    city = build_city(config(write(tmp_path, *TWO), centre_deg=[CENTRE]))
    # Centres north 15..35 x east 15..40 (5 x 6) and north -40..-15 x east -35..-15 (6 x 5).
    expected = np.zeros((49, 49))
    expected[27:32, 27:33] = 20.0
    expected[16:22, 17:22] = 30.0
    np.testing.assert_array_equal(city.heights_m, expected)
    # Without a centre, the area is centred on the data, the buildings' box (north -44..39, east
    # -39..44): the footprints move by (+2.5, -2.5) m and cover 6 x 7 and 7 x 6 centres.
    centred = build_city(config(write(tmp_path, *TWO)))
    assert (centred.heights_m == 20.0).sum() == 42 and (centred.heights_m == 30.0).sum() == 42


def test_the_same_file_read_as_metres_warns_that_it_may_be_longitude_latitude(tmp_path: Path) -> None:
    with pytest.warns(
        MapWarning, match=r"none of its 2 buildings covers a cell centre.*set city.crs='wgs84'"
    ):
        city = build_city(config(write(tmp_path, *TWO), crs="local_m"))
    assert city.free.all()


def test_coordinates_outside_wgs84_are_refused_naming_feature_and_position(tmp_path: Path) -> None:
    metres = {
        "type": "Feature",
        "properties": {"height": 10},
        "geometry": {"type": "Polygon", "coordinates": [[[0, 0], [300, 0], [300, 100], [0, 100], [0, 0]]]},
    }
    with pytest.raises(
        MapError,
        match=r"feature 1, position 1: \[300.0, 0.0\] is not a WGS84 \[longitude, latitude\].*set city.crs='local_m'",
    ):
        build_city(config(write(tmp_path, TWO[0], metres)))


def test_a_declared_crs_that_contradicts_city_crs_is_refused(tmp_path: Path) -> None:
    crs84 = {"type": "name", "properties": {"name": "urn:ogc:def:crs:OGC:1.3:CRS84"}}
    with pytest.raises(MapError, match=r"declares crs 'urn:ogc:def:crs:OGC:1.3:CRS84'.*set city.crs='wgs84'"):
        build_city(config(write(tmp_path, *TWO, crs=crs84), crs="local_m"))
    assert build_city(config(write(tmp_path, *TWO, crs=crs84), centre_deg=[CENTRE])).n_free == 2401 - 60
    finnish = {"type": "name", "properties": {"name": "EPSG:3067"}}
    with pytest.raises(MapError, match=r"declares crs 'EPSG:3067', not WGS84"):
        build_city(config(write(tmp_path, *TWO, crs=finnish)))


def test_features_are_cut_to_the_area_and_streets_projected(tmp_path: Path) -> None:
    across = building(51, 69, 101, 161, 25.0)  # east 101..161: cut at the grid's edge, 122.5
    outside = building(200, 220, 200, 220, 25.0)  # wholly outside: dropped
    road = street((0, -200), (0, 0), (0, 200))
    city = build_city(config(write(tmp_path, across, outside, road), centre_deg=[CENTRE]))
    np.testing.assert_array_equal(np.argwhere(city.heights_m == 25.0)[:, 1], np.tile(np.arange(45, 49), 3))
    nodes = np.round(city.streets.nodes, 1)
    assert nodes[:, 0].tolist() == [0.0, 0.0, 0.0]
    assert nodes[:, 1].tolist() == pytest.approx([-122.5, 0.0, 122.5], abs=0.01)
    assert city.in_area(city.streets.nodes).all()
    small = build_city(
        config(write(tmp_path, *TWO), centre_deg=[CENTRE], size_north_m=60.0, size_east_m=60.0)
    )
    # A 60 m square: the parts of the buildings within 30 m of the centre, whose edge passes
    # through the centres at +-30 m (not covered): 3 x 3 centres each.
    assert (small.heights_m == 20.0).sum() == 3 * 3 and (small.heights_m == 30.0).sum() == 3 * 3
    with pytest.raises(MapError, match=r"no feature in the area centre \(lat 61.0, lon 24.94\)"):
        build_city(config(write(tmp_path, *TWO), centre_deg=[[61.0, 24.94]]))
