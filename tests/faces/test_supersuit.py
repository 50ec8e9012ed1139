"""stable-baselines3 + SuperSuit: PettingZoo's SB3 tutorial, as docs/libraries.md gives it, on the
default env (``.ci/run`` installs the ``supersuit`` extra beside the ``training`` one)."""

from __future__ import annotations

import pytest

pytest.importorskip("supersuit")
pytest.importorskip("stable_baselines3")


def test_pettingzoos_sb3_tutorial_trains_an_mlp_on_the_default_box(recipe, one_torch_thread) -> None:
    """SuperSuit's vector env has one slot per agent of each copy (2 copies of 4 agents: 8), each
    observing the flat Box; ``MlpPolicy`` reads it (19224 inputs, 2,469,510 parameters, as the
    page says) and one PPO update runs on the 256 collected steps."""
    namespace = recipe("stable-baselines3 + SuperSuit")
    model, env = namespace["model"], namespace["env"]
    assert env.num_envs == 8
    assert model.observation_space.shape == (5 + 8 * 49 * 49 + 11,)
    assert model.policy.mlp_extractor.policy_net[0].in_features == 19224
    assert sum(p.numel() for p in model.policy.parameters()) == 2_469_510
    assert model.num_timesteps == 256 and model._n_updates == 1
