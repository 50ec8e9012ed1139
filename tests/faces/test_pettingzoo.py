"""PettingZoo itself, on every version we declare (1.24 and later): the package imports, the
shipped API and seed checkers pass, a random episode runs to its end; ``register`` where it exists."""

from __future__ import annotations

import functools
import importlib.metadata
import math

import numpy as np
import pettingzoo
import pytest
from pettingzoo.test import api_test, parallel_api_test, parallel_seed_test, seed_test

import tracking_env
from tracking_env.spaces import OBSERVATION_FORMATS

PZ_VERSION = tuple(int(part) for part in importlib.metadata.version("pettingzoo").split(".")[:2])


@pytest.mark.parametrize("observation", OBSERVATION_FORMATS)
def test_api_checkers_pass(observation: str) -> None:
    parallel_api_test(
        tracking_env.parallel_env(scenario="fig12", n_uav=2, n_ugv=1, observation=observation), num_cycles=20
    )
    api_test(tracking_env.env(scenario="fig12", n_uav=1, n_ugv=1, observation=observation), num_cycles=20)


@pytest.mark.parametrize("observation", ["dict", "flat"])
def test_seed_checkers_pass(observation: str) -> None:
    """PettingZoo's determinism checks compare two envs' observations and infos with Gymnasium's
    ``data_equivalence`` (NaN != NaN there). Seed 42 of fig6 has not detected the target at reset
    nor for the first steps, so ``first_detection_s`` is inf in the infos compared."""
    make = functools.partial(tracking_env.parallel_env, max_cycles=10, observation=observation)
    _, infos = make().reset(seed=42)
    assert infos["uav_0"]["first_detection_s"] == math.inf
    parallel_seed_test(make, num_cycles=10)
    seed_test(functools.partial(tracking_env.env, max_cycles=10, observation=observation), num_cycles=10)


def test_a_random_episode_runs_to_its_end() -> None:
    """A 20 s episode is 10 steps: every agent is truncated together on the 10th."""
    env = tracking_env.parallel_env(observation="dict", scenario="fig9", max_cycles=10)
    observations, _ = env.reset(seed=0)
    rng = np.random.default_rng(0)
    steps = 0
    while env.agents:
        actions = {a: int(rng.choice(np.flatnonzero(observations[a]["action_mask"]))) for a in env.agents}
        observations, rewards, terminations, truncations, infos = env.step(actions)
        steps += 1
        assert all(0.0 <= r <= 1.0 for r in rewards.values())
    assert steps == 10 and all(truncations.values()) and not any(terminations.values())
    assert infos["uav_0"]["time_s"] == 20.0


@pytest.mark.skipif(PZ_VERSION < (1, 27), reason="pettingzoo.register exists from 1.27 on")
def test_registered_names_make_the_env() -> None:
    parallel = pettingzoo.make("parallel", "tracking_env/urban_tracking_v0", n_uav=2)
    assert isinstance(parallel, tracking_env.UrbanTrackingEnv)
    assert parallel.possible_agents == ["uav_0", "uav_1", "ugv_0"]


@pytest.mark.skipif(PZ_VERSION >= (1, 27), reason="checks the import on PettingZoo without a registry")
def test_import_works_without_a_registry() -> None:
    assert not hasattr(pettingzoo, "register")
    assert tracking_env.parallel_env().possible_agents == ["uav_0", "ugv_0"]
