"""The PettingZoo environment: the shipped checkers, spaces, determinism, input checks."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from collections.abc import Callable
from typing import Any

import numpy as np
import pettingzoo
import pytest
from pettingzoo.test import (
    api_test,
    max_cycles_test,
    parallel_api_test,
    parallel_seed_test,
    render_test,
    seed_test,
    state_test,
)

import tracking_env
from baselines.policies import AuctionPlanner
from tracking_env.belief import BeliefFilter
from tracking_env.city import EXAMPLE_GEOJSON, MapError

CONFIGS: dict[str, dict[str, Any]] = {
    "default": {},
    "team_2x2": {"n_uav": 2, "n_ugv": 2},
    "uav_only": {"n_uav": 2, "n_ugv": 0},
    "ugv_only": {"n_uav": 0, "n_ugv": 3},
    "streets_target": {"scenario": "fig12"},
    "evasive_target": {"scenario": "fig12", "target": {"motion": "evasive"}},
    "geojson_map": {
        "scenario": None,
        "city": {"layout": "geojson", "geojson_path": str(EXAMPLE_GEOJSON)},
        "target": {"motion": "streets"},
    },
    "eight_connected": {"ugv": {"connectivity": 8}, "uav": {"roll_angles_deg": (-20.0, 0.0, 20.0)}},
}


def _factory(kwargs: dict[str, Any], max_cycles: int = 60) -> Callable[..., Any]:
    def make(**extra: Any) -> tracking_env.UrbanTrackingEnv:
        return tracking_env.parallel_env(max_cycles=max_cycles, **kwargs, **extra)

    return make


def _aec_factory(kwargs: dict[str, Any], max_cycles: int = 60) -> Callable[..., Any]:
    def make(**extra: Any) -> Any:
        return tracking_env.env(max_cycles=max_cycles, **kwargs, **extra)

    return make


@pytest.mark.parametrize("name", sorted(CONFIGS))
def test_pettingzoo_parallel_checkers_pass(name: str) -> None:
    make = _factory(CONFIGS[name])
    parallel_api_test(make(), num_cycles=100)
    parallel_seed_test(make, num_cycles=50)


@pytest.mark.parametrize("name", sorted(CONFIGS))
def test_pettingzoo_aec_checkers_pass(name: str) -> None:
    make = _aec_factory(CONFIGS[name])
    api_test(make(), num_cycles=40)
    seed_test(make, num_cycles=40)
    state_test(make(), _factory(CONFIGS[name])())


@pytest.mark.parametrize("name", ["default", "team_2x2", "geojson_map"])
def test_pettingzoo_render_checker_passes(name: str) -> None:
    render_test(_aec_factory(CONFIGS[name]))


def test_pettingzoo_max_cycles_checker_passes() -> None:
    max_cycles_test(tracking_env)


def test_registered_with_pettingzoo_make() -> None:
    env = pettingzoo.make("parallel", "tracking_env/urban_tracking_v0")
    assert env.metadata["name"] == "urban_tracking_v0"
    assert env.possible_agents == ["uav_0", "ugv_0"]


def test_defaults_are_the_fig6_scenario() -> None:
    env = tracking_env.parallel_env()
    assert env.config == tracking_env.make_config("fig6")
    assert env.config.max_steps == 150
    observations, infos = env.reset(seed=0)
    assert set(observations) == {"uav_0", "ugv_0"}
    np.testing.assert_allclose(infos["uav_0"]["target_position"], (75.0, 75.0))


def _random_actions(env: Any, observations: dict, rng: np.random.Generator) -> dict[str, int]:
    actions = {}
    for agent in env.agents:
        legal = np.flatnonzero(observations[agent]["action_mask"][: env.action_space(agent).n])
        actions[agent] = int(rng.choice(legal))
    return actions


def test_observations_stay_in_their_space_and_the_belief_sums_to_one() -> None:
    env = tracking_env.parallel_env(observation="dict", scenario="fig12", n_uav=2, n_ugv=2)
    rng = np.random.default_rng(0)
    space = env.observation_space("uav_0")
    for episode in range(2):
        observations, _ = env.reset(seed=episode)
        steps = 0
        while env.agents and steps < 200:
            for agent, obs in observations.items():
                assert env.observation_space(agent) is space
                assert space.contains(obs), agent
                assert abs(float(obs["map"][0].sum(dtype=np.float64)) - 1.0) < 1e-5
                assert obs["map"][1].max() == pytest.approx(1.0)
            assert env.state_space.contains(env.state())
            observations, *_ = env.step(_random_actions(env, observations, rng))
            steps += 1


def _check_against_numpy(env: Any, observations: dict, step: int, predicted: np.ndarray) -> float:
    """Every map channel, the vector and the step's detection terms recomputed with numpy from
    the world state, the step's P_D maps and the predicted marginal; returns the joint P_D."""
    config, world = env.config, env.world
    half = np.array(world.city.grid.half_extent_m)
    state, events = env.world_state, env.last_events
    pd = events.pd_maps
    # predict() floors the predicted belief, the step does not: the floor lifts each of the
    # 8 x 2401 entries by at most belief.floor and rescales the rest by less than that sum.
    lift = 8 * 2401 * config.belief.floor
    np.testing.assert_allclose(events.expected_pd, (pd * predicted).sum(axis=(1, 2)), rtol=lift, atol=lift)
    joint = float(((1.0 - np.prod(1.0 - pd, axis=0)) * predicted).sum())
    assert events.joint_pd == pytest.approx(joint, rel=lift, abs=lift)
    marginal = state.belief.sum(axis=0)
    cells = [world.city.grid.cell_of(v[0], v[1]) for v in state.vehicles]
    for i, agent in enumerate(env.possible_agents):
        want = np.zeros((8, 49, 49))
        want[0], want[1] = marginal, marginal / marginal.max()
        want[2] = np.clip(world.city.heights_m / config.uav.altitude_m, 0.0, 1.0)
        for j, (r, c) in enumerate(cells):
            channel = 3 if j == i else (4 if world.kinds[j] == "uav" else 5)
            if 0 <= r < 49 and 0 <= c < 49:
                want[channel, r, c] = 1.0
        want[6] = pd[i]
        want[7] = 1.0 - np.prod(np.delete(1.0 - pd, i, axis=0), axis=0)
        np.testing.assert_allclose(observations[agent]["map"], want, rtol=1e-6, atol=1e-7)
        vehicle = state.vehicles[i]
        heading, speed, roll = (
            (vehicle[3], vehicle[4] / config.uav.speed_mps, vehicle[5] / np.radians(30.0))
            if world.kinds[i] == "uav"
            else (vehicle[2], vehicle[3] / config.ugv.speed_mps, 0.0)
        )
        is_uav = float(world.kinds[i] == "uav")
        vector = [
            *np.clip(vehicle[:2] / half, -4, 4),
            np.cos(heading),
            np.sin(heading),
            speed,
            roll,
            is_uav,
            1.0 - is_uav,
            step / config.max_steps,
            float(events.detected.any()),
            float(events.detected[i]),
        ]
        np.testing.assert_allclose(observations[agent]["vector"], vector, rtol=1e-6, atol=1e-7)
    return joint


