"""The ``learned:PATH`` and ``learned+trust:PATH`` policies of the registry (:mod:`tracking_env.policies`).

tracking-env's ``pyproject.toml`` registers :func:`learned` and :func:`learned_trusted` under the
entry-point group ``tracking_env.policies``, so ``python -m baselines.evaluate --policy
learned:runs/ppo`` finds them as it finds the planners, and nothing in ``baselines`` imports
``training``.

``learned:PATH`` loads a model saved by ``python -m training.train`` (a directory of
``policy.json`` and ``policy.safetensors``; nothing in it can run code; either backend's, told
apart by the ``format`` in ``policy.json``) and refuses a stable-baselines3 zip or a bare Ray
RLlib checkpoint. ``learned+trust:PATH`` also loads such a zip, which SB3 does by unpickling, and
a Ray checkpoint without our safe files, which Ray restores by unpickling: only for a file you
would run as a program.

This module imports without the ``training`` extra; loading a model needs it and says so.
"""

from __future__ import annotations

import inspect
from typing import Any

from tracking_env.policies import Policy


def learned(env: Any, argument: str, **options: Any) -> Policy:
    """The model at ``argument`` (a path, the ``PATH`` of ``learned:PATH``) acting in ``env``.

    ``options`` go to :meth:`training.policy.LearnedPolicy.load` or, for an RLlib run,
    :meth:`training.rllib_policy.RLlibLearnedPolicy.load` (``deterministic``, ``num_threads``).

    Raises:
        ValueError: an empty path, bad options, a refused or malformed model
            (:class:`training.policy.UntrustedModelError`), or a missing ``training`` extra
            (:class:`training.extra.TrainingExtraMissingError`, a ``ValueError`` too).
        FileNotFoundError: nothing at the path.
    """
    return _load(env, argument, False, options)


def learned_trusted(env: Any, argument: str, **options: Any) -> Policy:
    """:func:`learned` that also loads files which load by unpickling (``learned+trust:PATH``)."""
    return _load(env, argument, True, options)


def _load(env: Any, path: str, trust: bool, options: dict[str, Any]) -> Policy:
    from training.policy import LearnedPolicy
    from training.rllib_policy import RLlibLearnedPolicy, is_rllib_path

    spec = f"learned{'+trust' if trust else ''}:{path}"
    if "trust" in options:
        raise ValueError(
            f"policy {spec!r}: trust comes from the spec's prefix (learned+trust:PATH), not an option"
        )
    if not path:
        raise ValueError(f"policy={spec!r} names no model: expected learned:PATH or learned+trust:PATH")
    loader = RLlibLearnedPolicy if is_rllib_path(path) else LearnedPolicy
    try:
        inspect.signature(loader.load).bind(path, env, **options)
    except TypeError as err:
        raise ValueError(f"bad options {options} for policy {spec!r}: {err}") from err
    return loader.load(path, env, trust=trust, **options)
