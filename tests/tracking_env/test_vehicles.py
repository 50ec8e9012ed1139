"""Vehicle dynamics: the UAV's coordinated turns and the UGV's street moves, by hand-worked numbers."""

import math

import numpy as np
import pytest
import shapely
from hypothesis import given, settings
from hypothesis import strategies as st
from shapely.geometry import Polygon, box

from tracking_env.city import EXAMPLE_GEOJSON, Building, build_city
from tracking_env.config import make_config
from tracking_env.vehicles import (
    Dynamics,
    UAVDynamics,
    UGVDynamics,
    _segments_clear,
    make_dynamics,
    wrap_angle,
)
from tracking_env.visibility import Occluders

CONFIG = make_config("fig6")
CITY = build_city(CONFIG)
G = CONFIG.uav.gravity_mps2


def uav() -> UAVDynamics:
    dyn = make_dynamics("uav", CONFIG, CITY)
    assert isinstance(dyn, UAVDynamics)
    return dyn


def ugv(config=CONFIG, **kwargs) -> UGVDynamics:
    return UGVDynamics(config, CITY, **kwargs)


def test_both_types_satisfy_the_protocol() -> None:
    assert isinstance(uav(), Dynamics) and isinstance(ugv(), Dynamics)
    assert uav().n_actions == 5 and ugv().n_actions == 5
    assert ugv(make_config("fig6", ugv={"connectivity": 8})).n_actions == 9
    assert len(UAVDynamics.STATE_FIELDS) == 6 and len(UGVDynamics.STATE_FIELDS) == 4
    with pytest.raises(ValueError, match="kind"):
        make_dynamics("boat", CONFIG, CITY)  # type: ignore[arg-type]


def test_wrap_angle_keeps_half_open_interval() -> None:
    assert wrap_angle(-math.pi) == pytest.approx(math.pi)
    assert wrap_angle(3 * math.pi / 2) == pytest.approx(-math.pi / 2)
    assert wrap_angle(0.25) == pytest.approx(0.25)


# --- UAV -------------------------------------------------------------------------------------


def test_uav_full_circle_at_30_degrees_takes_the_hand_computed_period() -> None:
    # T = 2 pi V / (g tan 30°) = 62.832 / 5.6638 = 11.09 s; radius R = V² / (g tan 30°) = 17.66 m.
    period, radius = 11.0936, 17.6560
    dyn = uav()
    state = dyn.make_state(0.0, 0.0, 0.0)
    turned, t, dt = 0.0, 0.0, 0.01
    while turned < 2 * math.pi:
        nxt = dyn.step(state, 4, dt)
        turned += float(wrap_angle(nxt[3] - state[3]))
        state, t = nxt, t + dt
    assert abs(t - period) < 0.01 * period
    exact = 2 * math.pi * 10.0 / (G * math.tan(math.radians(30.0)))
    assert exact == pytest.approx(period, abs=1e-3)
    start = dyn.make_state(3.0, -4.0, 0.0)
    # One step of exactly a period closes the circle; half a period is the far side, 2R east.
    assert np.allclose(dyn.step(start, 4, exact)[:2], (3.0, -4.0), atol=1e-9)
    assert np.allclose(dyn.step(start, 4, exact / 2)[:2], (3.0, -4.0 + 2 * radius), atol=1e-3)


def test_uav_arc_matches_a_fine_runge_kutta_integration() -> None:
    dyn = uav()
    state = np.array([10.0, -20.0, 120.0, 0.3, 10.0, 0.0])
    phi, dt, n = math.radians(-15.0), 2.0, 4000

    def rate(x: np.ndarray) -> np.ndarray:
        return np.array([10.0 * math.cos(x[2]), 10.0 * math.sin(x[2]), G * math.tan(phi) / 10.0])

    x, h = np.array([10.0, -20.0, 0.3]), dt / n
    for _ in range(n):
        k1 = rate(x)
        k2 = rate(x + h / 2 * k1)
        k3 = rate(x + h / 2 * k2)
        k4 = rate(x + h * k3)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    out = dyn.step(state, 1, dt)
    assert np.allclose(out[[0, 1, 3]], x, atol=1e-9)
    assert out[5] == pytest.approx(phi)