@pytest.mark.parametrize(("n_uav", "n_ugv"), [(3, 1), (1, 0), (0, 1)])
def test_observations_and_rewards_equal_a_plain_numpy_recomputation(n_uav: int, n_ugv: int) -> None:
    env = tracking_env.parallel_env(observation="dict", scenario="fig12", n_uav=n_uav, n_ugv=n_ugv)
    observations, _ = env.reset(seed=4)
    world = env.world
    # At reset the prior is sensed without a prediction.
    _check_against_numpy(env, observations, 0, world.belief.marginal(world.belief.prior()))
    rng = np.random.default_rng(4)
    saw_expected = False
    for step in range(1, 41):
        before = env.world_state.belief
        observations, rewards, *_ = env.step(_random_actions(env, observations, rng))
        joint = _check_against_numpy(
            env, observations, step, world.belief.marginal(world.belief.predict(before))
        )
        assert set(rewards.values()) == {env.last_events.joint_pd}
        lift = 8 * 2401 * env.config.belief.floor
        assert env.last_events.joint_pd == pytest.approx(joint, rel=lift, abs=lift)
        saw_expected |= bool(env.last_events.expected_pd.max() > 1e-3)
    assert saw_expected  # the reward comparisons were not all of zeros


def _moves_between_free(free: np.ndarray) -> np.ndarray:
    """(8, R, C) bool: compass move d (N, NE, E, SE, S, SW, W, NW; rows north) joins two free cells."""
    rows, cols = free.shape
    padded = np.zeros((rows + 2, cols + 2), dtype=bool)
    padded[1:-1, 1:-1] = free
    moves = [(1, 0), (1, 1), (0, 1), (-1, 1), (-1, 0), (-1, -1), (0, -1), (1, -1)]
    return np.stack([free & padded[1 + dr : 1 + dr + rows, 1 + dc : 1 + dc + cols] for dr, dc in moves])


