"""A policy from another package plugs into the evaluation: the test writes the tiny package of
docs/contributing.md (its planner and its entry point, with a ``pyproject.toml`` of its own),
installs it into a new venv (which sees this one's packages through a ``.pth`` link), and evaluates
it through ``python -m baselines.evaluate`` there."""

from __future__ import annotations

import csv
import math
import os
import re
import subprocess
import sys
import sysconfig
from pathlib import Path

import pytest

import tracking_env
from baselines.evaluate import run_episode
from baselines.metrics import episode_metrics
from tracking_env.policies import UnknownPolicyError, check_spec

CONTRIBUTING = Path(__file__).resolve().parents[2] / "docs" / "contributing.md"

PYPROJECT = """\
[build-system]
requires = ["setuptools>=61"]
build-backend = "setuptools.build_meta"

[project]
name = "my-planner"
version = "0.1.0"

[tool.setuptools]
packages = ["my_planner"]

"""


def _package(root: Path) -> Path:
    """The package of docs/contributing.md: its planner module and its entry-point table."""
    text = CONTRIBUTING.read_text(encoding="utf-8")
    module = re.search(r"```python\n# my_planner/__init__.py\n(.*?)```", text, flags=re.DOTALL)
    table = re.search(r"```toml\n(.*?)```", text, flags=re.DOTALL)
    assert module and table, "docs/contributing.md shows the planner and its entry point"
    source = root / "my-planner"
    (source / "my_planner").mkdir(parents=True)
    (source / "pyproject.toml").write_text(PYPROJECT + table.group(1))
    (source / "my_planner" / "__init__.py").write_text(module.group(1))
    return source


def _venv_seeing_this_one(root: Path) -> Path:
    """A new venv (no pip of its own) whose site-packages link this one's, where tracking-env is
    installed; returns its python."""
    venv = root / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True, timeout=120)
    python = venv / "bin" / "python"
    purelib = subprocess.run(
        [str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
        capture_output=True,
        text=True,
        check=True,
    ).stdout.strip()
    parent = sysconfig.get_paths()["purelib"]
    (Path(purelib) / "tracking_env_parent.pth").write_text(f"import site; site.addsitedir({parent!r})\n")
    return python


def test_an_installed_policy_package_evaluates_through_the_cli(tmp_path: Path) -> None:
    """``straight`` is unknown here and, once its package is installed in the new venv, evaluates
    there beside ``random``: its rows are those of the same policy played in this process (seeds 0, 1)."""
    with pytest.raises(UnknownPolicyError):
        check_spec("straight")
    source = _package(tmp_path)
    python = _venv_seeing_this_one(tmp_path)
    install = subprocess.run(
        [sys.executable, "-m", "pip", "--python", str(python), "install", "--no-deps", "--no-index",
         "--no-build-isolation", "--quiet", str(source)],
        capture_output=True,
        text=True,
        timeout=300,
    )  # fmt: skip
    assert install.returncode == 0, install.stdout + install.stderr
    env = {**os.environ, "PYTHONPATH": ""}
    help_text = subprocess.run(
        [str(python), "-m", "baselines.evaluate", "--help"],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        env=env,
    ).stdout
    assert "straight" in help_text.replace("\n", " ")
    out = tmp_path / "results"
    command = [
        str(python), "-m", "baselines.evaluate", "--scenario", "fig6", "--policy", "straight", "random",
        "--episodes", "2", "--workers", "1", "--set", "duration_s=40", "--no-gif", "--quiet", "--out", str(out),
    ]  # fmt: skip
    run = subprocess.run(command, capture_output=True, text=True, cwd=tmp_path, env=env, timeout=600)
    assert run.returncode == 0, run.stdout + run.stderr
    with (out / "episodes.csv").open() as handle:
        rows = [row for row in csv.DictReader(handle) if row["policy"] == "straight"]
    assert [int(row["seed"]) for row in rows] == [0, 1]

    sys.path.insert(0, str(source))
    try:
        from my_planner import StraightAhead
    finally:
        sys.path.remove(str(source))
        sys.modules.pop("my_planner", None)
    single = tracking_env.parallel_env(scenario="fig6", duration_s=40)
    for row in rows:
        metrics = episode_metrics(run_episode(single, StraightAhead(single), int(row["seed"])))
        for key in ("rho_percent", "mean_joint_pd", "first_detection_s"):
            expected = metrics[key]
            got = row[key]
            if expected is None or (isinstance(expected, float) and math.isnan(expected)):
                assert got in ("", "nan"), (key, got)
            else:
                assert float(got) == expected, (key, got, expected)