def test_uav_keeps_speed_and_altitude_and_flies_arcs_of_length_v_dt() -> None:
    dyn = uav()
    rng = np.random.default_rng(3)
    state = dyn.sample_start(rng)
    for action in rng.integers(0, 5, size=300):
        nxt = dyn.step(state, int(action), 2.0)
        assert nxt[2] == 120.0 and nxt[4] == 10.0
        # A chord of an arc of length 20 m is at most 20 m, and equal only when flying straight.
        chord = math.dist(nxt[:2], state[:2])
        assert chord <= 20.0 + 1e-9
        assert (abs(chord - 20.0) < 1e-9) == (action == 2)
        state = nxt


def test_uav_zero_roll_flies_20_m_straight_along_the_heading() -> None:
    dyn = uav()
    out = dyn.step(dyn.make_state(5.0, 5.0, math.radians(60.0)), 2, 2.0)
    # 20 m at 60° from north: 20 cos 60° = 10 north, 20 sin 60° = 17.3205 east.
    assert np.allclose(out[:2], (15.0, 22.320508), atol=1e-6)
    assert out[3] == pytest.approx(math.radians(60.0)) and out[5] == 0.0
    moved, masked = dyn.advance(dyn.make_state(5.0, 5.0, math.radians(60.0)), 2, 2.0)
    assert masked is False and np.array_equal(moved, out)
    # A state given as a list steps the same (both vehicle types).
    assert np.array_equal(dyn.step(dyn.make_state(5.0, 5.0, math.radians(60.0)).tolist(), 2, 2.0), out)
    assert np.array_equal(ugv().step([0.0, 0.0, 0.0, 0.0], 1, 2.0), (8.0, 0.0, 0.0, 4.0))


def test_uav_positive_roll_turns_right_clockwise() -> None:
    dyn = uav()
    out = dyn.step(dyn.make_state(0.0, 0.0, 0.0), 3, 2.0)
    # heading rate g tan 15° / V = 9.81 * 0.267949 / 10 = 0.262858 rad/s, over 2 s: 0.525716 rad.
    assert out[3] == pytest.approx(0.525716, abs=1e-6)
    assert out[1] > 0.0  # it drifts east, to the right of a north heading
    left = dyn.step(dyn.make_state(0.0, 0.0, 0.0), 1, 2.0)
    assert left[3] == pytest.approx(-0.525716, abs=1e-6) and left[1] < 0.0


def test_uav_masks_are_all_true_and_starts_lie_in_the_area() -> None:
    dyn = uav()
    assert dyn.action_mask(dyn.make_state(0, 0)).tolist() == [True] * 5
    assert dyn.action_mask(np.zeros((3, 6))).shape == (3, 5)
    starts = np.array([dyn.sample_start(np.random.default_rng(s)) for s in range(200)])
    assert CITY.in_area(starts[:, :2]).all()
    assert np.all(starts[:, 2] == 120.0) and np.all(starts[:, 4] == 10.0) and np.all(starts[:, 5] == 0.0)
    assert np.all(np.abs(starts[:, 3]) <= math.pi) and starts[:, 3].std() > 1.0
    assert np.array_equal(
        dyn.sample_start(np.random.default_rng(9)), dyn.sample_start(np.random.default_rng(9))
    )


def test_uav_rejects_bad_actions_and_shapes() -> None:
    dyn = uav()
    with pytest.raises(ValueError):
        dyn.step(dyn.make_state(0, 0), 5, 2.0)
    with pytest.raises(ValueError):
        dyn.step(dyn.make_state(0, 0), -1, 2.0)
    with pytest.raises(TypeError):
        dyn.step(dyn.make_state(0, 0), 1.0, 2.0)  # type: ignore[arg-type]
    with pytest.raises(ValueError):
        dyn.step(np.zeros(4), 0, 2.0)


uav_rows = st.tuples(
    st.floats(-300, 300),
    st.floats(-300, 300),
    st.floats(10, 500),
    st.floats(-math.pi, math.pi),
    st.floats(1, 60),
    st.floats(-0.5, 0.5),
    st.integers(0, 4),
)


