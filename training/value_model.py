"""The learned leaf value: a small network over the leaf features, and its model folder.

:class:`ValueNet` gives a leaf the value V = Σ_s c_s mass@s: the ``mass@s`` features of the leaf
(the belief mass within about sigma of it, :class:`baselines.leaf_value.LeafFeatures`) weighted
by non-negative coefficients c_s = softplus(f_s(context)), where f is a small ReLU network over the
features that are the same for every leaf of a vehicle's round (the context: the residual's total
mass and concentration, the steps left, the kind, whether a teammate is assigned), standardized by
the training data's mean and spread (kept with the weights). So within a round, the learned part
says how much the mass near a leaf is worth at each scale, and a leaf is never worth less for
having more mass around it; where there is none (a UAV far off the grid) the value is 0 by
construction. The network is fitted on the leaves the recorded planner executed, and a planner
searches over every leaf: a value that could read the leaf's other features (its heading, the
buildings around it) would be asked for leaves unlike any it was fitted on, and the tree would
steer into whatever it extrapolates to (measured: the auction then observes the target a small
fraction of the time it otherwise does). Every leaf of one auction round goes through it in one
batched call on one torch thread.

A model folder holds:

- ``value.json``: the format name and version, the features' settings, the target (H, gamma),
  the network's widths, the SHA-256 of the weights, library versions and the training record
  (command, seed, data, per-round figures);
- ``value.safetensors``: the network's tensors (float32), read with ``safetensors`` (a JSON
  header and raw bytes: nothing in the file can run code).

:class:`LeafValue` loads a folder, checks every field and tensor shape against the settings
before it builds anything, and binds to a world (:meth:`LeafValue.bind`) for a planner's
``leaf_value``. Needs the ``training`` extra.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import safetensors.torch
import torch
from torch import nn

from baselines.leaf_value import BoundLeafValue, Featurizer, LeafFeatures, ValueTarget
from tracking_env.world import World
from training.extra import library_versions
from training.model_format import ModelFormatError, sha256
from training.model_limits import MAX_LAYERS, MAX_WIDTH
from training.weights_file import build_on_meta, check_weights, fill, read_settings_json, read_weights

FORMAT = "tracking-env-leaf-value"
FORMAT_VERSION = 1
SETTINGS_FILE, WEIGHTS_FILE = "value.json", "value.safetensors"
#: The features the coefficients of the mass features depend on: those of the round, not the leaf.
CONTEXT = ("total_mass", "concentration", "steps_left", "is_uav", "has_teammate")


class ValueNet(nn.Module):
    """Features (N, F) -> values (N,): ``hidden`` ReLU layers over the standardized features of
    ``context_columns`` give a softplus coefficient per column of ``gate_columns``, and the value
    is their sum with the raw features of those columns (the ``mass@s`` features, never negative).

    Args:
        n_features: F.
        hidden: the hidden layers' widths.
        gate_columns: the feature columns the coefficients multiply.
        context_columns: the feature columns the coefficients are a function of.
    """

    def __init__(
        self,
        n_features: int,
        hidden: tuple[int, ...],
        gate_columns: tuple[int, ...],
        context_columns: tuple[int, ...],
    ) -> None:
        super().__init__()
        if not all(0 <= c < n_features for c in (*gate_columns, *context_columns)):
            raise ValueError(f"feature columns outside [0, {n_features}): {gate_columns}, {context_columns}")
        self.register_buffer("mean", torch.zeros(len(context_columns)))
        self.register_buffer("scale", torch.ones(len(context_columns)))
        self.gate_columns = list(gate_columns)
        self.context_columns = list(context_columns)
        layers: list[nn.Module] = []
        width = len(context_columns)
        for size in hidden:
            layers += [nn.Linear(width, size), nn.ReLU()]
            width = size
        layers.append(nn.Linear(width, len(gate_columns)))
        self.body = nn.Sequential(*layers)

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        context = (features[:, self.context_columns] - self.mean) / self.scale
        coefficients = nn.functional.softplus(self.body(context))
        return (coefficients * features[:, self.gate_columns]).sum(-1)

    def set_normalization(self, features: np.ndarray) -> None:
        """Standardize the context by its mean and standard deviation in (N, F) ``features`` (a
        constant feature is only centred)."""
        context = features[:, self.context_columns]
        mean = context.mean(axis=0)
        scale = context.std(axis=0)
        self.mean.copy_(torch.from_numpy(mean.astype(np.float32)))
        self.scale.copy_(torch.from_numpy(np.where(scale > 1e-6, scale, 1.0).astype(np.float32)))


@dataclass(frozen=True)
class ValueSettings:
    """Everything that builds a leaf value: the features, the target and the network's widths."""

    features: LeafFeatures
    target: ValueTarget
    hidden: tuple[int, ...] = (32, 32)

    def __post_init__(self) -> None:
        ok = (
            isinstance(self.hidden, tuple)
            and 1 <= len(self.hidden) <= MAX_LAYERS
            and all(
                isinstance(w, int) and not isinstance(w, bool) and 1 <= w <= MAX_WIDTH for w in self.hidden
            )
        )
        if not ok:
            raise ValueError(
                f"leaf value: hidden={self.hidden!r} is not allowed: expected 1 to {MAX_LAYERS} widths in [1, {MAX_WIDTH}]"
            )

    @property
    def gate_columns(self) -> tuple[int, ...]:
        """The columns of the ``mass@s`` features, one per scale."""
        names = self.features.names
        return tuple(names.index(f"mass@{s:g}m") for s in self.features.scales_m)

    @property
    def context_columns(self) -> tuple[int, ...]:
        """The columns of the features every leaf of a vehicle's round shares (:data:`CONTEXT`)."""
        return tuple(self.features.names.index(name) for name in CONTEXT)

    def network(self) -> ValueNet:
        """A fresh network of these settings."""
        return ValueNet(self.features.size, self.hidden, self.gate_columns, self.context_columns)

    def to_json(self) -> dict[str, Any]:
        return {
            "features": self.features.to_json(),
            "target": {"steps": self.target.steps, "gamma": self.target.gamma, "reward": "joint_pd"},
            "hidden": list(self.hidden),
        }

    @classmethod
    def from_json(cls, data: Any, where: str) -> ValueSettings:
        """The settings of :meth:`to_json`.

        Raises:
            ModelFormatError: a missing or malformed field (naming ``where``).
        """
        try:
            target = data["target"]
            if target.get("reward") != "joint_pd" or set(target) != {"steps", "gamma", "reward"}:
                raise ValueError(f"target must be {{steps, gamma, reward: 'joint_pd'}}, got {target!r:.200}")
            hidden = data["hidden"]
            if not isinstance(hidden, list):
                raise ValueError(f"hidden must be a list of widths, got {hidden!r:.100}")
            return cls(
                LeafFeatures.from_json(data["features"]),
                ValueTarget(target["steps"], target["gamma"]),
                tuple(hidden),
            )
        except (KeyError, TypeError, AttributeError, ValueError) as err:
            raise ModelFormatError(f"{where}: malformed leaf-value settings ({err})") from err


