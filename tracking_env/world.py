"""The pure simulation core: one function advances the world by one planning interval.

:class:`World` holds what a config fixes (city, visibility tables, sensor, belief and
motion models); :class:`WorldState` holds what changes (vehicles, target, belief, time).
:meth:`World.step` takes a state, one action per vehicle and the random streams, and
returns the next state and the :class:`StepEvents` of the step. It knows nothing of
PettingZoo; the environment, the planners and the tests all use it directly.

One step, in order: every vehicle applies its action for ``dt_s``; the target moves; the
belief is predicted by the motion model; every camera senses (P_D at the true target cell,
a drawn detection, the "observed" flag); the belief is updated with the product of the
vehicles' likelihoods. The team reward is the joint probability of detection under the
predicted belief (paper Eqs. 10-11), computed from the same miss likelihoods.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace

import numpy as np
from numba import njit

from tracking_env.belief import BeliefFilter
from tracking_env.city import City, build_city
from tracking_env.config import Config
from tracking_env.grid import add_window
from tracking_env.sensors import SensorModel
from tracking_env.target import TargetMotion, TargetState, make_target
from tracking_env.vehicles import Dynamics, make_dynamics


class ScenarioError(ValueError):
    """A scenario cannot be set up (a start inside a building, an unknown agent, …)."""


@dataclass(frozen=True)
class Streams:
    """The random streams of one episode, one per subsystem, spawned from one seed."""

    starts: np.random.Generator
    target: np.random.Generator
    sensing: np.random.Generator

    @classmethod
    def from_seed(cls, seed: int | np.random.SeedSequence | None) -> Streams:
        root = seed if isinstance(seed, np.random.SeedSequence) else np.random.SeedSequence(seed)
        starts, target, sensing = root.spawn(3)
        return cls(
            np.random.default_rng(starts), np.random.default_rng(target), np.random.default_rng(sensing)
        )


@dataclass(frozen=True)
class WorldState:
    """Everything that changes during an episode.

    Attributes:
        step: env steps taken since reset.
        vehicles: one state array per vehicle, in agent order (UAV rows (6,), UGV rows (4,);
            see :mod:`tracking_env.vehicles`).
        target: the true target.
        belief: (8, rows, cols) posterior over (last move direction, cell).
        first_detection_step: step of the first drawn detection, -1 before it.
    """

    step: int
    vehicles: tuple[np.ndarray, ...]
    target: TargetState
    belief: np.ndarray
    first_detection_step: int = -1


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
class StepEvents:
    """What happened in one step (or at reset), per vehicle in agent order.

    Attributes:
        pd_maps: (N, rows, cols) each vehicle's P_D of a target in each cell, at its new pose.
        p_detect: (N,) P_D of each vehicle at the true target cell.
        detected: (N,) drawn detection events.
        reports: per vehicle, the reported target cell (row, col) or None.
        observed: (N,) target cell inside the footprint with a clear line of sight.
        expected_pd: (N,) each vehicle's own probability of detection under the predicted
            belief, Σ_x P_D,i(x) b(x) (Eq. 5).
        joint_pd: the team's probability of detection under the predicted belief (Eq. 11).
        blocked: (N,) a masked action was sent and the vehicle stayed in place.
        recovered: the update ruled every cell out and the belief fell back.
    """

    pd_maps: np.ndarray
    p_detect: np.ndarray
    detected: np.ndarray
    reports: tuple[tuple[int, int] | None, ...]
    observed: np.ndarray
    expected_pd: np.ndarray
    joint_pd: float
    blocked: np.ndarray
    recovered: bool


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
            belief=BeliefFilter.from_config(config, city),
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
        where the config says, else at random uniform legal poses.
        """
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
        target = self.target_motion.reset(streams.target)
        prior = self.belief.prior()
        state = WorldState(step=0, vehicles=tuple(vehicles), target=target, belief=prior)
        return self._sense(state, prior, streams, np.zeros(len(vehicles), dtype=bool))

    def step(
        self, state: WorldState, actions: Sequence[int], streams: Streams
    ) -> tuple[WorldState, StepEvents]:
        """Advance one planning interval with one valid action index per vehicle (agent order)."""
        dt = self.config.dt_s
        vehicles = []
        blocked = np.zeros(len(state.vehicles), dtype=bool)
        for i, (kind, vehicle, action) in enumerate(zip(self.kinds, state.vehicles, actions, strict=True)):
            dynamics = self.dynamics[kind]
            blocked[i] = not dynamics.action_mask(vehicle)[action]
            vehicles.append(dynamics.step(vehicle, action, dt))
        positions = np.array(
            [self.dynamics[k].position(v) for k, v in zip(self.kinds, vehicles, strict=True)]
        )
        target = self.target_motion.step(state.target, streams.target, dt, positions)
        predicted = self.belief.predict(state.belief)
        moved = replace(state, step=state.step + 1, vehicles=tuple(vehicles), target=target)
        return self._sense(moved, predicted, streams, blocked)

    def knowledge(self, state: WorldState) -> TeamKnowledge:
        """The team's view of a state: everything but the target."""
        return TeamKnowledge(state.step, self.agents, self.kinds, state.vehicles, state.belief)

    def target_cell(self, target: TargetState) -> tuple[int, int]:
        """(row, col) of the target's cell (the target always stays on the grid's free cells)."""
        r, c = self.city.grid.cell_of(target.position[0], target.position[1])
        return int(r), int(c)

    def _sense(
        self, state: WorldState, predicted: np.ndarray, streams: Streams, blocked: np.ndarray
    ) -> tuple[WorldState, StepEvents]:
        tr, tc = self.target_cell(state.target)
        n = len(state.vehicles)
        pd_maps = np.zeros((n, *self.city.grid.shape))
        windows = [
            self.sensors.pd_window(k, v[0], v[1]) for k, v in zip(self.kinds, state.vehicles, strict=True)
        ]
        for pd_map, window in zip(pd_maps, windows, strict=True):
            add_window(pd_map, *window)
        marginal = self.belief.marginal(predicted)
        miss = np.empty(self.city.grid.shape)
        expected_pd = np.empty(n)
        joint_pd = _team_detection(pd_maps, marginal, miss, expected_pd)
        p_detect = pd_maps[:, tr, tc]
        reports = tuple(
            self.sensors.draw_detection(streams.sensing, float(p), kind, tr, tc) if p > 0 else None
            for p, kind in zip(p_detect, self.kinds, strict=True)
        )
        detected = np.array([r is not None for r in reports], dtype=bool)
        likelihood = miss if not detected.any() else self._hit_likelihood(pd_maps, windows, reports)
        posterior, recovered = self.belief.update(predicted, likelihood)
        first = state.first_detection_step
        if first < 0 and detected.any():
            first = state.step
        events = StepEvents(
            pd_maps=pd_maps,
            p_detect=p_detect,
            detected=detected,
            reports=reports,
            observed=p_detect > 0,
            expected_pd=expected_pd,
            joint_pd=joint_pd,
            blocked=blocked,
            recovered=recovered,
        )
        return replace(state, belief=posterior, first_detection_step=first), events

    def _hit_likelihood(
        self,
        pd_maps: np.ndarray,
        windows: Sequence[tuple[int, int, np.ndarray]],
        reports: Sequence[tuple[int, int] | None],
    ) -> np.ndarray:
        """Π_i of each vehicle's likelihood: 1 - P_D for a miss, P_D · P(ẑ | x) for a hit."""
        likelihood = np.ones(self.city.grid.shape)
        for kind, pd_map, window, report in zip(self.kinds, pd_maps, windows, reports, strict=True):
            if report is None:
                likelihood *= 1.0 - pd_map
            else:
                likelihood *= self.sensors.hit_likelihood(kind, window, report)
        return likelihood


@njit(cache=True)
def _team_detection(
    pd_maps: np.ndarray, marginal: np.ndarray, miss: np.ndarray, expected: np.ndarray
) -> float:
    """The team's detection terms in one pass over the cells.

    Writes ``miss = Π_i (1 - P_D,i)`` (rows, cols), ``expected[i] = Σ_x P_D,i(x) b(x)`` (N,) and
    returns the joint probability of detection ``Σ_x b(x) (1 - miss(x))`` (Eq. 11), clipped to
    [0, 1] against rounding.
    """
    n, rows, cols = pd_maps.shape
    expected[:] = 0.0
    joint = 0.0
    for r in range(rows):
        for c in range(cols):
            weight = marginal[r, c]
            product = 1.0
            for i in range(n):
                p = pd_maps[i, r, c]
                product *= 1.0 - p
                expected[i] += p * weight
            miss[r, c] = product
            joint += weight * (1.0 - product)
    return min(max(joint, 0.0), 1.0)
