"""The tracking env as an RLlib ``MultiAgentEnv``, with observations regrouped for masking.

:class:`RLlibTrackingEnv` wraps one :class:`tracking_env.env.UrbanTrackingEnv` (PettingZoo's
parallel API) for RLlib's new API stack. Every agent observes

- ``observations``: ``Dict(map=Box(8, 49, 49) float32, vector=Box(11,) float32)``, the env's own
  map channels and vector;
- ``action_mask``: ``Box(0, 1, (5,), float32)``, 1 for a legal action (the env's int8 mask as a float,
  the layout of RLlib's action-masking example, ``{"observations", "action_mask"}``).

Actions, the shared team reward and the agent names (``uav_i``, ``ugv_i``) are the env's. Every
agent acts at every step and the episode ends for all of them at once; ``__all__`` follows the
env's terminations and truncations. Infos are left empty: the metrics come from
``baselines.evaluate`` runs, and RLlib would otherwise copy the env's nested infos into every
episode.

We wrap the env ourselves rather than through ``ParallelPettingZooEnv`` to regroup the
observations, to pass seeds through as they are, and to leave rendering out of training.

Built by RLlib from its ``env_config``: ``{"configs": [Config.to_dict(), ...], "envs_per_runner":
n}``; the copy with vector index v on env runner w (numbered from 1; 0 is the local runner) takes
config ``((w - 1) * n + v) % len(configs)`` (``v % len(configs)`` on the local runner), so several
scenarios alternate across the sampling envs as they do across the SB3 backend's copies.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces
from ray.rllib.env.multi_agent_env import MultiAgentEnv

from tracking_env.env import UrbanTrackingEnv

#: Key of the env's own observation parts, and of the legal-action mask.
OBSERVATIONS_KEY, MASK_KEY = "observations", "action_mask"


def regrouped_space(space: spaces.Dict) -> spaces.Dict:
    """The adapter's observation space of an env observation space (``map``, ``vector``, ``action_mask``)."""
    n_actions = space[MASK_KEY].shape[0]
    return spaces.Dict(
        {
            OBSERVATIONS_KEY: spaces.Dict({"map": space["map"], "vector": space["vector"]}),
            MASK_KEY: spaces.Box(0.0, 1.0, (n_actions,), np.float32),
        }
    )


def regroup(observation: Mapping[str, np.ndarray]) -> dict[str, Any]:
    """One agent's env observation as the adapter gives it (mask as float32 0/1)."""
    return {
        OBSERVATIONS_KEY: {"map": observation["map"], "vector": observation["vector"]},
        MASK_KEY: observation[MASK_KEY].astype(np.float32),
    }


class RLlibTrackingEnv(MultiAgentEnv):
    """A tracking env for RLlib (see the module).

    Args:
        env_config: ``{"configs": [config dicts]}`` (RLlib passes an ``EnvContext``, a dict with
            ``worker_index`` and ``vector_index``); or ``{"config": config dict}`` for one.

    Raises:
        ValueError: no config given, or configs whose teams or spaces differ.
    """

    def __init__(self, env_config: Mapping[str, Any] | None = None) -> None:
        super().__init__()
        worker = int(getattr(env_config, "worker_index", 0) or 0)
        vector = int(getattr(env_config, "vector_index", 0) or 0)
        env_config = dict(env_config or {})
        configs = env_config.get("configs") or ([env_config["config"]] if "config" in env_config else [])
        if not configs:
            raise ValueError("env_config needs 'configs' (a list of config dicts) or 'config' (one)")
        # Env runners are numbered from 1 (0 is the local one, which samples only when there are none).
        per_runner = int(env_config.get("envs_per_runner", 1))
        chosen = configs[(max(0, worker - 1) * per_runner + vector) % len(configs)]
        self.env = UrbanTrackingEnv(config=chosen, observation="dict")
        self.agents = self.possible_agents = list(self.env.possible_agents)
        first = self.possible_agents[0]
        space = regrouped_space(self.env.observation_space(first))
        action = self.env.action_space(first)
        for agent in self.possible_agents:
            if self.env.observation_space(agent) != self.env.observation_space(first):
                raise ValueError(f"agent {agent!r} observes another space than {first!r}: no shared module")
        self.observation_spaces = {agent: space for agent in self.possible_agents}
        self.action_spaces = {agent: action for agent in self.possible_agents}
        self.observation_space = gymnasium.spaces.Dict(self.observation_spaces)
        self.action_space = gymnasium.spaces.Dict(self.action_spaces)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, Any], dict[str, Any]]:
        """Reset the env (``seed`` as the env takes it); every agent's regrouped observation, no infos."""
        observations, _ = self.env.reset(seed=seed, options=options)
        self.agents = list(self.env.agents)
        return {agent: regroup(obs) for agent, obs in observations.items()}, {}

    def step(
        self, action_dict: Mapping[str, Any]
    ) -> tuple[dict[str, Any], dict[str, float], dict[str, bool], dict[str, bool], dict[str, Any]]:
        """One env step with every live agent's action; RLlib's five dicts with ``__all__``."""
        observations, rewards, terminations, truncations, _ = self.env.step(
            {agent: int(action) for agent, action in action_dict.items()}
        )
        self.agents = list(self.env.agents)
        terminated = {agent: bool(flag) for agent, flag in terminations.items()}
        truncated = {agent: bool(flag) for agent, flag in truncations.items()}
        terminated["__all__"] = all(terminated.values()) and bool(terminations)
        truncated["__all__"] = not terminated["__all__"] and not self.env.agents
        return (
            {agent: regroup(obs) for agent, obs in observations.items()},
            {agent: float(reward) for agent, reward in rewards.items()},
            terminated,
            truncated,
            {},
        )

    def close(self) -> None:
        """Close the wrapped env."""
        self.env.close()
