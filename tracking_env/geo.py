"""Geographic coordinates to the local North-East frame, and the area a geographic map is cut to.

Maps in WGS84 longitude/latitude (an RFC 7946 GeoJSON file, an OpenStreetMap extract) are
projected onto the plane tangent to the WGS84 ellipsoid at the centre of the chosen area: a
point (lat, lon) on the ellipsoid goes to Earth-centred Earth-fixed coordinates and then to the
east and north axes of the tangent plane at the centre (the exact East-North-Up transform;
the up component, a few centimetres at a few hundred metres, is dropped). North and east are
metres with the origin at the area's centre, as everywhere in the simulation.

Error bound. The tangent plane is an orthographic view of the surface from above its centre:
distances along a circle round the centre are exact, and radial ones shrink by cos(rho / R) at a
surface distance rho from the centre, R the local radius of curvature. For two points within
rho of the centre, the plane distance differs from the distance on the ellipsoid by a relative
error of at most ``(rho / R)² / 2`` (:func:`projection_error_bound`, with R = 6,335 km, the
smallest radius of curvature of the ellipsoid): 1.2e-8 at 1 km, 1.2e-6 at 10 km, 5e-4 at
200 km, 1.0e-3 at 284 km (the corner of the largest grid the config allows). The tests check the bound
against Vincenty's geodesic distances and the area's distances against the haversine formula
on the sphere of the area's own radius of curvature.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

#: WGS84 semi-major axis (m) and flattening.
WGS84_A_M = 6_378_137.0
WGS84_F = 1.0 / 298.257223563
#: First eccentricity squared of the WGS84 ellipsoid.
WGS84_E2 = WGS84_F * (2.0 - WGS84_F)
#: The smallest radius of curvature of the ellipsoid (m): the meridian's, at the equator.
MIN_RADIUS_OF_CURVATURE_M = WGS84_A_M * (1.0 - WGS84_E2)


def projection_error_bound(radius_m: float) -> float:
    """Largest relative error of a distance between two points within ``radius_m`` (m) of the
    centre of a :class:`LocalFrame` (see the module docstring)."""
    return 0.5 * (radius_m / MIN_RADIUS_OF_CURVATURE_M) ** 2


def check_lat_lon(lat_deg: np.ndarray, lon_deg: np.ndarray) -> np.ndarray:
    """(M,) bool: which points lie in WGS84's range, latitude in [-90, 90] and longitude in
    [-180, 180] degrees (NaN is out of range)."""
    lat, lon = np.asarray(lat_deg, dtype=float), np.asarray(lon_deg, dtype=float)
    return (np.abs(lat) <= 90.0) & (np.abs(lon) <= 180.0)


def _ecef(lat_deg: np.ndarray, lon_deg: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Earth-centred Earth-fixed (x, y, z) metres of points on the ellipsoid (height 0)."""
    lat, lon = np.radians(lat_deg), np.radians(lon_deg)
    sin_lat, cos_lat = np.sin(lat), np.cos(lat)
    prime_vertical = WGS84_A_M / np.sqrt(1.0 - WGS84_E2 * sin_lat * sin_lat)
    return (
        prime_vertical * cos_lat * np.cos(lon),
        prime_vertical * cos_lat * np.sin(lon),
        prime_vertical * (1.0 - WGS84_E2) * sin_lat,
    )


