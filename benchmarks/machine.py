"""What this machine can move at most: its cache sizes and the bandwidth of each level, and the
floor of a kernel that must read and write so many bytes from a given level.

Three figures per level, each from a numba loop over a float32 working set, best of 5, about
1 GiB moved per figure: a plain copy (bytes read and bytes written both counted), a read summed
with reassociation (so that the compiler splits it into vector lanes: the read floor) and the
same read as one exact-order sum (what a kernel that keeps the exact order of a long sum pays,
unless it keeps explicit lane sums). They are timed in the CPU time of the measuring thread, so
that other processes' time slices on a shared machine do not count (on a quiet machine that is
the wall-clock time). The working sets are sized from the caches this machine reports: half of
L1d, half of L2, a quarter of L3, and a main-memory block of at least 128 MiB and 4x L3.

A kernel's floor is (bytes it must touch) / (the bandwidth of the level those bytes live in),
with a written byte costing what a copy costs beyond its read: a kernel reading ``R`` bytes and
writing ``W`` bytes from one level takes at least ``R / read + W (2 / copy - 1 / read)`` seconds,
so a copy (``R = W``) runs at the copy figure and a pure read at the read figure.
"""

from __future__ import annotations

import os
import re
import time
from dataclasses import dataclass
from pathlib import Path

import numba
import numpy as np

#: Bytes moved per bandwidth figure.
MOVED_PER_FIGURE = 1 << 30


@dataclass(frozen=True)
class Level:
    """One level of the memory hierarchy as one core sees it.

    Attributes:
        name: "L1", "L2", "L3" or "memory".
        capacity: bytes it holds (per core for private levels, all of it for the shared one;
            main memory: unbounded, ``float("inf")``).
        shared: shared by every core (L3, memory) rather than one per core.
        probe_bytes: working set the bandwidth was measured on.
        copy_gbs: GB/s of a copy, bytes read plus bytes written.
        read_gbs: GB/s of a vectorized read.
        exact_sum_gbs: GB/s of a read summed in exact order (one dependency chain).
    """

    name: str
    capacity: float
    shared: bool
    probe_bytes: int
    copy_gbs: float
    read_gbs: float
    exact_sum_gbs: float

    def seconds(self, read_bytes: float, written_bytes: float) -> float:
        """Least time to read ``read_bytes`` and write ``written_bytes`` from this level (s)."""
        per_written = 2.0 / self.copy_gbs - 1.0 / self.read_gbs
        return (read_bytes / self.read_gbs + written_bytes * max(per_written, 0.0)) / 1e9


@dataclass(frozen=True)
class Machine:
    """The levels, smallest first, and what the CPU says of itself."""

    cpu: str
    vector_units: str
    levels: tuple[Level, ...]
    load_before: tuple[float, float, float]
    load_after: tuple[float, float, float]

    def level_holding(self, nbytes: float, threads: int = 1) -> Level:
        """The smallest level that holds ``nbytes`` of data used by ``threads`` cores (a
        private level holds ``threads`` times its capacity)."""
        for level in self.levels:
            capacity = level.capacity if level.shared else level.capacity * threads
            if nbytes <= capacity:
                return level
        return self.levels[-1]

    def capacity_below(self, level: Level, threads: int = 1) -> float:
        """Bytes the largest level smaller than ``level`` holds for ``threads`` cores (0 below
        L1): a flush of twice that clears it and the smaller ones, leaving data in ``level``."""
        index = self.levels.index(level)
        if index == 0:
            return 0.0
        below = self.levels[index - 1]
        return below.capacity if below.shared else below.capacity * threads


def cache_sizes() -> dict[str, int]:
    """Bytes of L1 data, L2 and L3 cache as cpu0 sees them (sysfs), missing levels left out."""
    sizes: dict[str, int] = {}
    root = Path("/sys/devices/system/cpu/cpu0/cache")
    for index in sorted(root.glob("index*")):
        try:
            level = (index / "level").read_text().strip()
            kind = (index / "type").read_text().strip()
            size = (index / "size").read_text().strip()
        except OSError:
            continue
        if kind == "Instruction":
            continue
        match = re.fullmatch(r"(\d+)([KMG]?)", size)
        if match:
            scale = {"": 1, "K": 1 << 10, "M": 1 << 20, "G": 1 << 30}[match.group(2)]
            sizes[f"L{level}"] = int(match.group(1)) * scale
    return sizes


