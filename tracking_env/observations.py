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

Under a limited ``comms.model`` (see :mod:`tracking_env.comms`) an agent observes what it
knows: its belief channels are its own belief; the teammate channels hold the teammates at the
positions of their last message to it, with the value ``1 / (1 + age)`` (age in steps: 1 for a
teammate heard this step, 1/2 for one heard a step ago, …; a teammate never heard is absent);
``team_pd`` is the joint P_D of the teammates heard this step; ``team_detected`` is a detection
among the measurements it has. The spaces are the same as under ``"full"`` whatever the model,
so a policy trained under one runs under any other.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from tracking_env._jit import jit
from tracking_env.city import City
from tracking_env.config import Config
from tracking_env.parallel import n_threads, over_chunks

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


@dataclass(frozen=True)
class Heard:
    """What each agent heard, for its observation under a limited ``comms.model``.

    Attributes:
        now: (B, N, N) bool ``[receiver, sender]``: the sender's message of this step reached
            the receiver (the diagonal True).
        step: (B, N, N) int64 the step of the receiver's last message from the sender, -1 none.
        position: (B, N, N, 2) float64 the sender's (north, east) metres in that message.
        steps: (B,) int64 each world's current step.
    """

    now: np.ndarray
    step: np.ndarray
    position: np.ndarray
    steps: np.ndarray


