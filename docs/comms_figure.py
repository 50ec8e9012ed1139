"""The communication sweep's figure and tables, from the results of ``docs/comms.sh``.

Usage: ``python docs/comms_figure.py [OUT_DIR] [FIGURE] [FRAME]`` (default docs/results/comms,
docs/comms.png and docs/comms_frame.png): draws the observed share and the time of the first
detection (T_s) against the radio range for each team, policy and model, full communication at
the right; renders the page's frame (fig12, 2 + 2, line-of-sight radio of 150 m, seed 3, 25 steps
of the auction); and prints the episodes they hold and the two tables of docs/communication.md:
every point, and what buildings cost beyond the range alone (the paired differences "los" less
"range", over the same seeds). Every comparison within a team is over the seeds all of its points
ran (:func:`common_seeds`).
"""

from __future__ import annotations

import csv
import json
import re
import sys
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from baselines.metrics import confidence_interval, restricted_first_detection_s

#: The folder name of a point: MODEL-RANGE-LOSS, or "full".
POINT = re.compile(r"^(?P<model>range|los)-(?P<range>[0-9.]+)-(?P<loss>[0-9.]+)$")
#: Short names of the policies in the tables and the figure.
SHORT = {"auction": "auction", "independent": "independent"}


def short(policy: str) -> str:
    """The policy's name in the tables: ``learned:PATH`` becomes ``learned``."""
    return SHORT.get(policy, "learned" if policy.startswith("learned") else policy)


@dataclass(frozen=True)
class Point:
    """One policy at one point of the sweep.

    Attributes:
        team: UAVs (= UGVs) per team.
        model: "full", "range" or "los".
        range_m, loss: the point's comms.range_m and comms.loss (NaN and 0 for "full").
        policy: the short policy name.
        summary: its group of summary.json (over every episode of its folder).
        rows: its episodes' rows of episodes.csv, by seed (after :func:`load`, the seeds every
            point of the team ran).
    """

    team: int
    model: str
    range_m: float
    loss: float
    policy: str
    summary: dict
    rows: dict[int, dict[str, str]]


def load(out: Path) -> list[Point]:
    """Every point under ``out`` (``TEAM+TEAM/POINT/`` folders of baselines.evaluate results)."""
    points = []
    for folder in sorted(out.glob("*+*/*/summary.json")):
        team = int(folder.parent.parent.name.split("+")[0])
        name = folder.parent.name
        match = POINT.match(name)
        if name == "full":
            model, range_m, loss = "full", float("nan"), 0.0
        elif match:
            model, range_m, loss = match["model"], float(match["range"]), float(match["loss"])
        else:
            continue
        with open(folder.parent / "episodes.csv", newline="") as handle:
            episodes = list(csv.DictReader(handle))
        for group in json.loads(folder.read_text())["groups"]:
            rows = {int(r["seed"]): r for r in episodes if r["policy"] == group["policy"]}
            points.append(Point(team, model, range_m, loss, short(group["policy"]), group, rows))
    return sorted(common_seeds(points), key=_order)


def common_seeds(points: list[Point]) -> list[Point]:
    """The points with their rows cut to the seeds every point of the same team ran, so that every
    comparison within a team is over the same episodes."""
    kept = []
    for team in sorted({p.team for p in points}):
        members = [p for p in points if p.team == team]
        seeds = set.intersection(*(set(p.rows) for p in members))
        kept += [replace(p, rows={s: p.rows[s] for s in sorted(seeds)}) for p in members]
    return kept


def _order(p: Point) -> tuple:
    """Full communication first, then the ranges (range before los), then the losses."""
    return (
        p.team,
        p.model != "full",
        p.loss > 0,
        np.nan_to_num(p.range_m),
        p.model != "range",
        p.loss,
        p.policy,
    )


def observed_percent(row: dict[str, str]) -> float:
    """The episode's observed share (%): 100 less ρ."""
    return 100.0 - float(row["rho_percent"])


def restricted_ts(row: dict[str, str]) -> float:
    """The episode's T_s (s), a censored run counted at its length."""
    first = row["first_detection_s"]
    return restricted_first_detection_s(float(first) if first else None, float(row["duration_s"]))


