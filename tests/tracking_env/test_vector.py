"""The vector face: world b of ``vector_env`` is, bit for bit, ``parallel_env`` seeded s + b."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

import tracking_env
from tracking_env.vector import VectorTrackingEnv

CASES = [
    pytest.param({}, 3, id="fig6-1+1-B3"),
    pytest.param({"scenario": "fig9"}, 1, id="fig9-B1"),
    pytest.param({"scenario": "fig12", "n_uav": 2, "n_ugv": 2}, 3, id="fig12-2+2-B3"),
    pytest.param(
        {"scenario": "fig12", "n_uav": 0, "n_ugv": 2, "target": {"motion": "evasive"}}, 3, id="evasive-0+2"
    ),
    pytest.param({"scenario": "fig9", "n_uav": 2, "n_ugv": 0}, 8, id="fig9-2+0-B8"),
    pytest.param({"scenario": "fig12", "belief": {"precision": "float32"}}, 8, id="fig12-float32-B8"),
    pytest.param(
        {
            "scenario": "fig12",
            "ugv": {"connectivity": 8},
            "capture_radius_m": 40.0,
            "reward": "detection",
            "n_ugv": 2,
        },
        3,
        id="fig12-9-actions-capture-detection-reward",
    ),
    pytest.param(
        {
            "scenario": "fig12",
            "n_uav": 2,
            "n_ugv": 2,
            "comms": {"model": "los", "range_m": 120.0, "loss": 0.3},
        },
        3,
        id="fig12-2+2-los-loss",
    ),
]


def _actions(rng: np.random.Generator, masks: np.ndarray, n_actions: np.ndarray) -> np.ndarray:
    """(B, N) actions: mostly legal, sometimes any action in range (a masked UGV move)."""
    out = np.empty(masks.shape[:2], dtype=np.int64)
    for b in range(masks.shape[0]):
        for i in range(masks.shape[1]):
            if rng.random() < 0.8:
                out[b, i] = rng.choice(np.flatnonzero(masks[b, i]))
            else:
                out[b, i] = rng.integers(n_actions[i])
    return out


def _assert_world(vector: tuple, single: tuple, b: int, agents: list[str]) -> None:
    """Observations, rewards, flags and infos of world b equal the single env's, bit for bit."""
    v_obs, v_rew, v_term, v_trunc, v_info = vector
    s_obs, s_rew, s_term, s_trunc, s_info = single
    for i, agent in enumerate(agents):
        assert np.array_equal(v_obs["map"][b, i], s_obs[agent]["map"])
        assert np.array_equal(v_obs["vector"][b, i], s_obs[agent]["vector"])
        mask = s_obs[agent]["action_mask"]
        assert np.array_equal(v_obs["action_mask"][b, i, : mask.size], mask)
        assert v_rew[b, i] == np.float32(s_rew[agent])
        assert v_term[b, i] == s_term[agent]
        assert v_trunc[b, i] == s_trunc[agent]
        info = s_info[agent]
        assert v_info["blocked"][b, i] == info["blocked"]
        assert np.array_equal(v_info["action_mask"][b, i, : mask.size], info["action_mask"])
        for key in ("observed_by", "detected", "p_detect", "expected_pd"):
            assert np.array_equal(v_info[key][b], info[key])
    info = s_info[agents[0]]
    assert v_info["time_s"][b] == info["time_s"]
    assert np.array_equal(v_info["target_position"][b], info["target_position"])
    assert v_info["observed"][b] == info["observed"]
    assert v_info["joint_pd"][b] == info["joint_pd"]
    assert v_info["belief_recovered"][b] == info["belief_recovered"]
    first = v_info["first_detection_s"][b]
    assert first == info["first_detection_s"]  # inf == inf before the first detection
    if "links" in info:  # a limited comms.model: the link graph and the message counts
        for key in ("links", "heard", "heard_age_s", "groups", "messages", "message_bytes"):
            assert np.array_equal(v_info[key][b], info[key]), key


