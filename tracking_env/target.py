"""The true target's motion: the world's truth, which the belief never reads.

Three models share :class:`TargetMotion`: :class:`WaypointTarget` (the paper's type 1, a
loop through fixed waypoints), :class:`StreetTarget` (type 2, a random walk along the street
centre-lines) and :class:`EvasiveTarget` (type 2 that steers away from the vehicles).
:func:`make_target` picks one from ``config.target.motion``.

Positions are (north, east) metres; headings are radians from north, clockwise positive
(east is ``pi/2``), in ``(-pi, pi]``. Every step moves the target exactly ``speed_mps * dt``
metres along its path: distance left over at a corner or street node is carried on along the
next leg, through as many nodes as it takes. All randomness comes from the ``rng`` argument.
"""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from tracking_env.city import City, StreetNetwork
from tracking_env.config import Config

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


@runtime_checkable
class TargetMotion(Protocol):
    """A target motion model: a random start, then one step of ``dt`` seconds at a time.

    ``vehicle_positions`` is ``(N, 2)`` (north, east) metres of every vehicle (N may be 0);
    only the evasive model reads it.
    """

    def reset(self, rng: np.random.Generator) -> TargetState: ...

    def step(
        self,
        state: TargetState,
        rng: np.random.Generator,
        dt: float,
        vehicle_positions: np.ndarray | None = None,
    ) -> TargetState: ...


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
        are not used: the motion is deterministic)."""
        position = state.position
        route = list(state.route)
        index = state.next_waypoint
        remaining = self.speed_mps * dt
        while True:
            goal = route[0] if route else self.waypoints[index]
            d = math.dist(position, goal)
            if d > remaining:
                position = (
                    position[0] + (goal[0] - position[0]) / d * remaining,
                    position[1] + (goal[1] - position[1]) / d * remaining,
                )
                break
            position = goal
            remaining -= d
            if route:
                route.pop(0)
            else:
                index = (index + 1) % len(self.waypoints)
        return self._state(position, tuple(route), index)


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

    def __init__(self, config: Config, city: City) -> None:
        self.speed_mps = config.target.speed_mps
        self.graph = _StreetGraph(city.streets)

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
        """Drive ``speed_mps * dt`` metres, choosing a way on at every node reached."""
        a, b = state.edge
        along = state.along_m
        remaining = self.speed_mps * dt
        while True:
            left = self.graph.length[a, b] - along
            if remaining < left:
                along += remaining
                break
            remaining -= left
            a, b, along = b, self._choose(a, b, rng, vehicle_positions), 0.0
        return self.on_edge(a, b, along)

    def _choose(self, a: int, b: int, rng: np.random.Generator, vehicle_positions: np.ndarray | None) -> int:
        """The node to drive to after arriving at node b from node a: uniform among the options."""
        options = self.graph.options[a, b]
        if len(options) == 1:
            return options[0]
        return options[int(rng.integers(len(options)))]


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

    def __init__(self, config: Config, city: City) -> None:
        super().__init__(config, city)
        self.evasion = config.target.evasion
        self._node_array = np.asarray(self.graph.nodes, dtype=np.float64)

    def _choose(self, a: int, b: int, rng: np.random.Generator, vehicle_positions: np.ndarray | None) -> int:
        """The evasive choice with probability ``evasion``, else uniform (see the class)."""
        options = self.graph.options[a, b]
        if len(options) == 1:
            return options[0]
        vehicles = np.empty((0, 2)) if vehicle_positions is None else np.asarray(vehicle_positions, float)
        if len(vehicles) and rng.random() < self.evasion:
            far = self._node_array[list(options)]
            gaps = np.sqrt(((far[:, None, :] - vehicles.reshape(1, -1, 2)) ** 2).sum(axis=-1)).min(axis=1)
            best = np.flatnonzero(gaps >= gaps.max() - 1e-9)
            options = tuple(options[k] for k in best)
            if len(options) == 1:
                return options[0]
        return options[int(rng.integers(len(options)))]


def make_target(config: Config, city: City) -> WaypointTarget | StreetTarget | EvasiveTarget:
    """The target motion ``config.target.motion`` names, on ``city``'s streets."""
    models = {"waypoints": WaypointTarget, "streets": StreetTarget, "evasive": EvasiveTarget}
    return models[config.target.motion](config, city)
