"""docs/communication.md shows what the code prints and what the results hold: the example's
output, the error messages it quotes, the message sizes, the sweep's tables and episode counts made
from the results files, the sweep's end point without links, and the cost figures as the
benchmark printed them."""

from __future__ import annotations

import contextlib
import csv
import importlib.util
import io
import re
import sys
from pathlib import Path

import pytest

import tracking_env
from tracking_env.comms import BID_BYTES, MEASUREMENT_BYTES, plan_bytes
from tracking_env.config import ConfigError, make_config

ROOT = Path(__file__).resolve().parents[2]
PAGE = ROOT / "docs" / "communication.md"
RESULTS = ROOT / "docs" / "results" / "comms"


def _block(kind: str, after: str) -> str:
    text = PAGE.read_text()
    body = text.index(f"```{kind}\n", text.index(after)) + len(f"```{kind}\n")
    return text[body : text.index("```", body)]


def _table(after: str) -> str:
    lines = PAGE.read_text()[PAGE.read_text().index(after) :].splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith("|"))
    end = next((i for i in range(start, len(lines)) if not lines[i].startswith("|")), len(lines))
    return "\n".join(lines[start:end]) + "\n"


def _figure_module():
    spec = importlib.util.spec_from_file_location("comms_figure", ROOT / "docs" / "comms_figure.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules.setdefault(spec.name, module)  # its dataclasses look their module up there
    spec.loader.exec_module(module)
    return module


def test_the_example_prints_what_the_page_shows() -> None:
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        exec(compile(_block("python", "The paper calls its auction"), "communication.md", "exec"), {})
    assert out.getvalue() == _block("text", "The paper calls its auction")


def test_the_quoted_errors_are_the_codes() -> None:
    text = " ".join(PAGE.read_text().split())
    for comms in ({"range_m": -1}, {"loss": 1.5}):
        with pytest.raises(ConfigError) as error:
            make_config("fig12", comms=comms)
        assert f"`{error.value}`" in text
    city = {"height_min_m": 130.0, "height_max_m": 130.0}
    with pytest.raises(ConfigError) as error:
        tracking_env.parallel_env(scenario="fig12", city=city, comms={"model": "los"})
    assert f"`{error.value}`" in text


def test_the_message_sizes_and_the_full_reference_counts() -> None:
    text = " ".join(PAGE.read_text().split())
    assert (MEASUREMENT_BYTES, BID_BYTES, plan_bytes(3)) == (21, 14, 39)
    for team, total in ((2, 380), (4, 984)):
        n = 2 * team
        assert n * MEASUREMENT_BYTES + n * (n + 1) // 2 * BID_BYTES + n * plan_bytes(3) == total
        assert f"= {total} bytes" in text


@pytest.mark.skipif(not (RESULTS / "2+2" / "full" / "summary.json").exists(), reason="no sweep results")
def test_the_sweep_tables_are_the_results() -> None:
    module = _figure_module()
    points = module.load(RESULTS)
    assert _table("### Every point") == module.points_table(points)
    assert _table("### What buildings cost beyond the range") == module.buildings_table(points)


@pytest.mark.skipif(not (RESULTS / "2+2" / "full" / "summary.json").exists(), reason="no sweep results")
def test_the_page_names_the_episodes_the_tables_hold() -> None:
    module = _figure_module()
    assert module.seeds_summary(module.load(RESULTS)) in " ".join(PAGE.read_text().split())


@pytest.mark.skipif(not list(RESULTS.glob("*/range-0-0/episodes.csv")), reason="no sweep results")
def test_with_no_link_the_sweep_has_the_auction_play_the_independent_planners_episodes() -> None:
    """The sweep's end point: at range 0 every episode of the auction equals the independent
    planner's on the same seed, every metric but the wall time and the messages."""
    for path in sorted(RESULTS.glob("*/range-0-0/episodes.csv")):
        with open(path, newline="") as handle:
            rows = list(csv.DictReader(handle))
        by_policy = {p: {r["seed"]: r for r in rows if r["policy"] == p} for p in ("auction", "independent")}
        assert by_policy["auction"] and by_policy["auction"].keys() == by_policy["independent"].keys()
        skip = {"policy", "wall_s", "messages_per_step", "bytes_per_step"}
        for seed, row in by_policy["auction"].items():
            other = by_policy["independent"][seed]
            assert {k: v for k, v in row.items() if k not in skip} == {
                k: v for k, v in other.items() if k not in skip
            }, f"{path}, seed {seed}"


@pytest.mark.skipif(not (RESULTS / "cost.txt").exists(), reason="no cost figures")
def test_the_cost_figures_are_the_benchmarks_output() -> None:
    assert _block("text", "## The cost") == (RESULTS / "cost.txt").read_text()


REPLAYS = {"2+2-full": "2+2/full", "2+2-los-150-0": "2+2/los-150-0"}


@pytest.mark.skipif(not (RESULTS / "rerun").exists(), reason="no replayed episodes")
def test_the_page_says_how_many_replayed_episodes_are_the_sweeps() -> None:
    """The replays of docs/results/comms/rerun against the sweep's episodes of the same policy and
    seed: the page gives, per point, how many are identical in every column but the wall time."""
    text = " ".join(PAGE.read_text().split())
    for replay, point in REPLAYS.items():
        rows = {}
        for folder in (RESULTS / "rerun" / replay, RESULTS / point):
            with open(folder / "episodes.csv", newline="") as handle:
                rows[folder] = {(r["policy"], r["seed"]): r for r in csv.DictReader(handle)}
        replayed, swept = rows.values()
        same = sum(
            {k: v for k, v in row.items() if k != "wall_s"}
            == {k: v for k, v in swept[key].items() if k != "wall_s"}
            for key, row in replayed.items()
        )
        assert f"{point}: {same} of {len(replayed)}" in text


@pytest.mark.skipif(not (RESULTS / "2+2" / "full" / "summary.json").exists(), reason="no sweep results")
def test_every_figure_the_findings_quote_is_in_the_tables() -> None:
    module = _figure_module()
    points = module.load(RESULTS)
    tables = module.points_table(points) + module.buildings_table(points)
    text = PAGE.read_text()
    findings = text[text.index("### What the sweep shows") : text.index("## The cost")]
    quoted = re.findall(r"[-+]?\d+\.\d+", findings)
    assert quoted, "the findings quote the tables"
    for number in quoted:
        assert number in tables, number
