"""The model shipped in training/models/ is in our format, loads without unpickling anything,
and scores on held-out test cities what its README records."""

from __future__ import annotations

import json
import pickle
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from baselines.evaluate import run_episode
from baselines.policies import make_policy
from tracking_env.distributions import heldout_configs
from tracking_env.env import UrbanTrackingEnv
from training import LearnedPolicy

SHIPPED = Path(__file__).resolve().parents[2] / "training" / "models" / "mppo_mixed_dagger"
# The model README's short check: the first 6 held-out test cities (never trained on), seed 0,
# deterministic actions: the mean joint P_D of each episode, then their mean.
RECORDED_JOINT_PD = (0.07179, 0.09609, 0.09016, 0.11756, 0.0367, 0.17278)
RECORDED_MEAN_JOINT_PD = float(np.mean(RECORDED_JOINT_PD))


def test_the_shipped_model_is_our_format_only() -> None:
    names = sorted(p.name for p in SHIPPED.iterdir())
    assert "policy.json" in names and "policy.safetensors" in names
    assert not [n for n in names if n.endswith((".zip", ".pth", ".pt", ".pkl"))]
    settings = json.loads((SHIPPED / "policy.json").read_text())
    assert settings["algorithm"] == "maskable_ppo" and settings["training"]["seed"] == 0
    data = settings["training"]["data"]
    # Trained on the training distribution only: no dataset of a held-out set.
    assert {d["distribution"] for d in data["datasets"]} == {"train:mixed"}
    assert {d["heldout"] for d in data["datasets"]} == {None}


def test_shipped_model_loads_without_pickle_and_scores_its_recorded_held_out_joint_pd(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    def refuse(*args: Any, **kwargs: Any) -> None:
        raise AssertionError("something unpickled")

    cities = heldout_configs("heldout:cities")[: len(RECORDED_JOINT_PD)]
    learned_pd, random_pd = [], []
    for config in cities:
        env = UrbanTrackingEnv(config=config)
        with monkeypatch.context() as patch:
            for owner, name in [(pickle, "loads"), (pickle, "load"), (pickle, "Unpickler"), (torch, "load")]:
                patch.setattr(owner, name, refuse)
            learned = make_policy(f"learned:{SHIPPED}", env)
        assert isinstance(learned, LearnedPolicy) and learned.masked
        learned_pd.append(run_episode(env, learned, 0).joint_pd.mean())
        random_pd.append(run_episode(env, make_policy("random", env), 0).joint_pd.mean())
    # Random moves average a joint P_D of about 0.014 on these cities and the auction planner
    # 0.133. The tolerance allows small changes of the environment; an untrained network or
    # wrong weights score near random.
    assert np.mean(learned_pd) == pytest.approx(RECORDED_MEAN_JOINT_PD, abs=0.02)
    assert np.mean(learned_pd) > 4 * np.mean(random_pd)
