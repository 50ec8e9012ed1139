"""Vehicle dynamics: the fixed-wing UAV and the street-bound UGV behind one protocol.

The UAV is :class:`UAVDynamics`. The UGV is :class:`RoadUGVDynamics` (``ugv.motion="road"``,
the paper's: cell centre to cell centre on the road graph of :mod:`tracking_env.roads`) or
:class:`UGVDynamics` (``ugv.motion="free"``: straight moves through free space), with the same
actions. Every vehicle type exposes :class:`Dynamics`, so a planner can roll any one
forward through a look-ahead tree without knowing which it holds. A state is a float64
array whose columns :attr:`~Dynamics.STATE_FIELDS` names; every method takes one
state ``(S,)`` or a batch ``(B, S)`` and works on the batch with numpy in one call.

The environment moves a team of these stock dynamics with :class:`TeamKernel`, one numba call
per step for every vehicle of every world; each vehicle type's move is one row function
(:func:`_uav_row`, :func:`_ugv_row`, :func:`_road_row`) that its own ``advance`` runs too.

Frame and units: north and east in metres with the origin at the grid centre, altitude in
metres, speeds in m/s, angles in radians. A heading is measured from north, clockwise
positive (east is ``pi/2``), and is kept in ``(-pi, pi]``.
"""

from __future__ import annotations

import math
from typing import ClassVar, Literal, Protocol, runtime_checkable

import numpy as np

from tracking_env._jit import jit
from tracking_env.city import City
from tracking_env.config import Config, ConfigError
from tracking_env.roads import ROAD_OFFSETS, road_graph
from tracking_env.visibility import Occluders


def wrap_angle(angle: np.ndarray | float) -> np.ndarray:
    """Angles (rad) wrapped into ``(-pi, pi]``, same shape as ``angle``."""
    return math.pi - np.mod(math.pi - np.asarray(angle, dtype=np.float64), 2.0 * math.pi)


@runtime_checkable
class Dynamics(Protocol):
    """What a planner or the environment needs to roll a vehicle forward.

    ``STATE_FIELDS`` names the state columns (north and east always come first).
    ``make_state`` builds the state of a vehicle at rest (for the UAV: in level flight) at a
    pose. ``step`` advances one state ``(S,)`` by an integer action, or a batch ``(B, S)`` by
    ``(B,)`` actions (a scalar action applies to every row), over ``dt`` seconds.
    ``advance`` is ``step`` of one state by one action in scalar arithmetic (the environment's
    hot path), returning the new state and whether the action was masked (the vehicle then
    stays in place).
    ``action_mask`` is ``(n_actions,)`` bool for one state and ``(B, n_actions)`` for a
    batch, for a step of ``dt`` seconds (default: the config's ``dt_s``). ``sample_start``
    draws a random legal start state from ``rng``. ``position`` is the horizontal position:
    ``(2,)`` (north, east) metres, or ``(B, 2)``.
    """

    STATE_FIELDS: ClassVar[tuple[str, ...]]

    @property
    def n_actions(self) -> int: ...

    def make_state(self, north: float, east: float, heading: float = 0.0) -> np.ndarray: ...

    def step(self, state: np.ndarray, action: int | np.ndarray, dt: float) -> np.ndarray: ...

    def advance(self, state: np.ndarray, action: int, dt: float) -> tuple[np.ndarray, bool]: ...

    def action_mask(self, state: np.ndarray, dt: float | None = None) -> np.ndarray: ...

    def sample_start(self, rng: np.random.Generator, city: City | None = None) -> np.ndarray: ...

    def position(self, state: np.ndarray) -> np.ndarray: ...


def _as_batch(state: np.ndarray, width: int) -> tuple[np.ndarray, bool]:
    """``(B, width)`` float64 rows of ``state`` and whether it was a single ``(width,)`` state."""
    arr = np.asarray(state, dtype=np.float64)
    if arr.shape == (width,):
        return arr.reshape(1, width), True
    if arr.ndim == 2 and arr.shape[1] == width:
        return arr, False
    raise ValueError(f"state must have shape ({width},) or (B, {width}), got {arr.shape}")


def _as_actions(action: int | np.ndarray, batch: int, n_actions: int) -> np.ndarray:
    """``(batch,)`` int64 action indices, checked to lie in ``[0, n_actions)``."""
    arr = np.asarray(action)
    if not np.issubdtype(arr.dtype, np.integer):
        raise TypeError(f"actions must be integers, got dtype {arr.dtype}")
    if arr.ndim == 0:
        arr = np.full(batch, int(arr), dtype=np.int64)
    elif arr.shape != (batch,):
        raise ValueError(f"actions must be a scalar or have shape ({batch},), got {arr.shape}")
    if arr.size and (arr.min() < 0 or arr.max() >= n_actions):
        raise ValueError(f"actions must lie in [0, {n_actions}), got {arr}")
    return arr.astype(np.int64, copy=False)