@settings(max_examples=60, deadline=None)
@given(st.lists(uav_rows, min_size=1, max_size=30), st.floats(0.01, 10.0))
def test_uav_batched_step_equals_single_steps(rows: list, dt: float) -> None:
    dyn = uav()
    states = np.array([r[:6] for r in rows])
    actions = np.array([r[6] for r in rows])
    batch = dyn.step(states, actions, dt)
    single = np.array([dyn.step(s, int(a), dt) for s, a in zip(states, actions, strict=True)])
    assert batch.shape == states.shape
    assert np.allclose(batch, single, rtol=0.0, atol=1e-9)
    assert np.array_equal(dyn.position(batch), batch[:, :2])


# --- UGV -------------------------------------------------------------------------------------


def test_ugv_at_the_origin_all_four_moves_are_legal() -> None:
    dyn = ugv()
    assert dyn.action_mask(dyn.make_state(0.0, 0.0)).tolist() == [True] * 5
    out = dyn.step(dyn.make_state(0.0, 0.0), 1, 2.0)
    assert np.allclose(out, (8.0, 0.0, 0.0, 4.0))
    out = dyn.step(dyn.make_state(0.0, 0.0), 3, 2.0)
    assert np.allclose(out, (-8.0, 0.0, math.pi, 4.0))


def test_ugv_between_blocks_on_an_east_west_street_cannot_go_north_or_south() -> None:
    # (0, 18.75) is on the street north = 0 between the blocks spanning north 6.25..31.25 and
    # -31.25..-6.25 (east 6.25..31.25). N and S end 8 m away, inside a block; E and W end at
    # east 26.75 and 10.75, still on the street, more than 1 m from every wall.
    dyn = ugv()
    state = dyn.make_state(0.0, 18.75, math.pi / 2)
    assert dyn.action_mask(state).tolist() == [True, False, True, False, True]
    assert np.allclose(dyn.step(state, 2, 2.0), (0.0, 26.75, math.pi / 2, 4.0))
    assert np.allclose(dyn.step(state, 4, 2.0), (0.0, 10.75, -math.pi / 2, 4.0))
    blocked = dyn.step(state, 1, 2.0)
    assert np.array_equal(blocked, (0.0, 18.75, math.pi / 2, 0.0))
    # advance reports the masked move (and only it): stay and legal moves are not blocked.
    moved, masked = dyn.advance(state, 3, 2.0)
    assert masked is True and np.array_equal(moved, blocked)
    assert [dyn.advance(state, a, 2.0)[1] for a in (0, 2, 4)] == [False, False, False]
    assert np.array_equal(dyn.advance(state, 2, 2.0)[0], dyn.step(state[None], np.array([2]), 2.0)[0])


def test_ugv_cannot_leave_the_grid_area() -> None:
    # (0, 118) lies east of the last block column (east 81.25..106.25); 118 + 8 = 126 > 122.5.
    dyn = ugv()
    assert dyn.action_mask(dyn.make_state(0.0, 118.0)).tolist() == [True, True, False, True, True]


def test_ugv_diagonals_keep_the_clearance_at_block_corners() -> None:
    # A diagonal move from the origin ends at (5.657, 5.657), 0.839 m from the corner (6.25, 6.25)
    # of the block to the north-east: illegal with 1 m clearance, legal with 0.5 m.
    eight = make_config("fig6", ugv={"connectivity": 8})
    assert ugv(eight).action_mask(np.zeros(4)).tolist() == [True] * 5 + [False] * 4
    loose = make_config("fig6", ugv={"connectivity": 8, "clearance_m": 0.5})
    dyn = ugv(loose)
    assert dyn.action_mask(np.zeros(4)).tolist() == [True] * 9
    out = dyn.step(np.zeros(4), 5, 2.0)
    assert np.allclose(out, (5.656854, 5.656854, math.pi / 4, 4.0), atol=1e-6)
    assert (
        ugv(eight).action_mask(np.array([0.0, 18.75, 0.0, 0.0])).tolist()
        == [
            True,
            False,
            True,
            False,
            True,
        ]
        + [False] * 4
    )


