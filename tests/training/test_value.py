"""Leaf values from rollouts: the recorded leaves, the targets, the fit, the model folder and the
``auction+value:DIR`` policy."""

from __future__ import annotations

import dataclasses
import json
import os
from collections.abc import Callable
from contextlib import AbstractContextManager
from pathlib import Path

import numpy as np
import pytest
import torch

from baselines.evaluate import main as evaluate_main
from baselines.leaf_value import LeafFeatures, ValueTarget
from baselines.policies import AuctionPlanner, make_policy
from tracking_env.distributions import heldout_configs
from tracking_env.env import UrbanTrackingEnv
from training.leaf_policy import load_leaf_value
from training.model_format import ModelFormatError
from training.value import check, fit, load_dataset, main, record, targets
from training.value_compare import TimedPolicy, compare, parse_spec
from training.value_model import LeafValue, ValueSettings

SHORT = {"duration_s": 30.0}  # 15 steps


@pytest.fixture(scope="module")
def leaves(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Two recorded episodes of the auction's leaves on the first two test cities, 30 s each."""
    out = tmp_path_factory.mktemp("value") / "leaves"
    record(2, 4, out, heldout="heldout:cities", progress=False, overrides=SHORT)
    return out


@pytest.fixture(scope="module")
def model(leaves: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("value") / "model"
    fit(
        [leaves],
        out,
        ValueTarget(steps=5, gamma=0.9),
        hidden=(8,),
        epochs=3,
        val_fraction=0.5,
        progress=False,
        leaf_weight=0.75,
    )
    return out


def test_the_recorded_leaves_are_where_the_vehicles_went_and_what_the_tree_saw(leaves: Path) -> None:
    arrays, info = load_dataset(leaves)
    n = info["horizon"]
    assert info["episodes"] == 2 and info["samples"] == 2 * (15 - n + 1)
    # Replay episode 0 (the first test city, seed 4) with the plain auction.
    env = UrbanTrackingEnv(config=heldout_configs("heldout:cities", SHORT)[0])
    observations, _ = env.reset(seed=4)
    planner = AuctionPlanner(env)
    positions, beliefs, winners, rewards = (
        [env.team_knowledge().vehicles],
        [env.team_knowledge().belief],
        [],
        [],
    )
    while env.agents:
        actions = planner.act(observations)
        winners.append([r.winner for r in planner.rounds])
        observations, step_rewards, *_ = env.step(actions)
        rewards.append(step_rewards["uav_0"])
        positions.append(env.team_knowledge().vehicles)
        beliefs.append(env.team_knowledge().belief)
    np.testing.assert_array_equal(arrays["rewards"][: arrays["offsets"][1]], np.float32(rewards))
    first = np.flatnonzero(arrays["episode"] == 0)
    for s in first:
        step = int(arrays["leaf_step"][s])
        order = winners[step - n]
        for k, agent in enumerate(order):
            i = env.possible_agents.index(agent)
            np.testing.assert_allclose(arrays["leaves"][s, k, :2], positions[step][i][:2], atol=1e-4)
            assert arrays["leaves"][s, k, 3] == (1.0 if agent.startswith("uav") else 0.0)
        # Round 1 sees the whole predicted belief; round 2 the part the winner's leaf misses.
        predicted = env.world.belief.predict(beliefs[step - n], n).sum(axis=0)
        assert arrays["mass"][s, 0].sum() == pytest.approx(predicted.sum(), rel=1e-5)
        winner = order[0]
        kind = "uav" if winner.startswith("uav") else "ugv"
        # The tree's P_D is that of a camera at the centre of the leaf's cell.
        grid = env.world.city.grid
        centre = grid.centre_of(
            *grid.cell_of(*(float(x) for x in positions[step][env.possible_agents.index(winner)][:2]))
        )
        r0, c0, window = env.world.sensors.pd_window(kind, float(centre[0]), float(centre[1]))
        miss = np.ones_like(predicted)
        rows, cols = predicted.shape
        for a in range(window.shape[0]):
            for b in range(window.shape[1]):
                if 0 <= r0 + a < rows and 0 <= c0 + b < cols:
                    miss[r0 + a, c0 + b] = 1.0 - window[a, b]
        assert arrays["mass"][s, 1].sum() == pytest.approx((predicted * miss).sum(), rel=1e-5)


def test_targets_sum_the_discounted_rewards_after_the_leaf_up_to_the_end() -> None:
    arrays = {
        "rewards": np.array([1.0, 2.0, 3.0, 4.0, 10.0, 20.0], dtype=np.float32),
        "offsets": np.array([0, 4, 6]),
        "episode": np.array([0, 0, 1]),
        "leaf_step": np.array([1, 3, 0]),
    }
    got = targets(arrays, ValueTarget(steps=2, gamma=0.5))
    # Leaf at step 1 of episode 0: rewards[1] + 0.5 rewards[2]; at step 3: rewards[3] alone (the end).
    np.testing.assert_allclose(got, [2.0 + 1.5, 4.0, 10.0 + 10.0])


def test_the_fitted_model_folder_loads_without_pickle_and_predicts_as_fitted(
    model: Path, leaves: Path, no_unpickling: Callable[[], AbstractContextManager[None]]
) -> None:
    names = sorted(p.name for p in model.iterdir())
    assert names == [
        ".tracking_env_results.json",
        "history.csv",
        "learning_curve.png",
        "value.json",
        "value.safetensors",
    ]
    settings = json.loads((model / "value.json").read_text())
    assert settings["target"] == {"steps": 5, "gamma": 0.9, "reward": "joint_pd"}
    assert settings["training"]["seed"] == 0 and settings["training"]["command"].startswith(
        "python -m training.value"
    )
    assert len(settings["training"]["history"]) == 3

    with no_unpickling():
        loaded = LeafValue.load(model)
    features = np.random.default_rng(0).random((7, LeafFeatures().size)).astype(np.float32)
    with torch.inference_mode():
        direct = loaded.net(torch.from_numpy(features)).double().numpy()
    np.testing.assert_allclose(loaded.predict(features), direct, rtol=1e-5, atol=1e-6)
    assert (loaded.predict(features) >= 0).all()
    figures = check(model, [leaves])
    assert figures["samples"] == load_dataset(leaves)[1]["samples"]
    assert sum(b["samples"] for b in figures["bins"]) == figures["samples"]


def test_a_changed_or_malformed_model_folder_is_refused(model: Path, tmp_path: Path) -> None:
    copy = tmp_path / "m"
    copy.mkdir()
    for name in ("value.json", "value.safetensors"):
        (copy / name).write_bytes((model / name).read_bytes())
    weights = bytearray((copy / "value.safetensors").read_bytes())
    weights[-1] ^= 1
    (copy / "value.safetensors").write_bytes(bytes(weights))
    with pytest.raises(ModelFormatError, match="does not match the sha256"):
        LeafValue.load(copy)
    settings = json.loads((model / "value.json").read_text())
    for change, message in [
        ({"format": "other"}, "'format' must be"),
        ({"format_version": 9}, "format_version 9"),
        (
            {"hidden": [8, 8]},
            r"tensor 'body.2.bias' is F32 of shape \[4\], the settings imply F32 of shape \[8\]",
        ),
        ({"hidden": [9]}, r"the settings imply F32 of shape \[9"),
        ({"hidden": [4096] * 16}, "more than the 100,000,000 a model may have"),
        ({"leaf_weight": -1}, "leaf_weight -1"),
        ({"target": {"steps": 0, "gamma": 1.0, "reward": "joint_pd"}}, "steps=0"),
    ]:
        (copy / "value.safetensors").write_bytes((model / "value.safetensors").read_bytes())
        (copy / "value.json").write_text(json.dumps({**settings, **change}))
        with pytest.raises(ModelFormatError, match=message):
            LeafValue.load(copy)
    with pytest.raises(FileNotFoundError, match=r"no value\.json"):
        LeafValue.load(tmp_path / "nothing")


def test_a_model_folder_is_read_within_bounds(model: Path, tmp_path: Path) -> None:
    """The shared readers of the policies' model folders: a FIFO is not opened for reading
    (it would block), an oversized or deeply nested settings file is refused unread."""
    copy = tmp_path / "m"
    copy.mkdir()
    (copy / "value.json").write_bytes((model / "value.json").read_bytes())
    os.mkfifo(copy / "value.safetensors")
    with pytest.raises(ModelFormatError, match="not a regular file"):
        LeafValue.load(copy)
    (copy / "value.json").write_text(" " * (4 << 20) + "{}")
    with pytest.raises(ModelFormatError, match="more than the"):
        LeafValue.load(copy)
    (copy / "value.json").write_text("[" * 100 + "]" * 100)
    with pytest.raises(ModelFormatError, match="deep"):
        LeafValue.load(copy)


def test_the_leaf_value_spec_builds_the_auction_with_the_model(model: Path) -> None:
    env = UrbanTrackingEnv(config=heldout_configs("heldout:cities", SHORT)[0])
    env.reset(seed=0)
    planner = make_policy(f"auction+value:{model}", env, horizon=2)
    assert isinstance(planner, AuctionPlanner) and planner.horizon == 2 and planner.leaf_scorer is not None
    assert planner.leaf_scorer.target == ValueTarget(5, 0.9)
    with pytest.raises(ValueError, match="bad options"):
        make_policy(f"auction+value:{model}", env, depth=2)
    with pytest.raises(ValueError, match="bad options"):
        make_policy(f"auction+value:{model}", env, leaf_value=None)
    with pytest.raises(ValueError, match="needs an argument"):
        make_policy("auction+value:", env)
    assert make_policy(f"auction+value:{model}", env, leaf_weight=0.25).leaf_scorer.weight == 0.25
    assert load_leaf_value(model, weight=0.5).weight == 0.5
    assert (
        load_leaf_value(model).weight == 0.75 == json.loads((model / "value.json").read_text())["leaf_weight"]
    )


def test_the_evaluation_runs_the_leaf_value_spec(model: Path, tmp_path: Path) -> None:
    out = tmp_path / "results"
    lines: list[str] = []
    argv = ["--scenario", "fig12", "--policy", "auction", f"auction+value:{model}", "--episodes", "1"]
    argv += ["--workers", "1", "--set", "duration_s=20", "--no-gif", "--quiet", "--out", str(out)]
    code = evaluate_main(
        argv,
        echo=lines.append,
    )
    assert code == 0
    policies = [g["policy"] for g in json.loads((out / "summary.json").read_text())["groups"]]
    assert policies[0] == "auction" and policies[1].startswith("auction+value:")


def test_compare_times_every_decision_and_pairs_the_episodes() -> None:
    assert parse_spec("auction@4") == ("auction", 4)
    assert parse_spec("auction+value:runs/a@b") == ("auction+value:runs/a@b", None)
    with pytest.raises(ValueError, match="at least 1"):
        parse_spec("auction@0")
    rows, cpu, wall = compare(
        ["auction", "greedy"], scenario="fig12", count=2, seed=3, overrides={"duration_s": 10.0}
    )
    assert [(r.policy, r.seed) for r in rows] == [
        ("auction", 3),
        ("greedy", 3),
        ("auction", 4),
        ("greedy", 4),
    ]
    assert all(c > 0 for c in cpu) and all(w >= c * 0.5 for w, c in zip(wall, cpu, strict=True))
    env = UrbanTrackingEnv(config=heldout_configs("heldout:cities", SHORT)[0])
    observations, _ = env.reset(seed=0)
    timed = TimedPolicy(make_policy("greedy", env))
    timed.act(observations)
    assert len(timed.cpu_s) == len(timed.wall_s) == 1


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["fit", "--data", "d", "--gamma", "0", "--out", "o"], "--gamma=0.0"),
        (["fit", "--data", "d", "--steps", "0", "--out", "o"], "--steps=0"),
        (["record", "--distribution", "train:nowhere", "--episodes", "1", "--out", "o"], "train:nowhere"),
        (["record", "--distribution", "train:mixed", "--episodes", "0", "--out", "o"], "--episodes=0"),
    ],
)
def test_bad_options_are_refused_by_name(
    argv: list[str], message: str, capsys: pytest.CaptureFixture
) -> None:
    with pytest.raises(SystemExit) as exit_info:
        main(argv)
    assert exit_info.value.code == 2 and message in capsys.readouterr().err


