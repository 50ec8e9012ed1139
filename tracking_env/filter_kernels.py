"""The belief filter's numba kernels: the motion model's moves, the update and the floor.

:class:`~tracking_env.belief.BeliefFilter` holds the model and its checks; this module holds the
loops. A belief is a C-contiguous ``(8, rows, cols)`` array (``(B, 8, rows, cols)`` for a batch) of
float64 or float32, and every kernel works in the belief's own type.

Layout. The moves work on *padded* planes: each direction's ``rows x cols`` plane with a row of
zeros above and below and one zero at each end, flattened (:func:`padded_layout`). In flat indices
a compass move is then a constant offset, so a cell reads its source at ``j - offset`` with no edge
case: the margins hold no mass, and a move whose flat offset wraps from a row's end to the next
row's start is gated off (a move east cannot enter column 0, one west not the last column).

One cell move, for the split over all 7 other directions (the default): from ``(d, s)`` the mass
leaving ``s`` in an admissible direction ``d'`` is ``shares[s] + forward[s] src[d', s]``, with
``shares[s] = sum_d src[d, s] (q / Z[d, s])`` (see :func:`~tracking_env.belief.motion_coefficients`).
A move between two cells is admissible when both are free: the destination's gate (1 on a free
cell it may enter) multiplies what it receives, and ``shares`` and ``forward`` are 0 on cells that
are not free. For the split that never reverses the per-direction coefficients of that model are
read instead.

Speed. Each move is one loop over the cells, all eight directions of a cell at once: it reads the
belief once and writes the next one, summing the next move's shares on the way; the belief's
first shares are summed while it is copied in, and the env step's last move writes its result,
times the likelihood, straight into the output. The loops index with unsigned integers (a signed
index costs a wrap-around test) and the kernels are compiled ``noalias`` (:func:`~tracking_env._jit.jit`),
every array they write a separate argument: the compiler then turns each loop into full-width
vector instructions with no branch and no run-time overlap test.

Rounding is fixed by the source, never by the compiler: no fast-math flag that changes a value
(``reassoc``, ``arcp``, ``afn``, ``contract``) is given, only ``nsz`` (the sign of a zero is free,
no value is). The compiler vectorizes across cells, which keeps every cell's own order of
operations; the long sums (the totals, the mass the floor adds) run in :data:`LANES` fixed
partial sums combined in a fixed order (:func:`lane_sum`), which the compiler also vectorizes.
Reordering flags had made a result depend on how numba happened to compile a kernel: in-process
it inlines one kernel into another and vectorizes the whole, while a kernel loaded from its
on-disk cache is called as it was compiled alone, and the same seed gave beliefs a unit in the
last place apart, depending on the state of the cache. A kernel's result depends only on its
inputs, never on the cache, the batch size, the thread count or the scratch used.
"""

from __future__ import annotations

import numpy as np

from tracking_env._jit import jit

#: Number of compass directions, the first axis of a belief.
N_DIRECTIONS: int = 8
#: The one fast-math flag the kernels use: zeros of either sign are alike (see the module docstring).
FAST_MATH = {"nsz"}
#: Partial sums of :func:`lane_sum`: full vectors of float64 on AVX-512, two of AVX2.
LANES: int = 8
# The compass moves as (d_row, d_col) in the order of tracking_env.grid.DIRECTIONS, and the gate
# plane of each (0: no column change, 1: a move east, 2: a move west).
_DR = (1, 1, 0, -1, -1, -1, 0, 1)
_DC = (0, 1, 1, 1, 0, -1, -1, -1)
_GATE = (0, 1, 1, 1, 0, 2, 2, 2)


def padded_layout(rows: int, cols: int) -> tuple[int, int, int]:
    """``(PL, lo, hi)`` of a ``rows x cols`` grid padded with a zero row above and below and one
    zero entry at each end: the padded plane's length ``PL = (rows + 2) * cols + 2`` and the
    flat range ``lo .. hi - 1`` of its grid cells (cell (r, c) at ``lo + r * cols + c``); a move
    from any grid cell reads inside ``0 .. PL - 1``."""
    return (rows + 2) * cols + 2, cols + 1, cols + 1 + rows * cols


