"""Our model format: a faithful round trip, no pickle on the load path, crafted files refused."""

from __future__ import annotations

import base64
import hashlib
import json
import pickle
import zipfile
from pathlib import Path
from typing import Any

import cloudpickle
import numpy as np
import pytest
import safetensors
import torch
from gymnasium import spaces

import tracking_env
from baselines.policies import make_policy
from tracking_env.config import make_config
from training import LearnedPolicy
from training.model_format import (
    ModelFormatError,
    describe_space,
    load_policy,
    save_policy,
    space_from_description,
)
from training.policy import UntrustedModelError
from training.train import Hyperparameters, make_model, make_vec_env

CONFIG = make_config("fig9", duration_s=40.0)
TINY = Hyperparameters(n_steps=32, batch_size=32, n_epochs=1)


class Payload:
    """Pickles to a call of ``open(marker, "w")``: unpickling it creates the marker file."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self) -> tuple[Any, tuple[str, str]]:
        return (open, (str(self.marker), "w"))


def fresh_model(algo: str, seed: int = 2) -> Any:
    env = make_vec_env([CONFIG], n_copies=1)
    model = make_model(algo, env, seed, TINY)
    env.close()
    return model


def observations_of(env: tracking_env.UrbanTrackingEnv, seeds: range, steps: int = 5) -> list[dict]:
    rng = np.random.default_rng(0)
    seen = []
    for seed in seeds:
        obs, _ = env.reset(seed=seed)
        for _ in range(steps):
            seen.append(obs)
            obs = env.step({a: int(rng.choice(np.flatnonzero(o["action_mask"]))) for a, o in obs.items()})[0]
    return seen


@pytest.mark.parametrize("algo", ["ppo", "maskable_ppo"])
def test_a_saved_policy_loads_back_with_identical_weights_and_probabilities(
    algo: str, tmp_path: Path
) -> None:
    model = fresh_model(algo)
    save_policy(model.policy, tmp_path, training={"seed": 2})
    loaded, settings = load_policy(tmp_path)
    original = model.policy.state_dict()
    restored = loaded.state_dict()
    assert original.keys() == restored.keys()
    for key in original:
        assert torch.equal(original[key], restored[key]), key
    assert type(loaded) is type(model.policy)
    assert settings["algorithm"] == algo and settings["training"] == {"seed": 2}
    weights = (tmp_path / "policy.safetensors").read_bytes()
    assert settings["weights"]["sha256"] == hashlib.sha256(weights).hexdigest()
    # The shared feature extractor is stored once: 3 copies in the state_dict, 1 in the file.
    extractor = sum(v.numel() for k, v in original.items() if k.startswith("features_extractor."))
    total = sum(v.numel() for v in original.values())
    assert len(weights) < 4 * (total - 2 * extractor) + 10_000
    env = tracking_env.parallel_env(observation="dict", config=CONFIG)
    before = LearnedPolicy(env, model.policy)
    after = LearnedPolicy.load(tmp_path, env)
    for obs in observations_of(env, range(2)):
        np.testing.assert_array_equal(before.probabilities(obs)[1], after.probabilities(obs)[1])
    assert after.masked == (algo == "maskable_ppo")


def _format_observations(name: str, seeds: range) -> list[dict]:
    """Observations of ``observations_of`` (the "dict" env's random legal actions) in format ``name``:
    the env of that format replays the same seeds and actions."""
    plain = tracking_env.parallel_env(observation="dict", config=CONFIG)
    other = tracking_env.parallel_env(observation=name, config=CONFIG)
    rng = np.random.default_rng(0)
    seen = []
    for seed in seeds:
        obs, _ = plain.reset(seed=seed)
        theirs, _ = other.reset(seed=seed)
        for _ in range(5):
            seen.append(theirs)
            actions = {a: int(rng.choice(np.flatnonzero(o["action_mask"]))) for a, o in obs.items()}
            obs, theirs = plain.step(actions)[0], other.step(actions)[0]
    return seen


def test_a_model_acts_the_same_on_every_observation_format() -> None:
    """A model of the float map gives, bit for bit, the same action probabilities on the default
    "flat" env (each Box read back as the dict) as on the "dict" env it was trained on, and refuses
    the "image" env's rounded maps; a model of the image map acts the same on all three formats."""
    from sb3_contrib import MaskablePPO

    policy = fresh_model("maskable_ppo").policy
    by_format = {}
    for name in ("dict", "flat"):
        env = tracking_env.parallel_env(observation=name, config=CONFIG)
        learned = LearnedPolicy(env, policy)
        by_format[name] = [learned.probabilities(obs)[1] for obs in _format_observations(name, range(2))]
    np.testing.assert_array_equal(np.array(by_format["flat"]), np.array(by_format["dict"]))
    with pytest.raises(
        ValueError, match=r"trained on the float map .* build the env with observation='flat'"
    ):
        LearnedPolicy(tracking_env.parallel_env(observation="image", config=CONFIG), policy)

    from training import MultiAgentVecEnv

    images = MultiAgentVecEnv([lambda: tracking_env.parallel_env(observation="image", config=CONFIG)])
    image_policy = MaskablePPO(
        "MultiInputPolicy", images, n_steps=16, batch_size=16, seed=0, device="cpu"
    ).policy
    images.close()
    by_format = {}
    for name in ("image", "dict", "flat"):
        env = tracking_env.parallel_env(observation=name, config=CONFIG)
        learned = LearnedPolicy(env, image_policy)
        by_format[name] = [learned.probabilities(obs)[1] for obs in _format_observations(name, range(1))]
    for name in ("dict", "flat"):
        np.testing.assert_array_equal(np.array(by_format[name]), np.array(by_format["image"]))


def test_the_same_weights_always_give_the_same_file(tmp_path: Path) -> None:
    # safetensors writes a header's alias table in a new order at every save; the file has none.
    policy = fresh_model("maskable_ppo").policy
    files = [save_policy(policy, tmp_path / str(k)) / "policy.safetensors" for k in range(4)]
    assert len({f.read_bytes() for f in files}) == 1
    with safetensors.safe_open(str(files[0]), "pt") as opened:
        names = set(opened.keys())
        assert opened.metadata() is None
    assert names == {n for n in policy.state_dict() if not n.startswith(("pi_features", "vf_features"))}


def test_the_load_path_unpickles_nothing(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    save_policy(fresh_model("maskable_ppo").policy, tmp_path)

    def refuse(*args: Any, **kwargs: Any) -> None:
        raise AssertionError("something unpickled on the safe load path")

    for owner, name in [(pickle, "load"), (pickle, "loads"), (torch, "load"), (cloudpickle, "loads")]:
        monkeypatch.setattr(owner, name, refuse)
    monkeypatch.setattr(pickle, "Unpickler", refuse)
    policy = LearnedPolicy.load(tmp_path, tracking_env.parallel_env(config=CONFIG))
    assert policy.masked


def crafted_sb3_zip(tmp_path: Path, marker: Path) -> Path:
    """A real SB3 zip whose ``data`` JSON gained a cloudpickle payload, as SB3 serializes objects."""
    path = tmp_path / "crafted.zip"
    fresh_model("maskable_ppo").save(path)
    with zipfile.ZipFile(path) as archive:
        members = {name: archive.read(name) for name in archive.namelist()}
    data = json.loads(members["data"])
    data["payload"] = {
        ":type:": "<class 'object'>",
        ":serialized:": base64.b64encode(cloudpickle.dumps(Payload(marker))).decode(),
    }
    members["data"] = json.dumps(data).encode()
    with zipfile.ZipFile(path, "w") as archive:
        for name, content in members.items():
            archive.writestr(name, content)
    return path


def test_a_crafted_sb3_zip_is_refused_and_its_payload_never_runs(tmp_path: Path) -> None:
    marker = tmp_path / "pwned"
    path = crafted_sb3_zip(tmp_path, marker)
    env = tracking_env.parallel_env(config=CONFIG)
    with pytest.raises(
        UntrustedModelError, match=r"unpickling.*training\.convert --trust .*learned\+trust:.*trust=True"
    ):
        LearnedPolicy.load(path, env)
    with pytest.raises(UntrustedModelError):
        make_policy(f"learned:{path}", env)
    assert not marker.exists()
    # The payload is live: loading the zip with SB3, as trust does, runs it.
    make_policy(f"learned+trust:{path}", env)
    assert marker.exists()


def test_a_weights_file_holding_a_pickle_payload_is_refused(tmp_path: Path) -> None:
    marker = tmp_path / "pwned"
    save_policy(fresh_model("ppo").policy, tmp_path)
    weights = tmp_path / "policy.safetensors"
    torch.save({"weights": Payload(marker)}, weights)
    settings = json.loads((tmp_path / "policy.json").read_text())
    settings["weights"]["sha256"] = hashlib.sha256(weights.read_bytes()).hexdigest()
    (tmp_path / "policy.json").write_text(json.dumps(settings))
    with pytest.raises(ModelFormatError, match="is not a safetensors file"):
        load_policy(tmp_path)
    assert not marker.exists()
    # torch.load with weights_only=True refuses it as well; without, the payload runs.
    pickled = weights.rename(tmp_path / "weights.pt")  # torch.load reads *.safetensors with safetensors
    with pytest.raises(pickle.UnpicklingError):
        torch.load(pickled, weights_only=True)
    assert not marker.exists()
    torch.load(pickled, weights_only=False)
    assert marker.exists()


def edit_settings(directory: Path, change: Any) -> None:
    settings = json.loads((directory / "policy.json").read_text())
    change(settings)
    (directory / "policy.json").write_text(json.dumps(settings))


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda s: s.update(format="sb3"), "'format' must be 'tracking-env-policy'"),
        (lambda s: s.update(format_version=2), "format_version 2 is not supported"),
        (lambda s: s.update(algorithm="dqn"), "algorithm 'dqn' is not one of"),
        (lambda s: s["policy"].update(activation_fn="os.system"), "activation_fn 'os.system' is not one of"),
        (
            lambda s: s["policy"]["features_extractor"].update({"class": "builtins.eval"}),
            "class 'builtins.eval' is not one of",
        ),
        (
            lambda s: s["policy"]["features_extractor"]["kwargs"].update(cmd="rm"),
            "TrackingExtractor: extractor setting 'cmd' is not known",
        ),
        (lambda s: s["policy"].update(net_arch={"pi": [10**9]}), "net_arch"),
        (lambda s: s["observation_space"]["spaces"]["map"].update(dtype="object"), "not a numeric dtype"),
        (lambda s: s["weights"].update(sha256="0" * 64), "does not match the sha256"),
        (
            lambda s: s["policy"]["features_extractor"]["kwargs"].update(cnn_dim=100),
            r"tensor 'features_extractor.cnn_head.0.bias' is F32 of shape \[128\], the settings imply F32 of "
            r"shape \[100\]",
        ),
        (
            lambda s: s["observation_space"]["spaces"]["vector"].update(shape=[12]),
            "the policy cannot be built from it",
        ),
    ],
)
def test_malformed_settings_are_refused_naming_the_field(tmp_path: Path, change: Any, message: str) -> None:
    save_policy(fresh_model("maskable_ppo").policy, tmp_path)
    edit_settings(tmp_path, change)
    with pytest.raises(ModelFormatError, match=message):
        load_policy(tmp_path)


