"""No file we ship names a folder of the machine it was made on.

Run records, model settings and results manifests keep commands and paths so that their runs can
be repeated; those paths are relative to where the command ran (see
:mod:`baselines.provenance`). This scans every JSON file of the checkout (``git ls-files`` when it
is a git checkout, else every file outside hidden and build folders) and of the installed
packages' data for a string that holds an absolute path.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

import baselines
import tracking_env
import training

ROOT = Path(__file__).resolve().parents[1]
SKIPPED_FOLDERS = {"build", "dist", "site", "__pycache__", "node_modules"}
# One word of a string: an absolute POSIX path, a home-relative path or a Windows drive path, alone,
# after a prefix (``learned:/x``, ``--out=/x``) or inside quotes. ``//`` (URLs) does not count.
_ABSOLUTE = re.compile(
    r"""(?:^|[\s='"(,]|^[A-Za-z][\w+.-]*:)(?P<path>/(?!/)[^\s'"]+|~/[^\s'"]*|[A-Za-z]:[\\/][^\s'"]*)"""
)


def absolute_paths(value: Any) -> Iterator[str]:
    """Every absolute path in the strings (keys included) of a JSON value."""
    if isinstance(value, dict):
        for key, item in value.items():
            yield from absolute_paths(key)
            yield from absolute_paths(item)
    elif isinstance(value, list):
        for item in value:
            yield from absolute_paths(item)
    elif isinstance(value, str):
        for word in value.split():
            match = _ABSOLUTE.search(word)
            if match and not re.match(r"^[A-Za-z][\w+.-]*://", word):
                yield match["path"]


def _walk(top: Path) -> Iterator[Path]:
    """The JSON files under ``top``, outside hidden and build folders and virtual environments."""
    for folder, names, files in os.walk(top):
        names[:] = [n for n in names if not (Path(folder) / n / "pyvenv.cfg").exists()]
        names[:] = [
            n
            for n in names
            if not n.startswith(".") and n not in SKIPPED_FOLDERS and not n.endswith(".egg-info")
        ]
        yield from (Path(folder) / f for f in files if f.endswith(".json"))


def shipped_json_files() -> list[Path]:
    """The JSON files of the checkout and of the installed packages."""
    files: set[Path] = set()
    git = shutil.which("git")
    listed = None
    if git and (ROOT / ".git").exists():
        result = subprocess.run(
            [git, "ls-files", "-z", "--", "*.json"], cwd=ROOT, capture_output=True, check=False
        )
        if result.returncode == 0:
            listed = [ROOT / name for name in result.stdout.decode().split("\0") if name]
    files.update(p for p in (listed if listed is not None else _walk(ROOT)) if p.is_file())
    for package in (tracking_env, baselines, training):
        files.update(_walk(Path(package.__file__).resolve().parent))
    return sorted(files)


@pytest.mark.parametrize(
    ("text", "found"),
    [
        ("python -m training.train --out /work/runs14/ftB --quiet", ["/work/runs14/ftB"]),
        ("learned:/home/me/model", ["/home/me/model"]),
        ("--out=/scratch/x", ["/scratch/x"]),
        ("~/cache/tables", ["~/cache/tables"]),
        (r"C:\Users\me\run", [r"C:\Users\me\run"]),
        ("python -m training.train --out runs/ftB --init-from training/models/x", []),
        ("see https://docs.ray.io/en/latest/ and ray://head:10001", []),
        ("6 m/s, 1/2 of the mass, N/A", []),
        ("train:mixed heldout:cities", []),
    ],
)
def test_the_scan_finds_absolute_paths_and_only_those(text: str, found: list[str]) -> None:
    assert list(absolute_paths({"command": text})) == found


def test_the_scan_reads_the_shipped_records() -> None:
    names = {p.relative_to(ROOT).as_posix() for p in shipped_json_files() if p.is_relative_to(ROOT)}
    assert "training/models/mppo_mixed_dagger_ppo/run.json" in names
    assert "docs/results/fig13/.tracking_env_results.json" in names


def test_no_shipped_json_file_holds_an_absolute_path() -> None:
    offenders = {}
    for path in shipped_json_files():
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except (UnicodeDecodeError, ValueError):
            continue
        found = sorted(set(absolute_paths(data)))
        if found:
            offenders[str(path)] = found
    assert offenders == {}
