"""The generated tables of the README and the docs are what docs/results/ and the config hold today.

``docs/scripts/tables.py`` writes them; a results file or a default changed without the tables
rewritten fails here, as does a table edited by hand.
"""

from __future__ import annotations

import importlib.util
import json
import math
import shutil
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
_SPEC = importlib.util.spec_from_file_location("tables", ROOT / "docs" / "scripts" / "tables.py")
assert _SPEC is not None and _SPEC.loader is not None
tables = importlib.util.module_from_spec(_SPEC)
_SPEC.loader.exec_module(tables)


def test_every_table_of_the_pages_is_up_to_date() -> None:
    assert tables.stale_pages() == []


def test_the_pages_hold_the_tables_a_reader_looks_for() -> None:
    names = {
        match["name"]
        for page in tables.PAGES
        for match in tables.REGION.finditer(page.read_text(encoding="utf-8"))
    }
    assert {"readme", "experiments", "sweep:fig13", "sweep:fig14", "policies", "paired"} <= names
    assert {f"heldout:{s}-{t}" for s in ("cities", "paper") for t in ("1+1", "2+2", "4+4")} <= names


def test_a_changed_result_makes_its_table_stale(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    results = tmp_path / "results"
    shutil.copytree(tables.RESULTS / "fig13", results / "fig13")
    page = tmp_path / "page.md"
    page.write_text(f"<!-- generated: sweep:fig13 -->\n{tables.sweep('fig13')}<!-- /generated -->\n")
    monkeypatch.setattr(tables, "RESULTS", results)
    monkeypatch.setattr(tables, "ROOT", tmp_path)
    assert tables.stale_pages([page]) == []
    summary = json.loads((results / "fig13" / "summary.json").read_text())
    summary["groups"][0]["rho_percent"]["mean"] += 1.0
    (results / "fig13" / "summary.json").write_text(json.dumps(summary))
    assert tables.stale_pages([page]) == ["page.md: sweep:fig13"]


def test_an_unknown_table_name_is_refused() -> None:
    with pytest.raises(KeyError, match="no generated table is named 'fig99'"):
        tables.render("<!-- generated: fig99 -->\n<!-- /generated -->", tables.generators())


@pytest.mark.parametrize(
    ("means", "lows", "highs", "word"),
    [
        ([62.4, 62.2, 79.3, 83.1, 88.3, 88.4], None, None, "rises"),
        ([34, 30, 37, 61, 45, 60], None, None, "rises"),
        ([64, 54, 66], [50, 42, 52], [78, 68, 81], "flat within its intervals"),
        ([10, 20, 90], [5, 15, 85], [15, 25, 95], "rises"),
        ([9, 7, 4, 1], None, None, "falls"),
        ([5, 9, 1, 8, 2], None, None, "varies without a trend"),
        ([30, 40, math.inf], None, None, "rises"),
    ],
)
def test_trend_words(means, lows, highs, word: str) -> None:
    assert tables.trend(means, lows, highs) == word


def test_the_median_of_all_runs_counts_a_censored_run_as_never() -> None:
    def median(*times: str) -> float:
        return tables.median_all_runs([{"first_detection_s": t} for t in times])

    # The earliest time by which half the runs have detected: always a time some run recorded.
    assert median("10.0", "", "20.0") == 20.0  # 10, 20, never
    assert median("10.0", "30.0", "20.0", "") == 20.0  # 10, 20, 30, never: 2 of 4 by 20 s
    assert median("10.0", "30.0", "", "") == 30.0  # 2 of 4 by 30 s, the other half never
    assert median("10.0", "", "", "") == math.inf  # fewer than half ever detect


def test_the_config_reference_has_a_row_and_an_allowed_text_for_every_field() -> None:
    import dataclasses

    from tracking_env.config import Config, ConfigError

    def leaves(section: object, prefix: str) -> list[str]:
        names = []
        for f in dataclasses.fields(section):
            value = getattr(section, f.name)
            if dataclasses.is_dataclass(value):
                names += leaves(value, f"{prefix}{f.name}.")
            elif not f.name.startswith("_"):
                names.append(f"{prefix}{f.name}")
        return names

    rows = {}
    for line in tables.config_reference().splitlines()[2:]:
        cells = [cell.strip() for cell in line.strip("|").split("|")]
        rows[cells[0].strip("`")] = cells[2]
    assert list(rows) == leaves(Config(), "")
    assert "city.geo.bbox_deg" in rows and "comms.relay" in rows
    assert all(rows.values()), [name for name, allowed in rows.items() if not allowed]
    # The stated rule of a field its section checks is the rule its error states.
    with pytest.raises(ConfigError) as refused:
        Config(uav={"roll_angles_deg": ()})
    assert rows["uav.roll_angles_deg"] in str(refused.value)


def test_a_config_field_with_no_stated_rule_fails_the_generator() -> None:
    import dataclasses

    @dataclasses.dataclass(frozen=True)
    class Section:
        name: str = "x"

    with pytest.raises(ValueError, match="'name': give it a range, choices or an allowed text"):
        tables._allowed(dataclasses.fields(Section)[0])
