"""Learned leaf values: what the team will still detect after a leaf of the look-ahead tree.

The paper's planners score a path by the detection probabilities along its n steps (Eqs. 8-12)
and see nothing beyond them. A *leaf value* adds, at every leaf, an estimate of the team's
detection reward over the next H steps after it (the sum of the env's reward, the joint P_D
under the predicted belief, over steps n+1 .. n+H of the plan, discounted by gamma per step when
the model says so). The tree's own terms are unchanged; the planner maximizes their sum plus the
leaf term (:class:`baselines.policies.AuctionPlanner` and the single-vehicle planners with
``leaf_value=...``).

**What a leaf is scored from** (what the tree holds there): the weights of the last depth (the
belief predicted n steps ahead, times 1 - P_D of the vehicles already assigned in the auction's
earlier rounds: their footprints), the leaf's pose, the vehicle's kind, the positions of the
assigned vehicles at their leaves, and the steps left in the episode after the leaf.

**Features** (:class:`LeafFeatures`, one implementation for planning and for fitting). The leaf
weights are summed over blocks of ``block_cells`` x ``block_cells`` cells (the *coarse mass*,
(Rc, Cc)); for each scale sigma of ``scales_m`` the coarse mass is blurred with a Gaussian of
that width on the coarse grid and a margin of ``margin_m`` around it (the UAV may fly off the
grid: the default, three times the widest scale, lets the blurs fall to about 1 % of their peak
before a leaf beyond the margin reads its edge, so that a UAV far off the grid sees no mass
instead of the mass at the grid's border), with the blur's two derivatives, by separable matrix
products; every leaf then reads, by bilinear interpolation at its position:

- ``mass@s``: Σ_c m_c exp(-|p - c|² / 2 sigma²), the mass within about sigma of the leaf;
- ``ahead@s``: sigma times the blur's derivative along the UAV's heading (> 0: more mass ahead
  than behind; 0 for a UGV, whose moves do not depend on its heading);
- ``slope@s``: sigma times the blur's gradient magnitude (how much more mass lies on one side);

and, per leaf, the weights' total mass, their concentration Σ m_c² / (Σ m_c)² over the blocks,
the steps left after the leaf over H (capped at 1), the kind, the share of building cells within
``coverage_scales_m`` of the leaf, whether a teammate is assigned and the distance to the
nearest assigned one over ``teammate_scale_m`` (capped at 1). Blurs on the coarse grid are a few
small matrix products per auction round; the per-leaf part is one numba kernel, so that every
leaf of a round goes through the network in one batched call.

**Models.** A model is anything with ``bind(world, horizon) -> scorer``, the scorer having
:meth:`LeafScorer.values`; :class:`LeafValue` is the learned one, a small network over the
features (:mod:`training.value_model`, loaded from a model folder of safetensors weights and
JSON settings that never unpickles: :func:`training.leaf_policy.load_leaf_value`; the
``auction+value:DIR`` policy of the registry is :func:`training.leaf_policy.auction_with_leaf_value`).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from tracking_env._jit import jit
from tracking_env.grid import Grid
from tracking_env.world import World

#: Kind codes of the features (the order of :data:`tracking_env.sensors.KINDS`).
KIND_CODES = {"uav": 0, "ugv": 1}
#: Column of the heading in each kind's state (:mod:`tracking_env.vehicles`); the UGV's is unused.
HEADING_COLUMN = {"uav": 3, "ugv": 2}


def _fail(field_name: str, value: Any, allowed: str) -> None:
    raise ValueError(f"leaf features: {field_name}={value!r} is not allowed: expected {allowed}")


def _scales(name: str, values: Any) -> None:
    if (
        not isinstance(values, tuple)
        or not 1 <= len(values) <= 8
        or any(
            isinstance(v, bool) or not isinstance(v, (int, float)) or not 1.0 <= v <= 2000.0 for v in values
        )
    ):
        _fail(name, values, "a tuple of 1 to 8 lengths in [1, 2000] m")


@dataclass(frozen=True)
class LeafFeatures:
    """What a leaf is described by (see the module docstring); all lengths in metres.

    Raises:
        ValueError: a field out of range, naming it, its value and the allowed values.
    """

    #: side of the blocks the leaf weights are summed over (cells)
    block_cells: int = 3
    #: margin around the grid where the blurs are kept (m; leaves beyond it read its edge)
    margin_m: float = 480.0
    #: widths sigma of the Gaussian blurs of the mass (m)
    scales_m: tuple[float, ...] = (20.0, 40.0, 80.0, 160.0)
    #: widths of the building-coverage blurs (m)
    coverage_scales_m: tuple[float, ...] = (20.0, 60.0)
    #: distance that the nearest assigned teammate's distance is divided by (m)
    teammate_scale_m: float = 200.0

    def __post_init__(self) -> None:
        block = self.block_cells
        if isinstance(block, bool) or not isinstance(block, int) or not 1 <= block <= 16:
            _fail("block_cells", block, "an integer in [1, 16]")
        margin = self.margin_m
        if isinstance(margin, bool) or not isinstance(margin, (int, float)) or not 0.0 <= margin <= 5000.0:
            _fail("margin_m", margin, "a length in [0, 5000] m")
        _scales("scales_m", self.scales_m)
        _scales("coverage_scales_m", self.coverage_scales_m)
        scale = self.teammate_scale_m
        if isinstance(scale, bool) or not isinstance(scale, (int, float)) or not 1.0 <= scale <= 10_000.0:
            _fail("teammate_scale_m", scale, "a length in [1, 10000] m")

    @property
    def names(self) -> tuple[str, ...]:
        """The features' names, in column order."""
        per_scale = [f"{what}@{s:g}m" for s in self.scales_m for what in ("mass", "ahead", "slope")]
        coverage = [f"buildings@{s:g}m" for s in self.coverage_scales_m]
        return (
            *per_scale,
            "total_mass",
            "concentration",
            "steps_left",
            "is_uav",
            *coverage,
            "has_teammate",
            "teammate_distance",
        )

    @property
    def size(self) -> int:
        """F, the number of features."""
        return len(self.names)

    def to_json(self) -> dict[str, Any]:
        return {
            "block_cells": self.block_cells,
            "margin_m": self.margin_m,
            "scales_m": list(self.scales_m),
            "coverage_scales_m": list(self.coverage_scales_m),
            "teammate_scale_m": self.teammate_scale_m,
        }

    @classmethod
    def from_json(cls, data: Any) -> LeafFeatures:
        """The settings of :meth:`to_json`.

        Raises:
            ValueError: not an object of these fields, or a value out of range.
        """
        names = {"block_cells", "margin_m", "scales_m", "coverage_scales_m", "teammate_scale_m"}
        if not isinstance(data, dict) or set(data) != names:
            raise ValueError(
                f"leaf features: expected an object with the fields {sorted(names)}, got {data!r:.200}"
            )
        return cls(
            block_cells=data["block_cells"],
            margin_m=data["margin_m"],
            scales_m=tuple(data["scales_m"]) if isinstance(data["scales_m"], list) else data["scales_m"],
            coverage_scales_m=tuple(data["coverage_scales_m"])
            if isinstance(data["coverage_scales_m"], list)
            else data["coverage_scales_m"],
            teammate_scale_m=data["teammate_scale_m"],
        )