def test_ugv_masks_agree_with_the_city_segment_test() -> None:
    dyn = ugv()
    rng = np.random.default_rng(5)
    for _ in range(100):
        state = dyn.sample_start(rng)
        mask = dyn.action_mask(state)
        for action, step in zip(range(1, 5), ((8, 0), (0, 8), (-8, 0), (0, -8)), strict=True):
            end = state[:2] + step
            expected = CITY.segment_free(state[:2], end, 1.0) and bool(CITY.in_area(end[None])[0])
            assert mask[action] == expected


@pytest.mark.parametrize("respect_mask", [True, False])
def test_ugv_random_walk_never_enters_a_building(respect_mask: bool) -> None:
    dyn = ugv(make_config("fig6", ugv={"connectivity": 8}))
    rng = np.random.default_rng(11)
    state = dyn.sample_start(rng)
    path = [state]
    blocked_seen = 0
    for _ in range(10_000):
        mask = dyn.action_mask(state)
        action = int(rng.choice(np.flatnonzero(mask))) if respect_mask else int(rng.integers(dyn.n_actions))
        nxt = dyn.step(state, action, 2.0)
        moved = math.dist(nxt[:2], state[:2])
        assert moved <= 8.0 + 1e-9
        if mask[action] and action:
            assert moved == pytest.approx(8.0) and nxt[3] == 4.0
        else:
            blocked_seen += not mask[action]
            assert np.array_equal(nxt[:3], state[:3]) and nxt[3] == 0.0
        path.append(nxt)
        state = nxt
    path = np.array(path)
    assert CITY.points_free(path[:, :2], 1.0).all() and CITY.in_area(path[:, :2]).all()
    assert blocked_seen == 0 if respect_mask else blocked_seen > 1000
    # It explores: the walk spans much of the map.
    assert np.ptp(path[:, 0]) > 60.0 and np.ptp(path[:, 1]) > 60.0


def test_ugv_masks_are_cached_read_only_and_bounded() -> None:
    dyn = ugv(max_cached_masks=10)
    state = dyn.make_state(0.0, 0.0)
    first = dyn.action_mask(state)
    assert dyn.action_mask(state.copy()) is first
    assert not first.flags.writeable
    for k in range(50):
        dyn.action_mask(dyn.make_state(0.0, 0.1 * k))
    assert dyn.n_cached_masks == 10
    assert dyn.action_mask(state).tolist() == [True] * 5


def test_ugv_starts_are_free_reproducible_and_at_rest() -> None:
    dyn = ugv()
    starts = np.array([dyn.sample_start(np.random.default_rng(s)) for s in range(300)])
    assert CITY.points_free(starts[:, :2], 1.0).all() and CITY.in_area(starts[:, :2]).all()
    assert np.all(starts[:, 2:] == 0.0)
    assert np.ptp(starts[:, 0]) > 150.0 and np.ptp(starts[:, 1]) > 150.0
    assert np.array_equal(
        dyn.sample_start(np.random.default_rng(4)), dyn.sample_start(np.random.default_rng(4))
    )


ugv_rows = st.tuples(
    st.sampled_from([0.0, 8.0, -8.0, 18.75, 37.5, 40.0, 112.0]),
    st.sampled_from([0.0, 8.0, -16.0, 18.75, 36.0, -75.0, 118.0]),
    st.floats(-math.pi, math.pi),
    st.integers(0, 8),
)


@settings(max_examples=60, deadline=None)
@given(st.lists(ugv_rows, min_size=1, max_size=30))
def test_ugv_batched_step_and_masks_equal_single_ones(rows: list) -> None:
    dyn = ugv(make_config("fig6", ugv={"connectivity": 8}))
    states = np.array([(n, e, h, 0.0) for n, e, h, _ in rows])
    actions = np.array([r[3] for r in rows])
    batch = dyn.step(states, actions, 2.0)
    single = np.array([dyn.step(s, int(a), 2.0) for s, a in zip(states, actions, strict=True)])
    assert np.array_equal(batch, single)
    assert np.array_equal(dyn.action_mask(states), np.array([dyn.action_mask(s) for s in states]))


