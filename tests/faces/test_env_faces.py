"""What every library reads from the env: infos of plain numbers and arrays, the observation
formats (one Box, an image map) and ``render`` taking its mode positionally."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
from gymnasium import spaces

import tracking_env
from tracking_env.spaces import DEFAULT_OBSERVATION, OBSERVATION_FORMATS

INFO_KEYS = {
    "time_s": float,
    "target_position": (np.float64, (2,)),
    "observed": bool,
    "observed_by": (np.bool_, ("N",)),
    "detected": (np.bool_, ("N",)),
    "p_detect": (np.float64, ("N",)),
    "expected_pd": (np.float64, ("N",)),
    "joint_pd": float,
    "first_detection_s": float,
    "belief_recovered": bool,
    "blocked": bool,
    "action_mask": (np.int8, (5,)),
}


def _random_actions(env, observations, rng: np.random.Generator) -> dict[str, int]:
    return {a: int(rng.choice(np.flatnonzero(observations[a]["action_mask"]))) for a in env.agents}


def _check_info(info: dict, n: int) -> None:
    """Every key as documented in the env's Infos section, and nothing else."""
    assert set(info) == set(INFO_KEYS)
    for key, kind in INFO_KEYS.items():
        value = info[key]
        if isinstance(kind, tuple):
            dtype, shape = kind
            assert isinstance(value, np.ndarray) and value.dtype == dtype, key
            assert value.shape == tuple(n if s == "N" else s for s in shape), key
        else:
            assert type(value) is kind, (key, type(value))


def test_infos_are_numbers_and_arrays_matching_the_step_events() -> None:
    """The per-vehicle arrays hold the step's events in possible_agents order, the mask is the
    observation's, and first_detection_s is +inf until the first step with a drawn detection, then
    that step's time (found here by scanning ``detected``, independently of the env's counter)."""
    env = tracking_env.parallel_env(observation="dict", scenario="fig6", n_uav=2, n_ugv=1)
    rng = np.random.default_rng(0)
    observations, infos = env.reset(seed=2)
    first_seen = math.inf
    step = 0
    while env.agents and step < 40:
        n = len(env.possible_agents)
        events = env.last_events
        for i, agent in enumerate(env.possible_agents):
            info = infos[agent]
            _check_info(info, n)
            np.testing.assert_array_equal(info["action_mask"], observations[agent]["action_mask"])
            assert bool(info["blocked"]) == bool(events.blocked[i])
        info = infos["uav_0"]
        np.testing.assert_array_equal(info["detected"], events.detected)
        np.testing.assert_array_equal(info["observed_by"], events.observed)
        np.testing.assert_array_equal(info["p_detect"], events.p_detect)
        np.testing.assert_array_equal(info["expected_pd"], events.expected_pd)
        assert info["observed"] == bool(info["observed_by"].any())
        assert info["time_s"] == 2.0 * step
        if first_seen == math.inf and info["detected"].any():
            first_seen = 2.0 * step
        assert info["first_detection_s"] == first_seen
        observations, _, _, _, infos = env.step(_random_actions(env, observations, rng))
        step += 1
    assert 0.0 < first_seen < math.inf, "seed 2 of fig6 detects the target after reset, within 80 s"
    # Each agent's arrays are its own: writing one leaves the others as they were.
    infos["uav_0"]["p_detect"][:] = -1.0
    assert (infos["ugv_0"]["p_detect"] >= 0.0).all() and (env.last_events.p_detect >= 0.0).all()


def test_a_blocked_ugv_reports_it_in_its_own_info_only() -> None:
    """A UGV on the east-west street at north 0, between blocks, has walls north and south: its
    mask and its info's mask both read [1, 0, 1, 0, 1]; sent north it is blocked, the UAV is not."""
    env = tracking_env.parallel_env(n_uav=1, ugv={"motion": "free"})
    _, infos = env.reset(seed=0, options={"starts": {"ugv_0": (0.0, 18.75)}})
    assert infos["ugv_0"]["action_mask"].tolist() == [1, 0, 1, 0, 1]
    _, _, _, _, infos = env.step({"uav_0": 0, "ugv_0": 1})
    assert infos["ugv_0"]["blocked"] is True and infos["uav_0"]["blocked"] is False
    assert infos["ugv_0"]["action_mask"].tolist() == [1, 0, 1, 0, 1]


