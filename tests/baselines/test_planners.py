"""The paper's planners against brute force: Eqs. 8-12, Algorithm 1, Lemmas 1-2 and Theorem 1.

Every expected number here is re-derived from the world's primitives, never from the planners'
own scoring: vehicles are rolled forward with single ``dynamics.step`` calls, the belief is
predicted with ``belief.predict(b, j)``, and P_D comes from the sensor model's table of a camera
at the centre of the node's cell, ``sensors.pd_table(kind)[cell]`` (and, for a cell just off the
grid, ``sensors.pd_window`` at that cell's centre), placed on the grid by hand.

Most checks run on a small map (21 x 21 cells, 2 x 2 blocks) where the cameras overlap a lot, so
the vehicles compete for the same belief mass and coordination matters.
"""

from __future__ import annotations

import dataclasses
import functools
import itertools
import math
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import tracking_env
from baselines import (
    AuctionPlanner,
    CentralizedPlanner,
    GreedyPolicy,
    IndependentPlanner,
    LookaheadPlanner,
    RandomPolicy,
    make_policy,
)
from baselines.evaluate import run_episode
from baselines.planning import ReturnModel, TieBreak
from baselines.policies import Planner
from tracking_env.env import UrbanTrackingEnv
from tracking_env.world import TeamKnowledge, World

#: The waypoint loop of the small map: its outer streets' crossings (the default one, at ±75 m,
#: lies off a 21 x 21 grid).
SMALL_WAYPOINTS = ((37.5, 37.5), (37.5, -37.5), (-37.5, -37.5), (-37.5, 37.5))

Sequences = dict[str, tuple[int, ...]]


@functools.cache
def small_env(n_uav: int, n_ugv: int) -> UrbanTrackingEnv:
    """A 21 x 21 cell city of 2 x 2 blocks (4 buildings 40 m high), reset once."""
    env = tracking_env.parallel_env(
        observation="dict",
        scenario=None,
        grid={"rows": 21, "cols": 21},
        city={"blocks_per_side": 2},
        target={"waypoints": SMALL_WAYPOINTS},
        n_uav=n_uav,
        n_ugv=n_ugv,
        max_cycles=50,
    )
    env.reset(seed=0)
    return env


# --------------------------------------------------------------------------- the reference


class Reference:
    """Brute-force returns of one world, from first principles.

    Args:
        world: the env's world.
        horizon: look-ahead steps n.
    """

    def __init__(self, world: World, horizon: int) -> None:
        self.world = world
        self.horizon = horizon
        self.grid = world.city.grid
        self._maps: dict[tuple[str, int, int], np.ndarray] = {}

    def cell(self, state: np.ndarray) -> tuple[int, int]:
        """(row, col) of the cell holding a vehicle (off the grid allowed)."""
        size = self.grid.cell_size_m
        row = math.floor(float(state[0]) / size + self.grid.rows / 2.0)
        col = math.floor(float(state[1]) / size + self.grid.cols / 2.0)
        return row, col

    def pd_map(self, kind: str, state: np.ndarray) -> np.ndarray:
        """(rows, cols) P_D of a camera at the centre of the vehicle's cell, for each target cell."""
        row, col = self.cell(state)
        key = (kind, row, col)
        if key not in self._maps:
            self._maps[key] = self._place(kind, row, col)
        return self._maps[key]

    def _place(self, kind: str, row: int, col: int) -> np.ndarray:
        sensors = self.world.sensors
        radius = sensors.radius_cells(kind)
        rows, cols = self.grid.shape
        if not (-radius <= row < rows + radius and -radius <= col < cols + radius):
            return np.zeros((rows, cols))
        if 0 <= row < rows and 0 <= col < cols:
            window = sensors.pd_table(kind)[row * cols + col].astype(np.float64)
        else:
            north, east = self.grid.centre_of(row, col)
            r0, c0, window = sensors.pd_window(kind, float(north), float(east))
            assert (r0, c0) == (row - radius, col - radius)
            # Held at the precision of the on-grid table (float32).
            window = window.astype(np.float32).astype(np.float64)
        # Target cell (row - radius + i, col - radius + j) gets window[i, j]: place the window on a
        # canvas padded by 2 radius on every side, then cut the grid out of it.
        pad = 2 * radius
        canvas = np.zeros((rows + 2 * pad, cols + 2 * pad))
        top, left = row - radius + pad, col - radius + pad
        canvas[top : top + window.shape[0], left : left + window.shape[1]] = window
        return canvas[pad : pad + rows, pad : pad + cols].copy()

    def marginals(self, belief: np.ndarray) -> list[np.ndarray]:
        """b_0 .. b_n: the belief's cell marginals predicted j = 0..n steps ahead."""
        return [self.world.belief.predict(belief, j).sum(axis=0) for j in range(self.horizon + 1)]

    def rollout(self, kind: str, state: np.ndarray, sequence: tuple[int, ...]) -> tuple[list, bool]:
        """The vehicle's states at depths 0..n under ``sequence`` and whether every move was legal."""
        dynamics = self.world.dynamics[kind]
        dt = self.world.config.dt_s
        states = [np.array(state, dtype=np.float64)]
        legal = True
        for action in sequence:
            legal = legal and bool(dynamics.action_mask(states[-1])[action])
            states.append(dynamics.step(states[-1], int(action), dt))
        return states, legal

    def single(self, kind: str, state: np.ndarray, sequence: tuple[int, ...], marginals: list) -> float:
        """Eq. 8: Σ_j Σ_x P_D(x_j, x) b_j(x); -inf for a sequence with a blocked move."""
        states, legal = self.rollout(kind, state, sequence)
        if not legal:
            return -math.inf
        return float(sum(np.sum(self.pd_map(kind, s) * b) for s, b in zip(states, marginals, strict=True)))

    def joint(self, knowledge: TeamKnowledge, sequences: Sequences, marginals: list) -> float:
        """Eq. 12: Σ_j Σ_x b_j(x) (1 - Π_i (1 - P_D(x_i(j), x))); -inf if a move is blocked."""
        miss = [np.ones(self.grid.shape) for _ in range(self.horizon + 1)]
        for agent, sequence in sequences.items():
            i = knowledge.agents.index(agent)
            kind = knowledge.kinds[i]
            states, legal = self.rollout(kind, knowledge.vehicles[i], sequence)
            if not legal:
                return -math.inf
            for j, s in enumerate(states):
                miss[j] = miss[j] * (1.0 - self.pd_map(kind, s))
        return float(sum(np.sum(b * (1.0 - m)) for b, m in zip(marginals, miss, strict=True)))

    def sequences(self, kind: str) -> Iterator[tuple[int, ...]]:
        """All A**n action sequences of a vehicle kind."""
        return itertools.product(range(self.world.dynamics[kind].n_actions), repeat=self.horizon)

    def best_single(self, kind: str, state: np.ndarray, marginals: list) -> float:
        """max over the legal sequences of Eq. 8."""
        return max(self.single(kind, state, seq, marginals) for seq in self.sequences(kind))

    def legal_leaves(self, kind: str, state: np.ndarray) -> int:
        """Number of action sequences with no blocked move."""
        return sum(self.rollout(kind, state, seq)[1] for seq in self.sequences(kind))


def random_state(world: World, kind: str, rng: np.random.Generator) -> np.ndarray:
    """A random vehicle state: a UAV anywhere over the grid (and a little beyond), any heading;
    a UGV on free space."""
    if kind == "uav":
        half_n, half_e = world.city.grid.half_extent_m
        north = rng.uniform(-half_n - 10.0, half_n + 10.0)
        east = rng.uniform(-half_e - 10.0, half_e + 10.0)
        return world.dynamics["uav"].make_state(north, east, rng.uniform(-math.pi, math.pi))
    return world.dynamics["ugv"].sample_start(rng, world.city)


def random_belief(world: World, rng: np.random.Generator) -> np.ndarray:
    """A random belief on the free cells: spiky (gamma 0.2) or smooth (gamma 2), normalized."""
    free = world.city.free
    shape = rng.choice([0.2, 2.0])
    belief = rng.gamma(shape, size=(8, *free.shape)) * free[None]
    return np.ascontiguousarray(belief / belief.sum())


