"""Behaviour cloning of the auction planner: recorded datasets, the fit, and starting PPO from it."""

import json
import os

import numpy as np
import pytest
import torch

from baselines.policies import AuctionPlanner
from tracking_env.config import make_config
from tracking_env.distributions import heldout_configs
from tracking_env.env import UrbanTrackingEnv
from training.imitation import (
    accuracy,
    clone,
    discounted_returns,
    load_dataset,
    load_datasets,
    main,
    record,
    soft_targets,
    split_episodes,
    value_regret,
)
from training.model_format import load_policy
from training.policy import LearnedPolicy
from training.train import Hyperparameters, init_from, make_model, make_vec_env
from training.train import main as train_main

SHORT = {"duration_s": 40.0}  # 20 steps


def test_discounted_returns_by_hand():
    np.testing.assert_allclose(discounted_returns(np.array([1.0, 0.0, 2.0]), 0.5), [1.5, 1.0, 2.0])
    np.testing.assert_allclose(discounted_returns(np.array([1.0, 1.0]), 1.0), [2.0, 1.0])


def test_split_keeps_whole_episodes_apart():
    episodes = np.repeat(np.arange(10), 7)
    train, val = split_episodes(episodes, 0.2, np.random.default_rng(0))
    assert len(np.unique(episodes[val])) == 2 and len(train) + len(val) == 70
    assert not set(episodes[train]) & set(episodes[val])
    train, val = split_episodes(episodes, 0.0, np.random.default_rng(0))
    assert len(val) == 0 and len(train) == 70


def test_a_recording_replays_to_the_same_observations_and_returns(dataset):
    arrays, info = load_dataset(dataset)
    assert info["samples"] == 80 and info["episodes"] == 2  # 2 agents x 20 steps, whole episodes
    assert {len(a) for a in arrays.values()} == {80}
    # Replay episode 0 (member 0, seed 3) independently, stepping the recorded actions.
    config = heldout_configs("heldout:cities", SHORT)[0]
    env = UrbanTrackingEnv(observation="dict", config=config)
    observations, _ = env.reset(seed=3)
    planner = AuctionPlanner(env)
    rewards, k = [], 0
    while env.agents:
        chosen = planner.act(observations)
        actions = {}
        for agent in env.possible_agents:
            np.testing.assert_array_equal(arrays["map"][k], observations[agent]["map"].astype(np.float16))
            assert arrays["action"][k] == chosen[agent]
            np.testing.assert_array_equal(
                arrays["action_values"][k], planner.action_values[agent].astype(np.float32)
            )
            assert arrays["action_mask"][k][arrays["action"][k]] == 1
            actions[agent] = int(arrays["action"][k])
            k += 1
        observations, step_rewards, _, _, _ = env.step(actions)
        rewards.append(step_rewards["uav_0"])
    expected = sum(r * 0.9**t for t, r in enumerate(rewards))
    assert arrays["returns"][0] == pytest.approx(expected, rel=1e-6)
    assert (arrays["episode"][:40] == 0).all() and (arrays["episode"][40:] == 1).all()


def test_clone_fits_the_auction_and_saves_a_loadable_model(dataset, tmp_path):
    out = tmp_path / "bc"
    result = clone(
        dataset, out, eval_data=[dataset], epochs=8, learning_rate=1e-3, val_fraction=0.0, progress=False
    )
    history = result["history"]
    assert history[-1]["cross_entropy"] < history[0]["cross_entropy"]
    assert history[-1]["eval0_accuracy"] == pytest.approx(history[-1]["train_accuracy"])
    policy, settings = load_policy(out)
    assert settings["algorithm"] == "maskable_ppo" and settings["training"]["data"]["samples"] == 80
    # accuracy() agrees with the deterministic LearnedPolicy's actions on the same observations.
    arrays, _ = load_dataset(dataset)
    env = UrbanTrackingEnv(observation="dict", config=make_config("fig9"))
    learned = LearnedPolicy(env, policy, deterministic=True)
    hits = 0
    for k in range(0, 80, 2):
        obs = {
            agent: {key: arrays[key][k + i].astype(np.float32) for key in ("map", "vector", "action_mask")}
            for i, agent in enumerate(("uav_0", "ugv_0"))
        }
        acts = learned.act(obs)
        hits += int(acts["uav_0"] == arrays["action"][k]) + int(acts["ugv_0"] == arrays["action"][k + 1])
    assert accuracy(policy, arrays, np.arange(80)) == pytest.approx(hits / 80)
    run = json.loads((out / "run.json").read_text())
    assert run["command"].startswith("python -m training.imitation") and len(run["history"]) == 8


