"""Where a batched step's time goes, kernel by kernel, next to each kernel's memory floor.

The inputs come from a running ``vector_env(num_envs=B, scenario="fig9")``: after a few steps
of uniform random legal actions its batch (``VectorTrackingEnv.batch``) is stepped once more by
:meth:`World.step_batch <tracking_env.world.World.step_batch>`, and that step's batch and events
(beliefs, P_D maps, vehicles, targets, legal actions) are what each kernel is timed on; the
core's and the env's whole steps step on from there, as a rollout does. Every
timed call starts with the step's state where the floor below says it lives: the caches
smaller than that level are flushed (a buffer of twice their size is read and written), as the
step's other data would evict them. The kernels are timed round-robin, one call each per
round; each figure is the median of the rounds, divided by B: microseconds per world-step, of
CPU time (the calling thread's, so that other processes' time slices on a shared machine do not
count) and of wall-clock time.

A :class:`Probe` is one kernel, or a whole step: how to call it on the snapshot and which
bytes it must touch per world. The rows "the rest" are :class:`Derived`: a whole step less
its probed parts, computed within each round, so the rows add up to the env's step. To follow
a rewrite of the step, edit :func:`probes` and :func:`derived`; nothing else depends on the
kernels' names.

The floor of a kernel is (bytes it must touch) / (bandwidth of the level they live in), with the
figures of :mod:`benchmarks.machine`. Two kinds of data:

- the state a step carries to the next one (the belief read and the posterior written, the
  observation maps returned to the caller) lives in the smallest level that holds it for all
  B worlds: the sum of those bytes over B worlds decides;
- what a step makes and uses up (likelihood, marginal, P_D windows and maps) need only live in
  the smallest level that holds one world's share, the batch being run in sub-batches sized to
  the cache; it is counted in the belief's precision.

Only what the outputs need is counted: the belief once in and the posterior once out (not the
sub-steps' passes, which can stay in L1), all 8 map planes per agent (a new array every step),
the marginal instead of the belief for the maps.
"""

from __future__ import annotations

import copy
import gc
import resource
import statistics
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from benchmarks.machine import Machine


@dataclass(frozen=True)
class Traffic:
    """Bytes one world-step of a kernel must touch: ``state_*`` of the data a step carries to the
    next, ``step_*`` of the data made and used within the step."""

    state_read: float = 0.0
    state_written: float = 0.0
    step_read: float = 0.0
    step_written: float = 0.0

    @property
    def state(self) -> float:
        return self.state_read + self.state_written

    @property
    def step(self) -> float:
        return self.step_read + self.step_written

    def __add__(self, other: Traffic) -> Traffic:
        return Traffic(
            self.state_read + other.state_read,
            self.state_written + other.state_written,
            self.step_read + other.step_read,
            self.step_written + other.step_written,
        )


@dataclass
class Snapshot:
    """A running vector env and one step of its core, the inputs of every probe.

    Attributes:
        env: the vector env, still running (the env-step row steps it).
        world: its core.
        batch: the worlds after the snapshot's step.
        events: that step's events.
        streams: one random stream per world (copied before each call that draws).
        actions: (B, N) random legal actions at ``batch``.
        likelihood: (B, rows, cols) Π_i (1 - P_D,i) in the belief's precision: the likelihood
            of no detection.
        positions: (B, N, 2) float64 vehicle positions.
        env_mask: (B, N, A) the env's action masks at its own batch.
        rng: draws the actions of the env-step row.
    """

    env: Any
    world: Any
    batch: Any
    events: Any
    streams: list[Any]
    actions: np.ndarray
    likelihood: np.ndarray
    positions: np.ndarray
    env_mask: np.ndarray
    rng: np.random.Generator = field(repr=False)

    @property
    def size(self) -> int:
        return int(self.batch.size)


def take_snapshot(num_envs: int, precision: str, warm_steps: int, seed: int = 0) -> Snapshot:
    """Run ``vector_env(num_envs, scenario="fig9")`` for ``warm_steps`` random legal steps and
    step its batch once more through the core."""
    import tracking_env
    from tracking_env.world import Streams

    env = tracking_env.vector_env(num_envs=num_envs, scenario="fig9", belief={"precision": precision})
    observations, _ = env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    for _ in range(warm_steps):
        mask = observations["action_mask"]
        observations = env.step(np.argmax(rng.random(mask.shape) * mask, axis=-1))[0]
    world = env.world
    streams = [Streams.from_seed(seed + 1 + b) for b in range(num_envs)]
    legal = observations["action_mask"].astype(bool)
    actions = np.argmax(rng.random(legal.shape) * legal, axis=-1)
    batch, events = world.step_batch(env.batch, actions, copy.deepcopy(streams), legal)
    actions = np.argmax(rng.random(events.action_masks.shape) * events.action_masks, axis=-1)
    return Snapshot(
        env=env,
        world=world,
        batch=batch,
        events=events,
        streams=streams,
        actions=actions,
        likelihood=np.prod(1.0 - events.pd_maps, axis=1).astype(world.belief.dtype),
        positions=np.ascontiguousarray(batch.vehicles[:, :, :2]),
        env_mask=observations["action_mask"],
        rng=rng,
    )


