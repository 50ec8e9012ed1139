"""Communication that buildings block: the comms config, the radio links, a belief per vehicle
updated with the measurements it has, and the observations and infos that follow the links."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import tracking_env
from tracking_env.comms import MEASUREMENT_BYTES, Network, deliver, groups, reach, sends
from tracking_env.config import ConfigError, make_config
from tracking_env.visibility import line_of_sight
from tracking_env.world import Streams

LOS = {"model": "los", "range_m": 120.0}


def _legal(rng: np.random.Generator, observations: dict) -> dict[str, int]:
    return {a: int(rng.choice(np.flatnonzero(o["action_mask"]))) for a, o in observations.items()}


# ---------------------------------------------------------------------- config
@pytest.mark.parametrize(
    ("comms", "message"),
    [
        (
            {"range_m": -1.0},
            r"comms\.range_m=-1\.0 is not allowed: expected a number in \[0\.0, 1000000\.0\]",
        ),
        ({"loss": 1.5}, r"comms\.loss=1\.5 is not allowed: expected a number in \[0\.0, 1\.0\]"),
        ({"loss": -0.1}, r"comms\.loss=-0\.1 is not allowed"),
        (
            {"model": "radio"},
            r"comms\.model='radio' is not allowed: expected one of \['full', 'range', 'los'\]",
        ),
        ({"relay": "yes"}, r"comms\.relay='yes' is not allowed: expected true or false"),
        ({"ugv_antenna_height_m": -2.0}, r"comms\.ugv_antenna_height_m=-2\.0 is not allowed"),
        (
            {"uav_antenna_offset_m": -125.0},
            r"comms\.uav_antenna_offset_m=-125\.0 is not allowed: expected a number > -120\.0",
        ),
        ({"rang_m": 10.0}, r"unknown comms key\(s\) \['rang_m'\]"),
    ],
)
def test_bad_comms_values_fail_at_construction_naming_field_value_and_range(
    comms: dict, message: str
) -> None:
    with pytest.raises(ConfigError, match=message):
        make_config("fig12", comms=comms)


def test_a_uav_antenna_inside_the_buildings_is_refused_under_los() -> None:
    """Buildings 130 m tall, UAVs at 120 m: their antennas would be inside the blocks they fly over."""
    city = {"height_min_m": 130.0, "height_max_m": 130.0}
    with pytest.raises(
        ConfigError, match=r"comms\.uav_antenna_offset_m=0\.0 is not allowed: expected a number > 10"
    ):
        tracking_env.parallel_env(observation="dict", scenario="fig12", city=city, comms={"model": "los"})
    # Raised 11 m above the airframe the antenna clears the roofs; "range" ignores buildings.
    tracking_env.parallel_env(
        observation="dict", scenario="fig12", city=city, comms={"model": "los", "uav_antenna_offset_m": 11.0}
    )
    tracking_env.parallel_env(observation="dict", scenario="fig12", city=city, comms={"model": "range"})


def test_the_default_is_full_communication_and_round_trips() -> None:
    config = make_config("fig12", comms={"model": "los", "loss": 0.25, "relay": False})
    assert make_config("fig12").comms.model == "full" and not make_config("fig12").comms.limited
    assert type(config).from_dict(config.to_dict()) == config


def test_the_comms_stream_is_a_fourth_child_that_leaves_the_others_as_they_were() -> None:
    """The starts, target and sensing streams are those of a three-way spawn, bit for bit."""
    streams = Streams.from_seed(7)
    children = np.random.SeedSequence(7).spawn(3)
    for stream, child in zip((streams.starts, streams.target, streams.sensing), children, strict=True):
        assert stream.random() == np.random.default_rng(child).random()
    assert streams.comms.random() == np.random.default_rng(np.random.SeedSequence(7).spawn(4)[3]).random()


# ---------------------------------------------------------------------- links
def _vehicles(rows: list[list[float]]) -> np.ndarray:
    out = np.zeros((1, len(rows), 6))
    for i, row in enumerate(rows):
        out[0, i, : len(row)] = row
    return out


def test_line_of_sight_links_on_the_streets_of_the_paper_map() -> None:
    """Two UGVs on one street see each other 200 m apart; a UGV on the parallel street behind a
    40 m block is blocked from both and from a UAV over the first street (its radio path dips
    to 21 m over the block's edge)."""
    env = tracking_env.parallel_env(
        observation="dict", scenario="fig12", n_uav=1, n_ugv=3, comms={"model": "los", "range_m": 1000.0}
    )
    vehicles = _vehicles([[0, 0, 120], [0, 100], [0, -100], [37.5, 18.75]])
    links = env.world.links.links(vehicles)[0]
    assert links.astype(int).tolist() == [[0, 1, 1, 0], [1, 0, 1, 0], [1, 1, 0, 0], [0, 0, 0, 0]]
    ranged = tracking_env.parallel_env(
        observation="dict", scenario="fig12", n_uav=1, n_ugv=3, comms={"model": "range", "range_m": 150.0}
    )
    # Range alone, the 3D distances between antennas (UAV at 120 m, UGVs at 1.5 m): UAV to UGVs
    # 1 and 2 155.1 m, to UGV 3 125.7 m; UGV 1 to 2 200 m, to 3 89.5 m; UGV 2 to 3 124.5 m.
    assert ranged.world.links.links(vehicles)[0].astype(int).tolist() == [
        [0, 0, 0, 1],
        [0, 0, 0, 1],
        [0, 0, 0, 1],
        [1, 1, 1, 0],
    ]


@settings(max_examples=30, deadline=None)
@given(
    st.lists(
        st.tuples(st.floats(-150, 150), st.floats(-150, 150), st.floats(1, 140)), min_size=2, max_size=6
    ),
    st.floats(0, 400),
)
def test_links_are_the_range_and_the_cameras_line_of_sight_test(points: list, range_m: float) -> None:
    """Against a brute force: the 3D distance below the range, and visibility.line_of_sight of one
    antenna to the other (UAV rows at altitude ``z``, antennas 0 m above them)."""
    n = len(points)
    env = _LOS_ENVS.setdefault(
        n,
        tracking_env.parallel_env(
            observation="dict", scenario="fig12", n_uav=n, n_ugv=0, comms={"model": "los"}
        ),
    )
    world = env.world
    world.links.range_m = range_m
    vehicles = _vehicles([[n_, e, z] for n_, e, z in points])
    links = world.links.links(vehicles)[0]
    for i in range(n):
        assert not links[i, i]
        for j in range(n):
            if i == j:
                continue
            a, b = np.array(points[i]), np.array(points[j])
            expected = np.linalg.norm(a - b) < range_m and bool(line_of_sight(world.city, a, b[None])[0])
            assert links[i, j] == expected


_LOS_ENVS: dict[int, tracking_env.UrbanTrackingEnv] = {}


def test_loss_draws_one_uniform_per_ordered_pair_from_the_comms_stream() -> None:
    links = np.ones((2, 3, 3), dtype=bool)
    links[:, np.arange(3), np.arange(3)] = False
    rng = [np.random.default_rng(1), np.random.default_rng(2)]
    dropped = deliver(links, 0.4, rng)
    draws = [np.random.default_rng(s).random((3, 3)) for s in (1, 2)]
    assert np.array_equal(dropped, links & (np.stack(draws) >= 0.4))
    assert np.array_equal(deliver(links, 0.0, rng), links)
    assert not deliver(links, 1.0, rng).any()


def _closure_by_search(delivered: np.ndarray) -> np.ndarray:
    """[receiver, sender]: a depth-first search from each sender along its out-directions."""
    n = delivered.shape[0]
    out = np.zeros((n, n), dtype=bool)
    for sender in range(n):
        stack, seen = [sender], {sender}
        while stack:
            node = stack.pop()
            for receiver in range(n):
                if delivered[receiver, node] and receiver not in seen:
                    seen.add(receiver)
                    stack.append(receiver)
        out[list(seen), sender] = True
    return out


@settings(max_examples=60, deadline=None)
@given(st.integers(1, 7).flatmap(lambda n: st.lists(st.booleans(), min_size=n * n, max_size=n * n)))
def test_relay_reaches_every_vehicle_joined_by_working_directions(bits: list[bool]) -> None:
    n = math.isqrt(len(bits))
    delivered = np.array(bits, dtype=bool).reshape(1, n, n)
    delivered[0, np.arange(n), np.arange(n)] = False
    assert np.array_equal(reach(delivered, True)[0], _closure_by_search(delivered[0]))
    direct = reach(delivered, False)[0]
    assert np.array_equal(direct, delivered[0] | np.eye(n, dtype=bool))
    # Each relayed message takes at most one send per vehicle it reaches, and one without relay.
    counts = sends(delivered, True)[0]
    assert (counts >= 1).all() and (counts <= _closure_by_search(delivered[0]).sum(axis=0)).all()
    assert (sends(delivered, False)[0] == 1).all()


def test_sends_and_groups_of_a_chain() -> None:
    """0 - 1 - 2 in a line, 3 alone: 0's message takes its own send and 1's forward; 1's a single
    send; 2's as 0's. Groups are labelled by their smallest member."""
    links = np.zeros((1, 4, 4), dtype=bool)
    for a, b in ((0, 1), (1, 2)):
        links[0, a, b] = links[0, b, a] = True
    assert sends(links, True)[0].tolist() == [2, 1, 2, 1]
    assert groups(links)[0].tolist() == [0, 0, 0, 3]
    heard = reach(links, True)[0]
    assert heard[2, 0] and heard[0, 2] and heard[3].tolist() == [False, False, False, True]
    network = Network(heard, links[0], relay=True)
    assert network.sends_per_message.tolist() == [2, 1, 2, 1]


# ---------------------------------------------------------------------- beliefs
def test_with_every_link_up_each_vehicle_believes_what_the_team_does_bit_for_bit() -> None:
    """Range beyond the map and no loss: every vehicle has every measurement, so each of the N
    beliefs is the full model's shared belief, and rewards and observations are the same."""
    kwargs = {"scenario": "fig12", "n_uav": 2, "n_ugv": 2}
    full = tracking_env.parallel_env(observation="dict", **kwargs)
    linked = tracking_env.parallel_env(observation="dict", **kwargs, comms={"model": "range", "range_m": 1e6})
    detections = 0
    obs_full, _ = full.reset(seed=3)
    obs_linked, _ = linked.reset(seed=3)
    rng = np.random.default_rng(3)
    for _ in range(90):
        actions = _legal(rng, obs_full)
        obs_full, r_full, _, _, _ = full.step(actions)
        obs_linked, r_linked, _, _, info = linked.step(actions)
        shared, own = full.world_state.belief, linked.world_state.belief
        assert own.shape == (4, *shared.shape)
        assert all(np.array_equal(own[i], shared) for i in range(4))
        assert r_full == r_linked
        for agent in obs_full:
            for key in obs_full[agent]:
                assert np.array_equal(obs_full[agent][key], obs_linked[agent][key])
        assert info["uav_0"]["heard"].all()
        detections += int(full.last_events.detected.any())
    assert detections > 0, "seed 3 of fig12 2+2 detects the target within 180 s"


def _reference_posterior(env, previous: np.ndarray | None, receiver: int) -> np.ndarray:
    """Vehicle ``receiver``'s posterior recomputed from the step's events with the sensor model's
    own maps: the product of 1 - P_D (a miss) or P_D P(ẑ|x) (a hit) over the vehicles it heard,
    through BeliefFilter.predict_update (or update, at reset)."""
    world, events, state = env.world, env.last_events, env.world_state
    likelihood = np.ones(world.city.grid.shape)
    for j, (kind, report) in enumerate(zip(world.kinds, events.reports, strict=True)):
        if not events.heard[receiver, j]:
            continue
        north, east = state.vehicles[j][:2]
        if report is None:
            likelihood *= 1.0 - world.sensors.pd_map(kind, north, east)
        else:
            pd = world.sensors.pd_window(kind, north, east)
            likelihood *= world.sensors.hit_likelihood(kind, pd, report)
    if previous is None:
        return world.belief.update(world.belief.prior(), likelihood)[0]
    return world.belief.predict_update(previous, likelihood)[0]


@pytest.mark.parametrize(
    "comms",
    [
        {"model": "range", "range_m": 0.0},
        {"model": "los", "range_m": 150.0, "loss": 0.3},
        {"model": "los", "range_m": 150.0, "relay": False},
    ],
    ids=["no-links", "los-loss", "los-no-relay"],
)
def test_each_vehicle_updates_with_its_own_and_the_received_measurements(comms: dict) -> None:
    env = tracking_env.parallel_env(observation="dict", scenario="fig12", n_uav=2, n_ugv=2, comms=comms)
    observations, _ = env.reset(seed=5)
    rng = np.random.default_rng(5)
    previous = [None] * 4
    partial = hits = 0
    for _ in range(60):
        beliefs = env.world_state.belief
        for i in range(4):
            expected = _reference_posterior(env, previous[i], i)
            np.testing.assert_allclose(beliefs[i], expected, rtol=1e-9, atol=1e-15)
        partial += int(not env.last_events.heard.all())
        hits += int(env.last_events.detected.any())
        previous = [b.copy() for b in beliefs]
        observations, *_ = env.step(_legal(rng, observations))
    assert partial > 0
    if comms["range_m"] == 0.0:
        assert not env.last_events.links.any() and np.array_equal(
            env.last_events.heard, np.eye(4, dtype=bool)
        )


@pytest.mark.parametrize("seed", [0, 1])
def test_every_vehicle_belief_is_a_distribution_that_never_rules_out_the_truth(seed: int) -> None:
    """The filter's consistency, per vehicle: over whole short episodes under building-blocked
    links with losses, each belief sums to 1, has no negative entry, keeps mass on the true
    target's cell, and never falls back."""
    env = tracking_env.parallel_env(
        observation="dict",
        scenario="fig12",
        n_uav=2,
        n_ugv=2,
        max_cycles=150,
        comms={"model": "los", "range_m": 100.0, "loss": 0.2},
    )
    observations, infos = env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    while True:
        state = env.world_state
        row, col = env.world.target_cell(state.target)
        marginals = env.world.belief.marginal(state.belief)
        for i in range(4):
            assert abs(float(state.belief[i].sum()) - 1.0) < 1e-9
            assert (state.belief[i] >= 0.0).all()
            assert marginals[i, row, col] > 0.0, (seed, state.step, i)
        assert not infos["uav_0"]["belief_recovered"]
        if not env.agents:
            break
        observations, _, _, _, infos = env.step(_legal(rng, observations))


def test_loss_changes_the_beliefs_but_not_the_detections_under_the_same_actions() -> None:
    """The comms stream is the losses' own: the detections (the sensing stream) are the same."""
    kwargs = {"scenario": "fig12", "n_uav": 2, "n_ugv": 2}
    clear = tracking_env.parallel_env(observation="dict", **kwargs, comms={"model": "range", "range_m": 1e6})
    lossy = tracking_env.parallel_env(
        observation="dict", **kwargs, comms={"model": "range", "range_m": 1e6, "loss": 0.5}
    )
    obs, _ = clear.reset(seed=3)
    lossy.reset(seed=3)
    rng = np.random.default_rng(3)
    differ = False
    for _ in range(60):
        actions = _legal(rng, obs)
        obs, *_ = clear.step(actions)
        lossy.step(actions)
        assert clear.last_events.reports == lossy.last_events.reports
        differ |= not np.array_equal(clear.world_state.belief, lossy.world_state.belief)
    assert differ


# ---------------------------------------------------------------------- infos, observations, state
COMMS_INFO_KEYS = {
    "links": (np.bool_, (4, 4)),
    "heard": (np.bool_, (4, 4)),
    "heard_age_s": (np.float64, (4, 4)),
    "groups": (np.int64, (4,)),
}


def test_infos_carry_the_link_graph_ages_and_message_counts() -> None:
    env = tracking_env.parallel_env(
        observation="dict", scenario="fig12", n_uav=2, n_ugv=2, comms={**LOS, "loss": 0.3}
    )
    observations, infos = env.reset(seed=2)
    rng = np.random.default_rng(2)
    last_heard = np.full((4, 4), -1)
    for step in range(40):
        events = env.last_events
        last_heard = np.where(events.heard, step, last_heard)
        for info in infos.values():
            for key, (dtype, shape) in COMMS_INFO_KEYS.items():
                assert info[key].dtype == dtype and info[key].shape == shape, key
            assert type(info["messages"]) is int and type(info["message_bytes"]) is int
            assert np.array_equal(info["links"], events.links) and np.array_equal(info["heard"], events.heard)
            expected_age = np.where(last_heard < 0, np.inf, 2.0 * (step - last_heard))
            assert np.array_equal(info["heard_age_s"], expected_age)
            assert info["messages"] == int(sends(events.links[None], True)[0].sum())
            assert info["message_bytes"] == MEASUREMENT_BYTES * info["messages"]
            assert np.array_equal(info["groups"], groups(events.links[None])[0])
        observations, _, _, _, infos = env.step(_legal(rng, observations))
    # Each agent's arrays are its own.
    infos["uav_0"]["heard"][:] = False
    assert infos["uav_1"]["heard"].any()


def test_observations_show_what_each_agent_knows() -> None:
    """Belief channels are the agent's own marginal; teammates at their last heard cell with 1 /
    (1 + age in steps); team P_D from the teammates heard this step; team_detected from the
    measurements it has."""
    env = tracking_env.parallel_env(observation="dict", scenario="fig12", n_uav=2, n_ugv=2, comms=LOS)
    observations, infos = env.reset(seed=4)
    rng = np.random.default_rng(4)
    grid = env.world.city.grid
    stale = 0
    for _ in range(50):
        observations, _, _, _, infos = env.step(_legal(rng, observations))
        state, events = env.world_state, env.last_events
        marginals = env.world.belief.marginal(state.belief)
        pd_maps = events.pd_maps
        for i, agent in enumerate(env.possible_agents):
            obs = observations[agent]
            assert np.array_equal(obs["map"][0], np.minimum(marginals[i], 1.0).astype(np.float32))
            expected = {4: np.zeros(grid.shape), 5: np.zeros(grid.shape)}
            team_miss = np.ones(grid.shape)
            for j, kind in enumerate(env.world.kinds):
                if j == i:
                    continue
                age = infos[agent]["heard_age_s"][i, j]
                if events.heard[i, j]:
                    team_miss *= 1.0 - pd_maps[j]
                if np.isfinite(age):
                    r, c = (int(v) for v in grid.cell_of(*state.heard_position[i, j]))
                    channel = 4 if kind == "uav" else 5
                    expected[channel][r, c] = max(expected[channel][r, c], 1.0 / (1.0 + age / 2.0))
                    stale += int(age > 0)
            for channel, plane in expected.items():
                np.testing.assert_allclose(obs["map"][channel], plane, rtol=1e-6)
            np.testing.assert_allclose(obs["map"][7], 1.0 - team_miss, atol=1e-6)
            team = bool((events.detected & events.heard[i]).any())
            assert obs["vector"][9] == float(team)
            assert env.observation_space(agent).contains(obs)
    assert stale > 0, "some teammate was last heard a while ago"


def test_state_holds_the_mean_of_the_vehicles_beliefs() -> None:
    env = tracking_env.parallel_env(
        observation="dict", scenario="fig12", n_uav=1, n_ugv=1, comms={"model": "range", "range_m": 0.0}
    )
    env.reset(seed=0)
    env.step({"uav_0": 2, "ugv_0": 0})
    state = env.state()
    marginals = env.world.belief.marginal(env.world_state.belief)
    np.testing.assert_allclose(
        state[-env.world.city.grid.n_cells :], marginals.mean(axis=0).ravel(), rtol=1e-6
    )


def test_the_team_view_is_refused_and_each_vehicle_knows_only_itself() -> None:
    env = tracking_env.parallel_env(observation="dict", scenario="fig12", n_uav=1, n_ugv=1, comms=LOS)
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"comms\.model='los': each vehicle keeps its own belief"):
        env.team_knowledge()
    own = env.vehicle_knowledge("ugv_0")
    assert (own.agent, own.index, own.kind) == ("ugv_0", 1, "ugv")
    assert np.array_equal(own.belief, env.world_state.belief[1])
    assert not np.shares_memory(own.belief, env.world_state.belief)
    assert not np.shares_memory(own.vehicle, env.world.pack(env.world_state).vehicles)
    with pytest.raises(ValueError, match="unknown agent 'ugv_7'"):
        env.vehicle_knowledge("ugv_7")