def _reset_view(obs: dict, infos: dict) -> tuple:
    """A reset's (observations, infos) as a step's 5-tuple of rewards 0 and no flags."""
    zero = dict.fromkeys(obs, 0.0)
    false = dict.fromkeys(obs, False)
    return obs, zero, false, false, infos


def _step_both(venv: VectorTrackingEnv, singles: list, rng: np.random.Generator, masks: np.ndarray) -> dict:
    """Step the vector env and every single env (an ended one resets) with the same random
    actions, compare each world, and return the vector env's observations."""
    agents = venv.possible_agents
    actions = _actions(rng, masks, venv._n_actions)
    vector = venv.step(actions)
    for b, env in enumerate(singles):
        if env.agents:
            single = env.step({agent: int(actions[b, i]) for i, agent in enumerate(agents)})
        else:
            single = _reset_view(*env.reset())
        _assert_world(vector, single, b, agents)
    return vector[0]


@pytest.mark.parametrize(("kwargs", "num_envs"), CASES)
def test_each_world_is_the_single_env_seeded_s_plus_b(kwargs: dict[str, Any], num_envs: int) -> None:
    cycles = 6
    seed = 11
    venv = tracking_env.vector_env(num_envs=num_envs, max_cycles=cycles, **kwargs)
    singles = [
        tracking_env.parallel_env(observation="dict", max_cycles=cycles, **kwargs) for _ in range(num_envs)
    ]
    agents = venv.possible_agents
    v_obs, v_info = venv.reset(seed=seed)
    vector = (
        v_obs,
        np.zeros((num_envs, len(agents)), np.float32),
        *[np.zeros((num_envs, len(agents)), bool)] * 2,
        v_info,
    )
    for b, env in enumerate(singles):
        _assert_world(vector, _reset_view(*env.reset(seed=seed + b)), b, agents)
    rng = np.random.default_rng(0)
    # Two whole episodes and the start of a third: two autoresets.
    for _ in range(2 * (cycles + 1) + 2):
        v_obs = _step_both(venv, singles, rng, v_obs["action_mask"])


def test_batch_of_one_and_of_eight_agree() -> None:
    """World 0 of a batch of 8 seeded 5 is the batch of 1 seeded 5, world 3 the batch of 1 seeded 8."""
    big = tracking_env.vector_env(num_envs=8, scenario="fig9", max_cycles=4)
    small = {s: tracking_env.vector_env(num_envs=1, scenario="fig9", max_cycles=4) for s in (5, 8)}
    obs = big.reset(seed=5)[0]
    small_obs = {s: env.reset(seed=s)[0] for s, env in small.items()}
    rng = np.random.default_rng(1)
    for _ in range(7):
        actions = rng.integers(0, 5, size=(8, 2))
        obs = big.step(actions)[0]
        small_obs = {s: env.step(actions[[s - 5]])[0] for s, env in small.items()}
        for s, b in ((5, 0), (8, 3)):
            for key in obs:
                assert np.array_equal(obs[key][b], small_obs[s][key][0])


def test_autoreset_is_next_step() -> None:
    venv = tracking_env.vector_env(num_envs=2, max_cycles=2)
    venv.reset(seed=0)
    actions = np.zeros((2, 2), dtype=np.int64)
    _, _, _, trunc, info = venv.step(actions)
    assert not trunc.any() and info["time_s"].tolist() == [2.0, 2.0]
    _, rewards, term, trunc, info = venv.step(actions)
    assert trunc.all() and not term.any() and info["time_s"].tolist() == [4.0, 4.0]
    # The next step resets: first observation of the new episode, reward 0, no flags.
    obs, rewards, term, trunc, info = venv.step(np.full((2, 2), 4))
    assert info["time_s"].tolist() == [0.0, 0.0]
    assert not rewards.any() and not term.any() and not trunc.any()
    assert np.all(obs["vector"][:, :, 8] == 0.0)  # elapsed fraction of the episode
    obs, rewards, term, trunc, info = venv.step(actions)
    assert info["time_s"].tolist() == [2.0, 2.0] and not trunc.any()


