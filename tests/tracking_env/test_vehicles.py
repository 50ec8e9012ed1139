"""Vehicle dynamics: the UAV's coordinated turns and the UGV's street moves, by hand-worked numbers."""

import math

import numpy as np
import pytest
import shapely
from hypothesis import given, settings
from hypothesis import strategies as st
from shapely.geometry import Polygon, box

import tracking_env
from tracking_env.city import EXAMPLE_GEOJSON, Building, MapError, build_city, make_city
from tracking_env.config import SCENARIOS, ConfigError, make_config, sweep_point
from tracking_env.grid import Grid
from tracking_env.roads import ROAD_OFFSETS
from tracking_env.vehicles import (
    ROAD_UGV_ROW,
    UAV_ROW,
    UGV_DIRECTIONS,
    Dynamics,
    RoadUGVDynamics,
    UAVDynamics,
    UGVDynamics,
    _segments_clear,
    make_dynamics,
    wrap_angle,
)
from tracking_env.visibility import Occluders
from tracking_env.world import Streams, World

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


# --- road-bound UGV (ugv.motion="road", the paper's UGV) -------------------------------------


def road_ugv(config=CONFIG, city=CITY) -> RoadUGVDynamics:
    dyn = make_dynamics("ugv", config, city)
    assert isinstance(dyn, RoadUGVDynamics)
    return dyn


def hand_road_cells(config=CONFIG) -> np.ndarray:
    """(49, 49) road cells of the paper's map, in closed form: a cell centre inside the square the
    outer streets' outer edges bound (|north|, |east| < 112.5 + 6.25 m) and more than 1 m from
    every one of the 36 blocks (centres at (i - 2.5) 37.5 m, 25 m square), whatever the heights
    or density of ``config``."""
    north, east = np.meshgrid((np.arange(49) - 24) * 5.0, (np.arange(49) - 24) * 5.0, indexing="ij")
    road = (np.abs(north) < 118.75) & (np.abs(east) < 118.75)
    for i in range(6):
        for j in range(6):
            dn = np.maximum(np.abs(north - (i - 2.5) * 37.5) - 12.5, 0.0)
            de = np.maximum(np.abs(east - (j - 2.5) * 37.5) - 12.5, 0.0)
            road &= np.hypot(dn, de) > 1.0
    return road


def test_road_ugv_is_the_paper_default_with_the_free_ugvs_action_space() -> None:
    assert CONFIG.ugv.motion == "road" and CONFIG.ugv.road_cells == "streets"
    dyn = road_ugv()
    assert isinstance(dyn, Dynamics) and dyn.n_actions == 5
    assert road_ugv(make_config("fig6", ugv={"connectivity": 8})).n_actions == 9
    assert isinstance(make_dynamics("ugv", make_config("fig6", ugv={"motion": "free"}), CITY), UGVDynamics)
    # The actions move along the free UGV's unit directions, one cell each.
    np.testing.assert_array_equal(ROAD_OFFSETS, np.rint(UGV_DIRECTIONS * math.sqrt(2)).clip(-1, 1))
    with pytest.raises(
        ConfigError, match=r"ugv.motion='rail' is not allowed: expected one of \['road', 'free'\]"
    ):
        make_config("fig6", ugv={"motion": "rail"})
    with pytest.raises(ConfigError, match=r"covers 4\.0 m, less than a cell"):
        road_ugv(make_config("fig6", ugv={"speed_mps": 2.0}))


def test_road_cells_of_the_paper_map_are_the_street_cells_worked_by_hand() -> None:
    roads = road_ugv().roads
    np.testing.assert_array_equal(roads.cells, hand_road_cells())
    # A street 12.5 m wide holds 3 cells across where its centre-line is on cell centres (0,
    # ±75 m: -5, 0, 5 m) and 2 where it is on cell boundaries (±37.5, ±112.5 m: 35, 40 m). Down
    # the column at east 20 m (between blocks): 3 x 3 + 4 x 2 street cells; down the street at
    # east 0: every cell but the margin ones at ±120 m.
    assert roads.cells[:, 28].sum() == 3 * 3 + 4 * 2 and roads.cells[:, 24].sum() == 47
    assert roads.n_cells == 1309


