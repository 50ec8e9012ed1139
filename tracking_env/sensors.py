"""The cameras' probability of detection, drawn detections and measurement likelihoods.

Probability of detection of a camera at horizontal position x_i for a target in cell x_T
(paper Eqs. 3-4, SPEC §3)::

    P_D(x_i, x_T) = p_max * exp(-|d|² / (2 sigma²)) * [x_T in footprint] * [line of sight clear]

with d the horizontal offset (m) from the camera to the centre of the target's cell and
``sigma² = sensor.sigma2_m2(cell_size_m)``. The UAV footprint is the disc of radius
``uav.footprint_radius_m`` around the UAV; the UGV footprint is the axis-aligned square of side
``ugv.footprint_side_m`` centred on it (both boundaries included). Targets are always taken at
their cell centres, so the world and the filter agree exactly.

Line of sight comes from a :class:`~tracking_env.visibility.VisibilityTable` per kind: from the
centre of the camera's cell at the camera height (``uav.altitude_m``, ``ugv.camera_height_m``)
to the target cell centre at ``sensor.target_height_m``; a camera outside the grid looks from
its true position (direct computation).

P_D of one camera is non-zero only inside a square window of target cells, rows
``r0 .. r0 + 2R`` and cols ``c0 .. c0 + 2R`` around the camera's cell, with
``R = ceil(reach / cell_size_m)`` (reach: the UAV footprint radius, half the UGV square side).
Functions exchange P_D as the triple ``(r0, c0, window)``; window entries off the grid are 0.
:meth:`SensorModel.pd_windows` computes the windows of a whole team in one call, as
``(corners, windows)``: (N, 2) corners and (N, S, S) windows padded to the larger side S.

Likelihoods for the belief update over target cells (the belief multiplies a full
``(rows, cols)`` likelihood):

- a miss: ``1 - P_D``, returned as a window triple by :meth:`SensorModel.miss_likelihood`;
  it is 1 outside the window, so an update multiplies only the window's slice.
- a hit reported at cell ẑ: ``P_D(x_T) * P(ẑ | x_T)``, returned by
  :meth:`SensorModel.hit_likelihood` as a full ``(rows, cols)`` map (0 outside the window).
  ``P(ẑ | x_T)`` is the exact law of the report :meth:`SensorModel.draw_detection` draws.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tracking_env._jit import jit
from tracking_env.city import City
from tracking_env.config import Config
from tracking_env.grid import Grid, add_window
from tracking_env.visibility import VisibilityTable, window_radius_cells

#: The camera kinds, in the order vehicles are named.
KINDS: tuple[str, ...] = ("uav", "ugv")

PDWindow = tuple[int, int, np.ndarray]


@dataclass(frozen=True, eq=False)
class Camera:
    """One kind of camera.

    Attributes:
        kind: ``"uav"`` or ``"ugv"``.
        height_m: camera height above ground (m).
        reach_m: footprint radius (disc) or half side (square) (m).
        disc: True for a disc footprint, False for an axis-aligned square.
        radius_cells: window half side R (cells).
        report_noise_cells: std of the reported cell around the true one (cells); 0: exact.
        table: its line-of-sight table.
    """

    kind: str
    height_m: float
    reach_m: float
    disc: bool
    radius_cells: int
    report_noise_cells: float
    table: VisibilityTable

    @property
    def size(self) -> int:
        """Window side 2R + 1 (cells)."""
        return 2 * self.radius_cells + 1

    def contains(self, d_north: float, d_east: float) -> bool:
        """Whether a horizontal offset (m) from the camera lies in its footprint."""
        if self.disc:
            return d_north * d_north + d_east * d_east <= self.reach_m * self.reach_m
        return abs(d_north) <= self.reach_m and abs(d_east) <= self.reach_m


@jit
def _pd_kernel(
    north: float,
    east: float,
    r0: int,
    c0: int,
    half_rows: float,
    half_cols: float,
    cell_m: float,
    reach_m: float,
    disc: bool,
    inv_two_sigma2: float,
    p_max: float,
    clear: np.ndarray,
    out: np.ndarray,
) -> None:
    """Write into ``out`` (S, S) P_D over target cells ``r0 + i, c0 + j``, ``clear`` (S, S) the
    line of sight. The Gaussian factors into a row's and a column's (exp(-(dn² + de²) k) =
    exp(-dn² k) exp(-de² k)): 2S exponentials per window instead of S²."""
    size = clear.shape[0]
    reach2 = reach_m * reach_m
    across = np.empty(size)
    for j in range(size):
        de = (c0 + j - half_cols) * cell_m - east
        across[j] = math.exp(-de * de * inv_two_sigma2)
    for i in range(size):
        dn = (r0 + i - half_rows) * cell_m - north
        along = p_max * math.exp(-dn * dn * inv_two_sigma2)
        for j in range(size):
            de = (c0 + j - half_cols) * cell_m - east
            inside = dn * dn + de * de <= reach2 if disc else abs(dn) <= reach_m and abs(de) <= reach_m
            out[i, j] = along * across[j] if inside and clear[i, j] else 0.0


@jit
def _pd_windows_kernel(
    positions: np.ndarray,
    kinds: np.ndarray,
    radius: np.ndarray,
    reach_m: np.ndarray,
    disc: np.ndarray,
    rows: int,
    cols: int,
    cell_m: float,
    inv_two_sigma2: float,
    p_max: float,
    uav_clear: np.ndarray,
    ugv_clear: np.ndarray,
    corners: np.ndarray,
    windows: np.ndarray,
    off_grid: np.ndarray,
) -> int:
    """P_D windows of N cameras in one call (see :meth:`SensorModel.pd_windows`).

    ``positions`` (N, 2) metres, ``kinds`` (N,) 0 for a UAV and 1 for a UGV; ``radius``,
    ``reach_m`` and ``disc`` (2,) per kind; the clear tables (rows, cols, S_k, S_k) per kind.
    Writes ``corners`` (N, 2), ``windows`` (N, S, S) (zeros on entry: a smaller window leaves
    its padding untouched) and ``off_grid`` (N,) bool. A camera off
    the grid whose window reaches the grid is flagged in ``off_grid`` and gets its window with
    every line of sight on the grid taken as clear (for the caller to compute directly).
    Returns the number of flagged cameras, or -1 (nothing written) for a kind code other than
    0 or 1.
    """
    half_rows = (rows - 1) / 2.0
    half_cols = (cols - 1) / 2.0
    for v in range(kinds.size):
        if kinds[v] != 0 and kinds[v] != 1:
            return -1
    n_off = 0
    for v in range(positions.shape[0]):
        north = positions[v, 0]
        east = positions[v, 1]
        kind = kinds[v]
        sr = math.floor(north / cell_m + rows / 2.0)
        sc = math.floor(east / cell_m + cols / 2.0)
        r0 = sr - radius[kind]
        c0 = sc - radius[kind]
        corners[v, 0] = r0
        corners[v, 1] = c0
        size = 2 * radius[kind] + 1
        out = windows[v, :size, :size]
        args = (north, east, r0, c0, half_rows, half_cols, cell_m, reach_m[kind], disc[kind])
        off_grid[v] = False
        if not (0 <= sr < rows and 0 <= sc < cols):
            on_grid = np.zeros((size, size), dtype=np.bool_)
            on_grid[max(0, -r0) : max(0, rows - r0), max(0, -c0) : max(0, cols - c0)] = True
            _pd_kernel(*args, inv_two_sigma2, p_max, on_grid, out)
            off_grid[v] = out.max() > 0.0
            n_off += off_grid[v]
        elif kind == 0:
            _pd_kernel(*args, inv_two_sigma2, p_max, uav_clear[sr, sc], out)
        else:
            _pd_kernel(*args, inv_two_sigma2, p_max, ugv_clear[sr, sc], out)
    return n_off


def _axis_report_pmf(report: int, first: int, count: int, n: int, std: float) -> np.ndarray:
    """(count,) P(report | true index) for true indices first .. first+count-1.

    The report is ``clip(round(true + std * N(0, 1)), 0, n - 1)``: the mass of the Gaussian
    between the report's rounding bounds, the end cells taking the tails.
    """
    scale = std * math.sqrt(2.0)
    lower = -math.inf if report == 0 else report - 0.5
    upper = math.inf if report == n - 1 else report + 0.5
    return np.array(
        [
            0.5 * (math.erf((upper - t) / scale) - math.erf((lower - t) / scale))
            for t in range(first, first + count)
        ]
    )


class SensorModel:
    """P_D, observation flags, drawn detections and likelihoods of the UAV and UGV cameras.

    Every parameter comes from the config: ``sensor.p_max``, ``sensor.sigma2_m2(cell)``,
    ``sensor.target_height_m``, ``sensor.uav_report_noise_cells``, ``uav.altitude_m``,
    ``uav.footprint_radius_m``, ``ugv.camera_height_m``, ``ugv.footprint_side_m``.
    """

    def __init__(
        self,
        config: Config,
        city: City,
        *,
        disk_cache: bool = True,
        cache_dir: Path | str | None = None,
    ) -> None:
        """Build (or load) both visibility tables of ``city``; see :func:`load_clear_table`."""
        self.grid: Grid = city.grid
        self.p_max = float(config.sensor.p_max)
        self.sigma2_m2 = float(config.sensor.sigma2_m2(city.grid.cell_size_m))
        self.target_height_m = float(config.sensor.target_height_m)
        specs = {
            "uav": (config.uav.altitude_m, config.uav.footprint_radius_m, True),
            "ugv": (config.ugv.camera_height_m, config.ugv.footprint_side_m / 2.0, False),
        }
        noise = {"uav": float(config.sensor.uav_report_noise_cells), "ugv": 0.0}
        self.cameras: dict[str, Camera] = {}
        for kind, (height, reach, disc) in specs.items():
            radius = window_radius_cells(reach, city.grid.cell_size_m)
            table = VisibilityTable.for_city(
                city, height, self.target_height_m, radius, disk_cache=disk_cache, cache_dir=cache_dir
            )
            self.cameras[kind] = Camera(kind, float(height), float(reach), disc, radius, noise[kind], table)
        self._inv_two_sigma2 = 0.5 / self.sigma2_m2
        self._half_rows = (self.grid.rows - 1) / 2.0
        self._half_cols = (self.grid.cols - 1) / 2.0
        self._pd_tables: dict[str, np.ndarray] = {}
        cams = [self.cameras[kind] for kind in KINDS]
        self._max_size = max(cam.size for cam in cams)
        self._kind_code = {kind: np.array([code]) for code, kind in enumerate(KINDS)}
        #: The per-kind arguments of :func:`_pd_windows_kernel`, in its order.
        self._kernel_args = (
            np.array([cam.radius_cells for cam in cams], dtype=np.int64),
            np.array([cam.reach_m for cam in cams]),
            np.array([cam.disc for cam in cams]),
            self.grid.rows,
            self.grid.cols,
            float(self.grid.cell_size_m),
            self._inv_two_sigma2,
            self.p_max,
            *(cam.table.clear_table for cam in cams),
        )

    def camera(self, kind: str) -> Camera:
        """The camera of ``kind`` (``"uav"`` or ``"ugv"``)."""
        try:
            return self.cameras[kind]
        except KeyError:
            raise ValueError(f"kind={kind!r} is not a camera kind: expected one of {list(KINDS)}") from None

    def radius_cells(self, kind: str) -> int:
        """Window half side R (cells) of ``kind``: windows are (2R+1, 2R+1)."""
        return self.camera(kind).radius_cells

    def pd_window(self, kind: str, north: float, east: float) -> PDWindow:
        """P_D of a camera at (north, east) (m) over the target cells around it.

        Returns:
            ``(r0, c0, window)``: window (2R+1, 2R+1) float64 over target rows
            ``r0 .. r0 + 2R`` and cols ``c0 .. c0 + 2R``, centred on the camera's cell; entries
            off the grid are 0.
        """
        cam = self.camera(kind)
        position = np.array([[north, east]], dtype=np.float64)
        corners, windows = self._windows(self._kind_code[kind], position, cam.size)
        return int(corners[0, 0]), int(corners[0, 1]), windows[0]

    def pd_windows(self, kinds: np.ndarray, positions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`pd_window` of N cameras in one call.

        Args:
            kinds: (N,) integer kind codes, the indices into :data:`KINDS` (0 UAV, 1 UGV).
            positions: (N, 2) float64 (north, east) metres.

        Returns:
            ``(corners, windows)``: corners (N, 2) int64 ``(r0, c0)``; windows (N, S, S) float64
            with S the larger window side, camera ``i``'s window in ``windows[i, :S_i, :S_i]``
            (S_i its kind's side, :meth:`window_size`) and zeros beyond.

        Raises:
            ValueError: arrays of the wrong shape or type, or a kind code other than 0 or 1.
        """
        n = len(positions)
        if not (
            isinstance(positions, np.ndarray)
            and positions.shape == (n, 2)
            and positions.dtype == np.float64
            and isinstance(kinds, np.ndarray)
            and kinds.shape == (n,)
            and kinds.dtype.kind in "iu"
        ):
            raise ValueError(
                "pd_windows takes positions as a (N, 2) float64 array and kinds as (N,) integers"
            )
        return self._windows(kinds, positions, self._max_size)

    def _windows(self, kinds: np.ndarray, positions: np.ndarray, size: int) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`pd_windows` of checked arrays, its windows padded to ``size``, at least the
        largest side among ``kinds``."""
        n = len(positions)
        corners = np.empty((n, 2), dtype=np.int64)
        windows = np.zeros((n, size, size))
        off_grid = np.empty(n, dtype=bool)
        n_off = _pd_windows_kernel(positions, kinds, *self._kernel_args, corners, windows, off_grid)
        if n_off < 0:
            raise ValueError(f"kind codes must be 0 (UAV) or 1 (UGV), got {sorted(set(kinds.tolist()))}")
        if not n_off:
            return corners, windows
        for i in np.flatnonzero(off_grid):
            cam = self.cameras[KINDS[kinds[i]]]
            window = windows[i, : cam.size, : cam.size]
            r0, c0 = corners[i]
            window *= cam.table.clear_window_direct(positions[i, 0], positions[i, 1], r0, c0, window > 0.0)
        return corners, windows

    def window_size(self, kind: str) -> int:
        """Window side 2R + 1 (cells) of ``kind``."""
        return self.camera(kind).size

    def pd_map(self, kind: str, north: float, east: float) -> np.ndarray:
        """(rows, cols) float64 P_D of a camera at (north, east) (m); 0 outside its window."""
        r0, c0, window = self.pd_window(kind, north, east)
        full = np.zeros(self.grid.shape)
        add_window(full, r0, c0, window)
        return full

    def pd_table(self, kind: str) -> np.ndarray:
        """(rows * cols, 2R+1, 2R+1) float32 P_D for a camera at each cell centre (built once).

        Entry ``[r * cols + c, i, j]`` is P_D of a camera at the centre of cell (r, c) for a
        target in cell ``(r - R + i, c - R + j)``.
        """
        if kind not in self._pd_tables:
            cam = self.camera(kind)
            radius = cam.radius_cells
            base = np.empty((cam.size, cam.size))
            _pd_kernel(
                0.0,
                0.0,
                -radius,
                -radius,
                0.0,
                0.0,
                self.grid.cell_size_m,
                cam.reach_m,
                cam.disc,
                self._inv_two_sigma2,
                self.p_max,
                np.ones((cam.size, cam.size), dtype=bool),
                base,
            )
            clear = cam.table.clear_table.reshape(self.grid.n_cells, cam.size, cam.size)
            table = (base[None] * clear).astype(np.float32)
            table.setflags(write=False)
            self._pd_tables[kind] = table
        return self._pd_tables[kind]

    def observed(self, kind: str, north: float, east: float, target_row: int, target_col: int) -> bool:
        """Whether the target cell's centre is inside the footprint of a camera at (north, east)
        (m) with a clear line of sight (the paper's "observed", not a drawn detection)."""
        cam = self.camera(kind)
        if not self.grid.inside(target_row, target_col):
            return False
        d_north = (target_row - self._half_rows) * self.grid.cell_size_m - north
        d_east = (target_col - self._half_cols) * self.grid.cell_size_m - east
        if not cam.contains(d_north, d_east):
            return False
        return bool(cam.table.clear(north, east, target_row, target_col))

    def draw_detection(
        self, rng: np.random.Generator, p_detect: float, kind: str, target_row: int, target_col: int
    ) -> tuple[int, int] | None:
        """Draw a detection with probability ``p_detect``; return the reported cell or None.

        One uniform draw decides the detection. A UAV report adds independent Gaussian noise
        of std ``sensor.uav_report_noise_cells`` to the row and the column, rounded to the
        nearest cell and clipped to the grid (two normal draws, only when detected and the
        noise is non-zero); a UGV report is exact.
        """
        cam = self.camera(kind)
        if not rng.random() < p_detect:
            return None
        if cam.report_noise_cells == 0.0:
            return int(target_row), int(target_col)
        noise = cam.report_noise_cells * rng.standard_normal(2)
        row = min(max(round(target_row + noise[0]), 0), self.grid.rows - 1)
        col = min(max(round(target_col + noise[1]), 0), self.grid.cols - 1)
        return int(row), int(col)

    @staticmethod
    def miss_likelihood(pd: PDWindow) -> PDWindow:
        """Likelihood of no detection over target cells, ``1 - P_D``, as ``(r0, c0, window)``.

        It is 1 outside the window: multiply only the window's slice of the belief.
        """
        r0, c0, window = pd
        return r0, c0, 1.0 - window

    def hit_likelihood(self, kind: str, pd: PDWindow, reported_cell: tuple[int, int]) -> np.ndarray:
        """Likelihood of a detection reported at ``reported_cell``, over target cells.

        Args:
            kind: the camera kind.
            pd: the camera's ``(r0, c0, window)`` from :meth:`pd_window`.
            reported_cell: (row, col) of the report, on the grid.

        Returns:
            (rows, cols) float64 ``P_D(x_T) * P(ẑ | x_T)``, 0 outside the window. With exact
            reports ``P(ẑ | x_T)`` is 1 at ẑ and 0 elsewhere; with noise it is the law of the
            rounded, clipped Gaussian report of :meth:`draw_detection` (it sums to 1 over ẑ).
        """
        cam = self.camera(kind)
        r0, c0, window = pd
        zr, zc = (int(v) for v in reported_cell)
        full = np.zeros(self.grid.shape)
        if cam.report_noise_cells == 0.0:
            i, j = zr - r0, zc - c0
            if 0 <= i < window.shape[0] and 0 <= j < window.shape[1]:
                full[zr, zc] = window[i, j]
            return full
        std = cam.report_noise_cells
        p_rows = _axis_report_pmf(zr, r0, window.shape[0], self.grid.rows, std)
        p_cols = _axis_report_pmf(zc, c0, window.shape[1], self.grid.cols, std)
        add_window(full, r0, c0, window * np.outer(p_rows, p_cols))
        return full
