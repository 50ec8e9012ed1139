"""Env-steps per second of the vector env, the single env and the peers, measured round-robin.

A case is one environment, built once and stepped on: every ``advance(n)`` takes ``n`` more
calls of its step with uniform random legal actions (the observation's action mask where there
is one, else the action space's own ``sample``), episodes resetting as they end, and returns the
seconds, the env-steps (one world advanced one step: a batched step of B worlds counts B) and
the episodes that ended. :func:`measure` calibrates each case to about ``seconds`` per run,
then runs every case once per round for ``rounds`` rounds, so that two cases compared are
measured less than a round apart (well under a minute), under the same load; each figure is
the median of its rounds. A case that cannot be built or fails is kept with the reason, never dropped.
"""

from __future__ import annotations

import contextlib
import io
import math
import os
import sys
import time
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np

#: The VMAS scenario and its horizon (steps) for the peer of the vector env.
VMAS_SCENARIO = "transport"
VMAS_MAX_STEPS = 500
#: DSSE's release measured (its pins keep it out of the ``bench`` extra).
DSSE_VERSION = "1.1.9"
#: Where ``python -m benchmarks --install-dsse`` puts DSSE by default (searched when DSSE is not
#: importable otherwise).
DEFAULT_DSSE_DIR = Path(__file__).resolve().parents[1] / ".peers" / f"DSSE-{DSSE_VERSION}"


class Case(Protocol):
    """One environment being stepped (see the module docstring)."""

    def advance(self, n: int) -> tuple[float, int, int]:
        """``n`` more step calls: (seconds, env-steps, episodes ended)."""
        ...

    def close(self) -> None:
        """Release the environment."""
        ...


@dataclass
class Result:
    """One case's figures.

    Attributes:
        label: what was measured.
        group: "ours" or "peer".
        rates: env-steps/s of each round (wall clock).
        cpu_rates: env-steps per second of this process's CPU time (every thread's) of each
            round: on a machine shared with other work, what the process did while it ran.
        ended: episodes that ended during the timed runs.
        calls: step calls per run.
        env_steps: env-steps per run.
        error: why the case was not measured (None when it was).
    """

    label: str
    group: str
    rates: list[float] = field(default_factory=list)
    cpu_rates: list[float] = field(default_factory=list)
    ended: int = 0
    calls: int = 0
    env_steps: int = 0
    error: str | None = None


class ParallelCase:
    """A PettingZoo parallel env under uniform random (legal) actions."""

    def __init__(self, make: Callable[[], Any], seed: int = 0, render: bool = False) -> None:
        self.env = make()
        self.render = render
        self.observations, self.infos = self.env.reset(seed=seed)
        self.rng = np.random.default_rng(seed)
        self.spaces = {agent: self.env.action_space(agent) for agent in self.env.possible_agents}
        for k, space in enumerate(self.spaces.values()):
            space.seed(seed + k)
        self.done = False

    def _action(self, agent: str) -> Any:
        """A uniform legal action: from the mask of a Dict observation or of the info (where the
        default flat Box keeps it), else the action space's own ``sample``."""
        observation, info = self.observations.get(agent), self.infos.get(agent)
        for source in (observation, info):
            if isinstance(source, dict) and "action_mask" in source:
                legal = np.flatnonzero(source["action_mask"])
                return int(legal[self.rng.integers(legal.size)])
        return self.spaces[agent].sample()

    def advance(self, n: int) -> tuple[float, int, int]:
        env = self.env
        ended = 0
        start = time.perf_counter()
        for _ in range(n):
            if self.done or not env.agents:
                self.observations, self.infos = env.reset()
                ended += 1
            actions = {agent: self._action(agent) for agent in env.agents}
            self.observations, _, terminations, truncations, self.infos = env.step(actions)
            self.done = any(terminations.values()) or any(truncations.values())
            if self.render:
                env.render()
        return time.perf_counter() - start, n, ended

    def close(self) -> None:
        self.env.close()


class VectorCase:
    """``tracking_env.vector_env`` under uniform random legal actions, worlds autoresetting."""

    def __init__(self, num_envs: int, precision: str, scenario: str = "fig9", seed: int = 0) -> None:
        import tracking_env

        self.num_envs = num_envs
        self.env = tracking_env.vector_env(
            num_envs=num_envs, scenario=scenario, belief={"precision": precision}
        )
        self.observations, _ = self.env.reset(seed=seed)
        self.rng = np.random.default_rng(seed)

    def advance(self, n: int) -> tuple[float, int, int]:
        ended = 0
        start = time.perf_counter()
        for _ in range(n):
            mask = self.observations["action_mask"]
            actions = np.argmax(self.rng.random(mask.shape) * mask, axis=-1)
            self.observations, _, terminations, truncations, _ = self.env.step(actions)
            ended += int(np.count_nonzero(terminations[:, 0] | truncations[:, 0]))
        return time.perf_counter() - start, n * self.num_envs, ended

    def close(self) -> None:
        self.env.close()


