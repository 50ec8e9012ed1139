"""The pure, batch-first simulation core: one function advances B worlds by one planning interval.

:class:`World` holds what a config fixes (city, visibility tables, sensor, belief and
motion models); :class:`Batch` holds what changes in B worlds at once (arrays with a leading
batch axis: vehicles, targets, beliefs, time). :meth:`World.step_batch` takes a batch, one
action per vehicle of every world and each world's random streams, and returns the next batch
and the :class:`BatchEvents` of the step. :meth:`World.step` is the same step of one world
(:class:`WorldState` in, :class:`WorldState` out: the B = 1 view the planners and the
PettingZoo face use); there is no second implementation. It knows nothing of PettingZoo.

Worlds never mix: world b's result depends only on its own state, actions and streams, and
each kernel computes it with the same per-world code whatever B and the thread count, so
world b of a batch is bit for bit the same world stepped alone.

One step, in order: every vehicle applies its action for ``dt_s``; the target moves; every
camera senses (P_D at the true target cell, a drawn detection, the "observed" flag); the
belief is predicted by the motion model and updated with the product of the vehicles'
likelihoods (``belief.miss_update="negative"``, the default: a vehicle that detects nothing
contributes its miss likelihood 1 - P_D; ``"predict_only"``: only the vehicles that detect
contribute, their hit likelihoods, so a step without a detection keeps the prediction). The
detections depend only on the poses and the target, not on the belief, so
they are drawn before the filter runs its prediction and update in one pass
(:meth:`~tracking_env.belief.BeliefFilter.predict_update`). The team reward is the joint
probability of detection under the predicted belief (paper Eqs. 10-11), computed from the
same miss likelihoods.

Vehicle states keep (north, east) in their first two columns (see
:class:`~tracking_env.vehicles.Dynamics`); the step reads positions from them directly. In a
batch they share one ``(B, N, 6)`` array: a UAV row is its 6 states, a UGV row its 4 states
padded with zeros.

What runs in numba over the whole batch: every vehicle's move and its next action mask (UAVs,
free-space or road-graph UGVs: one call of :class:`~tracking_env.vehicles.TeamKernel`), the
P_D windows, the target cells and detection maps, the filter's prediction and update (in
chunks of worlds on threads, :mod:`tracking_env.parallel`),
the team's detection terms and, in :mod:`tracking_env.observations`, every agent's
observation. What runs per world in Python: the target's motion (its models walk street
graphs), the detection draws where a P_D is positive and the likelihood of a hit.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, TypeVar

import numpy as np

from tracking_env._jit import jit
from tracking_env.belief import BeliefFilter, predict_update_batch
from tracking_env.city import City, build_city
from tracking_env.comms import MEASUREMENT_BYTES, LinkModel, deliver, reach, sends
from tracking_env.config import Config
from tracking_env.grid import window_slices
from tracking_env.parallel import n_threads, over_chunks, over_worlds
from tracking_env.roads import street_layout_city
from tracking_env.sensors import KINDS, SensorModel
from tracking_env.streams import addresses, uniform
from tracking_env.target import TargetArrays, TargetMotion, TargetState, make_target
from tracking_env.vehicles import (
    Dynamics,
    RoadUGVDynamics,
    TeamKernel,
    UAVDynamics,
    UGVDynamics,
    make_dynamics,
)

_T = TypeVar("_T")

#: Columns of a vehicle row in a batch: the UAV's 6 states (a UGV's 4 are padded with zeros).
VEHICLE_WIDTH = 6


class ScenarioError(ValueError):
    """A scenario cannot be set up (a start inside a building, an unknown agent, …)."""


@dataclass(frozen=True)
class Streams:
    """The random streams of one episode, one per subsystem, spawned from one seed."""

    starts: np.random.Generator
    target: np.random.Generator
    sensing: np.random.Generator
    #: The messages a link drops (``comms.loss``).
    comms: np.random.Generator

    @classmethod
    def from_seed(cls, seed: int | np.random.SeedSequence | None) -> Streams:
        root = seed if isinstance(seed, np.random.SeedSequence) else np.random.SeedSequence(seed)
        return cls(*(np.random.default_rng(child) for child in root.spawn(4)))


@dataclass(frozen=True)
class WorldState:
    """Everything that changes during an episode.

    Attributes:
        step: env steps taken since reset.
        vehicles: one state array per vehicle, in agent order (UAV rows (6,), UGV rows (4,);
            see :mod:`tracking_env.vehicles`).
        target: the true target.
        belief: (8, rows, cols) the team's posterior over (last move direction, cell); under a
            limited ``comms.model``, (N, 8, rows, cols) each vehicle's own.
        first_detection_step: step of the first drawn detection, -1 before it.
        heard_step: under a limited ``comms.model``, (N, N) int64 ``[receiver, sender]`` the step
            of the last message the receiver got from the sender (-1: none yet); else None.
        heard_position: under a limited ``comms.model``, (N, N, 2) float64 the sender's (north,
            east) metres in that message; else None.
    """

    step: int
    vehicles: tuple[np.ndarray, ...]
    target: TargetState
    belief: np.ndarray
    first_detection_step: int = -1
    heard_step: np.ndarray | None = None
    heard_position: np.ndarray | None = None


@dataclass(frozen=True)
class TeamKnowledge:
    """What the team knows at a decision: its own vehicles and the shared belief, never the target.

    Attributes:
        step: env steps since reset.
        agents: agent names, in order.
        kinds: "uav" or "ugv" per agent.
        vehicles: one state array per vehicle.
        belief: (8, rows, cols) the team's posterior.
    """

    step: int
    agents: tuple[str, ...]
    kinds: tuple[str, ...]
    vehicles: tuple[np.ndarray, ...]
    belief: np.ndarray


@dataclass(frozen=True)
class VehicleKnowledge:
    """What one vehicle knows at a decision: its own state and its own belief, nothing of its
    teammates (what it learns of them comes in messages) and never the target.

    Attributes:
        step: env steps since reset.
        agent: its name.
        index: its index in agent order.
        kind: "uav" or "ugv".
        vehicle: its state (a copy).
        belief: (8, rows, cols) its posterior (a copy): its own under a limited
            ``comms.model``, the team's shared one under ``"full"``.
    """

    step: int
    agent: str
    index: int
    kind: str
    vehicle: np.ndarray
    belief: np.ndarray


@dataclass(frozen=True)
class StepEvents:
    """What happened in one step (or at reset), per vehicle in agent order.

    Attributes:
        pd_corners: (N, 2) int64 corner (row, col) of each vehicle's P_D window, at its new pose.
        pd_windows: (N, S, S) float64 each vehicle's P_D of a target in the window's cells (S the
            largest window side; a smaller window is padded with zeros): see :attr:`pd_maps`.
        marginal: (rows, cols) float64 the posterior belief's marginal over cells; under a limited
            ``comms.model``, (N, rows, cols) each vehicle's.
        p_detect: (N,) P_D of each vehicle at the true target cell.
        detected: (N,) drawn detection events.
        reports: per vehicle, the reported target cell (row, col) or None.
        observed: (N,) target cell inside the footprint with a clear line of sight.
        expected_pd: (N,) each vehicle's own probability of detection under the predicted
            belief, Σ_x P_D,i(x) b(x) (Eq. 5) (its own belief under a limited ``comms.model``).
        joint_pd: the team's probability of detection under the predicted belief (Eq. 11); under
            a limited ``comms.model``, its mean over the vehicles' own predicted beliefs.
        blocked: (N,) a masked action was sent and the vehicle stayed in place.
        recovered: the update ruled every cell out and the belief fell back (some vehicle's,
            under a limited ``comms.model``).
        action_masks: (N, A) bool legal actions at the new poses (A the largest action count;
            padded with False).
        links: under a limited ``comms.model``, (N, N) bool ``[receiver, sender]`` the directions
            that carried this step's messages (:func:`tracking_env.comms.deliver`); else None.
        heard: under a limited ``comms.model``, (N, N) bool ``[receiver, sender]`` the sender's
            measurement reached the receiver (:func:`tracking_env.comms.reach`); else None.
        messages: the measurement messages sent this step (0 under ``"full"``).
        message_bytes: their bytes (0 under ``"full"``).
    """

    pd_corners: np.ndarray
    pd_windows: np.ndarray
    marginal: np.ndarray
    p_detect: np.ndarray
    detected: np.ndarray
    reports: tuple[tuple[int, int] | None, ...]
    observed: np.ndarray
    expected_pd: np.ndarray
    joint_pd: float
    blocked: np.ndarray
    recovered: bool
    action_masks: np.ndarray | None = None
    links: np.ndarray | None = None
    heard: np.ndarray | None = None
    messages: int = 0
    message_bytes: int = 0

    @property
    def pd_maps(self) -> np.ndarray:
        """(N, rows, cols) float64 each vehicle's P_D of a target in each cell (its window placed
        on the grid, 0 elsewhere); a new array each call."""
        return place_windows(self.pd_corners[None], self.pd_windows[None], self.marginal.shape[-2:])[0]


@dataclass(frozen=True, eq=False)
class Batch:
    """What changes in B worlds, batch-first; the core returns new arrays and never modifies
    those of a batch it was given.

    Attributes:
        step: (B,) int64 env steps since each world's reset.
        vehicles: (B, N, 6) float64 vehicle states in agent order (UGV rows padded with zeros).
        target: each world's true target (the motion model's state), as arrays.
        belief: (B, 8, rows, cols) each world's posterior, in the filter's dtype (float64, or float32
            with ``belief.precision="float32"``); under a limited ``comms.model``, (B, N, 8, rows,
            cols) each vehicle's own.
        first_detection_step: (B,) int64 step of the first drawn detection, -1 before it.
        heard_step: (B, N, N) int64 and heard_position: (B, N, N, 2) float64 under a limited
            ``comms.model`` (see :class:`WorldState`); else None.
    """

    step: np.ndarray
    vehicles: np.ndarray
    target: TargetArrays
    belief: np.ndarray
    first_detection_step: np.ndarray
    heard_step: np.ndarray | None = None
    heard_position: np.ndarray | None = None

    @property
    def size(self) -> int:
        """B, the number of worlds."""
        return len(self.step)

    @property
    def target_position(self) -> np.ndarray:
        """(B, 2) float64 (north, east) metres of each target."""
        return self.target.position

    @property
    def targets(self) -> tuple[TargetState, ...]:
        """Each world's target as a :class:`~tracking_env.target.TargetState` (built on demand)."""
        return tuple(self.target.state(b) for b in range(self.size))

    def take(self, indices: np.ndarray) -> Batch:
        """The worlds ``indices`` (K,) of this batch, as a new batch of K worlds (copies)."""
        return _take(self, indices)


