"""Probability of detection, observation, drawn detections and likelihoods, against hand values."""

import math
from typing import Any

import numpy as np
import pytest

from tracking_env.city import City, build_city
from tracking_env.config import make_config
from tracking_env.grid import add_window
from tracking_env.sensors import SensorModel
from tracking_env.visibility import line_of_sight

# Standard normal masses by hand (tables): Φ(0.5) = 0.691462, Φ(1.5) = 0.933193.
MASS_CENTRE = 0.3829249  # Φ(0.5) - Φ(-0.5): the report lands on the true cell
MASS_NEXT = 0.2417303  # Φ(1.5) - Φ(0.5): one cell off
MASS_TAIL = 0.3085375  # 1 - Φ(0.5): one cell off, onto a clipped border cell


@pytest.fixture(scope="module")
def city() -> City:
    return build_city(make_config("fig6"))


def _model(city: City, **overrides: Any) -> SensorModel:
    return SensorModel(make_config("fig6", **overrides), city, disk_cache=False)


def _pd_at(model: SensorModel, kind: str, north: float, east: float, row: int, col: int) -> float:
    r0, c0, window = model.pd_window(kind, north, east)
    return float(window[row - r0, col - c0])


def _brute_pd_map(city: City, kind: str, north: float, east: float) -> np.ndarray:
    """P_D over every cell from the formula, the footprint and a direct line of sight."""
    cfg = make_config("fig6")
    grid = city.grid
    centres = grid.centres()
    dn, de = centres[..., 0] - north, centres[..., 1] - east
    if kind == "uav":
        inside, height = dn**2 + de**2 <= cfg.uav.footprint_radius_m**2, cfg.uav.altitude_m
    else:
        half = cfg.ugv.footprint_side_m / 2
        inside, height = (np.abs(dn) <= half) & (np.abs(de) <= half), cfg.ugv.camera_height_m
    sr, sc = grid.cell_of(north, east)
    origin = grid.centre_of(sr, sc) if grid.inside(sr, sc) else np.array([north, east])
    targets = np.column_stack([centres.reshape(-1, 2), np.full(grid.n_cells, 0.5)])
    los = line_of_sight(city, np.array([*origin, height]), targets).reshape(grid.shape)
    # sigma² = 20 cells² of 5 m: 500 m².
    return np.exp(-0.5 * (dn**2 + de**2) / 500.0) * inside * los


def test_pd_is_p_max_at_zero_offset_and_falls_by_exp_half_at_one_sigma(city: City) -> None:
    # sigma² = 4 cells² = 100 m²: sigma = 10 m = 2 cells. Cell (24, 24) is the origin.
    model = _model(city, sensor={"p_max": 0.8, "sigma2_cells": 4.0})
    assert _pd_at(model, "ugv", 0.0, 0.0, 24, 24) == pytest.approx(0.8, abs=1e-15)
    assert _pd_at(model, "ugv", 0.0, 0.0, 24, 26) == pytest.approx(0.8 * math.exp(-0.5), rel=1e-12)
    assert _pd_at(model, "ugv", 0.0, 0.0, 22, 24) == pytest.approx(0.8 * math.exp(-0.5), rel=1e-12)
    # 15 m east: on the UGV square's edge, still inside.
    assert _pd_at(model, "ugv", 0.0, 0.0, 24, 27) == pytest.approx(0.8 * math.exp(-1.125), rel=1e-12)
    assert _pd_at(model, "uav", 0.0, 0.0, 24, 26) == pytest.approx(0.8 * math.exp(-0.5), rel=1e-12)
    # 40 m east is inside the UAV disc (radius 120 tan 20° = 43.68 m); 45 m is outside.
    assert _pd_at(model, "uav", 0.0, 0.0, 24, 32) == pytest.approx(0.8 * math.exp(-8.0), rel=1e-12)
    assert _pd_at(model, "uav", 0.0, 0.0, 24, 33) == 0.0


