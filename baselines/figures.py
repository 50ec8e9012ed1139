"""The paper's single-run and model figures (Figs. 3, 6-8, 10-11) and the first-detection spread.

Usage::

    python -m baselines.figures fig3 --out docs/results/figures/fig3
    python -m baselines.figures run --scenario fig6 --seed 0 --out docs/results/figures/fig6
    python -m baselines.figures starts --episodes 100 --out docs/results/figures/fig6-starts
    python -m baselines.figures tree --scenario fig6 --seed 0 --out docs/results/figures/fig4-5

``fig3`` plots P_D(x_i, x_T) of a UAV and a UGV camera for a target held at the origin as the
sensor position x_i moves in 1 m steps (paper Fig. 3), beside a target in mid-street.
``run`` plays one episode of the auction planner and writes ``snapshots.png`` (Figs. 6/10: the
belief, buildings, paths and target at chosen times), ``trajectories.png`` (Figs. 7/11) and
``cost.png`` (Fig. 8: the horizon returns J of each vehicle and of the team, Eqs. 8/9/12).
``starts`` runs the fig6 setup from random vehicle starts (fig9's starts, 300 s) over seeds
``seed .. seed+n-1`` and writes ``first_detection.png`` (histogram and ECDF) and
``first_detection.json`` (median, quartiles, censored count, every seed's time).
``tree`` plays one episode of the auction planner for ``--step`` steps (default 0: the first
decision) and draws the planner's look-ahead tree of every vehicle there
(Figs. 4/5, :mod:`baselines.tree_figure`): ``tree.png`` and ``tree.json`` (every legal leaf's
actions and return J, the chosen path, the bids).
Files are written into ``--out`` (created if needed); other files there are left alone.
The figures read only public pieces: the world's sensor model and city, ``env.world_state``,
the env's infos, and the planner's ``plan()`` and ``joint_return()``.
"""

from __future__ import annotations

import argparse
import json
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.colors import LogNorm
from matplotlib.image import AxesImage
from matplotlib.patches import Polygon as PolygonPatch

from baselines.evaluate import Group, evaluate
from baselines.policies import AuctionPlanner
from tracking_env.city import City
from tracking_env.config import SCENARIOS, Config, ConfigError, make_config
from tracking_env.env import UrbanTrackingEnv
from tracking_env.sensors import KINDS
from tracking_env.world import World

#: Figure size (inches) and resolution of every PNG written here: pixel sizes are fixed.
DPI = 110
FIG3_SIZE = (10.0, 9.0)
SNAPSHOT_SIZE = (13.0, 8.4)
TRAJECTORY_SIZE = (7.5, 7.0)
COST_SIZE = (10.0, 7.0)
STARTS_SIZE = (11.0, 4.2)
#: The paper's first-detection times of the single runs (s), Section V.
PAPER_FIRST_DETECTION_S = {"fig6": 40.0, "fig10": 80.0}
#: Vehicle colours by kind, and the target's.
COLOURS = {"uav": "tab:blue", "ugv": "tab:red", "team": "black", "target": "black"}
#: Colours of the second and later vehicles of a kind.
EXTRA_COLOURS = ("tab:purple", "tab:cyan", "tab:olive", "tab:brown", "tab:pink", "tab:orange", "tab:gray")
#: Lowest belief the snapshots' log colour scale shows; smaller values are drawn at it.
BELIEF_FLOOR = 1e-4


