"""``--extractor KEY=VALUE``: checked settings of the feature extractor, carried into the model."""

import json

import pytest
import torch

from tracking_env.config import make_config
from tracking_env.env import UrbanTrackingEnv
from training.extractor_settings import check_extractor_settings, parse_extractor_settings, settings_for_run
from training.features import TrackingExtractor
from training.imitation import clone
from training.imitation import main as imitation_main
from training.model_format import ModelFormatError, load_policy
from training.policy import LearnedPolicy
from training.train import Hyperparameters, init_from, make_model, make_vec_env
from training.train import main as train_main


def test_pairs_parse_to_typed_settings_and_the_last_pair_wins():
    settings = parse_extractor_settings(
        ["view_px=49", "local_radius_cells=24.5", "view_px=31", "cnn_dim=256"]
    )
    assert settings == {"view_px": 31, "local_radius_cells": 24.5, "cnn_dim": 256}
    assert isinstance(settings["view_px"], int) and isinstance(settings["local_radius_cells"], float)
    assert parse_extractor_settings([]) == {}
    # An integer written for a float setting is that float.
    assert parse_extractor_settings(["global_radius=1"]) == {"global_radius": 1.0}


@pytest.mark.parametrize(
    ("pairs", "message"),
    [
        (["foo=1"], "'foo' is not known"),
        (["view_px"], "expected KEY=VALUE"),
        (["=3"], "expected KEY=VALUE"),
        (["view_px=7.5"], "view_px must be an integer"),
        (["view_px=6"], "view_px=6 must be an integer in [7, 255]"),
        (["local_radius_cells=0"], "local_radius_cells=0.0 must be a number in [0.5, 1000.0]"),
        (["global_radius=nan"], "global_radius=nan must be a number"),
        (["cnn_dim=big"], "cnn_dim must be an integer"),
        (["foo=abc"], "'foo' is not known"),
    ],
)
def test_bad_pairs_name_the_setting_and_its_range(pairs, message):
    with pytest.raises(ValueError, match=message.replace("[", r"\[").replace("]", r"\]").replace(".", r"\.")):
        parse_extractor_settings(pairs)


def test_the_extractor_itself_refuses_a_view_its_convolutions_cannot_read():
    space = UrbanTrackingEnv(observation="dict").observation_space("uav_0")
    with pytest.raises(ValueError, match="view_px=5 must be an integer in"):
        TrackingExtractor(space, view_px=5)
    with pytest.raises(ValueError, match="cnn_dim=True"):
        check_extractor_settings({"cnn_dim": True})
    smallest = TrackingExtractor(space, view_px=7)
    maps = torch.zeros(3, *space["map"].shape)
    vector = torch.zeros(3, space["vector"].shape[0])
    mask = torch.ones(3, space["action_mask"].shape[0])
    assert smallest({"map": maps, "vector": vector, "action_mask": mask}).shape == (3, 128 + 64)


def test_clone_with_other_settings_saves_a_model_that_loads_as_that_network(dataset, tmp_path):
    out = tmp_path / "wide"
    clone(dataset, out, epochs=1, progress=False, extractor={"view_px": 49, "local_radius_cells": 24.5})
    policy, settings = load_policy(out)
    assert settings["policy"]["features_extractor"]["kwargs"] == {"view_px": 49, "local_radius_cells": 24.5}
    extractor = policy.features_extractor
    assert extractor.view_px == 49 and extractor.local_radius == pytest.approx(2 * 24.5 / 49)
    # The first layer after the two views sees 32 channels of 11 x 11 pixels per view (49 -> 24 -> 11).
    assert extractor.cnn_head[0].in_features == 2 * 32 * 11 * 11
    run = json.loads((out / "run.json").read_text())
    assert run["features_extractor_kwargs"] == {"view_px": 49, "local_radius_cells": 24.5}
    env = UrbanTrackingEnv()
    observations, _ = env.reset(seed=0)
    actions = LearnedPolicy.load(out, env).act(observations)
    assert set(actions) == set(env.agents)