def test_one_sigma_with_the_papers_sigma_off_a_cell_centre(city: City) -> None:
    # sigma = sqrt(500) m; the UAV sits sigma west of the street cell (0, 15) = (24, 27).
    model = _model(city)
    east = 15.0 - math.sqrt(500.0)
    assert _pd_at(model, "uav", 0.0, east, 24, 27) == pytest.approx(math.exp(-0.5), rel=1e-12)


def test_pd_is_zero_when_occluded(city: City) -> None:
    model = _model(city)
    # UAV at 120 m over (20, 20): (35, 20) hides behind the block's far wall, (40, 20) does not.
    assert _pd_at(model, "uav", 20.0, 20.0, 31, 28) == 0.0
    assert _pd_at(model, "uav", 20.0, 20.0, 32, 28) == pytest.approx(math.exp(-0.4), rel=1e-12)
    assert not model.observed("uav", 20.0, 20.0, 31, 28)
    assert model.observed("uav", 20.0, 20.0, 32, 28)
    # UGV at (0, 15): (15, 5) is behind the block's corner, (-10, 0) is in sight.
    assert _pd_at(model, "ugv", 0.0, 15.0, 27, 25) == 0.0
    assert _pd_at(model, "ugv", 0.0, 15.0, 22, 24) == pytest.approx(math.exp(-0.325), rel=1e-12)
    assert not model.observed("ugv", 0.0, 15.0, 27, 25)
    assert model.observed("ugv", 0.0, 15.0, 22, 24)


def test_pd_is_zero_outside_the_footprint(city: City) -> None:
    model = _model(city)
    # UGV 2.4 m north of the origin: the window's first row is 17.4 m south, outside the square.
    r0, _, window = model.pd_window("ugv", 2.4, 0.0)
    assert r0 == 21 and not window[0].any() and window[6].any()
    assert not model.observed("ugv", 2.4, 0.0, 21, 24)
    assert model.observed("ugv", 2.4, 0.0, 27, 24)
    # The UAV sees 40 m but not 45 m down a clear street.
    assert model.observed("uav", 0.0, 0.0, 24, 32) and not model.observed("uav", 0.0, 0.0, 24, 33)


@pytest.mark.parametrize("kind", ["uav", "ugv"])
def test_pd_map_equals_the_brute_force_computation(city: City, kind: str) -> None:
    model = _model(city)
    rng = np.random.default_rng(11)
    positions = [*rng.uniform(-125, 125, (25, 2)), (130.0, 3.0), (-140.0, -118.0), (0.0, 0.0)]
    for north, east in positions:
        want = _brute_pd_map(city, kind, north, east)
        assert np.allclose(model.pd_map(kind, north, east), want, rtol=1e-12, atol=0.0)
        observed = [[model.observed(kind, north, east, r, c) for c in range(49)] for r in range(49)]
        assert np.array_equal(np.array(observed), want > 0)


def test_window_entries_off_the_grid_are_zero(city: City) -> None:
    model = _model(city)
    r0, c0, window = model.pd_window("ugv", -120.0, -120.0)
    assert (r0, c0) == (-3, -3) and window.shape == (7, 7)
    assert not window[:3].any() and not window[:, :3].any() and window[3, 3] == 1.0
    full = model.pd_map("ugv", -120.0, -120.0)
    assert full.shape == (49, 49) and full.sum() == pytest.approx(window.sum())
    assert np.array_equal(full[:4, :4], window[3:, 3:])
    r0, c0, window = model.pd_window("uav", 300.0, 0.0)
    assert not window.any() and not model.pd_map("uav", 300.0, 0.0).any()


@pytest.mark.parametrize(("kind", "radius"), [("uav", 9), ("ugv", 3)])
def test_pd_table_holds_the_windows_at_cell_centres(city: City, kind: str, radius: int) -> None:
    model = _model(city)
    table = model.pd_table(kind)
    assert table.shape == (49 * 49, 2 * radius + 1, 2 * radius + 1) and table.dtype == np.float32
    assert model.pd_table(kind) is table
    for r in range(49):
        for c in range(49):
            north, east = city.grid.centre_of(r, c)
            r0, c0, window = model.pd_window(kind, float(north), float(east))
            assert (r0, c0) == (r - radius, c - radius)
            np.testing.assert_allclose(table[r * 49 + c], window, rtol=1e-6, atol=0)


