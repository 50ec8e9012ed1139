"""The config: presets build, values round-trip, bad values fail with a precise message."""

import json
import math
from pathlib import Path

import numpy as np
import pytest

from tracking_env.config import (
    SCENARIOS,
    Config,
    ConfigError,
    UAVConfig,
    make_config,
    sweep_point,
    table_bytes,
)
from tracking_env.distributions import heldout_configs
from tracking_env.world import World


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
    # Negative information on a miss, and exact UAV reports: our readings, not the paper's words.
    assert cfg.belief.miss_update == "negative"
    assert cfg.sensor.uav_report_noise_cells == 0.0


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
            "uav.speed_mps=-1.0 is not allowed: expected a number in [0.1, 200.0]",
        ),
        ({"n_uav": 9}, "n_uav=9 is not allowed: expected an integer in [0, 8]"),
        ({"n_uav": 1.5}, "n_uav=1.5 is not allowed: expected an integer in [0, 8]"),
        ({"belief": {"p_continue": 1.2}}, "belief.p_continue=1.2 is not allowed"),
        ({"target": {"motion": "teleport"}}, "target.motion='teleport' is not allowed: expected one of"),
        (
            {"belief": {"miss_update": "ignore"}},
            "belief.miss_update='ignore' is not allowed: expected one of ['negative', 'predict_only']",
        ),
        ({"belief": {"miss_update": None}}, "belief.miss_update=None is not allowed"),
        ({"n_uav": 0, "n_ugv": 0}, "at least one vehicle"),
        ({"dt_s": 7.0}, "duration_s=300.0 is not allowed: expected a whole multiple of dt_s (7.0)"),
        ({"uav": {"roll_angles_deg": (0.0, 95.0)}}, "uav.roll_angles_deg"),
        ({"city": {"street_width_m": 40.0}}, "city.street_width_m=40.0 is not allowed"),
        ({"sensor": {"p_max": float("nan")}}, "sensor.p_max=nan is not allowed"),
        ({"uav_starts": ((0.0, 0.0),)}, "uav_starts"),
        # The smallest double: 1 / (2 sigma²) overflowed to a NaN likelihood at reset, and
        # duration_s / dt_s to an OverflowError.
        (
            {"sensor": {"sigma2_cells": 5e-324}},
            "sensor.sigma2_cells=5e-324 is not allowed: expected a number in [0.001, 1000000.0]",
        ),
        ({"dt_s": 5e-324}, "dt_s=5e-324 is not allowed: expected a number in [0.001, 60.0]"),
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
    assert make_config("fig10", n_ugv=2).ugv_starts == () and make_config("fig10", n_ugv=2).uav_starts == ()


def test_an_override_naming_the_scenarios_own_team_keeps_its_fixed_starts() -> None:
    """``--set n_uav=1 --set n_ugv=1`` on fig10 is fig10, starts included (as the held-out set's 1 + 1 runs ask)."""
    fig10 = make_config("fig10")
    assert make_config("fig10", n_uav=1, n_ugv=1) == fig10
    assert fig10.uav_starts == ((-75.0, 0.0, 0.0),) and fig10.ugv_starts == ((-37.5, 0.0),)
    assert sum(c == fig10 for c in heldout_configs("heldout:paper", {"n_uav": 1, "n_ugv": 1})) == 1


def test_integers_given_for_floats_are_stored_as_floats() -> None:
    cfg = make_config(None, uav={"speed_mps": 12})
    assert isinstance(cfg.uav.speed_mps, float) and cfg.uav.speed_mps == 12.0
    assert cfg.with_path("city.density", 0.5).city.density == 0.5


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        ({"uav": 5}, "uav=5 is not allowed: expected a mapping of its fields ['speed_mps', "),
        ({"grid": [49, 49]}, "grid=[49, 49] is not allowed: expected a mapping of its fields"),
        ({"target": None}, "target=None is not allowed: expected a mapping of its fields"),
        ({"sensor": "strong"}, "or a SensorConfig"),
    ],
)
def test_sections_of_the_wrong_type_fail_naming_the_section(overrides: dict, message: str) -> None:
    with pytest.raises(ConfigError) as err:
        make_config("fig6", **overrides)
    assert message in str(err.value)
    with pytest.raises(ConfigError) as err:
        Config.from_dict(overrides)
    assert message in str(err.value)


def test_a_scenario_that_is_not_a_name_fails_listing_the_names() -> None:
    with pytest.raises(ConfigError, match=r"scenario=\['fig9'\] is not known: expected one of \['fig10'"):
        make_config(["fig9"])  # type: ignore[arg-type]


def test_a_section_given_as_a_dict_to_config_becomes_its_section() -> None:
    cfg = Config(uav={"speed_mps": 12})  # type: ignore[arg-type]
    assert cfg.uav == UAVConfig(speed_mps=12.0)


def test_numbers_of_any_size_and_numpy_scalars_are_checked_not_crashed_on() -> None:
    with pytest.raises(ConfigError, match=r"n_uav=1000.* is not allowed: expected an integer in \[0, 8\]"):
        make_config("fig6", n_uav=10**400)
    with pytest.raises(ConfigError, match=r"dt_s=10000.* is not allowed"):
        make_config("fig6", dt_s=10**400)
    cfg = make_config("fig6", n_ugv=np.int64(2), dt_s=np.float32(1.0), uav={"speed_mps": np.int32(12)})
    assert type(cfg.n_ugv) is int and type(cfg.dt_s) is float and type(cfg.uav.speed_mps) is float
    assert (cfg.n_ugv, cfg.dt_s, cfg.uav.speed_mps) == (2, 1.0, 12.0)
    json.dumps(cfg.to_dict())
    with pytest.raises(ConfigError, match=r"n_uav=np.True_ is not allowed"):
        make_config("fig6", n_uav=np.bool_(True))