def _report_law(report: int, n: int, std: float) -> np.ndarray:
    """(n,) P(report | true index t) for every t: a report is round(t + std N(0, 1)) clipped to
    [0, n - 1], so it is the normal mass between report ± 0.5, an edge cell taking its tail."""
    if std == 0.0:
        return (np.arange(n) == report).astype(float)
    lower = -math.inf if report == 0 else report - 0.5
    upper = math.inf if report == n - 1 else report + 0.5
    cdf = np.vectorize(lambda x, t: 0.5 * (1.0 + math.erf((x - t) / (std * math.sqrt(2.0)))))
    return cdf(upper, np.arange(n)) - cdf(lower, np.arange(n))


def _reference_likelihood(env: Any, negative: bool) -> np.ndarray:
    """The likelihood of the last step's measurements, from its P_D maps and reports: the product
    of P_D · P(ẑ | x) over the vehicles that detected and, with negative information, of 1 - P_D
    over the others."""
    events, world = env.last_events, env.world
    rows, cols = world.city.grid.shape
    likelihood = np.ones((rows, cols))
    for i, (kind, report, pd) in enumerate(zip(world.kinds, events.reports, events.pd_maps, strict=True)):
        assert (report is not None) == bool(events.detected[i])
        if report is None:
            likelihood *= (1.0 - pd) if negative else 1.0
            continue
        std = env.config.sensor.uav_report_noise_cells if kind == "uav" else 0.0
        likelihood *= pd * np.outer(_report_law(report[0], rows, std), _report_law(report[1], cols, std))
    return likelihood


@pytest.mark.parametrize("miss_update", ["negative", "predict_only"])
def test_the_posterior_equals_a_plain_numpy_bayes_update_of_the_prediction(miss_update: str) -> None:
    # Three UAVs with noisy reports and two UGVs start around the target and the auction planner
    # keeps them on it, so that steps with several hits, and hits beside misses of cameras that
    # see the same cells, are frequent (counted below). The
    # prediction comes from a filter of the same motion model without a floor (tested against
    # the move-by-move reference in test_belief.py); the likelihood, Bayes' rule and the floor
    # are recomputed here from their definitions.
    kwargs: dict[str, Any] = {
        "scenario": "fig9",
        "n_uav": 3,
        "n_ugv": 2,
        "sensor": {"uav_report_noise_cells": 1.5},
        "belief": {"miss_update": miss_update},
    }
    env = tracking_env.parallel_env(**kwargs)
    planner = AuctionPlanner(env)
    config, world = env.config, env.world
    free = world.belief.free
    unfloored = BeliefFilter(
        _moves_between_free(free),
        config.belief.p_continue,
        config.belief_moves_per_step,
        0.0,
        free=free,
        turn_split=config.belief.turn_split,
    )
    floor = config.belief.floor
    starts = {"uav_0": (75.0, 60.0, 180.0), "uav_1": (60.0, 75.0, 180.0), "uav_2": (90.0, 75.0, 90.0)}
    starts |= {"ugv_0": (75.0, 70.0), "ugv_1": (65.0, 75.0)}
    counts = {"hits": 0, "several_hits": 0, "hit_beside_a_seeing_miss": 0, "no_hit": 0}
    for seed in range(2):
        observations, _ = env.reset(seed=seed, options={"starts": starts})
        planner.reset(seed)
        for _ in range(30):
            before = env.world_state.belief
            observations, *_ = env.step(planner.act(observations))
            events = env.last_events
            likelihood = _reference_likelihood(env, miss_update == "negative")
            posterior = likelihood[None] * unfloored.predict(before)
            posterior /= posterior.sum()
            posterior = np.where((posterior < floor) & free[None], floor, posterior)
            posterior /= posterior.sum()
            np.testing.assert_allclose(env.world_state.belief, posterior, rtol=1e-9, atol=1e-15)
            hits = np.flatnonzero(events.detected)
            counts["hits"] += len(hits) > 0
            counts["several_hits"] += len(hits) > 1
            counts["no_hit"] += len(hits) == 0
            if len(hits) and miss_update == "negative":
                # The posterior without the misses' factors (the hits' likelihoods alone) must be
                # told apart from the true one by far more than the tolerance above.
                hits_alone = _reference_likelihood(env, negative=False) * unfloored.predict(before)
                shift = float(np.abs(hits_alone / hits_alone.sum() - posterior).max())
                counts["hit_beside_a_seeing_miss"] += shift > 1e-3
    assert counts["hits"] >= 20 and counts["several_hits"] >= 5 and counts["no_hit"] >= 3, counts
    if miss_update == "negative":
        assert counts["hit_beside_a_seeing_miss"] >= 10, counts