@dataclass(frozen=True, eq=False)
class BatchEvents:
    """What happened in one step (or at reset) of B worlds; :class:`StepEvents` per world.

    Attributes:
        pd_corners: (B, N, 2) int64.
        pd_windows: (B, N, S, S) float64.
        marginal: (B, rows, cols) float64; (B, N, rows, cols) under a limited ``comms.model``.
        p_detect: (B, N) float64.
        detected: (B, N) bool.
        reports: (B,) tuples of N reported cells (row, col) or None.
        observed: (B, N) bool.
        expected_pd: (B, N) float64.
        joint_pd: (B,) float64.
        blocked: (B, N) bool.
        recovered: (B,) bool.
        action_masks: (B, N, A) bool legal actions at the new poses.
        links, heard: (B, N, N) bool under a limited ``comms.model``, else None.
        messages, message_bytes: (B,) int64 under a limited ``comms.model``, else None.
    """

    pd_corners: np.ndarray
    pd_windows: np.ndarray
    marginal: np.ndarray
    p_detect: np.ndarray
    detected: np.ndarray
    reports: tuple[tuple[tuple[int, int] | None, ...], ...]
    observed: np.ndarray
    expected_pd: np.ndarray
    joint_pd: np.ndarray
    blocked: np.ndarray
    recovered: np.ndarray
    action_masks: np.ndarray
    links: np.ndarray | None = None
    heard: np.ndarray | None = None
    messages: np.ndarray | None = None
    message_bytes: np.ndarray | None = None

    @property
    def pd_maps(self) -> np.ndarray:
        """(B, N, rows, cols) float64 every vehicle's P_D map (see :attr:`StepEvents.pd_maps`)."""
        return place_windows(self.pd_corners, self.pd_windows, self.marginal.shape[-2:])

    def take(self, indices: np.ndarray) -> BatchEvents:
        """The events of the worlds ``indices`` (K,), as new events of K worlds (copies)."""
        return _take(self, indices)


def _build(cls: type[_T], fields: dict[str, Any]) -> _T:
    """An instance of the frozen dataclass ``cls`` from every one of its ``fields``.

    The same object as ``cls(**fields)``, without the generated ``__init__``'s one frozen
    ``object.__setattr__`` per field: the step builds a :class:`Batch` and a
    :class:`BatchEvents` or two each time, and that ``__init__`` is a few microseconds of it.
    """
    item = object.__new__(cls)
    item.__dict__.update(fields)
    return item


def merge(size: int, parts: Sequence[tuple[np.ndarray, Batch, BatchEvents]]) -> tuple[Batch, BatchEvents]:
    """One batch of ``size`` worlds from parts ``(indices (K,), batch of K, events of K)`` whose
    indices cover ``0 .. size - 1`` once."""
    return _merge(size, [(i, b) for i, b, _ in parts]), _merge(size, [(i, e) for i, _, e in parts])


def overwrite(
    batch: Batch,
    events: BatchEvents,
    indices: np.ndarray,
    fresh: tuple[Batch, BatchEvents],
    previous: tuple[Batch, BatchEvents],
) -> tuple[Batch, BatchEvents]:
    """``batch`` and ``events`` with the worlds ``indices`` (K,) replaced by the K worlds of
    ``fresh``, written into their own arrays (a step's new arrays, which nobody else holds yet),
    except an array that shares memory with ``previous`` (the batch the step came from), which is
    copied first."""
    return (
        _overwrite(batch, indices, fresh[0], previous[0]),
        _overwrite(events, indices, fresh[1], previous[1]),
    )


