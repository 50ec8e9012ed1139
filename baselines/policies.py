"""The paper's planners and simple reference policies, all with one interface.

Every policy here implements :class:`tracking_env.policies.Policy`: it is built from an env,
``Policy(env, **options)``, and has ``reset(seed)`` and ``act(observations) -> actions``; the
evaluation finds them by name through the registry of :mod:`tracking_env.policies` (their
entry points are in tracking-env's ``pyproject.toml``). Planners read only what the vehicles
know, through ``env.team_knowledge()`` (their own states and the shared belief), plus the known
map and the sensor and motion models; never the true target. Under a limited ``comms.model``
there is no team view: each vehicle plans with ``env.vehicle_knowledge(agent)`` (its own state
and belief) and the messages it receives over ``env.network()`` (the auction as messages,
:mod:`baselines.auction`). Every planner also exposes
``plan(observations) -> {agent: action sequence}`` and ``joint_return(observations,
sequences) -> float`` (Eq. 12 of any given plans from the current state).

| policy | what it maximizes |
| --- | --- |
| :class:`AuctionPlanner` | Algorithm 1: N rounds, each assigns the best bidder's path given the assigned ones |
| :class:`CentralizedPlanner` | the exhaustive joint optimum of J over every vehicle's tree at once |
| :class:`IndependentPlanner` | every vehicle its own J_i, ignoring the others (the ablation) |
| :class:`LookaheadPlanner` | a single vehicle's n-step tree (Eqs. 8-9); on a team, each vehicle alone |
| :class:`GreedyPolicy` | the one-step look-ahead of every vehicle alone |
| :class:`RandomPolicy` | uniform over each vehicle's legal actions |
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from baselines.auction import run_auction
from baselines.leaf_value import LeafValueModel
from baselines.planning import ReturnModel, TieBreak, Tree
from tracking_env.comms import BID_BYTES, plan_bytes
from tracking_env.env import UrbanTrackingEnv
from tracking_env.policies import Actions, Observations, Policy, accepted_options, make_policy
from tracking_env.world import TeamKnowledge, VehicleKnowledge

__all__ = [
    "AuctionPlanner",
    "AuctionRound",
    "BasePolicy",
    "CentralizedPlanner",
    "GreedyPolicy",
    "IndependentPlanner",
    "LookaheadPlanner",
    "Planner",
    "PlannerOptions",
    "Policy",
    "RandomPolicy",
    "make_policy",
]


class BasePolicy:
    """The base of this package's policies (a :class:`tracking_env.policies.Policy`): keeps the
    env, resets nothing, and leaves ``act`` to the subclass."""

    name = "policy"

    def __init__(self, env: UrbanTrackingEnv) -> None:
        self.env = env

    def reset(self, seed: int | None = None) -> None:
        """Start a new episode (seeds any randomness of the policy)."""

    def act(self, observations: Observations) -> Actions:
        raise NotImplementedError


class RandomPolicy(BasePolicy):
    """Uniform over each agent's legal actions (its observation's action mask: the
    ``action_mask`` entry of a ``"dict"`` or ``"image"`` observation, the leading entries of a
    ``"flat"`` one). It acts on its observations alone (``observation_only``)."""

    name = "random"
    observation_only = True

    def __init__(self, env: UrbanTrackingEnv, seed: int | None = None) -> None:
        super().__init__(env)
        self.rng = np.random.default_rng(seed)

    def reset(self, seed: int | None = None) -> None:
        if seed is not None:
            self.rng = np.random.default_rng(seed)

    def act(self, observations: Observations) -> Actions:
        actions = {}
        for agent, obs in observations.items():
            n = self.env.action_space(agent).n
            mask = obs["action_mask"] if isinstance(obs, Mapping) else np.asarray(obs)
            legal = np.flatnonzero(mask[:n])
            actions[agent] = int(self.rng.choice(legal))
        return actions


@dataclass(frozen=True)
class AuctionRound:
    """One round of Algorithm 1: every unassigned vehicle's bid J(Θ_i | Θ_K) and the winner."""

    bids: dict[str, float]
    winner: str
    sequence: tuple[int, ...]


