"""A trained stable-baselines3 model as a :class:`baselines.policies.Policy`.

:class:`LearnedPolicy` drives every agent of a tracking env with one shared network (PPO or
sb3-contrib's MaskablePPO, as saved by ``python -m training.train``), so that the evaluation
harness runs it side by side with the planners::

    python -m baselines.evaluate --scenario fig9 --policy learned:runs/ppo/model.zip auction random

Action choice, per agent, from the network's action probabilities p (one batched forward pass
for the whole team):

- MaskablePPO: p is already restricted to the legal actions (the observation's action mask);
  deterministic mode takes the most probable action, sampling mode draws from p.
- PPO (trained without masks): deterministic mode takes the most probable action; sampling
  mode draws from p. If that action is illegal (masked out), the legal action with the highest
  probability is taken instead, so the env never receives a masked move.

Sampling uses the policy's own generator, reseeded by ``reset(seed)``: equal seeds give equal
episodes.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from gymnasium import spaces
from sb3_contrib import MaskablePPO
from sb3_contrib.common.maskable.policies import MaskableActorCriticPolicy
from stable_baselines3 import PPO
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.save_util import load_from_zip_file

from baselines.policies import Actions, Observations, Policy
from tracking_env.env import UrbanTrackingEnv
from training.vec_env import MASK_KEY

#: The algorithms a saved model may come from, by name.
ALGORITHMS: dict[str, type[BaseAlgorithm]] = {"ppo": PPO, "maskable_ppo": MaskablePPO}


def algorithm_of(path: str | Path) -> type[BaseAlgorithm]:
    """PPO or MaskablePPO, from the policy class stored in a saved model's zip."""
    data, _, _ = load_from_zip_file(path, load_data=True, device="cpu")
    if data is None or "policy_class" not in data:
        raise ValueError(f"{path} holds no stable-baselines3 model data")
    policy_class = data["policy_class"]
    if isinstance(policy_class, type) and issubclass(policy_class, MaskableActorCriticPolicy):
        return MaskablePPO
    return PPO


class LearnedPolicy(Policy):
    """A PPO / MaskablePPO model acting for every agent of a tracking env (parameter sharing).

    Args:
        env: the env to act in; its observation and action spaces must be the model's.
        model: the trained model.
        deterministic: take the most probable (legal) action instead of sampling.
        seed: seed of the sampling generator (used when ``deterministic`` is False).

    Raises:
        ValueError: the env's spaces differ from the model's.
    """

    name = "learned"

    def __init__(
        self, env: UrbanTrackingEnv, model: BaseAlgorithm, deterministic: bool = True, seed: int | None = None
    ) -> None:
        super().__init__(env)
        check_spaces(model, env)
        self.model = model
        self.deterministic = deterministic
        self.masked = isinstance(model, MaskablePPO)
        self.rng = np.random.default_rng(seed)

    @classmethod
    def load(
        cls, path: str | Path, env: UrbanTrackingEnv, deterministic: bool = True, num_threads: int | None = 1
    ) -> LearnedPolicy:
        """Load a model saved by ``training.train`` (PPO or MaskablePPO zip) for ``env``.

        Args:
            path: the model's ``.zip``.
            env: the env to act in.
            deterministic: see the class.
            num_threads: torch intra-op threads of this process (``torch.set_num_threads``;
                None leaves it alone). One thread is the fastest for one team's small batch and
                keeps parallel evaluation workers from oversubscribing the cores.

        Raises:
            FileNotFoundError: no file at ``path``.
            ValueError: not a PPO / MaskablePPO model, or the env's spaces differ from the model's.
        """
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"no model file at {path}")
        if num_threads is not None:
            torch.set_num_threads(num_threads)
        algorithm = algorithm_of(path)
        model = algorithm.load(path, device="cpu")
        try:
            return cls(env, model, deterministic)
        except ValueError as err:
            raise ValueError(f"the model {path} does not fit this env: {err}") from err

    def reset(self, seed: int | None = None) -> None:
        if seed is not None:
            self.rng = np.random.default_rng(seed)

    def probabilities(self, observations: Observations) -> tuple[list[str], np.ndarray, np.ndarray]:
        """The agents, their action probabilities (N, A) and legal-action masks (N, A) bool."""
        agents = [agent for agent in self.env.possible_agents if agent in observations]
        batch = {key: np.stack([observations[a][key] for a in agents]) for key in observations[agents[0]]}
        masks = batch[MASK_KEY].astype(bool)
        policy = self.model.policy
        with torch.no_grad():
            obs_tensor, _ = policy.obs_to_tensor(batch)
            if self.masked:
                distribution = policy.get_distribution(obs_tensor, action_masks=masks)
            else:
                distribution = policy.get_distribution(obs_tensor)
            probs = distribution.distribution.probs.cpu().numpy().astype(np.float64)
        return agents, probs, masks

    def act(self, observations: Observations) -> Actions:
        """One legal action per agent of ``observations`` (see the module for the rule)."""
        agents, probs, masks = self.probabilities(observations)
        actions = {}
        for agent, p, legal in zip(agents, probs, masks, strict=True):
            choice = int(np.argmax(p) if self.deterministic else self.rng.choice(len(p), p=p / p.sum()))
            if not legal[choice]:
                choice = int(np.argmax(np.where(legal, p, -1.0)))
            actions[agent] = choice
        return actions


def check_spaces(model: BaseAlgorithm, env: UrbanTrackingEnv) -> None:
    """Raise ``ValueError`` unless every agent of ``env`` has the model's observation and action space."""
    for agent in env.possible_agents:
        observation_space = env.observation_space(agent)
        if model.observation_space != observation_space:
            raise ValueError(
                f"the model was trained on observations {_describe(model.observation_space)} but agent "
                f"{agent!r} observes {_describe(observation_space)} (a different grid size or action set?)"
            )
        if model.action_space != env.action_space(agent):
            raise ValueError(
                f"the model acts in {model.action_space} but agent {agent!r} acts in {env.action_space(agent)}"
            )


def _describe(space: spaces.Space) -> str:
    if isinstance(space, spaces.Dict):
        return "{" + ", ".join(f"{k}: {_describe(v)}" for k, v in space.spaces.items()) + "}"
    if isinstance(space, spaces.Box):
        return f"Box{tuple(space.shape)} {space.dtype}"
    return str(space)
