"""``python -m training.train --backend rllib``: one tiny run, its outputs, and its model in the harness."""

from __future__ import annotations

import argparse
import csv
import json
import os
import shutil
from pathlib import Path

import pytest
import torch

from baselines.evaluate import main as evaluate_main
from baselines.outputs import MANIFEST, ResultsDir
from training.rllib import ray_address
from training.rllib_format import load_network
from training.rllib_policy import load_trusted_ray_checkpoint
from training.train import main as train_main

# 1 UAV + 1 UGV, 1 env runner with 1 copy, 16 env steps per iteration: 32 env-agent steps.
ARGV = [
    "--backend", "rllib", "--algo", "ppo", "--scenario", "fig9", "fig12", "--set", "duration_s=20",
    "--timesteps", "40", "--num-env-runners", "1", "--n-envs", "1", "--n-steps", "16",
    "--batch-size", "16", "--n-epochs", "1", "--eval-episodes", "1", "--quiet",
]  # fmt: skip


@pytest.fixture(scope="module")
def run(local_ray: None, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, str]:
    out = tmp_path_factory.mktemp("rllib") / "run"
    import contextlib
    import io

    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        assert train_main([*ARGV, "--out", str(out)]) == 0
    return out, printed.getvalue()


def test_the_run_writes_every_output_and_counts_whole_iterations(run: tuple[Path, str]) -> None:
    out, printed = run
    # 40 asked, 32 per iteration: 2 iterations, 64 steps.
    assert "trained 64 steps (asked for 40, whole iterations of 32)" in printed
    names = {p.name for p in out.iterdir()}
    assert names == {
        "policy.json", "policy.safetensors", "checkpoints", "run.json", "eval.csv", "returns.csv",
        "learning_curve.png", MANIFEST,
    }  # fmt: skip
    assert (out / "checkpoints" / "final" / "rllib_checkpoint.json").is_file()
    record = json.loads((out / "run.json").read_text())
    assert record["backend"] == "rllib" and record["finished"] is True
    assert record["timesteps_trained"] == 64 and record["num_env_runners"] == 1
    assert record["command"].startswith("python -m training.train --backend rllib")
    assert record["parameters"] == 251_270  # the SB3 backend's network: same encoder and heads
    with (out / "eval.csv").open() as handle:
        rows = list(csv.DictReader(handle))
    assert [int(r["timesteps"]) for r in rows] == [0, 64]  # start and end (eval-every 50,000)
    # The directory is a run of ours: a later run may replace it.
    ResultsDir.prepare(out).discard()


def test_extractor_settings_reach_the_rllib_network(local_ray: None, tmp_path: Path) -> None:
    out = tmp_path / "narrow"
    assert train_main([*ARGV, "--extractor", "cnn_dim=32", "--out", str(out)]) == 0
    net, settings = load_network(out)
    assert net.extractor_kwargs == {"cnn_dim": 32}
    assert settings["network"]["extractor"] == {"cnn_dim": 32}
    assert json.loads((out / "run.json").read_text())["features_extractor_kwargs"] == {"cnn_dim": 32}
    assert net.encoder.cnn_head[0].out_features == 32


def test_the_safe_copy_is_the_checkpoint_s_module(run: tuple[Path, str]) -> None:
    out, _ = run
    ours, settings = load_network(out)
    assert settings["training"]["timesteps_trained"] == 64
    ray_net = load_trusted_ray_checkpoint(out / "checkpoints" / "final")
    state = ray_net.state_dict()
    assert set(state) == set(ours.state_dict())
    for name, tensor in ours.state_dict().items():
        assert torch.equal(tensor, state[name]), name


def test_the_harness_evaluates_the_run_and_refuses_a_bare_checkpoint(
    run: tuple[Path, str], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out, _ = run
    common = [
        "--scenario",
        "fig9",
        "--set",
        "duration_s=20",
        "--episodes",
        "2",
        "--workers",
        "1",
        "--no-gif",
        "--quiet",
    ]
    lines: list[str] = []
    assert (
        evaluate_main(
            [*common, "--policy", f"learned:{out}", "--out", str(tmp_path / "ev")], echo=lines.append
        )
        == 0
    )
    with (tmp_path / "ev" / "episodes.csv").open() as handle:
        # The policy is recorded with its path relative to the working directory.
        assert [r["policy"] for r in csv.DictReader(handle)] == [f"learned:{os.path.relpath(out)}"] * 2
    bare = tmp_path / "bare"
    shutil.copytree(out / "checkpoints" / "final", bare)
    with pytest.raises(SystemExit) as stop:
        evaluate_main([*common, "--policy", f"learned:{bare}", "--out", str(tmp_path / "ev2")])
    assert stop.value.code == 2
    err = capsys.readouterr().err
    assert "Ray restores by unpickling" in err and f"learned+trust:{bare}" in err
    assert not (tmp_path / "ev2").exists()
    assert evaluate_main([*common, "--policy", f"learned+trust:{bare}", "--out", str(tmp_path / "ev3")]) == 0


def test_options_of_the_sb3_backend_and_foreign_directories_are_refused_first(tmp_path: Path, capsys) -> None:
    with pytest.raises(SystemExit) as stop:
        train_main([*ARGV, "--subprocess", "--out", str(tmp_path / "a")])
    assert (
        stop.value.code == 2
        and "--subprocess and --start-method are options of the sb3 backend" in capsys.readouterr().err
    )
    thesis = tmp_path / "thesis"
    thesis.mkdir()
    (thesis / "chapter1.tex").write_text("precious")
    with pytest.raises(SystemExit):
        train_main([*ARGV, "--out", str(thesis)])
    err = capsys.readouterr().err
    assert f"--out {thesis} is a non-empty directory (chapter1.tex) without our manifest" in err
    assert "refusing to replace it" in err
    assert [p.name for p in thesis.iterdir()] == ["chapter1.tex"]
    with pytest.raises(SystemExit):
        train_main([*ARGV, "--batch-size", "33", "--out", str(tmp_path / "b")])
    assert "batch_size=33 is out of range: allowed [2, n_steps x slots] = [2, 32]" in capsys.readouterr().err


def test_the_cluster_is_the_option_s_then_ray_address_s_else_a_local_ray(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.delenv("RAY_ADDRESS", raising=False)
    assert ray_address(argparse.Namespace(address=None)) is None
    monkeypatch.setenv("RAY_ADDRESS", "ray://head:10001")
    assert ray_address(argparse.Namespace(address=None)) == "ray://head:10001"
    assert ray_address(argparse.Namespace(address="auto")) == "auto"
