"""Steps per second of the environment against its peers (PettingZoo environments), in one run.

Run: ``python benchmarks/env.py [steps] [repeats]``. Peers: PettingZoo's pursuit (with
PettingZoo), mpe2's simple_spread (``pip install -e .[bench]``) and DSSE's drone swarm search.
DSSE 1.1.9 pins matplotlib 3.8.4 and pulls pygame, which would replace our pygame-ce, so it is
not in the extra: ``python -m benchmarks --install-dsse`` puts it where this script finds it
(or ``pip install --no-deps --target DIR DSSE==1.1.9`` and DIR on PYTHONPATH). Uniform random
legal actions (our action mask, from the infos; a peer's action space's own ``sample``), parallel
API, episodes reset as they end (MPE's simple_spread is ``simple_spread_v4`` from mpe2 1.2,
``simple_spread_v3`` before; either is taken). Each figure is the median of ``repeats`` runs of
``steps`` steps after a warm-up run, and every environment is measured the same way in the same
process. A peer that cannot be built is listed with the reason. Nothing is asserted. The whole
comparison, the vector env and VMAS included, is ``python -m benchmarks``.
"""

from __future__ import annotations

import os
import statistics
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("SDL_AUDIODRIVER", "dummy")

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import tracking_env
from benchmarks.rates import ParallelCase, ParallelPeer, parallel_peers


def steps_per_second(make: Callable[[], Any], steps: int, repeats: int, render: bool = False) -> float:
    """Median random-action steps per second of a parallel env over ``repeats`` runs of ``steps``
    steps (``render``: an rgb_array frame each step), after a warm-up run."""
    case = ParallelCase(make, render=render)
    case.advance(max(1, steps // 5))
    rate = statistics.median(n / seconds for seconds, n, _ in (case.advance(steps) for _ in range(repeats)))
    case.close()
    return rate


def main(steps: int = 2000, repeats: int = 5) -> None:
    cases: list[ParallelPeer] = [
        ("urban_tracking_v0 default (fig6: 1 UAV + 1 UGV)", tracking_env.parallel_env, False),
        (
            "urban_tracking_v0 default with ugv.motion='free'",
            lambda: tracking_env.parallel_env(ugv={"motion": "free"}),
            False,
        ),
        (
            "urban_tracking_v0 default, rgb_array every step",
            lambda: tracking_env.parallel_env(render_mode="rgb_array"),
            True,
        ),
        (
            "urban_tracking_v0 fig9 (random starts, 1000 s)",
            lambda: tracking_env.parallel_env(scenario="fig9"),
            False,
        ),
        (
            "urban_tracking_v0 fig9 with 4 UAV + 4 UGV",
            lambda: tracking_env.parallel_env(scenario="fig9", n_uav=4, n_ugv=4),
            False,
        ),
    ]
    peers, missing = parallel_peers()
    for label, make, render in cases + peers:
        # Rendering and pursuit run 10-30x slower: a tenth of the steps keeps each run short.
        slow = render or "pursuit" in label
        rate = steps_per_second(make, max(1, steps // 10) if slow else steps, repeats, render=render)
        print(f"{label:<52} {rate:>9,.0f} steps/s")
    for label, reason in missing:
        print(f"(not measured) {label}: {reason}")


if __name__ == "__main__":
    main(*(int(arg) for arg in sys.argv[1:3]))
