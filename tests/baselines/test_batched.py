"""Observation-only policies on batched worlds give exactly the one-at-a-time episodes."""

from __future__ import annotations

import csv
import dataclasses
from pathlib import Path

import numpy as np
import pytest

import tracking_env
from baselines.batched import can_batch, run_episodes
from baselines.evaluate import main, run_episode
from baselines.policies import AuctionPlanner, RandomPolicy, make_policy
from baselines.provenance import portable_value
from tracking_env.config import make_config

MODEL = Path(__file__).resolve().parents[2] / "training" / "models" / "mppo_mixed_dagger_ppo"


def _assert_same(batched, single) -> None:
    for mine, theirs in zip(batched, single, strict=True):
        for field in dataclasses.fields(theirs):
            a, b = getattr(mine, field.name), getattr(theirs, field.name)
            if isinstance(b, np.ndarray):
                assert a.dtype == b.dtype and np.array_equal(a, b), field.name
            else:
                assert a == b, field.name


@pytest.mark.parametrize(("n_uav", "n_ugv", "capture"), [(1, 1, 0.0), (2, 1, 0.0), (1, 2, 15.0)])
def test_random_episodes_on_batched_worlds_are_the_single_envs(
    n_uav: int, n_ugv: int, capture: float
) -> None:
    # fig12 shortened; with a capture radius some worlds end early (by termination) while
    # others go on, and their records must stop where the single env's do.
    config = make_config("fig12", n_uav=n_uav, n_ugv=n_ugv, duration_s=80.0, capture_radius_m=capture)
    seeds = [11, 12, 13, 14, 15]
    single = tracking_env.parallel_env(config=config)
    policy = RandomPolicy(single)
    expected = [run_episode(single, policy, seed) for seed in seeds]
    venv = tracking_env.vector_env(num_envs=len(seeds), config=config)
    records = run_episodes(venv, RandomPolicy(single), seeds)
    _assert_same(records, expected)
    if capture:
        assert len({len(r.joint_pd) for r in records}) > 1, "some world should end early"


@pytest.mark.parametrize("spec", ["random", "learned"])
def test_the_default_format_gives_the_dict_formats_episodes(spec: str) -> None:
    """Our observation-only policies read any format: on the flat default they play, one at a time
    and batched, exactly the episodes they play on the "dict" format (the evaluation's numbers do
    not depend on the format)."""
    if spec == "learned":
        pytest.importorskip("torch")
        spec = f"learned:{MODEL}"
    config = make_config("fig12", n_uav=2, n_ugv=1, duration_s=40.0)
    seeds = [3, 4, 5]
    plain = tracking_env.parallel_env(config=config, observation="dict")
    expected = [run_episode(plain, make_policy(spec, plain), seed) for seed in seeds]
    flat = tracking_env.parallel_env(config=config)
    assert flat.observation_format == "flat"
    _assert_same([run_episode(flat, make_policy(spec, flat), seed) for seed in seeds], expected)
    venv = tracking_env.vector_env(num_envs=len(seeds), config=config, observation="flat")
    _assert_same(run_episodes(venv, make_policy(spec, flat), seeds), expected)


def test_planners_and_mismatched_seeds_are_refused() -> None:
    env = tracking_env.parallel_env(scenario="fig12")
    venv = tracking_env.vector_env(num_envs=2, scenario="fig12")
    planner = AuctionPlanner(env, horizon=1)
    assert not can_batch(planner) and can_batch(RandomPolicy(env))
    with pytest.raises(ValueError, match="AuctionPlanner reads the env's state"):
        run_episodes(venv, planner, [0, 1])
    with pytest.raises(ValueError, match="3 seeds for 2 worlds"):
        run_episodes(venv, RandomPolicy(env), [0, 1, 2])


def _rows(path: Path) -> list[dict[str, str]]:
    with open(path) as f:
        return [{k: v for k, v in row.items() if k != "wall_s"} for row in csv.DictReader(f)]


def test_the_cli_gives_the_same_csv_batched_or_not(tmp_path: Path) -> None:
    # The shipped learned policy is batched too (the suite runs with the training extra).
    policies = ["random", f"learned:{MODEL}"]
    argv = ["--scenario", "fig12", "--policy", *policies, "--episodes", "6", "--set", "duration_s=40"]
    argv += ["--no-gif", "--quiet"]
    main([*argv, "--workers", "1", "--batch-worlds", "1", "--out", str(tmp_path / "one")])
    main([*argv, "--workers", "2", "--batch-worlds", "4", "--out", str(tmp_path / "batched")])
    one, batched = _rows(tmp_path / "one" / "episodes.csv"), _rows(tmp_path / "batched" / "episodes.csv")
    assert len(one) == 12 and one == batched
    # The learned policy's spec is recorded with its path relative to where the command ran.
    assert [row["policy"] for row in batched] == ["random"] * 6 + [portable_value(f"learned:{MODEL}")] * 6
    assert [row["seed"] for row in batched] == [str(s) for s in range(6)] * 2


def test_bad_batch_sizes_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exit_info:
        main(["--batch-worlds", "0", "--quiet", "--out", str(tmp_path / "out")])
    assert exit_info.value.code == 2
    assert "--batch-worlds=0 must be at least 1" in capsys.readouterr().err
