"""Scenario distributions for training and the scenarios held out from them by construction.

A :class:`ScenarioDistribution` describes a family of scenarios; :meth:`ScenarioDistribution.draw`
takes a ``np.random.Generator`` and returns one validated :class:`~tracking_env.config.Config`
(built with :func:`~tracking_env.config.make_config` overrides) and the map seed it used.

**Cities.** Every city is a function of its *map seed* alone (:func:`city_overrides`): the map
seed picks the block pitch and the street width from the distribution's choices, the number of
blocks per side (as many as keep every street centre-line on a cell centre's span:
``floor((grid side - one cell) / pitch)``), a height range inside
[20, 100] m and a density, and is the generator's own ``city.seed`` (which blocks stand, their
heights). Training draws map seeds from ``[0, n_train_cities)``; the test cities use the seeds
from :data:`HELDOUT_CITY_SEED0` on, which no training distribution may reach (checked at
construction).

**Episode factors** (drawn from the same generator, per draw): the target's motion (a waypoint
loop round a random street rectangle, from a random corner in a random direction; the street
random walk; the evasive target), a uniform or a point prior at a random street crossing,
random vehicle starts (always), and, unless fixed by the caller, the team: ``n_uav`` and
``n_ugv`` each uniform in ``team_sizes``.

**Held out by construction.**

- The paper's maps (fig6/9/10/12: 6 x 6 blocks at a 37.5 m pitch with 12.5 m streets, 40 m;
  fig13's heights, fig14's densities): a distribution whose (pitch, street width) choices
  contain the paper's pair is refused, so no drawn city has the paper's footprints; on top, a
  built city's fingerprint can be checked against every held-out map
  (:func:`check_not_held_out`), which the training env does at every reset.
- The test cities (``heldout:cities``): map seeds >= :data:`HELDOUT_CITY_SEED0`.
- The real cities (``heldout:helsinki``): the ten areas of central Helsinki of
  :data:`~tracking_env.config.HELSINKI_AREAS` (OpenStreetMap), each with five draws of the
  episode factors of ``train:mixed`` (a waypoint loop round a street block of the area, found
  on its street network, instead of a street rectangle). Training draws procedural cities
  only, so it cannot reach them; their fingerprints join the check when their data can be read
  (osmium and the extract installed).

Names (:data:`DISTRIBUTIONS`, :data:`HELDOUT`): ``train:mixed`` (every factor),
``train:streets`` (street-walking and evasive targets only), ``heldout:cities`` (50 test
cities, factors drawn as ``train:mixed`` from each city's seed), ``heldout:paper`` (fig9,
fig10, fig12, fig13 at every height, fig14 at every density) and ``heldout:helsinki`` (50
members on ten real areas).
"""

from __future__ import annotations

import functools
import heapq
import importlib.util
import math
import warnings
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from tracking_env.city import City, MapError, MapWarning, StreetNetwork, build_city, map_path
from tracking_env.config import (
    HELSINKI_AREAS,
    HELSINKI_OSM,
    SCENARIOS,
    Config,
    ConfigError,
    GridConfig,
    helsinki_city,
    make_config,
    sweep_point,
)

#: The paper's block pitch and street width (m): no training city may use this pair.
PAPER_PITCH_WIDTH = (37.5, 12.5)
#: First map seed of the test cities; training map seeds stay below it.
HELDOUT_CITY_SEED0 = 1_000_000_000
#: Number of test cities in ``heldout:cities``.
N_HELDOUT_CITIES = 50
#: Salts that keep a map seed's city parameters and a member's factors on separate streams.
_CITY_SALT, _MEMBER_SALT = 0x5C17, 0xE7A1
#: Salt of the factor draws of the real cities' members, and the draws per area.
_REAL_SALT, DRAWS_PER_REAL_AREA = 0x4E15, 5
#: Lengths (m) a waypoint loop round a street block of a real city may have.
REAL_LOOP_M = (100.0, 1000.0)


class HeldOutMapError(ValueError):
    """A training draw produced a held-out map (it never should: a defect, not bad luck)."""


