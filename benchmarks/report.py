"""The figures of ``python -m benchmarks`` as Markdown tables (aligned, so that they read as
plain text too), built from the JSON the workers write (:mod:`benchmarks.worker`)."""

from __future__ import annotations

import math
import statistics
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from benchmarks.rates import DSSE_LABEL, parallel_label, vector_label, vmas_label

#: The memory goal for a process holding B = 1,024 fig9 worlds (MiB).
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
    """A goal: the paired ratio of two cases' env-steps/s and the least it should be;
    ``numerator`` and ``denominator`` give the cases' labels for a precision."""

    label: str
    numerator: Callable[[str], str]
    denominator: Callable[[str], str]
    goal: float
    note: str = ""


def ratios(vmas_worlds: int) -> tuple[Ratio, ...]:
    """The ratios that have goals, for a VMAS peer of ``vmas_worlds`` worlds."""

    def vector(num_envs: int) -> Callable[[str], str]:
        return lambda precision: vector_label(num_envs, precision)

    def single(scenario: str) -> Callable[[str], str]:
        return lambda precision: parallel_label(scenario, precision)

    def peer(label: str) -> Callable[[str], str]:
        return lambda _: label

    return (
        Ratio("vector_env B=64 / parallel_env() fig9", vector(64), single("fig9"), 6.0),
        Ratio("vector_env B=64 / parallel_env() default", vector(64), single("fig6"), 6.0),
        Ratio("vector_env B=64 / DSSE", vector(64), peer(DSSE_LABEL), 2.5),
        Ratio("vector_env B=1024 / B=64 (flat scaling)", vector(1024), vector(64), 0.9),
        Ratio(
            f"vector_env B=1024 / {vmas_label(vmas_worlds)}",
            vector(1024),
            peer(vmas_label(vmas_worlds)),
            0.5,
            "moonshot 1x",
        ),
        Ratio("parallel_env() default / DSSE", single("fig6"), peer(DSSE_LABEL), 1.0),
    )


def _results(run: Mapping[str, Any]) -> dict[str, Mapping[str, Any]]:
    return {result["label"]: result for result in run["results"]}


def paired(run: Mapping[str, Any], numerator: str, denominator: str, key: str = "rates") -> float:
    """Median over the rounds both cases ran of the ratio of their ``key`` figures ("rates":
    wall clock, "cpu_rates": per CPU second); nan when either is missing."""
    results = _results(run)
    a, b = results.get(numerator), results.get(denominator)
    if not a or not b or not a[key] or not b[key]:
        return math.nan
    return _median([x / y for x, y in zip(a[key], b[key], strict=False)])


def rates_tables(runs: Sequence[Mapping[str, Any]]) -> str:
    """Env-steps/s of every case per thread count, wall clock and per CPU second (ours, then the
    peers), and what was not measured."""
    labels: list[str] = []
    for run in runs:
        labels += [result["label"] for result in run["results"] if result["label"] not in labels]
    out = []
    for group, title in (("ours", "tracking-env"), ("peer", "peers, same processes")):
        headers = [title]
        for run in runs:
            t = run["threads"]
            headers += [f"{t} thread{'s' * (t > 1)}", f"{t} thr, per CPU s"]
        headers += ["episodes ended", "env-steps per run"]
        rows = []
        for label in labels:
            cells = [_results(run).get(label) for run in runs]
            if not any(cell and cell["group"] == group and cell["rates"] for cell in cells):
                continue
            row = [label]
            for cell in cells:
                measured = bool(cell and cell["rates"])
                row += [
                    count(_median(cell["rates"])) if measured else "–",  # type: ignore[index]
                    count(_median(cell["cpu_rates"])) if measured else "–",  # type: ignore[index]
                ]
            row += [
                " / ".join(str(cell["ended"]) if cell else "–" for cell in cells),
                " / ".join(count(cell["env_steps"]) if cell else "–" for cell in cells),
            ]
            rows.append(row)
        if rows:
            out.append(table(headers, rows))
    missing = [
        f"- not measured with {run['threads']} thread(s): {result['label']}: {result['error']}"
        for run in runs
        for result in run["results"]
        if result["error"]
    ]
    return "\n\n".join(out + (["\n".join(missing)] if missing else []))