def move_offsets(rows: int, cols: int) -> np.ndarray:
    """(8,) uint64 flat offsets of the compass moves in the padded layout (negative ones wrapped
    modulo 2**64, as unsigned index arithmetic wants them)."""
    del rows
    return np.array([_DR[d] * cols + _DC[d] for d in range(N_DIRECTIONS)], dtype=np.int64).view(np.uint64)


@jit(fastmath=FAST_MATH, error_model="numpy", noalias=True)
def _scale_and_floor(
    x0: np.ndarray,
    x1: np.ndarray,
    x2: np.ndarray,
    x3: np.ndarray,
    x4: np.ndarray,
    x5: np.ndarray,
    x6: np.ndarray,
    x7: np.ndarray,
    likelihood: np.ndarray,
    scale: float,
    floor: float,
    free: np.ndarray,
    marginal: np.ndarray,
    lifted: np.ndarray,
) -> None:
    """``x_d *= likelihood * scale`` for the 8 planes ``x0 .. x7`` (cells,), then the floor (see
    :func:`normalize`); writes the result's marginal (float64) into ``marginal`` (cells,) unless
    it is empty, and the mass the floor added to each cell into ``lifted`` (cells,) float64. An
    empty ``likelihood`` stands for ones."""
    zero = x0.dtype.type(0.0)
    least = x0.dtype.type(floor)
    factor = x0.dtype.type(scale)
    weighted = likelihood.size > 0
    with_marginal = marginal.size > 0
    for k in range(free.size):
        t = np.uint64(k)
        w = likelihood[t] * factor if weighted else factor
        gate = free[t]
        v0 = x0[t] * w
        v1 = x1[t] * w
        v2 = x2[t] * w
        v3 = x3[t] * w
        v4 = x4[t] * w
        v5 = x5[t] * w
        v6 = x6[t] * w
        v7 = x7[t] * w
        l0 = gate * max(least - v0, zero)
        l1 = gate * max(least - v1, zero)
        l2 = gate * max(least - v2, zero)
        l3 = gate * max(least - v3, zero)
        l4 = gate * max(least - v4, zero)
        l5 = gate * max(least - v5, zero)
        l6 = gate * max(least - v6, zero)
        l7 = gate * max(least - v7, zero)
        x0[t] = v0 + l0
        x1[t] = v1 + l1
        x2[t] = v2 + l2
        x3[t] = v3 + l3
        x4[t] = v4 + l4
        x5[t] = v5 + l5
        x6[t] = v6 + l6
        x7[t] = v7 + l7
        lifted[t] = (
            float(l0) + float(l1) + float(l2) + float(l3) + float(l4) + float(l5) + float(l6) + float(l7)
        )
        if with_marginal:
            marginal[t] = (
                float(x0[t])
                + float(x1[t])
                + float(x2[t])
                + float(x3[t])
                + float(x4[t])
                + float(x5[t])
                + float(x6[t])
                + float(x7[t])
            )


@jit
def _multiples(step: np.uint64) -> tuple:
    """``(step, 2 step, ..., 7 step)`` as uint64 (sums, not products with int literals, which
    numba would type as signed or float)."""
    s2 = step + step
    s3 = s2 + step
    s4 = s3 + step
    s5 = s4 + step
    s6 = s5 + step
    return step, s2, s3, s4, s5, s6, s6 + step


# The kernels below take the padded layout as uint64 scalars: ``plane`` (PL), ``lo`` (the first
# grid cell), ``cells`` (rows * cols) and ``offsets`` (8,) uint64 (:func:`move_offsets`); the
# motion model's padded coefficients ``gates`` (3 * PL: no column change, east, west), ``forward``,
# ``base``, ``spread`` (PL each) and, for the split that never reverses, ``share``, ``ahead`` and
# ``back`` (8 * PL each, empty otherwise).


