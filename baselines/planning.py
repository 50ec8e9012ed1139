"""Look-ahead trees and the joint return of the paper's planners (Sections III-IV).

A vehicle's look-ahead tree over ``horizon`` steps has ``A**j`` nodes at depth j (A its action
count); node k of depth j is reached by the action sequence whose base-A digits are k. The
return of a team's plans is Eq. 12 discretized as in Eq. 8:

    J(Θ_I) = Σ_{j=0..n} Σ_x b_j(x) (1 - Π_{i∈I} (1 - P_D(x_i(jΔσ), x)))

with b_j the belief predicted j steps ahead without measurements. For a set K of vehicles
whose plans are fixed, J(Θ_K ∪ {i}) = J(Θ_K) + Σ_j Σ_x P_D(x_i(jΔσ), x) w_j(x) with the
*residual weights* w_j = b_j Π_{k∈K} (1 - P_D(x_k(jΔσ), ·)). So every auction bid and every
single-vehicle plan is the same search: the best path of one tree against weights.

P_D at a tree node is taken from the precomputed table of the sensor model (the sensor at
its cell centre, the paper's "precomputed for each pair of x_i and x_T"); a node off the grid
but within camera reach of it uses the exact map of its cell centre, computed once and kept. A whole tree level is scored with one
batched gather and contraction.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

from tracking_env.grid import multiply_window, window_dot
from tracking_env.world import TeamKnowledge, World

#: How a planner picks among options of equal value (:class:`TieBreak`).
TIE_BREAKS: tuple[str, ...] = ("first", "random")


class TieBreak:
    """How a planner picks one of several options (paths, bidders, joint plans) of equal value.

    The paper does not say. Options whose value lies within ``tolerance`` of the best count as
    tied; ``rule="first"`` takes the first of them in the order they are listed (a tree's
    leaves in action order, the team in agent order), ``rule="random"`` one uniformly at
    random from a stream seeded by :meth:`reset`. The default, the first at tolerance 0, is
    ``argmax``: what the planners did before the option existed.

    Args:
        rule: one of :data:`TIE_BREAKS`.
        tolerance: values at least ``best - tolerance`` are tied (units of the return J, a sum
            of detection probabilities), finite and >= 0.
    """

    def __init__(self, rule: str = "first", tolerance: float = 0.0) -> None:
        if rule not in TIE_BREAKS:
            raise ValueError(f"tie_break={rule!r} is not allowed: expected one of {TIE_BREAKS}")
        if (
            isinstance(tolerance, bool)
            or not isinstance(tolerance, (int, float))
            or not 0.0 <= tolerance < float("inf")
        ):
            raise ValueError(f"tie_tolerance={tolerance!r} is not allowed: expected a finite number >= 0")
        self.rule = rule
        self.tolerance = float(tolerance)
        self.rng = np.random.default_rng()

    def reset(self, seed: int | None = None) -> None:
        """Seed the stream of ``rule="random"`` (None: fresh entropy)."""
        self.rng = np.random.default_rng(seed)

    def pick(self, values: np.ndarray) -> int:
        """Index of the chosen best of the (M,) ``values`` (-inf marks options not allowed)."""
        best = values.max()
        if not np.isfinite(best):
            return int(np.argmax(values))
        ties = np.flatnonzero(values >= best - self.tolerance)
        if self.rule == "first" or len(ties) == 1:
            return int(ties[0])
        return int(ties[self.rng.integers(len(ties))])


@dataclass(frozen=True)
class Tree:
    """One vehicle's look-ahead tree.

    Attributes:
        states: per depth j = 0..n, (A**j, S) vehicle states.
        legal: per depth, (A**j,) bool: every move on the way there was legal (a road UGV's
            legal children are the centres of its neighbouring road cells, the paper's Fig. 5;
            a free UGV's moves into buildings are pruned; UAV moves are always legal).
        n_actions: A.
    """

    states: tuple[np.ndarray, ...]
    legal: tuple[np.ndarray, ...]
    n_actions: int

    @property
    def horizon(self) -> int:
        return len(self.states) - 1

    def sequence(self, leaf: int) -> tuple[int, ...]:
        """The action sequence (length n) reaching leaf index ``leaf``."""
        digits = []
        for _ in range(self.horizon):
            leaf, action = divmod(leaf, self.n_actions)
            digits.append(action)
        return tuple(reversed(digits))

    def leaf_of(self, sequence: tuple[int, ...]) -> int:
        """The leaf index reached by an action sequence of length n."""
        leaf = 0
        for action in sequence:
            leaf = leaf * self.n_actions + action
        return leaf

    def node(self, depth: int, leaf: int) -> int:
        """Index at ``depth`` of the ancestor of ``leaf``."""
        return leaf // self.n_actions ** (self.horizon - depth)


@dataclass(frozen=True, eq=False)
class PathValue:
    """The best path of one tree against weights: its return and actions.

    Attributes:
        value: the path's return (units of J, a sum of detection probabilities).
        sequence: its actions (length n).
        leaf: its leaf index.
        first_values: (A,) float64, for each first action the return of the best legal path
            that starts with it (-inf where none is legal); ``value`` is their maximum.
    """

    value: float
    sequence: tuple[int, ...]
    leaf: int
    first_values: np.ndarray


class ReturnModel:
    """Trees, predicted beliefs and detection values of one world, for planners.

    Args:
        world: the env's world (map, sensor tables, motion models).
        horizon: look-ahead steps n (the paper: 3).
    """

    MAX_CACHED_TREES = 4096

    def __init__(self, world: World, horizon: int) -> None:
        if isinstance(horizon, bool) or not isinstance(horizon, int) or horizon < 1:
            raise ValueError(f"horizon={horizon!r} is not allowed: expected an integer >= 1")
        self.world = world
        self.horizon = horizon
        self.grid = world.city.grid
        self.tables = {kind: world.sensors.pd_table(kind) for kind in sorted(set(world.kinds))}
        self.radius = {kind: (table.shape[-1] - 1) // 2 for kind, table in self.tables.items()}
        #: Zero padding of the weights: enough for a window centred up to its radius off the grid.
        self.pad = 2 * max(self.radius.values())
        self._ugv_trees: dict[tuple[int, int], Tree] = {}
        self._extended: dict[str, np.ndarray] = {}
        self._ready: dict[str, np.ndarray] = {}
        rows, cols = self.grid.shape
        for kind, table in self.tables.items():
            radius = self.radius[kind]
            extended = np.zeros((rows + 2 * radius, cols + 2 * radius, *table.shape[1:]), dtype=table.dtype)
            extended[radius : radius + rows, radius : radius + cols] = table.reshape(
                rows, cols, *table.shape[1:]
            )
            ready = np.zeros(extended.shape[:2], dtype=bool)
            ready[radius : radius + rows, radius : radius + cols] = True
            self._extended[kind], self._ready[kind] = extended, ready

    # ------------------------------------------------------------------ trees
    def tree(self, kind: str, state: np.ndarray) -> Tree:
        """Expand the look-ahead tree of a vehicle from its current state.

        A UGV's tree depends only on its position (its camera sees all around and its moves do
        not depend on its heading), and UGVs live on road cell centres (or, moving freely, on a
        lattice of move lengths), so UGV trees are kept by position (at most
        :attr:`MAX_CACHED_TREES`).
        """
        if kind != "ugv":
            return self._expand(kind, state)
        key = (round(float(state[0]) * 1e6), round(float(state[1]) * 1e6))
        tree = self._ugv_trees.get(key)
        if tree is None:
            tree = self._expand(kind, state)
            if len(self._ugv_trees) >= self.MAX_CACHED_TREES:
                del self._ugv_trees[next(iter(self._ugv_trees))]
            self._ugv_trees[key] = tree
        return tree

    def _expand(self, kind: str, state: np.ndarray) -> Tree:
        dynamics = self.world.dynamics[kind]
        n_actions = dynamics.n_actions
        dt = self.world.config.dt_s
        states = [np.asarray(state, dtype=np.float64)[None]]
        legal = [np.ones(1, dtype=bool)]
        actions = np.arange(n_actions)
        for _ in range(self.horizon):
            parents = states[-1]
            masks = dynamics.action_mask(parents)
            children = dynamics.step(
                np.repeat(parents, n_actions, axis=0), np.tile(actions, len(parents)), dt
            )
            states.append(children)
            legal.append(np.repeat(legal[-1], n_actions) & masks.reshape(-1))
        return Tree(tuple(states), tuple(legal), n_actions)

    def predicted_beliefs(self, knowledge: TeamKnowledge) -> np.ndarray:
        """(n+1, rows, cols) float64 marginals of the belief predicted 0..n steps ahead (summed in
        float64 whatever the belief's precision, so the scores are float64 sums)."""
        stack = self.world.belief.predict_many(knowledge.belief, self.horizon)
        return stack.sum(axis=1, dtype=np.float64)

    # ------------------------------------------------------------------ detection values
    def padded(self, weights: np.ndarray) -> np.ndarray:
        """Weights (..., rows, cols) zero-padded by :attr:`pad` cells on each side, for scoring."""
        width = [(0, 0)] * (weights.ndim - 2) + [(self.pad, self.pad)] * 2
        return np.pad(weights, width)

    def node_values(self, kind: str, states: np.ndarray, padded: np.ndarray) -> np.ndarray:
        """(M,) Σ_x P_D(x_node, x) w(x) for (M, S) node states against padded weights
        (see :meth:`padded`): one gather of every node's window and one contraction."""
        rows, cols, seen = self._cells(kind, states)
        values = np.zeros(len(states))
        if seen.any():
            radius = self.radius[kind]
            size = 2 * radius + 1
            r, c = rows[seen], cols[seen]
            tables = self._tables(kind, r, c)
            offset = self.pad - radius
            windows = sliding_window_view(padded, (size, size))[r + offset, c + offset]
            values[seen] = np.einsum("mij,mij->m", tables, windows, optimize=False)
        return values

    def node_window(self, kind: str, state: np.ndarray) -> tuple[int, int, np.ndarray]:
        """(r0, c0, window) P_D of a sensor at one node, as :meth:`node_values` scores it."""
        rows, cols, seen = self._cells(kind, np.asarray(state)[None])
        radius = self.radius[kind]
        r, c = int(rows[0]), int(cols[0])
        if not seen[0]:
            return r - radius, c - radius, np.zeros((2 * radius + 1, 2 * radius + 1))
        return r - radius, c - radius, self._tables(kind, rows, cols)[0].astype(np.float64)

    def _cells(self, kind: str, states: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Cells (row, col) of (M, S) node states and whether each camera can see into the grid
        (its cell is on the grid or at most the window radius off it)."""
        cell = self.grid.cell_size_m
        rows = np.floor(states[:, 0] / cell + self.grid.rows / 2.0).astype(np.int64)
        cols = np.floor(states[:, 1] / cell + self.grid.cols / 2.0).astype(np.int64)
        radius = self.radius[kind]
        seen = (
            (rows >= -radius)
            & (rows < self.grid.rows + radius)
            & (cols >= -radius)
            & (cols < self.grid.cols + radius)
        )
        return rows, cols, seen

    def _tables(self, kind: str, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
        """(M, W, W) P_D windows of sensors at the centres of cells (rows, cols), which may lie up
        to the window radius off the grid: the sensor model's table on the grid, and off it the
        exact window of the cell centre, computed the first time it is needed."""
        radius = self.radius[kind]
        er, ec = rows + radius, cols + radius
        ready = self._ready[kind]
        missing = ~ready[er, ec]
        if missing.any():
            for r, c in set(zip(rows[missing].tolist(), cols[missing].tolist(), strict=True)):
                north, east = self.grid.centre_of(r, c)
                r0, c0, window = self.world.sensors.pd_window(kind, float(north), float(east))
                assert (r0, c0) == (r - radius, c - radius)
                self._extended[kind][r + radius, c + radius] = window
                ready[r + radius, c + radius] = True
        return self._extended[kind][er, ec]

    # ------------------------------------------------------------------ search
    def best_path(
        self, kind: str, tree: Tree, weights: np.ndarray, tie_break: TieBreak | None = None
    ) -> PathValue:
        """For (n+1, rows, cols) weights, the legal path maximizing Σ_j Σ_x P_D(x_j, x) w_j(x) over the tree (dynamic programming
        over depths: the value of a leaf is the sum of its ancestors' node values); equal
        paths are decided by ``tie_break`` (default: the first leaf)."""
        padded = self.padded(weights)
        total = np.zeros(1)
        for depth, (states, legal) in enumerate(zip(tree.states, tree.legal, strict=True)):
            values = self.node_values(kind, states, padded[depth])
            if depth:
                total = np.repeat(total, tree.n_actions)
            total = np.where(legal, total + values, -np.inf)
        leaf = int(np.argmax(total)) if tie_break is None else tie_break.pick(total)
        first_values = total.reshape(tree.n_actions, -1).max(axis=1)
        return PathValue(float(total[leaf]), tree.sequence(leaf), leaf, first_values)

    def discount(self, kind: str, tree: Tree, leaf: int, weights: np.ndarray) -> float:
        """Fix a vehicle's path: multiply ``weights`` (n+1, rows, cols) in place by 1 - P_D along it.

        Returns the path's value against the weights before the discount.
        """
        value = 0.0
        for depth in range(tree.horizon + 1):
            r0, c0, window = self.node_window(kind, tree.states[depth][tree.node(depth, leaf)])
            value += window_dot(weights[depth], r0, c0, window)
            multiply_window(weights[depth], r0, c0, 1.0 - window)
        return value

    def joint_return(
        self,
        knowledge: TeamKnowledge,
        sequences: dict[str, tuple[int, ...]],
        trees: dict[str, Tree] | None = None,
    ) -> float:
        """J of the given per-vehicle action sequences (each of length n) from the current state."""
        weights = self.predicted_beliefs(knowledge)
        trees = trees or self.trees(knowledge)
        total = 0.0
        for agent, sequence in sequences.items():
            tree = trees[agent]
            if len(sequence) != self.horizon:
                raise ValueError(
                    f"the sequence of {agent!r} has {len(sequence)} actions: expected {self.horizon}"
                )
            if any(isinstance(a, bool) or not isinstance(a, (int, np.integer)) for a in sequence):
                raise ValueError(f"the sequence of {agent!r} must hold integer actions, got {sequence!r}")
            if any(not 0 <= a < tree.n_actions for a in sequence):
                raise ValueError(f"the sequence of {agent!r} has an action outside [0, {tree.n_actions - 1}]")
            leaf = tree.leaf_of(tuple(sequence))
            if not tree.legal[-1][leaf]:
                return float("-inf")
            total += self.discount(knowledge.kinds[knowledge.agents.index(agent)], tree, leaf, weights)
        return total

    def trees(self, knowledge: TeamKnowledge) -> dict[str, Tree]:
        """Every vehicle's tree from the current state."""
        return {
            agent: self.tree(kind, state)
            for agent, kind, state in zip(knowledge.agents, knowledge.kinds, knowledge.vehicles, strict=True)
        }