#: A probe's builder: snapshot -> (prepare, call); ``prepare()`` makes fresh inputs outside the
#: timing (copied random streams, say), ``call(inputs)`` is what is timed.
Build = Callable[[Snapshot], tuple[Callable[[], Any], Callable[[Any], Any]]]


@dataclass(frozen=True)
class Probe:
    """One kernel of the step, or a whole step.

    Attributes:
        label: what it computes.
        via: the function timed.
        build: how to call it on a snapshot (see :data:`Build`).
        traffic: snapshot -> the bytes a world-step must touch (zero: no memory floor given).
        in_cache: snapshot -> a call on world 0 alone, timed back to back with its data in
            cache (None: not measured).
    """

    label: str
    via: str
    build: Build
    traffic: Callable[[Snapshot], Traffic] = lambda _: Traffic()
    in_cache: Callable[[Snapshot], Callable[[], Any]] | None = None


@dataclass(frozen=True)
class Derived:
    """A row computed as a whole step (``whole``, a probe's label) less its probed ``parts``."""

    label: str
    whole: str
    parts: tuple[str, ...]
    traffic: Callable[[Snapshot], Traffic] = lambda _: Traffic()


FILTER = "belief filter: predict + update"
MAPS = "observation maps"
PD_WINDOWS = "P_D windows"
VEHICLES = "vehicles: moves and next action masks"
TARGET = "target motion"
DETECTION = "detection maps, draws, expectations, the core's bookkeeping"
CORE_STEP = "the core's step"
REST = "the rest of the env step: checks, vectors, rewards, infos, new arrays"
ENV_STEP = "the env's step"


def _sizes(snap: Snapshot) -> tuple[int, int, int, int]:
    """(cells, agents, bytes per belief entry, P_D window cells summed over the agents)."""
    world = snap.world
    cells = world.city.grid.n_cells
    windows = sum(world.sensors.window_size(kind) ** 2 for kind in world.kinds)
    return cells, len(world.kinds), world.belief.dtype.itemsize, windows


def _untimed() -> None:
    """No inputs to prepare."""


def _filter(snap: Snapshot) -> tuple[Callable[[], Any], Callable[[Any], Any]]:
    from tracking_env.belief import predict_update_batch

    world = snap.world
    return _untimed, lambda _: predict_update_batch(world.belief, snap.batch.belief, snap.likelihood)


def _filter_in_cache(snap: Snapshot) -> Callable[[], Any]:
    from tracking_env.belief import predict_update_batch

    belief, likelihood = snap.batch.belief[:1].copy(), snap.likelihood[:1].copy()
    return lambda: predict_update_batch(snap.world.belief, belief, likelihood)


def _filter_traffic(snap: Snapshot) -> Traffic:
    """The belief in and the posterior out (state); the likelihood in, the predicted and the
    posterior marginals out."""
    cells, _, p, _ = _sizes(snap)
    belief = 8 * cells * p
    return Traffic(state_read=belief, state_written=belief, step_read=cells * p, step_written=2 * cells * p)


def _builder(snap: Snapshot) -> Any:
    from tracking_env.observations import ObservationBuilder

    world = snap.world
    return ObservationBuilder(world.config, world.city, world.kinds, world.window_sizes)


def _map_inputs(snap: Snapshot, worlds: slice) -> tuple[np.ndarray, ...]:
    """The maps' inputs of ``worlds``: posterior marginals, P_D window corners and windows,
    vehicle positions (copies)."""
    events = snap.events
    return tuple(
        np.ascontiguousarray(array[worlds])
        for array in (events.marginal, events.pd_corners, events.pd_windows, snap.positions)
    )


def _maps(snap: Snapshot) -> tuple[Callable[[], Any], Callable[[Any], Any]]:
    builder = _builder(snap)
    inputs = _map_inputs(snap, slice(None))
    out = builder.maps(*inputs)
    return _untimed, lambda _: builder.maps(*inputs, out)


