"""Fuzzing the door: random configs, seeds, starts and actions either fail clearly or run cleanly.

Hypothesis changes random config fields (any field path of the config tree, a whole section, or
an unknown key) to random values of random types: in-range values, out-of-range numbers, NaN,
infinities, huge integers, strings, None, lists and dicts. The only allowed outcomes are an error
of the project's own kinds (``ConfigError``, ``ScenarioError``, ``MapError``, all ``ValueError``)
with a non-empty message, or an env whose observations over a few steps of random actions all
lie in their spaces and hold no NaN. A refused action or reset changes nothing.

The base config is a small map (17 x 17 cells, 2 x 2 blocks) with a small table budget, so that
every example is fast. ``TRACKING_ENV_FUZZ_EXAMPLES`` sets the number of examples of the main test.
"""

from __future__ import annotations

import dataclasses
import math
import os
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

import tracking_env
from tracking_env.config import Config, ConfigError, make_config

BASE = make_config(
    None,
    grid={"rows": 17, "cols": 17},
    city={"blocks_per_side": 2},
    target={"waypoints": ((0.0, -30.0), (0.0, 30.0))},
    duration_s=20.0,
    max_table_bytes=2**24,
)
#: Examples of the main fuzz test (``TRACKING_ENV_FUZZ_EXAMPLES``; 200 take about 20 s).
FUZZ_EXAMPLES = int(os.environ.get("TRACKING_ENV_FUZZ_EXAMPLES", 200))
#: Fields whose in-range values would only make an example slow, never find a fault.
SLOW_FIELDS = {"max_table_bytes"}


def _leaf_fields(cls: type, prefix: str = "") -> list[tuple[str, dataclasses.Field]]:
    """Every (dotted path, field) of the config tree's leaves."""
    out = []
    for f in dataclasses.fields(cls):
        factory = f.default_factory
        if isinstance(factory, type) and dataclasses.is_dataclass(factory):
            out.extend(_leaf_fields(factory, f"{prefix}{f.name}."))
        else:
            out.append((f"{prefix}{f.name}", f))
    return out


LEAVES = _leaf_fields(Config)
SECTIONS = [f.name for f in dataclasses.fields(Config) if isinstance(f.default_factory, type)]

_numbers = st.one_of(
    st.integers(min_value=-(10**30), max_value=10**30),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0, -1, 1, 2**63, 10**400, 1e-300, -0.0]),
)
GARBAGE = st.one_of(
    st.none(),
    st.booleans(),
    _numbers,
    st.text(max_size=6),
    st.lists(_numbers, max_size=3),
    st.lists(st.lists(_numbers, max_size=4), max_size=3),
    st.dictionaries(st.text(max_size=4), _numbers, max_size=2),
)


def _in_range(f: dataclasses.Field) -> st.SearchStrategy:
    """Values a field allows (mostly), from its metadata."""
    meta = f.metadata
    if "range" in meta:
        lo, hi, _ = meta["range"]
        if isinstance(f.default, int) and not isinstance(f.default, bool):
            return st.integers(min_value=int(lo), max_value=int(min(hi, lo + 64)))
        return st.floats(min_value=lo, max_value=hi, allow_nan=False)
    if "choices" in meta:
        return st.sampled_from(meta["choices"])
    if "points" in meta:
        width, _, _ = meta["points"]
        point = st.tuples(*[st.floats(min_value=-60.0, max_value=60.0)] * width)
        return st.lists(point, min_size=1, max_size=3)
    if isinstance(f.default, bool):
        return st.booleans()
    if isinstance(f.default, tuple):
        return st.lists(st.floats(min_value=-89.0, max_value=89.0), min_size=1, max_size=6)
    return st.text(max_size=6)


@st.composite
def _mutation(draw: st.DrawFn) -> tuple[str, Any]:
    """One (path, value) change: mostly a leaf field set to a value it allows (so that many
    examples build an env), else garbage, a whole section replaced, or an unknown key."""
    kind = draw(st.sampled_from(["allowed"] * 6 + ["garbage"] * 2 + ["section", "unknown"]))
    if kind == "section":
        return draw(st.sampled_from(SECTIONS)), draw(GARBAGE)
    if kind == "unknown":
        return f"{draw(st.sampled_from(SECTIONS))}.{draw(st.text(min_size=1, max_size=4))}", draw(GARBAGE)
    path, f = draw(st.sampled_from(LEAVES))
    if kind == "garbage" or path in SLOW_FIELDS:
        return path, draw(GARBAGE)
    return path, draw(_in_range(f))