def test_init_from_copies_the_weights_and_refuses_another_algorithm(dataset, tmp_path):
    out = tmp_path / "bc"
    clone(dataset, out, epochs=1, progress=False)
    saved, _ = load_policy(out)
    vec_env = make_vec_env([make_config("fig9")], 1)
    try:
        model = make_model("maskable_ppo", vec_env, 1, Hyperparameters())
        before = {k: v.clone() for k, v in model.policy.state_dict().items()}
        loaded = init_from(model, out)
        after = model.policy.state_dict()
        assert loaded["sha256"] and any(not torch.equal(before[k], after[k]) for k in before)
        for key, value in saved.state_dict().items():
            assert torch.equal(after[key], value)
        with pytest.raises(ValueError, match="not this run's"):
            init_from(make_model("ppo", vec_env, 1, Hyperparameters()), out)
    finally:
        vec_env.close()


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["record", "--distribution", "train:nope", "--steps", "5"], "train:nope"),
        (["record", "--heldout", "heldout:cities", "--steps", "0"], "--steps=0 must be at least 1"),
        (
            ["record", "--heldout", "heldout:cities", "--steps", "5", "--set", "duration_s=4"],
            "only n_uav and n_ugv",
        ),
        (["clone", "--data", "d", "--learning-rate", "0"], "--learning-rate=0.0 must be > 0"),
        (["clone", "--data", "d", "--init-from", "nowhere"], "--init-from nowhere: no policy.json there"),
        (
            ["record", "--heldout", "heldout:cities", "--steps", "5", "--threads", "0"],
            "--threads=0 must be at least 1",
        ),
        (["clone", "--data", "d", "--soft-labels", "0"], "--soft-labels=0.0 must be a finite number > 0"),
        (["clone", "--data", "d", "--soft-labels", "nan"], "--soft-labels=nan must be a finite number > 0"),
        (
            ["record", "--heldout", "heldout:cities", "--steps", "5", "--expert-share", "0.5"],
            "--expert-share needs --act-with",
        ),
        (
            ["record", "--heldout", "heldout:cities", "--steps", "5", "--act-with", "auction"],
            "expected learned:DIR",
        ),
        (
            [
                "record",
                "--heldout",
                "heldout:cities",
                "--steps",
                "5",
                "--act-with",
                "learned:m",
                "--expert-share",
                "1.5",
            ],
            "--expert-share=1.5 must be in [0, 1]",
        ),
    ],
)
def test_cli_refuses_bad_options_before_writing(args, message, tmp_path, capsys):
    out = tmp_path / "out"
    with pytest.raises(SystemExit) as exit_info:
        main([*args, "--out", str(out)])
    assert exit_info.value.code == 2
    assert message in capsys.readouterr().err
    assert not out.exists()


def test_training_on_a_distribution_from_the_clone_records_both(dataset, tmp_path):
    bc = tmp_path / "bc"
    clone(dataset, bc, epochs=1, progress=False)
    out = tmp_path / "run"
    argv = ["--scenario-distribution", "train:mixed", "--timesteps", "64", "--n-envs", "1", "--n-steps", "32"]
    argv += [
        "--batch-size",
        "32",
        "--eval-episodes",
        "1",
        "--init-from",
        str(bc),
        "--out",
        str(out),
        "--quiet",
    ]
    assert train_main(argv) == 0
    run = json.loads((out / "run.json").read_text())
    saved = json.loads((bc / "policy.json").read_text())
    assert run["scenario_distribution"] == "train:mixed" and run["timesteps_trained"] == 64
    # Paths are recorded relative to the working directory, never as the machine's absolute path.
    assert run["init_from"] == {"directory": os.path.relpath(bc), "sha256": saved["weights"]["sha256"]}
    assert load_policy(out)[1]["training"]["scenario_distribution"] == "train:mixed"


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--set", "duration_s=40"], "only n_uav and n_ugv (the team) can be set"),
        (["--set", "n_uav=9"], "n_uav=9 is out of range"),
        (["--init-from", "nowhere"], "--init-from nowhere: no policy.json there"),
    ],
)
def test_train_cli_refuses_bad_distribution_options(args, message, tmp_path, capsys):
    out = tmp_path / "run"
    with pytest.raises(SystemExit) as exit_info:
        train_main(["--scenario-distribution", "train:mixed", "--timesteps", "64", *args, "--out", str(out)])
    assert exit_info.value.code == 2
    assert message in capsys.readouterr().err
    assert not out.exists()