class UAVDynamics:
    """Fixed-wing UAV in coordinated turns at constant airspeed and altitude.

    State ``(6,)``: north (m), east (m), altitude (m), heading (rad, from north,
    clockwise), airspeed (m/s), roll (rad). Action ``k`` selects ``roll_angles_rad[k]``,
    held for the whole step; the state's roll becomes that angle. The equations are

        dnorth/dt = V cos(psi),  deast/dt = V sin(psi),  dpsi/dt = g tan(phi) / V,

    with V and altitude constant: the UAV cannot stop. With the roll held, the heading rate
    omega is constant and the path is a circular arc of radius V / omega (a straight line
    when phi = 0). :meth:`step` evaluates that arc in closed form,

        dnorth = V dt cos(psi + omega dt / 2) sinc(omega dt / 2),
        deast  = V dt sin(psi + omega dt / 2) sinc(omega dt / 2),

    with sinc(x) = sin(x) / x, which is exact for any ``dt`` (where sub-stepped integration
    would only approximate it) and has no division by a vanishing turn rate. Every action is
    always legal, and the UAV may fly outside the grid area.
    """

    STATE_FIELDS: ClassVar[tuple[str, ...]] = ("north", "east", "altitude", "heading", "airspeed", "roll")

    def __init__(self, config: Config, city: City) -> None:
        self.config = config
        self.city = city
        self.gravity_mps2 = config.uav.gravity_mps2
        #: ``(n_actions,)`` roll angle (rad) each action selects.
        self.roll_angles_rad = np.radians(np.asarray(config.uav.roll_angles_deg, dtype=np.float64))
        self._tan_roll = np.tan(self.roll_angles_rad)
        self._all_legal = np.ones(len(self.roll_angles_rad), dtype=bool)
        self._all_legal.flags.writeable = False

    @property
    def n_actions(self) -> int:
        """Number of roll angles to choose from."""
        return len(self.roll_angles_rad)

    def make_state(self, north: float, east: float, heading: float = 0.0) -> np.ndarray:
        """``(6,)`` level flight at (north, east) m, ``heading`` rad, configured altitude and airspeed."""
        uav = self.config.uav
        return np.array(
            [north, east, uav.altitude_m, float(wrap_angle(heading)), uav.speed_mps, 0.0], dtype=np.float64
        )

    def step(self, state: np.ndarray, action: int | np.ndarray, dt: float) -> np.ndarray:
        """The state(s) after flying ``dt`` seconds at the selected roll angle(s).

        Args:
            state: ``(6,)`` or ``(B, 6)``; airspeed must be positive.
            action: roll index, a scalar or ``(B,)`` integers in ``[0, n_actions)``.
            dt: duration (s).

        Returns:
            A new array of the shape of ``state``.
        """
        if isinstance(action, (int, np.integer)) and np.shape(state) == (6,):
            return self.advance(np.asarray(state, dtype=np.float64), int(action), dt)[0]
        rows, single = _as_batch(state, 6)
        actions = _as_actions(action, len(rows), self.n_actions)
        heading, speed = rows[:, 3], rows[:, 4]
        turn = self.gravity_mps2 * self._tan_roll[actions] / speed * dt
        mid = heading + 0.5 * turn
        chord = speed * dt * np.sinc(turn / (2.0 * math.pi))
        out = rows.copy()
        out[:, 0] += chord * np.cos(mid)
        out[:, 1] += chord * np.sin(mid)
        out[:, 3] = wrap_angle(heading + turn)
        out[:, 5] = self.roll_angles_rad[actions]
        return out[0] if single else out

    def advance(self, state: np.ndarray, action: int, dt: float) -> tuple[np.ndarray, bool]:
        """:meth:`step` of one ``(6,)`` state by one action, and False: no UAV action is masked."""
        if not 0 <= action < self.n_actions:
            raise ValueError(f"actions must lie in [0, {self.n_actions}), got {action}")
        moved = np.empty(6)
        _uav_row(
            np.asarray(state, dtype=np.float64),
            int(action),
            self._tan_roll,
            self.roll_angles_rad,
            float(self.gravity_mps2),
            float(dt),
            moved,
        )
        return moved, False

    def advance_batch(
        self, states: np.ndarray, actions: np.ndarray, dt: float, legal: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`advance` of M states at once in one numba kernel (the batched worlds' path).

        Args:
            states: (M, 6) float64.
            actions: (M,) int64, each in ``[0, n_actions)`` (not checked here).
            dt: duration (s).
            legal: unused (every UAV action is legal).

        Returns:
            ``(moved, blocked)``: (M, 6) float64 new states and (M,) bool, all False.
        """
        out = np.empty_like(states)
        _uav_advance_batch(states, actions, self._tan_roll, self.roll_angles_rad, self.gravity_mps2, dt, out)
        return out, np.zeros(len(states), dtype=bool)

    def legal_moves(self, states: np.ndarray, dt: float | None = None) -> np.ndarray:
        """(M, n_actions) bool legality at (M, 6) ``states``: all True."""
        return np.ones((len(states), self.n_actions), dtype=bool)

    def action_mask(self, state: np.ndarray, dt: float | None = None) -> np.ndarray:
        """All True: ``(n_actions,)`` for a state ``(6,)``, ``(B, n_actions)`` for a batch (any ``dt``)."""
        if np.shape(state) == (6,):
            return self._all_legal
        rows, single = _as_batch(state, 6)
        mask = np.ones((len(rows), self.n_actions), dtype=bool)
        return mask[0] if single else mask

    def sample_start(self, rng: np.random.Generator, city: City | None = None) -> np.ndarray:
        """A ``(6,)`` start: position uniform over the grid area of ``city`` (default: this
        dynamics' city), heading uniform in ``(-pi, pi]``, configured altitude and airspeed,
        roll 0."""
        half_n, half_e = (city or self.city).grid.half_extent_m
        north = rng.uniform(-half_n, half_n)
        east = rng.uniform(-half_e, half_e)
        return self.make_state(north, east, rng.uniform(-math.pi, math.pi))

    def position(self, state: np.ndarray) -> np.ndarray:
        """(north, east) metres: ``(2,)`` for a state, ``(B, 2)`` for a batch."""
        rows, single = _as_batch(state, 6)
        return rows[0, :2].copy() if single else rows[:, :2].copy()


#: UGV move directions as unit (north, east) vectors, indexed by action: stay, N, E, S, W,
#: NE, SE, SW, NW.
UGV_DIRECTIONS: np.ndarray = np.array(
    [(0.0, 0.0), (1.0, 0.0), (0.0, 1.0), (-1.0, 0.0), (0.0, -1.0)]
    + [(s * math.sqrt(0.5), t * math.sqrt(0.5)) for s, t in ((1, 1), (-1, 1), (-1, -1), (1, -1))],
    dtype=np.float64,
)
UGV_ACTION_NAMES: tuple[str, ...] = ("stay", "N", "E", "S", "W", "NE", "SE", "SW", "NW")


class UGVDynamics:
    """Ground vehicle moving in straight steps through free space.

    State ``(4,)``: north (m), east (m), heading (rad, from north, clockwise), speed (m/s,
    that of the last step: the configured speed after a move, 0 after staying). Actions are
    ``UGV_ACTION_NAMES[:n_actions]``: 0 stay, 1 N, 2 E, 3 S, 4 W, and with connectivity 8
    also 5 NE, 6 SE, 7 SW, 8 NW. A move covers ``speed_mps * dt`` metres along its unit
    direction (diagonals too). It is legal when the segment's exact distance to every
    building footprint is larger than ``clearance_m`` (the test :meth:`City.segment_free` makes
    with shapely, here a numba kernel over the footprint edges) and it ends inside the grid
    area; staying is always legal. A blocked move sent anyway leaves the vehicle where it is,
    with speed 0 and the heading unchanged.

    A move's legality depends only on the position (and the step length), and the vehicle
    lives on a lattice (its start plus multiples of the move vectors), so masks are cached
    per instance, keyed by the position rounded to a micrometre and by ``dt``. Two positions
    closer than that share a mask. The cache keeps at most ``max_cached_masks`` entries,
    dropping the oldest first; cached masks are read-only arrays.
    """

    STATE_FIELDS: ClassVar[tuple[str, ...]] = ("north", "east", "heading", "speed")

    def __init__(self, config: Config, city: City, max_cached_masks: int = 1 << 16) -> None:
        self.config = config
        self.city = city
        self.speed_mps = config.ugv.speed_mps
        self.clearance_m = config.ugv.clearance_m
        if max_cached_masks < 1:
            raise ValueError(f"max_cached_masks={max_cached_masks} must be at least 1")
        self.max_cached_masks = max_cached_masks
        n = 1 + config.ugv.connectivity
        #: ``(n_actions, 2)`` unit (north, east) direction of each action (zero for stay).
        self.directions = UGV_DIRECTIONS[:n]
        #: ``(n_actions,)`` heading (rad) after each move (unused for stay).
        self.move_headings = wrap_angle(np.arctan2(self.directions[:, 1], self.directions[:, 0]))
        self._direction_tuples = [tuple(d) for d in self.directions.tolist()]
        self._heading_list = self.move_headings.tolist()
        self._occluders = Occluders.from_city(city)
        self._masks: dict[tuple[int, int, float], np.ndarray] = {}

    @property
    def n_actions(self) -> int:
        """5 with connectivity 4, 9 with connectivity 8."""
        return len(self.directions)

    @property
    def n_cached_masks(self) -> int:
        """Number of masks held in the cache (at most ``max_cached_masks``)."""
        return len(self._masks)

    def make_state(self, north: float, east: float, heading: float = 0.0) -> np.ndarray:
        """``(4,)`` at rest (speed 0) at (north, east) m facing ``heading`` rad; not checked for
        free space (see :meth:`sample_start` for a legal random start)."""
        return np.array([north, east, float(wrap_angle(heading)), 0.0], dtype=np.float64)

    def step(self, state: np.ndarray, action: int | np.ndarray, dt: float) -> np.ndarray:
        """The state(s) after one move (or a stay) lasting ``dt`` seconds.

        Args:
            state: ``(4,)`` or ``(B, 4)``.
            action: a scalar or ``(B,)`` integers in ``[0, n_actions)``.
            dt: duration (s); a move covers ``speed_mps * dt`` metres.

        Returns:
            A new array of the shape of ``state``; rows whose move is blocked keep their
            position and heading and get speed 0.
        """
        if isinstance(action, (int, np.integer)) and np.shape(state) == (4,):
            return self.advance(np.asarray(state, dtype=np.float64), int(action), dt)[0]
        rows, single = _as_batch(state, 4)
        actions = _as_actions(action, len(rows), self.n_actions)
        legal = np.stack(self._lookup(rows[:, :2], dt))[np.arange(len(rows)), actions]
        moving = legal & (actions != 0)
        out = rows.copy()
        go = actions[moving]
        out[moving, :2] += self.speed_mps * dt * self.directions[go]
        out[moving, 2] = self.move_headings[go]
        out[:, 3] = np.where(moving, self.speed_mps, 0.0)
        return out[0] if single else out

    def advance(self, state: np.ndarray, action: int, dt: float) -> tuple[np.ndarray, bool]:
        """:meth:`step` of one ``(4,)`` state by one action with a cached mask, and whether the
        move was masked (the UGV then stays, with speed 0)."""
        if not 0 <= action < self.n_actions:
            raise ValueError(f"actions must lie in [0, {self.n_actions}), got {action}")
        north, east, heading = float(state[0]), float(state[1]), float(state[2])
        if action == 0:
            return np.array([north, east, heading, 0.0]), False
        if not self.action_mask(state, dt)[action]:
            return np.array([north, east, heading, 0.0]), True
        d_north, d_east = self._direction_tuples[action]
        length = self.speed_mps * dt
        moved = [north + length * d_north, east + length * d_east, self._heading_list[action], self.speed_mps]
        return np.array(moved), False

    def advance_batch(
        self, states: np.ndarray, actions: np.ndarray, dt: float, legal: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`advance` of M states at once (the batched worlds' path), legality from
        :meth:`legal_moves`.

        Args:
            states: (M, 4) float64.
            actions: (M,) int64, each in ``[0, n_actions)`` (not checked here).
            dt: duration (s).
            legal: optional (M, n_actions) bool :meth:`legal_moves` of ``states`` for ``dt``,
                when the caller has it already.

        Returns:
            ``(moved, blocked)``: (M, 4) float64 new states and (M,) bool, True where the move
            was masked (the UGV stays, with speed 0).
        """
        if legal is None:
            legal = self.legal_moves(states, dt)
        out = np.empty_like(states)
        blocked = np.empty(len(states), dtype=bool)
        _ugv_advance_batch(
            states, actions, legal, self.directions, self.move_headings, self.speed_mps, dt, out, blocked
        )
        return out, blocked

    def legal_moves(self, states: np.ndarray, dt: float | None = None) -> np.ndarray:
        """(M, n_actions) bool legality of every move from (M, 4) ``states``, computed by the
        geometry kernel without the mask cache (the batched worlds' path; the cache holds the
        same kernel's results)."""
        step_s = self.config.dt_s if dt is None else dt
        return self._compute_masks(np.ascontiguousarray(states[:, :2]), step_s)

    def action_mask(self, state: np.ndarray, dt: float | None = None) -> np.ndarray:
        """Legal actions: ``(n_actions,)`` bool for a state ``(4,)``, ``(B, n_actions)`` for a batch.

        ``dt`` (s) sets the move length ``speed_mps * dt``; default: the config's ``dt_s``. The
        single-state result is the cached read-only array.
        """
        step_s = self.config.dt_s if dt is None else dt
        arr = np.asarray(state, dtype=np.float64)
        if arr.shape == (4,):
            north, east = arr[:2].tolist()
            mask = self._masks.get((round(north * 1e6), round(east * 1e6), step_s))
            return mask if mask is not None else self._lookup(arr[None, :2], step_s)[0]
        rows, _ = _as_batch(arr, 4)
        return np.stack(self._lookup(rows[:, :2], step_s))

    def _lookup(self, positions: np.ndarray, dt: float) -> list[np.ndarray]:
        """The ``(n_actions,)`` masks at ``(M, 2)`` positions, from the cache or computed and stored."""
        keys = [(n, e, dt) for n, e in np.round(positions * 1e6).astype(np.int64).tolist()]
        found = [self._masks.get(key) for key in keys]
        missing = [i for i, mask in enumerate(found) if mask is None]
        if missing:
            computed = self._compute_masks(positions[missing], dt)
            for i, mask in zip(missing, computed, strict=True):
                mask.flags.writeable = False
                found[i] = mask
                if len(self._masks) >= self.max_cached_masks:
                    del self._masks[next(iter(self._masks))]
                self._masks[keys[i]] = mask
        return [mask for mask in found if mask is not None]

    def _compute_masks(self, positions: np.ndarray, dt: float) -> np.ndarray:
        """``(M, n_actions)`` legality of every move from ``(M, 2)`` positions, from the geometry."""
        occ = self._occluders
        half_north, half_east = self.city.grid.half_extent_m
        moves = self.speed_mps * dt * self.directions
        return _move_masks(
            np.ascontiguousarray(positions, dtype=np.float64),
            moves,
            half_north,
            half_east,
            occ.edges,
            occ.edge_offsets,
            occ.bboxes,
            self.clearance_m,
        )

    def sample_start(self, rng: np.random.Generator, city: City | None = None) -> np.ndarray:
        """A ``(4,)`` start: position uniform over the free space of ``city`` (default: this
        dynamics' city) keeping ``clearance_m`` from buildings and outside the courtyards that
        buildings enclose (a UGV there could never leave), by rejection sampling of uniform
        points of the grid area; heading 0, speed 0.

        Raises:
            RuntimeError: no free point found in 100 batches of 64 draws.
        """
        city = city or self.city
        half_n, half_e = city.grid.half_extent_m
        for _ in range(100):
            points = rng.uniform((-half_n, -half_e), (half_n, half_e), size=(64, 2))
            free = np.flatnonzero(city.points_free(points, self.clearance_m) & ~city.in_courtyard(points))
            if free.size:
                north, east = points[free[0]]
                return self.make_state(north, east)
        raise RuntimeError(f"no point of the map keeps {self.clearance_m} m from every building")

    def position(self, state: np.ndarray) -> np.ndarray:
        """(north, east) metres: ``(2,)`` for a state, ``(B, 2)`` for a batch."""
        rows, single = _as_batch(state, 4)
        return rows[0, :2].copy() if single else rows[:, :2].copy()


class RoadUGVDynamics:
    """Ground vehicle on the road graph, cell centre to cell centre: the paper's UGV.

    The paper's UGV "can only move along the roads", decomposed into cells, and the children of
    its look-ahead tree are "the centres of the neighbouring cells" (Section III, Eq. 9, Fig. 5).
    The roads are the :class:`~tracking_env.roads.RoadGraph` of the config on the map (see
    :mod:`tracking_env.roads`: on the blocks layout, the streets of the full layout, so height
    and density sweeps do not change them).

    State ``(4,)`` as :class:`UGVDynamics`: north (m), east (m), heading (rad, from north,
    clockwise), speed (m/s of the last step: the move's length over ``dt``, 0 after staying).
    The position is always the centre of a road cell. Actions are those of
    :class:`UGVDynamics`, ``UGV_ACTION_NAMES[:n_actions]``: 0 stay, 1 N, 2 E, 3 S, 4 W, and with
    connectivity 8 also 5 NE, 6 SE, 7 SW, 8 NW, so the action space is the same for both
    motions. Move a goes to the neighbouring cell in its direction (one cell side, 5 m by
    default, or a diagonal, 7.07 m) and is legal when the road graph has that move (both cells
    are roads and the segment between their centres keeps ``clearance_m`` from every wall)
    and its length is at most ``speed_mps * dt`` (8 m at 4 m/s over 2 s: one cell per step).
    Staying is always legal. A blocked move sent anyway leaves the vehicle where it is, with
    speed 0 and the heading unchanged.

    :meth:`make_state` snaps a pose to the nearest road cell centre (:meth:`RoadGraph.snap`:
    among the cell holding the point and its neighbours; a tie goes to the cell holding the
    point). States passed to :meth:`step`, :meth:`advance` and :meth:`action_mask` must lie at
    a road cell centre (within a micrometre). The move is the row function :func:`_road_row`
    of the fused :class:`TeamKernel`; :meth:`advance` and :meth:`step` call it.

    Raises:
        ConfigError: ``speed_mps * dt_s`` is shorter than a cell side: the vehicle could never
            reach a neighbouring cell.
        MapError: the map has no road cell.
    """

    STATE_FIELDS: ClassVar[tuple[str, ...]] = ("north", "east", "heading", "speed")

    def __init__(self, config: Config, city: City) -> None:
        self.config = config
        self.city = city
        self.speed_mps = config.ugv.speed_mps
        reach = self.speed_mps * config.dt_s
        if reach < city.grid.cell_size_m:
            raise ConfigError(
                f"ugv.speed_mps={self.speed_mps} over dt_s={config.dt_s} covers {reach} m, less than a "
                f"cell (grid.cell_size_m={city.grid.cell_size_m}): with ugv.motion='road' the UGV could "
                "never move; raise the speed or use ugv.motion='free'"
            )
        #: The road cells and the moves between them.
        self.roads = road_graph(config, city)
        self.grid = city.grid
        n = 1 + config.ugv.connectivity
        #: ``(n_actions, 2)`` (d_row, d_col) of each action.
        self.offsets = ROAD_OFFSETS[:n]
        #: ``(n_actions,)`` length (m) of each move (0 for stay).
        self.lengths_m = self.roads.lengths_m[:n]
        #: ``(n_actions,)`` heading (rad) after each move (unused for stay).
        self.move_headings = wrap_angle(np.arctan2(self.offsets[:, 1], self.offsets[:, 0]))
        self._road_cells = np.flatnonzero(self.roads.cells)
        self._tables: dict[float, np.ndarray] = {}

    @property
    def n_actions(self) -> int:
        """5 with connectivity 4, 9 with connectivity 8."""
        return len(self.offsets)

    def make_state(self, north: float, east: float, heading: float = 0.0) -> np.ndarray:
        """``(4,)`` at rest (speed 0) at the road cell centre nearest (north, east) m, facing
        ``heading`` rad.

        Raises:
            ValueError: no road cell within one cell of the point.
        """
        row, col = self.roads.snap(float(north), float(east))
        cn, ce = self.grid.centre_of(row, col).tolist()
        return np.array([cn, ce, float(wrap_angle(heading)), 0.0], dtype=np.float64)

    def table(self, dt: float | None = None) -> np.ndarray:
        """``(rows, cols, n_actions)`` read-only legality of every action from every cell for a
        step of ``dt`` seconds (default: the config's ``dt_s``); all False off the roads."""
        step_s = self.config.dt_s if dt is None else float(dt)
        table = self._tables.get(step_s)
        if table is None:
            reach = self.lengths_m <= self.speed_mps * step_s + 1e-9
            table = self.roads.moves[..., : self.n_actions] & reach
            table.flags.writeable = False
            self._tables[step_s] = table
        return table

    def _cell(self, north: float, east: float) -> tuple[int, int]:
        """(row, col) of the road cell at whose centre (north, east) m lies (:func:`_road_cell`).

        Raises:
            ValueError: (north, east) is not at a road cell centre.
        """
        flat = _road_cell(north, east, self.table(), self.grid.cell_size_m)
        if flat < 0:
            _off_road(north, east)
        return divmod(flat, self.grid.cols)

    def _cells(self, positions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(row, col) int arrays of the road cells at whose centres the ``(M, 2)`` positions lie.

        Raises:
            ValueError: a position is not at a road cell centre.
        """
        flat = np.empty(len(positions), dtype=np.int64)
        _road_cells(positions, self.table(), self.grid.cell_size_m, flat)
        bad = np.flatnonzero(flat < 0)
        if bad.size:
            _off_road(*positions[bad[0]].tolist())
        return np.divmod(flat, self.grid.cols)

    def step(self, state: np.ndarray, action: int | np.ndarray, dt: float) -> np.ndarray:
        """The state(s) after one move (or a stay) lasting ``dt`` seconds.

        Args:
            state: ``(4,)`` or ``(B, 4)``, at road cell centres.
            action: a scalar or ``(B,)`` integers in ``[0, n_actions)``.
            dt: duration (s); a move is legal only if ``speed_mps * dt`` reaches its cell.

        Returns:
            A new array of the shape of ``state``; rows whose move is blocked keep their
            position and heading and get speed 0.
        """
        if isinstance(action, (int, np.integer)) and np.shape(state) == (4,):
            return self.advance(np.asarray(state, dtype=np.float64), int(action), dt)[0]
        rows, single = _as_batch(state, 4)
        actions = _as_actions(action, len(rows), self.n_actions)
        out, _ = self.advance_batch(rows, actions, dt)
        return out[0] if single else out

    def advance(self, state: np.ndarray, action: int, dt: float) -> tuple[np.ndarray, bool]:
        """:meth:`step` of one ``(4,)`` state by one action (the row function :func:`_road_row` of
        the fused team kernel), and whether the move was masked (the UGV then stays, with speed 0).

        Raises:
            ValueError: an action outside ``[0, n_actions)``, or a state not at a road cell centre.
        """
        if not 0 <= action < self.n_actions:
            raise ValueError(f"actions must lie in [0, {self.n_actions}), got {action}")
        state = np.asarray(state, dtype=np.float64)
        moved = np.empty(4)
        code = _road_row(state, int(action), *self._row_args(dt), float(dt), moved)
        if code == _OFF_ROAD:
            _off_road(float(state[0]), float(state[1]))
        return moved, code == _MASKED

    def advance_batch(
        self, states: np.ndarray, actions: np.ndarray, dt: float, legal: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`advance` of M states at once in one numba kernel.

        Args:
            states: (M, 4) float64, at road cell centres.
            actions: (M,) int64, each in ``[0, n_actions)`` (not checked here).
            dt: duration (s).
            legal: unused (the kernel reads the road graph's :meth:`table`).

        Returns:
            ``(moved, blocked)``: (M, 4) float64 new states and (M,) bool, True where the move
            was masked (the UGV stays, with speed 0).

        Raises:
            ValueError: a state not at a road cell centre.
        """
        states = np.asarray(states, dtype=np.float64)
        out = np.empty((len(states), 4))
        codes = np.empty(len(states), dtype=np.int64)
        _road_advance_batch(states, actions, *self._row_args(dt), float(dt), out, codes)
        bad = np.flatnonzero(codes == _OFF_ROAD)
        if bad.size:
            _off_road(*states[bad[0], :2].tolist())
        return out, codes == _MASKED

    def _row_args(self, dt: float | None) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, float]:
        """The road arguments of :func:`_road_row` for a step of ``dt`` seconds: the
        :meth:`table`, the move offsets, headings and lengths, and the cell side (m)."""
        return self.table(dt), self.offsets, self.move_headings, self.lengths_m, self.grid.cell_size_m

    def legal_moves(self, states: np.ndarray, dt: float | None = None) -> np.ndarray:
        """(M, n_actions) bool legality of every move from (M, 4) ``states`` at road cell centres."""
        r, c = self._cells(np.asarray(states, dtype=np.float64)[:, :2])
        return self.table(dt)[r, c]

    def action_mask(self, state: np.ndarray, dt: float | None = None) -> np.ndarray:
        """Legal actions: ``(n_actions,)`` bool (read-only) for a state ``(4,)``, ``(B, n_actions)``
        for a batch, for a step of ``dt`` seconds (default: the config's ``dt_s``)."""
        arr = np.asarray(state, dtype=np.float64)
        if arr.shape == (4,):
            return self.table(dt)[self._cell(float(arr[0]), float(arr[1]))]
        rows, _ = _as_batch(arr, 4)
        return self.legal_moves(rows, dt)

    def sample_start(self, rng: np.random.Generator, city: City | None = None) -> np.ndarray:
        """A ``(4,)`` start at the centre of a road cell drawn uniformly (one draw of ``rng``);
        heading 0, speed 0. The roads are this dynamics' own (fixed by the config's layout):
        ``city`` is accepted for the :class:`Dynamics` protocol and must share their grid."""
        if city is not None and city.grid != self.grid:
            raise ValueError(f"city grid {city.grid} differs from the road graph's grid {self.grid}")
        row, col = divmod(int(self._road_cells[rng.integers(len(self._road_cells))]), self.grid.cols)
        north, east = self.grid.centre_of(row, col).tolist()
        return self.make_state(north, east)

    def position(self, state: np.ndarray) -> np.ndarray:
        """(north, east) metres: ``(2,)`` for a state, ``(B, 2)`` for a batch."""
        rows, single = _as_batch(state, 4)
        return rows[0, :2].copy() if single else rows[:, :2].copy()


@jit
def _point_segment_distance(px: float, py: float, ax: float, ay: float, bx: float, by: float) -> float:
    """Distance from point p to the segment ab, in the arithmetic of GEOS (shapely's engine),
    so that the kernel and :meth:`City.segment_free` agree even on exact ties."""
    if ax == bx and ay == by:
        return math.hypot(px - ax, py - ay)
    length2 = (bx - ax) * (bx - ax) + (by - ay) * (by - ay)
    r = ((px - ax) * (bx - ax) + (py - ay) * (by - ay)) / length2
    if r <= 0.0:
        return math.hypot(px - ax, py - ay)
    if r >= 1.0:
        return math.hypot(px - bx, py - by)
    s = ((ay - py) * (bx - ax) - (ax - px) * (by - ay)) / length2
    return abs(s) * math.sqrt(length2)


@jit
def _segment_clear(
    px: float,
    py: float,
    qx: float,
    qy: float,
    edges: np.ndarray,
    offsets: np.ndarray,
    bboxes: np.ndarray,
    clearance_m: float,
) -> bool:
    """Whether the segment p -> q lies farther than ``clearance_m`` from every footprint.

    ``edges``, ``offsets`` and ``bboxes`` are the footprints of
    :class:`~tracking_env.visibility.Occluders`. Two segments that do not cross are closest
    at an endpoint of one of them; a segment clear of every edge of a footprint is inside it
    when its start is (even-odd rule over every ring, holes included).
    """
    for b in range(bboxes.shape[0]):
        if (
            max(px, qx) < bboxes[b, 0] - clearance_m
            or min(px, qx) > bboxes[b, 2] + clearance_m
            or max(py, qy) < bboxes[b, 1] - clearance_m
            or min(py, qy) > bboxes[b, 3] + clearance_m
        ):
            continue
        inside = False
        for e in range(offsets[b], offsets[b + 1]):
            ax, ay, bx, by = edges[e, 0], edges[e, 1], edges[e, 2], edges[e, 3]
            side_a = (qx - px) * (ay - py) - (qy - py) * (ax - px)
            side_b = (qx - px) * (by - py) - (qy - py) * (bx - px)
            side_p = (bx - ax) * (py - ay) - (by - ay) * (px - ax)
            side_q = (bx - ax) * (qy - ay) - (by - ay) * (qx - ax)
            if side_a * side_b < 0.0 and side_p * side_q < 0.0:
                return False
            distance = min(
                _point_segment_distance(px, py, ax, ay, bx, by),
                _point_segment_distance(qx, qy, ax, ay, bx, by),
                _point_segment_distance(ax, ay, px, py, qx, qy),
                _point_segment_distance(bx, by, px, py, qx, qy),
            )
            if distance <= clearance_m:
                return False
            if (ay > py) != (by > py) and px < ax + (py - ay) * (bx - ax) / (by - ay):
                inside = not inside
        if inside:
            return False
    return True


@jit
def _segments_clear(
    starts: np.ndarray,
    ends: np.ndarray,
    edges: np.ndarray,
    offsets: np.ndarray,
    bboxes: np.ndarray,
    clearance_m: float,
) -> np.ndarray:
    """(M,) bool :func:`_segment_clear` of the segments ``starts[m] -> ends[m]`` ((M, 2) each)."""
    out = np.empty(starts.shape[0], dtype=np.bool_)
    for m in range(starts.shape[0]):
        out[m] = _segment_clear(
            starts[m, 0], starts[m, 1], ends[m, 0], ends[m, 1], edges, offsets, bboxes, clearance_m
        )
    return out


@jit
def _move_masks(
    positions: np.ndarray,
    moves: np.ndarray,
    half_north: float,
    half_east: float,
    edges: np.ndarray,
    offsets: np.ndarray,
    bboxes: np.ndarray,
    clearance_m: float,
) -> np.ndarray:
    """(M, A) bool legality of the (A, 2) displacement ``moves`` (m) from (M, 2) ``positions``:
    the end inside the area and the segment clear (:func:`_segment_clear`); a zero move is
    always legal."""
    out = np.empty((positions.shape[0], moves.shape[0]), dtype=np.bool_)
    for m in range(positions.shape[0]):
        px, py = positions[m, 0], positions[m, 1]
        for a in range(moves.shape[0]):
            qx, qy = px + moves[a, 0], py + moves[a, 1]
            if moves[a, 0] == 0.0 and moves[a, 1] == 0.0:
                out[m, a] = True
            else:
                out[m, a] = (
                    abs(qx) <= half_north
                    and abs(qy) <= half_east
                    and _segment_clear(px, py, qx, qy, edges, offsets, bboxes, clearance_m)
                )
    return out


@jit
def _uav_advance_batch(
    states: np.ndarray,
    actions: np.ndarray,
    tan_roll: np.ndarray,
    roll_rad: np.ndarray,
    gravity: float,
    dt: float,
    out: np.ndarray,
) -> None:
    """Write into ``out`` (M, 6) the UAV states (M, 6) after ``dt`` s at roll ``actions`` (M,),
    the arithmetic of :meth:`UAVDynamics.advance`."""
    for m in range(states.shape[0]):
        _uav_row(states[m], actions[m], tan_roll, roll_rad, gravity, dt, out[m])


@jit
def _ugv_advance_batch(
    states: np.ndarray,
    actions: np.ndarray,
    legal: np.ndarray,
    directions: np.ndarray,
    headings: np.ndarray,
    speed: float,
    dt: float,
    out: np.ndarray,
    blocked: np.ndarray,
) -> None:
    """Write into ``out`` (M, 4) the UGV states (M, 4) after the moves ``actions`` (M,) legal per
    ``legal`` (M, A), and into ``blocked`` (M,) the masked moves, as :meth:`UGVDynamics.advance`."""
    for m in range(states.shape[0]):
        blocked[m] = _ugv_row(states[m], actions[m], legal[m], directions, headings, speed, dt, out[m])


#: Row kinds of :class:`TeamKernel`: a UAV, a free-space UGV, a road-graph UGV.
UAV_ROW, FREE_UGV_ROW, ROAD_UGV_ROW = 0, 1, 2
#: What :func:`_road_row` returns besides 0 (moved or stayed): the move was masked (the UGV
#: stays, with speed 0), or the state is not at a road cell centre.
_MASKED, _OFF_ROAD = 1, 2


def _off_road(north: float, east: float) -> None:
    """Raise the error of a road-bound UGV state that is not at a road cell centre."""
    raise ValueError(
        f"a road-bound UGV must be at a road cell centre, got (north {north}, east {east}): "
        "build its state with make_state, which snaps to the nearest road cell"
    )


def _read_only(arr: np.ndarray) -> np.ndarray:
    """``arr`` made read-only (so that a placeholder has the numba type of the array it stands for)."""
    arr.flags.writeable = False
    return arr


class TeamKernel:
    """Every vehicle of B worlds moved, and its next legal actions found, in one numba call.

    For a team of the stock dynamics, :class:`UAVDynamics` and one UGV type,
    :class:`UGVDynamics` or :class:`RoadUGVDynamics` (the hot path of every world step). Each
    vehicle row runs the row function of its dynamics, the very code of their ``advance``:
    :func:`_uav_row`; :func:`_ugv_row` for the free-space UGV, its legality that of
    :meth:`UGVDynamics.legal_moves`; :func:`_road_row` for the road-graph UGV, its legality read
    from :meth:`RoadUGVDynamics.table`. Vehicle rows are (B, N, 6), UGV rows padded with zeros;
    masks are (B, N, A) bool with A the team's largest action count, padded with False.

    Args:
        uav: the UAVs' dynamics.
        ugv: the UGVs' dynamics, or None for a team without UGVs.
        is_uav: (N,) bool, which vehicles are UAVs (agent order).
        dt: step duration (s).
    """

    def __init__(
        self, uav: UAVDynamics, ugv: UGVDynamics | RoadUGVDynamics | None, is_uav: np.ndarray, dt: float
    ) -> None:
        self.is_uav = np.asarray(is_uav, dtype=np.bool_)
        if ugv is None and not self.is_uav.all():
            raise ValueError("a team with UGVs needs their dynamics: ugv is None")
        self.dt = float(dt)
        road = isinstance(ugv, RoadUGVDynamics)
        #: (N,) int64 row kind of each vehicle (:data:`UAV_ROW`, :data:`FREE_UGV_ROW`, :data:`ROAD_UGV_ROW`).
        self.row_kinds = np.where(self.is_uav, UAV_ROW, ROAD_UGV_ROW if road else FREE_UGV_ROW).astype(
            np.int64
        )
        counts = [uav.n_actions if flag else ugv.n_actions for flag in self.is_uav.tolist()]  # type: ignore[union-attr]
        self.n_actions = max(counts, default=uav.n_actions)
        self._uav = (uav._tan_roll, uav.roll_angles_rad, float(uav.gravity_mps2))
        self._n_uav_actions = uav.n_actions
        if isinstance(ugv, UGVDynamics):
            half_north, half_east = ugv.city.grid.half_extent_m
            occ = ugv._occluders
            self._free = (ugv.directions, ugv.move_headings, float(ugv.speed_mps))
            self._geometry = (
                ugv.speed_mps * self.dt * ugv.directions,
                half_north,
                half_east,
                occ.edges,
                occ.edge_offsets,
                occ.bboxes,
                float(ugv.clearance_m),
            )
        else:
            empty = Occluders.from_buildings([])
            self._free = (np.zeros((1, 2)), np.zeros(1), 0.0)
            self._geometry = (np.zeros((0, 2)), 0.0, 0.0, empty.edges, empty.edge_offsets, empty.bboxes, 0.0)
        if isinstance(ugv, RoadUGVDynamics):
            self._road = ugv._row_args(self.dt)
        else:
            self._road = (
                _read_only(np.zeros((1, 1, 1), dtype=np.bool_)),
                ROAD_OFFSETS[:1],
                np.zeros(1),
                np.zeros(1),
                1.0,
            )
        # The constant arguments of :func:`_step_team`, in its order.
        self._step_args = (
            self._n_uav_actions,
            *self._uav,
            *self._free,
            *self._geometry,
            *self._road,
            self.dt,
        )

    def advance(
        self, vehicles: np.ndarray, actions: np.ndarray, legal: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """(B, N, 6) moved vehicles and (B, N) blocked flags under (B, N) int64 ``actions``,
        ``legal`` (B, N, A) the legal actions at ``vehicles`` (read for free-space UGV rows; a
        road UGV row reads its road graph).

        Raises:
            ValueError: a road UGV row not at a road cell centre.
        """
        out = np.zeros_like(vehicles)
        blocked = np.empty(actions.shape, dtype=np.bool_)
        bad = _advance_team(
            vehicles,
            actions,
            self.row_kinds,
            legal,
            *self._uav,
            *self._free,
            *self._road,
            self.dt,
            out,
            blocked,
        )
        if bad >= 0:
            _off_road(*vehicles.reshape(-1, vehicles.shape[-1])[bad, :2].tolist())
        return out, blocked

    def step(
        self, vehicles: np.ndarray, actions: np.ndarray, legal: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`advance` and the :meth:`masks` at the moved vehicles, in one numba call: (B, N, 6)
        moved vehicles, (B, N) blocked flags and (B, N, A) legal actions at the new poses.

        Raises:
            ValueError: a road UGV row not at a road cell centre.
        """
        out = np.zeros(vehicles.shape)
        blocked = np.empty(actions.shape, dtype=np.bool_)
        masks = np.zeros((*vehicles.shape[:2], self.n_actions), dtype=np.bool_)
        bad = _step_team(vehicles, actions, self.row_kinds, legal, *self._step_args, out, blocked, masks)
        if bad >= 0:
            _off_road(*vehicles.reshape(-1, vehicles.shape[-1])[bad, :2].tolist())
        return out, blocked, masks

    def masks(self, vehicles: np.ndarray) -> np.ndarray:
        """(B, N, A) bool legal actions at (B, N, 6) ``vehicles``.

        Raises:
            ValueError: a road UGV row not at a road cell centre.
        """
        out = np.zeros((*vehicles.shape[:2], self.n_actions), dtype=np.bool_)
        table, cell_size = self._road[0], self._road[4]
        bad = _team_masks(
            vehicles, self.row_kinds, self._n_uav_actions, *self._geometry, table, cell_size, out
        )
        if bad >= 0:
            _off_road(*vehicles.reshape(-1, vehicles.shape[-1])[bad, :2].tolist())
        return out


@jit
def _uav_row(
    src: np.ndarray,
    action: int,
    tan_roll: np.ndarray,
    roll_rad: np.ndarray,
    gravity: float,
    dt: float,
    out: np.ndarray,
) -> None:
    """One UAV state (6,) after ``dt`` s at roll ``action``, into ``out`` (6,)."""
    heading = src[3]
    speed = src[4]
    turn = gravity * tan_roll[action] / speed * dt
    half = 0.5 * turn
    chord = speed * dt * (math.sin(half) / half if half != 0.0 else 1.0)
    mid = heading + half
    new_heading = math.pi - np.fmod(math.pi - (heading + turn), 2.0 * math.pi)
    if new_heading > math.pi:
        new_heading -= 2.0 * math.pi
    elif new_heading <= -math.pi:
        new_heading += 2.0 * math.pi
    out[0] = src[0] + chord * math.cos(mid)
    out[1] = src[1] + chord * math.sin(mid)
    out[2] = src[2]
    out[3] = new_heading
    out[4] = speed
    out[5] = roll_rad[action]


@jit
def _ugv_row(
    src: np.ndarray,
    action: int,
    legal: np.ndarray,
    directions: np.ndarray,
    headings: np.ndarray,
    speed: float,
    dt: float,
    out: np.ndarray,
) -> bool:
    """One UGV state (4,) after the move ``action`` legal per ``legal`` (A,), into ``out``
    (>= 4,); returns whether the move was masked."""
    out[0] = src[0]
    out[1] = src[1]
    out[2] = src[2]
    out[3] = 0.0
    if action == 0:
        return False
    if not legal[action]:
        return True
    length = speed * dt
    out[0] = src[0] + length * directions[action, 0]
    out[1] = src[1] + length * directions[action, 1]
    out[2] = headings[action]
    out[3] = speed
    return False


@jit
def _road_cell(north: float, east: float, table: np.ndarray, cell_size: float) -> int:
    """Flat index ``row * cols + col`` of the road cell at whose centre (north, east) m lies
    (within a micrometre), or -1; ``table`` (rows, cols, A) is :meth:`RoadUGVDynamics.table`
    (its stay column marks the road cells), ``cell_size`` the cell side (m)."""
    n_rows, n_cols = table.shape[0], table.shape[1]
    half_rows = (n_rows - 1) / 2.0
    half_cols = (n_cols - 1) / 2.0
    row = np.rint(north / cell_size + half_rows)
    col = np.rint(east / cell_size + half_cols)
    if not (0.0 <= row < n_rows and 0.0 <= col < n_cols):
        return -1
    r, c = int(row), int(col)
    if (
        abs(north - (r - half_rows) * cell_size) > 1e-6
        or abs(east - (c - half_cols) * cell_size) > 1e-6
        or not table[r, c, 0]
    ):
        return -1
    return r * n_cols + c


@jit
def _road_cells(positions: np.ndarray, table: np.ndarray, cell_size: float, out: np.ndarray) -> None:
    """:func:`_road_cell` of (M, 2) ``positions`` into ``out`` (M,) int64."""
    for m in range(positions.shape[0]):
        out[m] = _road_cell(positions[m, 0], positions[m, 1], table, cell_size)


@jit
def _road_row(
    src: np.ndarray,
    action: int,
    table: np.ndarray,
    offsets: np.ndarray,
    headings: np.ndarray,
    lengths: np.ndarray,
    cell_size: float,
    dt: float,
    out: np.ndarray,
) -> int:
    """One road-graph UGV state (>= 4,) after the move ``action`` lasting ``dt`` s, into ``out``
    (>= 4,).

    ``table`` (rows, cols, A) bool is the legality of every move from every cell for ``dt``
    (:meth:`RoadUGVDynamics.table`); ``offsets`` (A, 2) int64 (d_row, d_col), ``headings`` (A,)
    rad and ``lengths`` (A,) m are the moves'; ``cell_size`` is the cell side (m). A legal move
    goes to the neighbouring cell's centre at speed ``length / dt``; a stay, a masked move or a
    state off the roads leaves the position and heading, with speed 0.

    Returns:
        0 (moved or stayed), :data:`_MASKED` or :data:`_OFF_ROAD` (``src`` is not at a road
        cell centre).
    """
    out[0] = src[0]
    out[1] = src[1]
    out[2] = src[2]
    out[3] = 0.0
    flat = _road_cell(src[0], src[1], table, cell_size)
    if flat < 0:
        return _OFF_ROAD
    if action == 0:
        return 0
    n_rows, n_cols = table.shape[0], table.shape[1]
    row = flat // n_cols
    col = flat - row * n_cols
    if not table[row, col, action]:
        return _MASKED
    out[0] = (row + offsets[action, 0] - (n_rows - 1) / 2.0) * cell_size
    out[1] = (col + offsets[action, 1] - (n_cols - 1) / 2.0) * cell_size
    out[2] = headings[action]
    out[3] = lengths[action] / dt
    return 0


@jit
def _road_advance_batch(
    states: np.ndarray,
    actions: np.ndarray,
    table: np.ndarray,
    offsets: np.ndarray,
    headings: np.ndarray,
    lengths: np.ndarray,
    cell_size: float,
    dt: float,
    out: np.ndarray,
    codes: np.ndarray,
) -> None:
    """:func:`_road_row` of (M, 4) ``states`` under (M,) ``actions`` into ``out`` (M, 4), its
    return values into ``codes`` (M,) int64."""
    for m in range(states.shape[0]):
        codes[m] = _road_row(states[m], actions[m], table, offsets, headings, lengths, cell_size, dt, out[m])


@jit
def _advance_team(
    vehicles: np.ndarray,
    actions: np.ndarray,
    kinds: np.ndarray,
    legal: np.ndarray,
    tan_roll: np.ndarray,
    roll_rad: np.ndarray,
    gravity: float,
    directions: np.ndarray,
    headings: np.ndarray,
    speed: float,
    table: np.ndarray,
    offsets: np.ndarray,
    road_headings: np.ndarray,
    lengths: np.ndarray,
    cell_size: float,
    dt: float,
    out: np.ndarray,
    blocked: np.ndarray,
) -> int:
    """:meth:`TeamKernel.advance` into ``out`` (B, N, 6) (zeros on entry) and ``blocked`` (B, N);
    returns ``b * N + i`` of the first road UGV row off the roads, else -1."""
    for b in range(vehicles.shape[0]):
        for i in range(vehicles.shape[1]):
            kind = kinds[i]
            if kind == UAV_ROW:
                _uav_row(vehicles[b, i], actions[b, i], tan_roll, roll_rad, gravity, dt, out[b, i])
                blocked[b, i] = False
            elif kind == FREE_UGV_ROW:
                blocked[b, i] = _ugv_row(
                    vehicles[b, i], actions[b, i], legal[b, i], directions, headings, speed, dt, out[b, i]
                )
            else:
                code = _road_row(
                    vehicles[b, i],
                    actions[b, i],
                    table,
                    offsets,
                    road_headings,
                    lengths,
                    cell_size,
                    dt,
                    out[b, i],
                )
                if code == _OFF_ROAD:
                    return b * vehicles.shape[1] + i
                blocked[b, i] = code == _MASKED
    return -1


@jit
def _step_team(
    vehicles: np.ndarray,
    actions: np.ndarray,
    kinds: np.ndarray,
    legal: np.ndarray,
    n_uav_actions: int,
    tan_roll: np.ndarray,
    roll_rad: np.ndarray,
    gravity: float,
    directions: np.ndarray,
    headings: np.ndarray,
    speed: float,
    moves: np.ndarray,
    half_north: float,
    half_east: float,
    edges: np.ndarray,
    offsets: np.ndarray,
    bboxes: np.ndarray,
    clearance_m: float,
    table: np.ndarray,
    road_offsets: np.ndarray,
    road_headings: np.ndarray,
    lengths: np.ndarray,
    cell_size: float,
    dt: float,
    out: np.ndarray,
    blocked: np.ndarray,
    masks: np.ndarray,
) -> int:
    """:meth:`TeamKernel.step`: :func:`_advance_team` into ``out`` and ``blocked``, then
    :func:`_team_masks` of ``out`` into ``masks`` (zeros and False on entry); returns
    ``b * N + i`` of the first road UGV row off the roads, else -1."""
    bad = _advance_team(
        vehicles,
        actions,
        kinds,
        legal,
        tan_roll,
        roll_rad,
        gravity,
        directions,
        headings,
        speed,
        table,
        road_offsets,
        road_headings,
        lengths,
        cell_size,
        dt,
        out,
        blocked,
    )
    if bad >= 0:
        return bad
    return _team_masks(
        out,
        kinds,
        n_uav_actions,
        moves,
        half_north,
        half_east,
        edges,
        offsets,
        bboxes,
        clearance_m,
        table,
        cell_size,
        masks,
    )


@jit
def _team_masks(
    vehicles: np.ndarray,
    kinds: np.ndarray,
    n_uav_actions: int,
    moves: np.ndarray,
    half_north: float,
    half_east: float,
    edges: np.ndarray,
    offsets: np.ndarray,
    bboxes: np.ndarray,
    clearance_m: float,
    table: np.ndarray,
    cell_size: float,
    out: np.ndarray,
) -> int:
    """:meth:`TeamKernel.masks` into ``out`` (B, N, A) (False on entry); returns ``b * N + i`` of
    the first road UGV row off the roads, else -1."""
    for b in range(vehicles.shape[0]):
        for i in range(vehicles.shape[1]):
            kind = kinds[i]
            if kind == UAV_ROW:
                for a in range(n_uav_actions):
                    out[b, i, a] = True
                continue
            px, py = vehicles[b, i, 0], vehicles[b, i, 1]
            if kind == ROAD_UGV_ROW:
                flat = _road_cell(px, py, table, cell_size)
                if flat < 0:
                    return b * vehicles.shape[1] + i
                row = flat // table.shape[1]
                col = flat - row * table.shape[1]
                for a in range(table.shape[2]):
                    out[b, i, a] = table[row, col, a]
                continue
            for a in range(moves.shape[0]):
                qx, qy = px + moves[a, 0], py + moves[a, 1]
                if moves[a, 0] == 0.0 and moves[a, 1] == 0.0:
                    out[b, i, a] = True
                else:
                    out[b, i, a] = (
                        abs(qx) <= half_north
                        and abs(qy) <= half_east
                        and _segment_clear(px, py, qx, qy, edges, offsets, bboxes, clearance_m)
                    )
    return -1


def make_dynamics(kind: Literal["uav", "ugv"], config: Config, city: City) -> Dynamics:
    """The dynamics of a vehicle type (``"uav"`` or ``"ugv"``) for a config and its city: a UGV
    is :class:`RoadUGVDynamics` with ``ugv.motion="road"``, :class:`UGVDynamics` with ``"free"``."""
    if kind == "uav":
        return UAVDynamics(config, city)
    if kind == "ugv":
        if config.ugv.motion == "road":
            return RoadUGVDynamics(config, city)
        return UGVDynamics(config, city)
    raise ValueError(f"kind={kind!r} is not a vehicle type: expected 'uav' or 'ugv'")