def _assert_clear(err: BaseException) -> None:
    assert isinstance(err, ValueError), f"{type(err).__name__}: {err}"
    assert str(err).strip(), f"{type(err).__name__} with an empty message"


def _check_observations(env: tracking_env.UrbanTrackingEnv, observations: dict) -> None:
    for agent, obs in observations.items():
        assert env.observation_space(agent).contains(obs), agent
        assert not np.isnan(obs["map"]).any() and not np.isnan(obs["vector"]).any(), agent


_ACTION = st.one_of(
    st.integers(min_value=0, max_value=8),
    st.integers(min_value=-3, max_value=12),
    st.sampled_from([None, "1", 1.0, True, np.int64(2), np.array(1), np.array([1, 2])]),
)
_SEED = st.one_of(
    st.none(),
    st.integers(min_value=-5, max_value=2**70),
    st.sampled_from([1.5, "3", True, np.int32(4), np.random.SeedSequence(5)]),
)
_POSE = st.one_of(
    st.tuples(st.floats(min_value=-50.0, max_value=50.0), st.floats(min_value=-50.0, max_value=50.0)),
    st.lists(GARBAGE, max_size=4),
    GARBAGE,
)


@settings(max_examples=FUZZ_EXAMPLES, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(mutations=st.lists(_mutation(), min_size=1, max_size=3), data=st.data())
def test_random_configs_and_actions_fail_clearly_or_run_cleanly(mutations: list, data: st.DataObject) -> None:
    config = BASE
    try:
        for path, value in mutations:
            config = config.with_path(path, value)
        env = tracking_env.parallel_env(observation="dict", config=config)
    except Exception as err:
        _assert_clear(err)
        event(f"refused: {type(err).__name__}")
        return
    event("env built")
    seed = data.draw(_SEED, label="seed")
    options = data.draw(
        st.one_of(
            st.none(),
            st.fixed_dictionaries(
                {"starts": st.dictionaries(st.sampled_from(env.possible_agents), _POSE, max_size=2)}
            ),
        ),
        label="options",
    )
    try:
        observations, _ = env.reset(seed=seed, options=options)
    except Exception as err:
        _assert_clear(err)
        observations, _ = env.reset(seed=0)
    _check_observations(env, observations)
    for _ in range(data.draw(st.integers(min_value=1, max_value=4), label="steps")):
        actions = {agent: data.draw(_ACTION, label=agent) for agent in env.agents}
        before = env.world_state
        try:
            observations, rewards, _, _, _ = env.step(actions)
        except Exception as err:
            _assert_clear(err)
            assert env.world_state is before
            masks = {agent: obs["action_mask"] for agent, obs in observations.items()}
            actions = {agent: int(np.flatnonzero(mask)[0]) for agent, mask in masks.items()}
            observations, rewards, _, _, _ = env.step(actions)
        _check_observations(env, observations)
        assert all(math.isfinite(r) for r in rewards.values())
        if not env.agents:
            break


@settings(max_examples=30, deadline=None)
@given(value=GARBAGE, path=st.sampled_from([p for p, _ in LEAVES] + SECTIONS))
def test_a_config_either_refuses_a_value_or_round_trips_it(value: Any, path: str) -> None:
    try:
        config = BASE.with_path(path, value)
    except ConfigError as err:
        assert str(err).strip()
        return
    assert Config.from_dict(config.to_dict()) == config


@pytest.mark.parametrize("make", [tracking_env.env])
def test_the_aec_env_survives_random_bad_actions(make: Any) -> None:
    aec = make(config=BASE.replace(n_uav=2, n_ugv=2), observation="dict")
    aec.reset(seed=1)
    rng = np.random.default_rng(0)
    bad = ["x", -1, 99, 1.5, None, np.array([0, 1])]
    steps = 0
    for agent in aec.agent_iter(max_iter=200):
        observation, _, termination, truncation, _ = aec.last()
        if termination or truncation:
            aec.step(None)
            continue
        if rng.random() < 0.3:
            with pytest.raises(ValueError, match=f"action for '{agent}'"):
                aec.step(bad[rng.integers(len(bad))])
            assert aec.agent_selection == agent
        aec.step(int(rng.choice(np.flatnonzero(observation["action_mask"]))))
        steps += 1
    assert steps >= 40  # 20 s of 2 s steps for 4 agents
