"""The target belief: a dynamic occupancy grid over (last move direction, cell), paper Section II.

A belief is a float64 (or float32, below) array of shape ``(8, rows, cols)``: ``b[d, r, c]`` is the probability
that the target is in cell ``(r, c)`` having last moved in compass direction ``d`` (the order
of :data:`~tracking_env.grid.DIRECTIONS`: N, NE, E, SE, S, SW, W, NW; rows grow north,
columns east). Carrying the last direction makes the cell sequence a second-order Markov
chain (paper Eq. 1). Every array function also takes a leading batch axis,
``(B, 8, rows, cols)``.

Prediction, one sub-step (one cell move): from ``(d, cell)`` the target moves in direction
``d'`` with weight ``P_c`` when ``d' == d`` and ``(1 - P_c) / 7`` otherwise (``turn_split="all"``,
the default: the paper's Fig. 2 splits ``1 - P_c`` equally between the neighbouring cells, the
one behind included). With ``turn_split="no_reverse"`` the reverse of ``d`` weighs 0 and the
other six ``(1 - P_c) / 6``; a ``(d, cell)`` whose only admissible move is the reverse (a dead
end) then reverses. Weights of
inadmissible moves (into a building or off the grid) are dropped and the rest renormalized
per ``(d, cell)``, so no mass enters a building or leaves the grid; the mass arriving at the
neighbour is stored under ``d'``. A ``(d, cell)`` with no admissible move of positive weight
(a free cell walled in on all sides, or ``P_c = 1`` facing a wall) keeps its mass in place,
under ``d``. Mass found on a building cell is discarded.

One env step is ``m`` cell moves, ``m = v_T dt / cell`` (2.4 with the paper's numbers,
:attr:`Config.belief_moves_per_step <tracking_env.config.Config.belief_moves_per_step>`):
``floor(m)`` sub-steps, then a fractional one that moves the fraction ``f = m - floor(m)`` of
the mass (``b <- (1 - f) b + f T(b)``: the last move happens with probability ``f``). The
model's mean speed is then the target's; rounding 2.4 to 2 moves would leave the belief 2 m
behind the target every step, which loses it within seconds of a detection.

Update (paper Eq. 2, read as the product of independent likelihoods): the posterior is
``L(cell) * predicted`` normalized to sum 1, with ``L`` a ``(rows, cols)`` likelihood (the
product over sensors) shared by the 8 directions.

Floor and support: after every prediction (once per env step, after all its sub-steps) and
every update, every entry of a free cell below ``floor`` (1e-12 by default) is lifted to
``floor`` and the belief renormalized. The belief therefore keeps full support over the free
cells, the true target's cell included, so a detection always lands on mass and is never
thrown away; and no subnormal number (which makes arithmetic several times slower) ever
appears. The mass the floor adds is at most ``8 x free cells x floor`` per step (2e-8 on the
paper's grid). The lift is decided entry by entry, never on a difference of sums, so it does
not depend on how the compiler orders a sum. A point prior is mixed with the uniform belief
(``prior_uniform_share``) for the same reason. :meth:`BeliefFilter.predict_update`, the
environment's step, predicts and updates in one pass and floors only after the update.

Recovery: when an update rules every cell out (the total posterior mass is 0 or not finite),
the posterior falls back to the predicted belief with the measurement ignored (normalized),
or, when that holds no mass either, to the uniform belief over free cells;
:meth:`BeliefFilter.update` reports it. ``recovery="uniform"`` always falls back to the
uniform belief (the track is declared lost); ``recovery="error"`` raises instead. With a floor above 0 this needs a likelihood that is
0 on every free cell, which no consistent sensor model produces: it is there for inputs that
contradict the map.

Precision: ``BeliefFilter(precision="float32")`` (``belief.precision`` in the config) keeps
beliefs, the motion model's coefficients and the filter's arithmetic in float32, through the
same kernels: half the memory, and a prediction and update about 1.7x as fast (twice as many
numbers per vector instruction, half the bytes through the caches). Marginals are float64
either way (summed from the float32 entries). Its beliefs differ from float64's by rounding
(about 1e-7 relative per operation); detections depend on the poses and the target only, so
under the same actions an episode moves and detects as in float64, while what is read from the
belief (observations, rewards, a planner's scores) rounds, and a planner may break a near-tie
the other way. A float32 filter's floor must be 0 or at least 1e-30
(:data:`~tracking_env.config.FLOAT32_LEAST_FLOOR`), far above float32's smallest normal number
(1.2e-38), so the support and subnormal guarantees above hold as they are (the default 1e-12
is).

A :class:`BeliefFilter` owns scratch buffers, so one instance must not be used by several
threads at once.
"""

from __future__ import annotations

import math
import operator

import numpy as np

from tracking_env._jit import jit
from tracking_env.city import City
from tracking_env.config import FLOAT32_LEAST_FLOOR, Config
from tracking_env.grid import DIRECTIONS, Grid
from tracking_env.parallel import over_worlds

#: Number of compass directions, the first axis of a belief.
N_DIRECTIONS: int = 8
#: What an update that rules out every free cell may fall back to (``BeliefFilter(recovery=...)``).
RECOVERY_RULES: tuple[str, ...] = ("prediction", "uniform", "error")
#: Who shares the probability ``1 - P_c`` of turning (``BeliefFilter(turn_split=...)``).
TURN_SPLITS: tuple[str, ...] = ("all", "no_reverse")
#: The floating-point types a belief may have (``BeliefFilter(precision=...)``).
PRECISIONS: dict[str, type[np.floating]] = {"float64": np.float64, "float32": np.float32}


class BeliefRecoveryError(ValueError):
    """An update ruled out every free cell and the filter was told to raise (``recovery="error"``)."""


