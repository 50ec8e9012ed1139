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
product over sensors) shared by the 8 directions. Which sensors' likelihoods enter ``L`` is the
world's choice (``belief.miss_update``: every vehicle's, a miss contributing 1 - P_D, or only the
vehicles' that detected; see :class:`~tracking_env.config.BeliefConfig`).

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
from collections.abc import Callable
from typing import Any

import numpy as np

from tracking_env._jit import jit
from tracking_env.city import City
from tracking_env.config import FLOAT32_LEAST_FLOOR, Config
from tracking_env.filter_kernels import (
    FAST_MATH,
    N_DIRECTIONS,
    lane_sum,
    move_offsets,
    normalize,
    padded_layout,
    predict_into,
)
from tracking_env.grid import DIRECTIONS, Grid
from tracking_env.parallel import n_threads, over_chunks

#: What an update that rules out every free cell may fall back to (``BeliefFilter(recovery=...)``).
RECOVERY_RULES: tuple[str, ...] = ("prediction", "uniform", "error")
#: Who shares the probability ``1 - P_c`` of turning (``BeliefFilter(turn_split=...)``).
TURN_SPLITS: tuple[str, ...] = ("all", "no_reverse")
#: The floating-point types a belief may have (``BeliefFilter(precision=...)``).
PRECISIONS: dict[str, type[np.floating]] = {"float64": np.float64, "float32": np.float32}


class BeliefRecoveryError(ValueError):
    """An update ruled out every free cell and the filter was told to raise (``recovery="error"``)."""