def test_every_height_density_and_seed_of_a_layout_shares_its_roads_and_the_caches_are_bounded() -> None:
    from tracking_env import roads as roads_module

    base = make_config("fig6")
    variants = [
        make_config("fig6", city={"density": 0.6, "seed": 7, "height_min_m": 20.0, "height_max_m": 90.0}),
        make_config(
            "fig6", city={"density": 0.95, "seed": 123456, "height_min_m": 40.0, "height_max_m": 41.0}
        ),
    ]
    shared = roads_module.road_graph(base, build_city(base))
    for config in variants:
        city = build_city(config)
        assert roads_module.road_graph(config, city) is shared
        assert roads_module.street_layout_city(config, city) is roads_module.street_layout_city(base, CITY)
        # The shared graph is the one this very map would build for itself.
        fresh = roads_module._build(config, city)
        np.testing.assert_array_equal(fresh.cells, shared.cells)
        np.testing.assert_array_equal(fresh.moves, shared.moves)
    # Roads bounded by the map as built depend on its seed and density.
    own = make_config("fig6", ugv={"road_cells": "free"}, city={"density": 0.6, "seed": 7})
    assert roads_module.road_graph(own, build_city(own)) is not shared
    # Each cache keeps its newest CACHE_ENTRIES entries: the oldest is built again.
    oldest = roads_module.street_layout_city(base, CITY)
    for width in np.linspace(10.0, 12.0, roads_module.CACHE_ENTRIES + 2):
        config = make_config("fig6", city={"street_width_m": float(width)})
        roads_module.street_layout_city(config, build_city(config))
    assert len(roads_module._STREET_LAYOUTS) == roads_module.CACHE_ENTRIES
    rebuilt = roads_module.street_layout_city(base, CITY)
    assert rebuilt is not oldest and rebuilt.fingerprint == oldest.fingerprint


def test_a_road_start_snaps_to_the_nearest_road_cell_centre_worked_by_hand() -> None:
    roads = road_ugv().roads
    # Cell (r, c) has its centre at ((r - 24) 5, (c - 24) 5) m. (1.2, -0.4) m lies in the
    # crossing's cell (24, 24), whose centre (0, 0) is nearest.
    assert roads.snap(1.2, -0.4) == (24, 24)
    # (3.0, 0.0) lies in cell (25, 24), 2 m from its centre (5, 0) and 3 m from (0, 0).
    assert roads.snap(3.0, 0.0) == (25, 24)
    # (2.5, 2.5), the corner of four road cells, is 3.54 m from each centre: the tie goes to
    # the cell holding the point (boundaries belong to the cell north and east of them).
    assert roads.snap(2.5, 2.5) == (25, 25)
    # (8.0, 8.0) lies in cell (26, 26), inside the block whose corner is (6.25, 6.25); of its
    # neighbours the road cells are (25, 25), (25, 26), (25, 27), (26, 25) and (27, 25), and
    # the nearest centres, (5, 10) and (10, 5) m, are both sqrt(13) m away: the tie goes to the
    # lowest (row, col).
    assert not roads.cells[26, 26]
    assert roads.snap(8.0, 8.0) == (25, 26)
    # (25, 25) lies deep in that block: no road cell within one cell.
    with pytest.raises(ValueError, match="no road cell within one cell"):
        roads.snap(25.0, 25.0)


def test_road_ugv_at_an_intersection_has_exactly_the_hand_worked_moves() -> None:
    dyn = road_ugv(make_config("fig6", ugv={"connectivity": 8}))
    # (5, 5): the north-east corner of the crossing at the origin. N (10, 5) and E (5, 10) are
    # street cells, NE (10, 10) is inside the block whose corner is (6.25, 6.25); SE (0, 10) and
    # NW (10, 0) pass 1.77 m from that corner (more than the 1 m clearance).
    corner = dyn.make_state(5.0, 5.0)
    assert dyn.action_mask(corner).tolist() == [1, 1, 1, 1, 1, 0, 1, 1, 1]
    assert sorted(dyn.roads.neighbours(25, 25)) == sorted(
        [(26, 25), (25, 26), (24, 25), (25, 24), (24, 26), (24, 24), (26, 24)]
    )
    # (0, 0), the centre of the crossing: all eight neighbours are street cells.
    assert dyn.action_mask(dyn.make_state(0.0, 0.0)).all()
    # Each move lands on the neighbouring cell centre, 5 m or 7.07 m away.
    for action, (north, east) in {1: (10, 5), 2: (5, 10), 6: (0, 10), 8: (10, 0)}.items():
        moved = dyn.step(corner, action, 2.0)
        np.testing.assert_array_equal(moved[:2], (north, east))
        assert moved[3] == pytest.approx(math.dist(moved[:2], corner[:2]) / 2.0)
    assert dyn.step(corner, 2, 2.0)[2] == pytest.approx(math.pi / 2)


