"""Leaf values in the tree planners, and the leaf features, against brute force.

The planners' scores with a leaf value are re-derived here from the world's primitives (the
brute-force :class:`Reference` of ``test_planners``): every sequence's joint return plus the
leaf value of the state it reaches, against the residual weights worked out by hand. The
features are checked at the coarse blocks' centres, where the interpolated blurs equal the
sums they stand for, against those sums written out.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from typing import Any

import numpy as np
import pytest
from test_planners import Reference, random_knowledge, small_env, use_knowledge

from baselines import AuctionPlanner, IndependentPlanner, LookaheadPlanner
from baselines.leaf_value import BoundLeafValue, Featurizer, LeafFeatures, ValueTarget, coarse_mass, leaf_rows
from baselines.planning import ReturnModel
from tracking_env.grid import Grid
from tracking_env.world import World

Sequences = dict[str, tuple[int, ...]]


class FieldValue:
    """A leaf value of a fixed field of the leaf's position and kind, the teammates' distance and
    the plane's mass (no learning): it records every call."""

    def __init__(self, scale: float = 1.0) -> None:
        self.scale = scale
        self.calls: list[tuple[np.ndarray, int, list[tuple[str, np.ndarray]], np.ndarray]] = []

    def bind(self, world: World, horizon: int) -> FieldValue:
        return self

    def field(self, kind: str, north: float, east: float, teammates: np.ndarray, plane: np.ndarray) -> float:
        value = 0.3 * math.sin(north / 30.0) + 0.2 * math.cos(east / 20.0) + (0.1 if kind == "uav" else 0.0)
        value += 0.05 * sum(math.hypot(north - t[0], east - t[1]) for t in teammates) / 100.0
        return self.scale * (value + 0.1 * float(plane.sum()))

    def values(
        self, plane: np.ndarray, step: int, requests: Sequence[tuple[str, np.ndarray]], teammates: np.ndarray
    ) -> list[np.ndarray]:
        self.calls.append((plane.copy(), step, [(k, s.copy()) for k, s in requests], teammates.copy()))
        return [
            np.array([self.field(kind, s[0], s[1], teammates, plane) for s in states])
            for kind, states in requests
        ]


class ZeroValue(FieldValue):
    def field(self, kind: str, north: float, east: float, teammates: np.ndarray, plane: np.ndarray) -> float:
        return 0.0


def brute_force_auction(
    ref: Reference, knowledge: Any, marginals: list, value: FieldValue
) -> tuple[list[dict[str, float]], Sequences, list[np.ndarray]]:
    """Algorithm 1 with leaf values, by enumeration: each round's bids (the joint return of the
    assigned paths and the bidder's, plus every one of their leaf values), the plan, and each
    round's residual weights of the last depth."""
    assigned: Sequences = {}
    leaf_terms = 0.0
    teammates: list[np.ndarray] = []
    rounds, planes = [], []
    unassigned = list(knowledge.agents)
    n = ref.horizon
    while unassigned:
        plane = marginals[n].copy()
        for agent, seq in assigned.items():
            i = knowledge.agents.index(agent)
            states, _ = ref.rollout(knowledge.kinds[i], knowledge.vehicles[i], seq)
            plane *= 1.0 - ref.pd_map(knowledge.kinds[i], states[n])
        planes.append(plane)
        bids: dict[str, float] = {}
        best: dict[str, tuple[int, ...]] = {}
        for agent in unassigned:
            i = knowledge.agents.index(agent)
            kind = knowledge.kinds[i]
            scored = []
            for seq in ref.sequences(kind):
                states, legal = ref.rollout(kind, knowledge.vehicles[i], seq)
                if not legal:
                    continue
                leaf = value.field(
                    kind, states[n][0], states[n][1], np.array(teammates).reshape(-1, 2), plane
                )
                scored.append(
                    (ref.joint(knowledge, {**assigned, agent: seq}, marginals) + leaf_terms + leaf, seq, leaf)
                )
            top = max(v for v, _, _ in scored)
            bids[agent] = top
            best[agent] = next((s, leaf) for v, s, leaf in scored if v == top)
        winner = max(unassigned, key=lambda a: (bids[a], -unassigned.index(a)))
        rounds.append(bids)
        seq, leaf = best[winner]
        assigned[winner] = seq
        leaf_terms += leaf
        i = knowledge.agents.index(winner)
        teammates.append(ref.rollout(knowledge.kinds[i], knowledge.vehicles[i], seq)[0][n][:2])
        unassigned.remove(winner)
    return rounds, assigned, planes


