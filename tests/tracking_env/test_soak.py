"""Soak: a million env steps over every scenario with 8 + 8 teams, watching for drift.

Random legal actions (drawn from each agent's action mask), episodes resetting as they end,
the scenarios and their sweep points taken in turn. Every step checks that each observation
lies in its space and holds no NaN, that the rewards are finite, and that the belief is a
probability distribution (non-negative, summing to 1). The resident memory after a warm-up
pass over every world is compared with the memory at the end, less an allowance for the entries
the bounded UGV move-mask caches gained meanwhile.

``TRACKING_ENV_SOAK_STEPS`` sets the number of steps (default 10^6, about 35 minutes on one
free core); ``TRACKING_ENV_SOAK_SECONDS`` stops the run early after that many seconds, and the
figures then cover the steps taken. Progress is printed every ``PROGRESS_STEPS`` steps.
"""

from __future__ import annotations

import math
import os
import resource
import time

import numpy as np
import pytest

import tracking_env
from tracking_env.config import SCENARIOS, make_config, sweep_point
from tracking_env.distributions import real_cities_readable

SOAK_STEPS = int(os.environ.get("TRACKING_ENV_SOAK_STEPS", 10**6))
SOAK_SECONDS = float(os.environ.get("TRACKING_ENV_SOAK_SECONDS", "inf"))
PROGRESS_STEPS = 50_000
#: Steps taken in each world before the baseline memory is read.
WARMUP_STEPS = 200
#: Allowed growth of the resident set between the warm-up and the end (bytes), beyond the UGV
#: move-mask caches.
MAX_RSS_GROWTH = 64 * 2**20
#: Allowance per new entry of a UGV move-mask cache (bytes): about 600 of resident memory each
#: (measured on 30000 entries stored one position at a time, as the env stores them). Those
#: caches are bounded (``max_cached_masks`` entries per world, 65536 by default, so up to about
#: 40 MB per world) but fill slowly, as the UGVs reach new positions: their growth is no leak.
MASK_ENTRY_BYTES = 700
#: Allowed distance of the belief's total mass from 1.
BELIEF_SUM_TOLERANCE = 1e-9


def _rss_bytes() -> int:
    """Current resident set size of this process (bytes), from /proc/self/status."""
    with open("/proc/self/status") as status:
        for line in status:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) * 1024
    raise RuntimeError("no VmRSS line in /proc/self/status")


def _worlds() -> list[tuple[str, tracking_env.UrbanTrackingEnv]]:
    """One 8 UAV + 8 UGV env per scenario and per sweep point of the swept scenarios."""
    worlds = []
    for name, scenario in SCENARIOS.items():
        base = make_config(name, n_uav=8, n_ugv=8)
        if base.city.layout == "osm" and not real_cities_readable():
            continue  # a real city's data (osmium and the extract) is not installed
        points = scenario.sweep_values if scenario.sweep_path else (None,)
        for value in points:
            config = base if value is None else sweep_point(base, scenario.sweep_path, value)
            label = name if value is None else f"{name}[{scenario.sweep_path}={value:.3g}]"
            worlds.append((label, tracking_env.parallel_env(config=config)))
    return worlds


def _cached_masks(worlds: list) -> int:
    """Entries of every world's UGV move-mask cache (the free-space UGV's; the road UGV has none)."""
    return sum(getattr(env.world.dynamics["ugv"], "n_cached_masks", 0) for _, env in worlds)


class _Tally:
    """Counts of what the soak checks, with the first failure of each kind."""

    def __init__(self) -> None:
        self.steps = 0
        self.episodes = 0
        self.nan = 0
        self.outside_space = 0
        self.bad_reward = 0
        self.bad_belief = 0
        self.max_belief_error = 0.0
        self.first: dict[str, str] = {}

    def note(self, kind: str, message: str) -> None:
        self.first.setdefault(kind, message)

    def check(
        self, label: str, env: tracking_env.UrbanTrackingEnv, observations: dict, rewards: dict
    ) -> None:
        for agent, obs in observations.items():
            nan = int(np.isnan(obs["map"]).sum() + np.isnan(obs["vector"]).sum())
            if nan:
                self.nan += nan
                self.note("nan", f"{label} step {self.steps} {agent}: {nan} NaN")
            if not env.observation_space(agent).contains(obs):
                self.outside_space += 1
                self.note("space", f"{label} step {self.steps} {agent}: observation outside its space")
        for agent, reward in rewards.items():
            if not (np.isfinite(reward) and 0.0 <= reward <= 1.0):
                self.bad_reward += 1
                self.note("reward", f"{label} step {self.steps} {agent}: reward {reward!r}")
        belief = env.world_state.belief
        error = abs(float(belief.sum()) - 1.0)
        self.max_belief_error = max(self.max_belief_error, error)
        if error > BELIEF_SUM_TOLERANCE or not (belief >= 0.0).all():
            self.bad_belief += 1
            self.note("belief", f"{label} step {self.steps}: sum {belief.sum()!r}, min {belief.min()!r}")


