"""Env-steps per second of the vector env against the single env and the peers, in one run.

Run: ``python benchmarks/vector.py [steps] [repeats]``. For ``NUMBA_NUM_THREADS`` = 1 and 2
(each in its own process, since numba reads it at import): ``vector_env(num_envs=B,
scenario="fig9")`` for B = 1, 8, 64, 256 with uniform random legal actions and worlds resetting
as their episodes end, and ``parallel_env`` (fig9 and the default) in the same process; an
env-step is one world advanced by one step; the same with a float32 belief
(``belief.precision="float32"``) for B = 64 and 256 and the default ``parallel_env``. Each figure
is the median of ``repeats`` runs of about ``steps`` env-steps after a warm-up run. Then the peers
of ``benchmarks/env.py`` and the resident memory of a process holding B = 256 fig9 worlds after
50 steps, with either belief. Nothing is asserted.
"""

from __future__ import annotations

import json
import os
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("SDL_AUDIODRIVER", "dummy")

SIZES = (1, 8, 64, 256)
FLOAT32_SIZES = (64, 256)


def vector_rate(num_envs: int, steps: int, repeats: int, precision: str = "float64") -> float:
    """Median env-steps/s of ``vector_env(num_envs, scenario="fig9")`` under random legal actions,
    with a belief of ``precision``."""
    import numpy as np

    import tracking_env

    venv = tracking_env.vector_env(num_envs=num_envs, scenario="fig9", belief={"precision": precision})
    obs, _ = venv.reset(seed=0)
    rng = np.random.default_rng(0)

    def run(n: int) -> float:
        nonlocal obs
        start = time.perf_counter()
        for _ in range(n):
            mask = obs["action_mask"]
            actions = np.argmax(rng.random(mask.shape) * mask, axis=-1)
            obs = venv.step(actions)[0]
        return n * num_envs / (time.perf_counter() - start)

    batch_steps = max(2, steps // num_envs)
    run(max(1, batch_steps // 5))
    return statistics.median(run(batch_steps) for _ in range(repeats))


def worker(steps: int, repeats: int) -> dict[str, float]:
    """Every figure of one thread count (this process's ``NUMBA_NUM_THREADS``)."""
    sys.path.insert(0, str(Path(__file__).parent))
    from env import steps_per_second

    import tracking_env

    rates = {f"vector fig9 B={b}": vector_rate(b, steps, repeats) for b in SIZES}
    rates["parallel_env fig9"] = steps_per_second(
        lambda: tracking_env.parallel_env(scenario="fig9"), steps, repeats
    )
    rates["parallel_env default (fig6)"] = steps_per_second(tracking_env.parallel_env, steps, repeats)
    for b in FLOAT32_SIZES:
        rates[f"vector fig9 B={b}, float32 belief"] = vector_rate(b, steps, repeats, "float32")
    rates["parallel_env default, float32 belief"] = steps_per_second(
        lambda: tracking_env.parallel_env(belief={"precision": "float32"}), steps, repeats
    )
    return rates


def memory(num_envs: int = 256, steps: int = 50, precision: str = "float64") -> float:
    """Peak resident memory (MiB) of this process after ``steps`` steps of B fig9 worlds."""
    import numpy as np

    import tracking_env

    venv = tracking_env.vector_env(num_envs=num_envs, scenario="fig9", belief={"precision": precision})
    obs, _ = venv.reset(seed=0)
    for _ in range(steps):
        obs = venv.step(np.zeros(obs["action_mask"].shape[:2], dtype=np.int64))[0]
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _child(args: list[str], threads: int) -> str:
    env = {**os.environ, "NUMBA_NUM_THREADS": str(threads)}
    return subprocess.run(
        [sys.executable, __file__, *args], env=env, check=True, capture_output=True, text=True
    ).stdout


def main(steps: int = 4000, repeats: int = 5) -> None:
    for threads in (1, 2):
        rates = json.loads(_child(["--worker", str(steps), str(repeats)], threads).splitlines()[-1])
        single = rates["parallel_env fig9"]
        print(f"NUMBA_NUM_THREADS={threads}")
        for label, rate in rates.items():
            ratio = f"  ({rate / single:.1f}x parallel_env fig9)" if label.startswith("vector") else ""
            print(f"  {label:<40} {rate:>9,.0f} env-steps/s{ratio}")
    sys.path.insert(0, str(Path(__file__).parent))
    from env import peer_cases, steps_per_second

    cases, missing = peer_cases()
    print("peers (same run)")
    for label, make, render in cases:
        slow = render or "pursuit" in label
        rate = steps_per_second(make, max(1, steps // 10) if slow else steps // 2, repeats, render=render)
        print(f"  {label:<52} {rate:>9,.0f} steps/s")
    for line in missing:
        print(f"  (not measured) {line}")
    for precision in ("float64", "float32"):
        rss = float(_child(["--memory", precision], 2).splitlines()[-1])
        print(
            f"peak RSS of a process with 256 fig9 worlds ({precision} belief) after 50 steps: {rss:,.0f} MiB"
        )


if __name__ == "__main__":
    if sys.argv[1:2] == ["--worker"]:
        print(json.dumps(worker(int(sys.argv[2]), int(sys.argv[3]))))
    elif sys.argv[1:2] == ["--memory"]:
        print(memory(precision=sys.argv[2]))
    else:
        main(*(int(arg) for arg in sys.argv[1:3]))
