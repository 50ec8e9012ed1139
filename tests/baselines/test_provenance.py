"""Records keep paths relative to the directory the command ran in, never the machine's own."""

from __future__ import annotations

import csv
import json
import os
from pathlib import Path

import pytest

from baselines.outputs import MANIFEST, ResultsDir
from baselines.provenance import portable_command, portable_path, portable_value

START = "/work/repo"


@pytest.mark.parametrize(
    ("path", "expected"),
    [
        ("/work/repo/runs/bc1", "runs/bc1"),
        ("/work/repo", "."),
        ("/work/data/rec1", "../data/rec1"),
        ("/tmp/x", "../../tmp/x"),
        ("runs/bc1", "runs/bc1"),  # typed relative: kept as typed
        ("../elsewhere", "../elsewhere"),
    ],
)
def test_an_absolute_path_is_recorded_relative_to_the_start(path: str, expected: str) -> None:
    assert portable_path(path, start=START) == expected
    assert portable_path(Path(path), start=Path(START)) == expected


@pytest.mark.parametrize(
    ("word", "expected"),
    [
        ("learned:/work/repo/runs/bc1", "learned:runs/bc1"),
        ("learned+trust:/work/repo/m.zip", "learned+trust:m.zip"),
        ("--out=/work/out", "--out=../out"),
        ("learned:runs/bc1", "learned:runs/bc1"),
        ("train:mixed", "train:mixed"),
        ("heldout:cities", "heldout:cities"),
        ("ray://head:10001", "ray://head:10001"),
        ("https://example.org/a", "https://example.org/a"),
        ("uav.speed_mps=10", "uav.speed_mps=10"),
        ("--seed", "--seed"),
        ("-1", "-1"),
    ],
)
def test_a_word_is_changed_only_where_it_holds_an_absolute_path(word: str, expected: str) -> None:
    assert portable_value(word, start=START) == expected


def test_a_command_keeps_its_words_in_order() -> None:
    argv = [
        "clone",
        "--data",
        "/work/repo/data/a",
        "data/b",
        "--init-from",
        "/work/runs/bc2",
        "--epochs",
        "2",
    ]
    assert portable_command(argv, start=START) == [
        "clone",
        "--data",
        "data/a",
        "data/b",
        "--init-from",
        "../runs/bc2",
        "--epochs",
        "2",
    ]


def test_the_default_start_is_the_working_directory(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    assert portable_path(tmp_path / "runs" / "a") == "runs/a"
    assert portable_value(f"learned:{tmp_path / 'm'}") == "learned:m"


def test_a_results_manifest_records_its_command_without_absolute_paths(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    out = tmp_path / "results" / "fig9"
    results = ResultsDir.prepare(out, False, ["python", "-m", "baselines.evaluate", "--out", str(out)])
    manifest = json.loads((results.staging / MANIFEST).read_text())
    results.discard()
    assert manifest["command"] == ["python", "-m", "baselines.evaluate", "--out", "results/fig9"]


def test_the_evaluation_records_a_model_given_by_absolute_path_relative(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The policy column, the summary and the printed table name a model by its relative path."""
    pytest.importorskip("torch")
    import training
    from baselines.evaluate import main

    model = Path(training.__file__).resolve().parent / "models" / "mppo_mixed_dagger_ppo"
    work = tmp_path / "work"
    work.mkdir()
    monkeypatch.chdir(work)
    lines: list[str] = []
    argv = ["--scenario", "fig12", "--policy", f"learned:{model}", "--episodes", "1", "--workers", "1"]
    argv += ["--set", "duration_s=20", "--no-gif", "--quiet", "--out", str(work / "out")]
    assert main(argv, echo=lines.append) == 0
    relative = f"learned:{os.path.relpath(model, work)}"
    assert relative.startswith("learned:../")
    summary = json.loads((work / "out" / "summary.json").read_text())
    assert [g["policy"] for g in summary["groups"]] == [relative]
    assert summary["shown"]["returns_png"]["policy"] == relative
    with (work / "out" / "episodes.csv").open(newline="") as handle:
        assert [row["policy"] for row in csv.DictReader(handle)] == [relative]
    table_row = next(line for text in lines for line in text.splitlines() if line.startswith("fig12"))
    assert table_row.split()[1] == relative
