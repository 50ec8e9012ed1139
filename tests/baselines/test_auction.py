"""The auction over the links that exist: Algorithm 1 as bids and plans between vehicles that each
know only themselves, its two ends (no link: the independent planner; every link: the paper's
auction), and the messages it counts."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import tracking_env
from baselines.auction import Bidder, run_auction
from baselines.planning import TieBreak
from baselines.policies import AuctionPlanner, CentralizedPlanner, IndependentPlanner
from tracking_env.comms import BID_BYTES, Bid, Network, Plan, plan_bytes
from tracking_env.env import UrbanTrackingEnv
from tracking_env.world import VehicleKnowledge

TEAM = {"scenario": "fig12", "n_uav": 2, "n_ugv": 2}


def _run(env: UrbanTrackingEnv, planners: list, seed: int, steps: int):
    """Step ``env`` with the first planner's actions; yield after each decision of every planner."""
    observations, _ = env.reset(seed=seed)
    for planner in planners:
        planner.reset(seed)
    for _ in range(steps):
        decisions = [planner.plan(observations) for planner in planners]
        yield decisions
        observations, *_ = env.step({agent: plan[0] for agent, plan in decisions[0].items()})


def test_with_no_link_the_auction_is_the_independent_planner_on_each_vehicles_belief() -> None:
    """range_m = 0: nobody hears anybody, so each vehicle wins the first round alone with the best
    path of its own tree against its own predicted belief."""
    env = tracking_env.parallel_env(**TEAM, comms={"model": "range", "range_m": 0.0})
    auction, independent = AuctionPlanner(env), IndependentPlanner(env)
    beliefs_differ = False
    for auction_plan, independent_plan in _run(env, [auction, independent], seed=2, steps=60):
        assert auction_plan == independent_plan
        assert [r.winner for r in auction.rounds] == list(env.possible_agents)
        for agent in env.possible_agents:
            own = env.vehicle_knowledge(agent)
            model = auction.model
            best = model.best_path(own.kind, model.tree(own.kind, own.vehicle), model.predicted_beliefs(own))
            assert auction_plan[agent] == best.sequence
        beliefs = env.world_state.belief
        beliefs_differ |= not all(np.array_equal(beliefs[0], b) for b in beliefs[1:])
    assert beliefs_differ, "the vehicles' beliefs part once one of them has a measurement the others lack"


def test_with_every_link_up_the_auction_is_the_papers_bit_for_bit() -> None:
    """All links, no loss: the messages carry every bid and plan to every vehicle, each bids on a
    belief equal to the shared one, and the decisions, winners and bids are those of the
    centralized loop of Algorithm 1 under comms.model="full"."""
    full = tracking_env.parallel_env(**TEAM)
    linked = tracking_env.parallel_env(**TEAM, comms={"model": "range", "range_m": 1e6})
    paper, messages = AuctionPlanner(full), AuctionPlanner(linked)
    observations = [full.reset(seed=1)[0], linked.reset(seed=1)[0]]
    paper.reset(1)
    messages.reset(1)
    for _ in range(40):
        plans = [paper.plan(observations[0]), messages.plan(observations[1])]
        assert plans[0] == plans[1]
        assert [r.winner for r in paper.rounds] == [r.winner for r in messages.rounds]
        assert paper.optimizations == messages.optimizations
        for k, (mine, theirs) in enumerate(zip(paper.rounds, messages.rounds, strict=True)):
            # The paper's rounds keep J(Θ_K ∪ {i}), the messages the gain J(Θ_i | Θ_K): they differ
            # by J(Θ_K), the same for every bidder of the round, and 0 in the first.
            assert set(mine.bids) == set(theirs.bids)
            offsets = [mine.bids[a] - theirs.bids[a] for a in mine.bids]
            assert offsets == pytest.approx([offsets[0]] * len(offsets), abs=1e-12)
            assert k > 0 or offsets == [0.0] * len(offsets)
        assert (paper.messages, paper.message_bytes) == (messages.messages, messages.message_bytes)
        actions = {agent: plan[0] for agent, plan in plans[0].items()}
        observations = [full.step(actions)[0], linked.step(actions)[0]]


def test_the_message_counts_of_one_decision() -> None:
    """Four vehicles hearing each other: 4 + 3 + 2 + 1 bids and 4 plans, one send each."""
    env = tracking_env.parallel_env(**TEAM)
    planner = AuctionPlanner(env)
    observations, _ = env.reset(seed=0)
    planner.plan(observations)
    assert planner.messages == 10 + 4
    assert planner.message_bytes == 10 * BID_BYTES + 4 * plan_bytes(3) == 10 * 14 + 4 * 39
    assert IndependentPlanner(env).messages == 0


