"""docs/communication.md shows what the code prints and what the results hold: the example's
output, the error messages it quotes, the message sizes, and the sweep's tables made from the
result summaries."""

from __future__ import annotations

import contextlib
import importlib.util
import io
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
    assert out.getvalue() == _block("text", "prints")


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
