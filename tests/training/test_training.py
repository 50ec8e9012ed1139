"""PPO / MaskablePPO on the tracking env: training, saving, loading, determinism, legal actions,
the LearnedPolicy in the evaluation harness, and the training CLI."""

from __future__ import annotations

import csv
import json
import tempfile
from pathlib import Path

import numpy as np
import pytest
import torch
from sb3_contrib import MaskablePPO
from stable_baselines3 import PPO

import tracking_env
from baselines.evaluate import run_episode
from baselines.metrics import EpisodeRecord
from baselines.policies import make_policy
from tracking_env.config import make_config
from training import LearnedPolicy
from training.model_format import load_policy, save_policy
from training.train import Hyperparameters, main, make_model, make_vec_env

CONFIG = make_config("fig9", duration_s=40.0)  # 20 steps per episode
TINY = Hyperparameters(n_steps=32, batch_size=32, n_epochs=2)
MID_BLOCK_UGV = (-37.5, 18.75)  # with free-space motion only stay (0), E (2) and W (4) are legal here


def train_tiny(algo: str, seed: int, timesteps: int = 256) -> PPO:
    env = make_vec_env([CONFIG], n_copies=2)
    model = make_model(algo, env, seed, TINY)
    model.learn(total_timesteps=timesteps)
    env.close()
    return model


def weights(model: PPO) -> dict[str, torch.Tensor]:
    return {k: v.detach().clone() for k, v in model.policy.state_dict().items()}


_TRAINED: dict[str, tuple[PPO, Path]] = {}


def trained_model(algo: str, tmp_path_factory: pytest.TempPathFactory) -> tuple[str, PPO, Path]:
    """A tiny model of ``algo`` trained and saved (our format, a directory) once per test session."""
    if algo not in _TRAINED:
        model = train_tiny(algo, seed=1)
        path = save_policy(model.policy, tmp_path_factory.mktemp(algo) / "model")
        _TRAINED[algo] = (model, path)
    return (algo, *_TRAINED[algo])


@pytest.fixture(params=["ppo", "maskable_ppo"])
def trained(
    request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory
) -> tuple[str, PPO, Path]:
    return trained_model(request.param, tmp_path_factory)


def test_training_changes_the_weights_and_the_saved_model_loads_back(trained: tuple[str, PPO, Path]) -> None:
    algo, model, path = trained
    env = make_vec_env([CONFIG], n_copies=2)
    untrained = make_model(algo, env, 1, TINY)
    assert any(
        not torch.equal(a, b)
        for a, b in zip(weights(untrained).values(), weights(model).values(), strict=True)
    )
    assert isinstance(model, MaskablePPO if algo == "maskable_ppo" else PPO)
    loaded, settings = load_policy(path)
    assert settings["algorithm"] == algo
    env.seed(4)
    obs = env.reset()
    for _ in range(5):
        kwargs = {"action_masks": env.action_masks()} if algo == "maskable_ppo" else {}
        saved_actions, _ = model.predict(obs, deterministic=True, **kwargs)
        loaded_actions, _ = loaded.predict(obs, deterministic=True, **kwargs)
        np.testing.assert_array_equal(saved_actions, loaded_actions)
        obs, _, _, _ = env.step(saved_actions)
    env.close()


