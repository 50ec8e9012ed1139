"""The RLlib adapter: regrouped spaces and observations, the env's rewards, episode ends with ``__all__``."""

from __future__ import annotations

import numpy as np
import pytest
from gymnasium import spaces

import tracking_env
from tracking_env.config import make_config
from training.rllib_env import RLlibTrackingEnv

# 1 UAV + 1 UGV, 3 steps of 2 s.
CONFIG = make_config("fig9", duration_s=6).to_dict()


def test_observations_are_regrouped_into_observations_and_a_float_mask() -> None:
    adapter = RLlibTrackingEnv({"configs": [CONFIG]})
    assert adapter.possible_agents == ["uav_0", "ugv_0"]
    space = adapter.observation_spaces["ugv_0"]
    assert set(space.spaces) == {"observations", "action_mask"}
    assert space["observations"]["map"].shape == (8, 49, 49)
    assert space["observations"]["vector"].shape == (11,)
    assert space["action_mask"] == spaces.Box(0.0, 1.0, (5,), np.float32)
    assert adapter.action_spaces["uav_0"] == spaces.Discrete(5)
    observations, infos = adapter.reset(seed=4)
    assert infos == {}
    for agent, obs in observations.items():
        assert space.contains(obs), agent


def test_steps_give_the_env_s_observations_rewards_and_end() -> None:
    adapter = RLlibTrackingEnv({"configs": [CONFIG]})
    env = tracking_env.parallel_env(config=CONFIG, observation="dict")
    ours, _ = adapter.reset(seed=7)
    theirs, _ = env.reset(seed=7)
    actions = [{"uav_0": 4, "ugv_0": 0}, {"uav_0": 0, "ugv_0": 1}, {"uav_0": 2, "ugv_0": 2}]
    for k, action in enumerate(actions):
        for agent in env.possible_agents:
            np.testing.assert_array_equal(ours[agent]["observations"]["map"], theirs[agent]["map"])
            np.testing.assert_array_equal(ours[agent]["observations"]["vector"], theirs[agent]["vector"])
            np.testing.assert_array_equal(
                ours[agent]["action_mask"], theirs[agent]["action_mask"].astype(np.float32)
            )
        legal = {agent: a if theirs[agent]["action_mask"][a] else 0 for agent, a in action.items()}
        ours, rewards, terminated, truncated, infos = adapter.step(legal)
        theirs, env_rewards, _, _, _ = env.step(legal)
        assert rewards == {agent: float(r) for agent, r in env_rewards.items()}
        assert rewards["uav_0"] == rewards["ugv_0"]  # the shared team reward
        last = k == len(actions) - 1
        # 6 s at 2 s a step: truncated for every agent after the third step, never terminated.
        assert truncated == {"uav_0": last, "ugv_0": last, "__all__": last}
        assert terminated == {"uav_0": False, "ugv_0": False, "__all__": False}
        assert infos == {}


def test_several_scenarios_alternate_over_the_sampling_envs() -> None:
    fig12 = make_config("fig12", duration_s=6).to_dict()

    class Context(dict):
        """RLlib's EnvContext: a dict with the runner's and the copy's indices."""

        def __init__(self, worker: int, vector: int) -> None:
            super().__init__(configs=[CONFIG, fig12, CONFIG], envs_per_runner=2)
            self.worker_index, self.vector_index = worker, vector

    motions = [RLlibTrackingEnv(Context(w, v)).env.config.target.motion for w in (1, 2) for v in (0, 1)]
    # Copies (runner 1: 0, 1; runner 2: 2, 3) take configs 0, 1, 2, 0: fig9, fig12, fig9, fig9.
    assert motions == ["waypoints", "streets", "waypoints", "waypoints"]
    with pytest.raises(ValueError, match="needs 'configs'"):
        RLlibTrackingEnv({})