def cpu_facts() -> tuple[str, str]:
    """(model name, the vector extensions found and the float32 lanes of the widest)."""
    try:
        info = Path("/proc/cpuinfo").read_text()
    except OSError:
        return "unknown", "unknown"
    model = re.search(r"model name\s*:\s*(.+)", info)
    have = [flag for flag in ("avx512f", "avx2", "fma", "sse4_2") if re.search(rf"\b{flag}\b", info)]
    lanes = 16 if "avx512f" in have else 8 if "avx2" in have else 4
    return (model.group(1).strip() if model else "unknown", f"{', '.join(have)}: {lanes} float32 lanes")


@numba.njit(cache=False)
def _copy(a: np.ndarray, b: np.ndarray, reps: int) -> float:
    for _ in range(reps):
        for k in range(a.size):
            b[k] = a[k]
    return b[0]


def _sum(a: np.ndarray, reps: int) -> float:
    """The sum of ``a``, ``reps`` times over (float32, in order unless compiled to reassociate)."""
    s = np.float32(0.0)
    for _ in range(reps):
        for k in range(a.size):
            s += a[k]
    return s


#: The read floor: reassociation lets the compiler split the sum into vector lanes.
_read = numba.njit(cache=False, fastmath={"reassoc"})(_sum)
#: One exact-order sum: a chain of dependent adds.
_read_chain = numba.njit(cache=False)(_sum)


def bandwidth(nbytes: int, repeats: int = 5, moved: int = MOVED_PER_FIGURE) -> tuple[float, float, float]:
    """GB/s of a copy (read + write counted), a vectorized read and an exact-order sum of a
    float32 working set of ``nbytes``, best of ``repeats``, about ``moved`` bytes per figure."""
    a = np.ones(nbytes // 4, np.float32)
    b = np.empty_like(a)
    reps = max(1, moved // nbytes)
    chain_reps = max(1, reps // 8)
    _copy(a, b, 1)
    _read(a, 1)
    _read_chain(a, 1)
    best = {"copy": np.inf, "read": np.inf, "chain": np.inf}
    for _ in range(repeats):
        start = time.thread_time()
        _copy(a, b, reps)
        best["copy"] = min(best["copy"], time.thread_time() - start)
        start = time.thread_time()
        _read(a, reps)
        best["read"] = min(best["read"], time.thread_time() - start)
        start = time.thread_time()
        _read_chain(a, chain_reps)
        best["chain"] = min(best["chain"], (time.thread_time() - start) * reps / chain_reps)
    gigabytes = nbytes * reps / 1e9
    return 2 * gigabytes / best["copy"], gigabytes / best["read"], gigabytes / best["chain"]


def measure(repeats: int = 5, moved: int = MOVED_PER_FIGURE) -> Machine:
    """The machine's levels and their bandwidth, measured now (a few seconds)."""
    sizes = cache_sizes()
    l1 = sizes.get("L1", 32 << 10)
    l2 = sizes.get("L2", 512 << 10)
    l3 = sizes.get("L3", 8 << 20)
    plan = (
        ("L1", float(l1), False, l1 // 2),
        ("L2", float(l2), False, l2 // 2),
        ("L3", float(l3), True, l3 // 4),
        ("memory", float("inf"), True, max(128 << 20, 4 * l3)),
    )
    load_before = os.getloadavg()
    levels = tuple(
        Level(name, capacity, shared, probe, *bandwidth(probe, repeats, moved))
        for name, capacity, shared, probe in plan
    )
    cpu, vector_units = cpu_facts()
    return Machine(cpu, vector_units, levels, load_before, os.getloadavg())