@jit(fastmath=FAST_MATH, error_model="numpy", noalias=True)
def _load(
    belief: np.ndarray,
    p0: np.ndarray,
    p1: np.ndarray,
    p2: np.ndarray,
    p3: np.ndarray,
    p4: np.ndarray,
    p5: np.ndarray,
    p6: np.ndarray,
    p7: np.ndarray,
    shares: np.ndarray,
    gates: np.ndarray,
    base: np.ndarray,
    spread: np.ndarray,
    share: np.ndarray,
    plane: np.uint64,
    lo: np.uint64,
    cells: int,
    offsets: np.ndarray,
) -> None:
    """Copy the flat ``(8 * cells,)`` ``belief`` into the grid cells of the 8 padded planes
    ``p0 .. p7`` (each (cells,), the planes' grid part) and sum its shares into ``shares``
    (cells,): ``shares[s] = sum_d belief[d, s] share(d, s)``."""
    o0, o1, o2, o3 = offsets[0], offsets[1], offsets[2], offsets[3]
    o4, o5, o6, o7 = offsets[4], offsets[5], offsets[6], offsets[7]
    east, west = plane, plane + plane
    n = np.uint64(cells)
    _, n2, n3, n4, n5, n6, n7 = _multiples(n)
    s1, s2, s3, s4, s5, s6, s7 = _multiples(plane)
    never_reverse = share.size > 0
    for k in range(cells):
        t = np.uint64(k)
        j = lo + t
        v0 = belief[t]
        v1 = belief[n + t]
        v2 = belief[n2 + t]
        v3 = belief[n3 + t]
        v4 = belief[n4 + t]
        v5 = belief[n5 + t]
        v6 = belief[n6 + t]
        v7 = belief[n7 + t]
        p0[t] = v0
        p1[t] = v1
        p2[t] = v2
        p3[t] = v3
        p4[t] = v4
        p5[t] = v5
        p6[t] = v6
        p7[t] = v7
        if never_reverse:
            shares[t] = (
                v0 * share[j]
                + v1 * share[s1 + j]
                + v2 * share[s2 + j]
                + v3 * share[s3 + j]
                + v4 * share[s4 + j]
                + v5 * share[s5 + j]
                + v6 * share[s6 + j]
                + v7 * share[s7 + j]
            )
        else:
            b = base[j]
            g = spread[j]
            shares[t] = (
                v0 * (b + gates[j + o0] * g)
                + v1 * (b + gates[east + j + o1] * g)
                + v2 * (b + gates[east + j + o2] * g)
                + v3 * (b + gates[east + j + o3] * g)
                + v4 * (b + gates[j + o4] * g)
                + v5 * (b + gates[west + j + o5] * g)
                + v6 * (b + gates[west + j + o6] * g)
                + v7 * (b + gates[west + j + o7] * g)
            )


