"""The generated tables of the README and the docs: the results, from the files under
docs/results/, and the configuration reference and scenarios, from ``tracking_env.config``.

Each table stands in its page between two comments, ``<!-- generated: NAME -->`` and
``<!-- /generated -->``; this script rewrites what stands between them, so that no figure of a
results page and no default of the reference is typed by hand. Results come from the
evaluation's files (``summary.json``, ``episodes.csv``, the figures' JSON); the words of a trend
("rises", "flat within its intervals") are decided here too, from the same numbers (see
:func:`trend`).

    python docs/scripts/tables.py           # rewrite the tables in README.md and docs/*.md
    python docs/scripts/tables.py --check   # exit 1, naming each table that is out of date

The test suite runs the check (``tests/docs/test_tables.py``): a new results file or a changed
default with the old tables fails it.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import re
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
RESULTS = ROOT / "docs" / "results"
PAGES = (ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md")))
REGION = re.compile(
    r"(<!-- generated: (?P<name>[\w:+.-]+) -->\n)(?P<body>.*?)(<!-- /generated -->)", re.DOTALL
)
BUILDINGS = 36  # fig14's density is the fraction of the paper's 36 buildings present
TEAMS = ("1+1", "2+2", "4+4")
HELDOUT_SETS = {"cities": "`heldout:cities` (100 episodes)", "paper": "`heldout:paper` (105 episodes)"}
PLANNERS = ("auction", "independent", "greedy", "random")


# ----------------------------------------------------------------------------- reading the results


def summary(folder: str) -> list[dict[str, Any]]:
    """The groups of ``docs/results/FOLDER/summary.json``."""
    return json.loads((RESULTS / folder / "summary.json").read_text(encoding="utf-8"))["groups"]


def group(folder: str, policy: str | None = None, sweep_value: float | None = None) -> dict[str, Any]:
    """The one group of a summary with this policy (any, when None) and sweep value."""
    found = [
        g
        for g in summary(folder)
        if (policy is None or g["policy"] == policy)
        and (sweep_value is None or math.isclose(g["sweep_value"], sweep_value))
    ]
    if len(found) != 1:
        raise ValueError(
            f"docs/results/{folder}: {len(found)} groups of policy {policy}, value {sweep_value}"
        )
    return found[0]


def episodes(folder: str, policy: str | None = None) -> list[dict[str, str]]:
    """The rows of ``docs/results/FOLDER/episodes.csv`` (of one policy when given), in file order."""
    with (RESULTS / folder / "episodes.csv").open(encoding="utf-8", newline="") as handle:
        return [row for row in csv.DictReader(handle) if policy is None or row["policy"] == policy]


def first_detections(rows: Sequence[dict[str, str]]) -> list[float]:
    """Each run's first detection time (s), ``inf`` for a run that never detects the target."""
    return [float(r["first_detection_s"]) if r["first_detection_s"] else math.inf for r in rows]


def median_all_runs(rows: Sequence[dict[str, str]]) -> float:
    """The median first detection over every run, a censored run counted as never (``inf``): the
    earliest time by which half the runs have detected (the Kaplan-Meier median when runs are
    censored only at their end), so always a time some run recorded, never the mean of two."""
    return float(np.quantile(first_detections(rows), 0.5, method="inverted_cdf"))


def sweep_values(folder: str) -> list[float]:
    return sorted({g["sweep_value"] for g in summary(folder)})


def sweep_rows(folder: str, value: float) -> list[dict[str, str]]:
    return [r for r in episodes(folder) if math.isclose(float(r["sweep_value"]), value)]


# ----------------------------------------------------------------------------- formatting


def number(value: float, digits: int = 0) -> str:
    """A number as the tables print it (``inf`` as "never")."""
    if math.isinf(value):
        return "never"
    return f"{value:,.{digits}f}"


def with_ci(stat: dict[str, float], digits: int = 0, scale: float = 1.0, offset: float = 0.0) -> str:
    """``mean (low-high)`` of a summary statistic, as ``offset + scale * x``."""
    mean, low, high = (offset + scale * stat[k] for k in ("mean", "ci95_low", "ci95_high"))
    low, high = sorted((low, high))
    return f"{number(mean, digits)} ({number(low, digits)}-{number(high, digits)})"