class Planner(BasePolicy):
    """Shared machinery of the tree planners: receding horizon over :class:`ReturnModel`.

    Args:
        env: the environment to plan for.
        horizon: look-ahead steps n (default 3, the paper's).
        tie_break: how equally good options are decided (:class:`~baselines.planning.TieBreak`):
            "first" (default: the first leaf in action order, the first bidder in agent
            order) or "random" (seeded by :meth:`reset`).
        tie_tolerance: values within this of the best count as tied (default 0: exact ties).
        leaf_value: a learned estimate of what the team detects after each leaf, added to the
            leaf's return (:mod:`baselines.leaf_value`; default None: the paper's tree alone);
            under ``comms.model="full"`` only (refused under a limited model).

    Under a limited ``comms.model`` each vehicle plans on its own knowledge with its own tie
    stream (``"random"``: seeded by :meth:`reset` from the seed and its index).
    """

    name = "planner"

    def __init__(
        self,
        env: UrbanTrackingEnv,
        horizon: int = 3,
        tie_break: str = "first",
        tie_tolerance: float = 0.0,
        leaf_value: LeafValueModel | None = None,
    ) -> None:
        super().__init__(env)
        if leaf_value is not None and env.config.comms.limited:
            raise ValueError(
                f"leaf_value is for comms.model='full': under comms.model={env.config.comms.model!r} "
                "the vehicles plan on their own beliefs without a leaf value"
            )
        self.model = ReturnModel(env.world, horizon)
        #: The leaf value bound to this env's world, or None.
        self.leaf_scorer = None if leaf_value is None else leaf_value.bind(env.world, horizon)
        self.horizon = horizon
        self.tie_break = TieBreak(tie_break, tie_tolerance)
        #: Whether the links are limited (``comms.model`` other than "full"): no team view.
        self.limited = env.config.comms.limited
        self._vehicle_ties = [TieBreak(tie_break, tie_tolerance) for _ in env.possible_agents]
        #: Messages (sends) and their bytes of the last ``plan`` call (the auction's bids and
        #: plans; 0 for planners that send none).
        self.messages = 0
        self.message_bytes = 0
        #: Single-vehicle tree optimizations run by the last ``plan`` call, per agent.
        self.optimizations: dict[str, int] = {}
        #: The last ``plan`` call's value of each first action, per agent: (A,) float64, the
        #: return of the best legal path starting with it against the weights that agent's path
        #: was chosen against (for the auction, those of the round it won; -inf where no legal
        #: path starts with it). Empty for planners that optimize the team jointly.
        self.action_values: dict[str, np.ndarray] = {}

    def reset(self, seed: int | None = None) -> None:
        self.tie_break.reset(seed)
        for i, tie_break in enumerate(self._vehicle_ties):
            tie_break.reset(None if seed is None else [seed, i])

    def act(self, observations: Observations) -> Actions:
        plans = self.plan(observations)
        return {agent: plans[agent][0] for agent in observations}

    def plan(self, observations: Observations) -> dict[str, tuple[int, ...]]:
        """Each vehicle's planned action sequence (length n) from the current state."""
        self.action_values = {}
        self.messages = self.message_bytes = 0
        if self.limited:
            knowledge = [self.env.vehicle_knowledge(agent) for agent in self.env.possible_agents]
            self.optimizations = dict.fromkeys(self.env.possible_agents, 0)
            return self._plan_each(knowledge)
        team = self.env.team_knowledge()
        weights = self.model.predicted_beliefs(team)
        trees = self.model.trees(team)
        self.optimizations = dict.fromkeys(team.agents, 0)
        return self._plan(team, trees, weights)

    def joint_return(
        self,
        observations: Observations,
        sequences: Mapping[str, tuple[int, ...]],
        belief_of: str | None = None,
    ) -> float:
        """J (Eq. 12) of the given per-vehicle action sequences from the current state, under the
        team's belief, or under a limited ``comms.model`` under the belief of agent ``belief_of``
        (required there: each vehicle has its own)."""
        knowledge = self._scoring_knowledge(belief_of)
        unknown = sorted(set(sequences) - set(knowledge.agents))
        if unknown:
            raise ValueError(
                f"sequences name unknown agents {unknown}: the agents are {list(knowledge.agents)}"
            )
        return self.model.joint_return(knowledge, {a: tuple(s) for a, s in sequences.items()})

    def _scoring_knowledge(self, belief_of: str | None) -> TeamKnowledge:
        """The team's states with the belief that scores a joint return (see :meth:`joint_return`)."""
        if not self.limited:
            if belief_of is not None:
                raise ValueError(
                    "belief_of is for a limited comms.model: under 'full' the team shares one belief"
                )
            return self.env.team_knowledge()
        if belief_of not in self.env.possible_agents:
            raise ValueError(
                f"belief_of={belief_of!r}: under comms.model={self.env.config.comms.model!r} each vehicle "
                f"has its own belief, so name the agent whose belief scores, one of {self.env.possible_agents}"
            )
        state = self.env.world_state
        owner = self.env.vehicle_knowledge(belief_of)
        world = self.env.world
        return TeamKnowledge(state.step, world.agents, world.kinds, state.vehicles, owner.belief)

    def _kind(self, knowledge: TeamKnowledge, agent: str) -> str:
        return knowledge.kinds[knowledge.agents.index(agent)]

    def _leaf_values(
        self,
        knowledge: TeamKnowledge,
        trees: dict[str, Tree],
        agents: list[str],
        weights: np.ndarray,
        teammates: list[np.ndarray],
    ) -> dict[str, np.ndarray | None]:
        """The leaf value of every legal leaf of the ``agents``' trees (0 at the others, whose
        paths are never chosen) against the last depth's ``weights``, with the (2,) leaf positions
        of the ``teammates`` already assigned: one batched call; None per agent without a leaf value."""
        if self.leaf_scorer is None:
            return dict.fromkeys(agents)
        legal = [trees[agent].legal[-1] for agent in agents]
        requests = [
            (self._kind(knowledge, agent), trees[agent].states[-1][mask])
            for agent, mask in zip(agents, legal, strict=True)
        ]
        positions = np.array(teammates, dtype=np.float64).reshape(-1, 2)
        values = self.leaf_scorer.values(weights[-1], knowledge.step, requests, positions)
        out: dict[str, np.ndarray | None] = {}
        for agent, mask, value in zip(agents, legal, values, strict=True):
            out[agent] = np.zeros(len(mask))
            out[agent][mask] = value
        return out

    def _plan(
        self, knowledge: TeamKnowledge, trees: dict[str, Tree], weights: np.ndarray
    ) -> dict[str, tuple[int, ...]]:
        raise NotImplementedError

    def _plan_each(self, knowledge: list[VehicleKnowledge]) -> dict[str, tuple[int, ...]]:
        """The plans under a limited ``comms.model``, from each vehicle's own ``knowledge`` (agent
        order) and the messages it receives."""
        raise NotImplementedError