class ObservationBuilder:
    """The observation kernels' constants for one config and its city, built once.

    Args:
        config: the world's config.
        city: the world's city (its grid and building heights).
        kinds: "uav" or "ugv" per agent, in agent order.
        window_sizes: (N,) each agent's P_D window side (cells), in agent order
            (:attr:`World.window_sizes <tracking_env.world.World.window_sizes>`).
    """

    def __init__(self, config: Config, city: City, kinds: tuple[str, ...], window_sizes: np.ndarray) -> None:
        rows, cols = city.grid.shape
        self.cell_m = float(city.grid.cell_size_m)
        self.rows, self.cols = rows, cols
        #: (rows, cols) float32 building height / UAV altitude, clipped to [0, 1].
        self.heights = np.clip(city.heights_m / config.uav.altitude_m, 0.0, 1.0).astype(np.float32)
        #: (N,) bool: the agent is a UAV.
        self.is_uav = np.array([kind == "uav" for kind in kinds], dtype=np.bool_)
        #: (N,) int64 each agent's P_D window side (cells).
        self.window_sizes = np.asarray(window_sizes, dtype=np.int64)
        # Per thread, the (3, rows * cols) float32 channels every agent of a world shares, and an
        # all-ones (rows * cols,) float64 grid for the teammates' product of misses.
        self._scratch = np.zeros((n_threads(), 3, rows * cols), dtype=np.float32)
        self._misses = np.ones((n_threads(), rows * cols))
        # The array the last maps() call filled, and per (world, vehicle) the cell it marked and
        # the regions of the P_D channels that hold non-zeros (see _fill_maps).
        self._written: np.ndarray | None = None
        self._written_shape: tuple[int, ...] = ()
        self._regions: np.ndarray | None = None
        self._cells = np.zeros((0, len(kinds)), dtype=np.int64)
        # The all-True (B, N, N) "heard" of full communication, per (B, N) seen.
        self._everyone: dict[tuple[int, int], np.ndarray] = {}
        self.half_extent = (rows * self.cell_m / 2.0, cols * self.cell_m / 2.0)
        self.max_roll_rad = math.radians(max(abs(a) for a in config.uav.roll_angles_deg)) or 1.0
        self.uav_speed = float(config.uav.speed_mps)
        self.ugv_speed = float(config.ugv.speed_mps)
        self.max_steps = int(config.max_steps)

    def maps(
        self,
        marginal: np.ndarray,
        pd_corners: np.ndarray,
        pd_windows: np.ndarray,
        positions: np.ndarray,
        out: np.ndarray | None = None,
        in_place: bool = False,
        heard: Heard | None = None,
    ) -> np.ndarray:
        """Every agent's ``map`` channels.

        Args:
            marginal: (B, rows, cols) float64 the posterior belief's marginal of each world, or
                (B, N, rows, cols) each agent's own (with ``heard``).
            pd_corners: (B, N, 2) int64 corners of each vehicle's P_D window.
            pd_windows: (B, N, S, S) float64 each vehicle's P_D window (see
                :meth:`SensorModel.pd_windows <tracking_env.sensors.SensorModel.pd_windows>`).
            positions: (B, N, 2) float64 (north, east) metres of each vehicle.
            out: optional (B, N, 8, rows, cols) float32 C-contiguous array to fill.
            in_place: ``out`` is the array this builder filled last time (an env's persistent
                observation buffer, which nobody else writes): only what changed is written, the
                belief channels, and the position and P_D channels where the vehicles and their
                windows were and are; the heights are not written again. The result is bit for
                bit a full write. (On another array, or the first time, everything is written.)
            heard: under a limited ``comms.model``, what each agent heard (see the module
                docstring); None: everyone hears everyone. Its maps are written in full.

        Returns:
            ``out`` (a new array when not given).
        """
        b, n = positions.shape[:2]
        if out is None:
            out = np.empty((b, n, len(MAP_CHANNELS), self.rows, self.cols), dtype=np.float32)
        if heard is not None:
            moments = (heard.now, heard.step, heard.position, heard.steps)
            shared = (out, marginal, self.heights, pd_corners, pd_windows, self.window_sizes, positions)
            over_chunks(_fill_heard_maps, b, *shared, *moments, self.cell_m, self.is_uav, self._misses)
            # What the next incremental write would build on is not this builder's full write.
            self._written, self._written_shape = None, ()
            return out
        incremental = in_place and self._written is out and self._written_shape == out.shape
        if not incremental or self._regions is None or len(self._regions) != b:
            self._regions = np.zeros((b, n, 2, 4), dtype=np.int64)
            self._cells = np.full((b, n), -1, dtype=np.int64)
        over_chunks(
            _fill_maps,
            b,
            out,
            incremental,
            self._cells,
            self._regions,
            marginal,
            self.heights,
            pd_corners,
            pd_windows,
            self.window_sizes,
            positions,
            self.cell_m,
            self.is_uav,
            self._scratch,
            self._misses,
        )
        # Only a persistent buffer is remembered: a reference to any other array would keep it
        # from being handed out again (tracking_env.buffers).
        self._written, self._written_shape = (out, out.shape) if in_place else (None, ())
        return out

    @staticmethod
    def heard(batch: Any, events: Any) -> Heard | None:
        """What each agent of a :class:`~tracking_env.world.Batch` and its
        :class:`~tracking_env.world.BatchEvents` heard, for :meth:`maps`; None under ``"full"``."""
        if events.heard is None:
            return None
        return Heard(events.heard, batch.heard_step, batch.heard_position, batch.step)

    def vectors(
        self,
        vehicles: np.ndarray,
        steps: np.ndarray,
        detected: np.ndarray,
        out: np.ndarray | None = None,
        heard: np.ndarray | None = None,
    ) -> np.ndarray:
        """Every agent's ``vector`` entries (:data:`VECTOR_FIELDS`).

        Args:
            vehicles: (B, N, 6) float64 vehicle states (see the module docstring).
            steps: (B,) int64 env steps since reset.
            detected: (B, N) bool detections drawn in the last step.
            out: optional (B, N, 11) float32 C-contiguous array to fill.
            heard: under a limited ``comms.model``, (B, N, N) bool ``[receiver, sender]`` whose
                measurements each agent has (its ``team_detected``); None: everyone's.

        Returns:
            ``out`` (a new array when not given).
        """
        b, n = vehicles.shape[:2]
        if out is None:
            out = np.empty((b, n, len(VECTOR_FIELDS)), dtype=np.float32)
        if heard is None:
            heard = self._everyone.get((b, n))
            if heard is None:
                heard = self._everyone[(b, n)] = np.ones((b, n, n), dtype=np.bool_)
        _fill_vectors(
            out,
            vehicles,
            steps,
            detected,
            heard,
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
    heard: np.ndarray,
    is_uav: np.ndarray,
    half_north: float,
    half_east: float,
    uav_speed: float,
    ugv_speed: float,
    max_roll: float,
    max_steps: float,
) -> None:
    """Fill ``out`` (B, N, 11) float32 with every agent's :data:`VECTOR_FIELDS`; agent i's
    ``team_detected`` is a detection among the vehicles j with ``heard[b, i, j]``.

    The entries are computed in float64 and rounded to float32 once, on the store.
    """
    row = np.empty(6)
    for b in range(vehicles.shape[0]):
        time_fraction = steps[b] / max_steps
        for i in range(vehicles.shape[1]):
            team = 0.0
            for j in range(vehicles.shape[1]):
                if detected[b, j] and heard[b, i, j]:
                    team = 1.0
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
def _belief_into(marginal: np.ndarray, belief: np.ndarray, peak_scaled: np.ndarray) -> None:
    """Write the flat (rows * cols,) float64 ``marginal`` capped at 1 into ``belief`` and over its
    peak into ``peak_scaled`` (float32, all zeros for an all-zero marginal)."""
    peak = _peak(marginal)
    scale = 1.0 / peak if peak > 0.0 else 0.0
    for k in range(marginal.size):
        belief[k] = min(marginal[k], 1.0)
    for k in range(marginal.size):
        peak_scaled[k] = marginal[k] * scale


