"""The training CLI at the door: every option checked before anything is built or written,
``--out`` guarded, a failed run leaving nothing half written, defaults in ``--help``."""

from __future__ import annotations

import argparse
import contextlib
import errno
import json
import math
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from training import train
from training.train import Hyperparameters, Range, build_parser, main

# 1 UAV + 1 UGV, 2 copies: 4 slots; n_steps 32 gives rollouts of 128 slot steps.
SMALL = ["--set", "duration_s=40", "--n-envs", "2", "--n-steps", "32", "--batch-size", "32", "--quiet"]


def run_cli(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str]:
    with pytest.raises(SystemExit) as exit_info:
        main(argv)
    return int(exit_info.value.code), capsys.readouterr().err


@pytest.mark.parametrize(
    ("option", "value", "allowed"),
    [
        ("--gamma", "5", "in (0, 1]"),
        ("--gamma", "0", "in (0, 1]"),
        ("--gae-lambda", "1.5", "in [0, 1]"),
        ("--learning-rate", "-1", "> 0"),
        ("--learning-rate", "nan", "> 0"),
        ("--clip-range", "0", "> 0"),
        ("--ent-coef", "-0.1", ">= 0"),
        ("--vf-coef", "inf", ">= 0"),
        ("--max-grad-norm", "0", "> 0"),
        ("--n-steps", "0", "an integer >= 1"),
        ("--n-epochs", "2.5", "an integer >= 1"),
        ("--batch-size", "1", "an integer >= 2"),
        ("--timesteps", "0", "an integer >= 1"),
        ("--n-envs", "-2", "an integer >= 1"),
        ("--seed", "-1", "an integer in [0, 4294967295]"),
        ("--eval-every", "0", "an integer >= 1"),
        ("--threads", "0", "an integer >= 1"),
    ],
)
def test_out_of_range_options_fail_at_the_door(
    option: str, value: str, allowed: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "run"
    argv = ["--timesteps", "100", "--out", str(out), *SMALL, option, value]
    code, err = run_cli(argv, capsys)
    assert code == 2
    assert f"argument {option}:" in err and value in err and allowed in err
    assert "Traceback" not in err
    assert not out.exists()


def test_a_batch_larger_than_a_rollout_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "run"
    code, err = run_cli(["--timesteps", "100", "--out", str(out), *SMALL, "--batch-size", "129"], capsys)
    assert code == 2
    assert "batch_size=129 is out of range: allowed [2, n_steps x slots] = [2, 128]" in err
    assert not out.exists()
    with pytest.raises(ValueError, match=r"gamma=5 is out of range: allowed a finite number in \(0, 1\]"):
        Hyperparameters(gamma=5)
    with pytest.raises(ValueError, match=r"n_steps=2\.0 is out of range: allowed an integer >= 1"):
        Hyperparameters(n_steps=2.0)  # type: ignore[arg-type]


def test_ranges() -> None:
    unit = Range(0.0, 1.0, low_open=True)
    assert 1.0 in unit and 0.5 in unit and 0.0 not in unit and math.nan not in unit and True not in unit
    assert 3 in Range(1, integer=True) and 3.0 not in Range(1, integer=True) and math.inf not in Range(0)
    assert str(unit) == "a finite number in (0, 1]" and str(Range(2, integer=True)) == "an integer >= 2"


def test_bad_configs_and_scenarios_fail_at_the_door(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "run"
    code, err = run_cli(["--timesteps", "100", "--out", str(out), "--scenario", "fig99"], capsys)
    assert code == 2 and "unknown scenario 'fig99'" in err
    code, err = run_cli(["--timesteps", "100", "--out", str(out), "--set", "duration_s=-5"], capsys)
    assert code == 2 and "duration_s" in err
    code, err = run_cli(
        [
            "--timesteps",
            "100",
            "--out",
            str(out),
            "--scenario",
            "fig9",
            "fig12",
            "--set",
            "n_uav=2",
            "--set",
            "fig=1",
        ],
        capsys,
    )
    assert code == 2 and "fig" in err
    assert not out.exists()


def test_every_option_shows_its_default_and_the_rounding_is_explained() -> None:
    parser = build_parser()
    for action in parser._actions:
        if isinstance(action, argparse._HelpAction):
            continue
        assert action.help is not None, action.dest
        assert "(default: %(default)s)" in action.help or "(required)" in action.help, action.dest
    text = parser.format_help()
    assert "(default: 0.99)" in text and "(default: maskable_ppo)" in text
    assert "rounded up to a whole number of rollouts" in " ".join(text.split())


def test_a_training_that_fails_midway_leaves_nothing(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    def fail(*args: object, **kwargs: object) -> None:
        raise RuntimeError("NaN logits")

    monkeypatch.setattr(train, "make_model", fail)
    out = tmp_path / "run"
    with pytest.raises(RuntimeError, match="NaN logits"):
        main(["--timesteps", "100", "--out", str(out), *SMALL])
    assert list(tmp_path.iterdir()) == []


def test_a_foreign_out_directory_is_refused_untouched(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    (tmp_path / "chapter1.tex").write_text("precious")
    code, err = run_cli(["--timesteps", "100", "--out", str(tmp_path), *SMALL], capsys)
    assert code == 2 and r"is a non-empty directory (chapter1.tex) without our manifest" in err
    assert [p.name for p in tmp_path.iterdir()] == ["chapter1.tex"]


# --------------------------------------------------------------------------- --out, whatever happens


@pytest.fixture(scope="module")
def finished_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A finished tiny run (trained once for the module; copy it, times kept, before changing it)."""
    out = tmp_path_factory.mktemp("finished") / "run0"
    assert main(["--timesteps", "100", "--out", str(out), *SMALL]) == 0
    return out


def copy_run(run: Path, to: Path) -> Path:
    """``run`` copied to ``to`` with its files' modification times (as ``cp -a`` does)."""
    shutil.copytree(run, to, copy_function=shutil.copy2)
    return to


def tree(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def test_a_second_run_keeps_a_users_files_inside_the_first_runs_folder(
    finished_run: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = copy_run(finished_run, tmp_path / "run0")
    (out / "checkpoints").mkdir(exist_ok=True)
    (out / "checkpoints" / "my_best_model.zip").write_bytes(b"the user's model")
    (out / "tb" / "mynotes").mkdir(parents=True)
    (out / "tb" / "mynotes" / "important.txt").write_text("the user's notes")
    before = tree(out)
    code, err = run_cli(["--timesteps", "100", "--out", str(out), *SMALL], capsys)
    assert code == 2
    assert "holding files we did not write (checkpoints/my_best_model.zip, tb/mynotes/" in err
    assert tree(out) == before and sorted(p.name for p in tmp_path.iterdir()) == ["run0"]
    # --overwrite moves the earlier run aside whole, the user's files with it.
    assert main(["--timesteps", "100", "--out", str(out), "--overwrite", *SMALL]) == 0
    (aside,) = [p for p in tmp_path.iterdir() if p.name != "run0"]
    assert aside.name.startswith("run0.old-") and tree(aside) == before
    assert (out / "policy.json").is_file() and not (out / "tb" / "mynotes").exists()


def test_a_previous_run_nobody_changed_is_replaced(finished_run: Path, tmp_path: Path) -> None:
    out = copy_run(finished_run, tmp_path / "run0")
    before = json.loads((out / "run.json").read_text())
    assert main(["--timesteps", "100", "--out", str(out), "--seed", "1", *SMALL]) == 0
    after = json.loads((out / "run.json").read_text())
    assert (before["seed"], after["seed"]) == (0, 1)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run0"]


def refuse_to_train(monkeypatch: pytest.MonkeyPatch) -> None:
    def built(*args: object, **kwargs: object) -> None:
        raise AssertionError("the run started although --out was refused")

    monkeypatch.setattr(train, "make_model", built)
    monkeypatch.setattr(train, "make_vec_env", built)


def test_out_of_the_current_directory_is_refused_before_anything_runs(
    finished_run: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    refuse_to_train(monkeypatch)
    empty = tmp_path / "empty"
    empty.mkdir()
    previous = copy_run(finished_run, tmp_path / "run0")
    before = tree(previous)
    for here in (empty, previous):
        monkeypatch.chdir(here)
        for out in (".", str(here), ".."):
            code, err = run_cli(["--timesteps", "100", "--out", out, *SMALL], capsys)
            assert code == 2 and "is the current directory or holds it" in err, err
    assert list(empty.iterdir()) == [] and tree(previous) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["empty", "run0"]


def no_space(*args: object, **kwargs: object) -> None:
    raise OSError(errno.ENOSPC, "No space left on device", "returns.csv")


def test_a_disk_that_fills_says_one_line_and_keeps_the_previous_run(
    finished_run: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    out = copy_run(finished_run, tmp_path / "run0")
    before = tree(out)
    monkeypatch.setattr(train, "write_csv", no_space)
    capsys.readouterr()
    assert main(["--timesteps", "100", "--out", str(out), *SMALL]) == 1
    (line,) = capsys.readouterr().err.splitlines()
    assert line.startswith("no space left on the device writing returns.csv: ")
    assert re.search(r"the output had reached \d+\.\d MiB when the disk filled", line)
    assert line.endswith(f"{out} is as it was")
    assert tree(out) == before and sorted(p.name for p in tmp_path.iterdir()) == ["run0"]


def test_a_disk_already_full_says_one_line_before_anything_runs(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    from baselines import outputs

    refuse_to_train(monkeypatch)
    monkeypatch.setattr(outputs, "_write_manifest", no_space)
    out = tmp_path / "run"
    assert main(["--timesteps", "100", "--out", str(out), *SMALL]) == 1
    (line,) = capsys.readouterr().err.splitlines()
    assert line.startswith(f"--out {out} cannot be written: no space left on the device of {tmp_path}")
    assert list(tmp_path.iterdir()) == []


def test_a_second_training_into_a_busy_out_is_refused_naming_the_first(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    from baselines.outputs import ResultsDir

    refuse_to_train(monkeypatch)
    out = tmp_path / "run"
    with ResultsDir.prepare(out, command=["python", "-m", "training.train", "--seed", "100"]):
        code, err = run_cli(["--timesteps", "100", "--out", str(out), "--seed", "200", *SMALL], capsys)
    assert code == 2
    assert f"--out {out} is being written by process {os.getpid()} on " in err and "--seed 100" in err
    assert list(tmp_path.iterdir()) == []


def _sigint_as_default() -> None:
    """In the child before it runs: SIGINT back to its default action."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


@pytest.mark.parametrize(
    ("signum", "code", "message"),
    [(signal.SIGTERM, 143, "stopped by SIGTERM"), (signal.SIGINT, 130, "stopped by an interrupt")],
    ids=["sigterm", "ctrl-c"],
)
def test_a_signal_stops_a_subprocess_training_with_one_line_and_its_exit_code(
    tmp_path: Path, signum: int, code: int, message: str
) -> None:
    """SIGTERM to the trainer, or Ctrl-C (SIGINT to its whole process group, the env copies'
    processes included): one line, the signal's exit code, no traceback, nothing left."""
    out = tmp_path / "run"
    argv = ["--timesteps", "1000000", "--out", str(out), "--subprocess", *SMALL]
    trainer = subprocess.Popen(
        [sys.executable, "-m", "training.train", *argv],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
        # Ctrl-C reaches the trainer as from a terminal, whatever this process inherited (a shell
        # starts its background jobs with SIGINT ignored, and an ignored signal stays ignored).
        preexec_fn=_sigint_as_default,
        cwd=Path(__file__).resolve().parents[2],
    )
    try:
        deadline = time.monotonic() + 120
        # TensorBoard's folder appears in the staging when the learning starts.
        while not any(tmp_path.glob(".run.tracking-env-staging-*/tb/*")):
            assert trainer.poll() is None, trainer.communicate()
            assert time.monotonic() < deadline, "the training did not start"
            time.sleep(0.1)
        time.sleep(1.0)
        if signum == signal.SIGINT:
            os.killpg(trainer.pid, signal.SIGINT)
        else:
            trainer.send_signal(signal.SIGTERM)
        # The env copies may still be compiling their kernels (a fresh checkout, a loaded machine):
        # the trainer ends once they have stopped.
        _, err = trainer.communicate(timeout=300)
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(trainer.pid, signal.SIGKILL)
    assert trainer.returncode == code, err
    assert err.splitlines() == [f"{message}: no run written, {out} is as it was"], err
    assert list(tmp_path.iterdir()) == []