_DR: tuple[int, ...] = tuple(int(v) for v in DIRECTIONS[:, 0])
_DC: tuple[int, ...] = tuple(int(v) for v in DIRECTIONS[:, 1])
# Fast math without the no-NaN and no-infinity assumptions: sums may be reordered, so they
# vectorize, while the NaN and infinity tests stay valid. Without "contract" too: numba fused
# multiply-adds differently when it compiled a kernel in-process and in the object code it
# caches, so a process that compiled the kernels and one that loaded them computed different
# beliefs, and different episodes, from the same seed.
_FAST = {"nsz", "arcp", "afn", "reassoc"}

# The kernels work on flat views of (8, rows, cols) arrays, entry (d, r, c) at index
# (d * rows + r) * cols + c, and index them with unsigned integers: signed indices make
# numba test each one for wrap-around, which keeps the loops from vectorizing.


@jit(fastmath=_FAST)
def _normalize(x: np.ndarray, total: float, floor: float, free: np.ndarray) -> None:
    """Scale the flat (8 * n_cells) ``x`` of positive finite sum ``total`` to sum 1, then apply the floor.

    The floor lifts every entry of a free cell (``free`` (n_cells,) bool) below ``floor`` up to
    ``floor`` and rescales the whole to sum 1 again. The test for a lift looks at each entry on
    its own and the added mass is a sum of non-negative terms, so no decision rests on a
    difference of (reordered) sums: the floor acts the same on every compiler.
    """
    n_cells = free.size
    # Every scalar in the belief's own type, so that a float32 belief is worked in float32.
    one = x.dtype.type(1.0)
    zero = x.dtype.type(0.0)
    least = x.dtype.type(floor)
    scale = one / x.dtype.type(total)
    added = zero
    for d in range(N_DIRECTIONS):
        for k in range(n_cells):
            i = np.uint64(d * n_cells + k)
            v = x[i] * scale
            lift = least - v if (free[np.uint64(k)] and v < least) else zero
            x[i] = v + lift
            added += lift
    if added > zero:
        rescale = one / (one + added)
        for k in range(x.size):
            x[np.uint64(k)] *= rescale