def test_missing_and_foreign_files(tmp_path: Path) -> None:
    env = tracking_env.parallel_env(config=CONFIG)
    with pytest.raises(FileNotFoundError, match="no model at"):
        LearnedPolicy.load(tmp_path / "nothing", env)
    with pytest.raises(FileNotFoundError, match=r"no policy\.json"):
        LearnedPolicy.load(tmp_path, env)
    (tmp_path / "notes.txt").write_text("hello")
    with pytest.raises(ValueError, match="is not a model"):
        LearnedPolicy.load(tmp_path / "notes.txt", env)
    with zipfile.ZipFile(tmp_path / "photos.zip", "w") as archive:
        archive.writestr("a.jpg", b"")
    with pytest.raises(ValueError, match="is a zip but not a stable-baselines3 model"):
        LearnedPolicy.load(tmp_path / "photos.zip", env, trust=True)
    save_policy(fresh_model("ppo").policy, tmp_path / "model")
    (tmp_path / "model" / "policy.safetensors").unlink()
    with pytest.raises(FileNotFoundError, match=r"no policy\.safetensors"):
        LearnedPolicy.load(tmp_path / "model" / "policy.json", env)
    (tmp_path / "model" / "policy.json").write_text("{not json")
    with pytest.raises(ModelFormatError, match="is not valid JSON"):
        load_policy(tmp_path / "model")