@dataclass(frozen=True)
class ScenarioDistribution:
    """A family of scenarios a seed draws from (all lengths in metres, times in seconds).

    Raises:
        ConfigError: a field out of range, naming it, its value and the allowed values.
    """

    name: str
    #: block pitch choices (m) and street width choices (m); every pair must leave a block
    pitches_m: tuple[float, ...] = (30.0, 35.0, 40.0, 45.0)
    street_widths_m: tuple[float, ...] = (10.0, 12.5, 15.0)
    #: building heights are drawn in [low, high] (m): each city draws its own sub-range
    heights_m: tuple[float, float] = (20.0, 100.0)
    #: fraction of blocks that hold a building, drawn uniformly in [low, high]
    density: tuple[float, float] = (0.5, 1.0)
    #: weights of the target motions (waypoint loop, street walk, evasive)
    motion_weights: tuple[float, float, float] = (0.4, 0.4, 0.2)
    #: probability of a point prior at a random street crossing (else uniform)
    point_prior: float = 0.5
    #: the counts n_uav and n_ugv are each drawn from (unless the caller fixes the team)
    team_sizes: tuple[int, ...] = (1, 2, 3, 4)
    duration_s: float = 300.0
    #: training map seeds are drawn uniformly from [0, n_train_cities)
    n_train_cities: int = 512

    def __post_init__(self) -> None:
        def fail(field: str, value: Any, allowed: str) -> None:
            raise ConfigError(
                f"distribution {self.name}: {field}={value!r} is not allowed: expected {allowed}"
            )

        if not self.pitches_m or any(not 10.0 <= p <= 120.0 for p in self.pitches_m):
            fail("pitches_m", self.pitches_m, "pitches in [10, 120] m")
        if not self.street_widths_m or any(not 5.0 <= w < min(self.pitches_m) for w in self.street_widths_m):
            fail("street_widths_m", self.street_widths_m, f"widths in [5, {min(self.pitches_m)}) m")
        if PAPER_PITCH_WIDTH[0] in self.pitches_m and PAPER_PITCH_WIDTH[1] in self.street_widths_m:
            fail(
                "pitches_m/street_widths_m",
                (self.pitches_m, self.street_widths_m),
                f"choices without the paper's pair {PAPER_PITCH_WIDTH} (its maps are held out)",
            )
        lo, hi = self.heights_m
        if not 0.0 < lo <= hi <= 1000.0:
            fail("heights_m", self.heights_m, "0 < low <= high <= 1000 m")
        if not 0.0 < self.density[0] <= self.density[1] <= 1.0:
            fail("density", self.density, "0 < low <= high <= 1")
        weights = self.motion_weights
        if len(weights) != 3 or min(weights) < 0 or not math.isfinite(sum(weights)) or sum(weights) <= 0:
            fail("motion_weights", weights, "three weights >= 0 with a positive sum")
        if not 0.0 <= self.point_prior <= 1.0:
            fail("point_prior", self.point_prior, "a probability in [0, 1]")
        if not self.team_sizes or any(not 1 <= n <= 8 for n in self.team_sizes):
            fail("team_sizes", self.team_sizes, "counts in [1, 8]")
        if not 1 <= self.n_train_cities <= HELDOUT_CITY_SEED0:
            fail("n_train_cities", self.n_train_cities, f"an integer in [1, {HELDOUT_CITY_SEED0}]")

    def draw(
        self, rng: np.random.Generator, n_uav: int | None = None, n_ugv: int | None = None
    ) -> tuple[Config, int]:
        """One training scenario and its map seed (in ``[0, n_train_cities)``).

        ``n_uav`` / ``n_ugv`` fix the team (SB3 needs a fixed number of slots per run); None
        draws each count from ``team_sizes``.
        """
        map_seed = int(rng.integers(0, self.n_train_cities))
        return self.scenario(map_seed, rng, n_uav, n_ugv), map_seed

    def scenario(
        self, map_seed: int, rng: np.random.Generator, n_uav: int | None = None, n_ugv: int | None = None
    ) -> Config:
        """The scenario on the city of ``map_seed`` with episode factors drawn from ``rng``."""
        city = city_overrides(self, map_seed)
        lines = street_lines(city)
        motion = ("waypoints", "streets", "evasive")[
            int(rng.choice(3, p=np.asarray(self.motion_weights) / sum(self.motion_weights)))
        ]
        overrides: dict[str, Any] = {
            "duration_s": self.duration_s,
            "city": city,
            "n_uav": int(rng.choice(self.team_sizes)) if n_uav is None else n_uav,
            "n_ugv": int(rng.choice(self.team_sizes)) if n_ugv is None else n_ugv,
        }
        if motion == "waypoints":
            overrides["target"] = {"motion": motion, "waypoints": _loop(rng, lines)}
        else:
            overrides["target"] = {"motion": motion}
            overrides["target_start_random"] = True
        if rng.random() < self.point_prior:
            point = (float(rng.choice(lines)), float(rng.choice(lines)))
            overrides["belief"] = {"prior": "point", "prior_point": (point,)}
        return make_config(None, **overrides)