def random_knowledge(world: World, rng: np.random.Generator) -> TeamKnowledge:
    """Random vehicle states and belief of a world's team."""
    vehicles = tuple(random_state(world, kind, rng) for kind in world.kinds)
    return TeamKnowledge(0, world.agents, world.kinds, vehicles, random_belief(world, rng))


def use_knowledge(monkeypatch: pytest.MonkeyPatch, env: UrbanTrackingEnv, knowledge: TeamKnowledge) -> None:
    """Make ``env.team_knowledge()`` return ``knowledge``."""
    monkeypatch.setattr(env, "team_knowledge", lambda: knowledge)


def random_legal_sequence(ref: Reference, kind: str, state: np.ndarray, rng: np.random.Generator) -> tuple:
    """A uniformly drawn action sequence with no blocked move."""
    legal = [s for s in ref.sequences(kind) if ref.rollout(kind, state, s)[1]]
    return legal[rng.integers(len(legal))]


# --------------------------------------------------------------------------- the small map


def test_the_small_map_is_a_valid_world() -> None:
    env = small_env(1, 1)
    city = env.world.city
    assert len(city.buildings) == 4
    assert city.free.shape == (21, 21)
    # 4 blocks of 5 x 5 building cells (25 m footprints on 5 m cells).
    assert int((~city.free).sum()) == 4 * 25
    for north, east in SMALL_WAYPOINTS:
        assert city.points_free(np.array([[north, east]]), 0.0)[0]
    observations, _ = env.reset(seed=3)
    assert set(observations) == {"uav_0", "ugv_0"}
    env.step({"uav_0": 0, "ugv_0": 0})


# --------------------------------------------------------------------------- 1. single vehicle


@pytest.mark.parametrize("kind", ["uav", "ugv"])
def test_tree_nodes_are_single_step_rollouts(kind: str) -> None:
    env = small_env(*((1, 0) if kind == "uav" else (0, 1)))
    model = ReturnModel(env.world, 3)
    ref = Reference(env.world, 3)
    rng = np.random.default_rng(11)
    blocked = 0
    for _ in range(10):
        state = random_state(env.world, kind, rng)
        tree = model.tree(kind, state)
        for sequence in ref.sequences(kind):
            leaf = tree.leaf_of(sequence)
            assert tree.sequence(leaf) == sequence
            states, legal = ref.rollout(kind, state, sequence)
            for depth, expected in enumerate(states):
                node = tree.states[depth][tree.node(depth, leaf)]
                np.testing.assert_allclose(node[:2], expected[:2], atol=1e-9)
            assert bool(tree.legal[-1][leaf]) == legal
            blocked += not legal
    if kind == "ugv":
        assert blocked > 0, "no UGV start had a blocked move: the legality check was not exercised"


#: The road cells of the small map, by hand: its streets run along north or east in S (the
#: centre-lines 0 and ±37.5 m, 12.5 m wide, hold the cell centres -5, 0, 5 and ±35, ±40 m), up to
#: the outer streets' edges at ±43.75 m; the blocks fill the rest (the cells at 10..30 m).
SMALL_STREETS = (-40.0, -35.0, -5.0, 0.0, 5.0, 35.0, 40.0)
SMALL_ROADS = {
    (n, e)
    for n in np.arange(-40.0, 45.0, 5.0).tolist()
    for e in np.arange(-40.0, 45.0, 5.0).tolist()
    if n in SMALL_STREETS or e in SMALL_STREETS
}


def road_neighbours(cell: tuple[float, float]) -> set[tuple[float, float]]:
    """The road cells one 5 m N, E, S or W move from ``cell`` on the small map, by hand."""
    n, e = cell
    return {(n + dn, e + de) for dn, de in ((5, 0), (0, 5), (-5, 0), (0, -5))} & SMALL_ROADS


def test_road_ugv_tree_children_are_exactly_the_road_neighbours() -> None:
    env = small_env(0, 1)
    dynamics = env.world.dynamics["ugv"]
    centres = env.world.city.grid.centres()
    assert {tuple(c) for c in centres[dynamics.roads.cells].tolist()} == SMALL_ROADS
    model = ReturnModel(env.world, 1)
    for cell in sorted(SMALL_ROADS):
        tree = model.tree("ugv", dynamics.make_state(*cell))
        legal = {tuple(s[:2]) for s, ok in zip(tree.states[1].tolist(), tree.legal[1], strict=True) if ok}
        assert legal == {cell} | road_neighbours(cell), cell
        # Every pruned child is a blocked move: it stays where it is.
        pruned = [
            tuple(s[:2]) for s, ok in zip(tree.states[1].tolist(), tree.legal[1], strict=True) if not ok
        ]
        assert set(pruned) <= {cell}
        assert tree.legal[1].sum() == 1 + len(road_neighbours(cell))
    # Three steps from the crossing at (-40, -40), the south-west corner of the roads: the legal
    # leaves are the cells of at most three road moves, found by breadth-first search.
    deep = ReturnModel(env.world, 3).tree("ugv", dynamics.make_state(-40.0, -40.0))
    reach = {(-40.0, -40.0)}
    for _ in range(3):
        reach |= {nb for cell in reach for nb in road_neighbours(cell)}
    leaves = {tuple(s[:2]) for s, ok in zip(deep.states[3].tolist(), deep.legal[3], strict=True) if ok}
    assert leaves == reach and len(reach) == 10
    assert deep.legal[3].sum() == sum(
        1 for path in itertools.product(range(5), repeat=3) if _road_path_legal((-40.0, -40.0), path)
    )


def _road_path_legal(start: tuple[float, float], path: tuple[int, ...]) -> bool:
    """Whether an action sequence (0 stay, 1 N, 2 E, 3 S, 4 W) stays on the small map's roads."""
    moves = {0: (0, 0), 1: (5, 0), 2: (0, 5), 3: (-5, 0), 4: (0, -5)}
    n, e = start
    for action in path:
        n, e = n + moves[action][0], e + moves[action][1]
        if (n, e) not in SMALL_ROADS:
            return False
    return True