@dataclass(frozen=True)
class LocalFrame:
    """The plane tangent to the WGS84 ellipsoid at (``lat0_deg``, ``lon0_deg``), its origin.

    Raises:
        ValueError: a centre outside WGS84's range, or at a pole (east is undefined there).
    """

    lat0_deg: float
    lon0_deg: float

    def __post_init__(self) -> None:
        if not (abs(self.lat0_deg) < 90.0 and abs(self.lon0_deg) <= 180.0):
            raise ValueError(
                f"centre (lat {self.lat0_deg}, lon {self.lon0_deg}) must have latitude in (-90, 90) and "
                "longitude in [-180, 180] degrees"
            )

    def to_north_east(self, lat_deg: np.ndarray, lon_deg: np.ndarray) -> np.ndarray:
        """(M, 2) (north, east) metres of (M,) points given in degrees."""
        x, y, z = _ecef(np.asarray(lat_deg, dtype=float), np.asarray(lon_deg, dtype=float))
        x0, y0, z0 = _ecef(np.float64(self.lat0_deg), np.float64(self.lon0_deg))
        dx, dy, dz = x - x0, y - y0, z - z0
        lat0, lon0 = math.radians(self.lat0_deg), math.radians(self.lon0_deg)
        east = -math.sin(lon0) * dx + math.cos(lon0) * dy
        north = (
            -math.sin(lat0) * math.cos(lon0) * dx - math.sin(lat0) * math.sin(lon0) * dy + math.cos(lat0) * dz
        )
        return np.stack([np.atleast_1d(north), np.atleast_1d(east)], axis=-1)

    def metres_per_degree(self) -> tuple[float, float]:
        """(north metres per degree of latitude, east metres per degree of longitude) at the
        centre: the radii of curvature of the meridian and of the parallel, times pi / 180."""
        lat = math.radians(self.lat0_deg)
        w = 1.0 - WGS84_E2 * math.sin(lat) ** 2
        meridian = WGS84_A_M * (1.0 - WGS84_E2) / w**1.5
        parallel = WGS84_A_M / math.sqrt(w) * math.cos(lat)
        return meridian * math.pi / 180.0, parallel * math.pi / 180.0

    def degree_box(self, half_north_m: float, half_east_m: float) -> tuple[float, float, float, float]:
        """(south, west, north, east) degrees of a box round the centre that holds every point of
        the local rectangle north in [-half_north_m, half_north_m], east in [-half_east_m,
        half_east_m], with a margin (10 % plus 1 m) for the curvature of parallels: the box a
        reader keeps features in before projecting them."""
        per_north, per_east = self.metres_per_degree()
        dn = (1.1 * half_north_m + 1.0) / per_north
        de = (1.1 * half_east_m + 1.0) / max(per_east, 1e-9)
        return (self.lat0_deg - dn, self.lon0_deg - de, self.lat0_deg + dn, self.lon0_deg + de)


@dataclass(frozen=True)
class GeoArea:
    """The part of a geographic map the simulation keeps: a frame and a rectangle in it.

    Attributes:
        frame: the local frame, centred on the area.
        half_north_m, half_east_m: the rectangle's half sides (m), already cut to the grid.
        description: how the area was chosen, for messages ("centre (lat, lon), 245 x 245 m").
    """

    frame: LocalFrame
    half_north_m: float
    half_east_m: float
    description: str

    def degree_box(self) -> tuple[float, float, float, float]:
        """(south, west, north, east) degrees holding the whole area (see :meth:`LocalFrame.degree_box`)."""
        return self.frame.degree_box(self.half_north_m, self.half_east_m)


def make_area(
    centre_deg: tuple[tuple[float, float], ...],
    bbox_deg: tuple[tuple[float, float, float, float], ...],
    size_m: tuple[float, float],
    grid_half_extent_m: tuple[float, float],
    data_box_deg: tuple[float, float, float, float] | None,
) -> GeoArea:
    """The area of a geographic map, cut to the grid.

    Args:
        centre_deg: ``((lat, lon),)`` or empty.
        bbox_deg: ``((south, west, north, east),)`` or empty (at most one of the two is given).
        size_m: (north, east) side (m) of the area round ``centre_deg``; 0 takes the grid's side.
        grid_half_extent_m: (north, east) half sides of the grid (m).
        data_box_deg: (south, west, north, east) of the map's data, used when neither a centre
            nor a box is given (the area is then centred on the data).

    Raises:
        ValueError: no centre, box or data to centre on.
    """
    hn_grid, he_grid = grid_half_extent_m
    if bbox_deg:
        south, west, north, east = bbox_deg[0]
        frame = LocalFrame((south + north) / 2.0, (west + east) / 2.0)
        corners = frame.to_north_east(
            np.array([south, north, south, north]), np.array([west, west, east, east])
        )
        half_north = float(np.abs(corners[:, 0]).min())
        half_east = float(np.abs(corners[:, 1]).min())
        what = f"box (south {south}, west {west}, north {north}, east {east})"
    else:
        if centre_deg:
            lat, lon = centre_deg[0]
            what = f"centre (lat {lat}, lon {lon})"
        elif data_box_deg is not None:
            south, west, north, east = data_box_deg
            lat, lon = (south + north) / 2.0, (west + east) / 2.0
            what = f"centre (lat {lat:.7f}, lon {lon:.7f}) of the map's data"
        else:
            raise ValueError("no area: give city.geo.centre_deg or city.geo.bbox_deg")
        frame = LocalFrame(lat, lon)
        half_north = size_m[0] / 2.0 if size_m[0] > 0 else hn_grid
        half_east = size_m[1] / 2.0 if size_m[1] > 0 else he_grid
    half_north, half_east = min(half_north, hn_grid), min(half_east, he_grid)
    return GeoArea(frame, half_north, half_east, f"{what}, {2 * half_north:g} m x {2 * half_east:g} m")