@jit
def _cell(north: float, east: float, cell_m: float, rows: int, cols: int) -> int:
    """The flat index of the grid cell holding (north, east) metres, -1 off the grid."""
    r = math.floor(north / cell_m + rows / 2.0)
    c = math.floor(east / cell_m + cols / 2.0)
    return r * cols + c if (0 <= r < rows and 0 <= c < cols) else -1


@jit(nogil=True)
def _fill_maps(
    maps: np.ndarray,
    incremental: bool,
    last_cells: np.ndarray,
    regions: np.ndarray,
    marginal: np.ndarray,
    heights: np.ndarray,
    corners: np.ndarray,
    windows: np.ndarray,
    sizes: np.ndarray,
    positions: np.ndarray,
    cell_m: float,
    is_uav: np.ndarray,
    scratch: np.ndarray,
    misses: np.ndarray,
    chunk: int,
    lo: int,
    hi: int,
) -> None:
    """Fill every agent's ``map`` channels (see :data:`MAP_CHANNELS`) of the worlds
    ``lo .. hi - 1`` (see :func:`~tracking_env.parallel.over_chunks`).

    The belief's marginal (capped at 1: a float32 belief sums to 1 within a few millionths, and a
    float64 marginal never rounds to a float32 above 1) and the marginal over its peak are
    computed once per world into the ``chunk``-th ``scratch`` (3, rows * cols) with the heights,
    then written for every agent; the position and P_D channels are zero but for the cells the
    vehicles and their windows cover. A full write (not ``incremental``) writes every channel of
    every agent in order, one contiguous stream. An ``incremental`` write updates the maps of the
    previous call: it zeroes the position channels at the cells ``last_cells`` (B, N) (flat, -1
    for none) marked and the P_D channels where ``regions`` (B, N, 2, 4) says they held non-zeros
    (rows ``top .. bottom - 1``, cols ``left .. right - 1`` of the own and of the team's P_D),
    then writes the new non-zeros; the heights are kept. Either way ``last_cells`` and
    ``regions`` are set for the next call.

    Args:
        maps: (B, N, 8, rows, cols) float32 output.
        marginal: (B, rows, cols) float64 posterior marginal.
        heights: (rows, cols) normalized building heights.
        corners, windows, sizes: (B, N, 2), (B, N, S, S) and (N,) the P_D windows.
        positions: (B, N, 2) each vehicle's (north, east) metres.
        cell_m: cell side (m).
        is_uav: (N,) vehicle types.
        misses: (threads, rows * cols) float64 all ones, the teammates' product's scratch (the
            ``chunk``-th is used and left all ones).
    """
    n, n_channels, rows, cols = maps.shape[1], maps.shape[2], maps.shape[3], maps.shape[4]
    n_cells = rows * cols
    shared = scratch[chunk]
    h = heights.ravel()
    for k in range(n_cells):
        shared[2, k] = h[k]
    cells = np.empty(n, dtype=np.int64)
    everyone = np.ones(n, dtype=np.bool_)
    for b in range(lo, hi):
        _belief_into(marginal[b].ravel(), shared[0], shared[1])
        for i in range(n):
            cells[i] = _cell(positions[b, i, 0], positions[b, i, 1], cell_m, rows, cols)
        for i in range(n):
            out = maps[b, i].reshape(n_channels, n_cells)
            region = regions[b, i]
            for channel in range(2 if incremental else 3):
                src = shared[channel]
                dst = out[channel]
                for k in range(n_cells):
                    dst[k] = src[k]
            if incremental:
                for j in range(n):
                    if last_cells[b, j] >= 0:
                        out[3, last_cells[b, j]] = 0.0
                        out[4, last_cells[b, j]] = 0.0
                        out[5, last_cells[b, j]] = 0.0
                _clear(out[6], cols, region[0])
                _clear(out[7], cols, region[1])
            else:
                for channel in range(3, n_channels):
                    dst = out[channel]
                    for k in range(n_cells):
                        dst[k] = 0.0
            for j in range(n):
                if cells[j] >= 0:
                    out[3 if j == i else (4 if is_uav[j] else 5), cells[j]] = 1.0
            _window_into(out[6], rows, cols, corners[b, i], windows[b, i], sizes[i], region[0])
            _team_pd_into(
                out[7], rows, cols, corners[b], windows[b], sizes, i, everyone, misses[chunk], region[1]
            )
        for i in range(n):
            last_cells[b, i] = cells[i]