class VmasCase:
    """A VMAS scenario of ``num_envs`` worlds on the CPU, stepped the VMAS way: its own
    ``make_env``, one batched ``step`` with a random action of each agent's action space
    (``get_random_action``), done worlds reset (``reset_at``, or ``reset`` when all are)."""

    def __init__(self, num_envs: int, scenario: str = VMAS_SCENARIO, seed: int = 0) -> None:
        import vmas

        self.num_envs = num_envs
        self.env = vmas.make_env(
            scenario, num_envs=num_envs, device="cpu", max_steps=VMAS_MAX_STEPS, seed=seed
        )
        self.env.reset()

    def advance(self, n: int) -> tuple[float, int, int]:
        env = self.env
        ended = 0
        start = time.perf_counter()
        for _ in range(n):
            actions = [env.get_random_action(agent) for agent in env.agents]
            _, _, dones, _ = env.step(actions)
            finished = int(dones.sum())
            if finished:
                ended += finished
                if finished == self.num_envs:
                    env.reset()
                else:
                    for index in dones.nonzero().flatten().tolist():
                        env.reset_at(index)
        return time.perf_counter() - start, n * self.num_envs, ended

    def close(self) -> None:
        """Nothing to release."""


def mpe_spread() -> tuple[str, Any]:
    """mpe2's simple_spread module: ``simple_spread_v4`` from mpe2 1.2, ``simple_spread_v3`` before."""
    import mpe2

    for name in ("simple_spread_v4", "simple_spread_v3"):
        with contextlib.suppress(ImportError):
            return name, __import__(f"mpe2.{name}", fromlist=[name])
    raise ImportError(
        f"mpe2 {getattr(mpe2, '__version__', '?')} has neither simple_spread_v4 nor simple_spread_v3"
    )


def pursuit() -> tuple[str, Any]:
    """PettingZoo's pursuit: ``pursuit_v6`` from PettingZoo 1.28 (which deprecated
    ``pursuit_v5``), ``pursuit_v5`` before."""
    for name in ("pursuit_v6", "pursuit_v5"):
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                module = __import__(f"pettingzoo.sisl.{name}", fromlist=[name])
                module.parallel_env().reset(seed=0)
            return name, module
        except Exception:  # a deprecated or broken module: try the next name
            continue
    raise ImportError("PettingZoo has no working pursuit_v6 or pursuit_v5")


def dsse() -> Callable[[], Any]:
    """DSSE's DroneSwarmSearch with its README's settings: 2 drones, a 40 x 40 map (its
    construction prints to stdout; that is swallowed), from the import path or
    :data:`DEFAULT_DSSE_DIR`."""
    try:
        from DSSE import DroneSwarmSearch
    except ImportError:
        if not DEFAULT_DSSE_DIR.is_dir():
            raise
        sys.path.append(str(DEFAULT_DSSE_DIR))
        from DSSE import DroneSwarmSearch

    def make() -> Any:
        with contextlib.redirect_stdout(io.StringIO()):
            return DroneSwarmSearch(
                grid_size=40,
                render_mode="ansi",
                render_grid=False,
                render_gradient=False,
                vector=(1, 1),
                timestep_limit=300,
                person_amount=4,
                dispersion_inc=0.05,
                person_initial_position=(15, 15),
                drone_amount=2,
                drone_speed=10,
                probability_of_detection=0.9,
                pre_render_time=0,
            )

    return make


def version(distribution: str) -> str:
    """The installed version of ``distribution``, or "?"."""
    from importlib import metadata

    try:
        return metadata.version(distribution)
    except metadata.PackageNotFoundError:
        return "?"


#: (label, group, factory of the case); the factory may raise ImportError with the reason.
CaseSpec = tuple[str, str, Callable[[], Case]]


def vector_label(num_envs: int, precision: str) -> str:
    """The label of the vector env's case at B = ``num_envs``."""
    return f"vector_env fig9 B={num_envs} {precision}"


def parallel_label(scenario: str, precision: str) -> str:
    """The label of ``parallel_env``'s case in ``scenario`` ("fig6" is the default)."""
    return f"parallel_env {'default (fig6)' if scenario == 'fig6' else scenario} {precision}"


def vmas_label(num_envs: int) -> str:
    """The label of VMAS's case at ``num_envs`` worlds."""
    return f"VMAS {VMAS_SCENARIO}, {num_envs} CPU worlds"


def our_cases(sizes: Sequence[int], precisions: Sequence[str]) -> list[CaseSpec]:
    """The vector env at every B and precision, and ``parallel_env`` (fig9 and the default)."""
    import tracking_env

    specs: list[CaseSpec] = []
    for precision in precisions:
        for b in sizes:
            specs.append((vector_label(b, precision), "ours", lambda b=b, p=precision: VectorCase(b, p)))
        for scenario in ("fig9", "fig6"):
            specs.append(
                (
                    parallel_label(scenario, precision),
                    "ours",
                    lambda s=scenario, p=precision: ParallelCase(
                        lambda: tracking_env.parallel_env(scenario=s, belief={"precision": p})
                    ),
                )
            )
    return specs