@jit(fastmath=FAST_MATH, error_model="numpy", noalias=True)
def _move(
    src: np.ndarray,
    q0: np.ndarray,
    q1: np.ndarray,
    q2: np.ndarray,
    q3: np.ndarray,
    q4: np.ndarray,
    q5: np.ndarray,
    q6: np.ndarray,
    q7: np.ndarray,
    shares: np.ndarray,
    next_shares: np.ndarray,
    marginal: np.ndarray,
    gates: np.ndarray,
    forward: np.ndarray,
    base: np.ndarray,
    spread: np.ndarray,
    share: np.ndarray,
    ahead: np.ndarray,
    back: np.ndarray,
    plane: np.uint64,
    lo: np.uint64,
    cells: int,
    offsets: np.ndarray,
    keep: float | None,
    gain: float,
) -> None:
    """One cell move of the padded planes ``src`` (8 * PL,) with shares ``shares`` (PL,): the
    grid cells of the 8 result planes go to ``q0 .. q7`` (cells,) as ``keep src + gain T(src)``,
    the (d, cell) with no move excepted (the caller adds theirs), the result's shares to
    ``next_shares`` (cells,) (see the module docstring) and, unless it is empty, its marginal
    (float64) to ``marginal`` (cells,). ``keep`` None is a whole move (``T(src)``, ``gain`` 1):
    numba compiles that case apart and prunes the ``keep src`` terms, a load and two operations
    per entry fewer, the same numbers (``0 src + x`` is ``x`` for finite ``src``)."""
    o0, o1, o2, o3 = offsets[0], offsets[1], offsets[2], offsets[3]
    o4, o5, o6, o7 = offsets[4], offsets[5], offsets[6], offsets[7]
    east, west = plane, plane + plane
    zero = src.dtype.type(0.0)
    kept = src.dtype.type(0.0 if keep is None else keep)
    gained = src.dtype.type(gain)
    s1, s2, s3, s4, s5, s6, s7 = _multiples(plane)
    with_marginal = marginal.size > 0
    if share.size > 0:
        for k in range(cells):
            t = np.uint64(k)
            j = lo + t
            v0 = (
                gained
                * gates[j]
                * max(
                    shares[j - o0] + ahead[j - o0] * src[j - o0] + back[s4 + j - o0] * src[s4 + j - o0], zero
                )
            )
            if keep is not None:
                v0 = kept * src[j] + v0
            v1 = (
                gained
                * gates[east + j]
                * max(
                    shares[j - o1]
                    + ahead[s1 + j - o1] * src[s1 + j - o1]
                    + back[s5 + j - o1] * src[s5 + j - o1],
                    zero,
                )
            )
            if keep is not None:
                v1 = kept * src[s1 + j] + v1
            v2 = (
                gained
                * gates[east + j]
                * max(
                    shares[j - o2]
                    + ahead[s2 + j - o2] * src[s2 + j - o2]
                    + back[s6 + j - o2] * src[s6 + j - o2],
                    zero,
                )
            )
            if keep is not None:
                v2 = kept * src[s2 + j] + v2
            v3 = (
                gained
                * gates[east + j]
                * max(
                    shares[j - o3]
                    + ahead[s3 + j - o3] * src[s3 + j - o3]
                    + back[s7 + j - o3] * src[s7 + j - o3],
                    zero,
                )
            )
            if keep is not None:
                v3 = kept * src[s3 + j] + v3
            v4 = (
                gained
                * gates[j]
                * max(
                    shares[j - o4] + ahead[s4 + j - o4] * src[s4 + j - o4] + back[j - o4] * src[j - o4], zero
                )
            )
            if keep is not None:
                v4 = kept * src[s4 + j] + v4
            v5 = (
                gained
                * gates[west + j]
                * max(
                    shares[j - o5]
                    + ahead[s5 + j - o5] * src[s5 + j - o5]
                    + back[s1 + j - o5] * src[s1 + j - o5],
                    zero,
                )
            )
            if keep is not None:
                v5 = kept * src[s5 + j] + v5
            v6 = (
                gained
                * gates[west + j]
                * max(
                    shares[j - o6]
                    + ahead[s6 + j - o6] * src[s6 + j - o6]
                    + back[s2 + j - o6] * src[s2 + j - o6],
                    zero,
                )
            )
            if keep is not None:
                v6 = kept * src[s6 + j] + v6
            v7 = (
                gained
                * gates[west + j]
                * max(
                    shares[j - o7]
                    + ahead[s7 + j - o7] * src[s7 + j - o7]
                    + back[s3 + j - o7] * src[s3 + j - o7],
                    zero,
                )
            )
            if keep is not None:
                v7 = kept * src[s7 + j] + v7
            q0[t] = v0
            q1[t] = v1
            q2[t] = v2
            q3[t] = v3
            q4[t] = v4
            q5[t] = v5
            q6[t] = v6
            q7[t] = v7
            if with_marginal:
                marginal[t] = (
                    float(v0)
                    + float(v1)
                    + float(v2)
                    + float(v3)
                    + float(v4)
                    + float(v5)
                    + float(v6)
                    + float(v7)
                )
            next_shares[t] = (
                v0 * share[j]
                + v1 * share[s1 + j]
                + v2 * share[s2 + j]
                + v3 * share[s3 + j]
                + v4 * share[s4 + j]
                + v5 * share[s5 + j]
                + v6 * share[s6 + j]
                + v7 * share[s7 + j]
            )
        return
    for k in range(cells):
        t = np.uint64(k)
        j = lo + t
        v0 = gained * gates[j] * max(shares[j - o0] + forward[j - o0] * src[j - o0], zero)
        if keep is not None:
            v0 = kept * src[j] + v0
        v1 = gained * gates[east + j] * max(shares[j - o1] + forward[j - o1] * src[s1 + j - o1], zero)
        if keep is not None:
            v1 = kept * src[s1 + j] + v1
        v2 = gained * gates[east + j] * max(shares[j - o2] + forward[j - o2] * src[s2 + j - o2], zero)
        if keep is not None:
            v2 = kept * src[s2 + j] + v2
        v3 = gained * gates[east + j] * max(shares[j - o3] + forward[j - o3] * src[s3 + j - o3], zero)
        if keep is not None:
            v3 = kept * src[s3 + j] + v3
        v4 = gained * gates[j] * max(shares[j - o4] + forward[j - o4] * src[s4 + j - o4], zero)
        if keep is not None:
            v4 = kept * src[s4 + j] + v4
        v5 = gained * gates[west + j] * max(shares[j - o5] + forward[j - o5] * src[s5 + j - o5], zero)
        if keep is not None:
            v5 = kept * src[s5 + j] + v5
        v6 = gained * gates[west + j] * max(shares[j - o6] + forward[j - o6] * src[s6 + j - o6], zero)
        if keep is not None:
            v6 = kept * src[s6 + j] + v6
        v7 = gained * gates[west + j] * max(shares[j - o7] + forward[j - o7] * src[s7 + j - o7], zero)
        if keep is not None:
            v7 = kept * src[s7 + j] + v7
        q0[t] = v0
        q1[t] = v1
        q2[t] = v2
        q3[t] = v3
        q4[t] = v4
        q5[t] = v5
        q6[t] = v6
        q7[t] = v7
        if with_marginal:
            marginal[t] = (
                float(v0) + float(v1) + float(v2) + float(v3) + float(v4) + float(v5) + float(v6) + float(v7)
            )
        b = base[j]
        g = spread[j]
        next_shares[t] = (
            v0 * (b + gates[j + o0] * g)
            + v1 * (b + gates[east + j + o1] * g)
            + v2 * (b + gates[east + j + o2] * g)
            + v3 * (b + gates[east + j + o3] * g)
            + v4 * (b + gates[j + o4] * g)
            + v5 * (b + gates[west + j + o5] * g)
            + v6 * (b + gates[west + j + o6] * g)
            + v7 * (b + gates[west + j + o7] * g)
        )