# ---------------------------------------------------------------------- Fig. 3
def pd_around_target(
    world: World,
    kind: str,
    target: tuple[float, float] = (0.0, 0.0),
    half_width_m: float = 60.0,
    step_m: float = 1.0,
) -> tuple[np.ndarray, np.ndarray]:
    """P_D(x_i, x_T) of a ``kind`` camera for a target held at ``target`` (north, east m; a cell centre), as the
    sensor position x_i runs over a square lattice around it (paper Fig. 3).

    Returns:
        ``(offsets, pd)``: offsets (M,) metres from -half_width_m to +half_width_m in ``step_m``
        steps; pd (M, M) float64 over (north offset, east offset) of the sensor from the target.
        A UGV position inside a building is NaN (no UGV can be there).
    """
    if kind not in KINDS:
        raise ValueError(f"kind={kind!r} is not a camera kind: expected one of {list(KINDS)}")
    if not (half_width_m > 0 and step_m > 0 and half_width_m / step_m <= 1000):
        raise ValueError(
            f"half_width_m={half_width_m!r}, step_m={step_m!r}: both must be > 0, at most 1000 steps a side"
        )
    grid = world.city.grid
    row, col = (int(v) for v in grid.cell_of(target[0], target[1]))
    if not grid.inside(row, col):
        raise ValueError(f"target={target!r} is outside the grid (it spans ±{grid.half_extent_m[0]:g} m)")
    if not np.allclose(grid.centre_of(row, col), target):
        raise ValueError(
            f"target={target!r} is not a cell centre: targets are taken at cell centres, e.g. "
            f"{tuple(float(v) for v in grid.centre_of(row, col))}"
        )
    n = round(half_width_m / step_m)
    offsets = step_m * np.arange(-n, n + 1)
    north, east = np.meshgrid(target[0] + offsets, target[1] + offsets, indexing="ij")
    positions = np.stack([north.ravel(), east.ravel()], axis=1)
    kinds = np.full(len(positions), KINDS.index(kind), dtype=np.int64)
    size = world.sensors.window_size(kind)
    pd = np.empty(len(positions))
    for start in range(0, len(positions), 4096):
        part = slice(start, start + 4096)
        corners, windows = world.sensors.pd_windows(kinds[part], positions[part])
        i, j = row - corners[:, 0], col - corners[:, 1]
        within = (i >= 0) & (i < size) & (j >= 0) & (j < size)
        values = np.zeros(len(corners))
        values[within] = windows[np.flatnonzero(within), i[within], j[within]]
        pd[part] = values
    if kind == "ugv":
        pd[~world.city.points_free(positions)] = np.nan
    return offsets, pd.reshape(len(offsets), len(offsets))


def fig3_plot(
    world: World,
    path: Path,
    targets: Sequence[tuple[float, float]] = ((0.0, 0.0), (20.0, 0.0)),
    half_width_m: float = 60.0,
) -> dict[str, float]:
    """Fig. 3: P_D of the UAV and UGV cameras against the sensor position, one row per target.

    Each panel is centred on its target (white cross); building footprints are outlined; a UGV
    position inside a building is grey. Returns the largest P_D of each panel (by label).
    """
    fig, axes = plt.subplots(len(targets), 2, figsize=FIG3_SIZE, dpi=DPI, squeeze=False, layout="constrained")
    peaks = {}
    image = None
    for r, target in enumerate(targets):
        for c, kind in enumerate(KINDS):
            ax = axes[r, c]
            offsets, pd = pd_around_target(world, kind, target, half_width_m)
            east, north = target[1] + offsets, target[0] + offsets
            cmap = plt.get_cmap("viridis").with_extremes(bad="0.75")
            image = ax.pcolormesh(
                east, north, pd, cmap=cmap, vmin=0.0, vmax=world.sensors.p_max, shading="nearest"
            )
            draw_buildings(ax, world.city, fill=False)
            ax.plot(target[1], target[0], "wx", ms=9, mew=2)
            ax.set_xlim(east[0], east[-1])
            ax.set_ylim(north[0], north[-1])
            ax.set_aspect("equal")
            camera = world.sensors.camera(kind)
            ax.set_title(
                f"{kind.upper()} camera at {camera.height_m:g} m, target at "
                f"({target[0]:g}, {target[1]:g}) m: max P_D {np.nanmax(pd):.2f}",
                fontsize=9,
            )
            ax.set_xlabel("sensor east (m)")
            ax.set_ylabel("sensor north (m)")
            peaks[f"{kind} ({target[0]:g}, {target[1]:g})"] = float(np.nanmax(pd))
    assert image is not None
    fig.colorbar(image, ax=axes, shrink=0.8, label="P_D(x_i, x_T): probability of detection")
    fig.suptitle(
        "P_D of a sensor at x_i (1 m steps) for a target held at x_T; 0 where a building occludes "
        "the line of sight, or outside the footprint",
        fontsize=10,
    )
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return peaks


