"""Steps per second of the environment against its peers (PettingZoo environments), in one run.

Run: ``python benchmarks/env.py [steps] [repeats]``. Peers: PettingZoo's pursuit (with
PettingZoo), mpe2's simple_spread (``pip install -e .[bench]``) and DSSE's drone swarm search.
DSSE 1.1.9 pins matplotlib 3.8.4 and pulls pygame, which would replace our pygame-ce, so it is
not in the extra: ``pip install --no-deps --target DIR DSSE==1.1.9`` and put DIR on PYTHONPATH.
Uniform random actions from each action space (a masked UGV move keeps the UGV in place),
parallel API, episodes reset as they end (MPE's simple_spread is ``simple_spread_v4`` from mpe2 1.2,
``simple_spread_v3`` before; either is taken). Each figure is the median of ``repeats`` runs of
``steps`` steps after a warm-up run, and every environment is measured the same way in the same
process. A peer that cannot be built is listed with the reason. Nothing is asserted.
"""

from __future__ import annotations

import os
import statistics
import sys
import time
import warnings
from collections.abc import Callable
from typing import Any

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("SDL_AUDIODRIVER", "dummy")

import tracking_env

Case = tuple[str, Callable[[], Any], bool]


def steps_per_second(make: Callable[[], Any], steps: int, repeats: int, render: bool = False) -> float:
    """Median random-action steps per second of a parallel env over ``repeats`` runs of ``steps``
    steps (``render``: an rgb_array frame each step), after a warm-up run."""
    env = make()
    env.reset(seed=0)
    spaces = {agent: env.action_space(agent) for agent in env.possible_agents}
    for space in spaces.values():
        space.seed(0)

    def run(n: int) -> float:
        start = time.perf_counter()
        done = False
        for _ in range(n):
            if done or not env.agents:
                env.reset()
            _, _, terminations, truncations, _ = env.step({a: spaces[a].sample() for a in env.agents})
            done = any(terminations.values()) or any(truncations.values())
            if render:
                env.render()
        return n / (time.perf_counter() - start)

    run(max(1, steps // 5))
    rate = statistics.median(run(steps) for _ in range(repeats))
    env.close()
    return rate


def _mpe_spread() -> Any:
    """mpe2's simple_spread module: ``simple_spread_v4`` from mpe2 1.2, ``simple_spread_v3`` before."""
    import mpe2

    for name in ("simple_spread_v4", "simple_spread_v3"):
        try:
            return name, __import__(f"mpe2.{name}", fromlist=[name])
        except ImportError:
            continue
    raise ImportError(
        f"mpe2 {getattr(mpe2, '__version__', '?')} has neither simple_spread_v4 nor simple_spread_v3"
    )


def _pursuit() -> Any:
    """PettingZoo's pursuit: ``pursuit_v6`` from PettingZoo 1.28 (which deprecated
    ``pursuit_v5``), ``pursuit_v5`` before."""
    for name in ("pursuit_v6", "pursuit_v5"):
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                module = __import__(f"pettingzoo.sisl.{name}", fromlist=[name])
                module.parallel_env().reset(seed=0)
            return name, module
        except Exception:  # a deprecated or broken module: try the next name
            continue
    raise ImportError("PettingZoo has no working pursuit_v6 or pursuit_v5")


def _dsse() -> Any:
    """DSSE's DroneSwarmSearch with its README's settings: 2 drones, a 40 x 40 map."""
    from DSSE import DroneSwarmSearch

    def make() -> Any:
        return DroneSwarmSearch(
            grid_size=40,
            render_mode="ansi",
            render_grid=False,
            render_gradient=False,
            vector=(1, 1),
            timestep_limit=300,
            person_amount=4,
            dispersion_inc=0.05,
            person_initial_position=(15, 15),
            drone_amount=2,
            drone_speed=10,
            probability_of_detection=0.9,
            pre_render_time=0,
        )

    return make


def peer_cases() -> tuple[list[Case], list[str]]:
    """The peers' cases, and one line per peer that could not be built (with the reason)."""
    cases: list[Case] = []
    missing: list[str] = []
    try:
        name, spread = _mpe_spread()
        cases += [
            (f"mpe2 {name}", lambda: spread.parallel_env(), False),
            (
                f"mpe2 {name}, rgb_array every step",
                lambda: spread.parallel_env(render_mode="rgb_array"),
                True,
            ),
        ]
    except ImportError as err:
        missing.append(f"mpe2 simple_spread: {err} (pip install 'mpe2==1.2.0')")
    try:
        name, pursuit = _pursuit()
        cases.append((f"pettingzoo {name}", lambda: pursuit.parallel_env(), False))
    except ImportError as err:
        missing.append(f"pettingzoo pursuit: {err}")
    try:
        cases.append(("DSSE DroneSwarmSearch (2 drones, 40 x 40)", _dsse(), False))
    except ImportError as err:
        missing.append(f"DSSE: {err} (pip install --no-deps --target DIR DSSE==1.1.9, DIR on PYTHONPATH)")
    return cases, missing


def main(steps: int = 2000, repeats: int = 5) -> None:
    cases: list[Case] = [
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
    peers, missing = peer_cases()
    for label, make, render in cases + peers:
        # Rendering and pursuit run 10-30x slower: a tenth of the steps keeps each run short.
        slow = render or "pursuit" in label
        rate = steps_per_second(make, max(1, steps // 10) if slow else steps, repeats, render=render)
        print(f"{label:<52} {rate:>9,.0f} steps/s")
    for line in missing:
        print(f"(not measured) {line}")


if __name__ == "__main__":
    main(*(int(arg) for arg in sys.argv[1:3]))
