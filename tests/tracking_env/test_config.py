"""The config: presets build, values round-trip, bad values fail with a precise message."""

import json
import math

import pytest

from tracking_env.config import SCENARIOS, Config, ConfigError, make_config, sweep_point


@pytest.mark.parametrize("name", sorted(SCENARIOS))
def test_every_preset_builds_and_round_trips_through_json(name: str) -> None:
    cfg = make_config(name)
    again = Config.from_dict(json.loads(json.dumps(cfg.to_dict())))
    assert again == cfg


def test_defaults_are_the_papers_numbers() -> None:
    cfg = make_config("fig6")
    assert (cfg.grid.rows, cfg.grid.cols, cfg.grid.cell_size_m) == (49, 49, 5.0)
    assert cfg.uav.roll_angles_deg == (-30.0, -15.0, 0.0, 15.0, 30.0)
    assert math.isclose(cfg.uav.footprint_radius_m, 120 * math.tan(math.radians(20)))
    assert math.isclose(cfg.uav.footprint_radius_m, 43.676, abs_tol=1e-3)
    assert cfg.sensor.sigma2_m2(cfg.grid.cell_size_m) == 500.0
    assert cfg.duration_s == 300.0 and cfg.max_steps == 150
    assert cfg.belief.prior == "point" and cfg.belief.prior_point == ((0.0, 0.0),)
    # 6 m/s * 2 s / 5 m = 2.4 cell moves per step.
    assert cfg.belief_moves_per_step == pytest.approx(2.4)
    assert cfg.agent_names == ("uav_0", "ugv_0")


def test_scenarios_differ_where_the_paper_says() -> None:
    assert make_config("fig12").target.motion == "streets"
    assert make_config("fig12").max_steps == 500
    assert make_config("fig10").duration_s == 500.0
    fig14 = make_config("fig14")
    assert fig14.city.height_min_m == fig14.city.height_max_m == 100.0
    tall = sweep_point(make_config("fig13"), "city.height_max_m", 60.0)
    assert tall.city.height_min_m == tall.city.height_max_m == 60.0


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        (
            {"uav": {"speed_mps": -1.0}},
            "uav.speed_mps=-1.0 is not allowed: expected a number in (0.0, 200.0]",
        ),
        ({"n_uav": 9}, "n_uav=9 is not allowed: expected an integer in [0, 8]"),
        ({"n_uav": 1.5}, "n_uav=1.5 is not allowed: expected an integer in [0, 8]"),
        ({"belief": {"p_continue": 1.2}}, "belief.p_continue=1.2 is not allowed"),
        ({"target": {"motion": "teleport"}}, "target.motion='teleport' is not allowed: expected one of"),
        ({"n_uav": 0, "n_ugv": 0}, "at least one vehicle"),
        ({"dt_s": 7.0}, "duration_s=300.0 is not allowed: expected a whole multiple of dt_s (7.0)"),
        ({"uav": {"roll_angles_deg": (0.0, 95.0)}}, "uav.roll_angles_deg"),
        ({"city": {"street_width_m": 40.0}}, "city.street_width_m=40.0 is not allowed"),
        ({"sensor": {"p_max": float("nan")}}, "sensor.p_max=nan is not allowed"),
        ({"uav_starts": ((0.0, 0.0),)}, "uav_starts"),
    ],
)
def test_bad_values_fail_naming_field_value_and_range(overrides: dict, message: str) -> None:
    with pytest.raises(ConfigError) as err:
        make_config("fig6", **overrides)
    assert message in str(err.value)


def test_unknown_keys_fail_listing_the_allowed_ones() -> None:
    with pytest.raises(ConfigError, match=r"unknown config key\(s\) \['speed'\]"):
        make_config("fig6", speed=3)
    with pytest.raises(ConfigError, match=r"unknown uav key\(s\) \['spd'\].*speed_mps"):
        Config.from_dict({"uav": {"spd": 1}})
    with pytest.raises(ConfigError, match="scenario='fig99' is not known"):
        make_config("fig99")


def test_team_size_override_drops_fixed_starts_of_the_scenario() -> None:
    cfg = make_config("fig6", n_uav=2)
    assert cfg.n_uav == 2 and cfg.uav_starts == ()
    assert make_config("fig6").uav_starts == ((-75.0, 0.0, 0.0),)


def test_integers_given_for_floats_are_stored_as_floats() -> None:
    cfg = make_config(None, uav={"speed_mps": 12})
    assert isinstance(cfg.uav.speed_mps, float) and cfg.uav.speed_mps == 12.0
    assert cfg.with_path("city.density", 0.5).city.density == 0.5