def test_the_fit_command_writes_by_the_output_rules(
    leaves: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    """A folder holding a user's file is refused whole (exit 2, the file kept); a new one gets the
    model, with the leaf weight the command gives and the command line it ran."""
    foreign = tmp_path / "mine"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("mine")
    argv = ["fit", "--data", str(leaves), "--steps", "4", "--epochs", "1", "--hidden", "4", "--quiet"]
    with pytest.raises(SystemExit) as exit_info:
        main([*argv, "--out", str(foreign)])
    assert exit_info.value.code == 2 and (foreign / "notes.txt").read_text() == "mine"
    assert sorted(p.name for p in foreign.iterdir()) == ["notes.txt"]
    capsys.readouterr()
    out = tmp_path / "model"
    assert main([*argv, "--leaf-weight", "0.4", "--out", str(out)]) == 0
    assert "fitted in" in capsys.readouterr().out
    settings = json.loads((out / "value.json").read_text())
    assert settings["leaf_weight"] == 0.4 and "--leaf-weight 0.4" in settings["training"]["command"]
    assert load_leaf_value(out).weight == 0.4
    with pytest.raises(SystemExit):
        main([*argv, "--leaf-weight", "-1", "--out", str(tmp_path / "other")])
    assert "--leaf-weight=-1.0" in capsys.readouterr().err


def test_settings_round_trip_and_bad_widths_are_refused() -> None:
    settings = ValueSettings(LeafFeatures(), ValueTarget(20, 0.95), (16, 4))
    assert ValueSettings.from_json(settings.to_json(), "here") == settings
    with pytest.raises(ValueError, match="hidden="):
        ValueSettings(LeafFeatures(), ValueTarget(), (0,))


def test_a_leaf_is_worth_its_mass_features_weighted_by_coefficients_of_the_round(model: Path) -> None:
    """V = Σ_s softplus(f_s(context)) mass@s, computed here from the saved tensors by hand: no mass
    near the leaf is worth 0, more mass is never worth less, and the leaf's other features (its
    heading, the buildings around it) do not move the value."""
    loaded = LeafValue.load(model)
    names = loaded.settings.features.names
    state = {k: v.double().numpy() for k, v in loaded.net.state_dict().items()}
    context = [
        names.index(n) for n in ("total_mass", "concentration", "steps_left", "is_uav", "has_teammate")
    ]
    gates = [names.index(f"mass@{s:g}m") for s in loaded.settings.features.scales_m]
    rng = np.random.default_rng(3)
    features = rng.random((6, len(names))).astype(np.float32)
    x = (features[:, context].astype(np.float64) - state["mean"]) / state["scale"]
    linear = sorted({k.split(".")[1] for k in state if k.startswith("body.")}, key=int)
    for i, index in enumerate(linear):
        x = x @ state[f"body.{index}.weight"].T + state[f"body.{index}.bias"]
        if i < len(linear) - 1:
            x = np.maximum(x, 0.0)
    expected = (np.log1p(np.exp(x)) * features[:, gates]).sum(axis=1)
    np.testing.assert_allclose(loaded.predict(features), expected, rtol=1e-5, atol=1e-7)
    empty = features.copy()
    empty[:, gates] = 0.0
    assert (loaded.predict(empty) == 0.0).all()
    more = features.copy()
    more[:, gates] *= 2.0
    assert (loaded.predict(more) >= loaded.predict(features)).all()
    other = [c for c in range(len(names)) if c not in context and c not in gates]
    moved = features.copy()
    moved[:, other] = rng.random((6, len(other)))
    np.testing.assert_array_equal(loaded.predict(moved), loaded.predict(features))


def test_the_bound_model_skips_the_derivatives_it_does_not_read_bit_for_bit(model: Path) -> None:
    env = UrbanTrackingEnv(config=heldout_configs("heldout:cities", SHORT)[1])
    env.reset(seed=2)
    planner = AuctionPlanner(env, leaf_value=LeafValue.load(model))
    bound = planner.leaf_scorer
    assert bound is not None and bound.derivatives is False
    knowledge = env.team_knowledge()
    trees = planner.model.trees(knowledge)
    plane = planner.model.predicted_beliefs(knowledge)[-1]
    requests = [
        (kind, trees[a].states[-1]) for a, kind in zip(knowledge.agents, knowledge.kinds, strict=True)
    ]
    teammates = np.array([[10.0, -20.0]])
    fast = bound.values(plane, 3, requests, teammates)
    full = dataclasses.replace(bound, derivatives=True).values(plane, 3, requests, teammates)
    for a, b in zip(fast, full, strict=True):
        np.testing.assert_array_equal(a, b)
    assert all(len(v) == 125 for v in fast) and any(v.max() > 0 for v in fast)