class LookaheadPlanner(Planner):
    """The single-vehicle n-step look-ahead tree of Section III (Eqs. 8-9), receding horizon.

    Each vehicle maximizes J_i = Σ_{j=0..n} P(D_i | x_i(jΔσ)) against the belief predicted j
    steps ahead. UAV children are the roll angles; UGV children its legal moves. On a team every
    vehicle plans alone, as if it were the only one.
    """

    name = "lookahead"

    def _plan(
        self, knowledge: TeamKnowledge, trees: dict[str, Tree], weights: np.ndarray
    ) -> dict[str, tuple[int, ...]]:
        plans = {}
        leaf_values = self._leaf_values(knowledge, trees, list(trees), weights, [])
        for agent, tree in trees.items():
            self.optimizations[agent] += 1
            path = self.model.best_path(
                self._kind(knowledge, agent), tree, weights, self.tie_break, leaf_values[agent]
            )
            plans[agent] = path.sequence
            self.action_values[agent] = path.first_values
        return plans

    def _plan_each(self, knowledge: list[VehicleKnowledge]) -> dict[str, tuple[int, ...]]:
        """Each vehicle alone on its own belief (it sends and reads no message)."""
        plans = {}
        for own, tie_break in zip(knowledge, self._vehicle_ties, strict=True):
            self.optimizations[own.agent] += 1
            tree = self.model.tree(own.kind, own.vehicle)
            path = self.model.best_path(own.kind, tree, self.model.predicted_beliefs(own), tie_break)
            plans[own.agent] = path.sequence
            self.action_values[own.agent] = path.first_values
        return plans


