"""RLlib: its PettingZoo parameter-sharing example, as docs/libraries.md gives it, on the default
env (in ``.venv-rllib``, where ``.ci/run`` installs the ``rllib`` extra)."""

from __future__ import annotations

import math

import pytest

pytest.importorskip("ray.rllib")


def test_the_parameter_sharing_example_trains_one_module_for_every_agent(recipe, one_torch_thread) -> None:
    """One iteration of 120 env steps (six 20-step episodes of 2 UAVs + 1 UGV): every agent's 120
    steps go to the one module "p0" (360), whose default encoder reads the 19224-entry Box
    (9,976,326 parameters, as the page says), and its PPO losses are finite."""
    result = recipe("Parameter sharing")["result"]
    runners = result["env_runners"]
    assert runners["num_env_steps_sampled_lifetime"] == 120 and runners["num_episodes_lifetime"] == 6
    assert runners["num_agent_steps_sampled_lifetime"] == {"uav_0": 120, "uav_1": 120, "ugv_0": 120}
    assert runners["num_module_steps_sampled_lifetime"] == {"p0": 360}
    assert result["learners"]["__all_modules__"]["num_trainable_parameters"] == 9_976_326
    learner = result["learners"]["p0"]
    assert math.isfinite(learner["policy_loss"]) and math.isfinite(learner["vf_loss"])