def test_table_sizes_match_the_tables_a_world_builds() -> None:
    cfg = make_config("fig6")
    sizes = table_bytes(cfg)
    # UAV: R = ceil(120 tan 20° / 5) = ceil(8.74) = 9, a 19 x 19 window per cell of 49 x 49.
    # UGV: R = ceil(15 / 5) = 3, a 7 x 7 window.
    assert sizes["uav_visibility"] == 2401 * 19 * 19 == 866_761
    assert sizes["ugv_visibility"] == 2401 * 7 * 7 == 117_649
    assert sizes["uav_pd"] == 4 * 866_761 and sizes["ugv_pd"] == 4 * 117_649
    world = World.from_config(cfg)
    for kind in ("uav", "ugv"):
        assert world.sensors.camera(kind).table.clear_table.nbytes == sizes[f"{kind}_visibility"]
        assert world.sensors.pd_table(kind).nbytes == sizes[f"{kind}_pd"]
    assert world.belief.prior().nbytes * 4 == sizes["belief"]


def test_configs_whose_tables_would_not_fit_are_refused_naming_the_figure_and_field() -> None:
    with pytest.raises(ConfigError) as err:
        make_config("fig6", uav={"camera_fov_deg": 179})
    message = str(err.value)
    # 120 m * tan(89.5°) = 13750.7 m: R = 2751 cells, 2401 * 5503² bytes = 72.7 GB of visibility.
    assert (
        table_bytes(make_config("fig6", max_table_bytes=2**44, uav={"camera_fov_deg": 179}))["uav_visibility"]
        == 2401 * 5503**2
    )
    assert "uav.camera_fov_deg" in message and "max_table_bytes=2147483648 (2.0 GiB)" in message
    assert "338.6 GiB" in message  # 5 * 2401 * 5503² bytes plus the small UGV and belief tables
    with pytest.raises(ConfigError, match=r"grid\.cell_size_m=0\.001"):
        make_config(None, grid={"cell_size_m": 1e-3})
    # The default tables: 5 * (866761 + 117649) + 4 * 8 * 2401 * 8 = 5536706 bytes.
    assert make_config("fig6", max_table_bytes=5_536_706).max_table_bytes == 5_536_706
    with pytest.raises(ConfigError, match="above max_table_bytes=5536705"):
        make_config("fig6", max_table_bytes=5_536_705)


@pytest.mark.parametrize(
    ("overrides", "field"),
    [
        ({"uav_starts": ((122.5, 0.0, 0.0),)}, "uav_starts"),
        ({"uav_starts": ((0.0, 122.5, 0.0),)}, "uav_starts"),
        ({"ugv_starts": ((-37.5, 500.0),)}, "ugv_starts"),
        ({"belief": {"prior_point": ((0.0, -130.0),)}}, "belief.prior_point"),
    ],
)
def test_points_outside_the_half_open_grid_area_fail_at_construction(overrides: dict, field: str) -> None:
    with pytest.raises(ConfigError, match=rf"{field}=.* expected points with north in \[-122.5, 122.5\)"):
        make_config("fig6", **overrides)


def test_starts_on_the_near_edge_of_the_area_are_kept() -> None:
    cfg = make_config("fig6", uav_starts=((-122.5, -122.5, 0.0),), ugv_starts=((-37.5, 122.4),))
    assert cfg.uav_starts == ((-122.5, -122.5, 0.0),)


def test_height_property_must_name_a_key_and_paths_may_be_path_objects(tmp_path: Path) -> None:
    with pytest.raises(
        ConfigError, match=r"city\.height_property='' is not allowed: expected a non-empty string"
    ):
        make_config(None, city={"height_property": ""})
    cfg = make_config(None, city={"layout": "geojson", "geojson_path": tmp_path / "map.geojson"})
    assert cfg.city.geojson_path == str(tmp_path / "map.geojson")


def test_a_uav_too_slow_to_turn_is_refused_and_the_slowest_one_flies() -> None:
    # The turn rate is g tan(roll) / V: at V = 2.2e-309 m/s it overflowed to a math domain error.
    with pytest.raises(
        ConfigError, match=r"uav.speed_mps=2.2e-309 is not allowed: expected a number in \[0.1, 200.0\]"
    ):
        make_config("fig6", uav={"speed_mps": 2.2e-309})
    world = World.from_config(make_config("fig6", uav={"speed_mps": 0.1}))
    uav = world.dynamics["uav"].make_state(0.0, 0.0, 0.0)
    moved, _ = world.dynamics["uav"].advance(uav, 4, 2.0)
    # 30° roll at 0.1 m/s: a circle of radius V² / (g tan 30°) = 1.77 mm, so the UAV stays within 4 mm.
    assert np.hypot(*moved[:2]) <= 2 * 0.01 / (9.81 * np.tan(np.radians(30.0))) + 1e-12
