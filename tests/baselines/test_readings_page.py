"""docs/readings.md shows what the results hold: every table on the page is rebuilt here from the
result files under docs/results/ (summaries and per-episode CSVs) and must match it line for line."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
PAGE = ROOT / "docs" / "readings.md"
RESULTS = ROOT / "docs" / "results"
READINGS = RESULTS / "readings"

#: The measured variants: (folder under docs/results/readings, what the page calls it).
VARIANTS = {
    "defaults": "defaults",
    "predict_only": "`belief.miss_update=predict_only`",
    "noise1": "`sensor.uav_report_noise_cells=1`",
    "noise2": "`sensor.uav_report_noise_cells=2`",
    "ugv_free_4mps": "`ugv.motion=free` (UGV at 4 m/s)",
    "stale_plan": "plans searched a step early (the paper's timing)",
    "sigma_m2": "`sensor.sigma2_cells=0.8` (Σ = 20 m²)",
    "no_reverse": "`belief.turn_split=no_reverse`",
    "two_moves": "`belief.moves_per_step=2`",
    "no_floor": "`belief.floor=0`, `belief.prior_uniform_share=0`",
}
#: The experiments each variant ran: (folder, scenario, sweep value, the page's label).
EXPERIMENTS = (
    ("fig9-fig12", "fig9", None, "fig9"),
    ("fig9-fig12", "fig12", None, "fig12"),
    ("fig13-40m", "fig13", 40.0, "fig13, 40 m"),
)


def page_table(after: str) -> str:
    """The markdown table (its consecutive ``|`` lines) that first follows ``after`` on the page."""
    text = PAGE.read_text()
    lines = text[text.index(after) :].splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith("|"))
    end = next((i for i in range(start, len(lines)) if not lines[i].startswith("|")), len(lines))
    return "\n".join(lines[start:end]) + "\n"


def _interval(stats: dict, digits: int) -> str:
    return f"{stats['mean']:.{digits}f} ({stats['ci95_low']:.{digits}f}-{stats['ci95_high']:.{digits}f})"


def _group(variant: str, folder: str, scenario: str, sweep: float | None) -> dict | None:
    path = READINGS / variant / folder / "summary.json"
    if not path.exists():
        return None
    for group in json.loads(path.read_text())["groups"]:
        if group["scenario"] == scenario and group["sweep_value"] == sweep:
            return group
    return None


def variants_table(variants: list[str]) -> str:
    """Each variant on each experiment it ran (auction, 100 episodes, seeds 0-99), intervals 95 %."""
    rows = [
        "| experiment | variant | detected | T_s det (s) | T_s rmst (s) | ρ % | ρ after detection % | mean joint P_D |",
        "| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for folder, scenario, sweep, label in EXPERIMENTS:
        for variant in variants:
            group = _group(variant, folder, scenario, sweep)
            if group is None:
                continue
            rows.append(
                f"| {label} | {VARIANTS[variant]} | {100 * group['detected_fraction']:.0f} % "
                f"| {_interval(group['first_detection_s'], 0)} | {_interval(group['first_detection_restricted_s'], 0)} "
                f"| {_interval(group['rho_percent'], 1)} | {group['rho_after_detection_percent']['mean']:.1f} "
                f"| {group['mean_joint_pd']['mean']:.3f} |"
            )
    return "\n".join(rows) + "\n"


def _first_detections(path: Path) -> dict[tuple[str, float | None], list[float]]:
    """Each (scenario, sweep value)'s first-detection times of the auction planner, inf when censored."""
    found: dict[tuple[str, float | None], list[float]] = {}
    with path.open() as handle:
        for row in csv.DictReader(handle):
            if row["policy"] != "auction":
                continue
            sweep = float(row["sweep_value"]) if row["sweep_value"] else None
            time = float(row["first_detection_s"]) if row["first_detection_s"] else math.inf
            found.setdefault((row["scenario"], sweep), []).append(time)
    return found


def km_median(times: list[float]) -> float:
    """The Kaplan-Meier median of first-detection times censored only at the run's end: the
    earliest time by which half the runs have detected (inf if fewer than half ever do)."""
    ordered = sorted(times)
    return ordered[math.ceil(len(ordered) / 2) - 1]