def _overwrite(item: Any, indices: np.ndarray, fresh: Any, previous: Any) -> Any:
    """:func:`overwrite` of one :class:`Batch`, :class:`BatchEvents` or
    :class:`~tracking_env.target.TargetArrays`."""
    values = {}
    for name in item.__dataclass_fields__:
        value, new, old = getattr(item, name), getattr(fresh, name), getattr(previous, name)
        if value is None:
            values[name] = None
        elif isinstance(value, TargetArrays):
            values[name] = _overwrite(value, indices, new, old)
        elif isinstance(value, np.ndarray):
            target = value.copy() if np.shares_memory(value, old) else value
            target[indices] = new
            values[name] = target
        else:
            entries = list(value)
            for k, entry in zip(indices.tolist(), new, strict=True):
                entries[k] = entry
            values[name] = tuple(entries)
    return _build(type(item), values)


def _take(item: Any, indices: np.ndarray) -> Any:
    """A :class:`Batch`, :class:`BatchEvents` or :class:`~tracking_env.target.TargetArrays` of the
    worlds ``indices``."""
    picked = indices.tolist()
    values = {}
    for name in item.__dataclass_fields__:
        value = getattr(item, name)
        if value is None:
            values[name] = None
        elif isinstance(value, np.ndarray):
            values[name] = value[indices]
        elif isinstance(value, TargetArrays):
            values[name] = _take(value, indices)
        else:
            values[name] = tuple(value[k] for k in picked)
    return type(item)(**values)


def _merge(size: int, parts: Sequence[tuple[np.ndarray, Any]]) -> Any:
    """A :class:`Batch`, :class:`BatchEvents` or :class:`~tracking_env.target.TargetArrays` of
    ``size`` worlds assembled from its parts."""
    first = parts[0][1]
    values = {}
    for name in first.__dataclass_fields__:
        value = getattr(first, name)
        if value is None:
            values[name] = None
        elif isinstance(value, TargetArrays):
            values[name] = _merge(size, [(indices, getattr(part, name)) for indices, part in parts])
        elif isinstance(value, np.ndarray):
            out = np.empty((size, *value.shape[1:]), dtype=value.dtype)
            for indices, part in parts:
                out[indices] = getattr(part, name)
            values[name] = out
        else:
            slots: list[Any] = [None] * size
            for indices, part in parts:
                for k, entry in zip(indices.tolist(), getattr(part, name), strict=True):
                    slots[k] = entry
            values[name] = tuple(slots)
    return type(first)(**values)


