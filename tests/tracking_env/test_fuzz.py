"""Fuzzing the door: random configs, seeds, starts and actions either fail clearly or run cleanly.

Hypothesis changes random config fields (any field path of the config tree, a whole section, or
an unknown key) to random values of random types: in-range values, out-of-range numbers, NaN,
infinities, huge integers, strings, None, lists and dicts. The only allowed outcomes are an error
of the project's own kinds (``ConfigError``, ``ScenarioError``, ``MapError``, all ``ValueError``)
with a non-empty message, or an env whose observations over a few steps of random actions all
lie in their spaces and hold no NaN. A refused action or reset changes nothing.

What may be refused is decided independently of the env, from its documented contract: a config
whose every change is an in-range value of a field that no other field constrains
(:data:`INDEPENDENT`) must build; a seed, a start and an action are valid or not by the rules of
:func:`_valid_seed`, :func:`_valid_starts` and :func:`_valid_action`, and a valid one must be
accepted, an invalid one refused.

The base config is a small map (17 x 17 cells, 2 x 2 blocks) with a small table budget, so that
every example is fast. ``TRACKING_ENV_FUZZ_EXAMPLES`` sets the number of examples of the main test.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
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


#: Fields any of whose in-range values builds an env on :data:`BASE`, whatever the other fields
#: hold (no cross-field rule, no effect on the map, the starts or the table budget), with the
#: values they allow where the range alone does not say (``ugv.connectivity`` is 4 or 8).
INDEPENDENT: dict[str, st.SearchStrategy | None] = {
    "reward": None,
    "capture_radius_m": None,
    "target_start_random": None,
    "uav.speed_mps": None,
    "uav.gravity_mps2": None,
    "ugv.connectivity": st.sampled_from([4, 8]),
    "ugv.motion": None,
    "ugv.road_cells": None,
    "sensor.p_max": None,
    "sensor.sigma2_cells": None,
    "sensor.target_height_m": None,
    "sensor.uav_report_noise_cells": None,
    "target.motion": None,
    "target.speed_mps": None,
    "target.evasion": None,
    "belief.p_continue": None,
    "belief.turn_split": None,
    "belief.floor": None,
    "belief.prior_uniform_share": None,
    "belief.recovery": None,
    "belief.precision": None,
    "city.seed": None,
    "render.fps": None,
    "render.trail_steps": None,
}
_FIELDS = dict(LEAVES)


@st.composite
def _independent_change(draw: st.DrawFn) -> tuple[str, Any]:
    path = draw(st.sampled_from(sorted(INDEPENDENT)))
    values = INDEPENDENT[path]
    if values is None:
        values = _in_range(_FIELDS[path])
        if "range" in _FIELDS[path].metadata and not isinstance(_FIELDS[path].default, int | bool):
            lo, hi, lo_open = _FIELDS[path].metadata["range"]
            values = st.floats(min_value=lo, max_value=hi, allow_nan=False, exclude_min=lo_open)
    return path, draw(values)


def _valid_seed(seed: Any) -> bool:
    """The documented seeds: None, an integer >= 0 (numpy's too, not a bool), a SeedSequence."""
    if seed is None or isinstance(seed, np.random.SeedSequence):
        return True
    return isinstance(seed, numbers.Integral) and not isinstance(seed, bool | np.bool_) and seed >= 0


def _valid_starts(env: tracking_env.UrbanTrackingEnv, options: dict | None) -> bool:
    """The documented starts: known agents, each at (north, east) in finite numbers inside the
    grid's half-open area; a UGV's on free space (by the city's own test of a point)."""
    if options is None:
        return True
    hn, he = env.world.city.grid.half_extent_m
    for agent, pose in options["starts"].items():
        values = list(pose) if isinstance(pose, tuple | list) else None
        if values is None or len(values) not in (2, 3):
            return False
        for v in values:
            if not isinstance(v, numbers.Real) or isinstance(v, bool | np.bool_):
                return False
            if isinstance(v, numbers.Integral) and abs(v) > 1e300:
                return False
            if not isinstance(v, numbers.Integral) and not math.isfinite(v):
                return False
        if not (-hn <= values[0] < hn and -he <= values[1] < he):
            return False
        clearance = env.config.ugv.clearance_m
        if (
            agent.startswith("ugv")
            and not env.world.city.points_free(np.array([values[:2]], float), clearance)[0]
        ):
            return False
    return True


def _valid_action(action: Any, n_actions: int) -> bool:
    """The documented actions: an integer (numpy's, or a 0-d integer array, too; not a bool) in
    [0, n_actions)."""
    if isinstance(action, np.ndarray) and action.shape == ():
        action = action.item()
    integer = isinstance(action, numbers.Integral) and not isinstance(action, bool | np.bool_)
    return integer and 0 <= action < n_actions


def _reset_and_step(env: tracking_env.UrbanTrackingEnv, data: st.DataObject) -> None:
    """A random reset and a few steps of random actions: valid ones accepted and run cleanly,
    invalid ones refused clearly without changing anything."""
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
    if _valid_seed(seed) and _valid_starts(env, options):
        observations, _ = env.reset(seed=seed, options=options)
    else:
        with pytest.raises(ValueError) as refused:
            env.reset(seed=seed, options=options)
        _assert_clear(refused.value)
        observations, _ = env.reset(seed=0)  # the refused reset is done with a valid one
    _check_observations(env, observations)
    for _ in range(data.draw(st.integers(min_value=1, max_value=4), label="steps")):
        actions = {agent: data.draw(_ACTION, label=agent) for agent in env.agents}
        valid = all(_valid_action(a, env.action_space(agent).n) for agent, a in actions.items())
        if not valid:
            before = env.world_state
            with pytest.raises(ValueError) as refused:
                env.step(actions)
            _assert_clear(refused.value)
            assert env.world_state is before
            masks = {agent: obs["action_mask"] for agent, obs in observations.items()}
            actions = {agent: int(np.flatnonzero(mask)[0]) for agent, mask in masks.items()}
        observations, rewards, _, _, _ = env.step(actions)
        _check_observations(env, observations)
        assert all(math.isfinite(r) for r in rewards.values())
        if not env.agents:
            break


@settings(max_examples=FUZZ_EXAMPLES, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(mutations=st.lists(_mutation(), min_size=1, max_size=3), data=st.data())
def test_random_configs_and_actions_fail_clearly_or_run_cleanly(mutations: list, data: st.DataObject) -> None:
    config = BASE
    try:
        for path, value in mutations:
            config = config.with_path(path, value)
        env = tracking_env.parallel_env(observation="dict", config=config)
    except ValueError as err:
        _assert_clear(err)
        event(f"refused: {type(err).__name__}")
        return
    event("env built")
    _reset_and_step(env, data)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(changes=st.lists(_independent_change(), min_size=1, max_size=3), data=st.data())
def test_any_allowed_value_of_independent_fields_builds_and_runs(changes: list, data: st.DataObject) -> None:
    """No refusal is allowed here: every value is one the config documents as allowed."""
    config = BASE
    for path, value in changes:
        config = config.with_path(path, value)
    _reset_and_step(tracking_env.parallel_env(observation="dict", config=config), data)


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