def test_miss_and_exact_hit_likelihoods(city: City) -> None:
    model = _model(city, sensor={"p_max": 0.8, "sigma2_cells": 4.0})
    pd = model.pd_window("ugv", 0.0, 0.0)
    r0, c0, miss = model.miss_likelihood(pd)
    assert (r0, c0) == (21, 21)
    assert miss[3, 3] == pytest.approx(0.2) and miss[3, 5] == pytest.approx(1 - 0.8 * math.exp(-0.5))
    assert miss[0, 0] == pytest.approx(1.0)  # (-15, -15) is a building cell
    hit = model.hit_likelihood("ugv", pd, (24, 26))
    assert hit[24, 26] == pytest.approx(0.8 * math.exp(-0.5)) and np.count_nonzero(hit) == 1
    assert not model.hit_likelihood("ugv", pd, (24, 40)).any()  # reported outside the window
    # Without report noise a UAV hit is exact too.
    pd = model.pd_window("uav", 0.0, 0.0)
    hit = model.hit_likelihood("uav", pd, (24, 26))
    assert hit[24, 26] == pytest.approx(0.8 * math.exp(-0.5)) and np.count_nonzero(hit) == 1


def test_noisy_hit_likelihood_is_pd_times_the_report_law(city: City) -> None:
    model = _model(city, sensor={"uav_report_noise_cells": 1.0})
    pd = model.pd_window("uav", 0.0, 0.0)
    hit = model.hit_likelihood("uav", pd, (24, 24))
    assert hit[24, 24] == pytest.approx(MASS_CENTRE**2, rel=1e-6)
    assert hit[24, 25] == pytest.approx(math.exp(-0.025) * MASS_CENTRE * MASS_NEXT, rel=1e-6)
    assert hit[26, 26] == 0.0 and pd[2][11, 11] == 0.0  # (10, 10) is a building cell
    assert hit[24, 40] == 0.0  # outside the window
    # UGV reports stay exact whatever the UAV's noise.
    ugv_hit = model.hit_likelihood("ugv", model.pd_window("ugv", 0.0, 0.0), (24, 25))
    assert np.count_nonzero(ugv_hit) == 1


def test_noisy_report_law_sums_to_one_and_clips_at_the_border(city: City) -> None:
    model = _model(city, sensor={"uav_report_noise_cells": 1.0})
    pd = model.pd_window("uav", 115.0, 115.0)
    pd_full = model.pd_map("uav", 115.0, 115.0)
    total = sum(model.hit_likelihood("uav", pd, (r, c)) for r in range(49) for c in range(49))
    assert np.allclose(total, pd_full, rtol=1e-9, atol=1e-15)
    corner = model.hit_likelihood("uav", pd, (48, 48))
    assert corner[48, 48] == pytest.approx(pd_full[48, 48] * (1 - MASS_TAIL) ** 2, rel=1e-6)


def test_draw_detection_frequency_and_reproducibility(city: City) -> None:
    model = _model(city)
    n, p = 20_000, 0.3
    rng = np.random.default_rng(3)
    reports = [model.draw_detection(rng, p, "uav", 30, 12) for _ in range(n)]
    hits = sum(r is not None for r in reports)
    assert abs(hits - n * p) < 5 * math.sqrt(n * p * (1 - p))
    assert {r for r in reports if r is not None} == {(30, 12)}
    again = np.random.default_rng(3)
    assert [model.draw_detection(again, p, "uav", 30, 12) for _ in range(n)] == reports
    assert model.draw_detection(rng, 0.0, "ugv", 30, 12) is None
    assert model.draw_detection(rng, 1.0, "ugv", 30, 12) == (30, 12)


