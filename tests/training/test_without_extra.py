"""Without the ``training`` extra: ``--help`` works, and every entry point says which extra to
install instead of a ``ModuleNotFoundError`` traceback (run in subprocesses whose imports of
torch, stable-baselines3, sb3-contrib and safetensors fail)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from training.extra import INSTALL_HINT

ROOT = Path(__file__).resolve().parents[2]
SHIPPED = ROOT / "training" / "models" / "mppo_mixed_dagger_ppo"
BLOCKER = """
import importlib.abc, sys
class Block(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in {"torch", "stable_baselines3", "sb3_contrib", "safetensors"}:
            raise ModuleNotFoundError(f"No module named {name!r}", name=name)
        return None
sys.meta_path.insert(0, Block())
"""


def run_blocked(code: str, *args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.run(
        [sys.executable, "-c", BLOCKER + code, *args],
        capture_output=True,
        text=True,
        cwd=cwd,
        env=env,
        timeout=300,
    )


def run_module(module: str, *args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    code = f"import runpy; runpy.run_module({module!r}, run_name='__main__', alter_sys=True)"
    return run_blocked(code, *args, cwd=cwd)


def test_the_blocker_blocks(tmp_path: Path) -> None:
    result = run_blocked("import torch", cwd=tmp_path)
    assert result.returncode == 1 and "No module named 'torch'" in result.stderr


def test_training_help_works_without_the_extra(tmp_path: Path) -> None:
    result = run_module("training.train", "--help", cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    assert "(default: 0.99)" in result.stdout and "--timesteps" in result.stdout


@pytest.mark.parametrize(
    ("module", "args"),
    [
        ("training.train", ["--timesteps", "10", "--out", "run"]),
        ("training.convert", ["--trust", str(SHIPPED / "policy.json"), "run"]),
        (
            "baselines.evaluate",
            [
                *("--scenario", "fig9", "--policy", f"learned:{SHIPPED}", "--episodes", "1"),
                *("--workers", "1", "--out", "run", "--quiet", "--no-gif"),
            ],
        ),
    ],
)
def test_entry_points_name_the_extra_to_install(module: str, args: list[str], tmp_path: Path) -> None:
    result = run_module(module, *args, cwd=tmp_path)
    assert result.returncode == 2, result.stderr
    assert INSTALL_HINT in result.stderr and "'training' extra" in result.stderr
    assert "Traceback" not in result.stderr
    assert not (tmp_path / "run").exists()


def test_the_package_imports_and_its_names_explain(tmp_path: Path) -> None:
    code = f"""
import training
from training import LearnedPolicy
from baselines.policies import make_policy
import tracking_env
try:
    training.MultiAgentVecEnv
except ModuleNotFoundError as err:
    print("vec:", err)
try:
    make_policy("learned:{SHIPPED}", tracking_env.parallel_env())
except ValueError as err:
    print("policy:", err)
"""
    result = run_blocked(code, cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    lines = result.stdout.splitlines()
    assert lines[0].startswith("vec: training.MultiAgentVecEnv needs the 'training' extra")
    assert lines[1].startswith("policy: a learned policy needs the 'training' extra")
    assert all(INSTALL_HINT in line for line in lines)
