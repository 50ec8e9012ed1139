"""The cost of limited communication: env steps per second under each ``comms.model``, in one run.

Run: ``python benchmarks/comms.py [steps] [repeats]``. For 2 UAV + 2 UGV and 4 + 4 on fig12
(street target, random starts): the parallel env under ``comms.model`` "full" (one shared belief),
"range" and "los" (``range_m`` 150, ``loss`` 0.2: a belief per vehicle, the links of every
step), with uniform random legal actions (the masks from the infos) and episodes resetting as
they end; then the same with the auction planner choosing the actions (a decision and a step). The models are measured in
turn, ``repeats`` times each, alternating, so that a change in the machine's load falls on all of
them; each figure is the median. Nothing is asserted.
"""

from __future__ import annotations

import os
import statistics
import sys
import time
from collections.abc import Callable
from typing import Any

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("SDL_AUDIODRIVER", "dummy")

import numpy as np

import tracking_env
from baselines.policies import AuctionPlanner

MODELS: dict[str, dict[str, Any]] = {
    "full": {"model": "full"},
    "range": {"model": "range", "range_m": 150.0, "loss": 0.2},
    "los": {"model": "los", "range_m": 150.0, "loss": 0.2},
}
TEAMS = (2, 4)


def _runner(team: int, comms: dict[str, Any], planned: bool) -> Callable[[int], float]:
    """A function that takes ``n`` steps of a fig12 ``team`` + ``team`` env and returns steps/s."""
    env = tracking_env.parallel_env(scenario="fig12", n_uav=team, n_ugv=team, comms=comms)
    planner = AuctionPlanner(env) if planned else None
    rng = np.random.default_rng(0)
    observations, infos = env.reset(seed=0)

    def run(n: int) -> float:
        nonlocal observations, infos
        start = time.perf_counter()
        for _ in range(n):
            if not env.agents:
                observations, infos = env.reset()
            if planner is None:
                actions = {a: int(rng.choice(np.flatnonzero(infos[a]["action_mask"]))) for a in observations}
            else:
                actions = planner.act(observations)
            observations, _, _, _, infos = env.step(actions)
        return n / (time.perf_counter() - start)

    run(20)  # compiles the kernels and builds the tables
    return run


def main(steps: int = 300, repeats: int = 5) -> None:
    print(
        f"fig12, steps/s (median of {repeats} alternating runs of {steps} steps; NUMBA_NUM_THREADS "
        f"{os.environ.get('NUMBA_NUM_THREADS', 'default')})"
    )
    print(f"{'team':<6} {'actions':<9} " + " ".join(f"{name:>9}" for name in MODELS) + "   los / full")
    for team in TEAMS:
        for planned in (False, True):
            runners = {name: _runner(team, comms, planned) for name, comms in MODELS.items()}
            n = steps if not planned else max(1, steps // 5)
            rates: dict[str, list[float]] = {name: [] for name in MODELS}
            for _ in range(repeats):
                for name, run in runners.items():
                    rates[name].append(run(n))
            medians = {name: statistics.median(values) for name, values in rates.items()}
            label = "auction" if planned else "random"
            cells = " ".join(f"{medians[name]:>9.1f}" for name in MODELS)
            print(
                f"{team}+{team:<4} {label:<9} {cells}   {medians['los'] / medians['full']:>9.2f}", flush=True
            )


if __name__ == "__main__":
    main(*(int(a) for a in sys.argv[1:3]))
