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
but within camera reach of it uses the exact map of its cell centre, computed once and kept.
The search of a tree against weights, the discount of a fixed path and the joint returns of
the centralized planner run in numba kernels (:mod:`baselines.tree_kernels`) over a tree's
nodes laid flat (:class:`TreeNodes`); the belief is predicted once per decision and shared by
every search of it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from baselines.tree_kernels import discount_path, joint_values, node_cells, search_tree
from tracking_env.world import TeamKnowledge, VehicleKnowledge, World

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


@dataclass(frozen=True, eq=False)
class TreeNodes:
    """A tree's nodes laid flat, depth by depth, as the kernels read them (M = Σ_j A**j nodes).

    Attributes:
        kind: the vehicle kind whose P_D windows ``cell`` indexes.
        owner: the token of the :class:`ReturnModel` that built the tree (its windows).
        level: (n+2,) int64: the nodes of depth j are ``level[j]:level[j+1]``, in index order.
        states: (M, S) float64 vehicle states.
        legal: (M,) bool: every move on the way to the node was legal.
        cell: (M,) int64 the node's row in its kind's P_D windows (an extended cell of the grid
            and a margin of the window radius, row-major: :mod:`baselines.tree_kernels`), -1
            for a camera more than the radius off the grid (it sees none of it).
        top: (M,) int64 grid row of the window's top-left target cell (may lie off the grid).
        left: (M,) int64 grid column of the window's top-left target cell.
    """

    kind: str
    owner: object
    level: np.ndarray
    states: np.ndarray
    legal: np.ndarray
    cell: np.ndarray
    top: np.ndarray
    left: np.ndarray