# ---------------------------------------------------------------------- single runs
@dataclass(frozen=True)
class RunTrace:
    """One auction-planner episode, sampled at every decision time and at the end.

    Attributes:
        scenario: the scenario name (for titles).
        seed: the episode seed.
        agents: the N agent names; kinds: their kinds.
        dt_s: step length (s).
        times_s: (T+1,) 0, dt, …, T dt (s): the reset, then after each step.
        vehicles: (T+1, N, 2) vehicle positions (north, east m).
        target: (T+1, 2) true target position (north, east m).
        beliefs: (T+1, rows, cols) belief marginal over cells after each measurement update.
        detected: (T+1, N) bool drawn detections.
        expected_pd: (T+1, N) each vehicle's P_D under the belief at its pose (Eq. 5).
        joint_pd: (T+1,) the team's P_D under the belief (Eq. 11).
        vehicle_j: (T, N) at each decision t = 0 … (T-1) dt, J({Θ_i}) of the auction plan's
            sequence Θ_i of vehicle i alone (Eqs. 8/9; the sum of n+1 probabilities).
        team_j: (T,) J(Θ) of the whole plan (Eq. 12).
        first_detection_s: time of the first detection, None if none.
        horizon: look-ahead steps n.
    """

    scenario: str
    seed: int
    agents: tuple[str, ...]
    kinds: tuple[str, ...]
    dt_s: float
    times_s: np.ndarray
    vehicles: np.ndarray
    target: np.ndarray
    beliefs: np.ndarray
    detected: np.ndarray
    expected_pd: np.ndarray
    joint_pd: np.ndarray
    vehicle_j: np.ndarray
    team_j: np.ndarray
    first_detection_s: float | None
    horizon: int


def trace_run(config: Config, seed: int, scenario: str = "", horizon: int = 3) -> tuple[RunTrace, World]:
    """Play one episode of the auction planner (Algorithm 1) and record what the figures need.

    At each decision the planner's plan Θ is scored, J(Θ) for the team and J({Θ_i}) for each
    vehicle alone, through the planner's ``joint_return``; its first actions are executed
    (exactly what ``AuctionPlanner.act`` does). Returns the trace and the env's world.
    """
    env = UrbanTrackingEnv(config=config)
    planner = AuctionPlanner(env, horizon=horizon)
    planner.reset(seed)
    observations, infos = env.reset(seed=seed)
    agents = tuple(env.possible_agents)
    samples: list[tuple] = []
    vehicle_j, team_j = [], []

    def sample(info: dict) -> None:
        state = env.world_state
        samples.append(
            (
                [np.asarray(v[:2], dtype=np.float64) for v in state.vehicles],
                np.asarray(info["target_position"], dtype=np.float64),
                env.world.belief.marginal(state.belief),
                info["detected"].tolist(),
                info["expected_pd"].tolist(),
                float(info["joint_pd"]),
            )
        )

    info = infos[agents[0]]
    sample(info)
    while env.agents:
        plans = planner.plan(observations)
        team_j.append(planner.joint_return(observations, plans))
        vehicle_j.append([planner.joint_return(observations, {a: plans[a]}) for a in agents])
        observations, _, _, _, infos = env.step({a: plans[a][0] for a in env.agents})
        info = next(iter(infos.values()))
        sample(info)
    first = info["first_detection_s"]
    columns = list(zip(*samples, strict=True))
    trace = RunTrace(
        scenario=scenario,
        seed=seed,
        agents=agents,
        kinds=tuple(env.world.kinds),
        dt_s=config.dt_s,
        times_s=config.dt_s * np.arange(len(samples)),
        vehicles=np.array(columns[0]),
        target=np.array(columns[1]),
        beliefs=np.array(columns[2]),
        detected=np.array(columns[3], dtype=bool),
        expected_pd=np.array(columns[4]),
        joint_pd=np.array(columns[5]),
        vehicle_j=np.array(vehicle_j).reshape(len(team_j), len(agents)),
        team_j=np.array(team_j),
        first_detection_s=float(first) if math.isfinite(first) else None,
        horizon=horizon,
    )
    world = env.world
    env.close()
    return trace, world


