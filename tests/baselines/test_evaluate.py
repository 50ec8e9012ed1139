"""The Monte-Carlo evaluation CLI end to end, with tiny budgets in temporary directories."""

from __future__ import annotations

import contextlib
import csv
import json
import math
import os
import re
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from PIL import Image

import tracking_env
from baselines import evaluate, plots, runners
from baselines.evaluate import Group, main, make_groups, run_episode, write_outputs
from baselines.metrics import EpisodeRecord, episode_metrics, summarize
from baselines.policies import PlannerOptions, RandomPolicy
from tracking_env.config import make_config

COLUMNS = [
    "scenario",
    "sweep_value",
    "policy",
    "seed",
    "first_detection_s",
    "censored",
    "detected",
    "duration_s",
    "rho_percent",
    "rho_after_detection_percent",
    "mean_joint_pd",
    "wall_s",
]


@pytest.fixture(autouse=True)
def fresh_worker_cache(monkeypatch: pytest.MonkeyPatch) -> None:
    """Every test starts with no env or policy kept from another test."""
    monkeypatch.setattr(evaluate, "_WORKER_CACHE", {})


def run(argv: list[str]) -> list[str]:
    """``main(argv)`` with the printed lines collected."""
    lines: list[str] = []
    assert main([*argv, "--quiet"], echo=lines.append) == 0
    return lines


