"""``python -m benchmarks``: every speed and memory figure of the project, and its peers', in one run.

From the repository's root (see ``docs/speed.md``)::

    python -m benchmarks            # the full run, about 10 minutes on 2 cores
    python -m benchmarks --quick    # the same figures from shorter runs, about 3 minutes
    python -m benchmarks --install-dsse   # first, once: DSSE into .peers/ (see below)

What it prints, as Markdown tables (aligned, so they read as text too):

1. env-steps/s of ``vector_env(num_envs=B, scenario="fig9")`` for every B and belief
   precision, ``parallel_env()`` (fig9 and the default scenario) and the peers (DSSE, VMAS
   transport at 1,024 CPU worlds, mpe2's simple_spread, PettingZoo's pursuit), with
   ``NUMBA_NUM_THREADS`` = 1 and 2, each thread count one process in which every case is
   measured round-robin (:mod:`benchmarks.rates`);
2. the auction planner's decision times in real episodes, in the same processes;
3. the machine's bandwidth per cache level and, at one thread, each kernel of the batched
   step per world-step next to its memory floor (:mod:`benchmarks.kernels`);
4. the peak resident memory of a process holding 1,024 fig9 worlds, each precision;
5. the issue's figures (ratios, floors, memory, decision time) against their goals.

DSSE 1.1.9 pins matplotlib 3.8.4 and pulls pygame (which would replace pygame-ce), so it is not in
the ``bench`` extra: ``--install-dsse`` runs ``pip install --no-deps --target DIR DSSE==1.1.9``
(DIR: ``--dsse-dir``, by default ``.peers/DSSE-1.1.9`` beside ``benchmarks/``), and DIR is put on
the workers' path whenever it exists. A peer that cannot be built is printed with the reason.
Nothing is asserted.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Mapping, Sequence
from importlib import metadata
from pathlib import Path
from typing import Any

from benchmarks import report
from benchmarks.kernels import FILTER, MAPS
from benchmarks.rates import DSSE_VERSION

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_DSSE_DIR = ROOT / ".peers" / f"DSSE-{DSSE_VERSION}"
#: (full, quick) settings.
MODES: dict[str, dict[str, Any]] = {
    "full": {
        "seconds": 1.0,
        "rounds": 5,
        "repeats": (21, 9),
        "warm_steps": 10,
        "decisions": 300,
        "memory_steps": 50,
    },
    "quick": {
        "seconds": 0.25,
        "rounds": 3,
        "repeats": (7, 5),
        "warm_steps": 3,
        "decisions": 60,
        "memory_steps": 10,
    },
}
#: Batches above this many worlds take the second repeat count of a mode in the breakdown.
LARGE_BATCH = 256


def parse(argv: Sequence[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="python -m benchmarks", description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="shorter runs (about 3 minutes)")
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 2], help="NUMBA_NUM_THREADS values")
    parser.add_argument("--sizes", type=int, nargs="+", default=[1, 8, 64, 256, 1024], help="vector env B")
    parser.add_argument(
        "--precisions", nargs="+", default=["float64", "float32"], choices=["float64", "float32"]
    )
    parser.add_argument("--kernel-sizes", type=int, nargs="+", default=[64, 1024], help="B of the breakdown")
    parser.add_argument("--memory-worlds", type=int, default=1024, help="B of the memory figure")
    parser.add_argument("--vmas-worlds", type=int, default=1024, help="VMAS worlds")
    parser.add_argument("--no-peers", action="store_true", help="measure our envs only")
    parser.add_argument(
        "--only", nargs="+", choices=["rates", "kernels", "memory"], default=["rates", "kernels", "memory"]
    )
    parser.add_argument("--seconds", type=float, help="seconds per timed run (default by mode)")
    parser.add_argument("--rounds", type=int, help="rounds of runs per case (default by mode)")
    parser.add_argument("--decisions", type=int, help="auction decisions timed per thread count (0: none)")
    parser.add_argument("--dsse-dir", type=Path, default=DEFAULT_DSSE_DIR, help="where DSSE is installed")
    parser.add_argument(
        "--install-dsse", action="store_true", help=f"pip install DSSE=={DSSE_VERSION} there first"
    )
    parser.add_argument("--markdown", type=Path, help="also write the report to this file")
    parser.add_argument("--json", type=Path, help="also write every raw figure to this file")
    args = parser.parse_args(argv)
    for name in ("threads", "sizes", "kernel_sizes"):
        if min(getattr(args, name)) < 1:
            parser.error(f"--{name.replace('_', '-')} must be integers >= 1, got {getattr(args, name)}")
    for name in ("memory_worlds", "vmas_worlds"):
        if getattr(args, name) < 1:
            parser.error(f"--{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}")
    if args.seconds is not None and args.seconds <= 0:
        parser.error(f"--seconds must be > 0, got {args.seconds}")
    if args.rounds is not None and args.rounds < 1:
        parser.error(f"--rounds must be >= 1, got {args.rounds}")
    if args.decisions is not None and args.decisions < 0:
        parser.error(f"--decisions must be >= 0, got {args.decisions}")
    return args


def install_dsse(target: Path) -> None:
    """``pip install --no-deps --target target DSSE==<version>`` (pip leaves an existing
    install in ``target`` as it is)."""
    command = [
        sys.executable,
        "-m",
        "pip",
        "install",
        "--no-deps",
        "--target",
        str(target),
        f"DSSE=={DSSE_VERSION}",
    ]
    print(f"installing DSSE: {' '.join(command)}", file=sys.stderr, flush=True)
    subprocess.run(command, check=True)


def worker_env(threads: int, dsse_dir: Path) -> dict[str, str]:
    """The environment of a worker: ``threads`` threads for numba and torch, the repository and
    DSSE's folder (when it exists) on the path, headless SDL."""
    paths = [str(ROOT)] + ([str(dsse_dir)] if dsse_dir.is_dir() else [])
    if os.environ.get("PYTHONPATH"):
        paths.append(os.environ["PYTHONPATH"])
    count = str(threads)
    return {
        **os.environ,
        "PYTHONPATH": os.pathsep.join(paths),
        "NUMBA_NUM_THREADS": count,
        "OMP_NUM_THREADS": count,
        "MKL_NUM_THREADS": count,
        "SDL_VIDEODRIVER": os.environ.get("SDL_VIDEODRIVER", "dummy"),
        "SDL_AUDIODRIVER": os.environ.get("SDL_AUDIODRIVER", "dummy"),
    }


