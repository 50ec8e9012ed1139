"""The true target's motion: the waypoint loop, the street random walk and the evasive rule."""

import itertools
import math

import numpy as np
import pytest

from tracking_env.city import StreetNetwork, build_city, make_city
from tracking_env.config import make_config
from tracking_env.grid import Grid
from tracking_env.target import (
    EvasiveTarget,
    StreetTarget,
    TargetMotion,
    TargetState,
    WaypointTarget,
    make_target,
)

CONFIG = make_config("fig6")
CITY = build_city(CONFIG)
STREETS = make_config("fig12")


def node(north: float, east: float, city=CITY) -> int:
    """Index of the street node at (north, east)."""
    return int(np.flatnonzero(np.all(np.isclose(city.streets.nodes, (north, east)), axis=1))[0])


def run(model: TargetMotion, state: TargetState, steps: int, seed: int = 0, dt: float = 2.0, vehicles=None):
    rng = np.random.default_rng(seed)
    states = [state]
    for _ in range(steps):
        states.append(model.step(states[-1], rng, dt, vehicles))
    return states


def test_factory_picks_the_configured_motion() -> None:
    assert type(make_target(CONFIG, CITY)) is WaypointTarget
    assert type(make_target(STREETS, CITY)) is StreetTarget
    assert type(make_target(make_config(None, target={"motion": "evasive"}), CITY)) is EvasiveTarget
    assert all(isinstance(make_target(c, CITY), TargetMotion) for c in (CONFIG, STREETS))


# --- type 1: waypoints ------------------------------------------------------------------------


def loop_distance(p: tuple[float, float]) -> float:
    """Distance (m) along the square (75,75) -> (75,-75) -> (-75,-75) -> (-75,75) -> (75,75)."""
    n, e = p
    if abs(n - 75) < 1e-9:
        return 75 - e
    if abs(e + 75) < 1e-9:
        return 150 + 75 - n
    if abs(n + 75) < 1e-9:
        return 300 + e + 75
    assert abs(e - 75) < 1e-9, p
    return 450 + n + 75


def test_waypoint_target_starts_on_the_first_waypoint_heading_for_the_second() -> None:
    state = WaypointTarget(CONFIG, CITY).reset(np.random.default_rng(0))
    assert state.position == (75.0, 75.0) and state.next_waypoint == 1
    assert state.heading == pytest.approx(-math.pi / 2)  # (75,75) -> (75,-75) is due west