@pytest.mark.parametrize("kind", ["uav", "ugv"])
def test_joint_return_of_one_vehicle_equals_brute_force_for_every_sequence(
    kind: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    env = small_env(*((1, 0) if kind == "uav" else (0, 1)))
    planner = LookaheadPlanner(env, horizon=3)
    ref = Reference(env.world, 3)
    rng = np.random.default_rng(12)
    agent = env.possible_agents[0]
    for _ in range(6):
        knowledge = random_knowledge(env.world, rng)
        use_knowledge(monkeypatch, env, knowledge)
        marginals = ref.marginals(knowledge.belief)
        for sequence in ref.sequences(kind):
            expected = ref.single(kind, knowledge.vehicles[0], sequence, marginals)
            got = planner.joint_return({}, {agent: sequence})
            if expected == -math.inf:
                assert got == -math.inf
            else:
                assert got == pytest.approx(expected, rel=1e-9, abs=1e-12)


@pytest.mark.parametrize("kind", ["uav", "ugv"])
def test_tree_search_finds_the_brute_force_optimum(kind: str, monkeypatch: pytest.MonkeyPatch) -> None:
    env = small_env(*((1, 0) if kind == "uav" else (0, 1)))
    planner = LookaheadPlanner(env, horizon=3)
    model = planner.model
    ref = Reference(env.world, 3)
    rng = np.random.default_rng(13)
    agent = env.possible_agents[0]
    for _ in range(24):
        knowledge = random_knowledge(env.world, rng)
        use_knowledge(monkeypatch, env, knowledge)
        state = knowledge.vehicles[0]
        marginals = ref.marginals(knowledge.belief)
        values = {seq: ref.single(kind, state, seq, marginals) for seq in ref.sequences(kind)}
        best = max(values.values())
        found = model.best_path(kind, model.tree(kind, state), model.predicted_beliefs(knowledge))
        assert found.value == pytest.approx(best, rel=1e-9, abs=1e-12)
        plan = planner.plan({})[agent]
        assert plan == found.sequence
        assert values[plan] == pytest.approx(best, rel=1e-9, abs=1e-12)


def test_predicted_beliefs_are_repeated_one_step_predictions() -> None:
    env = small_env(1, 1)
    model = ReturnModel(env.world, 3)
    ref = Reference(env.world, 3)
    knowledge = random_knowledge(env.world, np.random.default_rng(14))
    stack = model.predicted_beliefs(knowledge)
    assert stack.shape == (4, 21, 21)
    by_hand = [knowledge.belief.sum(axis=0)]
    belief = knowledge.belief
    for _ in range(3):
        belief = env.world.belief.predict(belief)
        by_hand.append(belief.sum(axis=0))
    for got, expected, again in zip(stack, by_hand, ref.marginals(knowledge.belief), strict=True):
        np.testing.assert_allclose(got, expected, atol=1e-12)
        np.testing.assert_allclose(got, again, atol=1e-12)
        assert got.sum() == pytest.approx(1.0)


# --------------------------------------------------------------------------- 2. Theorem 1

#: (n_uav, n_ugv, horizon, states): 140 states of 2 vehicles and 60 of 3.
THEOREM_TEAMS = {
    2: [(1, 1, 2, 60), (2, 0, 2, 40), (0, 2, 2, 30), (1, 1, 3, 10)],
    3: [(2, 1, 2, 15), (1, 2, 2, 15), (3, 0, 1, 15), (1, 2, 1, 15)],
}


def auction_and_optimum(
    env: UrbanTrackingEnv, horizon: int, states: int, seed: int, monkeypatch: pytest.MonkeyPatch
) -> list[tuple[float, float, float]]:
    """(J of the auction's plan, J of the centralized plan, the centralized best value) per state,
    both J scored by ``joint_return``."""
    auction = AuctionPlanner(env, horizon=horizon)
    central = CentralizedPlanner(env, horizon=horizon)
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(states):
        knowledge = random_knowledge(env.world, rng)
        use_knowledge(monkeypatch, env, knowledge)
        j_auction = auction.joint_return({}, auction.plan({}))
        j_central = central.joint_return({}, central.plan({}))
        out.append((j_auction, j_central, central.best_value))
    return out


@pytest.mark.parametrize(
    "n_vehicles",
    [
        2,
        3,
    ],
)
def test_theorem_1_auction_gets_at_least_half_the_optimum(
    n_vehicles: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    ratios = []
    for k, (n_uav, n_ugv, horizon, states) in enumerate(THEOREM_TEAMS[n_vehicles]):
        env = small_env(n_uav, n_ugv)
        for j_auction, j_opt, best in auction_and_optimum(env, horizon, states, 100 + k, monkeypatch):
            assert j_opt > 0.0
            assert best == pytest.approx(j_opt, rel=1e-9)
            ratio = j_auction / j_opt
            assert 0.5 <= ratio <= 1.0 + 1e-9, (n_uav, n_ugv, horizon, j_auction, j_opt)
            ratios.append(ratio)
    assert len(ratios) == sum(t[3] for t in THEOREM_TEAMS[n_vehicles])
    print(
        f"\n{n_vehicles} vehicles: auction / optimum over {len(ratios)} states: mean {np.mean(ratios):.4f}, "
        f"min {np.min(ratios):.4f}, below 1 in {sum(r < 1 - 1e-9 for r in ratios)}"
    )
    # The states make the vehicles compete: the auction is not always optimal.
    assert min(ratios) < 1.0 - 1e-6


@pytest.mark.parametrize("n_vehicles", sorted(THEOREM_TEAMS))
def test_centralized_value_is_the_joint_return_of_its_plan_and_bounds_the_others(
    n_vehicles: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    n_uav, n_ugv, horizon, _ = THEOREM_TEAMS[n_vehicles][0]
    env = small_env(n_uav, n_ugv)
    central = CentralizedPlanner(env, horizon=horizon)
    others = [AuctionPlanner(env, horizon=horizon), IndependentPlanner(env, horizon=horizon)]
    rng = np.random.default_rng(200 + n_vehicles)
    for _ in range(8):
        knowledge = random_knowledge(env.world, rng)
        use_knowledge(monkeypatch, env, knowledge)
        plan = central.plan({})
        assert central.best_value == pytest.approx(central.joint_return({}, plan), rel=1e-9)
        for planner in others:
            assert planner.joint_return({}, planner.plan({})) <= central.best_value + 1e-9


@pytest.mark.parametrize(("n_uav", "n_ugv", "horizon"), [(1, 1, 2), (2, 0, 1), (0, 2, 2)])
def test_centralized_equals_brute_force_over_joint_sequences(
    n_uav: int, n_ugv: int, horizon: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    env = small_env(n_uav, n_ugv)
    central = CentralizedPlanner(env, horizon=horizon)
    ref = Reference(env.world, horizon)
    rng = np.random.default_rng(300 + 10 * n_uav + horizon)
    for _ in range(4):
        knowledge = random_knowledge(env.world, rng)
        use_knowledge(monkeypatch, env, knowledge)
        marginals = ref.marginals(knowledge.belief)
        per_agent = [list(ref.sequences(kind)) for kind in knowledge.kinds]
        best = max(
            ref.joint(knowledge, dict(zip(knowledge.agents, combo, strict=True)), marginals)
            for combo in itertools.product(*per_agent)
        )
        plan = central.plan({})
        assert central.best_value == pytest.approx(best, rel=1e-9)
        assert ref.joint(knowledge, plan, marginals) == pytest.approx(best, rel=1e-9)


@pytest.mark.parametrize(("n_uav", "n_ugv"), [(1, 0), (0, 1)])
def test_auction_of_one_vehicle_is_the_optimum(
    n_uav: int, n_ugv: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    env = small_env(n_uav, n_ugv)
    auction, central = AuctionPlanner(env, horizon=3), CentralizedPlanner(env, horizon=3)
    ref = Reference(env.world, 3)
    rng = np.random.default_rng(400 + n_uav)
    for _ in range(10):
        knowledge = random_knowledge(env.world, rng)
        use_knowledge(monkeypatch, env, knowledge)
        best = ref.best_single(knowledge.kinds[0], knowledge.vehicles[0], ref.marginals(knowledge.belief))
        j_auction = auction.joint_return({}, auction.plan({}))
        j_central = central.joint_return({}, central.plan({}))
        assert j_central == pytest.approx(best, rel=1e-9)
        assert j_auction == pytest.approx(j_central, rel=1e-12, abs=1e-12)


# --------------------------------------------------------------------------- 3. Lemmas 1-2


def test_lemmas_1_and_2_joint_return_is_monotone_and_submodular(monkeypatch: pytest.MonkeyPatch) -> None:
    env = small_env(2, 2)
    planner = AuctionPlanner(env, horizon=3)
    ref = Reference(env.world, 3)
    rng = np.random.default_rng(500)
    agents = tuple(env.possible_agents)
    subsets = [frozenset(c) for r in range(len(agents) + 1) for c in itertools.combinations(agents, r)]
    strict_decrease = 0
    for _ in range(12):
        knowledge = random_knowledge(env.world, rng)
        use_knowledge(monkeypatch, env, knowledge)
        marginals = ref.marginals(knowledge.belief)
        paths = {
            a: random_legal_sequence(ref, k, v, rng)
            for a, k, v in zip(agents, knowledge.kinds, knowledge.vehicles, strict=True)
        }
        J = {s: planner.joint_return({}, {a: paths[a] for a in s}) for s in subsets}
        assert J[frozenset()] == 0.0
        for s in subsets:
            assert J[s] == pytest.approx(ref.joint(knowledge, {a: paths[a] for a in s}, marginals), abs=1e-12)
        for big in subsets:
            for small in (s for s in subsets if s <= big):
                assert J[small] <= J[big] + 1e-12  # Lemma 2
                for i in set(agents) - big:
                    gain_small = J[small | {i}] - J[small]
                    gain_big = J[big | {i}] - J[big]
                    assert gain_small >= gain_big - 1e-12  # Lemma 1
                    strict_decrease += gain_small > gain_big + 1e-9
    assert strict_decrease > 0, "no overlapping paths: the submodularity check was vacuous"


# --------------------------------------------------------------------------- 4. counting


@pytest.mark.parametrize(("n_uav", "n_ugv"), [(1, 0), (1, 1), (2, 1), (2, 2)])
def test_auction_runs_n_n_plus_1_over_2_optimizations(
    n_uav: int, n_ugv: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    env = small_env(n_uav, n_ugv)
    n = n_uav + n_ugv
    auction = AuctionPlanner(env, horizon=2)
    rng = np.random.default_rng(600 + n)
    for _ in range(3):
        use_knowledge(monkeypatch, env, random_knowledge(env.world, rng))
        plan = auction.plan({})
        assert set(plan) == set(env.possible_agents)
        assert len(auction.rounds) == n
        assert sorted(r.winner for r in auction.rounds) == sorted(env.possible_agents)
        for rank, round_ in enumerate(auction.rounds, start=1):
            # Round ``rank`` has the N - rank + 1 unassigned vehicles bidding, so its winner has
            # run one optimization in each of the rounds 1..rank.
            assert len(round_.bids) == n - rank + 1
            assert auction.optimizations[round_.winner] == rank
        assert max(auction.optimizations.values()) <= n
        assert sum(auction.optimizations.values()) == n * (n + 1) // 2


@pytest.mark.parametrize("cls", [IndependentPlanner, LookaheadPlanner, GreedyPolicy])
def test_independent_planners_run_one_optimization_each(
    cls: type[Planner], monkeypatch: pytest.MonkeyPatch
) -> None:
    env = small_env(2, 2)
    planner = cls(env)
    use_knowledge(monkeypatch, env, random_knowledge(env.world, np.random.default_rng(700)))
    planner.plan({})
    assert planner.optimizations == dict.fromkeys(env.possible_agents, 1)


def test_centralized_scores_every_joint_path_of_an_aerial_team(monkeypatch: pytest.MonkeyPatch) -> None:
    env = small_env(3, 0)
    central = CentralizedPlanner(env, horizon=2)
    assert central.joint_paths == 5 ** (2 * 3)
    use_knowledge(monkeypatch, env, random_knowledge(env.world, np.random.default_rng(800)))
    central.plan({})
    assert central.evaluations == 5 ** (2 * 3)


def test_centralized_scores_the_product_of_legal_leaves(monkeypatch: pytest.MonkeyPatch) -> None:
    env = small_env(1, 2)
    world = env.world
    ref = Reference(world, 2)
    # ugv_0 on the east lane of the central north-south street beside the north-east block (its
    # east move enters the building); ugv_1 at the south-west corner of the roads, where the
    # outer streets cross (its south and west moves leave the roads for the area's margin).
    vehicles = (
        world.dynamics["uav"].make_state(0.0, 0.0, 0.0),
        world.dynamics["ugv"].make_state(20.0, 5.0),
        world.dynamics["ugv"].make_state(-40.0, -40.0),
    )
    belief = random_belief(world, np.random.default_rng(801))
    use_knowledge(monkeypatch, env, TeamKnowledge(0, world.agents, world.kinds, vehicles, belief))
    leaves = [ref.legal_leaves(k, v) for k, v in zip(world.kinds, vehicles, strict=True)]
    assert leaves[0] == 25 and leaves[1] < 25 and leaves[2] < 25
    central = CentralizedPlanner(env, horizon=2)
    central.plan({})
    assert central.evaluations == leaves[0] * leaves[1] * leaves[2]
    assert central.joint_paths == 25**3


def test_centralized_refuses_a_team_too_big_and_says_how_big() -> None:
    env = small_env(2, 1)
    with pytest.raises(ValueError, match=r"1,953,125 joint paths"):
        CentralizedPlanner(env, horizon=3)
    with pytest.raises(ValueError, match=r"1,953,125"):
        make_policy("centralized", env)
    with pytest.raises(ValueError, match=r"15,625 joint paths.*max_joint_paths=15,624"):
        CentralizedPlanner(env, horizon=2, max_joint_paths=15_624)
    assert CentralizedPlanner(env, horizon=2, max_joint_paths=15_625).joint_paths == 15_625


# --------------------------------------------------------------------------- 5. auction bids


def test_auction_winner_has_the_highest_bid_and_ties_go_to_the_first_agent(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    env = small_env(2, 1)
    auction = AuctionPlanner(env, horizon=2)
    rng = np.random.default_rng(900)
    for _ in range(5):
        use_knowledge(monkeypatch, env, random_knowledge(env.world, rng))
        auction.plan({})
        previous = 0.0
        for round_ in auction.rounds:
            assert round_.bids[round_.winner] == max(round_.bids.values())
            assert round_.bids[round_.winner] >= previous - 1e-12
            previous = round_.bids[round_.winner]
    # Two UAVs in the very same state bid the same: the first one wins round 1.
    pair = small_env(2, 0)
    pair_auction = AuctionPlanner(pair, horizon=2)
    for _ in range(3):
        knowledge = random_knowledge(pair.world, rng)
        same = (knowledge.vehicles[0], knowledge.vehicles[0].copy())
        use_knowledge(monkeypatch, pair, dataclasses.replace(knowledge, vehicles=same))
        pair_auction.plan({})
        first = pair_auction.rounds[0]
        assert first.bids["uav_0"] == first.bids["uav_1"]
        assert first.winner == "uav_0"


def auction_decisions(
    monkeypatch: pytest.MonkeyPatch, seed: int, count: int
) -> Iterator[tuple[AuctionPlanner, Reference, TeamKnowledge, list, Sequences]]:
    """``count`` decisions of a horizon-2 auction of 2 UAVs + 1 UGV on the small map, each from
    random knowledge: (auction, reference, knowledge, its predicted marginals, the plan)."""
    env = small_env(2, 1)
    auction = AuctionPlanner(env, horizon=2)
    ref = Reference(env.world, 2)
    rng = np.random.default_rng(seed)
    for _ in range(count):
        knowledge = random_knowledge(env.world, rng)
        use_knowledge(monkeypatch, env, knowledge)
        yield auction, ref, knowledge, ref.marginals(knowledge.belief), auction.plan({})


def test_auction_bids_are_the_brute_force_conditional_returns(monkeypatch: pytest.MonkeyPatch) -> None:
    for auction, ref, knowledge, marginals, plan in auction_decisions(monkeypatch, 901, 5):
        assigned: Sequences = {}
        for rank, round_ in enumerate(auction.rounds, start=1):
            for agent, bid in round_.bids.items():
                kind = knowledge.kinds[knowledge.agents.index(agent)]
                state = knowledge.vehicles[knowledge.agents.index(agent)]
                # J(Θ_i | Θ_K) maximized over the bidder's paths, K the vehicles assigned so far.
                expected = max(
                    ref.joint(knowledge, {**assigned, agent: seq}, marginals) for seq in ref.sequences(kind)
                )
                assert bid == pytest.approx(expected, rel=1e-9), (rank, agent)
                if rank == 1:
                    assert bid == pytest.approx(ref.best_single(kind, state, marginals), rel=1e-9)
            assigned[round_.winner] = round_.sequence
        assert assigned == plan
        last = auction.rounds[-1]
        assert auction.joint_return({}, plan) == pytest.approx(last.bids[last.winner], rel=1e-9)


def test_auction_action_values_are_the_brute_force_best_path_per_first_action(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    # Each agent's value of first action a: max over its sequences starting with a of
    # J(Θ_K ∪ {i}) - J(Θ_K), K the vehicles assigned before it won; -inf when none is legal.
    for auction, ref, knowledge, marginals, plan in auction_decisions(monkeypatch, 903, 4):
        assigned: Sequences = {}
        for round_ in auction.rounds:
            agent = round_.winner
            kind = knowledge.kinds[knowledge.agents.index(agent)]
            base = ref.joint(knowledge, assigned, marginals) if assigned else 0.0
            values = auction.action_values[agent]
            assert values.shape == (ref.world.dynamics[kind].n_actions,)
            for first, value in enumerate(values):
                returns = [
                    ref.joint(knowledge, {**assigned, agent: seq}, marginals) - base
                    for seq in ref.sequences(kind)
                    if seq[0] == first
                ]
                expected = max(returns)
                if expected == -math.inf:
                    assert value == -math.inf, (agent, first)
                else:
                    assert value == pytest.approx(expected, rel=1e-9, abs=1e-12), (agent, first)
            # The executed first action is the first best one.
            assert plan[agent][0] == int(np.argmax(values))
            assigned[agent] = round_.sequence


# --------------------------------------------------------------------------- 6. fig9 and the target

#: Seeds of the fig9 comparison. Over 1000 s the auction observes the target 8-17 % of the time
#: on these seeds, the random policy at most 2 %.
FIG9_SEEDS = (4, 5, 6, 7)


def test_auction_observes_the_target_far_more_than_random_on_fig9() -> None:
    env = tracking_env.parallel_env(scenario="fig9")
    observed: dict[str, list[float]] = {"auction": [], "random": []}
    for seed in FIG9_SEEDS:
        for name in observed:
            record = run_episode(env, make_policy(name, env), seed)
            assert len(record.observed) == 500
            observed[name].append(100.0 * float(np.mean(record.observed)))
    auction, random = np.mean(observed["auction"]), np.mean(observed["random"])
    print(
        f"\nfig9 observed %: auction {observed['auction']} (mean {auction:.1f}), random {observed['random']}"
    )
    assert all(a > r for a, r in zip(observed["auction"], observed["random"], strict=True))
    assert auction >= random + 5.0
    assert auction >= 3.0 * random


class Poison:
    """Raises on any attribute access: stands in for what planners must not read."""

    def __getattr__(self, name: str) -> Any:
        raise AssertionError(f"a planner read the true world state (.{name})")


PLANNERS: dict[str, Callable[[UrbanTrackingEnv], Any]] = {
    "auction": AuctionPlanner,
    "centralized": lambda env: CentralizedPlanner(env, horizon=2),
    "independent": IndependentPlanner,
    "lookahead": LookaheadPlanner,
    "greedy": GreedyPolicy,
}


@pytest.mark.parametrize("name", sorted(PLANNERS))
def test_planners_never_read_the_true_target(name: str, monkeypatch: pytest.MonkeyPatch) -> None:
    env = small_env(1, 1)
    observations, _ = env.reset(seed=5)
    planner = PLANNERS[name](env)
    for _ in range(3):
        observations, *_ = env.step(planner.act(observations))
    knowledge = env.team_knowledge()
    expected = planner.act(observations)
    expected_plan = planner.plan(observations)

    # The true target elsewhere, the team's knowledge the same: the same plan.
    state = env.world_state
    other = env.world.target_motion.reset(np.random.default_rng(99))
    moved = dataclasses.replace(state.target, position=(-37.5, -37.5))
    events = env.last_events
    for target in (other, moved):
        monkeypatch.setattr(env, "_view", (dataclasses.replace(state, target=target), events))
        assert env.world_state.target.position != state.target.position
        assert planner.plan(observations) == expected_plan

    # No access to the world state, the events, the core's batch or env.state() while acting.
    use_knowledge(monkeypatch, env, knowledge)
    monkeypatch.setattr(env, "_view", (Poison(), Poison()))
    monkeypatch.setattr(env, "_batch", Poison())
    monkeypatch.setattr(env, "_batch_events", Poison())
    monkeypatch.setattr(UrbanTrackingEnv, "world_state", property(lambda self: Poison().target))
    assert planner.act(observations) == expected
    assert planner.plan(observations) == expected_plan


def test_random_policy_is_seeded_and_legal() -> None:
    env = small_env(1, 2)
    observations, _ = env.reset(seed=1)
    a, b = RandomPolicy(env, seed=3), RandomPolicy(env, seed=3)
    for _ in range(10):
        actions = a.act(observations)
        assert actions == b.act(observations)
        for agent, action in actions.items():
            assert observations[agent]["action_mask"][action] == 1
        observations, *_ = env.step(actions)


@pytest.mark.parametrize("observation", ["flat", "image"])
def test_random_policy_and_planners_act_on_every_observation_format(observation: str) -> None:
    # The same seeds give the same actions whatever the format: the mask is read from the Dict's
    # action_mask, or from the leading entries of the flat Box.
    envs = {
        fmt: tracking_env.parallel_env(scenario="fig12", observation=fmt) for fmt in ("dict", observation)
    }
    random_actions, auction_actions = {}, {}
    for fmt, env in envs.items():
        observations, _ = env.reset(seed=4)
        policy, planner = RandomPolicy(env, seed=5), AuctionPlanner(env, horizon=1)
        random_actions[fmt], auction_actions[fmt] = [], []
        for _ in range(15):
            actions = policy.act(observations)
            auction_actions[fmt].append(planner.act(observations))
            random_actions[fmt].append(actions)
            observations, *_ = env.step(actions)
    assert random_actions["dict"] == random_actions[observation]
    assert auction_actions["dict"] == auction_actions[observation]


# --------------------------------------------------------------------------- 7. bad options


@pytest.mark.parametrize("horizon", [0, -1, 2.5, True, "3", None])
@pytest.mark.parametrize("cls", [AuctionPlanner, CentralizedPlanner, IndependentPlanner, LookaheadPlanner])
def test_bad_horizons_are_refused_with_a_clear_error(cls: type[Planner], horizon: Any) -> None:
    env = small_env(1, 1)
    with pytest.raises(ValueError, match=rf"horizon={horizon!r} is not allowed: expected an integer >= 1"):
        cls(env, horizon=horizon)
    with pytest.raises(ValueError, match="horizon"):
        make_policy(cls.name, env, horizon=horizon)


def test_unknown_policies_and_options_are_refused_by_name() -> None:
    env = small_env(1, 1)
    with pytest.raises(ValueError, match=r"policy='nope' is not known: expected one of \['auction'"):
        make_policy("nope", env)
    with pytest.raises(ValueError, match=r"bad options \{'horizon': 3\} for policy 'random'"):
        make_policy("random", env, horizon=3)
    with pytest.raises(ValueError, match=r"bad options .* for policy 'auction'"):
        make_policy("auction", env, depth=3)


def test_joint_return_refuses_bad_sequences_by_agent(monkeypatch: pytest.MonkeyPatch) -> None:
    env = small_env(1, 1)
    planner = AuctionPlanner(env, horizon=3)
    use_knowledge(monkeypatch, env, random_knowledge(env.world, np.random.default_rng(1000)))
    with pytest.raises(ValueError, match=r"'uav_0' has 2 actions: expected 3"):
        planner.joint_return({}, {"uav_0": (0, 1)})
    with pytest.raises(ValueError, match=r"'ugv_0' has an action outside \[0, 4\]"):
        planner.joint_return({}, {"ugv_0": (0, 5, 1)})
    with pytest.raises(ValueError, match=r"unknown agents \['uav_7'\]"):
        planner.joint_return({}, {"uav_7": (0, 0, 0)})


def test_joint_return_refuses_a_fractional_action(monkeypatch: pytest.MonkeyPatch) -> None:
    env = small_env(1, 1)
    planner = AuctionPlanner(env, horizon=3)
    use_knowledge(monkeypatch, env, random_knowledge(env.world, np.random.default_rng(1001)))
    with pytest.raises(ValueError, match="uav_0"):
        planner.joint_return({}, {"uav_0": (0, 1.5, 2)})


# --------------------------------------------------------------------------- 8. tie-breaking


def test_tie_break_picks_the_first_or_a_seeded_random_best() -> None:
    values = np.array([1.0, 3.0, -math.inf, 3.0, 2.9])
    assert TieBreak().pick(values) == 1 == int(np.argmax(values))
    assert TieBreak("first", 0.1).pick(values) == 1
    assert TieBreak("first", 0.5).pick(np.array([2.6, 3.0, 1.0])) == 0
    assert TieBreak().pick(np.full(3, -math.inf)) == 0
    rule = TieBreak("random", 0.15)
    rule.reset(7)
    picks = [rule.pick(values) for _ in range(300)]
    assert set(picks) == {1, 3, 4}
    rule.reset(7)
    assert [rule.pick(values) for _ in range(300)] == picks
    for bad, message in ((("last", 0.0), "tie_break='last'"), (("first", -1.0), "tie_tolerance=-1.0")):
        with pytest.raises(ValueError, match=message):
            TieBreak(*bad)
    with pytest.raises(ValueError, match="tie_tolerance=inf"):
        make_policy("auction", small_env(1, 1), tie_tolerance=math.inf)


def _brute_force_values(env: UrbanTrackingEnv, knowledge: TeamKnowledge, horizon: int) -> dict[tuple, float]:
    """Eq. 8 of every action sequence of the team's single vehicle."""
    ref = Reference(env.world, horizon)
    marginals = ref.marginals(knowledge.belief)
    kind, state = knowledge.kinds[0], knowledge.vehicles[0]
    return {seq: ref.single(kind, state, seq, marginals) for seq in ref.sequences(kind)}


@pytest.mark.parametrize(("n_uav", "n_ugv"), [(1, 0), (0, 1)])
def test_planners_break_ties_among_the_brute_force_near_best(
    n_uav: int, n_ugv: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    env = small_env(n_uav, n_ugv)
    knowledge = random_knowledge(env.world, np.random.default_rng(2000 + n_uav))
    use_knowledge(monkeypatch, env, knowledge)
    values = _brute_force_values(env, knowledge, 2)
    legal = sorted(v for v in values.values() if v > -math.inf)
    distinct = sorted({round(v, 9) for v in legal}, reverse=True)
    assert len(distinct) >= 3
    # A tolerance halfway between the third and fourth best distinct values (or all of them).
    cut = (distinct[2] + distinct[3]) / 2 if len(distinct) > 3 else distinct[-1] - 1.0
    tolerance = distinct[0] - cut
    tied = sorted(seq for seq, v in values.items() if v >= cut)
    assert len(tied) >= 3
    for cls in (LookaheadPlanner, IndependentPlanner, AuctionPlanner):
        agent = env.possible_agents[0]
        first = cls(env, horizon=2, tie_tolerance=tolerance)
        assert first.plan({})[agent] == tied[0]
        exact = cls(env, horizon=2)
        assert exact.plan({})[agent] == max(values, key=lambda s: values[s])
        chosen = set()
        for seed in range(40):
            planner = cls(env, horizon=2, tie_break="random", tie_tolerance=tolerance)
            planner.reset(seed)
            plan = planner.plan({})[agent]
            planner.reset(seed)
            assert planner.plan({})[agent] == plan
            chosen.add(plan)
        assert chosen <= set(tied)
        assert len(chosen) >= 2


def test_equal_bidders_go_to_the_first_agent_or_a_seeded_random_one(monkeypatch: pytest.MonkeyPatch) -> None:
    env = small_env(2, 0)
    knowledge = random_knowledge(env.world, np.random.default_rng(2100))
    # Two UAVs in the same state bid exactly the same in the first round.
    twins = dataclasses.replace(knowledge, vehicles=(knowledge.vehicles[0], knowledge.vehicles[0].copy()))
    use_knowledge(monkeypatch, env, twins)
    first = AuctionPlanner(env, horizon=2)
    first.plan({})
    bids = first.rounds[0].bids
    assert bids["uav_0"] == bids["uav_1"]
    assert first.rounds[0].winner == "uav_0"
    winners = set()
    for seed in range(20):
        planner = AuctionPlanner(env, horizon=2, tie_break="random")
        planner.reset(seed)
        planner.plan({})
        winners.add(planner.rounds[0].winner)
    assert winners == {"uav_0", "uav_1"}


def test_the_centralized_optimum_breaks_ties_like_the_others(monkeypatch: pytest.MonkeyPatch) -> None:
    env = small_env(2, 0)
    knowledge = random_knowledge(env.world, np.random.default_rng(2200))
    twins = dataclasses.replace(knowledge, vehicles=(knowledge.vehicles[0], knowledge.vehicles[0].copy()))
    use_knowledge(monkeypatch, env, twins)
    # Twins make every joint plan and its mirror image equal: (a, b) and (b, a) tie. The joint
    # return sums the vehicles' terms in agent order, so the two agree to rounding (the tie
    # tolerance), not always bit for bit.
    plan = CentralizedPlanner(env, horizon=1, tie_tolerance=1e-12).plan({})
    mirror = {"uav_0": plan["uav_1"], "uav_1": plan["uav_0"]}
    assert plan != mirror
    seen = set()
    for seed in range(20):
        planner = CentralizedPlanner(env, horizon=1, tie_break="random", tie_tolerance=1e-12)
        planner.reset(seed)
        seen.add(tuple(sorted(planner.plan({}).items())))
    assert seen == {tuple(sorted(plan.items())), tuple(sorted(mirror.items()))}


# --------------------------------------------------------------------------- 9. real episodes

#: Two scores of one option agree within this (units of J): far above the rounding of a sum of
#: at most (n+1) W**2 products <= 1 in any order (about 1e-13), far below any real difference.
VALUE_ATOL = 1e-12


@dataclasses.dataclass
class ReferenceTree:
    """A vehicle's tree as the planners expanded it before their kernels (one batched
    ``dynamics.step`` and ``action_mask`` per depth), with every node's full P_D map.

    Attributes:
        states, legal: per depth j, (A**j, S) and (A**j,).
        maps: per depth, (A**j, rows, cols) float64 P_D of the node's camera (:meth:`Reference.pd_map`).
        n_actions: A.
    """

    states: list[np.ndarray]
    legal: list[np.ndarray]
    maps: list[np.ndarray]
    n_actions: int


class ReferenceScorer:
    """The planners' scores from the brute-force primitives of :class:`Reference`, vectorized over
    a tree's nodes: full-grid P_D maps, the belief predicted j steps by ``predict(b, j)``."""

    def __init__(self, world: World, horizon: int) -> None:
        self.ref = Reference(world, horizon)
        self.world = world
        self.horizon = horizon

    def tree(self, kind: str, state: np.ndarray) -> ReferenceTree:
        dynamics = self.world.dynamics[kind]
        n_actions = dynamics.n_actions
        states, legal = [np.asarray(state, dtype=np.float64)[None]], [np.ones(1, dtype=bool)]
        for _ in range(self.horizon):
            parents = states[-1]
            masks = dynamics.action_mask(parents)
            actions = np.tile(np.arange(n_actions), len(parents))
            states.append(
                dynamics.step(np.repeat(parents, n_actions, axis=0), actions, self.world.config.dt_s)
            )
            legal.append(np.repeat(legal[-1], n_actions) & masks.reshape(-1))
        maps = [np.stack([self.ref.pd_map(kind, s) for s in depth]) for depth in states]
        return ReferenceTree(states, legal, maps, n_actions)

    def totals(self, tree: ReferenceTree, weights: list[np.ndarray]) -> np.ndarray:
        """(A**n,) every leaf's return Σ_j Σ_x P_D(x_j, x) w_j(x), -inf below a blocked move."""
        total = np.zeros(1)
        for maps, legal, w in zip(tree.maps, tree.legal, weights, strict=True):
            values = np.einsum("mrc,rc->m", maps, w)
            total = np.where(legal, np.repeat(total, len(values) // len(total)) + values, -np.inf)
        return total

    def discount(self, tree: ReferenceTree, leaf: int, weights: list[np.ndarray]) -> float:
        """The path's return against ``weights``, which are then multiplied by 1 - P_D along it."""
        value = 0.0
        for depth, (maps, w) in enumerate(zip(tree.maps, weights, strict=True)):
            node = leaf // tree.n_actions ** (self.horizon - depth)
            value += float(np.sum(maps[node] * w))
            w *= 1.0 - maps[node]
        return value


def first_values(totals: np.ndarray, n_actions: int) -> np.ndarray:
    """(A,) the best leaf return under each first action."""
    return totals.reshape(n_actions, -1).max(axis=1)


class PickChecker:
    """Checks a planner's choices against reference values, with the planner's tie rule.

    Before each decision :meth:`sync` copies the planner's random stream, so that the reference
    draws what the planner draws as long as both see the same tied options. A pick is
    *ambiguous* when some option's reference value lies within 2 VALUE_ATOL of the cut
    ``best - tie_tolerance`` (besides a unique best at tolerance 0): rounding may put it on
    either side. An ambiguous pick is counted, checked to be one of the possible ones, and
    counted as *differing* when it is not the reference's own; after one, the random streams
    may differ for the rest of the decision. Every other pick must be the reference's.
    """

    def __init__(self, planner: Planner) -> None:
        self.rule = TieBreak(planner.tie_break.rule, planner.tie_break.tolerance)
        self.tolerance = planner.tie_break.tolerance
        self.picks = 0
        self.ambiguous = 0
        self.differing = 0
        self.tied = 0
        self.synced = True

    def sync(self, planner: Planner) -> None:
        self.rule.rng.bit_generator.state = planner.tie_break.rng.bit_generator.state
        self.synced = True

    def check(self, values: np.ndarray, chosen: int | None = None, chosen_value: float | None = None) -> int:
        """Check the planner's pick among reference ``values`` (its index ``chosen`` or, when
        only its value is known, ``chosen_value``); returns the index the reference goes on with."""
        self.picks += 1
        cut = values.max() - self.tolerance
        uncertain = np.flatnonzero(np.abs(values - cut) < 2 * VALUE_ATOL)
        possible = np.flatnonzero(values >= cut - 2 * VALUE_ATOL)
        ambiguous = len(uncertain) > (1 if self.tolerance == 0.0 else 0)
        self.tied += len(possible) > 1
        expected = self.rule.pick(values) if self.synced else None
        if ambiguous:
            self.ambiguous += 1
            self.synced = self.synced and self.rule.rule == "first"
        if chosen is None:
            assert chosen_value is not None
            near = possible[np.abs(values[possible] - chosen_value) <= VALUE_ATOL]
            assert len(near) > 0, (chosen_value, values[possible])
            if expected is None or ambiguous:
                return int(near[0])
            assert chosen_value == pytest.approx(values[expected], rel=0, abs=VALUE_ATOL)
            return expected
        assert chosen in possible, (chosen, values[chosen], cut)
        if expected is not None and ambiguous:
            self.differing += chosen != expected
        elif expected is not None:
            assert chosen == expected, (chosen, expected, values[chosen], values[expected])
        return chosen

    def summary(self) -> str:
        return (
            f"{self.picks} picks, {self.tied} among several near-best options, {self.ambiguous} "
            f"within {VALUE_ATOL} of a tie ({self.differing} of them picked otherwise than the reference)"
        )


def assert_values_match(got: np.ndarray, expected: np.ndarray) -> None:
    """Equal -inf patterns, finite values within VALUE_ATOL."""
    finite = np.isfinite(expected)
    np.testing.assert_array_equal(np.isfinite(got), finite)
    np.testing.assert_allclose(got[finite], expected[finite], rtol=0, atol=VALUE_ATOL)


def check_tree_search(scorer: ReferenceScorer, planner: Planner, knowledge: TeamKnowledge) -> list:
    """The reference trees of the team, after checking that the planner's trees visit the same cells."""
    trees = planner.model.trees(knowledge)
    expected = []
    for agent, kind, state in zip(knowledge.agents, knowledge.kinds, knowledge.vehicles, strict=True):
        tree = scorer.tree(kind, state)
        for got, want, legal, want_legal in zip(
            trees[agent].states, tree.states, trees[agent].legal, tree.legal, strict=True
        ):
            np.testing.assert_allclose(got[:, :2], want[:, :2], rtol=0, atol=1e-9)
            assert [scorer.ref.cell(s) for s in got] == [scorer.ref.cell(s) for s in want]
            np.testing.assert_array_equal(legal, want_legal)
        expected.append(tree)
    return expected


def check_auction(
    scorer: ReferenceScorer,
    planner: AuctionPlanner,
    checker: PickChecker,
    knowledge: TeamKnowledge,
    plan: Sequences,
) -> None:
    """Every round: each bid, the winner, its path and its action values, against the reference
    conditioned on the planner's earlier choices."""
    trees = dict(zip(knowledge.agents, check_tree_search(scorer, planner, knowledge), strict=True))
    weights = scorer.ref.marginals(knowledge.belief)
    assigned = 0.0
    unassigned = list(knowledge.agents)
    for round_ in planner.rounds:
        assert sorted(round_.bids) == sorted(unassigned)
        totals = {agent: scorer.totals(trees[agent], weights) for agent in unassigned}
        values = {}
        for agent in unassigned:
            if agent == round_.winner:
                leaf = checker.check(totals[agent], chosen=_leaf(trees[agent], round_.sequence))
            else:
                leaf = checker.check(totals[agent], chosen_value=round_.bids[agent] - assigned)
            values[agent] = totals[agent][leaf]
            assert round_.bids[agent] == pytest.approx(assigned + values[agent], rel=0, abs=VALUE_ATOL)
        winner = checker.check(
            np.array([values[a] for a in unassigned]), chosen=unassigned.index(round_.winner)
        )
        agent = unassigned.pop(winner)
        assert_values_match(planner.action_values[agent], first_values(totals[agent], trees[agent].n_actions))
        assert plan[agent] == round_.sequence
        assigned += scorer.discount(trees[agent], _leaf(trees[agent], round_.sequence), weights)
    assert not unassigned


def _leaf(tree: ReferenceTree, sequence: tuple[int, ...]) -> int:
    leaf = 0
    for action in sequence:
        leaf = leaf * tree.n_actions + action
    return leaf


def check_independent(
    scorer: ReferenceScorer, planner: Planner, checker: PickChecker, knowledge: TeamKnowledge, plan: Sequences
) -> None:
    """Each vehicle's path and action values against the reference search of its tree alone."""
    trees = check_tree_search(scorer, planner, knowledge)
    weights = scorer.ref.marginals(knowledge.belief)
    for agent, tree in zip(knowledge.agents, trees, strict=True):
        totals = scorer.totals(tree, weights)
        checker.check(totals, chosen=_leaf(tree, plan[agent]))
        assert_values_match(planner.action_values[agent], first_values(totals, tree.n_actions))


def check_centralized(
    scorer: ReferenceScorer,
    planner: CentralizedPlanner,
    checker: PickChecker,
    knowledge: TeamKnowledge,
    plan: Sequences,
) -> None:
    """Two vehicles: J of every joint plan by inclusion-exclusion, Σ_j (v_1 + v_2 - Σ_x b P_1 P_2)."""
    first, second = check_tree_search(scorer, planner, knowledge)
    marginals = scorer.ref.marginals(knowledge.belief)
    joint = np.zeros((len(first.states[-1]), len(second.states[-1])))
    for depth, b in enumerate(marginals):
        maps_1, maps_2 = first.maps[depth], second.maps[depth]
        pair = (
            np.einsum("irc,rc->i", maps_1, b)[:, None]
            + np.einsum("jrc,rc->j", maps_2, b)[None, :]
            - np.einsum("irc,jrc->ij", maps_1 * b, maps_2)
        )
        up_1 = first.n_actions ** (scorer.horizon - depth)
        up_2 = second.n_actions ** (scorer.horizon - depth)
        joint += pair[np.arange(joint.shape[0]) // up_1][:, np.arange(joint.shape[1]) // up_2]
    legal_1, legal_2 = np.flatnonzero(first.legal[-1]), np.flatnonzero(second.legal[-1])
    values = joint[np.ix_(legal_1, legal_2)].ravel()
    assert planner.evaluations == len(values)
    assert planner.best_value == pytest.approx(values.max(), rel=0, abs=VALUE_ATOL)
    agent_1, agent_2 = knowledge.agents
    chosen = int(np.flatnonzero(legal_1 == _leaf(first, plan[agent_1]))[0]) * len(legal_2) + int(
        np.flatnonzero(legal_2 == _leaf(second, plan[agent_2]))[0]
    )
    checker.check(values, chosen=chosen)


def assert_mostly_exact(checker: PickChecker) -> None:
    """Most picks were checked exactly, and a random rule had ties to draw among."""
    assert checker.ambiguous <= checker.picks / 3
    assert checker.rule.rule == "first" or checker.tied > 0


#: (scenario, n_uav, n_ugv, extra config): the paper's maps and targets, both UGV motions.
EPISODE_WORLDS = {
    "fig9 1+1": ("fig9", 1, 1, {}),
    "fig12 2+2": ("fig12", 2, 2, {}),
    "fig14 1+1 free UGV": ("fig14", 1, 1, {"ugv": {"motion": "free"}}),
    "fig9 2+2": ("fig9", 2, 2, {}),
}
#: (rule, tolerance): the default exact first best, and a seeded random pick among near bests.
EPISODE_RULES = (("first", 0.0), ("random", 1e-3))


def play_and_check(
    env: UrbanTrackingEnv,
    planner: Planner,
    check: Callable[..., None],
    steps: int,
    seed: int,
    monkeypatch: pytest.MonkeyPatch,
) -> PickChecker:
    """An episode of ``planner`` with every decision checked by ``check`` against the reference;
    the belief is predicted once per decision."""
    scorer = ReferenceScorer(env.world, planner.horizon)
    checker = PickChecker(planner)
    predictions = []
    predict_many = env.world.belief.predict_many
    monkeypatch.setattr(
        env.world.belief, "predict_many", lambda *a, **k: predictions.append(a[1]) or predict_many(*a, **k)
    )
    observations, _ = env.reset(seed=seed)
    planner.reset(seed)
    for _ in range(steps):
        knowledge = env.team_knowledge()
        checker.sync(planner)
        predictions.clear()
        plan = planner.plan(observations)
        assert predictions == [planner.horizon]
        check(scorer, planner, checker, knowledge, plan)
        observations, *_ = env.step({agent: plan[agent][0] for agent in observations})
        if not observations:
            break
    return checker


@pytest.mark.parametrize(("rule", "tolerance"), EPISODE_RULES)
@pytest.mark.parametrize("world", sorted(EPISODE_WORLDS))
def test_auction_decisions_in_real_episodes_match_the_reference(
    world: str, rule: str, tolerance: float, monkeypatch: pytest.MonkeyPatch
) -> None:
    scenario, n_uav, n_ugv, extra = EPISODE_WORLDS[world]
    env = tracking_env.parallel_env(scenario=scenario, n_uav=n_uav, n_ugv=n_ugv, **extra)
    planner = AuctionPlanner(env, tie_break=rule, tie_tolerance=tolerance)
    checker = play_and_check(env, planner, check_auction, 40, 7, monkeypatch)
    print(f"\nauction {world}, {rule}: {checker.summary()}")
    assert checker.picks >= 40 * (n_uav + n_ugv)
    assert_mostly_exact(checker)


@pytest.mark.parametrize(("rule", "tolerance"), EPISODE_RULES)
@pytest.mark.parametrize("cls", [IndependentPlanner, LookaheadPlanner, GreedyPolicy])
def test_single_vehicle_planners_in_real_episodes_match_the_reference(
    cls: type[Planner], rule: str, tolerance: float, monkeypatch: pytest.MonkeyPatch
) -> None:
    env = tracking_env.parallel_env(scenario="fig12", n_uav=2, n_ugv=2)
    planner = cls(env, tie_break=rule, tie_tolerance=tolerance)
    checker = play_and_check(env, planner, check_independent, 30, 8, monkeypatch)
    print(f"\n{cls.name} fig12 2+2, {rule}: {checker.summary()}")
    assert checker.picks == 30 * 4
    assert_mostly_exact(checker)


@pytest.mark.parametrize(("rule", "tolerance"), EPISODE_RULES)
@pytest.mark.parametrize("scenario", ["fig9", "fig12"])
def test_centralized_decisions_in_real_episodes_match_the_reference(
    scenario: str, rule: str, tolerance: float, monkeypatch: pytest.MonkeyPatch
) -> None:
    env = tracking_env.parallel_env(scenario=scenario)
    planner = CentralizedPlanner(env, horizon=2, tie_break=rule, tie_tolerance=tolerance)
    checker = play_and_check(env, planner, check_centralized, 25, 9, monkeypatch)
    print(f"\ncentralized {scenario} 1+1, {rule}: {checker.summary()}")
    assert checker.picks == 25
    assert_mostly_exact(checker)


# --------------------------------------------------------------------------- 10. the kernels' inputs


def test_scoring_refuses_foreign_trees_bad_leaves_and_bad_weights(monkeypatch: pytest.MonkeyPatch) -> None:
    env = small_env(1, 1)
    model, other = ReturnModel(env.world, 2), ReturnModel(env.world, 2)
    knowledge = random_knowledge(env.world, np.random.default_rng(3000))
    trees = model.trees(knowledge)
    weights = model.predicted_beliefs(knowledge)
    uav, ugv = trees["uav_0"], trees["ugv_0"]
    with pytest.raises(ValueError, match=r"a ugv tree of this model cannot be scored as a uav tree"):
        model.best_path("uav", ugv, weights)
    with pytest.raises(ValueError, match=r"a uav tree of another model"):
        other.best_path("uav", uav, weights)
    with pytest.raises(
        ValueError, match=r"weights of shape \(2, 21, 21\): expected \(n\+1, rows, cols\) = \(3, 21, 21\)"
    ):
        model.best_path("uav", uav, weights[:2])
    for leaf in (-1, 25, 2.0, True):
        with pytest.raises(
            ValueError, match=rf"leaf={leaf!r} is not a leaf index: expected an integer in \[0, 25\)"
        ):
            model.discount("uav", uav, leaf, weights)
    for bad in (weights.astype(np.float32), np.asfortranarray(weights), weights.tolist()):
        with pytest.raises(ValueError, match="writable C-contiguous float64"):
            model.discount("uav", uav, 0, bad)
    frozen = weights.copy()
    frozen.flags.writeable = False
    with pytest.raises(ValueError, match="writable C-contiguous float64"):
        model.discount("uav", uav, 0, frozen)
    with pytest.raises(ValueError, match=r"1 kinds, 2 trees and 2 leaf arrays"):
        model.joint_values(["uav"], [uav, ugv], [np.arange(3), np.arange(3)], weights)
    with pytest.raises(ValueError, match=r"vehicle 1 needs a non-empty array of leaf indices in \[0, 25\)"):
        model.joint_values(["uav", "ugv"], [uav, ugv], [np.arange(3), np.array([25])], weights)
    # Reading the weights converts them; discounting in place needs the array itself.
    assert model.best_path("uav", uav, weights.tolist()).value == model.best_path("uav", uav, weights).value
    # The discount returns the path's value before it and updates the weights in place.
    expected = Reference(env.world, 2).single(
        "uav", knowledge.vehicles[0], uav.sequence(7), Reference(env.world, 2).marginals(knowledge.belief)
    )
    assert model.discount("uav", uav, 7, weights) == pytest.approx(expected, rel=1e-9)
    assert model.discount("uav", uav, 7, weights) < expected - 1e-6


def test_the_tree_kernels_compile_once_for_every_planner_and_belief_precision() -> None:
    from baselines import tree_kernels

    for precision, (n_uav, n_ugv) in (("float64", (1, 1)), ("float32", (2, 2))):
        env = tracking_env.parallel_env(
            scenario="fig12", n_uav=n_uav, n_ugv=n_ugv, belief={"precision": precision}
        )
        observations, _ = env.reset(seed=1)
        planners = [AuctionPlanner(env), IndependentPlanner(env), GreedyPolicy(env)]
        if n_uav == 1:
            planners.append(CentralizedPlanner(env, horizon=2))
        for planner in planners:
            planner.act(observations)
            planner.joint_return(observations, {agent: (0,) * planner.horizon for agent in observations})
    kernels = {
        name: getattr(tree_kernels, name)
        for name in ("node_cells", "search_tree", "discount_path", "joint_values")
    }
    assert {name: len(kernel.signatures) for name, kernel in kernels.items()} == dict.fromkeys(kernels, 1)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n_uav=st.integers(0, 2), n_ugv=st.integers(0, 2))
def test_a_discount_multiplies_the_weights_by_the_misses_along_the_path_exactly(
    seed: int, n_uav: int, n_ugv: int
) -> None:
    # Each weight is multiplied by 1 - P_D of the path's window at its depth (1 off the windows):
    # the same product in either code, so equal bit for bit; and the value is the brute force's.
    if n_uav + n_ugv == 0:
        n_uav = 1
    env = small_env(n_uav, n_ugv)
    model, ref = ReturnModel(env.world, 2), Reference(env.world, 2)
    rng = np.random.default_rng(seed)
    knowledge = random_knowledge(env.world, rng)
    trees = model.trees(knowledge)
    weights = model.predicted_beliefs(knowledge)
    expected = weights.copy()
    for agent, kind, state in zip(knowledge.agents, knowledge.kinds, knowledge.vehicles, strict=True):
        tree = trees[agent]
        leaf = int(rng.integers(len(tree.states[-1])))
        states, _ = ref.rollout(kind, state, tree.sequence(leaf))
        value = sum(float(np.sum(ref.pd_map(kind, s) * w)) for s, w in zip(states, expected, strict=True))
        for depth, s in enumerate(states):
            expected[depth] = expected[depth] * (1.0 - ref.pd_map(kind, s))
        assert model.discount(kind, tree, leaf, weights) == pytest.approx(value, rel=1e-12, abs=1e-15)
        np.testing.assert_array_equal(weights, expected)
