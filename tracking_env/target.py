"""The true target's motion: the world's truth, which the belief never reads.

Three models share :class:`TargetMotion`: :class:`WaypointTarget` (the paper's type 1, a
loop through fixed waypoints), :class:`StreetTarget` (type 2, a random walk along the street
centre-lines) and :class:`EvasiveTarget` (type 2 that steers away from the vehicles).
:func:`make_target` picks one from ``config.target.motion``.

Positions are (north, east) metres; headings are radians from north, clockwise positive
(east is ``pi/2``), in ``(-pi, pi]``. Every step moves the target exactly ``speed_mps * dt``
metres along its path: distance left over at a corner or street node is carried on along the
next leg, through as many nodes as it takes. All randomness comes from the ``rng`` argument.

Batches. The worlds of a batch keep their targets in :class:`TargetArrays` (one array per field
of :class:`TargetState`, a leading batch axis), and each model moves them all in one numba kernel
(:meth:`TargetMotion.step_batch`), its random choices drawn from each world's own target stream
inside the kernel (:mod:`tracking_env.streams`), number for number as ``rng.integers`` and
``rng.random`` would. :meth:`step` of one target is the batch of one.
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from tracking_env._jit import jit
from tracking_env.city import City, StreetNetwork
from tracking_env.config import Config
from tracking_env.streams import addresses, below, uniform

Point = tuple[float, float]


@dataclass(frozen=True)
class TargetState:
    """Where the target is and what its motion model needs to continue.

    Attributes:
        position: (north, east) metres.
        heading: direction of travel (rad, from north, clockwise, in ``(-pi, pi]``).
        next_waypoint: waypoint motion: index of the loop waypoint it is heading for.
        route: waypoint motion: (north, east) points it passes, in order, before reaching
            ``next_waypoint`` (the street path that joins the loop; empty once on the loop).
        edge: street motion: (from node, to node) of the street segment it travels along.
        along_m: street motion: distance (m) travelled from ``edge[0]`` along the segment.
    """

    position: Point
    heading: float
    next_waypoint: int = -1
    route: tuple[Point, ...] = ()
    edge: tuple[int, int] = (-1, -1)
    along_m: float = 0.0


@dataclass(frozen=True, eq=False)
class TargetArrays:
    """The targets of B worlds, one array per field of :class:`TargetState`.

    Attributes:
        position: (B, 2) float64 (north, east) metres.
        heading: (B,) float64 rad.
        next_waypoint: (B,) int64 (-1 for street motion).
        route: (B, K, 2) float64 the route points still ahead, the first ``route_length[b]`` of
            row b (K the model's :attr:`~WaypointTarget.route_capacity`, 0 for street motion).
        route_length: (B,) int64.
        edge: (B, 2) int64 (from node, to node) (-1 for waypoint motion).
        along_m: (B,) float64.
    """

    position: np.ndarray
    heading: np.ndarray
    next_waypoint: np.ndarray
    route: np.ndarray
    route_length: np.ndarray
    edge: np.ndarray
    along_m: np.ndarray

    @classmethod
    def pack(cls, states: Sequence[TargetState], route_capacity: int) -> TargetArrays:
        """The arrays of ``states`` (B of them), routes padded to ``route_capacity`` points.

        Raises:
            ValueError: a route longer than ``route_capacity``.
        """
        size = len(states)
        route = np.zeros((size, route_capacity, 2))
        lengths = np.zeros(size, dtype=np.int64)
        for b, state in enumerate(states):
            if len(state.route) > route_capacity:
                raise ValueError(
                    f"a target route of {len(state.route)} points exceeds its capacity {route_capacity}"
                )
            if state.route:
                route[b, : len(state.route)] = state.route
            lengths[b] = len(state.route)
        return cls(
            position=np.array([s.position for s in states], dtype=np.float64).reshape(size, 2),
            heading=np.array([s.heading for s in states], dtype=np.float64),
            next_waypoint=np.array([s.next_waypoint for s in states], dtype=np.int64),
            route=route,
            route_length=lengths,
            edge=np.array([s.edge for s in states], dtype=np.int64).reshape(size, 2),
            along_m=np.array([s.along_m for s in states], dtype=np.float64),
        )

    def state(self, b: int) -> TargetState:
        """World ``b``'s target as a :class:`TargetState`."""
        route = tuple((float(n), float(e)) for n, e in self.route[b, : self.route_length[b]].tolist())
        return TargetState(
            (float(self.position[b, 0]), float(self.position[b, 1])),
            float(self.heading[b]),
            next_waypoint=int(self.next_waypoint[b]),
            route=route,
            edge=(int(self.edge[b, 0]), int(self.edge[b, 1])),
            along_m=float(self.along_m[b]),
        )

    def copy(self) -> TargetArrays:
        """New arrays holding the same targets."""
        return TargetArrays(*(np.array(getattr(self, name)) for name in self.__dataclass_fields__))


@runtime_checkable
class TargetMotion(Protocol):
    """A target motion model: a random start, then one step of ``dt`` seconds at a time.

    ``vehicle_positions`` is ``(N, 2)`` (north, east) metres of every vehicle (N may be 0);
    only the evasive model reads it.
    """

    #: Route points a target's state may hold (the width of :attr:`TargetArrays.route`).
    route_capacity: int

    def reset(self, rng: np.random.Generator) -> TargetState: ...

    def step(
        self,
        state: TargetState,
        rng: np.random.Generator,
        dt: float,
        vehicle_positions: np.ndarray | None = None,
    ) -> TargetState: ...

    def step_batch(
        self,
        targets: TargetArrays,
        rngs: Sequence[np.random.Generator],
        dt: float,
        vehicle_positions: np.ndarray,
    ) -> TargetArrays: ...


def _heading(start: Point, end: Point) -> float:
    """Heading (rad) of the direction from ``start`` to ``end``."""
    heading = math.atan2(end[1] - start[1], end[0] - start[0])
    return heading if heading > -math.pi else math.pi


class _StreetGraph:
    """Street segments of a :class:`StreetNetwork` with lengths, sampling and shortest paths."""

    def __init__(self, streets: StreetNetwork) -> None:
        self.nodes: list[Point] = [(float(n), float(e)) for n, e in streets.nodes]
        self.neighbours = streets.neighbours
        self.edges = [(a, b) for a, nbrs in enumerate(streets.neighbours) for b in nbrs if a < b]
        if not self.edges:
            raise ValueError("the street network has no segment to drive on")
        self.length: dict[tuple[int, int], float] = {}
        for a, b in self.edges:
            d = math.dist(self.nodes[a], self.nodes[b])
            self.length[a, b] = self.length[b, a] = d
        self._cumulative = np.cumsum([self.length[e] for e in self.edges])
        # The options on arriving at node b from node a: every other neighbour of b, or a
        # U-turn back to a at a dead end.
        self.options: dict[tuple[int, int], tuple[int, ...]] = {
            (a, b): tuple(c for c in self.neighbours[b] if c != a) or (a,) for a, b in self.length
        }

    def point(self, a: int, b: int, along_m: float) -> Point:
        """(north, east) of the point ``along_m`` metres from node a toward node b."""
        (na, ea), (nb, eb) = self.nodes[a], self.nodes[b]
        f = along_m / self.length[a, b]
        return (na + (nb - na) * f, ea + (eb - ea) * f)

    def sample(self, rng: np.random.Generator) -> tuple[int, int, float]:
        """A point uniform over the total street length: (node a, node b, metres from a), a < b."""
        u = rng.uniform(0.0, float(self._cumulative[-1]))
        k = min(int(np.searchsorted(self._cumulative, u, side="right")), len(self.edges) - 1)
        before = float(self._cumulative[k - 1]) if k else 0.0
        a, b = self.edges[k]
        return a, b, min(max(u - before, 0.0), self.length[a, b])

    def shortest_paths(self, source: int) -> tuple[list[float], list[int]]:
        """Dijkstra from ``source``: distance (m) to every node and each node's predecessor (-1)."""
        dist = [math.inf] * len(self.nodes)
        prev = [-1] * len(self.nodes)
        dist[source] = 0.0
        heap = [(0.0, source)]
        while heap:
            d, k = heapq.heappop(heap)
            if d > dist[k]:
                continue
            for m in self.neighbours[k]:
                nd = d + self.length[k, m]
                if nd < dist[m]:
                    dist[m], prev[m] = nd, k
                    heapq.heappush(heap, (nd, m))
        return dist, prev

    def project(self, point: Point) -> tuple[int, int, Point]:
        """The street point nearest ``point``: (node a, node b, the point on segment a-b)."""
        ends = np.asarray(self.edges)
        nodes = np.asarray(self.nodes)
        start, span = nodes[ends[:, 0]], nodes[ends[:, 1]] - nodes[ends[:, 0]]
        lengths = np.hypot(span[:, 0], span[:, 1])
        t = np.clip(((np.asarray(point) - start) * span).sum(axis=1) / lengths, 0.0, lengths)
        foot = start + span * (t / lengths)[:, None]
        k = int(np.argmin(np.hypot(foot[:, 0] - point[0], foot[:, 1] - point[1])))
        a, b = self.edges[k]
        return a, b, self.point(a, b, float(t[k]))


def _path(prev: list[int], end: int) -> list[int]:
    """Nodes from a Dijkstra source to ``end`` (both included), from its predecessor list."""
    nodes = [end]
    while prev[nodes[-1]] >= 0:
        nodes.append(prev[nodes[-1]])
    return nodes[::-1]


class WaypointTarget:
    """Type 1: a closed loop through ``config.target.waypoints`` in turn, at constant speed.

    By default the target starts on ``waypoints[0]`` heading for ``waypoints[1]``, and goes
    ``[0] -> [1] -> ... -> [W-1] -> [0] -> ...`` along straight legs. With
    ``config.target_start_random`` it starts at a street point drawn uniformly over the
    street length and joins the loop at the waypoint nearest by driving distance: it follows
    the shortest street path to the street point nearest that waypoint, then a straight leg to
    the waypoint (of zero length when the waypoint lies on a street), then the loop. Ties go
    to the lower waypoint index.
    """

    def __init__(self, config: Config, city: City) -> None:
        self.speed_mps = config.target.speed_mps
        self.waypoints: tuple[Point, ...] = tuple((float(n), float(e)) for n, e in config.target.waypoints)
        self.random_start = config.target_start_random
        loop = sum(
            math.dist(p, q)
            for p, q in zip(self.waypoints, self.waypoints[1:] + self.waypoints[:1], strict=True)
        )
        if loop == 0.0:
            raise ValueError("the waypoints all coincide: the loop has zero length")
        self._city = city
        self._graph: _StreetGraph | None = None
        self._waypoints = np.array(self.waypoints, dtype=np.float64)
        #: Route points a state may hold: a shortest street path visits each node at most once,
        #: then the street point nearest the waypoint (none without a random start).
        self.route_capacity = len(city.streets.nodes) + 2 if self.random_start else 0

    def reset(self, rng: np.random.Generator) -> TargetState:
        """At ``waypoints[0]``, or joining the loop from a random street point (see the class)."""
        if not self.random_start:
            return self._state(self.waypoints[0], (), 1 % len(self.waypoints))
        a, b, along = self._streets().sample(rng)
        return self.joining_from(a, b, along)

    def _streets(self) -> _StreetGraph:
        """The street graph, built on first use (only a random start drives on the streets)."""
        if self._graph is None:
            self._graph = _StreetGraph(self._city.streets)
        return self._graph

    def joining_from(self, from_node: int, to_node: int, along_m: float) -> TargetState:
        """The state of a target ``along_m`` metres from street node ``from_node`` toward
        ``to_node``, about to drive to the nearest waypoint and join the loop there."""
        graph = self._streets()
        if (from_node, to_node) not in graph.length:
            raise ValueError(f"nodes {from_node} and {to_node} are not joined by a street segment")
        start = graph.point(from_node, to_node, along_m)
        searches = {k: graph.shortest_paths(k) for k in (from_node, to_node)}
        best: tuple[float, int, list[Point]] | None = None
        for index, waypoint in enumerate(self.waypoints):
            c, d, q = graph.project(waypoint)
            tail = math.dist(q, waypoint)
            candidates: list[tuple[float, list[Point]]] = []
            if {c, d} == {from_node, to_node}:
                candidates.append((math.dist(start, q), [q]))
            for x, (dist, prev) in searches.items():
                for y in (c, d):
                    cost = math.dist(start, graph.nodes[x]) + dist[y] + math.dist(graph.nodes[y], q)
                    candidates.append((cost, [graph.nodes[k] for k in _path(prev, y)] + [q]))
            cost, points = min(candidates, key=lambda item: item[0])
            if best is None or cost + tail < best[0]:
                best = (cost + tail, index, points)
        assert best is not None
        _, index, points = best
        route: list[Point] = []
        for p in [*points, self.waypoints[index]]:
            if p != (route[-1] if route else start):
                route.append(p)
        if route and route[-1] == self.waypoints[index]:
            route.pop()
        return self._state(start, tuple(route), index)

    def _state(self, position: Point, route: tuple[Point, ...], next_waypoint: int) -> TargetState:
        """The state at ``position``, heading for the first point ahead that differs from it."""
        ahead = position
        for p in route:
            if p != position:
                ahead = p
                break
        w = len(self.waypoints)
        k = 0
        while ahead == position:
            ahead = self.waypoints[(next_waypoint + k) % w]
            k += 1
        return TargetState(position, _heading(position, ahead), next_waypoint=next_waypoint, route=route)

    def step(
        self,
        state: TargetState,
        rng: np.random.Generator,
        dt: float,
        vehicle_positions: np.ndarray | None = None,
    ) -> TargetState:
        """Move ``speed_mps * dt`` metres along the route and the loop (``rng`` and the vehicles
        are not used: the motion is deterministic); the batch of one of :meth:`step_batch`."""
        moved = self.step_batch(
            TargetArrays.pack([state], self.route_capacity), [rng], dt, np.zeros((1, 0, 2))
        )
        return moved.state(0)

    def step_batch(
        self,
        targets: TargetArrays,
        rngs: Sequence[np.random.Generator],
        dt: float,
        vehicle_positions: np.ndarray,
    ) -> TargetArrays:
        """:meth:`step` of B targets (new arrays; ``rngs`` and the (B, N, 2) vehicle positions are
        not used)."""
        moved = targets.copy()
        _step_waypoints(
            moved.position,
            moved.heading,
            moved.next_waypoint,
            moved.route,
            moved.route_length,
            self._waypoints,
            self.speed_mps * dt,
        )
        return moved


class StreetTarget:
    """Type 2: a random walk along the street centre-lines at constant speed.

    It starts at a point uniform over the total street length (a segment drawn with
    probability proportional to its length, a uniform point on it) with a uniformly drawn
    direction of travel along that segment. On arriving at a node it picks uniformly among
    the neighbours of that node other than the one it came from (at a crossing: left,
    straight or right, 1/3 each); it turns back only at a dead end, where that is the one
    option. A node with a single option costs no random draw. ``config.target_start_random``
    does not apply: the start is always random.
    """

    #: Route points a state holds (none: street motion has no route).
    route_capacity = 0
    #: Whether a choice at a node may steer away from the vehicles, and with what probability
    #: (:class:`EvasiveTarget`).
    evasive = False
    evasion = 0.0

    def __init__(self, config: Config, city: City) -> None:
        self.speed_mps = config.target.speed_mps
        self.graph = _StreetGraph(city.streets)
        # The graph as the kernel reads it: node k's neighbours at first[k] .. first[k + 1] - 1,
        # in the order of the street network, with the length of each segment (math.dist).
        counts = [len(n) for n in self.graph.neighbours]
        self._first = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
        self._neighbours = np.array([c for n in self.graph.neighbours for c in n], dtype=np.int64)
        self._lengths = np.array(
            [self.graph.length[a, c] for a, n in enumerate(self.graph.neighbours) for c in n],
            dtype=np.float64,
        )
        self._nodes = np.asarray(self.graph.nodes, dtype=np.float64).reshape(-1, 2)

    def reset(self, rng: np.random.Generator) -> TargetState:
        """A random street point and direction of travel (see the class)."""
        a, b, along = self.graph.sample(rng)
        if rng.random() < 0.5:
            return self.on_edge(b, a, self.graph.length[a, b] - along)
        return self.on_edge(a, b, along)

    def on_edge(self, from_node: int, to_node: int, along_m: float) -> TargetState:
        """The state of a target ``along_m`` metres from node ``from_node``, driving toward
        ``to_node``."""
        length = self.graph.length.get((from_node, to_node))
        if length is None:
            raise ValueError(f"nodes {from_node} and {to_node} are not joined by a street segment")
        if not 0.0 <= along_m <= length:
            raise ValueError(f"along_m={along_m} must lie in [0, {length}] (the segment length)")
        return TargetState(
            self.graph.point(from_node, to_node, along_m),
            _heading(self.graph.nodes[from_node], self.graph.nodes[to_node]),
            edge=(from_node, to_node),
            along_m=float(along_m),
        )

    def step(
        self,
        state: TargetState,
        rng: np.random.Generator,
        dt: float,
        vehicle_positions: np.ndarray | None = None,
    ) -> TargetState:
        """Drive ``speed_mps * dt`` metres, choosing a way on at every node reached; the batch of
        one of :meth:`step_batch`."""
        vehicles = np.zeros((0, 2)) if vehicle_positions is None else np.asarray(vehicle_positions, float)
        moved = self.step_batch(TargetArrays.pack([state], 0), [rng], dt, vehicles.reshape(1, -1, 2))
        return moved.state(0)

    def step_batch(
        self,
        targets: TargetArrays,
        rngs: Sequence[np.random.Generator],
        dt: float,
        vehicle_positions: np.ndarray,
    ) -> TargetArrays:
        """:meth:`step` of B targets (new arrays), world b's choices drawn from ``rngs[b]`` and
        steered (evasive motion) by its vehicles' (N, 2) positions ``vehicle_positions[b]``."""
        moved = targets.copy()
        functions, states = addresses(rngs)
        _step_streets(
            moved.edge,
            moved.along_m,
            moved.position,
            moved.heading,
            self._nodes,
            self._first,
            self._neighbours,
            self._lengths,
            self.speed_mps * dt,
            functions,
            states,
            self.evasive,
            self.evasion,
            np.ascontiguousarray(vehicle_positions, dtype=np.float64),
        )
        return moved


class EvasiveTarget(StreetTarget):
    """A street target that steers away from the vehicles at intersections.

    Moves, start and dead ends are those of :class:`StreetTarget`. On arriving at a node with
    several options (the neighbour nodes other than the one it came from), and when at least
    one vehicle position is given: with probability ``config.target.evasion`` it takes the
    option whose far node is farthest from its nearest vehicle, i.e. it maximizes
    ``min_i |node_c - x_i|`` (horizontal distance, vehicle positions as given to that
    :meth:`step`), with options scoring within 1e-9 m of the best tied and drawn uniformly;
    otherwise it draws uniformly among all the options. Without vehicles it is uniform.
    """

    evasive = True

    def __init__(self, config: Config, city: City) -> None:
        super().__init__(config, city)
        self.evasion = config.target.evasion


def make_target(config: Config, city: City) -> WaypointTarget | StreetTarget | EvasiveTarget:
    """The target motion ``config.target.motion`` names, on ``city``'s streets."""
    models = {"waypoints": WaypointTarget, "streets": StreetTarget, "evasive": EvasiveTarget}
    return models[config.target.motion](config, city)


@jit
def _heading_to(north: float, east: float, to_north: float, to_east: float) -> float:
    """Heading (rad) of the direction from (north, east) to (to_north, to_east), in (-pi, pi]."""
    heading = math.atan2(to_east - east, to_north - north)
    return heading if heading > -math.pi else math.pi


@jit
def _step_waypoints(
    position: np.ndarray,
    heading: np.ndarray,
    next_waypoint: np.ndarray,
    route: np.ndarray,
    route_length: np.ndarray,
    waypoints: np.ndarray,
    distance: float,
) -> None:
    """Move each of the B waypoint targets ``distance`` metres along its route, then the loop
    of (W, 2) ``waypoints``, in place; its heading points at the first point ahead that differs
    from where it stands (see :class:`WaypointTarget`)."""
    n_waypoints = waypoints.shape[0]
    for b in range(position.shape[0]):
        north, east = position[b, 0], position[b, 1]
        remaining = distance
        while True:
            if route_length[b] > 0:
                goal_north, goal_east = route[b, 0, 0], route[b, 0, 1]
            else:
                goal_north, goal_east = waypoints[next_waypoint[b], 0], waypoints[next_waypoint[b], 1]
            gap = math.hypot(goal_north - north, goal_east - east)
            if gap > remaining:
                north = north + (goal_north - north) / gap * remaining
                east = east + (goal_east - east) / gap * remaining
                break
            north, east = goal_north, goal_east
            remaining -= gap
            if route_length[b] > 0:
                for k in range(route_length[b] - 1):
                    route[b, k] = route[b, k + 1]
                route_length[b] -= 1
            else:
                next_waypoint[b] = (next_waypoint[b] + 1) % n_waypoints
        position[b, 0], position[b, 1] = north, east
        ahead_north, ahead_east = north, east
        for k in range(route_length[b]):
            if route[b, k, 0] != north or route[b, k, 1] != east:
                ahead_north, ahead_east = route[b, k, 0], route[b, k, 1]
                break
        k = 0
        while ahead_north == north and ahead_east == east:
            w = (next_waypoint[b] + k) % n_waypoints
            ahead_north, ahead_east = waypoints[w, 0], waypoints[w, 1]
            k += 1
        heading[b] = _heading_to(north, east, ahead_north, ahead_east)


@jit
def _segment(first: np.ndarray, neighbours: np.ndarray, a: int, c: int) -> int:
    """Index of the segment from node a to its neighbour c in the flat neighbour lists."""
    for k in range(first[a], first[a + 1]):
        if neighbours[k] == c:
            return k
    return -1


@jit
def _choose(
    a: int,
    b: int,
    nodes: np.ndarray,
    first: np.ndarray,
    neighbours: np.ndarray,
    functions: np.ndarray,
    state: int,
    evasive: bool,
    evasion: float,
    vehicles: np.ndarray,
    options: np.ndarray,
) -> int:
    """The node to drive to after arriving at node b from node a: the neighbours of b but a (a
    U-turn back to a at a dead end), uniform among them; an ``evasive`` target with vehicles
    ((N, 2), N > 0) draws whether to evade (probability ``evasion``) and then picks among the
    options whose node is farthest from its nearest vehicle (within 1e-9 m). ``options`` is
    scratch of b's degree at least."""
    count = 0
    for k in range(first[b], first[b + 1]):
        if neighbours[k] != a:
            options[count] = neighbours[k]
            count += 1
    if count == 0:
        return a
    if count == 1:
        return options[0]
    if evasive and vehicles.shape[0] > 0 and uniform(functions, state) < evasion:
        best = -1.0
        gaps = np.empty(count)
        for k in range(count):
            nearest = math.inf
            for v in range(vehicles.shape[0]):
                d_north = nodes[options[k], 0] - vehicles[v, 0]
                d_east = nodes[options[k], 1] - vehicles[v, 1]
                nearest = min(nearest, math.sqrt(d_north * d_north + d_east * d_east))
            gaps[k] = nearest
            best = max(best, nearest)
        kept = 0
        for k in range(count):
            if gaps[k] >= best - 1e-9:
                options[kept] = options[k]
                kept += 1
        count = kept
        if count == 1:
            return options[0]
    return options[below(functions, state, count)]


@jit
def _step_streets(
    edge: np.ndarray,
    along: np.ndarray,
    position: np.ndarray,
    heading: np.ndarray,
    nodes: np.ndarray,
    first: np.ndarray,
    neighbours: np.ndarray,
    lengths: np.ndarray,
    distance: float,
    functions: np.ndarray,
    states: np.ndarray,
    evasive: bool,
    evasion: float,
    vehicles: np.ndarray,
) -> None:
    """Drive each of the B street targets ``distance`` metres along the street graph, in place,
    choosing at every node reached (:func:`_choose`, from world b's stream at ``states[b]``);
    ``vehicles`` (B, N, 2) are each world's vehicle positions (N may be 0)."""
    options = np.empty(max(1, int(np.max(first[1:] - first[:-1]))), dtype=np.int64)
    for b in range(edge.shape[0]):
        a, c = edge[b, 0], edge[b, 1]
        x = along[b]
        remaining = distance
        while True:
            left = lengths[_segment(first, neighbours, a, c)] - x
            if remaining < left:
                x += remaining
                break
            remaining -= left
            a, c, x = (
                c,
                _choose(
                    a,
                    c,
                    nodes,
                    first,
                    neighbours,
                    functions,
                    states[b],
                    evasive,
                    evasion,
                    vehicles[b],
                    options,
                ),
                0.0,
            )
        f = x / lengths[_segment(first, neighbours, a, c)]
        edge[b, 0], edge[b, 1] = a, c
        along[b] = x
        position[b, 0] = nodes[a, 0] + (nodes[c, 0] - nodes[a, 0]) * f
        position[b, 1] = nodes[a, 1] + (nodes[c, 1] - nodes[a, 1]) * f
        heading[b] = _heading_to(nodes[a, 0], nodes[a, 1], nodes[c, 0], nodes[c, 1])
