"""Soak: a million env steps over every scenario with 8 + 8 teams, and 100,000 steps of 64
batched worlds, watching for drift.

Random legal actions (drawn from each agent's action mask), episodes resetting as they end,
the scenarios and their sweep points taken in turn. Every step checks that each observation
lies in its space and holds no NaN, that the rewards are finite, and that the belief is a
probability distribution (non-negative, summing to 1). The resident memory after a warm-up
pass over every world is compared with the memory at the end, less an allowance for the entries
the bounded UGV move-mask caches gained meanwhile.

``TRACKING_ENV_SOAK_STEPS`` sets the number of steps (default 10^6, about 35 minutes on one
free core); ``TRACKING_ENV_SOAK_SECONDS`` stops the run early after that many seconds, and the
figures then cover the steps taken. Progress is printed every ``PROGRESS_STEPS`` steps.

The vector soak steps ``tracking_env.vector_env(num_envs=64)`` (the default scenario) with random
legal actions, the ended worlds resetting themselves at the next step (Gymnasium's autoreset),
and checks at every step that no observation holds a NaN, that every one lies in its space (the
bounds and dtypes of each key, and Gymnasium's own ``contains`` every ``FULL_CHECK_STEPS``
steps), that rewards are finite in [0, 1] and that every world's belief is a probability
distribution; and that the resident memory after a warm-up stays within ``MAX_RSS_GROWTH``.
``TRACKING_ENV_VECTOR_SOAK_STEPS`` sets its steps (default 10^5; ``TRACKING_ENV_SOAK_SECONDS``
applies too). The same soak runs 64 worlds under each limited communication model of
``COMMS_SOAK_SETTINGS`` (a belief per vehicle, every one checked), the three envs stepped in
turn, ``TRACKING_ENV_VECTOR_SOAK_STEPS`` steps in all. A short run of both is in the default
suite::

    TRACKING_ENV_VECTOR_SOAK_STEPS=100000 python -m pytest -m slow -s \
        tests/tracking_env/test_soak.py -k vector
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
VECTOR_SOAK_STEPS = int(os.environ.get("TRACKING_ENV_VECTOR_SOAK_STEPS", 10**5))
#: Worlds of the vector soak.
VECTOR_WORLDS = 64
#: Vector steps between two checks of every observation with Gymnasium's ``Box.contains``.
FULL_CHECK_STEPS = 1000
#: Vector steps before the vector soak's baseline memory is read (two episodes of the default
#: scenario, 150 steps each, so that the autoreset's buffers exist).
VECTOR_WARMUP_STEPS = 400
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
#: The communication settings of the vector soak: distance-limited links that relay, links that
#: buildings block with a quarter of the messages lost, and direct links only with half lost.
COMMS_SOAK_SETTINGS = {
    "range": {"model": "range", "range_m": 150.0},
    "los-loss": {"model": "los", "range_m": 100.0, "loss": 0.25},
    "los-direct": {"model": "los", "range_m": 200.0, "loss": 0.5, "relay": False},
}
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


def _legal_actions(rng: np.random.Generator, masks: np.ndarray) -> np.ndarray:
    """(B, N) actions drawn uniformly among each agent's legal ones (the largest of independent
    uniform draws over the legal actions is a uniform choice among them)."""
    return np.argmax(rng.random(masks.shape) * masks, axis=-1)


class _VectorTally(_Tally):
    """What the vector soak counts (as :class:`_Tally`), and the full checks of the spaces."""

    def __init__(self, venv: tracking_env.VectorTrackingEnv) -> None:
        super().__init__()
        self.venv = venv
        self.full_checks = 0

    def check_batch(self, observations: dict, rewards: np.ndarray, ended: np.ndarray) -> None:
        space = self.venv.observation_space
        for key, values in observations.items():
            box = space[key]
            low, high = box.low[0, 0], box.high[0, 0]  # every world and agent share the bounds
            if values.dtype.kind == "f":
                nan = int(np.isnan(values).sum())
                if nan:
                    self.nan += nan
                    self.note("nan", f"step {self.steps} {key}: {nan} NaN")
            inside = values.dtype == box.dtype and values.shape == box.shape
            inside = inside and bool((values >= low).all() and (values <= high).all())
            if not inside:
                self.outside_space += 1
                self.note("space", f"step {self.steps} {key}: outside {box}")
        if self.steps % FULL_CHECK_STEPS == 0:
            self.full_checks += 1
            if not space.contains(observations):
                self.outside_space += 1
                self.note("contains", f"step {self.steps}: observation_space.contains is False")
        if not (np.isfinite(rewards).all() and (rewards >= 0.0).all() and (rewards <= 1.0).all()):
            self.bad_reward += 1
            self.note("reward", f"step {self.steps}: rewards {rewards.min()!r} .. {rewards.max()!r}")
        belief = self.venv.batch.belief  # (B, H, rows, cols), or (B, N, H, rows, cols) per vehicle
        error = float(np.abs(belief.sum(axis=(-3, -2, -1), dtype=np.float64) - 1.0).max())
        self.max_belief_error = max(self.max_belief_error, error)
        if error > BELIEF_SUM_TOLERANCE or not (belief >= 0.0).all():
            self.bad_belief += 1
            self.note("belief", f"step {self.steps}: |sum - 1| up to {error!r}, min {belief.min()!r}")
        self.episodes += int(ended.sum())
        self.steps += 1


def _soak_vector(
    steps: int, warmup: int, seconds: float = math.inf, settings: dict[str, dict | None] | None = None
) -> tuple[dict[str, _VectorTally], dict[str, float]]:
    """Run the vector soak (see the module): one ``vector_env(num_envs=64)`` per entry of
    ``settings`` (a name and the ``comms`` section it runs under, None for the default's full
    links; by default just that), stepped in turn: ``warmup`` steps each, then ``steps`` steps in
    all (fewer if ``seconds`` pass). Returns each setting's tally and the figures (steps,
    seconds, RSS in bytes)."""
    settings = {"full": None} if settings is None else settings
    rng = np.random.default_rng(20261221)
    tallies, observations = {}, {}
    for name, comms in settings.items():
        venv = tracking_env.vector_env(num_envs=VECTOR_WORLDS, **({} if comms is None else {"comms": comms}))
        tallies[name] = _VectorTally(venv)
        observations[name], _ = venv.reset(seed=int(rng.integers(2**32)))

    def step(name: str) -> None:
        tally = tallies[name]
        observations[name], rewards, terminations, truncations, _ = tally.venv.step(
            _legal_actions(rng, observations[name]["action_mask"])
        )
        tally.check_batch(observations[name], rewards, (terminations | truncations).any(axis=1))

    for name in settings:
        for _ in range(warmup):
            step(name)
    rss_start = _rss_bytes()
    start = time.perf_counter()
    taken = 0
    names = list(settings)
    while taken < steps and time.perf_counter() - start < seconds:
        step(names[taken % len(names)])
        taken += 1
        if taken % PROGRESS_STEPS == 0:
            elapsed = time.perf_counter() - start
            failures = sorted({kind for tally in tallies.values() for kind in tally.first})
            print(
                f"vector soak: {taken} steps, {elapsed:.0f} s, {taken / elapsed:.1f} steps/s, RSS "
                f"{_rss_bytes() / 2**20:.1f} MiB, failures {failures}",
                flush=True,
            )
    elapsed = time.perf_counter() - start
    figures = {
        "steps": taken,
        "seconds": elapsed,
        "rss_start": rss_start,
        "rss_end": _rss_bytes(),
        "peak": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024,
    }
    return tallies, figures


def _report_vector(tallies: dict[str, _VectorTally], figures: dict[str, float], warmup: int) -> str:
    growth = figures["rss_end"] - figures["rss_start"]
    lines = [
        f"vector soak: {figures['steps']:.0f} steps (+{warmup} warm-up each) of {VECTOR_WORLDS} worlds "
        f"under {len(tallies)} setting(s) ({(figures['steps'] + warmup * len(tallies)) * VECTOR_WORLDS:,.0f} "
        f"world steps), {figures['seconds']:.0f} s ({figures['steps'] / max(figures['seconds'], 1e-9):.1f} "
        f"steps/s); RSS {figures['rss_start'] / 2**20:.1f} -> {figures['rss_end'] / 2**20:.1f} MiB (growth "
        f"{growth / 2**20:+.1f} MiB), peak {figures['peak'] / 2**20:.1f} MiB"
    ]
    for name, tally in tallies.items():
        lines.append(
            f"  {name}: {tally.steps} steps (warm-up included), {tally.episodes} episodes ended; NaN {tally.nan}, outside space "
            f"{tally.outside_space} ({tally.full_checks} full checks), bad rewards {tally.bad_reward}, bad "
            f"beliefs {tally.bad_belief} (max |sum - 1| {tally.max_belief_error:.2e})"
        )
    return "\n".join(lines)


def _assert_soaked(tallies: dict[str, _VectorTally], figures: dict[str, float]) -> None:
    """Every setting was stepped after its warm-up, and no check failed."""
    assert figures["steps"] >= len(tallies), figures
    assert all(tally.steps > VECTOR_WARMUP_STEPS for tally in tallies.values())
    assert {name: tally.first for name, tally in tallies.items() if tally.first} == {}


def test_a_short_vector_soak_stays_clean() -> None:
    """An episode of 64 worlds (150 steps of the default scenario) and the start of the next
    (the autoreset)."""
    tallies, figures = _soak_vector(steps=10, warmup=150)
    print("\n" + _report_vector(tallies, figures, 150))
    (tally,) = tallies.values()
    assert tally.first == {}, tally.first
    assert tally.episodes == VECTOR_WORLDS and tally.full_checks == 1


@pytest.mark.slow
def test_soak_vector_env_64_worlds() -> None:
    tallies, figures = _soak_vector(VECTOR_SOAK_STEPS, VECTOR_WARMUP_STEPS, SOAK_SECONDS)
    print("\n" + _report_vector(tallies, figures, VECTOR_WARMUP_STEPS))
    _assert_soaked(tallies, figures)
    growth = figures["rss_end"] - figures["rss_start"]
    assert growth < MAX_RSS_GROWTH, f"resident memory grew by {growth / 2**20:.1f} MiB"


def test_a_short_vector_soak_with_limited_links_stays_clean() -> None:
    """An episode of 64 worlds under each limited communication model, and the autoreset."""
    tallies, figures = _soak_vector(steps=30, warmup=150, settings=COMMS_SOAK_SETTINGS)
    print("\n" + _report_vector(tallies, figures, 150))
    for tally in tallies.values():
        assert tally.venv.batch.belief.ndim == 5  # a belief per vehicle, each one checked
        assert tally.first == {}, tally.first
        assert tally.episodes == VECTOR_WORLDS and tally.full_checks == 1 and tally.steps == 160


@pytest.mark.slow
def test_soak_vector_env_64_worlds_with_limited_links() -> None:
    """The vector soak under the three limited communication models, stepped in turn."""
    tallies, figures = _soak_vector(
        VECTOR_SOAK_STEPS, VECTOR_WARMUP_STEPS, SOAK_SECONDS, settings=COMMS_SOAK_SETTINGS
    )
    print("\n" + _report_vector(tallies, figures, VECTOR_WARMUP_STEPS))
    _assert_soaked(tallies, figures)
    growth = figures["rss_end"] - figures["rss_start"]
    assert growth < MAX_RSS_GROWTH, f"resident memory grew by {growth / 2**20:.1f} MiB"
