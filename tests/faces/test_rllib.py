"""RLlib: its PettingZoo parameter-sharing example, as docs/libraries.md gives it, on the default
env (in ``.venv-rllib``, where ``.ci/run`` installs the ``rllib`` extra)."""

from __future__ import annotations

import math

import pytest

pytest.importorskip("ray.rllib")


def test_the_parameter_sharing_example_trains_one_module_for_every_agent(recipe, one_torch_thread) -> None:
    """One iteration of 120 agent steps (2 UAVs + 1 UGV: 40 env steps, two 20-step episodes):
    RLlib's default encoder reads the 19224-entry Box, every agent maps to the one module "p0",
    and its PPO losses are finite."""
    namespace = recipe("Parameter sharing")
    result = namespace["result"]
    assert result["env_runners"]["num_env_steps_sampled_lifetime"] >= 40
    assert set(result["learners"]) >= {"p0"}
    learner = result["learners"]["p0"]
    assert math.isfinite(learner["policy_loss"]) and math.isfinite(learner["vf_loss"])
    assert result["env_runners"]["num_episodes_lifetime"] >= 2