def run_worker(section: str, parameters: Mapping[str, Any], threads: int, dsse_dir: Path) -> dict[str, Any]:
    """One section in a worker process with ``threads`` threads; {"error": ...} when it fails
    (its traceback is on stderr)."""
    with tempfile.TemporaryDirectory(prefix="tracking_env_bench_") as folder:
        out = Path(folder) / "figures.json"
        command = [sys.executable, "-m", "benchmarks.worker", section, json.dumps(parameters), str(out)]
        done = subprocess.run(
            command, env=worker_env(threads, dsse_dir), stdout=subprocess.DEVNULL, check=False
        )
        if done.returncode != 0 or not out.exists():
            return {"threads": threads, "error": f"the {section} worker exited with code {done.returncode}"}
        return json.loads(out.read_text())


def _version(name: str) -> str:
    try:
        return metadata.version(name)
    except metadata.PackageNotFoundError:
        return "not installed"


def header(args: argparse.Namespace, mode: str) -> str:
    """What was run, where and when."""
    try:
        commit = subprocess.run(
            ["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"],
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        commit = "unknown"
    versions = ", ".join(f"{name} {_version(name)}" for name in ("numpy", "numba", "gymnasium", "pettingzoo"))
    load = " ".join(f"{x:.1f}" for x in os.getloadavg())
    when = datetime.datetime.now().astimezone().strftime("%Y-%m-%d %H:%M %Z")
    return (
        f"# tracking-env benchmarks ({mode} run)\n\n"
        f"{when}, commit {commit}, Python {platform.python_version()}, {versions}, "
        f"{os.cpu_count()} CPUs, load average {load} at the start"
    )


class Document:
    """The report: printed section by section as it is made, kept for ``--markdown``."""

    def __init__(self) -> None:
        self.parts: list[str] = []

    def add(self, text: str) -> None:
        self.parts.append(text)
        print(text + "\n", flush=True)

    def text(self) -> str:
        return "\n\n".join(self.parts) + "\n"


def _timed(label: str, call: Callable[[], Any]) -> Any:
    start = time.perf_counter()
    print(f"[{label} ...]", file=sys.stderr, flush=True)
    value = call()
    print(f"[{label}: {time.perf_counter() - start:.0f} s]", file=sys.stderr, flush=True)
    return value


def main(argv: Sequence[str] | None = None) -> None:
    args = parse(argv)
    mode = "quick" if args.quick else "full"
    settings = dict(MODES[mode])
    for name in ("seconds", "rounds", "decisions"):
        if getattr(args, name) is not None:
            settings[name] = getattr(args, name)
    if args.install_dsse:
        install_dsse(args.dsse_dir)
    started = time.perf_counter()
    doc = Document()
    doc.add(header(args, mode))
    arguments = {name: str(value) if isinstance(value, Path) else value for name, value in vars(args).items()}
    figures: dict[str, Any] = {"mode": mode, "settings": settings, "arguments": arguments}
    runs: list[dict[str, Any]] = []
    if "rates" in args.only:
        parameters = {
            "sizes": args.sizes,
            "precisions": args.precisions,
            "seconds": settings["seconds"],
            "rounds": settings["rounds"],
            "vmas_worlds": args.vmas_worlds,
            "peers": not args.no_peers,
            "decisions": settings["decisions"],
            "episodes": 3 if settings["decisions"] >= 100 else 1,
        }
        for threads in args.threads:
            run = _timed(
                f"rates, {threads} thread(s)",
                lambda t=threads: run_worker("rates", parameters, t, args.dsse_dir),
            )
            if "error" in run:
                doc.add(f"Env-steps/s with {threads} thread(s): not measured: {run['error']}")
                continue
            runs.append(run)
        if runs:
            versions = ", ".join(f"{name} {version}" for name, version in runs[0]["versions"].items())
            doc.add(
                f"## Env-steps per second\n\nUniform random legal actions, episodes resetting as they end; each "
                f"figure the median of {settings['rounds']} runs of about {settings['seconds']:g} s, every "
                f"case of a thread count in one process, round-robin. Packages: {versions}.\n\n"
                + report.rates_tables(runs)
            )
            doc.add("## Auction decisions\n\n" + report.planner_table(runs, settings["decisions"]))
        figures["rates"] = runs
    breakdowns: dict[str, Any] = {}
    if "kernels" in args.only:
        repeats = {str(b): settings["repeats"][b > LARGE_BATCH] for b in args.kernel_sizes}
        parameters = {
            "sizes": args.kernel_sizes,
            "precisions": args.precisions,
            "repeats": repeats,
            "warm_steps": settings["warm_steps"],
        }
        result = _timed("kernels, 1 thread", lambda: run_worker("kernels", parameters, 1, args.dsse_dir))
        figures["kernels"] = result
        if "error" in result:
            doc.add(f"## The step, kernel by kernel\n\nnot measured: {result['error']}")
        else:
            doc.add("## The machine\n\n" + report.machine_table(result["machine"]))
            breakdowns = result["breakdown"]
            parts = [
                "## The step, kernel by kernel\n\nOne thread; each kernel timed on its own on the inputs of a "
                "running vector env, the caches flushed before each call, median of the repeats "
                f"({', '.join(f'B={b}: {n}' for b, n in repeats.items())}), per world-step. The floor: the bytes "
                "the kernel must touch over the bandwidth of the level they live in (docs/speed.md)."
            ]
            for key, rows in breakdowns.items():
                size, precision = key.split()
                parts.append(f"### B = {int(size):,}, {precision} belief\n\n" + report.breakdown_table(rows))
            doc.add("\n\n".join(parts))
    memory: list[dict[str, Any]] = []
    if "memory" in args.only:
        for precision in args.precisions:
            parameters = {
                "num_envs": args.memory_worlds,
                "steps": settings["memory_steps"],
                "precision": precision,
            }
            result = _timed(
                f"memory, {precision}", lambda p=parameters: run_worker("memory", p, 2, args.dsse_dir)
            )
            if "error" in result:
                result["label"] = f"{args.memory_worlds:,} fig9 worlds, {precision} belief"
            memory.append(result)
        doc.add(
            "## Memory\n\nPeak resident memory of a process (2 threads).\n\n" + report.memory_table(memory)
        )
        figures["memory"] = memory
    goals = ["## Figures it must reach"]
    if runs:
        goals.append(
            "Paired ratios of env-steps/s (the median over the rounds of the two cases' ratio, both "
            "measured in the same process):\n\n" + report.goals_table(runs, args.precisions, args.vmas_worlds)
        )
    if breakdowns:
        goals.append(report.kernels_goal(breakdowns, [FILTER, MAPS]))
    if memory:
        goals.append(report.memory_table(memory))
    if runs:
        goals.append(report.planner_table(runs, settings["decisions"]))
    doc.add("\n\n".join(goals))
    minutes = (time.perf_counter() - started) / 60
    doc.add(
        f"Whole run: {minutes:.1f} min; load average {' '.join(f'{x:.1f}' for x in os.getloadavg())} at the end."
    )
    if args.markdown:
        args.markdown.write_text(doc.text())
    if args.json:
        args.json.write_text(json.dumps(figures, indent=1))


if __name__ == "__main__":
    main()