@dataclass(frozen=True, eq=False)
class Tree:
    """One vehicle's look-ahead tree.

    Attributes:
        states: per depth j = 0..n, (A**j, S) vehicle states (views of ``nodes.states``).
        legal: per depth, (A**j,) bool: every move on the way there was legal (a road UGV's
            legal children are the centres of its neighbouring road cells, the paper's Fig. 5;
            a free UGV's moves into buildings are pruned; UAV moves are always legal).
        n_actions: A.
        nodes: every node flat, with its P_D window (built by :meth:`ReturnModel.tree`).
    """

    states: tuple[np.ndarray, ...]
    legal: tuple[np.ndarray, ...]
    n_actions: int
    nodes: TreeNodes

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

    def path(self, leaf: int) -> np.ndarray:
        """(n+1,) int64 flat indices (into :attr:`nodes`) of the nodes from the root to ``leaf``.

        Raises:
            ValueError: ``leaf`` is not an integer in [0, A**n).
        """
        n_leaves = len(self.states[-1])
        if isinstance(leaf, bool) or not isinstance(leaf, (int, np.integer)) or not 0 <= leaf < n_leaves:
            raise ValueError(f"leaf={leaf!r} is not a leaf index: expected an integer in [0, {n_leaves})")
        level = self.nodes.level
        return np.array([level[d] + self.node(d, leaf) for d in range(self.horizon + 1)], dtype=np.int64)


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

    Weights are (n+1, rows, cols) float64 arrays, plane j for depth j (the predicted belief
    marginals of :meth:`predicted_beliefs`, or residual weights of them).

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
        self.shape = (horizon + 1, *self.grid.shape)
        kinds = sorted(set(world.kinds))
        tables = {kind: world.sensors.pd_table(kind) for kind in kinds}
        self.radius = {kind: (table.shape[-1] - 1) // 2 for kind, table in tables.items()}
        self.width = {kind: table.shape[-1] for kind, table in tables.items()}
        rows, cols = self.grid.shape
        # Every kind's windows on the grid and a margin of its radius, in one flat store.
        extents = {kind: (rows + 2 * r, cols + 2 * r) for kind, r in self.radius.items()}
        sizes = [extents[k][0] * extents[k][1] * self.width[k] ** 2 for k in kinds]
        #: (Σ_k cells_k W_k**2,) float32 the P_D windows of every kind (:mod:`baselines.tree_kernels`).
        self.store = np.zeros(sum(sizes), dtype=np.float32)
        #: Where each kind's windows start in :attr:`store`.
        self.base = dict(zip(kinds, np.cumsum([0, *sizes[:-1]]).tolist(), strict=True))
        self._windows: dict[str, np.ndarray] = {}
        self._ready: dict[str, np.ndarray] = {}
        for kind, size in zip(kinds, sizes, strict=True):
            radius, width = self.radius[kind], self.width[kind]
            windows = self.store[self.base[kind] : self.base[kind] + size].reshape(
                *extents[kind], width, width
            )
            windows[radius : radius + rows, radius : radius + cols] = tables[kind].reshape(
                rows, cols, width, width
            )
            ready = np.zeros(extents[kind], dtype=bool)
            ready[radius : radius + rows, radius : radius + cols] = True
            self._windows[kind], self._ready[kind] = windows, ready
        #: Marks the trees this model built (:attr:`TreeNodes.owner`).
        self._token = object()
        self._ugv_trees: dict[tuple[int, int], Tree] = {}
        self._layouts: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}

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
        """The tree of a vehicle of ``kind`` from ``state``: each depth's children in one
        ``advance_batch`` call of its dynamics (the arithmetic of the env's own moves)."""
        dynamics = self.world.dynamics[kind]
        n_actions = dynamics.n_actions
        dt = self.world.config.dt_s
        level, parent, action = self._layout(n_actions)
        state = np.asarray(state, dtype=np.float64)
        states = np.empty((level[-1], len(state)))
        legal = np.empty(level[-1], dtype=bool)
        states[0], legal[0] = state, True
        for depth in range(self.horizon):
            children = slice(level[depth + 1], level[depth + 2])
            masks = dynamics.legal_moves(states[level[depth] : level[depth + 1]], dt)
            states[children], _ = dynamics.advance_batch(
                states[parent[children]], action[children], dt, np.repeat(masks, n_actions, axis=0)
            )
            legal[children] = legal[parent[children]] & masks.reshape(-1)
        nodes = self._nodes(kind, level, states, legal)
        per_depth = range(self.horizon + 1)
        return Tree(
            tuple(states[level[d] : level[d + 1]] for d in per_depth),
            tuple(legal[level[d] : level[d + 1]] for d in per_depth),
            n_actions,
            nodes,
        )

    def _layout(self, n_actions: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The flat layout of a tree of branching ``n_actions`` (built once): (n+2,) int64 depth
        offsets, and per node (M,) int64 its parent's flat index and the action that reaches it
        (the root's are 0)."""
        if n_actions in self._layouts:
            return self._layouts[n_actions]
        counts = [n_actions**depth for depth in range(self.horizon + 1)]
        level = np.cumsum([0, *counts]).astype(np.int64)
        parent = np.zeros(level[-1], dtype=np.int64)
        action = np.zeros(level[-1], dtype=np.int64)
        for depth in range(self.horizon):
            children = slice(level[depth + 1], level[depth + 2])
            parent[children] = np.repeat(np.arange(level[depth], level[depth + 1]), n_actions)
            action[children] = np.tile(np.arange(n_actions), counts[depth])
        self._layouts[n_actions] = level, parent, action
        return level, parent, action

    def _nodes(self, kind: str, level: np.ndarray, states: np.ndarray, legal: np.ndarray) -> TreeNodes:
        """The nodes of a tree with their P_D windows; windows off the grid not yet in the store
        are computed (exactly, at the cell centre) and kept."""
        cell = np.empty(len(states), dtype=np.int64)
        top, left = np.empty_like(cell), np.empty_like(cell)
        rows, cols = self.grid.shape
        radius, ready = self.radius[kind], self._ready[kind]
        args = (float(self.grid.cell_size_m), rows, cols, radius, ready, cell, top, left)
        if node_cells(states[:, 0], states[:, 1], *args):
            extended = np.unique(cell[cell >= 0])
            for er, ec in zip(*np.divmod(extended[~ready.ravel()[extended]], ready.shape[1]), strict=True):
                row, col = int(er) - radius, int(ec) - radius
                north, east = self.grid.centre_of(row, col)
                r0, c0, window = self.world.sensors.pd_window(kind, float(north), float(east))
                assert (r0, c0) == (row - radius, col - radius)
                self._windows[kind][er, ec] = window
                ready[er, ec] = True
        return TreeNodes(kind, self._token, level, states, legal, cell, top, left)

    def predicted_beliefs(self, knowledge: TeamKnowledge | VehicleKnowledge) -> np.ndarray:
        """(n+1, rows, cols) float64 marginals of the belief predicted 0..n steps ahead (summed in
        float64 whatever the belief's precision, so the scores are float64 sums)."""
        stack = self.world.belief.predict_many(knowledge.belief, self.horizon)
        return stack.sum(axis=1, dtype=np.float64)

    def _kernel_args(self, kind: str, tree: Tree) -> tuple[tuple, tuple]:
        """The kernels' ``windows`` (the store, the kind's place and window side in it) and
        ``nodes`` (the tree's node windows) arguments.

        Raises:
            ValueError: the tree was not built by this model for a vehicle of ``kind``.
        """
        nodes = tree.nodes
        if nodes.owner is not self._token or nodes.kind != kind:
            raise ValueError(
                f"a {nodes.kind} tree of {'this' if nodes.owner is self._token else 'another'} model "
                f"cannot be scored as a {kind} tree here: build it with this model's tree({kind!r}, state)"
            )
        return (self.store, self.base[kind], self.width[kind]), (nodes.cell, nodes.top, nodes.left)

    def _checked(self, weights: np.ndarray, writable: bool = False) -> np.ndarray:
        """``weights`` as a C-contiguous (n+1, rows, cols) float64 array (``writable``: the very
        array, for an update in place)."""
        if np.shape(weights) != self.shape:
            raise ValueError(
                f"weights of shape {np.shape(weights)}: expected (n+1, rows, cols) = {self.shape}"
            )
        if not writable:
            return np.ascontiguousarray(weights, dtype=np.float64)
        if (
            not isinstance(weights, np.ndarray)
            or weights.dtype != np.float64
            or not weights.flags.c_contiguous
            or not weights.flags.writeable
        ):
            raise ValueError("weights to discount in place must be a writable C-contiguous float64 array")
        return weights

    # ------------------------------------------------------------------ search
    def best_path(
        self,
        kind: str,
        tree: Tree,
        weights: np.ndarray,
        tie_break: TieBreak | None = None,
        leaf_values: np.ndarray | None = None,
    ) -> PathValue:
        """For (n+1, rows, cols) weights, the legal path maximizing Σ_j Σ_x P_D(x_j, x) w_j(x) over
        the tree (dynamic programming over depths: the value of a leaf is the sum of its
        ancestors' node values), plus ``leaf_values[leaf]`` when given ((A**n,) float64, finite:
        a learned estimate of what lies beyond the leaf, :mod:`baselines.leaf_value`); equal paths
        are decided by ``tie_break`` (default: the first leaf)."""
        totals = np.empty(len(tree.states[-1]))
        first_values = np.empty(tree.n_actions)
        nodes = tree.nodes
        search_tree(
            *self._kernel_args(kind, tree),
            nodes.legal,
            nodes.level,
            tree.n_actions,
            self._checked(weights),
            totals,
            first_values,
        )
        if leaf_values is not None:
            if np.shape(leaf_values) != totals.shape or not np.all(np.isfinite(leaf_values)):
                raise ValueError(
                    f"leaf values of shape {np.shape(leaf_values)}: expected {totals.shape} finite numbers"
                )
            totals += leaf_values
            first_values = totals.reshape(tree.n_actions, -1).max(axis=1)
        leaf = int(np.argmax(totals)) if tie_break is None else tie_break.pick(totals)
        return PathValue(float(totals[leaf]), tree.sequence(leaf), leaf, first_values)

    def discount(self, kind: str, tree: Tree, leaf: int, weights: np.ndarray) -> float:
        """Fix a vehicle's path: multiply ``weights`` (n+1, rows, cols) float64 in place by 1 - P_D
        along it.

        Returns the path's value against the weights before the discount.
        """
        return discount_path(*self._kernel_args(kind, tree), tree.path(leaf), self._checked(weights, True))

    def path_poses(self, tree: Tree, leaf: int) -> np.ndarray:
        """(n+1, 2) float64 (north, east) metres of the poses from the root to ``leaf``: what a
        vehicle tells its teammates of a path (:meth:`discount_poses` scores it again)."""
        return np.ascontiguousarray(tree.nodes.states[tree.path(leaf), :2], dtype=np.float64)

    def discount_poses(self, kind: str, poses: np.ndarray, weights: np.ndarray) -> float:
        """:meth:`discount` of the path of a camera of ``kind`` through ``poses`` (n+1, 2) (north,
        east) metres, one per depth (a path heard from a teammate; the same windows, so the
        same numbers, as :meth:`discount` of the tree path it came from).

        Raises:
            ValueError: not n + 1 finite poses, or an unknown kind.
        """
        poses = np.asarray(poses, dtype=np.float64)
        if poses.shape != (self.horizon + 1, 2) or not np.isfinite(poses).all():
            raise ValueError(f"poses of shape {poses.shape}: expected ({self.horizon + 1}, 2) finite metres")
        if kind not in self.radius:
            raise ValueError(f"kind={kind!r} is not a vehicle kind of this world: {sorted(self.radius)}")
        level = np.arange(self.horizon + 2, dtype=np.int64)
        nodes = self._nodes(kind, level, np.ascontiguousarray(poses), np.ones(len(poses), dtype=bool))
        return discount_path(
            (self.store, self.base[kind], self.width[kind]),
            (nodes.cell, nodes.top, nodes.left),
            np.arange(self.horizon + 1, dtype=np.int64),
            self._checked(weights, True),
        )

    def joint_values(
        self, kinds: list[str], trees: list[Tree], leaves: list[np.ndarray], weights: np.ndarray
    ) -> np.ndarray:
        """J (Eq. 12) against ``weights`` of every combination of the vehicles' ``leaves`` (each a
        non-empty integer array of leaf indices of its tree), in ``itertools.product`` order:
        (Π_i L_i,) float64.

        Raises:
            ValueError: lists of different lengths, a vehicle without leaves, a leaf index out of
                its tree, or a tree not built by this model for its kind.
        """
        if not len(kinds) == len(trees) == len(leaves) > 0:
            raise ValueError(
                f"{len(kinds)} kinds, {len(trees)} trees and {len(leaves)} leaf arrays: expected one of each per vehicle"
            )
        for i, (kind, tree, leaf) in enumerate(zip(kinds, trees, leaves, strict=True)):
            self._kernel_args(kind, tree)
            n_leaves = len(tree.states[-1])
            if len(leaf) == 0 or np.min(leaf) < 0 or np.max(leaf) >= n_leaves:
                raise ValueError(f"vehicle {i} needs a non-empty array of leaf indices in [0, {n_leaves})")
        counts = [len(tree.nodes.cell) for tree in trees]
        values = np.empty(int(np.prod([len(leaf) for leaf in leaves], dtype=np.int64)))
        joint_values(
            self.store,
            np.array([self.base[kind] for kind in kinds], dtype=np.int64),
            np.array([self.width[kind] for kind in kinds], dtype=np.int64),
            *(
                np.concatenate([getattr(tree.nodes, name) for tree in trees])
                for name in ("cell", "top", "left")
            ),
            np.cumsum([0, *counts]).astype(np.int64),
            np.array([tree.nodes.level for tree in trees], dtype=np.int64),
            np.array([tree.n_actions for tree in trees], dtype=np.int64),
            np.concatenate(leaves).astype(np.int64),
            np.cumsum([0, *(len(leaf) for leaf in leaves)]).astype(np.int64),
            self._checked(weights),
            values,
        )
        return values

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