def _maps_in_cache(snap: Snapshot) -> Callable[[], Any]:
    builder = _builder(snap)
    inputs = _map_inputs(snap, slice(0, 1))
    out = builder.maps(*inputs)
    return lambda: builder.maps(*inputs, out)


def _maps_traffic(snap: Snapshot) -> Traffic:
    """Every agent's 8 float32 planes out (state); the posterior's marginal, the P_D windows and
    the heights in."""
    from tracking_env.observations import MAP_CHANNELS

    cells, n, p, windows = _sizes(snap)
    planes = n * len(MAP_CHANNELS) * cells * 4
    return Traffic(state_written=planes, step_read=cells * p + windows * p + cells * 4)


def _pd_windows(snap: Snapshot) -> tuple[Callable[[], Any], Callable[[Any], Any]]:
    from tracking_env.sensors import KINDS

    codes = np.tile([KINDS.index(kind) for kind in snap.world.kinds], snap.size)
    positions = snap.positions.reshape(-1, 2)
    return _untimed, lambda _: snap.world.sensors.pd_windows(codes, positions)


def _pd_windows_traffic(snap: Snapshot) -> Traffic:
    """Every agent's window out."""
    _, _, p, windows = _sizes(snap)
    return Traffic(step_written=windows * p)


def _vehicles(snap: Snapshot) -> tuple[Callable[[], Any], Callable[[Any], Any]]:
    from tracking_env.vehicles import TeamKernel

    world = snap.world
    is_uav = np.array([kind == "uav" for kind in world.kinds])
    team = TeamKernel(world.dynamics["uav"], world.dynamics.get("ugv"), is_uav, world.config.dt_s)
    vehicles, actions, legal = snap.batch.vehicles, snap.actions, snap.events.action_masks
    return _untimed, lambda _: team.step(vehicles, actions, legal)


def _target(snap: Snapshot) -> tuple[Callable[[], Any], Callable[[Any], Any]]:
    motion, dt = snap.world.target_motion, snap.world.config.dt_s

    def call(rngs: list[np.random.Generator]) -> Any:
        return motion.step_batch(snap.batch.target, rngs, dt, snap.positions)

    return (lambda: [copy.deepcopy(s.target) for s in snap.streams]), call


def _detection_traffic(snap: Snapshot) -> Traffic:
    """The P_D windows in twice (the miss likelihood, the expected detections) and the predicted
    marginal once; the miss likelihood out."""
    cells, _, p, windows = _sizes(snap)
    return Traffic(step_read=2 * windows * p + cells * p, step_written=cells * p)


def _core_step(snap: Snapshot) -> tuple[Callable[[], Any], Callable[[Any], Any]]:
    """The core stepping on from the snapshot, as a rollout does: each call steps the batch the
    previous call returned (with random legal actions at its masks and the worlds' own streams,
    which advance), and the batch it replaces is freed before the next call, outside the timing."""
    world = snap.world
    state = {"batch": snap.batch, "events": snap.events, "next": None}
    streams = copy.deepcopy(snap.streams)

    def prepare() -> np.ndarray:
        if state["next"] is not None:
            state["batch"], state["events"] = state["next"]
            state["next"] = None
        legal = state["events"].action_masks
        return np.argmax(snap.rng.random(legal.shape) * legal, axis=-1)

    def call(actions: np.ndarray) -> Any:
        state["next"] = world.step_batch(state["batch"], actions, streams, state["events"].action_masks)
        return state["next"]

    return prepare, call


def _env_step(snap: Snapshot) -> tuple[Callable[[], Any], Callable[[Any], Any]]:
    """The running env stepped on, with random legal actions at its current masks."""
    env = snap.env
    state = {"mask": snap.env_mask}

    def prepare() -> np.ndarray:
        mask = state["mask"]
        return np.argmax(snap.rng.random(mask.shape) * mask, axis=-1)

    def call(actions: np.ndarray) -> Any:
        observations = env.step(actions)[0]
        state["mask"] = observations["action_mask"]
        return observations

    return prepare, call


def probes() -> tuple[Probe, ...]:
    """The step's kernels timed on their own, then the whole steps (edit here, and in
    :func:`derived`, when the step's kernels change)."""
    return (
        Probe(FILTER, "tracking_env.belief.predict_update_batch", _filter, _filter_traffic, _filter_in_cache),
        Probe(MAPS, "ObservationBuilder.maps", _maps, _maps_traffic, _maps_in_cache),
        Probe(PD_WINDOWS, "SensorModel.pd_windows", _pd_windows, _pd_windows_traffic),
        Probe(VEHICLES, "TeamKernel.step", _vehicles),
        Probe(TARGET, "TargetMotion.step_batch", _target),
        Probe(CORE_STEP, "World.step_batch", _core_step),
        Probe(ENV_STEP, "VectorTrackingEnv.step", _env_step),
    )