@dataclass(frozen=True, eq=False)
class World:
    """What a config fixes: the map, the tables and the models. Built once, never mutated."""

    config: Config
    city: City
    sensors: SensorModel
    belief: BeliefFilter
    agents: tuple[str, ...]
    kinds: tuple[str, ...]
    dynamics: Mapping[str, Dynamics]
    target_motion: TargetMotion
    #: Each vehicle's dynamics, in agent order.
    vehicle_dynamics: tuple[Dynamics, ...] = field(init=False, repr=False)
    _kind_codes: np.ndarray = field(init=False, repr=False)
    #: (N,) int64 each vehicle's P_D window side (cells), in agent order.
    window_sizes: np.ndarray = field(init=False, repr=False)
    _widths: tuple[int, ...] = field(init=False, repr=False)
    _n_actions: np.ndarray = field(init=False, repr=False)
    _max_actions: int = field(init=False, repr=False)
    _groups: tuple[tuple[str, int, int], ...] = field(init=False, repr=False)
    _tiled_kinds: dict[int, np.ndarray] = field(init=False, repr=False)
    _team: TeamKernel | None = field(init=False, repr=False)
    _miss_scratch: np.ndarray = field(init=False, repr=False)
    _exact_reports: bool = field(init=False, repr=False)
    #: The radio links under a limited ``comms.model``; None under ``"full"``.
    links: LinkModel | None = field(init=False, repr=False)
    _everyone: dict[int, np.ndarray] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        # Per vehicle, in agent order: its dynamics, camera kind code and P_D window side.
        object.__setattr__(self, "vehicle_dynamics", tuple(self.dynamics[kind] for kind in self.kinds))
        object.__setattr__(self, "_kind_codes", np.array([KINDS.index(kind) for kind in self.kinds]))
        sizes = [self.sensors.window_size(kind) for kind in self.kinds]
        object.__setattr__(self, "window_sizes", np.array(sizes, dtype=np.int64))
        dynamics = self.vehicle_dynamics
        object.__setattr__(self, "_widths", tuple(len(d.STATE_FIELDS) for d in dynamics))
        object.__setattr__(self, "_n_actions", np.array([d.n_actions for d in dynamics], dtype=np.int64))
        object.__setattr__(self, "_max_actions", max(d.n_actions for d in dynamics))
        # The agents of each kind form one run of agent indices (UAVs first): kind, start, end.
        groups = []
        for i, kind in enumerate(self.kinds):
            if groups and groups[-1][0] == kind:
                groups[-1][2] = i + 1
            else:
                groups.append([kind, i, i + 1])
        object.__setattr__(self, "_groups", tuple((k, lo, hi) for k, lo, hi in groups))
        # The (B * N,) kind codes of a batch of B worlds, per B seen.
        object.__setattr__(self, "_tiled_kinds", {})
        # One kernel call moves a team of the stock dynamics; other dynamics go kind by kind.
        stock = {"uav": (UAVDynamics,), "ugv": (UGVDynamics, RoadUGVDynamics)}
        team = None
        if set(self.kinds) <= set(stock) and all(type(self.dynamics[k]) in stock[k] for k in set(self.kinds)):
            uav = self.dynamics.get("uav") or make_dynamics("uav", self.config, self.city)
            is_uav = np.array([kind == "uav" for kind in self.kinds])
            team = TeamKernel(uav, self.dynamics.get("ugv"), is_uav, self.config.dt_s)  # type: ignore[arg-type]
        object.__setattr__(self, "_team", team)
        # Per thread, an all-ones grid the detection terms multiply windows into (and restore).
        object.__setattr__(self, "_miss_scratch", np.ones((n_threads(), *self.city.grid.shape)))
        # Every camera reports the target's cell exactly: the detections are drawn in a kernel.
        noise = [self.sensors.camera(kind).report_noise_cells for kind in set(self.kinds)]
        object.__setattr__(self, "_exact_reports", all(value == 0.0 for value in noise))
        limited = self.config.comms.limited
        object.__setattr__(self, "links", LinkModel(self.config, self.city, self.kinds) if limited else None)
        # The (B, 1, N) all-True "heard" of the shared belief, per B seen.
        object.__setattr__(self, "_everyone", {})

    @classmethod
    def from_config(cls, config: Config) -> World:
        city = build_city(config)
        if config.target.motion == "waypoints":
            waypoints = np.array(config.target.waypoints)
            if not (city.in_area(waypoints).all() and city.points_free(waypoints).all()):
                raise ScenarioError(
                    f"target.waypoints={config.target.waypoints} must lie inside the grid area and "
                    "outside every building"
                )
        kinds = ("uav",) * config.n_uav + ("ugv",) * config.n_ugv
        dynamics = {kind: make_dynamics(kind, config, city) for kind in sorted(set(kinds))}
        return cls(
            config=config,
            city=city,
            sensors=SensorModel(config, city),
            belief=BeliefFilter.from_config(config, _belief_city(config, city)),
            agents=config.agent_names,
            kinds=kinds,
            dynamics=dynamics,
            target_motion=make_target(config, city),
        )

    def vehicle_state(self, kind: str, north: float, east: float, heading_deg: float = 0.0) -> np.ndarray:
        """A vehicle at rest at (north, east) facing ``heading_deg``; a UGV must be on free space."""
        if (
            kind == "ugv"
            and not self.city.points_free(np.array([[north, east]]), self.config.ugv.clearance_m)[0]
        ):
            raise ScenarioError(
                f"a UGV cannot start at (north {north}, east {east}): it is inside a building "
                f"or closer than ugv.clearance_m={self.config.ugv.clearance_m} m to one"
            )
        if not self.city.in_area(np.array([[north, east]]))[0]:
            hn, he = self.city.grid.half_extent_m
            raise ScenarioError(
                f"start (north {north}, east {east}) lies outside the grid area (±{hn}, ±{he} m)"
            )
        return self.dynamics[kind].make_state(north, east, np.radians(heading_deg))

    def reset(
        self, streams: Streams, starts: Mapping[str, Sequence[float]] | None = None
    ) -> tuple[WorldState, StepEvents]:
        """The state at t = 0, after a first sensing of the prior, and its events.

        ``starts`` maps agent names to (north, east[, heading_deg]); agents not named start
        where the config says, else at random uniform legal poses. The B = 1 view of
        :meth:`reset_batch`.
        """
        batch, events = self.reset_batch([streams], [starts])
        return self.view(batch, events, 0)

    def reset_batch(
        self,
        streams: Sequence[Streams],
        starts: Sequence[Mapping[str, Sequence[float]] | None] | None = None,
    ) -> tuple[Batch, BatchEvents]:
        """The states of ``len(streams)`` worlds at t = 0 and their events, world b drawn from
        ``streams[b]`` and placed per ``starts[b]`` (see :meth:`reset`)."""
        worlds = [self._initial(s, None if starts is None else starts[b]) for b, s in enumerate(streams)]
        n = len(self.agents)
        vehicles = np.zeros((len(worlds), n, VEHICLE_WIDTH))
        for b, (rows, _) in enumerate(worlds):
            for i, row in enumerate(rows):
                vehicles[b, i, : row.size] = row
        target = TargetArrays.pack([t for _, t in worlds], self.target_motion.route_capacity)
        size = len(worlds)
        belief = np.empty((size, *self.belief_shape), dtype=self.belief.dtype)
        belief[:] = self.belief.prior()
        heard_step = heard_position = None
        if self.links is not None:
            heard_step = np.full((size, n, n), -1, dtype=np.int64)
            heard_position = np.zeros((size, n, n, 2))
        batch = Batch(
            step=np.zeros(size, dtype=np.int64),
            vehicles=vehicles,
            target=target,
            belief=belief,
            first_detection_step=np.full(size, -1, dtype=np.int64),
            heard_step=heard_step,
            heard_position=heard_position,
        )
        return self._sense(batch, streams, np.zeros((size, n), dtype=bool), predict=False)

    def _initial(
        self, streams: Streams, starts: Mapping[str, Sequence[float]] | None
    ) -> tuple[list[np.ndarray], TargetState]:
        """One world's start: its vehicle states in agent order and its target."""
        starts = dict(starts or {})
        unknown = sorted(set(starts) - set(self.agents))
        if unknown:
            raise ScenarioError(f"starts name unknown agents {unknown}: the agents are {list(self.agents)}")
        vehicles = []
        uav_i = ugv_i = 0
        for agent, kind in zip(self.agents, self.kinds, strict=True):
            if agent in starts:
                vehicles.append(self.vehicle_state(kind, *starts[agent]))
            elif kind == "uav" and self.config.uav_starts:
                vehicles.append(self.vehicle_state(kind, *self.config.uav_starts[uav_i]))
            elif kind == "ugv" and self.config.ugv_starts:
                vehicles.append(self.vehicle_state(kind, *self.config.ugv_starts[ugv_i]))
            else:
                vehicles.append(self.dynamics[kind].sample_start(streams.starts, self.city))
            uav_i += kind == "uav"
            ugv_i += kind == "ugv"
        return vehicles, self.target_motion.reset(streams.target)

    def step(
        self, state: WorldState, actions: Sequence[int], streams: Streams
    ) -> tuple[WorldState, StepEvents]:
        """Advance one planning interval with one valid action index per vehicle (agent order).

        The B = 1 view of :meth:`step_batch`.
        """
        batch, events = self.step_batch(self.pack(state), np.asarray([actions], dtype=np.int64), [streams])
        return self.view(batch, events, 0)

    def step_batch(
        self,
        batch: Batch,
        actions: np.ndarray,
        streams: Sequence[Streams],
        legal: np.ndarray | None = None,
        checked: bool = False,
        empty: Callable[[tuple[int, ...], Any], np.ndarray] = np.empty,
    ) -> tuple[Batch, BatchEvents]:
        """Advance every world of ``batch`` one planning interval; ``batch`` is not modified.

        Args:
            batch: the B worlds' states.
            actions: (B, N) int64 action indices, agents in order; a masked UGV move keeps the
                vehicle in place (``blocked``).
            streams: B random streams, one per world.
            legal: optional (B, N, A) bool legal actions of ``batch`` (the ``action_masks`` of
                the events that came with it), saving their computation.
            checked: the caller checked ``actions`` with :meth:`check_actions` already.
            empty: how the step makes its largest arrays, those of every world's belief and
                marginals (``np.empty``, or a :meth:`Recycler.empty
                <tracking_env.buffers.Recycler.empty>`, which hands out again arrays nobody holds).

        Raises:
            ValueError: actions of the wrong shape or type, or outside an agent's action range
                (naming the world and the agent).
        """
        size = batch.size
        if not checked:
            actions = self.check_actions(actions, size)
        dt = self.config.dt_s
        masks = None
        if self._team is not None:
            known = self._team.masks(batch.vehicles) if legal is None else legal
            vehicles, blocked, masks = self._team.step(batch.vehicles, actions, known)
        else:
            vehicles, blocked = self._advance_by_kind(batch.vehicles, actions, legal)
        positions = np.ascontiguousarray(vehicles[:, :, :2])
        target = self.target_motion.step_batch(batch.target, [s.target for s in streams], dt, positions)
        moved_batch = _build(
            Batch,
            {
                "step": batch.step + 1,
                "vehicles": vehicles,
                "target": target,
                "belief": batch.belief,
                "first_detection_step": batch.first_detection_step,
                "heard_step": batch.heard_step,
                "heard_position": batch.heard_position,
            },
        )
        return self._sense(
            moved_batch, streams, blocked, predict=True, positions=positions, masks=masks, empty=empty
        )

    def _advance_by_kind(
        self, vehicles: np.ndarray, actions: np.ndarray, legal: np.ndarray | None
    ) -> tuple[np.ndarray, np.ndarray]:
        """(B, N, 6) moved vehicles and (B, N) blocked flags, kind by kind through each
        dynamics' own batched step (for dynamics other than the stock ones)."""
        size, n = vehicles.shape[:2]
        dt = self.config.dt_s
        out = np.zeros_like(vehicles)
        blocked = np.empty((size, n), dtype=bool)
        for kind, lo, hi in self._groups:
            dynamics = self.dynamics[kind]
            width = len(dynamics.STATE_FIELDS)
            rows = np.ascontiguousarray(vehicles[:, lo:hi, :width]).reshape(-1, width)
            known = None
            if legal is not None:
                known = np.ascontiguousarray(legal[:, lo:hi, : dynamics.n_actions]).reshape(
                    -1, dynamics.n_actions
                )
            moved, masked = _advance(
                dynamics, rows, np.ascontiguousarray(actions[:, lo:hi]).ravel(), dt, known
            )
            out[:, lo:hi, :width] = moved.reshape(size, hi - lo, width)
            blocked[:, lo:hi] = masked.reshape(size, hi - lo)
        return out, blocked

    def check_actions(self, actions: np.ndarray, size: int) -> np.ndarray:
        """(B, N) int64 ``actions`` for ``size`` worlds, checked for shape, type and range.

        Raises:
            ValueError: not an integer array of shape (B, N), or an action outside its agent's
                range (naming the world and the agent).
        """
        n = len(self.agents)
        if (
            not isinstance(actions, np.ndarray)
            or actions.shape != (size, n)
            or actions.dtype.kind not in "iu"
        ):
            shape = getattr(actions, "shape", None)
            dtype = getattr(actions, "dtype", type(actions).__name__)
            raise ValueError(f"actions must be an integer array of shape ({size}, {n}), got {dtype} {shape}")
        bad = (actions < 0) | (actions >= self._n_actions)
        if bad.any():
            b, i = (int(k) for k in np.argwhere(bad)[0])
            raise ValueError(
                f"world {b}: action for {self.agents[i]!r} must be an integer in "
                f"[0, {self._n_actions[i] - 1}], got {actions[b, i]}"
            )
        return actions.astype(np.int64, copy=False)

    def pack(self, state: WorldState) -> Batch:
        """The batch of one world holding ``state``."""
        vehicles = np.zeros((1, len(state.vehicles), VEHICLE_WIDTH))
        for i, row in enumerate(state.vehicles):
            row = np.asarray(row, dtype=np.float64)
            vehicles[0, i, : row.size] = row
        heard_step = heard_position = None
        if self.links is not None:
            if state.heard_step is None or state.heard_position is None:
                raise ValueError("under a limited comms.model a state carries heard_step and heard_position")
            heard_step = np.array(state.heard_step, dtype=np.int64)[None]
            heard_position = np.array(state.heard_position, dtype=np.float64)[None]
        return Batch(
            step=np.array([state.step], dtype=np.int64),
            vehicles=vehicles,
            target=TargetArrays.pack([state.target], self.target_motion.route_capacity),
            belief=np.ascontiguousarray(state.belief, dtype=self.belief.dtype).reshape(1, *self.belief_shape),
            first_detection_step=np.array([state.first_detection_step], dtype=np.int64),
            heard_step=heard_step,
            heard_position=heard_position,
        )

    def view(self, batch: Batch, events: BatchEvents, b: int) -> tuple[WorldState, StepEvents]:
        """World ``b`` of a batch as a :class:`WorldState` and its :class:`StepEvents` (views of
        the batch's arrays, which the core never modifies after returning them)."""
        state = _build(
            WorldState,
            {
                "step": int(batch.step[b]),
                "vehicles": tuple(batch.vehicles[b, i, :width] for i, width in enumerate(self._widths)),
                "target": batch.target.state(b),
                "belief": batch.belief[b],
                "first_detection_step": int(batch.first_detection_step[b]),
                "heard_step": None if batch.heard_step is None else batch.heard_step[b],
                "heard_position": None if batch.heard_position is None else batch.heard_position[b],
            },
        )
        step_events = _build(
            StepEvents,
            {
                "pd_corners": events.pd_corners[b],
                "pd_windows": events.pd_windows[b],
                "marginal": events.marginal[b],
                "p_detect": events.p_detect[b],
                "detected": events.detected[b],
                "reports": events.reports[b],
                "observed": events.observed[b],
                "expected_pd": events.expected_pd[b],
                "joint_pd": float(events.joint_pd[b]),
                "blocked": events.blocked[b],
                "recovered": bool(events.recovered[b]),
                "action_masks": events.action_masks[b],
                "links": None if events.links is None else events.links[b],
                "heard": None if events.heard is None else events.heard[b],
                "messages": 0 if events.messages is None else int(events.messages[b]),
                "message_bytes": 0 if events.message_bytes is None else int(events.message_bytes[b]),
            },
        )
        return state, step_events

    @property
    def belief_shape(self) -> tuple[int, ...]:
        """The shape of one world's beliefs: (8, rows, cols), or (N, 8, rows, cols) one per vehicle
        under a limited ``comms.model``."""
        if self.links is None:
            return self.belief.shape
        return (len(self.agents), *self.belief.shape)

    def knowledge(self, state: WorldState) -> TeamKnowledge:
        """The team's view of a state: everything but the target.

        Raises:
            ValueError: under a limited ``comms.model``, where there is no shared belief (see
                :meth:`vehicle_knowledge`).
        """
        if self.links is not None:
            raise ValueError(
                f"comms.model={self.config.comms.model!r}: each vehicle keeps its own belief and there is "
                "no team view; read each vehicle's with vehicle_knowledge(state, i)"
            )
        return TeamKnowledge(state.step, self.agents, self.kinds, state.vehicles, state.belief)

    def vehicle_knowledge(self, state: WorldState, index: int) -> VehicleKnowledge:
        """What vehicle ``index`` (agent order) knows in ``state``: its own state and belief, copied."""
        if (
            isinstance(index, bool)
            or not isinstance(index, (int, np.integer))
            or not 0 <= index < len(self.agents)
        ):
            raise ValueError(f"vehicle index {index!r} is not in [0, {len(self.agents)})")
        index = int(index)
        belief = state.belief if self.links is None else state.belief[index]
        return VehicleKnowledge(
            state.step,
            self.agents[index],
            index,
            self.kinds[index],
            np.array(state.vehicles[index], dtype=np.float64),
            np.array(belief, dtype=self.belief.dtype),
        )

    def target_cell(self, target: TargetState) -> tuple[int, int]:
        """(row, col) of the target's cell (the target always stays on the grid's free cells)."""
        grid = self.city.grid
        north, east = target.position
        return (
            math.floor(north / grid.cell_size_m + grid.rows / 2.0),
            math.floor(east / grid.cell_size_m + grid.cols / 2.0),
        )

    def captured(self, batch: Batch) -> np.ndarray:
        """(B,) bool: some UGV of the world lies within ``capture_radius_m`` of its target
        (always False when the radius is 0)."""
        radius = self.config.capture_radius_m
        size = batch.size
        if radius <= 0:
            return np.zeros(size, dtype=bool)
        ugv = [i for i, kind in enumerate(self.kinds) if kind == "ugv"]
        if not ugv:
            return np.zeros(size, dtype=bool)
        offsets = batch.vehicles[:, ugv, :2] - batch.target_position[:, None, :]
        return (np.hypot(offsets[..., 0], offsets[..., 1]) <= radius).any(axis=1)

    def legal_moves(self, vehicles: np.ndarray) -> np.ndarray:
        """(B, N, A) bool legal actions of every vehicle of (B, N, 6) ``vehicles`` (A the largest
        action count; a smaller action set is padded with False)."""
        if self._team is not None:
            return self._team.masks(vehicles)
        size = vehicles.shape[0]
        masks = np.zeros((size, len(self.agents), self._max_actions), dtype=bool)
        for kind, lo, hi in self._groups:
            dynamics = self.dynamics[kind]
            width = len(dynamics.STATE_FIELDS)
            rows = np.ascontiguousarray(vehicles[:, lo:hi, :width]).reshape(-1, width)
            legal = _legal(dynamics, rows, self.config.dt_s)
            masks[:, lo:hi, : dynamics.n_actions] = legal.reshape(size, hi - lo, dynamics.n_actions)
        return masks

    def _sense(
        self,
        batch: Batch,
        streams: Sequence[Streams],
        blocked: np.ndarray,
        predict: bool,
        positions: np.ndarray | None = None,
        masks: np.ndarray | None = None,
        empty: Callable[[tuple[int, ...], Any], np.ndarray] = np.empty,
    ) -> tuple[Batch, BatchEvents]:
        """Sense the target from every vehicle of every world of ``batch`` and update its belief,
        predicted first when ``predict`` (a step; not at reset). ``positions`` (B, N, 2)
        C-contiguous and ``masks`` (B, N, A) are the vehicles' positions and legal actions when
        the caller has them already; ``empty`` makes the belief-sized arrays (see
        :meth:`step_batch`).

        In order: the cameras' P_D windows and each one's P_D at the target's cell
        (:func:`_detect_at_target`); the detections, drawn in vehicle order from each world's
        own sensing stream (they depend on the poses and the target only); the likelihood of
        the measurements (:func:`_miss_likelihood`, then the hits'; with
        ``belief.miss_update="predict_only"`` ones, then the hits alone); the filter's prediction and
        update (:func:`~tracking_env.belief.predict_update_batch`); each vehicle's and the
        team's probability of detection under the prediction (:func:`_expected_detection`).

        Under a limited ``comms.model`` the links at the new poses come before the likelihood
        (:meth:`_exchange`): each vehicle's likelihood is the product over the measurements it
        has (its own and those it heard), and the filter runs over the B * N beliefs at once.
        """
        size, n = batch.vehicles.shape[:2]
        cell = self.city.grid.cell_size_m
        if positions is None:
            positions = np.ascontiguousarray(batch.vehicles[:, :, :2])
        kinds = self._tiled_kinds.get(size)
        if kinds is None:
            kinds = self._tiled_kinds[size] = np.tile(self._kind_codes, size)
        corners, windows = self.sensors.pd_windows(kinds, positions.reshape(-1, 2))
        corners = corners.reshape(size, n, 2)
        windows = windows.reshape(size, n, *windows.shape[1:])
        target_rows = np.empty(size, dtype=np.int64)
        target_cols = np.empty(size, dtype=np.int64)
        p_detect = np.empty((size, n))
        _detect_at_target(
            corners,
            self.window_sizes,
            windows,
            batch.target_position,
            cell,
            *self.city.grid.shape,
            target_rows,
            target_cols,
            p_detect,
        )
        reports, detected = self._draw(streams, p_detect, target_rows, target_cols)
        first = batch.first_detection_step
        if np.count_nonzero(detected):
            first = np.where((first < 0) & detected.any(axis=1), batch.step, first)
        comms: dict[str, Any] = dict.fromkeys(("links", "heard", "messages", "message_bytes"))
        heard_step, heard_position = batch.heard_step, batch.heard_position
        if self.links is None:
            heard = self._everyone.get(size)
            if heard is None:
                heard = self._everyone[size] = np.ones((size, 1, n), dtype=np.bool_)
        else:
            comms = self._exchange(batch.vehicles, streams)
            heard = comms["heard"]
            assert heard_step is not None and heard_position is not None
            heard_step = np.where(heard, batch.step[:, None, None], heard_step)
            heard_position = np.where(heard[..., None], positions[:, None, :, :], heard_position)
        # Receiver k's likelihood in world b: the product over the measurements it has.
        receivers = heard.shape[1]
        grid_shape = self.city.grid.shape
        likelihood = empty((size, receivers, *grid_shape), self.belief.dtype)
        negative = self.config.belief.miss_update == "negative"
        if negative:
            over_worlds(_miss_likelihood, size, corners, self.window_sizes, windows, heard, likelihood)
        else:
            likelihood.fill(1.0)
        if np.count_nonzero(detected):
            for b in np.flatnonzero(detected.any(axis=1)).tolist():
                for k in np.flatnonzero((heard[b] & detected[b]).any(axis=1)).tolist():
                    likelihood[b, k] = self._hit_likelihood(
                        corners[b], windows[b], reports[b], heard[b, k], negative
                    )
        beliefs = batch.belief if self.links is None else batch.belief.reshape(size * n, *self.belief.shape)
        likelihood = likelihood.reshape(size * receivers, *grid_shape)
        if predict:
            posterior, predicted, marginal, recovered = predict_update_batch(
                self.belief, beliefs, likelihood, empty
            )
        else:
            predicted = self.belief.marginal(beliefs)
            posterior, flags = self.belief.update(beliefs, likelihood)
            marginal = self.belief.marginal(posterior)
            recovered = np.asarray(flags, dtype=bool)
        expected_pd = np.empty((size, n))
        joint_pd = np.empty(size)
        over_chunks(
            _expected_detection,
            size,
            corners,
            self.window_sizes,
            windows,
            predicted.reshape(size, receivers, *grid_shape),
            expected_pd,
            joint_pd,
            self._miss_scratch,
        )
        if self.links is not None:
            marginal = marginal.reshape(size, n, *grid_shape)
            recovered = recovered.reshape(size, n).any(axis=1)
        events = _build(
            BatchEvents,
            {
                "pd_corners": corners,
                "pd_windows": windows,
                "marginal": marginal,
                "p_detect": p_detect,
                "detected": detected,
                "reports": reports,
                "observed": p_detect > 0.0,
                "expected_pd": expected_pd,
                "joint_pd": joint_pd,
                "blocked": blocked,
                "recovered": recovered,
                "action_masks": self.legal_moves(batch.vehicles) if masks is None else masks,
                **comms,
            },
        )
        next_batch = _build(
            Batch,
            {
                "step": batch.step,
                "vehicles": batch.vehicles,
                "target": batch.target,
                "belief": posterior if self.links is None else posterior.reshape(batch.belief.shape),
                "first_detection_step": first,
                "heard_step": heard_step,
                "heard_position": heard_position,
            },
        )
        return next_batch, events

    def _exchange(self, vehicles: np.ndarray, streams: Sequence[Streams]) -> dict[str, np.ndarray]:
        """The measurement exchange of a step under a limited ``comms.model``, at the vehicles'
        (B, N, 6) poses: the working directions (``links``), who has whose measurement
        (``heard``), and the (B,) sends and bytes it took (``messages``, ``message_bytes``)."""
        assert self.links is not None
        delivered = deliver(self.links.links(vehicles), self.links.loss, [s.comms for s in streams])
        messages = sends(delivered, self.links.relay).sum(axis=1)
        return {
            "links": delivered,
            "heard": reach(delivered, self.links.relay),
            "messages": messages,
            "message_bytes": messages * MEASUREMENT_BYTES,
        }

    def _draw(
        self,
        streams: Sequence[Streams],
        p_detect: np.ndarray,
        target_rows: np.ndarray,
        target_cols: np.ndarray,
    ) -> tuple[tuple[tuple[tuple[int, int] | None, ...], ...], np.ndarray]:
        """The drawn reports of every world (a draw only for a P_D > 0, in vehicle order, from the
        world's sensing stream) and the (B, N) bool detections.

        With exact reports every draw is made in one kernel (:func:`_draw_detections`); a camera
        whose reports carry noise draws them in :meth:`SensorModel.draw_detection
        <tracking_env.sensors.SensorModel.draw_detection>`, world by world.
        """
        nothing = (None,) * len(self.agents)
        reports = [nothing] * len(streams)
        seen = np.flatnonzero((p_detect > 0.0).any(axis=1))
        if not seen.size:
            return tuple(reports), np.zeros(p_detect.shape, dtype=bool)
        if self._exact_reports:
            detected = np.zeros(p_detect.shape, dtype=bool)
            functions, states = addresses([streams[b].sensing for b in seen.tolist()])
            _draw_detections(p_detect, seen, functions, states, detected)
            for b in np.flatnonzero(detected.any(axis=1)).tolist():
                cell = (int(target_rows[b]), int(target_cols[b]))
                reports[b] = tuple(cell if hit else None for hit in detected[b].tolist())
            return tuple(reports), detected
        detected = np.zeros(p_detect.shape, dtype=bool)
        draw = self.sensors.draw_detection
        for b in seen.tolist():
            rng, tr, tc = streams[b].sensing, int(target_rows[b]), int(target_cols[b])
            world_reports = tuple(
                draw(rng, p, kind, tr, tc) if p > 0.0 else None
                for p, kind in zip(p_detect[b].tolist(), self.kinds, strict=True)
            )
            reports[b] = world_reports
            detected[b] = [report is not None for report in world_reports]
        return tuple(reports), detected

    def _hit_likelihood(
        self,
        corners: np.ndarray,
        windows: np.ndarray,
        reports: Sequence[tuple[int, int] | None],
        included: np.ndarray,
        misses: bool = True,
    ) -> np.ndarray:
        """(rows, cols) Π_i of the likelihood of each vehicle i with ``included[i]`` ((N,) bool):
        P_D · P(ẑ | x) for a hit and, when ``misses``, 1 - P_D for a miss (else a miss contributes
        1), from the vehicles' (N, 2) window ``corners`` and (N, S, S) ``windows``."""
        likelihood = np.ones(self.city.grid.shape)
        for i, (kind, report) in enumerate(zip(self.kinds, reports, strict=True)):
            if not included[i]:
                continue
            size = self.window_sizes[i]
            window = (int(corners[i, 0]), int(corners[i, 1]), windows[i, :size, :size])
            if report is None and not misses:
                continue
            if report is None:
                r0, c0, miss = self.sensors.miss_likelihood(window)
                pair = window_slices(likelihood.shape, r0, c0, miss.shape)
                if pair is not None:
                    likelihood[pair[0]] *= miss[pair[1]]
            else:
                likelihood *= self.sensors.hit_likelihood(kind, window, report)
        return likelihood