def test_the_auction_with_leaf_values_is_the_brute_force_auction(monkeypatch: pytest.MonkeyPatch) -> None:
    env = small_env(2, 1)
    value = FieldValue()
    auction = AuctionPlanner(env, horizon=2, leaf_value=value)
    ref = Reference(env.world, 2)
    rng = np.random.default_rng(27)
    for _ in range(4):
        knowledge = random_knowledge(env.world, rng)
        use_knowledge(monkeypatch, env, knowledge)
        value.calls.clear()
        plan = auction.plan({})
        marginals = ref.marginals(knowledge.belief)
        rounds, expected_plan, planes = brute_force_auction(ref, knowledge, marginals, value)
        assert plan == expected_plan
        assert len(value.calls) == len(auction.rounds) == len(knowledge.agents)
        for round_, bids, plane, call in zip(auction.rounds, rounds, planes, value.calls, strict=True):
            assert set(round_.bids) == set(bids)
            for agent, bid in bids.items():
                assert round_.bids[agent] == pytest.approx(bid, rel=1e-9, abs=1e-12)
            # One call per round, every unassigned vehicle's leaves in it, on the residual weights.
            assert [kind for kind, _ in call[2]] == [
                knowledge.kinds[knowledge.agents.index(a)] for a in knowledge.agents if a in bids
            ]
            np.testing.assert_allclose(call[0], plane, rtol=1e-9, atol=1e-15)


def test_single_vehicle_planners_add_the_leaf_value_to_every_leaf(monkeypatch: pytest.MonkeyPatch) -> None:
    env = small_env(1, 1)
    ref = Reference(env.world, 2)
    rng = np.random.default_rng(28)
    for cls in (LookaheadPlanner, IndependentPlanner):
        value = FieldValue(scale=2.0)
        planner = cls(env, horizon=2, leaf_value=value)
        knowledge = random_knowledge(env.world, rng)
        use_knowledge(monkeypatch, env, knowledge)
        plan = planner.plan({})
        marginals = ref.marginals(knowledge.belief)
        assert len(value.calls) == 1 and len(value.calls[0][3]) == 0
        for i, agent in enumerate(knowledge.agents):
            kind = knowledge.kinds[i]
            scored = {}
            for seq in ref.sequences(kind):
                states, legal = ref.rollout(kind, knowledge.vehicles[i], seq)
                if legal:
                    leaf = value.field(kind, states[2][0], states[2][1], np.empty((0, 2)), marginals[2])
                    scored[seq] = ref.single(kind, knowledge.vehicles[i], seq, marginals) + leaf
            top = max(scored.values())
            assert plan[agent] == next(s for s, v in scored.items() if v == top)
            # The value of each first action includes the leaf values.
            for first, got in enumerate(planner.action_values[agent]):
                options = [v for s, v in scored.items() if s[0] == first]
                assert got == (pytest.approx(max(options), rel=1e-9) if options else -math.inf)


@pytest.mark.parametrize("cls", [AuctionPlanner, IndependentPlanner, LookaheadPlanner])
def test_a_zero_leaf_value_leaves_every_decision_bit_for_bit(cls: type) -> None:
    env = small_env(1, 1)

    def decisions(leaf_value: Any) -> list[tuple]:
        planner = cls(env, horizon=3, leaf_value=leaf_value)
        observations, _ = env.reset(seed=5)
        out = []
        for _ in range(25):
            actions = planner.act(observations)
            rounds = [(r.winner, r.sequence, r.bids) for r in getattr(planner, "rounds", [])]
            values = {a: v.tobytes() for a, v in planner.action_values.items()}
            out.append((actions, rounds, values))
            observations, *_ = env.step(actions)
        return out

    assert decisions(ZeroValue()) == decisions(None)