def derived() -> tuple[Derived, ...]:
    """The rows that are a whole step less its probed parts."""
    return (
        Derived(DETECTION, CORE_STEP, (FILTER, PD_WINDOWS, VEHICLES, TARGET), _detection_traffic),
        Derived(REST, ENV_STEP, (CORE_STEP, MAPS)),
    )


#: The rows in print order.
ORDER = (FILTER, MAPS, PD_WINDOWS, VEHICLES, TARGET, DETECTION, CORE_STEP, REST, ENV_STEP)


class Flusher:
    """Evicts what a cache of ``nbytes`` holds by reading and writing a buffer twice as large
    (nothing when ``nbytes`` is 0)."""

    def __init__(self, nbytes: float) -> None:
        self.buffer = np.zeros(int(2 * nbytes) // 8)

    def __call__(self) -> None:
        if self.buffer.size:
            self.buffer += 1.0


def _system_seconds() -> float:
    """System CPU seconds of the calling thread so far (page faults, mapping and unmapping
    memory); 0 where the platform does not tell."""
    if not hasattr(resource, "RUSAGE_THREAD"):
        return 0.0
    return resource.getrusage(resource.RUSAGE_THREAD).ru_stime


def time_once(
    prepare: Callable[[], Any], call: Callable[[Any], Any], flush: Flusher
) -> tuple[float, float, float]:
    """(CPU, wall, system CPU) seconds of one ``call(prepare())``, after a garbage collection
    and with the caches flushed. CPU time is the calling thread's: the kernels run on it at one
    thread, and other processes' time slices on a shared machine do not count; its system part
    is what the operating system spent for it (the page faults of fresh arrays, mostly). The
    call's outputs are freed after the timing (a step frees its outputs when the next one
    replaces them)."""
    inputs = prepare()
    gc.collect()  # what the preparation allocated is not the call's to collect
    flush()
    start_wall, start_cpu, start_system = time.perf_counter(), time.thread_time(), _system_seconds()
    outputs = call(inputs)
    cpu = time.thread_time() - start_cpu
    system = _system_seconds() - start_system
    wall = time.perf_counter() - start_wall
    del outputs
    return cpu, wall, system


def time_warm(call: Callable[[], Any], repeats: int, number: int = 20) -> float:
    """Median over ``repeats`` of the mean CPU seconds of ``number`` back-to-back calls."""
    call()
    times = []
    for _ in range(repeats):
        start = time.thread_time()
        for _ in range(number):
            call()
        times.append((time.thread_time() - start) / number)
    return statistics.median(times)


@dataclass
class Row:
    """One row of the breakdown (microseconds per world-step).

    Attributes:
        label: the kernel.
        via: the function timed, or how the row is computed.
        us: CPU time per world-step (None when it could not be measured).
        wall_us: wall-clock time per world-step (None when it could not be measured).
        system_us: the system's share of ``us`` (page faults of fresh arrays, mostly).
        floor_us: the memory floor per world-step (None when no bytes are counted).
        levels: where its data live ("state in L3, step data in L2").
        in_cache_us: world 0 alone with its data in cache, per call (None when not measured).
        error: why it was not measured.
    """

    label: str
    via: str
    us: float | None
    wall_us: float | None = None
    system_us: float | None = None
    floor_us: float | None = None
    levels: str = ""
    in_cache_us: float | None = None
    error: str | None = None


def _floor(machine: Machine, traffic: Traffic, state_bytes: float) -> tuple[float | None, str]:
    """Floor (µs per world-step) of ``traffic`` when the step's state takes ``state_bytes`` in
    all, and where its data live."""
    if traffic.state + traffic.step <= 0:
        return None, ""
    state_level = machine.level_holding(state_bytes)
    step_level = machine.level_holding(traffic.step)
    seconds = state_level.seconds(traffic.state_read, traffic.state_written)
    seconds += step_level.seconds(traffic.step_read, traffic.step_written)
    where = []
    if traffic.state:
        where.append(f"state in {state_level.name}")
    if traffic.step:
        where.append(f"step data in {step_level.name}")
    return seconds * 1e6, ", ".join(where)


def _traffic(read: Callable[[Snapshot], Traffic], snap: Snapshot) -> Traffic:
    try:
        return read(snap)
    except Exception:  # sizes that cannot be read count no bytes (the row says no floor)
        return Traffic()


def breakdown(machine: Machine, num_envs: int, precision: str, repeats: int, warm_steps: int) -> list[Row]:
    """Every row of :data:`ORDER` for B = ``num_envs`` fig9 worlds with a ``precision`` belief."""
    snap = take_snapshot(num_envs, precision, warm_steps)
    b = snap.size
    traffic = {probe.label: _traffic(probe.traffic, snap) for probe in probes()}
    traffic.update({row.label: _traffic(row.traffic, snap) for row in derived()})
    state_bytes = b * sum(traffic.values(), Traffic()).state
    flush = Flusher(machine.capacity_below(machine.level_holding(state_bytes)))
    floors = {label: _floor(machine, t, state_bytes) for label, t in traffic.items()}
    rows: dict[str, Row] = {}
    calls: dict[str, tuple[Callable[[], Any], Callable[[Any], Any]]] = {}
    for probe in probes():
        try:
            prepare, call = probe.build(snap)
            call(prepare())  # pays any lazy set-up
            calls[probe.label] = (prepare, call)
        except Exception as err:  # a kernel renamed or rewritten: say so, keep the rest
            floor, levels = floors[probe.label]
            error = f"{type(err).__name__}: {err}"
            rows[probe.label] = Row(probe.label, probe.via, None, None, None, floor, levels, error=error)
    samples = _round_robin(snap, calls, repeats, flush, rows, floors)
    for probe in probes():
        if probe.label not in samples:
            continue
        floor, levels = floors[probe.label]
        cpu, wall, system = (
            statistics.median(values) / b * 1e6 for values in zip(*samples[probe.label], strict=True)
        )
        try:
            in_cache = None if probe.in_cache is None else time_warm(probe.in_cache(snap), repeats) * 1e6
        except Exception:  # the figure of the whole batch stands without it
            in_cache = None
        rows[probe.label] = Row(probe.label, probe.via, cpu, wall, system, floor, levels, in_cache)
    for row in derived():
        floor, levels = floors[row.label]
        via = f"difference: {row.whole} less the kernels timed in it"
        missing = [label for label in (row.whole, *row.parts) if label not in samples]
        if missing:
            error = f"not measured: {', '.join(missing)}"
            rows[row.label] = Row(row.label, via, None, None, None, floor, levels, error=error)
        else:
            # The difference within each round, then the median of the rounds.
            rounds = [
                [whole[k] - sum(samples[part][r][k] for part in row.parts) for k in range(3)]
                for r, whole in enumerate(samples[row.whole])
            ]
            cpu, wall, system = (statistics.median(values) / b * 1e6 for values in zip(*rounds, strict=True))
            rows[row.label] = Row(row.label, via, cpu, wall, system, floor, levels)
        # A whole step's floor: its parts' floors.
        rows[row.whole].floor_us = sum(rows[label].floor_us or 0.0 for label in (*row.parts, row.label))
    snap.env.close()
    return [rows[label] for label in ORDER]


def _round_robin(
    snap: Snapshot,
    calls: dict[str, tuple[Callable[[], Any], Callable[[Any], Any]]],
    repeats: int,
    flush: Flusher,
    rows: dict[str, Row],
    floors: dict[str, tuple[float | None, str]],
) -> dict[str, list[tuple[float, float, float]]]:
    """``repeats`` rounds of one :func:`time_once` of every call, so that a row and the rows it
    is compared with are timed within one round of each other, under the same load: (CPU, wall,
    system) seconds per round of each call that never failed (a failed one gets its row in ``rows``)."""
    samples: dict[str, list[tuple[float, float, float]]] = {label: [] for label in calls}
    vias = {probe.label: probe.via for probe in probes()}
    # What lives now (the snapshot, the env, the compiled kernels) is frozen out of the garbage
    # collector's passes, so that a collection costs what the step's own objects cost.
    gc.freeze()
    try:
        for _ in range(repeats):
            for label, (prepare, call) in list(calls.items()):
                try:
                    samples[label].append(time_once(prepare, call, flush))
                except Exception as err:  # say so, keep the rest
                    floor, levels = floors[label]
                    error = f"{type(err).__name__}: {err}"
                    rows[label] = Row(label, vias[label], None, None, None, floor, levels, error=error)
                    del calls[label], samples[label]
    finally:
        gc.unfreeze()
    return samples