def _ranks(values: list[float]) -> np.ndarray:
    order = np.argsort(values, kind="stable")
    ranks = np.empty(len(values))
    ranks[order] = np.arange(len(values), dtype=float)
    for value in set(values):
        tied = np.array(values) == value
        ranks[tied] = ranks[tied].mean()
    return ranks


def spearman(x: list[float], y: list[float]) -> float:
    """Spearman's rank correlation of two equal-length lists (ties share their mean rank)."""
    return float(np.corrcoef(_ranks(x), _ranks(y))[0, 1])


def sweep_table(figure: str, folder: Path | None = None) -> str:
    """Figs. 13/14 from ``folder``/episodes.csv (default docs/results/<figure>): every T_s measure
    beside ρ, per sweep value, and each measure's Spearman correlation with the swept value."""
    path = (folder or RESULTS / figure) / "episodes.csv"
    times = _first_detections(path)
    with path.open() as handle:
        rho: dict[float, list[float]] = {}
        for row in csv.DictReader(handle):
            if row["policy"] == "auction":
                rho.setdefault(float(row["sweep_value"]), []).append(float(row["rho_percent"]))
    values = sorted(rho)
    duration = 300.0
    columns: dict[str, list[float]] = {
        "detected": [],
        "det": [],
        "rmst": [],
        "km": [],
        "median_det": [],
        "rho": [],
    }
    for value in values:
        run = times[(figure, value)]
        detected = [t for t in run if math.isfinite(t)]
        columns["detected"].append(100.0 * len(detected) / len(run))
        columns["det"].append(float(np.mean(detected)))
        columns["rmst"].append(float(np.mean([min(t, duration) for t in run])))
        columns["km"].append(km_median(run))
        columns["median_det"].append(float(np.median(detected)))
        columns["rho"].append(float(np.mean(rho[value])))
    name = "height (m)" if figure == "fig13" else "buildings"
    rows = [
        f"| {name} | detected | T_s det, mean (s) | T_s rmst (s) | T_s KM median (s) | T_s median of detected (s) | ρ % |",
        "| ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for k, value in enumerate(values):
        label = f"{value:g}" if figure == "fig13" else f"{round(36 * value)}"
        rows.append(
            f"| {label} | {columns['detected'][k]:.0f} % | {columns['det'][k]:.0f} | {columns['rmst'][k]:.0f} "
            f"| {columns['km'][k]:.0f} | {columns['median_det'][k]:.0f} | {columns['rho'][k]:.1f} |"
        )
    rank = {key: spearman(values, column) for key, column in columns.items()}
    rows.append(
        f"| Spearman with {name.split(' ')[0]} | {rank['detected']:+.2f} | {rank['det']:+.2f} | {rank['rmst']:+.2f} "
        f"| {rank['km']:+.2f} | {rank['median_det']:+.2f} | {rank['rho']:+.2f} |"
    )
    return "\n".join(rows) + "\n"


def visibility_table() -> str:
    """docs/results/readings/visibility.json: per camera and height changed, the (sensor cell, target
    cell) pairs whose visibility changes, out of those with P_D > 0 under our value, per building height."""
    found = json.loads((READINGS / "visibility.json").read_text())
    heights = sorted({row["building_height_m"] for row in found})
    rows = [
        "| camera | field: ours → other | " + " | ".join(f"buildings {h:g} m" for h in heights) + " |",
        "| --- | --- | " + " | ".join("---:" for _ in heights) + " |",
    ]
    keys = list(dict.fromkeys((row["camera"], row["field"], row["ours"], row["value"]) for row in found))
    for camera, field, ours, value in keys:
        cells = []
        for height in heights:
            row = next(
                r
                for r in found
                if (r["camera"], r["field"], r["value"], r["building_height_m"])
                == (camera, field, value, height)
            )
            cells.append(f"{row['pairs_differing']:,} of {row['pairs_seen_ours']:,}")
        rows.append(f"| {camera.upper()} | `{field}`: {ours:g} → {value:g} m | " + " | ".join(cells) + " |")
    return "\n".join(rows) + "\n"


def single_runs_table() -> str:
    """The single runs' first detections against the paper's: over 100 seeds of their fixed starts
    (fig6, fig10) and over the random starts of fig9 and fig12."""
    rows = [
        "| setup | the paper | runs | detected | first quartile (s) | KM median (s) | third quartile (s) | at or before the paper's time |",
        "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    sources = (
        (
            "fig6, our fixed starts, seeds 0-99",
            40.0,
            READINGS / "fixed_starts" / "fig6" / "episodes.csv",
            "fig6",
        ),
        (
            "fig9 (fig6 with random starts), 1000 s",
            40.0,
            READINGS / "defaults" / "fig9-fig12" / "episodes.csv",
            "fig9",
        ),
        (
            "fig10, our fixed starts, seeds 0-99",
            80.0,
            READINGS / "fixed_starts" / "fig10" / "episodes.csv",
            "fig10",
        ),
        (
            "fig12 (fig10 with random starts), 1000 s",
            80.0,
            READINGS / "defaults" / "fig9-fig12" / "episodes.csv",
            "fig12",
        ),
    )
    for label, paper, path, scenario in sources:
        run = _first_detections(path)[(scenario, None)]
        ordered = sorted(run)
        quartile = [ordered[math.ceil(q * len(ordered)) - 1] for q in (0.25, 0.75)]
        share = 100.0 * sum(t <= paper for t in run) / len(run)
        detected = sum(math.isfinite(t) for t in run)
        rows.append(
            f"| {label} | {paper:g} | {len(run)} | {detected} | {quartile[0]:g} | {km_median(run):g} "
            f"| {quartile[1]:g} | {share:.0f} % |"
        )
    return "\n".join(rows) + "\n"


def trees_table() -> str:
    """docs/results/figures/fig4-5/*/tree.json: each vehicle's tree at the two drawn decisions."""
    rows = [
        "| decision | vehicle | auction round | legal leaves | chosen path | its J | J added to the fixed paths, lowest-highest leaf |",
        "| --- | --- | ---: | ---: | --- | ---: | ---: |",
    ]
    for folder in ("t0", "t12"):
        data = json.loads((RESULTS / "figures" / "fig4-5" / folder / "tree.json").read_text())
        for vehicle in data["vehicles"]:
            gains = [leaf["gain"] for leaf in vehicle["leaves"]]
            rows.append(
                f"| {data['scenario']} seed {data['seed']}, t = {data['time_s']:g} s | {vehicle['agent']} "
                f"| {vehicle['auction_round'] + 1} | {vehicle['legal_leaves']} | {', '.join(vehicle['chosen'])} "
                f"| {vehicle['bid']:.3f} | {min(gains):.3g}-{max(gains):.3g} |"
            )
    return "\n".join(rows) + "\n"


TABLES = {
    "<!-- table: miss update -->": lambda: variants_table(["defaults", "predict_only"]),
    "<!-- table: report noise -->": lambda: variants_table(["defaults", "noise1", "noise2"]),
    "<!-- table: other readings -->": lambda: variants_table(
        ["defaults", "ugv_free_4mps", "stale_plan", "sigma_m2", "no_reverse", "two_moves", "no_floor"]
    ),
    "<!-- table: visibility -->": visibility_table,
    "<!-- table: fig13 -->": lambda: sweep_table("fig13"),
    "<!-- table: fig14 -->": lambda: sweep_table("fig14"),
    "<!-- table: fig13 predict_only -->": lambda: sweep_table("fig13", READINGS / "predict_only" / "fig13"),
    "<!-- table: single runs -->": single_runs_table,
    "<!-- table: trees -->": trees_table,
}


@pytest.mark.parametrize("marker", sorted(TABLES))
def test_every_table_on_the_page_is_the_one_the_results_give(marker: str) -> None:
    assert page_table(marker) == TABLES[marker]()


def test_the_kaplan_meier_median_and_spearman_by_hand() -> None:
    # Ten runs, four censored: half have detected by the fifth time, 9 s; with six censored, never.
    inf = math.inf
    assert km_median([1, 2, 3, 5, 9, 12, inf, inf, inf, inf]) == 9
    assert km_median([1, 2, 3, 5, inf, inf, inf, inf, inf, inf]) == inf
    assert km_median([4, 1, 7]) == 4
    assert spearman([0, 20, 40], [5, 9, 30]) == pytest.approx(1.0)
    assert spearman([0, 20, 40], [3, 2, 1]) == pytest.approx(-1.0)
    # Ranks 1, 2, 3 against 1, 3, 2: 1 - 6 · 2 / (3 · 8) = 0.5.
    assert spearman([1, 2, 3], [10, 30, 20]) == pytest.approx(0.5)