def snapshot_times(trace: RunTrace) -> list[tuple[float, str]]:
    """The six moments of the snapshot panels, each with why it was chosen.

    The prior (t = 0), mid-search (half the first-detection time), the first detection (the
    paper's Figs. 6(c) and 10(b)), 20 s of tracking after it, mid-run and the end. Without a
    detection: six evenly spaced times. Times are snapped to the step grid, duplicates dropped.
    """
    end = float(trace.times_s[-1])
    first = trace.first_detection_s
    if first is None:
        chosen = [(t, "search, no detection yet") for t in np.linspace(0.0, end, 6)]
        chosen[0] = (0.0, "prior")
    else:
        chosen = [
            (0.0, "prior"),
            (first / 2.0, "searching"),
            (first, "first detection"),
            (first + 20.0, "20 s after the first detection"),
            (end / 2.0, "mid-run"),
            (end, "end"),
        ]
    snapped, seen = [], set()
    for t, why in chosen:
        t = float(min(max(round(t / trace.dt_s) * trace.dt_s, 0.0), end))
        if t not in seen:
            seen.add(t)
            snapped.append((t, why))
    return sorted(snapped)


def snapshots_plot(
    trace: RunTrace, world: World, path: Path, times: Sequence[tuple[float, str]] | None = None
) -> None:
    """Figs. 6/10: the belief (log colour scale), buildings, each vehicle's path so far, the
    target and its recent path, at the times of :func:`snapshot_times` (2 x 3 panels)."""
    times = list(times if times is not None else snapshot_times(trace))
    cols = 3
    rows = math.ceil(len(times) / cols)
    fig, axes = plt.subplots(rows, cols, figsize=SNAPSHOT_SIZE, dpi=DPI, squeeze=False, layout="constrained")
    grid = world.city.grid
    hn, he = grid.half_extent_m
    image = None
    for ax in axes.ravel()[len(times) :]:
        ax.axis("off")
    for ax, (t, why) in zip(axes.ravel(), times, strict=False):
        k = round(t / trace.dt_s)
        image = draw_belief(ax, trace.beliefs[k], world.city, BELIEF_FLOOR)
        ax.plot(
            trace.target[max(0, k - 10) : k + 1, 1], trace.target[max(0, k - 10) : k + 1, 0], "w:", lw=1.2
        )
        ax.plot(
            trace.target[k, 1],
            trace.target[k, 0],
            "*",
            ms=15,
            mfc="none",
            mec="gold",
            mew=1.6,
            label="target",
        )
        for i, agent in enumerate(trace.agents):
            colour = _vehicle_colour(trace.kinds, i)
            ax.plot(trace.vehicles[: k + 1, i, 1], trace.vehicles[: k + 1, i, 0], color=colour, lw=1.4)
            ax.plot(
                trace.vehicles[k, i, 1],
                trace.vehicles[k, i, 0],
                "o",
                color=colour,
                mec="w",
                ms=7,
                label=agent,
            )
        margin = 20.0
        ax.set_xlim(-he - margin, he + margin)
        ax.set_ylim(-hn - margin, hn + margin)
        ax.set_aspect("equal")
        ax.set_title(f"t = {t:g} s: {why}", fontsize=10)
        ax.tick_params(labelsize=7)
    assert image is not None
    axes[0, 0].legend(loc="lower left", fontsize=7, framealpha=0.8)
    for ax in axes[-1]:
        ax.set_xlabel("east (m)", fontsize=8)
    for ax in axes[:, 0]:
        ax.set_ylabel("north (m)", fontsize=8)
    fig.colorbar(
        image, ax=axes, shrink=0.8, label=f"belief P(target in cell), log scale, floor {BELIEF_FLOOR:g}"
    )
    fig.suptitle(
        _run_title(trace, "belief and paths so far (target: hollow gold star, its last 20 s dotted)"),
        fontsize=11,
    )
    fig.savefig(path, dpi=DPI)
    plt.close(fig)


