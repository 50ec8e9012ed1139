"""The figures of ``python -m benchmarks`` as Markdown tables (aligned, so that they read as
plain text too), built from the JSON the workers write (:mod:`benchmarks.worker`)."""

from __future__ import annotations

import math
import statistics
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from benchmarks.rates import DSSE_LABEL, VMAS_SCENARIO

#: The issue's memory limit for B = 1,024 fig9 worlds.
MEMORY_LIMIT_MIB = 2048.0
#: The auction's decision-time goal (ms).
DECISION_GOAL_MS = 2.0
#: A filter or maps figure reaches its goal within this factor of its floor.
FLOOR_FACTOR = 2.0


def table(headers: Sequence[str], rows: Sequence[Sequence[str]], right: Sequence[bool] | None = None) -> str:
    """A Markdown table with padded columns; ``right[k]`` right-aligns column k."""
    right = list(right) if right is not None else [k > 0 for k in range(len(headers))]
    widths = [max(len(str(cell)) for cell in column) for column in zip(headers, *rows, strict=True)]
    widths = [max(width, 3) for width in widths]

    def line(cells: Sequence[str]) -> str:
        padded = [
            str(cell).rjust(width) if align else str(cell).ljust(width)
            for cell, width, align in zip(cells, widths, right, strict=True)
        ]
        return "| " + " | ".join(padded) + " |"

    rule = [
        "-" * (width - 1) + ":" if align else "-" * width for width, align in zip(widths, right, strict=True)
    ]
    return "\n".join([line(headers), "| " + " | ".join(rule) + " |", *(line(row) for row in rows)])


def count(value: float | None, digits: int = 0) -> str:
    """``value`` with thousands separators, "–" for None or nan."""
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "–"
    return f"{value:,.{digits}f}"


def _median(values: Sequence[float]) -> float:
    return statistics.median(values) if values else math.nan


@dataclass(frozen=True)
class Ratio:
    """A figure of the issue: the paired ratio of two cases' env-steps/s and its goal.

    ``numerator`` and ``denominator`` are case labels, ``{p}`` standing for the precision."""

    label: str
    numerator: str
    denominator: str
    goal: float
    note: str = ""


def ratios(vmas_worlds: int) -> tuple[Ratio, ...]:
    """The ratios the issue asks for, for a VMAS peer of ``vmas_worlds`` worlds."""
    vmas = f"VMAS {VMAS_SCENARIO}, {vmas_worlds} CPU worlds"
    return (
        Ratio(
            "vector_env B=64 / parallel_env() fig9", "vector_env fig9 B=64 {p}", "parallel_env fig9 {p}", 6.0
        ),
        Ratio(
            "vector_env B=64 / parallel_env() default",
            "vector_env fig9 B=64 {p}",
            "parallel_env default (fig6) {p}",
            6.0,
        ),
        Ratio("vector_env B=64 / DSSE", "vector_env fig9 B=64 {p}", DSSE_LABEL, 2.5),
        Ratio(
            "vector_env B=1024 / B=64 (flat scaling)",
            "vector_env fig9 B=1024 {p}",
            "vector_env fig9 B=64 {p}",
            0.9,
        ),
        Ratio(f"vector_env B=1024 / {vmas}", "vector_env fig9 B=1024 {p}", vmas, 0.5, "moonshot 1x"),
        Ratio("parallel_env() default / DSSE", "parallel_env default (fig6) {p}", DSSE_LABEL, 1.0),
    )


def _results(run: Mapping[str, Any]) -> dict[str, Mapping[str, Any]]:
    return {result["label"]: result for result in run["results"]}


def paired(run: Mapping[str, Any], numerator: str, denominator: str) -> float:
    """Median over the rounds both cases ran of their rates' ratio (nan when either is missing)."""
    results = _results(run)
    a, b = results.get(numerator), results.get(denominator)
    if not a or not b or not a["rates"] or not b["rates"]:
        return math.nan
    return _median([x / y for x, y in zip(a["rates"], b["rates"], strict=False)])


def rates_tables(runs: Sequence[Mapping[str, Any]]) -> str:
    """Env-steps/s of every case per thread count (ours, then the peers), and what was not measured."""
    threads = [run["threads"] for run in runs]
    labels: list[str] = []
    for run in runs:
        labels += [result["label"] for result in run["results"] if result["label"] not in labels]
    out = []
    for group, title in (("ours", "tracking-env"), ("peer", "peers, same processes")):
        headers = (
            [title]
            + [f"{t} thread{'s' * (t > 1)}" for t in threads]
            + ["episodes ended", "env-steps per run"]
        )
        rows = []
        for label in labels:
            cells = [_results(run).get(label) for run in runs]
            if not any(cell and cell["group"] == group for cell in cells):
                continue
            measured = [cell for cell in cells if cell and cell["rates"]]
            if not measured:
                continue
            rows.append(
                [label]
                + [count(_median(cell["rates"])) if cell and cell["rates"] else "–" for cell in cells]
                + [
                    " / ".join(str(cell["ended"]) if cell else "–" for cell in cells),
                    " / ".join(count(cell["env_steps"]) if cell else "–" for cell in cells),
                ]
            )
        if rows:
            out.append(table(headers, rows))
    missing = []
    for run in runs:
        for result in run["results"]:
            if result["error"]:
                missing.append(
                    f"- not measured with {run['threads']} thread(s): {result['label']}: {result['error']}"
                )
    return "\n\n".join(out + (["\n".join(missing)] if missing else []))


