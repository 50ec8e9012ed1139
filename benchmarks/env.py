"""Steps per second of the environment against PettingZoo's own environments, in one run.

Run: ``python benchmarks/env.py [steps] [repeats]`` (``pip install mpe2`` adds MPE's
simple_spread_v3 for comparison). Uniform random actions from each action space (a masked UGV
move keeps the UGV in place), parallel API, episodes reset as they end. Each figure is the best
of ``repeats`` runs of ``steps`` steps (the usual timeit practice: the best run is the one the
machine disturbed least), and every environment is measured the same way in the same process.
Nothing is asserted.
"""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Callable
from typing import Any

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("SDL_AUDIODRIVER", "dummy")

import tracking_env


def steps_per_second(make: Callable[[], Any], steps: int, repeats: int, render: bool = False) -> float:
    """Best random-action steps per second of a parallel env over ``repeats`` runs of ``steps``
    steps (``render``: an rgb_array frame each step), after a warm-up run."""
    env = make()
    env.reset(seed=0)
    spaces = {agent: env.action_space(agent) for agent in env.possible_agents}
    for space in spaces.values():
        space.seed(0)

    def run(n: int) -> float:
        start = time.perf_counter()
        for _ in range(n):
            if not env.agents:
                env.reset()
            env.step({a: spaces[a].sample() for a in env.agents})
            if render:
                env.render()
        return n / (time.perf_counter() - start)

    run(max(1, steps // 5))
    best = max(run(steps) for _ in range(repeats))
    env.close()
    return best


def main(steps: int = 2000, repeats: int = 5) -> None:
    cases: list[tuple[str, Callable[[], Any], bool]] = [
        ("urban_tracking_v0 default (fig6: 1 UAV + 1 UGV)", tracking_env.parallel_env, False),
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
    try:
        from mpe2 import simple_spread_v3

        cases += [
            ("mpe2 simple_spread_v3", lambda: simple_spread_v3.parallel_env(), False),
            (
                "mpe2 simple_spread_v3, rgb_array every step",
                lambda: simple_spread_v3.parallel_env(render_mode="rgb_array"),
                True,
            ),
        ]
    except ImportError:
        print("(mpe2 not installed: pip install mpe2 to compare with simple_spread_v3)")
    from pettingzoo.sisl import pursuit_v5

    cases.append(("pettingzoo pursuit_v5", lambda: pursuit_v5.parallel_env(), False))
    for label, make, render in cases:
        # Rendering and pursuit run 10-30x slower: a tenth of the steps keeps each run short.
        slow = render or "pursuit" in label
        rate = steps_per_second(make, max(1, steps // 10) if slow else steps, repeats, render=render)
        print(f"{label:<52} {rate:>9,.0f} steps/s")


if __name__ == "__main__":
    main(*(int(arg) for arg in sys.argv[1:3]))