def trajectories_plot(trace: RunTrace, world: World, path: Path) -> None:
    """Figs. 7/11: the whole trajectories of the target and every vehicle over the run."""
    fig, ax = plt.subplots(figsize=TRAJECTORY_SIZE, dpi=DPI)
    draw_buildings(ax, world.city, fill=True)
    ax.plot(trace.target[:, 1], trace.target[:, 0], color="k", lw=2.2, alpha=0.6, label="target")
    for i, agent in enumerate(trace.agents):
        ax.plot(
            trace.vehicles[:, i, 1],
            trace.vehicles[:, i, 0],
            color=_vehicle_colour(trace.kinds, i),
            lw=1.0,
            label=agent,
        )
    series = [("target", trace.target, "k")] + [
        (a, trace.vehicles[:, i], _vehicle_colour(trace.kinds, i)) for i, a in enumerate(trace.agents)
    ]
    for _, points, colour in series:
        ax.plot(points[-1, 1], points[-1, 0], "s", color=colour, mec="w", ms=10)
        ax.plot(points[0, 1], points[0, 0], "o", color=colour, mec="w", ms=7, zorder=5)
    if trace.first_detection_s is not None:
        k = round(trace.first_detection_s / trace.dt_s)
        ax.plot(
            trace.target[k, 1], trace.target[k, 0], "*", color="gold", mec="k", ms=16, label="first detection"
        )
    ax.plot([], [], "o", color="0.4", label="start")
    ax.plot([], [], "s", color="0.4", label="end")
    hn, he = world.city.grid.half_extent_m
    extent = max(hn, he, float(np.abs(trace.vehicles).max()) + 5.0)
    ax.set_xlim(-extent, extent)
    ax.set_ylim(-extent, extent)
    ax.set_aspect("equal")
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.legend(loc="upper right", fontsize=8, framealpha=0.85)
    ax.set_title(_run_title(trace, "trajectories"), fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=DPI)
    plt.close(fig)


def cost_plot(trace: RunTrace, path: Path) -> dict[str, dict[str, float | None]]:
    """Fig. 8: the horizon return J of each vehicle alone and of the team over time, with the
    means before and after the first detection as horizontal lines and the search shaded; below,
    each vehicle's and the team's P_D under the belief at their current poses.

    Returns the plotted means of J ``{label: {"before": …, "after": …}}`` (None where empty).
    """
    fig, (top, bottom) = plt.subplots(2, 1, figsize=COST_SIZE, dpi=DPI, sharex=True, height_ratios=(3, 2))
    times = trace.times_s[:-1]
    first = trace.first_detection_s
    series = [(a, trace.vehicle_j[:, i], _vehicle_colour(trace.kinds, i)) for i, a in enumerate(trace.agents)]
    series.append(("team", trace.team_j, COLOURS["team"]))
    means: dict[str, dict[str, float | None]] = {}
    for label, values, colour in series:
        top.plot(times, values, color=colour, lw=1.1, label=f"J {label}")
        means[label] = {"before": None, "after": None}
        if first is None:
            continue
        for name, mask in (("before", times < first), ("after", times >= first)):
            if mask.any():
                mean = float(values[mask].mean())
                means[label][name] = mean
                top.hlines(mean, times[mask][0], times[mask][-1], colors=colour, ls="--", lw=1.3)
    pd_series = [
        (a, trace.expected_pd[:, i], _vehicle_colour(trace.kinds, i)) for i, a in enumerate(trace.agents)
    ]
    pd_series.append(("team", trace.joint_pd, COLOURS["team"]))
    for label, values, colour in pd_series:
        bottom.plot(trace.times_s, values, color=colour, lw=1.0, label=f"P_D {label}")
    for ax in (top, bottom):
        if first is not None:
            ax.axvspan(0.0, first, color="tab:green", alpha=0.15)
        ax.set_xlim(0.0, float(trace.times_s[-1]))
        ax.grid(alpha=0.3)
    if first is not None:
        top.axvspan(0, 0, color="tab:green", alpha=0.15, label=f"search (first detection at {first:g} s)")
        top.plot([], [], "k--", lw=1.3, label="means before / after it")
    top.set_ylim(0.0, trace.horizon + 1.0)
    top.set_ylabel(f"cost J: sum of P(D) over the\n{trace.horizon + 1} poses of the plan (Eqs. 8, 12)")
    top.legend(loc="upper right", fontsize=8, ncol=2, framealpha=0.85)
    bottom.set_ylim(0.0, 1.02)
    bottom.set_ylabel("P_D under the belief\nat the current pose (Eq. 5)")
    bottom.set_xlabel("time (s)")
    bottom.legend(loc="upper right", fontsize=8, ncol=3, framealpha=0.85)
    top.set_title(
        _run_title(trace, f"auction plan's J each step, look-ahead n = {trace.horizon}"), fontsize=10
    )
    fig.tight_layout()
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return means


# ---------------------------------------------------------------------- first-detection spread
def random_start_config(duration_s: float = 300.0) -> Config:
    """fig6's setup (origin prior, waypoint target, 36 buildings of 40 m) with fig9's random
    uniform vehicle starts, episodes of ``duration_s`` (fig6: 300 s)."""
    return make_config("fig9", duration_s=duration_s)


