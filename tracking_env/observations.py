"""Every face's observations, built from the batched state of B worlds in numba kernels.

The PettingZoo face (:mod:`tracking_env.env`, B = 1), the vector face
(:mod:`tracking_env.vector`) and the SB3 slots (:mod:`training.vec_env`) all call
:class:`ObservationBuilder`; none of them computes an observation itself.

Per agent, three parts (see :class:`~tracking_env.env.UrbanTrackingEnv` for their meaning):

- ``map`` (8, rows, cols) float32, the channels :data:`MAP_CHANNELS`;
- ``vector`` (11,) float32, the entries :data:`VECTOR_FIELDS`;
- ``action_mask`` (A,) int8, 1 for the legal actions.

Vehicle states enter as one ``(B, N, 6)`` float64 array, agents in order (UAVs first): a UAV
row is (north, east, altitude, heading, airspeed, roll), a UGV row (north, east, heading,
speed) padded with two zeros.
"""

from __future__ import annotations

import math

import numpy as np

from tracking_env._jit import jit
from tracking_env.city import City
from tracking_env.config import Config
from tracking_env.parallel import over_worlds

#: Names of the ``map`` observation channels, in order.
MAP_CHANNELS: tuple[str, ...] = (
    "belief",
    "belief_peak",
    "heights",
    "own_position",
    "uav_teammates",
    "ugv_teammates",
    "own_pd",
    "team_pd",
)
#: Names of the ``vector`` observation entries, in order.
VECTOR_FIELDS: tuple[str, ...] = (
    "north",
    "east",
    "cos_heading",
    "sin_heading",
    "speed",
    "roll",
    "is_uav",
    "is_ugv",
    "time",
    "team_detected",
    "own_detected",
)
#: Normalized positions are clipped to ±this many grid half-extents.
POSITION_CLIP = 4.0


class ObservationBuilder:
    """The observation kernels' constants for one config and its city, built once.

    Args:
        config: the world's config.
        city: the world's city (its grid and building heights).
        kinds: "uav" or "ugv" per agent, in agent order.
    """

    def __init__(self, config: Config, city: City, kinds: tuple[str, ...]) -> None:
        rows, cols = city.grid.shape
        self.cell_m = float(city.grid.cell_size_m)
        self.rows, self.cols = rows, cols
        #: (rows, cols) float32 building height / UAV altitude, clipped to [0, 1].
        self.heights = np.clip(city.heights_m / config.uav.altitude_m, 0.0, 1.0).astype(np.float32)
        #: (N,) bool: the agent is a UAV.
        self.is_uav = np.array([kind == "uav" for kind in kinds], dtype=np.bool_)
        self.half_extent = (rows * self.cell_m / 2.0, cols * self.cell_m / 2.0)
        self.max_roll_rad = math.radians(max(abs(a) for a in config.uav.roll_angles_deg)) or 1.0
        self.uav_speed = float(config.uav.speed_mps)
        self.ugv_speed = float(config.ugv.speed_mps)
        self.max_steps = int(config.max_steps)

    def maps(
        self, belief: np.ndarray, pd_maps: np.ndarray, positions: np.ndarray, out: np.ndarray | None = None
    ) -> np.ndarray:
        """Every agent's ``map`` channels.

        Args:
            belief: (B, 8, rows, cols) float64 or float32 posterior of each world.
            pd_maps: (B, N, rows, cols) float64 each vehicle's P_D.
            positions: (B, N, 2) float64 (north, east) metres of each vehicle.
            out: optional (B, N, 8, rows, cols) float32 C-contiguous array to fill.

        Returns:
            ``out`` (a new array when not given).
        """
        b, n = positions.shape[:2]
        if out is None:
            out = np.empty((b, n, len(MAP_CHANNELS), self.rows, self.cols), dtype=np.float32)
        over_worlds(_fill_maps, b, out, belief, self.heights, pd_maps, positions, self.cell_m, self.is_uav)
        return out

    def vectors(
        self, vehicles: np.ndarray, steps: np.ndarray, detected: np.ndarray, out: np.ndarray | None = None
    ) -> np.ndarray:
        """Every agent's ``vector`` entries (:data:`VECTOR_FIELDS`).

        Args:
            vehicles: (B, N, 6) float64 vehicle states (see the module docstring).
            steps: (B,) int64 env steps since reset.
            detected: (B, N) bool detections drawn in the last step.
            out: optional (B, N, 11) float32 C-contiguous array to fill.

        Returns:
            ``out`` (a new array when not given).
        """
        b, n = vehicles.shape[:2]
        if out is None:
            out = np.empty((b, n, len(VECTOR_FIELDS)), dtype=np.float32)
        _fill_vectors(
            out,
            vehicles,
            steps,
            detected,
            self.is_uav,
            self.half_extent[0],
            self.half_extent[1],
            self.uav_speed,
            self.ugv_speed,
            self.max_roll_rad,
            float(self.max_steps),
        )
        return out

    def kinematics(self, vehicles: np.ndarray) -> np.ndarray:
        """(B, N, 6) float64 normalized (north, east, cos heading, sin heading, speed fraction,
        roll fraction) of ``vehicles`` (B, N, 6): the first six ``vector`` entries in float64."""
        b, n = vehicles.shape[:2]
        out = np.empty((b, n, 6))
        _fill_kinematics(
            out,
            vehicles,
            self.is_uav,
            self.half_extent[0],
            self.half_extent[1],
            self.uav_speed,
            self.ugv_speed,
            self.max_roll_rad,
        )
        return out