def _rollout(seed: int, steps: int, **kwargs: Any) -> list:
    env = tracking_env.parallel_env(observation="dict", **kwargs)
    observations, infos = env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    trace = [(observations, infos)]
    for _ in range(steps):
        if not env.agents:
            break
        step = env.step(_random_actions(env, observations, rng))
        observations = step[0]
        trace.append(step)
    return trace


def _assert_same(a: Any, b: Any) -> None:
    if isinstance(a, dict):
        assert a.keys() == b.keys()
        for key in a:
            _assert_same(a[key], b[key])
    elif isinstance(a, (tuple, list)):
        assert len(a) == len(b)
        for x, y in zip(a, b, strict=True):
            _assert_same(x, y)
    elif isinstance(a, np.ndarray):
        assert a.dtype == b.dtype and np.array_equal(a, b)
    else:
        assert a == b


def test_same_seed_gives_the_same_500_step_episode_bit_for_bit() -> None:
    first = _rollout(7, 500, scenario="fig12")
    second = _rollout(7, 500, scenario="fig12")
    assert len(first) == 501
    _assert_same(first, second)
    third = _rollout(8, 50, scenario="fig12")
    assert not np.array_equal(first[1][0]["uav_0"]["map"], third[1][0]["uav_0"]["map"])


_DIGEST_SCRIPT = """
import hashlib, json, sys
import numpy as np
import importlib.util
spec = importlib.util.spec_from_file_location("env_tests", {path!r})
module = importlib.util.module_from_spec(spec)
spec.loader.exec_module(module)
_rollout = module._rollout
digest = hashlib.sha256()
for step in _rollout(3, 500, scenario="fig12"):
    observations = step[0]
    for agent in sorted(observations):
        for key in sorted(observations[agent]):
            digest.update(observations[agent][key].tobytes())
    if len(step) == 5:
        digest.update(json.dumps(step[1], sort_keys=True).encode())
        digest.update(json.dumps({{a: i["first_detection_s"] for a, i in step[4].items()}}).encode())
        digest.update(np.asarray([i["target_position"] for i in step[4].values()]).tobytes())
print(digest.hexdigest())
"""


def test_same_seed_gives_the_same_episode_across_processes() -> None:
    script = _DIGEST_SCRIPT.format(path=__file__)
    digests = [
        subprocess.run(
            [sys.executable, "-c", script], capture_output=True, text=True, check=True
        ).stdout.strip()
        for _ in range(2)
    ]
    assert digests[0] == digests[1] and len(digests[0]) == 64
    assert json.loads(json.dumps(digests))  # two non-empty hex digests


def test_step_events_are_consistent_with_infos() -> None:
    env = tracking_env.parallel_env(observation="dict", scenario="fig9")
    observations, _ = env.reset(seed=1)
    rng = np.random.default_rng(1)
    for _ in range(100):
        observations, rewards, _, _, infos = env.step(_random_actions(env, observations, rng))
        info = infos["uav_0"]
        events = env.last_events
        assert rewards["uav_0"] == rewards["ugv_0"] == pytest.approx(events.joint_pd)
        # The joint probability of detection lies between the best single vehicle and their sum.
        single = info["expected_pd"]
        assert single.max() - 1e-12 <= info["joint_pd"] <= single.sum() + 1e-12
        assert info["observed"] == bool(info["observed_by"].any())
        for i in range(len(env.possible_agents)):
            if info["detected"][i]:
                assert info["p_detect"][i] > 0 and info["observed_by"][i]