@pytest.fixture(scope="module")
def cloned(dataset, tmp_path_factory):
    """A clone fitted for one epoch to ``dataset``: a model that disagrees with the auction."""
    out = tmp_path_factory.mktemp("bc") / "bc"
    clone(dataset, out, epochs=1, progress=False)
    return out


def test_dagger_recording_follows_the_model_and_labels_with_the_auction(cloned, tmp_path):
    out = tmp_path / "dagger"
    try:
        info = record(
            steps=20,
            seed=3,
            out=out,
            heldout="heldout:cities",
            overrides=SHORT,
            act_with=f"learned:{cloned}",
            threads=2,
        )
        # The model's forward passes run on the threads asked for, not on one per core.
        assert torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(1)
    assert (
        info["acted_by"] == f"learned:{os.path.relpath(cloned)}"
        and info["expert_share"] == 0.0
        and info["threads"] == 2
    )
    arrays, _ = load_dataset(out)
    # Replay independently: the auction labels every state, the model's actions move the team.
    env = UrbanTrackingEnv(observation="dict", config=heldout_configs("heldout:cities", SHORT)[0])
    observations, _ = env.reset(seed=3)
    planner = AuctionPlanner(env)
    learner = LearnedPolicy(env, load_policy(cloned)[0], deterministic=True)
    k, differed = 0, 0
    while env.agents:
        labels, executed = planner.act(observations), learner.act(observations)
        for agent in env.possible_agents:
            np.testing.assert_array_equal(arrays["map"][k], observations[agent]["map"].astype(np.float16))
            assert arrays["action"][k] == labels[agent]
            differed += int(labels[agent] != executed[agent])
            k += 1
        observations, _, _, _, _ = env.step(executed)
    assert k == len(arrays["action"]) == 40 and differed > 0


def test_dagger_with_expert_share_one_is_the_plain_recording(dataset, cloned, tmp_path):
    out = tmp_path / "all_expert"
    record(
        steps=41,
        seed=3,
        out=out,
        heldout="heldout:cities",
        gamma=0.9,
        overrides=SHORT,
        act_with=f"learned:{cloned}",
        expert_share=1.0,
    )
    plain, _ = load_dataset(dataset)
    mixed, _ = load_dataset(out)
    for name in plain:
        np.testing.assert_array_equal(mixed[name], plain[name])


def test_soft_targets_by_hand():
    values = np.array(
        [
            [1.0, 0.98, -np.inf, 0.5, 1.0],  # the last action is masked: its value is ignored
            [2e-9, 1e-9, 2e-9, -np.inf, -np.inf],  # relative: the scale of the returns drops out
            [0.0, 0.0, 0.0, 0.0, 0.0],  # nothing to detect: the recorded action
            [-np.inf, -np.inf, -np.inf, -np.inf, -np.inf],  # no finite value: the recorded action
        ]
    )
    masks = np.array([[1, 1, 1, 1, 0], [1, 1, 1, 1, 1], [1, 1, 1, 1, 1], [1, 1, 0, 1, 1]], dtype=bool)
    actions = np.array([0, 2, 3, 1])
    got = soft_targets(values, masks, actions, 0.02)
    first = np.array([1.0, np.exp(-1.0), 0.0, np.exp(-25.0), 0.0])
    second = np.array([1.0, np.exp(-25.0), 1.0, 0.0, 0.0])
    expected = np.stack([first / first.sum(), second / second.sum(), np.eye(5)[3], np.eye(5)[1]])
    assert got.dtype == np.float32
    np.testing.assert_allclose(got, expected, rtol=1e-6, atol=1e-12)
    # A temperature near 0 is the one-hot of the (unique) best action.
    np.testing.assert_array_equal(soft_targets(values[:1], masks[:1], actions[:1], 1e-9), np.eye(5)[:1])


