"""The benchmark harness: its arithmetic against figures worked out by hand, and one run of
``python -m benchmarks`` in its quick mode on tiny sizes (it prints figures and asserts none;
these tests check that it runs and reports every section, not how fast anything is)."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from benchmarks import kernels, report  # noqa: E402
from benchmarks.machine import Level, Machine  # noqa: E402


def level(name: str, capacity: float, shared: bool, copy: float, read: float) -> Level:
    return Level(name, capacity, shared, 1024, copy, read, 1.0)


MACHINE = Machine(
    "test cpu",
    "avx2",
    (
        level("L1", 32 << 10, False, 100.0, 100.0),
        level("L2", 1 << 20, False, 60.0, 50.0),
        level("L3", 32 << 20, True, 40.0, 40.0),
        level("memory", math.inf, True, 10.0, 20.0),
    ),
    (0.0, 0.0, 0.0),
    (0.0, 0.0, 0.0),
)


def test_floor_of_a_copy_and_of_a_read() -> None:
    memory = MACHINE.levels[-1]
    # Copying 1 GB at 10 GB/s (2 GB moved) takes 0.2 s; reading it at 20 GB/s takes 0.05 s.
    assert memory.seconds(1e9, 1e9) == pytest.approx(0.2)
    assert memory.seconds(1e9, 0.0) == pytest.approx(0.05)
    # A written byte costs 2/10 - 1/20 = 0.15 ns: 2 GB read and 1 GB written, 0.1 + 0.15 s.
    assert memory.seconds(2e9, 1e9) == pytest.approx(0.25)
    # Where a copy is more than twice as fast as a read, a write costs nothing extra.
    assert level("x", 1.0, False, 300.0, 100.0).seconds(0.0, 1e9) == 0.0


def test_level_holding_counts_private_levels_per_thread() -> None:
    assert MACHINE.level_holding(32 << 10).name == "L1"
    assert MACHINE.level_holding((32 << 10) + 1).name == "L2"
    assert MACHINE.level_holding(2 << 20, threads=2).name == "L2"
    assert MACHINE.level_holding(2 << 20, threads=1).name == "L3"
    assert MACHINE.level_holding(33 << 20).name == "memory"
    assert MACHINE.capacity_below(MACHINE.levels[0]) == 0.0
    assert MACHINE.capacity_below(MACHINE.levels[3]) == 32 << 20
    assert MACHINE.capacity_below(MACHINE.levels[2], threads=2) == 2 << 20


def test_floor_splits_state_and_step_data() -> None:
    traffic = kernels.Traffic(state_read=4e3, state_written=4e3, step_read=1e3, step_written=0.0)
    # State of 40 MB in all: main memory, a 4 kB copy there 0.8 µs; 1 kB of step data in L1,
    # read at 100 GB/s: 0.01 µs.
    floor, where = kernels._floor(MACHINE, traffic, 40e6)
    assert floor == pytest.approx(0.8 + 0.01)
    assert where == "state in memory, step data in L1"
    assert kernels._floor(MACHINE, kernels.Traffic(), 40e6) == (None, "")


def test_paired_ratio_is_the_median_of_the_rounds() -> None:
    run = {
        "results": [
            {"label": "a", "rates": [10.0, 30.0, 20.0], "cpu_rates": [1.0, 1.0, 1.0]},
            {"label": "b", "rates": [5.0, 10.0, 20.0], "cpu_rates": [2.0, 2.0, 2.0]},
            {"label": "c", "rates": [], "cpu_rates": []},
        ]
    }
    assert report.paired(run, "a", "b") == 2.0  # ratios 2, 3, 1
    assert report.paired(run, "a", "b", "cpu_rates") == 0.5
    assert math.isnan(report.paired(run, "a", "c"))
    assert math.isnan(report.paired(run, "a", "missing"))


def test_table_pads_columns() -> None:
    text = report.table(["name", "value"], [["a", "1"], ["long name", "22"]])
    assert text.splitlines() == [
        "| name      | value |",
        "| --------- | ----: |",
        "| a         |     1 |",
        "| long name |    22 |",
    ]


def run_benchmarks(*arguments: str, timeout: float) -> subprocess.CompletedProcess[str]:
    """``python -m benchmarks *arguments`` from the repository's root."""
    return subprocess.run(
        [sys.executable, "-m", "benchmarks", *arguments],
        cwd=ROOT,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
        capture_output=True,
        text=True,
        timeout=timeout,
        check=False,
    )


def test_quick_run_on_tiny_sizes(tmp_path: Path) -> None:
    figures_file, markdown_file = tmp_path / "figures.json", tmp_path / "report.md"
    arguments = ["--quick", "--threads", "1", "--sizes", "2", "--precisions", "float32"]
    arguments += ["--kernel-sizes", "2", "--memory-worlds", "2", "--no-peers", "--decisions", "2"]
    arguments += [
        "--seconds",
        "0.02",
        "--rounds",
        "2",
        "--json",
        str(figures_file),
        "--markdown",
        str(markdown_file),
    ]
    done = run_benchmarks(*arguments, timeout=600)
    assert done.returncode == 0, done.stderr
    figures = json.loads(figures_file.read_text())
    (run,) = figures["rates"]
    assert run["threads"] == 1
    by_label = {result["label"]: result for result in run["results"]}
    assert set(by_label) == {
        "vector_env fig9 B=2 float32",
        "parallel_env fig9 float32",
        "parallel_env default (fig6) float32",
    }
    for result in by_label.values():
        assert result["error"] is None
        assert len(result["rates"]) == len(result["cpu_rates"]) == 2
        assert all(rate > 0 for rate in result["rates"])
    assert len(run["planner"]["wall_ms"]) == 2
    rows = figures["kernels"]["breakdown"]["2 float32"]
    assert [row["label"] for row in rows] == list(kernels.ORDER)
    assert all(row["error"] is None and row["us"] is not None for row in rows)
    assert [level["name"] for level in figures["kernels"]["machine"]["levels"]] == [
        "L1",
        "L2",
        "L3",
        "memory",
    ]
    (memory,) = figures["memory"]
    assert memory["peak_mib"] >= memory["before_mib"] > 0
    markdown = markdown_file.read_text()
    for heading in (
        "## Env-steps per second",
        "## The machine",
        "## The step, kernel by kernel",
        "## Memory",
        "## Goals",
    ):
        assert heading in markdown
    assert done.stdout.rstrip() == markdown.rstrip()
    # The report of the saved figures is the same but for the run's closing line.
    again = run_benchmarks("--from-json", str(figures_file), timeout=60)
    assert again.returncode == 0, again.stderr
    assert again.stdout.rstrip() == markdown.rsplit("Whole run:", 1)[0].rstrip()