def test_a_model_without_tensorboard_writes_nothing_into_the_temporary_folder(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """SB3's default logger would make an empty ``SB3-<time>`` folder there on every ``learn``
    (``torchinductor_<user>`` is torch's per-user cache, made by any optimizer's first step)."""
    monkeypatch.delenv("SB3_LOGDIR", raising=False)
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    env = make_vec_env([CONFIG], n_copies=2)
    model = make_model("ppo", env, 0, TINY)
    model.learn(total_timesteps=64)
    model.learn(total_timesteps=32, reset_num_timesteps=False)
    env.close()
    assert [p.name for p in tmp_path.iterdir() if not p.name.startswith("torchinductor_")] == []


@pytest.mark.parametrize("algo", ["ppo", "maskable_ppo"])
def test_equal_seeds_give_identical_weights(algo: str) -> None:
    a, b, c = (
        weights(train_tiny(algo, 7, 128)),
        weights(train_tiny(algo, 7, 128)),
        weights(train_tiny(algo, 8, 128)),
    )
    assert a.keys() == b.keys()
    for key in a:
        assert torch.equal(a[key], b[key]), key
    assert any(not torch.equal(a[k], c[k]) for k in a)


def mid_block_env() -> tracking_env.UrbanTrackingEnv:
    return tracking_env.parallel_env(
        observation="dict",
        config=CONFIG,
        ugv_starts=(MID_BLOCK_UGV,),
        uav_starts=((0.0, 0.0, 0.0),),
        ugv={"motion": "free"},
    )


def test_sampled_actions_are_always_legal(trained: tuple[str, PPO, Path]) -> None:
    # MaskablePPO samples from the masked distribution; PPO falls back to a legal action.
    _, _, path = trained
    env = mid_block_env()
    policy = LearnedPolicy.load(path, env, deterministic=False)
    observations, _ = env.reset(seed=0)
    assert observations["ugv_0"]["action_mask"].tolist() == [1, 0, 1, 0, 1]
    # One legal action only: sampling must always return it.
    only_east = {
        a: {**o, "action_mask": np.array([0, 0, 1, 0, 0], dtype=np.int8)} for a, o in observations.items()
    }
    picks = {policy.act(only_east)["ugv_0"] for _ in range(100)}
    assert picks == {2}
    # Over whole episodes every sampled action is legal.
    seen = set()
    for seed in range(3):
        observations, _ = env.reset(seed=seed)
        policy.reset(seed)
        while env.agents:
            actions = policy.act(observations)
            for agent, action in actions.items():
                assert observations[agent]["action_mask"][action] == 1, (agent, action)
            seen.add(actions["ugv_0"])
            observations = env.step(actions)[0]
    assert len(seen) > 1


def test_unmasked_ppo_falls_back_to_the_most_probable_legal_action(
    tmp_path_factory: pytest.TempPathFactory,
) -> None:
    _, _, path = trained_model("ppo", tmp_path_factory)
    env = mid_block_env()
    policy = LearnedPolicy.load(path, env)
    observations, _ = env.reset(seed=0)
    agents, probs, _ = policy.probabilities(observations)
    ugv = probs[agents.index("ugv_0")]
    ranked = [int(a) for a in np.argsort(-ugv)]
    # Allow only the two least probable actions: the more probable of them is chosen.
    mask = np.zeros(5, dtype=np.int8)
    mask[ranked[3:]] = 1
    forced = {
        a: {**o, "action_mask": mask if a == "ugv_0" else o["action_mask"]} for a, o in observations.items()
    }
    assert policy.act(forced)["ugv_0"] == ranked[3]
    assert policy.act(observations)["uav_0"] == int(np.argmax(probs[agents.index("uav_0")]))


def test_learned_policy_in_the_harness_and_a_mismatched_env(trained: tuple[str, PPO, Path]) -> None:
    _, _, path = trained
    env = tracking_env.parallel_env(config=CONFIG)
    policy = make_policy(f"learned:{path}", env)
    assert isinstance(policy, LearnedPolicy)
    record = run_episode(env, policy, seed=3)
    assert isinstance(record, EpisodeRecord)
    assert record.agents == ("uav_0", "ugv_0")
    assert record.observed.shape == (20,) and record.observed.dtype == bool
    assert record.vehicle_pd.shape == (20, 2)
    assert np.all((record.joint_pd >= -1e-9) & (record.joint_pd <= 1 + 1e-9))
    again = run_episode(env, policy, seed=3)
    np.testing.assert_array_equal(record.joint_pd, again.joint_pd)
    bigger = tracking_env.parallel_env(config=CONFIG, grid={"rows": 51, "cols": 51})
    with pytest.raises(ValueError, match=r"does not fit this env.*\(8, 51, 51\)"):
        LearnedPolicy.load(path, bigger)
    with pytest.raises(FileNotFoundError, match="no model at"):
        LearnedPolicy.load(path.with_name("missing"), env)


def test_training_cli_writes_every_output(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "run"
    argv = [
        "--algo", "maskable_ppo", "--scenario", "fig9", "fig12", "--set", "duration_s=40",
        "--timesteps", "200", "--n-envs", "2", "--seed", "3", "--out", str(out),
        "--n-steps", "32", "--batch-size", "32", "--n-epochs", "1",
        "--eval-every", "128", "--eval-episodes", "1", "--quiet",
    ]  # fmt: skip
    assert main(argv) == 0
    # 4 slots x 32 steps = 128 timesteps per rollout: 200 steps round up to 2 rollouts.
    assert "trained 256 steps (asked for 200, rounded up to whole rollouts of 128)" in capsys.readouterr().out
    names = ("policy.json", "policy.safetensors", "sb3_resume.zip", "run.json", "eval.csv", "returns.csv")
    for name in (*names, "learning_curve.png"):
        assert (out / name).is_file(), name
    assert not (out / "model.zip").exists()
    assert [p.name for p in tmp_path.iterdir()] == ["run"]  # no staging directory left
    assert (out / "learning_curve.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert any((out / "tb").iterdir())
    run = json.loads((out / "run.json").read_text())
    assert run["finished"] and run["seed"] == 3 and run["algo"] == "maskable_ppo"
    assert run["command"].startswith("python -m training.train --algo maskable_ppo")
    assert [c["target"]["motion"] for c in run["configs"]] == ["waypoints", "streets"]
    assert all(c["duration_s"] == 40.0 for c in run["configs"])
    assert run["n_slots"] == 4 and "stable-baselines3" in run["versions"]
    assert run["timesteps"] == 200 and run["timesteps_trained"] == 256 and run["timing"]["timesteps"] == 256
    assert run["hyperparameters"]["n_steps"] == 32 and run["hyperparameters"]["gae_lambda"] == 0.95
    with (out / "eval.csv").open() as handle:
        rows = list(csv.DictReader(handle))
    assert [int(r["timesteps"]) for r in rows] == [0, 128, 256]
    for r in rows:
        assert float(r["observed_percent"]) == pytest.approx(100.0 - float(r["rho_percent"]))
        assert 0.0 <= float(r["mean_joint_pd"]) <= 1.0
    # 2 copies, episodes of 20 steps, 64 steps per copy: 3 finished episodes each.
    with (out / "returns.csv").open() as handle:
        assert len(list(csv.DictReader(handle))) == 6
    settings = json.loads((out / "policy.json").read_text())
    assert settings["algorithm"] == "maskable_ppo"
    assert (
        settings["training"]["timesteps_trained"] == 256 and settings["training"]["command"] == run["command"]
    )
    policy = LearnedPolicy.load(out, tracking_env.parallel_env(config=CONFIG))
    assert policy.masked
    # The resume zip is SB3's own and carries the same weights.
    resumed = MaskablePPO.load(out / "sb3_resume.zip", device="cpu")
    for key, value in resumed.policy.state_dict().items():
        assert torch.equal(value, policy.policy.state_dict()[key]), key
