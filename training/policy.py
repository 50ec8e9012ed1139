"""A trained stable-baselines3 policy as a :class:`tracking_env.policies.Policy`.

:class:`LearnedPolicy` drives every agent of a tracking env with one shared network (PPO or
sb3-contrib's MaskablePPO, as saved by ``python -m training.train``), so that the evaluation
harness runs it side by side with the planners::

    python -m baselines.evaluate --scenario fig9 --policy learned:runs/ppo auction random

Models load from our format (:mod:`training.model_format`: a directory of ``policy.json`` and
``policy.safetensors``), which runs no code from the files. A stable-baselines3 ``.zip`` loads
only with ``trust=True`` (``learned+trust:PATH`` as a policy spec), because SB3 unpickles it:
a crafted zip runs whatever code it carries. ``python -m training.convert`` turns a zip you
trust into our format once.

Action choice, per agent, from the network's action probabilities p (one batched forward pass
for the whole team):

- MaskablePPO: p is already restricted to the legal actions (the observation's action mask);
  deterministic mode takes the most probable action, sampling mode draws from p.
- PPO (trained without masks): deterministic mode takes the most probable action; sampling
  mode draws from p. If that action is illegal (masked out), the legal action with the highest
  probability is taken instead, so the env never receives a masked move.

Sampling uses the policy's own generator, reseeded by ``reset(seed)``: equal seeds give equal
episodes.

The env may give its observations in any of its formats (``observation="flat"``, the default,
``"dict"`` or ``"image"``): each is turned into the model's own (a ``"dict"`` or ``"image"``
``Dict``, as it was trained) exactly, so a model acts the same in every format.

This module imports without the ``training`` extra; building a policy needs it and says so.
"""

from __future__ import annotations

import functools
import zipfile
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from gymnasium import spaces

from tracking_env.env import UrbanTrackingEnv
from tracking_env.policies import Actions, Observations
from tracking_env.spaces import ObservationFormat
from training.extra import require_training_extra

if TYPE_CHECKING:
    from stable_baselines3.common.policies import ActorCriticPolicy

#: The algorithms a model may come from, by name.
ALGORITHM_NAMES = ("maskable_ppo", "ppo")
#: The observation key of the legal-action mask.
MASK_KEY = "action_mask"
#: The files of a saved model directory (see :mod:`training.model_format`).
SETTINGS_FILE, WEIGHTS_FILE = "policy.json", "policy.safetensors"


class UntrustedModelError(ValueError):
    """A model file that only loads by unpickling (running code from it) was not marked as trusted."""


class LearnedPolicy:
    """An SB3 actor-critic policy acting for every agent of a tracking env (parameter sharing).

    Args:
        env: the env to act in; its observations (in any format) must carry the policy's (the same
            grid and action set) and its action spaces must be the policy's.
        policy: the trained SB3 policy (``model.policy`` of a PPO / MaskablePPO).
        deterministic: take the most probable (legal) action instead of sampling.
        seed: seed of the sampling generator (used when ``deterministic`` is False).
        settings: the saved model's settings (``policy.json``), when it was loaded from one.

    Raises:
        ValueError: the env's spaces differ from the policy's.
    """

    name = "learned"
    #: It acts on its observations alone, so the evaluation may batch its episodes.
    observation_only = True

    def __init__(
        self,
        env: UrbanTrackingEnv,
        policy: ActorCriticPolicy,
        deterministic: bool = True,
        seed: int | None = None,
        settings: dict[str, Any] | None = None,
    ) -> None:
        require_training_extra()
        from sb3_contrib.common.maskable.policies import MaskableActorCriticPolicy

        self.env = env
        self._to_model = check_spaces(policy, env)
        self.policy = policy
        self.deterministic = deterministic
        self.masked = isinstance(policy, MaskableActorCriticPolicy)
        self.settings = settings or {}
        self.rng = np.random.default_rng(seed)

    @classmethod
    def load(
        cls,
        path: str | Path,
        env: UrbanTrackingEnv,
        deterministic: bool = True,
        num_threads: int | None = 1,
        trust: bool = False,
    ) -> LearnedPolicy:
        """Load a saved model for ``env``.

        Args:
            path: a model directory of our format (or its ``policy.json``), or, with ``trust``,
                a stable-baselines3 PPO / MaskablePPO ``.zip``.
            env: the env to act in.
            deterministic: see the class.
            num_threads: torch intra-op threads of this process (``torch.set_num_threads``;
                None leaves it alone). One thread is the fastest for one team's small batch and
                keeps parallel evaluation workers from oversubscribing the cores.
            trust: allow a stable-baselines3 zip, which SB3 loads by unpickling: that runs any
                code the file carries. Only for files you would run as a program.

        Raises:
            FileNotFoundError: nothing at ``path``, or a model directory without its files.
            UntrustedModelError: an SB3 zip without ``trust``.
            training.model_format.ModelFormatError: a malformed or damaged model.
            ValueError: the env's spaces differ from the model's.
            training.extra.TrainingExtraMissingError: the ``training`` extra is not installed.
        """
        path = Path(path)
        if not path.exists():
            raise FileNotFoundError(f"no model at {path}: expected a model directory (policy.json)")
        if path.is_file() and zipfile.is_zipfile(path):
            if not is_sb3_zip(path):
                raise ValueError(f"{path} is a zip but not a stable-baselines3 model (no 'data' member)")
            if not trust:
                raise UntrustedModelError(untrusted_message(path))
            require_training_extra()
            from training.model_format import load_trusted_sb3_zip

            _threads(num_threads)
            policy, settings = load_trusted_sb3_zip(path).policy, {}
        elif path.is_file() and path.name != SETTINGS_FILE:
            raise ValueError(
                f"{path} is not a model: expected a model directory (with {SETTINGS_FILE} and "
                f"{WEIGHTS_FILE}), its {SETTINGS_FILE}, or, trusted, a stable-baselines3 zip"
            )
        else:
            require_training_extra()
            from training.model_format import load_policy

            _threads(num_threads)
            policy, settings = load_policy(path.parent if path.name == SETTINGS_FILE else path)
        try:
            return cls(env, policy, deterministic, settings=settings)
        except ValueError as err:
            raise ValueError(f"the model {path} does not fit this env: {err}") from err

    def reset(self, seed: int | None = None) -> None:
        if seed is not None:
            self.rng = np.random.default_rng(seed)

    def probabilities(self, observations: Observations) -> tuple[list[str], np.ndarray, np.ndarray]:
        """The agents, their action probabilities (N, A) and legal-action masks (N, A) bool."""
        import torch

        agents = [agent for agent in self.env.possible_agents if agent in observations]
        inputs = [self._to_model[a](observations[a]) for a in agents]
        batch = {key: np.stack([obs[key] for obs in inputs]) for key in inputs[0]}
        masks = batch[MASK_KEY].astype(bool)
        policy = self.policy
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