@jit(fastmath=FAST_MATH, error_model="numpy")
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
    (R * C,) in the belief's type, 1 on the cells the floor applies to. An item the likelihood
    rules out falls back to ``belief`` (normalized) when ``to_prediction`` and it holds mass,
    else to ``uniform``. Returns -1 when a likelihood entry is negative or NaN (nothing is
    written), else the number of recovered items.
    """
    n_cells = likelihood.shape[1] * likelihood.shape[2]
    flat = likelihood.ravel()
    for k in range(flat.size):
        if not flat[k] >= 0.0:
            return -1
    no_marginal = np.empty(0)
    n_recovered = 0
    for b in range(belief.shape[0]):
        lik = likelihood[b if likelihood.shape[0] > 1 else 0].ravel()
        x = belief[b].ravel()
        o = out[b].ravel()
        total = 0.0
        for d in range(N_DIRECTIONS):
            total += lane_sum(x[d * n_cells : (d + 1) * n_cells], lik)
        recovered[b] = not (total > 0.0 and total < math.inf)
        if not recovered[b]:
            for d in range(N_DIRECTIONS):
                src = x[d * n_cells : (d + 1) * n_cells]
                dst = o[d * n_cells : (d + 1) * n_cells]
                for k in range(n_cells):
                    dst[k] = lik[k] * src[k]
            normalize(o, o[:0], total, floor, free, no_marginal)
            continue
        n_recovered += 1
        total = lane_sum(x, x[:0])
        if to_prediction and total > 0.0 and total < math.inf:
            o[:] = x
            normalize(o, o[:0], total, floor, free, no_marginal)
        else:
            o[:] = uniform.ravel()
    return n_recovered


@jit(fastmath=FAST_MATH, error_model="numpy")
def _marginal(belief: np.ndarray, out: np.ndarray, n_cells: int) -> None:
    """Sum the flat (B * 8 * n_cells) ``belief`` over directions, in direction order, into the
    flat (B * n_cells) float64 ``out``."""
    for b in range(out.size // n_cells):
        acc = out[b * n_cells : (b + 1) * n_cells]
        for k in range(n_cells):
            acc[k] = 0.0
        for d in range(N_DIRECTIONS):
            start = (b * N_DIRECTIONS + d) * n_cells
            plane = belief[start : start + n_cells]
            for k in range(n_cells):
                acc[k] += plane[k]


def _padded(x: np.ndarray, dtype: np.dtype) -> np.ndarray:
    """``x`` (..., R, C) in the padded layout of :func:`~tracking_env.filter_kernels.padded_layout`
    (a zero row above and below, one zero entry at each end of a plane), flattened: (PL,) or
    (8 * PL,) of ``dtype``."""
    rows, cols = x.shape[-2:]
    plane, lo, hi = padded_layout(rows, cols)
    out = np.zeros((*x.shape[:-2], plane), dtype=dtype)
    out[..., lo:hi] = x.reshape(*x.shape[:-2], rows * cols)
    return out.ravel()


def motion_coefficients(
    free: np.ndarray, adm: np.ndarray, p_continue: float, turn_split: str, dtype: np.dtype
) -> tuple[np.ndarray, ...]:
    """The motion model's padded coefficients, the ``motion`` tuple of the kernels in
    :mod:`tracking_env.filter_kernels`.

    Args:
        free: (R, C) bool free cells.
        adm: (8, R, C) bool admissible moves: the moves between free cells of the grid.
        p_continue: P_c in [0, 1].
        turn_split: one of :data:`TURN_SPLITS`.
        dtype: the belief's floating-point type.

    Returns:
        ``(gates, forward, base, spread, share, ahead, back, stay)``, in the padded layout:
        ``gates`` (3 * PL,) 1.0 on the free cells a move may enter, for a move with no east
        component, one east and one west (a flat index wraps from a row's end to the next row's
        start: a move east cannot enter column 0, a move west not the last column); (PL,) the
        forward extra and the two shares of the split over all 7 (``base`` toward a wall,
        ``base + spread`` toward a free neighbour; see :func:`_split_coefficients`); (8 * PL,) the
        never-reversing split's per-direction coefficients (empty for the split over all 7); and
        (K,) int64 the sorted flat padded indices of the (d, cell) with no move.
    """
    (per_cell, per_direction), moving = _split_coefficients(adm, p_continue, turn_split)
    rows, cols = free.shape
    plane, lo, _ = padded_layout(rows, cols)
    empty = np.zeros(0, dtype=dtype)
    if turn_split == "all":
        share = ahead = back = empty
        forward = _padded(per_cell[2], dtype)
        base = _padded(per_cell[1], dtype)
        spread = _padded(per_cell[0] - per_cell[1], dtype)
    else:
        forward = base = spread = np.zeros(plane, dtype=dtype)
        share, ahead, back = (_padded(c, dtype) for c in per_direction)
    enter_east = free.copy()
    enter_east[:, 0] = False
    enter_west = free.copy()
    enter_west[:, -1] = False
    gates = _padded(np.stack([free, enter_east, enter_west]), dtype)
    d, r, c = np.nonzero(~moving & free[None])
    stay = d * plane + lo + r * cols + c
    return (gates, forward, base, spread, share, ahead, back, stay.astype(np.int64))


def _split_coefficients(
    adm: np.ndarray, p_continue: float, turn_split: str
) -> tuple[tuple[np.ndarray, np.ndarray], np.ndarray]:
    """The motion model's coefficients and which (d, cell) move at all.

    Args:
        adm: (8, R, C) bool admissible moves.
        p_continue: P_c in [0, 1].
        turn_split: one of :data:`TURN_SPLITS`.

    Split over all 7: from ``(d, s)`` the move ``d'`` has weight ``w(d, d') = q + g [d == d']``
    (``q = (1 - P_c) / 7``, ``g = P_c - q``) over ``Z[d, s]``, the sum of the admissible weights:
    ``Z = q (n(s) - 1) + P_c`` when ``d`` is admissible at ``s`` and ``q n(s)`` when not, with
    ``n(s)`` the number of admissible moves. Summed over ``d``, the mass leaving ``s`` in an
    admissible direction ``d'`` is ``shares[s] + (g / Z) src[d', s]`` with ``shares[s] = sum_d
    src[d, s] q / Z[d, s]``: ``per_cell`` holds ``q / Z`` for admissible and for inadmissible
    ``d`` and ``g / Z`` (0 where ``Z = 0``).

    Split that never reverses: ``Z`` also depends on whether the reverse of ``d`` is admissible,
    so the coefficients are per direction: ``per_direction`` holds the share of every admissible
    move, the forward move's extra and the reverse move's extra (which cancels the share), and
    the mass leaving ``s`` in direction ``d'`` is ``shares[s] + ahead[d', s] src[d', s] +
    back[d'', s] src[d'', s]``, ``d''`` the reverse of ``d'``.

    Returns:
        ``((per_cell (3, R, C), per_direction (3 or 0, 8, R, C)), moving (8, R, C) bool)``:
        ``per_direction`` is empty for "all"; ``moving`` is False where a (d, cell) has no move
        (its mass stays).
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

        moves_between_free = _moves_between(free_mask)
        if not np.array_equal(adm, moves_between_free):
            raise ValueError(
                "admissible must hold exactly the moves between free cells of the grid (a move from a free "
                "cell to a free neighbour), as City.moves_admissible() gives them"
            )
        self._free = free_mask.copy()
        self._free_weights = np.ascontiguousarray(free_mask.ravel(), dtype=self._dtype)
        self._p_continue = float(p_continue)
        self._moves_per_step = float(moves_per_step)
        self._substeps = math.floor(moves_per_step + 1e-12)
        self._fraction = max(0.0, self._moves_per_step - self._substeps)
        if self._fraction < 1e-12:
            self._fraction = 0.0
        self._floor = float(floor)
        self._turn_split = turn_split
        plane, lo, _ = padded_layout(rows, cols)
        #: The padded motion model and layout, as the kernels take them.
        self._motion = (
            *motion_coefficients(free_mask, adm, self._p_continue, turn_split, self._dtype),
            np.uint64(plane),
            np.uint64(lo),
            rows * cols,
            move_offsets(rows, cols),
        )
        # Scratch planes and shares per thread of the batched kernels, margins zero.
        self._planes = np.zeros((n_threads(), 2, N_DIRECTIONS * plane), dtype=self._dtype)
        self._shares = np.zeros((n_threads(), 2, plane), dtype=self._dtype)

        uniform = np.where(free_mask, 1.0 / (N_DIRECTIONS * free_mask.sum()), 0.0).astype(self._dtype)
        self._uniform = np.ascontiguousarray(np.broadcast_to(uniform, (N_DIRECTIONS, rows, cols)))
        self._flag = np.zeros(1, dtype=bool)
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
            flat = belief.ravel()
            normalize(flat, flat[:0], float(belief.sum()), self._floor, self._free_weights, np.empty(0))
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
        n_bad = _predict_worlds(b4.reshape(len(b4), -1), out.reshape(len(b4), -1), steps, *self._model())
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
        flat = out5.reshape(n + 1, len(b4), -1)
        n_bad = sum(_predict_worlds(flat[k], flat[k + 1], 1, *self._model()) for k in range(n))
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
            self._free_weights,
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
        status = np.empty(1, dtype=np.int64)
        _predict_update_worlds(
            belief.reshape(1, -1),
            lik.reshape(1, -1),
            out.reshape(1, -1),
            marginal.reshape(1, -1),
            np.empty((1, 0)),
            status,
            *self._model(),
            0,
            0,
            1,
        )
        status = int(status[0])
        if status == 3:
            raise ValueError("the likelihood has a negative or NaN entry: likelihoods must be >= 0")
        if status == 2:
            raise ValueError("cannot predict a belief with no positive finite mass on free cells")
        if status == 0:
            return out, marginal, False
        predicted = self.predict(belief)
        posterior, recovered = self.update(predicted, lik)
        return posterior, self.marginal(predicted), recovered

    def _model(self) -> tuple:
        """The motion model, floor and scratch, as the batched kernels take them (their shared
        arguments)."""
        return (
            self._substeps,
            self._fraction,
            self._floor,
            self._free_weights,
            self._motion,
            self._planes,
            self._shares,
        )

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


@jit
def _predict_worlds(
    belief: np.ndarray,
    out: np.ndarray,
    steps: int,
    n_sub: int,
    fraction: float,
    floor: float,
    free: np.ndarray,
    motion: tuple,
    planes: np.ndarray,
    shares: np.ndarray,
) -> int:
    """``steps`` >= 1 env steps of each item of ``belief`` (B, 8 * R * C) into ``out``, each
    normalized and floored, in the first thread's scratch; returns how many items held no
    positive finite mass (their ``out`` is undefined)."""
    none = np.empty(0, dtype=out.dtype)
    no_marginal = np.empty(0)
    scratch = np.empty(free.size)
    n_bad = 0
    for b in range(belief.shape[0]):
        for step in range(steps):
            src = belief[b] if step == 0 else out[b]
            total, _ = predict_into(src, none, out[b], scratch, n_sub, fraction, motion, planes[0], shares[0])
            if not (total > 0.0 and total < math.inf):
                n_bad += 1
                break
            normalize(out[b], none, total, floor, free, no_marginal)
    return n_bad


@jit(nogil=True)
def _predict_update_worlds(
    belief: np.ndarray,
    likelihood: np.ndarray,
    out: np.ndarray,
    predicted: np.ndarray,
    marginal: np.ndarray,
    status: np.ndarray,
    n_sub: int,
    fraction: float,
    floor: float,
    free: np.ndarray,
    motion: tuple,
    planes: np.ndarray,
    shares: np.ndarray,
    chunk: int,
    lo: int,
    hi: int,
) -> None:
    """One env step of the filter for the worlds ``lo .. hi - 1`` in the ``chunk``-th scratch
    (see :func:`~tracking_env.parallel.over_chunks`).

    ``belief`` and ``out`` (B, 8 * R * C), ``likelihood`` (B, R * C) in the belief's type,
    ``predicted`` and ``marginal`` (B, R * C) float64 the prediction's and the posterior's
    marginals (``marginal`` (B, 0) for none); ``status`` (B,) receives each world's code: 0 done,
    1 the likelihood ruled every cell out (outputs undefined), 2 the belief held no positive
    finite mass, 3 a negative or NaN likelihood entry (nothing written).
    """
    for b in range(lo, hi):
        lik = likelihood[b]
        bad = False
        for k in range(lik.size):
            if not lik[k] >= 0.0:
                bad = True
        if bad:
            status[b] = 3
            continue
        mass, total = predict_into(
            belief[b], lik, out[b], predicted[b], n_sub, fraction, motion, planes[chunk], shares[chunk]
        )
        prediction = predicted[b]
        if not (mass > 0.0 and mass < math.inf):
            status[b] = 2
            continue
        if not (total > 0.0 and total < math.inf):
            status[b] = 1
            continue
        normalize(out[b], lik, total, floor, free, marginal[b])
        scale = 1.0 / mass
        for k in range(prediction.size):
            prediction[k] *= scale
        status[b] = 0


def _moves_between(free: np.ndarray) -> np.ndarray:
    """(8, R, C) bool: the compass move d from cell (r, c) joins two free cells of the grid."""
    rows, cols = free.shape
    padded = np.zeros((rows + 2, cols + 2), dtype=bool)
    padded[1:-1, 1:-1] = free
    dest = np.stack([padded[1 + dr : 1 + dr + rows, 1 + dc : 1 + dc + cols] for dr, dc in DIRECTIONS])
    return dest & free[None]


def predict_update_batch(
    belief_filter: BeliefFilter,
    belief: np.ndarray,
    likelihood: np.ndarray,
    empty: Callable[[tuple[int, ...], Any], np.ndarray] = np.empty,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """:meth:`BeliefFilter.predict_update` of B worlds in one kernel, in chunks of worlds on
    threads (:func:`~tracking_env.parallel.over_worlds`), with the posterior's marginal.

    World b's result is that of ``predict_update(belief[b], likelihood[b])`` computed by the
    same per-world kernel, so it does not depend on B or on the number of threads.

    Args:
        belief_filter: the filter (its motion model and floor).
        belief: (B, 8, rows, cols) C-contiguous, of the filter's dtype.
        likelihood: (B, rows, cols) floating point, >= 0 (converted to the filter's dtype).
        empty: how the returned arrays are made (``np.empty``, or a
            :meth:`Recycler.empty <tracking_env.buffers.Recycler.empty>`).

    Returns:
        (posterior (B, 8, rows, cols), predicted_marginal (B, rows, cols) float64, marginal (B,
        rows, cols) float64 the posterior's marginal, recovered (B,) bool).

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
    out = empty(b4.shape, f.dtype)
    predicted = empty((n, *grid_shape), np.float64)
    marginal = empty((n, *grid_shape), np.float64)
    status = np.empty(n, dtype=np.int64)
    over_chunks(
        _predict_update_worlds,
        n,
        b4.reshape(n, -1),
        lik.reshape(n, -1),
        out.reshape(n, -1),
        predicted.reshape(n, -1),
        marginal.reshape(n, -1),
        status,
        *f._model(),
    )
    recovered = np.zeros(n, dtype=bool)
    if not np.count_nonzero(status):
        return out, predicted, marginal, recovered
    for b in np.flatnonzero(status).tolist():
        if status[b] == 3:
            raise ValueError(
                f"world {b}: the likelihood has a negative or NaN entry: likelihoods must be >= 0"
            )
        if status[b] == 2:
            raise ValueError(f"world {b}: cannot predict a belief with no positive finite mass on free cells")
        out[b], predicted[b], recovered[b] = f.predict_update(b4[b], lik[b])
        marginal[b] = f.marginal(out[b])
    return out, predicted, marginal, recovered
