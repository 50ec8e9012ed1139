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
from typing import Any

import pytest

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from benchmarks import kernels, rates, report  # noqa: E402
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


class CountingCase:
    """A case whose every step call takes no time to speak of; it fails from its ``fail_at``-th
    ``advance`` on."""

    def __init__(self, fail_at: int | None = None) -> None:
        self.advances = 0
        self.fail_at = fail_at

    def advance(self, n: int) -> tuple[float, int, int]:
        self.advances += 1
        if self.fail_at is not None and self.advances >= self.fail_at:
            raise RuntimeError("the peer broke")
        return 0.5, 2 * n, 1

    def close(self) -> None:
        """Nothing to release."""


def test_measure_keeps_every_case_with_its_reason() -> None:
    def missing() -> CountingCase:
        raise ImportError("No module named 'peer'")

    specs = [
        ("fine", "ours", CountingCase),
        ("missing", "peer", missing),
        # Calibration takes two advances; the first timed one (the third) fails.
        ("breaks", "peer", lambda: CountingCase(fail_at=3)),
    ]
    results = {result.label: result for result in rates.measure(specs, seconds=0.1, rounds=3)}
    assert list(results) == ["fine", "missing", "breaks"]
    fine = results["fine"]
    # A run of 2 calls (the least) takes 0.5 s for 4 env-steps: 8 env-steps/s, three rounds.
    assert (fine.error, fine.calls, fine.env_steps, fine.rates, fine.ended) == (None, 2, 4, [8.0] * 3, 3)
    assert results["missing"].error == "ImportError: No module named 'peer'"
    assert results["missing"].rates == []
    assert results["breaks"].error == "failed in round 1: RuntimeError: the peer broke"


def test_a_kernel_that_fails_is_reported_and_the_rest_measured(monkeypatch: pytest.MonkeyPatch) -> None:
    def broken(_: kernels.Snapshot) -> Any:
        raise AttributeError("TeamKernel is gone")

    stock = kernels.probes()
    patched = tuple(
        kernels.Probe(p.label, p.via, broken) if p.label == kernels.VEHICLES else p for p in stock
    )
    monkeypatch.setattr(kernels, "probes", lambda: patched)
    rows = {row.label: row for row in kernels.breakdown(MACHINE, 2, "float32", repeats=2, warm_steps=1)}
    assert list(rows) == list(kernels.ORDER)
    assert rows[kernels.VEHICLES].us is None
    assert rows[kernels.VEHICLES].error == "AttributeError: TeamKernel is gone"
    assert rows[kernels.DETECTION].us is None
    assert rows[kernels.DETECTION].error == f"not measured: {kernels.VEHICLES}"
    for label in (kernels.FILTER, kernels.MAPS, kernels.CORE_STEP, kernels.REST, kernels.ENV_STEP):
        assert rows[label].us is not None and rows[label].error is None
    # The filter's floor: 2 worlds' float32 beliefs in and out and the maps out (2 x 2 x 76.8 kB
    # + 2 x 153.7 kB = 0.6 MB) live in L2 on the test machine; its 9.6 kB likelihood in and its two
    # 9.6 kB marginals out (28.8 kB) in L1.
    cells = 49 * 49
    belief = 8 * cells * 4
    expected = MACHINE.levels[1].seconds(belief, belief) + MACHINE.levels[0].seconds(4 * cells, 8 * cells)
    assert rows[kernels.FILTER].floor_us == pytest.approx(expected * 1e6)
    assert rows[kernels.FILTER].levels == "state in L2, step data in L1"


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


def test_the_documented_commands_parse() -> None:
    from benchmarks.__main__ import parse

    page = (ROOT / "docs" / "speed.md").read_text(encoding="utf-8")
    commands = [
        line.split("#", 1)[0].split() for line in page.splitlines() if line.startswith("python -m benchmarks")
    ]
    assert len(commands) >= 3
    for words in commands:
        parse(words[3:])


def test_the_parallel_case_keeps_to_the_masks_of_the_default_env() -> None:
    """Our default observation is a Box: the random actions take the mask from the infos, so no UGV
    move is ever refused (``blocked``), while a free UGV meets walls in these 60 steps."""
    import tracking_env

    case = rates.ParallelCase(lambda: tracking_env.parallel_env(n_uav=1, n_ugv=2, ugv={"motion": "free"}))
    masked = 0
    for _ in range(60):
        masked += sum(int(not info["action_mask"].all()) for info in case.infos.values())
        case.advance(1)
        assert not any(info["blocked"] for info in case.infos.values())
    assert masked > 0
    case.close()


def test_the_filter_parts_script_prints_every_part_in_both_precisions() -> None:
    done = subprocess.run(
        [sys.executable, "benchmarks/filter_parts.py", "2", "1"],
        cwd=ROOT,
        env={**os.environ, "PYTHONPATH": str(ROOT), "NUMBA_NUM_THREADS": "1"},
        capture_output=True,
        text=True,
        timeout=600,
        check=False,
    )
    assert done.returncode == 0, done.stderr
    lines = done.stdout.splitlines()
    assert lines[0].startswith("belief filter parts, fig9")
    parts = [line.rsplit(None, 2) for line in lines[1:]]
    assert len(parts) == 12
    for precision, block in (("float64", parts[:6]), ("float32", parts[6:])):
        assert all(label.startswith(f"{precision}: ") and unit == "µs" for label, _, unit in block)
        assert all(float(value) > 0 for _, value, _ in block)


def test_a_reader_that_stops_early_ends_the_report_without_a_traceback() -> None:
    read_end, write_end = os.pipe()
    os.close(read_end)  # no reader at all: the report's first write finds the pipe closed
    try:
        done = subprocess.run(
            [sys.executable, "-m", "benchmarks", "--from-json", "docs/results/bench/2026-12-21.json"],
            cwd=ROOT,
            env={**os.environ, "PYTHONPATH": str(ROOT)},
            stdout=write_end,
            stderr=subprocess.PIPE,
            text=True,
            timeout=120,
            check=False,
        )
    finally:
        os.close(write_end)
    assert done.returncode == -13, done.stderr  # SIGPIPE, as `head` leaves any Unix tool
    assert "Traceback" not in done.stderr and "BrokenPipeError" not in done.stderr