def test_truncation_at_the_scenario_length() -> None:
    env = tracking_env.parallel_env(scenario="fig6", duration_s=20.0)
    env.reset(seed=0)
    for step in range(10):
        _, _, terminations, truncations, infos = env.step(dict.fromkeys(env.agents, 0))
        assert all(truncations.values()) == (step == 9)
        assert not any(terminations.values())
    assert env.agents == []
    assert infos["uav_0"]["time_s"] == 20.0
    with pytest.raises(RuntimeError, match="call reset"):
        env.step({})


def test_capture_terminates_when_a_ugv_reaches_the_target() -> None:
    env = tracking_env.parallel_env(scenario="fig6", capture_radius_m=10.0, n_uav=0)
    env.reset(seed=0, options={"starts": {"ugv_0": (75.0, 72.0)}})
    _, _, terminations, truncations, _ = env.step({"ugv_0": 0})
    assert all(terminations.values()) and not any(truncations.values())
    assert env.agents == []


def test_given_starts_are_used_and_bad_starts_are_refused() -> None:
    # Free-space motion keeps a UGV start as given (a road-bound one snaps to a cell centre).
    env = tracking_env.parallel_env(scenario="fig9", n_uav=1, n_ugv=1, ugv={"motion": "free"})
    env.reset(seed=0, options={"starts": {"uav_0": (10.0, -20.0, 90.0), "ugv_0": (0.0, 37.5)}})
    uav, ugv = env.world_state.vehicles
    np.testing.assert_allclose(uav[:2], (10.0, -20.0))
    assert uav[3] == pytest.approx(np.pi / 2)
    np.testing.assert_allclose(ugv[:2], (0.0, 37.5))
    with pytest.raises(ValueError, match="inside a building"):
        env.reset(options={"starts": {"ugv_0": (18.75, 18.75)}})
    with pytest.raises(ValueError, match="unknown agent 'ugv_7'"):
        env.reset(options={"starts": {"ugv_7": (0.0, 0.0)}})
    with pytest.raises(ValueError, match=r"must be \(north, east\)"):
        env.reset(options={"starts": {"uav_0": (1.0,)}})


@pytest.mark.parametrize(
    ("actions", "message"),
    [
        ({"uav_0": 5, "ugv_0": 0}, r"action for 'uav_0' must be an integer in \[0, 4\], got 5"),
        ({"uav_0": -1, "ugv_0": 0}, r"action for 'uav_0' must be an integer in \[0, 4\], got -1"),
        ({"uav_0": 1.0, "ugv_0": 0}, r"action for 'uav_0' must be an integer .* of type float"),
        ({"uav_0": True, "ugv_0": 0}, r"of type bool"),
        ({"uav_0": "2", "ugv_0": 0}, r"of type str"),
        ({"uav_0": np.array([1, 2]), "ugv_0": 0}, r"of type ndarray"),
        ({"uav_0": 0}, r"no action for active agent\(s\) \['ugv_0'\]"),
        ({"uav_0": 0, "ugv_0": 0, "uav_3": 1}, r"unknown agent 'uav_3'"),
        ([0, 0], r"actions must be a dict"),
    ],
)
def test_bad_actions_raise_and_change_nothing(actions: Any, message: str) -> None:
    env = tracking_env.parallel_env()
    reference = tracking_env.parallel_env()
    env.reset(seed=4)
    reference.reset(seed=4)
    before = env.world_state
    with pytest.raises(ValueError, match=message):
        env.step(actions)
    assert env.world_state is before
    good = {"uav_0": np.int64(1), "ugv_0": np.array(2)}
    _assert_same(env.step(good), reference.step({"uav_0": 1, "ugv_0": 2}))


def test_action_for_a_finished_agent_is_refused() -> None:
    env = tracking_env.parallel_env(duration_s=2.0)
    env.reset(seed=0)
    env.step({"uav_0": 0, "ugv_0": 0})
    env.agents = ["uav_0"]  # as if ugv_0 had finished early
    with pytest.raises(ValueError, match="'ugv_0', which is no longer active"):
        env.step({"uav_0": 0, "ugv_0": 0})


