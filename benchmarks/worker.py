"""One section of ``python -m benchmarks`` in a process of its own.

``python -m benchmarks.worker SECTION PARAMETERS OUT``: SECTION is "rates", "kernels" or
"memory", PARAMETERS a JSON object of that section's keyword arguments, OUT the JSON file the
figures are written to. Numba reads ``NUMBA_NUM_THREADS`` once, at import, so each thread count
is a process of its own; torch (VMAS) is given the same number of threads. Progress goes to
stderr; stdout is left to whatever the peers print.
"""

from __future__ import annotations

import dataclasses
import json
import os
import sys
from pathlib import Path
from typing import Any

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("SDL_AUDIODRIVER", "dummy")


#: The auction's decision-time case: (policy, scenario, UAVs, UGVs, horizon).
AUCTION_CASE = ("auction", "fig9", 1, 1, 3)


def _log(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


def threads() -> int:
    """The thread count of this process's kernels (numba's)."""
    from tracking_env.parallel import n_threads

    return n_threads()


def rates(
    sizes: list[int],
    precisions: list[str],
    seconds: float,
    rounds: int,
    vmas_worlds: int,
    peers: bool,
    decisions: int,
    episodes: int,
) -> dict[str, Any]:
    """Env-steps/s of every case (ours and the peers), then the auction's decision times: about
    ``decisions`` of them over ``episodes`` real episodes (seeds 0, 1, ...)."""
    from benchmarks.planners import rollout_seconds
    from benchmarks.rates import measure, our_cases, peer_cases, peer_versions

    count = threads()
    if peers:
        try:
            import torch  # VMAS's

            torch.set_num_threads(count)
        except ImportError:  # VMAS then reports itself missing
            pass
    specs = our_cases(sizes, precisions) + (peer_cases(vmas_worlds) if peers else [])
    results = measure(specs, seconds, rounds, _log)
    planner: dict[str, Any] = {}
    if decisions > 0:
        try:
            seconds = rollout_seconds(AUCTION_CASE, tuple(range(episodes)), -(-decisions // episodes))
            planner = {f"{clock}_ms": [1e3 * t for t in seconds[clock]] for clock in ("wall", "cpu")}
        except Exception as err:  # reported with the reason
            planner = {"error": f"{type(err).__name__}: {err}"}
    return {
        "threads": count,
        "results": [dataclasses.asdict(result) for result in results],
        "versions": peer_versions(),
        "planner": planner,
    }


def kernels(
    sizes: list[int], precisions: list[str], repeats: dict[str, int], warm_steps: int, moved: int
) -> dict[str, Any]:
    """The machine's bandwidth (``moved`` bytes per figure), then the step's breakdown at every B
    and precision."""
    from benchmarks import kernels as breakdown
    from benchmarks import machine

    _log("  measuring the machine's bandwidth")
    facts = machine.measure(moved=moved)
    out: dict[str, Any] = {"threads": threads(), "machine": dataclasses.asdict(facts), "breakdown": {}}
    for precision in precisions:
        for size in sizes:
            _log(f"  breakdown B={size} {precision}")
            rows = breakdown.breakdown(facts, size, precision, repeats[str(size)], warm_steps)
            out["breakdown"][f"{size} {precision}"] = [dataclasses.asdict(row) for row in rows]
    return out


def memory(num_envs: int, steps: int, precision: str) -> dict[str, Any]:
    """Peak resident memory before and after ``steps`` steps of ``num_envs`` fig9 worlds."""
    from benchmarks.vector import memory as measure_memory

    before, after = measure_memory(num_envs, steps, precision)
    return {
        "num_envs": num_envs,
        "steps": steps,
        "precision": precision,
        "before_mib": before,
        "peak_mib": after,
    }


SECTIONS = {"rates": rates, "kernels": kernels, "memory": memory}


def main(argv: list[str]) -> None:
    section, parameters, out = argv
    figures = SECTIONS[section](**json.loads(parameters))
    Path(out).write_text(json.dumps(figures))


if __name__ == "__main__":
    main(sys.argv[1:])