def test_a_road_move_into_a_building_cell_is_masked_and_keeps_the_ugv_in_place() -> None:
    dyn = road_ugv()
    # (5, 20): the north lane of the east-west street at 0, beside the block spanning 6.25..31.25.
    state = dyn.make_state(5.0, 20.0, 0.3)
    assert dyn.action_mask(state).tolist() == [1, 0, 1, 1, 1]
    assert CITY.heights_m[26, 28] == 40.0  # the cell north, (10, 20), is a building cell
    moved, masked = dyn.advance(state, 1, 2.0)
    assert masked and np.array_equal(moved, (5.0, 20.0, state[2], 0.0))
    assert np.array_equal(dyn.step(state, 1, 2.0), moved)
    moved, masked = dyn.advance(state, 3, 2.0)
    assert not masked and np.array_equal(moved, (0.0, 20.0, math.pi, 2.5))
    # A batch steps and masks row by row like single states.
    batch = np.stack([state, dyn.make_state(0.0, 0.0)])
    np.testing.assert_array_equal(dyn.step(batch, np.array([1, 1]), 2.0)[:, :2], [(5.0, 20.0), (5.0, 0.0)])
    assert dyn.action_mask(batch).tolist() == [[1, 0, 1, 1, 1], [1] * 5]


def test_a_short_step_reaches_no_neighbouring_cell() -> None:
    dyn = road_ugv(make_config("fig6", ugv={"connectivity": 8}))
    centre = dyn.make_state(0.0, 0.0)
    # 4 m/s: 1 s covers 4 m (no cell), 1.5 s 6 m (the 5 m moves, not the 7.07 m diagonals).
    assert dyn.action_mask(centre, 1.0).tolist() == [1] + [0] * 8
    assert dyn.action_mask(centre, 1.5).tolist() == [1] * 5 + [0] * 4
    assert np.array_equal(dyn.step(centre, 5, 1.5), centre)


def test_road_ugv_starts_snap_to_the_nearest_road_cell_centre() -> None:
    dyn = road_ugv()
    # (-37.5, 0) lies on the boundary between the cells centred at -40 and -35 m north: the tie
    # goes to the cell holding the point, -35 (boundaries belong to the cell north of them).
    assert dyn.make_state(-37.5, 0.0)[:2].tolist() == [-35.0, 0.0]
    assert dyn.make_state(-37.6, 0.2, 1.0).tolist() == [-40.0, 0.0, 1.0, 0.0]
    # The margin beyond the outer street is not a road: (121, 0) snaps south onto the street.
    assert dyn.make_state(121.0, 0.0)[:2].tolist() == [115.0, 0.0]
    with pytest.raises(ValueError, match=r"no road cell within one cell .* \(north 18.75, east 18.75\)"):
        dyn.make_state(18.75, 18.75)
    with pytest.raises(ValueError, match="must be at a road cell centre"):
        dyn.action_mask(np.array([-37.5, 0.0, 0.0, 0.0]))
    with pytest.raises(ValueError, match="must be at a road cell centre"):
        dyn.step(np.array([20.0, 20.0, 0.0, 0.0]), 0, 2.0)
    # The paper's fig6 start (-37.5, 0) through the environment's world.
    world = World.from_config(CONFIG)
    state, _ = world.reset(Streams.from_seed(0))
    assert state.vehicles[1][:2].tolist() == [-35.0, 0.0]


def test_snapping_breaks_an_exact_tie_between_neighbours_by_the_lowest_cell() -> None:
    # A 7 x 7 grid with one building over the centre of cell (4, 4), (2.5..7.5)²; with 3 m of
    # clearance the cells centred 2.5 m from it, (0, 5) among them, are no roads.
    config = make_config(None, grid={"rows": 7, "cols": 7}, ugv={"road_cells": "free", "clearance_m": 3.0})
    city = make_city(Grid(7, 7, 5.0), [Building(box(2.5, 2.5, 7.5, 7.5), 10.0)], None)
    dyn = road_ugv(config, city)
    assert not dyn.roads.cells[3, 4] and dyn.roads.cells[3, 3] and dyn.roads.cells[3, 5]
    # (0.4, 5) is 5.016 m from both (0, 0) and (0, 10): the lower column wins.
    assert dyn.make_state(0.4, 5.0)[:2].tolist() == [0.0, 0.0]
    assert dyn.make_state(0.4, 5.1)[:2].tolist() == [0.0, 10.0]