def test_best_path_refuses_leaf_values_of_the_wrong_shape_or_not_finite() -> None:
    env = small_env(1, 0)
    model = ReturnModel(env.world, 2)
    knowledge = env.team_knowledge()
    tree = model.tree("uav", knowledge.vehicles[0])
    weights = model.predicted_beliefs(knowledge)
    with pytest.raises(ValueError, match="leaf values of shape"):
        model.best_path("uav", tree, weights, leaf_values=np.zeros(3))
    with pytest.raises(ValueError, match="finite"):
        model.best_path("uav", tree, weights, leaf_values=np.full(25, np.nan))


# --------------------------------------------------------------------------- the features


def test_coarse_mass_sums_each_block_and_keeps_the_total() -> None:
    rng = np.random.default_rng(1)
    plane = rng.random((11, 7))
    out = np.empty((4, 3))
    coarse_mass(plane, 3, out)
    for r in range(4):
        for c in range(3):
            assert out[r, c] == pytest.approx(plane[3 * r : 3 * r + 3, 3 * c : 3 * c + 3].sum())
    assert out.sum() == pytest.approx(plane.sum())


def block_centres(featurizer: Featurizer) -> tuple[np.ndarray, np.ndarray]:
    """(north, east) of every inner block's centre: the mean of its full block's cell centres."""
    grid, block = featurizer.grid, featurizer.settings.block_cells
    rows, cols = featurizer.inner_shape
    north = (np.arange(rows) * block + (block - 1) / 2 - (grid.rows - 1) / 2) * grid.cell_size_m
    east = (np.arange(cols) * block + (block - 1) / 2 - (grid.cols - 1) / 2) * grid.cell_size_m
    return north, east


def test_features_at_block_centres_are_the_sums_they_stand_for() -> None:
    settings = LeafFeatures(block_cells=3, margin_m=30.0, scales_m=(15.0, 50.0), coverage_scales_m=(30.0,))
    grid = Grid(13, 10, 5.0)
    rng = np.random.default_rng(2)
    free = rng.random(grid.shape) > 0.3
    featurizer = Featurizer.build(settings, grid, free)
    plane = rng.random(grid.shape) * free
    plane /= plane.sum() * 1.25  # a residual: mass below 1
    mass = featurizer.coarse(plane)
    north, east = block_centres(featurizer)
    cn, ce = np.meshgrid(north, east, indexing="ij")
    buildings = featurizer.coarse((~free).astype(float))
    inside = featurizer.coarse(np.ones(grid.shape))
    step = settings.block_cells * grid.cell_size_m
    # Leaves on block centres, inside and in the margin (one block off the grid), UAVs and UGVs.
    positions = [(north[1], east[2]), (north[0] - step, east[-1] + step), (north[-1], east[0])]
    for (pn, pe), heading, kind in zip(positions, (0.3, -2.0, 1.1), ("uav", "ugv", "uav"), strict=True):
        teammates = np.array([[pn + 30.0, pe - 40.0], [pn - 5.0, pe + 12.0]])
        rows = leaf_rows(
            kind, np.array([[pn, pe, 120.0, heading, 10.0, 0.0] if kind == "uav" else [pn, pe, heading, 0.0]])
        )
        got = featurizer.features(mass, 0.4, rows, teammates)[0].astype(np.float64)
        dn, de = pn - cn, pe - ce
        expected = []
        for sigma in settings.scales_m:
            g = np.exp(-0.5 * (dn**2 + de**2) / sigma**2)
            b = float((mass * g).sum())
            d_north, d_east = float((mass * g * -dn / sigma).sum()), float((mass * g * -de / sigma).sum())
            ahead = (math.cos(heading) * d_north + math.sin(heading) * d_east) if kind == "uav" else 0.0
            expected += [b, ahead, math.hypot(d_north, d_east)]
        total = float(mass.sum())
        expected += [total, float((mass**2).sum()) / total**2, 0.4, 1.0 if kind == "uav" else 0.0]
        g = np.exp(-0.5 * (dn**2 + de**2) / 30.0**2)
        expected.append(float((buildings * g).sum() / (inside * g).sum()))
        expected += [1.0, min(math.hypot(30.0, 40.0), math.hypot(5.0, 12.0)) / 200.0]
        np.testing.assert_allclose(got, expected, rtol=2e-5, atol=2e-6)
        assert settings.names[-1] == "teammate_distance" and len(expected) == settings.size


