"""The leaf value shipped in training/models/auction_leaf_value loads without unpickling anything
and gives the auction on held-out test cities what its README records."""

from __future__ import annotations

import json
from collections.abc import Callable
from contextlib import AbstractContextManager
from pathlib import Path

import numpy as np
import pytest

import training
from baselines.evaluate import run_episode
from baselines.leaf_value import coarse_mass
from baselines.policies import AuctionPlanner, make_policy
from tracking_env.distributions import heldout_configs
from tracking_env.env import UrbanTrackingEnv

SHIPPED = Path(training.__file__).resolve().parent / "models" / "auction_leaf_value"
# The README's short check: the first 3 held-out test cities (never recorded or fitted on), seed
# 0, 1 UAV + 1 UGV: the mean joint P_D of each episode, the auction with the leaf value and without.
RECORDED_VALUE = (0.04215, 0.1512, 0.18444)
RECORDED_JOINT_PD = {"auction+value": RECORDED_VALUE, "auction": (0.14951, 0.06068, 0.09872)}


def test_the_shipped_leaf_value_is_our_format_and_was_fitted_on_training_distributions_only() -> None:
    names = sorted(p.name for p in SHIPPED.iterdir())
    assert names == ["README.md", "history.csv", "learning_curve.png", "value.json", "value.safetensors"]
    settings = json.loads((SHIPPED / "value.json").read_text())
    data = settings["training"]["data"]
    assert {d["distribution"] for d in data} == {"train:mixed", "train:streets"}
    assert {d["heldout"] for d in data} == {None}
    assert settings["target"] == {"steps": 10, "gamma": 1.0, "reward": "joint_pd"}
    assert settings["leaf_weight"] == 0.3 and settings["training"]["seed"] == 0


def test_the_shipped_leaf_value_scores_its_recorded_held_out_joint_pd(
    no_unpickling: Callable[[], AbstractContextManager[None]],
) -> None:

    got: dict[str, list[float]] = {"auction+value": [], "auction": []}
    for config in heldout_configs("heldout:cities")[: len(RECORDED_VALUE)]:
        env = UrbanTrackingEnv(config=config)
        # The kernels the planner compiles load their numba caches (ours, which numba unpickles)
        # before the check that the model folder unpickles nothing.
        coarse_mass(np.zeros((3, 3)), 3, np.empty((1, 1)))
        make_policy("auction", env)
        with no_unpickling():
            planner = make_policy(f"auction+value:{SHIPPED}", env)
        assert isinstance(planner, AuctionPlanner) and planner.leaf_scorer is not None
        got["auction+value"].append(float(run_episode(env, planner, 0).joint_pd.mean()))
        got["auction"].append(float(run_episode(env, make_policy("auction", env), 0).joint_pd.mean()))
    # The plain auction is deterministic here: its figures hold to rounding. The tolerance of the
    # planner with the leaf value allows float32 rounding of the network on another machine to
    # flip a near-tie of the tree, which changes an episode from there on.
    np.testing.assert_allclose(got["auction"], RECORDED_JOINT_PD["auction"], atol=1e-4)
    assert np.mean(got["auction+value"]) == pytest.approx(float(np.mean(RECORDED_VALUE)), abs=0.02)