def goals_table(
    runs: Sequence[Mapping[str, Any]], precisions: Sequence[str], vmas_worlds: int, key: str = "rates"
) -> str:
    """Each ratio of ``key`` figures per precision and thread count, against its goal (✓ where
    reached)."""
    columns = [(p, run) for p in precisions for run in runs]
    headers = ["figure", "goal"] + [f"{p}, {run['threads']} thr" for p, run in columns]
    rows = []
    for ratio in ratios(vmas_worlds):
        goal = f">= {ratio.goal:g}x" + (f" ({ratio.note})" if ratio.note else "")
        cells = []
        for precision, run in columns:
            value = paired(run, ratio.numerator(precision), ratio.denominator(precision), key)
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
        wall, cpu = planner.get("wall_ms"), planner.get("cpu_ms")
        if not wall:
            rows.append(
                [str(run["threads"]), "–", f"not measured: {planner.get('error', 'no decisions')}", "–", "–"]
            )
            continue
        ordered = sorted(wall)
        p90 = ordered[min(len(ordered) - 1, int(0.9 * len(ordered)))]
        rows.append(
            [
                str(run["threads"]),
                str(len(wall)),
                f"{_median(wall):.2f}" + (" ✓" if _median(wall) <= DECISION_GOAL_MS else ""),
                f"{_median(cpu):.2f}",
                f"{p90:.2f}",
            ]
        )
    headers = [
        "threads",
        "decisions",
        f"median ms (goal <= {DECISION_GOAL_MS:g})",
        "median CPU ms",
        "90th percentile ms",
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
    """One breakdown: CPU and wall µs per world-step of each kernel, its floor and where its
    data live."""
    lines = []
    for row in rows:
        us, floor = row["us"], row["floor_us"]
        factor = f"{us / floor:.1f}x" if us is not None and floor else "–"
        measured = count(us, 1) if us is not None else f"not measured: {row['error']}"
        lines.append(
            [
                row["label"],
                measured,
                count(row.get("system_us"), 1),
                count(row["wall_us"], 1),
                count(floor, 1),
                factor,
                count(row["in_cache_us"], 1),
                row["levels"] or "–",
                row["via"],
            ]
        )
    headers = [
        "part of the step",
        "CPU µs per world-step",
        "of which system µs",
        "wall µs",
        "floor µs",
        "CPU x floor",
        "one world in cache, CPU µs",
        "data in",
        "timed",
    ]
    return table(headers, lines, [False, True, True, True, True, True, True, False, False])


def kernels_goal(breakdowns: Mapping[str, Sequence[Mapping[str, Any]]], labels: Sequence[str]) -> str:
    """The filter's and the maps' CPU time against their floors, per B and precision."""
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
        label = f"{m['num_envs']:,} fig9 worlds, {m['precision']} belief, after {m['steps']} steps"
        if "error" in m:
            rows.append([label, "–", "–", f"not measured: {m['error']}"])
            continue
        peak = m["peak_mib"]
        rows.append(
            [
                label,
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


def _measured_runs(figures: Mapping[str, Any]) -> list[Mapping[str, Any]]:
    return [run for run in figures.get("rates", []) if "error" not in run]


def header_section(figures: Mapping[str, Any]) -> str:
    """Title, date, commit, versions and load."""
    head = figures["header"]
    versions = ", ".join(f"{name} {version}" for name, version in head["versions"].items())
    load = " ".join(f"{x:.1f}" for x in head["load"])
    return (
        f"# tracking-env benchmarks ({head['mode']} run)\n\n"
        f"{head['when']}, commit {head['commit']}, Python {head['python']}, {versions}, "
        f"{head['cpus']} CPUs, load average {load} at the start"
    )


def rates_section(figures: Mapping[str, Any]) -> str:
    """Env-steps/s of every case, the peers' versions and the auction's decision times."""
    settings = figures["settings"]
    runs = _measured_runs(figures)
    failed = [
        f"- {run['threads']} thread(s): not measured: {run['error']}"
        for run in figures["rates"]
        if "error" in run
    ]
    parts = ["## Env-steps per second"]
    if runs:
        versions = ", ".join(f"{name} {version}" for name, version in runs[0]["versions"].items())
        parts.append(
            "Uniform random legal actions, episodes resetting as they end; each figure the median of "
            f"{settings['rounds']} runs of about {settings['seconds']:g} s, every case of a thread count "
            f"in one process, round-robin. Packages: {versions}.\n\n" + rates_tables(runs)
        )
    parts += failed
    if runs:
        parts.append("## Auction decisions\n\n" + planner_table(runs, settings["decisions"]))
    return "\n\n".join(parts)


def kernels_section(figures: Mapping[str, Any]) -> str:
    """The machine's bandwidth and every breakdown."""
    kernels = figures["kernels"]
    if "error" in kernels:
        return f"## The step, kernel by kernel\n\nnot measured: {kernels['error']}"
    repeats = ", ".join(f"B={b}: {n}" for b, n in kernels["repeats"].items())
    parts = [
        "## The machine\n\n" + machine_table(kernels["machine"]),
        "## The step, kernel by kernel\n\n"
        f"One thread; each kernel timed on its own on the inputs of a running vector env, with the "
        f"step's state in the cache level the floor assumes (the caches below it flushed), the "
        f"kernels round-robin, median of the rounds ({repeats}), per world-step. CPU time is the "
        f"measuring thread's; its system share is what the operating system spent for the call "
        f"(mostly the page faults of the fresh arrays a step allocates). The floor: the bytes the "
        f"kernel must touch over the bandwidth of the level they live in (docs/speed.md).",
    ]
    for key, rows in kernels["breakdown"].items():
        size, precision = key.split()
        parts.append(f"### B = {int(size):,}, {precision} belief\n\n" + breakdown_table(rows))
    return "\n\n".join(parts)


def memory_section(figures: Mapping[str, Any]) -> str:
    """Peak resident memory per precision."""
    return "## Memory\n\nPeak resident memory of a process (2 threads).\n\n" + memory_table(figures["memory"])


def goals_section(figures: Mapping[str, Any]) -> str:
    """Every figure that has a goal, against it."""
    from benchmarks.kernels import FILTER, MAPS

    arguments, settings = figures["arguments"], figures["settings"]
    runs = _measured_runs(figures)
    parts = ["## Goals"]
    if runs:
        parts.append(
            "Paired ratios of env-steps/s, wall clock (the median over the rounds of the two cases' "
            "ratio, both measured in the same process):\n\n"
            + goals_table(runs, arguments["precisions"], arguments["vmas_worlds"])
        )
        parts.append(
            "The same per CPU second (time other processes took on a shared machine not counted; "
            "with 2 threads a process may use up to 2 CPU seconds a second):\n\n"
            + goals_table(runs, arguments["precisions"], arguments["vmas_worlds"], "cpu_rates")
        )
    kernels = figures.get("kernels", {})
    if "breakdown" in kernels:
        parts.append(kernels_goal(kernels["breakdown"], [FILTER, MAPS]))
    if figures.get("memory"):
        parts.append(memory_table(figures["memory"]))
    if runs:
        parts.append(planner_table(runs, settings["decisions"]))
    return "\n\n".join(parts)