@jit(fastmath=FAST_MATH, error_model="numpy")
def lane_sum(x: np.ndarray, weights: np.ndarray) -> float:
    """``sum x * weights`` (float64) of the 1-D ``x`` (an empty ``weights`` stands for ones), in a
    fixed order: :data:`LANES` partial sums, entry ``k`` into sum ``k % LANES``, then added as
    ``((s0 + s1) + (s2 + s3)) + ((s4 + s5) + (s6 + s7))``, the rest of ``x`` last."""
    s0 = s1 = s2 = s3 = s4 = s5 = s6 = s7 = 0.0
    n = x.size - x.size % LANES
    weighted = weights.size > 0
    for k in range(0, n, LANES):
        if weighted:
            s0 += float(x[k]) * float(weights[k])
            s1 += float(x[k + 1]) * float(weights[k + 1])
            s2 += float(x[k + 2]) * float(weights[k + 2])
            s3 += float(x[k + 3]) * float(weights[k + 3])
            s4 += float(x[k + 4]) * float(weights[k + 4])
            s5 += float(x[k + 5]) * float(weights[k + 5])
            s6 += float(x[k + 6]) * float(weights[k + 6])
            s7 += float(x[k + 7]) * float(weights[k + 7])
        else:
            s0 += float(x[k])
            s1 += float(x[k + 1])
            s2 += float(x[k + 2])
            s3 += float(x[k + 3])
            s4 += float(x[k + 4])
            s5 += float(x[k + 5])
            s6 += float(x[k + 6])
            s7 += float(x[k + 7])
    total = ((s0 + s1) + (s2 + s3)) + ((s4 + s5) + (s6 + s7))
    for k in range(n, x.size):
        total += float(x[k]) * float(weights[k]) if weighted else float(x[k])
    return total


@jit(fastmath=FAST_MATH, error_model="numpy")
def _views(x: np.ndarray, start: int, step: int, length: int) -> tuple:
    """The 8 views ``x[start + d * step : start + d * step + length]``, d = 0 .. 7."""
    return (
        x[start : start + length],
        x[start + step : start + step + length],
        x[start + 2 * step : start + 2 * step + length],
        x[start + 3 * step : start + 3 * step + length],
        x[start + 4 * step : start + 4 * step + length],
        x[start + 5 * step : start + 5 * step + length],
        x[start + 6 * step : start + 6 * step + length],
        x[start + 7 * step : start + 7 * step + length],
    )