def city_overrides(distribution: ScenarioDistribution, map_seed: int) -> dict[str, Any]:
    """The ``city`` section of the map seed's city: a function of the seed alone (and the
    distribution's choices).

    Raises:
        ConfigError: a map seed below 0.
    """
    if map_seed < 0:
        raise ConfigError(f"map_seed={map_seed} is not allowed: expected an integer >= 0")
    rng = np.random.default_rng([_CITY_SALT, map_seed])
    pitch = float(rng.choice(distribution.pitches_m))
    width = float(rng.choice(distribution.street_widths_m))
    grid = GridConfig()
    side = (min(grid.rows, grid.cols) - 1) * grid.cell_size_m  # between the outer cell centres
    low, high = np.sort(rng.uniform(*distribution.heights_m, size=2))
    return {
        "layout": "blocks",
        "blocks_per_side": max(1, int(side // pitch)),
        "block_pitch_m": pitch,
        "street_width_m": width,
        "height_min_m": float(low),
        "height_max_m": float(high),
        "density": float(rng.uniform(*distribution.density)),
        "seed": int(map_seed),
    }


def street_lines(city: Mapping[str, Any]) -> np.ndarray:
    """The street centre-line coordinates (m) of a blocks city section, shared by both axes."""
    n = int(city["blocks_per_side"])
    return (np.arange(n + 1) - n / 2.0) * float(city["block_pitch_m"])


def _loop(rng: np.random.Generator, lines: np.ndarray) -> tuple[tuple[float, float], ...]:
    """A rectangle of streets, from a random corner, clockwise or not: (north, east) corners."""
    north = np.sort(rng.choice(lines, size=2, replace=False))
    east = np.sort(rng.choice(lines, size=2, replace=False))
    corners = [(north[1], east[1]), (north[0], east[1]), (north[0], east[0]), (north[1], east[0])]
    start = int(rng.integers(4))
    corners = corners[start:] + corners[:start]
    if rng.random() < 0.5:
        corners = corners[:1] + corners[1:][::-1]
    return tuple((float(n), float(e)) for n, e in corners)


def heldout_city_seeds() -> range:
    """The map seeds of the test cities."""
    return range(HELDOUT_CITY_SEED0, HELDOUT_CITY_SEED0 + N_HELDOUT_CITIES)


def _paper_configs(overrides: Mapping[str, Any]) -> list[Config]:
    configs = []
    for name in ("fig9", "fig10", "fig12", "fig13", "fig14"):
        base = make_config(name, **dict(overrides))
        scenario = SCENARIOS[name]
        if scenario.sweep_path:
            configs.extend(sweep_point(base, scenario.sweep_path, v) for v in scenario.sweep_values)
        else:
            configs.append(base)
    return configs


def street_loop(
    streets: StreetNetwork, rng: np.random.Generator, length_m: tuple[float, float] = REAL_LOOP_M
) -> tuple[tuple[float, float], ...] | None:
    """A closed loop of street nodes round a block: (north, east) points, from a random node
    of it, in a random direction; None when no loop of ``length_m`` is found in 64 tries.

    Each try picks a street segment (a, b) at random and closes it with the shortest path from b
    back to a that avoids the segment: the smallest loop through it. Every leg of the loop is a
    street segment, so a target on it keeps to the streets (and their free cells).
    """
    edges = [(a, b) for a, nbrs in enumerate(streets.neighbours) for b in nbrs if a < b]
    if not edges:
        return None
    for _ in range(64):
        a, b = edges[int(rng.integers(len(edges)))]
        path = _shortest_path(streets, b, a, avoid=(a, b))
        if path is None:
            continue
        nodes = streets.nodes[path]
        length = float(np.hypot(*np.diff(np.vstack([nodes, nodes[:1]]), axis=0).T).sum())
        if not length_m[0] <= length <= length_m[1]:
            continue
        start = int(rng.integers(len(path)))
        order = path[start:] + path[:start]
        if rng.random() < 0.5:
            order = order[:1] + order[1:][::-1]
        return tuple((float(streets.nodes[k, 0]), float(streets.nodes[k, 1])) for k in order)
    return None


def _shortest_path(
    streets: StreetNetwork, source: int, target: int, avoid: tuple[int, int]
) -> list[int] | None:
    """Nodes of the shortest street path from ``source`` to ``target`` (both included) that
    does not use the segment ``avoid``; None when there is none."""
    dist = {source: 0.0}
    prev: dict[int, int] = {}
    heap = [(0.0, source)]
    banned = {avoid, avoid[::-1]}
    while heap:
        d, k = heapq.heappop(heap)
        if k == target:
            path = [k]
            while path[-1] != source:
                path.append(prev[path[-1]])
            return path[::-1]
        if d > dist[k]:
            continue
        for m in streets.neighbours[k]:
            if (k, m) in banned:
                continue
            nd = d + float(np.hypot(*(streets.nodes[m] - streets.nodes[k])))
            if nd < dist.get(m, math.inf):
                dist[m], prev[m] = nd, k
                heapq.heappush(heap, (nd, m))
    return None


@functools.cache
def _real_area_city(area: int) -> City:
    """The city of area ``area`` of :data:`HELSINKI_AREAS`, built once per process."""
    return build_city(make_config(None, city=helsinki_city(area)))


def _real_configs(overrides: Mapping[str, Any]) -> list[Config]:
    """The members of ``heldout:helsinki``: per area, :data:`DRAWS_PER_REAL_AREA` draws of the
    factors of ``train:mixed`` (its motion weights and point-prior share, 300 s)."""
    mixed = DISTRIBUTIONS["train:mixed"]
    team = {"n_uav": overrides.get("n_uav", 1), "n_ugv": overrides.get("n_ugv", 1)}
    rest = {k: v for k, v in overrides.items() if k not in team}
    weights = np.asarray(mixed.motion_weights) / sum(mixed.motion_weights)
    configs = []
    for area in range(len(HELSINKI_AREAS)):
        streets = _real_area_city(area).streets
        for draw in range(DRAWS_PER_REAL_AREA):
            rng = np.random.default_rng([_REAL_SALT, area, draw])
            motion = ("waypoints", "streets", "evasive")[int(rng.choice(3, p=weights))]
            loop = street_loop(streets, rng) if motion == "waypoints" else None
            member: dict[str, Any] = {"duration_s": mixed.duration_s, "city": helsinki_city(area), **team}
            if loop is not None:
                member["target"] = {"motion": "waypoints", "waypoints": loop}
            else:
                member["target"] = {"motion": "streets" if motion == "waypoints" else motion}
                member["target_start_random"] = True
            if rng.random() < mixed.point_prior:
                node = streets.nodes[int(rng.integers(streets.n_nodes))]
                member["belief"] = {"prior": "point", "prior_point": ((float(node[0]), float(node[1])),)}
            config = make_config(None, **member)
            configs.append(config.replace(**rest) if rest else config)
    return configs


def real_cities_readable() -> bool:
    """True when the real cities' data can be read: osmium and the Helsinki extract installed."""
    if importlib.util.find_spec("osmium") is None:
        return False
    try:
        return map_path(HELSINKI_OSM).is_file()
    except MapError:
        return False


def _city_configs(overrides: Mapping[str, Any]) -> list[Config]:
    configs = []
    team = {"n_uav": overrides.get("n_uav", 1), "n_ugv": overrides.get("n_ugv", 1)}
    rest = {k: v for k, v in overrides.items() if k not in team}
    for map_seed in heldout_city_seeds():
        rng = np.random.default_rng([_MEMBER_SALT, map_seed])
        config = DISTRIBUTIONS["train:mixed"].scenario(map_seed, rng, **team)
        configs.append(config.replace(**rest) if rest else config)
    return configs


#: The training distributions by name.
DISTRIBUTIONS: dict[str, ScenarioDistribution] = {
    d.name: d
    for d in (
        ScenarioDistribution("train:mixed"),
        ScenarioDistribution("train:streets", motion_weights=(0.0, 0.7, 0.3)),
    )
}
#: The held-out scenario sets by name: what each gives, and its member configs from overrides
#: (nested, as :func:`make_config` takes them; the team defaults to 1 UAV + 1 UGV).
HELDOUT: dict[str, tuple[str, Any]] = {
    "heldout:cities": (
        f"{N_HELDOUT_CITIES} test cities (map seeds {HELDOUT_CITY_SEED0}+), factors as train:mixed, 300 s",
        _city_configs,
    ),
    "heldout:paper": (
        "the paper's fig9, fig10, fig12, fig13 (every height) and fig14 (every density)",
        _paper_configs,
    ),
    "heldout:helsinki": (
        f"{len(HELSINKI_AREAS)} areas of central Helsinki (OpenStreetMap) x {DRAWS_PER_REAL_AREA} draws of "
        "train:mixed's factors, 300 s",
        _real_configs,
    ),
}


def distribution(name: str) -> ScenarioDistribution:
    """The training distribution of a name, or an error listing the names."""
    if name not in DISTRIBUTIONS:
        raise ValueError(
            f"scenario distribution {name!r} is not known: expected one of {sorted(DISTRIBUTIONS)}"
        )
    return DISTRIBUTIONS[name]


def heldout_configs(name: str, overrides: Mapping[str, Any] | None = None) -> list[Config]:
    """The member configs of a held-out set (``heldout:cities``, ``heldout:paper``,
    ``heldout:helsinki``; the last reads the Helsinki extract).

    Raises:
        ValueError: an unknown name; ConfigError: an override out of range.
    """
    if name not in HELDOUT:
        raise ValueError(f"held-out scenario {name!r} is not known: expected one of {sorted(HELDOUT)}")
    return HELDOUT[name][1](dict(overrides or {}))


@functools.cache
def heldout_fingerprints() -> frozenset[str]:
    """Fingerprints of every held-out map: the paper's (all heights and densities), the test
    cities' and, when their data can be read (:func:`real_cities_readable`), the real cities'."""
    configs = _paper_configs({}) + _city_configs({})
    real = []
    if real_cities_readable():
        with warnings.catch_warnings():
            # Only their fingerprints are wanted here; what a build warns of, playing there shows.
            warnings.simplefilter("ignore", MapWarning)
            real = [_real_area_city(a).fingerprint for a in range(len(HELSINKI_AREAS))]
    return frozenset([build_city(c).fingerprint for c in configs] + real)


def check_not_held_out(city: City) -> None:
    """Raise :class:`HeldOutMapError` when ``city`` is one of the held-out maps."""
    if city.fingerprint in heldout_fingerprints():
        raise HeldOutMapError(
            f"map {city.fingerprint} is a held-out map (the paper's, a test city's or a real city's): training "
            "must never see it"
        )
