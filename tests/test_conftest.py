"""The suite leaves nothing behind in the system's temporary folder."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("stable_baselines3")

ROOT = Path(__file__).resolve().parents[1]
# Builds visibility tables (the cache) and runs SB3's PPO with its default logger.
TEST = "tests/faces/test_sb3.py::test_multi_input_policy_reads_the_image_map_with_nature_cnn"


def ours(folder: Path) -> list[str]:
    """What is in ``folder`` but torch's own per-user cache (``torchinductor_<user>``, made by its
    optimizers' first step in every program and reused by the next)."""
    return sorted(p.name for p in folder.iterdir() if not p.name.startswith("torchinductor_"))


def test_a_test_run_leaves_the_temporary_folder_and_the_home_cache_as_it_found_them(tmp_path: Path) -> None:
    """Neither the system's temporary folder nor the user's cache (``~/.cache/tracking_env``, the
    tables' default) gets anything from a test run that did not set the variables itself."""
    temporary, home = tmp_path / "tmp", tmp_path / "home"
    temporary.mkdir()
    home.mkdir()
    unset = ("TRACKING_ENV_CACHE_DIR", "SB3_LOGDIR", "PYTEST_ADDOPTS")
    env = {k: v for k, v in os.environ.items() if k not in unset}
    env.update(TMPDIR=str(temporary), HOME=str(home))
    run = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-p", "no:xdist", TEST],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert run.returncode == 0, run.stdout + run.stderr
    assert "1 passed" in run.stdout
    assert ours(temporary) == []
    assert not (home / ".cache" / "tracking_env").exists()
