"""The two files of a model directory, read within bounds and checked before a network is built.

Both model formats (:mod:`training.model_format` for the SB3 backend, :mod:`training.rllib_format`
for the RLlib backend) load in the same order, so that a crafted or damaged folder is refused
before it can block, exhaust the memory or fill a network with wrong numbers:

The limits are those of :mod:`training.model_limits`.

1. ``policy.json``: a regular file of at most :data:`MAX_SETTINGS_BYTES`, JSON nested at most
   :data:`tracking_env.safe_files.MAX_JSON_DEPTH` levels (:func:`read_settings_json`); then each
   format checks its fields, the architecture's caps among them (layer counts and widths).
2. ``policy.safetensors``: a regular file of at most :data:`MAX_WEIGHTS_BYTES`, read once, whose
   SHA-256 must be the one the settings record (:func:`read_weights`).
3. The network the settings describe is built on torch's ``meta`` device, which allocates
   nothing: its parameters are counted against :data:`MAX_PARAMETERS`, and every tensor of the
   weights file's header must be one of its tensors with the same dtype and shape
   (:func:`check_weights`): a bias stored as ``I32`` is refused, not converted.
4. Only then is the network built for real and filled from the bytes already read
   (:func:`fill`); every tensor of the network must come from the file (tensors the network
   shares, such as the SB3 policy's one feature extractor under three names, once).

Needs torch and safetensors (the ``training`` extra).
"""

from __future__ import annotations

import hashlib
import json
import struct
from collections.abc import Callable
from pathlib import Path
from typing import TypeVar

import safetensors
import safetensors.torch
import torch
from torch import nn

from tracking_env.safe_files import FileRefusedError, json_depth_exceeds, parse_json, read_regular_file
from training.model_limits import MAX_HEADER_BYTES, MAX_PARAMETERS, MAX_SETTINGS_BYTES, MAX_WEIGHTS_BYTES

#: safetensors' names of torch dtypes.
DTYPE_NAMES = {
    torch.float32: "F32",
    torch.float64: "F64",
    torch.float16: "F16",
    torch.bfloat16: "BF16",
    torch.int64: "I64",
    torch.int32: "I32",
    torch.int16: "I16",
    torch.int8: "I8",
    torch.uint8: "U8",
    torch.bool: "BOOL",
}

Error = TypeVar("Error", bound=ValueError)
Module = TypeVar("Module", bound=nn.Module)


def read_settings_json(path: Path, error: type[ValueError]) -> object:
    """The parsed ``policy.json`` at ``path``, bounded (see the module).

    Raises:
        FileNotFoundError: no file there.
        ``error``: not a regular file, too large, too deeply nested, or not JSON.
    """
    try:
        return parse_json(read_regular_file(path, MAX_SETTINGS_BYTES, "model's settings file"), path)
    except FileNotFoundError:
        raise
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        raise error(f"{path} is not valid JSON: {err}") from err
    except (FileRefusedError, OSError) as err:
        raise error(str(err)) from err


def read_weights(path: Path, sha256: object, settings_path: Path, error: type[ValueError]) -> bytes:
    """The bytes of ``policy.safetensors`` at ``path``, bounded and matching ``sha256``.

    Raises:
        FileNotFoundError: no file there.
        ``error``: not a regular file, too large, or another SHA-256 than ``settings_path`` records.
    """
    try:
        data = read_regular_file(path, MAX_WEIGHTS_BYTES, "model's weights file")
    except FileNotFoundError:
        raise FileNotFoundError(f"no {path.name} in {path.parent}: the model's weights are missing") from None
    except (FileRefusedError, OSError) as err:
        raise error(str(err)) from err
    if hashlib.sha256(data).hexdigest() != sha256:
        raise error(
            f"{path} does not match the sha256 recorded in {settings_path}: "
            "a damaged file, or the two files come from different models"
        )
    return data