@jit
def _kinematics_row(
    out: np.ndarray,
    v: np.ndarray,
    is_uav: bool,
    half_north: float,
    half_east: float,
    uav_speed: float,
    ugv_speed: float,
    max_roll: float,
) -> None:
    """Write one vehicle's normalized (north, east, cos, sin, speed, roll) into ``out`` (>= 6,)."""
    out[0] = min(max(v[0] / half_north, -POSITION_CLIP), POSITION_CLIP)
    out[1] = min(max(v[1] / half_east, -POSITION_CLIP), POSITION_CLIP)
    if is_uav:
        heading = v[3]
        speed = v[4] / uav_speed
        roll = v[5] / max_roll
    else:
        heading = v[2]
        speed = v[3] / ugv_speed
        roll = 0.0
    out[2] = math.cos(heading)
    out[3] = math.sin(heading)
    out[4] = speed
    out[5] = roll


@jit
def _fill_kinematics(
    out: np.ndarray,
    vehicles: np.ndarray,
    is_uav: np.ndarray,
    half_north: float,
    half_east: float,
    uav_speed: float,
    ugv_speed: float,
    max_roll: float,
) -> None:
    """(B, N, 6) float64 :func:`_kinematics_row` of every vehicle."""
    for b in range(vehicles.shape[0]):
        for i in range(vehicles.shape[1]):
            _kinematics_row(
                out[b, i], vehicles[b, i], is_uav[i], half_north, half_east, uav_speed, ugv_speed, max_roll
            )


@jit
def _fill_vectors(
    out: np.ndarray,
    vehicles: np.ndarray,
    steps: np.ndarray,
    detected: np.ndarray,
    is_uav: np.ndarray,
    half_north: float,
    half_east: float,
    uav_speed: float,
    ugv_speed: float,
    max_roll: float,
    max_steps: float,
) -> None:
    """Fill ``out`` (B, N, 11) float32 with every agent's :data:`VECTOR_FIELDS`.

    The entries are computed in float64 and rounded to float32 once, on the store.
    """
    row = np.empty(6)
    for b in range(vehicles.shape[0]):
        team = 0.0
        for i in range(vehicles.shape[1]):
            if detected[b, i]:
                team = 1.0
        time_fraction = steps[b] / max_steps
        for i in range(vehicles.shape[1]):
            _kinematics_row(
                row, vehicles[b, i], is_uav[i], half_north, half_east, uav_speed, ugv_speed, max_roll
            )
            for k in range(6):
                out[b, i, k] = row[k]
            out[b, i, 6] = 1.0 if is_uav[i] else 0.0
            out[b, i, 7] = 0.0 if is_uav[i] else 1.0
            out[b, i, 8] = time_fraction
            out[b, i, 9] = team
            out[b, i, 10] = 1.0 if detected[b, i] else 0.0