def signed_ci(mean: float, low: float, high: float, digits: int = 1) -> str:
    """A paired difference: ``+2.3 (-1.0 to +5.7)``."""
    return f"{mean:+.{digits}f} ({low:+.{digits}f} to {high:+.{digits}f})"


def table(header: Sequence[str], align: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    """A Markdown table; ``align`` holds "l" or "r" per column."""
    lines = [
        "| " + " | ".join(header) + " |",
        "| " + " | ".join("---:" if a == "r" else "---" for a in align) + " |",
    ]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return "\n".join(lines) + "\n"


def observed(stat_rho: dict[str, float]) -> str:
    """Observed % (100 - ρ) with its interval."""
    return with_ci(stat_rho, 1, scale=-1.0, offset=100.0)


def early_late(g: dict[str, Any]) -> tuple[float, float]:
    """The observed % of the first five 20 s windows and of the last ten, each averaged."""
    windows = g["observed_percent_per_window"]["mean"]
    return float(np.mean(windows[:5])), float(np.mean(windows[-10:]))


# ----------------------------------------------------------------------------- trends


def spearman(values: Sequence[float]) -> float:
    """Spearman's rank correlation of ``values`` with their order (ties share their mean rank;
    ``inf`` ranks last)."""
    data = np.asarray(values, dtype=float)
    ranks = np.empty(len(data))
    order = np.argsort(data, kind="stable")
    ranks[order] = np.arange(len(data), dtype=float)
    for value in np.unique(data):
        tied = data == value
        ranks[tied] = ranks[tied].mean()
    position = np.arange(len(data), dtype=float)
    return float(np.corrcoef(ranks, position)[0, 1])


def trend(
    means: Sequence[float], lows: Sequence[float] | None = None, highs: Sequence[float] | None = None
) -> str:
    """How a measure moves along a sweep, in words decided from the numbers:

    - "flat within its intervals": with intervals given, every value lies inside every other
      value's 95 % interval;
    - "rises" / "falls": the values' rank correlation with the sweep is at least 0.7 (at most
      -0.7) and the last differs from the first in that direction;
    - "varies without a trend" otherwise.
    """
    if (
        lows is not None
        and highs is not None
        and all(lo <= m <= hi for m in means for lo, hi in zip(lows, highs, strict=True))
    ):
        return "flat within its intervals"
    rho = spearman(means)
    if rho >= 0.7 and means[-1] > means[0]:
        return "rises"
    if rho <= -0.7 and means[-1] < means[0]:
        return "falls"
    return "varies without a trend"


def sweep_facts(folder: str) -> dict[str, Any]:
    """The sweep's measures in order of the swept value: ρ, the detected-runs mean, the
    restricted mean and the median over all runs."""
    values = sweep_values(folder)
    groups = [group(folder, sweep_value=v) for v in values]
    det = [g["first_detection_s"] for g in groups]
    return {
        "values": values,
        "rho": [g["rho_percent"]["mean"] for g in groups],
        "det": [d["mean"] for d in det],
        "det_low": [d["ci95_low"] for d in det],
        "det_high": [d["ci95_high"] for d in det],
        "rmst": [g["first_detection_restricted_s"]["mean"] for g in groups],
        "median_all": [median_all_runs(sweep_rows(folder, v)) for v in values],
        "detected": [100 * g["detected_fraction"] for g in groups],
    }


def sweep_label(folder: str, value: float) -> str:
    return f"{value:g} m" if folder == "fig13" else f"{round(value * BUILDINGS)} buildings"


# ----------------------------------------------------------------------------- the tables


def experiments(links: str) -> str:
    """The paper's experiments, the paper's statement beside ours (auction planner). ``links`` is
    the path prefix of docs/results/ from the page ("" for no links)."""

    def link(text: str, path: str) -> str:
        return f" ([{text}]({links}{path}))" if links else ""

    fig6 = episodes("fig6", "auction")[0]
    starts = json.loads((RESULTS / "figures" / "fig6-starts" / "first_detection.json").read_text())
    fig10 = episodes("fig10", "auction")[0]

    def observed_over_time(folder: str) -> str:
        early, late = early_late(group(folder, "auction"))
        return f"{number(early)} % in the first 100 s, {number(late)} % in the last 200 s" + link(
            "plot", f"{folder}/observed.png"
        )

    rows = [
        [
            "Figs. 6-8, 1 run x 300 s",
            "first detection at about 40 s",
            f"{number(float(fig6['first_detection_s']))} s (seed {fig6['seed']}); over {starts['episodes']} random"
            f" starts of the same setup: median {number(starts['median_s'])} s, {starts['censored']} never detect"
            + link("plot", "figures/fig6-starts/first_detection.png"),
        ],
        ["Fig. 9, 100 x 1000 s", "observed % per 20 s rises with time", observed_over_time("fig9")],
        [
            "Figs. 10-11, 1 run x 500 s",
            "first detection at about 80 s",
            f"{number(float(fig10['first_detection_s']))} s (seed {fig10['seed']})"
            + link("snapshots", "figures/fig10/snapshots.png"),
        ],
        ["Fig. 12, 100 x 1000 s", "observed % per 20 s (no trend stated)", observed_over_time("fig12")],
    ]
    for folder, paper, what in (
        ("fig13", "Fig. 13, 100 x 300 s per height", "height"),
        ("fig14", "Fig. 14, 100 x 300 s per density", "density"),
    ):
        f = sweep_facts(folder)
        first, last = sweep_label(folder, f["values"][0]), sweep_label(folder, f["values"][-1])
        span = f"{first.split()[0]} to {last}"
        rows.append(
            [
                paper,
                f"T_s and ρ rise with {what}",
                f"{span}: ρ {trend(f['rho'])} ({number(f['rho'][0])} → {number(f['rho'][-1])} %); the median"
                f" T_s of all runs (censored as never) {trend(f['median_all'])}"
                f" ({number(f['median_all'][0])} → {number(f['median_all'][-1])} s); the mean T_s of detected"
                f" runs is {trend(f['det'], f['det_low'], f['det_high'])}"
                f" ({number(min(f['det']))}-{number(max(f['det']))} s)" + link("plot", folder + "/sweep.png"),
            ]
        )
    return table(["experiment", "the paper", "ours (auction planner)"], "lll", rows)


def sweep_trends() -> str:
    """One sentence per measure of Figs. 13 and 14: how it moves with height and with density,
    in the words of :func:`trend`."""

    def both(key: str, *bounds: str) -> str:
        words = []
        for folder, what in (("fig13", "height"), ("fig14", "density")):
            f = sweep_facts(folder)
            words.append((trend(f[key], *(f[b] for b in bounds)), what))
        if words[0][0] == words[1][0]:
            return f"{words[0][0]} with {words[0][1]} and with {words[1][1]}"
        return f"{words[0][0]} with {words[0][1]} and {words[1][0]} with {words[1][1]}"

    return (
        f"In these runs ρ {both('rho')}. The mean T_s of the detected runs is"
        f" {both('det', 'det_low', 'det_high')}. The median T_s of all runs, a run without a detection"
        f" counted as never, {both('median_all')}. The restricted mean T_s {both('rmst')}.\n"
    )


def sweep(folder: str) -> str:
    """One sweep (fig13 or fig14) value by value: every T_s measure and ρ, with 95 % intervals."""
    rows = []
    for value in sweep_values(folder):
        g = group(folder, sweep_value=value)
        rows.append(
            [
                sweep_label(folder, value),
                f"{number(100 * g['detected_fraction'])} %",
                with_ci(g["first_detection_s"]),
                with_ci(g["first_detection_restricted_s"]),
                number(median_all_runs(sweep_rows(folder, value))),
                number(g["first_detection_s"]["median"]),
                with_ci(g["rho_percent"], 1),
            ]
        )
    header = [
        "height" if folder == "fig13" else "buildings",
        "detected",
        "T_s, mean of detected runs (s)",
        "T_s, restricted mean (s)",
        "T_s, median of all runs (s)",
        "T_s, median of detected runs (s)",
        "ρ (%)",
    ]
    return table(header, "rrrrrrr", rows)


def policies() -> str:
    """Every planner on fig9 and fig12 (100 episodes of 1000 s each)."""
    rows = []
    for folder in ("fig9", "fig12"):
        for policy in PLANNERS:
            g = group(folder, policy)
            early, late = early_late(g)
            rows.append(
                [
                    folder,
                    policy,
                    f"{number(100 * g['detected_fraction'])} %",
                    with_ci(g["first_detection_s"]),
                    with_ci(g["first_detection_restricted_s"]),
                    number(g["first_detection_s"]["median"]),
                    with_ci(g["rho_percent"], 1),
                    number(g["rho_after_detection_percent"]["mean"], 1),
                    f"{number(early)} → {number(late)}",
                    number(g["mean_joint_pd"]["mean"], 3),
                ]
            )
    header = [
        "scenario",
        "policy",
        "detected",
        "T_s det (s)",
        "T_s rmst (s)",
        "T_s median (s)",
        "ρ %",
        "ρ after detection %",
        "observed % early → late",
        "mean joint P_D",
    ]
    return table(header, "llrrrrrrrr", rows)


def _heldout_groups(folder: str) -> list[tuple[str, dict[str, Any]]]:
    """(label, summary group) of the shipped model, its clone and the planners on a held-out set."""
    planners = "fig12" if folder == "heldout/fig12" else f"{folder}/planners"
    found = [("learned (shipped)", group(f"{folder}/learned")), ("its clone", group(f"{folder}/clone"))]
    return found + [(p, group(planners, p)) for p in PLANNERS]


def heldout(folder: str) -> str:
    """The shipped model, its clone and the planners on one held-out set (``heldout/SET-TEAM``)
    or fig12 (``heldout/fig12``)."""
    rows = [
        [
            label,
            observed(g["rho_percent"]),
            with_ci(g["first_detection_restricted_s"], 1),
            f"{number(100 * g['detected_fraction'])} %",
            number(g["mean_joint_pd"]["mean"], 3),
        ]
        for label, g in _heldout_groups(folder)
    ]
    header = ["policy", "observed % (95 % CI)", "T_s, censored (s)", "detected", "mean joint P_D"]
    return table(header, "lrrrr", rows)


def _observed_by_episode(folder: str, policy: str | None = None) -> list[tuple[str, float]]:
    return [(r["seed"], 100.0 - float(r["rho_percent"])) for r in episodes(folder, policy)]


def paired(folder: str, other: str) -> tuple[float, float, float]:
    """The shipped model's observed % minus another's, paired by episode (the same seeds and
    members, in file order): the mean and its 95 % bootstrap interval."""
    from baselines.metrics import confidence_interval

    planners = "fig12" if folder == "heldout/fig12" else f"{folder}/planners"
    mine = _observed_by_episode(f"{folder}/learned")
    theirs = (
        _observed_by_episode(f"{folder}/clone") if other == "clone" else _observed_by_episode(planners, other)
    )
    if [s for s, _ in mine] != [s for s, _ in theirs]:
        raise ValueError(f"docs/results/{folder}: the episodes of the model and of {other} do not pair")
    differences = [a - b for (_, a), (_, b) in zip(mine, theirs, strict=True)]
    low, high = confidence_interval(differences)
    return float(np.mean(differences)), low, high


def paired_table() -> str:
    """Observed % of the shipped model minus the auction's, the greedy planner's and its clone's,
    paired by episode, on every held-out set."""
    rows = []
    sets = [
        (f"heldout/{s}-{t}", f"{HELDOUT_SETS[s]}, {t.replace('+', ' + ')}")
        for t in TEAMS
        for s in HELDOUT_SETS
    ]
    for folder, label in [*sets[:2], ("heldout/fig12", "fig12 (100 episodes), 1 + 1"), *sets[2:]]:
        rows.append([label, *(signed_ci(*paired(folder, other)) for other in ("auction", "greedy", "clone"))])
    header = ["set, team", "against the auction", "against greedy", "against its clone"]
    return table(header, "lrrr", rows)


def _paired_sets() -> list[tuple[str, str]]:
    """(folder, label) of every held-out comparison, in the paired table's order."""
    sets = [(f"heldout/{s}-{t}", f"{s} {t.replace('+', ' + ')}") for t in TEAMS for s in HELDOUT_SETS]
    return [*sets[:2], ("heldout/fig12", "fig12 1 + 1"), *sets[2:]]


def paired_summary() -> str:
    """Where the shipped model stands against each other policy, in words: on which sets its
    paired interval lies above 0 (ahead), below 0 (behind) or straddles it (within the noise)."""
    sentences = []
    for other, name in (("auction", "the auction"), ("greedy", "the greedy planner"), ("clone", "its clone")):
        verdicts: dict[str, list[str]] = {"ahead of": [], "behind": [], "within the noise of": []}
        for folder, label in _paired_sets():
            _, low, high = paired(folder, other)
            verdicts["ahead of" if low > 0 else "behind" if high < 0 else "within the noise of"].append(label)
        parts = [f"{verdict} {name} on {', '.join(sets)}" for verdict, sets in verdicts.items() if sets]
        sentences.append("The shipped model is " + "; ".join(parts) + ".")
    return " ".join(sentences) + "\n"


def cost(name: str) -> str:
    """The single run's mean horizon return J before and after the first detection (Fig. 8)."""
    data = json.loads((RESULTS / "figures" / name / "cost.json").read_text(encoding="utf-8"))
    rows = [
        [who.replace("_0", ""), number(j["before"], 2), number(j["after"], 2)]
        for who, j in data["mean_j"].items()
    ]
    return table(["J of", "before the first detection", "after"], "lrr", rows)


def starts() -> str:
    """The fig6 setup's first detection over random starts."""
    d = json.loads((RESULTS / "figures" / "fig6-starts" / "first_detection.json").read_text(encoding="utf-8"))
    row = [
        str(d["episodes"]),
        str(d["detected"]),
        f"{number(d['q1_s'])} / {number(d['median_s'])} / {number(d['q3_s'])}",
        number(d["mean_detected_s"]),
        number(d["mean_censored_at_duration_s"]),
    ]
    header = [
        "runs",
        "detected",
        "first detection quartiles (s)",
        "mean, detected runs (s)",
        "restricted mean (s)",
    ]
    return table(header, "rrrrr", [row])


def _bound(x: float) -> str:
    """A range bound: an integer with thousands separators up to 10^9, else 3 significant digits."""
    if float(x).is_integer() and abs(x) < 1e9:
        return f"{int(x):,}"
    return f"{x:.3g}"


def _allowed(f: Any) -> str:
    """A config field's allowed values, from its metadata (booleans: both)."""
    meta = f.metadata
    if "allowed" in meta:
        return meta["allowed"]
    if "range" in meta:
        lo, hi, lo_open = meta["range"]
        return f"{'(' if lo_open else '['}{_bound(lo)}, {_bound(hi)}]"
    if "choices" in meta:
        return ", ".join(f"`{c}`" for c in meta["choices"])
    if "points" in meta:
        width, lo, hi = meta["points"]
        return f"rows of {width} numbers in [{_bound(lo)}, {_bound(hi)}]"
    if f.type in ("bool", bool):
        return "`True`, `False`"
    raise ValueError(f"config field {f.name!r}: give it a range, choices or an allowed text")


def _default(value: Any) -> str:
    if isinstance(value, float):
        return f"`{value:g}`"
    return f"`{value!r}`"


def config_reference() -> str:
    """Every config field, sections within sections expanded: its dotted name, default, allowed
    values and meaning."""
    import dataclasses

    from tracking_env.config import Config

    rows = []

    def add(section: Any, prefix: str) -> None:
        for f in dataclasses.fields(section):
            if f.name.startswith("_"):
                continue
            value = getattr(section, f.name)
            if dataclasses.is_dataclass(value):
                add(value, f"{prefix}{f.name}.")
            else:
                rows.append([f"`{prefix}{f.name}`", _default(value), _allowed(f), f.metadata.get("doc", "")])

    add(Config(), "")
    return table(["field", "default", "allowed", "meaning"], "llll", rows)


def scenarios() -> str:
    """The paper's scenario presets: what each sets, its default episode count and sweep."""
    from tracking_env.config import SCENARIOS

    rows = []
    for s in SCENARIOS.values():
        sweep = ""
        if s.sweep_path:
            sweep = f"`{s.sweep_path}` over " + ", ".join(f"{v:.3g}" for v in s.sweep_values)
        rows.append([f"`{s.name}`", s.description, str(s.episodes), sweep])
    return table(["scenario", "what", "episodes", "sweep"], "llrl", rows)


PRECISION_FIGURES = ("fig9", "fig12", "fig13", "fig14")


def precision() -> str:
    """The auction's published results (float64 belief) beside the same runs with a float32 belief
    (``docs/results/precision/float32/``): T_s (restricted mean) and rho with their intervals, and
    whether each float32 mean lies inside the published interval."""
    rows = []
    for folder in PRECISION_FIGURES:
        for published in (g for g in summary(folder) if g["policy"] == "auction"):
            value = published["sweep_value"]
            single = group(f"precision/float32/{folder}", "auction", value)
            inside = all(
                published[m]["ci95_low"] <= single[m]["mean"] <= published[m]["ci95_high"]
                for m in ("first_detection_restricted_s", "rho_percent")
            )
            label = folder if value is None else f"{folder}, {sweep_label(folder, value)}"
            rows.append(
                [
                    label,
                    with_ci(published["first_detection_restricted_s"]),
                    with_ci(single["first_detection_restricted_s"]),
                    with_ci(published["rho_percent"], 1),
                    with_ci(single["rho_percent"], 1),
                    "yes" if inside else "no",
                ]
            )
    return table(
        [
            "figure (auction, 100 episodes)",
            "T_s restricted, s: float64 (published)",
            "float32",
            "ρ %: float64 (published)",
            "float32",
            "float32 inside both intervals",
        ],
        ["l", "r", "r", "r", "r", "l"],
        rows,
    )


def generators() -> dict[str, Callable[[], str]]:
    """Every table by the name its region carries."""
    found: dict[str, Callable[[], str]] = {
        "readme": lambda: experiments(""),
        "experiments": lambda: experiments("results/"),
        "sweep:fig13": lambda: sweep("fig13"),
        "sweep:fig14": lambda: sweep("fig14"),
        "trends:fig13-14": sweep_trends,
        "policies": policies,
        "paired": paired_table,
        "paired:summary": paired_summary,
        "cost:fig6": lambda: cost("fig6"),
        "cost:fig10": lambda: cost("fig10"),
        "starts:fig6": starts,
        "heldout:fig12": lambda: heldout("heldout/fig12"),
        "config": config_reference,
        "scenarios": scenarios,
        "precision": precision,
    }
    for s in HELDOUT_SETS:
        for t in TEAMS:
            found[f"heldout:{s}-{t}"] = lambda s=s, t=t: heldout(f"heldout/{s}-{t}")
    return found


# ----------------------------------------------------------------------------- the pages


def render(text: str, tables: dict[str, Callable[[], str]]) -> str:
    """``text`` with every generated region's body written anew; an unknown name raises."""

    def fill(match: re.Match[str]) -> str:
        name = match["name"]
        if name not in tables:
            raise KeyError(f"no generated table is named {name!r}; known: {sorted(tables)}")
        return match.group(1) + tables[name]() + match.group(4)

    return REGION.sub(fill, text)


def stale_pages(pages: Sequence[Path] = PAGES) -> list[str]:
    """``page: table`` for every region whose body is not what the results and the config give."""
    tables = generators()
    stale = []
    for page in pages:
        text = page.read_text(encoding="utf-8")
        for match in REGION.finditer(text):
            if render(match.group(0), tables) != match.group(0):
                stale.append(f"{page.relative_to(ROOT)}: {match['name']}")
    return stale


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--check", action="store_true", help="change nothing; exit 1 when a table is out of date"
    )
    args = parser.parse_args(argv)
    if args.check:
        stale = stale_pages()
        for entry in stale:
            print(f"out of date: {entry} (run python docs/scripts/tables.py)", file=sys.stderr)
        return 1 if stale else 0
    tables = generators()
    for page in PAGES:
        text = page.read_text(encoding="utf-8")
        new = render(text, tables)
        if new != text:
            page.write_text(new, encoding="utf-8")
            print(f"wrote {page.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