class IndependentPlanner(LookaheadPlanner):
    """Every vehicle maximizes its own return ignoring the others: the ablation that shows what
    coordination buys (two vehicles may well search the same place)."""

    name = "independent"


class GreedyPolicy(LookaheadPlanner):
    """One-step look-ahead: every vehicle takes the move with the best P(D) at the next step."""

    name = "greedy"

    def __init__(self, env: UrbanTrackingEnv, tie_break: str = "first", tie_tolerance: float = 0.0) -> None:
        super().__init__(env, 1, tie_break, tie_tolerance)


class AuctionPlanner(Planner):
    """Algorithm 1: the decentralized auction over the team (Eqs. 10-12).

    In round j every unassigned vehicle maximizes J(Θ_i | Θ_K) with the assigned paths Θ_K
    fixed and bids its value; the best bidder (ties: see ``tie_break``) is assigned its path. N
    rounds of at most N single-vehicle optimizations each, instead of one optimization over
    |Θ_i|^N joint paths; Theorem 1: J is at least half the joint optimum. ``rounds`` keeps the
    last decision's bids and winners. With a ``leaf_value``, each round scores the unassigned
    vehicles' leaves in one call against the round's residual weights and the assigned vehicles'
    leaf positions, and a bid is the path's return plus its leaf value.

    Under a limited ``comms.model`` the auction runs as messages over this step's links
    (:func:`baselines.auction.run_auction`): within each group that hears itself, every vehicle
    bids on its own belief given the plans it heard; ``rounds`` then holds one entry per winner
    (a round may have several when hearing is partial) with the bids as sent, and ``messages``
    and ``message_bytes`` count the sends. Under ``"full"`` they count the same protocol with
    every vehicle hearing every other: N(N+1)/2 bids and N plans.
    """

    name = "auction"

    def __init__(
        self,
        env: UrbanTrackingEnv,
        horizon: int = 3,
        tie_break: str = "first",
        tie_tolerance: float = 0.0,
        leaf_value: LeafValueModel | None = None,
    ) -> None:
        super().__init__(env, horizon, tie_break, tie_tolerance, leaf_value)
        self.rounds: list[AuctionRound] = []

    def _plan(
        self, knowledge: TeamKnowledge, trees: dict[str, Tree], weights: np.ndarray
    ) -> dict[str, tuple[int, ...]]:
        weights = weights.copy()
        assigned_value = 0.0
        unassigned = list(knowledge.agents)
        plans: dict[str, tuple[int, ...]] = {}
        self.rounds = []
        teammates: list[np.ndarray] = []
        while unassigned:
            leaf_values = self._leaf_values(knowledge, trees, unassigned, weights, teammates)
            best = {}
            for agent in unassigned:
                self.optimizations[agent] += 1
                best[agent] = self.model.best_path(
                    self._kind(knowledge, agent), trees[agent], weights, self.tie_break, leaf_values[agent]
                )
            winner = unassigned[self.tie_break.pick(np.array([best[a].value for a in unassigned]))]
            path = best[winner]
            self.rounds.append(
                AuctionRound({a: assigned_value + best[a].value for a in unassigned}, winner, path.sequence)
            )
            assigned_value += self.model.discount(
                self._kind(knowledge, winner), trees[winner], path.leaf, weights
            )
            if leaf_values[winner] is not None:
                assigned_value += float(leaf_values[winner][path.leaf])
                teammates.append(trees[winner].states[-1][path.leaf, :2])
            plans[winner] = path.sequence
            self.action_values[winner] = path.first_values
            unassigned.remove(winner)
        n = len(knowledge.agents)
        self.messages = n * (n + 1) // 2 + n
        self.message_bytes = n * (n + 1) // 2 * BID_BYTES + n * plan_bytes(self.horizon)
        return plans

    def _plan_each(self, knowledge: list[VehicleKnowledge]) -> dict[str, tuple[int, ...]]:
        """Algorithm 1 as messages over this step's links (see the class docstring)."""
        result = run_auction(self.model, knowledge, self.env.network(), self._vehicle_ties)
        agents = [own.agent for own in knowledge]
        self.messages, self.message_bytes = result.messages, result.message_bytes
        self.rounds = [
            AuctionRound({agents[i]: value for i, value in bids.items()}, agents[w], result.sequences[w])
            for bids, winners in result.rounds
            for w in winners
        ]
        for agent, bidder, path in zip(agents, result.bidders, result.paths, strict=True):
            self.optimizations[agent] = bidder.optimizations
            self.action_values[agent] = path.first_values
        return dict(zip(agents, result.sequences, strict=True))


