"""A policy trained by the RLlib backend, acting in the evaluation harness (no Ray needed).

:class:`RLlibLearnedPolicy` loads the safe model files of an RLlib run directory
(:mod:`training.rllib_format`: ``policy.json`` of format ``tracking-env-rllib-policy`` and
``policy.safetensors``) and drives every agent with the one shared network: one batched forward
pass per step, illegal actions at probability 0. Deterministic mode (the default) takes the most
probable action; sampling mode draws from the masked distribution with the policy's own
generator, reseeded by ``reset(seed)``.

Ray's own checkpoint (``checkpoints/final`` in the run directory) is never read here: Ray
restores it by unpickling. :func:`find_model_dir` says where the safe files of a run or a
checkpoint directory are, and refuses a bare Ray checkpoint without them.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from tracking_env.env import UrbanTrackingEnv
from tracking_env.policies import Actions, Observations
from tracking_env.safe_files import read_json_file
from training.model_limits import MAX_SETTINGS_BYTES

#: The file naming a Ray RLlib checkpoint directory (written by ``Algorithm.save_to_path``).
RAY_CHECKPOINT_MARKER = "rllib_checkpoint.json"
#: The ``format`` of the RLlib backend's ``policy.json`` (the SB3 backend's is ``tracking-env-policy``).
FORMAT = "tracking-env-rllib-policy"
#: Where Ray keeps the shared module inside an algorithm checkpoint.
RAY_MODULE_PATH = ("learner_group", "learner", "rl_module", "shared")


def is_rllib_model(directory: str | Path) -> bool:
    """Whether ``directory`` holds a ``policy.json`` of :data:`FORMAT` (read as JSON, nothing else)."""
    try:
        settings = read_json_file(
            Path(directory) / "policy.json", MAX_SETTINGS_BYTES, "model's settings file"
        )
    except (OSError, ValueError):  # not there, not a regular file, too large, not JSON
        return False
    return isinstance(settings, dict) and settings.get("format") == FORMAT


def is_rllib_path(path: str | Path) -> bool:
    """Whether ``path`` names a model of the RLlib backend: a run directory (or its ``policy.json``)
    or a Ray RLlib checkpoint directory. Judged by file names and JSON only."""
    path = Path(path)
    return is_rllib_model(path.parent if path.name == "policy.json" else path) or is_ray_checkpoint(path)


def is_ray_checkpoint(path: Path) -> bool:
    """Whether ``path`` is a directory of a Ray RLlib checkpoint (judged by its marker file)."""
    return (path / RAY_CHECKPOINT_MARKER).is_file()


def find_model_dir(path: Path) -> Path | None:
    """The directory with our safe RLlib model files for ``path``, or None when ``path`` is none of ours.

    ``path`` may be the run directory (or its ``policy.json``), or Ray's checkpoint inside a run
    (``RUN/checkpoints/final``): the run's safe files are then used, not the checkpoint's pickles.

    Raises:
        ValueError: a Ray checkpoint with no safe model files of ours beside it.
    """
    path = path.parent if path.name == "policy.json" else path
    if is_rllib_model(path):
        return path
    if is_ray_checkpoint(path):
        for run in path.parents[:2]:
            if is_rllib_model(run):
                return run
        raise ValueError(
            f"{path} is a Ray RLlib checkpoint, which Ray restores by unpickling (a crafted one runs any "
            "code it carries), and it has no safe model files (policy.json, policy.safetensors of format "
            "tracking-env-rllib-policy) beside it: it is refused. Evaluate the run directory that "
            "python -m training.train --backend rllib wrote (learned:RUN_DIR), or, only if you trust the "
            f"checkpoint as you would a program, load it with Ray: learned+trust:{path}"
        )
    return None


class RLlibLearnedPolicy:
    """The RLlib backend's shared network acting for every agent of a tracking env.

    Args:
        env: the env to act in; its observations (any format: they are read as the ``"dict"``
            format's, exactly) and action spaces must fit the network.
        net: the network (:class:`training.rllib_net.MaskedActorCritic`).
        deterministic: take the most probable legal action instead of sampling.
        seed: seed of the sampling generator.
        settings: the saved model's settings.

    Raises:
        ValueError: the env's spaces do not fit the network.
    """

    name = "learned"
    #: It acts on its observations alone, so the evaluation may batch its episodes.
    observation_only = True

    def __init__(
        self,
        env: UrbanTrackingEnv,
        net: Any,
        deterministic: bool = True,
        seed: int | None = None,
        settings: dict[str, Any] | None = None,
    ) -> None:
        self.env = env
        spaces = getattr(env, "dict_observation_spaces", None)
        observation_format = getattr(env, "observation_format", "dict")
        if observation_format == "image":
            raise ValueError(
                "the model was trained on the float map and the env gives the image format's maps rounded "
                "to 1/255: build the env with observation='flat' or 'dict'"
            )
        #: ``(agent, observation) -> the "dict" format's observation``.
        self._decode: Callable[[str, Any], Any] = (
            _unchanged if observation_format == "dict" else env.dict_observation
        )
        for agent in env.possible_agents:
            space = env.observation_space(agent) if spaces is None else spaces[agent]
            shapes = (list(space["map"].shape), space["vector"].shape[0], env.action_space(agent).n)
            if shapes != (net.map_shape, net.n_vector, net.n_actions):
                raise ValueError(
                    f"the model takes maps {net.map_shape}, vectors of {net.n_vector} and {net.n_actions} "
                    f"actions, but agent {agent!r} has maps {shapes[0]}, vectors of {shapes[1]} and "
                    f"{shapes[2]} actions (a different grid size or action set?)"
                )
        self.net = net
        self.deterministic = deterministic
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
    ) -> RLlibLearnedPolicy:
        """Load the safe model files of an RLlib run (see :func:`find_model_dir`) for ``env``.

        Args:
            path: the run directory, its ``policy.json``, or its Ray checkpoint directory.
            env: the env to act in.
            deterministic: see the class.
            num_threads: torch intra-op threads of this process (None leaves it alone).
            trust: allow a Ray checkpoint without our safe files, which Ray restores by unpickling
                (that runs any code the files carry; needs the ``rllib`` extra). The safe files are
                used whenever they exist, trusted or not.

        Raises:
            FileNotFoundError: nothing at ``path``, or missing model files.
            ValueError: not an RLlib model of ours, a refused Ray checkpoint, a malformed model
                (:class:`training.rllib_format.RLlibFormatError`) or spaces that do not fit.
        """
        path = Path(path)
        if not path.exists():
            raise FileNotFoundError(f"no model at {path}: expected an RLlib run directory (policy.json)")
        try:
            directory = find_model_dir(path)
        except ValueError:
            if not trust:
                raise
            directory = None
        import torch

        if num_threads is not None:
            torch.set_num_threads(num_threads)
        if directory is not None:
            from training.rllib_format import load_network

            net, settings = load_network(directory)
        elif trust and is_ray_checkpoint(path):
            net, settings = load_trusted_ray_checkpoint(path), {}
        else:
            raise ValueError(f"{path} is not a model of the RLlib backend (no policy.json of that format)")
        try:
            return cls(env, net, deterministic, settings=settings)
        except ValueError as err:
            raise ValueError(f"the model {path} does not fit this env: {err}") from err

    def reset(self, seed: int | None = None) -> None:
        if seed is not None:
            self.rng = np.random.default_rng(seed)

    def probabilities(self, observations: Observations) -> tuple[list[str], np.ndarray]:
        """The agents and their (N, A) action probabilities (0 at illegal actions)."""
        import torch

        agents = [agent for agent in self.env.possible_agents if agent in observations]
        inputs = [self._decode(a, observations[a]) for a in agents]
        batch = {
            "observations": {
                key: torch.as_tensor(np.stack([obs[key] for obs in inputs])) for key in ("map", "vector")
            },
            "action_mask": torch.as_tensor(
                np.stack([obs["action_mask"] for obs in inputs]).astype(np.float32)
            ),
        }
        with torch.no_grad():
            features = self.net.features(batch)
            logits = self.net.masked_logits(features, batch["action_mask"])
            probs = torch.softmax(logits, dim=-1).numpy().astype(np.float64)
        return agents, probs

    def act(self, observations: Observations) -> Actions:
        """One legal action per agent of ``observations``."""
        agents, probs = self.probabilities(observations)
        actions = {}
        for agent, p in zip(agents, probs, strict=True):
            choice = np.argmax(p) if self.deterministic else self.rng.choice(len(p), p=p / p.sum())
            actions[agent] = int(choice)
        return actions


def _unchanged(agent: str, observation: Any) -> Any:
    return observation


def load_trusted_ray_checkpoint(path: Path) -> Any:
    """The network of a Ray RLlib algorithm checkpoint, restored by Ray: THIS UNPICKLES (runs code).

    Call it only for a checkpoint you trust as you would trust running its code.

    Raises:
        ValueError: the checkpoint holds no shared module of :class:`training.rllib_module.TrackingRLModule`.
        training.extra.TrainingExtraMissingError: the ``rllib`` extra is not installed.
    """
    from training.rllib import require_rllib_extra

    require_rllib_extra("loading a Ray checkpoint")
    from ray.rllib.core.rl_module.rl_module import RLModule

    from training.rllib_module import TrackingRLModule

    module_dir = path.joinpath(*RAY_MODULE_PATH)
    if not module_dir.is_dir():
        raise ValueError(f"{path} has no {'/'.join(RAY_MODULE_PATH)}: not a checkpoint of the RLlib backend")
    module = RLModule.from_checkpoint(str(module_dir.resolve()))
    if not isinstance(module, TrackingRLModule):
        raise ValueError(f"{path} holds a {type(module).__name__}, not the RLlib backend's TrackingRLModule")
    module.net.eval()
    return module.net