def test_a_planner_never_reads_the_team_view_or_another_vehicles_knowledge(monkeypatch) -> None:
    """Under limited links the planners ask the env for each vehicle's own knowledge, once per
    vehicle and decision, and never for the team's view; a vehicle's knowledge holds its own
    state and belief and nothing of its teammates (what it learns of them comes in messages)."""
    env = tracking_env.parallel_env(**TEAM, comms={"model": "los", "range_m": 150.0})
    observations, _ = env.reset(seed=4)
    env.step({agent: 0 for agent in env.possible_agents})
    asked = []
    own_view = UrbanTrackingEnv.vehicle_knowledge

    def vehicle_knowledge(self, agent):
        asked.append(agent)
        return own_view(self, agent)

    def refuse(*_):
        raise AssertionError("a planner read the team's view")

    monkeypatch.setattr(UrbanTrackingEnv, "vehicle_knowledge", vehicle_knowledge)
    monkeypatch.setattr(UrbanTrackingEnv, "team_knowledge", refuse)
    for cls in (AuctionPlanner, IndependentPlanner):
        asked.clear()
        cls(env).plan(observations)
        assert asked == env.possible_agents
    assert set(VehicleKnowledge.__dataclass_fields__) == {
        "step",
        "agent",
        "index",
        "kind",
        "vehicle",
        "belief",
    }
    knowledge = [env.vehicle_knowledge(agent) for agent in env.possible_agents]
    result = run_auction(AuctionPlanner(env).model, knowledge, env.network(), [TieBreak()] * 4)
    state = env.world_state
    for i, bidder in enumerate(result.bidders):
        assert bidder.knowledge.index == i
        assert np.array_equal(bidder.knowledge.vehicle, state.vehicles[i])
        assert np.array_equal(bidder.knowledge.belief, state.belief[i])


def test_a_vehicles_decision_is_a_function_of_its_knowledge_and_its_inbox() -> None:
    """Replayed alone, with nothing but its own knowledge and the messages it received (in the
    order of the rounds), a vehicle takes the same decision and sends the same bids and plan."""
    env = tracking_env.parallel_env(
        scenario="fig12", n_uav=3, n_ugv=3, comms={"model": "los", "range_m": 150.0}
    )
    observations, infos = env.reset(seed=6)
    rng = np.random.default_rng(6)
    planner = AuctionPlanner(env)
    several = 0
    for _ in range(15):
        knowledge = [env.vehicle_knowledge(agent) for agent in env.possible_agents]
        result = run_auction(planner.model, knowledge, env.network(), [TieBreak() for _ in knowledge])
        several += int(any(len(winners) > 1 for _, winners in result.rounds))
        for own, bidder in zip(knowledge, result.bidders, strict=True):
            alone = Bidder(planner.model, own, TieBreak())
            plan = None
            for round_ in range(1, bidder.won_round + 1):
                bid = alone.bid(round_)
                assert bid.value == result.rounds[round_ - 1][0][own.index]
                for message in bidder.inbox:
                    if isinstance(message, Bid) and message.round == round_:
                        alone.receive(message)
                plan = alone.settle(round_)
                assert (plan is not None) == (round_ == bidder.won_round)
                for message in bidder.inbox:
                    if isinstance(message, Plan) and message.round == round_:
                        alone.receive(message)
            assert alone.assigned.sequence == bidder.assigned.sequence
            assert np.array_equal(plan.positions, planner.model.path_poses(bidder.tree, bidder.assigned.leaf))
        actions = {a: int(rng.choice(np.flatnonzero(infos[a]["action_mask"]))) for a in observations}
        observations, _, _, _, infos = env.step(actions)
    assert several > 0, "some round had several winners that did not hear each other"


def test_an_unheard_teammate_cannot_change_a_vehicles_plan() -> None:
    """Two UGVs that do not hear each other: wherever the other starts, ugv_0 plans the same and
    receives nothing; once they hear each other, its inbox holds the other's bid, whose value
    depends on where the other is (a test that can fail)."""

    def decide(comms: dict, other: tuple[float, float]) -> tuple[tuple[int, ...], list]:
        env = tracking_env.parallel_env(scenario="fig12", n_uav=0, n_ugv=2, comms=comms)
        observations, _ = env.reset(seed=0, options={"starts": {"ugv_0": (0.0, 0.0), "ugv_1": other}})
        planner = AuctionPlanner(env)
        knowledge = [env.vehicle_knowledge(agent) for agent in env.possible_agents]
        result = run_auction(planner.model, knowledge, env.network(), [TieBreak()] * 2)
        assert planner.plan(observations)["ugv_0"] == result.sequences[0]
        return result.sequences[0], result.bidders[0].inbox

    starts = ((0.0, 12.5), (0.0, 37.5), (75.0, 75.0))
    apart = [decide({"model": "range", "range_m": 0.0}, start) for start in starts]
    assert len({plan for plan, _ in apart}) == 1 and all(inbox == [] for _, inbox in apart)
    linked = [decide({"model": "range", "range_m": 1e6}, start) for start in starts]
    bids = [[m.value for m in inbox if isinstance(m, Bid) and m.sender == 1] for _, inbox in linked]
    assert all(len(b) >= 1 for b in bids) and len({b[0] for b in bids}) > 1


