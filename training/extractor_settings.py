"""The settings of :class:`training.features.TrackingExtractor` a run may choose, checked without torch.

``python -m training.train --extractor KEY=VALUE`` and ``python -m training.imitation clone
--extractor KEY=VALUE`` pass them to the extractor; a model directory's ``policy.json`` records
them, so ``learned:DIR`` rebuilds the same network.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

#: Each setting: (type, smallest, largest allowed value, what it is). ``view_px`` starts at 7,
#: the smallest view the two strided 3 x 3 convolutions reduce to one pixel.
EXTRACTOR_SETTINGS: dict[str, tuple[type, float, float, str]] = {
    "cnn_dim": (int, 1, 4096, "features out of the CNN"),
    "vector_dim": (int, 1, 4096, "features out of the vector MLP"),
    "view_px": (int, 7, 255, "side of each agent-centred view (pixels)"),
    "local_radius_cells": (float, 0.5, 1000.0, "half-side of the local view (grid cells)"),
    "global_radius": (float, 0.1, 100.0, "half-side of the global view (grid half-extents)"),
}


def check_extractor_settings(settings: Mapping[str, object]) -> dict[str, int | float]:
    """``settings`` checked against :data:`EXTRACTOR_SETTINGS`, as a plain dict.

    Raises:
        ValueError: an unknown name, a value of the wrong type or out of its range (naming the
            setting, the value and the range).
    """
    checked: dict[str, int | float] = {}
    for name, value in settings.items():
        if name not in EXTRACTOR_SETTINGS:
            raise ValueError(
                f"extractor setting {name!r} is not known: expected some of {sorted(EXTRACTOR_SETTINGS)}"
            )
        kind, low, high, _ = EXTRACTOR_SETTINGS[name]
        number = isinstance(value, int | float) and not isinstance(value, bool)
        if kind is int and not (isinstance(value, int) and not isinstance(value, bool)):
            raise ValueError(f"extractor setting {name}={value!r} must be an integer in [{low}, {high}]")
        if not number or not math.isfinite(float(value)) or not low <= value <= high:  # type: ignore[operator]
            what = "an integer" if kind is int else "a number"
            raise ValueError(f"extractor setting {name}={value!r} must be {what} in [{low}, {high}]")
        checked[name] = kind(value)  # type: ignore[call-arg]
    return checked


def parse_extractor_settings(pairs: Sequence[str]) -> dict[str, int | float]:
    """``KEY=VALUE`` strings (``--extractor`` options) as checked settings; a later pair wins.

    Raises:
        ValueError: a pair without ``=``, a value that is not a number, or any error of
            :func:`check_extractor_settings`.
    """
    raw: dict[str, object] = {}
    for pair in pairs:
        name, sep, text = pair.partition("=")
        name = name.strip()
        if not sep or not name:
            raise ValueError(
                f"--extractor {pair!r}: expected KEY=VALUE, KEY one of {sorted(EXTRACTOR_SETTINGS)}"
            )
        if name in EXTRACTOR_SETTINGS and EXTRACTOR_SETTINGS[name][0] is int:
            try:
                raw[name] = int(text)
            except ValueError:
                raise ValueError(f"--extractor {pair!r}: {name} must be an integer") from None
        else:
            try:
                raw[name] = float(text)
            except ValueError:
                raise ValueError(f"--extractor {pair!r}: the value must be a number") from None
    return check_extractor_settings(raw)


def extractor_help() -> str:
    """One line per setting for ``--help``."""
    return "; ".join(
        f"{name}: {text}, {kind.__name__} in [{low:g}, {high:g}]"
        for name, (kind, low, high, text) in EXTRACTOR_SETTINGS.items()
    )