def _belief_city(config: Config, city: City) -> City:
    """The map the belief's motion model admits moves on: where the target can go.

    On the blocks layout the target keeps to the full layout's streets whatever the swept
    heights or density (:func:`~tracking_env.roads.street_layout_city`), so the belief does
    too, and a sweep varies occlusion only; a waypoint route that crosses a lot left empty
    keeps the map as built, so the belief always covers the target's path.
    """
    streets = street_layout_city(config, city)
    if streets is city or config.target.motion != "waypoints":
        return streets
    route = [*config.target.waypoints, config.target.waypoints[0]]
    on_streets = all(streets.segment_free(a, b) for a, b in itertools.pairwise(route))
    return streets if on_streets else city


def _advance(
    dynamics: Dynamics, rows: np.ndarray, actions: np.ndarray, dt: float, legal: np.ndarray | None
) -> tuple[np.ndarray, np.ndarray]:
    """(M, S) moved states and (M,) blocked flags of (M, S) ``rows`` under (M,) ``actions``
    (``legal`` (M, A) their legal actions, if known): the dynamics' batched kernel where it has
    one, else its scalar ``advance`` row by row."""
    batched = getattr(dynamics, "advance_batch", None)
    if batched is not None:
        return batched(rows, actions, dt, legal)
    moved = [dynamics.advance(row, action, dt) for row, action in zip(rows, actions.tolist(), strict=True)]
    out = np.array([state for state, _ in moved], dtype=np.float64).reshape(rows.shape)
    return out, np.array([masked for _, masked in moved], dtype=bool)