def read_csv(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as handle:
        return list(csv.DictReader(handle))


def metric_columns(rows: list[dict[str, str]]) -> list[dict[str, str]]:
    return [{k: v for k, v in row.items() if k != "wall_s"} for row in rows]


def leftovers(parent: Path, name: str) -> list[str]:
    """Entries of ``parent`` that belong to an output ``name`` or its staging directory."""
    return sorted(p.name for p in parent.iterdir() if p.name == name or p.name.startswith(f".{name}."))


# --------------------------------------------------------------------------- end to end


def test_fig6_two_policies_write_every_output(tmp_path: Path) -> None:
    out = tmp_path / "fig6"
    argv = ["--scenario", "fig6", "--policy", "auction", "random", "--episodes", "2", "--workers", "1"]
    lines = run([*argv, "--set", "duration_s=20", "--out", str(out)])
    assert sorted(p.name for p in out.iterdir()) == [
        ".tracking_env_results.json",
        "episode.gif",
        "episodes.csv",
        "observed.png",
        "returns.png",
        "summary.json",
    ]
    manifest = json.loads((out / ".tracking_env_results.json").read_text())
    assert manifest["format"] == "tracking-env-results" and manifest["version"] == 2
    assert manifest["state"] == "complete"
    listed = ["episode.gif", "episodes.csv", "observed.png", "returns.png", "summary.json"]
    assert manifest["files"] == listed
    assert [manifest["file_stats"][name][0] for name in listed] == [
        (out / name).stat().st_size for name in listed
    ]
    assert manifest["command"][:3] == ["python", "-m", "baselines.evaluate"]
    # The output folder is recorded relative to the working directory.
    assert manifest["command"][3:] == [
        *argv,
        "--set",
        "duration_s=20",
        "--out",
        os.path.relpath(out),
        "--quiet",
    ]
    rows = read_csv(out / "episodes.csv")
    # 2 policies x 2 seeds; 20 s are 10 samples, one 20 s window.
    assert len(rows) == 4
    assert list(rows[0]) == [*COLUMNS, "observed_pct_w0"]
    assert [(r["policy"], r["seed"]) for r in rows] == [
        ("auction", "0"),
        ("auction", "1"),
        ("random", "0"),
        ("random", "1"),
    ]
    assert all(r["scenario"] == "fig6" and r["sweep_value"] == "" for r in rows)
    for r in rows:
        censored = r["censored"] == "True"
        assert censored == (r["first_detection_s"] == "")
        assert r["detected"] == ("0" if censored else "1")
        assert float(r["duration_s"]) == 20.0
        rho, observed = float(r["rho_percent"]), float(r["observed_pct_w0"])
        assert rho == pytest.approx(100.0 - observed, abs=0.01)
        assert 0.0 <= float(r["mean_joint_pd"]) <= 1.0

    summary = json.loads((out / "summary.json").read_text())
    groups = {(g["scenario"], g["sweep_value"], g["policy"]): g for g in summary["groups"]}
    assert set(groups) == {("fig6", None, "auction"), ("fig6", None, "random")}
    for (_, _, policy), group in groups.items():
        members = [r for r in rows if r["policy"] == policy]
        assert group["episodes"] == 2
        rho = group["rho_percent"]
        assert rho["mean"] == pytest.approx(np.mean([float(r["rho_percent"]) for r in members]))
        assert rho["ci95_low"] <= rho["mean"] <= rho["ci95_high"]
        detected = [r["first_detection_s"] != "" for r in members]
        assert group["detected_fraction"] == pytest.approx(np.mean(detected))
        assert group["censored_runs"] == detected.count(False)
        times = [float(r["first_detection_s"]) if r["first_detection_s"] else 20.0 for r in members]
        assert group["first_detection_restricted_s"]["mean"] == pytest.approx(np.mean(times))
        assert group["first_detection_restricted_s"]["restricted_to_s"] == 20.0
        assert len(group["observed_percent_per_window"]["mean"]) == 1

    for name in ("observed.png", "returns.png"):
        with Image.open(out / name) as image:
            assert image.format == "PNG" and image.width > 100
    with Image.open(out / "episode.gif") as gif:
        assert gif.format == "GIF"
        assert gif.n_frames == 11  # the reset and the 10 steps

    header, *body, footer = lines[0].splitlines() + lines[1:]
    assert header.split()[:3] == ["scenario", "sweep", "policy"]
    assert [b.split()[:2] for b in body] == [["fig6", "auction"], ["fig6", "random"]]
    assert footer.startswith("4 episodes in ") and str(out) in footer


def test_sweep_writes_one_group_per_value_and_the_sweep_plot(tmp_path: Path) -> None:
    out = tmp_path / "fig13"
    argv = ["--scenario", "fig13", "--policy", "auction", "--episodes", "1", "--workers", "1"]
    run([*argv, "--sweep", "0", "100", "--set", "duration_s=20", "--no-gif", "--out", str(out)])
    assert sorted(p.name for p in out.iterdir()) == [
        ".tracking_env_results.json",
        "episodes.csv",
        "observed.png",
        "returns.png",
        "summary.json",
        "sweep.png",
    ]
    rows = read_csv(out / "episodes.csv")
    assert [(r["scenario"], r["sweep_value"], r["policy"]) for r in rows] == [
        ("fig13", "0.0", "auction"),
        ("fig13", "100.0", "auction"),
    ]
    summary = json.loads((out / "summary.json").read_text())
    assert [(g["sweep_value"], g["episodes"]) for g in summary["groups"]] == [(0.0, 1), (100.0, 1)]
    with Image.open(out / "sweep.png") as image:
        assert image.format == "PNG"


def test_sweep_values_set_every_building_height() -> None:
    groups = make_groups(["fig13"], ["auction", "random"], {"duration_s": 20}, [0.0, 100.0])
    assert [(g.sweep_value, g.policy) for g in groups] == [
        (0.0, "auction"),
        (0.0, "random"),
        (100.0, "auction"),
        (100.0, "random"),
    ]
    for g in groups:
        assert g.config.city.height_min_m == g.config.city.height_max_m == g.sweep_value
        assert g.config.duration_s == 20.0
    default = make_groups(["fig14"], ["auction"], {}, None)
    assert [g.config.city.density for g in default] == pytest.approx([k / 6 for k in range(1, 7)])


def test_two_workers_give_the_same_episodes_as_one(tmp_path: Path) -> None:
    argv = ["--scenario", "fig12", "--policy", "auction", "random", "--episodes", "3"]
    argv += ["--seed", "5", "--set", "duration_s=40", "--no-gif"]
    run([*argv, "--workers", "1", "--out", str(tmp_path / "one")])
    evaluate._WORKER_CACHE.clear()
    run([*argv, "--workers", "2", "--out", str(tmp_path / "two")])
    one = read_csv(tmp_path / "one" / "episodes.csv")
    two = read_csv(tmp_path / "two" / "episodes.csv")
    assert len(one) == 6
    assert metric_columns(one) == metric_columns(two)
    # The seeds do differ: fig12 starts vehicles and target at random.
    assert len({r["mean_joint_pd"] for r in one}) > 1


def test_run_episode_records_what_the_env_reports() -> None:
    env = tracking_env.parallel_env(scenario="fig12", max_cycles=60)
    record = run_episode(env, RandomPolicy(env), seed=4)
    assert len(record.observed) == len(record.joint_pd) == 60
    assert record.vehicle_pd.shape == (60, 2)
    assert record.agents == ("uav_0", "ugv_0")
    # Replay the same seeds by hand.
    policy = RandomPolicy(env)
    observations, infos = env.reset(seed=4)
    policy.reset(4)
    first_at_reset = next(iter(infos.values()))["first_detection_s"]
    observed, detected = [], []
    while env.agents:
        observations, _, _, _, infos = env.step(policy.act(observations))
        info = next(iter(infos.values()))
        observed.append(info["observed"])
        detected.append(bool(info["detected"].any()))
    np.testing.assert_array_equal(record.observed, observed)
    np.testing.assert_array_equal(record.detected, detected)
    if math.isfinite(first_at_reset):
        assert record.first_detection_s == 0.0
    elif any(detected):
        assert record.first_detection_s == pytest.approx(2.0 * (1 + int(np.argmax(detected))))
    else:
        assert record.first_detection_s is None


# --------------------------------------------------------------------------- interruption


def test_an_interrupted_write_leaves_no_output_and_no_staging(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    def interrupt(*args: Any, **kwargs: Any) -> None:
        raise KeyboardInterrupt

    monkeypatch.setattr(plots, "observed_plot", interrupt)
    out = tmp_path / "new" / "results"
    argv = ["--scenario", "fig6", "--policy", "random", "--episodes", "2", "--workers", "1"]
    assert main([*argv, "--set", "duration_s=20", "--out", str(out), "--quiet"]) == 130
    # Neither the results nor the parent created for them are left.
    assert list(tmp_path.iterdir()) == []


def test_an_interrupted_run_keeps_the_previous_results(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    out = tmp_path / "results"
    argv = ["--scenario", "fig6", "--policy", "random", "--episodes", "1", "--workers", "1"]
    run([*argv, "--set", "duration_s=20", "--no-gif", "--out", str(out)])
    before = {p.name: p.read_bytes() for p in out.iterdir()}

    def interrupt(*args: Any, **kwargs: Any) -> None:
        raise KeyboardInterrupt

    monkeypatch.setattr(plots, "episode_gif", interrupt)
    assert main([*argv, "--set", "duration_s=20", "--out", str(out), "--quiet"]) == 130
    assert leftovers(tmp_path, "results") == ["results"]
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before


@pytest.mark.parametrize(
    ("runner", "batch_worlds", "episodes"),
    [("run_episode", "1", "3"), ("run_episodes", "3", "6")],
    ids=["one at a time", "batched"],
)
def test_an_interrupt_during_the_episodes_writes_nothing(
    runner: str, batch_worlds: str, episodes: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    calls = []
    real = getattr(evaluate, runner)

    def second_call_interrupted(*args: Any, **kwargs: Any) -> Any:
        calls.append(args)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(*args, **kwargs)

    monkeypatch.setattr(evaluate, runner, second_call_interrupted)
    out = tmp_path / "results"
    argv = ["--scenario", "fig6", "--policy", "random", "--episodes", episodes, "--workers", "1"]
    argv += ["--batch-worlds", batch_worlds, "--set", "duration_s=20", "--out", str(out), "--quiet"]
    assert main(argv) == 130
    assert len(calls) == 2
    assert leftovers(tmp_path, "results") == []


# --------------------------------------------------------------------------- bad options


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--scenario", "fig99"], r"unknown scenario\(s\) \['fig99'\]"),
        (["--policy", "auction", "nope"], r"policy='nope' is not known"),
        (["--scenario", "fig9", "--policy", "centralized", "--set", "n_uav=2"], r"1,953,125 joint paths"),
        (["--episodes", "0"], r"--episodes=0 must be at least 1"),
        (["--workers", "0"], r"--workers=0 must be at least 1"),
        (["--horizon", "0"], r"--horizon=0 must be at least 1"),
        (["--horizon", "1.5"], r"argument --horizon: invalid int value: '1.5'"),
        (["--tie-break", "last"], r"argument --tie-break: invalid choice: 'last'"),
        (["--tie-tolerance", "-0.1"], r"--tie-tolerance=-0.1 must be a finite number >= 0"),
        (["--tie-tolerance", "nan"], r"--tie-tolerance=nan must be a finite number >= 0"),
        (["--set", "n_uav"], r"--set 'n_uav': expected PATH=VALUE"),
        (["--set", "nosuch=1"], r"unknown config key\(s\) \['nosuch'\]"),
        (["--set", "n_uav=99"], r"n_uav=99 is not allowed"),
        (["--seed", "-1"], r"--seed=-1 must be at least 0"),
        (["--set", "uav=5"], r"--set uav=5: uav is a config section, not a value; set one of its fields"),
        (["--set", "grid=[49,49]"], r"--set grid=\[49, 49\]: grid is a config section, not a value"),
        (["--set", "nonsense=1"], r"unknown config key\(s\) \['nonsense'\]: allowed keys are \['belief'"),
        (["--set", "duration_s.x=3"], r"--set duration_s.x=…: duration_s is a value, not a config section"),
        (["--set", "uav.nosuch=3"], r"unknown uav key\(s\) \['nosuch'\]"),
        (["--set", "uav.speed_mps=-3"], r"uav.speed_mps=-3 is not allowed: expected a number in"),
        (["--scenario", "fig13", "--sweep", "-5"], r"city.height_min_m=-5.0 is not allowed"),
        (["--window-s", "0"], r"--window-s=0.0 must be a finite number of seconds > 0"),
        (["--window-s", "1e4"], r"--window-s=10000.0 must be at most the shortest episode, 1000 s"),
    ],
)
def test_bad_command_lines_exit_2_naming_the_problem(
    extra: list[str], message: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    argv = ["--scenario", "fig9", "--episodes", "1", "--workers", "1", "--out", str(tmp_path / "out")]
    with pytest.raises(SystemExit) as exit_info:
        main([*argv, *extra, "--quiet"])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert err.startswith("usage: python -m baselines.evaluate")
    assert re.search(message, err), err
    assert "Traceback" not in err
    assert leftovers(tmp_path, "out") == []


def test_help_shows_every_default(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exit_info:
        main(["--help"])
    assert exit_info.value.code == 0
    text = capsys.readouterr().out
    options = re.findall(r"^  (--[a-z-]+)", text, flags=re.MULTILINE)
    assert options == [
        "--scenario",
        "--policy",
        "--episodes",
        "--seed",
        "--workers",
        "--out",
        "--overwrite",
        "--horizon",
        "--tie-break",
        "--tie-tolerance",
        "--window-s",
        "--sweep",
        "--set",
        "--no-gif",
        "--quiet",
        "--batch-worlds",
        "--backend",
    ]
    # Each option's help, up to the next option, names its default (or that it is required).
    blocks = re.split(r"^  (?=--[a-z])", text.split("options:", 1)[1], flags=re.MULTILINE)[1:]
    assert len(blocks) == len(options)
    for block in blocks:
        flat = " ".join(block.split())
        assert "(default: " in flat or "(required" in flat, flat
    assert "fig9 100" in text and "fig6 1" in text
    assert "OUT.old-<UTC time>" in text and ".tracking_env_results.json" in text


# --------------------------------------------------------------------------- --out at the door


def no_episode_may_run(monkeypatch: pytest.MonkeyPatch) -> None:
    def refuse(*args: Any, **kwargs: Any) -> None:
        raise AssertionError("an episode or the warm-up ran before --out was checked")

    monkeypatch.setattr(evaluate, "warm_up", refuse)
    monkeypatch.setattr(evaluate, "run_episode", refuse)


@pytest.mark.parametrize(
    "kind", ["file", "under a file", "foreign dir", "read-only parent", "uncreatable parent"]
)
def test_an_unusable_out_exits_2_before_any_episode_and_touches_nothing(
    kind: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    no_episode_may_run(monkeypatch)
    out = tmp_path / "out"
    if kind == "file":
        out.write_text("thesis")
        message = rf"--out {out} is a file: refusing to replace it"
    elif kind == "under a file":
        out.write_text("thesis")
        out = out / "results"
        message = rf"--out {out} cannot be created: {out.parent} is a file, not a directory"
    elif kind == "foreign dir":
        out.mkdir()
        (out / "thesis.tex").write_text("chapter 1")
        message = r"is a non-empty directory \(thesis.tex\) without our manifest .*--overwrite"
    else:
        # Root may write anywhere, so a read-only directory is what os.access says.
        real = os.access
        monkeypatch.setattr(os, "access", lambda p, mode, **kw: Path(p) != tmp_path and real(p, mode, **kw))
        if kind == "uncreatable parent":
            out = tmp_path / "missing" / "out"
            message = rf"--out {out} cannot be created: {tmp_path} is not writable"
        else:
            message = rf"--out {out} cannot be written: {tmp_path} is not writable"
    before = sorted((str(p), p.is_file() and p.read_text()) for p in tmp_path.rglob("*"))
    argv = ["--scenario", "fig6", "--episodes", "1", "--workers", "1", "--out", str(out), "--quiet"]
    with pytest.raises(SystemExit) as exit_info:
        main(argv)
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert re.search(message, err), err
    assert sorted((str(p), p.is_file() and p.read_text()) for p in tmp_path.rglob("*")) == before


def test_overwrite_moves_a_foreign_directory_aside_and_deletes_nothing(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "out"
    out.mkdir()
    (out / "thesis.tex").write_text("chapter 1")
    argv = ["--scenario", "fig6", "--policy", "random", "--episodes", "1", "--workers", "1", "--no-gif"]
    run([*argv, "--set", "duration_s=20", "--out", str(out), "--overwrite"])
    (aside,) = [p for p in tmp_path.iterdir() if p.name != "out"]
    assert re.fullmatch(r"out\.old-\d{8}T\d{6}Z", aside.name)
    assert (aside / "thesis.tex").read_text() == "chapter 1"
    assert (out / "episodes.csv").exists() and not (out / "thesis.tex").exists()
    assert f"moved what was at {out} to {aside}" in capsys.readouterr().err
    # Our results are replaced without --overwrite, and without another move aside.
    run([*argv, "--set", "duration_s=20", "--out", str(out)])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out", aside.name]


def test_stale_staging_of_a_killed_run_is_removed(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    stale = tmp_path / f".out.tracking-env-staging-{dead.pid}-abc"
    stale.mkdir()
    (stale / ".tracking_env_results.json").write_text(
        json.dumps({"format": "tracking-env-results", "version": 1, "state": "staging", "files": []})
    )
    (stale / "episodes.csv").write_text("half written")
    argv = ["--scenario", "fig6", "--policy", "random", "--episodes", "1", "--workers", "1", "--no-gif"]
    run([*argv, "--set", "duration_s=20", "--out", str(tmp_path / "out")])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]
    assert f"removed {stale.name}, the staging of an interrupted run" in capsys.readouterr().err


# --------------------------------------------------------------------------- workers and warm-up


def test_workers_are_capped_at_the_episode_count(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    asked: list[int] = []
    real = evaluate.run_jobs

    def spy(function: Any, jobs: Any, workers: int, **kwargs: Any) -> Any:
        asked.append(workers)
        return real(function, jobs, workers, **kwargs)

    spawned: list[int] = []

    class Recording(runners.ProcessPoolExecutor):
        def __init__(self, max_workers: int, **kwargs: Any) -> None:
            spawned.append(max_workers)
            super().__init__(max_workers=max_workers, **kwargs)

    monkeypatch.setattr(evaluate, "run_jobs", spy)
    monkeypatch.setattr(runners, "ProcessPoolExecutor", Recording)
    argv = ["--scenario", "fig6", "--policy", "random", "--episodes", "2", "--workers", "100", "--no-gif"]
    run([*argv, "--set", "duration_s=20", "--out", str(tmp_path / "out")])
    assert asked == [100] and spawned == [2]


def test_the_warm_up_runs_before_the_progress_bar(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["--scenario", "fig6", "--policy", "random", "--episodes", "1", "--workers", "1", "--no-gif"]
    assert main([*argv, "--set", "duration_s=20", "--out", str(tmp_path / "out")], echo=lambda _: None) == 0
    err = capsys.readouterr().err
    line = "preparing: compiling kernels and line-of-sight tables (first run only, ~1 min)\n"
    assert err.startswith(line), err
    assert "episodes:" in err[len(line) :]
    # The warm-up keeps one env and policy per group, which the episodes then reuse.
    assert len(evaluate._WORKER_CACHE) == 1


# --------------------------------------------------------------------------- known bugs


def test_a_second_run_in_the_same_process_uses_its_own_overrides(tmp_path: Path) -> None:
    argv = ["--scenario", "fig6", "--policy", "random", "--episodes", "1", "--workers", "1", "--no-gif"]
    run([*argv, "--set", "duration_s=20", "--out", str(tmp_path / "short")])
    run([*argv, "--set", "duration_s=40", "--out", str(tmp_path / "long")])
    long = read_csv(tmp_path / "long" / "episodes.csv")
    assert [k for k in long[0] if k.startswith("observed_pct_w")] == ["observed_pct_w0", "observed_pct_w1"]


def test_changing_the_team_size_of_a_scenario_with_fixed_starts() -> None:
    (group,) = make_groups(["fig6"], ["auction"], {"n_uav": 2}, None)
    assert group.config == make_config("fig6", n_uav=2)


def test_out_of_the_current_directory_deletes_no_unrelated_file(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    cwd = tmp_path / "cwd"
    cwd.mkdir()
    (cwd / "precious.txt").write_text("keep me")
    monkeypatch.chdir(cwd)
    argv = ["--scenario", "fig6", "--policy", "random", "--episodes", "1", "--workers", "1"]
    with contextlib.suppress(SystemExit):
        main([*argv, "--set", "duration_s=20", "--no-gif", "--quiet", "--out", "."])
    assert (cwd / "precious.txt").read_text() == "keep me"


def test_the_gif_shows_the_evaluated_planner_options(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    options: list[PlannerOptions | None] = []
    real = evaluate.build_policy

    def spy(spec: str, env: Any, planner: PlannerOptions | None = None) -> Any:
        options.append(planner)
        return real(spec, env, planner)

    monkeypatch.setattr(evaluate, "build_policy", spy)
    argv = ["--scenario", "fig6", "--policy", "auction", "--episodes", "1", "--workers", "1"]
    run(
        [
            *argv,
            "--horizon",
            "1",
            "--tie-break",
            "random",
            "--set",
            "duration_s=20",
            "--out",
            str(tmp_path / "out"),
        ]
    )
    assert (tmp_path / "out" / "episode.gif").exists()
    assert len(options) == 2  # the warm-up (whose policy the episode reuses), the GIF
    assert options == [PlannerOptions(1, "random", 0.0)] * 2


def test_random_tie_breaking_is_seeded_by_the_episode(tmp_path: Path) -> None:
    argv = [
        "--scenario",
        "fig9",
        "--policy",
        "auction",
        "greedy",
        "--episodes",
        "2",
        "--set",
        "duration_s=60",
    ]
    argv += ["--tie-break", "random", "--tie-tolerance", "1e-6", "--no-gif", "--quiet"]
    frames = []
    for workers, out in ((1, "a"), (2, "b")):
        run([*argv, "--workers", str(workers), "--out", str(tmp_path / out)])
        with open(tmp_path / out / "episodes.csv") as f:
            frames.append([{k: v for k, v in row.items() if k != "wall_s"} for row in csv.DictReader(f)])
    assert frames[0] == frames[1]
    assert len(frames[0]) == 4


def test_summary_json_is_strict_json_for_a_censored_group(tmp_path: Path) -> None:
    config = make_config("fig6", duration_s=20.0)
    n = 10
    censored = EpisodeRecord(
        dt_s=2.0,
        observed=np.zeros(n, dtype=bool),
        detected=np.zeros(n, dtype=bool),
        joint_pd=np.full(n, 0.1),
        vehicle_pd=np.full((n, 2), 0.05),
        first_detection_s=None,
        agents=("uav_0", "ugv_0"),
    )
    assert math.isnan(episode_metrics(censored)["rho_after_detection_percent"])
    group = Group("fig6", None, "random", config)
    write_outputs([(group, 0, censored, 0.1)], tmp_path / "out", gif=False)

    def refuse(token: str) -> None:
        raise ValueError(f"not JSON: {token}")

    json.loads((tmp_path / "out" / "summary.json").read_text(), parse_constant=refuse)


def test_the_sweep_plot_shows_t_s_both_ways(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    def stats(mean: float) -> dict[str, float]:
        return {"mean": mean, "ci95_low": mean - 1.0, "ci95_high": mean + 1.0}

    groups = [
        {
            "scenario": "fig13",
            "policy": "auction",
            "sweep_value": height,
            "first_detection_s": stats(detected),
            "first_detection_restricted_s": stats(restricted),
            "rho_percent": stats(rho),
        }
        for height, detected, restricted, rho in ((0.0, 15.0, 110.0, 50.0), (100.0, 30.0, 200.0, 90.0))
    ]
    figures: list[Any] = []
    monkeypatch.setattr(plots.plt, "close", figures.append)
    plots.sweep_plot(groups, tmp_path / "sweep.png")
    (figure,) = figures
    left, right = figure.axes

    def series(axis: Any) -> dict[str, list[float]]:
        return {bars.get_label(): list(bars.lines[0].get_ydata()) for bars in axis.containers}

    assert series(left) == {
        "fig13 auction: mean over detected runs": [15.0, 30.0],
        "fig13 auction: restricted mean, censored at run length": [110.0, 200.0],
    }
    assert series(right) == {"fig13 auction": [50.0, 90.0]}
    assert [t.get_text() for t in left.get_legend().get_texts()] == list(series(left))
    with Image.open(tmp_path / "sweep.png") as image:
        assert image.format == "PNG"


def test_the_results_table_prints_t_s_both_ways_and_the_censored_count() -> None:
    rows = [
        episode_metrics(r)
        for r in (record_with_first(10.0), record_with_first(20.0), record_with_first(None))
    ]
    summary = {"groups": [{"scenario": "fig13", "sweep_value": 40.0, "policy": "auction", **summarize(rows)}]}
    header, line = evaluate.results_table(summary).splitlines()
    assert header.split() == [
        "scenario",
        "sweep",
        "policy",
        "eps",
        "detected",
        "cens",
        "T_s",
        "det",
        "T_s",
        "rmst",
        "T_s",
        "med",
        "rho",
        "%",
        "rho|det",
        "%",
        "joint",
        "P_D",
    ]
    # 3 runs of 300 s: detected at 10 s and 20 s, one censored: mean 15 s, restricted 110 s.
    assert line.split()[:9] == ["fig13", "40", "auction", "3", "67%", "1", "15.0", "110.0", "15.0"]


def record_with_first(first: float | None, n: int = 150) -> EpisodeRecord:
    """A 300 s record (2 s steps), never observed, first detected at ``first``."""
    return EpisodeRecord(
        dt_s=2.0,
        observed=np.zeros(n, dtype=bool),
        detected=np.zeros(n, dtype=bool),
        joint_pd=np.full(n, 0.1),
        vehicle_pd=np.full((n, 2), 0.05),
        first_detection_s=first,
        agents=("uav_0", "ugv_0"),
    )


def one_episode_into(out: Path) -> tuple[list[str], dict[str, bytes]]:
    """Evaluate one short random episode into ``out``; the arguments (without ``--set`` and
    ``--out``) and the files written."""
    argv = ["--scenario", "fig6", "--policy", "random", "--episodes", "1", "--workers", "1", "--no-gif"]
    run([*argv, "--set", "duration_s=20", "--out", str(out)])
    return argv, {p.name: p.read_bytes() for p in out.iterdir()}


def test_a_file_added_to_out_during_the_run_keeps_both_sets(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "out"
    argv, before = one_episode_into(out)
    real = plots.observed_plot

    def user_writes_meanwhile(*args: Any, **kwargs: Any) -> None:
        (out / "notes.txt").write_text("mine")
        real(*args, **kwargs)

    monkeypatch.setattr(plots, "observed_plot", user_writes_meanwhile)
    assert main([*argv, "--set", "duration_s=40", "--out", str(out), "--quiet"], echo=lambda _: None) == 1
    assert {p.name: p.read_bytes() for p in out.iterdir()} == {**before, "notes.txt": b"mine"}
    (kept,) = [p for p in tmp_path.iterdir() if p.name != "out"]
    assert re.fullmatch(r"out\.new-\d{8}T\d{6}Z", kept.name)
    assert f"the results are in {kept}" in capsys.readouterr().err
    rows = read_csv(kept / "episodes.csv")
    assert [k for k in rows[0] if k.startswith("observed_pct_w")] == ["observed_pct_w0", "observed_pct_w1"]


def test_the_observed_window_is_an_option(tmp_path: Path) -> None:
    # 40 s episodes (20 steps of 2 s): 20 s windows give 2 values, 10 s windows 4, and the
    # 10 s values average back to the 20 s ones (each 20 s window is two 10 s windows).
    argv = ["--scenario", "fig9", "--policy", "random", "--episodes", "2", "--workers", "1", "--no-gif"]
    argv += ["--set", "duration_s=40"]
    run([*argv, "--out", str(tmp_path / "w20")])
    run([*argv, "--window-s", "10", "--out", str(tmp_path / "w10")])

    def windows(path: Path) -> list[list[float]]:
        rows = read_csv(path / "episodes.csv")
        return [[float(v) for k, v in row.items() if k.startswith("observed_pct_w")] for row in rows]

    coarse, fine = windows(tmp_path / "w20"), windows(tmp_path / "w10")
    assert [len(c) for c in coarse] == [2, 2] and [len(f) for f in fine] == [4, 4]
    for c, f in zip(coarse, fine, strict=True):
        # The CSV rounds to 0.01 %.
        np.testing.assert_allclose(c, [(f[0] + f[1]) / 2, (f[2] + f[3]) / 2], atol=0.011)


def test_the_returns_plot_shows_a_search() -> None:
    from baselines.evaluate import Group, showcase
    from baselines.metrics import EpisodeRecord

    def result(group: Group, seed: int, first: float | None) -> tuple:
        record = EpisodeRecord(
            dt_s=2.0,
            observed=np.array([False]),
            detected=np.array([False]),
            joint_pd=np.array([0.0]),
            vehicle_pd=np.zeros((1, 1)),
            first_detection_s=first,
            agents=("uav_0",),
        )
        return (group, seed, record, 0.0)

    config = make_config("fig9")
    auction, random = Group("fig9", None, "auction", config), Group("fig9", None, "random", config)
    results = [
        result(auction, 0, 0.0),
        result(auction, 1, None),
        result(auction, 2, 40.0),
        result(random, 0, 30.0),
    ]
    assert showcase(results)[1] == 2
    # A later group's search does not count; with none in the window the first episode is shown.
    assert showcase([results[0], results[1], results[3]])[1] == 0


# --------------------------------------------------------------------------- two writers, a full disk


def wait_for_file(path: Path, process: subprocess.Popen, timeout_s: float = 120.0) -> None:
    """Wait until ``path`` exists (while ``process`` runs)."""
    import time

    deadline = time.monotonic() + timeout_s
    while not path.exists():
        assert process.poll() is None, process.communicate()
        assert time.monotonic() < deadline, f"{path} did not appear"
        time.sleep(0.05)


def test_a_second_evaluation_into_the_same_out_is_refused_and_the_first_completes(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "out"
    argv = ["--scenario", "fig6", "--policy", "random", "--workers", "1", "--no-gif", "--quiet"]
    first = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "baselines.evaluate",
            *argv,
            "--episodes",
            "40",
            "--seed",
            "100",
            "--out",
            str(out),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=Path(__file__).resolve().parents[2],
    )
    try:
        wait_for_file(tmp_path / ".out.tracking-env-lock", first)
        with pytest.raises(SystemExit) as exit_info:
            main([*argv, "--episodes", "1", "--seed", "200", "--set", "duration_s=20", "--out", str(out)])
        assert exit_info.value.code == 2
        err = capsys.readouterr().err
        assert f"--out {out} is being written by process {first.pid} on " in err
        assert "--seed 100" in err and "wait for it to finish, or name another directory" in err
    finally:
        _, first_err = first.communicate(timeout=600)
    assert first.returncode == 0, first_err
    assert {row["seed"] for row in read_csv(out / "episodes.csv")} == {str(s) for s in range(100, 140)}
    assert leftovers(tmp_path, "out") == ["out"]


def no_space(path: Path) -> OSError:
    return OSError(28, "No space left on device", str(path))


def test_a_disk_that_fills_during_the_write_says_one_line_and_keeps_the_old_results(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "results"
    argv, before = one_episode_into(out)
    capsys.readouterr()

    def full(*args: Any, **kwargs: Any) -> None:
        raise no_space(tmp_path / ".results.tracking-env-staging-1-x" / "observed.png")

    monkeypatch.setattr(plots, "observed_plot", full)
    assert main([*argv, "--set", "duration_s=40", "--out", str(out), "--quiet"]) == 1
    (line,) = capsys.readouterr().err.splitlines()
    assert re.fullmatch(
        rf"no space left on the device writing .*observed\.png: \d+\.\d MiB free, and the output had reached "
        rf"\d+\.\d MiB when the disk filled \(it needs more than that\); {out} is as it was",
        line,
    )
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    assert leftovers(tmp_path, "results") == ["results"]


def test_a_disk_already_full_says_one_line_and_leaves_no_staging(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    from baselines import outputs

    def full(directory: Path, *args: Any) -> None:
        raise no_space(directory / ".tracking_env_results.json.tmp")

    monkeypatch.setattr(outputs, "_write_manifest", full)
    out = tmp_path / "results"
    argv = ["--scenario", "fig6", "--policy", "random", "--episodes", "1", "--workers", "1", "--no-gif"]
    assert main([*argv, "--out", str(out), "--quiet"]) == 1
    (line,) = capsys.readouterr().err.splitlines()
    assert line.startswith(f"--out {out} cannot be written: no space left on the device of {tmp_path} (")
    assert list(tmp_path.iterdir()) == []


def test_a_signal_once_the_run_is_done_exits_with_its_code_and_one_line(tmp_path: Path) -> None:
    """Ctrl-C while Python shuts down after a finished evaluation (joining pools, running exit
    handlers): exit code 130 and one line, not exit code 0 after a KeyboardInterrupt traceback."""
    out = tmp_path / "out"
    argv = ["--scenario", "fig6", "--policy", "random", "--episodes", "1", "--workers", "1", "--no-gif"]
    argv += ["--set", "duration_s=20", "--out", str(out), "--quiet"]
    script = (
        "import atexit, os, runpy, signal, sys, time\n"
        # Registered first, so it runs last: the interpreter is shutting down.
        "atexit.register(lambda: (os.kill(os.getpid(), signal.SIGINT), time.sleep(30)))\n"
        f"sys.argv = ['baselines.evaluate', *{argv!r}]\n"
        "runpy.run_module('baselines.evaluate', run_name='__main__')\n"
    )
    done = subprocess.run(
        [sys.executable, "-c", script],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=Path(__file__).resolve().parents[2],
    )
    assert done.returncode == 130, done.stderr
    assert done.stderr == "stopped by SIGINT while exiting: the evaluation had ended\n"
    assert read_csv(out / "episodes.csv")  # the results were in place before


def test_a_number_of_5000_digits_is_refused_naming_the_field(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "out"
    with pytest.raises(SystemExit) as exit_info:
        main(["--set", f"city.height_max_m={'9' * 5000}", "--out", str(out), "--quiet"])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert (
        "--set city.height_max_m=999999999999… (5,000 characters): a number of more digits than are read"
        in err
    )
    assert "Traceback" not in err and not out.exists()


def test_a_building_height_of_5000_digits_is_refused_naming_the_map(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "map.geojson"
    ring = [[0.0, 0.0], [0.0, 10.0], [10.0, 10.0], [10.0, 0.0], [0.0, 0.0]]
    feature = {
        "type": "Feature",
        "properties": {"height": "HEIGHT"},
        "geometry": {"type": "Polygon", "coordinates": [ring]},
    }
    text = json.dumps({"type": "FeatureCollection", "features": [feature]})
    path.write_text(text.replace('"HEIGHT"', "9" * 5000))
    out = tmp_path / "out"
    argv = [
        "--set",
        "city.layout=geojson",
        "--set",
        f"city.geojson_path={path}",
        "--out",
        str(out),
        "--quiet",
    ]
    with pytest.raises(SystemExit) as exit_info:
        main(argv)
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert f"GeoJSON map {path} is not readable JSON: Exceeds the limit (4300 digits)" in err, err
    assert not out.exists()