@pytest.mark.parametrize("layout", ["blocks", "geojson"])
def test_ugv_clearance_kernel_equals_shapely_distances(layout: str) -> None:
    # The GeoJSON district has courtyards (holes) and multi-part buildings.
    config = (
        CONFIG
        if layout == "blocks"
        else make_config(None, city={"layout": "geojson", "geojson_path": str(EXAMPLE_GEOJSON)})
    )
    city = build_city(config)
    occ = Occluders.from_city(city)
    rng = np.random.default_rng(3)
    starts = rng.uniform(-125, 125, (2000, 2))
    ends = starts + rng.uniform(-12, 12, (2000, 2))
    for clearance in (0.0, 1.0, 2.5):
        got = _segments_clear(starts, ends, occ.edges, occ.edge_offsets, occ.bboxes, clearance)
        want = [city.segment_free(a, b, clearance) for a, b in zip(starts, ends, strict=True)]
        assert got.tolist() == want
        assert 0.05 < got.mean() < 0.95


def test_ugv_clearance_kernel_agrees_with_shapely_on_ties_and_touches() -> None:
    # Segments on a half-metre lattice around three squares (two share a corner), and the
    # hand-made ties at exactly the clearance: the kernel must decide them as shapely does.
    squares = [box(0, 0, 4, 4), box(4, 4, 8, 8), box(8, 0, 12, 4)]
    occ = Occluders.from_buildings([Building(square, 10.0) for square in squares])
    union = shapely.union_all(squares)
    rng = np.random.default_rng(0)
    values = np.array([-2, -1, 0, 0.5, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12], dtype=float)
    starts, ends = rng.choice(values, (4000, 2)), rng.choice(values, (4000, 2))
    moving = ~(starts == ends).all(axis=1)
    starts, ends = starts[moving], ends[moving]
    lines = shapely.linestrings(np.stack([starts, ends], axis=1))
    for clearance in (0.0, 1.0, 2.0):
        want = ~(shapely.intersects(union, lines) | shapely.dwithin(union, lines, clearance))
        got = _segments_clear(starts, ends, occ.edges, occ.edge_offsets, occ.bboxes, clearance)
        assert got.tolist() == want.tolist()
    # Exactly 1 m from a corner or a wall: blocked with 1 m of clearance, as "more than" demands.
    for square, start, end in (
        (box(4, 4, 8, 8), (1.0, 7.0), (5.0, 10.0)),
        (box(0, 0, 4, 4), (5.0, 2.0), (5.0, 3.0)),
    ):
        single = Occluders.from_buildings([Building(square, 10.0)])
        args = (single.edges, single.edge_offsets, single.bboxes)
        assert not _segments_clear(np.array([start]), np.array([end]), *args, 1.0)[0]
        assert _segments_clear(np.array([start]), np.array([end]), *args, 0.999)[0]
    # Touching a vertex with no clearance is blocked.
    kite = Polygon([(0, 0), (7, 3), (4, 10), (-3, 7)])
    single = Occluders.from_buildings([Building(kite, 10.0)])
    args = (single.edges, single.edge_offsets, single.bboxes)
    assert not _segments_clear(np.array([(7.3, -6.0)]), np.array([(7.0, 3.0)]), *args, 0.0)[0]


def test_ugv_starts_avoid_enclosed_courtyards() -> None:
    # The example district has one 20 m x 20 m courtyard around (-35, -35): free, but walled in.
    config = make_config(None, city={"layout": "geojson", "geojson_path": str(EXAMPLE_GEOJSON)})
    city = build_city(config)
    courtyard = np.array([[-35.0, -35.0]])
    assert city.points_free(courtyard, 1.0)[0] and city.in_courtyard(courtyard)[0]
    assert not city.in_courtyard(np.array([[0.0, 0.0]]))[0]
    assert not CITY.in_courtyard(np.array([[0.0, 0.0], [18.75, 18.75]])).any()  # street, building
    dyn = UGVDynamics(config, city)
    rng = np.random.default_rng(0)
    starts = np.array([dyn.sample_start(rng)[:2] for _ in range(2000)])
    assert not city.in_courtyard(starts).any()
    assert city.points_free(starts, 1.0).all()