def first_detection_times(
    config: Config, seeds: Sequence[int], workers: int = 1, progress: bool = False, scenario: str = "fig9"
) -> list[float | None]:
    """The auction planner's first-detection time (s, None if none) of each seed's episode.

    Seeds must be consecutive (``seeds[0] .. seeds[0] + n - 1``), as the evaluation runs them.
    """
    seeds = list(seeds)
    if not seeds or seeds != list(range(seeds[0], seeds[0] + len(seeds))):
        raise ValueError(f"seeds must be a non-empty consecutive range, got {seeds[:5]}…")
    group = Group(scenario, None, "auction", config)
    results = evaluate([group], len(seeds), seeds[0], workers, progress=progress)
    return [record.first_detection_s for _, _, record, _ in results]


def first_detection_stats(times: Sequence[float | None], duration_s: float) -> dict[str, object]:
    """Median, quartiles and counts of first-detection times; None entries are censored runs
    (no detection within ``duration_s``). A quantile that falls among the censored runs is None
    (it is only known to exceed the episode length)."""
    values = np.array([math.inf if t is None else float(t) for t in times])
    if values.size == 0:
        raise ValueError("no first-detection times given")
    detected = values[np.isfinite(values)]

    def quantile(q: float) -> float | None:
        value = float(np.quantile(values, q, method="inverted_cdf"))
        return value if math.isfinite(value) else None

    return {
        "episodes": int(values.size),
        "detected": int(detected.size),
        "censored": int(values.size - detected.size),
        "duration_s": float(duration_s),
        "median_s": quantile(0.5),
        "q1_s": quantile(0.25),
        "q3_s": quantile(0.75),
        "min_s": float(detected.min()) if detected.size else None,
        "max_s": float(detected.max()) if detected.size else None,
        "mean_detected_s": float(detected.mean()) if detected.size else None,
        "mean_censored_at_duration_s": float(np.minimum(values, duration_s).mean()),
    }


def first_detection_plot(
    stats: dict[str, object],
    times: Sequence[float | None],
    path: Path,
    single_run_s: float | None = None,
    paper_s: float | None = PAPER_FIRST_DETECTION_S["fig6"],
    title: str = "",
) -> None:
    """Histogram and ECDF of first-detection times, with the single run's and the paper's marked."""
    duration = float(stats["duration_s"])  # type: ignore[arg-type]
    detected = np.sort([float(t) for t in times if t is not None])
    fig, (hist, ecdf) = plt.subplots(1, 2, figsize=STARTS_SIZE, dpi=DPI)
    bins = np.arange(0.0, duration + 10.0, 10.0)
    hist.hist(detected, bins=bins, color="tab:blue", alpha=0.8, label=f"detected ({len(detected)})")
    hist.set_xlabel("first detection T_s (s), 10 s bins")
    hist.set_ylabel("episodes")
    n = int(stats["episodes"])  # type: ignore[call-overload]
    if detected.size:
        steps_x = np.concatenate([[0.0], detected, [duration]])
        steps_y = np.concatenate([[0.0], np.arange(1, detected.size + 1) / n, [detected.size / n]])
        ecdf.step(
            steps_x, steps_y, where="post", color="tab:blue", label="ECDF (censored runs never reach 1)"
        )
    ecdf.set_xlim(0.0, duration)
    ecdf.set_ylim(0.0, 1.0)
    ecdf.set_xlabel("time (s)")
    ecdf.set_ylabel("fraction of episodes detected by then")
    for ax in (hist, ecdf):
        if stats["median_s"] is not None:
            ax.axvline(
                float(stats["median_s"]),
                color="tab:blue",
                ls="--",
                lw=1.2,
                label=f"median {stats['median_s']:g} s",
            )  # type: ignore[arg-type]
        if single_run_s is not None:
            ax.axvline(
                single_run_s,
                color="tab:orange",
                lw=1.5,
                label=f"fixed-start single run: {single_run_s:g} s",
            )
        if paper_s is not None:
            ax.axvline(paper_s, color="tab:green", lw=1.5, label=f"paper: about {paper_s:g} s")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    q = (stats["q1_s"], stats["median_s"], stats["q3_s"])
    fig.suptitle(
        f"{title}: {n} episodes, {stats['censored']} censored (no detection in {duration:g} s); "
        f"quartiles {' / '.join('-' if v is None else f'{v:g}' for v in q)} s",
        fontsize=10,
    )
    fig.tight_layout()
    fig.savefig(path, dpi=DPI)
    plt.close(fig)


