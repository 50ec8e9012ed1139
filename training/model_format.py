"""Our saved-model format: JSON settings plus safetensors weights, loaded without any pickle.

A model is a directory holding two files:

- ``policy.json``: the format name and version, the algorithm (``ppo`` or ``maskable_ppo``),
  the policy architecture (``net_arch``, activation, feature-extractor class and keyword
  arguments, whether the extractor is shared), the observation and action spaces (shapes,
  dtypes, bounds), the SHA-256 of the weights file, the library versions and the training
  record (command line, seed, timesteps);
- ``policy.safetensors``: the SB3 policy's ``state_dict`` (float32 tensors; the shared feature
  extractor stored once).

:func:`load_policy` rebuilds the SB3 policy (``MultiInputActorCriticPolicy`` or sb3-contrib's
``MaskableMultiInputActorCriticPolicy`` with :class:`training.features.TrackingExtractor`) from
the JSON alone, every class chosen from a fixed table by name, and fills in the weights with
``safetensors`` (a header of JSON and raw tensor bytes: nothing in the file can run code).
Stable-baselines3's own zip, by contrast, unpickles (``cloudpickle`` in its ``data`` file and
``torch.load`` of the optimizer): only :func:`load_trusted_sb3_zip` reads one, and only when
told to trust it.

Needs the ``training`` extra (import it after :func:`training.extra.require_training_extra`).
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
import safetensors
import safetensors.torch
import torch
from gymnasium import spaces
from sb3_contrib import MaskablePPO
from sb3_contrib.common.maskable.policies import MaskableMultiInputActorCriticPolicy
from stable_baselines3 import PPO
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.policies import ActorCriticPolicy, MultiInputActorCriticPolicy
from torch import nn

from training.extra import library_versions
from training.extractor_settings import check_extractor_settings
from training.features import TrackingExtractor
from training.model_limits import MAX_LAYERS, MAX_SPACE_ENTRIES, MAX_WIDTH
from training.policy import SETTINGS_FILE, WEIGHTS_FILE, is_sb3_zip
from training.weights_file import (
    build_on_meta,
    check_weights,
    fill,
    read_settings_json,
    read_weights,
)

FORMAT = "tracking-env-policy"
FORMAT_VERSION = 1

#: The SB3 algorithm and policy class of each algorithm name.
ALGORITHMS: dict[str, tuple[type[BaseAlgorithm], type[ActorCriticPolicy]]] = {
    "ppo": (PPO, MultiInputActorCriticPolicy),
    "maskable_ppo": (MaskablePPO, MaskableMultiInputActorCriticPolicy),
}
#: Activation functions a saved policy may name.
ACTIVATIONS: dict[str, type[nn.Module]] = {"tanh": nn.Tanh, "relu": nn.ReLU}
#: Feature extractors a saved policy may name.
EXTRACTORS: dict[str, type[nn.Module]] = {"TrackingExtractor": TrackingExtractor}


class ModelFormatError(ValueError):
    """A model file or directory is not in our format, or is damaged; the message says what and where."""


def sha256(path: Path) -> str:
    """Hex SHA-256 of a file's bytes."""
    digest = hashlib.sha256()
    with path.open("rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def describe_space(space: spaces.Space) -> dict[str, Any]:
    """A JSON description of a ``Dict`` / ``Box`` / ``Discrete`` space (bounds as a number when uniform)."""
    if isinstance(space, spaces.Dict):
        return {"type": "Dict", "spaces": {key: describe_space(sub) for key, sub in space.spaces.items()}}
    if isinstance(space, spaces.Box):

        def bound(values: np.ndarray) -> Any:
            flat = np.unique(values)
            return flat[0].item() if flat.size == 1 else values.tolist()

        return {
            "type": "Box",
            "shape": list(space.shape),
            "dtype": str(space.dtype),
            "low": bound(space.low),
            "high": bound(space.high),
        }
    if isinstance(space, spaces.Discrete):
        return {"type": "Discrete", "n": int(space.n), "start": int(space.start)}
    raise ModelFormatError(f"cannot describe a {type(space).__name__} space: expected Dict, Box or Discrete")


def space_from_description(description: Any, where: str = "space") -> spaces.Space:
    """The space a :func:`describe_space` description stands for.

    Raises:
        ModelFormatError: a malformed description (naming ``where`` in it).
    """
    if not isinstance(description, dict) or "type" not in description:
        raise ModelFormatError(f"{where}: expected an object with a 'type', got {description!r:.100}")
    kind = description["type"]
    try:
        if kind == "Dict":
            return spaces.Dict(
                {
                    str(key): space_from_description(sub, f"{where}.{key}")
                    for key, sub in _field(description, "spaces", dict, where).items()
                }
            )
        if kind == "Box":
            shape = tuple(_field(description, "shape", list, where))
            if not all(isinstance(n, int) and n > 0 for n in shape) or math.prod(shape) > MAX_SPACE_ENTRIES:
                raise ModelFormatError(
                    f"{where}.shape: {list(shape)} must be positive integers of at most {MAX_SPACE_ENTRIES} entries"
                )
            dtype = np.dtype(_field(description, "dtype", str, where))
            if dtype.kind not in "biuf":
                raise ModelFormatError(f"{where}.dtype: {dtype} is not a numeric dtype")
            low, high = (
                np.broadcast_to(np.asarray(description[k], dtype=dtype), shape) for k in ("low", "high")
            )
            return spaces.Box(low, high, shape, dtype)
        if kind == "Discrete":
            n = _field(description, "n", int, where)
            if n < 1:
                raise ModelFormatError(f"{where}.n: {n} must be at least 1")
            return spaces.Discrete(n, start=int(description.get("start", 0)))
    except (KeyError, TypeError, ValueError) as err:
        if isinstance(err, ModelFormatError):
            raise
        raise ModelFormatError(f"{where}: malformed {kind} space ({err})") from err
    raise ModelFormatError(f"{where}.type: {kind!r} is not one of 'Dict', 'Box', 'Discrete'")


def _field(mapping: dict[str, Any], key: str, kind: type, where: str) -> Any:
    if key not in mapping:
        raise ModelFormatError(f"{where}: the field {key!r} is missing")
    value = mapping[key]
    if not isinstance(value, kind) or (kind is int and isinstance(value, bool)):
        raise ModelFormatError(f"{where}.{key}: expected {kind.__name__}, got {value!r:.100}")
    return value


def policy_settings(policy: ActorCriticPolicy) -> dict[str, Any]:
    """The architecture of an SB3 actor-critic policy with a named extractor, as JSON-ready settings."""
    activation = next((name for name, cls in ACTIVATIONS.items() if policy.activation_fn is cls), None)
    extractor = next(
        (name for name, cls in EXTRACTORS.items() if policy.features_extractor_class is cls), None
    )
    if activation is None or extractor is None:
        raise ModelFormatError(
            f"cannot save a policy with activation {policy.activation_fn.__name__} and extractor "
            f"{policy.features_extractor_class.__name__}: expected one of {sorted(ACTIVATIONS)} and "
            f"one of {sorted(EXTRACTORS)}"
        )
    return {
        "net_arch": policy.net_arch,
        "activation_fn": activation,
        "ortho_init": bool(policy.ortho_init),
        "share_features_extractor": bool(policy.share_features_extractor),
        "normalize_images": bool(policy.normalize_images),
        "features_extractor": {"class": extractor, "kwargs": dict(policy.features_extractor_kwargs)},
    }


def algorithm_name(policy: ActorCriticPolicy) -> str:
    """``maskable_ppo`` for an sb3-contrib maskable policy, ``ppo`` for a plain actor-critic one."""
    for name, (_, cls) in ALGORITHMS.items():
        if type(policy) is cls:
            return name
    raise ModelFormatError(
        f"cannot save a {type(policy).__name__}: expected one of "
        f"{sorted(cls.__name__ for _, cls in ALGORITHMS.values())}"
    )


def unique_tensors(state: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """``state`` with each shared tensor once, under the first of its names in sorted order.

    SB3's policy shares one feature extractor between its actor and critic, so its
    ``state_dict`` holds each of those tensors three times (``features_extractor.*``,
    ``pi_features_extractor.*``, ``vf_features_extractor.*``); the file keeps
    ``features_extractor.*``, and ``safetensors.torch.load_model`` fills the aliases back in.
    The file then needs no alias table in its header (safetensors writes that table in a
    different order at every save), so the same weights always give the same bytes and SHA-256.
    """
    unique: dict[str, torch.Tensor] = {}
    seen: set[tuple[Any, ...]] = set()
    for name in sorted(state):
        tensor = state[name]
        key = (
            tensor.untyped_storage().data_ptr(),
            tensor.storage_offset(),
            tuple(tensor.shape),
            tuple(tensor.stride()),
            tensor.dtype,
        )
        if tensor.numel() and key in seen:
            continue
        seen.add(key)
        unique[name] = tensor.contiguous()
    return unique


def save_policy(
    policy: ActorCriticPolicy, directory: str | Path, training: dict[str, Any] | None = None
) -> Path:
    """Write ``policy.json`` and ``policy.safetensors`` of an SB3 policy into ``directory`` (created).

    Args:
        policy: a PPO / MaskablePPO policy (``model.policy``).
        directory: the model directory; existing files of these two names are replaced (each
            is written beside and renamed over, so a reader never sees half a file).
        training: the training record to keep with it (command line, seed, timesteps, ...).

    Returns:
        The directory.
    """
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    weights = directory / WEIGHTS_FILE
    partial = directory / f".{WEIGHTS_FILE}.partial"
    safetensors.torch.save_file(unique_tensors(policy.state_dict()), str(partial))
    mask = os.umask(0)
    os.umask(mask)
    partial.chmod(0o666 & ~mask)  # safetensors writes 0o600
    os.replace(partial, weights)
    settings = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "algorithm": algorithm_name(policy),
        "policy": policy_settings(policy),
        "observation_space": describe_space(policy.observation_space),
        "action_space": describe_space(policy.action_space),
        "weights": {"file": WEIGHTS_FILE, "sha256": sha256(weights)},
        "versions": library_versions(),
        "training": training or {},
    }
    partial = directory / f".{SETTINGS_FILE}.partial"
    partial.write_text(json.dumps(settings, indent=2, default=_json_number) + "\n")
    os.replace(partial, directory / SETTINGS_FILE)
    return directory


def _json_number(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(f"{type(value).__name__} is not JSON serializable")


def read_settings(directory: str | Path) -> dict[str, Any]:
    """The validated ``policy.json`` of a model directory.

    Raises:
        FileNotFoundError: no ``policy.json`` in ``directory``.
        ModelFormatError: not our format, an unknown version, or a malformed field.
    """
    path = Path(directory) / SETTINGS_FILE
    try:
        settings = read_settings_json(path, ModelFormatError)
    except FileNotFoundError:
        raise FileNotFoundError(f"no {SETTINGS_FILE} in {directory}: not a saved model directory") from None
    if not isinstance(settings, dict) or settings.get("format") != FORMAT:
        raise ModelFormatError(f"{path}: 'format' must be {FORMAT!r}; this is not a saved tracking-env model")
    if settings.get("format_version") != FORMAT_VERSION:
        raise ModelFormatError(
            f"{path}: format_version {settings.get('format_version')!r} is not supported (expected "
            f"{FORMAT_VERSION}); a newer tracking-env may read it"
        )
    algorithm = _field(settings, "algorithm", str, path.name)
    if algorithm not in ALGORITHMS:
        raise ModelFormatError(f"{path}: algorithm {algorithm!r} is not one of {sorted(ALGORITHMS)}")
    policy = _field(settings, "policy", dict, path.name)
    _check_net_arch(policy.get("net_arch"), path)
    if policy.get("activation_fn") not in ACTIVATIONS:
        raise ModelFormatError(
            f"{path}: policy.activation_fn {policy.get('activation_fn')!r} is not one of {sorted(ACTIVATIONS)}"
        )
    for key in ("ortho_init", "share_features_extractor", "normalize_images"):
        _field(policy, key, bool, f"{path.name} policy")
    extractor = _field(policy, "features_extractor", dict, f"{path.name} policy")
    if extractor.get("class") not in EXTRACTORS:
        raise ModelFormatError(
            f"{path}: policy.features_extractor.class {extractor.get('class')!r} is not one of {sorted(EXTRACTORS)}"
        )
    _check_extractor_kwargs(
        EXTRACTORS[extractor["class"]], _field(extractor, "kwargs", dict, path.name), path
    )
    weights = _field(settings, "weights", dict, path.name)
    if weights.get("file") != WEIGHTS_FILE or not isinstance(weights.get("sha256"), str):
        raise ModelFormatError(f"{path}: 'weights' must name {WEIGHTS_FILE!r} and give its sha256")
    return settings


def _check_net_arch(net_arch: Any, path: Path) -> None:
    heads = net_arch.values() if isinstance(net_arch, dict) else [net_arch]
    ok = (not isinstance(net_arch, dict) or set(net_arch) <= {"pi", "vf"}) and all(
        isinstance(head, list)
        and len(head) <= MAX_LAYERS
        and all(isinstance(n, int) and not isinstance(n, bool) and 1 <= n <= MAX_WIDTH for n in head)
        for head in heads
    )
    if not ok:
        raise ModelFormatError(
            f"{path}: policy.net_arch {net_arch!r:.100} must be a list of at most {MAX_LAYERS} layers of widths "
            f"in [1, {MAX_WIDTH}], or {{'pi': [...], 'vf': [...]}} of such lists"
        )


def _check_extractor_kwargs(cls: type, kwargs: dict[str, Any], path: Path) -> None:
    """The saved settings of ``cls`` checked as ``--extractor`` checks them (names, types, ranges)."""
    try:
        check_extractor_settings(kwargs)
    except ValueError as err:
        raise ModelFormatError(f"{path}: {cls.__name__}: {err}") from None


def load_policy(directory: str | Path) -> tuple[ActorCriticPolicy, dict[str, Any]]:
    """Rebuild a saved policy (CPU, evaluation mode) and its settings from a model directory.

    Both files are read within bounds, the weights are checked against the settings (parameter
    count, every tensor's dtype and shape) before the policy is built: see
    :mod:`training.weights_file`.

    Raises:
        FileNotFoundError: no ``policy.json`` or ``policy.safetensors`` in ``directory``.
        ModelFormatError: a malformed, oversized, mismatched or damaged settings or weights file.
    """
    directory = Path(directory)
    settings = read_settings(directory)
    weights = directory / WEIGHTS_FILE
    data = read_weights(weights, settings["weights"]["sha256"], directory / SETTINGS_FILE, ModelFormatError)
    arch = settings["policy"]
    extractor = arch["features_extractor"]
    _, policy_class = ALGORITHMS[settings["algorithm"]]
    observation_space = space_from_description(settings["observation_space"], "observation_space")
    action_space = space_from_description(settings["action_space"], "action_space")

    def build() -> ActorCriticPolicy:
        return policy_class(
            observation_space,
            action_space,
            lr_schedule=_no_learning,
            net_arch=arch["net_arch"],
            activation_fn=ACTIVATIONS[arch["activation_fn"]],
            ortho_init=False,  # the weights are loaded next; the init would be overwritten
            features_extractor_class=EXTRACTORS[extractor["class"]],
            features_extractor_kwargs=extractor["kwargs"],
            share_features_extractor=arch["share_features_extractor"],
            normalize_images=arch["normalize_images"],
            optimizer_class=NoOptimizer,
        )

    try:
        check_weights(data, build_on_meta(build), weights, directory / SETTINGS_FILE, ModelFormatError)
        policy = build()
    except (AssertionError, RuntimeError, TypeError, ValueError) as err:
        if isinstance(err, ModelFormatError):
            raise
        raise ModelFormatError(
            f"{directory / SETTINGS_FILE}: the policy cannot be built from it ({err})"
        ) from err
    fill(policy, data, weights, ModelFormatError)
    policy.set_training_mode(False)
    return policy, settings


class NoOptimizer:
    """The optimizer of a policy loaded for acting, which is never stepped.

    SB3 builds one with every policy; a real ``torch.optim`` optimizer imports torch's compiler
    stack on first construction (seconds), which acting never needs. Train from
    ``sb3_resume.zip`` instead.
    """

    def __init__(self, params: Any, lr: float, **kwargs: Any) -> None:
        self.lr = lr


def _no_learning(_: float) -> float:
    """The learning-rate schedule of a policy loaded for acting (its optimizer is never stepped)."""
    return 0.0


def load_trusted_sb3_zip(path: str | Path) -> BaseAlgorithm:
    """Load a stable-baselines3 PPO / MaskablePPO zip with SB3 itself: THIS UNPICKLES (runs code).

    Call it only for a file from a source you trust as you would trust running its code.
    """
    if not is_sb3_zip(path):
        raise ModelFormatError(f"{path} is a zip without SB3's 'data' member: not a stable-baselines3 model")
    with zipfile.ZipFile(path) as archive:
        data = json.loads(archive.read("data"))
    # The policy class's module is plain text in SB3's JSON: enough to choose the algorithm.
    module = str(data.get("policy_class", {}).get("__module__", "")) if isinstance(data, dict) else ""
    algorithm = MaskablePPO if module.startswith("sb3_contrib.common.maskable") else PPO
    return algorithm.load(path, device="cpu")