@jit(nogil=True)
def _fill_heard_maps(
    maps: np.ndarray,
    marginal: np.ndarray,
    heights: np.ndarray,
    corners: np.ndarray,
    windows: np.ndarray,
    sizes: np.ndarray,
    positions: np.ndarray,
    heard_now: np.ndarray,
    heard_step: np.ndarray,
    heard_position: np.ndarray,
    steps: np.ndarray,
    cell_m: float,
    is_uav: np.ndarray,
    misses: np.ndarray,
    chunk: int,
    lo: int,
    hi: int,
) -> None:
    """:func:`_fill_maps` under a limited ``comms.model``: each agent's channels from what it knows
    (see the module docstring and :class:`Heard`); ``marginal`` (B, N, rows, cols) float64 each
    agent's own posterior marginal."""
    n, n_channels, rows, cols = maps.shape[1], maps.shape[2], maps.shape[3], maps.shape[4]
    n_cells = rows * cols
    h = heights.ravel()
    box = np.zeros(4, dtype=np.int64)
    for b in range(lo, hi):
        for i in range(n):
            out = maps[b, i].reshape(n_channels, n_cells)
            _belief_into(marginal[b, i].ravel(), out[0], out[1])
            for k in range(n_cells):
                out[2, k] = h[k]
            for channel in range(3, n_channels):
                dst = out[channel]
                for k in range(n_cells):
                    dst[k] = 0.0
            own = _cell(positions[b, i, 0], positions[b, i, 1], cell_m, rows, cols)
            if own >= 0:
                out[3, own] = 1.0
            for j in range(n):
                if j == i or heard_step[b, i, j] < 0:
                    continue
                cell = _cell(heard_position[b, i, j, 0], heard_position[b, i, j, 1], cell_m, rows, cols)
                if cell < 0:
                    continue
                channel = 4 if is_uav[j] else 5
                fresh = 1.0 / (1.0 + (steps[b] - heard_step[b, i, j]))
                out[channel, cell] = max(out[channel, cell], fresh)
            _window_into(out[6], rows, cols, corners[b, i], windows[b, i], sizes[i], box)
            _team_pd_into(
                out[7], rows, cols, corners[b], windows[b], sizes, i, heard_now[b, i], misses[chunk], box
            )