def test_vector_infos_per_agent_are_the_parallel_envs_under_limited_links() -> None:
    kwargs = {"scenario": "fig12", "n_uav": 2, "n_ugv": 1, "comms": {**LOS, "loss": 0.2}}
    vector = tracking_env.vector_env(num_envs=2, **kwargs)
    single = tracking_env.parallel_env(observation="dict", **kwargs)
    _, v_infos = vector.reset(seed=3)
    _, s_infos = single.reset(seed=4)
    rng = np.random.default_rng(2)
    for _ in range(8):
        per_agent = vector.agent_infos(v_infos, 1)
        assert per_agent.keys() == s_infos.keys()
        for agent, info in s_infos.items():
            assert per_agent[agent].keys() == info.keys()
            for key, value in info.items():
                assert type(per_agent[agent][key]) is type(value), key
                np.testing.assert_array_equal(per_agent[agent][key], value)
        actions = {a: int(rng.integers(5)) for a in single.agents}
        _, _, _, _, s_infos = single.step(actions)
        _, _, _, _, v_infos = vector.step(np.array([[0, 0, 0], list(actions.values())]))


@pytest.mark.parametrize(("range_m", "drawn"), [(150.0, True), (0.0, False)])
def test_rendering_draws_the_live_links(range_m: float, drawn: bool) -> None:
    """Two UGVs 100 m apart on one street: a link line half way between them when they hear each
    other, none when they do not."""
    from tracking_env.render import LINK_COLOUR, Renderer

    env = tracking_env.parallel_env(
        observation="dict",
        scenario="fig12",
        n_uav=0,
        n_ugv=2,
        render_mode="rgb_array",
        comms={"model": "los", "range_m": range_m},
    )
    env.reset(seed=0, options={"starts": {"ugv_0": (0.0, -50.0), "ugv_1": (0.0, 50.0)}})
    frame = env.render()
    x, y = Renderer(env.world, "rgb_array").to_pixels(np.array([[0.0, -25.0]]))[0]
    patch = frame[round(y) - 2 : round(y) + 3, round(x) - 2 : round(x) + 3].reshape(-1, 3)
    assert (patch == LINK_COLOUR).all(axis=1).any() == drawn


def test_pettingzoo_checkers_pass_under_limited_links() -> None:
    import functools

    from pettingzoo.test import api_test, parallel_api_test, seed_test

    comms = {"model": "los", "range_m": 150.0, "loss": 0.3}
    parallel_api_test(
        tracking_env.parallel_env(observation="dict", scenario="fig12", n_uav=2, n_ugv=1, comms=comms),
        num_cycles=20,
    )
    api_test(tracking_env.env(scenario="fig12", n_uav=1, n_ugv=1, comms=comms), num_cycles=20)
    seed_test(functools.partial(tracking_env.env, max_cycles=10, n_uav=2, comms=comms), num_cycles=10)