def test_the_centralized_planner_needs_full_communication() -> None:
    env = tracking_env.parallel_env(**TEAM, comms={"model": "range"})
    with pytest.raises(ValueError, match=r"needs comms\.model='full', got 'range'"):
        CentralizedPlanner(env)


def test_joint_return_under_limited_links_names_the_belief_it_scores_on() -> None:
    env = tracking_env.parallel_env(**TEAM, comms={"model": "range", "range_m": 0.0})
    observations, _ = env.reset(seed=3)
    env.step({agent: 1 for agent in env.possible_agents})
    planner = AuctionPlanner(env)
    plans = planner.plan(observations)
    with pytest.raises(ValueError, match=r"belief_of=None: under comms\.model='range' each vehicle"):
        planner.joint_return(observations, plans)
    values = [planner.joint_return(observations, plans, belief_of=agent) for agent in env.possible_agents]
    assert all(0.0 <= v <= 4.0 for v in values)
    full = AuctionPlanner(tracking_env.parallel_env(**TEAM))
    with pytest.raises(ValueError, match=r"belief_of is for a limited comms\.model"):
        full.joint_return({}, {}, belief_of="uav_0")


@settings(max_examples=25, deadline=None)
@given(st.lists(st.booleans(), min_size=16, max_size=16), st.integers(0, 2**16))
def test_rounds_end_within_n_on_any_hearing(bits: list[bool], seed: int) -> None:
    """Whatever who hears whom (partial, one-way): every vehicle wins exactly one round within N,
    the first round is won by the best of all bids, and each round's winners hear no better bid."""
    heard = np.array(bits, dtype=bool).reshape(4, 4) | np.eye(4, dtype=bool)
    env = _ENV.setdefault("env", tracking_env.parallel_env(**TEAM, comms={"model": "range", "range_m": 0.0}))
    if "planner" not in _ENV:
        env.reset(seed=0)
        _ENV["planner"] = AuctionPlanner(env)
    knowledge = [env.vehicle_knowledge(agent) for agent in env.possible_agents]
    result = run_auction(
        _ENV["planner"].model, knowledge, Network(heard, heard, relay=False), [TieBreak()] * 4
    )
    won = [b.won_round for b in result.bidders]
    assert all(1 <= r <= 4 for r in won) and len(result.rounds) == max(won)
    bids, winners = result.rounds[0]
    best = max(bids, key=lambda i: (bids[i], -i))
    assert best in winners
    for bids, winners in result.rounds:
        for w in winners:
            assert all(bids[w] >= bids[j] for j in bids if heard[w, j])
    assert result.messages == sum(len(b) for b, _ in result.rounds) + 4


_ENV: dict = {}


def test_the_metrics_count_each_steps_messages_env_and_planner() -> None:
    """An episode's record holds, per step, the env's measurement messages plus the auction's bids
    and plans of the decision before it (recomputed here from the infos and the planner); the
    episode's metrics and a group's summary carry their means; full communication records none."""
    from baselines.evaluate import run_episode
    from baselines.metrics import episode_metrics, summarize

    kwargs = {**TEAM, "max_cycles": 12, "comms": {"model": "los", "range_m": 150.0, "loss": 0.2}}
    env = tracking_env.parallel_env(**kwargs)
    record = run_episode(env, AuctionPlanner(env), seed=5)
    replay = tracking_env.parallel_env(**kwargs)
    planner = AuctionPlanner(replay)
    observations, _ = replay.reset(seed=5)
    planner.reset(5)
    expected, expected_bytes = [], []
    while replay.agents:
        actions = planner.act(observations)
        observations, _, _, _, infos = replay.step(actions)
        expected.append(infos["uav_0"]["messages"] + planner.messages)
        expected_bytes.append(infos["uav_0"]["message_bytes"] + planner.message_bytes)
    assert record.messages.tolist() == expected and record.message_bytes.tolist() == expected_bytes
    metrics = episode_metrics(record)
    assert metrics["messages_per_step"] == np.mean(expected)
    assert metrics["bytes_per_step"] == np.mean(expected_bytes)
    assert summarize([metrics, metrics])["messages_per_step"]["mean"] == np.mean(expected)
    full = tracking_env.parallel_env(**TEAM, max_cycles=3)
    assert run_episode(full, IndependentPlanner(full), seed=0).messages is None


def test_a_leaf_value_is_refused_under_limited_links() -> None:
    """The vehicles' own auction has no leaf value: asking for one under a limited model fails at
    construction, naming the model, instead of planning without it."""
    env = tracking_env.parallel_env(**TEAM, comms={"model": "los"})
    with pytest.raises(ValueError, match=r"leaf_value is for comms.model='full': under comms.model='los'"):
        AuctionPlanner(env, leaf_value=object())