#: A PettingZoo parallel env to measure: (label, factory of the env, render a frame each step).
ParallelPeer = tuple[str, Callable[[], Any], bool]

DSSE_LABEL = "DSSE DroneSwarmSearch (2 drones, 40 x 40)"
DSSE_INSTALL = (
    f"DSSE {DSSE_VERSION} pins matplotlib and pulls pygame, so it is not in the bench extra: "
    f"`python -m benchmarks --install-dsse`, or `pip install --no-deps --target DIR "
    f"DSSE=={DSSE_VERSION}` with DIR on PYTHONPATH"
)


def parallel_peers() -> tuple[list[ParallelPeer], list[tuple[str, str]]]:
    """The PettingZoo peers (DSSE, mpe2's simple_spread plain and with an rgb_array frame every
    step, PettingZoo's pursuit), and (label, reason) of each one that cannot be built."""
    peers: list[ParallelPeer] = []
    missing: list[tuple[str, str]] = []
    try:
        peers.append((DSSE_LABEL, dsse(), False))
    except ImportError as err:
        missing.append((DSSE_LABEL, f"{err}: {DSSE_INSTALL}"))
    try:
        name, spread = mpe_spread()
        peers.append((f"mpe2 {name}", spread.parallel_env, False))
        peers.append(
            (f"mpe2 {name}, rgb_array every step", lambda: spread.parallel_env(render_mode="rgb_array"), True)
        )
    except ImportError as err:
        missing.append(("mpe2 simple_spread", f"{err}: pip install -e '.[bench]'"))
    try:
        name, module = pursuit()
        peers.append((f"PettingZoo {name}", module.parallel_env, False))
    except ImportError as err:
        missing.append(("PettingZoo pursuit", str(err)))
    return peers, missing


def _failing(reason: str) -> Callable[[], Case]:
    """A case factory that raises ImportError(``reason``)."""

    def build() -> Case:
        raise ImportError(reason)

    return build


def peer_cases(vmas_worlds: int) -> list[CaseSpec]:
    """VMAS transport at ``vmas_worlds`` CPU worlds and :func:`parallel_peers`; a peer that
    cannot be built raises ImportError with the reason and the install command."""

    def vmas_case() -> Case:
        try:
            import vmas  # noqa: F401
        except ImportError as err:
            raise ImportError(f"{err}: pip install -e '.[bench]' (torch==2.13.0 first)") from err
        return VmasCase(vmas_worlds)

    specs: list[CaseSpec] = [(vmas_label(vmas_worlds), "peer", vmas_case)]
    peers, missing = parallel_peers()
    for label, make, render in peers:
        specs.append((label, "peer", lambda make=make, render=render: ParallelCase(make, render=render)))
    specs += [(label, "peer", _failing(reason)) for label, reason in missing]
    return specs


def peer_versions() -> dict[str, str]:
    """The installed versions of the peers' packages."""
    return {name: version(name) for name in ("DSSE", "vmas", "torch", "mpe2", "pettingzoo")}


def _calibrate(case: Case, seconds: float) -> int:
    """Step calls per run for ``case`` to take about ``seconds`` (after a first call, which
    pays any lazy set-up)."""
    case.advance(1)
    n = 1
    while True:
        elapsed, _, _ = case.advance(n)
        if elapsed >= seconds / 4 or n >= 1 << 20:
            break
        n *= 4
    return max(2, math.ceil(n * seconds / max(elapsed, 1e-9)))


def measure(
    specs: Sequence[CaseSpec], seconds: float, rounds: int, log: Callable[[str], None] = lambda _: None
) -> list[Result]:
    """Build every case, calibrate it to ``seconds`` per run and measure ``rounds`` rounds."""
    cases: dict[str, Case] = {}
    calls: dict[str, int] = {}
    results = {label: Result(label, group) for label, group, _ in specs}
    for label, _, factory in specs:
        try:
            case = factory()
            calls[label] = _calibrate(case, seconds)
            cases[label] = case
            results[label].calls = calls[label]
        except Exception as err:  # a peer that cannot be built is reported with the reason
            results[label].error = f"{type(err).__name__}: {err}"
        log(f"  built {label}" + (f" ({results[label].error})" if results[label].error else ""))
    for round_index in range(rounds):
        for label in list(cases):
            try:
                cpu = time.process_time()
                elapsed, env_steps, ended = cases[label].advance(calls[label])
                cpu = time.process_time() - cpu
            except Exception as err:  # keep the reason, stop measuring this case
                results[label].error = f"failed in round {round_index + 1}: {type(err).__name__}: {err}"
                cases.pop(label).close()
                continue
            result = results[label]
            result.rates.append(env_steps / elapsed)
            result.cpu_rates.append(env_steps / max(cpu, 1e-9))
            result.ended += ended
            result.env_steps = env_steps
        log(f"  round {round_index + 1}/{rounds} done, load {os.getloadavg()[0]:.1f}")
    for case in cases.values():
        case.close()
    return list(results.values())