def test_unknown_agent_names_and_bad_arguments_are_refused() -> None:
    env = tracking_env.parallel_env()
    with pytest.raises(ValueError, match="unknown agent 'uav_9'"):
        env.observation_space("uav_9")
    with pytest.raises(ValueError, match="render_mode='ansi' is not allowed"):
        tracking_env.parallel_env(render_mode="ansi")
    with pytest.raises(ValueError, match="max_cycles=0 is not allowed"):
        tracking_env.parallel_env(max_cycles=0)
    with pytest.raises(tracking_env.ConfigError, match="n_ugv=9 is not allowed"):
        tracking_env.parallel_env(n_ugv=9)


def test_blocked_ugv_move_keeps_it_in_place_and_is_masked() -> None:
    env = tracking_env.parallel_env(observation="dict", n_uav=0, ugv={"motion": "free"})
    # On the east-west street at north 0, between blocks: north and south are walls 8 m away.
    observations, _ = env.reset(seed=0, options={"starts": {"ugv_0": (0.0, 18.75)}})
    assert observations["ugv_0"]["action_mask"].tolist() == [1, 0, 1, 0, 1]
    _, _, _, _, infos = env.step({"ugv_0": 1})
    assert infos["ugv_0"]["blocked"]
    np.testing.assert_allclose(env.world_state.vehicles[0][:2], (0.0, 18.75))
    _, _, _, _, infos = env.step({"ugv_0": 2})
    assert not infos["ugv_0"]["blocked"]
    np.testing.assert_allclose(env.world_state.vehicles[0][:2], (0.0, 26.75))


def test_other_roll_sets_change_the_uav_action_space_only() -> None:
    env = tracking_env.parallel_env(
        observation="dict", uav={"roll_angles_deg": (-30.0, -10.0, 0.0, 10.0, 20.0, 30.0, 40.0)}
    )
    assert env.action_space("uav_0").n == 7 and env.action_space("ugv_0").n == 5
    observations, _ = env.reset(seed=0)
    assert observations["ugv_0"]["action_mask"].shape == (5,)
    assert observations["uav_0"]["action_mask"].tolist() == [1] * 7
    assert env.observation_space("uav_0")["map"] == env.observation_space("ugv_0")["map"]
    env.step({"uav_0": 6, "ugv_0": 0})


def test_a_config_object_and_its_dict_are_accepted() -> None:
    config = tracking_env.make_config("fig12", n_uav=2)
    assert tracking_env.parallel_env(config=config).config == config
    assert tracking_env.parallel_env(config=config.to_dict()).config == config
    assert tracking_env.parallel_env(config=config, n_ugv=3).config.n_ugv == 3


def test_detection_reward_option_pays_one_per_detection() -> None:
    env = tracking_env.parallel_env(observation="dict", scenario="fig9", reward="detection")
    observations, _ = env.reset(seed=2)
    rng = np.random.default_rng(2)
    for _ in range(100):
        observations, rewards, _, _, infos = env.step(_random_actions(env, observations, rng))
        assert rewards["uav_0"] == float(infos["uav_0"]["detected"].any())


def test_waypoints_off_the_map_or_in_a_building_are_refused() -> None:
    with pytest.raises(ValueError, match=r"target.waypoints=.* must lie inside the grid area"):
        tracking_env.parallel_env(scenario=None, grid={"rows": 21, "cols": 21}, city={"blocks_per_side": 2})
    with pytest.raises(ValueError, match="outside every building"):
        tracking_env.parallel_env(target={"waypoints": ((18.75, 18.75), (75.0, 75.0))})


@pytest.mark.parametrize("seed", [-1, np.random.default_rng(0), 1.0, True, "3", [1, 2]])
def test_bad_seeds_say_what_a_seed_may_be(seed: Any) -> None:
    env = tracking_env.parallel_env()
    with pytest.raises(
        ValueError, match=r"seed=.* is not allowed: expected None, an integer >= 0 or a numpy"
    ):
        env.reset(seed=seed)


def test_numpy_integers_and_seed_sequences_seed_like_the_int() -> None:
    reference = tracking_env.parallel_env()
    expected = reference.reset(seed=7)
    for seed in (np.int64(7), np.random.SeedSequence(7), 7):
        _assert_same(tracking_env.parallel_env().reset(seed=seed), expected)


@pytest.mark.parametrize(
    "pose",
    [("a", 0.0), None, (1.0, None), (True, 0.0), [[1.0, 2.0]], (float("inf"), 0.0), "12", (0, 0, 10**400)],
)
def test_starts_that_are_not_numbers_fail_naming_agent_and_value(pose: Any) -> None:
    env = tracking_env.parallel_env()
    with pytest.raises(ValueError, match=r"start of 'uav_0' must be \(north, east\) .* got "):
        env.reset(options={"starts": {"uav_0": pose}})