def _legal(dynamics: Dynamics, rows: np.ndarray, dt: float) -> np.ndarray:
    """(M, n_actions) bool legal actions at (M, S) ``rows``."""
    batched = getattr(dynamics, "legal_moves", None)
    if batched is not None:
        return batched(rows, dt)
    return np.asarray(dynamics.action_mask(rows, dt), dtype=bool).reshape(len(rows), dynamics.n_actions)


@jit
def _detect_at_target(
    corners: np.ndarray,
    sizes: np.ndarray,
    windows: np.ndarray,
    target_position: np.ndarray,
    cell_m: float,
    grid_rows: int,
    grid_cols: int,
    target_rows: np.ndarray,
    target_cols: np.ndarray,
    p_detect: np.ndarray,
) -> None:
    """Each world's target cell and each vehicle's P_D there.

    Args:
        corners, sizes, windows: (B, N, 2) window corners (r0, c0), (N,) window sides and
            (B, N, S, S) windows of :meth:`SensorModel.pd_windows <tracking_env.sensors.SensorModel.pd_windows>`.
        target_position: (B, 2) (north, east) metres of each target.
        cell_m, grid_rows, grid_cols: the grid's cell side (m) and shape.
        target_rows, target_cols: (B,) outputs, each target's cell (as :meth:`World.target_cell`).
        p_detect: (B, N) output, each vehicle's P_D at its world's target cell (0 outside its
            window).
    """
    for b in range(corners.shape[0]):
        row = math.floor(target_position[b, 0] / cell_m + grid_rows / 2.0)
        col = math.floor(target_position[b, 1] / cell_m + grid_cols / 2.0)
        target_rows[b] = row
        target_cols[b] = col
        for i in range(corners.shape[1]):
            wi = row - corners[b, i, 0]
            wj = col - corners[b, i, 1]
            inside = 0 <= wi < sizes[i] and 0 <= wj < sizes[i]
            p_detect[b, i] = windows[b, i, wi, wj] if inside else 0.0