# ---------------------------------------------------------------------- helpers
def draw_belief(ax: plt.Axes, belief: np.ndarray, city: City, floor: float) -> AxesImage:
    """The (rows, cols) belief marginal on a log colour scale from ``floor`` to 1 over the grid's
    area (metres, east across, north up), with the buildings filled on top; returns the image."""
    hn, he = city.grid.half_extent_m
    image = ax.imshow(
        np.clip(belief, floor, 1.0),
        origin="lower",
        extent=(-he, he, -hn, hn),
        cmap="magma",
        norm=LogNorm(floor, 1.0),
        interpolation="nearest",
    )
    draw_buildings(ax, city, fill=True)
    return image


def draw_buildings(ax: plt.Axes, city: City, fill: bool) -> None:
    """Building footprints: filled green (as the paper draws them) or outlined in white."""
    for building in city.buildings:
        for polygon in getattr(building.footprint, "geoms", [building.footprint]):
            xy = np.asarray(polygon.exterior.coords)[:, ::-1]
            if fill:
                patch = PolygonPatch(
                    xy, closed=True, facecolor="tab:green", edgecolor="darkgreen", alpha=0.55, lw=0.6
                )
            else:
                patch = PolygonPatch(xy, closed=True, fill=False, edgecolor="w", lw=0.8)
            ax.add_patch(patch)


def _vehicle_colour(kinds: Sequence[str], index: int) -> str:
    """The first vehicle of each kind in its kind's colour, the others in colours of their own."""
    kind = kinds[index]
    if list(kinds).index(kind) == index:
        return COLOURS[kind]
    return EXTRA_COLOURS[index % len(EXTRA_COLOURS)]


def _run_title(trace: RunTrace, what: str) -> str:
    first = (
        "no detection"
        if trace.first_detection_s is None
        else f"first detection {trace.first_detection_s:g} s"
    )
    return f"{trace.scenario} seed {trace.seed}, auction planner: {what} ({first})"


def _write_json(path: Path, data: dict) -> None:
    path.write_text(json.dumps(data, indent=2, allow_nan=False) + "\n")


