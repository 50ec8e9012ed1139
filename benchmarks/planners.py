"""Milliseconds per decision of the planners and of the shipped learned policy, against team size.

Run: ``python benchmarks/planners.py``. Each figure is the best of a few repeats of the mean
time of one ``act`` call from a fixed random state of the fig9 map (random starts, belief prior
at the origin, after a few steps). :func:`decision_ms_in_rollout` times every decision of a
planner driving real episodes instead (``python -m benchmarks`` prints the auction's median).
The learned policy (the shipped model, one torch thread, one forward pass for the whole team)
needs the ``training`` extra; without it its rows say so. Nothing is asserted.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import tracking_env
from baselines import AuctionPlanner, CentralizedPlanner, IndependentPlanner
from baselines.policies import Planner, Policy, make_policy
from benchmarks._timing import row
from tracking_env.env import UrbanTrackingEnv

SHIPPED = Path(__file__).resolve().parents[1] / "training" / "models" / "mppo_mixed_dagger_ppo"


def ms_per_decision(
    planner_cls: type[Planner] | Callable[[UrbanTrackingEnv], Policy],
    n_uav: int,
    n_ugv: int,
    horizon: int = 3,
    calls: int = 20,
) -> float:
    """Best-of-3 mean milliseconds of one ``act`` call of the team, for a planner class (built
    with ``horizon``) or any policy factory ``env -> Policy``."""
    env = tracking_env.parallel_env(scenario="fig9", n_uav=n_uav, n_ugv=n_ugv)
    observations, _ = env.reset(seed=1)
    is_planner = isinstance(planner_cls, type) and issubclass(planner_cls, Planner)
    planner = planner_cls(env, horizon=horizon) if is_planner else planner_cls(env)
    for _ in range(5):
        observations, *_ = env.step(planner.act(observations))
    best = float("inf")
    for _ in range(3):
        start = time.perf_counter()
        for _ in range(calls):
            planner.act(observations)
        best = min(best, (time.perf_counter() - start) / calls)
    return best * 1e3


def decision_ms_in_rollout(
    planner_cls: type[Planner] = AuctionPlanner,
    n_uav: int = 1,
    n_ugv: int = 1,
    horizon: int = 3,
    decisions: int = 300,
    episodes: int = 3,
    scenario: str = "fig9",
) -> tuple[list[float], list[float]]:
    """Wall-clock and CPU milliseconds (the calling thread's) of each of ``decisions`` ``act``
    calls of a planner driving ``episodes`` real episodes (seeds 0, 1, ...; an even share of the
    decisions each, from its start), after one untimed call."""
    env = tracking_env.parallel_env(scenario=scenario, n_uav=n_uav, n_ugv=n_ugv)
    planner = planner_cls(env, horizon=horizon)
    wall: list[float] = []
    cpu: list[float] = []
    for episode in range(episodes):
        observations, _ = env.reset(seed=episode)
        planner.reset(seed=episode)
        if episode == 0:
            planner.act(observations)
        share = decisions * (episode + 1) // episodes
        while env.agents and len(wall) < share:
            start_wall, start_cpu = time.perf_counter(), time.thread_time()
            actions = planner.act(observations)
            cpu.append((time.thread_time() - start_cpu) * 1e3)
            wall.append((time.perf_counter() - start_wall) * 1e3)
            observations, *_ = env.step(actions)
    return wall, cpu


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
    for n in (1, 2, 4, 8):
        label = f"learned ({SHIPPED.name}), {n} UAV + {n} UGV"
        try:
            ms = ms_per_decision(lambda env: make_policy(f"learned:{SHIPPED}", env), n, n)
        except (ImportError, ValueError) as err:  # the training extra missing
            print(f"{label}: skipped ({err})")
            continue
        print(row(label, ms, "ms"))
    for n, horizon in ((1, 3), (2, 3), (1, 2), (2, 2), (3, 2)):
        n_uav, n_ugv = (n + 1) // 2, n // 2
        team = f"{n_uav} UAV + {n_ugv} UGV"
        ms = ms_per_decision(CentralizedPlanner, n_uav, n_ugv, horizon=horizon, calls=3)
        print(row(f"centralized, {team}, horizon {horizon}", ms, "ms"))


if __name__ == "__main__":
    main()