@jit
def _draw_detections(
    p_detect: np.ndarray, worlds: np.ndarray, functions: np.ndarray, states: np.ndarray, detected: np.ndarray
) -> None:
    """For each of the (K,) ``worlds`` (the k-th's sensing stream at ``states[k]``) and each of its
    vehicles in order with a P_D > 0, one uniform draw: detected when it falls below the P_D (as
    :meth:`SensorModel.draw_detection <tracking_env.sensors.SensorModel.draw_detection>` draws
    it). ``p_detect`` and ``detected`` (B, N)."""
    for k in range(worlds.size):
        b = worlds[k]
        for i in range(p_detect.shape[1]):
            p = p_detect[b, i]
            if p > 0.0:
                detected[b, i] = uniform(functions, states[k]) < p


@jit(nogil=True)
def _miss_likelihood(
    corners: np.ndarray,
    sizes: np.ndarray,
    windows: np.ndarray,
    heard: np.ndarray,
    likelihood: np.ndarray,
    lo: int,
    hi: int,
) -> None:
    """The likelihood of no detection, ``Π_i (1 - P_D,i)`` over the vehicles i that receiver k has
    (``heard`` (B, K, N) bool), of the worlds ``lo .. hi - 1`` into ``likelihood`` (B, K, rows,
    cols) (in its type): 1 outside every window. ``corners``, ``sizes``, ``windows`` as in
    :func:`_detect_at_target`; K = 1 with every vehicle heard is the team's shared likelihood."""
    rows, cols = likelihood.shape[2], likelihood.shape[3]
    one = likelihood.dtype.type(1.0)
    for b in range(lo, hi):
        for receiver in range(likelihood.shape[1]):
            flat = likelihood[b, receiver].ravel()
            for k in range(flat.size):
                flat[k] = one
            lik = likelihood[b, receiver]
            for i in range(corners.shape[1]):
                if not heard[b, receiver, i]:
                    continue
                r0 = corners[b, i, 0]
                c0 = corners[b, i, 1]
                for wi in range(max(0, -r0), min(sizes[i], rows - r0)):
                    row = lik[r0 + wi]
                    window = windows[b, i, wi]
                    for wj in range(max(0, -c0), min(sizes[i], cols - c0)):
                        row[c0 + wj] *= one - likelihood.dtype.type(window[wj])