@jit(fastmath=_FAST)
def _substep(
    src: np.ndarray,
    dst: np.ndarray,
    keep: float,
    gain: float,
    scaled: np.ndarray,
    admissible: np.ndarray,
    coef: tuple[np.ndarray, np.ndarray],
    stay: np.ndarray,
) -> float:
    """``dst <- keep src + gain T(src)`` for one cell move ``T`` of the (8, R, C) ``src``.

    Returns the total mass of ``dst``. A whole move is ``keep = 0, gain = 1``; the fractional
    move ``f`` is ``keep = 1 - f, gain = f``. ``coef`` is the pair of :func:`_split_coefficients`:
    the (3, R, C) per-cell coefficients of the split over all 7 other directions and, for the
    split that never reverses, the (3, 8, R, C) per-direction ones (empty, (0, 8, R, C), for
    the first split).

    Split over all 7: from ``(d, s)`` the move ``d'`` has weight ``w(d, d') = q + g [d == d']``
    (``q = (1 - P_c) / 7``, ``g = P_c - q``) over ``Z[d, s]``, the sum of the admissible weights:
    ``Z = q (n(s) - 1) + P_c`` when ``d`` is admissible at ``s`` and ``q n(s)`` when not, with ``n(s)``
    the number of admissible moves. Summed over ``d``, the mass leaving ``s`` in an admissible
    direction ``d'`` is ``scaled[s] + coef[0][2, s] src[d', s]`` with
    ``scaled[s] = sum_d src[d, s] q / Z[d, s]``, computed once per cell into the (R, C)
    scratch: ``coef[0]`` (3, R, C) holds ``q / Z`` for admissible and for inadmissible ``d`` and
    ``g / Z`` (0 where ``Z = 0``).

    Split that never reverses: ``Z`` also depends on whether the reverse of ``d`` is
    admissible, so the coefficients are per direction: ``coef[1]`` holds the share of every
    admissible move, the forward move's extra and the reverse move's extra (which cancels the
    share), and the mass leaving ``s`` in direction ``d'`` is ``scaled[s] + forward[d', s]
    src[d', s] + reverse[d'', s] src[d'', s]``, ``d''`` the reverse of ``d'``.

    ``stay`` (K,) lists the flat indices of the (d, r, c) with no move on free cells, which
    keep their mass.
    """
    n_dir, rows, cols = src.shape
    n_cells = rows * cols
    s = src.ravel()
    o = dst.ravel()
    sc = scaled.ravel()
    m = admissible.ravel()
    per_cell, per_direction = coef
    turn_a = per_cell[0].ravel()
    turn_b = per_cell[1].ravel()
    forward = per_cell[2].ravel()
    never_reverse = per_direction.shape[0] > 0
    zero = s.dtype.type(0.0)
    kept = s.dtype.type(keep)
    gained = s.dtype.type(gain)
    # Empty (size 0) for the split over all 7, whose loops never read them.
    share = per_direction[0:1].ravel()
    ahead = per_direction[1:2].ravel()
    back = per_direction[2:3].ravel()
    if never_reverse:
        for k in range(n_cells):
            acc = zero
            for d in range(N_DIRECTIONS):
                i = np.uint64(d * n_cells + k)
                acc += s[i] * share[i]
            sc[np.uint64(k)] = acc
    else:
        for k in range(n_cells):
            cell = np.uint64(k)
            a = turn_a[cell]
            b = turn_b[cell]
            acc = zero
            for d in range(N_DIRECTIONS):
                i = np.uint64(d * n_cells + k)
                acc += s[i] * (a if m[i] else b)
            sc[cell] = acc
    total = zero
    for d in range(n_dir):
        # In flat cell indices a move is a constant offset. A destination whose source wraps
        # around a row end reads a first- or last-column source moving further out: that move
        # is inadmissible, so the destination receives nothing from it, as it must.
        offset = _DR[d] * cols + _DC[d]
        lo = max(0, offset)
        hi = min(n_cells, n_cells + offset)
        plane = d * n_cells
        reverse_plane = ((d + N_DIRECTIONS // 2) % N_DIRECTIONS) * n_cells
        for j in range(lo):
            v = kept * s[np.uint64(plane + j)]
            o[np.uint64(plane + j)] = v
            total += v
        for j in range(hi, n_cells):
            v = kept * s[np.uint64(plane + j)]
            o[np.uint64(plane + j)] = v
            total += v
        if never_reverse:
            for j in range(lo, hi):
                cell = np.uint64(j - offset)
                i = np.uint64(plane + j - offset)
                r = np.uint64(reverse_plane + j - offset)
                # The reverse's extra cancels its share: clip the rounding error at 0.
                moved = max(sc[cell] + ahead[i] * s[i] + back[r] * s[r], zero) if m[i] else zero
                v = kept * s[np.uint64(plane + j)] + gained * moved
                o[np.uint64(plane + j)] = v
                total += v
        else:
            for j in range(lo, hi):
                cell = np.uint64(j - offset)
                i = np.uint64(plane + j - offset)
                # g < 0 when P_c < q: clip the rounding error of the cancellation at 0.
                moved = max(sc[cell] + forward[cell] * s[i], zero) if m[i] else zero
                v = kept * s[np.uint64(plane + j)] + gained * moved
                o[np.uint64(plane + j)] = v
                total += v
    for k in range(stay.size):
        i = np.uint64(stay[k])
        o[i] += gained * s[i]
        total += gained * s[i]
    return total


@jit
def _one_step(
    src: np.ndarray,
    dst: np.ndarray,
    n_sub: int,
    fraction: float,
    work: np.ndarray,
    scaled: np.ndarray,
    admissible: np.ndarray,
    coef: tuple[np.ndarray, np.ndarray],
    stay: np.ndarray,
) -> float:
    """One env step of the motion model from the (8, R, C) ``src`` into ``dst``, unnormalized.

    ``n_sub`` whole moves and, when ``fraction > 0``, a fractional one that mixes ``(1 -
    fraction)`` of the belief before it with ``fraction`` of the belief after it. The moves
    alternate between ``dst`` and the scratch plane ``work`` (8, R, C), timed so that the
    last one writes ``dst``: three buffers in all, which keeps the step's memory in cache.
    ``dst`` and ``work`` must not overlap ``src`` (with no move at all, ``dst`` is a copy of
    ``src``). Returns the total mass of ``dst``.
    """
    moves = n_sub + (1 if fraction > 0.0 else 0)
    one = src.dtype.type(1.0)
    zero = src.dtype.type(0.0)
    part = src.dtype.type(fraction)
    total = zero
    if moves == 0:
        flat_src = src.ravel()
        flat_dst = dst.ravel()
        for k in range(flat_src.size):
            flat_dst[k] = flat_src[k]
            total += flat_src[k]
        return total
    for k in range(moves):
        target = dst if (moves - 1 - k) % 2 == 0 else work
        keep, gain = (one - part, part) if k == n_sub else (zero, one)
        total = _substep(src, target, keep, gain, scaled, admissible, coef, stay)
        src = target
    return total


@jit
def _predict_batch(
    belief: np.ndarray,
    out: np.ndarray,
    steps: int,
    n_sub: int,
    fraction: float,
    work: np.ndarray,
    scaled: np.ndarray,
    admissible: np.ndarray,
    coef: tuple[np.ndarray, np.ndarray],
    stay: np.ndarray,
    floor: float,
    free: np.ndarray,
) -> int:
    """``steps`` env steps of each (8, R, C) item of ``belief`` (B, 8, R, C) into ``out``.

    Each env step is :func:`_one_step` with the scratch ``work[0]``, then normalized and
    floored; after the first, a step starts from a copy of ``out`` in ``work[1]``. Returns the
    number of items that held no positive finite mass on free cells (their ``out`` is left
    undefined).
    """
    n_bad = 0
    for b in range(belief.shape[0]):
        src = belief[b]
        for step in range(steps):
            if step > 0:
                work[1] = out[b]
                src = work[1]
            total = _one_step(src, out[b], n_sub, fraction, work[0], scaled, admissible, coef, stay)
            if not (total > 0.0 and total < math.inf):
                n_bad += 1
                break
            _normalize(out[b].ravel(), total, floor, free)
    return n_bad


@jit(fastmath=_FAST)
def _apply_likelihood(x: np.ndarray, likelihood: np.ndarray, marginal: np.ndarray) -> float:
    """``x <- likelihood * x`` for the (8, R, C) ``x`` and (R, C) ``likelihood``, writing the
    sum of ``x`` over directions before it into ``marginal`` (R, C); returns the new total."""
    n_cells = likelihood.size
    flat = x.ravel()
    lik = likelihood.ravel()
    marg = marginal.ravel()
    for k in range(n_cells):
        marg[np.uint64(k)] = 0.0
    total = flat.dtype.type(0.0)
    for d in range(N_DIRECTIONS):
        for k in range(n_cells):
            cell = np.uint64(k)
            i = np.uint64(d * n_cells + k)
            v = flat[i]
            marg[cell] += v
            w = lik[cell] * v
            flat[i] = w
            total += w
    return total


@jit
def _predict_update(
    belief: np.ndarray,
    likelihood: np.ndarray,
    out: np.ndarray,
    marginal: np.ndarray,
    n_sub: int,
    fraction: float,
    work: np.ndarray,
    scaled: np.ndarray,
    admissible: np.ndarray,
    coef: tuple[np.ndarray, np.ndarray],
    stay: np.ndarray,
    floor: float,
    free: np.ndarray,
) -> int:
    """The posterior of one env step into ``out`` and the predicted marginal into ``marginal``.

    Returns 0 when done, 1 when the likelihood ruled every cell out (``out`` and
    ``marginal`` are undefined), 2 when ``belief`` held no positive finite mass, 3 when a
    likelihood entry is negative or NaN (nothing is written).
    """
    lik = likelihood.ravel()
    for k in range(lik.size):
        if not lik[k] >= 0.0:
            return 3
    predicted = _one_step(belief, out, n_sub, fraction, work[0], scaled, admissible, coef, stay)
    if not (predicted > 0.0 and predicted < math.inf):
        return 2
    total = _apply_likelihood(out, likelihood, marginal)
    if not (total > 0.0 and total < math.inf):
        return 1
    _normalize(out.ravel(), total, floor, free)
    scale = 1.0 / predicted
    flat = marginal.ravel()
    for k in range(flat.size):
        flat[k] *= scale
    return 0


@jit
def _predict_stack(
    out: np.ndarray,
    n_sub: int,
    fraction: float,
    work: np.ndarray,
    scaled: np.ndarray,
    admissible: np.ndarray,
    coef: tuple[np.ndarray, np.ndarray],
    stay: np.ndarray,
    floor: float,
    free: np.ndarray,
) -> int:
    """Fill ``out[k + 1] = predict(out[k])`` for the (n+1, B, 8, R, C) ``out``; returns bad items."""
    n_bad = 0
    for k in range(out.shape[0] - 1):
        n_bad += _predict_batch(
            out[k], out[k + 1], 1, n_sub, fraction, work, scaled, admissible, coef, stay, floor, free
        )
    return n_bad


@jit(fastmath=_FAST)
def _update_batch(
    belief: np.ndarray,
    likelihood: np.ndarray,
    out: np.ndarray,
    uniform: np.ndarray,
    floor: float,
    free: np.ndarray,
    to_prediction: bool,
    recovered: np.ndarray,
) -> int:
    """Posterior of each item of ``belief`` (B, 8, R, C) under ``likelihood`` (1 or B, R, C).

    Writes ``out`` (which may be ``belief``) and the (B,) flags ``recovered``; ``free``
    (R * C,) bool marks the cells the floor applies to. An item the likelihood rules out falls
    back to ``belief`` (normalized) when ``to_prediction`` and it holds mass, else to ``uniform``. Returns -1 when a likelihood entry is
    negative or NaN (nothing is written), else the number of recovered items.
    """
    n_cells = likelihood.shape[1] * likelihood.shape[2]
    flat = likelihood.ravel()
    n_bad = 0.0
    for k in range(flat.size):
        n_bad += 0.0 if flat[np.uint64(k)] >= 0.0 else 1.0
    if n_bad > 0.0:
        return -1
    n_recovered = 0
    for b in range(belief.shape[0]):
        lik = likelihood[b if likelihood.shape[0] > 1 else 0].ravel()
        x = belief[b].ravel()
        o = out[b].ravel()
        total = x.dtype.type(0.0)
        for d in range(N_DIRECTIONS):
            for k in range(n_cells):
                total += lik[np.uint64(k)] * x[np.uint64(d * n_cells + k)]
        recovered[b] = not (total > 0.0 and total < math.inf)
        if not recovered[b]:
            for d in range(N_DIRECTIONS):
                for k in range(n_cells):
                    i = np.uint64(d * n_cells + k)
                    o[i] = lik[np.uint64(k)] * x[i]
            _normalize(o, total, floor, free)
            continue
        n_recovered += 1
        total = x.dtype.type(0.0)
        for k in range(x.size):
            total += x[np.uint64(k)]
        if to_prediction and total > 0.0 and total < math.inf:
            o[:] = x
            _normalize(o, total, floor, free)
        else:
            o[:] = uniform.ravel()
    return n_recovered


@jit(fastmath=_FAST)
def _marginal(belief: np.ndarray, out: np.ndarray, n_cells: int) -> None:
    """Sum the flat (B * 8 * n_cells) ``belief`` over directions into the flat (B * n_cells) ``out``."""
    for b in range(out.size // n_cells):
        for k in range(n_cells):
            acc = 0.0
            for d in range(N_DIRECTIONS):
                acc += belief[np.uint64((b * N_DIRECTIONS + d) * n_cells + k)]
            out[np.uint64(b * n_cells + k)] = acc


def _split_coefficients(
    adm: np.ndarray, p_continue: float, turn_split: str
) -> tuple[tuple[np.ndarray, np.ndarray], np.ndarray]:
    """The motion model's coefficients for :func:`_substep` and which (d, cell) move at all.

    Args:
        adm: (8, R, C) bool admissible moves.
        p_continue: P_c in [0, 1].
        turn_split: one of :data:`TURN_SPLITS`.

    Returns:
        ``((per_cell (3, R, C), per_direction (3 or 0, 8, R, C)), moving (8, R, C) bool)``:
        the coefficients described in :func:`_substep` (``per_direction`` empty for "all"),
        and False where a (d, cell) has no move (its mass stays).
    """
    rows, cols = adm.shape[1:]
    n_moves = adm.sum(axis=0).astype(np.float64)
    q = (1.0 - p_continue) / (N_DIRECTIONS - 1)
    g = p_continue - q
    z_adm = np.where(n_moves > 0, q * (n_moves - 1) + p_continue, 0.0)
    z_not = q * n_moves
    # A cell with one admissible move sends it everything: its forward weight P_c / Z = 1
    # is written whole, as q / Z and g / Z would cancel (and overflow) when P_c << q.
    single = (n_moves == 1) & (z_adm > 0.0)
    many = n_moves > 1
    per_cell = np.zeros((3, rows, cols))
    if turn_split == "all":
        np.divide(q, z_adm, out=per_cell[0], where=many)
        np.divide(q, z_not, out=per_cell[1], where=z_not > 0.0)
        np.divide(g, z_adm, out=per_cell[2], where=many)
        per_cell[2][single] = 1.0
        moving = np.where(adm, z_adm[None] > 0.0, z_not[None] > 0.0)
        return (per_cell, np.zeros((0, N_DIRECTIONS, rows, cols))), moving
    # Never reversing: from (d, s) the forward move weighs P_c, each side move (neither forward
    # nor reverse) q = (1 - P_c) / 6, the reverse 0; when no move of positive weight is
    # admissible but the reverse is (a dead end), the reverse takes everything.
    q = (1.0 - p_continue) / (N_DIRECTIONS - 2)
    reverse_adm = np.roll(adm, N_DIRECTIONS // 2, axis=0)
    sides = n_moves[None] - adm - reverse_adm
    z = q * sides + p_continue * adm
    forward_only = adm & (sides == 0) & (p_continue > 0.0)
    dead_end = (z == 0.0) & reverse_adm
    spread = (z > 0.0) & ~forward_only
    per_direction = np.zeros((3, N_DIRECTIONS, rows, cols))
    np.divide(q, z, out=per_direction[0], where=spread)
    np.divide(p_continue - q, z, out=per_direction[1], where=spread)
    np.divide(-q, z, out=per_direction[2], where=spread)
    per_direction[1][forward_only] = 1.0
    per_direction[2][dead_end] = 1.0
    return (per_cell, per_direction), (z > 0.0) | dead_end


class BeliefFilter:
    """The Bayes filter of the target belief on one map: motion model, update and priors.

    Built once per map; the normalization of the motion model is precomputed. Beliefs are
    C-contiguous ``(8, rows, cols)`` arrays or ``(B, 8, rows, cols)`` batches of the filter's
    :attr:`dtype` (float64 unless ``precision="float32"``); see
    the module docstring for the model.

    Args:
        admissible: (8, rows, cols) bool, move ``d`` from cell ``(r, c)`` lands on a free cell
            of the grid (:meth:`City.moves_admissible <tracking_env.city.City.moves_admissible>`).
        p_continue: P_c, the probability of keeping the last direction, in [0, 1].
        moves_per_step: cell moves per env step, > 0 (whole sub-steps, then a fractional one).
        floor: every entry of a free cell is kept at least about this (lifted, then the belief
            renormalized), in [0, 1 / (8 * free cells)); 0 switches the floor off.
        free: (rows, cols) bool free cells; by default the cells that start or end an
            admissible move (a free cell with no free neighbour then counts as a building).
        prior_cell: (row, col) of the point prior :meth:`prior` returns; ``None``: uniform.
        prior_uniform_share: share of the point prior's mass spread uniformly over the free
            cells, in [0, 1], so that the prior has full support.
        recovery: what an update that rules out every free cell does (see the module
            docstring): "prediction" falls back to the predicted belief, "uniform" to the
            uniform belief, "error" raises :class:`BeliefRecoveryError`.
        turn_split: who shares ``1 - P_c`` (see the module docstring): "all" the 7 other
            directions, the reverse included (the paper's Fig. 2 as we read it); "no_reverse"
            the 6 that do not turn back.
        precision: the beliefs' floating-point type, "float64" or "float32" (see the module
            docstring). Likelihoods of either type are converted to it; marginals are float64.

    Raises:
        ValueError: inconsistent shapes, an admissible move leaving the grid or touching a
            cell ``free`` marks as a building, a parameter out of range, or a point prior
            outside the grid or on a building cell.
    """

    def __init__(
        self,
        admissible: np.ndarray,
        p_continue: float = 0.9,
        moves_per_step: float = 1.0,
        floor: float = 1e-12,
        free: np.ndarray | None = None,
        prior_cell: tuple[int, int] | None = None,
        prior_uniform_share: float = 0.0,
        recovery: str = "prediction",
        turn_split: str = "all",
        precision: str = "float64",
    ) -> None:
        adm = np.asarray(admissible)
        if adm.ndim != 3 or adm.shape[0] != N_DIRECTIONS or adm.dtype != bool:
            raise ValueError(f"admissible must be a (8, rows, cols) bool array, got {adm.dtype} {adm.shape}")
        if not 0.0 <= p_continue <= 1.0:
            raise ValueError(f"p_continue={p_continue!r} must lie in [0, 1]")
        if not 0.0 < moves_per_step < math.inf:
            raise ValueError(f"moves_per_step={moves_per_step!r} must be a finite number > 0")
        if not 0.0 <= floor < math.inf:
            raise ValueError(f"floor={floor!r} must be a finite number >= 0")
        if recovery not in RECOVERY_RULES:
            raise ValueError(f"recovery={recovery!r} must be one of {RECOVERY_RULES}")
        if turn_split not in TURN_SPLITS:
            raise ValueError(f"turn_split={turn_split!r} must be one of {TURN_SPLITS}")
        if precision not in PRECISIONS:
            raise ValueError(f"precision={precision!r} must be one of {tuple(PRECISIONS)}")
        self._dtype = np.dtype(PRECISIONS[precision])
        if precision == "float32" and 0.0 < floor < FLOAT32_LEAST_FLOOR:
            raise ValueError(
                f"floor={floor!r} must be 0 or at least {FLOAT32_LEAST_FLOOR:g} with precision='float32': "
                "a smaller floor would be a subnormal or zero float32"
            )
        if not 0.0 <= prior_uniform_share <= 1.0:
            raise ValueError(f"prior_uniform_share={prior_uniform_share!r} must lie in [0, 1]")
        rows, cols = adm.shape[1:]
        dest = np.zeros_like(adm)
        for d, (dr, dc) in enumerate(DIRECTIONS):
            src_r = slice(max(0, -dr), rows - max(0, dr))
            src_c = slice(max(0, -dc), cols - max(0, dc))
            if adm[d].sum() != adm[d, src_r, src_c].sum():
                raise ValueError(f"an admissible move in direction {d} leaves the grid")
            dest[d, max(0, dr) : rows - max(0, -dr), max(0, dc) : cols - max(0, -dc)] = adm[d, src_r, src_c]
        if free is None:
            free_mask = adm.any(axis=0) | dest.any(axis=0)
        else:
            free_mask = np.asarray(free, dtype=bool)
            if free_mask.shape != (rows, cols):
                raise ValueError(f"free has shape {free_mask.shape}, expected {(rows, cols)}")
            if (adm & ~free_mask).any() or (dest & ~free_mask).any():
                raise ValueError("an admissible move starts or ends on a cell that free marks as a building")
        if not free_mask.any():
            raise ValueError("the map has no free cell")
        if floor * N_DIRECTIONS * free_mask.sum() >= 1.0:
            raise ValueError(
                f"floor={floor!r} must be below 1 / (8 x {free_mask.sum()} free cells) = "
                f"{1.0 / (N_DIRECTIONS * free_mask.sum()):.3g}: a floor that high is no floor but a uniform belief"
            )

        self._admissible = np.ascontiguousarray(adm)
        self._free = free_mask.copy()
        self._free_flat = np.ascontiguousarray(free_mask.ravel())
        self._p_continue = float(p_continue)
        self._moves_per_step = float(moves_per_step)
        self._substeps = math.floor(moves_per_step + 1e-12)
        self._fraction = max(0.0, self._moves_per_step - self._substeps)
        if self._fraction < 1e-12:
            self._fraction = 0.0
        self._floor = float(floor)
        self._turn_split = turn_split
        coef, moving = _split_coefficients(adm, self._p_continue, turn_split)
        self._coef = (coef[0].astype(self._dtype), coef[1].astype(self._dtype))
        self._stay = np.flatnonzero(~moving & free_mask[None]).astype(np.int64)

        uniform = np.where(free_mask, 1.0 / (N_DIRECTIONS * free_mask.sum()), 0.0).astype(self._dtype)
        self._uniform = np.ascontiguousarray(np.broadcast_to(uniform, (N_DIRECTIONS, rows, cols)))
        self._tmp = np.zeros((2, N_DIRECTIONS, rows, cols), dtype=self._dtype)
        self._scaled = np.zeros((rows, cols), dtype=self._dtype)
        self._flag = np.zeros(1, dtype=bool)
        #: The motion model's arguments of the prediction kernels, in their order.
        self._motion = (
            self._substeps,
            self._fraction,
            self._tmp,
            self._scaled,
            self._admissible,
            self._coef,
            self._stay,
            self._floor,
            self._free_flat,
        )
        self._prior_share = float(prior_uniform_share)
        self._recovery = recovery
        self._prior_cell: tuple[int, int] | None = None
        if prior_cell is not None:
            self.point(*prior_cell)
            self._prior_cell = (int(prior_cell[0]), int(prior_cell[1]))
        # The prior, computed on first use (every reset starts from a copy).
        self._prior: np.ndarray | None = None

    @classmethod
    def from_config(cls, config: Config, city: City) -> BeliefFilter:
        """The filter of ``config.belief`` on ``city``, with the configured prior.

        Raises:
            ValueError: the point prior ``config.belief.prior_point`` (north, east m) lies
                outside the grid or on a building cell.
        """
        prior_cell = None
        if config.belief.prior == "point":
            north, east = config.belief.prior_point[0]
            prior_cell = _cell_of(city.grid, north, east)
        return cls(
            city.moves_admissible(),
            p_continue=config.belief.p_continue,
            turn_split=config.belief.turn_split,
            moves_per_step=config.belief_moves_per_step,
            floor=config.belief.floor,
            free=city.free,
            prior_cell=prior_cell,
            prior_uniform_share=config.belief.prior_uniform_share,
            recovery=config.belief.recovery,
            precision=config.belief.precision,
        )

    @property
    def shape(self) -> tuple[int, int, int]:
        """(8, rows, cols): the shape of one belief."""
        return self._uniform.shape  # type: ignore[return-value]

    @property
    def free(self) -> np.ndarray:
        """(rows, cols) bool free cells (a copy)."""
        return self._free.copy()

    @property
    def dtype(self) -> np.dtype:
        """The beliefs' floating-point type (float64 or float32)."""
        return self._dtype

    @property
    def turn_split(self) -> str:
        """Who shares ``1 - P_c``: "all" 7 other directions or "no_reverse" (see :data:`TURN_SPLITS`)."""
        return self._turn_split

    @property
    def p_continue(self) -> float:
        """P_c: probability that the target keeps its last direction."""
        return self._p_continue

    @property
    def moves_per_step(self) -> float:
        """Cell moves per env step (whole sub-steps plus a fraction)."""
        return self._moves_per_step

    @property
    def floor(self) -> float:
        """Free entries below this are lifted to it after every prediction and update (see the module docstring)."""
        return self._floor

    def uniform(self) -> np.ndarray:
        """(8, rows, cols) belief uniform over free cells, split evenly over the 8 directions."""
        return self._uniform.copy()

    def point(self, row: int, col: int) -> np.ndarray:
        """(8, rows, cols) belief certain of cell ``(row, col)`` (row north, col east), 1/8 per direction.

        Raises:
            ValueError: the cell is outside the grid or a building cell.
        """
        rows, cols = self._free.shape
        if not (0 <= row < rows and 0 <= col < cols):
            raise ValueError(f"point prior cell (row {row}, col {col}) is outside the {rows} x {cols} grid")
        if not self._free[row, col]:
            raise ValueError(
                f"point prior cell (row {row}, col {col}) is a building cell: the target can only be on a free cell"
            )
        belief = np.zeros(self.shape, dtype=self._dtype)
        belief[:, row, col] = 1.0 / N_DIRECTIONS
        return belief

    def prior(self) -> np.ndarray:
        """(8, rows, cols) initial belief, floored: uniform, or the point prior mixed with the uniform belief.

        With a point prior cell, ``(1 - s) point + s uniform`` for ``s = prior_uniform_share``;
        the floor then lifts every free entry, so the prior has full support over the free
        cells whenever ``s > 0`` or ``floor > 0``.
        """
        if self._prior_cell is None:
            return self.uniform()
        if self._prior is None:
            point = self.point(*self._prior_cell)
            belief = (1.0 - self._prior_share) * point + self._prior_share * self._uniform
            _normalize(belief.ravel(), float(belief.sum()), self._floor, self._free_flat)
            belief.setflags(write=False)
            self._prior = belief
        return self._prior.copy()

    def marginal(self, belief: np.ndarray) -> np.ndarray:
        """(rows, cols) cell probabilities of an (8, rows, cols) belief; (B, rows, cols) for a batch."""
        x = np.ascontiguousarray(belief, dtype=self._dtype)
        if x.shape[-3:] != self.shape or x.ndim > 4:
            raise ValueError(f"belief has shape {x.shape}, expected {self.shape} or (B, *{self.shape})")
        out = np.empty(x.shape[:-3] + x.shape[-2:])
        _marginal(x.reshape(-1), out.reshape(-1), self._free.size)
        return out

    def predict(self, belief: np.ndarray, steps: int = 1, out: np.ndarray | None = None) -> np.ndarray:
        """The belief ``steps`` env steps (``steps * moves_per_step`` cell moves) later, without measurement.

        Args:
            belief: (8, rows, cols) or (B, 8, rows, cols) of the filter's dtype, C-contiguous.
            steps: env steps, >= 0 (0 returns a copy).
            out: optional C-contiguous array of the filter's dtype and the belief's shape to write into; it
                must not overlap ``belief``.

        Returns:
            ``out`` (a new array when not given), each item summing to 1.

        Raises:
            ValueError: bad shapes or ``out``, or an item with no positive finite mass on free cells.
        """
        b4 = self._as_batch(belief)
        out = self._check_out(out, belief.shape, belief)
        steps = operator.index(steps)
        if steps < 0:
            raise ValueError(f"steps={steps!r} must be >= 0")
        if steps == 0:
            out[...] = belief
            return out
        n_bad = _predict_batch(b4, out.reshape(b4.shape), steps, *self._motion)
        if n_bad:
            raise ValueError("cannot predict a belief with no positive finite mass on free cells")
        return out

    def predict_many(self, belief: np.ndarray, n: int, out: np.ndarray | None = None) -> np.ndarray:
        """The stack ``[b, predict(b), ..., predict^n(b)]`` (env steps), shape (n+1, *belief.shape).

        Args:
            belief: (8, rows, cols) or (B, 8, rows, cols) of the filter's dtype, C-contiguous.
            n: env steps ahead, >= 0.
            out: optional C-contiguous (n+1, *belief.shape) array of the filter's dtype not overlapping ``belief``.

        Raises:
            ValueError: as :meth:`predict`.
        """
        b4 = self._as_batch(belief)
        n = operator.index(n)
        if n < 0:
            raise ValueError(f"n={n!r} must be >= 0")
        out = self._check_out(out, (n + 1, *belief.shape), belief)
        out5 = out.reshape((n + 1, *b4.shape))
        out5[0] = b4
        n_bad = _predict_stack(out5, *self._motion)
        if n_bad:
            raise ValueError("cannot predict a belief with no positive finite mass on free cells")
        return out

    def update(
        self, belief: np.ndarray, likelihood: np.ndarray, out: np.ndarray | None = None
    ) -> tuple[np.ndarray, bool | np.ndarray]:
        """The posterior ``likelihood * belief`` normalized, with recovery (see the module docstring).

        Args:
            belief: (8, rows, cols) or (B, 8, rows, cols) C-contiguous predicted belief of the filter's dtype.
            likelihood: (rows, cols) likelihood of the measurements per cell, >= 0 (any
                scale); for a batch, (rows, cols) shared by all items or (B, rows, cols).
            out: optional C-contiguous array of the filter's dtype and the belief's shape; may be ``belief``
                itself (in place) but must not overlap it otherwise.

        Returns:
            (posterior, recovered): ``recovered`` is True when the likelihood ruled every
            cell out and the fallback was used; a (B,) bool array for a batch.

        Raises:
            ValueError: bad shapes, or a negative or NaN likelihood entry.
        """
        b4 = self._as_batch(belief)
        if out is not belief:
            out = self._check_out(out, belief.shape, belief)
        lik = np.ascontiguousarray(likelihood, dtype=self._dtype)
        grid_shape = self.shape[1:]
        if lik.shape == grid_shape:
            lik = lik.reshape(1, *grid_shape)
        elif belief.ndim != 4 or lik.shape != (b4.shape[0], *grid_shape):
            raise ValueError(f"likelihood has shape {lik.shape}, expected {grid_shape}")
        flags = self._flag if belief.ndim == 3 else np.zeros(b4.shape[0], dtype=bool)
        status = _update_batch(
            b4,
            lik,
            out.reshape(b4.shape),
            self._uniform,
            self._floor,
            self._free_flat,
            self._recovery == "prediction",
            flags,
        )
        if status < 0:
            raise ValueError("the likelihood has a negative or NaN entry: likelihoods must be >= 0")
        if status > 0 and self._recovery == "error":
            raise BeliefRecoveryError(
                "the likelihood rules out every free cell the belief holds mass on: the measurements "
                "contradict the map or the motion model (belief.recovery='error')"
            )
        if belief.ndim == 3:
            return out, bool(status)
        return out, flags

    def predict_update(
        self, belief: np.ndarray, likelihood: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, bool]:
        """One env step of the filter: the posterior of the prediction of ``belief`` under ``likelihood``.

        The same as ``update(predict(belief), likelihood)`` except that the floor applies once,
        after the update, and in fewer passes over the belief (the environment's hot path).
        The prediction is therefore not floored: ``predicted_marginal`` may differ from the
        marginal of :meth:`predict` by the mass below the floor (at most size x ``floor``). On
        recovery the fallback is :meth:`update` of :meth:`predict`, floored as they are.

        Args:
            belief: (8, rows, cols) C-contiguous, of the filter's dtype.
            likelihood: (rows, cols), >= 0 (converted to the filter's dtype).

        Returns:
            (posterior, predicted_marginal, recovered): ``predicted_marginal`` (rows, cols) is
            the marginal of ``predict(belief)``; ``recovered`` as in :meth:`update`.

        Raises:
            ValueError: bad shapes, a negative or NaN likelihood entry, or a belief with no positive
                finite mass on free cells.
        """
        self._as_batch(belief)
        if belief.ndim != 3:
            raise ValueError(f"belief has shape {belief.shape}, expected {self.shape}")
        lik = np.ascontiguousarray(likelihood, dtype=self._dtype)
        if lik.shape != self.shape[1:]:
            raise ValueError(f"likelihood has shape {lik.shape}, expected {self.shape[1:]}")
        out = np.empty(self.shape, dtype=self._dtype)
        marginal = np.empty(self.shape[1:])
        status = _predict_update(belief, lik, out, marginal, *self._motion)
        if status == 3:
            raise ValueError("the likelihood has a negative or NaN entry: likelihoods must be >= 0")
        if status == 2:
            raise ValueError("cannot predict a belief with no positive finite mass on free cells")
        if status == 0:
            return out, marginal, False
        predicted = self.predict(belief)
        posterior, recovered = self.update(predicted, lik)
        return posterior, self.marginal(predicted), recovered

    def _as_batch(self, belief: np.ndarray) -> np.ndarray:
        """(B, 8, rows, cols) view of a belief of one or B items."""
        if not isinstance(belief, np.ndarray) or belief.dtype != self._dtype or not belief.flags.c_contiguous:
            raise ValueError(f"a belief of this filter must be a {self._dtype} C-contiguous numpy array")
        if belief.shape == self.shape:
            return belief.reshape(1, *self.shape)
        if belief.ndim == 4 and belief.shape[1:] == self.shape:
            return belief
        raise ValueError(f"belief has shape {belief.shape}, expected {self.shape} or (B, *{self.shape})")

    def _check_out(self, out: np.ndarray | None, shape: tuple[int, ...], belief: np.ndarray) -> np.ndarray:
        """``out`` checked against ``shape`` and for overlap with ``belief``, or a new array."""
        if out is None:
            return np.empty(shape, dtype=self._dtype)
        if (
            not isinstance(out, np.ndarray)
            or out.shape != shape
            or out.dtype != self._dtype
            or not out.flags.c_contiguous
        ):
            raise ValueError(f"out must be a {self._dtype} C-contiguous array of shape {shape}")
        if np.may_share_memory(out, belief):
            raise ValueError("out must not overlap the belief")
        return out


def _cell_of(grid: Grid, north: float, east: float) -> tuple[int, int]:
    """(row, col) of the cell holding (north, east) metres.

    Raises:
        ValueError: the point lies outside the grid.
    """
    r, c = grid.cell_of(north, east)
    row, col = int(r), int(c)
    if not grid.inside(row, col):
        raise ValueError(f"point prior (north {north} m, east {east} m) lies outside the grid")
    return row, col


@jit(nogil=True)
def _predict_update_worlds(
    belief: np.ndarray,
    likelihood: np.ndarray,
    out: np.ndarray,
    marginal: np.ndarray,
    status: np.ndarray,
    n_sub: int,
    fraction: float,
    admissible: np.ndarray,
    coef: tuple[np.ndarray, np.ndarray],
    stay: np.ndarray,
    floor: float,
    free: np.ndarray,
    lo: int,
    hi: int,
) -> None:
    """:func:`_predict_update` of the worlds ``lo .. hi - 1`` (see :mod:`tracking_env.parallel`).

    ``belief`` and ``out`` (B, 8, R, C), ``likelihood`` and ``marginal`` (B, R, C); ``status``
    (B,) receives each world's return code. The chunk's worlds share one scratch, allocated
    here, which stays in cache from one world to the next (every move overwrites all of it
    before reading it).
    """
    work = np.empty((1, belief.shape[1], belief.shape[2], belief.shape[3]), dtype=belief.dtype)
    scaled = np.empty((belief.shape[2], belief.shape[3]), dtype=belief.dtype)
    for b in range(lo, hi):
        status[b] = _predict_update(
            belief[b],
            likelihood[b],
            out[b],
            marginal[b],
            n_sub,
            fraction,
            work,
            scaled,
            admissible,
            coef,
            stay,
            floor,
            free,
        )


def predict_update_batch(
    belief_filter: BeliefFilter, belief: np.ndarray, likelihood: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:meth:`BeliefFilter.predict_update` of B worlds in one kernel, in chunks of worlds on
    threads (:func:`~tracking_env.parallel.over_worlds`).

    World b's result is that of ``predict_update(belief[b], likelihood[b])`` computed by the
    same per-world kernel, so it does not depend on B or on the number of threads.

    Args:
        belief_filter: the filter (its motion model and floor).
        belief: (B, 8, rows, cols) C-contiguous, of the filter's dtype.
        likelihood: (B, rows, cols) floating point, >= 0 (converted to the filter's dtype).

    Returns:
        (posterior (B, 8, rows, cols), predicted_marginal (B, rows, cols), recovered (B,) bool).

    Raises:
        ValueError: bad shapes, a negative or NaN likelihood entry, or a belief with no positive
            finite mass on free cells (naming the world).
    """
    f = belief_filter
    b4 = f._as_batch(belief)
    n = b4.shape[0]
    grid_shape = f.shape[1:]
    if belief.ndim != 4 or likelihood.shape != (n, *grid_shape) or likelihood.dtype.kind != "f":
        raise ValueError(
            f"belief {belief.shape} and likelihood {likelihood.shape} must be (B, *{f.shape}) and "
            f"(B, *{grid_shape}) floating point"
        )
    lik = np.ascontiguousarray(likelihood, dtype=f.dtype)
    out = np.empty_like(b4)
    marginal = np.empty((n, *grid_shape))
    status = np.empty(n, dtype=np.int64)
    over_worlds(
        _predict_update_worlds,
        n,
        b4,
        lik,
        out,
        marginal,
        status,
        f._substeps,
        f._fraction,
        f._admissible,
        f._coef,
        f._stay,
        f._floor,
        f._free_flat,
    )
    recovered = np.zeros(n, dtype=bool)
    if not np.count_nonzero(status):
        return out, marginal, recovered
    for b in np.flatnonzero(status).tolist():
        if status[b] == 3:
            raise ValueError(
                f"world {b}: the likelihood has a negative or NaN entry: likelihoods must be >= 0"
            )
        if status[b] == 2:
            raise ValueError(f"world {b}: cannot predict a belief with no positive finite mass on free cells")
        posterior, marginal[b], recovered[b] = f.predict_update(b4[b], lik[b])
        out[b] = posterior
    return out, marginal, recovered
