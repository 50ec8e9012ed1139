"""Learned policies for the tracking env (stable-baselines3 PPO and sb3-contrib MaskablePPO).

- :class:`MultiAgentVecEnv`: an SB3 ``VecEnv`` over K copies of a PettingZoo parallel env, one
  slot per agent (parameter sharing), with seeding, time-limit truncation flags, automatic
  resets, action masks and optional subprocess stepping.
- :class:`TrackingExtractor`: the agent-centred CNN + MLP feature extractor.
- :class:`LearnedPolicy`: a saved model as a :class:`baselines.policies.Policy`, so that
  ``python -m baselines.evaluate --policy learned:PATH`` runs it next to the planners.
- ``python -m training.train``: the training CLI (see :mod:`training.train`).

>>> import tracking_env
>>> from training import LearnedPolicy
>>> env = tracking_env.parallel_env(scenario="fig9")
>>> policy = LearnedPolicy.load("training/models/mppo_fig9/model.zip", env)  # doctest: +SKIP
>>> observations, infos = env.reset(seed=0)
>>> actions = policy.act(observations)  # doctest: +SKIP
"""

from training.features import TrackingExtractor
from training.policy import LearnedPolicy
from training.vec_env import MultiAgentVecEnv

__all__ = ["LearnedPolicy", "MultiAgentVecEnv", "TrackingExtractor"]