def test_infos_are_arrays_of_every_key() -> None:
    venv = tracking_env.vector_env(num_envs=3, scenario="fig12", n_uav=1, n_ugv=2)
    obs, info = venv.reset(seed=1)
    assert obs["map"].shape == (3, 3, 8, 49, 49) and obs["map"].dtype == np.float32
    assert obs["vector"].shape == (3, 3, 11) and obs["vector"].dtype == np.float32
    assert obs["action_mask"].shape == (3, 3, 5) and obs["action_mask"].dtype == np.int8
    assert venv.observation_space.contains(obs)
    assert info["target_position"].shape == (3, 2)
    assert info["detected"].shape == (3, 3) and info["joint_pd"].shape == (3,)
    assert np.isinf(info["first_detection_s"]).all() or info["detected"].any()
    _, rewards, term, trunc, info = venv.step(np.zeros((3, 3), dtype=np.int64))
    assert rewards.shape == (3, 3) and rewards.dtype == np.float32
    assert term.dtype == bool and trunc.shape == (3, 3)


def test_copy_false_reuses_the_observation_buffers() -> None:
    venv = tracking_env.vector_env(num_envs=2, copy=False)
    first = venv.reset(seed=0)[0]["map"]
    second = venv.step(np.zeros((2, 2), dtype=np.int64))[0]["map"]
    assert second is first
    copied = tracking_env.vector_env(num_envs=2)
    a = copied.reset(seed=0)[0]["map"]
    assert copied.step(np.zeros((2, 2), dtype=np.int64))[0]["map"] is not a


@pytest.mark.parametrize(("n_uav", "n_ugv"), [(1, 1), (2, 2), (1, 0)])
def test_maps_updated_in_place_are_bit_for_bit_a_full_write(n_uav: int, n_ugv: int) -> None:
    # copy=False updates only what changed in its buffer (belief channels, the cells and windows
    # the vehicles left and reached); over episodes that end and restart (max_cycles=12) and
    # vehicles that leave the grid, it must equal writing every channel afresh.
    kwargs = {"scenario": "fig9", "n_uav": n_uav, "n_ugv": n_ugv, "max_cycles": 12}
    in_place = tracking_env.vector_env(num_envs=3, copy=False, **kwargs)
    fresh = tracking_env.vector_env(num_envs=3, **kwargs)
    obs, _ = in_place.reset(seed=5)
    reference, _ = fresh.reset(seed=5)
    np.testing.assert_array_equal(obs["map"], reference["map"])
    rng = np.random.default_rng(0)
    moved = 0
    for _ in range(40):
        mask = reference["action_mask"]
        actions = np.argmax(rng.random(mask.shape) * mask, axis=-1)
        obs = in_place.step(actions)[0]
        reference = fresh.step(actions)[0]
        np.testing.assert_array_equal(obs["map"], reference["map"])
        moved += int(reference["map"][:, :, 3].any(axis=(2, 3)).sum())
    assert moved > 0


@pytest.mark.parametrize(
    ("actions", "message"),
    [
        (np.zeros((2, 2), dtype=np.int64), r"shape \(3, 2\)"),
        (np.zeros((3, 2)), r"integer array"),
        (
            np.array([[0, 0], [0, 0], [0, 5]]),
            r"world 2: action for 'ugv_0' must be an integer in \[0, 4\], got 5",
        ),
        (np.array([[0, 0], [-1, 0], [0, 0]]), r"world 1: action for 'uav_0'"),
    ],
)
def test_bad_actions_raise_and_change_nothing(actions: np.ndarray, message: str) -> None:
    venv = tracking_env.vector_env(num_envs=3)
    reference = tracking_env.vector_env(num_envs=3)
    venv.reset(seed=2)
    reference.reset(seed=2)
    before = venv.batch
    with pytest.raises(ValueError, match=message):
        venv.step(actions)
    assert venv.batch is before
    good = np.ones((3, 2), dtype=np.int64)
    assert np.array_equal(venv.step(good)[0]["map"], reference.step(good)[0]["map"])


