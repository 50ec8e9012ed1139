"""Scenario distributions: what a draw holds, the held-out split, and the env that redraws."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from baselines.evaluate import main as evaluate_main
from baselines.evaluate import make_groups
from tracking_env.city import build_city
from tracking_env.config import ConfigError, make_config
from tracking_env.distributions import (
    DISTRIBUTIONS,
    HELDOUT_CITY_SEED0,
    N_HELDOUT_CITIES,
    HeldOutMapError,
    ScenarioDistribution,
    check_not_held_out,
    city_overrides,
    heldout_configs,
    heldout_fingerprints,
    street_lines,
)
from training.distributions import DistributionEnv

MIXED = DISTRIBUTIONS["train:mixed"]


def test_ten_thousand_training_draws_never_reach_a_held_out_map():
    rng = np.random.default_rng(0)
    held_out_seeds = set(range(HELDOUT_CITY_SEED0, HELDOUT_CITY_SEED0 + N_HELDOUT_CITIES))
    cities = {}
    for _ in range(10_000):
        config, map_seed = MIXED.draw(rng, 1, 1)
        assert 0 <= map_seed < MIXED.n_train_cities and map_seed not in held_out_seeds
        assert config.city.seed == map_seed
        assert (config.city.block_pitch_m, config.city.street_width_m) != (37.5, 12.5)
        cities[map_seed] = config
    assert len(cities) == MIXED.n_train_cities  # 10^4 draws over 512 seeds reach every one
    fingerprints = {build_city(c).fingerprint for c in cities.values()}
    assert len(fingerprints) == len(cities)  # distinct seeds give distinct maps
    assert not fingerprints & heldout_fingerprints()


def test_held_out_maps_are_caught_by_their_fingerprint():
    for config in (
        make_config("fig9"),
        make_config("fig14").replace(city={"density": 0.5}),
        *heldout_configs("heldout:cities")[:2],
    ):
        with pytest.raises(HeldOutMapError, match="held-out map"):
            check_not_held_out(build_city(config))
    check_not_held_out(build_city(MIXED.draw(np.random.default_rng(1))[0]))


def test_a_distribution_with_the_paper_pitch_and_width_is_refused():
    with pytest.raises(ConfigError, match=r"pitches_m/street_widths_m.*\(37.5, 12.5\)"):
        ScenarioDistribution("bad", pitches_m=(37.5, 40.0), street_widths_m=(12.5,))
    ScenarioDistribution("ok", pitches_m=(37.5,), street_widths_m=(10.0,))  # the pair alone is held out


@pytest.mark.parametrize(
    ("field", "value", "allowed"),
    [
        ("density", (0.0, 1.0), "0 < low <= high <= 1"),
        ("heights_m", (50.0, 20.0), "0 < low <= high"),
        ("team_sizes", (0, 2), r"counts in \[1, 8\]"),
        ("n_train_cities", HELDOUT_CITY_SEED0 + 1, "an integer in"),
        ("motion_weights", (0.0, 0.0, 0.0), "positive sum"),
    ],
)
def test_distribution_fields_out_of_range_fail_naming_them(field, value, allowed):
    with pytest.raises(ConfigError, match=rf"{field}=.*{allowed}"):
        ScenarioDistribution("bad", **{field: value})


def test_a_city_is_a_function_of_its_map_seed_and_fits_the_grid():
    # A function of the map seed alone: the same in a fresh process and under any global
    # NumPy state, different for another seed.
    seven = city_overrides(MIXED, 7)
    fresh = subprocess.run(
        [
            sys.executable,
            "-c",
            "import json; from tracking_env.distributions import DISTRIBUTIONS, city_overrides; "
            "print(json.dumps(city_overrides(DISTRIBUTIONS['train:mixed'], 7)))",
        ],
        capture_output=True,
        text=True,
        check=True,
        timeout=120,
        cwd=Path(__file__).resolve().parents[2],
    )
    assert seven == json.loads(fresh.stdout)
    state = np.random.get_state()
    try:
        np.random.seed(0)
        assert city_overrides(MIXED, 7) == seven
    finally:
        np.random.set_state(state)
    eight = city_overrides(MIXED, 8)
    assert seven["seed"] == 7 and eight["seed"] == 8
    assert (seven["height_min_m"], seven["density"]) != (eight["height_min_m"], eight["density"])
    for seed in range(40):
        city = city_overrides(MIXED, seed)
        lines = street_lines(city)
        # Outer street centre-lines within the outer cell centres (±120 m on the 49 x 49 grid).
        assert np.abs(lines).max() <= 120.0
        assert city["blocks_per_side"] == int(240.0 // city["block_pitch_m"])
        assert 20.0 <= city["height_min_m"] <= city["height_max_m"] <= 100.0
        assert 0.5 <= city["density"] <= 1.0


def test_waypoint_loops_are_street_rectangles_from_every_corner_both_ways():
    rng = np.random.default_rng(3)
    seen = set()
    for _ in range(300):
        config, _ = MIXED.draw(rng, 1, 1)
        if config.target.motion != "waypoints":
            assert config.target_start_random
            continue
        points = np.array(config.target.waypoints)
        lines = street_lines(config.city.to_dict())
        assert points.shape == (4, 2) and np.isin(points, lines).all()
        steps = np.roll(points, -1, axis=0) - points
        assert ((steps == 0).sum(axis=1) == 1).all()  # each leg runs along one street
        north, east = np.unique(points[:, 0]), np.unique(points[:, 1])
        start = (points[0, 0] == north.max(), points[0, 1] == east.max())
        clockwise = np.cross(np.append(steps[0], 0), np.append(steps[1], 0))[2] > 0
        seen.add((start, bool(clockwise)))
    assert len(seen) == 8  # 4 start corners x 2 directions


def test_teams_priors_and_motions_are_drawn_and_a_fixed_team_is_kept():
    rng = np.random.default_rng(4)
    draws = [MIXED.draw(rng)[0] for _ in range(300)]
    assert {c.n_uav for c in draws} == {1, 2, 3, 4} == {c.n_ugv for c in draws}
    assert {c.target.motion for c in draws} == {"waypoints", "streets", "evasive"}
    assert {c.belief.prior for c in draws} == {"uniform", "point"}
    assert all(c.uav_starts == () and c.ugv_starts == () for c in draws)
    fixed = [MIXED.draw(rng, 2, 3)[0] for _ in range(20)]
    assert {(c.n_uav, c.n_ugv) for c in fixed} == {(2, 3)}
    streets = [DISTRIBUTIONS["train:streets"].draw(rng)[0].target.motion for _ in range(100)]
    assert "waypoints" not in streets


def test_held_out_sets():
    cities = heldout_configs("heldout:cities", {"n_uav": 2})
    assert len(cities) == N_HELDOUT_CITIES
    assert [c.city.seed for c in cities] == list(
        range(HELDOUT_CITY_SEED0, HELDOUT_CITY_SEED0 + N_HELDOUT_CITIES)
    )
    assert {(c.n_uav, c.n_ugv) for c in cities} == {(2, 1)}
    paper = heldout_configs("heldout:paper")
    assert len(paper) == 3 + 6 + 6  # fig9, fig10, fig12, fig13 x 6 heights, fig14 x 6 densities
    assert sorted({c.city.height_max_m for c in paper}) == [0.0, 20.0, 40.0, 60.0, 80.0, 100.0]
    with pytest.raises(ValueError, match=r"heldout:nothing.*heldout:cities"):
        heldout_configs("heldout:nothing")


def test_distribution_env_redraws_every_reset_and_is_reproducible():
    def run(env):
        first, _ = env.reset(seed=5)
        seeds = [env.map_seed]
        for _ in range(2):
            env.reset()
            seeds.append(env.map_seed)
        return first, seeds

    first_a, seeds_a = run(DistributionEnv(MIXED, 1, 1))
    first_b, seeds_b = run(DistributionEnv(MIXED, 1, 1))
    assert seeds_a == seeds_b and len(set(seeds_a)) == 3
    np.testing.assert_array_equal(first_a["uav_0"]["map"], first_b["uav_0"]["map"])
    expected, _ = MIXED.draw(np.random.default_rng(5), 1, 1)
    assert seeds_a[0] == expected.city.seed  # the first draw is the distribution's, from the seed


def test_evaluate_groups_of_a_held_out_set_share_its_name():
    groups = make_groups(["heldout:cities", "fig9"], ["auction", "random"], {"n_uav": 2}, None)
    held = [g for g in groups if g.scenario == "heldout:cities"]
    assert len(held) == 2 * N_HELDOUT_CITIES
    assert {g.sweep_value for g in held} == {None} and {g.config.n_uav for g in held} == {2}
    assert len({g.config for g in held if g.policy == "auction"}) == N_HELDOUT_CITIES


def test_evaluate_cli_refuses_an_unknown_held_out_set(tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_info:
        evaluate_main(["--scenario", "heldout:nope", "--out", str(tmp_path / "r")])
    assert exit_info.value.code == 2
    assert "heldout:nope" in capsys.readouterr().err
    assert not (tmp_path / "r").exists()