@jit
def _clear(plane: np.ndarray, cols: int, box: np.ndarray) -> None:
    """Zero rows ``box[0] .. box[1] - 1``, cols ``box[2] .. box[3] - 1`` of the flat ``plane``."""
    for r in range(box[0], box[1]):
        for c in range(box[2], box[3]):
            plane[r * cols + c] = 0.0


@jit
def _window_into(
    plane: np.ndarray,
    rows: int,
    cols: int,
    corner: np.ndarray,
    window: np.ndarray,
    size: int,
    box: np.ndarray,
) -> None:
    """Write the (S, S) ``window`` at ``corner`` (r0, c0) (its first ``size`` rows and columns)
    into the flat (rows * cols,) ``plane``, clipped to the grid; ``box`` (4,) receives the rows
    and cols written (top, bottom, left, right; an empty range when none)."""
    r0, c0 = corner[0], corner[1]
    r_lo, r_hi = max(0, -r0), min(size, rows - r0)
    c_lo, c_hi = max(0, -c0), min(size, cols - c0)
    for wi in range(r_lo, r_hi):
        base = (r0 + wi) * cols + c0
        for wj in range(c_lo, c_hi):
            plane[base + wj] = window[wi, wj]
    box[0], box[1] = r0 + r_lo, r0 + max(r_lo, r_hi)
    box[2], box[3] = c0 + c_lo, c0 + max(c_lo, c_hi)


@jit
def _team_pd_into(
    plane: np.ndarray,
    rows: int,
    cols: int,
    corners: np.ndarray,
    windows: np.ndarray,
    sizes: np.ndarray,
    own: int,
    heard: np.ndarray,
    misses: np.ndarray,
    box: np.ndarray,
) -> None:
    """Write the teammates' joint P_D ``1 - Π_{j != own, heard[j]} (1 - P_D,j)`` into the flat zero
    (rows * cols,) float32 ``plane`` (one teammate: its window as it is); ``heard`` (N,) bool the
    teammates whose pose the agent knows; ``box`` (4,) receives the rows and cols written (see
    :func:`_window_into`). ``misses`` (rows * cols,) float64 all ones holds
    the product over the windows' bounding box and is left all ones."""
    n = corners.shape[0]
    box[0], box[1], box[2], box[3] = 0, 0, 0, 0
    if n == 2:
        other = 1 - own
        if heard[other]:
            _window_into(plane, rows, cols, corners[other], windows[other], sizes[other], box)
        return
    top, bottom, left, right = rows, 0, cols, 0
    for j in range(n):
        if j == own or not heard[j]:
            continue
        r0, c0 = corners[j, 0], corners[j, 1]
        r_lo, r_hi = max(0, -r0), min(sizes[j], rows - r0)
        c_lo, c_hi = max(0, -c0), min(sizes[j], cols - c0)
        for wi in range(r_lo, r_hi):
            base = (r0 + wi) * cols + c0
            for wj in range(c_lo, c_hi):
                misses[base + wj] *= 1.0 - windows[j, wi, wj]
        if r_lo < r_hi and c_lo < c_hi:
            top, bottom = min(top, r0 + r_lo), max(bottom, r0 + r_hi)
            left, right = min(left, c0 + c_lo), max(right, c0 + c_hi)
    for r in range(top, bottom):
        for c in range(left, right):
            k = r * cols + c
            plane[k] = 1.0 - misses[k]
            misses[k] = 1.0
    if top < bottom:
        box[0], box[1], box[2], box[3] = top, bottom, left, right
