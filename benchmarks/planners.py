"""Milliseconds per decision of the planners and of the shipped learned policy, against team size.

Run: ``python benchmarks/planners.py`` for two tables. The first: each figure is the best of a
few repeats of the mean time of one ``act`` call from a fixed random state of the fig9 map
(random starts, belief prior at the origin, after a few steps). The learned policy (the shipped
model, one torch thread, one forward pass for the whole team) needs the ``training`` extra;
without it its rows say so. The second: the median time of one ``act`` call over every decision
of real episodes (:data:`ROLLOUT_CASES`: the planner acts, the env steps with its actions, only
``act`` is timed), each case in its own process with ``NUMBA_NUM_THREADS=1``.

``python benchmarks/planners.py --against REF [--repeats R]`` prints only the second table, for
this working tree ("new") and the git commit REF ("old", exported to a temporary folder and
imported from there), the two alternating case by case R times (default 3, each time on the next
episode seeds) so that both see the same load; each figure is the median over all of its
decisions, and old / new their ratio.

Each rollout call is timed twice: the CPU time of the calling thread (what a quiet machine
shows; on a shared one a short call more often runs within one time slice than a long one, so
wall-clock medians there favour the faster side) and the wall clock. Nothing is asserted.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from _timing import row

import baselines
import tracking_env
from baselines import AuctionPlanner, CentralizedPlanner, IndependentPlanner
from baselines.policies import Planner, Policy, make_policy
from tracking_env.env import UrbanTrackingEnv

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "training" / "models" / "mppo_mixed_dagger_ppo"

#: (policy, scenario, n_uav, n_ugv, horizon) of the rollout medians.
ROLLOUT_CASES: tuple[tuple[str, str, int, int, int], ...] = (
    ("auction", "fig9", 1, 1, 3),
    ("auction", "fig12", 1, 1, 3),
    ("auction", "fig9", 1, 1, 4),
    ("auction", "fig12", 1, 1, 4),
    ("auction", "fig9", 2, 2, 3),
    ("auction", "fig9", 4, 4, 3),
    ("independent", "fig9", 2, 2, 3),
    ("centralized", "fig9", 1, 1, 2),
)
#: Episode seeds and decisions per episode of each rollout case (a 4 + 4 team gets fewer).
ROLLOUT_SEEDS, ROLLOUT_STEPS = (1, 2, 3), 100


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


def case_label(case: tuple[str, str, int, int, int]) -> str:
    policy, scenario, n_uav, n_ugv, horizon = case
    return f"{policy}, {scenario}, {n_uav} UAV + {n_ugv} UGV, horizon {horizon}"


def rollout_seconds(
    case: tuple[str, str, int, int, int], seeds: tuple[int, ...], steps: int
) -> dict[str, list[float]]:
    """Seconds of every ``act`` call of the case's planner over episodes of ``steps`` decisions
    (fewer if an episode ends), one per seed, the env stepping with the planner's actions:
    ``{"cpu": the calling thread's CPU time, "wall": wall-clock time}`` per call."""
    policy, scenario, n_uav, n_ugv, horizon = case
    env = tracking_env.parallel_env(scenario=scenario, n_uav=n_uav, n_ugv=n_ugv)
    planner = make_policy(policy, env, horizon=horizon)
    seconds: dict[str, list[float]] = {"cpu": [], "wall": []}
    for seed in seeds:
        observations, _ = env.reset(seed=seed)
        planner.reset(seed)
        for _ in range(steps):
            cpu, wall = time.thread_time(), time.perf_counter()
            actions = planner.act(observations)
            seconds["wall"].append(time.perf_counter() - wall)
            seconds["cpu"].append(time.thread_time() - cpu)
            observations, *_ = env.step(actions)
            if not observations:
                break
    return seconds


def _rollout_child(
    case: int, seeds: tuple[int, ...], steps: int, source: Path | None = None
) -> dict[str, list[float]]:
    """:func:`rollout_seconds` of ``ROLLOUT_CASES[case]`` in a new process with one numba thread,
    importing the packages from ``source`` (default: as installed)."""
    env = {**os.environ, "NUMBA_NUM_THREADS": "1"}
    if source is not None:
        env["PYTHONPATH"] = os.pathsep.join([str(source), *filter(None, [env.get("PYTHONPATH")])])
    args = [sys.executable, __file__, "--rollout-worker", str(case), ",".join(map(str, seeds)), str(steps)]
    out = json.loads(subprocess.run(args, env=env, check=True, capture_output=True, text=True).stdout)
    expected = (source or Path(baselines.__file__).resolve().parents[1]).resolve()
    if Path(out["source"]).resolve() != expected:
        raise RuntimeError(f"the worker imported baselines from {out['source']}, not from {expected}")
    return out["seconds"]


def _steps(case: tuple[str, str, int, int, int]) -> int:
    return ROLLOUT_STEPS // 3 if case[2] + case[3] > 4 else ROLLOUT_STEPS


def print_rollouts() -> None:
    """The rollout medians of this working tree."""
    print(
        f"median ms per decision over real episodes (seeds {ROLLOUT_SEEDS}), NUMBA_NUM_THREADS=1: CPU / wall"
    )
    for index, case in enumerate(ROLLOUT_CASES):
        seconds = _rollout_child(index, ROLLOUT_SEEDS, _steps(case))
        cpu, wall = (1e3 * statistics.median(seconds[clock]) for clock in ("cpu", "wall"))
        print(f"{case_label(case)} ({len(seconds['cpu'])} decisions): {cpu:.2f} / {wall:.2f} ms", flush=True)


def export(ref: str, folder: Path) -> Path:
    """The tree of git commit ``ref`` of this repository, written into ``folder``."""
    archive = subprocess.run(["git", "-C", str(ROOT), "archive", ref], check=True, capture_output=True).stdout
    subprocess.run(["tar", "-x", "-C", str(folder)], input=archive, check=True)
    return folder


def compare(ref: str, repeats: int) -> None:
    """Old (git ``ref``) against new (this tree), case by case, alternating."""
    with tempfile.TemporaryDirectory(prefix="planners_bench_") as tmp:
        old = export(ref, Path(tmp))
        print(f"old: {ref} ({old}), new: {ROOT}; load average {os.getloadavg()[0]:.1f}")
        # Compile (or load) both sides' kernels before anything is timed.
        for source in (old, None):
            _rollout_child(0, ROLLOUT_SEEDS[:1], 3, source)
        print("median ms per decision, NUMBA_NUM_THREADS=1: CPU time of the calling thread (wall clock)")
        print(f"{'':<52} {'old':>15} {'new':>15} {'old/new':>13}")
        for index, case in enumerate(ROLLOUT_CASES):
            times: dict[str, dict[str, list[float]]] = {
                side: {"cpu": [], "wall": []} for side in ("old", "new")
            }
            for repeat in range(repeats):
                seeds = tuple(seed + repeat * len(ROLLOUT_SEEDS) for seed in ROLLOUT_SEEDS)
                order = (("old", old), ("new", None)) if repeat % 2 == 0 else (("new", None), ("old", old))
                for side, source in order:
                    for clock, seconds in _rollout_child(index, seeds, _steps(case), source).items():
                        times[side][clock] += seconds
            ms = {
                (side, clock): 1e3 * statistics.median(seconds)
                for side, clocks in times.items()
                for clock, seconds in clocks.items()
            }
            cells = [f"{ms[side, 'cpu']:>6.2f} ({ms[side, 'wall']:>6.2f})" for side in ("old", "new")]
            ratio = f"{ms['old', 'cpu'] / ms['new', 'cpu']:>4.1f}x ({ms['old', 'wall'] / ms['new', 'wall']:>4.1f}x)"
            print(
                f"{case_label(case):<52} {cells[0]:>15} {cells[1]:>15} {ratio:>13}  "
                f"({len(times['new']['cpu'])} decisions each)",
                flush=True,
            )
        print(f"load average at the end {os.getloadavg()[0]:.1f}")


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
    print_rollouts()


if __name__ == "__main__":
    if sys.argv[1:2] == ["--rollout-worker"]:
        case, seeds, steps = sys.argv[2:5]
        seconds = rollout_seconds(ROLLOUT_CASES[int(case)], tuple(map(int, seeds.split(","))), int(steps))
        print(json.dumps({"seconds": seconds, "source": str(Path(baselines.__file__).resolve().parents[1])}))
    else:
        parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
        parser.add_argument(
            "--against", metavar="REF", help="compare the rollout medians with git commit REF"
        )
        parser.add_argument("--repeats", type=int, default=3, help="alternations of old and new per case")
        options = parser.parse_args()
        if options.against:
            compare(options.against, options.repeats)
        else:
            main()