def is_sb3_zip(path: str | Path) -> bool:
    """Whether ``path`` is a stable-baselines3 model zip (judged by its member names, nothing unpacked)."""
    try:
        with zipfile.ZipFile(path) as archive:
            return "data" in archive.namelist()
    except (zipfile.BadZipFile, OSError):
        return False


def untrusted_message(path: Path) -> str:
    """Why an SB3 zip is refused, and the ways to opt in."""
    return (
        f"{path} is a stable-baselines3 zip, which loads by unpickling: a crafted one runs any code "
        "it carries, so it is refused. Only if you trust its source as you would a program: convert it "
        f"once with: python -m training.convert --trust {path} OUT_DIR, then use learned:OUT_DIR; or load "
        f"it as it is with the policy spec learned+trust:{path} (Python: LearnedPolicy.load(path, env, "
        "trust=True))"
    )


def _threads(num_threads: int | None) -> None:
    if num_threads is not None:
        import torch

        torch.set_num_threads(num_threads)


def check_spaces(policy: Any, env: UrbanTrackingEnv) -> dict[str, Callable[[Any], dict[str, np.ndarray]]]:
    """Per agent of ``env``, the function that turns its observation into the policy's input.

    The policy's observation space must be the agent's own, or the agent's ``"dict"`` space or its
    ``"image"`` variant when the env gives another format (its observation is then decoded with
    ``env.dict_observation`` and, for an image model, encoded as the image format does): every
    conversion is exact. A model of the float map does not act on the ``"image"`` format's
    rounded maps.

    Raises:
        ValueError: an agent whose observations or actions are not the policy's.
    """
    converters = {}
    for agent in env.possible_agents:
        observation_space = env.observation_space(agent)
        dict_space = getattr(env, "dict_observation_spaces", {}).get(agent, observation_space)
        image = ObservationFormat("image", dict_space) if isinstance(dict_space, spaces.Dict) else None
        if policy.observation_space == observation_space:
            converters[agent] = _unchanged
        elif policy.observation_space == dict_space:
            if getattr(env, "observation_format", None) == "image":
                raise ValueError(
                    "the model was trained on the float map (observation='dict') and the env gives the "
                    "image format's maps rounded to 1/255: build the env with observation='flat' or 'dict'"
                )
            converters[agent] = functools.partial(env.dict_observation, agent)
        elif image is not None and policy.observation_space == image.space:
            converters[agent] = _as_image(image, functools.partial(env.dict_observation, agent))
        else:
            raise ValueError(
                f"the model was trained on observations {_describe(policy.observation_space)} but agent "
                f"{agent!r} observes {_describe(dict_space)} (a different grid size or action set?)"
            )
        if policy.action_space != env.action_space(agent):
            raise ValueError(
                f"the model acts in {policy.action_space} but agent {agent!r} acts in {env.action_space(agent)}"
            )
    return converters


def _unchanged(observation: Any) -> Any:
    return observation


def _as_image(
    image: ObservationFormat, decode: Callable[[Any], dict[str, np.ndarray]]
) -> Callable[[Any], dict[str, np.ndarray]]:
    """The image format's observation of an observation that ``decode`` takes to the dict format."""
    return lambda observation: image.encode(decode(observation))


def _describe(space: spaces.Space) -> str:
    if isinstance(space, spaces.Dict):
        return "{" + ", ".join(f"{k}: {_describe(v)}" for k, v in space.spaces.items()) + "}"
    if isinstance(space, spaces.Box):
        return f"Box{tuple(space.shape)} {space.dtype}"
    return str(space)