class CentralizedPlanner(Planner):
    """The exhaustive joint optimum of J over all vehicles' trees at once (for small teams).

    It scores every combination of the vehicles' legal leaves (at most Π_i A_i^n joint paths) in
    one kernel, in ``itertools.product`` order of the vehicles' leaves (ties: see ``tie_break``). A
    team whose joint tree has more than ``max_joint_paths`` (default 200,000) is refused at
    construction.
    """

    name = "centralized"

    def __init__(
        self,
        env: UrbanTrackingEnv,
        horizon: int = 3,
        max_joint_paths: int = 200_000,
        tie_break: str = "first",
        tie_tolerance: float = 0.0,
    ) -> None:
        super().__init__(env, horizon, tie_break, tie_tolerance)
        if self.limited:
            raise ValueError(
                f"the centralized planner optimizes the team's plans on one shared belief: it needs "
                f"comms.model='full', got {env.config.comms.model!r} (use the auction or the independent planner)"
            )
        sizes = [env.action_space(agent).n ** horizon for agent in env.possible_agents]
        self.joint_paths = int(np.prod(sizes, dtype=object))
        if self.joint_paths > max_joint_paths:
            raise ValueError(
                f"the centralized planner would score {self.joint_paths:,} joint paths "
                f"({' x '.join(str(s) for s in sizes)} for {len(sizes)} vehicles, horizon {horizon}), "
                f"more than max_joint_paths={max_joint_paths:,}: use the auction planner or a smaller team"
            )
        #: Joint paths scored by the last ``plan`` call (it runs no single-vehicle optimization).
        self.evaluations = 0
        #: J of the last plan (NaN before the first).
        self.best_value = float("nan")

    def _plan(
        self, knowledge: TeamKnowledge, trees: dict[str, Tree], weights: np.ndarray
    ) -> dict[str, tuple[int, ...]]:
        agents = list(knowledge.agents)
        leaves = [np.flatnonzero(trees[agent].legal[-1]) for agent in agents]
        values = self.model.joint_values(
            [self._kind(knowledge, agent) for agent in agents], [trees[a] for a in agents], leaves, weights
        )
        self.evaluations = len(values)
        self.best_value = float(values.max())
        choice = np.unravel_index(self.tie_break.pick(values), [len(leaf) for leaf in leaves])
        return {
            agent: trees[agent].sequence(int(leaf[k]))
            for agent, leaf, k in zip(agents, leaves, choice, strict=True)
        }


@dataclass(frozen=True)
class PlannerOptions:
    """The tree planners' options of a run (the command line's ``--horizon``, ``--tie-break``,
    ``--tie-tolerance``).

    Each option goes to every policy whose factory has a parameter of that name (see
    :meth:`for_policy`): all the tree planners take ``tie_break`` and ``tie_tolerance``, all but
    greedy (whose horizon is 1) ``horizon``; the other policies take none of them.

    Attributes:
        horizon: look-ahead steps n, or None for each planner's own (3; greedy's is always 1).
        tie_break: "first" or "random" (:class:`~baselines.planning.TieBreak`).
        tie_tolerance: values within this of the best count as tied (>= 0).
    """

    horizon: int | None = None
    tie_break: str = "first"
    tie_tolerance: float = 0.0

    def for_policy(self, spec: str) -> dict[str, Any]:
        """The keyword options these give the policy of ``spec`` (those its factory names)."""
        options: dict[str, Any] = {"tie_break": self.tie_break, "tie_tolerance": self.tie_tolerance}
        if self.horizon is not None:
            options["horizon"] = self.horizon
        return accepted_options(spec, options)