def _run(
    worlds: list,
    steps: int,
    tally: _Tally,
    rng: np.random.Generator,
    state: dict,
    deadline: float = math.inf,
    progress: bool = False,
) -> int:
    """Take ``steps`` steps (fewer if ``deadline``, a ``time.perf_counter()`` value, passes), in
    turn over ``worlds`` one episode at a time; return the steps taken."""
    done = 0
    start = time.perf_counter()
    while done < steps:
        if progress and done and done % PROGRESS_STEPS == 0:
            elapsed = time.perf_counter() - start
            print(
                f"soak: {done} steps, {elapsed:.0f} s, {done / elapsed:.0f} steps/s, RSS "
                f"{_rss_bytes() / 2**20:.1f} MiB, mask cache entries {_cached_masks(worlds)}, "
                f"NaN {tally.nan}, failures {sorted(tally.first)}",
                flush=True,
            )
            if time.perf_counter() > deadline:
                break
        label, env = worlds[state["world"]]
        if state["obs"] is None:
            state["obs"], _ = env.reset(seed=int(rng.integers(2**32)))
            tally.episodes += 1
        observations = state["obs"]
        actions = {
            agent: int(rng.choice(np.flatnonzero(obs["action_mask"]))) for agent, obs in observations.items()
        }
        observations, rewards, _, _, _ = env.step(actions)
        tally.steps += 1
        done += 1
        tally.check(label, env, observations, rewards)
        if env.agents:
            state["obs"] = observations
        else:
            state["obs"] = None
            state["world"] = (state["world"] + 1) % len(worlds)
    return done


@pytest.mark.slow
def test_soak_every_scenario_8_plus_8() -> None:
    worlds = _worlds()
    rng = np.random.default_rng(20261216)
    tally = _Tally()
    state: dict = {"world": 0, "obs": None}
    for index in range(len(worlds)):
        state["world"], state["obs"] = index, None
        _run(worlds, WARMUP_STEPS, tally, rng, state)
    state["world"], state["obs"] = 0, None
    rss_start = _rss_bytes()
    masks_start = _cached_masks(worlds)
    start = time.perf_counter()
    steps = _run(worlds, SOAK_STEPS, tally, rng, state, start + SOAK_SECONDS, progress=True)
    elapsed = time.perf_counter() - start
    rss_end = _rss_bytes()
    new_masks = _cached_masks(worlds) - masks_start
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    growth = rss_end - rss_start
    allowed = MAX_RSS_GROWTH + MASK_ENTRY_BYTES * new_masks
    print(
        f"\nsoak: {steps} steps (+{WARMUP_STEPS * len(worlds)} warm-up) over {len(worlds)} worlds, "
        f"{tally.episodes} episodes, {elapsed:.0f} s ({steps / elapsed:.0f} steps/s); "
        f"NaN {tally.nan}, outside space {tally.outside_space}, bad rewards {tally.bad_reward}, "
        f"bad beliefs {tally.bad_belief} (max |sum - 1| {tally.max_belief_error:.2e}); "
        f"RSS {rss_start / 2**20:.1f} -> {rss_end / 2**20:.1f} MiB (growth {growth / 2**20:+.1f} MiB), "
        f"peak {peak / 2**20:.1f} MiB; mask cache entries +{new_masks} (allowance "
        f"{allowed / 2**20:.1f} MiB)"
    )
    assert tally.first == {}, tally.first
    assert growth < allowed, (
        f"resident memory grew by {growth / 2**20:.1f} MiB, over {allowed / 2**20:.1f} MiB"
    )