@jit
def normalize(
    x: np.ndarray, likelihood: np.ndarray, total: float, floor: float, free: np.ndarray, marginal: np.ndarray
) -> None:
    """``x <- likelihood * x / total`` for the flat ``(8 * n_cells,)`` ``x`` whose weighted sum
    ``sum likelihood * x`` is ``total`` (positive and finite), then the floor; an empty
    ``likelihood`` stands for ones.

    The floor lifts every entry of a free cell (``free`` (n_cells,) 1.0 on free cells, 0.0
    elsewhere, in ``x``'s type) below ``floor`` up to ``floor``, and the whole is rescaled to sum 1
    again. The test for a lift looks at each entry on its own and the added mass is a sum of
    non-negative terms, so no decision rests on a difference of (reordered) sums. The rescale is
    skipped when its factor rounds to exactly 1: it would change nothing (the lifted mass is then
    below half a unit in the last place of 1, as in float32 at the paper's sizes). ``marginal``
    (n_cells,) float64 receives the sum over directions of the result, or is empty for none.
    """
    cells = free.size
    lifted = np.empty(cells)
    _scale_and_floor(*_views(x, 0, cells, cells), likelihood, 1.0 / total, floor, free, marginal, lifted)
    added = lane_sum(lifted, lifted[:0])
    one = x.dtype.type(1.0)
    if not added > 0.0:
        return
    rescale = one / (one + x.dtype.type(added))
    if rescale == one:
        return
    for k in range(x.size):
        x[k] *= rescale
    factor = float(rescale)
    for k in range(marginal.size):
        marginal[k] *= factor


@jit
def predict_into(
    belief: np.ndarray,
    likelihood: np.ndarray,
    out: np.ndarray,
    marginal: np.ndarray,
    n_sub: int,
    fraction: float,
    motion: tuple,
    planes: np.ndarray,
    shares: np.ndarray,
) -> tuple[float, float]:
    """One env step of the motion model of the flat ``belief`` into the flat ``out``,
    unnormalized; ``marginal`` (cells,) float64 receives its marginal. Returns the prediction's
    total and its total weighted by ``likelihood`` (cells,) (empty: ones), both from the marginal.

    ``n_sub`` whole moves, then a fractional one mixing ``1 - fraction`` of the belief before it
    with ``fraction`` after it. ``motion`` is the tuple of
    :func:`~tracking_env.belief.motion_coefficients` with the layout appended (``plane``, ``lo``,
    ``cells``, ``offsets``); ``planes`` (2, 8 * PL) and ``shares`` (2, PL) are scratch whose
    margins are zero (the kernels never write them). The last move writes into ``out``.
    """
    gates, forward, base, spread, share, ahead, back, stay, plane, lo, cells, offsets = motion
    pl = int(plane)
    start = int(lo)
    moves = n_sub + (1 if fraction > 0.0 else 0)
    a, b = planes[0], planes[1]
    _load(
        belief,
        *_views(a, start, pl, cells),
        shares[0][start : start + cells],
        gates,
        base,
        spread,
        share,
        plane,
        lo,
        cells,
        offsets,
    )
    if moves == 0:
        for k in range(belief.size):
            out[k] = belief[k]
        for k in range(cells):
            marginal[k] = 0.0
        for k in range(belief.size):
            marginal[k % cells] += belief[k]
    no_marginal = marginal[:0]
    model = (gates, forward, base, spread, share, ahead, back, plane, lo, cells, offsets)
    for k in range(moves):
        src = a if k % 2 == 0 else b
        dst = b if k % 2 == 0 else a
        last = k == moves - 1
        targets = _views(out, 0, cells, cells) if last else _views(dst, start, pl, cells)
        next_shares = shares[1 - k % 2][start : start + cells]
        sums = marginal if last else no_marginal
        if k == n_sub:
            gain = fraction
            _move(src, *targets, shares[k % 2], next_shares, sums, *model, 1.0 - fraction, gain)
        else:
            gain = 1.0
            _move(src, *targets, shares[k % 2], next_shares, sums, *model, None, gain)
        # The (d, cell) with no move keep their mass; they weigh nothing in the shares.
        for i in range(stay.size):
            kept_mass = gain * src[stay[i]]
            if last:
                d = stay[i] // pl
                t = stay[i] - d * pl - start
                out[d * cells + t] += kept_mass
                marginal[t] += kept_mass
            else:
                dst[stay[i]] += kept_mass
    return lane_sum(marginal, marginal[:0]), lane_sum(marginal, likelihood)
