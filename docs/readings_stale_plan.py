"""The auction planner on the paper's timetable: each step's plan searched while the vehicles
make the previous move, so from the belief before the measurement of the step it acts in.

Section III: "When the UAV is at x_i(t, 0) ... the UAV is maneuvered towards x_i(t, Δσ). During
that period, the algorithm first takes x_i(t, Δσ) as the tree root ... the new tree is searched
to find a new path τ_i(t + Δσ). Once the UAV reaches x_i(t, Δσ), the new path has been
generated." The pruned and extended tree holds exactly the paths of a fresh tree from
x_i(t, Δσ), and its nodes' detection probabilities are those of the belief of time t predicted
on; what differs from re-planning from scratch at t + Δσ is only that the measurement taken at
t + Δσ is not used yet. This planner plans from the true poses (the dynamics are deterministic,
so x_i(t, Δσ) is known at t) and from the previous step's posterior predicted one step, and
writes results as ``baselines.evaluate`` does (docs/readings.md).

Usage: python docs/readings_stale_plan.py --scenario fig9 fig12 --episodes 100 --workers 2 --out DIR
       (fig13 and fig14 take --sweep VALUE ...)
"""

from __future__ import annotations

import argparse
import dataclasses
import multiprocessing
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from baselines.evaluate import Group, make_groups, run_episode, write_outputs
from baselines.policies import AuctionPlanner
from tracking_env.env import UrbanTrackingEnv

NAME = "auction-stale"


class StaleAuctionPlanner(AuctionPlanner):
    """Algorithm 1 searched one step early: the plan executed from step t is searched from the
    poses of step t and the belief of step t - 1 predicted one step (the prior at t = 0)."""

    name = NAME

    def reset(self, seed: int | None = None) -> None:
        super().reset(seed)
        self._previous: np.ndarray | None = None

    def plan(self, observations: Mapping[str, Any]) -> dict[str, tuple[int, ...]]:
        knowledge = self.env.team_knowledge()
        belief = knowledge.belief
        if self._previous is not None:
            belief = self.env.world.belief.predict(self._previous)
        self._previous = knowledge.belief.copy()
        knowledge = dataclasses.replace(knowledge, belief=belief)
        self.optimizations = dict.fromkeys(knowledge.agents, 0)
        self.action_values = {}
        return self._plan(knowledge, self.model.trees(knowledge), self.model.predicted_beliefs(knowledge))


_CACHE: dict[Any, tuple[UrbanTrackingEnv, StaleAuctionPlanner]] = {}


def _episode(job: tuple[Group, int]) -> tuple[Group, int, Any, float]:
    group, seed = job
    if group.config not in _CACHE:
        env = UrbanTrackingEnv(config=group.config)
        _CACHE[group.config] = (env, StaleAuctionPlanner(env))
    env, planner = _CACHE[group.config]
    start = time.perf_counter()
    record = run_episode(env, planner, seed)
    return group, seed, record, time.perf_counter() - start


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--scenario", nargs="+", default=["fig9"])
    parser.add_argument("--sweep", nargs="+", type=float, default=None)
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args(argv)
    groups = [
        dataclasses.replace(group, policy=NAME)
        for group in make_groups(args.scenario, ["auction"], {}, args.sweep)
    ]
    jobs = [(group, seed) for group in groups for seed in range(args.episodes)]
    start = time.perf_counter()
    with multiprocessing.get_context("fork").Pool(args.workers) as pool:
        results = pool.map(_episode, jobs, chunksize=1)
    write_outputs(results, args.out, gif=False)
    print(f"{len(results)} episodes in {time.perf_counter() - start:.0f} s; results in {args.out}/")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