def test_masked_ugv_move_keeps_the_vehicle_in_place() -> None:
    venv = tracking_env.vector_env(num_envs=2, n_uav=0, ugv={"motion": "free"})
    # On the east-west street at north 0, between blocks: north and south are walls.
    obs, _ = venv.reset(seed=0, options={"starts": {"ugv_0": (0.0, 18.75)}})
    assert obs["action_mask"][:, 0].tolist() == [[1, 0, 1, 0, 1]] * 2
    _, _, _, _, info = venv.step(np.array([[1], [2]]))
    assert info["blocked"][:, 0].tolist() == [True, False]
    np.testing.assert_allclose(venv.batch.vehicles[:, 0, :2], [(0.0, 18.75), (0.0, 26.75)])


def test_masked_road_ugv_move_keeps_the_vehicle_in_place() -> None:
    venv = tracking_env.vector_env(num_envs=2, n_uav=0)
    # The road cell (5, 20) is on the north edge of the east-west street at north 0: the cell
    # north of it, (10, 20), is in the block from 6.25 to 31.25 m; east, south and west are road.
    obs, _ = venv.reset(seed=0, options={"starts": {"ugv_0": (5.0, 20.0)}})
    assert obs["action_mask"][:, 0].tolist() == [[1, 0, 1, 1, 1]] * 2
    _, _, _, _, info = venv.step(np.array([[1], [2]]))
    assert info["blocked"][:, 0].tolist() == [True, False]
    np.testing.assert_allclose(venv.batch.vehicles[:, 0, :2], [(5.0, 20.0), (5.0, 25.0)])


@pytest.mark.parametrize("num_envs", [0, -1, 2.0, True])
def test_bad_num_envs_fail_at_construction(num_envs: Any) -> None:
    with pytest.raises(ValueError, match="num_envs"):
        tracking_env.vector_env(num_envs=num_envs)


def test_absurd_num_envs_names_the_memory_it_needs() -> None:
    with pytest.raises(ValueError, match=r"num_envs=10000000 would need about \d+\.\d GiB"):
        VectorTrackingEnv(num_envs=10_000_000)


def test_bad_seed_is_refused() -> None:
    venv = tracking_env.vector_env(num_envs=2)
    with pytest.raises(ValueError, match="seed"):
        venv.reset(seed=-1)
    with pytest.raises(RuntimeError, match="reset"):
        venv.step(np.zeros((2, 2), dtype=np.int64))


@pytest.mark.parametrize(
    "worlds",
    [
        pytest.param([1, 2], id="indices"),
        pytest.param(np.array([2, 1], dtype=np.int32), id="int32-array"),
        pytest.param([np.int64(1), 2, 2], id="numpy-ints-repeated"),
        pytest.param(np.array([False, True, True, False]), id="mask-array"),
        pytest.param([False, True, True, False], id="mask-list"),
    ],
)
def test_reset_worlds_starts_each_named_world_on_its_next_seeded_episode(worlds: Any) -> None:
    """Worlds 1 and 2 (named by indices or a mask) start their second episode at once, bit for
    bit the parallel env's reset() after reset(seed=s + b); worlds 0 and 3 go on untouched, and
    a second reset_worlds gives the third episode, not the second again."""
    # fig12: random starts of the vehicles and the target, so every episode's start differs.
    cycles, seed = 5, 30
    venv = tracking_env.vector_env(num_envs=4, scenario="fig12", max_cycles=cycles)
    singles = [
        tracking_env.parallel_env(scenario="fig12", max_cycles=cycles, observation="dict") for _ in range(4)
    ]
    agents = venv.possible_agents
    obs, _ = venv.reset(seed=seed)
    for b, env in enumerate(singles):
        env.reset(seed=seed + b)
    rng = np.random.default_rng(4)
    for _ in range(2):
        obs = _step_both(venv, singles, rng, obs["action_mask"])
    for kept_s in (4.0, 8.0):
        obs, infos = venv.reset_worlds(worlds)
        reset = {1: singles[1].reset(), 2: singles[2].reset()}
        assert infos["time_s"].tolist() == [kept_s, 0.0, 0.0, kept_s]
        for b, single in reset.items():
            _assert_world((obs, *[np.zeros((4, 2))] * 3, infos), _reset_view(*single), b, agents)
        for _ in range(2):
            obs = _step_both(venv, singles, rng, obs["action_mask"])


