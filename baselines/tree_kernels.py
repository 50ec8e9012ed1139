"""Numba kernels of the tree planners: node cells, tree search, path discount, joint returns.

:class:`baselines.planning.ReturnModel` keeps every vehicle kind's P_D windows in one flat
float32 *store*: kind k's window of a camera at extended cell e (the grid and a margin of the
window radius around it, row-major) is ``store[base_k + e * W_k**2 :][: W_k**2]``, a row-major
(W_k, W_k) block over the target cells from (top, left) = (row - R_k, col - R_k). A tree's
nodes lie flat, depth by depth (:class:`baselines.planning.TreeNodes`): depth j holds nodes
``level[j]:level[j+1]``, node k of depth j the child ``k % A`` of node ``k // A`` of depth
j - 1. Every weight array is (n+1, rows, cols) float64 (plane j for depth j), never padded: a
window is clipped to the grid where it is read.

A window's dot product with a weight plane is summed in one fixed order that the compiler can
vectorize without reassociating: one float64 accumulator per window column over the rows
(the inner loop runs along a row over slices indexed from 0, so that no index wraps around),
then the columns in order. The order depends on the window's width alone, so equal windows
on equal weights score exactly the same (exact ties stay exact), and a window clipped to the
grid scores exactly what it would on weights zero-padded around the grid.
"""

from __future__ import annotations

import math

import numpy as np

from tracking_env._jit import jit


@jit
def node_cells(
    north: np.ndarray,
    east: np.ndarray,
    cell_size: float,
    n_rows: int,
    n_cols: int,
    radius: int,
    ready: np.ndarray,
    cell: np.ndarray,
    top: np.ndarray,
    left: np.ndarray,
) -> int:
    """The P_D window of a camera at each of M nodes.

    Args:
        north, east: (M,) float64 node positions (m).
        cell_size: cell side (m); n_rows, n_cols: the grid's shape; radius: the window radius R.
        ready: (n_rows + 2R, n_cols + 2R) bool, which extended cells' windows the store holds.
        cell: (M,) int64 out: the node's extended cell (its store row), -1 for a camera more
            than R cells off the grid (it sees nothing of it).
        top, left: (M,) int64 out: the grid row and column of the window's top-left target cell.

    Returns:
        How many nodes see the grid from an extended cell whose window is not ready.
    """
    ext_cols = n_cols + 2 * radius
    missing = 0
    for m in range(north.shape[0]):
        row = math.floor(north[m] / cell_size + n_rows / 2.0)
        col = math.floor(east[m] / cell_size + n_cols / 2.0)
        top[m] = row - radius
        left[m] = col - radius
        if -radius <= row < n_rows + radius and -radius <= col < n_cols + radius:
            cell[m] = (row + radius) * ext_cols + col + radius
            if not ready[row + radius, col + radius]:
                missing += 1
        else:
            cell[m] = -1
    return missing


@jit
def _clip(width: int, top: int, left: int, plane: np.ndarray) -> tuple[int, int, int, int]:
    """(row0, row1, col0, col1): the rows and columns of a (width, width) window placed at (top,
    left) that lie on the (rows, cols) ``plane``."""
    return max(0, -top), min(width, plane.shape[0] - top), max(0, -left), min(width, plane.shape[1] - left)


@jit
def _window_dot(
    windows: tuple, cell: int, top: int, left: int, plane: np.ndarray, lanes: np.ndarray
) -> float:
    """Σ window * plane over the part of store row ``cell``'s window, placed at (top, left), that
    lies on the (rows, cols) ``plane``; 0 for ``cell`` < 0. ``windows`` is (store, base, width);
    ``lanes`` is (>= width,) float64 scratch."""
    store, base, width = windows
    if cell < 0:
        return 0.0
    row0, row1, col0, col1 = _clip(width, top, left, plane)
    lanes[:width] = 0.0
    start = base + cell * width * width
    acc = lanes[col0:col1]
    for i in range(row0, row1):
        window = store[start + i * width + col0 : start + i * width + col1]
        weights = plane[top + i, left + col0 : left + col1]
        for j in range(acc.shape[0]):
            acc[j] += window[j] * weights[j]
    total = 0.0
    for j in range(width):
        total += lanes[j]
    return total