def test_features_without_teammates_or_mass() -> None:
    featurizer = Featurizer.build(LeafFeatures(), Grid(9, 9, 5.0), np.ones((9, 9), dtype=bool))
    got = featurizer.features(
        featurizer.coarse(np.zeros((9, 9))), 1.0, np.array([[0.0, 0.0, 0.0, 1.0]]), np.empty((0, 2))
    )[0]
    names = LeafFeatures().names
    assert got[names.index("total_mass")] == 0.0 and got[names.index("concentration")] == 0.0
    assert got[names.index("has_teammate")] == 0.0 and got[names.index("teammate_distance")] == 1.0
    assert got[names.index("buildings@20m")] == 0.0


def test_a_leaf_far_off_the_grid_reads_the_margins_edge() -> None:
    featurizer = Featurizer.build(LeafFeatures(margin_m=15.0), Grid(9, 9, 5.0), np.ones((9, 9), dtype=bool))
    mass = featurizer.coarse(np.full((9, 9), 1 / 81))
    far, edge = np.array([[900.0, 0.0, 0.0, 1.0]]), np.array([[featurizer.origin[0] * -1, 0.0, 0.0, 1.0]])
    np.testing.assert_array_equal(
        featurizer.features(mass, 1.0, far, np.empty((0, 2))),
        featurizer.features(mass, 1.0, edge, np.empty((0, 2))),
    )


def test_a_uav_far_off_the_grid_sees_no_mass_with_the_default_margin() -> None:
    """Beyond the default margin (three times the widest scale) every blur has fallen below
    exp(-4.5) of the mass, so a leaf there cannot read the mass of the grid's border."""
    settings = LeafFeatures()
    featurizer = Featurizer.build(settings, Grid(49, 49, 5.0), np.ones((49, 49), dtype=bool))
    mass = featurizer.coarse(np.full((49, 49), 1 / 49**2))
    leaves = np.array([[0.0, x, 0.0, 1.0] for x in (0.0, 122.5, 2000.0, 10_000.0)])
    got = featurizer.features(mass, 1.0, leaves, np.empty((0, 2)))
    for s, sigma in enumerate(settings.scales_m):
        column = got[:, settings.names.index(f"mass@{sigma:g}m")]
        assert column[0] > 0.5 * column[1] > 0.0
        assert (column[2:] <= math.exp(-4.5) + 1e-6).all(), (s, column)


def test_steps_left_counts_from_the_leaf_and_caps_at_one() -> None:
    featurizer = Featurizer.build(LeafFeatures(), Grid(9, 9, 5.0), np.ones((9, 9), dtype=bool))
    bound = BoundLeafValue(
        featurizer, ValueTarget(steps=20), horizon=3, episode_steps=150, predict=lambda f: f[:, 0]
    )
    assert bound.steps_left(0) == 1.0
    assert bound.steps_left(137) == pytest.approx(10 / 20)
    assert bound.steps_left(150) == 0.0


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        ("block_cells", 0, "block_cells=0"),
        ("margin_m", -1.0, "margin_m=-1.0"),
        ("scales_m", (), "scales_m=()"),
        ("scales_m", (10.0, -1.0), "scales_m="),
        ("coverage_scales_m", [20.0], "coverage_scales_m="),
        ("teammate_scale_m", 0.0, "teammate_scale_m=0.0"),
    ],
)
def test_bad_feature_settings_are_refused_by_name(field: str, value: Any, message: str) -> None:
    with pytest.raises(ValueError, match=message.replace("(", r"\(").replace(")", r"\)").replace(".", r"\.")):
        dataclasses.replace(LeafFeatures(), **{field: value})


@pytest.mark.parametrize(("steps", "gamma"), [(0, 1.0), (1001, 1.0), (10, 0.0), (10, 1.5), (True, 1.0)])
def test_bad_value_targets_are_refused(steps: Any, gamma: Any) -> None:
    with pytest.raises(ValueError, match="value target"):
        ValueTarget(steps, gamma)


def test_feature_settings_survive_json() -> None:
    settings = LeafFeatures(block_cells=2, scales_m=(10.0, 30.0))
    assert LeafFeatures.from_json(settings.to_json()) == settings
    with pytest.raises(ValueError, match="expected an object"):
        LeafFeatures.from_json({"block_cells": 2})