def test_spaces_round_trip_through_their_description() -> None:
    env = tracking_env.parallel_env(config=CONFIG)
    space = env.observation_space("uav_0")
    assert space_from_description(json.loads(json.dumps(describe_space(space)))) == space
    uneven = spaces.Box(np.array([0.0, -1.0], np.float32), np.array([1.0, 2.0], np.float32), dtype=np.float32)
    assert describe_space(uneven)["low"] == [0.0, -1.0]
    assert space_from_description(describe_space(uneven)) == uneven
    assert space_from_description(describe_space(spaces.Discrete(5))) == spaces.Discrete(5)
    with pytest.raises(ModelFormatError, match=r"observation_space\.type: 'Tuple' is not one of"):
        space_from_description({"type": "Tuple"}, "observation_space")
    with pytest.raises(ModelFormatError, match="must be positive integers of at most"):
        space_from_description(
            {"type": "Box", "shape": [1 << 20, 1 << 20], "dtype": "float32", "low": 0, "high": 1}
        )
    with pytest.raises(ModelFormatError, match=r"space\.n: 0 must be at least 1"):
        space_from_description({"type": "Discrete", "n": 0})


def test_policy_specs_and_their_options(tmp_path: Path) -> None:
    save_policy(fresh_model("ppo").policy, tmp_path)
    env = tracking_env.parallel_env(observation="dict", config=CONFIG)
    policy = make_policy(f"learned:{tmp_path}", env, deterministic=False)
    assert isinstance(policy, LearnedPolicy) and not policy.deterministic
    with pytest.raises(ValueError, match="trust comes from the spec's prefix"):
        make_policy(f"learned:{tmp_path}", env, trust=True)
    with pytest.raises(ValueError, match="bad options"):
        make_policy(f"learned:{tmp_path}", env, horizon=3)
    with pytest.raises(ValueError, match=r"policy='learned:': learned needs an argument, learned:ARGUMENT"):
        make_policy("learned:", env)
    with pytest.raises(ValueError, match=r"policy='learned': learned needs an argument"):
        make_policy("learned", env)


def test_the_evaluation_cli_refuses_a_crafted_zip_unless_trusted(tmp_path: Path) -> None:
    from baselines.evaluate import build_policy, main

    marker = tmp_path / "pwned"
    path = crafted_sb3_zip(tmp_path, marker)
    out = tmp_path / "results"
    common = ("--scenario", "fig6", "--episodes", "1", "--workers", "1", "--quiet", "--no-gif")
    with pytest.raises(SystemExit) as refused:
        main([*common, "--policy", f"learned:{path}", "--out", str(out)])
    assert refused.value.code == 2
    assert not marker.exists() and not out.exists()
    # The trust switch is a policy spec of its own, which the CLI accepts like any other.
    env = tracking_env.parallel_env(config=CONFIG)
    build_policy(f"learned+trust:{path}", env)
    assert marker.exists()