@pytest.mark.parametrize(
    ("t", "expected"),
    # 6 m/s: 180 m at t = 30 is 30 m past (75,-75) toward (-75,-75); 372 m at t = 62 is 72 m
    # past (-75,-75) toward (-75,75); 600 m at t = 100 is the whole loop, 756 m at t = 126 one
    # loop and 6 m past (75,-75).
    [(30, (45.0, -75.0)), (62, (-75.0, -3.0)), (100, (75.0, 75.0)), (126, (69.0, -75.0))],
)
def test_waypoint_target_is_at_the_hand_computed_point(t: int, expected: tuple[float, float]) -> None:
    model = WaypointTarget(CONFIG, CITY)
    states = run(model, model.reset(np.random.default_rng(0)), t // 2)
    assert np.allclose(states[-1].position, expected, atol=1e-9)


def test_waypoint_target_passes_the_corners_in_order_25_s_apart_at_exact_speed() -> None:
    model = WaypointTarget(CONFIG, CITY)
    states = run(model, model.reset(np.random.default_rng(0)), 150)
    corners = [(75.0, -75.0), (-75.0, -75.0), (-75.0, 75.0), (75.0, 75.0)]
    passed = []
    for k, (a, b) in enumerate(itertools.pairwise(states)):
        assert (loop_distance(b.position) - loop_distance(a.position)) % 600 == pytest.approx(12.0)
        if b.next_waypoint != a.next_waypoint:
            corner = model.waypoints[a.next_waypoint]
            passed.append((2.0 * k + math.dist(a.position, corner) / 6.0, corner))
    assert [c for _, c in passed] == (corners * 3)[: len(passed)] and len(passed) == 12
    assert np.allclose([t for t, _ in passed], 25.0 * np.arange(1, 13))


def test_random_start_drives_along_the_streets_to_the_nearest_waypoint() -> None:
    # From (10, 37.5) on the street north from (0, 37.5) to (37.5, 37.5): by the streets (75,75)
    # is 27.5 + 37.5 + 37.5 = 102.5 m away, (-75,75) 10 + 75 + 37.5 = 122.5 m, the others farther.
    cfg = make_config("fig6", target_start_random=True)
    model = WaypointTarget(cfg, CITY)
    state = model.joining_from(node(0.0, 37.5), node(37.5, 37.5), 10.0)
    assert state.position == (10.0, 37.5) and state.next_waypoint == 0
    assert state.heading == pytest.approx(0.0)
    states = run(model, state, 9)
    positions = np.array([s.position for s in states])
    assert np.all(CITY.streets.distance_to(positions) < 1e-9)
    # After 96 m it is 6.5 m short of (75,75); after 108 m it is 5.5 m down the loop's first leg.
    assert math.dist(states[8].position, (75.0, 75.0)) == pytest.approx(6.5)
    assert np.allclose(states[9].position, (75.0, 69.5)) and states[9].next_waypoint == 1


def test_random_waypoint_starts_stay_on_streets_and_join_the_loop() -> None:
    model = make_target(make_config("fig6", target_start_random=True), CITY)
    for seed in range(20):
        rng = np.random.default_rng(seed)
        states = run(model, model.reset(rng), 150, seed)
        positions = np.array([s.position for s in states])
        assert np.all(CITY.streets.distance_to(positions) < 1e-9)
        assert states[-1].route == ()
        assert 0.0 <= loop_distance(states[-1].position) < 600.0  # on the square
    starts = {model.reset(np.random.default_rng(s)).position for s in range(20)}
    assert len(starts) == 20


# --- type 2: streets --------------------------------------------------------------------------


def test_street_target_stays_on_the_streets_at_exact_speed() -> None:
    model = StreetTarget(STREETS, CITY)
    rng = np.random.default_rng(1)
    states = run(model, model.reset(rng), 3000, seed=1)
    positions = np.array([s.position for s in states])
    assert np.all(CITY.streets.distance_to(positions) < 1e-9)
    assert CITY.points_free(positions, 6.0).all()
    for a, b in itertools.pairwise(states):
        # Segments are 37.5 m, so a 12 m step passes at most one node: the new segment's start.
        if a.edge == b.edge:
            assert math.dist(a.position, b.position) == pytest.approx(12.0)
        else:
            corner = CITY.streets.nodes[b.edge[0]]
            assert b.edge[0] == a.edge[1]
            assert math.dist(a.position, corner) + math.dist(corner, b.position) == pytest.approx(12.0)
        heading = math.atan2(*(CITY.streets.nodes[b.edge[1]] - CITY.streets.nodes[b.edge[0]])[::-1])
        assert math.cos(b.heading - heading) == pytest.approx(1.0)


def test_street_target_turns_left_straight_right_uniformly_and_never_back() -> None:
    model = StreetTarget(STREETS, CITY)
    states = run(model, model.reset(np.random.default_rng(0)), 10_000, seed=0)
    nodes = CITY.streets.nodes
    counts = np.zeros(3)  # left, straight, right
    for a, b in itertools.pairwise(states):
        if a.edge == b.edge:
            continue
        came, at, to = a.edge[0], b.edge[0], b.edge[1]
        assert to != came  # no dead ends on this map: never a U-turn
        if len(CITY.streets.neighbours[at]) != 4:
            continue
        d_in, d_out = nodes[at] - nodes[came], nodes[to] - nodes[at]
        cross = d_in[0] * d_out[1] - d_in[1] * d_out[0]  # > 0: clockwise, a right turn
        counts[0 if cross < 0 else 2 if cross > 0 else 1] += 1
    expected = counts.sum() / 3
    chi2 = float(((counts - expected) ** 2 / expected).sum())
    assert counts.sum() > 1500
    assert chi2 < 5.991  # chi-square, 2 degrees of freedom, 5 %


def test_street_target_carries_distance_through_several_nodes_and_turns_back_at_dead_ends() -> None:
    # A straight street of 5 m segments from east 0 to east 20; 12 m per step.
    nodes = np.array([(0.0, 5.0 * k) for k in range(5)])
    nbrs = ((1,), (0, 2), (1, 3), (2, 4), (3,))
    city = make_city(Grid(9, 9, 5.0), [], StreetNetwork(nodes, nbrs))
    model = StreetTarget(STREETS, city)
    states = run(model, model.on_edge(0, 1, 0.0), 4)
    # 0 -> 12; 12 -> 20 (dead end) -> 16; 16 -> 4; 4 -> 0 (dead end) -> 8.
    assert [s.position[1] for s in states[1:]] == pytest.approx([12.0, 16.0, 4.0, 8.0])
    assert [s.edge for s in states[1:]] == [(2, 3), (4, 3), (1, 0), (1, 2)]
    assert [s.heading for s in states[1:]] == pytest.approx(
        [math.pi / 2, -math.pi / 2, -math.pi / 2, math.pi / 2]
    )


def test_street_starts_are_uniform_over_street_length() -> None:
    # Two segments, 10 m and 30 m: three quarters of the starts fall on the long one.
    nodes = np.array([(0.0, 0.0), (0.0, 10.0), (0.0, 40.0)])
    city = make_city(Grid(21, 21, 5.0), [], StreetNetwork(nodes, ((1,), (0, 2), (1,))))
    model = StreetTarget(STREETS, city)
    rng = np.random.default_rng(8)
    starts = [model.reset(rng) for _ in range(4000)]
    east = np.array([s.position[1] for s in starts])
    assert abs(np.mean(east > 10.0) - 0.75) < 0.03  # std 0.007
    assert abs(np.mean([s.heading > 0 for s in starts]) - 0.5) < 0.03
    long_side = east[east > 10.0]
    assert abs(np.mean(long_side < 25.0) - 0.5) < 0.04  # uniform along the segment


def test_same_seed_same_trajectory() -> None:
    for cfg in (
        STREETS,
        make_config(None, target={"motion": "evasive"}),
        make_config("fig6", target_start_random=True),
    ):
        model = make_target(cfg, CITY)
        vehicles = np.array([[0.0, 0.0], [30.0, -40.0]])
        one = run(model, model.reset(np.random.default_rng(5)), 200, seed=6, vehicles=vehicles)
        two = run(model, model.reset(np.random.default_rng(5)), 200, seed=6, vehicles=vehicles)
        other = run(model, model.reset(np.random.default_rng(7)), 200, seed=6, vehicles=vehicles)
        assert one == two and one != other


# --- evasive ----------------------------------------------------------------------------------


def arriving_at_origin(model: StreetTarget) -> TargetState:
    """6 m short of the origin, driving north from (-37.5, 0): the step takes it 6 m past."""
    return model.on_edge(node(-37.5, 0.0), node(0.0, 0.0), 31.5)


def choices(evasion: float, vehicles: np.ndarray | None, seeds: int = 300) -> list[tuple[float, float]]:
    model = EvasiveTarget(make_config(None, target={"motion": "evasive", "evasion": evasion}), CITY)
    start = arriving_at_origin(model)
    far = []
    for seed in range(seeds):
        state = model.step(start, np.random.default_rng(seed), 2.0, vehicles)
        assert state.edge[0] == node(0.0, 0.0) and state.along_m == pytest.approx(6.0)
        far.append(tuple(CITY.streets.nodes[state.edge[1]]))
    return far


def test_evasive_target_takes_the_option_farthest_from_the_nearest_vehicle() -> None:
    # Options from the origin: N (37.5, 0), E (0, 37.5), W (0, -37.5). A vehicle on the E node
    # is 53.0 m from N, 0 from E and 75 m from W: W, always.
    assert set(choices(1.0, np.array([[0.0, 37.5]]))) == {(0.0, -37.5)}
    model = EvasiveTarget(make_config(None, target={"motion": "evasive", "evasion": 1.0}), CITY)
    after = model.step(arriving_at_origin(model), np.random.default_rng(0), 2.0, np.array([[0.0, 37.5]]))
    assert np.allclose(after.position, (0.0, -6.0)) and after.heading == pytest.approx(-math.pi / 2)
    # Vehicles at (0, -30) and on the E node: nearest-vehicle distances N 48.0, E 0, W 7.5: N.
    assert set(choices(1.0, np.array([[0.0, -30.0], [0.0, 37.5]]))) == {(37.5, 0.0)}


def test_evasive_ties_and_no_vehicles_are_uniform() -> None:
    # A vehicle on the intersection is 37.5 m from every option: a three-way tie.
    for vehicles in (np.array([[0.0, 0.0]]), None, np.empty((0, 2))):
        far = choices(1.0, vehicles)
        counts = [far.count(p) for p in ((37.5, 0.0), (0.0, 37.5), (0.0, -37.5))]
        assert sum(counts) == 300 and min(counts) > 70


def test_evasion_probability_mixes_the_escape_with_a_uniform_choice() -> None:
    # P(W) = evasion + (1 - evasion) / 3: 2/3 at evasion 0.5, 1/3 at evasion 0.
    vehicles = np.array([[0.0, 37.5]])
    half = choices(0.5, vehicles, seeds=3000)
    assert abs(half.count((0.0, -37.5)) / 3000 - 2 / 3) < 0.03
    none = choices(0.0, vehicles, seeds=3000)
    assert abs(none.count((0.0, -37.5)) / 3000 - 1 / 3) < 0.03
