"""Grid geometry: cell centres, point-to-cell lookup and the eight compass moves.

Positions are metres in the North-East frame with the origin at the grid centre. Cell
``(r, c)`` has its centre at ``north = (r - (rows-1)/2) * cell``, ``east = (c - (cols-1)/2) *
cell``; rows grow northward and columns eastward.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tracking_env.config import GridConfig

#: The eight compass moves as (d_row, d_col), in the order N, NE, E, SE, S, SW, W, NW.
DIRECTIONS: np.ndarray = np.array(
    [(1, 0), (1, 1), (0, 1), (-1, 1), (-1, 0), (-1, -1), (0, -1), (1, -1)], dtype=np.int64
)
DIRECTION_NAMES: tuple[str, ...] = ("N", "NE", "E", "SE", "S", "SW", "W", "NW")


@dataclass(frozen=True)
class Grid:
    """Cell geometry of a :class:`GridConfig`."""

    rows: int
    cols: int
    cell_size_m: float

    @classmethod
    def from_config(cls, cfg: GridConfig) -> Grid:
        return cls(cfg.rows, cfg.cols, cfg.cell_size_m)

    @property
    def shape(self) -> tuple[int, int]:
        return (self.rows, self.cols)

    @property
    def n_cells(self) -> int:
        return self.rows * self.cols

    @property
    def half_extent_m(self) -> tuple[float, float]:
        """Half the covered area along (north, east): the grid spans [-h, h] (m)."""
        return (self.rows * self.cell_size_m / 2.0, self.cols * self.cell_size_m / 2.0)

    @property
    def north_m(self) -> np.ndarray:
        """Row centres, (rows,) metres north."""
        return (np.arange(self.rows) - (self.rows - 1) / 2.0) * self.cell_size_m

    @property
    def east_m(self) -> np.ndarray:
        """Column centres, (cols,) metres east."""
        return (np.arange(self.cols) - (self.cols - 1) / 2.0) * self.cell_size_m

    def centres(self) -> np.ndarray:
        """Every cell centre, (rows, cols, 2) as (north, east) metres."""
        n, e = np.meshgrid(self.north_m, self.east_m, indexing="ij")
        return np.stack([n, e], axis=-1)

    def cell_of(self, north: np.ndarray | float, east: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
        """(row, col) integer indices of the cells holding the points; may lie outside the grid."""
        r = np.floor(np.asarray(north) / self.cell_size_m + self.rows / 2.0).astype(np.int64)
        c = np.floor(np.asarray(east) / self.cell_size_m + self.cols / 2.0).astype(np.int64)
        return r, c

    def inside(self, row: np.ndarray | int, col: np.ndarray | int) -> np.ndarray:
        """True where (row, col) is a cell of the grid."""
        row, col = np.asarray(row), np.asarray(col)
        return (row >= 0) & (row < self.rows) & (col >= 0) & (col < self.cols)

    def centre_of(self, row: np.ndarray | int, col: np.ndarray | int) -> np.ndarray:
        """(..., 2) (north, east) metres of the centres of cells (row, col)."""
        n = (np.asarray(row) - (self.rows - 1) / 2.0) * self.cell_size_m
        e = (np.asarray(col) - (self.cols - 1) / 2.0) * self.cell_size_m
        return np.stack([n, e], axis=-1)


def window_slices(
    shape: tuple[int, int], r0: int, c0: int, window_shape: tuple[int, int]
) -> tuple[tuple[slice, slice], tuple[slice, slice]] | None:
    """Slices pairing a window placed at (r0, c0) with a (rows, cols) array, clipped to it.

    Returns ``(array_slices, window_slices)``, or None when the window misses the array.
    """
    rows, cols = shape
    h, w = window_shape
    ra, ca = max(r0, 0), max(c0, 0)
    rb, cb = min(r0 + h, rows), min(c0 + w, cols)
    if ra >= rb or ca >= cb:
        return None
    return (slice(ra, rb), slice(ca, cb)), (slice(ra - r0, rb - r0), slice(ca - c0, cb - c0))


def add_window(full: np.ndarray, r0: int, c0: int, window: np.ndarray) -> None:
    """``full[r0:r0+h, c0:c0+w] += window`` in place, clipped to ``full``."""
    pair = window_slices(full.shape, r0, c0, window.shape)
    if pair is not None:
        full[pair[0]] += window[pair[1]]