def test_a_diagonal_past_a_building_corner_is_masked() -> None:
    # The same building with 1 m of clearance: from (0, 5) the diagonals NW to (5, 0) and NE to
    # (5, 10) both end on road cells but touch the building's corners (2.5, 2.5) and (2.5, 7.5).
    config = make_config(None, grid={"rows": 7, "cols": 7}, ugv={"road_cells": "free", "connectivity": 8})
    city = make_city(Grid(7, 7, 5.0), [Building(box(2.5, 2.5, 7.5, 7.5), 10.0)], None)
    dyn = road_ugv(config, city)
    assert dyn.roads.cells[4, 3] and dyn.roads.cells[4, 5]
    assert dyn.action_mask(dyn.make_state(0.0, 5.0)).tolist() == [1, 0, 1, 1, 1, 0, 1, 1, 0]
    # Moves are symmetric: (5, 0) cannot come back SE to (0, 5) either.
    assert not dyn.action_mask(dyn.make_state(5.0, 0.0))[6]
    assert (dyn.roads.moves[..., 0] == dyn.roads.cells).all()


def test_a_random_road_episode_stays_on_road_cell_centres_within_the_speed_limit() -> None:
    config = make_config("fig9", ugv={"connectivity": 8})
    dyn = road_ugv(config)
    road = hand_road_cells()
    rng = np.random.default_rng(5)
    state = dyn.sample_start(rng, CITY)
    lengths = set()
    blocked = 0
    for action in rng.integers(0, 9, size=1500):
        nxt, masked = dyn.advance(state, int(action), 2.0)
        blocked += masked
        row, col = (nxt[:2] / 5.0 + 24.0).tolist()
        assert row == int(row) and col == int(col) and road[int(row), int(col)]
        step = math.dist(nxt[:2], state[:2])
        assert step <= config.ugv.speed_mps * config.dt_s
        assert nxt[3] == pytest.approx(step / 2.0)
        lengths.add(round(step, 6))
        np.testing.assert_array_equal(nxt, dyn.step(state, int(action), 2.0))
        state = nxt
    assert lengths == {0.0, 5.0, round(5 * math.sqrt(2), 6)} and blocked > 100
    starts = np.array([dyn.sample_start(np.random.default_rng(s))[:2] for s in range(300)])
    assert road[tuple(np.rint(starts / 5.0 + 24.0).astype(int).T)].all()
    assert len({tuple(s) for s in starts}) > 200


def sweep_worlds(name: str, **ugv) -> list[World]:
    scenario = SCENARIOS[name]
    base = make_config(name, ugv=ugv) if ugv else make_config(name)
    return [World.from_config(sweep_point(base, scenario.sweep_path, v)) for v in scenario.sweep_values]


@pytest.mark.parametrize("name", ["fig13", "fig14"])
def test_sweeps_keep_the_road_graph_and_the_target_streets_fixed(name: str) -> None:
    worlds = sweep_worlds(name)
    # The sweeps change the map (fig13 at 0 m has no building at all, fig14 drops lots) ...
    assert len({w.city.fingerprint for w in worlds}) == 6
    assert worlds[0].city.free.sum() > worlds[-1].city.free.sum()
    # ... but neither the UGV's roads nor the target's street graph.
    for world in worlds:
        roads = world.dynamics["ugv"].roads
        np.testing.assert_array_equal(roads.cells, hand_road_cells())
        np.testing.assert_array_equal(roads.moves, worlds[-1].dynamics["ugv"].roads.moves)
        np.testing.assert_array_equal(world.city.streets.nodes, worlds[-1].city.streets.nodes)
        assert world.city.streets.neighbours == worlds[-1].city.streets.neighbours


@pytest.mark.parametrize("name", ["fig13", "fig14"])
def test_free_road_cells_follow_the_swept_map(name: str) -> None:
    worlds = sweep_worlds(name, road_cells="free")
    cells = [w.dynamics["ugv"].roads.cells for w in worlds]
    # At full height and density the free cells are the streets plus the margin ring at ±120 m.
    margin = np.ones((49, 49), dtype=bool)
    margin[1:-1, 1:-1] = False
    np.testing.assert_array_equal(cells[-1], hand_road_cells() | margin)
    # With lots empty (or 0 m high) more cells are roads, never fewer.
    assert cells[0].sum() > cells[-1].sum() and (cells[0] >= cells[-1]).all()


