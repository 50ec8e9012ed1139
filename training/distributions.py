"""Training on a scenario distribution: a parallel env that draws a new scenario at every reset.

:class:`DistributionEnv` wraps :class:`tracking_env.UrbanTrackingEnv`: each reset draws a
scenario from a :class:`tracking_env.distributions.ScenarioDistribution` (a new city, target
motion, prior and random starts), checks that its map is not a held-out one
(:func:`tracking_env.distributions.check_not_held_out`) and resets a fresh env of it. The team
is fixed for the env's life (``n_uav``, ``n_ugv``): SB3 needs a fixed number of slots, so a run
trains one team size (train several runs for several sizes). Observation and action spaces do
not depend on the city, so every draw shares them.

Seeding: ``reset(seed=s)`` restarts the env's own generator from ``s``; an unseeded reset
continues it, so a seeded env copy gives the same sequence of scenarios and episodes every time.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, ClassVar

import gymnasium
import numpy as np
from pettingzoo import ParallelEnv

from tracking_env.config import Config
from tracking_env.distributions import ScenarioDistribution, check_not_held_out
from tracking_env.env import UrbanTrackingEnv

#: Largest seed passed to the inner env's reset.
_SEED_SPAN = 2**31


class DistributionEnv(ParallelEnv):
    """A parallel env whose every episode is a fresh draw from a scenario distribution.

    Args:
        distribution: what the scenarios are drawn from.
        n_uav, n_ugv: the fixed team.
        seed: seed of the first draw (None: fresh OS entropy until a seeded reset).
    """

    metadata: ClassVar[dict[str, Any]] = {
        "name": "tracking_env_distribution_v0",
        "render_modes": [],
        "is_parallelizable": True,
    }

    def __init__(
        self, distribution: ScenarioDistribution, n_uav: int = 1, n_ugv: int = 1, seed: int | None = None
    ) -> None:
        self.distribution = distribution
        self.n_uav, self.n_ugv = n_uav, n_ugv
        self.rng = np.random.default_rng(seed)
        self.map_seed = -1
        self.env = self._draw()
        self.possible_agents = list(self.env.possible_agents)
        self.agents: list[str] = []
        self.render_mode = None

    def _draw(self) -> UrbanTrackingEnv:
        config, self.map_seed = self.distribution.draw(self.rng, self.n_uav, self.n_ugv)
        env = UrbanTrackingEnv(config=config, observation="dict")
        check_not_held_out(env.world.city)
        return env

    @property
    def config(self) -> Config:
        """The config of the current episode's scenario."""
        return self.env.config

    def observation_space(self, agent: str) -> gymnasium.Space:
        return self.env.observation_space(agent)

    def action_space(self, agent: str) -> gymnasium.Space:
        return self.env.action_space(agent)

    def reset(
        self, seed: int | None = None, options: Mapping[str, Any] | None = None
    ) -> tuple[dict[str, dict[str, np.ndarray]], dict[str, dict[str, Any]]]:
        """Draw a new scenario (from ``seed`` when given) and reset it."""
        if seed is not None:
            self.rng = np.random.default_rng(seed)
        self.env.close()
        self.env = self._draw()
        observations, infos = self.env.reset(seed=int(self.rng.integers(_SEED_SPAN)), options=options)
        self.agents = list(self.env.agents)
        return observations, infos

    def step(self, actions: Mapping[str, Any]) -> tuple[dict, dict, dict, dict, dict]:
        result = self.env.step(actions)
        self.agents = list(self.env.agents)
        return result

    def state(self) -> np.ndarray:
        return self.env.state()

    def team_knowledge(self) -> Any:
        """The current episode's :meth:`UrbanTrackingEnv.team_knowledge`."""
        return self.env.team_knowledge()

    def close(self) -> None:
        self.env.close()
