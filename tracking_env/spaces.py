"""Observation formats: the env's ``Dict`` observation as one ``Box``, or with the map as an image.

``UrbanTrackingEnv(observation=...)`` picks one of :data:`OBSERVATION_FORMATS`:

- ``"flat"`` (the default, :data:`DEFAULT_OBSERVATION`): one float32 ``Box`` of
  ``gymnasium.spaces.flatten(dict_space, observation)``, i.e. the Dict's entries in its (sorted)
  key order, each raveled: ``action_mask`` (A,), ``map`` (C · rows · cols, channel-major),
  ``vector`` (11,); ``gymnasium.spaces.unflatten`` of the env's ``dict_observation_space`` gives
  the Dict back exactly. The legal-action mask is also in every info (``info["action_mask"]``).
  This is the layout that the MARL libraries' own PettingZoo recipes take as it is: RLlib's
  default encoders, TorchRL's ``PettingZooWrapper`` (and BenchMARL through it) and AgileRL read a
  ``Box`` and take the mask from the infos; SB3 and SuperSuit's ``MlpPolicy`` reads a ``Box``.
- ``"dict"``: ``Dict(action_mask, map, vector)``, the map float32 (C, rows, cols) in [0, 1]; what
  this project's own code (the SB3 slots, the RLlib backend, the imitation data) reads.
- ``"image"``: the same Dict with ``map`` as a uint8 image Box(0, 255, (C, rows, cols)),
  channel-first, each channel value round(255 · v). This is what stable-baselines3 calls an image
  space (``is_image_space``: uint8, bounds 0-255, three dimensions, the smallest first), so its
  ``MultiInputPolicy`` reads the map with ``NatureCNN`` (which needs rows, cols >= 36) and scales
  it by 1/255 itself, with no transpose wrapper. The quantization keeps every channel to 1/255:
  the shape of the belief is in ``belief_peak``; the raw ``belief`` channel (about 1/2401 per cell
  when spread out) mostly rounds to 0.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces

#: The accepted values of ``UrbanTrackingEnv(observation=...)``.
OBSERVATION_FORMATS: tuple[str, ...] = ("dict", "flat", "image")
#: The format of ``tracking_env.parallel_env()`` and ``tracking_env.env()`` when none is given.
DEFAULT_OBSERVATION = "flat"


class ObservationFormat:
    """Turns the env's ``Dict`` observations into one of :data:`OBSERVATION_FORMATS`.

    Args:
        name: one of :data:`OBSERVATION_FORMATS`.
        dict_space: the ``Dict`` space of ``map`` (C, rows, cols) float32 in [0, 1], ``vector`` and
            ``action_mask``.

    Raises:
        ValueError: an unknown ``name``, naming it and the allowed values.
    """

    def __init__(self, name: str, dict_space: spaces.Dict) -> None:
        if not isinstance(name, str) or name not in OBSERVATION_FORMATS:
            raise ValueError(
                f"observation={name!r} is not allowed: expected one of {list(OBSERVATION_FORMATS)}"
            )
        self.name = name
        self.dict_space = dict_space
        if name == "flat":
            self.space: spaces.Space = spaces.flatten_space(dict_space)
            # Where each part goes in the flat Box, in the Dict's (sorted) key order: the layout of
            # ``gymnasium.spaces.flatten``, filled in place instead of concatenated (4x faster).
            bounds = np.cumsum([0] + [int(np.prod(part.shape)) for part in dict_space.spaces.values()])
            self._slices = {
                key: slice(int(start), int(stop))
                for key, start, stop in zip(dict_space.spaces, bounds[:-1], bounds[1:], strict=True)
            }
        elif name == "image":
            map_shape = dict_space["map"].shape
            self.space = spaces.Dict({**dict_space.spaces, "map": spaces.Box(0, 255, map_shape, np.uint8)})
        else:
            self.space = dict_space

    def encode(self, observation: dict[str, np.ndarray]) -> Any:
        """One agent's observation in this format.

        Args:
            observation: ``map`` (C, rows, cols) float32, ``vector`` (11,) float32, ``action_mask``
                (A,) int8, as the ``"dict"`` format gives it.

        Returns:
            the same dict for ``"dict"``; a (A + C·rows·cols + 11,) float32 array for ``"flat"``; the
            dict with ``map`` as (C, rows, cols) uint8 for ``"image"``.
        """
        if self.name == "flat":
            flat = np.empty(self.space.shape, dtype=self.space.dtype)
            for key, where in self._slices.items():
                flat[where] = observation[key].reshape(-1)
            return flat
        if self.name == "image":
            image = np.rint(observation["map"] * np.float32(255.0)).astype(np.uint8)
            return {**observation, "map": image}
        return observation

    def decode(self, observation: Any) -> dict[str, np.ndarray]:
        """One agent's observation of this format as the ``"dict"`` format's dict.

        Exact for ``"dict"`` and ``"flat"`` (the Box cut into its parts, as
        ``gymnasium.spaces.unflatten`` does: the map and vector as float32, the mask as int8, each
        a new array); for ``"image"`` the map is the uint8 value / 255 as float32, which
        :meth:`encode` of ``"image"`` takes back to the same uint8 map.

        Raises:
            ValueError: an observation that is not of this format's shape.
        """
        if self.name == "flat":
            array = np.asarray(observation)
            if array.shape != self.space.shape:
                raise ValueError(
                    f"a flat observation has shape {self.space.shape}, got {array.shape}: not this env's format"
                )
            return {
                key: array[where].astype(self.dict_space[key].dtype).reshape(self.dict_space[key].shape)
                for key, where in self._slices.items()
            }
        if not isinstance(observation, dict) or set(observation) != set(self.dict_space.spaces):
            raise ValueError(
                f"a {self.name!r} observation is a dict of {sorted(self.dict_space.spaces)}, got "
                f"{type(observation).__name__}: not this env's format"
            )
        if self.name == "image":
            return {**observation, "map": observation["map"].astype(np.float32) / np.float32(255.0)}
        return observation