def test_value_regret_by_hand_and_of_the_auctions_own_choices(dataset):
    arrays = {
        "action_values": np.array([[1.0, 0.9, 0.5], [0.2, 0.1, 0.4], [0.0, 0.0, 0.0]]),
        "action_mask": np.array([[1, 1, 1], [1, 1, 0], [1, 1, 1]], dtype=np.int8),
    }
    # Sample 1's best legal value is 0.2 (the 0.4 is masked); sample 2 has nothing to detect.
    assert value_regret(arrays, np.arange(3), np.array([1, 1, 2])) == pytest.approx((0.1 + 0.5) / 2)
    assert np.isnan(value_regret(arrays, np.array([2]), np.array([0])))
    recorded, _ = load_dataset(dataset)
    index = np.arange(len(recorded["action"]))
    assert 0.0 <= value_regret(recorded, index, recorded["action"][index]) < 1e-6
    assert np.isnan(value_regret({"action_mask": arrays["action_mask"]}, np.arange(3), np.zeros(3, int)))


def test_soft_label_loss_reads_the_same_network_as_evaluate_actions(dataset):
    from training.imitation import _batch, _values_and_log_probs

    arrays, _ = load_dataset(dataset)
    vec_env = make_vec_env([make_config("fig9")], 1)
    try:
        policy = make_model("maskable_ppo", vec_env, 0, Hyperparameters()).policy
    finally:
        vec_env.close()
    obs, actions, masks, _ = _batch(arrays, np.arange(16))
    with torch.no_grad():
        values, log_probs = _values_and_log_probs(policy, obs, masks)
        expected_values, expected_log_prob, _ = policy.evaluate_actions(obs, actions, action_masks=masks)
    torch.testing.assert_close(values, expected_values)
    torch.testing.assert_close(log_probs.gather(1, actions[:, None])[:, 0], expected_log_prob)
    assert torch.allclose(log_probs.exp().sum(dim=1), torch.ones(16))
    assert (log_probs[torch.from_numpy(~masks)] < -1e6).all()


def test_clone_with_soft_labels_fits_the_action_values(dataset, tmp_path):
    out = tmp_path / "soft"
    result = clone(
        dataset, out, epochs=8, learning_rate=1e-3, val_fraction=0.0, progress=False, soft_labels=0.02
    )
    history = result["history"]
    assert history[-1]["cross_entropy"] < history[0]["cross_entropy"]
    assert result["settings"]["labels"] == "soft" and result["settings"]["soft_label_temperature"] == 0.02
    # Eight steps of the fit already give up less of the best return than random legal moves.
    arrays, _ = load_dataset(dataset)
    values = np.asarray(arrays["action_values"], dtype=np.float64)
    masks = arrays["action_mask"].astype(bool)
    best = np.where(masks, values, -np.inf).max(axis=1)
    usable = best > 0
    random_regret = np.mean(
        [np.mean((b - v[m]) / b) for b, v, m in zip(best[usable], values[usable], masks[usable], strict=True)]
    )
    assert 0.0 <= history[-1]["train_regret"] < random_regret
    assert json.loads((out / "run.json").read_text())["settings"]["labels"] == "soft"
    load_policy(out)


def test_soft_labels_refuse_data_without_action_values_and_bad_temperatures(dataset, tmp_path):
    old = tmp_path / "old"
    old.mkdir()
    for path in dataset.iterdir():
        if path.name != "action_values.npy":
            (old / path.name).write_bytes(path.read_bytes())
    arrays, _ = load_dataset(old)
    assert "action_values" not in arrays
    joined, _ = load_datasets([dataset, old])
    assert "action_values" not in joined and len(joined["action"]) == 160
    clone(old, tmp_path / "hard", epochs=1, progress=False)  # actions only: still fine
    with pytest.raises(ValueError, match="record them again"):
        clone([dataset, old], tmp_path / "soft", epochs=1, progress=False, soft_labels=0.02)
    assert not (tmp_path / "soft").exists()
    for bad in (0.0, -1.0, float("inf"), float("nan")):
        with pytest.raises(ValueError, match="temperature must be a finite number > 0"):
            clone(dataset, tmp_path / "soft", epochs=1, progress=False, soft_labels=bad)


def test_datasets_join_end_to_end_with_episodes_renumbered(dataset):
    one, _ = load_dataset(dataset)
    joined, infos = load_datasets([dataset, dataset])
    assert len(infos) == 2 and len(joined["action"]) == 2 * len(one["action"])
    np.testing.assert_array_equal(joined["map"][len(one["map"]) :], one["map"])
    np.testing.assert_array_equal(joined["episode"], np.concatenate([one["episode"], one["episode"] + 2]))
    with pytest.raises(ValueError, match="at least one"):
        load_datasets([])