@jit(nogil=True)
def _expected_detection(
    corners: np.ndarray,
    sizes: np.ndarray,
    windows: np.ndarray,
    marginal: np.ndarray,
    expected: np.ndarray,
    joint: np.ndarray,
    scratch: np.ndarray,
    chunk: int,
    lo: int,
    hi: int,
) -> None:
    """Each vehicle's probability of detection under a belief marginal, ``Σ_x P_D,i(x) b(x)``
    (Eq. 5), into ``expected`` (B, N), and the team's, ``Σ_x b(x) (1 - Π_i (1 - P_D,i(x)))``
    (Eq. 11) clipped to [0, 1] against rounding, into ``joint`` (B,), for the worlds ``lo .. hi -
    1``; ``marginal`` (B, K, rows, cols) float64, the team's shared marginal (K = 1) or each
    vehicle's own (K = N: vehicle i's term under its own, the team's the mean over the K
    marginals); ``scratch`` (threads, rows, cols) float64 all ones, of which the ``chunk``-th is
    used (and left all ones)."""
    rows, cols = marginal.shape[2], marginal.shape[3]
    shared = marginal.shape[1] == 1
    miss = scratch[chunk]
    for b in range(lo, hi):
        top, bottom, left, right = rows, 0, cols, 0
        for i in range(corners.shape[1]):
            m = marginal[b, 0 if shared else i]
            r0 = corners[b, i, 0]
            c0 = corners[b, i, 1]
            r_lo, r_hi = max(0, -r0), min(sizes[i], rows - r0)
            c_lo, c_hi = max(0, -c0), min(sizes[i], cols - c0)
            total = 0.0
            for wi in range(r_lo, r_hi):
                window = windows[b, i, wi]
                row = m[r0 + wi]
                gap = miss[r0 + wi]
                for wj in range(c_lo, c_hi):
                    total += window[wj] * row[c0 + wj]
                    gap[c0 + wj] *= 1.0 - window[wj]
            expected[b, i] = total
            if r_lo < r_hi and c_lo < c_hi:
                top, bottom = min(top, r0 + r_lo), max(bottom, r0 + r_hi)
                left, right = min(left, c0 + c_lo), max(right, c0 + c_hi)
        team = 0.0
        for k in range(marginal.shape[1]):
            m = marginal[b, k]
            seen = 0.0
            for r in range(top, bottom):
                row = m[r]
                gap = miss[r]
                for c in range(left, right):
                    seen += row[c] * (1.0 - gap[c])
            team += min(max(seen, 0.0), 1.0)
        for r in range(top, bottom):
            gap = miss[r]
            for c in range(left, right):
                gap[c] = 1.0
        joint[b] = team / marginal.shape[1]


@jit
def _place(corners: np.ndarray, sizes: np.ndarray, windows: np.ndarray, out: np.ndarray) -> None:
    """Place each (B, N) window (see :func:`_detect_at_target`) on a zero (B, N, rows, cols) ``out``."""
    rows, cols = out.shape[2], out.shape[3]
    for b in range(corners.shape[0]):
        for i in range(corners.shape[1]):
            r0 = corners[b, i, 0]
            c0 = corners[b, i, 1]
            for wi in range(max(0, -r0), min(sizes[i], rows - r0)):
                for wj in range(max(0, -c0), min(sizes[i], cols - c0)):
                    out[b, i, r0 + wi, c0 + wj] = windows[b, i, wi, wj]


def place_windows(corners: np.ndarray, windows: np.ndarray, grid_shape: tuple[int, ...]) -> np.ndarray:
    """(B, N, rows, cols) float64 maps of the (B, N) P_D windows (corners (B, N, 2), windows (B,
    N, S, S), zero-padded beyond each one's side): each window placed on the grid, 0 elsewhere."""
    out = np.zeros((*windows.shape[:2], *grid_shape))
    sizes = np.full(windows.shape[1], windows.shape[2], dtype=np.int64)
    _place(corners, sizes, windows, out)
    return out
