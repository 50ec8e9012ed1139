"""Algorithm 1 as messages between vehicles: the auction over the links that exist.

Under a limited ``comms.model`` (:mod:`tracking_env.comms`) no process sees the whole team.
Each vehicle is a :class:`Bidder` that holds what it knows (its own state and its own belief,
:class:`~tracking_env.world.VehicleKnowledge`) and the messages it has received, and nothing
else; the map and the sensor and motion models (the :class:`~baselines.planning.ReturnModel`)
are known to all. :func:`run_auction` plays the rounds of Algorithm 1 over a
:class:`~tracking_env.comms.Network`, which carries each message to the vehicles that hear its
sender this step:

1. every vehicle not yet assigned finds its best path against its own weights (its predicted
   belief, discounted by the plans it has heard) and broadcasts its value as a
   :class:`~tracking_env.comms.Bid`;
2. each of them compares its own bid with those it heard this round: the best (ties: the first
   bidder in agent order) wins in its own eyes; a winner fixes its path and broadcasts it as a
   :class:`~tracking_env.comms.Plan` (the poses of its path);
3. a vehicle that hears a plan discounts its weights by it (Eq. 12's residual weights,
   :meth:`~baselines.planning.ReturnModel.discount_poses`).

Rounds repeat until every vehicle has won one. Within a group where everyone hears everyone,
this is Algorithm 1 played by each member on its own belief: with one shared belief (every
link up) the decisions are those of the centralized loop, bit for bit. Groups that cannot hear
each other plan apart, and a vehicle that hears nobody wins the first round alone with its own
best path: the independent planner on its own belief. Where hearing is partial (no relay,
losses) two vehicles that do not hear each other may both win a round; the one whose bid is the
highest of all wins in any case, so the rounds end within N. This is the consensus-free core of
the consensus-based auctions of Choi, Brunet and How (IEEE T-RO 2009): agreement on a winner
needs no consensus phase where every bid reaches every bidder, and under partial hearing each
vehicle acts on the winners it knows of.

The bidders compare bids exactly (a ``tie_tolerance`` applies to each vehicle's choice of path,
not to the comparison of bids, whose termination it would otherwise not guarantee) and break
ties between bids by agent order.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from baselines.planning import PathValue, ReturnModel, TieBreak, Tree
from tracking_env.comms import Bid, Message, Network, Plan
from tracking_env.world import VehicleKnowledge


class Bidder:
    """One vehicle's side of the auction: its own knowledge and the messages it has received.

    Args:
        model: the map, sensor and motion models (shared knowledge, no vehicle's state).
        knowledge: this vehicle's own state and belief.
        tie_break: how this vehicle decides between equally good paths of its own tree.
    """

    def __init__(self, model: ReturnModel, knowledge: VehicleKnowledge, tie_break: TieBreak) -> None:
        self.model = model
        self.knowledge = knowledge
        self.index = knowledge.index
        self.kind = knowledge.kind
        self.tie_break = tie_break
        #: (n+1, rows, cols) float64 its predicted belief, discounted by the plans it heard.
        self.weights = model.predicted_beliefs(knowledge)
        self.tree: Tree = model.tree(knowledge.kind, knowledge.vehicle)
        #: Its best path in the current round, and the path it won (None before it wins).
        self.best: PathValue | None = None
        self.assigned: PathValue | None = None
        #: The round it won (0 before).
        self.won_round = 0
        #: Single-vehicle tree optimizations it ran.
        self.optimizations = 0
        #: Every message it received, in order.
        self.inbox: list[Message] = []

    def bid(self, round_: int) -> Bid:
        """Its bid of round ``round_``: the value of its best path against its weights."""
        self.optimizations += 1
        self.best = self.model.best_path(self.kind, self.tree, self.weights, self.tie_break)
        return Bid(self.index, round_, self.best.value)

    def receive(self, message: Message) -> None:
        """Keep a message; a plan of a teammate discounts its weights while it is unassigned."""
        self.inbox.append(message)
        if isinstance(message, Plan) and self.assigned is None:
            self.model.discount_poses(message.kind, message.positions, self.weights)

    def settle(self, round_: int) -> Plan | None:
        """Whether it won round ``round_`` against the bids of that round it heard: if so it fixes
        its path and returns the plan it broadcasts."""
        assert self.best is not None
        heard = [m for m in self.inbox if isinstance(m, Bid) and m.round == round_]
        bids = sorted([*heard, Bid(self.index, round_, self.best.value)], key=lambda m: m.sender)
        values = np.array([m.value for m in bids])
        if bids[int(np.argmax(values))].sender != self.index:
            return None
        self.assigned, self.won_round = self.best, round_
        return Plan(self.index, round_, self.kind, self.model.path_poses(self.tree, self.best.leaf))


@dataclass
class AuctionResult:
    """What one decision of the auction over the links did.

    Attributes:
        sequences: each vehicle's action sequence (length n), in agent order.
        paths: each vehicle's won path.
        rounds: per round, the bids sent (sender index -> value) and the winners, in agent order.
        messages, message_bytes: the sends and bytes of the bids and plans.
        bidders: the vehicles' bidders (their inboxes, optimizations and won rounds).
    """

    sequences: list[tuple[int, ...]]
    paths: list[PathValue]
    rounds: list[tuple[dict[int, float], tuple[int, ...]]] = field(default_factory=list)
    messages: int = 0
    message_bytes: int = 0
    bidders: list[Bidder] = field(default_factory=list)


def run_auction(
    model: ReturnModel,
    knowledge: Sequence[VehicleKnowledge],
    network: Network,
    tie_breaks: Sequence[TieBreak],
) -> AuctionResult:
    """Algorithm 1 over ``network`` among the vehicles of ``knowledge`` (agent order, one each),
    each bidding with its own knowledge and the messages it received (see the module docstring)."""
    bidders = [Bidder(model, k, t) for k, t in zip(knowledge, tie_breaks, strict=True)]
    result = AuctionResult([], [], bidders=bidders)
    round_ = 0
    while any(b.assigned is None for b in bidders):
        round_ += 1
        active = [b for b in bidders if b.assigned is None]
        bids = [b.bid(round_) for b in active]
        for bid in bids:
            for receiver in network.broadcast(bid):
                bidders[receiver].receive(bid)
        plans = [plan for b in active if (plan := b.settle(round_)) is not None]
        for plan in plans:
            for receiver in network.broadcast(plan):
                bidders[receiver].receive(plan)
        result.rounds.append(({m.sender: m.value for m in bids}, tuple(p.sender for p in plans)))
    for b in bidders:
        assert b.assigned is not None
        result.paths.append(b.assigned)
        result.sequences.append(b.assigned.sequence)
    result.messages, result.message_bytes = network.messages, network.bytes
    return result