def test_datasets_of_other_observations_are_refused(dataset, tmp_path):
    other = tmp_path / "other"
    other.mkdir()
    arrays, _ = load_dataset(dataset)
    for name, array in arrays.items():
        np.save(other / f"{name}.npy", array[:, :6] if name == "vector" else array, allow_pickle=False)
    (other / "dataset.json").write_text((dataset / "dataset.json").read_text())
    with pytest.raises(ValueError, match=r"vector.npy has samples of shape \(6,\)"):
        load_datasets([dataset, other])


def test_clone_from_a_saved_model_starts_at_its_weights(dataset, cloned, tmp_path):
    arrays, _ = load_dataset(dataset)
    start = accuracy(load_policy(cloned)[0], arrays, np.arange(80))
    out = tmp_path / "again"
    result = clone(
        [dataset, dataset],
        out,
        epochs=1,
        learning_rate=1e-12,
        val_fraction=0.0,
        progress=False,
        init_from=cloned,
    )
    saved = json.loads((cloned / "policy.json").read_text())
    assert result["init_from"] == {"directory": os.path.relpath(cloned), "sha256": saved["weights"]["sha256"]}
    assert result["data"]["samples"] == 160 and result["data"]["episodes"] == 4
    # A step of 1e-12 leaves every decision where the saved weights put it.
    assert result["history"][0]["train_accuracy"] == pytest.approx(start)


def test_record_refuses_no_threads_before_loading_or_writing(tmp_path):
    out = tmp_path / "never"
    with pytest.raises(ValueError, match="threads=0 must be at least 1"):
        record(
            steps=5,
            seed=0,
            out=out,
            heldout="heldout:cities",
            overrides=SHORT,
            act_with="learned:x",
            threads=0,
        )
    assert not out.exists()


# --------------------------------------------------------------------------- --out, and bad models


def _tree(root):
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def test_a_second_recording_replaces_ours_and_refuses_a_folder_a_user_added_to(tmp_path, capsys):
    out = tmp_path / "data"
    argv = ["record", "--heldout", "heldout:cities", "--steps", "5", "--set", "n_uav=1", "--out", str(out)]
    small = {"heldout": "heldout:cities", "overrides": {"duration_s": 4.0}}
    record(steps=3, seed=0, out=out, **small)
    first = (out / "action.npy").read_bytes()
    record(steps=3, seed=1, out=out, **small)  # a dataset of ours: replaced
    assert json.loads((out / "dataset.json").read_text())["seed"] == 1
    (out / "notes").mkdir()
    (out / "notes" / "where_it_came_from.txt").write_text("the user's notes")
    before = _tree(out)
    with pytest.raises(SystemExit) as exit_info:
        main(argv)
    assert exit_info.value.code == 2
    assert "holding files we did not write (notes/)" in capsys.readouterr().err
    assert _tree(out) == before and sorted(p.name for p in tmp_path.iterdir()) == ["data"]
    with pytest.raises(ValueError, match="holding files we did not write"):
        record(steps=3, seed=2, out=out, **small)
    assert _tree(out) == before and first


def test_a_second_clone_replaces_ours_and_refuses_a_changed_one(dataset, tmp_path):
    out = tmp_path / "bc"
    clone(dataset, out, epochs=1, progress=False)
    clone(dataset, out, epochs=1, progress=False, seed=1)  # a model of ours: replaced
    assert json.loads((out / "run.json").read_text())["seed"] == 1
    (out / "history.csv").write_text("edited by hand\n")
    with pytest.raises(ValueError, match=r"history\.csv \(changed since it was written\)"):
        clone(dataset, out, epochs=1, progress=False)
    assert (out / "history.csv").read_text() == "edited by hand\n"


@pytest.mark.parametrize("kind", ["zip file", "missing", "empty folder"])
def test_act_with_a_model_that_is_not_there_is_refused_in_one_line(kind, tmp_path, capsys):
    model = tmp_path / "evil.zip"
    if kind == "zip file":
        model.write_bytes(b"PK\x03\x04 not a model")
    elif kind == "empty folder":
        model.mkdir()
    out = tmp_path / "out"
    argv = ["record", "--heldout", "heldout:cities", "--steps", "5", "--act-with", f"learned:{model}"]
    with pytest.raises(SystemExit) as exit_info:
        main([*argv, "--out", str(out)])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert f"--act-with 'learned:{model}': {model} is " in err and "expected a model directory of ours" in err
    assert "Traceback" not in err and not out.exists()
