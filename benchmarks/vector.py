"""The vector env on its own: env-steps per second at one batch size, and the resident memory of a
process holding B worlds.

Run: ``python benchmarks/vector.py [B] [precision]`` prints both for ``vector_env(num_envs=B,
scenario="fig9")`` (B = 64 and float64 by default). The whole comparison, every B and both
precisions against the single env and the peers, is ``python -m benchmarks``. Nothing is asserted.
"""

from __future__ import annotations

import os
import resource
import statistics
import sys
from pathlib import Path

import numpy as np

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("SDL_AUDIODRIVER", "dummy")

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from benchmarks.rates import VectorCase


def vector_rate(num_envs: int, steps: int, repeats: int, precision: str = "float64") -> float:
    """Median env-steps/s of ``vector_env(num_envs, scenario="fig9")`` under random legal actions,
    with a belief of ``precision``, over ``repeats`` runs of about ``steps`` env-steps after a
    warm-up run."""
    case = VectorCase(num_envs, precision)
    batch_steps = max(2, steps // num_envs)
    case.advance(max(1, batch_steps // 5))
    runs = (case.advance(batch_steps) for _ in range(repeats))
    return statistics.median(env_steps / seconds for seconds, env_steps, _ in runs)


def peak_rss_mib() -> float:
    """Peak resident memory of this process so far (MiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def memory(num_envs: int = 1024, steps: int = 50, precision: str = "float64") -> tuple[float, float]:
    """(peak resident memory of this process before building the env, and after ``steps``
    random legal steps of ``num_envs`` fig9 worlds), MiB."""
    import tracking_env

    before = peak_rss_mib()  # the imports' share
    env = tracking_env.vector_env(num_envs=num_envs, scenario="fig9", belief={"precision": precision})
    observations, _ = env.reset(seed=0)
    rng = np.random.default_rng(0)
    for _ in range(steps):
        mask = observations["action_mask"]
        observations = env.step(np.argmax(rng.random(mask.shape) * mask, axis=-1))[0]
    return before, peak_rss_mib()


def main(num_envs: int = 64, precision: str = "float64") -> None:
    before, after = memory(num_envs, 50, precision)
    print(f"peak RSS after 50 steps: {after:,.0f} MiB ({before:,.0f} MiB before the env was built)")
    rate = vector_rate(num_envs, 20 * num_envs, 5, precision)
    print(f"vector_env fig9 B={num_envs} {precision}: {rate:,.0f} env-steps/s")


if __name__ == "__main__":
    arguments = sys.argv[1:]
    main(int(arguments[0]) if arguments else 64, arguments[1] if len(arguments) > 1 else "float64")