def goals_table(runs: Sequence[Mapping[str, Any]], precisions: Sequence[str], vmas_worlds: int) -> str:
    """Each ratio per precision and thread count, against its goal (✓ where reached)."""
    columns = [(p, run) for p in precisions for run in runs]
    headers = ["figure", "goal"] + [f"{p}, {run['threads']} thr" for p, run in columns]
    rows = []
    for ratio in ratios(vmas_worlds):
        goal = f">= {ratio.goal:g}x" + (f" ({ratio.note})" if ratio.note else "")
        cells = []
        for precision, run in columns:
            value = paired(run, ratio.numerator.format(p=precision), ratio.denominator.format(p=precision))
            cells.append(
                "–" if math.isnan(value) else f"{value:.2f}x" + (" ✓" if value >= ratio.goal else "")
            )
        rows.append([ratio.label, goal, *cells])
    return table(headers, rows, [False, False] + [True] * len(columns))


def planner_table(runs: Sequence[Mapping[str, Any]], decisions: int) -> str:
    """The auction's decision times in a rollout, per thread count."""
    rows = []
    for run in runs:
        planner = run.get("planner") or {}
        times = planner.get("times_ms")
        if not times:
            rows.append(
                [str(run["threads"]), "–", f"not measured: {planner.get('error', 'no decisions')}", "–"]
            )
            continue
        ordered = sorted(times)
        p90 = ordered[min(len(ordered) - 1, int(0.9 * len(ordered)))]
        median = _median(times)
        rows.append(
            [
                str(run["threads"]),
                str(len(times)),
                f"{median:.2f}" + (" ✓" if median <= DECISION_GOAL_MS else ""),
                f"{p90:.2f}",
            ]
        )
    headers = [
        "threads",
        "decisions",
        f"median ms (goal <= {DECISION_GOAL_MS:g})",
        "90th percentile ms",
        "note",
    ]
    return (
        f"Auction planner, 1 UAV + 1 UGV, horizon 3, fig9: every decision of real episodes "
        f"(about {decisions} per thread count)\n\n" + table(headers, rows)
    )


def machine_table(machine: Mapping[str, Any]) -> str:
    """The machine's levels and bandwidths."""
    rows = []
    for level in machine["levels"]:
        capacity = level["capacity"]
        size = "–" if math.isinf(capacity) else f"{capacity / 1024:,.0f} KiB"
        rows.append(
            [
                level["name"],
                size + (" shared" if level["shared"] and not math.isinf(capacity) else ""),
                f"{level['probe_bytes'] / 1024:,.0f} KiB",
                f"{level['copy_gbs']:.1f}",
                f"{level['read_gbs']:.1f}",
                f"{level['exact_sum_gbs']:.1f}",
            ]
        )
    load = " → ".join(" ".join(f"{x:.1f}" for x in machine[key]) for key in ("load_before", "load_after"))
    headers = [
        "level",
        "size (per core unless shared)",
        "working set",
        "copy GB/s",
        "read GB/s",
        "exact-order sum GB/s",
    ]
    return f"{machine['cpu']} ({machine['vector_units']}); load average {load}\n\n" + table(headers, rows)


def breakdown_table(rows: Sequence[Mapping[str, Any]]) -> str:
    """One breakdown: µs per world-step of each kernel, its floor and where its data live."""
    lines = []
    for row in rows:
        us, floor = row["us"], row["floor_us"]
        factor = "–"
        if us is not None and floor:
            factor = f"{us / floor:.1f}x"
        lines.append(
            [
                row["label"],
                count(us, 1) if us is not None else f"not measured: {row['error']}",
                count(floor, 1),
                factor,
                count(row["in_cache_us"], 1),
                row["levels"] or "–",
                row["via"],
            ]
        )
    headers = [
        "part of the step",
        "µs per world-step",
        "floor µs",
        "x floor",
        "one world in cache µs",
        "data in",
        "timed",
    ]
    return table(headers, lines, [False, True, True, True, True, False, False])


def kernels_goal(breakdowns: Mapping[str, Sequence[Mapping[str, Any]]], labels: Sequence[str]) -> str:
    """The filter's and the maps' distance to their floors, per B and precision."""
    headers = ["B, precision", *(f"{label}: x floor" for label in labels)]
    rows = []
    for key, rows_of in breakdowns.items():
        by_label = {row["label"]: row for row in rows_of}
        cells = []
        for label in labels:
            row = by_label.get(label)
            if not row or row["us"] is None or not row["floor_us"]:
                cells.append("–")
                continue
            factor = row["us"] / row["floor_us"]
            cells.append(f"{factor:.1f}x" + (" ✓" if factor <= FLOOR_FACTOR else ""))
        rows.append([key, *cells])
    return f"Goal: within {FLOOR_FACTOR:g}x of the floor\n\n" + table(headers, rows)


def memory_table(measurements: Sequence[Mapping[str, Any]]) -> str:
    """Peak resident memory of each process, against the limit."""
    rows = []
    for m in measurements:
        if "error" in m:
            rows.append([m.get("label", "?"), "–", "–", m["error"]])
            continue
        peak = m["peak_mib"]
        rows.append(
            [
                f"{m['num_envs']:,} fig9 worlds, {m['precision']} belief, after {m['steps']} steps",
                count(peak),
                count(m["before_mib"]),
                f"{peak / MEMORY_LIMIT_MIB:.0%}" + (" ✓" if peak <= MEMORY_LIMIT_MIB else ""),
            ]
        )
    headers = [
        "process",
        "peak RSS MiB",
        "of which before the env (imports)",
        f"of the {MEMORY_LIMIT_MIB:,.0f} MiB limit",
    ]
    return table(headers, rows)
