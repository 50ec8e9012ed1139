"""The belief never throws a detection away: over whole episodes of every scenario, the true
target's cell keeps positive mass and the update never falls back (``belief_recovered``)."""

import numpy as np
import pytest

import tracking_env
from tracking_env.config import SCENARIOS, make_config, sweep_point
from tracking_env.distributions import real_cities_readable

#: The real cities' scenarios need their data (osmium and the Helsinki extract).
_NEEDS_DATA = pytest.mark.skipif(not real_cities_readable(), reason="the Helsinki extract is not installed")

# Every scenario, the sweeps at their ends, and the evasive target.
CASES = [
    pytest.param(name, None, marks=[_NEEDS_DATA] if make_config(name).city.layout == "osm" else [])
    for name in SCENARIOS
    if SCENARIOS[name].sweep_path is None
] + [
    ("fig13", 0.0),
    ("fig13", 100.0),
    ("fig14", 1 / 6),
    ("fig14", 1.0),
    ("evasive", None),
]


def case_config(name: str, sweep_value: float | None):
    if name == "evasive":
        return make_config("fig12", target={"motion": "evasive"})
    config = make_config(name)
    if sweep_value is not None:
        config = sweep_point(config, SCENARIOS[name].sweep_path, sweep_value)
    return config


def run_checked_episodes(config, seeds: range, max_cycles: int | None = None) -> tuple[int, int]:
    """Random legal actions; asserts the support invariant at every step. Returns (steps, detections)."""
    env = tracking_env.parallel_env(observation="dict", config=config, max_cycles=max_cycles)
    steps = detections = 0
    for seed in seeds:
        observations, infos = env.reset(seed=seed)
        rng = np.random.default_rng(seed)
        while True:
            state = env.world_state
            row, col = env.world.target_cell(state.target)
            assert env.world.belief.marginal(state.belief)[row, col] > 0.0, (seed, state.step)
            assert not any(info["belief_recovered"] for info in infos.values()), (seed, state.step)
            detections += int(env.last_events.detected.any())
            if not env.agents:
                break
            actions = {
                agent: int(rng.choice(np.flatnonzero(obs["action_mask"])))
                for agent, obs in observations.items()
            }
            observations, _, _, _, infos = env.step(actions)
            steps += 1
    return steps, detections


@pytest.mark.parametrize(("name", "sweep_value"), CASES)
def test_the_true_cell_keeps_mass_and_nothing_is_recovered(name: str, sweep_value: float | None) -> None:
    steps, detections = run_checked_episodes(case_config(name, sweep_value), range(3), max_cycles=150)
    assert steps == 3 * 150
    # The invariant is only worth checking where detections happen.
    assert detections > 0


@pytest.mark.slow
@pytest.mark.parametrize(("name", "sweep_value"), CASES)
def test_the_invariant_over_100_whole_episodes(name: str, sweep_value: float | None) -> None:
    config = case_config(name, sweep_value)
    steps, detections = run_checked_episodes(config, range(100))
    assert steps == 100 * config.max_steps and detections > 0


def test_a_detection_far_from_a_point_prior_is_used() -> None:
    # fig6's prior puts the target at the origin; the true target starts at (75, 75). A UGV
    # placed on the target sees it at t = 0: the posterior must move to the reported cell
    # (with a zero-mass prior there the update fell back and dropped the detection).
    env = tracking_env.parallel_env(scenario="fig6")
    _, infos = env.reset(seed=0, options={"starts": {"ugv_0": (75.0, 75.0)}})
    events = env.last_events
    assert events.detected[1]
    assert not infos["ugv_0"]["belief_recovered"]
    row, col = env.world.target_cell(env.world_state.target)
    assert (row, col) == (39, 39)
    marginal = env.world.belief.marginal(env.world_state.belief)
    # The UGV's report is exact: nearly all the mass is on the target's cell.
    assert marginal[row, col] > 0.99


def test_the_sweeps_keep_the_belief_on_the_layout_streets() -> None:
    # Heights and density vary occlusion only: the belief admits the same cells at every sweep
    # value (the streets of the full 36-block layout: 2401 - 36 x 25 cells), as the target does.
    from tracking_env.world import World

    masks = []
    for name in ("fig13", "fig14"):
        for value in SCENARIOS[name].sweep_values:
            config = sweep_point(make_config(name), SCENARIOS[name].sweep_path, value)
            masks.append(World.from_config(config).belief.free)
    assert all(np.array_equal(mask, masks[0]) for mask in masks)
    assert masks[0].sum() == 2401 - 36 * 25
    # A waypoint route across a lot left empty keeps the map as built, so the belief covers it.
    config = make_config(
        "fig14", city={"density": 1 / 6}, target={"waypoints": ((18.75, -75.0), (18.75, 75.0))}
    )
    world = World.from_config(config)
    assert np.array_equal(world.belief.free, world.city.free)
    assert world.belief.free.sum() > masks[0].sum()