def test_noisy_reports_follow_the_rounded_clipped_gaussian(city: City) -> None:
    model = _model(city, sensor={"uav_report_noise_cells": 1.0})
    rng = np.random.default_rng(8)
    n = 20_000
    reports = np.array([model.draw_detection(rng, 1.0, "uav", 47, 1) for _ in range(n)])
    assert reports.min() >= 0 and reports.max() <= 48
    expected_rows = {46: MASS_NEXT, 47: MASS_CENTRE, 48: MASS_TAIL}
    expected_cols = {0: MASS_TAIL, 1: MASS_CENTRE, 2: MASS_NEXT}
    for axis, expected in ((0, expected_rows), (1, expected_cols)):
        for value, mass in expected.items():
            freq = np.mean(reports[:, axis] == value)
            assert abs(freq - mass) < 5 * math.sqrt(mass * (1 - mass) / n)
    assert model.draw_detection(rng, 1.0, "ugv", 47, 1) == (47, 1)
    # The likelihood uses the same law: a report at (48, 0) from (47, 1).
    pd = model.pd_window("uav", 115.0, -117.5)
    hit = model.hit_likelihood("uav", pd, (48, 0))
    pd_47_1 = model.pd_map("uav", 115.0, -117.5)[47, 1]
    assert pd_47_1 > 0 and hit[47, 1] == pytest.approx(pd_47_1 * MASS_TAIL**2, rel=1e-6)


def test_unknown_kind_is_rejected(city: City) -> None:
    model = _model(city)
    with pytest.raises(ValueError, match="kind='tank'"):
        model.pd_window("tank", 0.0, 0.0)
    assert model.radius_cells("uav") == 9 and model.radius_cells("ugv") == 3


def test_pd_windows_of_a_mixed_team_equal_the_brute_force_maps(city: City) -> None:
    model = _model(city)
    rng = np.random.default_rng(5)
    # Cameras inside the grid, just off it (window still on the grid) and far off it.
    positions = np.array([*rng.uniform(-125, 125, (6, 2)), (128.0, 10.0), (-20.0, -131.0), (400.0, 0.0)])
    kinds = np.array([0, 1, 0, 1, 1, 0, 0, 1, 0])
    corners, windows = model.pd_windows(kinds, positions)
    sizes = {"uav": 19, "ugv": 7}
    assert windows.shape == (9, 19, 19) and corners.shape == (9, 2)
    for (north, east), code, (r0, c0), window in zip(positions, kinds, corners, windows, strict=True):
        kind = ("uav", "ugv")[code]
        size = sizes[kind]
        assert not window[size:].any() and not window[:, size:].any()
        full = np.zeros((49, 49))
        add_window(full, r0, c0, window[:size, :size])
        np.testing.assert_allclose(full, _brute_pd_map(city, kind, north, east), rtol=1e-12, atol=0)
        rows_on = (r0 + np.arange(size) >= 0) & (r0 + np.arange(size) < 49)
        cols_on = (c0 + np.arange(size) >= 0) & (c0 + np.arange(size) < 49)
        assert not window[:size, :size][~(rows_on[:, None] & cols_on[None, :])].any()


def test_pd_windows_edge_cases_and_bad_input(city: City) -> None:
    model = _model(city)
    corners, windows = model.pd_windows(np.zeros(0, dtype=np.int64), np.zeros((0, 2)))
    assert corners.shape == (0, 2) and windows.shape == (0, 19, 19)
    # On the grid's north edge the camera's cell is off the grid (row 49): direct line of sight.
    edge = np.array([[122.5, 0.0]])
    corners, windows = model.pd_windows(np.array([0]), edge)
    full = np.zeros((49, 49))
    add_window(full, corners[0, 0], corners[0, 1], windows[0])
    np.testing.assert_allclose(full, _brute_pd_map(city, "uav", 122.5, 0.0), rtol=1e-12, atol=0)
    assert full.any()
    with pytest.raises(ValueError, match="kind codes must be 0"):
        model.pd_windows(np.array([0, 2]), np.zeros((2, 2)))
    with pytest.raises(ValueError, match=r"\(N, 2\) float64"):
        model.pd_windows(np.array([0, 1]), np.zeros((3, 2)))
    with pytest.raises(ValueError, match=r"\(N, 2\) float64"):
        model.pd_windows(np.array([0.0]), np.zeros((1, 2)))