class LeafValue:
    """A learned leaf value: settings and a :class:`ValueNet`; a planner's ``leaf_value``.

    Args:
        settings: the features, target and widths.
        net: the network (built from ``settings`` when None).
        weight: the leaf term's factor in the tree's score (1: the value as learned).
        record: the settings file's other fields (training record, versions), when loaded.
    """

    def __init__(
        self,
        settings: ValueSettings,
        net: ValueNet | None = None,
        weight: float = 1.0,
        record: dict[str, Any] | None = None,
    ) -> None:
        if (
            isinstance(weight, bool)
            or not isinstance(weight, (int, float))
            or not 0.0 <= weight < float("inf")
        ):
            raise ValueError(f"leaf value weight={weight!r} is not allowed: expected a finite number >= 0")
        self.settings = settings
        self.net = net if net is not None else settings.network()
        self.net.eval()
        self.weight = float(weight)
        self.record = record or {}
        self._layers: list[tuple[torch.Tensor, torch.Tensor]] | None = None

    def predict(self, features: np.ndarray) -> np.ndarray:
        """(N, F) float32 features -> (N,) float64 values, in one forward pass: the layers as
        plain tensors with the standardization folded into the first (a planner's call is
        mostly per-layer overhead: no module calls, no autograd), the softplus in numpy."""
        if self._layers is None:
            self._layers = self._fold()
        features = np.ascontiguousarray(features, dtype=np.float32)
        x = torch.from_numpy(np.ascontiguousarray(features[:, self.net.context_columns]))
        *hidden, (weight, bias) = self._layers
        for w, b in hidden:
            x = nn.functional.linear(x, w, b).relu_()
        raw = nn.functional.linear(x, weight, bias).numpy().astype(np.float64)
        gated = features[:, self.net.gate_columns].astype(np.float64)
        return (np.logaddexp(0.0, raw) * gated).sum(axis=1)

    def _fold(self) -> list[tuple[torch.Tensor, torch.Tensor]]:
        """The network's (weight, bias) per layer, detached, with (x - mean) / scale folded into
        the first layer."""
        linears = [layer for layer in self.net.body if isinstance(layer, nn.Linear)]
        layers = [(layer.weight.detach().clone(), layer.bias.detach().clone()) for layer in linears]
        weight, bias = layers[0]
        weight = weight / self.net.scale
        layers[0] = (weight.contiguous(), bias - weight @ self.net.mean)
        return layers

    def featurizer(self, world: World) -> Featurizer:
        """The features of this model on ``world``'s grid and map."""
        return Featurizer.build(self.settings.features, world.city.grid, world.city.free)

    def bind(self, world: World, horizon: int) -> BoundLeafValue:
        """The value on ``world`` for a tree of depth ``horizon``."""
        steps = round(world.config.duration_s / world.config.dt_s)
        return BoundLeafValue(
            self.featurizer(world),
            self.settings.target,
            horizon,
            steps,
            self.predict,
            self.weight,
            derivatives=False,  # the network reads the mass and the context only
        )

    # ------------------------------------------------------------------ files
    def save(self, directory: str | Path, training: dict[str, Any] | None = None) -> Path:
        """Write ``value.json`` (with :attr:`weight` as the ``leaf_weight`` a planner uses by
        default) and ``value.safetensors`` into ``directory`` (created; each file written beside
        and renamed over)."""
        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        partial = directory / f".{WEIGHTS_FILE}.partial"
        state = {name: tensor.detach().contiguous() for name, tensor in self.net.state_dict().items()}
        safetensors.torch.save_file(state, str(partial))
        mask = os.umask(0)
        os.umask(mask)
        partial.chmod(0o666 & ~mask)
        os.replace(partial, directory / WEIGHTS_FILE)
        settings = {
            "format": FORMAT,
            "format_version": FORMAT_VERSION,
            **self.settings.to_json(),
            "leaf_weight": self.weight,
            "weights": {"file": WEIGHTS_FILE, "sha256": sha256(directory / WEIGHTS_FILE)},
            "versions": library_versions(),
            "training": training or {},
        }
        partial = directory / f".{SETTINGS_FILE}.partial"
        partial.write_text(json.dumps(settings, indent=2) + "\n")
        os.replace(partial, directory / SETTINGS_FILE)
        return directory

    @classmethod
    def load(
        cls, directory: str | Path, weight: float | None = None, num_threads: int | None = 1
    ) -> LeafValue:
        """The model saved in ``directory`` (see the module docstring), read as the policies'
        model folders are (:mod:`training.weights_file`): ``value.json`` a regular file within
        :data:`training.model_limits.MAX_SETTINGS_BYTES` of bounded JSON depth, its widths within
        the caps; ``value.safetensors`` within its cap, with the SHA-256 the settings record,
        every tensor's dtype and shape checked against the network the settings describe (built
        on torch's meta device, its parameters counted) before it is built and filled. Nothing
        is unpickled. ``weight``: the leaf term's factor (None: the folder's ``leaf_weight``, 1
        when it has none). ``num_threads``: torch intra-op threads of this process
        (``torch.set_num_threads``; None leaves it alone; one is the fastest for one round's
        batch of leaves).

        Raises:
            FileNotFoundError: no ``value.json`` or ``value.safetensors`` there.
            ModelFormatError: another format or version, a malformed or oversized field or file,
                weights whose SHA-256 or tensors do not match the settings.
        """
        directory = Path(directory)
        path = directory / SETTINGS_FILE
        try:
            data = read_settings_json(path, ModelFormatError)
        except FileNotFoundError:
            raise FileNotFoundError(
                f"no {SETTINGS_FILE} in {directory}: not a leaf-value model folder"
            ) from None
        if not isinstance(data, dict) or data.get("format") != FORMAT:
            raise ModelFormatError(f"{path}: 'format' must be {FORMAT!r}; this is not a leaf-value model")
        if data.get("format_version") != FORMAT_VERSION:
            raise ModelFormatError(
                f"{path}: format_version {data.get('format_version')!r} is not supported (expected {FORMAT_VERSION})"
            )
        settings = ValueSettings.from_json(data, str(path))
        weights = data.get("weights")
        if (
            not isinstance(weights, dict)
            or weights.get("file") != WEIGHTS_FILE
            or not isinstance(weights.get("sha256"), str)
        ):
            raise ModelFormatError(f"{path}: 'weights' must name {WEIGHTS_FILE!r} and give its sha256")
        if weight is None:
            weight = data.get("leaf_weight", 1.0)
            if (
                isinstance(weight, bool)
                or not isinstance(weight, (int, float))
                or not 0.0 <= weight < math.inf
            ):
                raise ModelFormatError(f"{path}: leaf_weight {weight!r:.50} must be a finite number >= 0")
        file = directory / WEIGHTS_FILE
        raw = read_weights(file, weights["sha256"], path, ModelFormatError)
        check_weights(raw, build_on_meta(settings.network), file, path, ModelFormatError)
        net = settings.network()
        fill(net, raw, file, ModelFormatError)
        if num_threads is not None:
            torch.set_num_threads(num_threads)
        record = {k: v for k, v in data.items() if k in ("versions", "training")}
        return cls(settings, net, weight, record)
