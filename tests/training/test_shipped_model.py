"""The models shipped in training/models/ are in our format, load without unpickling anything,
and score on held-out test cities what their READMEs record: the shipped policy
(``mppo_mixed_dagger_ppo``, MaskablePPO fine-tuned from the clone) and the clone it started from
(``mppo_mixed_dagger``)."""

from __future__ import annotations

import json
from collections.abc import Callable
from contextlib import AbstractContextManager
from pathlib import Path

import numpy as np
import pytest

import training
from baselines.evaluate import run_episode
from baselines.policies import make_policy
from tracking_env.distributions import heldout_configs
from tracking_env.env import UrbanTrackingEnv
from training import LearnedPolicy

# The models as installed: the package's own data (in a checkout, the source tree; from a wheel,
# the installed copy).
MODELS = Path(training.__file__).resolve().parent / "models"
SHIPPED = MODELS / "mppo_mixed_dagger_ppo"
CLONE = MODELS / "mppo_mixed_dagger"
# Each model README's short check: the first 6 held-out test cities (never trained on), seed 0,
# deterministic actions: the mean joint P_D of each episode.
RECORDED_JOINT_PD = {
    SHIPPED: (0.09911, 0.08438, 0.13992, 0.1209, 0.10492, 0.18665),
    CLONE: (0.07179, 0.09609, 0.09016, 0.11756, 0.0367, 0.17278),
}


@pytest.mark.parametrize("model", [SHIPPED, CLONE], ids=lambda p: p.name)
def test_the_shipped_models_are_our_format_only(model: Path) -> None:
    names = sorted(p.name for p in model.iterdir())
    assert "policy.json" in names and "policy.safetensors" in names
    assert not [n for n in names if n.endswith((".zip", ".pth", ".pt", ".pkl"))]
    settings = json.loads((model / "policy.json").read_text())
    assert settings["algorithm"] == "maskable_ppo" and settings["training"]["seed"] == 0


def test_the_clone_learned_from_the_training_distribution_only() -> None:
    data = json.loads((CLONE / "policy.json").read_text())["training"]["data"]
    # No dataset of a held-out set.
    assert {d["distribution"] for d in data["datasets"]} == {"train:mixed"}
    assert {d["heldout"] for d in data["datasets"]} == {None}


def test_the_shipped_policy_is_the_clone_fine_tuned_on_the_training_distribution() -> None:
    training = json.loads((SHIPPED / "policy.json").read_text())["training"]
    clone_weights = json.loads((CLONE / "policy.json").read_text())["weights"]["sha256"]
    assert training["init_from"] == {
        "directory": "training/models/mppo_mixed_dagger",
        "sha256": clone_weights,
    }
    assert training["scenario_distribution"] == "train:mixed" and training["scenarios"] == []
    assert training["fine_tuning"] == {"value_warmup": 32768, "anchor_coef": 1.0}


@pytest.mark.parametrize("model", [SHIPPED, CLONE], ids=lambda p: p.name)
def test_shipped_model_loads_without_pickle_and_scores_its_recorded_held_out_joint_pd(
    model: Path, no_unpickling: Callable[[], AbstractContextManager[None]]
) -> None:
    recorded = RECORDED_JOINT_PD[model]

    cities = heldout_configs("heldout:cities")[: len(recorded)]
    learned_pd, random_pd = [], []
    for config in cities:
        env = UrbanTrackingEnv(config=config)
        with no_unpickling():
            learned = make_policy(f"learned:{model}", env)
        assert isinstance(learned, LearnedPolicy) and learned.masked
        learned_pd.append(run_episode(env, learned, 0).joint_pd.mean())
        random_pd.append(run_episode(env, make_policy("random", env), 0).joint_pd.mean())
    # Random moves average a joint P_D of about 0.014 on these cities and the auction planner
    # 0.133; the clone 0.0975 and the fine-tuned policy 0.1226. The tolerance allows small
    # changes of the environment; an untrained network or wrong weights score near random.
    assert np.mean(learned_pd) == pytest.approx(float(np.mean(recorded)), abs=0.02)
    assert np.mean(learned_pd) > 4 * np.mean(random_pd)