@jit
def search_tree(
    windows: tuple,
    nodes: tuple,
    legal: np.ndarray,
    level: np.ndarray,
    n_actions: int,
    weights: np.ndarray,
    totals: np.ndarray,
    first_values: np.ndarray,
) -> None:
    """Every leaf's return Σ_j Σ_x P_D(x_j, x) w_j(x) along its path (dynamic programming over
    the depths: a node's total is its parent's plus its own value, -inf below a blocked move).

    Args:
        windows: (store, base, width): the store and the kind's place and window side in it.
        nodes: (cell, top, left), each (M,) int64: the nodes' windows (:func:`node_cells`).
        legal: (M,) bool, whether every move down to the node was legal.
        level: (n+2,) int64 the depths' node ranges.
        n_actions: the tree's branching A.
        weights: (n+1, rows, cols) float64.
        totals: (A**n,) float64 out: each leaf's return, -inf for a path with a blocked move.
        first_values: (A,) float64 out: the best leaf return under each first action.
    """
    cell, top, left = nodes
    n_depths = level.shape[0] - 1
    lanes = np.empty(windows[2])
    running = np.empty(cell.shape[0])
    for depth in range(n_depths):
        plane = weights[depth]
        for m in range(level[depth], level[depth + 1]):
            value = _window_dot(windows, cell[m], top[m], left[m], plane, lanes)
            parent = 0.0 if depth == 0 else running[level[depth - 1] + (m - level[depth]) // n_actions]
            running[m] = parent + value if legal[m] else -np.inf
    leaves = level[n_depths - 1]
    n_leaves = level[n_depths] - leaves
    block = n_leaves // n_actions
    for a in range(n_actions):
        best = -np.inf
        for k in range(a * block, (a + 1) * block):
            total = running[leaves + k]
            totals[k] = total
            best = max(best, total)
        first_values[a] = best


@jit
def discount_path(windows: tuple, nodes: tuple, path: np.ndarray, weights: np.ndarray) -> float:
    """Fix a path: multiply ``weights`` (n+1, rows, cols) float64 in place by 1 - P_D along it.

    Args:
        windows, nodes: as :func:`search_tree`.
        path: (n+1,) int64 the path's node at each depth.

    Returns:
        The path's return against the weights before the discount.
    """
    store, base, width = windows
    cell, top, left = nodes
    lanes = np.empty(width)
    value = 0.0
    for depth in range(path.shape[0]):
        m = path[depth]
        plane = weights[depth]
        value += _window_dot(windows, cell[m], top[m], left[m], plane, lanes)
        if cell[m] < 0:
            continue
        row0, row1, col0, col1 = _clip(width, top[m], left[m], plane)
        start = base + cell[m] * width * width
        for i in range(row0, row1):
            window = store[start + i * width + col0 : start + i * width + col1]
            row = plane[top[m] + i, left[m] + col0 : left[m] + col1]
            for j in range(row.shape[0]):
                row[j] *= 1.0 - window[j]
    return value


@jit
def _overlap(top_a: int, left_a: int, width_a: int, top_b: int, left_b: int, width_b: int) -> bool:
    """Whether two square windows share a target cell."""
    return (
        top_a < top_b + width_b
        and top_b < top_a + width_a
        and left_a < left_b + width_b
        and left_b < left_a + width_a
    )


@jit
def joint_values(
    store: np.ndarray,
    bases: np.ndarray,
    widths: np.ndarray,
    cell: np.ndarray,
    top: np.ndarray,
    left: np.ndarray,
    first_node: np.ndarray,
    levels: np.ndarray,
    n_actions: np.ndarray,
    leaves: np.ndarray,
    first_leaf: np.ndarray,
    beliefs: np.ndarray,
    values: np.ndarray,
) -> None:
    """J (Eq. 12) of every combination of the N vehicles' leaves, the last vehicle's fastest.

    At each depth, Σ_x b(x) (1 - Π_i (1 - P_i(x))) = Σ_i Σ_x b(x) P_i(x) Π_{k<i} (1 - P_k(x)):
    vehicle i's term is its own node value when no earlier vehicle's window overlaps its own,
    else summed over its window.

    Args:
        store: the windows (module docstring); bases, widths: (N,) int64 each vehicle's kind's.
        cell, top, left: the nodes of every vehicle's tree, vehicle i's at
            ``first_node[i]:first_node[i+1]`` ((N+1,) int64).
        levels: (N, n+2) int64 each tree's depth ranges (within its own nodes).
        n_actions: (N,) int64 each tree's branching.
        leaves: the leaves to combine (indices within each tree's leaves), vehicle i's at
            ``first_leaf[i]:first_leaf[i+1]`` ((N+1,) int64); each vehicle has at least one.
        beliefs: (n+1, rows, cols) float64 the predicted marginals.
        values: (Π_i L_i,) float64 out, L_i vehicle i's leaf count.
    """
    n_vehicles = bases.shape[0]
    n_depths = levels.shape[1] - 1
    lanes = np.empty(widths.max())
    node_value = np.empty(cell.shape[0])
    for i in range(n_vehicles):
        windows = (store, bases[i], widths[i])
        for depth in range(n_depths):
            plane = beliefs[depth]
            for m in range(first_node[i] + levels[i, depth], first_node[i] + levels[i, depth + 1]):
                node_value[m] = _window_dot(windows, cell[m], top[m], left[m], plane, lanes)
    # Leaf index divisors: a leaf's ancestor at depth j is leaf // A**(n - j).
    divisors = np.ones((n_vehicles, n_depths), dtype=np.int64)
    for i in range(n_vehicles):
        for depth in range(n_depths - 2, -1, -1):
            divisors[i, depth] = divisors[i, depth + 1] * n_actions[i]
    position = np.zeros(n_vehicles, dtype=np.int64)
    nodes = np.empty(n_vehicles, dtype=np.int64)
    for combo in range(values.shape[0]):
        total = 0.0
        for depth in range(n_depths):
            plane = beliefs[depth]
            for i in range(n_vehicles):
                leaf = leaves[first_leaf[i] + position[i]]
                nodes[i] = first_node[i] + levels[i, depth] + leaf // divisors[i, depth]
            depth_value = 0.0
            for i in range(n_vehicles):
                m = nodes[i]
                if cell[m] < 0:
                    continue
                overlapped = False
                for k in range(i):
                    q = nodes[k]
                    if cell[q] >= 0 and _overlap(top[m], left[m], widths[i], top[q], left[q], widths[k]):
                        overlapped = True
                if not overlapped:
                    depth_value += node_value[m]
                    continue
                width = widths[i]
                start = bases[i] + cell[m] * width * width
                for r in range(max(0, top[m]), min(top[m] + width, plane.shape[0])):
                    for c in range(max(0, left[m]), min(left[m] + width, plane.shape[1])):
                        term = plane[r, c] * store[start + (r - top[m]) * width + c - left[m]]
                        for k in range(i):
                            q = nodes[k]
                            wk = widths[k]
                            if cell[q] >= 0 and top[q] <= r < top[q] + wk and left[q] <= c < left[q] + wk:
                                term *= 1.0 - store[bases[k] + (cell[q] * wk + r - top[q]) * wk + c - left[q]]
                        depth_value += term
            total += depth_value
        values[combo] = total
        for i in range(n_vehicles - 1, -1, -1):
            position[i] += 1
            if position[i] < first_leaf[i + 1] - first_leaf[i]:
                break
            position[i] = 0
