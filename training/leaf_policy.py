"""The ``auction+value:DIR`` policy of the registry (:mod:`tracking_env.policies`): the auction
planner with a learned leaf value (:mod:`baselines.leaf_value`) read from a model folder of
``python -m training.value fit``.

tracking-env's ``pyproject.toml`` registers :func:`auction_with_leaf_value` under the entry-point
group ``tracking_env.policies`` as ``auction+value``, so ``python -m baselines.evaluate --policy
auction auction+value:runs/leaf_value`` plays both on the same episodes, and the command line's
``--horizon``, ``--tie-break`` and ``--tie-tolerance`` reach it as they reach the plain auction.

This module imports without the ``training`` extra; loading a model needs it and says so.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from baselines.policies import AuctionPlanner


def load_leaf_value(directory: str | Path, weight: float | None = None, num_threads: int | None = 1) -> Any:
    """The learned leaf value saved in ``directory`` (:meth:`training.value_model.LeafValue.load`:
    read within bounds, nothing unpickled), its term scaled by ``weight`` (None: the weight the
    folder records, 1 when it records none), on ``num_threads`` torch threads.

    Raises:
        FileNotFoundError: no model there.
        ValueError: a malformed or refused model folder, a bad weight, or the ``training`` extra
            missing (:class:`training.extra.TrainingExtraMissingError`).
    """
    from training.extra import require_training_extra

    require_training_extra("a learned leaf value")
    from training.value_model import LeafValue

    return LeafValue.load(directory, weight=weight, num_threads=num_threads)


def auction_with_leaf_value(
    env: Any,
    argument: str,
    horizon: int = 3,
    tie_break: str = "first",
    tie_tolerance: float = 0.0,
    leaf_weight: float | None = None,
) -> AuctionPlanner:
    """The auction planner of ``env`` whose tree adds, at every leaf, the learned leaf value in
    the folder ``argument`` (the ``DIR`` of ``auction+value:DIR``), scaled by ``leaf_weight``
    (None: the folder's own weight).

    Raises:
        ValueError: an empty path, a bad option, a malformed or refused model folder, or a
            missing ``training`` extra.
        FileNotFoundError: no model at the path.
    """
    if not argument:
        raise ValueError("policy='auction+value:' names no model folder: expected auction+value:DIR")
    value = load_leaf_value(argument, weight=leaf_weight)
    return AuctionPlanner(env, horizon, tie_break, tie_tolerance, leaf_value=value)