@jit
def coarse_mass(plane: np.ndarray, block: int, out: np.ndarray) -> None:
    """Sum the (rows, cols) float64 ``plane`` over blocks of ``block`` x ``block`` cells into
    ``out`` (ceil(rows / block), ceil(cols / block)) float64 (the last blocks may be partial)."""
    out[:] = 0.0
    for r in range(plane.shape[0]):
        row = out[r // block]
        for c in range(plane.shape[1]):
            row[c // block] += plane[r, c]


@jit
def _bilinear(grid: np.ndarray, r: float, c: float) -> float:
    """``grid`` (Re, Ce) at fractional index (r, c), already clamped to the grid."""
    r0 = min(int(r), grid.shape[0] - 2)
    c0 = min(int(c), grid.shape[1] - 2)
    fr, fc = r - r0, c - c0
    top = grid[r0, c0] * (1.0 - fc) + grid[r0, c0 + 1] * fc
    bottom = grid[r0 + 1, c0] * (1.0 - fc) + grid[r0 + 1, c0 + 1] * fc
    return top * (1.0 - fr) + bottom * fr


@jit
def leaf_features(
    maps: np.ndarray,
    coverage: np.ndarray,
    origin: np.ndarray,
    block_m: float,
    totals: np.ndarray,
    leaves: np.ndarray,
    teammates: np.ndarray,
    teammate_scale_m: float,
    out: np.ndarray,
) -> None:
    """The features (module docstring) of L leaves.

    Args:
        maps: (S, 3, Re, Ce) float64 per scale the blur, its north and its east derivative (times
            sigma) on the extended coarse grid.
        coverage: (K, Re, Ce) float64 the building share blurred at each coverage scale.
        origin: (2,) float64 (north, east) metres of extended coarse cell (0, 0)'s centre.
        block_m: a block's side (m).
        totals: (3,) float64 the weights' total mass, their concentration, the steps-left share.
        leaves: (L, 4) float64 per leaf north (m), east (m), heading (rad from north, clockwise)
            and 1.0 for a UAV (0.0 for a UGV).
        teammates: (T, 2) float64 (north, east) of the assigned teammates at their leaves.
        teammate_scale_m: the distance scale of the teammate feature (m).
        out: (L, 3 S + 4 + K + 2) float32.
    """
    n_scales = maps.shape[0]
    n_rows, n_cols = maps.shape[2], maps.shape[3]
    for leaf in range(leaves.shape[0]):
        north, east, heading, is_uav = leaves[leaf, 0], leaves[leaf, 1], leaves[leaf, 2], leaves[leaf, 3]
        r = min(max((north - origin[0]) / block_m, 0.0), n_rows - 1.0)
        c = min(max((east - origin[1]) / block_m, 0.0), n_cols - 1.0)
        cos_h, sin_h = math.cos(heading), math.sin(heading)
        k = 0
        for s in range(n_scales):
            d_north = _bilinear(maps[s, 1], r, c)
            d_east = _bilinear(maps[s, 2], r, c)
            out[leaf, k] = _bilinear(maps[s, 0], r, c)
            out[leaf, k + 1] = is_uav * (cos_h * d_north + sin_h * d_east)
            out[leaf, k + 2] = math.sqrt(d_north * d_north + d_east * d_east)
            k += 3
        out[leaf, k] = totals[0]
        out[leaf, k + 1] = totals[1]
        out[leaf, k + 2] = totals[2]
        out[leaf, k + 3] = is_uav
        k += 4
        for j in range(coverage.shape[0]):
            out[leaf, k] = _bilinear(coverage[j], r, c)
            k += 1
        nearest = teammate_scale_m
        for t in range(teammates.shape[0]):
            nearest = min(nearest, math.hypot(teammates[t, 0] - north, teammates[t, 1] - east))
        out[leaf, k] = 1.0 if teammates.shape[0] > 0 else 0.0
        out[leaf, k + 1] = nearest / teammate_scale_m


def _gaussian_matrices(
    centres_ext: np.ndarray, centres_in: np.ndarray, sigma: float
) -> tuple[np.ndarray, np.ndarray]:
    """(E, I) float64 exp(-Δ² / 2 sigma²) and its derivative times sigma, -Δ / sigma exp(...),
    between the extended (E,) and inner (I,) coarse centres (m), Δ = extended - inner."""
    delta = centres_ext[:, None] - centres_in[None, :]
    gauss = np.exp(-0.5 * (delta / sigma) ** 2)
    return gauss, -(delta / sigma) * gauss


@dataclass(frozen=True, eq=False)
class Featurizer:
    """The features of :class:`LeafFeatures` on one grid and map: the coarse geometry, the blur
    matrices and the static building-coverage maps, built once.

    Attributes:
        settings: the features.
        grid: the belief grid.
        coverage: (K, Re, Ce) float64 the share of building cells within each coverage scale.
    """

    settings: LeafFeatures
    grid: Grid
    coverage: np.ndarray
    origin: np.ndarray
    inner_shape: tuple[int, int]
    _rows: tuple[np.ndarray, np.ndarray] = field(repr=False)
    _cols: tuple[np.ndarray, np.ndarray] = field(repr=False)

    @classmethod
    def build(cls, settings: LeafFeatures, grid: Grid, free: np.ndarray) -> Featurizer:
        """The featurizer of ``grid`` whose (rows, cols) bool ``free`` marks the cells outside buildings."""
        free = np.asarray(free, dtype=bool)
        if free.shape != grid.shape:
            raise ValueError(f"free has shape {free.shape}: expected the grid's {grid.shape}")
        block, cell = settings.block_cells, grid.cell_size_m
        margin = math.ceil(settings.margin_m / (block * cell) - 1e-9)
        inner = (math.ceil(grid.rows / block), math.ceil(grid.cols / block))

        def centres(n_cells: int, n_inner: int) -> tuple[np.ndarray, np.ndarray]:
            index = np.arange(-margin, n_inner + margin, dtype=np.float64)
            ext = (block * index + (block - 1) / 2.0 - (n_cells - 1) / 2.0) * cell
            return ext, ext[margin : margin + n_inner]

        rows_ext, rows_in = centres(grid.rows, inner[0])
        cols_ext, cols_in = centres(grid.cols, inner[1])
        row_mats = [_gaussian_matrices(rows_ext, rows_in, s) for s in settings.scales_m]
        col_mats = [_gaussian_matrices(cols_ext, cols_in, s) for s in settings.scales_m]
        stacked_rows = (np.stack([g for g, _ in row_mats]), np.stack([d for _, d in row_mats]))
        stacked_cols = (np.stack([g for g, _ in col_mats]), np.stack([d for _, d in col_mats]))
        buildings, inside = np.empty(inner), np.empty(inner)
        coarse_mass((~free).astype(np.float64), block, buildings)
        coarse_mass(np.ones(grid.shape), block, inside)
        coverage = []
        for s in settings.coverage_scales_m:
            g_rows, _ = _gaussian_matrices(rows_ext, rows_in, s)
            g_cols, _ = _gaussian_matrices(cols_ext, cols_in, s)
            share = (g_rows @ buildings @ g_cols.T) / np.maximum(g_rows @ inside @ g_cols.T, 1e-12)
            coverage.append(share)
        origin = np.array([rows_ext[0], cols_ext[0]])
        return cls(settings, grid, np.ascontiguousarray(coverage), origin, inner, stacked_rows, stacked_cols)

    def coarse(self, plane: np.ndarray) -> np.ndarray:
        """(Rc, Cc) float64 sums of the (rows, cols) ``plane`` over the blocks."""
        plane = np.ascontiguousarray(plane, dtype=np.float64)
        if plane.shape != self.grid.shape:
            raise ValueError(f"a plane of shape {plane.shape}: expected the grid's {self.grid.shape}")
        out = np.empty(self.inner_shape)
        coarse_mass(plane, self.settings.block_cells, out)
        return out

    def maps(self, mass: np.ndarray, derivatives: bool = True) -> np.ndarray:
        """(S, 3, Re, Ce) float64 the blurs of the (Rc, Cc) coarse ``mass`` and their derivatives
        (left 0 when not ``derivatives``: the blurs alone cost a third)."""
        g_rows, d_rows = self._rows
        g_cols, d_cols = self._cols
        along_cols = np.matmul(mass[None], g_cols.transpose(0, 2, 1))
        shape = (len(g_rows), 3, g_rows.shape[1], g_cols.shape[1])
        maps = np.empty(shape) if derivatives else np.zeros(shape)
        np.matmul(g_rows, along_cols, out=maps[:, 0])
        if derivatives:
            along_cols_d = np.matmul(mass[None], d_cols.transpose(0, 2, 1))
            np.matmul(d_rows, along_cols, out=maps[:, 1])
            np.matmul(g_rows, along_cols_d, out=maps[:, 2])
        return maps

    def features(
        self,
        mass: np.ndarray,
        steps_left: float,
        leaves: np.ndarray,
        teammates: np.ndarray,
        derivatives: bool = True,
    ) -> np.ndarray:
        """(L, F) float32 the features of L leaves against one coarse mass (the ``ahead@s`` and
        ``slope@s`` columns 0 when not ``derivatives``, for a model that reads neither).

        Args:
            mass: (Rc, Cc) float64 coarse mass of the leaf weights (:meth:`coarse`).
            steps_left: the steps left after the leaf over H, in [0, 1].
            leaves: (L, 4) float64 north, east, heading, is-UAV (see :func:`leaf_features`).
            teammates: (T, 2) float64 the assigned teammates' leaf positions.
        """
        total = float(mass.sum())
        concentration = float((mass**2).sum() / total**2) if total > 0.0 else 0.0
        out = np.empty((len(leaves), self.settings.size), dtype=np.float32)
        leaf_features(
            self.maps(mass, derivatives),
            self.coverage,
            self.origin,
            float(self.settings.block_cells * self.grid.cell_size_m),
            np.array([total, concentration, steps_left]),
            np.ascontiguousarray(leaves, dtype=np.float64),
            np.ascontiguousarray(np.reshape(teammates, (-1, 2)), dtype=np.float64),
            float(self.settings.teammate_scale_m),
            out,
        )
        return out


def leaf_rows(kind: str, states: np.ndarray) -> np.ndarray:
    """(L, 4) float64 the leaves' rows of :func:`leaf_features` from (L, S) vehicle states of ``kind``."""
    if kind not in KIND_CODES:
        raise ValueError(f"kind={kind!r} is not a vehicle kind: expected one of {sorted(KIND_CODES)}")
    states = np.asarray(states, dtype=np.float64)
    rows = np.empty((len(states), 4))
    rows[:, :2] = states[:, :2]
    rows[:, 2] = states[:, HEADING_COLUMN[kind]] if kind == "uav" else 0.0
    rows[:, 3] = 1.0 if kind == "uav" else 0.0
    return rows


class LeafScorer(Protocol):
    """A leaf value bound to one world (what :meth:`LeafValueModel.bind` returns)."""

    def values(
        self,
        plane: np.ndarray,
        step: int,
        requests: Sequence[tuple[str, np.ndarray]],
        teammates: np.ndarray,
    ) -> list[np.ndarray]:
        """Every leaf's value, one (L_i,) float64 array per request.

        Args:
            plane: (rows, cols) float64 the last depth's weights (the residual weights of an
                auction round).
            step: env steps taken at the decision (the leaves lie ``horizon`` steps later).
            requests: (kind, (L_i, S) leaf states) per vehicle whose leaves are scored.
            teammates: (T, 2) float64 (north, east) of the assigned vehicles at their leaves.
        """
        ...


class LeafValueModel(Protocol):
    """Anything a planner's ``leaf_value`` takes: ``bind`` gives the scorer of one world."""

    def bind(self, world: World, horizon: int) -> LeafScorer: ...


@dataclass(frozen=True)
class ValueTarget:
    """What a leaf value estimates: Σ_{s=1..H} gamma^(s-1) r_{n+s}, the env's team reward (the
    joint P_D under the predicted belief) over the H steps after the leaf, cut at the episode's end.

    Raises:
        ValueError: a field out of range.
    """

    #: H, the steps after the leaf that the value sums
    steps: int = 30
    #: the per-step discount gamma (1: an undiscounted sum)
    gamma: float = 1.0

    def __post_init__(self) -> None:
        if isinstance(self.steps, bool) or not isinstance(self.steps, int) or not 1 <= self.steps <= 1000:
            raise ValueError(
                f"value target: steps={self.steps!r} is not allowed: expected an integer in [1, 1000]"
            )
        if (
            isinstance(self.gamma, bool)
            or not isinstance(self.gamma, (int, float))
            or not 0.0 < self.gamma <= 1.0
        ):
            raise ValueError(
                f"value target: gamma={self.gamma!r} is not allowed: expected a number in (0, 1]"
            )


@dataclass(eq=False)
class BoundLeafValue:
    """A feature-based leaf value on one world: features in numba, the values from ``predict``.

    Args:
        featurizer: the world's featurizer.
        target: what the values estimate (H sets the steps-left feature).
        horizon: the tree's depth n.
        episode_steps: the episode's length in env steps.
        predict: (L, F) float32 features -> (L,) float64 values (one batched call).
        weight: the leaf term's factor in the tree's score.
        derivatives: whether ``predict`` reads the ``ahead@s`` and ``slope@s`` features (when
            not, they are left 0 and their blurs' derivatives not computed).
    """

    featurizer: Featurizer
    target: ValueTarget
    horizon: int
    episode_steps: int
    predict: Callable[[np.ndarray], np.ndarray]
    weight: float = 1.0
    derivatives: bool = True

    def steps_left(self, step: int) -> float:
        """The steps left after a leaf of a decision at ``step``, over H, capped at 1."""
        left = self.episode_steps - step - self.horizon
        return min(max(left, 0), self.target.steps) / self.target.steps

    def values(
        self,
        plane: np.ndarray,
        step: int,
        requests: Sequence[tuple[str, np.ndarray]],
        teammates: np.ndarray,
    ) -> list[np.ndarray]:
        mass = self.featurizer.coarse(plane)
        rows = [leaf_rows(kind, states) for kind, states in requests]
        features = self.featurizer.features(
            mass, self.steps_left(step), np.concatenate(rows), teammates, self.derivatives
        )
        values = self.weight * np.asarray(self.predict(features), dtype=np.float64)
        bounds = np.cumsum([0, *(len(r) for r in rows)])
        return [values[lo:hi] for lo, hi in itertools.pairwise(bounds.tolist())]
