"""The settings of :class:`training.features.TrackingExtractor` a run may choose, checked without torch.

``python -m training.train --extractor KEY=VALUE`` and ``python -m training.imitation clone
--extractor KEY=VALUE`` pass them to the extractor; a model directory's ``policy.json`` records
them, so ``learned:DIR`` rebuilds the same network. With ``--init-from DIR`` and no
``--extractor``, a run takes DIR's settings; settings that build another network are refused.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path

from tracking_env.safe_files import read_json_file
from training.model_limits import MAX_SETTINGS_BYTES

#: Each setting: (type, default, smallest and largest allowed value, what it is). ``view_px``
#: starts at 7, the smallest view the two strided 3 x 3 convolutions reduce to one pixel.
EXTRACTOR_SETTINGS: dict[str, tuple[type, float, float, float, str]] = {
    "cnn_dim": (int, 128, 1, 4096, "features out of the CNN"),
    "vector_dim": (int, 64, 1, 4096, "features out of the vector MLP"),
    "view_px": (int, 25, 7, 255, "side of each agent-centred view (pixels)"),
    "local_radius_cells": (float, 12.5, 0.5, 1000.0, "half-side of the local view (grid cells)"),
    "global_radius": (float, 2.0, 0.1, 100.0, "half-side of the global view (grid half-extents)"),
}
#: The extractor's defaults, by setting.
EXTRACTOR_DEFAULTS: dict[str, int | float] = {name: spec[1] for name, spec in EXTRACTOR_SETTINGS.items()}


def _known(name: str) -> tuple[type, float, float, float, str]:
    if name not in EXTRACTOR_SETTINGS:
        raise ValueError(
            f"extractor setting {name!r} is not known: expected some of {sorted(EXTRACTOR_SETTINGS)}"
        )
    return EXTRACTOR_SETTINGS[name]


def check_extractor_settings(settings: Mapping[str, object]) -> dict[str, int | float]:
    """``settings`` checked against :data:`EXTRACTOR_SETTINGS`, as a plain dict.

    Raises:
        ValueError: an unknown name, a value of the wrong type or out of its range (naming the
            setting, the value and the range).
    """
    checked: dict[str, int | float] = {}
    for name, value in settings.items():
        kind, _, low, high, _ = _known(name)
        what = "an integer" if kind is int else "a number"
        integer = isinstance(value, int) and not isinstance(value, bool)
        number = integer or isinstance(value, float)
        if (kind is int and not integer) or not number:
            raise ValueError(f"extractor setting {name}={value!r} must be {what} in [{low}, {high}]")
        if not math.isfinite(float(value)) or not low <= value <= high:  # type: ignore[operator]
            raise ValueError(f"extractor setting {name}={value!r} must be {what} in [{low}, {high}]")
        checked[name] = kind(value)  # type: ignore[call-arg]
    return checked


def parse_extractor_settings(pairs: Sequence[str]) -> dict[str, int | float]:
    """``KEY=VALUE`` strings (``--extractor`` options) as checked settings; a later pair wins.

    Raises:
        ValueError: a pair without ``=``, an unknown name, a value that is not a number, or any
            error of :func:`check_extractor_settings`.
    """
    raw: dict[str, object] = {}
    for pair in pairs:
        name, sep, text = pair.partition("=")
        name = name.strip()
        if not sep or not name:
            raise ValueError(
                f"--extractor {pair!r}: expected KEY=VALUE, KEY one of {sorted(EXTRACTOR_SETTINGS)}"
            )
        kind = _known(name)[0]
        try:
            raw[name] = kind(text)
        except ValueError:
            what = "an integer" if kind is int else "a number"
            raise ValueError(f"--extractor {pair!r}: {name} must be {what}") from None
    return check_extractor_settings(raw)


def same_network(a: Mapping[str, int | float], b: Mapping[str, int | float]) -> bool:
    """Whether two sets of settings build the same network (the defaults filled in)."""
    return {**EXTRACTOR_DEFAULTS, **a} == {**EXTRACTOR_DEFAULTS, **b}


def settings_for_run(pairs: Sequence[str], init_from: Path | None) -> dict[str, int | float]:
    """The extractor settings of a run given ``--extractor`` ``pairs`` and ``--init-from``.

    Without ``init_from``: the pairs. With it: the loaded model's settings when no pair is given
    or when the pairs build the same network (so the run records exactly what it loads).

    Raises:
        ValueError: a bad pair, an ``init_from`` whose ``policy.json`` has no readable extractor
            settings, or pairs that build another network than the loaded model's.
    """
    given = parse_extractor_settings(pairs)
    if init_from is None:
        return given
    path = Path(init_from) / "policy.json"
    try:
        saved = read_json_file(path, MAX_SETTINGS_BYTES, "model's settings file")
        saved = check_extractor_settings(saved["policy"]["features_extractor"]["kwargs"])
    except (OSError, ValueError, KeyError, TypeError) as err:
        raise ValueError(
            f"--init-from {init_from}: cannot read its extractor settings from {path}: {err}"
        ) from None
    if pairs and not same_network(given, saved):
        raise ValueError(
            f"--extractor {given} builds another network than the --init-from model's {saved or 'defaults'}: "
            "leave --extractor out to take the model's"
        )
    return saved


def extractor_help() -> str:
    """One line per setting for ``--help``."""
    return "; ".join(
        f"{name}: {text}, {kind.__name__} in [{low:g}, {high:g}], default {default:g}"
        for name, (kind, default, low, high, text) in EXTRACTOR_SETTINGS.items()
    )