@jit
def _peak(values: np.ndarray) -> float:
    """The largest of (M,) float64 ``values`` >= 0 (M >= 1), as ``values.max()``.

    Non-negative doubles (and a NaN with its sign bit clear, which numpy's ``max`` returns) are
    ordered as their bit patterns read as int64, and an integer maximum is a loop the compiler
    vectorizes, where the float one (NaN-aware) stays scalar, about 10x slower.
    """
    bits = values.view(np.int64)
    top = bits[0]
    for k in range(1, bits.size):
        value = bits[k]
        top = value if value > top else top
    peak = np.empty(1, dtype=np.int64)
    peak[0] = top
    return peak.view(np.float64)[0]


@jit
def _fill_world_maps(
    maps: np.ndarray,
    belief: np.ndarray,
    heights: np.ndarray,
    pd_maps: np.ndarray,
    positions: np.ndarray,
    cell_m: float,
    is_uav: np.ndarray,
) -> None:
    """Fill one world's (N, 8, rows, cols) ``maps`` (see :func:`_fill_maps`)."""
    n, n_channels, rows, cols = maps.shape
    n_cells = rows * cols
    flat = maps.reshape(n, n_channels, n_cells)
    pd = pd_maps.reshape(n, n_cells)
    b = belief.reshape(belief.shape[0], n_cells)
    h = heights.ravel()
    # Each cell's eight directions summed in order in a register (spelled out, so that the loop
    # over cells vectorizes), then the peak of the marginal.
    marginal = np.empty(n_cells)
    for k in range(n_cells):
        marginal[k] = 0.0 + b[0, k] + b[1, k] + b[2, k] + b[3, k] + b[4, k] + b[5, k] + b[6, k] + b[7, k]
    peak = _peak(marginal)
    scale = 1.0 / peak if peak > 0.0 else 0.0
    # Π_{j != i} (1 - P_D,j) as (products of the vehicles before i) x (those after i).
    before = np.empty((n, n_cells))
    for k in range(n_cells):
        before[0, k] = 1.0
    for i in range(1, n):
        for k in range(n_cells):
            before[i, k] = before[i - 1, k] * (1.0 - pd[i - 1, k])
    after = np.ones(n_cells)
    for i in range(n - 1, -1, -1):
        # One loop per channel: each is a contiguous stream that vectorizes. A float32 belief
        # sums to 1 within a few millionths, so a certain cell's marginal is capped at 1 (a
        # float64 marginal never rounds to a float32 above 1, so its maps are unchanged).
        for k in range(n_cells):
            flat[i, 0, k] = min(marginal[k], 1.0)
        for k in range(n_cells):
            flat[i, 1, k] = marginal[k] * scale
        for k in range(n_cells):
            flat[i, 2, k] = h[k]
        for channel in range(3, 6):
            for k in range(n_cells):
                flat[i, channel, k] = 0.0
        for k in range(n_cells):
            flat[i, 6, k] = pd[i, k]
        for k in range(n_cells):
            flat[i, 7, k] = 1.0 - before[i, k] * after[k]
            after[k] *= 1.0 - pd[i, k]
    for i in range(n):
        r = math.floor(positions[i, 0] / cell_m + rows / 2.0)
        c = math.floor(positions[i, 1] / cell_m + cols / 2.0)
        if not (0 <= r < rows and 0 <= c < cols):
            continue
        maps[i, 3, r, c] = 1.0
        channel = 4 if is_uav[i] else 5
        for j in range(n):
            if j != i:
                maps[j, channel, r, c] = 1.0


@jit(nogil=True)
def _fill_maps(
    maps: np.ndarray,
    belief: np.ndarray,
    heights: np.ndarray,
    pd_maps: np.ndarray,
    positions: np.ndarray,
    cell_m: float,
    is_uav: np.ndarray,
    lo: int,
    hi: int,
) -> None:
    """Fill every agent's ``map`` channels (see :data:`MAP_CHANNELS`) of the worlds
    ``lo .. hi - 1`` (see :mod:`tracking_env.parallel`).

    Args:
        maps: (B, N, 8, rows, cols) float32 output.
        belief: (B, 8, rows, cols) posterior belief.
        heights: (rows, cols) normalized building heights.
        pd_maps: (B, N, rows, cols) each vehicle's P_D.
        positions: (B, N, 2) each vehicle's (north, east) metres.
        cell_m: cell side (m).
        is_uav: (N,) vehicle types.
    """
    for b in range(lo, hi):
        _fill_world_maps(maps[b], belief[b], heights, pd_maps[b], positions[b], cell_m, is_uav)