def _mean_ci(values: list[float]) -> tuple[float, float, float]:
    low, high = confidence_interval(values)
    return float(np.mean(values)), low, high


def seeds_summary(points: list[Point]) -> str:
    """The episodes the tables and the figure hold, per team: "2 + 2: 20 episodes per point and
    policy (seeds 0-19)"."""
    parts = []
    for team in sorted({p.team for p in points}):
        seeds = sorted(next(p for p in points if p.team == team).rows)
        parts.append(
            f"{team} + {team}: {len(seeds)} episodes per point and policy (seeds {seeds[0]}-{seeds[-1]})"
        )
    return "; ".join(parts)


def _column_mean(rows: list[dict[str, str]], column: str) -> float | None:
    """The mean of an episodes.csv column over ``rows``, None where it is not counted."""
    values = [row.get(column) or "" for row in rows]
    return float(np.mean([float(v) for v in values])) if all(values) else None


def _point_label(p: Point) -> str:
    if p.model == "full":
        return "full"
    return f"{p.model} {p.range_m:g} m" + (f", loss {p.loss:g}" if p.loss else "")


def points_table(points: list[Point]) -> str:
    """Every point: observed share and restricted-mean T_s (a run without detection counted at
    its length) with 95 % bootstrap intervals, the detected runs' mean T_s and their count, and
    the messages and bytes per step (none counted under full communication), over the point's
    rows."""
    lines = [
        "| team | point | policy | observed % [95 % CI] | T_s (s) [95 % CI] | T_s detected (s) "
        "| detected | messages / step | bytes / step |",
        "| --- | --- | --- | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for p in points:
        rows = list(p.rows.values())
        seen, seen_lo, seen_hi = _mean_ci([observed_percent(r) for r in rows])
        ts, ts_lo, ts_hi = _mean_ci([restricted_ts(r) for r in rows])
        found = [float(r["first_detection_s"]) for r in rows if r["first_detection_s"]]
        detected = f"{np.mean(found):.0f}" if found else "-"
        messages = _column_mean(rows, "messages_per_step")
        sent = _column_mean(rows, "bytes_per_step")
        lines.append(
            f"| {p.team}+{p.team} | {_point_label(p)} | {p.policy} | {seen:.1f} [{seen_lo:.1f}, {seen_hi:.1f}] "
            f"| {ts:.0f} [{ts_lo:.0f}, {ts_hi:.0f}] | {detected} | {len(found)}/{len(rows)} "
            f"| {'-' if messages is None else f'{messages:.1f}'} | {'-' if sent is None else f'{sent:.0f}'} |"
        )
    return "\n".join(lines) + "\n"


def buildings_table(points: list[Point]) -> str:
    """Per team, policy and range: observed share and T_s under "los" less under "range" (no
    loss), paired over the seeds both ran, with 95 % bootstrap intervals of the mean difference."""
    lines = [
        "| team | range (m) | policy | observed %, los - range [95 % CI] | T_s (s), los - range [95 % CI] |",
        "| --- | ---: | --- | ---: | ---: |",
    ]
    by_key = {(p.team, p.model, p.range_m, p.loss, p.policy): p for p in points}
    for (team, model, range_m, loss, policy), los in by_key.items():
        ranged = by_key.get((team, "range", range_m, loss, policy))
        if model != "los" or loss or ranged is None:
            continue
        seeds = sorted(set(los.rows) & set(ranged.rows))
        seen = [observed_percent(los.rows[s]) - observed_percent(ranged.rows[s]) for s in seeds]
        ts = [restricted_ts(los.rows[s]) - restricted_ts(ranged.rows[s]) for s in seeds]
        (d_seen, s_lo, s_hi), (d_ts, t_lo, t_hi) = _mean_ci(seen), _mean_ci(ts)
        lines.append(
            f"| {team}+{team} | {range_m:g} | {policy} | {d_seen:+.1f} [{s_lo:+.1f}, {s_hi:+.1f}] "
            f"| {d_ts:+.0f} [{t_lo:+.0f}, {t_hi:+.0f}] |"
        )
    return "\n".join(lines) + "\n"


COLOURS = {"auction": "tab:blue", "independent": "tab:orange", "learned": "tab:green"}
STYLES = {"range": "-", "los": "--"}


def figure(points: list[Point], path: Path) -> None:
    """Observed share and T_s against the range, one row per team: a line per policy and model
    (loss 0) with its 95 % band, a cross per lossy point, full communication at the right."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    teams = sorted({p.team for p in points})
    ranges = sorted({p.range_m for p in points if p.model != "full" and not p.loss})
    full_x = (ranges[-1] if ranges else 0.0) * 1.25 + 25.0
    metrics = (
        (observed_percent, "target observed (% of the run)"),
        (restricted_ts, "T_s (s), a run without detection at its length"),
    )
    fig, axes = plt.subplots(len(teams), 2, figsize=(11, 4.2 * len(teams)), squeeze=False)
    for row, team in enumerate(teams):
        for col, (metric, label) in enumerate(metrics):
            ax = axes[row, col]
            for policy, colour in COLOURS.items():
                for model, style in STYLES.items():
                    line = [
                        p for p in points if (p.team, p.model, p.policy, p.loss) == (team, model, policy, 0.0)
                    ]
                    if not line:
                        continue
                    stats = np.array([_mean_ci([metric(r) for r in p.rows.values()]) for p in line])
                    xs = [p.range_m for p in line]
                    ax.plot(
                        xs, stats[:, 0], style, color=colour, marker="o", ms=4, label=f"{policy}, {model}"
                    )
                    ax.fill_between(xs, stats[:, 1], stats[:, 2], color=colour, alpha=0.08)
                for k, p in enumerate(
                    x for x in points if (x.team, x.model, x.policy) == (team, "full", policy)
                ):
                    mean, low, high = _mean_ci([metric(r) for r in p.rows.values()])
                    offset = (list(COLOURS).index(policy) - 1) * 0.03 * full_x + k
                    ax.errorbar(
                        [full_x + offset],
                        [mean],
                        yerr=[[mean - low], [high - mean]],
                        fmt="s",
                        color=colour,
                        capsize=3,
                    )
                for p in points:
                    if (p.team, p.policy) == (team, policy) and p.loss:
                        mean = float(np.mean([metric(r) for r in p.rows.values()]))
                        ax.plot([p.range_m], [mean], marker="x", ms=8, color=colour, linestyle="none")
            ax.set_xticks([*ranges, full_x], [*(f"{r:g}" for r in ranges), "full"])
            ax.set_xlabel("comms.range_m (m); crosses: los with loss")
            ax.set_ylabel(label)
            ax.set_title(f"fig12, {team} UAV + {team} UGV, 95 % intervals")
            ax.grid(alpha=0.3)
            if row == 0 and col == 0:
                ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def frame(path: Path, seed: int = 3, steps: int = 25) -> None:
    """The page's picture: fig12, 2 + 2, ``comms={"model": "los", "range_m": 150}``, ``seed``, after
    ``steps`` steps of the auction, with its live links."""
    from PIL import Image

    import tracking_env
    from baselines.policies import AuctionPlanner

    env = tracking_env.parallel_env(
        scenario="fig12", n_uav=2, n_ugv=2, render_mode="rgb_array", comms={"model": "los", "range_m": 150.0}
    )
    observations, _ = env.reset(seed=seed)
    planner = AuctionPlanner(env)
    planner.reset(seed)
    for _ in range(steps):
        observations, *_ = env.step(planner.act(observations))
    Image.fromarray(env.render()).save(path)
    env.close()


def main(argv: list[str]) -> int:
    out = Path(argv[0]) if argv else Path("docs/results/comms")
    path = Path(argv[1]) if len(argv) > 1 else Path("docs/comms.png")
    frame(Path(argv[2]) if len(argv) > 2 else Path("docs/comms_frame.png"))
    points = load(out)
    figure(points, path)
    print(seeds_summary(points))
    print()
    print(points_table(points))
    print(buildings_table(points))
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
