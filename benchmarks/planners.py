"""Milliseconds per decision of the planners, against team size.

Run: ``python benchmarks/planners.py``. Each figure is the best of a few repeats of the mean
time of one ``act`` call from a fixed random state of the fig9 map (random starts, belief prior
at the origin, after a few steps). Nothing is asserted.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from _timing import row

import tracking_env
from baselines import AuctionPlanner, CentralizedPlanner, IndependentPlanner
from baselines.policies import Planner


def ms_per_decision(
    planner_cls: type[Planner], n_uav: int, n_ugv: int, horizon: int = 3, calls: int = 20
) -> float:
    env = tracking_env.parallel_env(scenario="fig9", n_uav=n_uav, n_ugv=n_ugv)
    observations, _ = env.reset(seed=1)
    planner = planner_cls(env, horizon=horizon)
    for _ in range(5):
        observations, *_ = env.step(planner.act(observations))
    best = float("inf")
    for _ in range(3):
        start = time.perf_counter()
        for _ in range(calls):
            planner.act(observations)
        best = min(best, (time.perf_counter() - start) / calls)
    return best * 1e3


def main() -> None:
    print(row("auction, 1 UAV + 1 UGV, horizon 3", ms_per_decision(AuctionPlanner, 1, 1), "ms"))
    for n in (1, 2, 4, 8, 16):
        n_uav, n_ugv = (n + 1) // 2, n // 2
        team = f"{n_uav} UAV + {n_ugv} UGV"
        for cls in (AuctionPlanner, IndependentPlanner):
            calls = 20 if n <= 4 else 5
            print(
                row(f"{cls.name}, {team}, horizon 3", ms_per_decision(cls, n_uav, n_ugv, calls=calls), "ms")
            )
    for n, horizon in ((1, 3), (2, 3), (1, 2), (2, 2), (3, 2)):
        n_uav, n_ugv = (n + 1) // 2, n // 2
        team = f"{n_uav} UAV + {n_ugv} UGV"
        ms = ms_per_decision(CentralizedPlanner, n_uav, n_ugv, horizon=horizon, calls=3)
        print(row(f"centralized, {team}, horizon {horizon}", ms, "ms"))


if __name__ == "__main__":
    main()