@pytest.mark.parametrize("name", ["flat", "image"])
def test_formats_carry_the_dict_observation(name: str) -> None:
    """Two envs on the same seed and actions: the "flat" Box unflattens to the "dict" observation
    exactly; the "image" map is round(255 · map) in uint8 and the rest is unchanged."""
    plain = tracking_env.parallel_env(scenario="fig12", n_uav=2, n_ugv=2, observation="dict")
    other = tracking_env.parallel_env(scenario="fig12", n_uav=2, n_ugv=2, observation=name)
    rng = np.random.default_rng(1)
    expected, _ = plain.reset(seed=3)
    got, _ = other.reset(seed=3)
    space = other.observation_space("uav_0")
    assert all(other.observation_space(a) is space for a in other.possible_agents)
    for _ in range(5):
        for agent in plain.agents:
            assert space.contains(got[agent])
            if name == "flat":
                assert space.shape == (5 + 8 * 49 * 49 + 11,) and space.dtype == np.float32
                # Bit for bit gymnasium's flatten of the Dict, and its unflatten gives the Dict back.
                flattened = spaces.flatten(other.dict_observation_spaces[agent], expected[agent])
                assert got[agent].dtype == flattened.dtype
                np.testing.assert_array_equal(got[agent], flattened)
                back = spaces.unflatten(other.dict_observation_spaces[agent], got[agent])
                for key in ("map", "vector", "action_mask"):
                    np.testing.assert_array_equal(back[key], expected[agent][key])
            else:
                assert got[agent]["map"].dtype == np.uint8 and got[agent]["map"].shape == (8, 49, 49)
                want = np.rint(expected[agent]["map"].astype(np.float64) * 255).astype(np.uint8)
                np.testing.assert_array_equal(got[agent]["map"], want)
                np.testing.assert_array_equal(got[agent]["vector"], expected[agent]["vector"])
                np.testing.assert_array_equal(got[agent]["action_mask"], expected[agent]["action_mask"])
        actions = _random_actions(plain, expected, rng)
        expected = plain.step(actions)[0]
        got = other.step(actions)[0]


def test_flat_layout_by_hand() -> None:
    """The flat vector is mask (5), then the map channel-major, then the vector (gymnasium's
    Dict order, its keys sorted): the own-position channel's 1 sits at 5 + 3·2401 + cell."""
    env = tracking_env.parallel_env(scenario="fig6", observation="flat")
    observations, _ = env.reset(seed=0)
    flat = observations["ugv_0"]
    # fig6's UGV starts at the road cell centre (-35, 0): row floor(-35/5 + 24.5) = 17, column 24.
    cell = 17 * 49 + 24
    own = flat[5 + 3 * 2401 : 5 + 4 * 2401]
    assert np.flatnonzero(own).tolist() == [cell]
    vector = flat[5 + 8 * 2401 :]
    assert vector.shape == (11,) and vector[6] == 0.0 and vector[7] == 1.0  # is_uav, is_ugv


def test_the_default_is_the_flat_box_and_dict_observation_gives_the_parts_back() -> None:
    """``parallel_env()`` and ``env()`` give the "flat" Box by default (the vector env keeps its
    "dict" arrays); ``dict_observation`` turns a flat observation into the "dict" env's, bit for
    bit and with its dtypes, an image one into map / 255 (which rounds back to the same uint8), and
    refuses an observation of another format."""
    flat = tracking_env.parallel_env(scenario="fig12", n_uav=1, n_ugv=1)
    assert flat.observation_format == "flat" and DEFAULT_OBSERVATION == "flat"
    box = flat.observation_space("uav_0")
    assert isinstance(box, spaces.Box) and box.shape == (19224,) and box.dtype == np.float32
    # Bounds part by part: the mask and the map in [0, 1], the vector in [-4, 4].
    assert (box.low[: 5 + 8 * 2401] == 0).all() and (box.high[: 5 + 8 * 2401] == 1).all()
    assert (box.low[-11:] == -4).all() and (box.high[-11:] == 4).all()
    aec = tracking_env.env(scenario="fig12", n_uav=1, n_ugv=1)
    assert aec.observation_space("ugv_0").shape == (19224,)
    assert tracking_env.vector_env(num_envs=1).observation_format == "dict"
    plain = tracking_env.parallel_env(scenario="fig12", n_uav=1, n_ugv=1, observation="dict")
    image = tracking_env.parallel_env(scenario="fig12", n_uav=1, n_ugv=1, observation="image")
    got, _ = flat.reset(seed=5)
    want, _ = plain.reset(seed=5)
    pictures, _ = image.reset(seed=5)
    for agent in plain.possible_agents:
        back = flat.dict_observation(agent, got[agent])
        assert back.keys() == want[agent].keys()
        for key, value in want[agent].items():
            assert back[key].dtype == value.dtype
            np.testing.assert_array_equal(back[key], value)
        decoded = image.dict_observation(agent, pictures[agent])
        np.testing.assert_array_equal(decoded["map"], pictures[agent]["map"].astype(np.float32) / 255)
        np.testing.assert_array_equal(np.rint(decoded["map"] * np.float32(255)), pictures[agent]["map"])
        assert plain.dict_observation(agent, want[agent]) is want[agent]
    with pytest.raises(ValueError, match=r"a flat observation has shape \(19224,\), got \(3,\)"):
        flat.dict_observation("uav_0", np.zeros(3, np.float32))
    with pytest.raises(
        ValueError, match=r"a 'dict' observation is a dict of \['action_mask', 'map', 'vector'\]"
    ):
        plain.dict_observation("uav_0", got["uav_0"])
    with pytest.raises(ValueError, match=r"unknown agent 'uav_9'"):
        flat.dict_observation("uav_9", got["uav_0"])