def test_starts_on_the_far_edge_are_refused_and_the_near_edge_is_seen() -> None:
    env = tracking_env.parallel_env(observation="dict")
    for pose in ((122.5, 0.0), (0.0, 122.5, 90.0), (-122.6, 0.0)):
        with pytest.raises(
            ValueError,
            match=r"start of 'uav_0' .* lies outside the grid's area: north must be in \[-122.5, 122.5\)",
        ):
            env.reset(options={"starts": {"uav_0": pose}})
    observations, _ = env.reset(seed=0, options={"starts": {"uav_0": (-122.5, -122.5)}})
    own = observations["uav_0"]["map"][3]
    # The south-west corner point is in cell (0, 0): the own-position channel marks it.
    assert own[0, 0] == 1.0 and own.sum() == 1.0


def test_contradictions_of_the_config_fail_at_construction() -> None:
    from tracking_env.world import ScenarioError

    # The blocks leave a margin of 16.25 m and streets 12.5 m wide: no point keeps 50 m.
    with pytest.raises(
        ScenarioError, match=r"ugv.clearance_m=50.0 leaves no room for random UGV starts: 0.0 m²"
    ):
        tracking_env.parallel_env(scenario="fig9", ugv={"clearance_m": 50.0, "motion": "free"})
    with pytest.raises(
        ScenarioError, match=r"a UGV cannot start at \(north 18.75, east 18.75\): it is inside a building"
    ):
        tracking_env.parallel_env(ugv_starts=((18.75, 18.75),), ugv={"motion": "free"})
    # The road UGV refuses the same contradictions at construction, naming the clearance.
    with pytest.raises(
        MapError, match=r"the map has no road cell: no cell centre keeps ugv.clearance_m=50.0 m"
    ):
        tracking_env.parallel_env(scenario="fig9", ugv={"clearance_m": 50.0})
    # A clearance kept only in the margin around the blocks still leaves room.
    env = tracking_env.parallel_env(scenario="fig9", ugv={"clearance_m": 7.0, "motion": "free"})
    env.reset(seed=0)
    ugv = env.world_state.vehicles[1]
    assert env.world.city.points_free(ugv[None, :2], 7.0)[0]


@pytest.mark.parametrize("make", [tracking_env.env, tracking_env.raw_env])
@pytest.mark.parametrize("bad_turn", [0, 1])
def test_a_refused_aec_action_leaves_the_turn_where_it_was(make: Callable[..., Any], bad_turn: int) -> None:
    aec, reference = make(n_uav=1, n_ugv=1), make(n_uav=1, n_ugv=1)
    aec.reset(seed=3)
    reference.reset(seed=3)
    for step in range(4):
        for turn in range(2):
            agent = aec.agent_selection
            if step == 1 and turn == bad_turn:
                for bad in ("x", 5, 1.5, None):
                    with pytest.raises(
                        ValueError, match=rf"action for '{agent}' must be an integer in \[0, 4\]"
                    ):
                        aec.step(bad)
                    assert aec.agent_selection == agent
            aec.step(turn + 1)
            reference.step(turn + 1)
        _assert_same(aec.last(), reference.last())
    _assert_same(aec.state(), reference.state())


def test_max_cycles_takes_numpy_integers_and_refuses_other_types() -> None:
    assert tracking_env.parallel_env(max_cycles=np.int64(5)).config.max_steps == 5
    for bad in (2.0, True, "3"):
        with pytest.raises(ValueError, match=r"max_cycles=.* is not allowed: expected an integer >= 1"):
            tracking_env.parallel_env(max_cycles=bad)


def test_a_done_aec_agent_takes_only_none() -> None:
    aec = tracking_env.env(duration_s=2.0)
    aec.reset(seed=0)
    aec.step(0)
    aec.step(0)  # the one step of the episode: both agents are now truncated
    agent = aec.agent_selection
    assert aec.truncations[agent]
    with pytest.raises(ValueError, match=rf"agent '{agent}' is done: its only action is None, got 0"):
        aec.step(0)
    aec.step(None)
    assert aec.agent_selection != agent
