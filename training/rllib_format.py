"""The RLlib backend's safe model files: JSON settings plus safetensors weights, no pickle, no Ray.

An RLlib run directory holds, beside Ray's own checkpoint (``checkpoints/final``, which Ray
writes and reads with pickle and cloudpickle), our copy of the trained module:

- ``policy.json``: ``format`` :data:`FORMAT` (not the SB3 backend's ``tracking-env-policy``, so
  the two kinds are told apart by content), the network's settings (map shape, vector length,
  actions, head widths, encoder keyword arguments), the observation and action spaces of the
  env (as :func:`training.model_format.describe_space` would write them), the weights' SHA-256,
  library versions and the training record;
- ``policy.safetensors``: the ``state_dict`` of :class:`training.rllib_net.MaskedActorCritic`
  (float32 tensors).

:func:`load_network` rebuilds the network from the JSON (every number bounded: widths, channels
and map sides, the map's entries, the hidden layers and the parameters within the caps of
:mod:`training.model_limits`, counted before anything is allocated) and fills it with
``safetensors`` after checking every tensor's dtype and shape (:mod:`training.weights_file`):
nothing in either file can run code. Needs torch, safetensors and stable-baselines3 (the
encoder's base class), not Ray.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import safetensors
import safetensors.torch

from training.extractor_settings import EXTRACTOR_SETTINGS, check_extractor_settings
from training.model_limits import MAX_LAYERS, MAX_SPACE_ENTRIES, MAX_WIDTH
from training.rllib_net import MaskedActorCritic
from training.rllib_policy import FORMAT
from training.weights_file import build_on_meta, check_weights, fill, read_settings_json, read_weights

FORMAT_VERSION = 1
#: The files of a model directory (the names the SB3 backend uses, so run directories share rules).
SETTINGS_FILE, WEIGHTS_FILE = "policy.json", "policy.safetensors"
#: The encoder arguments a settings file may give.
EXTRACTOR_ARGS = tuple(EXTRACTOR_SETTINGS)


class RLlibFormatError(ValueError):
    """A model directory of the RLlib backend is malformed or damaged; the message says what and where."""


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with path.open("rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def network_settings(net: MaskedActorCritic) -> dict[str, Any]:
    """The settings that rebuild ``net`` (see :func:`build_network`)."""
    return {
        "map_shape": list(net.map_shape),
        "n_vector": net.n_vector,
        "n_actions": net.n_actions,
        "hidden": list(net.hidden),
        "extractor": dict(net.extractor_kwargs),
    }


def save_network(
    net: MaskedActorCritic,
    directory: str | Path,
    spaces: Mapping[str, Any],
    versions: Mapping[str, str],
    training: Mapping[str, Any] | None = None,
) -> Path:
    """Write ``policy.json`` and ``policy.safetensors`` of ``net`` into ``directory`` (created).

    Args:
        net: the trained network.
        directory: the model directory; each file is written beside and renamed in.
        spaces: ``{"observation_space": ..., "action_space": ...}`` descriptions of the env's spaces.
        versions: library versions to record.
        training: the training record (command, seed, timesteps, ...).
    """
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    partial = directory / f".{WEIGHTS_FILE}.partial"
    state = {name: tensor.detach().cpu().contiguous() for name, tensor in net.state_dict().items()}
    safetensors.torch.save_file(state, str(partial))
    mask = os.umask(0)
    os.umask(mask)
    partial.chmod(0o666 & ~mask)
    os.replace(partial, directory / WEIGHTS_FILE)
    settings = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "algorithm": "ppo",
        "backend": "rllib",
        "network": network_settings(net),
        **dict(spaces),
        "weights": {"file": WEIGHTS_FILE, "sha256": _sha256(directory / WEIGHTS_FILE)},
        "versions": dict(versions),
        "training": dict(training or {}),
    }
    partial = directory / f".{SETTINGS_FILE}.partial"
    partial.write_text(json.dumps(settings, indent=2) + "\n")
    os.replace(partial, directory / SETTINGS_FILE)
    return directory


def _size(value: Any, where: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not 1 <= value <= MAX_WIDTH:
        raise RLlibFormatError(f"{where}: {value!r:.100} must be an integer in [1, {MAX_WIDTH}]")
    return value


def build_network(
    settings: Mapping[str, Any],
    where: str = SETTINGS_FILE,
    build: Callable[[Callable[[], MaskedActorCritic]], MaskedActorCritic] = lambda make: make(),
) -> MaskedActorCritic:
    """A fresh network of the given ``network`` settings, every number checked; ``build`` makes
    it from its constructor (:func:`training.weights_file.build_on_meta` for one that allocates
    nothing).

    Raises:
        RLlibFormatError: a missing or out-of-range setting (naming it).
    """
    network = settings.get("network")
    if not isinstance(network, dict):
        raise RLlibFormatError(f"{where}: 'network' must be an object")
    try:
        shape = network["map_shape"]
        if not isinstance(shape, list) or len(shape) != 3:
            raise RLlibFormatError(
                f"{where}: network.map_shape {shape!r:.100} must be [channels, rows, cols]"
            )
        map_shape = [_size(n, f"{where}: network.map_shape") for n in shape]
        if math.prod(map_shape) > MAX_SPACE_ENTRIES:
            raise RLlibFormatError(
                f"{where}: network.map_shape {map_shape} has {math.prod(map_shape):,} entries, more than "
                f"the {MAX_SPACE_ENTRIES:,} a map may have"
            )
        n_vector = _size(network["n_vector"], f"{where}: network.n_vector")
        n_actions = _size(network["n_actions"], f"{where}: network.n_actions")
        hidden = network["hidden"]
        if not isinstance(hidden, list) or not 1 <= len(hidden) <= MAX_LAYERS:
            raise RLlibFormatError(
                f"{where}: network.hidden {hidden!r:.100} must list 1 to {MAX_LAYERS} layer widths"
            )
        hidden = [_size(n, f"{where}: network.hidden") for n in hidden]
        extractor = network["extractor"]
    except KeyError as err:
        raise RLlibFormatError(f"{where}: the setting network.{err.args[0]} is missing") from None
    if not isinstance(extractor, dict) or not set(extractor) <= set(EXTRACTOR_ARGS):
        raise RLlibFormatError(
            f"{where}: network.extractor {extractor!r:.200} must be an object with some of {list(EXTRACTOR_ARGS)}"
        )
    try:
        check_extractor_settings(extractor)
    except ValueError as err:
        raise RLlibFormatError(f"{where}: network.extractor: {err}") from None
    try:
        return build(lambda: MaskedActorCritic(map_shape, n_vector, n_actions, hidden, extractor))
    except (RuntimeError, TypeError, ValueError) as err:
        raise RLlibFormatError(f"{where}: the network cannot be built from it ({err})") from err


def load_network(directory: str | Path) -> tuple[MaskedActorCritic, dict[str, Any]]:
    """The saved network (CPU, evaluation mode) and its settings.

    Raises:
        FileNotFoundError: no ``policy.json`` or ``policy.safetensors`` in ``directory``.
        RLlibFormatError: not this format, or a malformed, oversized, mismatched or damaged file.
    """
    directory = Path(directory)
    path = directory / SETTINGS_FILE
    try:
        settings = read_settings_json(path, RLlibFormatError)
    except FileNotFoundError:
        raise FileNotFoundError(f"no {SETTINGS_FILE} in {directory}: not a saved model directory") from None
    if not isinstance(settings, dict) or settings.get("format") != FORMAT:
        raise RLlibFormatError(f"{path}: 'format' must be {FORMAT!r}")
    if settings.get("format_version") != FORMAT_VERSION:
        raise RLlibFormatError(
            f"{path}: format_version {settings.get('format_version')!r} is not supported (expected {FORMAT_VERSION})"
        )
    weights = directory / WEIGHTS_FILE
    recorded = settings["weights"].get("sha256") if isinstance(settings.get("weights"), dict) else None
    data = read_weights(weights, recorded, path, RLlibFormatError)
    check_weights(data, build_network(settings, str(path), build_on_meta), weights, path, RLlibFormatError)
    net = build_network(settings, str(path))
    fill(net, data, weights, RLlibFormatError)
    net.eval()
    return net, settings
