"""Records keep paths relative to the directory the command ran in, never the machine's own."""

from __future__ import annotations

import json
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