def test_training_records_the_settings_and_init_from_needs_the_same_network(dataset, tmp_path):
    bc = tmp_path / "bc"
    clone(dataset, bc, epochs=1, progress=False, extractor={"cnn_dim": 32})
    base = ["--scenario", "fig9", "--set", "duration_s=40", "--timesteps", "64", "--n-envs", "1"]
    base += ["--n-steps", "32", "--batch-size", "32", "--eval-episodes", "1", "--quiet"]
    out = tmp_path / "run"
    assert train_main([*base, "--extractor", "cnn_dim=32", "--init-from", str(bc), "--out", str(out)]) == 0
    run = json.loads((out / "run.json").read_text())
    assert run["features_extractor_kwargs"] == {"cnn_dim": 32}
    assert load_policy(out)[0].features_extractor.cnn_head[0].out_features == 32
    vec_env = make_vec_env([make_config("fig9")], 1)
    try:
        with pytest.raises(ValueError, match="not this run's"):
            init_from(make_model("maskable_ppo", vec_env, 0, Hyperparameters()), bc)
    finally:
        vec_env.close()


@pytest.mark.parametrize("cli", ["train", "clone"])
def test_the_clis_refuse_a_bad_setting_before_writing(cli, tmp_path, capsys):
    out = tmp_path / "out"
    with pytest.raises(SystemExit) as exit_info:
        if cli == "train":
            train_main(["--timesteps", "64", "--extractor", "view_px=3", "--out", str(out)])
        else:
            imitation_main(["clone", "--data", str(tmp_path), "--extractor", "views=3", "--out", str(out)])
    assert exit_info.value.code == 2
    assert (
        "view_px=3 must be an integer" if cli == "train" else "'views' is not known"
    ) in capsys.readouterr().err
    assert not out.exists()


def test_init_from_gives_the_loaded_models_settings_and_refuses_another_network(dataset, tmp_path, capsys):
    wide = tmp_path / "wide"
    clone(dataset, wide, epochs=1, progress=False, extractor={"cnn_dim": 32})
    default = tmp_path / "default"
    clone(dataset, default, epochs=1, progress=False)
    assert settings_for_run([], wide) == {"cnn_dim": 32}
    assert settings_for_run(["cnn_dim=32", "view_px=25"], wide) == {"cnn_dim": 32}  # the same network
    assert settings_for_run(["view_px=25"], default) == {}
    assert settings_for_run(["view_px=31"], None) == {"view_px": 31}
    with pytest.raises(ValueError, match="builds another network than the --init-from model's"):
        settings_for_run(["cnn_dim=64"], wide)
    # The CLIs: without --extractor a refit of the wide clone is the wide network...
    out = tmp_path / "refit"
    argv = [
        "clone",
        "--data",
        str(dataset),
        "--epochs",
        "1",
        "--init-from",
        str(wide),
        "--out",
        str(out),
        "--quiet",
    ]
    assert imitation_main(argv) == 0
    assert load_policy(out)[0].features_extractor.cnn_head[0].out_features == 32
    assert json.loads((out / "run.json").read_text())["features_extractor_kwargs"] == {"cnn_dim": 32}
    # ... and another network is refused before anything is built or written.
    for main, args in (
        (
            imitation_main,
            ["clone", "--data", str(dataset), "--init-from", str(wide), "--extractor", "cnn_dim=64"],
        ),
        (train_main, ["--timesteps", "64", "--init-from", str(wide), "--extractor", "cnn_dim=64"]),
    ):
        refused = tmp_path / "refused"
        with pytest.raises(SystemExit) as exit_info:
            main([*args, "--out", str(refused)])
        assert exit_info.value.code == 2
        assert "builds another network" in capsys.readouterr().err
        assert not refused.exists()


def test_a_saved_model_with_a_view_too_small_is_refused_when_read(dataset, tmp_path):
    out = tmp_path / "bc"
    clone(dataset, out, epochs=1, progress=False)
    settings = json.loads((out / "policy.json").read_text())
    settings["policy"]["features_extractor"]["kwargs"]["view_px"] = 5
    (out / "policy.json").write_text(json.dumps(settings))
    with pytest.raises(ModelFormatError, match="view_px=5 must be an integer in"):
        load_policy(out)