def test_unknown_observation_format_is_refused() -> None:
    with pytest.raises(
        ValueError, match=r"observation='box' is not allowed: expected one of \['dict', 'flat', 'image'\]"
    ):
        tracking_env.parallel_env(observation="box")
    assert OBSERVATION_FORMATS == ("dict", "flat", "image")


def test_render_takes_its_own_mode_positionally() -> None:
    env = tracking_env.parallel_env(render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    np.testing.assert_array_equal(env.render("rgb_array"), frame)
    np.testing.assert_array_equal(env.render(None), frame)
    with pytest.raises(ValueError, match=r"render\(mode='human'\) is not allowed.*render_mode='rgb_array'"):
        env.render("human")
    env.close()
    plain = tracking_env.parallel_env()
    plain.reset(seed=0)
    with warnings.catch_warnings(record=True):
        warnings.simplefilter("always")
        assert plain.render(None) is None
    with pytest.raises(ValueError, match=r"render_mode=None"):
        plain.render("rgb_array")


@pytest.mark.parametrize("name", ["flat", "image"])
def test_the_vector_env_gives_each_format_as_the_parallel_env(name: str) -> None:
    """World b, agent i of ``vector_env(observation=name)`` is, bit for bit, the parallel env's
    observation in that format (seed 7 + b, the same random legal actions, across resets)."""
    vector = tracking_env.vector_env(num_envs=2, scenario="fig12", observation=name, max_cycles=6)
    singles = [tracking_env.parallel_env(scenario="fig12", observation=name, max_cycles=6) for _ in range(2)]
    assert vector.single_observation_space == singles[0].observation_space("uav_0")
    batch, _ = vector.reset(seed=7)
    per_world = [env.reset(seed=7 + b)[0] for b, env in enumerate(singles)]
    rng = np.random.default_rng(0)
    for _ in range(8):
        assert vector.observation_space.contains(batch)
        for b, observations in enumerate(per_world):
            for i, agent in enumerate(vector.possible_agents):
                mine = batch[b, i] if name == "flat" else {key: value[b, i] for key, value in batch.items()}
                theirs = observations[agent]
                if name == "flat":
                    assert mine.dtype == theirs.dtype and np.array_equal(mine, theirs)
                else:
                    assert all(
                        mine[k].dtype == theirs[k].dtype and np.array_equal(mine[k], theirs[k])
                        for k in theirs
                    )
        masks = batch[:, :, :5] if name == "flat" else batch["action_mask"]
        actions = np.argmax(rng.random(masks.shape) * masks, axis=-1)
        batch = vector.step(actions)[0]
        for b, env in enumerate(singles):
            if not env.agents:
                per_world[b] = env.reset()[0]
            else:
                per_world[b] = env.step(dict(zip(env.agents, actions[b].tolist(), strict=True)))[0]


def test_the_vector_env_refuses_bad_formats() -> None:
    with pytest.raises(ValueError, match=r"observation='box' is not allowed: expected one of"):
        tracking_env.vector_env(num_envs=2, observation="box")
    with pytest.raises(
        ValueError, match=r"observation='flat' needs every agent to have the same action count"
    ):
        tracking_env.vector_env(num_envs=2, observation="flat", ugv={"connectivity": 8})


def test_vector_infos_per_agent_are_the_parallel_envs() -> None:
    """World b of the vector env, split per agent by ``agent_infos``, has the parallel env's
    keys, types and values (seed 3 + b, the same actions); ``first_detection_s`` is +inf in both
    until the first detection (world 1, seed 4, detects none at reset)."""
    vector = tracking_env.vector_env(num_envs=2, scenario="fig6", n_uav=2, n_ugv=1)
    single = tracking_env.parallel_env(scenario="fig6", n_uav=2, n_ugv=1)
    _, v_infos = vector.reset(seed=3)
    _, s_infos = single.reset(seed=4)
    assert v_infos["first_detection_s"][1] == math.inf
    rng = np.random.default_rng(2)
    for _ in range(6):
        per_agent = vector.agent_infos(v_infos, 1)
        assert per_agent.keys() == s_infos.keys()
        for agent, info in s_infos.items():
            _check_info(per_agent[agent], 3)
            for key, value in info.items():
                np.testing.assert_array_equal(per_agent[agent][key], value)
        actions = {a: int(rng.integers(5)) for a in single.agents}
        _, _, _, _, s_infos = single.step(actions)
        _, _, _, _, v_infos = vector.step(np.array([[0, 0, 0], list(actions.values())]))
