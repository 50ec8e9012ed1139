"""The planner's own look-ahead trees at one real decision (the paper's Figs. 4 and 5).

The paper draws a two-step tree for the UAV (Fig. 4: three roll angles) and for the UGV (Fig. 5:
the road graph's neighbours). Here the trees are the auction planner's (Algorithm 1) at one
decision of a real episode, with the planner's own horizon and branching (3 steps; 5 roll angles,
stay and 4 road moves): every node at the vehicle's predicted pose, every legal leaf with its
return, and the path the auction chose.

The return of a leaf is the bid that path would have made in the round its vehicle won:
J(Θ_K ∪ {Θ_i}) (Eq. 12), with Θ_K the paths of the vehicles assigned in earlier rounds held
fixed; its largest value over the legal leaves is the round's winning bid. It is computed from
the planner's :class:`~baselines.planning.ReturnModel` against the residual weights of that
round, the search the auction itself runs.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.colors import Normalize

from baselines.figures import DPI, draw_belief
from baselines.policies import AuctionPlanner
from tracking_env.config import Config
from tracking_env.env import UrbanTrackingEnv
from tracking_env.vehicles import UGV_ACTION_NAMES
from tracking_env.world import World

#: Width of the figure (inches) and height per vehicle row.
TREE_WIDTH = 14.0
TREE_ROW_HEIGHT = 5.2
#: Lowest belief the map panels' log colour scale shows.
TREE_BELIEF_FLOOR = 1e-4


@dataclass(frozen=True)
class VehicleTree:
    """One vehicle's look-ahead tree at a decision.

    Attributes:
        agent, kind: the vehicle.
        round: the auction round it won (0 first).
        actions: (A,) the name of each action (roll angles in degrees, UGV moves).
        positions: (M, 2) float64 (north, east) m of every node, depth by depth (M = Σ_j A**j).
        level: (n+2,) int64 the nodes of depth j are ``level[j]:level[j+1]``.
        legal: (A**n,) bool every move to the leaf was legal.
        leaf_j: (A**n,) float64 J(Θ_K ∪ {leaf}) of each leaf (NaN where not legal).
        fixed_j: J(Θ_K), the return of the paths fixed in earlier rounds (0 in the first round);
            ``leaf_j - fixed_j`` is what the leaf's path adds to them.
        chosen: the leaf the auction assigned.
        bid: the vehicle's winning bid, J(Θ_K ∪ {chosen}).
    """

    agent: str
    kind: str
    round: int
    actions: tuple[str, ...]
    positions: np.ndarray
    level: np.ndarray
    legal: np.ndarray
    leaf_j: np.ndarray
    fixed_j: float
    chosen: int
    bid: float

    @property
    def horizon(self) -> int:
        return len(self.level) - 2

    def sequence(self, leaf: int) -> tuple[int, ...]:
        """The action indices (length n) that reach ``leaf``."""
        digits = []
        for _ in range(self.horizon):
            leaf, action = divmod(leaf, len(self.actions))
            digits.append(action)
        return tuple(reversed(digits))

    def path(self, leaf: int) -> np.ndarray:
        """(n+1,) int64 flat node indices from the root to ``leaf``."""
        a = len(self.actions)
        return np.array(
            [self.level[d] + leaf // a ** (self.horizon - d) for d in range(self.horizon + 1)], dtype=np.int64
        )


@dataclass(frozen=True)
class TreeDecision:
    """The auction's trees at one decision of an episode.

    Attributes:
        scenario, seed: the episode.
        step: env steps taken before the decision; ``time_s`` = step · dt.
        time_s: the decision's time (s).
        trees: one per vehicle, in auction order (the first winner first).
        belief: (rows, cols) float64 the belief's marginal at the decision.
        target: (2,) float64 (north, east) of the true target (never seen by the planner).
        first_detection_s: the episode's first detection so far (s), None before it.
    """

    scenario: str
    seed: int
    step: int
    time_s: float
    trees: tuple[VehicleTree, ...]
    belief: np.ndarray
    target: np.ndarray
    first_detection_s: float | None


def tree_decision(
    config: Config, seed: int, step: int = 0, scenario: str = "", horizon: int = 3
) -> tuple[TreeDecision, World]:
    """Play an episode of the auction planner for ``step`` steps and take its next decision's
    trees apart.

    Raises:
        ValueError: ``step`` outside [0, the episode's steps).
    """
    env = UrbanTrackingEnv(config=config)
    planner = AuctionPlanner(env, horizon=horizon)
    planner.reset(seed)
    observations, infos = env.reset(seed=seed)
    if isinstance(step, bool) or not isinstance(step, int) or not 0 <= step < config.max_steps:
        raise ValueError(
            f"step={step!r} is not a decision of this episode: expected 0 .. {config.max_steps - 1}"
        )
    info = infos[env.possible_agents[0]]
    for _ in range(step):
        observations, _, _, _, infos = env.step(planner.act(observations))
        info = next(iter(infos.values()))
    plans = planner.plan(observations)
    knowledge = env.team_knowledge()
    model = planner.model
    weights = model.predicted_beliefs(knowledge)
    trees = model.trees(knowledge)
    assigned = 0.0
    vehicles = []
    for number, auction_round in enumerate(planner.rounds):
        agent = auction_round.winner
        kind = knowledge.kinds[knowledge.agents.index(agent)]
        tree = trees[agent]
        leaves = np.arange(len(tree.states[-1]))
        legal = tree.legal[-1].copy()
        leaf_j = assigned + model.joint_values([kind], [tree], [leaves], weights)
        leaf_j[~legal] = np.nan
        chosen = tree.leaf_of(plans[agent])
        fixed = assigned
        assigned += model.discount(kind, tree, chosen, weights)
        vehicles.append(
            VehicleTree(
                agent=agent,
                kind=kind,
                round=number,
                actions=_action_names(config, kind, tree.n_actions),
                positions=np.ascontiguousarray(tree.nodes.states[:, :2]),
                level=tree.nodes.level.copy(),
                legal=legal,
                leaf_j=leaf_j,
                fixed_j=fixed,
                chosen=chosen,
                bid=float(auction_round.bids[agent]),
            )
        )
    first = info["first_detection_s"]
    decision = TreeDecision(
        scenario=scenario,
        seed=seed,
        step=step,
        time_s=step * config.dt_s,
        trees=tuple(vehicles),
        belief=env.world.belief.marginal(env.world_state.belief),
        target=np.asarray(info["target_position"], dtype=np.float64),
        first_detection_s=float(first) if math.isfinite(first) else None,
    )
    world = env.world
    env.close()
    return decision, world


def _action_names(config: Config, kind: str, n_actions: int) -> tuple[str, ...]:
    if kind == "uav":
        return tuple(f"{angle:+g}°" for angle in config.uav.roll_angles_deg)
    return UGV_ACTION_NAMES[:n_actions]


def tree_summary(decision: TreeDecision) -> dict:
    """The decision as plain data: per vehicle its round, bid, chosen actions and every legal
    leaf's actions and J (for ``tree.json``)."""
    vehicles = []
    for tree in decision.trees:
        leaves = [
            {
                "actions": [tree.actions[a] for a in tree.sequence(leaf)],
                "j": float(tree.leaf_j[leaf]),
                "gain": float(tree.leaf_j[leaf] - tree.fixed_j),
            }
            for leaf in np.flatnonzero(tree.legal).tolist()
        ]
        vehicles.append(
            {
                "agent": tree.agent,
                "kind": tree.kind,
                "auction_round": tree.round,
                "bid": tree.bid,
                "fixed_j": tree.fixed_j,
                "chosen": [tree.actions[a] for a in tree.sequence(tree.chosen)],
                "legal_leaves": len(leaves),
                "leaves": leaves,
            }
        )
    return {
        "scenario": decision.scenario,
        "seed": decision.seed,
        "step": decision.step,
        "time_s": decision.time_s,
        "first_detection_s": decision.first_detection_s,
        "vehicles": vehicles,
    }


def tree_plot(decision: TreeDecision, world: World, path: Path) -> None:
    """One row per vehicle (auction order): on the left its tree over the map (belief on a log
    scale, buildings, nodes at the predicted poses joined parent to child, legal leaves coloured
    by J, the chosen path in black); on the right the same tree as a diagram (depth down, the
    first moves labelled) over the J of every legal leaf, the chosen one marked."""
    rows = len(decision.trees)
    fig = plt.figure(figsize=(TREE_WIDTH, TREE_ROW_HEIGHT * rows), dpi=DPI, layout="constrained")
    panels = fig.add_gridspec(rows, 2, width_ratios=(1.0, 1.9))
    for r, tree in enumerate(decision.trees):
        _map_panel(fig.add_subplot(panels[r, 0]), decision, world, tree)
        right = panels[r, 1].subgridspec(2, 1, height_ratios=(1.6, 1.0), hspace=0.0)
        diagram = fig.add_subplot(right[0])
        bars = fig.add_subplot(right[1], sharex=diagram)
        _diagram_panel(diagram, bars, tree)
    first = (
        "before the first detection"
        if decision.first_detection_s is None
        else f"first detection at {decision.first_detection_s:g} s"
    )
    fig.suptitle(
        f"{decision.scenario} seed {decision.seed}: the auction planner's look-ahead trees at t = "
        f"{decision.time_s:g} s ({first}); J = Eq. 12 with the earlier rounds' paths fixed",
        fontsize=11,
    )
    fig.savefig(path, dpi=DPI)
    plt.close(fig)


def _map_panel(ax: plt.Axes, decision: TreeDecision, world: World, tree: VehicleTree) -> None:
    ax.set_facecolor("black")
    draw_belief(ax, decision.belief, world.city, TREE_BELIEF_FLOOR)
    positions, level, a = tree.positions, tree.level, len(tree.actions)
    reachable = np.zeros(len(positions), dtype=bool)
    for leaf in np.flatnonzero(tree.legal):
        reachable[tree.path(int(leaf))] = True
    for depth in range(tree.horizon):
        for child in range(level[depth + 1], level[depth + 2]):
            parent = level[depth] + (child - level[depth + 1]) // a
            if reachable[child]:
                ax.plot(*positions[[parent, child]][:, ::-1].T, color="0.85", lw=0.6, zorder=2)
    # Leaves that end at the same pose overlap: the better ones are drawn over the others.
    leaves = np.flatnonzero(tree.legal)
    leaves = leaves[np.argsort(tree.leaf_j[leaves], kind="stable")]
    gains = tree.leaf_j[leaves] - tree.fixed_j
    leaf_nodes = level[-2] + leaves
    dots = ax.scatter(
        positions[leaf_nodes, 1],
        positions[leaf_nodes, 0],
        c=gains,
        norm=Normalize(float(gains.min()), float(gains.max())),
        cmap="viridis",
        s=18,
        zorder=3,
        edgecolors="none",
    )
    chosen = positions[tree.path(tree.chosen)]
    ax.plot(chosen[:, 1], chosen[:, 0], "k-", lw=2.2, zorder=4)
    ax.plot(chosen[:, 1], chosen[:, 0], "ko", ms=4, zorder=4)
    ax.plot(positions[0, 1], positions[0, 0], "wo", mec="k", ms=8, zorder=5, label=f"{tree.agent} now")
    ax.plot(*decision.target[::-1], "*", ms=14, mfc="none", mec="gold", mew=1.6, zorder=5, label="target")
    span = np.abs(positions - positions[0]).max() + 25.0
    ax.set_xlim(positions[0, 1] - span, positions[0, 1] + span)
    ax.set_ylim(positions[0, 0] - span, positions[0, 0] + span)
    ax.set_aspect("equal")
    ax.set_xlabel("east (m)", fontsize=8)
    ax.set_ylabel("north (m)", fontsize=8)
    ax.tick_params(labelsize=7)
    ax.legend(loc="lower left", fontsize=7, framealpha=0.8)
    ax.set_title(
        f"{tree.agent} ({tree.kind}), auction round {tree.round + 1}: nodes at its predicted poses",
        fontsize=9,
    )
    ax.figure.colorbar(dots, ax=ax, shrink=0.7, label=_gain_label(tree))


def _diagram_panel(diagram: plt.Axes, bars: plt.Axes, tree: VehicleTree) -> None:
    a, n = len(tree.actions), tree.horizon
    leaves = np.flatnonzero(tree.legal)
    # Legal leaves side by side in action order; an inner node sits above the middle of its own.
    x = np.full(len(tree.positions), np.nan)
    x[tree.level[-2] + leaves] = np.arange(len(leaves))
    for depth in range(n - 1, -1, -1):
        for node in range(tree.level[depth], tree.level[depth + 1]):
            first = tree.level[depth + 1] + (node - tree.level[depth]) * a
            children = x[first : first + a]
            if np.isfinite(children).any():
                x[node] = np.nanmean(children)
    chosen = set(tree.path(tree.chosen).tolist())
    for depth in range(n):
        for child in range(tree.level[depth + 1], tree.level[depth + 2]):
            parent = tree.level[depth] + (child - tree.level[depth + 1]) // a
            if not np.isfinite(x[child]):
                continue
            on_path = child in chosen and parent in chosen
            diagram.plot(
                [x[parent], x[child]],
                [depth, depth + 1],
                color="k" if on_path else "0.7",
                lw=2.2 if on_path else 0.6,
                zorder=3 if on_path else 2,
            )
            if depth == 0:
                diagram.annotate(
                    tree.actions[child - tree.level[1]],
                    ((x[parent] + x[child]) / 2.0, 0.5),
                    fontsize=8,
                    ha="center",
                    va="center",
                    backgroundcolor="w",
                )
    diagram.set_ylim(n + 0.3, -0.3)
    diagram.set_yticks(range(n + 1), [f"t + {d}Δσ" for d in range(n + 1)], fontsize=7)
    diagram.tick_params(axis="x", bottom=False, labelbottom=False)
    diagram.set_title(
        f"{len(leaves)} legal leaves of {a**n}; chosen: "
        f"{', '.join(tree.actions[s] for s in tree.sequence(tree.chosen))} (J = {tree.bid:.3f})",
        fontsize=9,
    )
    values = tree.leaf_j[leaves] - tree.fixed_j
    colours = ["k" if leaf == tree.chosen else "tab:blue" for leaf in leaves]
    bars.bar(np.arange(len(leaves)), values, width=0.8, color=colours)
    low = float(values.min())
    bars.set_ylim(max(0.0, low - 0.1 * (float(values.max()) - low + 1e-9)), None)
    bars.set_ylabel(_gain_label(tree), fontsize=8)
    bars.set_xlabel("legal leaves, in action order (the chosen one black)", fontsize=8)
    bars.tick_params(labelsize=7)
    bars.set_xlim(-1, len(leaves))


def _gain_label(tree: VehicleTree) -> str:
    """What the leaf colours and bars show: J itself in the first round, the gain over the fixed
    paths after it."""
    return "J of the leaf" if tree.round == 0 else f"J of the leaf - {tree.fixed_j:.3f} (fixed paths)"


def check_decision(decision: TreeDecision, tolerance: float = 1e-9) -> Sequence[str]:
    """Consistency of a decision with the auction: for each vehicle the chosen leaf is legal and
    its J is the round's bid and the largest over the legal leaves. Returns what fails (empty:
    nothing)."""
    problems = []
    for tree in decision.trees:
        best = float(np.nanmax(tree.leaf_j))
        if not tree.legal[tree.chosen]:
            problems.append(f"{tree.agent}: the chosen leaf is not legal")
        elif abs(tree.leaf_j[tree.chosen] - tree.bid) > tolerance or abs(best - tree.bid) > tolerance:
            problems.append(
                f"{tree.agent}: chosen J {tree.leaf_j[tree.chosen]!r}, best {best!r}, bid {tree.bid!r}"
            )
    return problems