@pytest.mark.parametrize(("clearance_m", "legal"), [(1.0, True), (2.0, False)])
def test_a_diagonal_keeps_the_clearance_from_a_corner(clearance_m: float, legal: bool) -> None:
    # A building (3.5..7.5)²: the diagonal from (0, 5) to (5, 0) runs along north + east = 5,
    # 2 / sqrt(2) = 1.41 m from the corner (3.5, 3.5); both ends are 3.5 m from the building.
    config = make_config(
        None,
        grid={"rows": 7, "cols": 7},
        ugv={"road_cells": "free", "connectivity": 8, "clearance_m": clearance_m},
    )
    city = make_city(Grid(7, 7, 5.0), [Building(box(3.5, 3.5, 7.5, 7.5), 10.0)], None)
    dyn = road_ugv(config, city)
    assert dyn.roads.cells[3, 4] and dyn.roads.cells[4, 3]
    assert dyn.action_mask(dyn.make_state(0.0, 5.0))[8] == legal


def test_a_map_without_road_cells_and_a_foreign_grid_are_refused() -> None:
    city = make_city(Grid(7, 7, 5.0), [Building(box(2.5, 2.5, 7.5, 7.5), 10.0)], None)
    # 30 m of clearance: every cell centre of the 35 m square is closer than that to the building.
    config = make_config(None, grid={"rows": 7, "cols": 7}, ugv={"road_cells": "free", "clearance_m": 30.0})
    with pytest.raises(MapError, match=r"no road cell: no cell centre keeps ugv.clearance_m=30.0 m"):
        road_ugv(config, city)
    with pytest.raises(ValueError, match="differs from the road graph's grid"):
        road_ugv().sample_start(np.random.default_rng(0), city)


# --- the road UGV in the fused team kernel ---------------------------------------------------


def test_the_default_world_moves_its_road_ugv_in_the_fused_kernel(monkeypatch: pytest.MonkeyPatch) -> None:
    world = World.from_config(CONFIG)
    assert world._team is not None and world._team.row_kinds.tolist() == [UAV_ROW, ROAD_UGV_ROW]

    def python_step(*args: object, **kwargs: object) -> None:
        raise AssertionError("a per-world Python road step ran")

    for name in ("advance", "advance_batch", "step", "legal_moves", "action_mask"):
        monkeypatch.setattr(RoadUGVDynamics, name, python_step)
    monkeypatch.setattr(World, "_advance_by_kind", python_step)
    env = tracking_env.parallel_env(observation="dict")
    observations, _ = env.reset(seed=3)
    rng = np.random.default_rng(3)
    start = env.world_state.vehicles[1].copy()
    for _ in range(40):
        actions = {a: int(rng.choice(np.flatnonzero(observations[a]["action_mask"]))) for a in env.agents}
        observations, *_ = env.step(actions)
    # The UGV moved, and stayed on road cell centres (5 m apart, the grid's cell side).
    ugv_position = env.world_state.vehicles[1][:2]
    assert not np.array_equal(ugv_position, start[:2])
    assert hand_road_cells()[tuple(np.rint(ugv_position / 5.0 + 24.0).astype(int))]


#: The heading (rad) after each UGV move, worked by hand: N 0, E pi/2, S pi, W -pi/2, then the
#: diagonals NE, SE, SW, NW.
HAND_HEADINGS = (
    0.0,
    0.0,
    math.pi / 2,
    math.pi,
    -math.pi / 2,
    math.pi / 4,
    3 * math.pi / 4,
    -3 * math.pi / 4,
    -math.pi / 4,
)


def brute_force_road_move(
    row: int, col: int, action: int, dt: float, connectivity: int
) -> tuple[bool, tuple]:
    """(legal, (north, east, heading, speed) after the move) of a road UGV at the centre of road
    cell (row, col) of the paper's map heading 0.3 rad, from the hand-worked road cells and one
    shapely clearance test of the straight segment between the two cell centres."""
    road = hand_road_cells()
    north, east = (row - 24) * 5.0, (col - 24) * 5.0
    if action == 0:
        return True, (north, east, 0.3, 0.0)
    dr, dc = ROAD_OFFSETS[action].tolist()
    length = 5.0 * math.hypot(dr, dc)
    legal = (
        action <= connectivity
        and 0 <= row + dr < 49
        and 0 <= col + dc < 49
        and road[row + dr, col + dc]
        and length <= CONFIG.ugv.speed_mps * dt
        and CITY.segment_free((north, east), (north + 5.0 * dr, east + 5.0 * dc), CONFIG.ugv.clearance_m)
    )
    if not legal:
        return False, (north, east, 0.3, 0.0)
    return True, (north + 5.0 * dr, east + 5.0 * dc, HAND_HEADINGS[action], length / dt)


