"""Observation formats: the env's ``Dict`` observation as one ``Box``, or with the map as an image.

``UrbanTrackingEnv(observation=...)`` picks one of :data:`OBSERVATION_FORMATS`:

- ``"dict"`` (default): ``Dict(action_mask, map, vector)``, the map float32 (C, rows, cols) in [0, 1].
- ``"flat"``: one float32 ``Box`` of ``gymnasium.spaces.flatten(dict_space, observation)``, i.e.
  the Dict's entries in its (sorted) key order, each raveled: ``action_mask`` (A,), ``map``
  (C · rows · cols, channel-major), ``vector`` (11,); ``gymnasium.spaces.unflatten`` of the env's
  ``dict_observation_space`` gives the Dict back exactly. For libraries that take one Box.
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
            return spaces.flatten(self.dict_space, observation)
        if self.name == "image":
            image = np.rint(observation["map"] * np.float32(255.0)).astype(np.uint8)
            return {**observation, "map": image}
        return observation