def _header(data: bytes, where: Path, error: type[ValueError]) -> dict[str, tuple[str, list[int]]]:
    """The tensors a safetensors file's header declares: name -> (dtype name, shape)."""
    refused = f"{where} is not a safetensors file of this network's weights"
    if len(data) < 8:
        raise error(f"{refused}: {len(data)} bytes")
    (size,) = struct.unpack("<Q", data[:8])
    if size > min(MAX_HEADER_BYTES, len(data) - 8):
        raise error(f"{refused}: its header claims {size:,} bytes")
    try:
        table = parse_json(data[8 : 8 + size], where)
    except ValueError as err:
        raise error(f"{refused}: its header is not JSON ({err})") from None
    if not isinstance(table, dict) or json_depth_exceeds(table, 4):
        raise error(f"{refused}: its header is not a table of tensors")
    tensors = {}
    for name, entry in table.items():
        if name == "__metadata__":
            continue
        shape = entry.get("shape") if isinstance(entry, dict) else None
        if not (
            isinstance(entry, dict)
            and isinstance(entry.get("dtype"), str)
            and isinstance(shape, list)
            and all(isinstance(n, int) and not isinstance(n, bool) and n >= 0 for n in shape)
        ):
            raise error(f"{refused}: the entry of tensor {name!r:.100} is malformed")
        tensors[name] = (entry["dtype"], shape)
    return tensors


def build_on_meta(build: Callable[[], Module]) -> Module:
    """``build()`` on torch's ``meta`` device: every tensor has its shape and dtype, none its memory."""
    with torch.device("meta"):
        return build()


def count_parameters(network: nn.Module) -> int:
    """The network's parameters (each shared one once)."""
    return sum(p.numel() for p in network.parameters())


def check_weights(
    data: bytes, meta: nn.Module, where: Path, settings_path: Path, error: type[ValueError]
) -> None:
    """Refuse the weights ``data`` unless the network ``meta`` (built by :func:`build_on_meta`
    from the settings) is within :data:`MAX_PARAMETERS` and every tensor the file declares is
    one of the network's with the same dtype and shape.

    Raises:
        ``error``: naming the parameter count, or the tensor, its dtype and shape and what the
            settings imply.
    """
    parameters = count_parameters(meta)
    if parameters > MAX_PARAMETERS:
        raise error(
            f"{settings_path}: the network it describes would have {parameters:,} parameters, more than the "
            f"{MAX_PARAMETERS:,} a model may have: refused before allocating it"
        )
    expected = {
        name: (DTYPE_NAMES.get(t.dtype, str(t.dtype)), list(t.shape)) for name, t in meta.state_dict().items()
    }
    declared = _header(data, where, error)
    for name in declared:
        if name not in expected:
            raise error(f"{where} holds the tensor {name!r:.100}, which the network of the settings has not")
    for name, (dtype, shape) in declared.items():
        if (dtype, shape) != expected[name]:
            want_dtype, want_shape = expected[name]
            raise error(
                f"{where}: tensor {name!r} is {dtype} of shape {shape}, the settings imply {want_dtype} of "
                f"shape {want_shape}"
            )


def fill(network: nn.Module, data: bytes, where: Path, error: type[ValueError]) -> None:
    """Load the weights ``data`` (checked by :func:`check_weights`) into ``network``.

    Raises:
        ``error``: the file lacks a tensor of the network (a tensor the network shares with one
            that was loaded counts as loaded), or is not safetensors at all.
    """
    try:
        tensors = safetensors.torch.load(data)
    except (safetensors.SafetensorError, ValueError) as err:
        raise error(
            f"{where} is not a safetensors file of this network's weights: {str(err).splitlines()[0]:.300}"
        ) from err
    missing, unexpected = network.load_state_dict(tensors, strict=False)
    state = network.state_dict()
    loaded = {state[name].untyped_storage().data_ptr() for name in tensors if name in state}
    lacking = [name for name in missing if state[name].untyped_storage().data_ptr() not in loaded]
    if lacking or unexpected:
        raise error(f"{where} lacks the tensor {(lacking or unexpected)[0]!r} of this network")