@pytest.mark.parametrize(("connectivity", "dt_s"), [(4, 2.0), (8, 2.0), (8, 1.5)])
def test_the_road_row_function_agrees_with_a_brute_force_move(connectivity: int, dt_s: float) -> None:
    config = make_config("fig6", dt_s=dt_s, ugv={"connectivity": connectivity})
    world = World.from_config(config)
    dyn = world.dynamics["ugv"]
    team = world._team
    assert isinstance(dyn, RoadUGVDynamics) and team is not None
    rng = np.random.default_rng(connectivity)
    cells = np.argwhere(hand_road_cells())[rng.integers(0, 1309, size=400)]
    n_actions = 1 + connectivity
    actions = rng.integers(0, n_actions, size=len(cells))
    states = np.array([((r - 24) * 5.0, (c - 24) * 5.0, 0.3, 1.0) for r, c in cells.tolist()])
    # The fused kernel: world b holds a UAV and the road UGV at states[b].
    vehicles = np.zeros((len(cells), 2, 6))
    vehicles[:, 0] = make_dynamics("uav", config, CITY).make_state(0.0, 0.0)
    vehicles[:, 1, :4] = states
    team_actions = np.stack([np.zeros(len(cells), dtype=np.int64), actions], axis=1)
    masks = team.masks(vehicles)
    moved, blocked = team.advance(vehicles, team_actions, masks)
    batch_moved = dyn.step(states, actions, dt_s)
    n_blocked = n_moved = 0
    for k, ((row, col), action) in enumerate(zip(cells.tolist(), actions.tolist(), strict=True)):
        legal, expected = brute_force_road_move(row, col, action, dt_s, connectivity)
        reference_mask = [brute_force_road_move(row, col, a, dt_s, connectivity)[0] for a in range(n_actions)]
        assert masks[k, 1].tolist() == reference_mask
        assert masks[k, 0].tolist() == [True] * 5 + [False] * (n_actions - 5)
        for got, masked in ((moved[k, 1, :4], bool(blocked[k, 1])), dyn.advance(states[k], action, dt_s)):
            assert masked == (not legal)
            assert got[:2].tolist() == list(expected[:2])
            assert got[2] == pytest.approx(expected[2], abs=1e-12)
            assert got[3] == pytest.approx(expected[3], rel=1e-12)
        np.testing.assert_array_equal(batch_moved[k], dyn.advance(states[k], action, dt_s)[0])
        n_blocked += not legal
        n_moved += legal and action != 0
    assert n_blocked > 20 and n_moved > 100
    # The step kernel of the world moves as advance and finds the masks at the new poses.
    stepped, stepped_blocked, next_masks = team.step(vehicles, team_actions, masks)
    np.testing.assert_array_equal(stepped, moved)
    np.testing.assert_array_equal(stepped_blocked, blocked)
    np.testing.assert_array_equal(next_masks, team.masks(moved))
    # A road UGV off the road cell centres is refused by every path, naming the position.
    vehicles[3, 1, :2] = (20.0, 20.0)
    for call in (
        lambda: team.masks(vehicles),
        lambda: team.advance(vehicles, team_actions, masks),
        lambda: team.step(vehicles, team_actions, masks),
        lambda: dyn.step(vehicles[:, 1, :4], actions, dt_s),
    ):
        with pytest.raises(ValueError, match=r"must be at a road cell centre, got \(north 20.0, east 20.0\)"):
            call()


@pytest.mark.parametrize(("n_uav", "n_ugv", "width"), [(2, 0, 5), (0, 2, 9), (1, 1, 9)])
def test_the_team_kernels_masks_are_as_wide_as_the_teams_largest_action_count(
    n_uav: int, n_ugv: int, width: int
) -> None:
    # 5 roll angles and, with connectivity 8, 9 UGV moves: a team without UGVs has 5 actions.
    world = World.from_config(make_config("fig6", n_uav=n_uav, n_ugv=n_ugv, ugv={"connectivity": 8}))
    _, events = world.reset_batch([Streams.from_seed(0)])
    assert world._team is not None and events.action_masks.shape == (1, n_uav + n_ugv, width)
    assert events.action_masks[0, :n_uav].sum(axis=1).tolist() == [5] * n_uav
