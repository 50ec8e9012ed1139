"""Learned policies for the tracking env (stable-baselines3 PPO and sb3-contrib MaskablePPO).

- :class:`MultiAgentVecEnv`: an SB3 ``VecEnv`` over K copies of a PettingZoo parallel env, one
  slot per agent (parameter sharing), with seeding, time-limit truncation flags, automatic
  resets, action masks and optional subprocess stepping.
- :class:`TrackingExtractor`: the agent-centred CNN + MLP feature extractor.
- :class:`LearnedPolicy`: a saved model as a :class:`tracking_env.policies.Policy`, so that
  ``python -m baselines.evaluate --policy learned:PATH`` runs it next to the planners.
- :mod:`training.model_format`: the saved-model format (JSON settings + safetensors weights),
  which loads without unpickling anything.
- ``python -m training.train``: the training CLI (see :mod:`training.train`; fine-tuning a
  loaded clone with a value warm-up and a KL anchor: :mod:`training.anchor`);
  ``python -m training.convert``: a trusted stable-baselines3 zip into our format.

The names load on first use, so ``import training`` works without the ``training`` extra
(PyTorch, stable-baselines3, sb3-contrib, safetensors); using them without it raises
:class:`training.extra.TrainingExtraMissingError` with the install command.

>>> import tracking_env
>>> from training import LearnedPolicy
>>> env = tracking_env.parallel_env(scenario="fig9")
>>> policy = LearnedPolicy.load("training/models/mppo_mixed_dagger_ppo", env)  # doctest: +SKIP
>>> observations, infos = env.reset(seed=0)
>>> actions = policy.act(observations)  # doctest: +SKIP
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from training.extra import require_training_extra

if TYPE_CHECKING:
    from training.features import TrackingExtractor
    from training.policy import LearnedPolicy
    from training.vec_env import MultiAgentVecEnv

__all__ = ["LearnedPolicy", "MultiAgentVecEnv", "TrackingExtractor"]

_MODULES = {
    "LearnedPolicy": "training.policy",
    "MultiAgentVecEnv": "training.vec_env",
    "TrackingExtractor": "training.features",
}


def __getattr__(name: str) -> Any:
    if name not in _MODULES:
        raise AttributeError(f"module 'training' has no attribute {name!r}")
    if name != "LearnedPolicy":
        require_training_extra(f"training.{name}")
    return getattr(importlib.import_module(_MODULES[name]), name)