# ---------------------------------------------------------------------- CLI
def main(argv: Sequence[str] | None = None, echo: Callable[[str], None] = print) -> int:
    parser = argparse.ArgumentParser(prog="python -m baselines.figures", description=__doc__.split("\n")[0])
    commands = parser.add_subparsers(dest="command", required=True)
    fig3 = commands.add_parser("fig3", help="P_D around a target at the origin (Fig. 3)")
    fig3.add_argument("--scenario", default="fig6", help="scenario whose map and cameras are used")
    fig3.add_argument("--half-width", type=float, default=60.0, help="sensor offsets ±this (m)")
    run = commands.add_parser("run", help="snapshots, trajectories and cost of one run (Figs. 6-8, 10-11)")
    run.add_argument("--scenario", default="fig6", help="fig6 or fig10 (any scenario works)")
    run.add_argument("--seed", type=int, default=0, help="episode seed")
    run.add_argument("--horizon", type=int, default=3, help="planner look-ahead steps")
    run.add_argument(
        "--duration", type=float, default=None, help="episode length (s); default the scenario's"
    )
    starts = commands.add_parser("starts", help="first-detection times over random starts (fig6 setup)")
    starts.add_argument("--episodes", type=int, default=100, help="episodes (seeds seed .. seed+n-1)")
    starts.add_argument("--seed", type=int, default=0, help="seed of the first episode")
    starts.add_argument("--duration", type=float, default=300.0, help="episode length (s), fig6's")
    starts.add_argument("--workers", type=int, default=1, help="worker processes")
    starts.add_argument("--single-run", type=float, default=None, help="fixed-start run's T_s to mark (s)")
    tree = commands.add_parser("tree", help="the auction's look-ahead trees at one decision (Figs. 4-5)")
    tree.add_argument("--scenario", default="fig6", help="scenario of the episode")
    tree.add_argument("--seed", type=int, default=0, help="episode seed")
    tree.add_argument(
        "--step",
        type=int,
        default=0,
        help="the decision after this many steps (0: the first)",
    )
    tree.add_argument("--horizon", type=int, default=3, help="planner look-ahead steps")
    for sub in (fig3, run, starts, tree):
        sub.add_argument("--out", type=Path, required=True, help="output directory (other files kept)")
    args = parser.parse_args(argv)
    try:
        if getattr(args, "scenario", "fig6") not in SCENARIOS:
            raise ValueError(f"unknown scenario {args.scenario!r}: expected one of {sorted(SCENARIOS)}")
        if args.command in ("run", "tree") and args.horizon < 1:
            raise ValueError(f"--horizon={args.horizon} must be at least 1")
        if args.command == "starts":
            if args.episodes < 1:
                raise ValueError(f"--episodes={args.episodes} must be at least 1")
            if args.workers < 1:
                raise ValueError(f"--workers={args.workers} must be at least 1")
            config = random_start_config(args.duration)
        if args.command == "run" and args.duration is not None:
            make_config(args.scenario, duration_s=args.duration)
        if args.command == "tree":
            steps = make_config(args.scenario).max_steps
            if not 0 <= args.step < steps:
                raise ValueError(
                    f"--step={args.step} must lie in [0, {steps - 1}] (the scenario's decisions)"
                )
        args.out.mkdir(parents=True, exist_ok=True)
    except (ValueError, ConfigError, OSError) as err:
        parser.error(str(err))
    if args.command == "fig3":
        world = World.from_config(make_config(args.scenario))
        peaks = fig3_plot(world, args.out / "pd_map.png", half_width_m=args.half_width)
        echo(f"wrote {args.out / 'pd_map.png'}; largest P_D per panel: {peaks}")
    elif args.command == "run":
        overrides = {} if args.duration is None else {"duration_s": args.duration}
        config = make_config(args.scenario, **overrides)
        trace, world = trace_run(config, args.seed, args.scenario, args.horizon)
        snapshots_plot(trace, world, args.out / "snapshots.png")
        trajectories_plot(trace, world, args.out / "trajectories.png")
        means = cost_plot(trace, args.out / "cost.png")
        _write_json(
            args.out / "cost.json",
            {
                "scenario": args.scenario,
                "seed": args.seed,
                "first_detection_s": trace.first_detection_s,
                "snapshot_times_s": [t for t, _ in snapshot_times(trace)],
                "mean_j": means,
            },
        )
        echo(f"{args.scenario} seed {args.seed}: first detection {trace.first_detection_s} s; mean J {means}")
        echo(f"wrote snapshots.png, trajectories.png, cost.png, cost.json in {args.out}/")
    elif args.command == "tree":
        from baselines.tree_figure import check_decision, tree_decision, tree_plot, tree_summary

        decision, world = tree_decision(
            make_config(args.scenario), args.seed, args.step, args.scenario, args.horizon
        )
        problems = check_decision(decision)
        if problems:
            raise RuntimeError(f"the trees disagree with the auction's decision: {problems}")
        tree_plot(decision, world, args.out / "tree.png")
        _write_json(args.out / "tree.json", tree_summary(decision))
        for vehicle in decision.trees:
            echo(
                f"{vehicle.agent}: round {vehicle.round + 1}, {int(vehicle.legal.sum())} legal leaves, "
                f"chosen {[vehicle.actions[a] for a in vehicle.sequence(vehicle.chosen)]}, J {vehicle.bid:.4f}"
            )
        echo(f"t = {decision.time_s:g} s; wrote tree.png, tree.json in {args.out}/")
    else:
        seeds = list(range(args.seed, args.seed + args.episodes))
        times = first_detection_times(config, seeds, args.workers, progress=True)
        stats = first_detection_stats(times, args.duration)
        title = f"fig6 setup from fig9's random starts, {args.duration:g} s, auction"
        first_detection_plot(stats, times, args.out / "first_detection.png", args.single_run, title=title)
        _write_json(
            args.out / "first_detection.json",
            {
                "setup": title,
                "seeds": [seeds[0], seeds[-1]],
                **stats,
                "first_detection_s": dict(zip(map(str, seeds), times, strict=True)),
            },
        )
        echo(json.dumps(stats))
        echo(f"wrote first_detection.png, first_detection.json in {args.out}/")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