def test_reset_worlds_clears_the_ended_mark_so_the_next_step_is_no_autoreset() -> None:
    venv = tracking_env.vector_env(num_envs=2, max_cycles=2)
    venv.reset(seed=0)
    actions = np.zeros((2, 2), dtype=np.int64)
    venv.step(actions)
    _, _, _, trunc, _ = venv.step(actions)
    assert trunc.all()  # both worlds ended: the next step would reset them
    _, infos = venv.reset_worlds([0])
    assert infos["time_s"].tolist() == [0.0, 4.0]
    # World 0 was reset by reset_worlds: this step plays it (2 s); world 1 autoresets (0 s).
    _, _, _, trunc, infos = venv.step(actions)
    assert infos["time_s"].tolist() == [2.0, 0.0] and not trunc.any()


@pytest.mark.parametrize(
    ("worlds", "message"),
    [
        ([1.5], r"\[1\.5\].*integer indices"),
        ([1.9], r"\[1\.9\]"),
        (np.array([2.7]), r"array\(\[2\.7\]\)"),
        (["0"], r"\['0'\]"),
        ([True], r"\[True\] is a boolean mask of length 1.*mask of length 4"),
        (np.array([True, False]), r"mask of length 2: .*mask of length 4"),
        ([True, 1], r"\[True, 1\]"),
        (np.array([[1, 2]]), r"one-dimensional"),
        (1, r"worlds=1 is not allowed: expected integer indices"),
        ("01", r"'01'"),
        (None, r"None"),
        ({1: True}, r"\{1: True\}"),
    ],
)
def test_reset_worlds_refuses_anything_but_indices_or_a_mask_and_changes_nothing(
    worlds: Any, message: str
) -> None:
    venv = tracking_env.vector_env(num_envs=4)
    venv.reset(seed=3)
    before, streams = venv.batch, list(venv._streams)
    with pytest.raises(ValueError, match=message):
        venv.reset_worlds(worlds)
    assert venv.batch is before and venv._streams == streams


@pytest.mark.parametrize(("worlds", "bad"), [([2**70], 2**70), ([0, 4], 4), (np.array([-1]), -1)])
def test_reset_worlds_refuses_an_index_out_of_range_naming_it(worlds: Any, bad: int) -> None:
    venv = tracking_env.vector_env(num_envs=4)
    venv.reset(seed=3)
    before = venv.batch
    with pytest.raises(IndexError, match=rf"world index {bad} is out of range: there are 4 worlds \[0, 3\]"):
        venv.reset_worlds(worlds)
    assert venv.batch is before


@pytest.mark.parametrize(
    "nothing", [[], np.array([], dtype=np.int64), np.zeros(2, dtype=bool)], ids=["list", "array", "mask"]
)
def test_reset_worlds_of_nothing_resets_nothing(nothing: Any) -> None:
    venv = tracking_env.vector_env(num_envs=2)
    venv.reset(seed=3)
    venv.step(np.zeros((2, 2), dtype=np.int64))
    _, infos = venv.reset_worlds(nothing)
    assert infos["time_s"].tolist() == [2.0, 2.0]
    assert venv.step(np.zeros((2, 2), dtype=np.int64))[4]["time_s"].tolist() == [4.0, 4.0]
